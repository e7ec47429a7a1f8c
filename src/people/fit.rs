//! Camera-frame bodies from MediaPipe landmarks: the default `bodies` backend for a video without
//! priors (it gives the paper's per-frame {Φ^c, θ, β, Γ^c} of §3.1 that HMR2.0 gives there). One
//! shape per track comes first: β such that the model's limb lengths match the median metric
//! lengths of the world landmarks. Then each frame, in order, is a Levenberg–Marquardt fit of
//! (Φ, θ, Γ) with the shape fixed, minimising
//! ```text
//!   Σ_j v_j ‖Π(J_j) − u_j‖² / σ_px²          2D reprojection of the landmarks,
//! + Σ_b v_b ‖dir(J_b − J_a) − dir(w_b − w_a)‖² / σ_dir²   bone directions of the world landmarks,
//! + ‖θ‖² / σ_θ²                              a pose prior toward the rest pose,
//! + ‖x − x_prev‖² / σ_t²                     temporal smoothness against the previous frame,
//! ```
//! so that the body's metric size sets its depth: the 2D term fixes where the limbs are in the
//! image and the known bone lengths fix how far away they must be. The Jacobian is numeric (joints
//! only, no skinning: 76 forward passes of 24 joints per iteration) and the 75 × 75 normal
//! equations are solved with faer's Cholesky.

use faer::linalg::solvers::Solve;
use glam::{DMat3, DVec3};

use crate::body::BodyModel;
use crate::core::landmarks::LandmarkFrame;
use crate::core::rotation::axis_angle_from_matrix;
use crate::core::sequence::{BODY_JOINTS, NUM_BETAS};
use crate::core::{BodyParams, BodyTrack, Intrinsics};

/// A landmark and the body-model joint(s) it corresponds to. MediaPipe's hips sit a little wider
/// and higher than SMPL's hip joints, and its foot index is at the toe tip rather than the ball;
/// those pairs carry a lower weight.
struct Pair {
    landmark: usize,
    joint: usize,
    weight: f64,
}

const PAIRS: [Pair; 14] = [
    Pair {
        landmark: 11,
        joint: 16,
        weight: 1.0,
    }, // shoulders
    Pair {
        landmark: 12,
        joint: 17,
        weight: 1.0,
    },
    Pair {
        landmark: 13,
        joint: 18,
        weight: 1.0,
    }, // elbows
    Pair {
        landmark: 14,
        joint: 19,
        weight: 1.0,
    },
    Pair {
        landmark: 15,
        joint: 20,
        weight: 1.0,
    }, // wrists
    Pair {
        landmark: 16,
        joint: 21,
        weight: 1.0,
    },
    Pair {
        landmark: 23,
        joint: 1,
        weight: 0.7,
    }, // hips
    Pair {
        landmark: 24,
        joint: 2,
        weight: 0.7,
    },
    Pair {
        landmark: 25,
        joint: 4,
        weight: 1.0,
    }, // knees
    Pair {
        landmark: 26,
        joint: 5,
        weight: 1.0,
    },
    Pair {
        landmark: 27,
        joint: 7,
        weight: 1.0,
    }, // ankles
    Pair {
        landmark: 28,
        joint: 8,
        weight: 1.0,
    },
    Pair {
        landmark: 31,
        joint: 10,
        weight: 0.4,
    }, // foot index / foot
    Pair {
        landmark: 32,
        joint: 11,
        weight: 0.4,
    },
];

/// Bones as (landmark a, landmark b, joint a, joint b).
const BONES: [(usize, usize, usize, usize); 10] = [
    (23, 25, 1, 4), // thighs
    (24, 26, 2, 5),
    (25, 27, 4, 7), // shins
    (26, 28, 5, 8),
    (11, 13, 16, 18), // upper arms
    (12, 14, 17, 19),
    (13, 15, 18, 20), // forearms
    (14, 16, 19, 21),
    (24, 23, 2, 1),   // across the hips
    (12, 11, 17, 16), // across the shoulders
];

/// The bones whose metric length sets the shape (limbs and the shoulders' width: the hips' width
/// is defined differently by the two skeletons).
const LENGTH_BONES: [usize; 9] = [0, 1, 2, 3, 4, 5, 6, 7, 9];

/// σ_θ per joint below the pelvis, relative to `pose_sigma_rad`: the landmarks see the limbs but
/// not how the spine, collars, neck, head, feet and hands bend, so those stay near rest and a lean
/// of the torso goes to Φ (where a real body puts most of it) rather than into the spine.
const POSE_SIGMA_SCALE: [f64; BODY_JOINTS] = [
    1.0, 1.0, 0.2, // hips, spine1
    1.0, 1.0, 0.2, // knees, spine2
    1.0, 1.0, 0.2, // ankles, spine3
    0.3, 0.3, 0.3, // feet, neck
    0.3, 0.3, 0.3, // collars, head
    1.0, 1.0, 1.0, 1.0, // shoulders, elbows
    1.0, 1.0, 0.3, 0.3, // wrists, hands
];

/// Weights of the fit (the `bodies` stage's defaults).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitParams {
    /// σ_px as a fraction of the person's size in the image.
    pub pixel_sigma: f64,
    /// σ_dir of a unit bone direction (≈ radians for small errors).
    pub direction_sigma: f64,
    /// σ_θ of each joint angle about the rest pose, radians.
    pub pose_sigma_rad: f64,
    /// σ_t of a joint angle's change from the previous frame, radians.
    pub temporal_sigma_rad: f64,
    /// σ_t of the translation's change from the previous frame, metres.
    pub temporal_sigma_m: f64,
    /// σ of a limb length for the shape, metres, and of each β about 0.
    pub length_sigma_m: f64,
    pub shape_sigma: f64,
    pub iterations: usize,
    /// Landmarks with a lower visibility are left out.
    pub min_visibility: f32,
    /// Frames with fewer usable 2D landmarks are skipped (left to gap filling).
    pub min_landmarks: usize,
}

impl Default for FitParams {
    fn default() -> Self {
        Self {
            pixel_sigma: 0.02,
            direction_sigma: 0.15,
            pose_sigma_rad: 1.0,
            temporal_sigma_rad: 0.3,
            temporal_sigma_m: 0.1,
            length_sigma_m: 0.02,
            shape_sigma: 1.0,
            iterations: 12,
            min_visibility: 0.5,
            min_landmarks: 6,
        }
    }
}

/// What the fit did to one track.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FitReport {
    pub frames_fitted: usize,
    pub frames_skipped: usize,
    /// Median 2D reprojection error of the used landmarks, pixels.
    pub median_reprojection_px: f64,
    pub betas: [f64; NUM_BETAS],
}

const DIM: usize = 3 + 3 * BODY_JOINTS + 3;

fn params_of(x: &[f64], betas: &[f64; NUM_BETAS]) -> BodyParams {
    let v = |i: usize| DVec3::new(x[i], x[i + 1], x[i + 2]);
    BodyParams {
        global_orient: v(0),
        body_pose: std::array::from_fn(|j| v(3 + 3 * j)),
        betas: *betas,
        transl: v(3 + 3 * BODY_JOINTS),
    }
}

fn vector_of(p: &BodyParams) -> Vec<f64> {
    let mut x = Vec::with_capacity(DIM);
    for v in std::iter::once(p.global_orient)
        .chain(p.body_pose)
        .chain(std::iter::once(p.transl))
    {
        x.extend([v.x, v.y, v.z]);
    }
    x
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

fn visible(f: &LandmarkFrame, k: usize, p: &FitParams) -> Option<f64> {
    let v = f.visibility[k];
    (v >= p.min_visibility && f.image[k].is_finite() && f.world[k].is_finite())
        .then_some(f64::from(v))
}

/// Levenberg–Marquardt on `residual` from `x`, with a forward-difference Jacobian.
fn levenberg_marquardt(
    residual: &dyn Fn(&[f64]) -> Vec<f64>,
    mut x: Vec<f64>,
    iterations: usize,
) -> Vec<f64> {
    let n = x.len();
    let cost = |r: &[f64]| r.iter().map(|v| v * v).sum::<f64>();
    let mut r = residual(&x);
    let mut c = cost(&r);
    let mut mu = 1e-3;
    for _ in 0..iterations {
        let m = r.len();
        let mut jac = vec![0.0; m * n];
        for i in 0..n {
            let h = 1e-6 * x[i].abs().max(1.0);
            let mut xh = x.clone();
            xh[i] += h;
            let rh = residual(&xh);
            for (row, (a, b)) in rh.iter().zip(&r).enumerate() {
                jac[row * n + i] = (a - b) / h;
            }
        }
        let jtj = faer::Mat::<f64>::from_fn(n, n, |a, b| {
            (0..m).map(|row| jac[row * n + a] * jac[row * n + b]).sum()
        });
        let jtr: Vec<f64> = (0..n)
            .map(|a| (0..m).map(|row| jac[row * n + a] * r[row]).sum())
            .collect();
        let mut improved = false;
        for _ in 0..6 {
            let h = faer::Mat::<f64>::from_fn(n, n, |a, b| {
                jtj[(a, b)]
                    + if a == b {
                        mu * (1.0 + jtj[(a, a)])
                    } else {
                        0.0
                    }
            });
            let rhs = faer::Mat::<f64>::from_fn(n, 1, |a, _| -jtr[a]);
            let Ok(llt) = h.llt(faer::Side::Lower) else {
                mu *= 10.0;
                continue;
            };
            let dx = llt.solve(&rhs);
            let trial: Vec<f64> = (0..n).map(|a| x[a] + dx[(a, 0)]).collect();
            if trial.iter().any(|v| !v.is_finite()) {
                mu *= 10.0;
                continue;
            }
            let rt = residual(&trial);
            let ct = cost(&rt);
            if ct < c {
                (x, r, c) = (trial, rt, ct);
                mu = (mu / 3.0).max(1e-9);
                improved = true;
                break;
            }
            mu *= 10.0;
        }
        if !improved {
            break;
        }
    }
    x
}

/// β whose limb lengths match the track's median world-landmark lengths.
pub fn fit_shape(model: &BodyModel, frames: &[LandmarkFrame], p: &FitParams) -> [f64; NUM_BETAS] {
    let targets: Vec<(usize, f64)> = LENGTH_BONES
        .iter()
        .filter_map(|&b| {
            let (la, lb, _, _) = BONES[b];
            let lengths: Vec<f64> = frames
                .iter()
                .filter(|f| visible(f, la, p).is_some() && visible(f, lb, p).is_some())
                .map(|f| (f.world[lb] - f.world[la]).length())
                .collect();
            median(lengths).map(|l| (b, l))
        })
        .collect();
    if targets.is_empty() {
        return [0.0; NUM_BETAS];
    }
    let nb = model.num_betas.min(NUM_BETAS);
    let residual = |x: &[f64]| -> Vec<f64> {
        let mut betas = [0.0; NUM_BETAS];
        betas[..nb].copy_from_slice(&x[..nb]);
        let rest = model.rest_joints(&betas);
        let mut r: Vec<f64> = targets
            .iter()
            .map(|&(b, l)| {
                let (_, _, ja, jb) = BONES[b];
                ((rest[jb] - rest[ja]).length() - l) / p.length_sigma_m
            })
            .collect();
        r.extend(x.iter().map(|b| b / p.shape_sigma));
        r
    };
    let x = levenberg_marquardt(&residual, vec![0.0; nb], 20);
    let mut betas = [0.0; NUM_BETAS];
    betas[..nb].copy_from_slice(&x[..nb]);
    betas
}

/// Φ from the world landmarks' hips and shoulders: SMPL's body axes are x = the subject's left,
/// y = up, z = forward.
fn orient_from_torso(f: &LandmarkFrame) -> DVec3 {
    let mid = |a: usize, b: usize| (f.world[a] + f.world[b]) / 2.0;
    let left = (f.world[23] - f.world[24]) + (f.world[11] - f.world[12]);
    let up = mid(11, 12) - mid(23, 24);
    let (Some(x), Some(up)) = (left.try_normalize(), up.try_normalize()) else {
        return DVec3::new(std::f64::consts::PI, 0.0, 0.0);
    };
    let Some(y) = (up - x * x.dot(up)).try_normalize() else {
        return DVec3::new(std::f64::consts::PI, 0.0, 0.0);
    };
    axis_angle_from_matrix(DMat3::from_cols(x, y, x.cross(y)))
}

/// Γ placing the joints (posed with Γ = 0) where the landmarks are in the image: linear least
/// squares on (X + t)_x − a (Z + t_z) = 0, (Y + t)_y − b (Z + t_z) = 0 with (a, b) the normalised
/// image coordinates.
fn translation_from_image(
    k: &Intrinsics,
    joints: &[DVec3],
    f: &LandmarkFrame,
    p: &FitParams,
) -> Option<DVec3> {
    let (mut ata, mut atb) = (DMat3::ZERO, DVec3::ZERO);
    for pair in &PAIRS {
        let Some(v) = visible(f, pair.landmark, p) else {
            continue;
        };
        let w = v * pair.weight;
        let j = joints[pair.joint];
        let a = (f.image[pair.landmark].x - k.cx) / k.fx;
        let b = (f.image[pair.landmark].y - k.cy) / k.fy;
        for (row, rhs) in [
            (DVec3::new(1.0, 0.0, -a), a * j.z - j.x),
            (DVec3::new(0.0, 1.0, -b), b * j.z - j.y),
        ] {
            ata += DMat3::from_cols(row * row.x, row * row.y, row * row.z) * w;
            atb += row * rhs * w;
        }
    }
    if ata.determinant().abs() < 1e-12 {
        return None;
    }
    let t = ata.inverse() * atb;
    t.is_finite().then_some(t)
}

/// One frame's landmark fit: its residuals are the visible landmarks' reprojection errors (in
/// units of the landmark's expected pixel error), the bones' directions against the world
/// landmarks, a pose prior, and — warm-started from the previous frame — a temporal prior.
struct FrameProblem<'a> {
    model: &'a BodyModel,
    k: &'a Intrinsics,
    f: &'a LandmarkFrame,
    p: &'a FitParams,
    sigma_px: f64,
    betas: &'a [f64; crate::core::sequence::NUM_BETAS],
    warm: Option<&'a [f64]>,
}

impl FrameProblem<'_> {
    fn residuals(&self, x: &[f64]) -> Vec<f64> {
        let (model, k, f, p, sigma_px) = (self.model, self.k, self.f, self.p, self.sigma_px);
        let params = params_of(x, self.betas);
        let joints = model.joints(&params);
        let mut r = Vec::with_capacity(2 * PAIRS.len() + 3 * BONES.len() + 2 * DIM);
        for pair in &PAIRS {
            let Some(v) = visible(f, pair.landmark, p) else {
                continue;
            };
            let w = (v * pair.weight).sqrt() / sigma_px;
            match k.project(joints[pair.joint]) {
                Some(q) => r.extend([
                    (q.x - f.image[pair.landmark].x) * w,
                    (q.y - f.image[pair.landmark].y) * w,
                ]),
                // Behind the camera: a large, smooth penalty that pushes the body forward.
                None => r.extend([(1.0 - joints[pair.joint].z) * 1e3, 0.0]),
            }
        }
        for &(la, lb, ja, jb) in &BONES {
            let (Some(va), Some(vb)) = (visible(f, la, p), visible(f, lb, p)) else {
                continue;
            };
            let (Some(dm), Some(dw)) = (
                (joints[jb] - joints[ja]).try_normalize(),
                (f.world[lb] - f.world[la]).try_normalize(),
            ) else {
                continue;
            };
            let e = (dm - dw) * (va.min(vb).sqrt() / p.direction_sigma);
            r.extend([e.x, e.y, e.z]);
        }
        r.extend(
            x[3..3 + 3 * BODY_JOINTS]
                .iter()
                .enumerate()
                .map(|(i, a)| a / (p.pose_sigma_rad * POSE_SIGMA_SCALE[i / 3])),
        );
        if let Some(xp) = self.warm {
            for i in 0..DIM {
                let s = if i >= 3 + 3 * BODY_JOINTS {
                    p.temporal_sigma_m
                } else {
                    p.temporal_sigma_rad
                };
                r.push((x[i] - xp[i]) / s);
            }
        }
        r
    }
}

/// A frame's parameters without a previous frame to start from: the torso's orientation, the
/// track's shape, and the translation that puts the joints on the landmarks (`None` when the
/// landmarks do not give one).
fn cold_start(
    model: &BodyModel,
    k: &Intrinsics,
    f: &LandmarkFrame,
    p: &FitParams,
    betas: [f64; NUM_BETAS],
) -> Option<Vec<f64>> {
    let mut init = BodyParams {
        global_orient: orient_from_torso(f),
        betas,
        ..Default::default()
    };
    let joints = model.joints(&init);
    init.transl = translation_from_image(k, &joints, f, p)?;
    Some(vector_of(&init))
}

/// Fits one track's landmarks (frames in increasing order) into camera-frame body parameters.
pub fn fit_track(
    model: &BodyModel,
    k: &Intrinsics,
    id: u32,
    frames: &[LandmarkFrame],
    p: &FitParams,
) -> (BodyTrack, FitReport) {
    let betas = fit_shape(model, frames, p);
    let mut track = BodyTrack {
        id,
        ..Default::default()
    };
    let mut report = FitReport {
        betas,
        ..Default::default()
    };
    let mut errors = Vec::new();
    let mut prev: Option<(usize, Vec<f64>)> = None;
    for f in frames {
        let used = PAIRS
            .iter()
            .filter(|q| visible(f, q.landmark, p).is_some())
            .count();
        if used < p.min_landmarks {
            report.frames_skipped += 1;
            continue;
        }
        let sigma_px = (p.pixel_sigma * f.size_px).max(1.0);
        let warm = prev
            .as_ref()
            .filter(|(pf, _)| f.frame <= pf + 2)
            .map(|(_, x)| x.clone());
        let x0 = match &warm {
            Some(x) => x.clone(),
            None => {
                let Some(x) = cold_start(model, k, f, p, betas) else {
                    report.frames_skipped += 1;
                    continue;
                };
                x
            }
        };
        let problem = FrameProblem {
            model,
            k,
            f,
            p,
            sigma_px,
            betas: &betas,
            warm: warm.as_deref(),
        };
        let residual = |x: &[f64]| problem.residuals(x);
        let x = levenberg_marquardt(&residual, x0, p.iterations);
        let params = params_of(&x, &betas);
        let joints = model.joints(&params);
        errors.extend(PAIRS.iter().filter_map(|pair| {
            visible(f, pair.landmark, p)?;
            let q = k.project(joints[pair.joint])?;
            Some((q - f.image[pair.landmark]).length())
        }));
        if !params.is_finite() {
            report.frames_skipped += 1;
            continue;
        }
        track.frame_ids.push(f.frame);
        track.params.push(params);
        track.interpolated.push(false);
        report.frames_fitted += 1;
        prev = Some((f.frame, x));
    }
    report.median_reprojection_px = median(errors).unwrap_or(0.0);
    (track, report)
}

#[cfg(test)]
mod tests;
