//! CPU-side geometry for the viewport: a cloud shuffled so that any prefix is a uniform sample,
//! per-vertex normals of a mesh, and the floor grid's lines.

use glam::Vec3;

use super::{LineVertex, PointVertex};

/// Shuffles a cloud (deterministically) so that any prefix of it is a uniform sample, for
/// [`View::point_budget`].
pub fn shuffle_points(points: &mut [PointVertex]) {
    use rand::SeedableRng;
    use rand::seq::SliceRandom;
    points.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed));
}

/// Vertex normals of a triangle mesh (area-weighted face normals, normalised).
pub fn vertex_normals(positions: &[Vec3], faces: &[[u32; 3]]) -> Vec<Vec3> {
    let mut n = vec![Vec3::ZERO; positions.len()];
    for f in faces {
        let [a, b, c] = f.map(|i| i as usize);
        if a >= positions.len() || b >= positions.len() || c >= positions.len() {
            continue;
        }
        let face = (positions[b] - positions[a]).cross(positions[c] - positions[a]);
        n[a] += face;
        n[b] += face;
        n[c] += face;
    }
    n.into_iter().map(|v| v.normalize_or_zero()).collect()
}

/// Lines of a square grid of `half_extent` around `centre` on the plane ⟂ `up`.
pub fn grid_lines(
    centre: Vec3,
    up: Vec3,
    half_extent: f32,
    step: f32,
    color: u32,
) -> Vec<LineVertex> {
    let a = up.any_orthonormal_vector();
    let b = up.cross(a);
    let n = (half_extent / step).floor() as i32;
    let mut v = Vec::with_capacity((4 * (2 * n + 1)) as usize);
    for i in -n..=n {
        let o = i as f32 * step;
        for (dir, across) in [(a, b), (b, a)] {
            v.push(LineVertex {
                position: (centre + across * o - dir * half_extent).to_array(),
                color,
            });
            v.push(LineVertex {
                position: (centre + across * o + dir * half_extent).to_array(),
                color,
            });
        }
    }
    v
}
