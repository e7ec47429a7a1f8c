//! The sequence folder (input: frames, intrinsics, optional ground truth and priors) and the
//! reconstruction folder (output: cameras, calibrated depth, bodies, metrics), as docs/FORMAT.md
//! describes them. Opening a folder reads and checks its manifest; per-frame files are read on
//! demand, so a 600-frame sequence opens instantly.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::bodies::read_track;
use super::images::{self, ImageError};
use super::npz::NpzError;
use super::tum::{self, Trajectory, TumError};
use crate::core::{BodyTrack, DepthMap, InstanceMask, Intrinsics, RgbImage};

pub const SEQUENCE_MANIFEST: &str = "sequence.json";
pub const RECONSTRUCTION_MANIFEST: &str = "reconstruction.json";
pub const SEQUENCE_FORMAT: &str = "synchmr-sequence";
pub const RECONSTRUCTION_FORMAT: &str = "synchmr-reconstruction";
pub const FORMAT_VERSION: u32 = 1;

#[derive(Debug, thiserror::Error)]
pub enum FolderError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {what}")]
    Manifest { path: PathBuf, what: String },
    #[error("{path}: missing (expected by {manifest})")]
    Missing { path: PathBuf, manifest: PathBuf },
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error(transparent)]
    Tum(#[from] TumError),
    #[error(transparent)]
    Npz(#[from] NpzError),
    #[error("{path}: cannot write: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// Where the priors of a sequence come from. Simulated priors are labelled in every output.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PriorsInfo {
    /// `simulated` (written by `synchmr synth`, modelling real networks' errors) or `imported`.
    pub source: String,
    /// What the depth prior is: `metric-with-bias`, `relative` or `inverse-relative`.
    #[serde(default = "default_depth_kind")]
    pub depth_kind: String,
}

fn default_depth_kind() -> String {
    "metric-with-bias".into()
}

/// `sequence.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SequenceManifest {
    pub format: String,
    pub version: u32,
    pub name: String,
    pub fps: f64,
    pub frame_count: usize,
    pub intrinsics: Intrinsics,
    /// `bundled` or a path (relative to the folder) to an SMPL-family `.npz`.
    #[serde(default = "default_body_model")]
    pub body_model: String,
    #[serde(default)]
    pub ground_truth: bool,
    #[serde(default)]
    pub priors: Option<PriorsInfo>,
    /// The true floor as a plane `[nx, ny, nz, d]` (n·x + d = 0, n unit and pointing up), when the
    /// sequence knows it (synthetic rooms: `[0, 1, 0, 0]`); `eval` measures penetration against it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub floor: Option<[f64; 4]>,
}

fn default_body_model() -> String {
    "bundled".into()
}

/// The file name of frame `i` in any per-frame folder.
pub fn frame_file(i: usize, ext: &str) -> String {
    format!("{i:06}.{ext}")
}

pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, FolderError> {
    let text = std::fs::read_to_string(path).map_err(|source| FolderError::Io {
        path: path.into(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| FolderError::Manifest {
        path: path.into(),
        what: format!("invalid JSON: {e}"),
    })
}

pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), FolderError> {
    let text = serde_json::to_string_pretty(value).map_err(|e| FolderError::Write {
        path: path.into(),
        source: std::io::Error::other(e),
    })?;
    super::atomic::write_bytes(path, format!("{text}\n").as_bytes()).map_err(|source| {
        FolderError::Write {
            path: path.into(),
            source,
        }
    })
}

/// The `.npz` files of a folder, sorted by name (tracks whose ids follow the file order).
pub fn npz_files(dir: &Path) -> Result<Vec<PathBuf>, FolderError> {
    let entries = std::fs::read_dir(dir).map_err(|source| FolderError::Io {
        path: dir.into(),
        source,
    })?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "npz"))
        .collect();
    files.sort();
    Ok(files)
}

/// Sorted `person_*.npz` files of a folder with the id in their name.
fn person_files(dir: &Path) -> Result<Vec<(u32, PathBuf)>, FolderError> {
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    let entries = std::fs::read_dir(dir).map_err(|source| FolderError::Io {
        path: dir.into(),
        source,
    })?;
    let mut out = Vec::new();
    for e in entries {
        let e = e.map_err(|source| FolderError::Io {
            path: dir.into(),
            source,
        })?;
        let name = e.file_name().to_string_lossy().into_owned();
        if let Some(id) = name
            .strip_prefix("person_")
            .and_then(|s| s.strip_suffix(".npz"))
            .and_then(|s| s.parse::<u32>().ok())
        {
            out.push((id, e.path()));
        }
    }
    out.sort();
    Ok(out)
}

/// Reads a folder's manifest and checks its `format` and `version`; `what` names the folder kind.
fn open_manifest<T: serde::de::DeserializeOwned>(
    root: &Path,
    file: &str,
    format: &str,
    what: &str,
    get: impl Fn(&T) -> (&str, u32),
) -> Result<(T, PathBuf), FolderError> {
    let path = root.join(file);
    if !path.is_file() {
        return Err(FolderError::Manifest {
            path,
            what: format!(
                "not found: {} is not a {what} folder (see docs/FORMAT.md)",
                root.display()
            ),
        });
    }
    let m: T = read_json(&path)?;
    let (found, version) = get(&m);
    if found != format {
        return Err(FolderError::Manifest {
            path,
            what: format!("`format` is {found:?}, expected {format:?}"),
        });
    }
    if version != FORMAT_VERSION {
        return Err(FolderError::Manifest {
            path,
            what: format!(
                "`version` {version} is not supported (this build reads version {FORMAT_VERSION})"
            ),
        });
    }
    Ok((m, path))
}

fn read_tracks(dir: &Path) -> Result<Vec<BodyTrack>, FolderError> {
    person_files(dir)?
        .into_iter()
        .map(|(id, p)| read_track(&p, id).map_err(FolderError::from))
        .collect()
}

/// A sequence folder's layout (docs/FORMAT.md), relative to its root: the frames, the truth
/// (`gt/`) and the priors (`priors/`); per-frame files are named by [`frame_file`], per-person
/// ones by [`track_file`].
pub mod seq {
    pub const FRAMES_DIR: &str = "frames";
    pub const GT_DEPTH_DIR: &str = "gt/depth";
    pub const GT_MASKS_DIR: &str = "gt/masks";
    pub const GT_BODIES_DIR: &str = "gt/bodies";
    pub const GT_BODIES_CAM_DIR: &str = "gt/bodies_cam";
    pub const GT_JOINTS_DIR: &str = "gt/joints";
    pub const GT_INTRINSICS_FILE: &str = "gt/intrinsics.json";
    /// The simulated depth prior's drawn map and structural errors.
    pub const DEPTH_PRIOR_TRUTH_FILE: &str = "gt/depth_prior_truth.json";
    pub const PRIOR_DEPTH_DIR: &str = "priors/depth";
    pub const PRIOR_MASKS_DIR: &str = "priors/masks";
    pub const PRIOR_BODIES_CAM_DIR: &str = "priors/bodies_cam";
    /// The simulated priors' knobs.
    pub const PRIORS_CONFIG_FILE: &str = "priors/config.json";
    pub const PREVIEW_FILE: &str = "preview.png";
}
use seq::{
    FRAMES_DIR as SEQ_FRAMES_DIR, GT_BODIES_CAM_DIR, GT_BODIES_DIR, GT_DEPTH_DIR, GT_MASKS_DIR,
    PRIOR_BODIES_CAM_DIR, PRIOR_DEPTH_DIR, PRIOR_MASKS_DIR,
};

/// An input sequence folder.
#[derive(Clone, Debug)]
pub struct Sequence {
    pub root: PathBuf,
    pub manifest: SequenceManifest,
}

impl Sequence {
    pub fn open(root: &Path) -> Result<Self, FolderError> {
        let (m, path) = open_manifest::<SequenceManifest>(
            root,
            SEQUENCE_MANIFEST,
            SEQUENCE_FORMAT,
            "sequence",
            |m| (&m.format, m.version),
        )?;
        let bad = |what: String| FolderError::Manifest {
            path: path.clone(),
            what,
        };
        if !(m.fps.is_finite() && m.fps > 0.0) {
            return Err(bad(format!("`fps` = {} must be a positive number", m.fps)));
        }
        if m.frame_count == 0 {
            return Err(bad(
                "`frame_count` is 0: a sequence needs at least one frame".into(),
            ));
        }
        m.intrinsics
            .validate()
            .map_err(|e| bad(format!("`intrinsics`: {e}")))?;
        let seq = Self {
            root: root.to_owned(),
            manifest: m,
        };
        for i in [0, seq.manifest.frame_count - 1] {
            let f = seq.frame_path(i);
            if !f.is_file() {
                return Err(FolderError::Missing {
                    path: f,
                    manifest: path,
                });
            }
        }
        Ok(seq)
    }

    pub fn frame_count(&self) -> usize {
        self.manifest.frame_count
    }

    pub fn intrinsics(&self) -> Intrinsics {
        self.manifest.intrinsics
    }

    /// Timestamp of frame `i` in seconds (the TUM files use it).
    pub fn timestamp(&self, i: usize) -> f64 {
        i as f64 / self.manifest.fps
    }

    pub fn frame_path(&self, i: usize) -> PathBuf {
        self.root.join(SEQ_FRAMES_DIR).join(frame_file(i, "png"))
    }

    pub fn frame(&self, i: usize) -> Result<RgbImage, FolderError> {
        let img = images::read_rgb(&self.frame_path(i))?;
        self.check_size(&self.frame_path(i), img.width, img.height)?;
        Ok(img)
    }

    fn check_size(&self, path: &Path, w: u32, h: u32) -> Result<(), FolderError> {
        let k = self.intrinsics();
        if (w, h) != (k.width, k.height) {
            return Err(FolderError::Manifest {
                path: path.into(),
                what: format!("is {w}x{h}, but the sequence is {}x{}", k.width, k.height),
            });
        }
        Ok(())
    }

    fn depth_in(&self, sub: &str, i: usize) -> Result<DepthMap, FolderError> {
        let p = depth_frame_path(&self.root.join(sub), i);
        let d = images::read_depth(&p)?;
        self.check_size(&p, d.width, d.height)?;
        Ok(d)
    }

    fn mask_in(&self, sub: &str, i: usize) -> Result<InstanceMask, FolderError> {
        let p = self.root.join(sub).join(frame_file(i, "png"));
        let m = images::read_instance_mask(&p)?;
        self.check_size(&p, m.0.width, m.0.height)?;
        Ok(m)
    }

    /// Ground-truth camera poses (`gt/cameras.tum`).
    pub fn gt_cameras(&self) -> Result<Trajectory, FolderError> {
        Ok(tum::read_tum(&gt_cameras_path(&self.root))?)
    }
    pub fn gt_depth(&self, i: usize) -> Result<DepthMap, FolderError> {
        self.depth_in(GT_DEPTH_DIR, i)
    }
    pub fn gt_masks(&self, i: usize) -> Result<InstanceMask, FolderError> {
        self.mask_in(GT_MASKS_DIR, i)
    }
    /// Ground-truth bodies in the world frame.
    pub fn gt_bodies_world(&self) -> Result<Vec<BodyTrack>, FolderError> {
        read_tracks(&self.root.join(GT_BODIES_DIR))
    }
    /// Ground-truth bodies in the camera frame.
    pub fn gt_bodies_cam(&self) -> Result<Vec<BodyTrack>, FolderError> {
        read_tracks(&self.root.join(GT_BODIES_CAM_DIR))
    }
    pub fn prior_depth(&self, i: usize) -> Result<DepthMap, FolderError> {
        self.depth_in(PRIOR_DEPTH_DIR, i)
    }
    pub fn prior_masks(&self, i: usize) -> Result<InstanceMask, FolderError> {
        self.mask_in(PRIOR_MASKS_DIR, i)
    }
    /// Camera-frame body priors (a per-frame HMR's output).
    pub fn prior_bodies_cam(&self) -> Result<Vec<BodyTrack>, FolderError> {
        read_tracks(&self.prior_bodies_dir())
    }
    /// Frame `i`'s depth prior file (what the depth stage imports, for its key).
    pub fn prior_depth_path(&self, i: usize) -> PathBuf {
        depth_frame_path(&self.root.join(PRIOR_DEPTH_DIR), i)
    }
    /// Frame `i`'s instance-mask prior file.
    pub fn prior_mask_path(&self, i: usize) -> PathBuf {
        self.root.join(PRIOR_MASKS_DIR).join(frame_file(i, "png"))
    }
    /// The folder of camera-frame body priors (`priors/bodies_cam/*.npz`).
    pub fn prior_bodies_dir(&self) -> PathBuf {
        self.root.join(PRIOR_BODIES_CAM_DIR)
    }
    pub fn has_gt_depth(&self) -> bool {
        depth_frame_path(&self.root.join(GT_DEPTH_DIR), 0).is_file()
    }
    pub fn has_gt_masks(&self) -> bool {
        self.root
            .join(GT_MASKS_DIR)
            .join(frame_file(0, "png"))
            .is_file()
    }
}

mod reconstruction;
pub use reconstruction::*;

#[cfg(test)]
mod tests;
