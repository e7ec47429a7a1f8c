//! The Blender import script written beside each glTF, USD and BVH export (`NAME.EXT.blender.py`):
//! the template `assets/blender/open_export.py` with the export's settings filled in (the files,
//! the frame rate and range, the image size and intrinsics K). glTF carries no frame rate or range
//! and Blender's USD import keeps its own rate, so without the script an animation exported at
//! 30 fps plays at Blender's 24; the script also gives the scene camera the exported K (the
//! principal point as lens shift, which a glTF camera cannot hold) and writes FBX through
//! Blender's own exporter when asked (docs/EXPORT.md).

use std::path::{Path, PathBuf};

use super::rig::Rig;
use super::{ExportError, Format, Scene, write_error};
use crate::io::atomic;

const TEMPLATE: &str = include_str!("../../assets/blender/open_export.py");
const MARKER: &str = "__SYNCHMR_SETTINGS__";

/// What the script needs to know about the export, as it reads it (a JSON object).
#[derive(serde::Serialize)]
struct Settings<'a> {
    synchmr: &'a str,
    description: &'a str,
    format: &'a str,
    /// File names relative to the script; BVH: one per track, in `tracks` order.
    files: Vec<String>,
    tracks: Vec<u32>,
    fps: f64,
    /// Blender frames 0..frames−1; Blender frame k is exported frame `first_frame` + k.
    frames: usize,
    first_frame: usize,
    camera: Camera,
}

#[derive(serde::Serialize)]
struct Camera {
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
}

/// The script's path for an export written to `path`: `crowd.glb` → `crowd.glb.blender.py`, so
/// the glb, usda and bvh of one scene in one folder each keep their own.
pub fn script_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!("{name}.blender.py"))
}

/// Writes the script for an export asked for at `path` that wrote `files` (the opened file first)
/// and returns its path. The script names the files relative to itself, so the folder can move as
/// a whole.
pub fn write_script(
    scene: &Scene,
    format: Format,
    path: &Path,
    files: &[PathBuf],
    rigs: &[Rig],
) -> Result<PathBuf, ExportError> {
    let Some(first) = files.first() else {
        return Err(ExportError::Invalid(
            "nothing was written for the Blender script to open".into(),
        ));
    };
    let opened: Vec<&PathBuf> = match format {
        Format::Bvh => files.iter().collect(),
        _ => vec![first],
    };
    let k = &scene.intrinsics;
    let settings = Settings {
        synchmr: env!("CARGO_PKG_VERSION"),
        description: &scene.description,
        format: format.extension(),
        files: opened
            .iter()
            .map(|p| {
                p.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default()
            })
            .collect(),
        tracks: rigs.iter().map(|r| r.id).collect(),
        fps: scene.fps,
        frames: scene.frames.len(),
        first_frame: scene.frames.start,
        camera: Camera {
            width: k.width,
            height: k.height,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
        },
    };
    let text = script_text(&settings)?;
    let script = script_path(path);
    atomic::write_bytes(&script, text.as_bytes()).map_err(write_error(&script))?;
    Ok(script)
}

fn script_text(settings: &Settings) -> Result<String, ExportError> {
    let json = serde_json::to_string_pretty(settings)
        .map_err(|e| ExportError::Invalid(format!("Blender script settings: {e}")))?;
    // A JSON string literal is also a valid Python string literal.
    let literal = serde_json::to_string(&json)
        .map_err(|e| ExportError::Invalid(format!("Blender script settings: {e}")))?;
    Ok(TEMPLATE.replacen(MARKER, &literal, 1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_template_has_one_settings_marker_and_the_script_names_its_file() {
        assert_eq!(TEMPLATE.matches(MARKER).count(), 1);
        assert_eq!(
            script_path(Path::new("/tmp/out/crowd.glb")),
            Path::new("/tmp/out/crowd.glb.blender.py")
        );
        let s = Settings {
            synchmr: "0",
            description: "a \"quoted\" path\\with\nnewline",
            format: "glb",
            files: vec!["crowd.glb".into()],
            tracks: vec![0, 3],
            fps: 29.97,
            frames: 40,
            first_frame: 10,
            camera: Camera {
                width: 160,
                height: 120,
                fx: 140.0,
                fy: 140.0,
                cx: 79.5,
                cy: 59.5,
            },
        };
        let text = script_text(&s).unwrap();
        assert!(!text.contains(MARKER));
        let line = text
            .lines()
            .find(|l| l.starts_with("SETTINGS = json.loads("))
            .unwrap();
        // The literal decodes (as Python would) to the JSON of the settings.
        let literal = &line["SETTINGS = json.loads(".len()..line.len() - 1];
        let json: String = serde_json::from_str(literal).unwrap();
        let back: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(back["first_frame"], 10);
        assert_eq!(back["tracks"][1], 3);
        assert_eq!(back["description"], s.description);
    }
}
