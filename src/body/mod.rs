//! Parametric body models in the SMPL family: the `.npz` loader, linear blend skinning with and
//! without pose correctives, joints, and the pelvis c(β) that the paper's placement equation
//! Γ^w = R_t(Γ^c + c) + t_t − c (§3.3.1) needs. `BodyModel::bundled()` is the license-clean model
//! derived from Anny (assets/body/NOTICE), so everything runs without the licensed SMPL files;
//! real SMPL `.npz` files load through the same path.

pub mod lbs;
pub mod model;
pub mod motion;

pub use lbs::Posed;
pub use model::{BodyModel, BodyModelError};

/// The sign of the projected area of a back-facing body triangle in an OpenCV camera (the
/// bundled model and SMPL wind their faces counter-clockwise seen from outside).
pub const BACK_FACE_POSITIVE: bool = true;
