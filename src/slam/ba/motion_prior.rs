//! A keyframe that sees almost nothing of the scene keeps to the camera's motion around it. In a
//! view of nearly all people (docs/SLAM.md) a keyframe's edges carry a few dozen trusted
//! correspondences, some of them on people the masks missed, and E_Σ' alone lets its pose jump
//! (crowd seed 2: 0.4–1 m and 6–27° in one frame where the camera moved 15 mm). A real camera —
//! hand-held, on a walker, on a rig — moves smoothly over the tenth of a second between keyframes,
//! so such a keyframe's pose gets a prior towards the constant-velocity motion of its neighbours:
//! its centre and rotation interpolated between the keyframes before and after it (extrapolated
//! from the two before when it is the newest), with a spread of `MOTION_SPREAD_M` and
//! `MOTION_SPREAD_RAD`. Keyframes whose edges see the scene (`observes`) get none: there the flow
//! decides.

use glam::{DMat3, DQuat, DVec3};

use super::{BaProblem, KeyframeState, MIN_SCALE_SHARE, trusted_cells};

/// How far a camera's centre may leave the constant-velocity path over a keyframe gap: a
/// hand-held camera accelerating at ~2 m/s² strays ~1 cm from it over a few tenths of a second.
const MOTION_SPREAD_M: f64 = 0.02;

/// The same for its rotation (~1°): a turning head or hand changes its angular velocity by a few
/// radians per second squared.
const MOTION_SPREAD_RAD: f64 = 0.02;

/// A weak keyframe `h` and the two keyframes its motion prior interpolates between: the pose
/// expected at `h` is `a`'s moved by `beta` of the way to `b` (beta > 1 extrapolates).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct MotionLink {
    pub h: usize,
    pub a: usize,
    pub b: usize,
    pub beta: f64,
    /// The spreads' factor: the keyframe's seen share over `MIN_SCALE_SHARE`.
    pub spread: f64,
}

/// The spreads shrink with the seen share, at most to this fraction of theirs.
const MIN_SPREAD_SHARE: f64 = 0.1;

/// One linearised prior: 6 residual rows (centre, then rotation; already divided by their
/// spreads) and each keyframe's 6 × 6 Jacobian block with respect to its twist (ρ, ω).
pub(super) struct MotionTerm {
    pub residual: [f64; 6],
    pub blocks: Vec<(usize, [[f64; 6]; 6])>,
}

/// The share of the grid keyframe `h`'s edges (either end) match with trusted correspondences,
/// on average over its edges (0 without edges).
pub(super) fn seen_share(problem: &BaProblem<'_>, h: usize) -> f64 {
    let (trusted, cells) = trusted_cells(problem, |e| e.i == h || e.j == h);
    if cells == 0 {
        0.0
    } else {
        trusted as f64 / cells as f64
    }
}

/// The motion links of every free keyframe that does not observe the scene (none without the
/// keyframes' frame numbers).
pub(super) fn links(problem: &BaProblem<'_>) -> Vec<MotionLink> {
    let frames = problem.frames;
    let n = problem.pose_free.len().min(frames.len());
    let mut out = Vec::new();
    for h in 1..n {
        let share = seen_share(problem, h);
        if !problem.pose_free[h] || share >= MIN_SCALE_SHARE {
            continue;
        }
        let (a, b) = if h + 1 < n {
            (h - 1, h + 1)
        } else if h >= 2 {
            (h - 2, h - 1)
        } else {
            continue;
        };
        let span = frames[b] as f64 - frames[a] as f64;
        if span <= 0.0 {
            continue;
        }
        let beta = (frames[h] as f64 - frames[a] as f64) / span;
        // The less a keyframe sees, the less its few matches may move it off the camera's path.
        let spread = (share / MIN_SCALE_SHARE).max(MIN_SPREAD_SHARE);
        out.push(MotionLink {
            h,
            a,
            b,
            beta,
            spread,
        });
    }
    out
}

/// The rotation vector of `q`, the short way round.
fn rotation_vector(q: DQuat) -> DVec3 {
    let q = if q.w < 0.0 { -q } else { q };
    q.to_scaled_axis()
}

/// The linearised prior of one link at the keyframes' current poses (`cam_from_world`, updated on
/// the left: the centre c = −Rᵀt moves by −Rᵀρ, the rotation by ω).
pub(super) fn term(link: &MotionLink, kfs: &[KeyframeState]) -> MotionTerm {
    let pose = |i: usize| kfs[i].cam_from_world;
    let centre = |i: usize| pose(i).inverse().translation;
    let (pa, pb, ph) = (pose(link.a), pose(link.b), pose(link.h));
    let expected_centre = centre(link.a).lerp(centre(link.b), link.beta);
    let relative = rotation_vector(pb.rotation * pa.rotation.conjugate());
    let expected_rotation = DQuat::from_scaled_axis(relative * link.beta) * pa.rotation;
    let (sm, sr) = (
        MOTION_SPREAD_M * link.spread,
        MOTION_SPREAD_RAD * link.spread,
    );
    let rc = (centre(link.h) - expected_centre) / sm;
    let rr = rotation_vector(ph.rotation * expected_rotation.conjugate()) / sr;
    let block = |i: usize, weight: f64| {
        let rt = DMat3::from_quat(pose(i).rotation).transpose();
        let mut j = [[0.0; 6]; 6];
        for (row, line) in j.iter_mut().take(3).enumerate() {
            for (col, v) in line.iter_mut().take(3).enumerate() {
                *v = -weight * rt.col(col)[row] / sm;
            }
        }
        for (row, line) in j.iter_mut().skip(3).enumerate() {
            line[row + 3] = weight / sr;
        }
        (i, j)
    };
    MotionTerm {
        residual: [rc.x, rc.y, rc.z, rr.x, rr.y, rr.z],
        blocks: vec![
            block(link.h, 1.0),
            block(link.a, -(1.0 - link.beta)),
            block(link.b, -link.beta),
        ],
    }
}

impl MotionTerm {
    /// ½‖r‖², in the BA's units (a spread's worth of deviation costs as much as a correspondence
    /// one pixel off).
    pub fn cost(&self) -> f64 {
        0.5 * self.residual.iter().map(|r| r * r).sum::<f64>()
    }
}
