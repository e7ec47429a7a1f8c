//! The plain exports, in the reconstruction's own world frame (no up-axis conversion, so they
//! line up with its other files): the fused cloud as binary little-endian PLY (x y z float32,
//! red green blue uint8), the camera trajectory as TUM, and the body tracks as GVHMR-style .npz.

use std::path::{Path, PathBuf};

use super::{ExportError, Scene, per_track_path};
use crate::io::bodies::write_track;
use crate::io::ply::{self, PlyCloud};
use crate::io::tum::{self, Trajectory};

pub fn write_ply(scene: &Scene, path: &Path) -> Result<Vec<PathBuf>, ExportError> {
    if scene.cloud.is_empty() {
        return Err(ExportError::Invalid(
            "the scene has no point cloud (no depth in the source, or --max-points 0)".into(),
        ));
    }
    let cloud = PlyCloud {
        points: scene.cloud.points_in_world.clone(),
        rgb: scene.cloud.rgb.clone(),
        human: None,
        confidence: None,
        assumed: None,
    };
    ply::write_ply(
        path,
        &cloud,
        &format!(
            "synchmr {}: {}",
            env!("CARGO_PKG_VERSION"),
            scene.description
        ),
    )
    .map_err(|e| ExportError::Invalid(e.to_string()))?;
    Ok(vec![path.to_owned()])
}

pub fn write_tum(scene: &Scene, path: &Path) -> Result<Vec<PathBuf>, ExportError> {
    let traj = Trajectory {
        timestamps: scene.frames.clone().map(|f| f as f64 / scene.fps).collect(),
        world_from_cam: scene.cameras.clone(),
    };
    tum::write_tum(path, &traj).map_err(|e| ExportError::Invalid(e.to_string()))?;
    Ok(vec![path.to_owned()])
}

/// One track: `path`; several: `<stem>_person_NN.npz` beside it.
pub fn write_npz(scene: &Scene, path: &Path) -> Result<Vec<PathBuf>, ExportError> {
    if scene.tracks.is_empty() {
        return Err(ExportError::Invalid(
            "the scene has no body tracks to export".into(),
        ));
    }
    let mut files = Vec::new();
    for t in &scene.tracks {
        let p = per_track_path(path, scene.tracks.len(), t.id);
        write_track(&p, t).map_err(|e| ExportError::Invalid(e.to_string()))?;
        files.push(p);
    }
    Ok(files)
}
