//! The assumed floor (issue #20): where the camera does not translate and no depth network
//! measured the frames, depth cannot be seen (paper §3.2.3's clouds need D_t), but the people
//! gave a floor plane (src/humans/floor/mod.rs). Every non-person pixel whose ray goes below the
//! horizon is lifted to where the ray meets that plane, coloured from the frame: the scene is the
//! floor, flagged as assumed geometry. Walls and furniture below the horizon land on the floor too
//! (nothing tells them apart without depth), so the confidence falls with distance, where a small
//! error of the plane's tilt moves a point most (1° is 9 cm at 5 m).

use std::collections::HashSet;

use glam::{DVec2, DVec3, Vec3};

use super::{FrameView, PointCloud, SceneParams};
use crate::core::Intrinsics;

/// An assumed point's confidence is exp(−distance / this), metres along the floor from the camera.
pub const CONFIDENCE_FALLOFF_M: f64 = 5.0;
/// The assumed floor is averaged in voxels at least this large: it has no detail to keep.
const MIN_VOXEL_M: f64 = 0.05;

/// The floor { x : normal · x = height } (world frame, `normal` up) seen from `views`, out to
/// `params.max_depth_m` (30 m when 0) from each camera; people's pixels are left out.
pub fn assumed_floor<'a>(
    k: &Intrinsics,
    views: impl IntoIterator<Item = FrameView<'a>>,
    normal: DVec3,
    height: f64,
    params: &SceneParams,
) -> PointCloud {
    let voxel = params.voxel_m.max(MIN_VOXEL_M);
    let reach = if params.max_depth_m > 0.0 {
        params.max_depth_m
    } else {
        30.0
    };
    let stride = params.pixel_stride.max(1) as usize;
    let mut seen = HashSet::new();
    let mut out = PointCloud::default();
    for v in views {
        let centre = v.world_from_cam.translation;
        let above = normal.dot(centre) - height;
        if above <= 0.0 {
            continue;
        }
        for y in (0..k.height).step_by(stride) {
            for x in (0..k.width).step_by(stride) {
                if v.people
                    .is_some_and(|m| m.0.get(x, y).is_some_and(|&id| id > 0))
                {
                    continue;
                }
                let pixel = DVec2::new(f64::from(x) + 0.5, f64::from(y) + 0.5);
                let ray = v.world_from_cam.transform_vector(k.unproject(pixel, 1.0));
                let down = -normal.dot(ray);
                if down <= 1e-6 {
                    continue;
                }
                let p = centre + ray * (above / down);
                let along = (p - centre - normal * normal.dot(p - centre)).length();
                if along > reach {
                    continue;
                }
                let q = (p / voxel).floor();
                let key = [q.x as i64, q.y as i64, q.z as i64];
                if !seen.insert(key) {
                    continue;
                }
                out.points_in_world.push(p.as_vec3());
                out.rgb
                    .push(v.rgb.get(x, y).copied().unwrap_or([128, 128, 128]));
                out.confidence
                    .push((-along / CONFIDENCE_FALLOFF_M).exp() as f32);
            }
        }
    }
    out
}

/// Where the measured cloud's dominant support plane lies against the people's floor: the share
/// of static points within `inlier_m` of it, and the median height of the points near it
/// (within 0.3 m), metres above it. `None` with no points near the floor.
pub fn cloud_against_floor(
    points: &[Vec3],
    normal: DVec3,
    height: f64,
    inlier_m: f64,
) -> Option<(f64, f64)> {
    let near: Vec<f64> = points
        .iter()
        .map(|p| normal.dot(p.as_dvec3()) - height)
        .filter(|d| d.abs() <= 0.3)
        .collect();
    if near.is_empty() {
        return None;
    }
    let share = near.iter().filter(|d| d.abs() <= inlier_m).count() as f64 / points.len() as f64;
    let mut sorted = near;
    sorted.sort_by(f64::total_cmp);
    Some((share, sorted[sorted.len() / 2]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::{Grid, RgbImage, Se3};

    #[test]
    fn pixels_below_the_horizon_land_on_the_floor_and_confidence_falls_with_distance() {
        let k = Intrinsics::default_for(64, 48);
        let rgb: RgbImage = Grid::new(64, 48, [10, 20, 30]);
        let depth = Grid::new(64, 48, f32::NAN);
        // An OpenCV camera 1.5 m above a floor whose up is −y, looking level.
        let view = FrameView {
            depth: &depth,
            rgb: &rgb,
            people: None,
            world_from_cam: Se3::IDENTITY,
        };
        let params = SceneParams {
            pixel_stride: 1,
            ..SceneParams::default()
        };
        let c = assumed_floor(&k, [view], DVec3::NEG_Y, -1.5, &params);
        assert!(!c.points_in_world.is_empty());
        for (p, w) in c.points_in_world.iter().zip(&c.confidence) {
            assert!((p.y - 1.5).abs() < 1e-4, "{p}");
            let d = (p.x * p.x + p.z * p.z).sqrt() as f64;
            assert!((f64::from(*w) - (-d / CONFIDENCE_FALLOFF_M).exp()).abs() < 1e-4);
        }
        assert_eq!(c.rgb[0], [10, 20, 30]);
        let (share, median) =
            cloud_against_floor(&c.points_in_world, DVec3::NEG_Y, -1.5, 0.05).unwrap();
        assert!(share > 0.99 && median.abs() < 1e-4);
    }
}
