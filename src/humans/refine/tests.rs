//! Unit tests of `humans::refine`.

use super::*;
use crate::core::BodyParams;

#[test]
fn the_pose_prior_pulls_a_knee_beyond_its_range_back() {
    let model = BodyModel::bundled().unwrap();
    let n = 10;
    let mut p = BodyParams::default();
    p.body_pose[3] = DVec3::new(3.0, 0.0, 0.0); // left knee, 3.0 rad > 2.6
    p.body_pose[4] = DVec3::new(1.0, 0.0, 0.0); // right knee, in range
    let track = BodyTrack {
        id: 0,
        frame_ids: (0..n).collect(),
        params: vec![p; n],
        interpolated: vec![false; n],
    };
    let cams = vec![Se3::IDENTITY; n];
    let params = RefineParams {
        pose_prior_weight: 4.0,
        ..Default::default()
    };
    let (out, _) = refine_track(&model, &track, &cams, None, &params);
    // argmin (a − 3)² + 4 (a − 2.6)² = 2.6 + 0.4 / 5.
    assert!(
        (out.params[5].body_pose[3].length() - 2.68).abs() < 1e-6,
        "{}",
        out.params[5].body_pose[3]
    );
    assert!((out.params[5].body_pose[4].length() - 1.0).abs() < 1e-6);
    assert_eq!(
        (joints_beyond_range(&track), joints_beyond_range(&out)),
        (n, n)
    );
    let off = RefineParams {
        pose_prior_weight: 0.0,
        ..Default::default()
    };
    assert!(
        (refine_track(&model, &track, &cams, None, &off).0.params[5].body_pose[3].length() - 3.0)
            .abs()
            < 1e-6
    );
}

#[test]
fn banded_solve_matches_a_dense_solve() {
    // A pentadiagonal SPD system of 6 unknowns.
    let n = 6;
    let mut dense = vec![vec![0.0; n]; n];
    for i in 0..n {
        dense[i][i] = 6.0 + i as f64;
        if i + 1 < n {
            dense[i][i + 1] = -1.5;
            dense[i + 1][i] = -1.5;
        }
        if i + 2 < n {
            dense[i][i + 2] = 0.5;
            dense[i + 2][i] = 0.5;
        }
    }
    let x_true: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7).sin()).collect();
    let mut b: Vec<f64> = (0..n)
        .map(|i| (0..n).map(|j| dense[i][j] * x_true[j]).sum())
        .collect();
    let mut band: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            (0..3)
                .map(|k| if i + k < n { dense[i][i + k] } else { 0.0 })
                .collect()
        })
        .collect();
    assert!(banded_cholesky_solve(&mut band, &mut b));
    for (x, t) in b.iter().zip(&x_true) {
        assert!((x - t).abs() < 1e-12, "{x} vs {t}");
    }
}

#[test]
fn depth_jitter_is_removed_and_the_image_position_kept() {
    let model = BodyModel::bundled().unwrap();
    let n = 60;
    let cams = vec![Se3::IDENTITY; n];
    let c = model.pelvis(&[0.0; 10]);
    let truth: Vec<DVec3> = (0..n)
        .map(|f| DVec3::new(-1.0 + 0.03 * f as f64, 0.2, 4.0))
        .collect();
    // Depth noise of ±8 %, along the ray.
    let params: Vec<BodyParams> = truth
        .iter()
        .enumerate()
        .map(|(f, x)| BodyParams {
            transl: *x * (1.0 + 0.08 * if f % 2 == 0 { 1.0 } else { -1.0 }) - c,
            ..Default::default()
        })
        .collect();
    let track = BodyTrack {
        id: 0,
        frame_ids: (0..n).collect(),
        params,
        interpolated: vec![false; n],
    };
    let (refined, _) = refine_track(&model, &track, &cams, None, &RefineParams::default());
    let err = |t: &BodyTrack| {
        (5..n - 5)
            .map(|f| (model.joints(&t.params[f])[0] - truth[f]).length())
            .fold(0.0, f64::max)
    };
    let (before, after) = (err(&track), err(&refined));
    assert!(after < 0.25 * before, "pelvis error {before} → {after} m");
    assert_eq!(
        refine_track(
            &model,
            &track,
            &cams,
            None,
            &RefineParams {
                backend: RefineBackend::None,
                ..Default::default()
            }
        )
        .0,
        track
    );
}
