//! Least-squares alignment of point sets: Umeyama (1991) similarity or rigid alignment, the same
//! closed form evo uses (`evo.core.geometry.umeyama_alignment`), solved with faer's SVD. ATE,
//! WA-/FA-/PA-MPJPE and RTE all align with it before measuring.

use glam::{DQuat, DVec3};

use crate::core::Sim3;

/// What an alignment may change.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Alignment {
    /// Rotation, translation and scale (evo `-as`).
    Sim3,
    /// Rotation and translation (evo `-a`).
    Se3,
    /// Nothing.
    None,
}

/// The transform T minimising Σ |y_i − T x_i|² (`y ≈ s R x + t`). `None` when there are no
/// points, or for `Sim3` when the source points are all the same.
pub fn umeyama(x: &[DVec3], y: &[DVec3], mode: Alignment) -> Option<Sim3> {
    let n = x.len().min(y.len());
    if n == 0 {
        return None;
    }
    if mode == Alignment::None {
        return Some(Sim3::IDENTITY);
    }
    let inv_n = 1.0 / n as f64;
    let mean_x: DVec3 = x[..n].iter().copied().sum::<DVec3>() * inv_n;
    let mean_y: DVec3 = y[..n].iter().copied().sum::<DVec3>() * inv_n;
    let mut cov = [[0.0f64; 3]; 3];
    let mut sigma_x = 0.0;
    for (a, b) in x[..n].iter().zip(&y[..n]) {
        let (dx, dy) = (*a - mean_x, *b - mean_y);
        sigma_x += dx.length_squared();
        for (r, row) in cov.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v += dy[r] * dx[c];
            }
        }
    }
    sigma_x *= inv_n;
    for v in cov.iter_mut().flatten() {
        *v *= inv_n;
    }
    let (r, trace) = crate::core::rotation::procrustes_rotation(&cov)?;
    let scale = match mode {
        Alignment::Sim3 => {
            if sigma_x <= 1e-300 {
                return None;
            }
            trace / sigma_x
        }
        _ => 1.0,
    };
    let rotation = DQuat::from_mat3(&r).normalize();
    let translation = mean_y - scale * (rotation * mean_x);
    Some(Sim3::new(scale, rotation, translation))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::rotation::quat_from_axis_angle;

    #[test]
    fn recovers_a_known_similarity_exactly() {
        let x: Vec<DVec3> = (0..20)
            .map(|i| DVec3::new((i as f64).sin(), (i as f64 * 0.7).cos(), i as f64 * 0.1))
            .collect();
        let t = Sim3::new(
            1.7,
            quat_from_axis_angle(DVec3::new(0.3, -0.8, 0.2)),
            DVec3::new(1.0, 2.0, -3.0),
        );
        let y: Vec<DVec3> = x.iter().map(|p| t.transform_point(*p)).collect();
        let est = umeyama(&x, &y, Alignment::Sim3).unwrap();
        assert!((est.scale - 1.7).abs() < 1e-10);
        assert!((est.translation - t.translation).length() < 1e-10);
        assert!(est.rotation.dot(t.rotation).abs() > 1.0 - 1e-12);
        let rigid = umeyama(&x, &y, Alignment::Se3).unwrap();
        assert_eq!(rigid.scale, 1.0);
        // A mirrored point set still gets a proper rotation.
        let mirrored: Vec<DVec3> = x.iter().map(|p| DVec3::new(-p.x, p.y, p.z)).collect();
        let m = umeyama(&x, &mirrored, Alignment::Se3).unwrap();
        assert!((glam::DMat3::from_quat(m.rotation).determinant() - 1.0).abs() < 1e-9);
        assert!(umeyama(&[], &[], Alignment::Sim3).is_none());
    }
}
