//! The SMPL-family body model and its `.npz` loader. Keys as the field writes them:
//! `v_template (V,3)`, `shapedirs (V,3,B)`, `posedirs (V,3,9(J−1))` (optional: models without
//! pose correctives, such as the bundled one, omit it), `J_regressor (J,V)`, `weights (V,J)`,
//! `kintree_table (2,J)`, `f (F,3)`. Only the first 24 joints are posed (SMPL's body); extra
//! joints of SMPL-H/X files stay at rest. Regressor and weights are stored sparse because
//! skinning and joint regression dominate the cost of every stage that touches bodies.

use std::path::{Path, PathBuf};

use glam::DVec3;

use crate::core::sequence::{BODY_JOINTS, NUM_BETAS};
use crate::io::npz::{self, Npz, NpzError};

/// The joints SMPL pose parameters drive: the pelvis and 23 below it.
pub const POSED_JOINTS: usize = BODY_JOINTS + 1;

/// SMPL's 24 joint names, in kinematic-tree order.
pub const JOINT_NAMES: [&str; POSED_JOINTS] = [
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
];

/// SMPL's kinematic tree (parent of each joint; the pelvis has none).
pub const SMPL_PARENTS: [i32; POSED_JOINTS] = [
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21,
];

const BUNDLED: &[u8] = include_bytes!("../../assets/body/anny_smpl24.npz");

#[derive(Debug, thiserror::Error)]
pub enum BodyModelError {
    #[error(transparent)]
    Npz(#[from] NpzError),
    #[error("{path}: {what}")]
    Invalid { path: PathBuf, what: String },
}

/// An SMPL-family body model.
#[derive(Clone, Debug)]
pub struct BodyModel {
    /// Where it came from (a file, or `<bundled>`).
    pub source: PathBuf,
    pub v_template: Vec<DVec3>,
    /// Shape directions, vertex-major: `shapedirs[v * B + b]` is direction b at vertex v.
    pub shapedirs: Vec<DVec3>,
    pub num_betas: usize,
    /// Pose correctives, vertex-major: `posedirs[v * P + p]` for P = 9 · 23 pose features.
    pub posedirs: Option<Vec<DVec3>>,
    /// Parent of each joint (−1 for the root).
    pub parents: Vec<i32>,
    pub faces: Vec<[u32; 3]>,
    /// Sparse rows of J_regressor: (vertex, weight) per joint.
    pub regressor: Vec<Vec<(u32, f64)>>,
    /// Sparse skinning weights: (joint, weight) per vertex.
    pub skin: Vec<Vec<(u16, f64)>>,
    /// J_regressor · v_template and J_regressor · shapedirs, so joints cost O(J · B).
    pub(crate) joint_template: Vec<DVec3>,
    pub(crate) joint_shapedirs: Vec<DVec3>,
}

/// The parents from row 0 of `kintree_table` (the root's entry is −1 or the uint32 wrap-around),
/// checked to come before their children and to be SMPL's tree over the first 24 joints.
fn parents_of(
    kintree: &ndarray::ArrayD<i64>,
    nj: usize,
    invalid: &dyn Fn(String) -> BodyModelError,
) -> Result<Vec<i32>, BodyModelError> {
    let mut parents = Vec::with_capacity(nj);
    for j in 0..nj {
        let p = kintree[[0, j]];
        let p = if j == 0 || p < 0 || p >= u32::MAX as i64 {
            -1
        } else {
            p as i32
        };
        if j > 0 && (p < 0 || p as usize >= j) {
            return Err(invalid(format!(
                "`kintree_table` gives joint {j} the parent {p}; parents must come before their children"
            )));
        }
        parents.push(p);
    }
    if parents[..POSED_JOINTS] != SMPL_PARENTS {
        return Err(invalid(format!(
            "`kintree_table`'s first 24 parents {:?} are not SMPL's tree {:?}",
            &parents[..POSED_JOINTS],
            SMPL_PARENTS
        )));
    }
    Ok(parents)
}

/// The triangles of `f`, checked to index the `nv` vertices.
fn faces_of(
    faces: &ndarray::ArrayD<i64>,
    nv: usize,
    invalid: &dyn Fn(String) -> BodyModelError,
) -> Result<Vec<[u32; 3]>, BodyModelError> {
    let mut face_list = Vec::with_capacity(faces.shape()[0]);
    for (i, row) in faces.outer_iter().enumerate() {
        let tri = [row[0], row[1], row[2]];
        if tri.iter().any(|&v| v < 0 || v as usize >= nv) {
            return Err(invalid(format!(
                "face {i} = {tri:?} indexes outside the {nv} vertices"
            )));
        }
        face_list.push(tri.map(|v| v as u32));
    }
    Ok(face_list)
}

/// The skinning weights per vertex (non-zero ones), each row checked to sum to 1 and renormalised
/// so that θ = 0 reproduces the template exactly despite f32 storage.
/// The first `count` of a `(vertices, 3, directions)` array's directions, per vertex.
fn directions(a: &ndarray::ArrayD<f64>, count: usize) -> Vec<DVec3> {
    let nv = a.shape()[0];
    let mut out = Vec::with_capacity(nv * count);
    for v in 0..nv {
        for k in 0..count {
            out.push(DVec3::new(a[[v, 0, k]], a[[v, 1, k]], a[[v, 2, k]]));
        }
    }
    out
}

/// The non-zero entries of each row of a `(joints, vertices)` regressor.
fn sparse_rows(j_regressor: &ndarray::ArrayD<f64>) -> Vec<Vec<(u32, f64)>> {
    let (nj, nv) = (j_regressor.shape()[0], j_regressor.shape()[1]);
    (0..nj)
        .map(|j| {
            (0..nv)
                .filter_map(|v| {
                    let w = j_regressor[[j, v]];
                    (w != 0.0).then_some((v as u32, w))
                })
                .collect()
        })
        .collect()
}

fn skin_of(
    weights: &ndarray::ArrayD<f64>,
    nv: usize,
    nj: usize,
    invalid: &dyn Fn(String) -> BodyModelError,
) -> Result<Vec<Vec<(u16, f64)>>, BodyModelError> {
    let mut skin = Vec::with_capacity(nv);
    for v in 0..nv {
        let mut row: Vec<(u16, f64)> = (0..nj)
            .filter_map(|j| {
                let w = weights[[v, j]];
                (w != 0.0).then_some((j as u16, w))
            })
            .collect();
        let sum: f64 = row.iter().map(|(_, w)| w).sum();
        if (sum - 1.0).abs() > 1e-3 {
            return Err(invalid(format!(
                "`weights` row {v} sums to {sum:.6}, expected 1"
            )));
        }
        // Renormalise so that θ = 0 reproduces the template exactly despite f32 storage.
        row.iter_mut().for_each(|(_, w)| *w /= sum);
        skin.push(row);
    }
    Ok(skin)
}

impl BodyModel {
    /// The bundled Anny-derived model (24 joints, 10 betas, no pose correctives).
    pub fn bundled() -> Result<Self, BodyModelError> {
        let mut npz = Npz::from_bytes(BUNDLED, Path::new("<bundled anny_smpl24.npz>"))?;
        Self::from_npz(&mut npz)
    }

    /// The model a folder's manifest names: `bundled` or a path relative to `root`.
    pub fn named(name: &str, root: &Path) -> Result<Self, BodyModelError> {
        if name == "bundled" {
            Self::bundled()
        } else {
            Self::load(&root.join(name))
        }
    }

    /// Loads an SMPL-family `.npz`.
    pub fn load(path: &Path) -> Result<Self, BodyModelError> {
        let mut npz = Npz::open(path)?;
        Self::from_npz(&mut npz)
    }

    fn from_npz(npz: &mut Npz) -> Result<Self, BodyModelError> {
        const HINT: &str = " (expected an SMPL-family .npz: v_template, shapedirs, J_regressor, weights, kintree_table, f)";
        let path = npz.path().to_owned();
        let invalid = |what: String| BodyModelError::Invalid {
            path: path.clone(),
            what,
        };

        let v_template = npz.floats("v_template", HINT)?;
        npz::check_floats(&path, "v_template", &v_template, &[None, Some(3)])?;
        let nv = v_template.shape()[0];
        if nv == 0 {
            return Err(invalid("`v_template` has no vertices".into()));
        }
        let shapedirs = npz.floats("shapedirs", HINT)?;
        npz::check_floats(&path, "shapedirs", &shapedirs, &[Some(nv), Some(3), None])?;
        let num_betas = shapedirs.shape()[2].min(NUM_BETAS);
        let j_regressor = npz.floats("J_regressor", HINT)?;
        npz::check_floats(&path, "J_regressor", &j_regressor, &[None, Some(nv)])?;
        let nj = j_regressor.shape()[0];
        if nj < POSED_JOINTS {
            return Err(invalid(format!(
                "`J_regressor` has {nj} joints; the SMPL family has at least {POSED_JOINTS}"
            )));
        }
        let weights = npz.floats("weights", HINT)?;
        npz::check_floats(&path, "weights", &weights, &[Some(nv), Some(nj)])?;
        let kintree = npz.ints("kintree_table", HINT)?;
        npz::check_shape(
            &path,
            "kintree_table",
            kintree.shape(),
            &[Some(2), Some(nj)],
        )?;
        let faces = npz.ints("f", HINT)?;
        npz::check_shape(&path, "f", faces.shape(), &[None, Some(3)])?;
        let posedirs = if npz.has("posedirs") {
            let p = npz.floats("posedirs", HINT)?;
            npz::check_floats(
                &path,
                "posedirs",
                &p,
                &[Some(nv), Some(3), Some(9 * (nj - 1))],
            )?;
            Some(p)
        } else {
            None
        };

        let parents = parents_of(&kintree, nj, &invalid)?;
        let face_list = faces_of(&faces, nv, &invalid)?;

        let v_template: Vec<DVec3> = (0..nv)
            .map(|v| DVec3::new(v_template[[v, 0]], v_template[[v, 1]], v_template[[v, 2]]))
            .collect();
        let sd = directions(&shapedirs, num_betas);
        let posedirs = posedirs.map(|p| directions(&p, p.shape()[2]));
        let regressor = sparse_rows(&j_regressor);
        let skin = skin_of(&weights, nv, nj, &invalid)?;

        let mut model = Self {
            source: path.clone(),
            v_template,
            shapedirs: sd,
            num_betas,
            posedirs,
            parents,
            faces: face_list,
            regressor,
            skin,
            joint_template: Vec::new(),
            joint_shapedirs: Vec::new(),
        };
        model.regress_joint_templates();
        Ok(model)
    }

    /// J(β) = J_regressor (T + S β): the template's joints and their shape directions, regressed
    /// once.
    fn regress_joint_templates(&mut self) {
        self.joint_template = self
            .regressor
            .iter()
            .map(|row| {
                row.iter()
                    .map(|&(v, w)| self.v_template[v as usize] * w)
                    .sum()
            })
            .collect();
        self.joint_shapedirs = self
            .regressor
            .iter()
            .flat_map(|row| {
                let m = &*self;
                (0..m.num_betas).map(move |b| {
                    row.iter()
                        .map(|&(v, w)| m.shapedirs[v as usize * m.num_betas + b] * w)
                        .sum::<DVec3>()
                })
            })
            .collect();
    }

    pub fn num_vertices(&self) -> usize {
        self.v_template.len()
    }

    pub fn num_joints(&self) -> usize {
        self.parents.len()
    }

    pub fn has_pose_correctives(&self) -> bool {
        self.posedirs.is_some()
    }
}
