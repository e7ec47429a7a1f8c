//! place: §3.3.1, the camera-frame tracks into the SLAM world with its metric cameras, gaps
//! filled (src/humans/place.rs); then the floor from the people's foot contacts and the
//! gravity-aligned world it defines (src/humans/floor.rs, src/core/world.rs). Writes
//! `bodies/person_NN.npz` (GVHMR-style keys, SLAM world), `joints/person_NN.npz`
//! (`joints_world (N, 24, 3)`, `frame_ids`) and `world.json`.

use std::path::Path;

use super::{Ctx, Stage, StageError, read_bodies, read_decode_info, section};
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
    // 2: the floor from the people and the gravity-aligned world (world.json).
    fn version(&self) -> u32 {
        2
    }
    fn deps(&self) -> &'static [StageId] {
        &[StageId::Decode, StageId::Bodies, StageId::Slam]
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
    let world = world_of(model, &placed, &traj, &ctx.config.place, info.fps);
    folders::write_json(&ctx.dir.join(folders::WORLD_FILE), &world)?;
    Ok(serde_json::json!({
        "tracks": summary, "interpolated_frames": filled,
        "world": world.frame, "floor": world.note,
        "camera_height_m": world.floor.as_ref().map(|f| f.camera_height_m),
        "people_stature_m": world.floor.as_ref().and_then(|f| f.people_stature_m),
    }))
}

/// The gravity-aligned world of the placed tracks' floor, or the SLAM world with the reason.
fn world_of(
    model: &BodyModel,
    placed: &[BodyTrack],
    traj: &crate::io::tum::Trajectory,
    params: &crate::humans::place::PlaceParams,
    fps: f64,
) -> WorldFile {
    use crate::humans::floor::{FloorSource, describe, find_floor};
    if params.floor == FloorSource::None {
        return WorldFile::slam(
            "place.floor = \"none\": the SLAM world (the first camera's frame) is kept",
        );
    }
    let cam0 = traj.world_from_cam.first().copied().unwrap_or_default();
    match find_floor(model, placed, &cam0, &params.floor_fit(fps)) {
        Ok(floor) => {
            let note = describe(&floor);
            WorldFile::gravity(floor, &cam0, note)
        }
        Err(why) => WorldFile::slam(format!(
            "{why}; the SLAM world (the first camera's frame) is kept"
        )),
    }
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
