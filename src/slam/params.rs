//! The SLAM's parameters (`[slam]`, docs/CONFIG.md): the paper's Table 3 modes, the frontend's
//! and BA's settings, the depth measurement's corrections, the motion classes' thresholds.

use serde::{Deserialize, Serialize};

/// The paper's Table 3 rows: which inputs the SLAM uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SlamMode {
    /// Frames only (DROID-SLAM's monocular mode): up to scale, people included.
    Rgb,
    /// Frames, human pixels removed from the weights.
    RgbMask,
    /// Frames and the raw depth prior as the depth measurement.
    RgbDepth,
    /// Raw depth prior and human masks.
    RgbDepthMask,
    /// Calibrated depth D^m and human masks: the paper's human-aware metric SLAM (the default).
    RgbCalibratedMask,
}

impl SlamMode {
    pub const ALL: [SlamMode; 5] = [
        SlamMode::Rgb,
        SlamMode::RgbMask,
        SlamMode::RgbDepth,
        SlamMode::RgbDepthMask,
        SlamMode::RgbCalibratedMask,
    ];

    pub fn name(self) -> &'static str {
        match self {
            SlamMode::Rgb => "rgb",
            SlamMode::RgbMask => "rgb-mask",
            SlamMode::RgbDepth => "rgb-depth",
            SlamMode::RgbDepthMask => "rgb-depth-mask",
            SlamMode::RgbCalibratedMask => "rgb-calibrated-mask",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == s)
    }

    pub fn uses_masks(self) -> bool {
        matches!(
            self,
            SlamMode::RgbMask | SlamMode::RgbDepthMask | SlamMode::RgbCalibratedMask
        )
    }

    /// Which depth feeds the measurement term.
    pub fn depth(self) -> DepthInput {
        match self {
            SlamMode::Rgb | SlamMode::RgbMask => DepthInput::None,
            SlamMode::RgbDepth | SlamMode::RgbDepthMask => DepthInput::Prior,
            SlamMode::RgbCalibratedMask => DepthInput::Calibrated,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DepthInput {
    None,
    /// The depth stage's output as it is.
    Prior,
    /// The calibrate stage's D^m.
    Calibrated,
}

/// SLAM parameters (`[slam]` in the config; docs/CONFIG.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlamParams {
    pub mode: SlamMode,
    /// A new keyframe when the mean parallax (flow not explained by rotation) from the last one
    /// exceeds this (pixels at 512 px width), or half of its view is gone.
    pub keyframe_flow_px: f64,
    /// Keyframes in the frontend's local BA.
    pub window: usize,
    /// Edges from a new keyframe to this many previous ones.
    pub neighbours: usize,
    /// Extra edges in the global pass between keyframes whose induced mean flow is below this
    /// (pixels at 512 px width).
    pub proximity_flow_px: f64,
    /// Most such extra edges per keyframe.
    pub proximity_edges: usize,
    pub local_iterations: usize,
    pub global_iterations: usize,
    /// α: weight of the depth measurement (pixels per 1/m of inverse depth).
    pub depth_weight: f64,
    /// Huber threshold of reprojection residuals (pixels).
    pub huber_px: f64,
    /// The BA grid's cell size (8: DROID-SLAM's 1/8 resolution).
    pub grid_stride: u32,
    /// Where the correspondences come from.
    pub flow: FlowBackend,
    /// After the global BA, re-fit the depth measurement to the BA's depths and re-run the global
    /// BA, this many rounds (depth modes only).
    pub depth_refit: DepthRefit,
    pub depth_refit_rounds: usize,
    /// Solve a scale of each keyframe's depth measurement jointly in the frontend's local BAs
    /// (keyframe 0's is the metric anchor, the world re-centred on their mean afterwards): the
    /// flow between neighbouring keyframes, not the depth network's frame-to-frame flicker, decides
    /// their relative scales. The global BA holds them.
    pub keyframe_scale: bool,
    /// Solve one smooth image-space field of the depth measurement jointly in the BA, shared by all
    /// keyframes (a depth network's bias that depends on where in the image a pixel is): a cubic
    /// in the image coordinates, its scale left to the keyframes' scales.
    pub depth_field: bool,
    /// Whether the BA solves the depth measurement's slope about the people's depth (m + κ(m − q)
    /// in inverse depth, q the keyframe's people, κ shared by all keyframes): the metric scale is
    /// then the measurement's at the people, not on the scene.
    pub depth_slope: DepthSlope,
    /// `flow = "onnx"`: path of the flow network's .onnx file (contract in docs/MODELS.md).
    pub flow_model: String,
    /// Frames per window of the motion classification (`motion::classify`).
    pub motion_window: usize,
    /// A window whose parallax after the best pure rotation stays below this (pixels at 512 px
    /// width) does not translate: its motion shows no depth.
    pub motion_parallax_px: f64,
    /// A window whose median flow stays below this (pixels at 512 px width) does not move.
    pub motion_static_px: f64,
    /// What a monocular SLAM does when the sequence does not translate.
    pub static_motion: StaticMotion,
    /// A monocular SLAM starts its first keyframe's depths on the floor the people stand on in
    /// that frame (`humans::ground`), and each later keyframe's on the last keyframe's depths
    /// warped into it, with the floor where the warp leaves none (`seed.rs`; docs/SLAM.md).
    pub floor_seed: bool,
    /// A monocular SLAM makes a keyframe at least every this many frames, whatever the parallax
    /// (0: no limit). Walking towards where the camera looks shows little parallax while the view
    /// changes all the same; tracking against a keyframe seen long ago then decays.
    pub keyframe_max_gap: usize,
    /// With a depth measurement, the keyframes' depths are checked against the people's floor and
    /// the translations scaled towards it where the two disagree by more than the people's own
    /// error (`gauge.rs`; docs/SLAM.md).
    pub floor_gauge: bool,
    /// The people's floor's own scale error (log scale, ~ relative): statures and depths of a
    /// per-frame body fit, averaged over a clip. A disagreement within it changes nothing.
    pub floor_gauge_people_error: f64,
    /// A track missing from a frame's masks but seen within this many seconds of it is masked
    /// there too, for the SLAM only (`mask_fill`): a detector's short misses and a tracker's
    /// unconfirmed frames otherwise leave whole people in the static grid. 0 = the masks as they are.
    pub mask_fill_s: f64,
    /// A keyframe whose edges see almost none of the scene (under 5 % of the grid) is held in the
    /// BAs to the constant-velocity motion of the keyframes around it (`ba::motion_prior`).
    pub motion_prior: bool,
}

/// When the BA solves the depth measurement's slope about the people's depth
/// (`SlamParams::depth_slope`, docs/SLAM.md).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DepthSlope {
    /// Where the measurement is calibrated in disparity space (1/P = a / D + b), decided by the
    /// SLAM stage: the people fix a disparity's unknown shift b only at their own depths, and the
    /// scene nearer and farther is extrapolated, so the measurement is right at the people and off
    /// in slope about them (#21's diagnosis, orbit and selfie: scene 10–11 % off, people 2–4 %).
    /// A depth-space calibration's offset is small beside the depths and its scene is the better
    /// gauge (the people's own error, 2–5 %, is then the larger). Without that knowledge: never.
    Auto,
    Always,
    Never,
}

impl DepthSlope {
    /// Whether the slope is solved, `Auto` resolved by whether the measurement was calibrated in
    /// disparity space.
    pub fn solved(self, disparity_calibrated: bool) -> bool {
        match self {
            DepthSlope::Auto => disparity_calibrated,
            DepthSlope::Always => true,
            DepthSlope::Never => false,
        }
    }
}

/// The monocular SLAM on a sequence that only turns or stands still (`SlamParams::static_motion`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StaticMotion {
    /// The rotations kept, the camera's position held at the origin, and no depths from flow: the
    /// BA's translation and depths are then fitted to noise.
    Hold,
    /// The BA's estimate kept as it is.
    Estimate,
}

/// How the depth measurement is re-fitted after the global BA (`refit_depth_measurement`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DepthRefit {
    None,
    /// One scale per keyframe.
    Scale,
    /// One scale per keyframe and one image-space field shared by all.
    Field,
}

/// The source of the correspondence targets p*_ij.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FlowBackend {
    /// Pyramidal inverse-compositional Lucas–Kanade (`flow::LucasKanade`), seeded by the poses.
    LucasKanade,
    /// A learned flow network run with ONNX Runtime (`learned_flow::OnnxFlow`).
    Onnx,
}

impl Default for SlamParams {
    fn default() -> Self {
        Self {
            mode: SlamMode::RgbCalibratedMask,
            keyframe_flow_px: 20.0,
            window: 7,
            neighbours: 3,
            proximity_flow_px: 40.0,
            proximity_edges: 3,
            local_iterations: 4,
            global_iterations: 8,
            depth_weight: 30.0,
            huber_px: 2.0,
            grid_stride: 8,
            flow: FlowBackend::LucasKanade,
            flow_model: String::new(),
            depth_refit: DepthRefit::Field,
            depth_refit_rounds: 4,
            keyframe_scale: true,
            depth_field: true,
            depth_slope: DepthSlope::Auto,
            motion_window: 30,
            motion_parallax_px: 2.0,
            motion_static_px: 1.0,
            static_motion: StaticMotion::Hold,
            floor_seed: true,
            keyframe_max_gap: 15,
            floor_gauge: true,
            floor_gauge_people_error: 0.04,
            mask_fill_s: 0.2,
            motion_prior: true,
        }
    }
}

impl SlamParams {
    /// Keyframes start on the people's floor and on the last keyframe's depths (`seed.rs`): a
    /// monocular mode with `floor_seed`.
    pub fn floor_seeded(&self) -> bool {
        self.mode.depth() == DepthInput::None && self.floor_seed
    }

    pub fn validate(&self) -> Result<(), String> {
        let pos = |v: f64, k: &str| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("slam.{k} = {v} must be a positive number"))
            }
        };
        pos(self.keyframe_flow_px, "keyframe_flow_px")?;
        pos(self.proximity_flow_px, "proximity_flow_px")?;
        pos(self.huber_px, "huber_px")?;
        pos(self.motion_parallax_px, "motion_parallax_px")?;
        pos(self.motion_static_px, "motion_static_px")?;
        if self.motion_window < 2 {
            return Err(format!(
                "slam.motion_window = {} must be at least 2",
                self.motion_window
            ));
        }
        let nonneg = |v: f64, k: &str| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(format!("slam.{k} = {v} must be 0 or positive"))
            }
        };
        nonneg(self.depth_weight, "depth_weight")?;
        nonneg(self.floor_gauge_people_error, "floor_gauge_people_error")?;
        nonneg(self.mask_fill_s, "mask_fill_s")?;
        if self.mask_fill_s > 2.0 {
            return Err(format!(
                "slam.mask_fill_s = {} must be at most 2 seconds (a longer gap is not a missed detection)",
                self.mask_fill_s
            ));
        }
        if self.window < 2 {
            return Err(format!("slam.window = {} must be at least 2", self.window));
        }
        if self.depth_refit_rounds > 20 {
            return Err(format!(
                "slam.depth_refit_rounds = {} must be at most 20",
                self.depth_refit_rounds
            ));
        }
        if self.flow == FlowBackend::Onnx && self.flow_model.is_empty() {
            return Err("slam.flow = \"onnx\" needs slam.flow_model, the path of the flow network's .onnx file".into());
        }
        if self.neighbours == 0 {
            return Err("slam.neighbours must be at least 1".into());
        }
        if !(4..=32).contains(&self.grid_stride) {
            return Err(format!(
                "slam.grid_stride = {} must be within 4..=32",
                self.grid_stride
            ));
        }
        Ok(())
    }
}
