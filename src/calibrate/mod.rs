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
//! be dropped as outliers and the problem solved again. Then, with `floor_weight` > 0, the
//! people's floor adds a third term, E_floor (floor.rs): the prior's floor pixels held to the plane
//! the camera-frame bodies stand on, so that the map fits the scene's largest surface and not only
//! the people, whose own depth errors a monocular network does not share with the scene.
//!
//! Networks that give affine-invariant inverse depth (Depth Anything, MiDaS: `inverse-relative`)
//! are calibrated in disparity space instead: the depth stage hands over D = 1/q̂ with q̂ the
//! disparity normalised to a median of 1, and the map is 1/P = a q̂ + b = a / D + b, the same two
//! energies with P = 1 / (a / D + b) in place of s D + o (a > 0, and a / D + b kept above
//! 1 / (1 km) so that every used pixel stays in front of the camera). An affine map of depth
//! matches a disparity network only to first order around one depth; the map of its own output
//! space matches it at every depth.

mod energy;
pub mod floor;
pub mod observe;
mod params;

use serde::{Deserialize, Serialize};

use energy::{
    Map, Problem, closed_form, closed_form_disparity, disparity_terms, relative_residual, rms,
    solve,
};
pub use floor::{FloorFrame, FloorReport, observe_floor};
pub use observe::{Frames, Observation, ObserveError, Pixel, observe, observe_frames};
use params::depth_space;
pub use params::{CalibrateParams, CalibrationMode, CalibrationSpace, RobustLoss, SizeExtent};

use crate::core::{DepthMap, Progress};

/// E_depth, E_size, E_floor (all m²; E_floor 0 without the people's floor) and the weighted
/// total.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Energies {
    pub e_depth: f64,
    pub e_size: f64,
    #[serde(default)]
    pub e_floor: f64,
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
    /// The people's floor term (E_floor), where it had enough floor pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub floor: Option<FloorReport>,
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

/// Solves for the calibration of `frames` frames from the gathered observations (`params.space`
/// `auto` is depth space here: the caller decides it from the prior's kind with
/// [`CalibrationSpace::for_prior`]).
pub fn calibrate(
    observations: &[Observation],
    frames: usize,
    params: &CalibrateParams,
    progress: &Progress,
) -> Result<Calibration, CalibrateError> {
    calibrate_with_floor(observations, &[], frames, params, progress)
}

/// [`calibrate`] with the people's floor (`floor`'s candidates, `observe_floor`) as the third
/// term E_floor, weighted by `params.floor_weight`: the people alone fit first, as the paper
/// does, then the floor's pixels are found under that map and the problem solved with them
/// (twice, the floor found again under the new map).
pub fn calibrate_with_floor(
    observations: &[Observation],
    floor: &[FloorFrame],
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
    let fit = Fit {
        observations,
        floor,
        frames,
        params,
        space,
    };
    let mut active: Vec<bool> = vec![true; observations.len()];
    let mut iterations = 0;
    let mut x = Vec::new();
    for round in 0..2 {
        progress.check().map_err(|_| CalibrateError::Cancelled)?;
        let problem = fit.problem(&active, None);
        let (s0, o0) = match space {
            CalibrationSpace::Disparity => closed_form_disparity(&problem.obs),
            _ => closed_form(&problem.obs),
        };
        let (sol, it) = solve(&problem, fit.expand(s0, o0))?;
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
        let next = within_mads(&res, params.outlier_mads);
        if next == active || next.iter().filter(|a| **a).count() < 2 {
            break;
        }
        active = next;
    }
    let (kept, report) = fit.floor_rounds(&active, &mut x, &mut iterations)?;
    let mut calibration = fit.result(&active, kept.as_deref(), &x, iterations);
    calibration.floor = report;
    progress.step(1.0, "done");
    Ok(calibration)
}

/// Solves with the floor found under the map before each (floor.rs).
const FLOOR_ROUNDS: usize = 2;

/// One calibration problem: the observations, the sequence's length, the parameters and the map's
/// space (depth or disparity).
struct Fit<'a> {
    observations: &'a [Observation],
    floor: &'a [FloorFrame],
    frames: usize,
    params: &'a CalibrateParams,
    space: CalibrationSpace,
}

impl<'a> Fit<'a> {
    /// The energy over the `active` observations and the `kept` floor pixels (none: no E_floor).
    fn problem(&self, active: &[bool], kept: Option<&[Vec<bool>]>) -> Problem<'a> {
        let obs: Vec<&Observation> = self
            .observations
            .iter()
            .zip(active)
            .filter(|(_, a)| **a)
            .map(|(o, _)| o)
            .collect();
        let total_px = obs.iter().map(|o| o.pixels() as f64).sum();
        let (n, zz) = obs
            .iter()
            .fold((0.0, 0.0), |(n, zz), o| (n + o.sums[0], zz + o.sums[5]));
        let floor = kept
            .map(|kept| {
                self.floor
                    .iter()
                    .zip(kept)
                    .flat_map(|(f, k)| {
                        f.samples
                            .iter()
                            .zip(k)
                            .filter(|(_, k)| **k)
                            .map(|(px, _)| (f.frame, *px))
                    })
                    .collect()
            })
            .unwrap_or_default();
        Problem {
            obs,
            frames: self.frames,
            p: self.params,
            total_px,
            space: self.space,
            floor,
            floor_scale: if n > 0.0 { zz / n } else { 1.0 },
        }
    }

    /// The map of frame `frame` in the solution `x`.
    fn map_at(&self, x: &[f64], frame: usize) -> Map {
        let (s, o) = match self.params.mode {
            CalibrationMode::Global => (x[0], x[1]),
            CalibrationMode::PerFrame => {
                let t = frame.min(self.frames - 1);
                (x[t], x[self.frames + t])
            }
        };
        Map::new(self.space, s, o)
    }

    /// E_floor's rounds after the people's fit (`x` on entry): the floor found under the map,
    /// solved with, and found again; the people's map back where that reversed the depth order.
    /// The kept pixels of the last solve (`None`: no E_floor in the result) and the term's
    /// report (`None` where the term is off or too few floor pixels agree).
    #[allow(clippy::type_complexity)]
    fn floor_rounds(
        &self,
        active: &[bool],
        x: &mut Vec<f64>,
        iterations: &mut u64,
    ) -> Result<(Option<Vec<Vec<bool>>>, Option<FloorReport>), CalibrateError> {
        if self.params.floor_weight <= 0.0 || self.floor.is_empty() {
            return Ok((None, None));
        }
        let select = |x: &[f64]| floor::select(self.floor, |t, d| self.map_at(x, t).depth(d));
        let Some((mut kept, ratio_before)) = select(x) else {
            return Ok((None, None));
        };
        let people = x.clone();
        for round in 0..FLOOR_ROUNDS {
            let (sol, it) = solve(&self.problem(active, Some(&kept)), x.clone())?;
            *iterations += it;
            *x = sol;
            if round + 1 < FLOOR_ROUNDS {
                match select(x) {
                    Some((k, _)) => kept = k,
                    None => break,
                }
            }
        }
        let applied = (0..self.frames).all(|t| self.map_at(x, t).p[0] > 0.0);
        if !applied {
            *x = people;
        }
        let ratios: Vec<f64> = self
            .floor
            .iter()
            .zip(&kept)
            .flat_map(|(f, k)| {
                let map = self.map_at(x, f.frame);
                f.samples
                    .iter()
                    .zip(k)
                    .filter(|(_, k)| **k)
                    .map(move |(px, _)| px.z() / map.depth(px.d()))
            })
            .collect();
        let kept_px = ratios.len();
        let report = crate::core::median(ratios).map(|ratio_after| FloorReport {
            frames: self.floor.len(),
            candidates: self.floor.iter().map(|f| f.samples.len()).sum(),
            kept: kept_px,
            ratio_before,
            ratio_after,
            applied,
        });
        Ok((applied.then_some(kept), report))
    }

    /// The variables of one map (s, o) for every frame: two in global mode, 2T per frame.
    fn expand(&self, s: f64, o: f64) -> Vec<f64> {
        match self.params.mode {
            CalibrationMode::Global => vec![s, o],
            CalibrationMode::PerFrame => [vec![s; self.frames], vec![o; self.frames]].concat(),
        }
    }

    /// The solution `x` as the stored calibration: the per-frame maps, their medians, the energies
    /// before (identity map) and after, and each observation's report.
    fn result(
        &self,
        active: &[bool],
        kept: Option<&[Vec<bool>]>,
        x: &[f64],
        iterations: u64,
    ) -> Calibration {
        let problem = self.problem(active, kept);
        let (energies_after, _) = problem.eval(x);
        let (energies_before, _) = problem.eval(&self.expand(1.0, 0.0));
        let per_frame: Vec<[f64; 2]> = (0..self.frames)
            .map(|t| {
                let (s, o, _, _) = problem.so(x, t);
                [s, o]
            })
            .collect();
        let median = |k: usize| {
            let mut v: Vec<f64> = per_frame.iter().map(|p| p[k]).collect();
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let observations = reports(
            self.observations,
            active,
            &per_frame,
            self.space,
            self.params,
        );
        Calibration {
            mode: self.params.mode,
            space: self.space,
            scale: median(0),
            offset_m: median(1),
            per_frame,
            energies_before,
            energies_after,
            observations,
            iterations,
            floor: None,
        }
    }
}

/// Which residuals lie within `mads` scaled median absolute deviations above the median (all of
/// them where the residuals do not spread).
fn within_mads(res: &[f64], mads: f64) -> Vec<bool> {
    let mut sorted = res.to_vec();
    sorted.sort_by(f64::total_cmp);
    let Some(&median) = sorted.get(sorted.len() / 2) else {
        return Vec::new();
    };
    let mut dev: Vec<f64> = res.iter().map(|r| (r - median).abs()).collect();
    dev.sort_by(f64::total_cmp);
    let mad = 1.4826 * dev.get(dev.len() / 2).copied().unwrap_or(0.0);
    res.iter()
        .map(|r| mad <= 1e-12 || *r <= median + mads * mad)
        .collect()
}

/// What the app shows per (frame, person): depth RMS before and after, the size error after, and
/// whether it was dropped as an outlier.
fn reports(
    observations: &[Observation],
    active: &[bool],
    per_frame: &[[f64; 2]],
    space: CalibrationSpace,
    params: &CalibrateParams,
) -> Vec<ObservationReport> {
    let frames = per_frame.len();
    observations
        .iter()
        .zip(active)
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
        .collect()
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
