//! Camera-frame bodies from a user-supplied 4DHumans/HMR2.0-style regressor (the paper's source of
//! {Φ^c, θ, β, Γ^c}, §3.1): a square crop around each tracked person goes in, SMPL rotations,
//! shape and a weak-perspective camera (s, t_x, t_y) come out, and the crop's camera becomes a
//! translation in the full image's camera as 4DHumans does it (`cam_crop_to_full`):
//! t_z = 2f / (b s), t_x += 2 (c_x − p_x) / (b s), t_y += 2 (c_y − p_y) / (b s), with b the crop's
//! side and c its centre in pixels, f and p the frame's focal length and principal point (the
//! paper's f = (W + H) / 2 for a video). One shape per track: the per-frame β's median.
//! Contract: [`HMR`] (docs/MODELS.md).

use glam::{DMat3, DVec2, DVec3};

use crate::core::landmarks::LandmarkFrame;
use crate::core::rotation::axis_angle_from_matrix;
use crate::core::sequence::{BODY_JOINTS, NUM_BETAS};
use crate::core::{BodyParams, BodyTrack, Intrinsics, RgbImage};
use crate::onnx::{Contract, Dim, Elem, Model, OnnxError, TensorSpec};

/// The crop side the regressor takes (HMR2.0's 256 × 256).
pub const CROP: usize = 256;

pub const HMR: Contract = Contract {
    name: "body regressor",
    inputs: &[TensorSpec {
        name: "image",
        dims: &[
            Dim::Fixed(1),
            Dim::Fixed(3),
            Dim::Fixed(CROP as i64),
            Dim::Fixed(CROP as i64),
        ],
        meaning: "a square crop around the person (1.2 × the landmarks' extent), RGB, ImageNet mean and std",
        elem: Elem::F32,
    }],
    outputs: &[
        TensorSpec {
            name: "global_orient",
            dims: &[Dim::Fixed(1), Dim::Fixed(1), Dim::Fixed(3), Dim::Fixed(3)],
            meaning: "Φ as a rotation matrix, camera frame (OpenCV axes)",
            elem: Elem::F32,
        },
        TensorSpec {
            name: "body_pose",
            dims: &[
                Dim::Fixed(1),
                Dim::Fixed(BODY_JOINTS as i64),
                Dim::Fixed(3),
                Dim::Fixed(3),
            ],
            meaning: "θ: SMPL's 23 joint rotations as matrices",
            elem: Elem::F32,
        },
        TensorSpec {
            name: "betas",
            dims: &[Dim::Fixed(1), Dim::Fixed(NUM_BETAS as i64)],
            meaning: "β: 10 shape coefficients",
            elem: Elem::F32,
        },
        TensorSpec {
            name: "pred_cam",
            dims: &[Dim::Fixed(1), Dim::Fixed(3)],
            meaning: "weak-perspective camera of the crop: (s, t_x, t_y)",
            elem: Elem::F32,
        },
    ],
};

/// The crop for a person: a square around the landmarks that are visible, 1.2 × their extent
/// (centre and side in pixels); `None` with fewer than 4 visible landmarks.
pub fn crop_box(f: &LandmarkFrame, min_visibility: f32) -> Option<(DVec2, f64)> {
    let pts: Vec<DVec2> = f
        .image
        .iter()
        .zip(&f.visibility)
        .filter(|(p, v)| **v >= min_visibility && p.is_finite())
        .map(|(p, _)| *p)
        .collect();
    if pts.len() < 4 {
        return None;
    }
    let (lo, hi) = crate::core::raster::bounds(pts);
    let side = 1.2 * (hi - lo).max_element();
    (side > 1.0).then_some(((lo + hi) / 2.0, side))
}

/// 4DHumans' `cam_crop_to_full`: the crop's weak-perspective camera as a translation in the frame's
/// camera; `None` for a non-positive scale.
pub fn cam_crop_to_full(
    pred_cam: [f64; 3],
    centre: DVec2,
    side: f64,
    k: &Intrinsics,
) -> Option<DVec3> {
    let bs = side * pred_cam[0];
    if !(bs.is_finite() && bs > 1e-9) {
        return None;
    }
    Some(DVec3::new(
        pred_cam[1] + 2.0 * (centre.x - k.cx) / bs,
        pred_cam[2] + 2.0 * (centre.y - k.cy) / bs,
        2.0 * k.fx / bs,
    ))
}

/// A loaded regressor.
pub struct Regressor {
    model: Model,
}

impl Regressor {
    pub fn load(path: &std::path::Path) -> Result<Self, OnnxError> {
        Ok(Self {
            model: Model::load(path, HMR)?,
        })
    }

    /// The body of the person in the crop (`centre`, `side`) of `frame`, camera frame; `None`
    /// when the regressor's camera is degenerate.
    pub fn regress(
        &self,
        frame: &RgbImage,
        centre: DVec2,
        side: f64,
        k: &Intrinsics,
    ) -> Result<Option<BodyParams>, OnnxError> {
        const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
        const STD: [f32; 3] = [0.229, 0.224, 0.225];
        let n = CROP * CROP;
        let mut input = vec![0f32; 3 * n];
        for y in 0..CROP {
            for x in 0..CROP {
                let p = centre
                    + (DVec2::new(x as f64 + 0.5, y as f64 + 0.5) / CROP as f64 - 0.5) * side;
                // Outside the frame: black, as 4DHumans pads. (The sampler's pixel centres are at +0.5.)
                let rgb = crate::people::mediapipe::sample_rgb(frame, p + 0.5);
                for c in 0..3 {
                    input[c * n + y * CROP + x] = (rgb[c] - MEAN[c]) / STD[c];
                }
            }
        }
        let out = self.model.run(vec![(vec![1, 3, CROP, CROP], input)])?;
        let mat = |d: &[f32]| {
            DMat3::from_cols_array(&std::array::from_fn(|i| f64::from(d[i]))).transpose()
        };
        let (orient, pose, betas, cam) = (&out[0].1, &out[1].1, &out[2].1, &out[3].1);
        let Some(transl) = cam_crop_to_full([0, 1, 2].map(|i| f64::from(cam[i])), centre, side, k)
        else {
            return Ok(None);
        };
        Ok(Some(BodyParams {
            global_orient: axis_angle_from_matrix(mat(&orient[..9])),
            body_pose: std::array::from_fn(|j| {
                axis_angle_from_matrix(mat(&pose[9 * j..9 * j + 9]))
            }),
            betas: std::array::from_fn(|b| f64::from(betas[b])),
            transl,
        }))
    }

    /// A track's bodies: each frame's crop regressed, then one shape (the median β) for all.
    /// `image_of` reads a frame, with the caller's error type (which the network's errors
    /// convert into).
    pub fn track<E: From<OnnxError>>(
        &self,
        id: u32,
        frames: &[LandmarkFrame],
        image_of: &dyn Fn(usize) -> Result<RgbImage, E>,
        k: &Intrinsics,
    ) -> Result<BodyTrack, E> {
        let mut t = BodyTrack {
            id,
            ..Default::default()
        };
        for f in frames {
            let Some((centre, side)) = crop_box(f, 0.5) else {
                continue;
            };
            let img = image_of(f.frame)?;
            if let Some(p) = self
                .regress(&img, centre, side, k)?
                .filter(BodyParams::is_finite)
            {
                t.frame_ids.push(f.frame);
                t.params.push(p);
                t.interpolated.push(false);
            }
        }
        for b in 0..NUM_BETAS {
            let mut v: Vec<f64> = t.params.iter().map(|p| p.betas[b]).collect();
            v.sort_by(f64::total_cmp);
            if let Some(m) = v.get(v.len() / 2).copied() {
                for p in t.params.iter_mut() {
                    p.betas[b] = m;
                }
            }
        }
        Ok(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_crop_camera_becomes_a_full_frame_translation() {
        let k = Intrinsics::default_for(640, 480);
        // A person in a 200 px crop centred on the principal point at s = 0.8: t_z = 2 · 560 / 160.
        let t = cam_crop_to_full([0.8, 0.1, -0.2], DVec2::new(320.0, 240.0), 200.0, &k).unwrap();
        assert!((t - DVec3::new(0.1, -0.2, 7.0)).length() < 1e-12, "{t}");
        // Off-centre crops move the person sideways by their offset at that depth.
        let t = cam_crop_to_full([0.8, 0.0, 0.0], DVec2::new(420.0, 240.0), 200.0, &k).unwrap();
        assert!(
            (t.x - 2.0 * 100.0 / 160.0).abs() < 1e-12 && (t.x / t.z * k.fx - 100.0).abs() < 1e-9,
            "{t}"
        );
        assert!(cam_crop_to_full([0.0, 0.0, 0.0], DVec2::ZERO, 200.0, &k).is_none());
    }
}
