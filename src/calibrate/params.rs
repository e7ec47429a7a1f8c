//! The calibration's parameters (`[calibrate]`, docs/CONFIG.md): λ and the energies' weights, the
//! mode (one (s, o) for the video, or per frame with smoothness), the space (depth or disparity),
//! the size extents, the robust loss and the outlier rounds.

use serde::{Deserialize, Serialize};

/// How the extents Δ_x, Δ_y of E_size are measured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SizeExtent {
    /// max − min over S, literally as in the paper: decided by the two outermost pixels.
    Minmax,
    /// The mean over the outermost 2 % of S at each end, minus the other end's: the same extent,
    /// without letting one mislabelled boundary pixel decide it.
    #[default]
    Trimmed,
}

/// One (s, o) for the video, or one per frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum CalibrationMode {
    #[default]
    Global,
    PerFrame,
}

/// Which map of the prior D the calibration fits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum CalibrationSpace {
    /// Disparity space for inverse-relative depth priors, depth space for the others.
    #[default]
    Auto,
    /// P = s D + o: the paper's (metric-with-bias and relative depth).
    Depth,
    /// 1/P = a / D + b: for priors that are affine-invariant inverse depth.
    Disparity,
}

impl CalibrationSpace {
    /// `Auto` decided by the prior's kind (`inverse-relative` is disparity).
    pub fn for_prior(self, depth_kind: &str) -> Self {
        match self {
            CalibrationSpace::Auto if depth_kind == "inverse-relative" => Self::Disparity,
            CalibrationSpace::Auto => Self::Depth,
            s => s,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            CalibrationSpace::Auto => "auto",
            CalibrationSpace::Depth => "depth",
            CalibrationSpace::Disparity => "disparity",
        }
    }
}

pub(super) fn depth_space() -> CalibrationSpace {
    CalibrationSpace::Depth
}

/// How depth residuals are penalised.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum RobustLoss {
    /// Squared residuals, as in the paper.
    #[default]
    None,
    /// Huber loss with `huber_delta_m`.
    Huber,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrateParams {
    /// λ: weight of E_size against E_depth (paper default 1).
    pub lambda: f64,
    /// Weight of E_depth.
    pub depth_weight: f64,
    /// Weight of E_size (multiplies λ).
    pub size_weight: f64,
    /// L-BFGS iterations (paper: 30).
    pub iterations: u32,
    pub mode: CalibrationMode,
    /// μ: temporal smoothness of (s_t, o_t) in per-frame mode.
    pub smoothness: f64,
    pub robust: RobustLoss,
    pub size_extent: SizeExtent,
    /// Huber threshold on depth residuals, metres.
    pub huber_delta_m: f64,
    /// Pixels of S whose prior depth differs from the person's median by more than this fraction
    /// are dropped before solving (depth edges: mask or mesh spilling onto the background); 0 keeps all.
    pub edge_reject: f64,
    /// Observations whose relative depth residual exceeds the median by this many MADs are
    /// dropped and the problem solved again; 0 keeps every observation.
    pub outlier_mads: f64,
    /// Depth space (s, o), disparity space (a, b), or auto: disparity for inverse-relative priors.
    pub space: CalibrationSpace,
    /// Weight of E_floor, the prior's floor pixels against the people's floor (floor.rs); 0
    /// fits the people alone, as the paper does.
    pub floor_weight: f64,
}

impl Default for CalibrateParams {
    fn default() -> Self {
        Self {
            lambda: 1.0,
            depth_weight: 1.0,
            size_weight: 1.0,
            iterations: 30,
            mode: CalibrationMode::Global,
            smoothness: 1.0,
            robust: RobustLoss::None,
            size_extent: SizeExtent::Trimmed,
            huber_delta_m: 0.3,
            edge_reject: 0.25,
            outlier_mads: 3.0,
            space: CalibrationSpace::Auto,
            floor_weight: 4.0,
        }
    }
}

impl CalibrateParams {
    /// The first value out of range, named by its key.
    pub fn validate(&self) -> Result<(), String> {
        for (k, v) in [
            ("lambda", self.lambda),
            ("depth_weight", self.depth_weight),
            ("size_weight", self.size_weight),
            ("smoothness", self.smoothness),
            ("outlier_mads", self.outlier_mads),
            ("edge_reject", self.edge_reject),
            ("floor_weight", self.floor_weight),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("calibrate.{k} = {v}: must be a finite number ≥ 0"));
            }
        }
        if !(self.huber_delta_m.is_finite() && self.huber_delta_m > 0.0) {
            return Err(format!(
                "calibrate.huber_delta_m = {}: must be > 0",
                self.huber_delta_m
            ));
        }
        if self.iterations == 0 || self.iterations > 10_000 {
            return Err(format!(
                "calibrate.iterations = {}: must be in 1..=10000",
                self.iterations
            ));
        }
        if self.depth_weight == 0.0 && self.lambda * self.size_weight == 0.0 {
            return Err(
                "calibrate: depth_weight and lambda · size_weight are both 0: nothing to minimise"
                    .into(),
            );
        }
        Ok(())
    }
}
