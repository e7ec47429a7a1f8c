//! The skeleton rig of one track, shared by the glTF and USD writers: the shaped rest mesh
//! T̄ + B_S(β̄) with one shape β̄ per track (formats skin one rest mesh), the rest joints J(β̄), at
//! most 4 skinning influences per vertex, and per frame the joints' local rotations (Φ for the
//! pelvis, θ below) and the pelvis's local translation J_0(β̄) + Γ (SMPL's V = LBS(...) + Γ, §3.1.2).
//! Everything is in the exported +Y-up frame: positions p ↦ C p, rotations R ↦ C R Cᵀ.

use glam::{DQuat, DVec3, Vec3};

use crate::body::BodyModel;
use crate::core::BodyTrack;
use crate::core::rotation::quat_from_axis_angle;
use crate::core::sequence::NUM_BETAS;

/// The most joints that influence one vertex in the exported skins (glTF's JOINTS_0/WEIGHTS_0).
pub const MAX_INFLUENCES: usize = 4;

/// The pose of a rig at one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct RigKey {
    pub frame: usize,
    /// Local rotation of every joint (parent frame), sign-continuous over the keys.
    pub rotations: Vec<DQuat>,
    /// Local translation of the pelvis (its parent is the scene root): J_0(β̄) + Γ, converted.
    pub root_translation: DVec3,
}

#[derive(Clone, Debug)]
pub struct Rig {
    pub id: u32,
    pub betas: [f64; NUM_BETAS],
    pub rest_vertices: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    /// Triangles wound counter-clockwise seen from outside (glTF's and USD's front faces).
    pub faces: Vec<[u32; 3]>,
    /// Rest positions of the joints in the exported frame.
    pub rest_joints: Vec<DVec3>,
    pub parents: Vec<i32>,
    pub joint_names: Vec<String>,
    /// Per vertex: up to 4 (joint, weight) pairs, weights summing to 1, unused slots (0, 0.0).
    pub influences: Vec<[(u16, f32); MAX_INFLUENCES]>,
    pub keys: Vec<RigKey>,
    /// Largest vertex offset between a frame's own shape β_t and β̄ (0 for one shape per track).
    pub shape_deviation_m: f64,
    /// Largest skinning weight a vertex lost to the 4-influence limit (0 for the bundled model).
    pub dropped_weight: f64,
}

impl Rig {
    /// `c` is the rotation from the world frame to the exported frame.
    pub fn new(model: &BodyModel, track: &BodyTrack, c: DQuat) -> Self {
        let n = track.len().max(1) as f64;
        let mut betas = [0.0; NUM_BETAS];
        for p in &track.params {
            for (b, v) in betas.iter_mut().zip(p.betas) {
                *b += v / n;
            }
        }
        let shaped = model.shaped_vertices(&betas);
        let rest_joints: Vec<DVec3> = model
            .rest_joints(&betas)
            .into_iter()
            .map(|j| c * j)
            .collect();
        let rest_vertices: Vec<Vec3> = shaped.iter().map(|v| (c * *v).as_vec3()).collect();
        let (faces, normals) = outward_faces_and_normals(&rest_vertices, &model.faces);
        let (influences, dropped_weight) = limit_influences(&model.skin);

        let cq = c;
        let ci = c.inverse();
        let nj = model.num_joints();
        let mut keys: Vec<RigKey> = Vec::with_capacity(track.len());
        for (&frame, p) in track.frame_ids.iter().zip(&track.params) {
            let mut rotations: Vec<DQuat> = (0..nj)
                .map(|j| match j {
                    0 => quat_from_axis_angle(p.global_orient),
                    j if j <= p.body_pose.len() => quat_from_axis_angle(p.body_pose[j - 1]),
                    _ => DQuat::IDENTITY,
                })
                .map(|q| (cq * q * ci).normalize())
                .collect();
            if let Some(prev) = keys.last() {
                for (q, before) in rotations.iter_mut().zip(&prev.rotations) {
                    if q.dot(*before) < 0.0 {
                        *q = -*q;
                    }
                }
            }
            keys.push(RigKey {
                frame,
                rotations,
                root_translation: rest_joints[0] + c * p.transl,
            });
        }

        let shape_deviation_m = shape_deviation(model, track, &betas);
        let joint_names = (0..nj)
            .map(|j| {
                crate::body::model::JOINT_NAMES
                    .get(j)
                    .map_or_else(|| format!("joint_{j:02}"), |s| (*s).to_owned())
            })
            .collect();
        Self {
            id: track.id,
            betas,
            rest_vertices,
            normals,
            faces,
            rest_joints,
            parents: model.parents.clone(),
            joint_names,
            influences,
            keys,
            shape_deviation_m,
            dropped_weight,
        }
    }

    /// The joints whose parent is `j`, in index order.
    pub fn children(&self, j: usize) -> impl Iterator<Item = usize> + '_ {
        (0..self.parents.len()).filter(move |&c| self.parents[c] == j as i32)
    }

    /// Local rest translation of joint `j` (relative to its parent; the pelvis: its rest position).
    pub fn rest_local_translation(&self, j: usize) -> DVec3 {
        match self.parents[j] {
            p if p < 0 => self.rest_joints[j],
            p => self.rest_joints[j] - self.rest_joints[p as usize],
        }
    }

    /// The frames of `frames` where the track appears or disappears, with whether it is present
    /// from there on (the first frame always listed): visibility keys for the writers.
    pub fn presence_changes(&self, frames: std::ops::Range<usize>) -> Vec<(usize, bool)> {
        let mut out: Vec<(usize, bool)> = Vec::new();
        for f in frames {
            let present = self.keys.binary_search_by_key(&f, |k| k.frame).is_ok();
            if out.last().is_none_or(|l| l.1 != present) {
                out.push((f, present));
            }
        }
        out
    }

    /// The joint's path from the root, `pelvis/left_hip/left_knee` (USD's joint tokens).
    pub fn joint_path(&self, j: usize) -> String {
        let mut chain = vec![self.joint_names[j].as_str()];
        let mut k = self.parents[j];
        while k >= 0 {
            chain.push(&self.joint_names[k as usize]);
            k = self.parents[k as usize];
        }
        chain.reverse();
        chain.join("/")
    }
}

/// Keeps each vertex's 4 strongest influences, renormalised; returns the largest weight dropped.
fn limit_influences(skin: &[Vec<(u16, f64)>]) -> (Vec<[(u16, f32); MAX_INFLUENCES]>, f64) {
    let mut dropped: f64 = 0.0;
    let out = skin
        .iter()
        .map(|w| {
            let mut w = w.clone();
            w.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
            let kept: f64 = w.iter().take(MAX_INFLUENCES).map(|x| x.1).sum();
            let total: f64 = w.iter().map(|x| x.1).sum();
            dropped = dropped.max(total - kept);
            let mut slots = [(0u16, 0.0f32); MAX_INFLUENCES];
            for (slot, &(j, wt)) in slots.iter_mut().zip(w.iter().take(MAX_INFLUENCES)) {
                *slot = (j, (wt / kept.max(f64::MIN_POSITIVE)) as f32);
            }
            // Float weights must sum to 1 within the formats' tolerance: put the rounding on the
            // largest one.
            let sum: f32 = slots.iter().map(|s| s.1).sum();
            slots[0].1 += 1.0 - sum;
            slots
        })
        .collect();
    (out, dropped)
}

/// Area-weighted vertex normals, with the triangles re-wound if the model's winding points inward.
fn outward_faces_and_normals(vertices: &[Vec3], faces: &[[u32; 3]]) -> (Vec<[u32; 3]>, Vec<Vec3>) {
    let mut normals = vec![Vec3::ZERO; vertices.len()];
    for f in faces {
        let [a, b, c] = f.map(|i| vertices[i as usize]);
        let n = (b - a).cross(c - a);
        for &i in f {
            normals[i as usize] += n;
        }
    }
    let centre = vertices.iter().copied().sum::<Vec3>() / vertices.len().max(1) as f32;
    let outward: f32 = normals
        .iter()
        .zip(vertices)
        .map(|(n, v)| n.dot(*v - centre))
        .sum();
    let flip = outward < 0.0;
    let faces = if flip {
        faces.iter().map(|&[a, b, c]| [a, c, b]).collect()
    } else {
        faces.to_vec()
    };
    let normals = normals
        .into_iter()
        .map(|n| if flip { -n } else { n }.try_normalize().unwrap_or(Vec3::Y))
        .collect();
    (faces, normals)
}

/// max over frames and vertices of |B_S(β_t) − B_S(β̄)| (the shape blend is linear in β).
fn shape_deviation(model: &BodyModel, track: &BodyTrack, mean: &[f64; NUM_BETAS]) -> f64 {
    let mut distinct: Vec<[f64; NUM_BETAS]> = Vec::new();
    for p in &track.params {
        let d: [f64; NUM_BETAS] = std::array::from_fn(|b| p.betas[b] - mean[b]);
        if d.iter().any(|x| x.abs() > 1e-12) && !distinct.contains(&d) {
            distinct.push(d);
        }
    }
    let nb = model.num_betas;
    distinct
        .iter()
        .map(|d| {
            (0..model.num_vertices())
                .map(|v| {
                    model.shapedirs[v * nb..(v + 1) * nb]
                        .iter()
                        .zip(d)
                        .map(|(s, x)| *s * *x)
                        .sum::<DVec3>()
                        .length()
                })
                .fold(0.0, f64::max)
        })
        .fold(0.0, f64::max)
}
