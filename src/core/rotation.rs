//! Rotation conversions between the parameterisations the field mixes: axis-angle (SMPL's θ, Φ
//! on disk), rotation matrices, unit quaternions (TUM trajectories, glTF, the denoiser's input),
//! and the continuous 6D representation of Zhou et al. (CVPR 2019) that HMR networks regress.
//! SO(3) interpolation is quaternion slerp, which is the geodesic the paper's gap filling uses
//! (§3.3.1 / implementation details: "interpolate Φ and θ on SO(3)").

use glam::{DMat3, DQuat, DVec3};

/// The rotation R that best maps x onto y given their cross-covariance `m` = Σ y xᵀ (row r,
/// column c: Σ y_r x_c): the orthogonal Procrustes solution R = U diag(1, 1, ±1) Vᵀ of m's SVD, the
/// sign keeping det R = +1 (a reflection is no rotation). Also returns Σ σᵢ dᵢ, the trace Umeyama's
/// similarity scale divides by the spread of x. `None` when the SVD fails.
pub fn procrustes_rotation(m: &[[f64; 3]; 3]) -> Option<(DMat3, f64)> {
    let svd = faer::Mat::<f64>::from_fn(3, 3, |r, c| m[r][c]).svd().ok()?;
    let (u, v, sigma) = (svd.U(), svd.V(), svd.S().column_vector());
    let to_glam = |a: faer::MatRef<'_, f64>| {
        let col = |c: usize| DVec3::new(a[(0, c)], a[(1, c)], a[(2, c)]);
        DMat3::from_cols(col(0), col(1), col(2))
    };
    let (u, v) = (to_glam(u), to_glam(v));
    let mut d = DVec3::ONE;
    if u.determinant() * v.determinant() < 0.0 {
        d.z = -1.0;
    }
    let r = u * DMat3::from_diagonal(d) * v.transpose();
    Some((r, sigma[0] * d.x + sigma[1] * d.y + sigma[2] * d.z))
}

/// Unit quaternion of an axis-angle vector (direction = axis, norm = angle in radians).
pub fn quat_from_axis_angle(axis_angle: DVec3) -> DQuat {
    // glam's from_scaled_axis handles the zero vector; the small-angle branch keeps precision.
    let angle = axis_angle.length();
    if angle < 1e-12 {
        return DQuat::from_xyzw(
            0.5 * axis_angle.x,
            0.5 * axis_angle.y,
            0.5 * axis_angle.z,
            1.0,
        )
        .normalize();
    }
    DQuat::from_axis_angle(axis_angle / angle, angle)
}

/// Axis-angle vector of a unit quaternion, with the angle in [0, π].
pub fn axis_angle_from_quat(q: DQuat) -> DVec3 {
    // Take the hemisphere with w ≥ 0 so the angle is the short way round.
    let q = if q.w < 0.0 { -q } else { q };
    let v = DVec3::new(q.x, q.y, q.z);
    let s = v.length();
    if s < 1e-12 {
        return 2.0 * v;
    }
    let angle = 2.0 * s.atan2(q.w);
    v * (angle / s)
}

/// Rotation matrix of an axis-angle vector (Rodrigues).
pub fn matrix_from_axis_angle(axis_angle: DVec3) -> DMat3 {
    DMat3::from_quat(quat_from_axis_angle(axis_angle))
}

/// Axis-angle vector of a rotation matrix (re-orthonormalised through the quaternion).
pub fn axis_angle_from_matrix(m: DMat3) -> DVec3 {
    axis_angle_from_quat(DQuat::from_mat3(&m).normalize())
}

/// The 6D representation: the first two columns of the matrix, (c0, c1).
pub fn rot6d_from_matrix(m: DMat3) -> [f64; 6] {
    [
        m.x_axis.x, m.x_axis.y, m.x_axis.z, m.y_axis.x, m.y_axis.y, m.y_axis.z,
    ]
}

/// Rotation matrix from a (not necessarily orthonormal) 6D vector by Gram–Schmidt, as the
/// regressors that output it expect. Returns `None` for degenerate (parallel or zero) columns.
pub fn matrix_from_rot6d(r: [f64; 6]) -> Option<DMat3> {
    let a = DVec3::new(r[0], r[1], r[2]);
    let b = DVec3::new(r[3], r[4], r[5]);
    let c0 = a.try_normalize()?;
    let c1 = (b - c0 * c0.dot(b)).try_normalize()?;
    let c2 = c0.cross(c1);
    Some(DMat3::from_cols(c0, c1, c2))
}

/// Geodesic interpolation between two axis-angle rotations, `t` in [0, 1].
pub fn slerp_axis_angle(a: DVec3, b: DVec3, t: f64) -> DVec3 {
    axis_angle_from_quat(slerp(quat_from_axis_angle(a), quat_from_axis_angle(b), t))
}

/// Shortest-path quaternion slerp.
pub fn slerp(a: DQuat, b: DQuat, t: f64) -> DQuat {
    // glam's slerp already flips to the short arc; normalise to stay on the unit sphere.
    a.slerp(b, t).normalize()
}

/// Angle in radians of the relative rotation between two quaternions.
pub fn angle_between(a: DQuat, b: DQuat) -> f64 {
    let d = (a.conjugate() * b).normalize();
    2.0 * DVec3::new(d.x, d.y, d.z).length().atan2(d.w.abs())
}

/// The skew-symmetric matrix [v]× with [v]× w = v × w.
pub fn skew(v: DVec3) -> DMat3 {
    DMat3::from_cols(
        DVec3::new(0.0, v.z, -v.y),
        DVec3::new(-v.z, 0.0, v.x),
        DVec3::new(v.y, -v.x, 0.0),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: DVec3, b: DVec3, tol: f64) -> bool {
        (a - b).length() < tol
    }

    #[test]
    fn axis_angle_round_trips_through_quaternion_and_matrix() {
        for v in [
            DVec3::new(0.3, -1.2, 0.7),
            DVec3::new(1e-9, 0.0, 2e-9),
            DVec3::new(0.0, 3.0, 0.0),
            DVec3::ZERO,
        ] {
            assert!(
                close(axis_angle_from_quat(quat_from_axis_angle(v)), v, 1e-12),
                "{v}"
            );
            assert!(
                close(axis_angle_from_matrix(matrix_from_axis_angle(v)), v, 1e-9),
                "{v}"
            );
        }
    }

    #[test]
    fn rodrigues_matches_the_closed_form() {
        let v = DVec3::new(0.2, 0.5, -0.4);
        let theta = v.length();
        let k = skew(v / theta);
        let expected = DMat3::IDENTITY + k * theta.sin() + k * k * (1.0 - theta.cos());
        let got = matrix_from_axis_angle(v);
        for (g, e) in got.to_cols_array().iter().zip(expected.to_cols_array()) {
            assert!((g - e).abs() < 1e-12);
        }
    }

    #[test]
    fn rot6d_round_trips_and_orthonormalises() {
        let m = matrix_from_axis_angle(DVec3::new(-0.4, 0.9, 0.25));
        let back = matrix_from_rot6d(rot6d_from_matrix(m)).unwrap();
        assert!((back - m).abs().to_cols_array().iter().all(|x| *x < 1e-12));
        // A scaled, skewed 6D vector still gives a proper rotation.
        let r = matrix_from_rot6d([2.0, 0.1, 0.0, 0.5, 1.5, 0.2]).unwrap();
        assert!((r.determinant() - 1.0).abs() < 1e-12);
        assert!(
            (r.transpose() * r - DMat3::IDENTITY)
                .abs()
                .to_cols_array()
                .iter()
                .all(|x| *x < 1e-12)
        );
        assert!(matrix_from_rot6d([1.0, 0.0, 0.0, 2.0, 0.0, 0.0]).is_none());
    }

    #[test]
    fn slerp_moves_at_constant_angular_speed_on_the_short_arc() {
        let a = DVec3::new(0.0, 0.0, 0.1);
        let b = DVec3::new(0.0, 0.0, 1.1);
        assert!(close(
            slerp_axis_angle(a, b, 0.25),
            DVec3::new(0.0, 0.0, 0.35),
            1e-12
        ));
        // Across the ±π seam the short way is taken: 170° to −170° passes through 180°.
        let p = DVec3::new(0.0, 0.0, 170f64.to_radians());
        let q = DVec3::new(0.0, 0.0, -170f64.to_radians());
        let mid = slerp_axis_angle(p, q, 0.5);
        assert!((mid.length() - std::f64::consts::PI).abs() < 1e-9);
        let qa = quat_from_axis_angle(p);
        let qm = quat_from_axis_angle(mid);
        assert!((angle_between(qa, qm) - 10f64.to_radians()).abs() < 1e-9);
    }
}
