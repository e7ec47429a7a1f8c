//! Human-aware metric SLAM (paper §3.2.3): DROID-SLAM's structure with classical parts. A
//! frontend tracks every frame against the last keyframe (correspondences seeded by the flow the
//! current estimate induces, motion-only BA), makes a keyframe when the mean flow grows past a
//! threshold (monocular: also at least every `keyframe_max_gap` frames; their depths start as
//! `seed.rs` says), and runs a local dense BA over a window of keyframes; a backend adds edges
//! between keyframes close in view and runs a global BA; non-keyframes then get their poses by
//! motion-only BA against their two neighbouring keyframes. Human pixels are taken out of the weights
//! (Σ' = diag((1 − [M_i, M_j]) ⊙ w)) and the calibrated depth D^m enters as the RGB-D mode's depth
//! measurement, which makes the result metric; without any depth the result is up to scale. The
//! measurement gets a scale per keyframe in the local BAs and one image-space field shared by all
//! keyframes (`ba::SharedCorrection`), both solved with the poses and depths.

pub mod ba;
pub mod flow;
pub mod gauge;
mod graph;
mod keyframes;
pub mod learned_flow;
pub mod mask_fill;
pub mod motion;
mod params;
mod passes;
pub mod pyramid;
pub mod scale;
mod seed;

use serde::{Deserialize, Serialize};

use crate::core::median;
use crate::core::{Cancelled, DepthMap, Intrinsics, Mask, Progress, RgbImage, Se3};
use crate::io::images::ImageError;
use flow::{Correspondence, LucasKanade};
use graph::Slam;
pub use graph::person_share;
pub use keyframes::{KEYFRAMES_FILE, KeyframeGrids, read_keyframes, write_keyframes};
pub use params::{
    DepthInput, DepthRefit, DepthSlope, FlowBackend, SlamMode, SlamParams, StaticMotion,
};

/// One frame as the SLAM reads it.
pub struct FrameInput {
    pub rgb: RgbImage,
    /// Pixels of people (used only in the masked modes).
    pub people: Option<Mask>,
    /// The depth measurement (metres), in the modes that use one.
    pub depth: Option<DepthMap>,
    /// The floor in this frame's camera, where the people give one (monocular modes start a
    /// keyframe's depths on it; it is never a measurement).
    pub ground: Option<crate::core::CameraFloor>,
}

#[derive(Debug, thiserror::Error)]
pub enum SlamError {
    #[error(transparent)]
    Cancelled(#[from] Cancelled),
    /// A frame, mask or depth map that could not be read (the error names the file).
    #[error(transparent)]
    Frame(#[from] ImageError),
    #[error("{0}")]
    Input(String),
}

/// What SLAM returns.
#[derive(Clone, Debug)]
pub struct SlamResult {
    /// `world_from_cam` of every frame; the world is the first frame's camera.
    pub world_from_cam: Vec<Se3>,
    pub keyframes: Vec<usize>,
    /// Inverse depth grids of the keyframes (`grid_width` × `grid_height`, 1/m).
    pub keyframe_inv_depth: Vec<Vec<f64>>,
    pub grid_width: usize,
    pub grid_height: usize,
    /// Per frame: the fraction of static grid pixels with a trusted correspondence (> 0.5).
    pub confidence: Vec<f64>,
    pub edges: usize,
    /// Whether the result is metric (a depth measurement was used).
    pub metric: bool,
    /// The measurement's shared image-space field the BA solved (`ba::field_basis` coefficients;
    /// `None` where it was not solved).
    pub depth_field: Option<[f64; ba::FIELD_TERMS]>,
    /// The field's effect on depth over the grid, lowest and highest, in percent (−3 = the
    /// measurement's depth made 3 % smaller).
    pub depth_field_range_pct: Option<[f64; 2]>,
    /// The measurement's slope κ about the people's depth the BA solved (`None` where it was not).
    pub depth_slope: Option<f64>,
    /// How the camera moved (static, rotation only, translating), per window and overall.
    pub motion: motion::MotionSummary,
    /// Whether the translation was held at the origin (`StaticMotion::Hold` on a monocular
    /// sequence that does not translate); the keyframe depths are then 0 (none).
    pub translation_held: bool,
    /// Monocular with floor seeds: the factor that makes the result metric by the people's floor
    /// (the median over keyframes of their inverse depths against their seeds on the floor).
    pub floor_scale: Option<f64>,
}

/// The SLAM stage's report (`slam.json`, `io::folders::slam_report_path`): what ran, the
/// keyframes, each frame's confidence and the camera's motion. Fields newer than the first
/// reconstructions default when absent.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SlamReport {
    /// The mode that ran (a depth mode without its depth falls back to its monocular one).
    pub mode: SlamMode,
    pub requested_mode: SlamMode,
    /// Whether the poses are metric (a depth measurement was used).
    pub metric: bool,
    /// The monocular scale the people's smooth motion gives (`slam::scale`), where it gives one;
    /// applied only without `scale_from_floor`.
    #[serde(default)]
    pub scale_from_people: Option<f64>,
    /// The monocular scale the people's floor gives (the keyframes' depths against their floor
    /// seeds, `SlamResult::floor_scale`); applied where there is one.
    #[serde(default)]
    pub scale_from_floor: Option<f64>,
    /// With a depth measurement: the people's floor against the keyframes' depths, and the factor
    /// applied to the translations (`gauge.rs`); absent where there was no floor or the check is
    /// off.
    #[serde(default)]
    pub floor_gauge: Option<gauge::FloorGauge>,
    pub keyframes: Vec<usize>,
    pub edges: usize,
    /// Per frame: the share of static grid pixels with a trusted correspondence.
    pub confidence: Vec<f64>,
    /// Frames whose confidence is low (the app flags them).
    pub low_confidence_frames: Vec<usize>,
    /// Frames that lost the scene: under a tenth of the view matched.
    #[serde(default)]
    pub lost_frames: Vec<usize>,
    #[serde(default)]
    pub depth_field: Option<[f64; ba::FIELD_TERMS]>,
    #[serde(default)]
    pub depth_field_range_pct: Option<[f64; 2]>,
    #[serde(default)]
    pub depth_slope: Option<f64>,
    #[serde(default)]
    pub motion: Option<motion::MotionSummary>,
    #[serde(default)]
    pub translation_held: bool,
    /// Frames whose people mask got a track the frame's own masks miss (`mask_fill`).
    #[serde(default)]
    pub masks_filled_frames: usize,
}

/// Runs SLAM over `frames` frames read by `load`, with the default (Lucas–Kanade) correspondences.
pub fn run(
    k: &Intrinsics,
    frames: usize,
    load: &(dyn Fn(usize) -> Result<FrameInput, ImageError> + Sync),
    params: &SlamParams,
    progress: &Progress,
) -> Result<SlamResult, SlamError> {
    run_with(k, frames, load, params, &LucasKanade::default(), progress)
}

/// Runs SLAM with the given source of correspondences (a learned flow: `learned_flow::OnnxFlow`):
/// the frontend, the backend's proximity edges and global BA, then the non-keyframes (src/slam/
/// passes.rs).
pub fn run_with(
    k: &Intrinsics,
    frames: usize,
    load: &(dyn Fn(usize) -> Result<FrameInput, ImageError> + Sync),
    params: &SlamParams,
    flow: &dyn Correspondence,
    progress: &Progress,
) -> Result<SlamResult, SlamError> {
    params.validate().map_err(SlamError::Input)?;
    if frames == 0 {
        return Err(SlamError::Input("no frames".into()));
    }
    let mut slam = Slam::new(k, load, params, flow);
    let mut front = slam.frontend(frames, progress)?;
    progress.step(
        0.75,
        &format!("global BA over {} keyframes", slam.kfs.len()),
    );
    slam.add_proximity_edges()?;
    progress.check()?;
    slam.global_ba(&front, progress)?;
    let cam_from_world = slam.place_frames(&mut front, progress)?;
    progress.step(1.0, "done");
    Ok(slam.result(&cam_from_world, front))
}

/// The width the pixel thresholds of `SlamParams` are given at (they scale with the image).
pub const REFERENCE_WIDTH_PX: f64 = 512.0;
/// A correspondence with a weight above this is trusted: it counts towards a frame's confidence
/// and the share of the keyframe's view that is kept.
pub const TRUSTED_WEIGHT: f32 = 0.5;
/// Correspondences above this weight measure the parallax that makes keyframes: looser than
/// trusted, so that a view going soft still shows its parallax.
const PARALLAX_WEIGHT: f32 = 0.3;
/// A frame with fewer trusted correspondences than this share of its static grid is lost: it
/// becomes a keyframe, so that tracking restarts from it.
const LOST_CONFIDENCE: f64 = 0.15;
/// A frame with fewer trusted correspondences than this share of its static grid keeps the pose
/// the motion model predicts for it.
const COAST_CONFIDENCE: f64 = 0.02;
/// A keyframe when the trusted share falls below this fraction of what the last keyframe had: half
/// of its view is gone (turning also changes the view without parallax).
const VIEW_KEPT_SHARE: f64 = 0.5;
/// The last keyframe's trusted share is taken as at least this, so that a keyframe made while
/// nearly lost does not make a keyframe of every frame after it.
const MIN_KEYFRAME_CONFIDENCE: f64 = 0.2;

/// The sequence translates (`motion::MotionSummary::sequence`) when at least this share of its
/// windows do: a walk that pauses is still a walk, a tripod bumped once is not.
const MOTION_TRANSLATING_SHARE: f64 = 0.25;

#[cfg(test)]
mod tests;
