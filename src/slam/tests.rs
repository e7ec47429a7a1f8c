//! Unit tests of `slam`.

use super::ba::{GridSpec, KeyframeState, SharedCorrection};
use super::graph::{Keyframe, Seed, refit_depth_measurement};
use super::*;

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

#[test]
fn the_floor_seed_is_where_each_ray_meets_the_floor() {
    let k = Intrinsics {
        fx: 400.0,
        fy: 400.0,
        cx: 256.0,
        cy: 192.0,
        width: 512,
        height: 384,
    };
    let grid = GridSpec::new(&k, 8);
    // A level camera 1.5 m above the floor (OpenCV: y down, so up is −y).
    let ground = Ground {
        up_in_cam: glam::DVec3::NEG_Y,
        height_m: -1.5,
    };
    let seeds = super::graph::ground_grid(&grid, &k, Some(&ground));
    let (mut floor, mut above, mut beyond) = (0, 0, 0);
    for (p, s) in grid.points.iter().zip(&seeds) {
        let below = (p.y - k.cy) / k.fy;
        match *s {
            // The floor point at depth z is 1.5 m below the axis: z = 1.5 / below.
            Seed::Floor(d) => {
                assert!((d - below / 1.5).abs() < 1e-12, "{p:?}: {d}");
                floor += 1;
            }
            Seed::Above => {
                assert!(below <= 0.0, "{p:?}");
                above += 1;
            }
            // Farther than 10 camera heights: rays within 0.1 (in y/z) below the horizon.
            Seed::Beyond => {
                assert!(below > 0.0 && 1.5 / below >= 15.0, "{p:?}");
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
        super::graph::ground_grid(&grid, &k, None)
            .iter()
            .all(|s| *s == Seed::None)
    );
    let above_camera = Ground {
        height_m: 1.5,
        ..ground
    };
    assert!(
        super::graph::ground_grid(&grid, &k, Some(&above_camera))
            .iter()
            .all(|s| *s == Seed::None)
    );
}
