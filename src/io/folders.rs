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
        self.root.join("frames").join(frame_file(i, "png"))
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
        self.depth_in("gt/depth", i)
    }
    pub fn gt_masks(&self, i: usize) -> Result<InstanceMask, FolderError> {
        self.mask_in("gt/masks", i)
    }
    /// Ground-truth bodies in the world frame.
    pub fn gt_bodies_world(&self) -> Result<Vec<BodyTrack>, FolderError> {
        read_tracks(&self.root.join("gt/bodies"))
    }
    /// Ground-truth bodies in the camera frame.
    pub fn gt_bodies_cam(&self) -> Result<Vec<BodyTrack>, FolderError> {
        read_tracks(&self.root.join("gt/bodies_cam"))
    }
    pub fn prior_depth(&self, i: usize) -> Result<DepthMap, FolderError> {
        self.depth_in("priors/depth", i)
    }
    pub fn prior_masks(&self, i: usize) -> Result<InstanceMask, FolderError> {
        self.mask_in("priors/masks", i)
    }
    /// Camera-frame body priors (a per-frame HMR's output).
    pub fn prior_bodies_cam(&self) -> Result<Vec<BodyTrack>, FolderError> {
        read_tracks(&self.root.join("priors/bodies_cam"))
    }
    pub fn has_gt_depth(&self) -> bool {
        depth_frame_path(&self.root.join("gt/depth"), 0).is_file()
    }
    pub fn has_gt_masks(&self) -> bool {
        self.root
            .join("gt/masks")
            .join(frame_file(0, "png"))
            .is_file()
    }
}

/// The folder every stage's outputs live under, inside a reconstruction folder.
pub const STAGES_DIR: &str = "stages";

/// Where stage `stage` of the reconstruction at `root` keeps its outputs (docs/FORMAT.md): with
/// the accessors below, the one place that spells the layout.
pub fn stage_dir(root: &Path, stage: &str) -> PathBuf {
    root.join(STAGES_DIR).join(stage)
}

/// A camera trajectory's file name (TUM: `t tx ty tz qx qy qz qw`, world_from_cam).
pub const CAMERAS_FILE: &str = "cameras.tum";
pub const WORLD_FILE: &str = "world.json";

/// The SLAM stage's cameras (`stages/slam/cameras.tum`).
pub fn slam_cameras_path(root: &Path) -> PathBuf {
    stage_dir(root, "slam").join(CAMERAS_FILE)
}

/// A sequence folder's true cameras (`gt/cameras.tum`).
pub fn gt_cameras_path(root: &Path) -> PathBuf {
    root.join("gt").join(CAMERAS_FILE)
}

/// The extension of the depth maps the pipeline writes: the compact depth PNG of `io::images`.
pub const DEPTH_EXT: &str = "png";

/// The extension of decoded frames: JPEG (`decode.jpeg_quality`; PNG where it is 0).
pub const FRAME_EXT: &str = "jpg";

/// Frame `i`'s file in `dir` with extension `ext`, else with the first of `older` that exists
/// (folders written by earlier builds, and files handed in); `ext`'s path when none does.
fn frame_path_in(dir: &Path, i: usize, ext: &str, older: &[&str]) -> PathBuf {
    let p = dir.join(frame_file(i, ext));
    if p.is_file() {
        return p;
    }
    older
        .iter()
        .map(|e| dir.join(frame_file(i, e)))
        .find(|p| p.is_file())
        .unwrap_or(p)
}

/// Frame `i`'s depth map in `dir`: the depth PNG, or the `.npy` of priors handed in and of
/// reconstructions written before depth PNGs.
pub fn depth_frame_path(dir: &Path, i: usize) -> PathBuf {
    frame_path_in(dir, i, DEPTH_EXT, &["npy"])
}

/// The depth stage's prior depth maps D (`stages/depth/depth/NNNNNN.png`).
pub fn prior_depth_dir(root: &Path) -> PathBuf {
    stage_dir(root, "depth").join("depth")
}

/// The calibrate stage's fitted map of D (`stages/calibrate/calibration.json`): calibrated depth
/// is D through it (`calibrate::CalibratedDepth`); no per-frame maps are stored.
pub fn calibration_path(root: &Path) -> PathBuf {
    stage_dir(root, "calibrate").join("calibration.json")
}

/// The decode stage's frames at the working resolution (`stages/decode/frames/NNNNNN.jpg`).
pub fn decoded_frames_dir(root: &Path) -> PathBuf {
    stage_dir(root, "decode").join("frames")
}

/// Decoded frame `i` (the PNG of reconstructions written before JPEG frames, where that is what
/// the folder has).
pub fn decoded_frame_path(root: &Path, i: usize) -> PathBuf {
    frame_path_in(&decoded_frames_dir(root), i, FRAME_EXT, &["png"])
}

/// The people stage's instance masks (`stages/people/masks/NNNNNN.png`).
pub fn masks_dir(root: &Path) -> PathBuf {
    stage_dir(root, "people").join("masks")
}

/// Frame `i`'s instance mask.
pub fn mask_path(root: &Path, i: usize) -> PathBuf {
    masks_dir(root).join(frame_file(i, "png"))
}

/// The bodies stage's camera-frame tracks (`stages/bodies/bodies/person_NN.npz`).
pub fn camera_bodies_dir(root: &Path) -> PathBuf {
    stage_dir(root, "bodies").join("bodies")
}

/// The place stage's `world.json` (`core::world::WorldFile`: the gravity-aligned world).
pub fn world_path(root: &Path) -> PathBuf {
    stage_dir(root, "place").join(WORLD_FILE)
}

/// The place stage's `world.json` under reconstruction `root`, if it has written one.
pub fn read_world(root: &Path) -> Result<Option<crate::core::world::WorldFile>, FolderError> {
    let p = world_path(root);
    if !p.is_file() {
        return Ok(None);
    }
    read_json(&p).map(Some)
}

/// `reconstruction.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReconstructionManifest {
    pub format: String,
    pub version: u32,
    /// The input it was made from, as given.
    pub input: String,
    pub fps: f64,
    pub frame_count: usize,
    pub intrinsics: Intrinsics,
    #[serde(default = "default_body_model")]
    pub body_model: String,
    /// Where the priors came from (`simulated`, `models`, `imported`).
    pub priors: String,
}

/// An output reconstruction folder.
#[derive(Clone, Debug)]
pub struct Reconstruction {
    pub root: PathBuf,
    pub manifest: ReconstructionManifest,
}

impl Reconstruction {
    pub fn open(root: &Path) -> Result<Self, FolderError> {
        let (m, path) = open_manifest::<ReconstructionManifest>(
            root,
            RECONSTRUCTION_MANIFEST,
            RECONSTRUCTION_FORMAT,
            "reconstruction",
            |m| (&m.format, m.version),
        )?;
        let bad = |what: String| FolderError::Manifest {
            path: path.clone(),
            what,
        };
        m.intrinsics
            .validate()
            .map_err(|e| bad(format!("`intrinsics`: {e}")))?;
        Ok(Self {
            root: root.to_owned(),
            manifest: m,
        })
    }

    pub fn create(root: &Path, manifest: ReconstructionManifest) -> Result<Self, FolderError> {
        write_json(&root.join(RECONSTRUCTION_MANIFEST), &manifest)?;
        Ok(Self {
            root: root.to_owned(),
            manifest,
        })
    }

    /// Where stage `name` keeps its outputs (docs/FORMAT.md).
    pub fn stage_dir(&self, name: &str) -> PathBuf {
        stage_dir(&self.root, name)
    }
    pub fn cameras_path(&self) -> PathBuf {
        slam_cameras_path(&self.root)
    }
    /// The calibrate stage's `calibration.json` (read as `calibrate::Calibration`).
    pub fn calibration_path(&self) -> PathBuf {
        calibration_path(&self.root)
    }
    /// The SLAM stage's `slam.json`.
    pub fn slam_report_path(&self) -> PathBuf {
        self.stage_dir("slam").join("slam.json")
    }
    /// The estimated cameras, if the SLAM stage has run.
    pub fn cameras(&self) -> Result<Option<Trajectory>, FolderError> {
        let p = self.cameras_path();
        if !p.is_file() {
            return Ok(None);
        }
        Ok(Some(tum::read_tum(&p)?))
    }
    /// The scene stage's cloud (`stages/scene/cloud.ply`), if it has run.
    pub fn scene_cloud(&self) -> Result<Option<super::ply::PlyCloud>, FolderError> {
        let p = self.stage_dir("scene").join("cloud.ply");
        if !p.is_file() {
            return Ok(None);
        }
        super::ply::read_ply(&p)
            .map(Some)
            .map_err(|e| FolderError::Manifest {
                path: p,
                what: e.to_string(),
            })
    }
    /// The gravity-aligned world (`world.json`), if the place stage has written one.
    pub fn world(&self) -> Result<Option<crate::core::world::WorldFile>, FolderError> {
        read_world(&self.root)
    }
    /// `world_from_slam` when the floor was found, else the SLAM world kept (identity).
    pub fn world_from_slam(&self) -> Result<Option<crate::core::Se3>, FolderError> {
        Ok(self.world()?.and_then(|w| w.world_from_slam()))
    }
    /// A decoded frame at the working resolution.
    pub fn frame(&self, i: usize) -> Result<RgbImage, FolderError> {
        Ok(images::read_rgb(&decoded_frame_path(&self.root, i))?)
    }
    /// The instance masks of frame `i`, if the people stage has run.
    pub fn masks(&self, i: usize) -> Result<Option<InstanceMask>, FolderError> {
        let p = mask_path(&self.root, i);
        if !p.is_file() {
            return Ok(None);
        }
        Ok(Some(images::read_instance_mask(&p)?))
    }
    /// Camera-frame body tracks (the bodies stage).
    pub fn bodies_cam(&self) -> Result<Vec<BodyTrack>, FolderError> {
        read_tracks(&camera_bodies_dir(&self.root))
    }
    /// World-frame bodies: the refined ones if refinement ran, else the placed ones.
    /// The per-frame camera-frame bodies (`bodies` stage), if it has run.
    pub fn camera_bodies(&self) -> Result<Vec<BodyTrack>, FolderError> {
        let dir = camera_bodies_dir(&self.root);
        if dir.is_dir() {
            read_tracks(&dir)
        } else {
            Ok(Vec::new())
        }
    }

    pub fn bodies(&self) -> Result<Vec<BodyTrack>, FolderError> {
        for stage in ["refine", "place"] {
            let dir = self.stage_dir(stage).join("bodies");
            if dir.is_dir() {
                return read_tracks(&dir);
            }
        }
        Ok(Vec::new())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest() -> SequenceManifest {
        SequenceManifest {
            format: SEQUENCE_FORMAT.into(),
            version: 1,
            name: "t".into(),
            fps: 30.0,
            frame_count: 2,
            intrinsics: Intrinsics::default_for(4, 3),
            body_model: "bundled".into(),
            ground_truth: false,
            priors: None,
            floor: None,
        }
    }

    #[test]
    fn sequence_manifest_is_checked() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        let e = Sequence::open(root).unwrap_err().to_string();
        assert!(e.contains("sequence.json: not found"), "{e}");
        write_json(&root.join(SEQUENCE_MANIFEST), &manifest()).unwrap();
        let e = Sequence::open(root).unwrap_err().to_string();
        assert!(e.contains("frames/000000.png: missing"), "{e}");
        let img = crate::core::Grid::new(4, 3, [0u8; 3]);
        for i in 0..2 {
            images::write_rgb(&root.join("frames").join(frame_file(i, "png")), &img).unwrap();
        }
        let seq = Sequence::open(root).unwrap();
        assert_eq!(seq.frame(1).unwrap().width, 4);
        write_json(
            &root.join(SEQUENCE_MANIFEST),
            &SequenceManifest {
                fps: 0.0,
                ..manifest()
            },
        )
        .unwrap();
        assert!(
            Sequence::open(root)
                .unwrap_err()
                .to_string()
                .contains("`fps` = 0 must be a positive number")
        );
        std::fs::write(
            root.join(SEQUENCE_MANIFEST),
            r#"{"format": "synchmr-sequence", "version": 1, "nmae": "x"}"#,
        )
        .unwrap();
        let e = Sequence::open(root).unwrap_err().to_string();
        assert!(
            e.contains("sequence.json: invalid JSON: unknown field `nmae`"),
            "{e}"
        );
        // A frame of the wrong size is named.
        write_json(&root.join(SEQUENCE_MANIFEST), &manifest()).unwrap();
        images::write_rgb(
            &root.join("frames").join(frame_file(1, "png")),
            &crate::core::Grid::new(5, 3, [0u8; 3]),
        )
        .unwrap();
        let e = Sequence::open(root)
            .unwrap()
            .frame(1)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("000001.png: is 5x3, but the sequence is 4x3"),
            "{e}"
        );
    }
}
