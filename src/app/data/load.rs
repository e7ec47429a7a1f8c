//! Reading a reconstruction folder for the app: the typed files (a broken one is a warning, not
//! a failure), the cloud as the renderer's vertices, the cameras, the landmark tracks, the move
//! into the gravity-aligned world, and the view's up and floor.

use super::*;

/// A typed JSON file of the reconstruction, if it is there; one that does not parse is a warning.
pub(super) fn read_typed<T: serde::de::DeserializeOwned>(
    path: &Path,
    warnings: &mut Vec<String>,
) -> Option<T> {
    if !path.is_file() {
        return None;
    }
    warned(crate::io::folders::read_json(path), warnings)
}

pub(super) fn read_json(path: &Path) -> Option<serde_json::Value> {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
}

/// The scene cloud as the renderer's vertices (people's points flagged, assumed points tinted),
/// and how many points are assumed geometry.
pub(super) fn cloud_vertices(c: &crate::io::ply::PlyCloud) -> (Vec<PointVertex>, usize) {
    let assumed_points = c
        .assumed
        .as_ref()
        .map_or(0, |a| a.iter().filter(|&&x| x > 0).count());
    let vertices = c
        .points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let human = c
                .human
                .as_ref()
                .and_then(|h| h.get(i))
                .is_some_and(|&h| h > 0);
            let confidence = c
                .confidence
                .as_ref()
                .and_then(|w| w.get(i))
                .copied()
                .unwrap_or(0.0);
            let mut rgb = c.rgb.get(i).copied().unwrap_or([200; 3]);
            if c.assumed
                .as_ref()
                .and_then(|a| a.get(i))
                .is_some_and(|&a| a > 0)
            {
                rgb = tint_assumed(rgb);
            }
            PointVertex {
                position: p.to_array(),
                color: pack_point_color(rgb, human, confidence),
            }
        })
        .collect();
    (vertices, assumed_points)
}

/// The cameras, the world-frame tracks (with their body model) and the cloud moved from the
/// SLAM world into the gravity-aligned one (`world_from_slam`).
pub(super) fn to_gravity_world(
    world_from_slam: &crate::core::Se3,
    cameras: &mut [crate::core::Se3],
    people: Option<(&BodyModel, &mut Vec<crate::core::BodyTrack>)>,
    cloud: &mut [PointVertex],
) {
    let g = *world_from_slam;
    for c in cameras.iter_mut() {
        *c = g * *c;
    }
    if let Some((b, tracks)) = people {
        for t in tracks.iter_mut() {
            *t = crate::humans::place::move_track(b, t, &g);
        }
    }
    let m = g.to_affine();
    for p in cloud.iter_mut() {
        p.position = m
            .transform_point3(Vec3::from(p.position).as_dvec3())
            .as_vec3()
            .to_array();
    }
}

/// The people stage's landmark tracks, in file order; one that does not read is a warning.
pub(super) fn read_landmark_tracks(
    recon: &Reconstruction,
    warnings: &mut Vec<String>,
) -> Vec<(u32, Vec<crate::core::landmarks::LandmarkFrame>)> {
    let mut landmarks = Vec::new();
    let files = crate::io::folders::npz_files(&crate::io::folders::landmarks_dir(&recon.root))
        .unwrap_or_default();
    for (n, f) in files.iter().enumerate() {
        match crate::io::landmarks::read_landmarks(f, n as u32) {
            Ok(l) => landmarks.push(l),
            Err(e) => warnings.push(e.to_string()),
        }
    }
    landmarks
}

/// A part of the folder that could not be read is a warning (naming its file) and left empty.
pub(super) fn warned<T, E: std::fmt::Display>(
    r: Result<T, E>,
    warnings: &mut Vec<String>,
) -> Option<T> {
    r.map_err(|e| warnings.push(e.to_string())).ok()
}

/// The bodies, and whether they are world-frame: the placed ones once the SLAM has cameras, else
/// the people stage's camera-frame ones.
pub(super) fn load_tracks(
    recon: &Reconstruction,
    has_cameras: bool,
    warnings: &mut Vec<String>,
) -> (Vec<BodyTrack>, bool) {
    if has_cameras {
        (warned(recon.bodies(), warnings).unwrap_or_default(), true)
    } else {
        (recon.bodies_cam().unwrap_or_default(), false)
    }
}

/// The SLAM's cameras, if they are there and one per frame (else a warning says why not).
pub(super) fn load_cameras(
    recon: &Reconstruction,
    warnings: &mut Vec<String>,
) -> Option<Vec<crate::core::Se3>> {
    let frames = recon.manifest.frame_count;
    match recon.cameras() {
        Ok(Some(t)) if t.world_from_cam.len() == frames => Some(t.world_from_cam),
        Ok(Some(t)) => {
            warnings.push(format!(
                "{}: {} poses for {frames} frames; cameras not shown",
                recon.cameras_path().display(),
                t.world_from_cam.len(),
            ));
            None
        }
        Ok(None) => None,
        Err(e) => {
            warnings.push(e.to_string());
            None
        }
    }
}

/// The view's up and floor height: in the gravity world +y and 0; else the people's upright and
/// their feet's floor, or −y of frame 0's camera (the SLAM world is that camera's frame) and a
/// point low in the cloud.
pub(super) fn up_and_floor(
    model: Option<&BodyModel>,
    tracks: &[crate::core::BodyTrack],
    tracks_in_world: bool,
    gravity: bool,
    cloud: &[PointVertex],
) -> (Vec3, f32) {
    let up_d = model
        .filter(|_| tracks_in_world && !gravity)
        .and_then(|b| crate::humans::contact::up_from_bodies(b, tracks))
        .unwrap_or(if gravity { DVec3::Y } else { DVec3::NEG_Y });
    let up = up_d.as_vec3();
    let floor_height = model
        .filter(|_| tracks_in_world)
        .and_then(|b| {
            if gravity {
                Some(0.0)
            } else {
                floor_along(b, tracks, up_d)
            }
        })
        .unwrap_or_else(|| {
            // Without people, a point low in the cloud.
            let mut h: Vec<f32> = cloud
                .iter()
                .map(|p| Vec3::from(p.position).dot(up))
                .collect();
            h.sort_by(f32::total_cmp);
            h.get(h.len() / 50).copied().unwrap_or(0.0)
        });
    (up, floor_height)
}
