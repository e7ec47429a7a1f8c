//! Unit tests of `slam::ba`.

use super::*;

/// The BA of the tests: keyframe 0 held, the other two keyframes' poses free, every depth free.
fn adjust_last_two(
    k: &Intrinsics,
    grid: &GridSpec,
    edges: &[Edge],
    params: &BaParams,
    kfs: &mut [KeyframeState],
    shared: &mut SharedCorrection,
) {
    let problem = BaProblem {
        k,
        grid,
        edges,
        pose_free: &[false, true, true],
        depth_free: &[true, true, true],
        params,
        frames: &[],
    };
    bundle_adjust(&problem, kfs, shared);
}
use glam::DQuat;

fn scene() -> (Intrinsics, GridSpec, Vec<Se3>, Vec<Vec<f64>>) {
    let k = Intrinsics::default_for(160, 120);
    let grid = GridSpec::new(&k, 8);
    // A wavy wall 3-5 m away seen from three cameras moving sideways and turning.
    let poses: Vec<Se3> = (0..3)
        .map(|i| {
            Se3::new(
                DQuat::from_rotation_y(0.04 * i as f64),
                DVec3::new(0.15 * i as f64, 0.02 * i as f64, 0.05 * i as f64),
            )
            .inverse()
        })
        .collect();
    let depth: Vec<Vec<f64>> = (0..3)
        .map(|_| {
            grid.points
                .iter()
                .map(|p| 1.0 / (4.0 + 0.8 * (p.x * 0.05).sin() * (p.y * 0.07).cos()))
                .collect()
        })
        .collect();
    (k, grid, poses, depth)
}

/// The farthest the free keyframes 1 and 2 end from their true camera positions, metres.
fn worst_position_error(kfs: &[KeyframeState], poses: &[Se3]) -> f64 {
    (1..3)
        .map(|i| {
            (kfs[i].cam_from_world.inverse().translation - poses[i].inverse().translation).length()
        })
        .fold(0.0, f64::max)
}

/// The keyframe's measurement over the true inverse depth, averaged over the grid.
fn measurement_over_truth(kf: &KeyframeState, truth: &[f64]) -> f64 {
    kf.prior.iter().zip(truth).map(|(m, d)| m / d).sum::<f64>() / truth.len() as f64
}

/// Exact targets: where the true geometry sends each grid pixel of i in j.
fn edges(k: &Intrinsics, grid: &GridSpec, poses: &[Se3], depth: &[Vec<f64>]) -> Vec<Edge> {
    let mut out = Vec::new();
    for i in 0..poses.len() {
        for j in 0..poses.len() {
            if i == j {
                continue;
            }
            let t = poses[j] * poses[i].inverse();
            let adj = adjoint(&t);
            let mut targets = Vec::new();
            let mut weights = Vec::new();
            for (px, p) in grid.points.iter().enumerate() {
                match project(k, &t, &adj, *p, depth[i][px]) {
                    Some((q, ..)) if q.x >= 0.0 && q.y >= 0.0 && q.x < 160.0 && q.y < 120.0 => {
                        targets.push(q);
                        weights.push(1.0);
                    }
                    _ => {
                        targets.push(*p);
                        weights.push(0.0);
                    }
                }
            }
            out.push(Edge {
                i,
                j,
                targets,
                weights,
            });
        }
    }
    out
}

#[test]
fn jacobians_match_finite_differences() {
    let (k, grid, poses, depth) = scene();
    let t = poses[1] * poses[0].inverse();
    let adj = adjoint(&t);
    let p = grid.points[40];
    let d = depth[0][40];
    let (q0, ji, jj, jd) = project(&k, &t, &adj, p, d).unwrap();
    let h = 1e-6;
    for a in 0..6 {
        let mut x = [0.0; 6];
        x[a] = h;
        let e = Se3::exp(DVec3::new(x[0], x[1], x[2]), DVec3::new(x[3], x[4], x[5]));
        // ξ_j perturbs T_j on the left; ξ_i perturbs T_i on the left.
        let (qj, ..) = project(&k, &(e * poses[1] * poses[0].inverse()), &adj, p, d).unwrap();
        let (qi, ..) = project(&k, &(poses[1] * (e * poses[0]).inverse()), &adj, p, d).unwrap();
        for row in 0..2 {
            let fj = ((qj - q0) / h)[row];
            let fi = ((qi - q0) / h)[row];
            assert!(
                (fj - jj[row][a]).abs() < 1e-3 * (1.0 + fj.abs()),
                "∂/∂ξ_j[{a}] {fj} vs {}",
                jj[row][a]
            );
            assert!(
                (fi - ji[row][a]).abs() < 1e-3 * (1.0 + fi.abs()),
                "∂/∂ξ_i[{a}] {fi} vs {}",
                ji[row][a]
            );
        }
    }
    let (qd, ..) = project(&k, &t, &adj, p, d + h).unwrap();
    for (row, j) in jd.iter().enumerate() {
        assert!((((qd - q0) / h)[row] - j).abs() < 1e-3);
    }
}

#[test]
fn recovers_poses_and_depths_from_exact_correspondences_and_a_depth_prior() {
    let (k, grid, poses, depth) = scene();
    let es = edges(&k, &grid, &poses, &depth);
    // Start from identity poses and flat depth 4 m, with the true depth as a noisy prior.
    let mut kfs: Vec<KeyframeState> = (0..3)
        .map(|i| KeyframeState {
            cam_from_world: if i == 0 { poses[0] } else { Se3::IDENTITY },
            inv_depth: vec![0.25; grid.len()],
            prior: depth[i]
                .iter()
                .enumerate()
                .map(|(px, d)| d * (1.0 + 0.02 * ((px % 7) as f64 - 3.0) / 3.0))
                .collect(),
            pivot: f64::NAN,
        })
        .collect();
    let params = BaParams {
        iterations: 12,
        huber_px: 2.0,
        depth_weight: 1.0,
        keyframe_scale: false,
        depth_field: false,
        depth_slope: false,
        field_anchor: 0.0,
    };
    adjust_last_two(
        &k,
        &grid,
        &es,
        &params,
        &mut kfs,
        &mut SharedCorrection::default(),
    );
    for i in 1..3 {
        let err =
            (kfs[i].cam_from_world.inverse().translation - poses[i].inverse().translation).length();
        let rot = kfs[i]
            .cam_from_world
            .rotation
            .angle_between(poses[i].rotation);
        assert!(err < 2e-3 && rot < 1e-3, "keyframe {i}: {err} m, {rot} rad");
    }
    let rel: f64 = kfs[0]
        .inv_depth
        .iter()
        .zip(&depth[0])
        .map(|(a, b)| ((a - b) / b).abs())
        .sum::<f64>()
        / grid.len() as f64;
    assert!(rel < 0.01, "mean inverse-depth error {rel}");
    // Motion-only BA recovers a frame's pose from the solved keyframes.
    let obs = [(0usize, &es[1])]; // edge 0 → 2
    let (pose, used) = motion_only(&k, &grid, &kfs, &obs, Se3::IDENTITY, 20, 2.0);
    assert!(used > 100.0);
    assert!((pose.inverse().translation - poses[2].inverse().translation).length() < 5e-3);
}

#[test]
fn keyframe_scales_absorb_a_flickering_measurement() {
    let (k, grid, poses, depth) = scene();
    let es = edges(&k, &grid, &poses, &depth);
    // Keyframe 0's measurement is right; 1's says everything is 10 % nearer, 2's 8 % farther.
    let flicker = [1.0, 1.1, 0.92];
    let start = |i: usize| KeyframeState {
        cam_from_world: if i == 0 { poses[0] } else { Se3::IDENTITY },
        inv_depth: vec![0.25; grid.len()],
        prior: depth[i].iter().map(|d| d * flicker[i]).collect(),
        pivot: f64::NAN,
    };
    let error = |kfs: &[KeyframeState]| worst_position_error(kfs, &poses);
    let solve = |keyframe_scale: bool| {
        let mut kfs: Vec<KeyframeState> = (0..3).map(start).collect();
        let params = BaParams {
            iterations: 15,
            huber_px: 2.0,
            depth_weight: 3.0,
            keyframe_scale,
            depth_field: false,
            depth_slope: false,
            field_anchor: 0.0,
        };
        adjust_last_two(
            &k,
            &grid,
            &es,
            &params,
            &mut kfs,
            &mut SharedCorrection::default(),
        );
        kfs
    };
    let fixed = solve(false);
    let free = solve(true);
    assert!(
        error(&free) < 2e-3,
        "with keyframe scales: {} m",
        error(&free)
    );
    assert!(
        error(&fixed) > 5.0 * error(&free),
        "the fixed measurement should pull the poses: {} vs {} m",
        error(&fixed),
        error(&free)
    );
    // The solved scales undo the flicker: the folded measurement matches the truth.
    for (i, kf) in free.iter().enumerate() {
        let ratio = measurement_over_truth(kf, &depth[i]);
        assert!(
            (ratio - 1.0).abs() < 0.01,
            "keyframe {i}: measurement / truth {ratio}"
        );
    }
}

#[test]
fn a_keyframe_that_sees_almost_nothing_keeps_its_measurements_scale() {
    let (k, grid, poses, depth) = scene();
    let mut es = edges(&k, &grid, &poses, &depth);
    // Keyframe 2 is nearly all people: from it, 1 pixel in 40 is matched (2.5 % of the grid).
    for e in es.iter_mut().filter(|e| e.i == 2) {
        for (px, w) in e.weights.iter_mut().enumerate() {
            if px % 40 != 0 {
                *w = 0.0;
            }
        }
    }
    // Both keyframes' measurements say 10 % nearer than the truth.
    let mut kfs: Vec<KeyframeState> = (0..3)
        .map(|i| KeyframeState {
            cam_from_world: if i == 0 { poses[0] } else { Se3::IDENTITY },
            inv_depth: vec![0.25; grid.len()],
            prior: depth[i]
                .iter()
                .map(|d| d * if i == 0 { 1.0 } else { 1.1 })
                .collect(),
            pivot: f64::NAN,
        })
        .collect();
    let params = BaParams {
        iterations: 15,
        huber_px: 2.0,
        depth_weight: 3.0,
        keyframe_scale: true,
        depth_field: false,
        depth_slope: false,
        field_anchor: 0.0,
    };
    adjust_last_two(
        &k,
        &grid,
        &es,
        &params,
        &mut kfs,
        &mut SharedCorrection::default(),
    );
    let ratio = |i: usize| measurement_over_truth(&kfs[i], &depth[i]);
    // Keyframe 1 sees the wall: its scale is solved and undoes the error.
    assert!((ratio(1) - 1.0).abs() < 0.01, "keyframe 1: {}", ratio(1));
    // Keyframe 2's scale is not solved: its measurement is as it came. (These correspondences are
    // exact, so here the 2.5 % would have told the scale; in a real view that is nearly all
    // people, the few "static" matches include the people the masks miss.)
    assert!(
        (ratio(2) - 1.1).abs() < 1e-12,
        "keyframe 2: measurement / truth {}",
        ratio(2)
    );
}

#[test]
fn a_shared_field_absorbs_an_image_space_bias_of_the_measurement() {
    let (k, grid, poses, depth) = scene();
    let es = edges(&k, &grid, &poses, &depth);
    // Every keyframe's measurement carries the same bias: depth 6 % too small at the left edge
    // and too large at the right, bowed from top to bottom.
    let truth = SharedCorrection {
        field: [0.06, 0.0, 0.0, 0.0, -0.04, 0.0, 0.02, 0.0, 0.0],
        slope: 0.0,
    };
    let warped = SharedCorrection {
        field: truth.field.map(|c| -c),
        slope: 0.0,
    };
    let start = |i: usize| KeyframeState {
        cam_from_world: if i == 0 { poses[0] } else { Se3::IDENTITY },
        inv_depth: vec![0.25; grid.len()],
        prior: depth[i]
            .iter()
            .zip(&grid.field_basis)
            .map(|(d, phi)| warped.apply(*d, f64::NAN, 0.0, phi))
            .collect(),
        pivot: f64::NAN,
    };
    let error = |kfs: &[KeyframeState]| worst_position_error(kfs, &poses);
    let solve = |depth_field: bool| {
        let mut kfs: Vec<KeyframeState> = (0..3).map(start).collect();
        let mut shared = SharedCorrection::default();
        let params = BaParams {
            iterations: 20,
            huber_px: 2.0,
            depth_weight: 30.0,
            keyframe_scale: true,
            depth_field,
            depth_slope: false,
            field_anchor: 0.0,
        };
        adjust_last_two(&k, &grid, &es, &params, &mut kfs, &mut shared);
        (kfs, shared)
    };
    let (fixed, _) = solve(false);
    let (free, shared) = solve(true);
    assert!(error(&free) < 2e-3, "with the field: {} m", error(&free));
    assert!(
        error(&fixed) > 5.0 * error(&free),
        "the biased measurement should pull the poses: {} vs {} m",
        error(&fixed),
        error(&free)
    );
    // The cubic terms are not orthogonal over the grid (u³ leans on u), so the field is
    // compared where it acts: its change of depth at every grid pixel.
    let off: Vec<f64> = grid
        .field_basis
        .iter()
        .map(|phi| {
            shared.apply(1.0, f64::NAN, 0.0, phi).ln() - truth.apply(1.0, f64::NAN, 0.0, phi).ln()
        })
        .collect();
    let worst = off.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let rms = (off.iter().map(|v| v * v).sum::<f64>() / off.len() as f64).sqrt();
    let bias_rms = (grid
        .field_basis
        .iter()
        .map(|phi| truth.apply(1.0, f64::NAN, 0.0, phi).ln().powi(2))
        .sum::<f64>()
        / off.len() as f64)
        .sqrt();
    // The bias spans −9.5 … +7.2 %; the weak prior on c and the grid's corners leave a little.
    assert!(
        rms < 0.01 && worst < 0.025,
        "the solved field is off the bias by {:.2} % rms, {:.2} % at worst",
        100.0 * rms,
        100.0 * worst
    );
    assert!(
        bias_rms > 4.0 * rms,
        "the field should remove most of the bias: {bias_rms} rms before, {rms} after"
    );
}

#[test]
fn a_shared_slope_about_the_people_undoes_a_calibration_right_only_at_their_depth() {
    let (k, _, poses, _) = scene();
    // A fine grid: the slope's weak prior (FIELD_PRIOR) is negligible beside the data only with
    // about as many pixels as a real keyframe's grid has.
    let grid = GridSpec::new(&k, 2);
    // A floor-to-wall scene from 2 m (left) to 6 m (right), the people at 3.5 m. The calibration
    // is right at the people's depth and its slope is off: m* = m + κ*(m − q), κ* = 0.15, so the
    // far scene is measured 9 % too near and the near one 6 % too far.
    let depth: Vec<Vec<f64>> = (0..3)
        .map(|_| {
            grid.points
                .iter()
                .map(|p| 1.0 / (2.0 + 4.0 * p.x / 160.0 + 0.3 * (p.y * 0.07).cos()))
                .collect()
        })
        .collect();
    let es = edges(&k, &grid, &poses, &depth);
    let (q, kappa) = (1.0 / 3.5, 0.15);
    let start = |i: usize| KeyframeState {
        cam_from_world: if i == 0 { poses[0] } else { Se3::IDENTITY },
        inv_depth: vec![0.3; grid.len()],
        prior: depth[i]
            .iter()
            .map(|m| (m + kappa * q) / (1.0 + kappa))
            .collect(),
        pivot: q,
    };
    let error = |kfs: &[KeyframeState]| worst_position_error(kfs, &poses);
    let solve = |depth_slope: bool| {
        let mut kfs: Vec<KeyframeState> = (0..3).map(start).collect();
        let mut shared = SharedCorrection::default();
        let params = BaParams {
            iterations: 20,
            huber_px: 2.0,
            depth_weight: 30.0,
            keyframe_scale: true,
            depth_field: false,
            depth_slope,
            field_anchor: 0.0,
        };
        adjust_last_two(&k, &grid, &es, &params, &mut kfs, &mut shared);
        (kfs, shared)
    };
    let (fixed, held) = solve(false);
    let (free, shared) = solve(true);
    assert_eq!(
        held.slope, 0.0,
        "the slope is not solved without depth_slope"
    );
    assert!(
        (shared.slope - kappa).abs() < 0.02,
        "solved slope {} against {kappa}",
        shared.slope
    );
    assert!(error(&free) < 3e-3, "with the slope: {} m", error(&free));
    assert!(
        error(&fixed) > 3.0 * error(&free),
        "the measurement's slope should pull the poses: {} vs {} m",
        error(&fixed),
        error(&free)
    );
    // The corrected measurement is the truth, the far scene and the near one alike.
    let kf = &free[0];
    let worst = kf
        .prior
        .iter()
        .zip(&depth[0])
        .zip(&grid.field_basis)
        .map(|((m, d), phi)| (shared.apply(*m, kf.pivot, 0.0, phi) / d - 1.0).abs())
        .fold(0.0, f64::max);
    assert!(
        worst < 0.01,
        "corrected measurement off the truth by {worst}"
    );
}

#[test]
fn a_keyframe_that_sees_almost_nothing_keeps_to_the_cameras_motion() {
    let k = Intrinsics::default_for(160, 120);
    let grid = GridSpec::new(&k, 8);
    // Four keyframes three frames apart on a camera moving at constant velocity past the wall.
    let poses: Vec<Se3> = (0..4)
        .map(|i| {
            let i = i as f64;
            Se3::new(
                DQuat::from_rotation_y(0.02 * i),
                DVec3::new(0.1 * i, 0.01 * i, 0.03 * i),
            )
            .inverse()
        })
        .collect();
    let wall = |p: &DVec2| 1.0 / (4.0 + 0.8 * (p.x * 0.05).sin() * (p.y * 0.07).cos());
    let depth: Vec<Vec<f64>> = (0..4)
        .map(|_| grid.points.iter().map(wall).collect())
        .collect();
    let mut es = edges(&k, &grid, &poses, &depth);
    // Keyframe 2 is nearly all people: 1 pixel in 40 of its edges is matched, and those matches
    // lie on a person the masks missed, who walks 6 px a keyframe against the wall.
    for e in es.iter_mut().filter(|e| e.i == 2 || e.j == 2) {
        let walk = if e.j == 2 { 6.0 } else { -6.0 };
        for (px, (w, t)) in e.weights.iter_mut().zip(e.targets.iter_mut()).enumerate() {
            if px % 40 == 0 {
                t.x += walk * (e.i as f64 - e.j as f64).abs();
            } else {
                *w = 0.0;
            }
        }
    }
    let params = BaParams {
        iterations: 15,
        huber_px: 2.0,
        depth_weight: 3.0,
        keyframe_scale: false,
        depth_field: false,
        depth_slope: false,
        field_anchor: 0.0,
    };
    let solve = |frames: &[usize]| {
        let mut kfs: Vec<KeyframeState> = (0..4)
            .map(|i| KeyframeState {
                cam_from_world: if i == 0 { poses[0] } else { Se3::IDENTITY },
                inv_depth: vec![0.25; grid.len()],
                prior: depth[i].clone(),
                pivot: f64::NAN,
            })
            .collect();
        let problem = BaProblem {
            k: &k,
            grid: &grid,
            edges: &es,
            pose_free: &[false, true, true, true],
            depth_free: &[true; 4],
            params: &params,
            frames,
        };
        bundle_adjust(&problem, &mut kfs, &mut SharedCorrection::default());
        let centre = |kf: &KeyframeState| kf.cam_from_world.inverse().translation;
        let err = |i: usize| (centre(&kfs[i]) - poses[i].inverse().translation).length();
        (err(1).max(err(3)), err(2))
    };
    let (others_free, weak_free) = solve(&[]);
    let (others_held, weak_held) = solve(&[0, 3, 6, 9]);
    // The keyframes that see the wall stay within a centre or two of the walker's pull either
    // way (8.5 and 13 mm when written).
    assert!(
        others_free < 0.02 && others_held < 0.02,
        "{others_free} {others_held} m"
    );
    // Without the prior the walker's matches take keyframe 2 with them (0.12 m); with it, it
    // stays on the camera's path between keyframes 1 and 3 (8.6 mm).
    assert!(weak_held < 0.015, "with the motion prior: {weak_held} m");
    assert!(
        weak_free > 5.0 * weak_held,
        "without it: {weak_free} m against {weak_held}"
    );
}
