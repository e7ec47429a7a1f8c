//! Unit tests of `slam`.

use super::ba::{GridSpec, KeyframeState, SharedCorrection};
use super::graph::{Keyframe, refit_depth_measurement};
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
