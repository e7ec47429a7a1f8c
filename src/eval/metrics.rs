//! The metric definitions (docs/METRICS.md). Camera: ATE = translation error after aligning the
//! estimate onto the ground truth (Umeyama Sim(3) or SE(3)); RPE over `delta`-frame steps.
//! Bodies: joints per frame, metres. Depth: over pixels where both maps are valid. Every function
//! returns metres (or a ratio); the report converts to the units its keys name.

use glam::DVec3;

use super::align::{Alignment, umeyama};
use crate::core::rotation::angle_between;
use crate::core::{DepthMap, Mask, Se3, Sim3};
use crate::io::tum::{Trajectory, associate};

/// Summary of a list of errors.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ErrorStats {
    pub rmse: f64,
    pub mean: f64,
    pub median: f64,
    pub max: f64,
    pub count: usize,
}

impl ErrorStats {
    pub fn of(errors: &[f64]) -> Self {
        if errors.is_empty() {
            return Self::default();
        }
        let n = errors.len() as f64;
        let mut sorted = errors.to_vec();
        sorted.sort_by(f64::total_cmp);
        let mid = sorted.len() / 2;
        // numpy's median: the mean of the two middle values for an even count.
        let median = if sorted.len().is_multiple_of(2) {
            0.5 * (sorted[mid - 1] + sorted[mid])
        } else {
            sorted[mid]
        };
        Self {
            rmse: (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt(),
            mean: errors.iter().sum::<f64>() / n,
            median,
            max: sorted[sorted.len() - 1],
            count: errors.len(),
        }
    }
}

/// ATE: translation errors of `est` aligned onto `gt` (index-paired).
#[derive(Clone, Copy, Debug)]
pub struct Ate {
    pub stats: ErrorStats,
    /// gt ≈ alignment ∘ est.
    pub alignment: Sim3,
}

pub fn ate(est: &[DVec3], gt: &[DVec3], mode: Alignment) -> Option<Ate> {
    let alignment = umeyama(est, gt, mode)?;
    let errors: Vec<f64> = est
        .iter()
        .zip(gt)
        .map(|(e, g)| (alignment.transform_point(*e) - *g).length())
        .collect();
    Some(Ate {
        stats: ErrorStats::of(&errors),
        alignment,
    })
}

/// RPE over `delta`-frame steps: translation (m) and rotation (rad) of (Q_i⁻¹Q_{i+δ})⁻¹(P_i⁻¹P_{i+δ}),
/// after scaling the estimate's translations by `scale` (1 for metric evaluation).
pub fn rpe(est: &[Se3], gt: &[Se3], delta: usize, scale: f64) -> Option<(ErrorStats, ErrorStats)> {
    let n = est.len().min(gt.len());
    if delta == 0 || n <= delta {
        return None;
    }
    let scaled = |p: &Se3| Se3 {
        rotation: p.rotation,
        translation: p.translation * scale,
    };
    let (mut trans, mut rot) = (Vec::new(), Vec::new());
    for i in 0..n - delta {
        let rel_est = scaled(&est[i]).inverse() * scaled(&est[i + delta]);
        let rel_gt = gt[i].inverse() * gt[i + delta];
        let err = rel_gt.inverse() * rel_est;
        trans.push(err.translation.length());
        rot.push(angle_between(glam::DQuat::IDENTITY, err.rotation));
    }
    Some((ErrorStats::of(&trans), ErrorStats::of(&rot)))
}

/// Everything `synchmr eval --est-traj --gt-traj` prints.
#[derive(Clone, Debug)]
pub struct TrajectoryReport {
    pub pairs: usize,
    pub ate_sim3: Ate,
    pub ate_se3: Ate,
    /// The Sim(3) scale that maps the estimate onto the ground truth.
    pub scale: f64,
    /// RPE (1 frame) of the scale-corrected estimate: translation in m, rotation in rad.
    pub rpe_trans: ErrorStats,
    pub rpe_rot: ErrorStats,
    pub gt_path_length_m: f64,
}

/// Why two trajectories cannot be compared.
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    #[error(
        "only {matched} of {poses} estimated poses have a ground-truth pose within {max_diff_s} s; need at least 3"
    )]
    TooFewMatches {
        matched: usize,
        poses: usize,
        max_diff_s: f64,
    },
    #[error("the estimated camera's positions give no Sim(3) alignment")]
    NoAlignment,
    #[error("too few poses for RPE")]
    TooFewForRpe,
}

/// Associates by timestamp (evo's rule), then aligns and measures. `Err` says why it cannot.
pub fn compare_trajectories(
    est: &Trajectory,
    gt: &Trajectory,
    max_diff_s: f64,
) -> Result<TrajectoryReport, CompareError> {
    let pairs = associate(est, gt, max_diff_s);
    if pairs.len() < 3 {
        return Err(CompareError::TooFewMatches {
            matched: pairs.len(),
            poses: est.len(),
            max_diff_s,
        });
    }
    let e = est.select(&pairs.iter().map(|p| p.0).collect::<Vec<_>>());
    let g = gt.select(&pairs.iter().map(|p| p.1).collect::<Vec<_>>());
    let (ep, gp) = (e.positions(), g.positions());
    // At least three pairs were associated above, so there are poses to align.
    let ate_se3 = ate(&ep, &gp, Alignment::Se3).ok_or(CompareError::TooFewMatches {
        matched: pairs.len(),
        poses: est.len(),
        max_diff_s,
    })?;
    // A camera held in place (a tripod, a pan: `slam.static_motion = "hold"`) has no Sim(3)
    // alignment: every scale maps its one position onto the same point, so the rigid alignment
    // is the similarity one, with scale 1.
    let stationary = ep.windows(2).all(|w| (w[1] - w[0]).length() < 1e-12);
    let ate_sim3 = match ate(&ep, &gp, Alignment::Sim3) {
        Some(a) => a,
        None if stationary => ate_se3,
        None => return Err(CompareError::NoAlignment),
    };
    let scale = ate_sim3.alignment.scale;
    let (rpe_trans, rpe_rot) =
        rpe(&e.world_from_cam, &g.world_from_cam, 1, scale).ok_or(CompareError::TooFewForRpe)?;
    Ok(TrajectoryReport {
        pairs: pairs.len(),
        ate_sim3,
        ate_se3,
        scale,
        rpe_trans,
        rpe_rot,
        gt_path_length_m: g.path_length_m(),
    })
}

// --- bodies ------------------------------------------------------------------------------------

/// Joints of one person over time: `frames[t][j]`, metres.
pub type JointSeq = [Vec<DVec3>];

fn flat(seq: &JointSeq) -> Vec<DVec3> {
    seq.iter().flatten().copied().collect()
}

fn mean_joint_error(pred: &[DVec3], gt: &[DVec3], t: &Sim3) -> f64 {
    if pred.is_empty() {
        return 0.0;
    }
    pred.iter()
        .zip(gt)
        .map(|(p, g)| (t.transform_point(*p) - *g).length())
        .sum::<f64>()
        / pred.len() as f64
}

/// PA-MPJPE: each frame Procrustes-aligned (Sim(3)) on its own joints.
pub fn pa_mpjpe(pred: &JointSeq, gt: &JointSeq) -> f64 {
    let per_frame: Vec<f64> = pred
        .iter()
        .zip(gt)
        .map(|(p, g)| {
            umeyama(p, g, Alignment::Sim3).map_or(f64::NAN, |t| mean_joint_error(p, g, &t))
        })
        .collect();
    mean(&per_frame)
}

/// WA-MPJPE: one Sim(3) for all joints of the window; `chunk = Some(100)` gives WA-MPJPE100
/// (each 100-frame window aligned on its own, averaged over joints).
pub fn wa_mpjpe(pred: &JointSeq, gt: &JointSeq, chunk: Option<usize>) -> f64 {
    chunked(pred, gt, chunk, |p, g| {
        let (fp, fg) = (flat(p), flat(g));
        umeyama(&fp, &fg, Alignment::Sim3).map(|t| mean_joint_error(&fp, &fg, &t))
    })
}

/// FA-MPJPE: the whole sequence aligned (Sim(3)) on the first frame's joints only.
pub fn fa_mpjpe(pred: &JointSeq, gt: &JointSeq) -> f64 {
    let (Some(p0), Some(g0)) = (pred.first(), gt.first()) else {
        return f64::NAN;
    };
    umeyama(p0, g0, Alignment::Sim3)
        .map_or(f64::NAN, |t| mean_joint_error(&flat(pred), &flat(gt), &t))
}

/// W-MPJPE100 (WHAM/GVHMR): 100-frame windows, each rigidly (SE(3)) aligned on its first two frames.
pub fn w_mpjpe100(pred: &JointSeq, gt: &JointSeq) -> f64 {
    chunked(pred, gt, Some(100), |p, g| {
        let k = p.len().min(2);
        let (hp, hg) = (flat(&p[..k]), flat(&g[..k]));
        umeyama(&hp, &hg, Alignment::Se3).map(|t| mean_joint_error(&flat(p), &flat(g), &t))
    })
}

/// Applies `f` to windows of `chunk` frames (the whole sequence for `None`) and averages the
/// results weighted by window length. As WHAM's evaluation cuts them: full windows from frame 0,
/// and the frames after the last full window join it (so the last window holds `chunk` to
/// 2 `chunk` − 1 frames); a sequence shorter than one window is one window. (WHAM's loop also drops
/// the last frame of a merged window and, when the length is a multiple of `chunk`, the whole last
/// window; those are slips of its indexing, not a rule, and are not copied.)
fn chunked(
    pred: &JointSeq,
    gt: &JointSeq,
    chunk: Option<usize>,
    f: impl Fn(&JointSeq, &JointSeq) -> Option<f64>,
) -> f64 {
    let (mut sum, mut weight) = (0.0, 0.0);
    for (s, e) in windows(pred.len().min(gt.len()), chunk) {
        if let Some(v) = f(&pred[s..e], &gt[s..e]) {
            sum += v * (e - s) as f64;
            weight += (e - s) as f64;
        }
    }
    if weight > 0.0 { sum / weight } else { f64::NAN }
}

/// The `[start, end)` windows of `chunked` over `n` frames.
fn windows(n: usize, chunk: Option<usize>) -> Vec<(usize, usize)> {
    let size = chunk.unwrap_or(n).max(1);
    let full = n / size;
    if full == 0 {
        return if n > 0 { vec![(0, n)] } else { Vec::new() };
    }
    let mut w: Vec<(usize, usize)> = (0..full).map(|k| (k * size, (k + 1) * size)).collect();
    if let Some(last) = w.last_mut() {
        last.1 = n;
    }
    w
}

/// RTE: root trajectory rigidly aligned (SE(3)), mean error as a percentage of the ground truth's
/// path length.
pub fn rte_percent(pred_root: &[DVec3], gt_root: &[DVec3]) -> f64 {
    let length: f64 = gt_root.windows(2).map(|w| (w[1] - w[0]).length()).sum();
    match ate(pred_root, gt_root, Alignment::Se3) {
        Some(a) if length > 1e-9 => 100.0 * a.stats.mean / length,
        _ => f64::NAN,
    }
}

/// Acceleration error: mean |Δ²pred − Δ²gt| over joints and frames, metres per frame², of joints
/// given in one frame (see `wa_accel_error` for estimates in a world of their own).
pub fn accel_error(pred: &JointSeq, gt: &JointSeq) -> f64 {
    let n = pred.len().min(gt.len());
    let mut errs = Vec::new();
    for t in 1..n.saturating_sub(1) {
        for j in 0..pred[t].len().min(gt[t].len()) {
            let ap = pred[t + 1][j] - 2.0 * pred[t][j] + pred[t - 1][j];
            let ag = gt[t + 1][j] - 2.0 * gt[t][j] + gt[t - 1][j];
            errs.push((ap - ag).length());
        }
    }
    mean(&errs)
}

/// Acceleration error after the world alignment WA-MPJPE uses (one Sim(3) of all joints of the
/// sequence): an estimate lives in its SLAM's world, rotated, moved and scaled against the truth's,
/// and an acceleration compared across two worlds measures the rotation, not the motion.
pub fn wa_accel_error(pred: &JointSeq, gt: &JointSeq) -> f64 {
    let n = pred.len().min(gt.len());
    let (fp, fg) = (flat(&pred[..n]), flat(&gt[..n]));
    let Some(t) = umeyama(&fp, &fg, Alignment::Sim3) else {
        return f64::NAN;
    };
    let aligned: Vec<Vec<DVec3>> = pred[..n]
        .iter()
        .map(|f| f.iter().map(|p| t.transform_point(*p)).collect())
        .collect();
    accel_error(&aligned, &gt[..n])
}

/// Jitter: mean |Δ³pred| × fps³ over joints and frames, metres per second³.
pub fn jitter(pred: &JointSeq, fps: f64) -> f64 {
    let mut vals = Vec::new();
    for t in 0..pred.len().saturating_sub(3) {
        for (j, p0) in pred[t].iter().enumerate() {
            let d3 = pred[t + 3][j] - 3.0 * pred[t + 2][j] + 3.0 * pred[t + 1][j] - *p0;
            vals.push(d3.length() * fps.powi(3));
        }
    }
    mean(&vals)
}

/// Foot sliding: mean displacement of the predicted foot joints between consecutive frames in
/// which the ground-truth foot is in contact (moves less than `contact_m` per frame).
pub fn foot_sliding(pred: &JointSeq, gt: &JointSeq, foot_joints: &[usize], contact_m: f64) -> f64 {
    let n = pred.len().min(gt.len());
    let mut vals = Vec::new();
    for t in 0..n.saturating_sub(1) {
        for &j in foot_joints {
            let (Some(g0), Some(g1), Some(p0), Some(p1)) = (
                gt[t].get(j),
                gt[t + 1].get(j),
                pred[t].get(j),
                pred[t + 1].get(j),
            ) else {
                continue;
            };
            if (*g1 - *g0).length() < contact_m {
                vals.push((*p1 - *p0).length());
            }
        }
    }
    mean(&vals)
}

fn mean(v: &[f64]) -> f64 {
    let finite: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if finite.is_empty() {
        f64::NAN
    } else {
        finite.iter().sum::<f64>() / finite.len() as f64
    }
}

// --- depth -------------------------------------------------------------------------------------

/// δ1, REL and RMSE accumulated over frames, over pixels where both depths are finite and > 0.
#[derive(Clone, Copy, Debug, Default)]
pub struct DepthAccumulator {
    count: usize,
    within_125: usize,
    abs_rel: f64,
    sq: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct DepthStats {
    pub delta1: f64,
    pub rel: f64,
    pub rmse_m: f64,
    pub pixels: usize,
}

impl DepthAccumulator {
    /// Adds one frame; pixels set in `exclude` (e.g. people) are skipped.
    pub fn add(&mut self, pred: &DepthMap, gt: &DepthMap, exclude: Option<&Mask>) {
        if !pred.same_size(gt) {
            return;
        }
        for (i, (&p, &g)) in pred.data.iter().zip(&gt.data).enumerate() {
            if !(p.is_finite() && g.is_finite() && p > 0.0 && g > 0.0)
                || exclude.is_some_and(|m| m.data.get(i) == Some(&true))
            {
                continue;
            }
            let (p, g) = (p as f64, g as f64);
            self.count += 1;
            self.within_125 += ((p / g).max(g / p) < 1.25) as usize;
            self.abs_rel += (p - g).abs() / g;
            self.sq += (p - g) * (p - g);
        }
    }

    pub fn finish(&self) -> Option<DepthStats> {
        (self.count > 0).then(|| {
            let n = self.count as f64;
            DepthStats {
                delta1: self.within_125 as f64 / n,
                rel: self.abs_rel / n,
                rmse_m: (self.sq / n).sqrt(),
                pixels: self.count,
            }
        })
    }
}

/// The space a depth prior's affine ambiguity lives in: depth (d ≈ a p + b, a prior with a scale
/// and a shift, ZoeDepth-like) or inverse depth (1/d ≈ a / p + b, an affine-invariant disparity as
/// MiDaS and Depth Anything give it, the space their own benchmarks align in).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AffineSpace {
    Depth,
    Disparity,
}

impl AffineSpace {
    /// From a manifest's `depth_kind`: `inverse-relative` priors are fitted in disparity.
    pub fn for_kind(depth_kind: &str) -> Self {
        if depth_kind == "inverse-relative" {
            AffineSpace::Disparity
        } else {
            AffineSpace::Depth
        }
    }

    pub fn label(self) -> &'static str {
        match self {
            AffineSpace::Depth => "depth",
            AffineSpace::Disparity => "disparity",
        }
    }
}

/// The best affine map of a prior onto the truth in relative error: (a, b) minimising
/// Σ ((a x + b) / y − 1)² over the pixels where both are valid, x = p and y = d in depth space,
/// x = 1/p and y = 1/d in disparity space. Relative, so that near and far pixels weigh as REL and δ1
/// weigh them. The normal equations are summed frame by frame, so a sequence's fit streams.
#[derive(Clone, Copy, Debug, Default)]
pub struct AffineFit {
    uu: f64,
    uv: f64,
    vv: f64,
    u: f64,
    v: f64,
    pub pixels: usize,
}

impl AffineFit {
    /// Adds one frame's pixels; with (u, v) = (x / y, 1 / y) each residual is a u + b v − 1.
    pub fn add(&mut self, prior: &DepthMap, gt: &DepthMap, space: AffineSpace) {
        if !prior.same_size(gt) {
            return;
        }
        for (&p, &g) in prior.data.iter().zip(&gt.data) {
            if !(p.is_finite() && g.is_finite() && p > 0.0 && g > 0.0) {
                continue;
            }
            let (p, g) = (p as f64, g as f64);
            let (u, v) = match space {
                AffineSpace::Depth => (p / g, 1.0 / g),
                AffineSpace::Disparity => (g / p, g),
            };
            self.uu += u * u;
            self.uv += u * v;
            self.vv += v * v;
            self.u += u;
            self.v += v;
            self.pixels += 1;
        }
    }

    pub fn merge(&mut self, other: &AffineFit) {
        self.uu += other.uu;
        self.uv += other.uv;
        self.vv += other.vv;
        self.u += other.u;
        self.v += other.v;
        self.pixels += other.pixels;
    }

    /// (a, b), or `None` when the pixels do not determine two parameters (a constant prior).
    pub fn solve(&self) -> Option<(f64, f64)> {
        let det = self.uu * self.vv - self.uv * self.uv;
        // Relative to the scale of the sums, so that the test does not depend on units.
        let tiny = 1e-12 * (self.uu * self.vv).max(f64::MIN_POSITIVE);
        if self.pixels < 2 || det.is_nan() || det.abs() <= tiny {
            return None;
        }
        let a = (self.u * self.vv - self.v * self.uv) / det;
        let b = (self.uu * self.v - self.uv * self.u) / det;
        (a.is_finite() && b.is_finite()).then_some((a, b))
    }
}

/// `prior` through the affine map (a, b) of `space`; a pixel the map sends to a depth ≤ 0 (or an
/// inverse depth ≤ 0, beyond infinity) is NaN, so it counts as no measurement.
pub fn apply_affine(prior: &DepthMap, (a, b): (f64, f64), space: AffineSpace) -> DepthMap {
    let mut out = prior.clone();
    for d in out.data.iter_mut() {
        let p = *d as f64;
        let mapped = match space {
            AffineSpace::Depth => a * p + b,
            AffineSpace::Disparity => 1.0 / (a / p + b),
        };
        *d = if p > 0.0 && mapped.is_finite() && mapped > 0.0 {
            mapped as f32
        } else {
            f32::NAN
        };
    }
    out
}

/// Lag-1 autocorrelation of errors over time (how long an error persists from one frame to the
/// next): Σ (e_t − ē)(e_{t+1} − ē) / Σ (e_t − ē)², each track about its own mean, the products
/// over pairs of consecutive frames only (a frame the detector missed breaks the pair), pooled
/// over tracks. `tracks[k]` holds (frame, error) in frame order. `None` without spread or without
/// two consecutive frames. Removing each track's mean takes out a constant bias, and biases the
/// estimate low by about (1 + 3ρ) / (frames per track).
pub fn lag1_autocorrelation(tracks: &[Vec<(usize, f64)>]) -> Option<f64> {
    let (mut num, mut den, mut pairs) = (0.0, 0.0, 0usize);
    for track in tracks.iter().filter(|t| t.len() >= 2) {
        let m = track.iter().map(|(_, e)| e).sum::<f64>() / track.len() as f64;
        den += track.iter().map(|(_, e)| (e - m) * (e - m)).sum::<f64>();
        for w in track.windows(2) {
            if w[1].0 == w[0].0 + 1 {
                num += (w[0].1 - m) * (w[1].1 - m);
                pairs += 1;
            }
        }
    }
    (den > 0.0 && pairs > 0).then(|| num / den)
}

#[cfg(test)]
mod tests;
