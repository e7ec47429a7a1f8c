//! Procedural human motion in SMPL pose parameters: a walking gait cycle driven by its phase, used
//! by the synthetic scenes and as a visual check of the body model (θ here means the same motion
//! on any SMPL-family body, since θ = 0 is SMPL's T-pose).

use glam::{DQuat, DVec3};

use crate::core::rotation::axis_angle_from_quat;
use crate::core::sequence::BODY_JOINTS;

/// SMPL joint indices used below (body_pose index = joint − 1).
const L_HIP: usize = 1;
const R_HIP: usize = 2;
const SPINE1: usize = 3;
const L_KNEE: usize = 4;
const R_KNEE: usize = 5;
const L_ANKLE: usize = 7;
const R_ANKLE: usize = 8;
const L_SHOULDER: usize = 16;
const R_SHOULDER: usize = 17;
const L_ELBOW: usize = 18;
const R_ELBOW: usize = 19;

/// How far the arms hang from the T-pose, radians.
const ARMS_DOWN: f64 = 1.35;

/// θ of a walking gait at `phase` (radians; one stride per 2π), scaled by `amplitude` (1 = a
/// normal walk, 0 = standing with the arms down).
pub fn walk_pose(phase: f64, amplitude: f64) -> [DVec3; BODY_JOINTS] {
    let mut pose = [DVec3::ZERO; BODY_JOINTS];
    let (s, a) = (phase.sin(), amplitude);
    let set = |pose: &mut [DVec3; BODY_JOINTS], joint: usize, q: DQuat| {
        pose[joint - 1] = axis_angle_from_quat(q)
    };
    // Hip flexion is a negative rotation about x (the thigh swings to +z, the walking direction).
    set(&mut pose, L_HIP, DQuat::from_rotation_x(-0.42 * a * s));
    set(&mut pose, R_HIP, DQuat::from_rotation_x(0.42 * a * s));
    // Knees bend most in the swing phase of each leg.
    let swing = |x: f64| (0.5 + 0.5 * x).powi(2);
    set(
        &mut pose,
        L_KNEE,
        DQuat::from_rotation_x(a * (0.1 + 0.75 * swing((phase + 1.2).sin()))),
    );
    set(
        &mut pose,
        R_KNEE,
        DQuat::from_rotation_x(
            a * (0.1 + 0.75 * swing((phase + 1.2 + std::f64::consts::PI).sin())),
        ),
    );
    set(
        &mut pose,
        L_ANKLE,
        DQuat::from_rotation_x(-0.15 * a * (phase + 0.6).cos()),
    );
    set(
        &mut pose,
        R_ANKLE,
        DQuat::from_rotation_x(0.15 * a * (phase + 0.6).cos()),
    );
    set(
        &mut pose,
        SPINE1,
        DQuat::from_rotation_x(0.05 * a) * DQuat::from_rotation_y(0.08 * a * s),
    );
    // Arms hang down from the T-pose and swing opposite to the legs.
    set(
        &mut pose,
        L_SHOULDER,
        DQuat::from_rotation_x(0.35 * a * s) * DQuat::from_rotation_z(-ARMS_DOWN),
    );
    set(
        &mut pose,
        R_SHOULDER,
        DQuat::from_rotation_x(-0.35 * a * s) * DQuat::from_rotation_z(ARMS_DOWN),
    );
    set(
        &mut pose,
        L_ELBOW,
        DQuat::from_rotation_y(-0.25 - 0.15 * a * (1.0 + s)),
    );
    set(
        &mut pose,
        R_ELBOW,
        DQuat::from_rotation_y(0.25 + 0.15 * a * (1.0 - s)),
    );
    pose
}
