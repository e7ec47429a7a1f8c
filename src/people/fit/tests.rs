//! Unit tests of `people::fit`.

use super::*;
use crate::core::landmarks::LANDMARKS;
use crate::core::rotation::matrix_from_axis_angle;
use glam::DVec2;

/// Landmarks made from a known body: the pairs' joints projected, world landmarks the joints
/// about the hips' midpoint; the other landmarks invisible.
fn landmarks_of(model: &BodyModel, k: &Intrinsics, frame: usize, p: &BodyParams) -> LandmarkFrame {
    let joints = model.joints(p);
    let mut f = LandmarkFrame {
        frame,
        image: [DVec2::ZERO; LANDMARKS],
        visibility: [0.0; LANDMARKS],
        world: [DVec3::ZERO; LANDMARKS],
        size_px: 200.0,
    };
    let hips = (joints[1] + joints[2]) / 2.0;
    for pair in &PAIRS {
        f.image[pair.landmark] = k.project(joints[pair.joint]).unwrap_or(DVec2::ZERO);
        f.world[pair.landmark] = joints[pair.joint] - hips;
        f.visibility[pair.landmark] = 0.99;
    }
    f
}

#[test]
fn a_body_seen_through_its_own_landmarks_is_recovered_in_metres() {
    let model = BodyModel::bundled().unwrap();
    let k = Intrinsics::default_for(512, 384);
    let mut betas = [0.0; NUM_BETAS];
    betas[0] = 0.8;
    betas[1] = -0.5;
    // Facing the camera (rotated π about x: SMPL's y up becomes the camera's −y), walking
    // across the view with the knees and elbows bent.
    let truth: Vec<BodyParams> = (0..10)
        .map(|i| {
            let s = i as f64 * 0.2;
            let mut body_pose = [DVec3::ZERO; BODY_JOINTS];
            body_pose[0] = DVec3::new(-0.4 - 0.2 * s.sin(), 0.0, 0.0); // left hip
            body_pose[3] = DVec3::new(0.5 + 0.2 * s.cos(), 0.0, 0.0); // left knee
            body_pose[17] = DVec3::new(0.0, -0.8, 0.0); // right elbow
            body_pose[15] = DVec3::new(0.0, 0.0, -0.6); // left shoulder
            BodyParams {
                global_orient: DVec3::new(std::f64::consts::PI * 0.95, 0.3, 0.0),
                body_pose,
                betas,
                transl: DVec3::new(-0.5 + 0.1 * s, 0.2, 4.0),
            }
        })
        .collect();
    let frames: Vec<LandmarkFrame> = truth
        .iter()
        .enumerate()
        .map(|(i, p)| landmarks_of(&model, &k, i, p))
        .collect();
    let (track, report) = fit_track(&model, &k, 0, &frames, &FitParams::default());
    assert_eq!(report.frames_fitted, 10);
    // The shape from the limb lengths: the model's height within 2 cm.
    let (fitted, true_height) = (model.stature(&report.betas), model.stature(&betas));
    assert!(
        (fitted - true_height).abs() < 0.02,
        "height {fitted} vs {true_height}"
    );
    for (p, t) in track.params.iter().zip(&truth) {
        let (jp, jt) = (model.joints(p), model.joints(t));
        let root = (jp[0] - jt[0]).length();
        assert!(root < 0.05, "root off by {root} m");
        let mpjpe = PAIRS
            .iter()
            .map(|q| (jp[q.joint] - jt[q.joint]).length())
            .sum::<f64>()
            / PAIRS.len() as f64;
        assert!(mpjpe < 0.04, "MPJPE over the landmark joints {mpjpe} m");
        let r = matrix_from_axis_angle(p.global_orient).transpose()
            * matrix_from_axis_angle(t.global_orient);
        assert!(
            axis_angle_from_matrix(r).length() < 0.1,
            "orientation off by {} rad",
            axis_angle_from_matrix(r).length()
        );
    }
    assert!(
        report.median_reprojection_px < 1.0,
        "{}",
        report.median_reprojection_px
    );
}

#[test]
fn a_frame_with_too_few_landmarks_is_skipped_not_guessed() {
    let model = BodyModel::bundled().unwrap();
    let k = Intrinsics::default_for(320, 240);
    let mut f = landmarks_of(
        &model,
        &k,
        0,
        &BodyParams {
            global_orient: DVec3::new(std::f64::consts::PI, 0.0, 0.0),
            transl: DVec3::new(0.0, 0.0, 3.0),
            ..Default::default()
        },
    );
    for v in f.visibility.iter_mut().skip(14) {
        *v = 0.1;
    }
    let (track, report) = fit_track(&model, &k, 3, &[f], &FitParams::default());
    assert!(track.is_empty());
    assert_eq!((report.frames_fitted, report.frames_skipped), (0, 1));
}
