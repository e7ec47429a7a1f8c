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

/// Associates by timestamp (evo's rule), then aligns and measures. `Err` says why it cannot.
pub fn compare_trajectories(
    est: &Trajectory,
    gt: &Trajectory,
    max_diff_s: f64,
) -> Result<TrajectoryReport, String> {
    let pairs = associate(est, gt, max_diff_s);
    if pairs.len() < 3 {
        return Err(format!(
            "only {} of {} estimated poses have a ground-truth pose within {max_diff_s} s; need at least 3",
            pairs.len(),
            est.len()
        ));
    }
    let e = est.select(&pairs.iter().map(|p| p.0).collect::<Vec<_>>());
    let g = gt.select(&pairs.iter().map(|p| p.1).collect::<Vec<_>>());
    let (ep, gp) = (e.positions(), g.positions());
    let ate_sim3 = ate(&ep, &gp, Alignment::Sim3)
        .ok_or("the estimated camera never moves: Sim(3) alignment is undefined")?;
    let ate_se3 = ate(&ep, &gp, Alignment::Se3).ok_or("no poses to align")?;
    let scale = ate_sim3.alignment.scale;
    let (rpe_trans, rpe_rot) =
        rpe(&e.world_from_cam, &g.world_from_cam, 1, scale).ok_or("too few poses for RPE")?;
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
/// results weighted by window length; a final window shorter than half a chunk joins the previous.
fn chunked(
    pred: &JointSeq,
    gt: &JointSeq,
    chunk: Option<usize>,
    f: impl Fn(&JointSeq, &JointSeq) -> Option<f64>,
) -> f64 {
    let n = pred.len().min(gt.len());
    let size = chunk.unwrap_or(n).max(1);
    let mut starts: Vec<usize> = (0..n).step_by(size).collect();
    if starts.len() > 1 && n - starts[starts.len() - 1] < size / 2 {
        starts.pop();
    }
    let (mut sum, mut weight) = (0.0, 0.0);
    for (i, &s) in starts.iter().enumerate() {
        let e = if i + 1 == starts.len() {
            n
        } else {
            starts[i + 1]
        };
        if let Some(v) = f(&pred[s..e], &gt[s..e]) {
            sum += v * (e - s) as f64;
            weight += (e - s) as f64;
        }
    }
    if weight > 0.0 { sum / weight } else { f64::NAN }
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

/// Acceleration error: mean |Δ²pred − Δ²gt| over joints and frames, metres per frame².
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::rotation::quat_from_axis_angle;

    fn walk(n: usize) -> Vec<Vec<DVec3>> {
        (0..n)
            .map(|t| {
                (0..4)
                    .map(|j| {
                        DVec3::new(
                            t as f64 * 0.02 + j as f64 * 0.1,
                            (j as f64).sin(),
                            (t as f64 * 0.1).cos(),
                        )
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn body_metrics_are_zero_on_a_similar_copy_and_see_noise() {
        let gt = walk(250);
        let s = Sim3::new(
            1.3,
            quat_from_axis_angle(DVec3::new(0.1, 0.5, 0.0)),
            DVec3::new(1.0, 0.0, 2.0),
        );
        let moved: Vec<Vec<DVec3>> = gt
            .iter()
            .map(|f| f.iter().map(|p| s.transform_point(*p)).collect())
            .collect();
        assert!(pa_mpjpe(&moved, &gt) < 1e-9);
        assert!(wa_mpjpe(&moved, &gt, None) < 1e-9);
        assert!(wa_mpjpe(&moved, &gt, Some(100)) < 1e-9);
        assert!(fa_mpjpe(&moved, &gt) < 1e-9);
        // W-MPJPE100 aligns without scale: a scaled copy has a real error.
        assert!(w_mpjpe100(&moved, &gt) > 0.01);
        // A constant 5 cm offset on one of four joints: the RMSE before alignment is 25 mm, and
        // least squares can only lower it, so the mean error after alignment stays below that.
        let mut off = gt.clone();
        off.iter_mut().for_each(|f| f[0].y += 0.05);
        let wa = wa_mpjpe(&off, &gt, None);
        assert!(wa > 0.005 && wa < 0.025, "{wa}");
        assert!(accel_error(&off, &gt) < 1e-12);
        let roots: Vec<DVec3> = gt.iter().map(|f| f[0]).collect();
        assert!(rte_percent(&roots, &roots) < 1e-9);
    }

    #[test]
    fn accel_and_jitter_of_a_known_curve() {
        // x = t² / 2 (frames): Δ² = 1 m/frame², Δ³ = 0.
        let pred: Vec<Vec<DVec3>> = (0..10)
            .map(|t| vec![DVec3::new(0.5 * (t * t) as f64, 0.0, 0.0)])
            .collect();
        let still: Vec<Vec<DVec3>> = (0..10).map(|_| vec![DVec3::ZERO]).collect();
        assert!((accel_error(&pred, &still) - 1.0).abs() < 1e-12);
        assert!(jitter(&pred, 30.0) < 1e-9);
        // The predicted foot moves 1, 2, 3… m/frame while the true foot stands: sliding = mean of them.
        let slide = foot_sliding(&pred, &still, &[0], 0.005);
        assert!((slide - 4.5).abs() < 1e-12, "{slide}");
    }

    #[test]
    fn depth_metrics_by_hand() {
        let gt = DepthMap::from_vec(2, 2, vec![1.0, 2.0, 4.0, f32::NAN]).unwrap();
        let pred = DepthMap::from_vec(2, 2, vec![1.1, 3.0, 4.0, 1.0]).unwrap();
        let mut acc = DepthAccumulator::default();
        acc.add(&pred, &gt, None);
        let s = acc.finish().unwrap();
        assert_eq!(s.pixels, 3);
        assert!((s.delta1 - 2.0 / 3.0).abs() < 1e-9);
        assert!((s.rel - (0.1 + 0.5 + 0.0) / 3.0).abs() < 1e-6);
        assert!((s.rmse_m - ((0.01 + 1.0) / 3.0f64).sqrt()).abs() < 1e-6);
    }
}
