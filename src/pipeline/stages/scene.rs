//! scene: the scene's cloud (§3.2.3's dense map, src/scene) — each keyframe's calibrated depth
//! brought to the BA's depths by a smooth ratio field (`scene::rescale_to_ba`: the BA gives the
//! scale and the low frequencies, D^m the detail), lifted with the SLAM poses, kept where a
//! neighbouring keyframe agrees, voxel-averaged. Writes `cloud.ply` (x y z, rgb, human flag,
//! confidence; static points first, people's with confidence 0: they are not checked). Where depth
//! was not observable (a monocular camera that does not translate) the static points are the
//! people's floor instead, flagged `assumed` (src/scene/floor.rs); otherwise the measured cloud is
//! checked against that floor.

use super::{Ctx, DecodeInfo, Stage, StageError, read_decode_info, section};
use crate::calibrate::CalibratedDepth;
use crate::core::Grid;
use crate::core::world::FloorReport;
use crate::io::folders;
use crate::io::images;
use crate::io::ply::{PlyCloud, write_ply};
use crate::io::tum::Trajectory;
use crate::pipeline::StageId;
use crate::pipeline::config::Config;
use crate::scene::{OwnedView, SceneCloud, consistent_cloud_with};
use crate::slam::KeyframeGrids;

pub struct Scene;

impl Stage for Scene {
    fn id(&self) -> StageId {
        StageId::Scene
    }
    // 4: depth brought to the BA by a ratio field, a per-point confidence, and the assumed floor
    // (`assumed` points) where depth was not observable.
    fn version(&self) -> u32 {
        4
    }
    /// The place stage's floor: the assumed floor of a camera that does not translate.
    fn deps(&self) -> &'static [StageId] {
        &[
            StageId::Decode,
            StageId::People,
            StageId::Calibrate,
            StageId::Slam,
            StageId::Place,
        ]
    }
    fn params(&self, config: &Config) -> serde_json::Value {
        section(&config.scene)
    }
    fn writes(&self) -> &'static [&'static str] {
        &[folders::CLOUD_FILE]
    }
    fn run(&self, ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError> {
        let info = read_decode_info(ctx.root)?;
        let traj = crate::io::tum::read_tum(&folders::slam_cameras_path(ctx.root))?;
        let kfs = crate::slam::read_keyframes(
            &folders::slam_keyframes_path(ctx.root),
            info.frames.min(traj.len()),
        )?;
        let calibrated_depth = CalibratedDepth::open(ctx.root)?;
        let calibrated = calibrated_depth.is_some();
        let (cloud, mut ratios_used) =
            measured_cloud(ctx, &info, &traj, &kfs, calibrated_depth.as_ref())?;
        ctx.progress.check()?;
        let (ns, nh) = (cloud.static_points.len(), cloud.human_points.len());
        let mut sorted = cloud.static_points.confidence.clone();
        sorted.sort_by(f32::total_cmp);
        let confidence_median = sorted.get(sorted.len() / 2).copied();
        let consistent_fraction = cloud.kept as f64 / cloud.lifted.max(1) as f64;
        let mut out = ply_of(cloud);
        // The people's floor: the scene where depth was not observable, else checked against the
        // measured cloud's points near it.
        let world = folders::read_world(ctx.root)?;
        let floor = world.as_ref().and_then(|w| w.floor.as_ref());
        let observed = calibrated || kfs.inv_depth.iter().any(|d| *d > 0.0);
        let mut assumed_points = 0;
        let mut floor_check = serde_json::Value::Null;
        if let (Some(f), false) = (floor, observed) {
            assumed_points = add_assumed_floor(ctx, &info, &traj, &kfs.frames, f, &mut out, ns)?;
        } else if let Some(f) = floor {
            floor_check = check_floor(ctx, &out.points[..ns], f);
        }
        write_ply(
            &ctx.dir.join(folders::CLOUD_FILE),
            &out,
            "synchmr scene: static points (human 0) then people (human 1), world frame of the SLAM",
        )?;
        ratios_used.sort_by(f64::total_cmp);
        Ok(serde_json::json!({
            "keyframes": kfs.frames.len(), "static_points": ns, "human_points": nh,
            "consistent_fraction": consistent_fraction,
            "confidence_median": confidence_median,
            "depth": if calibrated { "calibrated, brought to the BA" } else if observed { "the BA's, upsampled (no calibrated depth)" } else if assumed_points > 0 { "none: the camera does not translate and no depth network measured it (slam.json's motion); the scene is the people's floor, assumed geometry (`assumed` points)" } else { "none: the camera does not translate and no depth network measured it (slam.json's motion)" },
            "assumed_points": assumed_points, "floor_check": floor_check,
            "depth_to_slam_scale_median": if calibrated { ratios_used.get(ratios_used.len() / 2).copied() } else { None },
        }))
    }
}

/// The cloud of the keyframes' depths (calibrated and brought to the BA, else the BA's own),
/// with the depth-to-BA ratio each keyframe used.
fn measured_cloud(
    ctx: &Ctx<'_>,
    info: &DecodeInfo,
    traj: &Trajectory,
    kfs: &KeyframeGrids,
    calibrated_depth: Option<&CalibratedDepth>,
) -> Result<(SceneCloud, Vec<f64>), StageError> {
    let (frames, inv, stride) = (&kfs.frames, &kfs.inv_depth, kfs.stride);
    let (gh, gw) = (inv.shape()[1], inv.shape()[2]);
    let ratios_used = std::sync::Mutex::new(Vec::new());
    let load = |k: usize| -> Result<OwnedView, StageError> {
        ctx.progress.check()?;
        let f = frames[k];
        // Without calibrated depth the cloud is the BA's depths, upsampled (ratio to a depth of 1);
        // a keyframe with none (a monocular camera held in place: depth was not observable) gives
        // no points rather than a sheet at the ratio's fallback.
        let mut depth = match calibrated_depth {
            Some(c) => c.frame(f)?,
            None => {
                let seen = inv.index_axis(ndarray::Axis(0), k).iter().any(|d| *d > 0.0);
                let fill = if seen { 1.0 } else { f32::NAN };
                Grid::new(info.intrinsics.width, info.intrinsics.height, fill)
            }
        };
        let rgb = images::read_rgb(&folders::decoded_frame_path(ctx.root, f))?;
        let masks = images::read_instance_mask(&folders::mask_path(ctx.root, f))?;
        let a = crate::scene::rescale_to_ba(
            &mut depth,
            stride,
            (gw, gh),
            |gx, gy| {
                let d = inv[[k, gy, gx]];
                if d > 0.0 { 1.0 / d } else { 0.0 }
            },
            |x, y| masks.0.get(x, y) == Some(&0),
        );
        ratios_used
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .push(a);
        let world_from_cam = *traj
            .world_from_cam
            .get(f)
            .ok_or_else(|| StageError::Input(format!("keyframe {f} has no SLAM pose")))?;
        Ok(OwnedView {
            depth,
            rgb,
            people: Some(masks),
            world_from_cam,
        })
    };
    let cloud = consistent_cloud_with(
        &info.intrinsics,
        frames.len(),
        &load,
        &ctx.config.scene,
        &mut |done| {
            ctx.progress.check()?;
            ctx.progress.step(
                done as f64 / frames.len().max(1) as f64,
                &format!("keyframe {done}/{}", frames.len()),
            );
            Ok(())
        },
    )?;
    let ratios_used = ratios_used
        .into_inner()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    Ok((cloud, ratios_used))
}

/// The cloud as `cloud.ply` holds it: static points, then the people's (human 1, confidence 0).
fn ply_of(cloud: SceneCloud) -> PlyCloud {
    let (ns, nh) = (cloud.static_points.len(), cloud.human_points.len());
    let confidence: Vec<f32> = cloud
        .static_points
        .confidence
        .iter()
        .copied()
        .chain(std::iter::repeat_n(0.0, nh))
        .collect();
    let mut out = PlyCloud {
        points: cloud.static_points.points_in_world,
        rgb: cloud.static_points.rgb,
        human: Some(vec![0; ns]),
        confidence: Some(confidence),
        assumed: None,
    };
    out.points.extend(cloud.human_points.points_in_world);
    out.rgb.extend(cloud.human_points.rgb);
    if let Some(h) = out.human.as_mut() {
        h.extend(std::iter::repeat_n(1u8, nh));
    }
    out
}

/// The people's floor seen from the keyframes (`scene::floor::assumed_floor`), inserted after the
/// `ns` static points of `out` and flagged `assumed`; returns how many points it added.
fn add_assumed_floor(
    ctx: &Ctx<'_>,
    info: &DecodeInfo,
    traj: &Trajectory,
    frames: &[usize],
    floor: &FloorReport,
    out: &mut PlyCloud,
    ns: usize,
) -> Result<usize, StageError> {
    let mut views = Vec::new();
    for &f in frames {
        ctx.progress.check()?;
        let rgb = images::read_rgb(&folders::decoded_frame_path(ctx.root, f))?;
        let masks = images::read_instance_mask(&folders::mask_path(ctx.root, f))?;
        let g = traj.world_from_cam.get(f).copied().unwrap_or_default();
        views.push((rgb, masks, g));
    }
    let empty = Grid::new(0, 0, f32::NAN);
    let assumed = crate::scene::floor::assumed_floor(
        &info.intrinsics,
        views.iter().map(|(rgb, masks, g)| crate::scene::FrameView {
            depth: &empty,
            rgb,
            people: Some(masks),
            world_from_cam: *g,
        }),
        floor.normal(),
        floor.height_in_slam,
        &ctx.config.scene,
    );
    let added = assumed.points_in_world.len();
    // Static points first: the assumed floor joins them before the people's points.
    let at = ns;
    out.points.splice(at..at, assumed.points_in_world);
    out.rgb.splice(at..at, assumed.rgb);
    if let Some(h) = out.human.as_mut() {
        h.splice(at..at, std::iter::repeat_n(0u8, added));
    }
    if let Some(c) = out.confidence.as_mut() {
        c.splice(at..at, assumed.confidence);
    }
    let mut flags = vec![0u8; out.points.len()];
    flags[at..at + added].fill(1);
    out.assumed = Some(flags);
    Ok(added)
}

/// The measured static cloud against the place stage's floor (which is kept either way).
fn check_floor(ctx: &Ctx<'_>, measured: &[glam::Vec3], floor: &FloorReport) -> serde_json::Value {
    let inlier = ctx.config.place.floor_inlier_m;
    match crate::scene::floor::cloud_against_floor(
        measured,
        floor.normal(),
        floor.height_in_slam,
        inlier,
    ) {
        Some((share, median)) => serde_json::json!({
            "kept": "the place stage's floor (world.json): the people's contacts, tilted as the SLAM's keyframes' plane where the camera translates and the two agree; the bodies stand on it and it defines the world",
            "cloud_share_on_floor": share, "cloud_median_height_near_floor_m": median,
            "agrees": median.abs() <= inlier,
        }),
        None => serde_json::json!({
            "kept": "the people's floor: the measured cloud has no points within 0.3 m of it",
        }),
    }
}
