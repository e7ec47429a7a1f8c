//! People from real pixels (paper §3.2.1's inputs for a video without priors): detection,
//! landmarks and masks with the shipped MediaPipe pose models (`mediapipe`), and tracks with stable
//! ids across frames (`track`); camera-frame bodies fitted to the landmarks (`fit`).

pub mod fit;
pub mod mediapipe;
pub mod track;

use glam::DVec2;

/// Intersection over union of two axis-aligned boxes given by their corners.
pub fn box_iou(a: (DVec2, DVec2), b: (DVec2, DVec2)) -> f64 {
    let inter = (a.1.min(b.1) - a.0.max(b.0)).max(DVec2::ZERO).element_product();
    let area = |(lo, hi): (DVec2, DVec2)| (hi - lo).max(DVec2::ZERO).element_product();
    let union = area(a) + area(b) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}
