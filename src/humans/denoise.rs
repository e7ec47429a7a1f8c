//! The `onnx` refinement backend: the paper's Scene-aware SMPL Denoiser (§3.3.2, eqs. for z^SMPL
//! and the prediction heads P_Φ, P_θ, P_β, P_Γ) run with ONNX Runtime on the user's trained
//! weights. This module only packs tensors and applies the residuals; the network is the user's
//! file, checked against [`DENOISER`] (docs/MODELS.md; the PyTorch reference definition is
//! tools/denoiser_reference.py).
//!
//! Each run of consecutive frames of a track is cut into windows of T = 100 frames (stride 50; a
//! shorter run is padded by repeating its last frame, marked invalid). Per frame the input row is
//! [q(Φ^w) (4), q(θ_j) (23 × 4), β (10), Γ^w (3)] with quaternions as (w, x, y, z), and the scene
//! input holds L points of that frame's dynamic cloud (x, y, z, r, g, b, human). Positions are
//! given relative to the window's first Γ (the network sees local coordinates, as the paper's
//! windows of a long trajectory must). Outputs are applied as the paper's heads define them:
//! Φ₁ = P_Φ ⊗ Φ₀ and θ₁ = P_θ ⊗ θ₀ (quaternion products, residual on the left), β₁ = P_β + β₀,
//! Γ₁ = P_Γ + Γ₀. Each frame takes the output of the window it is most central in.

use glam::{DQuat, DVec3};

use crate::core::rotation::{axis_angle_from_quat, quat_from_axis_angle};
use crate::core::sequence::BODY_JOINTS;
use crate::core::{BodyParams, BodyTrack};
use crate::onnx::{Contract, Dim, Elem, Model, OnnxError, TensorSpec};

/// Frames per window.
pub const WINDOW: usize = 100;
/// Values per frame of the `smpl` input: 4 + 23 × 4 + 10 + 3.
pub const SMPL_FEATURES: usize = 4 + BODY_JOINTS * 4 + 10 + 3;
/// Channels per scene point: x, y, z, r, g, b (0–1), human (0 or 1).
pub const SCENE_CHANNELS: usize = 7;

const W: Dim = Dim::Fixed(WINDOW as i64);

/// The contract of a denoiser model.
pub const DENOISER: Contract = Contract {
    name: "scene-aware denoiser",
    inputs: &[
        TensorSpec {
            name: "smpl",
            dims: &[Dim::Fixed(1), W, Dim::Fixed(SMPL_FEATURES as i64)],
            meaning: "noisy world-frame bodies per frame: q(Φ) wxyz, 23 × q(θ) wxyz, β (10), Γ − Γ of the window's first frame (m)",
            elem: Elem::F32,
        },
        TensorSpec {
            name: "valid",
            dims: &[Dim::Fixed(1), W],
            meaning: "1 for a frame of the track, 0 for padding",
            elem: Elem::F32,
        },
        TensorSpec {
            name: "scene",
            dims: &[
                Dim::Fixed(1),
                W,
                Dim::Any("L"),
                Dim::Fixed(SCENE_CHANNELS as i64),
            ],
            meaning: "L points of each frame's cloud: x, y, z relative to the window's first Γ (m), r, g, b in 0–1, human 0/1",
            elem: Elem::F32,
        },
    ],
    outputs: &[
        TensorSpec {
            name: "d_global_orient",
            dims: &[Dim::Fixed(1), W, Dim::Fixed(4)],
            meaning: "P_Φ, quaternion wxyz: Φ₁ = P_Φ ⊗ Φ₀",
            elem: Elem::F32,
        },
        TensorSpec {
            name: "d_body_pose",
            dims: &[
                Dim::Fixed(1),
                W,
                Dim::Fixed(BODY_JOINTS as i64),
                Dim::Fixed(4),
            ],
            meaning: "P_θ per joint, quaternion wxyz: θ₁ = P_θ ⊗ θ₀",
            elem: Elem::F32,
        },
        TensorSpec {
            name: "d_betas",
            dims: &[Dim::Fixed(1), W, Dim::Fixed(10)],
            meaning: "P_β: β₁ = P_β + β₀",
            elem: Elem::F32,
        },
        TensorSpec {
            name: "d_transl",
            dims: &[Dim::Fixed(1), W, Dim::Fixed(3)],
            meaning: "P_Γ (m): Γ₁ = P_Γ + Γ₀",
            elem: Elem::F32,
        },
    ],
};

fn wxyz(q: DQuat) -> [f32; 4] {
    [q.w as f32, q.x as f32, q.y as f32, q.z as f32]
}

fn quat(v: &[f32]) -> Option<DQuat> {
    let q = DQuat::from_xyzw(
        f64::from(v[1]),
        f64::from(v[2]),
        f64::from(v[3]),
        f64::from(v[0]),
    );
    (q.length_squared() > 1e-12).then(|| q.normalize())
}

/// The points per frame a model takes: its own fixed L, else `preferred`.
pub fn scene_points_per_frame(model: &Model, preferred: usize) -> usize {
    match model.input_shape(2).get(2) {
        Some(&l) if l > 0 => l as usize,
        _ => preferred,
    }
}

/// Windows (start, valid length) covering `n` frames.
fn windows(n: usize) -> Vec<(usize, usize)> {
    if n <= WINDOW {
        return vec![(0, n)];
    }
    let mut out: Vec<(usize, usize)> = (0..)
        .map(|k| k * WINDOW / 2)
        .take_while(|s| s + WINDOW <= n)
        .map(|s| (s, WINDOW))
        .collect();
    if out.last().is_some_and(|(s, _)| s + WINDOW < n) {
        out.push((n - WINDOW, WINDOW));
    }
    out
}

/// Denoises a placed track. `frame_points(f)` gives frame f's scene points (exactly
/// One frame's result from one window: its distance to the window's centre, the rotations (root
/// first), the shape and the translation.
type WindowRow = (usize, [DQuat; 1 + BODY_JOINTS], [f64; 10], DVec3);

/// `points_per_frame` of them, world frame).
pub fn denoise_track(
    model: &Model,
    track: &BodyTrack,
    points_per_frame: usize,
    frame_points: &dyn Fn(usize) -> Vec<[f32; SCENE_CHANNELS]>,
) -> Result<BodyTrack, OnnxError> {
    let mut out = track.clone();
    let mut start = 0;
    for i in 1..=track.len() {
        if i == track.len() || track.frame_ids[i] != track.frame_ids[i - 1] + 1 {
            denoise_run(
                model,
                track,
                &mut out,
                start..i,
                points_per_frame,
                frame_points,
            )?;
            start = i;
        }
    }
    Ok(out)
}

/// The network's inputs for the window of `len` frames from `first` (padded to WINDOW by repeating
/// the last frame, which `valid` marks): each frame's rotations as quaternions, shape and
/// translation relative to `origin`, and its scene points relative to `origin`.
fn window_inputs(
    track: &BodyTrack,
    first: usize,
    len: usize,
    origin: DVec3,
    (points_per_frame, frame_points): (usize, &dyn Fn(usize) -> Vec<[f32; SCENE_CHANNELS]>),
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut smpl = Vec::with_capacity(WINDOW * SMPL_FEATURES);
    let mut valid = Vec::with_capacity(WINDOW);
    let mut scene = Vec::with_capacity(WINDOW * points_per_frame * SCENE_CHANNELS);
    for t in 0..WINDOW {
        let i = first + t.min(len - 1);
        let p = &track.params[i];
        smpl.extend(wxyz(quat_from_axis_angle(p.global_orient)));
        for r in &p.body_pose {
            smpl.extend(wxyz(quat_from_axis_angle(*r)));
        }
        smpl.extend((0..10).map(|b| p.betas.get(b).copied().unwrap_or(0.0) as f32));
        smpl.extend((p.transl - origin).to_array().map(|v| v as f32));
        valid.push(if t < len { 1.0 } else { 0.0 });
        let pts = frame_points(track.frame_ids[i]);
        for l in 0..points_per_frame {
            let mut c = pts.get(l).copied().unwrap_or([0.0; SCENE_CHANNELS]);
            for (v, o) in c.iter_mut().zip(origin.to_array()) {
                *v -= o as f32;
            }
            scene.extend(c);
        }
    }
    (smpl, valid, scene)
}

/// Window row `t`'s residuals (orientation, pose, shape, translation outputs) applied to `p`:
/// the rotations, the shape and the translation; `None` where a residual quaternion is zero.
fn apply_residuals(
    p: &BodyParams,
    t: usize,
    [d_orient, d_pose, d_betas, d_transl]: [&[f32]; 4],
) -> Option<([DQuat; 1 + BODY_JOINTS], [f64; 10], DVec3)> {
    let mut rots = [DQuat::IDENTITY; 1 + BODY_JOINTS];
    rots[0] =
        (quat(&d_orient[t * 4..t * 4 + 4])? * quat_from_axis_angle(p.global_orient)).normalize();
    for (j, r) in p.body_pose.iter().enumerate() {
        let o = (t * BODY_JOINTS + j) * 4;
        rots[j + 1] = (quat(&d_pose[o..o + 4])? * quat_from_axis_angle(*r)).normalize();
    }
    let mut betas = [0.0; 10];
    for (b, v) in betas.iter_mut().enumerate() {
        *v = p.betas.get(b).copied().unwrap_or(0.0) + f64::from(d_betas[t * 10 + b]);
    }
    let dt = DVec3::new(
        f64::from(d_transl[t * 3]),
        f64::from(d_transl[t * 3 + 1]),
        f64::from(d_transl[t * 3 + 2]),
    );
    Some((rots, betas, p.transl + dt))
}

fn denoise_run(
    model: &Model,
    track: &BodyTrack,
    out: &mut BodyTrack,
    run: std::ops::Range<usize>,
    points_per_frame: usize,
    frame_points: &dyn Fn(usize) -> Vec<[f32; SCENE_CHANNELS]>,
) -> Result<(), OnnxError> {
    let n = run.len();
    let ws = windows(n);
    // For each frame of the run: (distance to its window's centre, window result row).
    let mut best: Vec<Option<WindowRow>> = vec![None; n];
    for &(ws_start, len) in &ws {
        let origin = track.params[run.start + ws_start].transl;
        let (smpl, valid, scene) = window_inputs(
            track,
            run.start + ws_start,
            len,
            origin,
            (points_per_frame, frame_points),
        );
        let outputs = model.run(vec![
            (vec![1, WINDOW, SMPL_FEATURES], smpl),
            (vec![1, WINDOW], valid),
            (vec![1, WINDOW, points_per_frame, SCENE_CHANNELS], scene),
        ])?;
        let [(_, d_orient), (_, d_pose), (_, d_betas), (_, d_transl)] = outputs.as_slice() else {
            return Err(OnnxError::Run {
                path: model.path().to_path_buf(),
                message: "wrong number of outputs".into(),
            });
        };
        let centre = ws_start + len / 2;
        for t in 0..len {
            let k = ws_start + t;
            let distance = k.abs_diff(centre);
            if best[k].as_ref().is_some_and(|b| b.0 <= distance) {
                continue;
            }
            let p = &track.params[run.start + k];
            let bad = || OnnxError::Run {
                path: model.path().to_path_buf(),
                message: format!(
                    "frame {}: a residual quaternion is zero",
                    track.frame_ids[run.start + k]
                ),
            };
            let (rots, betas, transl) =
                apply_residuals(p, t, [d_orient, d_pose, d_betas, d_transl]).ok_or_else(bad)?;
            best[k] = Some((distance, rots, betas, transl));
        }
    }
    for (k, b) in best.into_iter().enumerate() {
        let Some((_, rots, betas, transl)) = b else {
            continue;
        };
        let p = &mut out.params[run.start + k];
        p.global_orient = axis_angle_from_quat(rots[0]);
        for j in 0..BODY_JOINTS {
            p.body_pose[j] = axis_angle_from_quat(rots[j + 1]);
        }
        for (dst, src) in p.betas.iter_mut().zip(betas) {
            *dst = src;
        }
        p.transl = transl;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_cover_every_frame_with_overlap() {
        assert_eq!(windows(40), vec![(0, 40)]);
        assert_eq!(windows(100), vec![(0, 100)]);
        assert_eq!(
            windows(230),
            vec![(0, 100), (50, 100), (100, 100), (130, 100)]
        );
        for n in [101, 150, 151, 299, 300] {
            let w = windows(n);
            assert!(
                (0..n).all(|f| w.iter().any(|(s, l)| (*s..s + l).contains(&f))),
                "{n}: {w:?}"
            );
        }
    }
}
