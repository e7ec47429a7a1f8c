//! place: §3.3.1, the camera-frame tracks into the SLAM world with its metric cameras, gaps
//! filled (src/humans/place.rs); then the floor from the people's foot contacts and the
//! gravity-aligned world it defines (src/humans/floor/mod.rs, src/core/world.rs). Writes
//! `bodies/person_NN.npz` (GVHMR-style keys, SLAM world), `joints/person_NN.npz`
//! (`joints_world (N, 24, 3)`, `frame_ids`) and `world.json`.

use std::path::Path;

use super::{Ctx, DecodeInfo, Stage, StageError, read_bodies, read_decode_info, section};
use crate::body::BodyModel;
use crate::core::BodyTrack;
use crate::core::world::WorldFile;
use crate::io::bodies::write_track;
use crate::io::folders;
use crate::pipeline::StageId;
use crate::pipeline::config::Config;

pub struct Place;

impl Stage for Place {
    fn id(&self) -> StageId {
        StageId::Place
    }
    // 2: the floor from the people and the gravity-aligned world (world.json). 3: its tilt from
    // the measured scene where the camera translates and the two agree (`scene` in world.json).
    fn version(&self) -> u32 {
        3
    }
    /// People: the masks that keep the people's pixels out of the scene's floor.
    fn deps(&self) -> &'static [StageId] {
        &[
            StageId::Decode,
            StageId::People,
            StageId::Bodies,
            StageId::Slam,
        ]
    }
    fn params(&self, config: &Config) -> serde_json::Value {
        section(&config.place)
    }
    fn writes(&self) -> &'static [&'static str] {
        &[
            folders::BODIES_DIR,
            folders::JOINTS_DIR,
            folders::WORLD_FILE,
        ]
    }
    fn run(&self, ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError> {
        place(ctx, ctx.model()?)
    }
}

fn place(ctx: &Ctx<'_>, model: &BodyModel) -> Result<serde_json::Value, StageError> {
    use crate::humans::place::place_track;
    let info = read_decode_info(ctx.root)?;
    let traj = crate::io::tum::read_tum(&folders::slam_cameras_path(ctx.root))?;
    if traj.len() != info.frames {
        return Err(StageError::Input(format!(
            "{}: {} poses for {} frames",
            folders::slam_cameras_path(ctx.root).display(),
            traj.len(),
            info.frames
        )));
    }
    let tracks = read_bodies(ctx.root)?;
    create_body_dirs(&ctx.dir)?;
    let mut filled = 0;
    let mut summary = Vec::new();
    let mut placed = Vec::new();
    for t in &tracks {
        ctx.progress.check()?;
        let w = place_track(model, t, &traj.world_from_cam, &ctx.config.place);
        filled += w.interpolated.iter().filter(|i| **i).count();
        write_world_track(&ctx.dir, model, &w)?;
        summary.push(serde_json::json!({ "id": w.id, "frames": w.len(), "interpolated": w.interpolated.iter().filter(|i| **i).count() }));
        placed.push(w);
    }
    ctx.progress.check()?;
    let world = world_of(ctx, model, &placed, &traj, &info)?;
    folders::write_json(&ctx.dir.join(folders::WORLD_FILE), &world)?;
    Ok(serde_json::json!({
        "tracks": summary, "interpolated_frames": filled,
        "world": world.frame, "floor": world.note,
        "camera_height_m": world.floor.as_ref().map(|f| f.camera_height_m),
        "people_stature_m": world.floor.as_ref().and_then(|f| f.people_stature_m),
    }))
}

/// The gravity-aligned world of the placed tracks' floor (its tilt checked against the measured
/// scene, [`scene_tilt`]), or the SLAM world with the reason.
fn world_of(
    ctx: &Ctx<'_>,
    model: &BodyModel,
    placed: &[BodyTrack],
    traj: &crate::io::tum::Trajectory,
    info: &DecodeInfo,
) -> Result<WorldFile, StageError> {
    use crate::humans::floor::{FloorSource, describe, people_floor};
    let params = &ctx.config.place;
    if params.floor == FloorSource::None {
        return Ok(WorldFile::slam(
            "place.floor = \"none\": the SLAM world (the first camera's frame) is kept",
        ));
    }
    let cam0 = traj.world_from_cam.first().copied().unwrap_or_default();
    let fit = params.floor_fit(info.fps);
    let people = match people_floor(model, placed, &fit) {
        Ok(f) => f,
        Err(why) => {
            return Ok(WorldFile::slam(format!(
                "{why}; the SLAM world (the first camera's frame) is kept"
            )));
        }
    };
    let (floor, check) = scene_tilt(ctx, people, traj, &cam0, info, &fit)?;
    let mut report = floor.report(model, placed, &cam0);
    report.scene = check;
    let note = describe(&report);
    Ok(WorldFile::gravity(report, &cam0, note))
}

/// The people's floor checked against the measured scene's dominant plane near it
/// (src/scene/support.rs; issue #20): where the camera translates, the SLAM's keyframe depths
/// cover the floor around every camera and their plane's tilt is better than the one the bodies'
/// lean allows (docs/BENCH.md), so it is taken where the two agree within
/// `place.floor_scene_agree_deg`; where they disagree by more, the scene's plane is more likely
/// the one in error (a bent depth, a ramp, the SLAM's drift) and the people's is kept, and so it
/// is where fewer than `place.floor_scene_min_share` of the points near the floor lie on the
/// plane (depths that scatter, as a monocular SLAM's on a short baseline do). A camera
/// that does not translate gives the SLAM no check of depth (a rotating camera's cloud is the
/// network's alone, or the people's floor itself): the people's floor is kept.
fn scene_tilt(
    ctx: &Ctx<'_>,
    people: crate::humans::floor::PeopleFloor,
    traj: &crate::io::tum::Trajectory,
    cam0: &crate::core::Se3,
    info: &DecodeInfo,
    fit: &crate::humans::floor::FloorFit,
) -> Result<
    (
        crate::humans::floor::PeopleFloor,
        Option<crate::core::world::SceneFloorCheck>,
    ),
    StageError,
> {
    use crate::core::world::SceneFloorCheck;
    let params = &ctx.config.place;
    if !params.floor_scene {
        return Ok((people, None));
    }
    let report: crate::slam::SlamReport = folders::read_json(&folders::slam_report_path(ctx.root))?;
    let translates = report
        .motion
        .as_ref()
        .is_some_and(|m| m.sequence.translates());
    let mut check = SceneFloorCheck {
        candidates: 0,
        inliers: 0,
        angle_to_people_deg: None,
        height_to_people_m: None,
        tilt_from_scene: false,
        why: String::new(),
    };
    if !translates || report.translation_held {
        check.why = "the camera does not translate (slam.json's motion): nothing checks the scene's depth, so its floor is not used".into();
        return Ok((people, Some(check)));
    }
    let points = keyframe_static_points(ctx, traj, info)?;
    let plane = people.plane();
    let Some(scene) = crate::scene::support::support_plane(&points, plane.normal, plane.height)
    else {
        check.why = format!(
            "no plane among the {} static keyframe points within {:.1} m of the people's floor: the people's tilt is kept",
            points.len(),
            crate::scene::support::WINDOW_M
        );
        return Ok((people, Some(check)));
    };
    let cam0 = cam0.translation;
    let angle = scene.normal.angle_between(plane.normal).to_degrees();
    check.candidates = scene.candidates;
    check.inliers = scene.inliers;
    check.angle_to_people_deg = Some(angle);
    check.height_to_people_m =
        Some((plane.normal.dot(cam0) - plane.height) - (scene.normal.dot(cam0) - scene.height));
    let share = scene.inliers as f64 / scene.candidates.max(1) as f64;
    if share < params.floor_scene_min_share {
        check.why = format!(
            "only {} of the {} static keyframe points near the people's floor lie on the scene's plane ({:.0} %, below place.floor_scene_min_share = {}): the scene's depths scatter too much to tilt the floor, the people's tilt is kept",
            scene.inliers,
            scene.candidates,
            100.0 * share,
            params.floor_scene_min_share
        );
        return Ok((people, Some(check)));
    }
    if angle > params.floor_scene_agree_deg {
        check.why = format!(
            "the scene's floor ({} points) is {angle:.1}° from the people's, more than place.floor_scene_agree_deg = {}: the people's tilt is kept (a bent depth, a ramp or the SLAM's drift would tilt the scene's)",
            scene.inliers, params.floor_scene_agree_deg
        );
        return Ok((people, Some(check)));
    }
    match people.with_scene_tilt(scene.normal, fit) {
        Some(floor) => {
            check.tilt_from_scene = true;
            check.why = format!(
                "the scene's floor ({} points) is {angle:.1}° from the people's, within place.floor_scene_agree_deg = {}: its tilt is taken, the height is the people's contacts'",
                scene.inliers, params.floor_scene_agree_deg
            );
            Ok((floor, Some(check)))
        }
        None => {
            check.why = "the people's contacts agree on no floor with the scene's tilt: the people's is kept".into();
            Ok((people, Some(check)))
        }
    }
}

/// The SLAM's keyframe grid points (`keyframes.npz`, the BA's depths) whose cell holds no
/// person's pixel, in the SLAM world: the measured static scene, coarse (one point per 8 px cell).
fn keyframe_static_points(
    ctx: &Ctx<'_>,
    traj: &crate::io::tum::Trajectory,
    info: &DecodeInfo,
) -> Result<Vec<glam::DVec3>, StageError> {
    let kfs = crate::slam::read_keyframes(
        &folders::slam_keyframes_path(ctx.root),
        info.frames.min(traj.len()),
    )?;
    let grid = crate::slam::ba::GridSpec::new(&info.intrinsics, kfs.stride);
    let (gh, gw) = (kfs.inv_depth.shape()[1], kfs.inv_depth.shape()[2]);
    if (gh, gw) != (grid.height, grid.width) {
        return Err(StageError::Input(format!(
            "{}: a {gw} × {gh} grid, where {} × {} frames at stride {} give {} × {}",
            folders::slam_keyframes_path(ctx.root).display(),
            info.intrinsics.width,
            info.intrinsics.height,
            kfs.stride,
            grid.width,
            grid.height
        )));
    }
    let mut out = Vec::new();
    for (k, &f) in kfs.frames.iter().enumerate() {
        ctx.progress.check()?;
        let Some(g) = traj.world_from_cam.get(f) else {
            continue;
        };
        let mask = crate::io::images::read_instance_mask(&folders::mask_path(ctx.root, f))?;
        let share = crate::slam::person_share(&grid, &mask.union());
        for (px, (pixel, person)) in grid.points.iter().zip(share).enumerate() {
            let inv = kfs.inv_depth[[k, px / gw, px % gw]];
            if inv.is_finite() && inv > 0.0 && person == 0.0 {
                out.push(g.transform_point(info.intrinsics.unproject(*pixel, 1.0 / inv)));
            }
        }
    }
    Ok(out)
}

/// The (possibly empty: a video with nobody in it) `bodies/` and `joints/` of a stage that writes
/// world-frame tracks.
pub(super) fn create_body_dirs(dir: &Path) -> Result<(), StageError> {
    for sub in [folders::BODIES_DIR, folders::JOINTS_DIR] {
        let d = dir.join(sub);
        std::fs::create_dir_all(&d).map_err(|source| StageError::Io {
            path: d.clone(),
            source,
        })?;
    }
    Ok(())
}

/// A world-frame track and its joints: `bodies/person_NN.npz`, `joints/person_NN.npz`.
pub(super) fn write_world_track(
    dir: &Path,
    model: &BodyModel,
    w: &BodyTrack,
) -> Result<(), StageError> {
    write_track(
        &dir.join(folders::BODIES_DIR)
            .join(folders::track_file(w.id)),
        w,
    )?;
    let joints: Vec<f64> = w
        .params
        .iter()
        .flat_map(|p| {
            model.joints(p)[..24]
                .iter()
                .flat_map(|j| j.to_array())
                .collect::<Vec<f64>>()
        })
        .collect();
    let mut npz = crate::io::npz::NpzOut::new();
    npz.add("joints_world", &[w.len(), 24, 3], joints);
    npz.add(
        "frame_ids",
        &[w.len()],
        w.frame_ids.iter().map(|&f| f as i64).collect::<Vec<i64>>(),
    );
    npz.write(
        &dir.join(folders::JOINTS_DIR)
            .join(folders::track_file(w.id)),
    )?;
    Ok(())
}
