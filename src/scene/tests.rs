//! Unit tests of `scene`.

use super::*;
use crate::core::Grid;

#[test]
fn a_plane_seen_twice_fuses_into_one_layer_and_skips_people() {
    let k = Intrinsics::default_for(40, 30);
    let depth = Grid::new(40, 30, 2.0f32);
    let rgb = Grid::new(40, 30, [200u8, 100, 50]);
    let mut people = InstanceMask::empty(40, 30);
    for x in 0..20 {
        for y in 0..30 {
            people.0.set(x, y, 1);
        }
    }
    let a = Se3::IDENTITY;
    let b = Se3::new(glam::DQuat::IDENTITY, DVec3::new(0.05, 0.0, 0.0));
    let params = FuseParams {
        pixel_stride: 1,
        voxel_m: 0.05,
        max_depth_m: 10.0,
    };
    let views = [a, b].map(|g| FrameView {
        depth: &depth,
        rgb: &rgb,
        people: Some(&people),
        world_from_cam: g,
    });
    let cloud = fuse(&k, views, &params);
    assert!(!cloud.is_empty());
    for (p, c) in cloud.points_in_world.iter().zip(&cloud.rgb) {
        // Every point is on the plane z = 2 (within its voxel) and right of the person.
        assert!((p.z - 2.0).abs() < 0.05, "{p}");
        assert!(p.x > -0.03, "a person's pixel leaked: {p}");
        assert_eq!(*c, [200, 100, 50]);
    }
    // Two views of the same plane do not double the points: the voxel grid bounds them.
    let one = fuse(
        &k,
        [FrameView {
            depth: &depth,
            rgb: &rgb,
            people: Some(&people),
            world_from_cam: a,
        }],
        &params,
    );
    assert!(
        cloud.len() < one.len() * 3 / 2,
        "{} vs {}",
        cloud.len(),
        one.len()
    );
    assert_eq!(cloud.clone().thinned(10).len(), 10);
}

#[test]
fn confidence_is_the_fraction_of_neighbours_that_agree() {
    let k = Intrinsics::default_for(40, 30);
    let (right, wrong) = (Grid::new(40, 30, 2.0f32), Grid::new(40, 30, 2.4f32));
    let rgb = Grid::new(40, 30, [90u8, 90, 90]);
    let at = |x: f64| Se3::new(glam::DQuat::IDENTITY, DVec3::new(x, 0.0, 0.0));
    let params = SceneParams {
        pixel_stride: 1,
        voxel_m: 0.0,
        ..Default::default()
    };
    let all_right = [0.0, 0.05, 0.1].map(|x| FrameView {
        depth: &right,
        rgb: &rgb,
        people: None,
        world_from_cam: at(x),
    });
    let cloud = consistent_cloud(&k, &all_right, &params);
    assert_eq!(
        cloud.static_points.confidence.len(),
        cloud.static_points.len()
    );
    assert!(cloud.static_points.confidence.iter().all(|&w| w == 1.0));
    // The third keyframe's depth is 20 % off: it contradicts the other two, they outvote it.
    let mut views = all_right;
    views[2].depth = &wrong;
    let cloud = consistent_cloud(&k, &views, &params);
    let c = &cloud.static_points;
    assert!(
        c.points_in_world.iter().all(|p| (p.z - 2.0).abs() < 1e-3),
        "a point of the wrong depth was kept"
    );
    let mut w = c.confidence.clone();
    w.sort_by(f32::total_cmp);
    assert_eq!(
        w[w.len() / 2],
        0.5,
        "each kept point has one neighbour for it and one against"
    );
    // Averaged per voxel, confidence stays a fraction.
    let fused = voxel_average(
        &c.points_in_world
            .iter()
            .map(|p| p.as_dvec3())
            .collect::<Vec<_>>(),
        &c.rgb,
        Some(&c.confidence),
        0.1,
    );
    assert!(
        fused.confidence.iter().all(|w| (0.0..=1.0).contains(w))
            && fused.confidence.len() == fused.len()
    );
}
