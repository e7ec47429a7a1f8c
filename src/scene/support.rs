//! The measured scene's floor (issue #20: "where the camera translates, check [the people's
//! floor] against the scene's dominant support plane"). The people's foot contacts fix the floor's
//! height where they stand but its tilt only as well as a monocular body's lean allows (1–3°,
//! docs/BENCH.md); the static points of a SLAM whose camera translates cover metres of floor in
//! every keyframe, so their plane's tilt is the better one. This finds that plane: a RANSAC over
//! the static points near the people's floor (planes within [`MAX_TILT_DEG`] of it), then total
//! least squares on the inliers (the normal is the covariance's least eigenvector), three times.
//! Which plane the world takes is the place stage's choice (src/humans/floor/mod.rs `with_scene_tilt`).

use glam::DVec3;
use rand::{Rng, SeedableRng};

/// Static points farther than this from the people's floor are not candidates, metres: the
/// people's floor is right to a few centimetres in height, and a table top, a bed or a step lies
/// farther away.
pub const WINDOW_M: f64 = 0.3;
/// A point within this of a hypothesis is an inlier, metres: a little above the 2 cm of the
/// offline fits this was tried with (the synthetic scenes' floors 2–5 m from the camera). Real
/// footage scatters more (forest_walk: 27 % of the candidates within it), and a distance that
/// grows with depth would suit it better; not tried.
pub const INLIER_M: f64 = 0.03;
/// Hypotheses tilted more than this from the people's floor are no floor (a ramp, a sofa's
/// back), degrees.
pub const MAX_TILT_DEG: f64 = 10.0;
/// Fewer inliers than this (grid points, 8 px apart) are no plane: a few keyframes' worth of a
/// floor patch.
pub const MIN_INLIERS: usize = 200;
const ROUNDS: usize = 300;

/// The scene's dominant plane near the people's floor, { x : normal · x = height } (world
/// frame, `normal` on the side of the people's up).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SupportPlane {
    pub normal: DVec3,
    pub height: f64,
    /// Points within [`INLIER_M`] of it.
    pub inliers: usize,
    /// Points within [`WINDOW_M`] of the people's floor: the candidates.
    pub candidates: usize,
}

/// The dominant plane of `points_in_world` near the floor { x : `normal` · x = `height` }, or
/// `None` where fewer than [`MIN_INLIERS`] points lie on any plane within [`MAX_TILT_DEG`] of it.
pub fn support_plane(
    points_in_world: &[DVec3],
    normal: DVec3,
    height: f64,
) -> Option<SupportPlane> {
    let near: Vec<DVec3> = points_in_world
        .iter()
        .copied()
        .filter(|p| p.is_finite() && (normal.dot(*p) - height).abs() <= WINDOW_M)
        .collect();
    if near.len() < MIN_INLIERS {
        return None;
    }
    let cos_max = MAX_TILT_DEG.to_radians().cos();
    let count = |n: DVec3, h: f64| {
        near.iter()
            .filter(|p| (n.dot(**p) - h).abs() <= INLIER_M)
            .count()
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(20);
    let mut best: Option<(usize, DVec3, f64)> = None;
    for _ in 0..ROUNDS {
        let [a, b, c] = [0; 3].map(|_| near[rng.random_range(0..near.len())]);
        let Some(mut n) = (b - a).cross(c - a).try_normalize() else {
            continue;
        };
        if n.dot(normal) < 0.0 {
            n = -n;
        }
        if n.dot(normal) < cos_max {
            continue;
        }
        let h = n.dot(a);
        let k = count(n, h);
        if best.is_none_or(|(kb, _, _)| k > kb) {
            best = Some((k, n, h));
        }
    }
    let (_, mut n, mut h) = best?;
    for _ in 0..3 {
        let inliers: Vec<DVec3> = near
            .iter()
            .copied()
            .filter(|p| (n.dot(*p) - h).abs() <= INLIER_M)
            .collect();
        let Some((n2, h2)) = total_least_squares(&inliers) else {
            break;
        };
        (n, h) = if n2.dot(normal) < 0.0 {
            (-n2, -h2)
        } else {
            (n2, h2)
        };
    }
    let inliers = count(n, h);
    (inliers >= MIN_INLIERS && n.dot(normal) >= cos_max).then_some(SupportPlane {
        normal: n,
        height: h,
        inliers,
        candidates: near.len(),
    })
}

/// The plane through `points` that minimises the squared distances: through their centroid,
/// normal to their least spread (the covariance's eigenvector of the smallest eigenvalue).
fn total_least_squares(points: &[DVec3]) -> Option<(DVec3, f64)> {
    if points.len() < 3 {
        return None;
    }
    let centroid = points.iter().sum::<DVec3>() / points.len() as f64;
    let mut cov = faer::Mat::<f64>::zeros(3, 3);
    for p in points {
        let d = (*p - centroid).to_array();
        for i in 0..3 {
            for j in 0..3 {
                cov[(i, j)] += d[i] * d[j];
            }
        }
    }
    let eig = cov.self_adjoint_eigen(faer::Side::Lower).ok()?;
    let u = eig.U();
    let n = DVec3::new(u[(0, 0)], u[(1, 0)], u[(2, 0)]).try_normalize()?;
    Some((n, n.dot(centroid)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_dominant_plane_near_the_peoples_floor_is_found_under_clutter() {
        // The true floor: 2° from the people's, 1.5 m below an OpenCV camera (up is −y).
        let people_up = DVec3::NEG_Y;
        let true_up = (DVec3::NEG_Y + DVec3::X * 2f64.to_radians().tan()).normalize();
        let e1 = true_up.any_orthonormal_vector();
        let e2 = true_up.cross(e1);
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                let noise = 0.01 * (((i * 31 + j * 17) % 11) as f64 / 11.0 - 0.5);
                pts.push(
                    e1 * (i as f64 * 0.1 - 2.0) + e2 * (j as f64 * 0.1) + true_up * (-1.5 + noise),
                );
            }
        }
        // A table top 0.25 m up (inside the window, fewer points), a wall, scattered points.
        for i in 0..20 {
            for j in 0..20 {
                pts.push(DVec3::new(
                    1.0 + i as f64 * 0.03,
                    1.25,
                    3.0 + j as f64 * 0.03,
                ));
                pts.push(DVec3::new(-2.0, 1.5 - i as f64 * 0.1, 2.0 + j as f64 * 0.2));
            }
        }
        for i in 0..300 {
            let t = i as f64;
            pts.push(DVec3::new(
                (t * 0.37).sin() * 3.0,
                1.5 - (t * 0.11).cos() * 0.3,
                2.0 + (t * 0.7).sin(),
            ));
        }
        // The people's floor: their normal, 4 cm too high.
        let p = support_plane(&pts, people_up, people_up.dot(DVec3::new(0.0, 1.46, 0.0))).unwrap();
        assert!(p.normal.angle_between(true_up).to_degrees() < 0.1, "{p:?}");
        assert!((p.height + 1.5).abs() < 0.005, "{p:?}");
        assert!(p.inliers >= 1600 && p.inliers < 1700, "{p:?}");
        // Without the floor the table top is the dominant plane: which plane is the floor is the
        // caller's choice, by its agreement with the people's.
        let t = support_plane(&pts[1600..], people_up, -1.46).unwrap();
        // (A small patch: clutter within the inlier distance pulls it by up to a degree.)
        assert!(
            t.normal.angle_between(people_up).to_degrees() < 1.0,
            "{t:?}"
        );
        assert!((t.height + 1.25).abs() < 0.01 && t.inliers >= 400, "{t:?}");
        // Scattered points alone are no plane.
        assert!(support_plane(&pts[2400..], people_up, -1.46).is_none());
    }
}
