//! The floor in each camera, from the camera-frame bodies (issue #20; the paper's premise that
//! humans calibrate the scene, used before the SLAM): per frame, the people's upright (pelvis →
//! neck) over a short window is the floor's normal, and the median height of their lower soles
//! along it is the floor's height. A monocular SLAM starts its first keyframe's depths, and the
//! ground each later keyframe newly sees, from this plane (`core::CameraFloor`, src/slam/seed.rs): a
//! flat sheet facing the camera lets forward motion over the ground be explained as pitch, a floor
//! receding from the camera explains it as translation.
//!
//! Nothing here is a world: each plane is in its own frame's camera and metric as the bodies are
//! (a per-frame HMR's distance is off by a few per cent, which only scales the seed). Its up is
//! off by the bodies' lean towards or away from the camera, which a monocular fit barely sees
//! (5–7° on a rendered video with the shipped models): why the SLAM starts later keyframes on its
//! own depths.

use glam::DVec3;
use rayon::prelude::*;

use crate::body::BodyModel;
use crate::core::{BodyTrack, CameraFloor, median};

use super::contact::foot_vertices;
use super::floor::sole;

/// Half the window of bodies that make a frame's plane, seconds: long enough for a walker's
/// alternating feet to give a stance foot, short enough that a turning camera keeps its plane.
const WINDOW_S: f64 = 0.5;

/// Body rows a frame's plane needs at least.
const MIN_ROWS: usize = 3;

/// One observed body: its frame, upright direction and lower sole, in the camera.
struct Row {
    frame: usize,
    up: DVec3,
    sole: DVec3,
}

/// The floor in the camera of each of `frames` frames (`None` where no observed body is within
/// the window or the plane would not be below the camera).
pub fn floor_in_cameras(
    model: &BodyModel,
    tracks: &[BodyTrack],
    frames: usize,
    fps: f64,
) -> Vec<Option<CameraFloor>> {
    let feet = foot_vertices(model);
    let rows: Vec<Row> = tracks
        .iter()
        .flat_map(|t| {
            (0..t.len())
                .filter(|&i| !t.interpolated.get(i).copied().unwrap_or(false))
                .map(move |i| (t.frame_ids[i], &t.params[i]))
        })
        .collect::<Vec<_>>()
        .par_iter()
        .filter_map(|(frame, p)| {
            let posed = model.forward(p, false);
            let up = (*posed.joints.get(12)? - *posed.joints.first()?).try_normalize()?;
            let [a, b] = [0, 1].map(|side| sole(&posed.vertices, &feet[side], up));
            let sole = if up.dot(a) <= up.dot(b) { a } else { b };
            sole.is_finite().then_some(Row {
                frame: *frame,
                up,
                sole,
            })
        })
        .collect();
    let half = (WINDOW_S * fps).round().max(1.0) as usize;
    (0..frames)
        .map(|t| {
            let near: Vec<&Row> = rows
                .iter()
                .filter(|r| r.frame + half >= t && r.frame <= t + half)
                .collect();
            if near.len() < MIN_ROWS {
                return None;
            }
            let up = near.iter().map(|r| r.up).sum::<DVec3>().try_normalize()?;
            let height = median(near.iter().map(|r| up.dot(r.sole)).collect())?;
            (height < 0.0).then_some(CameraFloor {
                up_in_cam: up,
                height_m: height,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::BodyParams;

    /// A person standing upright in a camera tilted down by `pitch` about x, `height` above the
    /// floor, `distance` ahead, in frames `frames`.
    fn standing(
        model: &BodyModel,
        pitch: f64,
        height: f64,
        distance: f64,
        frames: usize,
    ) -> BodyTrack {
        // The camera's frame from a level one (x right, y down, z ahead): tilted down by `pitch`.
        let cam_from_level = glam::DQuat::from_rotation_x(-pitch);
        // Its torso (pelvis → neck) along the level camera's up, −y.
        let rest = model.forward(&BodyParams::default(), false);
        let pelvis = rest.joints[0];
        let stand =
            glam::DQuat::from_rotation_arc((rest.joints[12] - pelvis).normalize(), DVec3::NEG_Y);
        // A posed vertex is R (v − pelvis) + pelvis + transl; the soles are the largest y.
        let lowest = foot_vertices(model)
            .iter()
            .flatten()
            .map(|&i| (stand * (rest.vertices[i] - pelvis)).y)
            .fold(f64::NEG_INFINITY, f64::max);
        let orient = cam_from_level * stand;
        let params: Vec<BodyParams> = (0..frames)
            .map(|f| {
                // Feet at y = height in the level camera, walking across the view.
                let pelvis_level = DVec3::new(-0.5 + 0.02 * f as f64, height - lowest, distance);
                BodyParams {
                    global_orient: orient.to_scaled_axis(),
                    transl: cam_from_level * pelvis_level - pelvis,
                    ..Default::default()
                }
            })
            .collect();
        BodyTrack {
            id: 0,
            frame_ids: (0..frames).collect(),
            params,
            interpolated: vec![false; frames],
        }
    }

    #[test]
    fn a_tilted_camera_sees_the_floor_below_it_at_its_height() {
        let model = BodyModel::bundled().unwrap();
        let (pitch, height) = (0.3_f64, 1.6);
        let track = standing(&model, pitch, height, 4.0, 40);
        let planes = floor_in_cameras(&model, &[track], 60, 30.0);
        let true_up = glam::DQuat::from_rotation_x(-pitch) * DVec3::NEG_Y;
        for (f, p) in planes.iter().enumerate().take(40) {
            let p = p.unwrap();
            assert!(
                p.up_in_cam.angle_between(true_up).to_degrees() < 1.0,
                "frame {f}: up {:?}",
                p.up_in_cam
            );
            assert!(
                (p.height_m + height).abs() < 0.03,
                "frame {f}: height {}",
                p.height_m
            );
        }
        // No one within half a second of the last frames.
        assert!(planes[59].is_none());
    }
}
