//! People from real pixels (paper §3.2.1's inputs for a video without priors): detection,
//! landmarks and masks with the shipped MediaPipe pose models (`mediapipe`), and tracks with stable
//! ids across frames (`track`); camera-frame bodies fitted to the landmarks (`fit`, the default) or
//! regressed by a user's HMR2.0-style network (`hmr`).

pub mod edits;
pub mod fit;
pub mod hmr;
pub mod mediapipe;
pub mod track;

use glam::DVec2;
use serde::{Deserialize, Serialize};

/// Where the camera-frame bodies of the models' priors come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum BodiesBackend {
    /// The body model fitted to the MediaPipe landmarks (`fit`; needs no weights).
    #[default]
    LandmarkFit,
    /// A user-supplied HMR2.0-style regressor (`hmr`).
    Hmr,
}

/// The `[bodies]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct BodiesParams {
    pub backend: BodiesBackend,
    /// backend = "hmr": the regressor's ONNX file.
    pub hmr_model: String,
    /// An SMPL-family `.npz` (docs/FORMAT.md) to fit and pose with instead of the input's own
    /// ("" = a sequence's `body_model`, else the bundled one).
    pub body_model: String,
}

/// Intersection over union of two axis-aligned boxes given by their corners.
pub fn box_iou(a: (DVec2, DVec2), b: (DVec2, DVec2)) -> f64 {
    let inter = (a.1.min(b.1) - a.0.max(b.0))
        .max(DVec2::ZERO)
        .element_product();
    let area = |(lo, hi): (DVec2, DVec2)| (hi - lo).max(DVec2::ZERO).element_product();
    let union = area(a) + area(b) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}
