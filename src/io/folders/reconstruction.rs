//! The reconstruction folder's layout (docs/FORMAT.md): every stage's folder under `stages/` and
//! the files in it, named here once, with accessors for the pipeline, the app, export, eval and
//! the CLI; the reconstruction's manifest and its typed readers.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::*;

/// The folder every stage's outputs live under, inside a reconstruction folder.
pub const STAGES_DIR: &str = "stages";

/// Where stage `stage` of the reconstruction at `root` keeps its outputs (docs/FORMAT.md): with
/// the accessors below, the one place that spells the layout.
pub fn stage_dir(root: &Path, stage: &str) -> PathBuf {
    root.join(STAGES_DIR).join(stage)
}

/// A camera trajectory's file name (TUM: `t tx ty tz qx qy qz qw`, world_from_cam).
pub const CAMERAS_FILE: &str = "cameras.tum";
/// The place stage's gravity-aligned world (`core::world::WorldFile`).
pub const WORLD_FILE: &str = "world.json";
/// The run's per-stage report (`pipeline::RunReport`), at the reconstruction's top.
pub const REPORT_FILE: &str = "report.json";
/// The metrics against the ground truth (`eval::report::Metrics`), at the reconstruction's top.
pub const METRICS_FILE: &str = "metrics.json";

// The files and folders inside a stage's folder (docs/FORMAT.md), named once for the stages that
// write them and the accessors below that read them.
/// Decoded frames (decode), `NNNNNN.jpg`.
pub const FRAMES_DIR: &str = "frames";
/// What decode found (`pipeline::stages::DecodeInfo`).
pub const DECODE_INFO_FILE: &str = "decode.json";
/// Per-frame depth maps (the depth stage's prior), `NNNNNN.png`.
pub const DEPTH_DIR: &str = "depth";
/// Per-frame instance masks (people), `NNNNNN.png`.
pub const MASKS_DIR: &str = "masks";
/// Per-track landmarks (people), `person_NN.npz`.
pub const LANDMARKS_DIR: &str = "landmarks";
/// Per-track bodies (bodies: camera frame; place and refine: world frame), `person_NN.npz`.
pub const BODIES_DIR: &str = "bodies";
/// Per-track world joints (place, refine), `person_NN.npz`.
pub const JOINTS_DIR: &str = "joints";
/// What the user's track edits did (bodies; absent without edits).
pub const EDITS_FILE: &str = "edits.json";
/// The calibrate stage's fitted map of the depth prior (`calibrate::Calibration`).
pub const CALIBRATION_FILE: &str = "calibration.json";
/// The SLAM stage's report: mode, keyframes, confidence, motion.
pub const SLAM_REPORT_FILE: &str = "slam.json";
/// The SLAM stage's keyframes and their BA depths.
pub const KEYFRAMES_FILE: &str = "keyframes.npz";
/// The scene stage's cloud (`io::ply::PlyCloud`).
pub const CLOUD_FILE: &str = "cloud.ply";

/// Track `id`'s file name in a folder of tracks.
pub fn track_file(id: u32) -> String {
    format!("person_{id:02}.npz")
}

/// The SLAM stage's cameras (`stages/slam/cameras.tum`).
pub fn slam_cameras_path(root: &Path) -> PathBuf {
    stage_dir(root, "slam").join(CAMERAS_FILE)
}

/// The SLAM stage's report (`stages/slam/slam.json`).
pub fn slam_report_path(root: &Path) -> PathBuf {
    stage_dir(root, "slam").join(SLAM_REPORT_FILE)
}

/// The SLAM stage's keyframes (`stages/slam/keyframes.npz`, `slam::read_keyframes`).
pub fn slam_keyframes_path(root: &Path) -> PathBuf {
    stage_dir(root, "slam").join(KEYFRAMES_FILE)
}

/// The decode stage's `decode.json`.
pub fn decode_info_path(root: &Path) -> PathBuf {
    stage_dir(root, "decode").join(DECODE_INFO_FILE)
}

/// The people stage's landmark tracks (`stages/people/landmarks/person_NN.npz`).
pub fn landmarks_dir(root: &Path) -> PathBuf {
    stage_dir(root, "people").join(LANDMARKS_DIR)
}

/// The bodies stage's `edits.json` (present when the user edited tracks).
pub fn edits_path(root: &Path) -> PathBuf {
    stage_dir(root, "bodies").join(EDITS_FILE)
}

/// The world-frame tracks of the place (`"place"`) or refine (`"refine"`) stage.
pub fn world_bodies_dir(root: &Path, stage: &str) -> PathBuf {
    stage_dir(root, stage).join(BODIES_DIR)
}

/// The scene stage's cloud (`stages/scene/cloud.ply`).
pub fn scene_cloud_path(root: &Path) -> PathBuf {
    stage_dir(root, "scene").join(CLOUD_FILE)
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
pub(super) fn frame_path_in(dir: &Path, i: usize, ext: &str, older: &[&str]) -> PathBuf {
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
    stage_dir(root, "depth").join(DEPTH_DIR)
}

/// The calibrate stage's fitted map of D (`stages/calibrate/calibration.json`): calibrated depth
/// is D through it (`calibrate::CalibratedDepth`); no per-frame maps are stored.
pub fn calibration_path(root: &Path) -> PathBuf {
    stage_dir(root, "calibrate").join(CALIBRATION_FILE)
}

/// The decode stage's frames at the working resolution (`stages/decode/frames/NNNNNN.jpg`).
pub fn decoded_frames_dir(root: &Path) -> PathBuf {
    stage_dir(root, "decode").join(FRAMES_DIR)
}

/// Decoded frame `i` (the PNG of reconstructions written before JPEG frames, where that is what
/// the folder has).
pub fn decoded_frame_path(root: &Path, i: usize) -> PathBuf {
    frame_path_in(&decoded_frames_dir(root), i, FRAME_EXT, &["png"])
}

/// The people stage's instance masks (`stages/people/masks/NNNNNN.png`).
pub fn masks_dir(root: &Path) -> PathBuf {
    stage_dir(root, "people").join(MASKS_DIR)
}

/// Frame `i`'s instance mask.
pub fn mask_path(root: &Path, i: usize) -> PathBuf {
    masks_dir(root).join(frame_file(i, "png"))
}

/// The bodies stage's camera-frame tracks (`stages/bodies/bodies/person_NN.npz`).
pub fn camera_bodies_dir(root: &Path) -> PathBuf {
    stage_dir(root, "bodies").join(BODIES_DIR)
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
        slam_report_path(&self.root)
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
    pub fn scene_cloud(&self) -> Result<Option<crate::io::ply::PlyCloud>, FolderError> {
        let p = scene_cloud_path(&self.root);
        if !p.is_file() {
            return Ok(None);
        }
        crate::io::ply::read_ply(&p)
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
    /// The per-frame camera-frame bodies (`bodies` stage), if it has run.
    pub fn camera_bodies(&self) -> Result<Vec<BodyTrack>, FolderError> {
        let dir = camera_bodies_dir(&self.root);
        if dir.is_dir() {
            read_tracks(&dir)
        } else {
            Ok(Vec::new())
        }
    }

    /// World-frame bodies: the refined ones if refinement ran, else the placed ones.
    pub fn bodies(&self) -> Result<Vec<BodyTrack>, FolderError> {
        for stage in ["refine", "place"] {
            let dir = world_bodies_dir(&self.root, stage);
            if dir.is_dir() {
                return read_tracks(&dir);
            }
        }
        Ok(Vec::new())
    }
}
