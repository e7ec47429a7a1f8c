//! Refinement of the placed bodies (paper §3.3.2), the `optimize` backend: per track, without
//! learned weights, the world-frame pelvis trajectory and every joint rotation are re-estimated
//! by least squares that (a) keep each body's image-plane position where the per-frame estimate put
//! it while letting its depth move (the per-frame depth is what monocular body regressors get most
//! wrong), (b) penalise accelerations: second differences of the pelvis position and of the
//! sign-continuous quaternions of Φ and θ, (c) hold the body to the static scene without assuming a
//! ground plane: a foot in contact rests on the support surface the scene stage's cloud has under
//! it, and no body sinks below that surface (`contact`; the height change is made across the
//! viewing ray, see `across_ray`), and (d) a pose prior pulls joint angles beyond a human range
//! back towards it. The learned denoiser is the `onnx` backend (`denoise`). Each track's frames
//! form runs of consecutive frames; each run is solved on its own with a banded Cholesky
//! factorisation, so the cost is linear in the frames.

use glam::{DMat3, DQuat, DVec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::contact::{FEET, Support, SupportQuery, foot_vertices, penetration};
use crate::body::BodyModel;
use crate::core::rotation::{axis_angle_from_quat, quat_from_axis_angle};
use crate::core::sequence::BODY_JOINTS;
use crate::core::{BodyTrack, Se3};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RefineBackend {
    /// Keep the placed bodies.
    None,
    /// Least squares with temporal, scene and pose-prior terms (this module).
    Optimize,
    /// The learned scene-aware denoiser run with ONNX Runtime (`humans::denoise`).
    Onnx,
}

/// `[refine]` parameters; every weight is relative to the image-plane data term (1 per metre²).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineParams {
    pub backend: RefineBackend,
    /// Weight of the pelvis's offset along the viewing ray (its depth), relative to across it.
    pub depth_weight: f64,
    /// Weight of the pelvis's acceleration (second difference per frame, metres).
    pub accel_weight: f64,
    /// Weight of the rotations' accelerations (second differences of unit quaternions).
    pub rotation_accel_weight: f64,
    /// Weight of a foot in contact resting on the static surface under it (per metre², per foot).
    pub contact_weight: f64,
    /// A foot moving less than this per frame (metres) is in contact.
    pub contact_m_per_frame: f64,
    /// Weight of lifting a body whose deepest vertex sinks below the static surface.
    pub penetration_weight: f64,
    /// Re-solves with the scene rows of the previous solution.
    pub scene_iterations: usize,
    /// Weight of the pose prior: 0 keeps the per-frame joint angles, larger values pull angles
    /// beyond a joint's human range (`JOINT_RANGE_RAD`) back towards it.
    pub pose_prior_weight: f64,
    /// The learned denoiser (`backend = "onnx"`): an ONNX file with the contract of docs/MODELS.md.
    pub onnx_model: String,
    /// Scene points per frame given to the denoiser (when its input leaves L dynamic).
    pub onnx_scene_points: usize,
}

impl Default for RefineParams {
    fn default() -> Self {
        Self {
            backend: RefineBackend::Optimize,
            depth_weight: 0.02,
            accel_weight: 200.0,
            rotation_accel_weight: 20.0,
            contact_weight: 3.0,
            contact_m_per_frame: 0.01,
            penetration_weight: 3.0,
            scene_iterations: 3,
            pose_prior_weight: 4.0,
            onnx_model: String::new(),
            onnx_scene_points: 256,
        }
    }
}

impl RefineParams {
    pub fn validate(&self) -> Result<(), String> {
        let weights = [
            (self.depth_weight, "depth_weight"),
            (self.accel_weight, "accel_weight"),
            (self.rotation_accel_weight, "rotation_accel_weight"),
            (self.contact_weight, "contact_weight"),
            (self.contact_m_per_frame, "contact_m_per_frame"),
            (self.penetration_weight, "penetration_weight"),
            (self.pose_prior_weight, "pose_prior_weight"),
        ];
        for (v, k) in weights {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("refine.{k} = {v} must be 0 or a positive number"));
            }
        }
        if self.depth_weight == 0.0 && self.accel_weight == 0.0 {
            return Err("refine.depth_weight and refine.accel_weight cannot both be 0 (the depth would be free)".into());
        }
        if self.scene_iterations > 10 {
            return Err(format!(
                "refine.scene_iterations = {} must be at most 10",
                self.scene_iterations
            ));
        }
        if self.backend == RefineBackend::Onnx && self.onnx_model.is_empty() {
            return Err("refine.backend = \"onnx\" needs refine.onnx_model, the path of the denoiser's .onnx file".into());
        }
        if !(1..=65536).contains(&self.onnx_scene_points) {
            return Err(format!(
                "refine.onnx_scene_points = {} must be between 1 and 65536",
                self.onnx_scene_points
            ));
        }
        Ok(())
    }
}

/// Solves the symmetric positive definite banded system `a x = b` in place (`a[i][k]` holds
/// A(i, i + k) for k ≤ bandwidth), by Cholesky. Returns `false` if it is not positive definite.
fn banded_cholesky_solve(a: &mut [Vec<f64>], b: &mut [f64]) -> bool {
    let n = b.len();
    let w = a.first().map_or(0, |r| r.len() - 1);
    // Factor: A = L Lᵀ with L stored transposed in `a` (row i holds L(i + k, i)).
    for i in 0..n {
        for k in 1..=w.min(i) {
            let j = i - k; // row j contributes to row i
            let lji = a[j][k];
            for m in 0..=w - k {
                if i + m < n && k + m <= w {
                    a[i][m] -= lji * a[j][k + m];
                }
            }
        }
        let d = a[i][0];
        if d <= 0.0 || !d.is_finite() {
            return false;
        }
        let s = d.sqrt();
        for v in a[i].iter_mut() {
            *v /= s;
        }
    }
    // Forward: L y = b.
    for i in 0..n {
        for k in 1..=w.min(i) {
            b[i] -= a[i - k][k] * b[i - k];
        }
        b[i] /= a[i][0];
    }
    // Backward: Lᵀ x = y.
    for i in (0..n).rev() {
        for k in 1..=w {
            if i + k < n {
                b[i] -= a[i][k] * b[i + k];
            }
        }
        b[i] /= a[i][0];
    }
    true
}

/// Adds λ Σ‖x_{t−1} − 2x_t + x_{t+1}‖² over a run of `n` frames of `dim`-vectors to a banded
/// matrix laid out frame-major (index t·dim + c).
fn add_second_differences(a: &mut [Vec<f64>], n: usize, dim: usize, lambda: f64) {
    let coeff = [1.0, -2.0, 1.0];
    for t in 1..n.saturating_sub(1) {
        for (p, cp) in coeff.iter().enumerate() {
            for (q, cq) in coeff.iter().enumerate() {
                let (fp, fq) = (t - 1 + p, t - 1 + q);
                if fq < fp {
                    continue;
                }
                for c in 0..dim {
                    a[fp * dim + c][(fq - fp) * dim] += lambda * cp * cq;
                }
            }
        }
    }
}

/// Smooths a run of vectors: argmin Σ ‖x_t − x̂_t‖² + λ Σ ‖Δ² x‖². The components are
/// independent, so each is its own pentadiagonal system.
fn smooth(values: &[Vec<f64>], lambda: f64) -> Vec<Vec<f64>> {
    let n = values.len();
    let dim = values.first().map_or(0, |v| v.len());
    if n < 3 || lambda == 0.0 {
        return values.to_vec();
    }
    let mut out = values.to_vec();
    for c in 0..dim {
        let mut a = vec![vec![0.0; 3]; n];
        let mut b: Vec<f64> = values.iter().map(|v| v[c]).collect();
        for row in a.iter_mut() {
            row[0] = 1.0;
        }
        add_second_differences(&mut a, n, 1, lambda);
        if banded_cholesky_solve(&mut a, &mut b) {
            for (o, x) in out.iter_mut().zip(b) {
                o[c] = x;
            }
        }
    }
    out
}

/// Runs of consecutive frames: index ranges into the track.
fn runs(frames: &[usize]) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..=frames.len() {
        if i == frames.len() || frames[i] != frames[i - 1] + 1 {
            out.push(start..i);
            start = i;
        }
    }
    out
}

/// The static scene the bodies must agree with: the support surface of the scene stage's cloud.
pub struct SceneConstraint {
    pub support: Support,
    pub query: SupportQuery,
    /// Vertices of the left and right foot.
    pub feet: [Vec<usize>; 2],
}

impl SceneConstraint {
    pub fn new(model: &BodyModel, support: Support) -> Self {
        Self {
            support,
            query: SupportQuery::default(),
            feet: foot_vertices(model),
        }
    }
}

/// What a refinement did, for the stage's summary.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RefineReport {
    /// Foot-contact rows in the last scene iteration of every run.
    pub contact_rows: usize,
}

/// How many (frame, joint) rotations of a track are beyond `JOINT_RANGE_RAD`.
pub fn joints_beyond_range(track: &BodyTrack) -> usize {
    track
        .params
        .iter()
        .map(|p| {
            p.body_pose
                .iter()
                .zip(&JOINT_RANGE_RAD)
                .filter(|(r, l)| r.length() > **l + 1e-9)
                .count()
        })
        .sum()
}

/// Largest rotation angle (radians) of each of the 23 body joints in a human range, SMPL order
/// (hips, spine1, knees, spine2, ankles, spine3, feet, neck, collars, head, shoulders, elbows,
/// wrists, hands); generous bounds after the ranges of motion in clinical tables, since only
/// the magnitude of the axis-angle is bounded, not each direction.
pub const JOINT_RANGE_RAD: [f64; BODY_JOINTS] = [
    2.1, 2.1, 0.8, 2.6, 2.6, 0.8, 0.9, 0.9, 0.8, 0.6, 0.6, 0.9, 0.6, 0.6, 0.8, 2.6, 2.6, 2.6, 2.6,
    1.4, 1.4, 0.8, 0.8,
];

/// One extra row of the pelvis system: `normal · x_k = target`, with a weight.
#[derive(Clone, Copy, Debug)]
struct PelvisRow {
    k: usize,
    normal: DVec3,
    target: f64,
    weight: f64,
    contact: bool,
}

/// Solves a run's pelvis positions: per frame the image-plane data term (weak along `rays[k]`),
/// the extra rows, and the acceleration penalty, as one banded system.
fn solve_pelvis(
    measured: &[DVec3],
    rays: &[DVec3],
    rows: &[PelvisRow],
    params: &RefineParams,
) -> Option<Vec<DVec3>> {
    let (n, dim) = (measured.len(), 3);
    let mut a = vec![vec![0.0; 2 * dim + 1]; n * dim];
    let mut b = vec![0.0; n * dim];
    let mut add_block = |k: usize, m: DMat3, rhs: DVec3| {
        for r in 0..3 {
            for c in r..3 {
                a[k * dim + r][c - r] += m.col(c)[r];
            }
            b[k * dim + r] += rhs[r];
        }
    };
    for (k, (x, ray)) in measured.iter().zip(rays).enumerate() {
        let m = DMat3::IDENTITY
            - DMat3::from_cols(*ray * ray.x, *ray * ray.y, *ray * ray.z)
                * (1.0 - params.depth_weight);
        add_block(k, m, m * *x);
    }
    for r in rows {
        let nn = DMat3::from_cols(
            r.normal * r.normal.x,
            r.normal * r.normal.y,
            r.normal * r.normal.z,
        ) * r.weight;
        add_block(r.k, nn, r.normal * (r.weight * r.target));
    }
    add_second_differences(&mut a, n, dim, params.accel_weight);
    banded_cholesky_solve(&mut a, &mut b).then(|| {
        (0..n)
            .map(|k| DVec3::new(b[k * dim], b[k * dim + 1], b[k * dim + 2]))
            .collect()
    })
}

/// The scene rows of a run at the current pelvis positions: each foot that barely moves rests on
/// the surface under its sole; a body whose deepest vertex is below the surface is lifted by as
/// much. `relative[k]` holds frame k's vertices and joints relative to its pelvis.
/// A frame's posed body relative to its pelvis, only what the scene rows read: every
/// `PENETRATION_STRIDE`-th vertex, the soles' vertices (`SceneConstraint::feet`) and the joints.
/// A whole mesh per frame would be 165 kB, 1.5 GB for a 9,000-frame track.
struct RelativeBody {
    strided: Vec<DVec3>,
    soles: [Vec<DVec3>; 2],
    joints: Vec<DVec3>,
}

impl RelativeBody {
    fn new(model: &BodyModel, scene: &SceneConstraint, p: &crate::core::BodyParams) -> Self {
        let posed = model.forward(p, false);
        let p0 = posed.joints[0];
        let rel = |v: &DVec3| *v - p0;
        Self {
            strided: posed
                .vertices
                .iter()
                .step_by(PENETRATION_STRIDE)
                .map(rel)
                .collect(),
            soles: scene.feet.each_ref().map(|idx| {
                idx.iter()
                    .filter_map(|&v| posed.vertices.get(v))
                    .map(rel)
                    .collect()
            }),
            joints: posed.joints.iter().map(rel).collect(),
        }
    }
}

fn scene_rows(
    scene: &SceneConstraint,
    relative: &[RelativeBody],
    pelvis: &[DVec3],
    rays: &[DVec3],
    params: &RefineParams,
) -> Vec<PelvisRow> {
    let up = scene.support.up();
    let n = pelvis.len();
    let foot = |k: usize, j: usize| {
        relative[k]
            .joints
            .get(j)
            .map_or(pelvis[k], |r| *r + pelvis[k])
    };
    let frame_rows = |k: usize| {
        let mut rows = Vec::new();
        let (prev, next) = (k.saturating_sub(1), (k + 1).min(n - 1));
        for (side, chain) in FEET.iter().enumerate() {
            let speed = (foot(next, chain[1]) - foot(prev, chain[1])).length()
                / (next - prev).max(1) as f64;
            if speed > params.contact_m_per_frame || params.contact_weight == 0.0 {
                continue;
            }
            let sole = relative[k].soles[side]
                .iter()
                .map(|r| *r + pelvis[k])
                .min_by(|a, b| up.dot(*a).total_cmp(&up.dot(*b)));
            let Some(sole) = sole else { continue };
            if let Some(h) = scene.support.height_at(sole, &scene.query) {
                let gap = up.dot(sole) - h;
                rows.push(across_ray(
                    PelvisRow {
                        k,
                        normal: up,
                        target: up.dot(pelvis[k]) - gap,
                        weight: params.contact_weight,
                        contact: true,
                    },
                    pelvis[k],
                    rays[k],
                ));
            }
        }
        if params.penetration_weight > 0.0 {
            let vertices: Vec<DVec3> = relative[k].strided.iter().map(|r| *r + pelvis[k]).collect();
            let depth = penetration(&scene.support, &vertices, 1, &scene.query);
            if depth > 0.0 {
                rows.push(across_ray(
                    PelvisRow {
                        k,
                        normal: up,
                        target: up.dot(pelvis[k]) + depth,
                        weight: params.penetration_weight,
                        contact: false,
                    },
                    pelvis[k],
                    rays[k],
                ));
            }
        }
        rows
    };
    (0..n).into_par_iter().flat_map_iter(frame_rows).collect()
}

/// A height row (`up · x = target`) turned into the same height change made across the viewing
/// ray: along the ray the pelvis is nearly free (`depth_weight`), and a ray that meets the floor at
/// a grazing angle would turn a centimetre of floor error into decimetres of depth.
fn across_ray(row: PelvisRow, x: DVec3, ray: DVec3) -> PelvisRow {
    let perp = row.normal - ray * row.normal.dot(ray);
    let len = perp.length();
    if len < 0.3 {
        return row;
    }
    let dir = perp / len;
    let rise = row.target - row.normal.dot(x);
    PelvisRow {
        normal: dir,
        target: dir.dot(x) + rise / len,
        ..row
    }
}

/// Every this many vertices are tested for penetration (the bundled mesh is dense; a sole or a
/// hand is still sampled at about 2 cm).
pub const PENETRATION_STRIDE: usize = 8;

/// The deepest penetration of a track's bodies into the scene, per frame (metres).
pub fn track_penetration(
    model: &BodyModel,
    track: &BodyTrack,
    scene: &SceneConstraint,
) -> Vec<f64> {
    // One body at a time: a whole track's meshes would be 165 kB a frame.
    track
        .params
        .par_iter()
        .map(|p| {
            penetration(
                &scene.support,
                &model.forward(p, false).vertices,
                PENETRATION_STRIDE,
                &scene.query,
            )
        })
        .collect()
}

/// The rotations of frames `run` of `track` into `out`: sign-continuous unit quaternions of Φ and
/// the 23 joints, smoothed (accelerations penalised), renormalised; then each joint's angle beyond
/// its human range pulled back.
fn refine_rotations(
    track: &BodyTrack,
    out: &mut BodyTrack,
    run: std::ops::Range<usize>,
    params: &RefineParams,
) {
    let n = run.len();
    // Rotations: sign-continuous unit quaternions of Φ and the 23 joints, smoothed, renormalised.
    let mut quats: Vec<Vec<f64>> = Vec::with_capacity(n);
    let mut prev: Option<Vec<DQuat>> = None;
    for i in run.clone() {
        let p = &track.params[i];
        let mut qs: Vec<DQuat> = std::iter::once(p.global_orient)
            .chain(p.body_pose.iter().copied())
            .map(quat_from_axis_angle)
            .collect();
        if let Some(pr) = &prev {
            for (q, b) in qs.iter_mut().zip(pr) {
                if q.dot(*b) < 0.0 {
                    *q = -*q;
                }
            }
        }
        quats.push(qs.iter().flat_map(|q| q.to_array()).collect());
        prev = Some(qs);
    }
    let quats = smooth(&quats, params.rotation_accel_weight);
    for (k, i) in run.clone().enumerate() {
        let q = &quats[k];
        let rot = |j: usize| {
            axis_angle_from_quat(
                DQuat::from_xyzw(q[4 * j], q[4 * j + 1], q[4 * j + 2], q[4 * j + 3]).normalize(),
            )
        };
        out.params[i].global_orient = rot(0);
        for j in 0..BODY_JOINTS {
            out.params[i].body_pose[j] = rot(j + 1);
        }
    }

    // Pose prior: each joint's rotation angle beyond its human range is pulled back, the
    // closed-form minimiser of (a − â)² + w (a − limit)² along the joint's own axis.
    if params.pose_prior_weight > 0.0 {
        for i in run.clone() {
            for (j, r) in out.params[i].body_pose.iter_mut().enumerate() {
                let (angle, limit) = (r.length(), JOINT_RANGE_RAD[j]);
                if angle > limit {
                    *r *= (limit + (angle - limit) / (1.0 + params.pose_prior_weight)) / angle;
                }
            }
        }
    }
}

/// Refines one placed (world-frame) track; `world_from_cam[f]` is frame f's camera; `scene`, when
/// given, adds the feet-contact and no-penetration rows.
pub fn refine_track(
    model: &BodyModel,
    track: &BodyTrack,
    world_from_cam: &[Se3],
    scene: Option<&SceneConstraint>,
    params: &RefineParams,
) -> (BodyTrack, RefineReport) {
    let mut out = track.clone();
    let mut report = RefineReport::default();
    if params.backend != RefineBackend::Optimize {
        return (out, report);
    }
    for run in runs(&track.frame_ids) {
        let n = run.len();
        if n < 3 {
            continue;
        }
        refine_rotations(track, &mut out, run.clone(), params);

        // Pelvis: data across the viewing ray, weak along it, accelerations penalised; then, with
        // a scene, the feet in contact and the deepest vertices as extra rows, re-solved.
        let mut measured = Vec::with_capacity(n);
        let mut rays = Vec::with_capacity(n);
        for i in run.clone() {
            let f = track.frame_ids[i];
            let x = model.joints(&track.params[i])[0];
            measured.push(x);
            let centre = world_from_cam.get(f).map_or(DVec3::ZERO, |g| g.translation);
            rays.push((x - centre).try_normalize().unwrap_or(DVec3::Z));
        }
        let mut pelvis = solve_pelvis(&measured, &rays, &[], params);
        if let (Some(scene), Some(first)) = (scene, pelvis.clone()) {
            // Rotations are final: the posed body relative to its pelvis, once per frame.
            let relative: Vec<RelativeBody> = out.params[run.clone()]
                .par_iter()
                .map(|p| RelativeBody::new(model, scene, p))
                .collect();
            let mut current = first;
            let mut last_contacts = 0;
            for _ in 0..params.scene_iterations {
                let rows = scene_rows(scene, &relative, &current, &rays, params);
                last_contacts = rows.iter().filter(|r| r.contact).count();
                match solve_pelvis(&measured, &rays, &rows, params) {
                    Some(x) => current = x,
                    None => break,
                }
            }
            report.contact_rows += last_contacts;
            pelvis = Some(current);
        }
        if let Some(x) = pelvis {
            for (k, i) in run.clone().enumerate() {
                if x[k].is_finite() {
                    // The pelvis moved by the change of Γ (after the new orientation was set,
                    // the pelvis is Γ + J_0(β): it does not depend on the rotations).
                    out.params[i].transl += x[k] - measured[k];
                }
            }
        }
    }
    (out, report)
}

#[cfg(test)]
mod tests;
