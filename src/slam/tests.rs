//! Unit tests of `slam`.

use super::ba::{GridSpec, KeyframeState, SharedCorrection};
use super::graph::{Keyframe, refit_depth_measurement};
use super::seed::Seed;
use super::*;
use crate::core::CameraFloor;

#[test]
fn the_depth_refit_recovers_per_keyframe_scales_and_a_shared_image_field() {
    let grid = GridSpec::new(&Intrinsics::default_for(128, 96), 8);
    let (gw, gh) = (grid.width, grid.height);
    assert_eq!((gw, gh), (16, 12));
    let no_field = SharedCorrection::default();
    // The BA's inverse depths = measurement × scale_k × field(p): scales with geometric mean
    // 1, a smooth field with median 1 (a sinusoid across the image, odd about the centre).
    let scales = [0.95, 1.0, 1.0 / 0.95];
    let field = |px: usize| {
        1.0 + 0.08
            * ((px % gw) as f64 / (gw - 1) as f64 * std::f64::consts::PI
                - std::f64::consts::FRAC_PI_2)
                .sin()
    };
    let mut states = Vec::new();
    let mut kfs = Vec::new();
    for (k, a) in scales.iter().enumerate() {
        let prior: Vec<f64> = (0..gw * gh)
            .map(|px| 0.2 + 0.01 * ((px * 7 + k) % 13) as f64)
            .collect();
        let inv_depth = prior
            .iter()
            .enumerate()
            .map(|(px, m)| m * a * field(px))
            .collect();
        states.push(KeyframeState {
            cam_from_world: Se3::IDENTITY,
            inv_depth,
            prior,
            pivot: f64::NAN,
        });
        kfs.push(Keyframe {
            frame: k,
            human: (0..gw * gh).map(|px| px == 5).collect(),
            measured: f64::NAN,
            seed: vec![Seed::None; gw * gh],
        });
    }
    let mut scale_only = states.clone();
    refit_depth_measurement(&mut states, &kfs, &grid, &no_field, DepthRefit::Field);
    let worst = states
        .iter()
        .flat_map(|s| {
            s.prior
                .iter()
                .zip(&s.inv_depth)
                .map(|(m, d)| (m / d - 1.0).abs())
        })
        .fold(0.0, f64::max);
    // The 5 × 5 median smooths the field's curvature a little.
    assert!(worst < 0.01, "measurement off the BA depth by {worst}");
    refit_depth_measurement(&mut scale_only, &kfs, &grid, &no_field, DepthRefit::Scale);
    for (st, a) in scale_only.iter().zip(scales) {
        let ratio = median(
            st.inv_depth
                .iter()
                .zip(&st.prior)
                .map(|(d, m)| d / m)
                .collect(),
        )
        .unwrap();
        assert!(
            (ratio - 1.0).abs() < 0.01,
            "scale {a}: median ratio after the refit {ratio}"
        );
    }
}

/// A 512×384 camera with a 400 px focal, principal point at the centre.
fn camera_512x384() -> Intrinsics {
    Intrinsics {
        fx: 400.0,
        fy: 400.0,
        cx: 256.0,
        cy: 192.0,
        width: 512,
        height: 384,
    }
}

#[test]
fn the_floor_seed_is_where_each_ray_meets_the_floor() {
    let k = camera_512x384();
    let grid = GridSpec::new(&k, 8);
    // A level camera 1.5 m above the floor (OpenCV: y down, so up is −y).
    let ground = CameraFloor {
        up_in_cam: glam::DVec3::NEG_Y,
        height_m: -1.5,
    };
    let seeds = super::seed::ground_grid(&grid, &k, Some(&ground));
    let (mut floor, mut above, mut beyond) = (0, 0, 0);
    for (p, s) in grid.points.iter().zip(&seeds) {
        let below = (p.y - k.cy) / k.fy;
        match *s {
            // The floor point at depth z is 1.5 m below the axis: z = 1.5 / below.
            Seed::Floor(d) => {
                assert!((d - below / 1.5).abs() < 1e-12, "{p:?}: {d}");
                floor += 1;
            }
            // Above the horizon, or farther than 10 camera heights: rays within 0.1 (in y/z)
            // below it.
            Seed::Off if below <= 0.0 => above += 1,
            Seed::Off => {
                assert!(1.5 / below >= 15.0, "{p:?}");
                beyond += 1;
            }
            Seed::None => panic!("{p:?}: no seed"),
        }
    }
    assert!(
        floor > 0 && above > 0 && beyond > 0,
        "{floor} {above} {beyond}"
    );
    // No floor, no seeds; a floor above the camera is no floor.
    assert!(
        super::seed::ground_grid(&grid, &k, None)
            .iter()
            .all(|s| *s == Seed::None)
    );
    let above_camera = CameraFloor {
        height_m: 1.5,
        ..ground
    };
    assert!(
        super::seed::ground_grid(&grid, &k, Some(&above_camera))
            .iter()
            .all(|s| *s == Seed::None)
    );
}

#[test]
fn a_keyframe_warped_into_a_camera_moved_forward_lands_nearer_and_keeps_its_people_out() {
    let k = camera_512x384();
    let grid = GridSpec::new(&k, 8);
    // A wall 2 m ahead, a person over the left half of the view.
    let inv_depth = vec![0.5; grid.len()];
    let human: Vec<bool> = grid.points.iter().map(|p| p.x < k.cx).collect();
    // The camera 0.5 m nearer the wall: a point at z = 2 is at z = 1.5 there.
    let forward = Se3::new(glam::DQuat::IDENTITY, glam::DVec3::new(0.0, 0.0, -0.5));
    let warped = super::seed::warp(&k, &grid, &inv_depth, &human, &forward);
    let landed: Vec<(usize, f64)> = warped
        .iter()
        .copied()
        .enumerate()
        .filter(|(_, d)| d.is_finite())
        .collect();
    assert!(landed.len() > grid.len() / 4, "{} landed", landed.len());
    for &(i, d) in &landed {
        assert!((d - 1.0 / 1.5).abs() < 1e-12, "cell {i}: {d}");
        // Moving forward spreads the view out from the centre: nothing of the right half lands
        // left of the centre, where the person was.
        assert!(grid.points[i].x > k.cx, "cell {i} at {:?}", grid.points[i]);
    }
    // Turned round, the wall is behind the camera.
    let turned = Se3::new(
        glam::DQuat::from_rotation_y(std::f64::consts::PI),
        glam::DVec3::ZERO,
    );
    let none = super::seed::warp(&k, &grid, &inv_depth, &human, &turned);
    assert!(none.iter().all(|d| d.is_nan()));
}
