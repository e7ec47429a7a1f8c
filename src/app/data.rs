//! What the app shows of a reconstruction folder, loaded off the UI thread: the SLAM cameras G_t,
//! the scene cloud P^w, the bodies (refined, else placed world-frame; camera-frame before SLAM),
//! the ground truth of a synthetic input brought into the reconstruction's world by the Sim(3)
//! that aligns the camera centres (evo's `-as`, as `synchmr eval` does), the calibration's s, o and
//! energies (Eq. 4–6), SLAM confidence, and the frames worth a look (flags). Per-frame geometry
//! (posed meshes, the frame's back-projected calibrated depth) is built on demand.

use std::path::{Path, PathBuf};

use glam::{DVec3, Vec3};

use crate::body::BodyModel;
use crate::core::{BodyTrack, Intrinsics, Se3, Sim3};
use crate::eval::align::{Alignment, umeyama};
use crate::io::folders::{Reconstruction, Sequence};
use crate::render::{PointVertex, pack_point_color};

/// Why a frame is flagged on the timeline.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum FlagKind {
    /// A calibration observation rejected as an outlier or with a large depth residual.
    CalibrationResidual,
    /// SLAM's confidence below its threshold.
    SlamConfidence,
    /// A body interpolated over a gap.
    Interpolated,
    /// A foot near the floor moving faster than a contact allows.
    FootSliding,
}

impl FlagKind {
    pub const ALL: [FlagKind; 4] = [
        FlagKind::CalibrationResidual,
        FlagKind::SlamConfidence,
        FlagKind::Interpolated,
        FlagKind::FootSliding,
    ];

    pub fn label(self) -> &'static str {
        match self {
            FlagKind::CalibrationResidual => "calibration residual high",
            FlagKind::SlamConfidence => "SLAM confidence low",
            FlagKind::Interpolated => "interpolated body",
            FlagKind::FootSliding => "foot sliding",
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Flag {
    pub frame: usize,
    pub kind: FlagKind,
    pub track: Option<u32>,
}

/// The ground truth, in the reconstruction's world.
pub struct GroundTruth {
    pub cameras: Vec<Se3>,
    pub tracks: Vec<BodyTrack>,
    /// recon_world_from_gt_world.
    pub to_recon: Sim3,
}

pub struct SceneData {
    pub root: PathBuf,
    pub frame_count: usize,
    pub fps: f64,
    pub intrinsics: Intrinsics,
    /// world_from_cam per frame, once SLAM has run.
    pub cameras: Option<Vec<Se3>>,
    pub cloud: Vec<PointVertex>,
    pub tracks: Vec<BodyTrack>,
    /// Whether `tracks` are world-frame (after place/refine) or camera-frame.
    pub tracks_in_world: bool,
    pub model: Option<BodyModel>,
    pub gt: Option<GroundTruth>,
    pub up: Vec3,
    pub floor_height: f32,
    /// The place stage's world: the floor from the people (`world.json`), shown in the banner.
    pub world: Option<crate::core::world::WorldFile>,
    /// Cloud points whose geometry is assumed (the people's floor; drawn tinted).
    pub assumed_points: usize,
    pub centre: Vec3,
    pub radius: f32,
    pub flags: Vec<Flag>,
    pub calibration: Option<crate::calibrate::Calibration>,
    pub slam: Option<crate::slam::SlamReport>,
    pub metrics: Option<serde_json::Value>,
    /// MediaPipe landmarks per track (priors from the models only): the people stage's tracks.
    pub landmarks: Vec<(u32, Vec<crate::core::landmarks::LandmarkFrame>)>,
    /// Problems met while loading; each names its file. The rest of the data is still shown.
    pub warnings: Vec<String>,
}

mod load;
use load::{
    cloud_vertices, load_cameras, load_tracks, read_json, read_landmark_tracks, read_typed,
    to_gravity_world, up_and_floor, warned,
};

impl SceneData {
    /// Loads what exists; a missing stage leaves its part empty. Fails only when the folder is
    /// not a reconstruction.
    pub fn load(root: &Path, input: Option<&Path>) -> Result<Self, String> {
        let recon = Reconstruction::open(root).map_err(|e| e.to_string())?;
        let m = &recon.manifest;
        let mut warnings = Vec::new();
        let cameras = load_cameras(&recon, &mut warnings);
        let mut intrinsics = m.intrinsics;
        if let Ok(f) = recon.frame(0)
            && (f.width != intrinsics.width || f.height != intrinsics.height)
        {
            intrinsics = intrinsics.scaled_to(f.width, f.height);
        }
        let (tracks, tracks_in_world) = load_tracks(&recon, cameras.is_some(), &mut warnings);
        let model = warned(BodyModel::named(&m.body_model, &recon.root), &mut warnings);
        let (mut cloud, assumed_points) = warned(recon.scene_cloud(), &mut warnings)
            .flatten()
            .map_or((Vec::new(), 0), |c| cloud_vertices(&c));
        crate::render::shuffle_points(&mut cloud);
        // The gravity-aligned world (+y up, floor at 0) when the place stage found the floor.
        let world = warned(recon.world(), &mut warnings).flatten();
        let world_from_slam = world.as_ref().and_then(|w| w.world_from_slam());
        let (mut cameras, mut tracks) = (cameras, tracks);
        if let (Some(g), Some(cams)) = (world_from_slam, cameras.as_mut()) {
            let people = model.as_ref().filter(|_| tracks_in_world);
            to_gravity_world(&g, cams, people.map(|b| (b, &mut tracks)), &mut cloud);
        }
        let gravity = world_from_slam.is_some() && cameras.is_some();
        let (up, floor_height) =
            up_and_floor(model.as_ref(), &tracks, tracks_in_world, gravity, &cloud);
        let (centre, radius) = bounds(&cameras, &cloud);
        let gt = input
            .and_then(|p| Sequence::open(p).ok())
            .filter(|s| s.manifest.ground_truth)
            .and_then(|s| ground_truth(&s, cameras.as_deref()));
        let calibration = read_typed(&recon.calibration_path(), &mut warnings);
        let slam = read_typed(&recon.slam_report_path(), &mut warnings);
        let metrics = read_json(&root.join(crate::io::folders::METRICS_FILE));
        let landmarks = read_landmark_tracks(&recon, &mut warnings);
        let mut data = Self {
            root: root.to_owned(),
            frame_count: m.frame_count,
            fps: m.fps,
            intrinsics,
            cameras,
            cloud,
            tracks,
            tracks_in_world,
            model,
            gt,
            up,
            floor_height,
            world,
            assumed_points,
            centre,
            radius,
            flags: Vec::new(),
            calibration,
            slam,
            metrics,
            landmarks,
            warnings,
        };
        data.flags = data.compute_flags();
        Ok(data)
    }

    fn compute_flags(&self) -> Vec<Flag> {
        let mut flags = Vec::new();
        if let Some(obs) = self.calibration.as_ref().map(|c| &c.observations) {
            let mut all: Vec<f64> = obs.iter().map(|o| o.depth_rms_after_m).collect();
            all.sort_by(f64::total_cmp);
            // Relative to this sequence's typical residual, so a noisy prior does not flag every frame.
            let limit = CALIBRATION_RESIDUAL_FLAG_M.max(
                CALIBRATION_RESIDUAL_FLAG_X_MEDIAN * all.get(all.len() / 2).copied().unwrap_or(0.0),
            );
            for o in obs
                .iter()
                .filter(|o| o.outlier || o.depth_rms_after_m > limit)
            {
                flags.push(Flag {
                    frame: o.frame,
                    kind: FlagKind::CalibrationResidual,
                    track: Some(o.track),
                });
            }
        }
        if let Some(slam) = &self.slam {
            flags.extend(slam.low_confidence_frames.iter().map(|&frame| Flag {
                frame,
                kind: FlagKind::SlamConfidence,
                track: None,
            }));
        }
        for t in &self.tracks {
            for (i, &f) in t.frame_ids.iter().enumerate() {
                if t.interpolated.get(i).copied().unwrap_or(false) {
                    flags.push(Flag {
                        frame: f,
                        kind: FlagKind::Interpolated,
                        track: Some(t.id),
                    });
                }
            }
        }
        if let (Some(model), true) = (&self.model, self.tracks_in_world) {
            flags.extend(foot_sliding(model, &self.tracks, self.up.as_dvec3()));
        }
        flags.sort_by_key(|f| (f.frame, f.kind));
        flags.dedup_by(|a, b| a.frame == b.frame && a.kind == b.kind && a.track == b.track);
        flags
    }

    /// The body of each track present at `frame`: (track id, params).
    pub fn bodies_at(&self, frame: usize) -> Vec<(u32, &crate::core::BodyParams)> {
        self.tracks
            .iter()
            .filter_map(|t| t.at(frame).map(|p| (t.id, p)))
            .collect()
    }

    /// What the SLAM could not see, for a banner: a monocular run whose camera does not translate
    /// (slam.json's `motion`) has no depth from motion. `None` when the depth was seen, or measured.
    pub fn motion_note(&self) -> Option<String> {
        let slam = self.slam.as_ref()?;
        let class = slam.motion.as_ref()?.sequence;
        if class.translates() || slam.metric {
            return None;
        }
        let held = slam.translation_held;
        Some(format!(
            "{}{}",
            class.meaning(),
            match (held, self.assumed_points > 0) {
                (true, true) =>
                    "; the camera is held in place, and the scene is the floor found from the people (assumed geometry, tinted blue)",
                (true, false) =>
                    "; the camera is held in place and the scene has no depth from the frames",
                _ => "",
            }
        ))
    }

    /// world_from_cam of `frame` (identity before SLAM: the camera's own frame is the world).
    pub fn camera(&self, frame: usize) -> Se3 {
        self.cameras
            .as_ref()
            .and_then(|c| c.get(frame))
            .copied()
            .unwrap_or(Se3::IDENTITY)
    }

    /// The frame's calibrated depth back-projected into the world (every `stride`-th pixel).
    pub fn frame_cloud(&self, frame: usize, stride: usize) -> Vec<PointVertex> {
        let recon = match Reconstruction::open(&self.root) {
            Ok(r) => r,
            Err(_) => return Vec::new(),
        };
        let prior_dir = crate::io::folders::prior_depth_dir(&self.root);
        let depth = self
            .calibration
            .as_ref()
            .map(|c| crate::calibrate::calibrated_frame(&prior_dir, c, frame));
        let (Some(Ok(depth)), Ok(rgb)) = (depth, recon.frame(frame)) else {
            return Vec::new();
        };
        let masks = recon.masks(frame).ok().flatten();
        let k = self.intrinsics.scaled_to(depth.width, depth.height);
        let g = self.camera(frame);
        let stride = stride.max(1);
        let mut out = Vec::new();
        for y in (0..depth.height).step_by(stride) {
            for x in (0..depth.width).step_by(stride) {
                let i = (y * depth.width + x) as usize;
                let d = depth.data.get(i).copied().unwrap_or(f32::NAN);
                if !d.is_finite() || d <= 0.0 {
                    continue;
                }
                let p = g.transform_point(
                    k.unproject(glam::DVec2::new(f64::from(x), f64::from(y)), f64::from(d)),
                );
                let c = if rgb.width == depth.width && rgb.height == depth.height {
                    rgb.data.get(i).copied().unwrap_or([200; 3])
                } else {
                    [200; 3]
                };
                let human = masks
                    .as_ref()
                    .and_then(|m| m.0.data.get(i))
                    .is_some_and(|&v| v > 0);
                out.push(PointVertex {
                    position: p.as_vec3().to_array(),
                    color: pack_point_color(c, human, 0.0),
                });
            }
        }
        crate::render::shuffle_points(&mut out);
        out
    }
}

/// Assumed geometry (the people's floor where depth was not observable) is drawn in its frames'
/// colours pulled towards a pale blue, so that it never passes for measured points.
pub fn tint_assumed(rgb: [u8; 3]) -> [u8; 3] {
    const BLUE: [f32; 3] = [110.0, 150.0, 255.0];
    [0, 1, 2].map(|i| (0.55 * f32::from(rgb[i]) + 0.45 * BLUE[i]).round() as u8)
}

/// A calibration observation is flagged when it was rejected as an outlier, or when its depth
/// residual after calibration exceeds both this and this many times the median residual.
pub const CALIBRATION_RESIDUAL_FLAG_M: f64 = 0.15;
pub const CALIBRATION_RESIDUAL_FLAG_X_MEDIAN: f64 = 2.5;
/// A foot within this of the track's floor contact height counts as on the floor…
const FOOT_CONTACT_M: f64 = 0.05;
/// …and sliding when it moves faster than this across the floor.
const FOOT_SLIDE_M_PER_FRAME: f64 = 0.03;

/// The height of the floor along `up`: the median over tracks of each track's lowest ankle.
fn floor_along(model: &BodyModel, tracks: &[BodyTrack], up: DVec3) -> Option<f32> {
    let mut lows = Vec::new();
    for t in tracks {
        let mut low = f64::INFINITY;
        for p in t.params.iter().step_by(5) {
            let j = model.joints(p);
            for a in [7usize, 8, 10, 11] {
                if let Some(v) = j.get(a) {
                    low = low.min(v.dot(up));
                }
            }
        }
        if low.is_finite() {
            lows.push(low);
        }
    }
    lows.sort_by(f64::total_cmp);
    // Ankle joints sit ~8 cm above the sole.
    lows.get(lows.len() / 2).map(|&l| (l - 0.08) as f32)
}

fn foot_sliding(model: &BodyModel, tracks: &[BodyTrack], up: DVec3) -> Vec<Flag> {
    let mut flags = Vec::new();
    for t in tracks {
        let feet: Vec<[DVec3; 2]> = t
            .params
            .iter()
            .map(|p| {
                let j = model.joints(p);
                [
                    j.get(10).copied().unwrap_or_default(),
                    j.get(11).copied().unwrap_or_default(),
                ]
            })
            .collect();
        let low = feet
            .iter()
            .flat_map(|f| f.iter().map(|p| p.dot(up)))
            .fold(f64::INFINITY, f64::min);
        for i in 1..feet.len() {
            if t.frame_ids[i] != t.frame_ids[i - 1] + 1 {
                continue;
            }
            let slides = (0..2).any(|k| {
                let (a, b) = (feet[i - 1][k], feet[i][k]);
                let on_floor = a.dot(up) - low < FOOT_CONTACT_M && b.dot(up) - low < FOOT_CONTACT_M;
                let d = b - a;
                on_floor && (d - up * d.dot(up)).length() > FOOT_SLIDE_M_PER_FRAME
            });
            if slides {
                flags.push(Flag {
                    frame: t.frame_ids[i],
                    kind: FlagKind::FootSliding,
                    track: Some(t.id),
                });
            }
        }
    }
    flags
}

fn bounds(cameras: &Option<Vec<Se3>>, cloud: &[PointVertex]) -> (Vec3, f32) {
    let mut pts: Vec<Vec3> = cloud
        .iter()
        .step_by((cloud.len() / 5000).max(1))
        .map(|p| Vec3::from(p.position))
        .collect();
    if let Some(c) = cameras {
        pts.extend(c.iter().map(|g| g.translation.as_vec3()));
    }
    if pts.is_empty() {
        return (Vec3::new(0.0, 0.0, 3.0), 3.0);
    }
    let centre = pts.iter().copied().sum::<Vec3>() / pts.len() as f32;
    let mut d: Vec<f32> = pts.iter().map(|p| p.distance(centre)).collect();
    d.sort_by(f32::total_cmp);
    (
        centre,
        d.get(d.len() * 9 / 10).copied().unwrap_or(3.0).max(0.5),
    )
}

fn ground_truth(seq: &Sequence, cameras: Option<&[Se3]>) -> Option<GroundTruth> {
    let gt_cams = seq.gt_cameras().ok()?.world_from_cam;
    let tracks = seq.gt_bodies_world().unwrap_or_default();
    let to_recon = match cameras {
        Some(est) if est.len() == gt_cams.len() && est.len() >= 3 => {
            let x: Vec<DVec3> = gt_cams.iter().map(|g| g.translation).collect();
            let y: Vec<DVec3> = est.iter().map(|g| g.translation).collect();
            umeyama(&x, &y, Alignment::Sim3)?
        }
        // Before SLAM, the world is frame 0's camera: bring the truth into it.
        _ => Sim3::from_se3(gt_cams.first()?.inverse()),
    };
    let cameras = gt_cams
        .iter()
        .map(|g| to_recon.transform_pose(*g))
        .collect();
    Some(GroundTruth {
        cameras,
        tracks,
        to_recon,
    })
}
