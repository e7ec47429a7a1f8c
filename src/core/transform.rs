//! Rigid (SE(3)) and similarity (Sim(3)) transforms in f64. A transform is named by the frames it
//! maps between, `b_from_a`, so that `c_from_a = c_from_b * b_from_a` reads right; camera poses
//! are `world_from_cam` (camera to world, OpenCV camera axes), the convention of the paper's G_t
//! and of TUM trajectory files. The exponential/logarithm maps are the ones dense bundle
//! adjustment linearises around (paper eq. E_Σ).

use std::ops::Mul;

use glam::{DAffine3, DMat3, DMat4, DQuat, DVec3};

use super::rotation::{axis_angle_from_quat, quat_from_axis_angle, skew};

/// A rigid transform x ↦ R x + t.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Se3 {
    pub rotation: DQuat,
    pub translation: DVec3,
}

impl Default for Se3 {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Se3 {
    pub const IDENTITY: Self = Self {
        rotation: DQuat::IDENTITY,
        translation: DVec3::ZERO,
    };

    pub fn new(rotation: DQuat, translation: DVec3) -> Self {
        Self {
            rotation: rotation.normalize(),
            translation,
        }
    }

    pub fn from_rotation_matrix(rotation: DMat3, translation: DVec3) -> Self {
        Self::new(DQuat::from_mat3(&rotation), translation)
    }

    pub fn rotation_matrix(&self) -> DMat3 {
        DMat3::from_quat(self.rotation)
    }

    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.conjugate();
        Self {
            rotation: r_inv,
            translation: -(r_inv * self.translation),
        }
    }

    pub fn transform_point(&self, p: DVec3) -> DVec3 {
        self.rotation * p + self.translation
    }

    pub fn transform_vector(&self, v: DVec3) -> DVec3 {
        self.rotation * v
    }

    pub fn to_mat4(&self) -> DMat4 {
        DMat4::from_rotation_translation(self.rotation, self.translation)
    }

    pub fn to_affine(&self) -> DAffine3 {
        DAffine3::from_rotation_translation(self.rotation, self.translation)
    }

    /// SE(3) exponential of a twist ξ = (ρ, ω): translation part first, as in Sophus/lietorch.
    pub fn exp(rho: DVec3, omega: DVec3) -> Self {
        let theta = omega.length();
        let k = skew(omega);
        // V = I + (1 − cos θ)/θ² K + (θ − sin θ)/θ³ K², with Taylor terms near zero.
        let (a, b) = if theta < 1e-6 {
            (
                0.5 - theta * theta / 24.0,
                1.0 / 6.0 - theta * theta / 120.0,
            )
        } else {
            (
                (1.0 - theta.cos()) / (theta * theta),
                (theta - theta.sin()) / (theta * theta * theta),
            )
        };
        let v = DMat3::IDENTITY + k * a + k * k * b;
        Self {
            rotation: quat_from_axis_angle(omega),
            translation: v * rho,
        }
    }

    /// SE(3) logarithm: the twist (ρ, ω) with `exp(ρ, ω) == self`.
    pub fn log(&self) -> (DVec3, DVec3) {
        let omega = axis_angle_from_quat(self.rotation);
        let theta = omega.length();
        let k = skew(omega);
        // V⁻¹ = I − K/2 + (1/θ²)(1 − θ sin θ / (2(1 − cos θ))) K².
        let c = if theta < 1e-6 {
            1.0 / 12.0 + theta * theta / 720.0
        } else {
            (1.0 - theta * theta.sin() / (2.0 * (1.0 - theta.cos()))) / (theta * theta)
        };
        let v_inv = DMat3::IDENTITY - k * 0.5 + k * k * c;
        (v_inv * self.translation, omega)
    }
}

impl Mul for Se3 {
    type Output = Se3;
    fn mul(self, rhs: Se3) -> Se3 {
        Se3 {
            rotation: (self.rotation * rhs.rotation).normalize(),
            translation: self.rotation * rhs.translation + self.translation,
        }
    }
}

/// A similarity transform x ↦ s R x + t (trajectory alignment, scale-drifting monocular SLAM).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sim3 {
    pub scale: f64,
    pub rotation: DQuat,
    pub translation: DVec3,
}

impl Default for Sim3 {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Sim3 {
    pub const IDENTITY: Self = Self {
        scale: 1.0,
        rotation: DQuat::IDENTITY,
        translation: DVec3::ZERO,
    };

    pub fn new(scale: f64, rotation: DQuat, translation: DVec3) -> Self {
        Self {
            scale,
            rotation: rotation.normalize(),
            translation,
        }
    }

    pub fn from_se3(t: Se3) -> Self {
        Self {
            scale: 1.0,
            rotation: t.rotation,
            translation: t.translation,
        }
    }

    pub fn transform_point(&self, p: DVec3) -> DVec3 {
        self.scale * (self.rotation * p) + self.translation
    }

    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.conjugate();
        let s_inv = 1.0 / self.scale;
        Self {
            scale: s_inv,
            rotation: r_inv,
            translation: -(s_inv * (r_inv * self.translation)),
        }
    }

    /// Applies the similarity to a camera pose `world_from_cam`: the rotation composes, the
    /// camera centre moves with the scale (the camera's own axes are not scaled).
    pub fn transform_pose(&self, world_from_cam: Se3) -> Se3 {
        Se3 {
            rotation: (self.rotation * world_from_cam.rotation).normalize(),
            translation: self.transform_point(world_from_cam.translation),
        }
    }
}

impl Mul for Sim3 {
    type Output = Sim3;
    fn mul(self, rhs: Sim3) -> Sim3 {
        Sim3 {
            scale: self.scale * rhs.scale,
            rotation: (self.rotation * rhs.rotation).normalize(),
            translation: self.scale * (self.rotation * rhs.translation) + self.translation,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose() -> Se3 {
        Se3::new(
            quat_from_axis_angle(DVec3::new(0.3, -0.2, 1.1)),
            DVec3::new(1.0, -2.0, 0.5),
        )
    }

    #[test]
    fn composition_and_inverse_agree_with_4x4_matrices() {
        let a = pose();
        let b = Se3::new(
            quat_from_axis_angle(DVec3::new(-0.7, 0.1, 0.2)),
            DVec3::new(0.1, 0.4, -3.0),
        );
        let ab = (a * b).to_mat4();
        let expected = a.to_mat4() * b.to_mat4();
        assert!(ab.abs_diff_eq(expected, 1e-12));
        assert!(
            (a * a.inverse())
                .to_mat4()
                .abs_diff_eq(DMat4::IDENTITY, 1e-12)
        );
        let p = DVec3::new(0.3, 0.2, 0.1);
        assert!((a.transform_point(p) - a.to_affine().transform_point3(p)).length() < 1e-12);
    }

    #[test]
    fn exp_and_log_are_inverse() {
        for (rho, omega) in [
            (DVec3::new(0.5, -1.0, 2.0), DVec3::new(0.4, 0.2, -0.9)),
            (DVec3::new(0.1, 0.0, 0.0), DVec3::new(1e-9, 0.0, 0.0)),
            (DVec3::new(0.0, 0.3, 0.0), DVec3::ZERO),
        ] {
            let t = Se3::exp(rho, omega);
            let (r, w) = t.log();
            assert!(
                (r - rho).length() < 1e-9 && (w - omega).length() < 1e-9,
                "{rho} {omega}"
            );
        }
        // A pure rotation twist leaves the origin fixed.
        assert!(
            Se3::exp(DVec3::ZERO, DVec3::new(0.0, 1.0, 0.0))
                .translation
                .length()
                < 1e-15
        );
    }

    #[test]
    fn sim3_inverse_and_pose_transform() {
        let s = Sim3::new(
            2.5,
            quat_from_axis_angle(DVec3::new(0.0, 0.5, 0.0)),
            DVec3::new(1.0, 2.0, 3.0),
        );
        let p = DVec3::new(-0.4, 0.8, 1.5);
        assert!((s.inverse().transform_point(s.transform_point(p)) - p).length() < 1e-12);
        let composed = s * s.inverse();
        assert!((composed.scale - 1.0).abs() < 1e-12 && composed.translation.length() < 1e-12);
        let pose = pose();
        let moved = s.transform_pose(pose);
        assert!((moved.translation - s.transform_point(pose.translation)).length() < 1e-12);
    }
}
