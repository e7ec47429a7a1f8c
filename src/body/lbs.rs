//! Linear blend skinning (SMPL, Loper et al. 2015): V = Σ_k w_k G_k(θ, J(β)) (T̄ + B_S(β) + B_P(θ)),
//! then + Γ. The paper writes it V_nt = SMPL(Φ, θ, β) + Γ (§3.1.2). Global orientation Φ turns the
//! body about its pelvis J_0(β), which is why the world placement (§3.3.1) needs c(β) = J_0(β).

use glam::{DAffine3, DMat3, DVec3};
use rayon::prelude::*;

use super::model::{BodyModel, POSED_JOINTS};
use crate::core::rotation::matrix_from_axis_angle;
use crate::core::sequence::BodyParams;

/// A posed body: vertices and joints in the frame the parameters live in (camera or world).
#[derive(Clone, Debug, PartialEq)]
pub struct Posed {
    pub vertices: Vec<DVec3>,
    pub joints: Vec<DVec3>,
}

impl BodyModel {
    /// T̄ + B_S(β): the shaped rest mesh.
    pub fn shaped_vertices(&self, betas: &[f64]) -> Vec<DVec3> {
        let nb = self.num_betas.min(betas.len());
        self.v_template
            .iter()
            .enumerate()
            .map(|(v, t)| {
                let dirs = &self.shapedirs[v * self.num_betas..v * self.num_betas + nb];
                *t + dirs.iter().zip(betas).map(|(d, b)| *d * *b).sum::<DVec3>()
            })
            .collect()
    }

    /// J(β): rest joint positions of the shaped mesh.
    pub fn rest_joints(&self, betas: &[f64]) -> Vec<DVec3> {
        let nb = self.num_betas.min(betas.len());
        (0..self.num_joints())
            .map(|j| {
                let dirs = &self.joint_shapedirs[j * self.num_betas..j * self.num_betas + nb];
                self.joint_template[j] + dirs.iter().zip(betas).map(|(d, b)| *d * *b).sum::<DVec3>()
            })
            .collect()
    }

    /// Standing height of the shaped rest mesh (its extent along y), metres.
    pub fn stature(&self, betas: &[f64]) -> f64 {
        let v = self.shaped_vertices(betas);
        let (lo, hi) = v.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
            (lo.min(p.y), hi.max(p.y))
        });
        hi - lo
    }

    /// c(β): the pelvis of the shaped rest mesh, the centre Φ rotates about.
    pub fn pelvis(&self, betas: &[f64]) -> DVec3 {
        let nb = self.num_betas.min(betas.len());
        self.joint_template[0]
            + self.joint_shapedirs[..nb]
                .iter()
                .zip(betas)
                .map(|(d, b)| *d * *b)
                .sum::<DVec3>()
    }

    /// Local rotation of every joint: Φ for the pelvis, θ for the 23 below, identity beyond.
    fn local_rotations(&self, params: &BodyParams) -> Vec<DMat3> {
        (0..self.num_joints())
            .map(|j| match j {
                0 => matrix_from_axis_angle(params.global_orient),
                j if j < POSED_JOINTS => matrix_from_axis_angle(params.body_pose[j - 1]),
                _ => DMat3::IDENTITY,
            })
            .collect()
    }

    /// World transforms G_k of every joint (rest joint → posed joint), without Γ.
    fn chain(&self, rotations: &[DMat3], rest: &[DVec3]) -> Vec<DAffine3> {
        let mut g: Vec<DAffine3> = Vec::with_capacity(rest.len());
        for (j, (&r, &jr)) in rotations.iter().zip(rest).enumerate() {
            let parent = self.parents[j];
            let local = if parent < 0 {
                DAffine3::from_mat3_translation(r, jr)
            } else {
                DAffine3::from_mat3_translation(r, jr - rest[parent as usize])
            };
            g.push(if parent < 0 {
                local
            } else {
                g[parent as usize] * local
            });
        }
        g
    }

    /// Posed joint positions only (no skinning), Γ included.
    pub fn joints(&self, params: &BodyParams) -> Vec<DVec3> {
        let rest = self.rest_joints(&params.betas);
        let g = self.chain(&self.local_rotations(params), &rest);
        g.iter().map(|t| t.translation + params.transl).collect()
    }

    /// The posed mesh and joints. `pose_correctives` adds B_P(θ) when the model has posedirs.
    pub fn forward(&self, params: &BodyParams, pose_correctives: bool) -> Posed {
        let mut shaped = self.shaped_vertices(&params.betas);
        let rest = self.rest_joints(&params.betas);
        let rotations = self.local_rotations(params);
        if let (true, Some(posedirs)) = (pose_correctives, &self.posedirs) {
            // SMPL's pose feature: (R_j − I) flattened row-major for the joints below the root.
            let mut feature = Vec::with_capacity(9 * (self.num_joints() - 1));
            for r in &rotations[1..] {
                let m = *r - DMat3::IDENTITY;
                for row in 0..3 {
                    let rr = m.row(row);
                    feature.extend_from_slice(&[rr.x, rr.y, rr.z]);
                }
            }
            let np = feature.len();
            shaped.par_iter_mut().enumerate().for_each(|(v, p)| {
                let dirs = &posedirs[v * np..(v + 1) * np];
                *p += dirs
                    .iter()
                    .zip(&feature)
                    .map(|(d, f)| *d * *f)
                    .sum::<DVec3>();
            });
        }
        let g = self.chain(&rotations, &rest);
        // A_k = G_k with the rest joint removed: x ↦ G_k (x − J_k).
        let a: Vec<DAffine3> = g
            .iter()
            .zip(&rest)
            .map(|(t, j)| DAffine3 {
                matrix3: t.matrix3,
                translation: t.translation - t.matrix3 * *j,
            })
            .collect();
        let transl = params.transl;
        let vertices = shaped
            .par_iter()
            .zip(&self.skin)
            .map(|(p, weights)| {
                let mut m = DMat3::ZERO;
                let mut t = DVec3::ZERO;
                for &(k, w) in weights {
                    let ak = &a[k as usize];
                    m += ak.matrix3 * w;
                    t += ak.translation * w;
                }
                m * *p + t + transl
            })
            .collect();
        let joints = g.iter().map(|t| t.translation + transl).collect();
        Posed { vertices, joints }
    }

    /// `forward` over many frames, in parallel over frames.
    pub fn forward_batch(&self, params: &[BodyParams], pose_correctives: bool) -> Vec<Posed> {
        params
            .par_iter()
            .map(|p| self.forward(p, pose_correctives))
            .collect()
    }
}
