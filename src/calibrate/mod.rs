//! Human-aware depth calibration (paper §3.2.2): finds the world scale s and offset o that make
//! monocular depth agree with the camera-frame body meshes, minimising
//!
//!   E = w_d · E_depth + λ · w_s · E_size,
//!   E_depth = Σ_nt ‖S_nt ⊙ [z(V^c_nt) − z(P^c_nt)]‖² / Σ_nt ‖S_nt‖₀,
//!   E_size  = Σ_nt Σ_{k∈{x,y}} (Δ_k(V^c_nt, S_nt) − Δ_k(P^c_nt, S_nt))² / NT,
//!
//! with P^c_t = Π⁻¹(p, s D_t + o) and S_nt = ρ(V^c_nt) ∩ M_nt, by L-BFGS (argmin, More–Thuente
//! line search; 30 iterations by default as in the paper). `global` mode shares (s, o) over the
//! video (metric-with-bias depth, the paper's setting); `per-frame` mode fits (s_t, o_t) with a
//! temporal smoothness term μ Σ_t ‖(s_t, o_t) − (s_{t−1}, o_{t−1})‖² / (T − 1), for depth that
//! drifts or is only relative; frames with nobody take values through the smoothness term.
//! Observations whose relative depth residual is far off (a body and its depth that disagree) can
//! be dropped as outliers and the problem solved again.
//!
//! Networks that give affine-invariant inverse depth (Depth Anything, MiDaS: `inverse-relative`)
//! are calibrated in disparity space instead: the depth stage hands over D = 1/q̂ with q̂ the
//! disparity normalised to a median of 1, and the map is 1/P = a q̂ + b = a / D + b, the same two
//! energies with P = 1 / (a / D + b) in place of s D + o (a > 0, and a / D + b kept above
//! 1 / (1 km) so that every used pixel stays in front of the camera). An affine map of depth
//! matches a disparity network only to first order around one depth; the map of its own output
//! space matches it at every depth.

pub mod observe;

use argmin::core::{CostFunction, Executor, Gradient, State};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use serde::{Deserialize, Serialize};

pub use observe::{Frames, Observation, ObserveError, Pixel, observe, observe_frames};

use crate::core::{DepthMap, Progress};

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

fn depth_space() -> CalibrationSpace {
    CalibrationSpace::Depth
}

/// The smallest a / D + b of disparity space: 1 / (1 km), so calibrated depth stays finite.
const MIN_INVERSE_DEPTH: f64 = 1e-3;

/// One frame's map of the prior: (s, o) in depth space, (a, b) in disparity space.
#[derive(Clone, Copy, Debug)]
struct Map {
    disparity: bool,
    p: [f64; 2],
}

impl Map {
    fn new(space: CalibrationSpace, p0: f64, p1: f64) -> Self {
        Self {
            disparity: space == CalibrationSpace::Disparity,
            p: [p0, p1],
        }
    }

    /// P(D) and its derivatives in the two parameters.
    fn eval(&self, d: f64) -> (f64, f64, f64) {
        let [p0, p1] = self.p;
        if !self.disparity {
            return (p0 * d + p1, d, 1.0);
        }
        let u = p0 / d + p1;
        if u < MIN_INVERSE_DEPTH {
            return (1.0 / MIN_INVERSE_DEPTH, 0.0, 0.0);
        }
        let f = 1.0 / u;
        (f, -f * f / d, -f * f)
    }

    fn depth(&self, d: f64) -> f64 {
        self.eval(d).0
    }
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

/// E_depth, E_size (both m²) and the weighted total.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Energies {
    pub e_depth: f64,
    pub e_size: f64,
    pub total: f64,
}

/// What the GUI shows per (frame, person).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObservationReport {
    pub frame: usize,
    pub track: u32,
    pub pixels: usize,
    /// RMS of z(V) − D before calibration (s = 1, o = 0), metres.
    pub depth_rms_before_m: f64,
    /// RMS of z(V) − P(D) after (P = s D + o, or 1 / (a / D + b)), metres.
    pub depth_rms_after_m: f64,
    /// √(ΔE_x² + ΔE_y²) after, metres.
    pub size_error_after_m: f64,
    pub outlier: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    pub mode: CalibrationMode,
    /// The map fitted: depth (P = s D + o) or disparity (1/P = a / D + b). Files without it are
    /// depth space.
    #[serde(default = "depth_space")]
    pub space: CalibrationSpace,
    /// s^m and o^m (per-frame mode: their medians); disparity space: a and b (1/m).
    pub scale: f64,
    pub offset_m: f64,
    /// (s_t, o_t) of every frame (constant in global mode); disparity space: (a_t, b_t).
    pub per_frame: Vec<[f64; 2]>,
    pub energies_before: Energies,
    pub energies_after: Energies,
    pub observations: Vec<ObservationReport>,
    pub iterations: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    #[error(
        "no frame has a person whose rendered body overlaps its mask: nothing to calibrate the depth against"
    )]
    NoPeople,
    #[error(transparent)]
    Observe(#[from] ObserveError),
    #[error("{0}")]
    Params(String),
    #[error("the L-BFGS solver failed: {0}")]
    Solver(String),
    #[error("cancelled")]
    Cancelled,
}

struct Problem<'a> {
    obs: Vec<&'a Observation>,
    frames: usize,
    p: &'a CalibrateParams,
    total_px: f64,
    /// Depth or Disparity (never Auto).
    space: CalibrationSpace,
}

impl Problem<'_> {
    fn so(&self, x: &[f64], frame: usize) -> (f64, f64, usize, usize) {
        match self.p.mode {
            CalibrationMode::Global => (x[0], x[1], 0, 1),
            CalibrationMode::PerFrame => {
                (x[frame], x[self.frames + frame], frame, self.frames + frame)
            }
        }
    }

    /// Energies at `x` and the gradient of the total.
    fn eval(&self, x: &[f64]) -> (Energies, Vec<f64>) {
        let mut g = vec![0.0; x.len()];
        let (mut e_depth, mut e_size) = (0.0, 0.0);
        let n_obs = self.obs.len().max(1) as f64;
        let wd = self.p.depth_weight / self.total_px.max(1.0);
        let ws = self.p.lambda * self.p.size_weight / n_obs;
        for o in &self.obs {
            let (s, off, is, io) = self.so(x, o.frame);
            if self.space == CalibrationSpace::Disparity {
                let map = Map::new(self.space, s, off);
                let (ed, es) = disparity_terms(o, &map, self.p, [wd, ws], &mut g, [is, io]);
                e_depth += ed;
                e_size += es;
                continue;
            }
            match self.p.robust {
                RobustLoss::None => {
                    let [n, sd, sdd, sz, szd, szz] = o.sums;
                    e_depth += szz - 2.0 * s * szd - 2.0 * off * sz
                        + s * s * sdd
                        + 2.0 * s * off * sd
                        + off * off * n;
                    g[is] += wd * (-2.0 * szd + 2.0 * s * sdd + 2.0 * off * sd);
                    g[io] += wd * (-2.0 * sz + 2.0 * s * sd + 2.0 * off * n);
                }
                RobustLoss::Huber => {
                    let delta = self.p.huber_delta_m;
                    let w = o.sample_weight();
                    for px in &o.samples {
                        let (z, d) = (px.z(), px.d());
                        let r = z - (s * d + off);
                        let (rho, drho) = if r.abs() <= delta {
                            (r * r, 2.0 * r)
                        } else {
                            (
                                2.0 * delta * r.abs() - delta * delta,
                                2.0 * delta * r.signum(),
                            )
                        };
                        e_depth += w * rho;
                        g[is] += wd * w * drho * -d;
                        g[io] += wd * w * -drho;
                    }
                }
            }
            for k in 0..2 {
                let (mesh, ext, ds, d_o) = match self.p.size_extent {
                    SizeExtent::Minmax => {
                        let (ext, hi, lo) = o.extent(k, s, off);
                        (o.mesh_extent[k], ext, hi[0] - lo[0], hi[1] - lo[1])
                    }
                    SizeExtent::Trimmed => {
                        let (ext, ds, d_o) = o.trimmed_extent(k, s, off);
                        (o.trimmed_mesh_extent(k), ext, ds, d_o)
                    }
                };
                let diff = mesh - ext;
                e_size += diff * diff;
                g[is] += ws * -2.0 * diff * ds;
                g[io] += ws * -2.0 * diff * d_o;
            }
        }
        let e_depth = e_depth / self.total_px.max(1.0);
        let e_size = e_size / n_obs;
        let mut total = self.p.depth_weight * e_depth + self.p.lambda * self.p.size_weight * e_size;
        if self.p.mode == CalibrationMode::PerFrame && self.frames > 1 {
            let mu = self.p.smoothness / (self.frames - 1) as f64;
            for t in 1..self.frames {
                for base in [0, self.frames] {
                    let d = x[base + t] - x[base + t - 1];
                    total += mu * d * d;
                    g[base + t] += 2.0 * mu * d;
                    g[base + t - 1] -= 2.0 * mu * d;
                }
            }
        }
        (
            Energies {
                e_depth,
                e_size,
                total,
            },
            g,
        )
    }
}

/// Squared residual (or Huber) and its derivative in the residual.
fn loss(p: &CalibrateParams, r: f64) -> (f64, f64) {
    let delta = p.huber_delta_m;
    if p.robust == RobustLoss::None || r.abs() <= delta {
        (r * r, 2.0 * r)
    } else {
        (
            2.0 * delta * r.abs() - delta * delta,
            2.0 * delta * r.signum(),
        )
    }
}

/// One observation's unnormalised E_depth and E_size under a map that is not affine (disparity
/// space), with their weighted gradients added to `g` at `ix`: per pixel for E_depth, and for
/// the extents over the trimmed tails (or every pixel for `minmax`).
fn disparity_terms(
    o: &Observation,
    map: &Map,
    p: &CalibrateParams,
    [wd, ws]: [f64; 2],
    g: &mut [f64],
    ix: [usize; 2],
) -> (f64, f64) {
    let mut e_depth = 0.0;
    let w = o.sample_weight();
    for px in &o.samples {
        let (f, f0, f1) = map.eval(px.d());
        let (rho, drho) = loss(p, px.z() - f);
        e_depth += w * rho;
        g[ix[0]] -= wd * w * drho * f0;
        g[ix[1]] -= wd * w * drho * f1;
    }
    let mut e_size = 0.0;
    for k in 0..2 {
        // a_k P over a set of pixels: its mean (trimmed) or its extreme (minmax), with gradient.
        let point = |px: &Pixel| {
            let (f, f0, f1) = map.eval(px.d());
            let a = px.a(k);
            (a * f, a * f0, a * f1)
        };
        let mean = |idx: &[Pixel]| {
            let n = idx.len().max(1) as f64;
            idx.iter().map(point).fold((0.0, 0.0, 0.0), |acc, v| {
                (acc.0 + v.0 / n, acc.1 + v.1 / n, acc.2 + v.2 / n)
            })
        };
        let (mesh, hi, lo) = match p.size_extent {
            SizeExtent::Trimmed => (
                o.trimmed_mesh_extent(k),
                mean(&o.tail_pixels[k][0]),
                mean(&o.tail_pixels[k][1]),
            ),
            SizeExtent::Minmax => {
                // The extremes of a_k P lie where a_k does (P varies little across one person):
                // the tails hold them, with the sample for the rare exception.
                let pts: Vec<(f64, f64, f64)> = o
                    .samples
                    .iter()
                    .chain(o.tail_pixels[k].iter().flatten())
                    .map(point)
                    .collect();
                let pick = |better: fn(f64, f64) -> bool| {
                    pts.iter()
                        .copied()
                        .reduce(|a, b| if better(b.0, a.0) { b } else { a })
                };
                let hi = pick(|a, b| a > b).unwrap_or_default();
                let lo = pick(|a, b| a < b).unwrap_or_default();
                (o.mesh_extent[k], hi, lo)
            }
        };
        let diff = mesh - (hi.0 - lo.0);
        e_size += diff * diff;
        g[ix[0]] += ws * -2.0 * diff * (hi.1 - lo.1);
        g[ix[1]] += ws * -2.0 * diff * (hi.2 - lo.2);
    }
    (e_depth, e_size)
}

/// Disparity space's starting point: (a, b) of 1/z(V) ≈ a / D + b by least squares weighted by
/// z(V)⁴ (a disparity error δ is a depth error z² δ), a > 0 kept.
fn closed_form_disparity(obs: &[&Observation]) -> (f64, f64) {
    let (mut sw, mut sx, mut sxx, mut sy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for o in obs {
        let ws = o.sample_weight();
        for px in &o.samples {
            let (z, d) = (px.z(), px.d());
            if !(z > 0.0 && d > 0.0) {
                continue;
            }
            let (w, x, y) = (ws * z.powi(4), 1.0 / d, 1.0 / z);
            sw += w;
            sx += w * x;
            sxx += w * x * x;
            sy += w * y;
            sxy += w * x * y;
        }
    }
    let det = sw * sxx - sx * sx;
    if det.abs() > 1e-12 * sw * sxx.max(1e-12) {
        let a = (sw * sxy - sx * sy) / det;
        let b = (sy - a * sx) / sw;
        if a > 0.0 {
            return (a, b);
        }
    }
    // Degenerate (one depth) or inverted: the scale alone.
    (
        if sxx > 0.0 {
            (sxy / sxx).max(1e-6)
        } else {
            1.0
        },
        0.0,
    )
}

/// The least-squares (s, o) of E_depth alone, from the sufficient statistics: the starting point.
fn closed_form(obs: &[&Observation]) -> (f64, f64) {
    let mut t = [0.0; 6];
    for o in obs {
        for (a, b) in t.iter_mut().zip(o.sums) {
            *a += b;
        }
    }
    let [n, sd, sdd, sz, szd, _] = t;
    let det = n * sdd - sd * sd;
    if det.abs() < 1e-12 * n * n.max(1.0) {
        return (1.0, if n > 0.0 { (sz - sd) / n } else { 0.0 });
    }
    let s = (n * szd - sd * sz) / det;
    (s, (sz - s * sd) / n)
}

fn solve(problem: &Problem<'_>, x0: Vec<f64>) -> Result<(Vec<f64>, u64), CalibrateError> {
    let solver = LBFGS::new(MoreThuenteLineSearch::new(), 7);
    let res = Executor::new(ProblemRef(problem), solver)
        .configure(|s| s.param(x0.clone()).max_iters(problem.p.iterations as u64))
        .run()
        .map_err(|e| CalibrateError::Solver(e.to_string()))?;
    let state = res.state();
    let best = state.get_best_param().cloned().unwrap_or(x0);
    Ok((best, state.get_iter()))
}

/// argmin takes its problem by value; the caller keeps the problem, so argmin gets a borrow.
struct ProblemRef<'a, 'b>(&'a Problem<'b>);

impl CostFunction for ProblemRef<'_, '_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, x: &Self::Param) -> Result<f64, argmin::core::Error> {
        Ok(self.0.eval(x).0.total)
    }
}

impl Gradient for ProblemRef<'_, '_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, x: &Self::Param) -> Result<Vec<f64>, argmin::core::Error> {
        Ok(self.0.eval(x).1)
    }
}

/// Mean |z(V) − P(D)| / z(V) over an observation's pixels.
fn relative_residual(o: &Observation, map: &Map) -> f64 {
    o.samples
        .iter()
        .map(|px| (px.z() - map.depth(px.d())).abs() / px.z().max(1e-6))
        .sum::<f64>()
        / o.samples.len().max(1) as f64
}

fn rms(o: &Observation, map: &Map) -> f64 {
    (o.samples
        .iter()
        .map(|px| (px.z() - map.depth(px.d())).powi(2))
        .sum::<f64>()
        / o.samples.len().max(1) as f64)
        .sqrt()
}

/// Solves for the calibration of `frames` frames from the gathered observations (`params.space`
/// `auto` is depth space here: the caller decides it from the prior's kind with
/// [`CalibrationSpace::for_prior`]).
pub fn calibrate(
    observations: &[Observation],
    frames: usize,
    params: &CalibrateParams,
    progress: &Progress,
) -> Result<Calibration, CalibrateError> {
    params.validate().map_err(CalibrateError::Params)?;
    if observations.is_empty() || frames == 0 {
        return Err(CalibrateError::NoPeople);
    }
    let space = match params.space {
        CalibrationSpace::Disparity => CalibrationSpace::Disparity,
        _ => CalibrationSpace::Depth,
    };
    let mut active: Vec<bool> = vec![true; observations.len()];
    let make = |active: &[bool]| -> Problem<'_> {
        let obs: Vec<&Observation> = observations
            .iter()
            .zip(active)
            .filter(|(_, a)| **a)
            .map(|(o, _)| o)
            .collect();
        let total_px = obs.iter().map(|o| o.pixels() as f64).sum();
        Problem {
            obs,
            frames,
            p: params,
            total_px,
            space,
        }
    };
    let expand = |s: f64, o: f64| match params.mode {
        CalibrationMode::Global => vec![s, o],
        CalibrationMode::PerFrame => [vec![s; frames], vec![o; frames]].concat(),
    };
    let mut iterations = 0;
    let mut x = Vec::new();
    for round in 0..2 {
        progress.check().map_err(|_| CalibrateError::Cancelled)?;
        let problem = make(&active);
        let (s0, o0) = match space {
            CalibrationSpace::Disparity => closed_form_disparity(&problem.obs),
            _ => closed_form(&problem.obs),
        };
        let (sol, it) = solve(&problem, expand(s0, o0))?;
        iterations += it;
        x = sol;
        progress.step(0.5 + 0.25 * round as f64, "L-BFGS");
        if round == 1 || params.outlier_mads <= 0.0 || observations.len() < 4 {
            break;
        }
        // Drop observations whose body and depth disagree far more than the rest, then re-solve.
        let res: Vec<f64> = observations
            .iter()
            .map(|o| {
                let (s, off, _, _) = problem.so(&x, o.frame);
                relative_residual(o, &Map::new(space, s, off))
            })
            .collect();
        let mut sorted = res.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        let mut dev: Vec<f64> = res.iter().map(|r| (r - median).abs()).collect();
        dev.sort_by(f64::total_cmp);
        let mad = 1.4826 * dev[dev.len() / 2];
        let next: Vec<bool> = res
            .iter()
            .map(|r| mad <= 1e-12 || *r <= median + params.outlier_mads * mad)
            .collect();
        if next == active || next.iter().filter(|a| **a).count() < 2 {
            break;
        }
        active = next;
    }
    let problem = make(&active);
    let (energies_after, _) = problem.eval(&x);
    let (energies_before, _) = problem.eval(&expand(1.0, 0.0));
    let per_frame: Vec<[f64; 2]> = (0..frames)
        .map(|t| {
            let (s, o, _, _) = problem.so(&x, t);
            [s, o]
        })
        .collect();
    let median = |k: usize| {
        let mut v: Vec<f64> = per_frame.iter().map(|p| p[k]).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let observations = observations
        .iter()
        .zip(&active)
        .map(|(o, &a)| {
            let [s, off] = per_frame[o.frame.min(frames - 1)];
            let map = Map::new(space, s, off);
            let size = match space {
                CalibrationSpace::Disparity => {
                    // Zero weights: only the energies, no gradient.
                    disparity_terms(o, &map, params, [0.0, 0.0], &mut [0.0; 2], [0, 1]).1
                }
                _ => affine_size_error(o, params.size_extent, s, off),
            }
            .sqrt();
            ObservationReport {
                frame: o.frame,
                track: o.track,
                pixels: o.pixels(),
                depth_rms_before_m: rms(o, &Map::new(space, 1.0, 0.0)),
                depth_rms_after_m: rms(o, &map),
                size_error_after_m: size,
                outlier: !a,
            }
        })
        .collect();
    progress.step(1.0, "done");
    Ok(Calibration {
        mode: params.mode,
        space,
        scale: median(0),
        offset_m: median(1),
        per_frame,
        energies_before,
        energies_after,
        observations,
        iterations,
    })
}

/// Σ_k (Δ_k(V) − Δ_k(P))² of an affine map, as E_size measures it.
fn affine_size_error(o: &Observation, extent: SizeExtent, s: f64, off: f64) -> f64 {
    (0..2)
        .map(|k| match extent {
            SizeExtent::Minmax => (o.mesh_extent[k] - o.extent(k, s, off).0).powi(2),
            SizeExtent::Trimmed => {
                (o.trimmed_mesh_extent(k) - o.trimmed_extent(k, s, off).0).powi(2)
            }
        })
        .sum()
}

/// Calibrated metric depth D^m, read back: the depth stage's D through the fitted map. The
/// calibrate stage stores only the map (`calibration.json`): the maps it gives back are exact, and
/// storing them would double the reconstruction folder.
pub struct CalibratedDepth {
    calibration: Calibration,
    prior_dir: std::path::PathBuf,
}

impl CalibratedDepth {
    /// The calibrated depth of the reconstruction at `root`; `None` where the calibrate stage has
    /// not calibrated (it has not run, or there was no depth prior).
    pub fn open(root: &std::path::Path) -> Result<Option<Self>, crate::io::folders::FolderError> {
        use crate::io::folders;
        let path = folders::calibration_path(root);
        if !path.is_file() {
            return Ok(None);
        }
        Ok(Some(Self {
            calibration: folders::read_json(&path)?,
            prior_dir: folders::prior_depth_dir(root),
        }))
    }

    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    /// D^m of frame `frame`.
    pub fn frame(&self, frame: usize) -> Result<DepthMap, crate::io::images::ImageError> {
        calibrated_frame(&self.prior_dir, &self.calibration, frame)
    }
}

/// D^m of frame `frame`: the prior in `prior_dir` (`io::folders::prior_depth_dir`) through
/// `calibration`, for callers that hold the calibration already (the app).
pub fn calibrated_frame(
    prior_dir: &std::path::Path,
    calibration: &Calibration,
    frame: usize,
) -> Result<DepthMap, crate::io::images::ImageError> {
    let prior =
        crate::io::images::read_depth(&crate::io::folders::depth_frame_path(prior_dir, frame))?;
    Ok(apply(calibration, frame, &prior))
}

/// D^m_t = s_t D_t + o_t, or 1 / (a_t / D_t + b_t) in disparity space (NaN stays NaN; calibrated
/// depth is kept positive).
pub fn apply(cal: &Calibration, frame: usize, depth: &DepthMap) -> DepthMap {
    let [s, o] = cal
        .per_frame
        .get(frame)
        .copied()
        .unwrap_or([cal.scale, cal.offset_m]);
    let map = Map::new(cal.space, s, o);
    depth.map(|d| {
        // Disparity space has no depth for D ≤ 0 (a / D diverges); depth space maps any D.
        if d.is_finite() && (*d > 0.0 || !map.disparity) {
            (map.depth(*d as f64) as f32).max(1e-3)
        } else {
            f32::NAN
        }
    })
}
