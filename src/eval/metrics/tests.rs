//! Unit tests of `eval::metrics`.

use super::*;
use crate::core::rotation::quat_from_axis_angle;

fn walk(n: usize) -> Vec<Vec<DVec3>> {
    (0..n)
        .map(|t| {
            (0..4)
                .map(|j| {
                    DVec3::new(
                        t as f64 * 0.02 + j as f64 * 0.1,
                        (j as f64).sin(),
                        (t as f64 * 0.1).cos(),
                    )
                })
                .collect()
        })
        .collect()
}

#[test]
fn body_metrics_are_zero_on_a_similar_copy_and_see_noise() {
    let gt = walk(250);
    let s = Sim3::new(
        1.3,
        quat_from_axis_angle(DVec3::new(0.1, 0.5, 0.0)),
        DVec3::new(1.0, 0.0, 2.0),
    );
    let moved: Vec<Vec<DVec3>> = gt
        .iter()
        .map(|f| f.iter().map(|p| s.transform_point(*p)).collect())
        .collect();
    assert!(pa_mpjpe(&moved, &gt) < 1e-9);
    assert!(wa_mpjpe(&moved, &gt, None) < 1e-9);
    assert!(wa_mpjpe(&moved, &gt, Some(100)) < 1e-9);
    assert!(fa_mpjpe(&moved, &gt) < 1e-9);
    // W-MPJPE100 aligns without scale: a scaled copy has a real error.
    assert!(w_mpjpe100(&moved, &gt) > 0.01);
    // A constant 5 cm offset on one of four joints: the RMSE before alignment is 25 mm, and
    // least squares can only lower it, so the mean error after alignment stays below that.
    let mut off = gt.clone();
    off.iter_mut().for_each(|f| f[0].y += 0.05);
    let wa = wa_mpjpe(&off, &gt, None);
    assert!(wa > 0.005 && wa < 0.025, "{wa}");
    assert!(accel_error(&off, &gt) < 1e-12);
    let roots: Vec<DVec3> = gt.iter().map(|f| f[0]).collect();
    assert!(rte_percent(&roots, &roots) < 1e-9);
}

#[test]
fn accel_and_jitter_of_a_known_curve() {
    // x = t² / 2 (frames): Δ² = 1 m/frame², Δ³ = 0.
    let pred: Vec<Vec<DVec3>> = (0..10)
        .map(|t| vec![DVec3::new(0.5 * (t * t) as f64, 0.0, 0.0)])
        .collect();
    let still: Vec<Vec<DVec3>> = (0..10).map(|_| vec![DVec3::ZERO]).collect();
    assert!((accel_error(&pred, &still) - 1.0).abs() < 1e-12);
    assert!(jitter(&pred, 30.0) < 1e-9);
    // The predicted foot moves 1, 2, 3… m/frame while the true foot stands: sliding = mean of them.
    let slide = foot_sliding(&pred, &still, &[0], 0.005);
    assert!((slide - 4.5).abs() < 1e-12, "{slide}");
}

#[test]
fn windows_merge_the_remainder_as_wham_does() {
    assert_eq!(windows(0, Some(100)), vec![]);
    assert_eq!(windows(60, Some(100)), vec![(0, 60)]);
    assert_eq!(windows(100, Some(100)), vec![(0, 100)]);
    assert_eq!(windows(199, Some(100)), vec![(0, 199)]);
    assert_eq!(windows(200, Some(100)), vec![(0, 100), (100, 200)]);
    assert_eq!(windows(250, Some(100)), vec![(0, 100), (100, 250)]);
    assert_eq!(windows(250, None), vec![(0, 250)]);
}

#[test]
fn acceleration_error_is_measured_after_the_world_alignment() {
    // An accelerating walk, and the same walk in a world rotated by 90°, moved and scaled
    // (as a SLAM's world is): the motion is exact, so only the aligned error is zero.
    let gt: Vec<Vec<DVec3>> = (0..120)
        .map(|t| {
            let x = 0.5 * 0.001 * (t * t) as f64;
            (0..4)
                .map(|j| DVec3::new(x + 0.1 * j as f64, 0.9 + 0.05 * j as f64, 0.3 * j as f64))
                .collect()
        })
        .collect();
    let world = Sim3::new(
        0.7,
        quat_from_axis_angle(DVec3::new(0.0, std::f64::consts::FRAC_PI_2, 0.0)),
        DVec3::new(3.0, 1.0, -2.0),
    );
    let moved: Vec<Vec<DVec3>> = gt
        .iter()
        .map(|f| f.iter().map(|p| world.transform_point(*p)).collect())
        .collect();
    assert!(
        accel_error(&moved, &gt) > 1e-4,
        "{}",
        accel_error(&moved, &gt)
    );
    assert!(wa_accel_error(&moved, &gt) < 1e-12);
    // A real error survives the alignment: 1 mm/frame² on one joint of four → 0.25 mm/frame².
    let mut shaken = moved.clone();
    for (t, f) in shaken.iter_mut().enumerate() {
        // ±0.25 mm in the truth's units, 0.7 times that in the estimate's world.
        f[0].y += 0.7 * 0.000_25 * if t % 2 == 0 { 1.0 } else { -1.0 };
    }
    let e = wa_accel_error(&shaken, &gt);
    assert!((e - 0.000_25).abs() < 2e-5, "{e}");
}

#[test]
fn the_affine_fit_undoes_an_affine_map_in_its_own_space() {
    let gt = DepthMap::from_vec(3, 2, vec![1.0, 2.0, 3.5, 5.0, 8.0, f32::NAN]).unwrap();
    let (a, b) = (1.4f32, -0.3f32);
    // Depth space: p = (d − b) / a.
    let prior = DepthMap::from_vec(3, 2, gt.data.iter().map(|d| (d - b) / a).collect()).unwrap();
    let mut fit = AffineFit::default();
    fit.add(&prior, &gt, AffineSpace::Depth);
    let (fa, fb) = fit.solve().unwrap();
    assert!(
        (fa - a as f64).abs() < 1e-5 && (fb - b as f64).abs() < 1e-5,
        "{fa} {fb}"
    );
    let mut acc = DepthAccumulator::default();
    acc.add(
        &apply_affine(&prior, (fa, fb), AffineSpace::Depth),
        &gt,
        None,
    );
    assert!(acc.finish().unwrap().rel < 1e-6);
    // Disparity space: 1/d = a / p + b, so p = a / (1/d − b).
    let (a, b) = (0.8f32, 0.05f32);
    let prior =
        DepthMap::from_vec(3, 2, gt.data.iter().map(|d| a / (1.0 / d - b)).collect()).unwrap();
    let mut fit = AffineFit::default();
    fit.add(&prior, &gt, AffineSpace::Disparity);
    let (fa, fb) = fit.solve().unwrap();
    assert!(
        (fa - a as f64).abs() < 1e-5 && (fb - b as f64).abs() < 1e-5,
        "{fa} {fb}"
    );
    // A constant prior leaves two parameters undetermined.
    let flat = DepthMap::from_vec(3, 2, vec![2.0; 6]).unwrap();
    let mut fit = AffineFit::default();
    fit.add(&flat, &flat, AffineSpace::Depth);
    assert!(fit.solve().is_none());
}

#[test]
fn lag1_autocorrelation_of_known_series() {
    let series = |f: &dyn Fn(usize) -> f64| (0..1000).map(|t| (t, f(t))).collect::<Vec<_>>();
    // Alternating errors are perfectly anti-correlated, a slow ramp nearly perfectly correlated.
    let alt = series(&|t| if t % 2 == 0 { 1.0 } else { -1.0 });
    assert!((lag1_autocorrelation(std::slice::from_ref(&alt)).unwrap() + 1.0).abs() < 0.01);
    assert!(lag1_autocorrelation(&[series(&|t| t as f64)]).unwrap() > 0.99);
    // Every other frame missing: no consecutive pair is left to correlate.
    let gappy: Vec<(usize, f64)> = alt.iter().step_by(2).copied().collect();
    assert!(lag1_autocorrelation(&[gappy]).is_none());
    // A constant bias per track is not persistence.
    let biased = |b: f64| series(&|t| b + if t % 2 == 0 { 0.1 } else { -0.1 });
    assert!(lag1_autocorrelation(&[biased(5.0), biased(-5.0)]).unwrap() < -0.99);
    assert!(lag1_autocorrelation(&[vec![(0, 2.0), (1, 2.0)]]).is_none());
}

#[test]
fn depth_metrics_by_hand() {
    let gt = DepthMap::from_vec(2, 2, vec![1.0, 2.0, 4.0, f32::NAN]).unwrap();
    let pred = DepthMap::from_vec(2, 2, vec![1.1, 3.0, 4.0, 1.0]).unwrap();
    let mut acc = DepthAccumulator::default();
    acc.add(&pred, &gt, None);
    let s = acc.finish().unwrap();
    assert_eq!(s.pixels, 3);
    assert!((s.delta1 - 2.0 / 3.0).abs() < 1e-9);
    assert!((s.rel - (0.1 + 0.5 + 0.0) / 3.0).abs() < 1e-6);
    assert!((s.rmse_m - ((0.01 + 1.0) / 3.0f64).sqrt()).abs() < 1e-6);
}
