//! The simulated priors' knobs (`SimPriorsConfig`, docs/SYNTH.md): the depth prior's kind, its
//! (s*, o*) targets and its structural errors; the bodies' persistent errors and failures; the
//! masks' boundary errors and misses; the camera's focal error.

use serde::{Deserialize, Serialize};

use super::*;

/// What the simulated depth prior is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum DepthPriorKind {
    /// Depth up to s*, o* (ZoeDepth-like, the paper's setting).
    #[default]
    MetricWithBias,
    /// Inverse depth up to a*, b* (Depth Anything, MiDaS): `inverse-relative` in the manifest.
    Disparity,
}

impl DepthPriorKind {
    /// The manifest's `depth_kind`.
    pub fn label(self) -> &'static str {
        match self {
            DepthPriorKind::MetricWithBias => "metric-with-bias",
            DepthPriorKind::Disparity => "inverse-relative",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DepthPriorConfig {
    /// Depth with an affine bias, or disparity (inverse depth up to an affine map).
    pub kind: DepthPriorKind,
    /// Disparity: range of a* (1/D* = a* q + b*), drawn once per sequence.
    pub disparity_scale_range: [f64; 2],
    /// Disparity: range of b*, 1/m (kept below 1 / the farthest true depth).
    pub disparity_offset_range: [f64; 2],
    /// Range of the true scale s* (D* = s* D + o*), drawn once per sequence.
    pub scale_range: [f64; 2],
    /// Range of the true offset o*, metres.
    pub offset_range_m: [f64; 2],
    /// (s*, o*) are redrawn until the prior (affine and warp, before drift and noise) has a REL
    /// in this range on the first, middle and last frames, so that no seed is accidentally easy or hopeless.
    pub target_rel: [f64; 2],
    /// … and a δ1 in this range (the paper's ZoeDepth+ row: REL 0.307, δ1 0.564).
    pub target_delta1: [f64; 2],
    /// Amplitude of the smooth multiplicative warp over the image (0.1 = ±10 %).
    pub warp_amplitude: f64,
    /// Standard deviation of the per-frame random walk of the scale (relative).
    pub drift_per_frame: f64,
    /// Per-pixel relative noise (standard deviation).
    pub noise_rel: f64,
    /// Errors that no affine map removes (per surface, with the viewpoint, bending, bleeding,
    /// far compression, flicker): `depth_errors`, applied to the true depth first.
    pub structure: DepthStructureConfig,
}

impl Default for DepthPriorConfig {
    fn default() -> Self {
        Self {
            kind: DepthPriorKind::MetricWithBias,
            disparity_scale_range: [0.3, 3.0],
            disparity_offset_range: [-0.15, 0.05],
            scale_range: [0.6, 1.6],
            offset_range_m: [-0.5, 0.5],
            target_rel: [0.27, 0.33],
            target_delta1: [0.45, 0.65],
            warp_amplitude: 0.1,
            drift_per_frame: 0.003,
            noise_rel: 0.02,
            structure: DepthStructureConfig::default(),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BodyPriorConfig {
    /// Per-track relative error of the root's distance along its viewing ray: its size is drawn
    /// uniformly in this range, its sign at random.
    pub depth_bias: [f64; 2],
    /// Per-frame relative error of the root's distance along its viewing ray (std).
    pub depth_noise_std: f64,
    /// Per-frame root error across the ray, metres (std).
    pub lateral_noise_m: f64,
    /// Per-joint rotation noise, degrees (std per axis).
    pub joint_noise_deg: f64,
    /// Root orientation noise, degrees (std per axis).
    pub orient_noise_deg: f64,
    /// Per-track shape bias (std per coefficient of the first four betas).
    pub shape_bias_std: f64,
    /// Per-frame shape noise (std per coefficient).
    pub shape_noise_std: f64,
    /// Fraction of visible frames a detector misses.
    pub drop_rate: f64,
    /// A person with fewer visible pixels is not detected.
    pub min_visible_px: usize,
    /// Frame-to-frame correlation of the per-frame errors (root depth and position, orientation,
    /// pose, shape): each follows an AR(1) process x_t = ρ x_{t−1} + √(1 − ρ²) σ ξ_t, so its
    /// stationary spread is the std above. 0 = independent from frame to frame; a real per-frame
    /// HMR's errors persist over many frames (the same crop gives the same mistake), ≈ 0.9 at 30 fps.
    pub temporal_correlation: f64,
    /// Fraction of a person's frames in bursts of gross failure (a flipped orientation, or the root
    /// depth off by `failure_depth`), as a per-frame HMR fails on turned, blurred or occluded people.
    pub failure_rate: f64,
    /// Length range of a failure burst, frames.
    pub failure_frames: [usize; 2],
    /// Relative root depth error during a depth failure (its sign at random per burst).
    pub failure_depth: f64,
}

impl Default for BodyPriorConfig {
    fn default() -> Self {
        Self {
            depth_bias: [0.0, 0.03],
            depth_noise_std: 0.12,
            lateral_noise_m: 0.015,
            joint_noise_deg: 5.5,
            orient_noise_deg: 4.0,
            shape_bias_std: 0.5,
            shape_noise_std: 0.1,
            drop_rate: 0.05,
            min_visible_px: 300,
            temporal_correlation: 0.9,
            failure_rate: 0.02,
            failure_frames: [3, 10],
            failure_depth: 0.3,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MaskPriorConfig {
    /// Largest boundary displacement as a fraction of the square root of the people's mean mask
    /// area (segmentation errors grow with the object): boundaries are dilated or eroded by a
    /// smooth random field.
    pub boundary_frac: f64,
    /// Fraction of (frame, person) masks that are missing.
    pub miss_rate: f64,
}

impl Default for MaskPriorConfig {
    fn default() -> Self {
        Self {
            boundary_frac: 0.022,
            miss_rate: 0.03,
        }
    }
}

/// Whose ids the priors' masks and bodies carry (`synth::identities`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IdentityPriorConfig {
    /// Simulated detections through the people stage's tracker; false: the true person indices.
    pub tracker: bool,
    /// Share of the detections of a person the detector misses at any visibility.
    pub miss_rate: f64,
    /// False detections per person and frame, beside the person and their size (scores 0.1–0.45).
    pub false_positive_rate: f64,
    /// Standard deviation of each box corner's shift, as a fraction of the box's size.
    pub box_jitter: f64,
    /// Standard deviation of the detection score around 0.2 + 0.75 × the visible share of the
    /// person (their mask's size against its median over the clip).
    pub score_noise: f64,
    /// Detections scoring below this are missed.
    pub min_score: f64,
}

impl Default for IdentityPriorConfig {
    fn default() -> Self {
        Self {
            tracker: true,
            miss_rate: 0.05,
            false_positive_rate: 0.02,
            box_jitter: 0.05,
            score_noise: 0.1,
            min_score: 0.15,
        }
    }
}

/// What the sequence says about its camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct CameraPriorConfig {
    /// Relative error of the focal length written into `sequence.json` (0.1: f 10 % too long), as
    /// a user's guess or a phone's metadata gets it wrong; the true intrinsics stay in
    /// `gt/intrinsics.json`.
    pub focal_error: f64,
}

/// Every knob of the simulated priors (`priors/config.json` in the sequence folder).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SimPriorsConfig {
    pub depth: DepthPriorConfig,
    pub bodies: BodyPriorConfig,
    pub masks: MaskPriorConfig,
    pub camera: CameraPriorConfig,
    pub identities: IdentityPriorConfig,
}

impl SimPriorsConfig {
    /// Exact priors: depth is exactly affine in the truth (still with s*, o*), bodies and masks are
    /// the truth. For tests of the stages' exactness.
    pub fn exact() -> Self {
        Self {
            depth: DepthPriorConfig {
                warp_amplitude: 0.0,
                drift_per_frame: 0.0,
                noise_rel: 0.0,
                structure: DepthStructureConfig::none(),
                ..Default::default()
            },
            bodies: BodyPriorConfig {
                depth_bias: [0.0, 0.0],
                depth_noise_std: 0.0,
                lateral_noise_m: 0.0,
                joint_noise_deg: 0.0,
                orient_noise_deg: 0.0,
                shape_bias_std: 0.0,
                shape_noise_std: 0.0,
                drop_rate: 0.0,
                min_visible_px: 1,
                temporal_correlation: 0.0,
                failure_rate: 0.0,
                failure_frames: [3, 10],
                failure_depth: 0.0,
            },
            masks: MaskPriorConfig {
                boundary_frac: 0.0,
                miss_rate: 0.0,
            },
            camera: CameraPriorConfig::default(),
            identities: IdentityPriorConfig {
                tracker: false,
                ..Default::default()
            },
        }
    }

    /// The first milestone's priors (`assets/priors/affine.json`): the depth prior is the truth
    /// under one affine map with a smooth warp, drift and noise (no structural error), the body
    /// errors are independent from frame to frame and never fail, and the priors carry the true
    /// ids. Errors the methods undo exactly: kept to compare with, and for tests of a stage's
    /// mechanics that the harder default priors would blur.
    pub fn affine() -> Self {
        let mut c = Self::default();
        c.depth.target_rel = [0.25, 0.35];
        c.depth.structure = DepthStructureConfig::none();
        c.bodies.temporal_correlation = 0.0;
        c.bodies.failure_rate = 0.0;
        c.identities.tracker = false;
        c
    }
}
