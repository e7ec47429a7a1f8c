//! How the camera moves, from the pixels alone: static, rotation only, translating, or translating
//! forward, per window of frames and for the whole sequence. Only a translating camera makes the
//! scene's depth observable from motion (the paper's §3.2.3 SLAM takes depth from the calibrated
//! measurement; without a depth network, flow is all there is): a pure rotation moves every pixel by
//! the homography K R K⁻¹ whatever its depth. So each frame's correspondences against its keyframe
//! get the best pure-rotation homography (Kabsch on the bearing vectors, refitted without the
//! outliers), and what it leaves — the parallax — says whether the motion showed any depth. The
//! parallax is measured against the keyframe, so slow translation accumulates until it shows, and
//! over the BA's edges between keyframes, whose baselines are longer still where keyframes come
//! often (a camera walking forward loses its view quickly).

use glam::{DMat3, DQuat, DVec2, DVec3};
use serde::{Deserialize, Serialize};

use super::{REFERENCE_WIDTH_PX, TRUSTED_WEIGHT, median};
use crate::core::Intrinsics;

/// Fewer trusted correspondences than this give no sample: a rotation from a handful of points says
/// little about the rest of the view.
const MIN_POINTS: usize = 12;
/// Correspondences whose residual after the first fit exceeds this many times the median (and
/// `OUTLIER_FLOOR_PX`) are left out of the second: a mismatch or an unmasked mover.
const OUTLIER_MEDIANS: f64 = 3.0;
const OUTLIER_FLOOR_PX: f64 = 1.0;
/// Below this median parallax (pixels at 512 px width) the residual's direction is noise.
const RADIAL_MIN_PARALLAX_PX: f64 = 1.0;
/// Residuals shorter than this (pixels) point nowhere in particular.
const RADIAL_MIN_RESIDUAL_PX: f64 = 0.5;
/// Travel is along the optical axis when the residual's mean cosine with the radial direction
/// exceeds this (a focus of expansion well inside the image gives 0.8–1; sideways travel about 0).
const FORWARD_EXPANSION: f64 = 0.5;

/// One frame's motion against its keyframe, in pixels at 512 px image width.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ParallaxSample {
    /// Median length of the trusted correspondences' flow.
    pub flow_px: f64,
    /// Median distance of the trusted correspondences from where the best pure rotation puts them.
    pub parallax_px: f64,
    /// That rotation's angle, degrees.
    pub rotation_deg: f64,
    /// Whether the flow left after the rotation radiates from about the image centre (travel along
    /// the optical axis, forward or back); `None` without parallax enough to say.
    pub along_axis: Option<bool>,
}

/// The motion of a window of frames, or of the sequence.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MotionClass {
    /// The view does not move: no flow beyond the noise.
    Static,
    /// The view turns, but the parallax stays in the noise: depth is not observable from motion.
    Rotation,
    /// The camera's translation shows as parallax: depth is observable.
    Translating,
    /// Translating, mostly along the optical axis (walking or driving forward).
    Forward,
}

impl MotionClass {
    pub fn name(self) -> &'static str {
        match self {
            MotionClass::Static => "static",
            MotionClass::Rotation => "rotation",
            MotionClass::Translating => "translating",
            MotionClass::Forward => "forward",
        }
    }

    /// Whether the motion makes the scene's depth observable.
    pub fn translates(self) -> bool {
        matches!(self, MotionClass::Translating | MotionClass::Forward)
    }

    /// What the class means for the reconstruction, for the report and the app's banner.
    pub fn meaning(self) -> &'static str {
        match self {
            MotionClass::Static => {
                "the camera does not move: the scene's depth cannot be seen from motion"
            }
            MotionClass::Rotation => {
                "the camera only turns: the scene's depth cannot be seen from motion"
            }
            MotionClass::Translating | MotionClass::Forward => {
                "the camera translates: the scene's depth is seen from motion"
            }
        }
    }
}

/// A window's class and what decided it (pixels at 512 px width).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MotionWindow {
    pub first_frame: usize,
    pub last_frame: usize,
    pub class: MotionClass,
    /// The largest per-frame parallax in the window (`None`: no frame had enough correspondences).
    pub parallax_px: Option<f64>,
    /// The largest per-frame median flow in the window.
    pub flow_px: Option<f64>,
}

/// The motion of the sequence (written to slam.json as `motion`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MotionSummary {
    pub sequence: MotionClass,
    /// Share of the windows that translate.
    pub translating_fraction: f64,
    pub windows: Vec<MotionWindow>,
    /// The thresholds it was decided with (pixels at 512 px width).
    pub parallax_threshold_px: f64,
    pub static_threshold_px: f64,
}

/// The thresholds of the classification (the `slam.motion_*` keys).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionParams {
    /// Frames per window.
    pub window: usize,
    /// A window whose parallax stays below this does not translate.
    pub parallax_px: f64,
    /// A window whose flow stays below this does not move.
    pub static_px: f64,
    /// The sequence translates when at least this share of its windows do.
    pub translating_share: f64,
}

/// The best rotation R with `to ≈ R from` for unit bearing pairs (Kabsch); `None` when the points
/// do not determine one.
fn kabsch(pairs: &[(DVec3, DVec3)]) -> Option<DMat3> {
    let mut m = [[0.0; 3]; 3];
    for (from, to) in pairs {
        for (r, row) in m.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v += to[r] * from[c];
            }
        }
    }
    let (r, _) = crate::core::rotation::procrustes_rotation(&m)?;
    r.is_finite().then_some(r)
}

/// One frame's flow and the parallax left after the best pure rotation, from its correspondences
/// against a keyframe: grid `points` in the keyframe, their `targets` in the frame, the tracker's
/// `weights`, and the grid pixels near a person (`human`, left out: people move on their own).
pub fn rotation_parallax(
    k: &Intrinsics,
    points: &[DVec2],
    targets: &[DVec2],
    weights: &[f32],
    human: &[bool],
) -> Option<ParallaxSample> {
    let bearing = |p: &DVec2| DVec3::new((p.x - k.cx) / k.fx, (p.y - k.cy) / k.fy, 1.0).normalize();
    let project = |q: DVec3| {
        (q.z > 1e-9).then(|| DVec2::new(k.fx * q.x / q.z + k.cx, k.fy * q.y / q.z + k.cy))
    };
    let used: Vec<(DVec2, DVec2)> = points
        .iter()
        .zip(targets)
        .zip(weights)
        .zip(human)
        .filter(|(((_, t), w), h)| **w > TRUSTED_WEIGHT && !**h && t.is_finite())
        .map(|(((p, t), _), _)| (*p, *t))
        .collect();
    if used.len() < MIN_POINTS {
        return None;
    }
    let px = REFERENCE_WIDTH_PX / f64::from(k.width.max(1));
    let residuals = |r: &DMat3, set: &[(DVec2, DVec2)]| -> Vec<f64> {
        set.iter()
            .map(|(p, t)| project(*r * bearing(p)).map_or(f64::INFINITY, |q| (q - *t).length()))
            .collect()
    };
    let pairs = |set: &[(DVec2, DVec2)]| -> Vec<(DVec3, DVec3)> {
        set.iter().map(|(p, t)| (bearing(p), bearing(t))).collect()
    };
    let r0 = kabsch(&pairs(&used))?;
    let res0 = residuals(&r0, &used);
    let cut = (OUTLIER_MEDIANS * median(res0.clone())?).max(OUTLIER_FLOOR_PX);
    let inliers: Vec<(DVec2, DVec2)> = used
        .iter()
        .zip(&res0)
        .filter(|(_, r)| **r <= cut)
        .map(|(x, _)| *x)
        .collect();
    let r = if inliers.len() >= MIN_POINTS {
        kabsch(&pairs(&inliers))?
    } else {
        r0
    };
    // The parallax over every trusted correspondence, outliers included, with the median doing the
    // rejecting: the refit only keeps them from tilting the rotation.
    let parallax = median(residuals(&r, &used))?;
    let flow: Vec<f64> = used.iter().map(|(p, t)| (*t - *p).length()).collect();
    let angle = DQuat::from_mat3(&r).angle_between(DQuat::IDENTITY);
    // Which way the camera travels only shows where there is parallax to show it.
    let along_axis = if parallax * px >= RADIAL_MIN_PARALLAX_PX {
        let rotated: Vec<(DVec2, DVec2)> = inliers
            .iter()
            .filter_map(|(p, t)| project(r * bearing(p)).map(|q| (q, *t)))
            .collect();
        expansion(&rotated, DVec2::new(k.cx, k.cy)).map(|e| e.abs() > FORWARD_EXPANSION)
    } else {
        None
    };
    Some(ParallaxSample {
        flow_px: median(flow)? * px,
        parallax_px: parallax * px,
        rotation_deg: angle.to_degrees(),
        along_axis,
    })
}

/// How radially the flow left after the rotation runs, about the image centre `c`: the mean cosine
/// between each residual and its pixel's direction from the centre, weighted by the residual's
/// length (+1: pure expansion, −1: contraction, about 0: sideways). Travel along the optical axis
/// makes the residual radiate from the focus of expansion near the centre; travel across it leaves
/// a residual along the travel whose sign changes with depth. Measured on the residual rather than
/// through an essential matrix, whose linear fit is known to pull the translation towards the
/// optical axis when the baseline is small against the rotation (an orbit then looks forward).
fn expansion(rotated_to_target: &[(DVec2, DVec2)], c: DVec2) -> Option<f64> {
    let (mut num, mut den) = (0.0, 0.0);
    for (q, t) in rotated_to_target {
        let (r, d) = (*t - *q, *q - c);
        if r.length() < RADIAL_MIN_RESIDUAL_PX || d.length() < 1.0 {
            continue;
        }
        num += d.normalize().dot(r);
        den += r.length();
    }
    (den > 0.0).then(|| num / den)
}

/// The class of each window of the `frames` frames and of the sequence, from `samples` (the frame
/// each was measured at — the later of its two views — and the sample). A translating window is
/// forward when most of its samples that show parallax radiate from about the image centre.
pub fn classify(
    frames: usize,
    samples: &[(usize, ParallaxSample)],
    params: &MotionParams,
) -> MotionSummary {
    let n = frames;
    let size = params.window.max(2);
    let mut windows = Vec::new();
    let mut first = 0;
    while first < n {
        // A short tail joins the window before it.
        let mut last = (first + size).min(n) - 1;
        if n - 1 - last < size / 2 {
            last = n - 1;
        }
        let max_of = |f: fn(&ParallaxSample) -> f64| {
            samples
                .iter()
                .filter(|(t, _)| (first..=last).contains(t))
                .map(|(_, s)| f(s))
                .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))))
        };
        let parallax = max_of(|s| s.parallax_px);
        let flow = max_of(|s| s.flow_px);
        let class = match (flow, parallax) {
            (Some(f), _) if f < params.static_px => MotionClass::Static,
            (_, Some(p)) if p < params.parallax_px => MotionClass::Rotation,
            (Some(_), Some(_)) => {
                let showing: Vec<Option<bool>> = samples
                    .iter()
                    .filter(|(t, s)| {
                        (first..=last).contains(t) && s.parallax_px >= params.parallax_px
                    })
                    .map(|(_, s)| s.along_axis)
                    .collect();
                let ahead = showing.iter().filter(|f| **f == Some(true)).count();
                if 2 * ahead > showing.len() {
                    MotionClass::Forward
                } else {
                    MotionClass::Translating
                }
            }
            // Nothing to go by (the view was lost throughout): the SLAM's own estimate stands.
            _ => MotionClass::Translating,
        };
        windows.push(MotionWindow {
            first_frame: first,
            last_frame: last,
            class,
            parallax_px: parallax,
            flow_px: flow,
        });
        first = last + 1;
    }
    let count = |f: fn(MotionClass) -> bool| windows.iter().filter(|w| f(w.class)).count();
    let translating = count(MotionClass::translates);
    let share = translating as f64 / windows.len().max(1) as f64;
    let sequence = if windows.is_empty() {
        MotionClass::Static
    } else if share >= params.translating_share {
        if 2 * count(|c| c == MotionClass::Forward) > translating {
            MotionClass::Forward
        } else {
            MotionClass::Translating
        }
    } else if count(|c| c == MotionClass::Rotation) > 0 {
        MotionClass::Rotation
    } else {
        MotionClass::Static
    };
    MotionSummary {
        sequence,
        translating_fraction: share,
        windows,
        parallax_threshold_px: params.parallax_px,
        static_threshold_px: params.static_px,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::Se3;

    fn camera() -> Intrinsics {
        Intrinsics {
            width: 512,
            height: 384,
            fx: 448.0,
            fy: 448.0,
            cx: 255.5,
            cy: 191.5,
        }
    }

    /// A grid of points seen at random depths from a camera at the origin, and where they land in a
    /// second camera `cam2_from_cam1`.
    fn scene(cam2_from_cam1: Se3) -> (Vec<DVec2>, Vec<DVec2>) {
        let k = camera();
        let (mut points, mut targets) = (Vec::new(), Vec::new());
        for gy in 0..24 {
            for gx in 0..32 {
                let p = DVec2::new(gx as f64 * 16.0 + 8.0, gy as f64 * 16.0 + 8.0);
                // Depths from 1.5 to 8 m, scattered like a room's.
                let depth = 1.5 + 6.5 * (((gx * 7 + gy * 13) % 17) as f64 / 16.0);
                let x = DVec3::new((p.x - k.cx) / k.fx, (p.y - k.cy) / k.fy, 1.0) * depth;
                let q = cam2_from_cam1.rotation * x + cam2_from_cam1.translation;
                points.push(p);
                targets.push(DVec2::new(k.fx * q.x / q.z + k.cx, k.fy * q.y / q.z + k.cy));
            }
        }
        (points, targets)
    }

    fn sample(cam2_from_cam1: Se3) -> ParallaxSample {
        let (points, targets) = scene(cam2_from_cam1);
        let weights = vec![1.0; points.len()];
        let human = vec![false; points.len()];
        rotation_parallax(&camera(), &points, &targets, &weights, &human).unwrap()
    }

    #[test]
    fn a_pure_rotation_leaves_no_parallax_whatever_the_depths() {
        let turn = DQuat::from_rotation_y(0.15) * DQuat::from_rotation_x(-0.05);
        let s = sample(Se3 {
            rotation: turn,
            translation: DVec3::ZERO,
        });
        assert!(s.flow_px > 50.0, "{s:?}");
        assert!(s.parallax_px < 1e-6, "{s:?}");
        let truth = turn.angle_between(DQuat::IDENTITY).to_degrees();
        assert!((s.rotation_deg - truth).abs() < 1e-6, "{s:?} vs {truth}");
    }

    #[test]
    fn translation_shows_as_parallax_that_grows_with_the_baseline() {
        let at = |b: f64| {
            sample(Se3 {
                rotation: DQuat::from_rotation_y(0.1),
                translation: DVec3::new(b, 0.0, 0.0),
            })
            .parallax_px
        };
        let (small, large) = (at(0.05), at(0.2));
        // 448 px × 5 cm over depths of 1.5–8 m: about the threshold's 2 px (the best rotation takes
        // up the mean of the flow, only its spread over depth is left).
        assert!(small > 1.0 && small < 10.0, "{small}");
        assert!(large > 3.0 * small, "{small} {large}");
    }

    #[test]
    fn travel_along_the_optical_axis_radiates_from_the_centre_and_sideways_or_orbiting_does_not() {
        let turn = DQuat::from_rotation_y(0.05);
        let along = |t: DVec3| {
            sample(Se3 {
                rotation: turn,
                translation: t,
            })
            .along_axis
        };
        assert_eq!(along(DVec3::new(0.02, -0.01, -0.3)), Some(true));
        assert_eq!(along(DVec3::new(0.0, 0.0, 0.3)), Some(true));
        assert_eq!(along(DVec3::new(0.3, 0.0, 0.02)), Some(false));
        // An orbit: sideways travel while turning towards what it circles (3 m ahead), over a long
        // and a short baseline (where the rotation dominates the flow).
        for (turn, step) in [(-0.1, 0.3), (-0.1, 0.06)] {
            let orbit = Se3 {
                rotation: DQuat::from_rotation_y(turn),
                translation: DVec3::new(step, 0.0, step * step / 6.0),
            };
            assert_eq!(sample(orbit).along_axis, Some(false), "{step}");
        }
        assert_eq!(
            sample(Se3 {
                rotation: turn,
                translation: DVec3::ZERO,
            })
            .along_axis,
            None
        );
    }

    #[test]
    fn mismatches_and_people_do_not_make_a_rotation_translate() {
        let rot = Se3 {
            rotation: DQuat::from_rotation_y(-0.2),
            translation: DVec3::ZERO,
        };
        let (points, mut targets) = scene(rot);
        let mut human = vec![false; points.len()];
        for (i, t) in targets.iter_mut().enumerate() {
            if i % 7 == 0 {
                // One in seven matched to the wrong place.
                *t += DVec2::new(25.0, -15.0);
            }
            if i % 5 == 0 {
                // One in five on a person, moving on their own.
                *t += DVec2::new(-40.0, 3.0);
                human[i] = true;
            }
        }
        let weights = vec![1.0; points.len()];
        let s = rotation_parallax(&camera(), &points, &targets, &weights, &human).unwrap();
        assert!(s.parallax_px < 0.01, "{s:?}");
    }

    #[test]
    fn too_few_trusted_points_give_no_sample() {
        let (points, targets) = scene(Se3::IDENTITY);
        let mut weights = vec![0.0; points.len()];
        weights[..5].fill(1.0);
        let human = vec![false; points.len()];
        assert!(rotation_parallax(&camera(), &points, &targets, &weights, &human).is_none());
    }

    fn params() -> MotionParams {
        MotionParams {
            window: 10,
            parallax_px: 3.0,
            static_px: 0.5,
            translating_share: 0.25,
        }
    }

    #[test]
    fn windows_are_classified_and_the_sequence_follows_the_translating_share() {
        let s = |flow_px, parallax_px| ParallaxSample {
            flow_px,
            parallax_px,
            rotation_deg: 0.0,
            along_axis: Some(false),
        };
        // 10 frames still, 10 turning, 12 translating sideways (a 2-frame tail joins the last);
        // frame 25 has no sample, frame 30 two.
        let mut samples: Vec<(usize, ParallaxSample)> = (0..32)
            .filter(|t| *t != 25)
            .map(|t| match t {
                0..10 => (t, s(0.1, 0.05)),
                10..20 => (t, s(30.0, 0.4)),
                _ => (t, s(20.0, 8.0)),
            })
            .collect();
        samples.push((30, s(40.0, 12.0)));
        let m = classify(32, &samples, &params());
        let classes: Vec<MotionClass> = m.windows.iter().map(|w| w.class).collect();
        assert_eq!(
            classes,
            [
                MotionClass::Static,
                MotionClass::Rotation,
                MotionClass::Translating
            ]
        );
        assert_eq!(m.windows[2].last_frame, 31);
        assert_eq!(m.windows[2].parallax_px, Some(12.0));
        assert_eq!(m.sequence, MotionClass::Translating);
        assert!((m.translating_fraction - 1.0 / 3.0).abs() < 1e-12);
        // The same samples radiating from inside the image are forward.
        let ahead: Vec<(usize, ParallaxSample)> = samples
            .iter()
            .map(|(t, x)| {
                let mut x = *x;
                x.along_axis = Some(x.parallax_px > 1.0);
                (*t, x)
            })
            .collect();
        let m = classify(32, &ahead, &params());
        assert_eq!(m.windows[2].class, MotionClass::Forward);
        assert_eq!(m.sequence, MotionClass::Forward);
        // Only the still and turning windows: a rotation-only sequence.
        let m = classify(20, &samples[..20], &params());
        assert_eq!(m.sequence, MotionClass::Rotation);
        let m = classify(10, &samples[..10], &params());
        assert_eq!(m.sequence, MotionClass::Static);
    }
}
