//! Export of a reconstruction (or of a synthetic sequence's ground truth) as an animated scene for
//! DCC tools: glTF 2.0 (.glb/.gltf), USD (.usda), BVH skeletons, and the plain formats PLY (cloud),
//! TUM (trajectory) and .npz (bodies, GVHMR-style keys), each scene file with a Blender import
//! script beside it. All formats are built from one [`Scene`]:
//! the camera G_t = `world_from_cam`, the fused cloud P^w, and every track's world-frame bodies
//! Φ^w, θ, β, Γ^w (paper §3.3.1), so the app's File ▸ Export and `synchmr export` share it.
//!
//! Both glTF and USD are +Y up; the reconstruction's world is converted by one rotation C (chosen
//! by [`Up`]) applied to every position and conjugated into every rotation, so the skeleton poses
//! exactly as the body model does (LBS commutes with a rigid change of frame).

mod blender;
mod bvh;
mod gltf;
mod plain;
mod rig;
mod select;
mod usd;

use select::{cloud_frame_ids, export_cloud, frame_range, select_tracks};

use std::ops::Range;
use std::path::{Path, PathBuf};

use glam::{DMat3, DQuat, DVec3};

use crate::body::{BodyModel, BodyModelError};
use crate::core::{BodyTrack, Intrinsics, Se3};
use crate::io::folders::{FolderError, Reconstruction, Sequence};
use crate::scene::{self, FrameView, FuseParams, PointCloud};

pub use rig::{Rig, RigKey};

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Folder(#[from] FolderError),
    #[error(transparent)]
    BodyModel(#[from] BodyModelError),
    #[error("{0}")]
    Invalid(String),
    #[error("{path}: cannot write: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// The export formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Glb,
    Gltf,
    Usda,
    Bvh,
    Ply,
    Tum,
    Npz,
}

impl Format {
    pub const ALL: [Format; 7] = [
        Format::Glb,
        Format::Gltf,
        Format::Usda,
        Format::Bvh,
        Format::Ply,
        Format::Tum,
        Format::Npz,
    ];

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .find(|f| f.extension() == s.to_ascii_lowercase())
    }

    pub fn extension(self) -> &'static str {
        match self {
            Format::Glb => "glb",
            Format::Gltf => "gltf",
            Format::Usda => "usda",
            Format::Bvh => "bvh",
            Format::Ply => "ply",
            Format::Tum => "tum",
            Format::Npz => "npz",
        }
    }

    /// The names of every format, for messages: "glb, gltf, usda, bvh, ply, tum or npz".
    pub fn names() -> String {
        let names: Vec<&str> = Self::ALL.iter().map(|f| f.extension()).collect();
        match names.split_last() {
            Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
            None => String::new(),
        }
    }

    /// Whether a Blender import script (`NAME.EXT.blender.py`) is written beside the file: the
    /// formats Blender opens as a scene, the ones with skeletons.
    pub fn has_blender_script(self) -> bool {
        matches!(
            self,
            Format::Glb | Format::Gltf | Format::Usda | Format::Bvh
        )
    }

    /// The format a file name asks for.
    pub fn from_path(path: &Path) -> Option<Self> {
        path.extension()
            .and_then(|e| e.to_str())
            .and_then(Self::parse)
    }
}

/// Which world axis is up. Exported scenes are +Y up (glTF, USD `upAxis = "Y"`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Up {
    /// +Y up (synthetic worlds: floor at y = 0).
    PosY,
    /// −Y up: an OpenCV camera frame (y down), the world of a reconstruction without a
    /// gravity-aligned SLAM.
    NegY,
    /// +Z up (many SLAM and robotics worlds).
    PosZ,
}

impl Up {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "+y" | "y" => Some(Up::PosY),
            "-y" => Some(Up::NegY),
            "+z" | "z" => Some(Up::PosZ),
            _ => None,
        }
    }

    /// C: the rotation taking the world frame to the exported +Y-up frame.
    pub fn to_y_up(self) -> DQuat {
        match self {
            Up::PosY => DQuat::IDENTITY,
            // A half turn about x keeps the handedness and maps an OpenCV camera's forward (+z)
            // to glTF's −z, so a world equal to the first camera is seen as that camera saw it.
            Up::NegY => DQuat::from_rotation_x(std::f64::consts::PI),
            Up::PosZ => DQuat::from_rotation_x(-std::f64::consts::FRAC_PI_2),
        }
    }
}

/// What to export, beyond the format.
#[derive(Clone, Debug, PartialEq)]
pub struct ExportOptions {
    /// Frames to export (end exclusive); `None` = all.
    pub frames: Option<Range<usize>>,
    /// Track ids to export; `None` = all.
    pub tracks: Option<Vec<u32>>,
    /// Most points in the exported cloud (an even subsample beyond it); 0 = no cloud.
    pub max_points: usize,
    /// How the cloud is fused from the frames' depth.
    pub fuse: FuseParams,
    /// Frames whose depth goes into the cloud (evenly spaced over the range).
    pub cloud_frames: usize,
    /// Frame rate of the animation; `None` = the reconstruction's.
    pub fps: Option<f64>,
    /// A camera frustum every N frames as lines (glTF) / prims (USD); 0 = none.
    pub frusta_every: usize,
    /// Up axis of the world; `None` = what the source says (docs/EXPORT.md).
    pub up: Option<Up>,
    /// Write `NAME.EXT.blender.py` beside glTF, USD and BVH exports (docs/EXPORT.md).
    pub blender_script: bool,
}

impl Default for ExportOptions {
    fn default() -> Self {
        Self {
            frames: None,
            tracks: None,
            max_points: 2_000_000,
            fuse: FuseParams::default(),
            cloud_frames: 30,
            fps: None,
            frusta_every: 0,
            up: None,
            blender_script: true,
        }
    }
}

/// Everything an exporter writes, in the reconstruction's world frame.
pub struct Scene {
    pub name: String,
    pub fps: f64,
    pub intrinsics: Intrinsics,
    /// Frames exported, end exclusive; animation time of frame f is (f − start) / fps.
    pub frames: Range<usize>,
    /// `world_from_cam` of each frame of `frames`, in order.
    pub cameras: Vec<Se3>,
    /// World-frame body tracks, only their entries inside `frames`.
    pub tracks: Vec<BodyTrack>,
    pub model: BodyModel,
    pub cloud: PointCloud,
    pub up: Up,
    /// A frustum every N frames; 0 = none.
    pub frusta_every: usize,
    /// Where the scene came from and what its world frame is, for the user and the file's metadata.
    pub description: String,
    /// Write a Blender import script beside glTF, USD and BVH files.
    pub blender_script: bool,
}

/// What an export wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct ExportSummary {
    pub files: Vec<PathBuf>,
    pub bytes: u64,
    pub frames: usize,
    pub tracks: usize,
    pub points: usize,
    /// Largest distance between a body vertex posed with its frame's own shape β_t and with the
    /// track's exported (mean) shape: 0 when every track keeps one shape.
    pub max_shape_deviation_m: f64,
}

impl Scene {
    /// The ground truth of a synthetic (or any annotated) sequence folder: cameras, world bodies,
    /// and a cloud fused from the true depth with the people masked out.
    pub fn from_ground_truth(seq: &Sequence, opts: &ExportOptions) -> Result<Self, ExportError> {
        if !seq.manifest.ground_truth {
            return Err(ExportError::Invalid(format!(
                "{}: the sequence has no ground truth (`ground_truth` is false in sequence.json); export a reconstruction of it instead",
                seq.root.display()
            )));
        }
        let n = seq.frame_count();
        let frames = frame_range(opts, n)?;
        let traj = seq.gt_cameras()?;
        if traj.len() != n {
            return Err(ExportError::Invalid(format!(
                "{}: {} poses for {n} frames",
                crate::io::folders::gt_cameras_path(&seq.root).display(),
                traj.len()
            )));
        }
        let cameras = traj.world_from_cam[frames.clone()].to_vec();
        let model = BodyModel::named(&seq.manifest.body_model, &seq.root)?;
        let k = seq.intrinsics();
        let cloud = if opts.max_points == 0 || !seq.has_gt_depth() {
            PointCloud::default()
        } else {
            let mut views = Vec::new();
            for f in cloud_frame_ids(&frames, opts.cloud_frames) {
                views.push((
                    seq.gt_depth(f)?,
                    seq.frame(f)?,
                    seq.gt_masks(f)?,
                    traj.world_from_cam[f],
                ));
            }
            scene::fuse(
                &k,
                views.iter().map(|(d, c, m, g)| FrameView {
                    depth: d,
                    rgb: c,
                    people: Some(m),
                    world_from_cam: *g,
                }),
                &opts.fuse,
            )
            .thinned(opts.max_points)
        };
        let tracks = select_tracks(seq.gt_bodies_world()?, opts, &frames)?;
        Ok(Self {
            name: seq.manifest.name.clone(),
            fps: opts.fps.unwrap_or(seq.manifest.fps),
            intrinsics: k,
            frames,
            cameras,
            tracks,
            model,
            cloud,
            up: opts.up.unwrap_or(Up::PosY),
            frusta_every: opts.frusta_every,
            description: format!("ground truth of {}", seq.root.display()),
            blender_script: opts.blender_script,
        })
    }

    /// A reconstruction folder. With SLAM's cameras and placed bodies it is the world-frame
    /// scene; before SLAM has run it is the camera frame of frame `start` held still: the
    /// camera-frame bodies and that frame's calibrated depth, said so in `description`.
    pub fn from_reconstruction(
        recon: &Reconstruction,
        opts: &ExportOptions,
    ) -> Result<Self, ExportError> {
        let n = recon.manifest.frame_count;
        let frames = frame_range(opts, n)?;
        let model = BodyModel::named(&recon.manifest.body_model, &recon.root)?;
        let k = recon.manifest.intrinsics;
        // Both worlds, SLAM's (frame 0's camera) and a still camera's, are OpenCV frames: −Y up;
        // the gravity-aligned one (below) is +Y up.
        let (cameras, bodies, cloud_frames, has_slam, description) = match recon.cameras()? {
            Some(traj) => {
                if traj.len() != n {
                    return Err(ExportError::Invalid(format!(
                        "{}: {} poses for {n} frames",
                        recon.cameras_path().display(),
                        traj.len()
                    )));
                }
                let ids = cloud_frame_ids(&frames, opts.cloud_frames);
                (
                    traj.world_from_cam[frames.clone()].to_vec(),
                    recon.bodies()?,
                    ids,
                    true,
                    format!(
                        "reconstruction {} (world frame of its SLAM)",
                        recon.root.display()
                    ),
                )
            }
            None => (
                vec![Se3::IDENTITY; frames.len()],
                recon.bodies_cam()?,
                vec![frames.start],
                false,
                format!(
                    "reconstruction {} before SLAM: camera frame of a static camera (bodies camera-frame, cloud from frame {})",
                    recon.root.display(),
                    frames.start
                ),
            ),
        };
        let mut cloud = export_cloud(recon, opts, has_slam, &cameras, &frames, &cloud_frames)?;
        let mut tracks = select_tracks(bodies, opts, &frames)?;
        let (mut cameras, mut description) = (cameras, description);
        // The gravity-aligned world (floor y = 0) when the place stage found the floor.
        let world = if has_slam {
            recon.world_from_slam()?
        } else {
            None
        };
        if let Some(world_from_slam) = world {
            move_to_world(
                &world_from_slam,
                &model,
                (&mut cameras, &mut tracks, &mut cloud),
            );
            description = format!(
                "reconstruction {} (gravity-aligned world: +y up, floor at y = 0; stages/place/world.json)",
                recon.root.display()
            );
        }
        Ok(Self {
            name: recon.manifest.input.clone(),
            fps: opts.fps.unwrap_or(recon.manifest.fps),
            intrinsics: k,
            frames,
            cameras,
            tracks,
            model,
            cloud,
            up: opts
                .up
                .unwrap_or(if world.is_some() { Up::PosY } else { Up::NegY }),
            frusta_every: opts.frusta_every,
            description,
            blender_script: opts.blender_script,
        })
    }

    /// C as a matrix.
    pub fn to_y_up(&self) -> DMat3 {
        DMat3::from_quat(self.up.to_y_up())
    }

    /// Animation time of frame `f` in seconds.
    pub fn time_of(&self, f: usize) -> f64 {
        (f - self.frames.start) as f64 / self.fps
    }

    /// `world_from_cam` of frame `f` in the exported (+Y up) frame, camera axes still OpenCV.
    pub fn camera_y_up(&self, f: usize) -> Se3 {
        let c = self.up.to_y_up();
        let g = self.cameras[f - self.frames.start];
        Se3::new(c * g.rotation, c * g.translation)
    }

    /// The cloud's points in the exported frame.
    pub fn cloud_y_up(&self) -> Vec<glam::Vec3> {
        let c = self.to_y_up().as_mat3();
        self.cloud.points_in_world.iter().map(|p| c * *p).collect()
    }

    /// The rig of every track (shape, skin, per-frame joint rotations), in the exported frame.
    pub fn rigs(&self) -> Vec<Rig> {
        self.tracks
            .iter()
            .map(|t| Rig::new(&self.model, t, self.up.to_y_up()))
            .collect()
    }
}

/// OpenCV camera axes (x right, y down, z forward) → glTF/USD camera axes (x right, y up, looking
/// down −z): a half turn about x.
pub fn opencv_to_gl_camera() -> DQuat {
    DQuat::from_rotation_x(std::f64::consts::PI)
}

/// Writes `scene` as `format` to `path` (atomically; `.gltf` also writes its `.bin` beside it,
/// `.bvh` and `.npz` one file per track when there are several, glTF/USD/BVH a Blender import
/// script `NAME.EXT.blender.py` unless `scene.blender_script` is off).
pub fn export(scene: &Scene, format: Format, path: &Path) -> Result<ExportSummary, ExportError> {
    let rigs = if format.has_blender_script() {
        scene.rigs()
    } else {
        Vec::new()
    };
    let mut files = match format {
        Format::Glb => gltf::write(scene, &rigs, path, true)?,
        Format::Gltf => gltf::write(scene, &rigs, path, false)?,
        Format::Usda => usd::write(scene, &rigs, path)?,
        Format::Bvh => bvh::write(scene, &rigs, path)?,
        Format::Ply => plain::write_ply(scene, path)?,
        Format::Tum => plain::write_tum(scene, path)?,
        Format::Npz => plain::write_npz(scene, path)?,
    };
    if scene.blender_script && format.has_blender_script() {
        files.push(blender::write_script(scene, format, path, &files, &rigs)?);
    }
    let bytes = files
        .iter()
        .filter_map(|f| std::fs::metadata(f).ok())
        .map(|m| m.len())
        .sum();
    let points = if matches!(format, Format::Tum | Format::Npz | Format::Bvh) {
        0
    } else {
        scene.cloud.len()
    };
    let tracks = if matches!(format, Format::Tum | Format::Ply) {
        0
    } else {
        scene.tracks.len()
    };
    Ok(ExportSummary {
        files,
        bytes,
        frames: scene.frames.len(),
        tracks,
        points,
        max_shape_deviation_m: rigs.iter().map(|r| r.shape_deviation_m).fold(0.0, f64::max),
    })
}

/// The file of one track: `path` itself when the scene has one track, else
/// `<stem>_person_NN.<ext>` beside it.
pub(crate) fn per_track_path(path: &Path, tracks: usize, id: u32) -> PathBuf {
    if tracks == 1 {
        return path.to_owned();
    }
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let name = match path.extension() {
        Some(ext) => format!("{stem}_person_{id:02}.{}", ext.to_string_lossy()),
        None => format!("{stem}_person_{id:02}"),
    };
    path.with_file_name(name)
}

pub(crate) fn write_error(path: &Path) -> impl FnOnce(std::io::Error) -> ExportError + '_ {
    move |source| ExportError::Write {
        path: path.to_owned(),
        source,
    }
}

/// A distinct colour per track (linear RGB), the same in every format and in the app.
pub fn track_colour(id: u32) -> [f32; 3] {
    const PALETTE: [[f32; 3]; 8] = [
        [0.90, 0.35, 0.20],
        [0.20, 0.55, 0.90],
        [0.35, 0.80, 0.30],
        [0.85, 0.70, 0.15],
        [0.65, 0.35, 0.85],
        [0.15, 0.75, 0.75],
        [0.90, 0.45, 0.65],
        [0.55, 0.55, 0.55],
    ];
    PALETTE[id as usize % PALETTE.len()]
}

/// Cameras, bodies and cloud from the SLAM's world into another (the gravity-aligned one).
fn move_to_world(
    world_from_slam: &Se3,
    model: &BodyModel,
    (cameras, tracks, cloud): (&mut [Se3], &mut [BodyTrack], &mut PointCloud),
) {
    for c in cameras.iter_mut() {
        *c = *world_from_slam * *c;
    }
    for t in tracks.iter_mut() {
        *t = crate::humans::place::move_track(model, t, world_from_slam);
    }
    let m = world_from_slam.to_affine();
    for p in cloud.points_in_world.iter_mut() {
        *p = m.transform_point3(p.as_dvec3()).as_vec3();
    }
}

/// The corners of a camera's image at `depth_m` in front of it, in the camera frame (OpenCV).
pub fn frustum_corners(k: &Intrinsics, depth_m: f64) -> [DVec3; 4] {
    let (w, h) = (k.width as f64 - 0.5, k.height as f64 - 0.5);
    [(-0.5, -0.5), (w, -0.5), (w, h), (-0.5, h)]
        .map(|(u, v)| k.unproject(glam::DVec2::new(u, v), depth_m))
}
