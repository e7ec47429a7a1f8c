//! refine: §3.3.2, scene-aware body refinement — the placed tracks refined by the configured
//! backend: `optimize` (src/humans/refine.rs: temporal terms, feet on the static cloud, no
//! penetration, pose prior) or `onnx` (the learned denoiser, src/humans/denoise.rs), or kept
//! (`none`). Writes the same files as place; the summary has each track's mean deepest
//! penetration into the static cloud before and after.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::place::{create_body_dirs, write_world_track};
use super::{Ctx, Stage, StageError, calibrated_depth, read_decode_info, read_tracks_in, section};
use crate::body::BodyModel;
use crate::calibrate::CalibratedDepth;
use crate::core::BodyTrack;
use crate::humans::contact::{Support, up_from_bodies};
use crate::humans::refine::{
    RefineBackend, SceneConstraint, joints_beyond_range, refine_track, track_penetration,
};
use crate::io::folders;
use crate::io::images;
use crate::io::tum::Trajectory;
use crate::pipeline::StageId;
use crate::pipeline::config::Config;
use crate::pipeline::input::Input;

pub struct Refine;

impl Stage for Refine {
    fn id(&self) -> StageId {
        StageId::Refine
    }
    // 2: scene terms, pose prior, the onnx backend.
    fn version(&self) -> u32 {
        2
    }
    fn deps(&self) -> &'static [StageId] {
        &[
            StageId::Decode,
            StageId::Slam,
            StageId::Scene,
            StageId::Place,
        ]
    }
    fn params(&self, config: &Config) -> serde_json::Value {
        section(&config.refine)
    }
    /// The denoiser's weights, when it refines.
    fn sources(&self, _input: &Input, config: &Config, _frames: usize) -> Vec<PathBuf> {
        match config.refine.backend {
            RefineBackend::Onnx => vec![PathBuf::from(&config.refine.onnx_model)],
            _ => Vec::new(),
        }
    }
    fn writes(&self) -> &'static [&'static str] {
        &[folders::BODIES_DIR, folders::JOINTS_DIR]
    }
    fn run(&self, ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError> {
        let model = ctx.model()?;
        let params = &ctx.config.refine;
        let traj = crate::io::tum::read_tum(&folders::slam_cameras_path(ctx.root))?;
        let placed_tracks = read_tracks_in(&folders::world_bodies_dir(ctx.root, "place"))?;
        create_body_dirs(&ctx.dir)?;
        let cloud_path = folders::scene_cloud_path(ctx.root);
        let cloud = crate::io::ply::read_ply(&cloud_path)?;
        let is_static = |i: usize| cloud.human.as_ref().is_none_or(|h| h.get(i) == Some(&0));
        let static_count = (0..cloud.points.len()).filter(|i| is_static(*i)).count();
        let static_points = cloud
            .points
            .iter()
            .enumerate()
            .filter(|(i, _)| is_static(*i))
            .map(|(_, p)| p.as_dvec3());
        // The floor's normal where the people gave one (world.json), else their mean upright.
        let up = folders::read_world(ctx.root)?
            .and_then(|w| w.floor)
            .map(|f| f.normal())
            .or_else(|| up_from_bodies(model, &placed_tracks))
            .unwrap_or(glam::DVec3::NEG_Y);
        let scene = SceneConstraint::new(model, Support::new(static_points, up, 0.05));
        let mut refiner = Refiner::new(ctx, &traj, &scene)?;
        let mean = |v: &[f64]| 1000.0 * v.iter().sum::<f64>() / v.len().max(1) as f64;
        let mut moved = Vec::new();
        for (n, placed) in placed_tracks.iter().enumerate() {
            ctx.progress.check()?;
            let (refined, contact_rows) = refiner.refine(placed)?;
            let shift = placed
                .params
                .iter()
                .zip(&refined.params)
                .map(|(a, b)| (a.transl - b.transl).length())
                .fold(0.0, f64::max);
            write_world_track(&ctx.dir, model, &refined)?;
            moved.push(serde_json::json!({
                "id": refined.id, "frames": refined.len(), "max_root_shift_m": shift, "contact_rows": contact_rows,
                "penetration_mm_before": mean(&track_penetration(model, placed, &scene)),
                "penetration_mm_after": mean(&track_penetration(model, &refined, &scene)),
                "joints_beyond_range_before": joints_beyond_range(placed),
                "joints_beyond_range_after": joints_beyond_range(&refined),
            }));
            ctx.progress.step(
                (n + 1) as f64 / placed_tracks.len().max(1) as f64,
                "refining tracks",
            );
        }
        Ok(
            serde_json::json!({ "backend": params.backend, "up_in_world": up.to_array(), "static_points": static_count, "tracks": moved }),
        )
    }
}

/// The configured backend with what it needs: the optimiser's scene constraint, or the denoiser
/// and each frame's scene points (lifted once for all the tracks that see the frame).
struct Refiner<'c, 'a> {
    ctx: &'c Ctx<'a>,
    model: &'a BodyModel,
    traj: &'c Trajectory,
    scene: &'c SceneConstraint,
    denoiser: Option<Denoiser>,
    points: HashMap<usize, Vec<[f32; 7]>>,
}

/// The learned denoiser with what its scene points are lifted with: the camera, and the
/// calibrated depth (opened when the first track needs it).
struct Denoiser {
    model: crate::onnx::Model,
    k: crate::core::Intrinsics,
    calibrated: Option<CalibratedDepth>,
}

impl<'c, 'a> Refiner<'c, 'a> {
    fn new(
        ctx: &'c Ctx<'a>,
        traj: &'c Trajectory,
        scene: &'c SceneConstraint,
    ) -> Result<Self, StageError> {
        let denoiser = match ctx.config.refine.backend {
            RefineBackend::Onnx => Some(Denoiser {
                model: crate::onnx::Model::load(
                    Path::new(&ctx.config.refine.onnx_model),
                    crate::humans::denoise::DENOISER,
                )?,
                k: read_decode_info(ctx.root)?.intrinsics,
                calibrated: None,
            }),
            _ => None,
        };
        Ok(Self {
            ctx,
            model: ctx.model()?,
            traj,
            scene,
            denoiser,
            points: HashMap::new(),
        })
    }

    /// The refined track and how many contact rows the optimiser used (0 for the denoiser).
    fn refine(&mut self, placed: &BodyTrack) -> Result<(BodyTrack, usize), StageError> {
        let params = &self.ctx.config.refine;
        let Some(d) = &mut self.denoiser else {
            let (t, r) = refine_track(
                self.model,
                placed,
                &self.traj.world_from_cam,
                (!self.scene.support.is_empty()).then_some(self.scene),
                params,
            );
            return Ok((t, r.contact_rows));
        };
        let l = crate::humans::denoise::scene_points_per_frame(&d.model, params.onnx_scene_points);
        let calibrated = match &mut d.calibrated {
            Some(c) => c,
            empty => empty.insert(calibrated_depth(self.ctx)?),
        };
        for &f in &placed.frame_ids {
            if let std::collections::hash_map::Entry::Vacant(e) = self.points.entry(f) {
                e.insert(frame_scene_points(
                    self.ctx, calibrated, &d.k, self.traj, f, l,
                )?);
            }
        }
        let points = &self.points;
        let t = crate::humans::denoise::denoise_track(&d.model, placed, l, &|f| {
            points.get(&f).cloned().unwrap_or_default()
        })?;
        Ok((t, 0))
    }
}

/// `count` points of frame `f`'s dynamic cloud for the denoiser: a regular grid of pixels with a
/// valid calibrated depth, lifted with the SLAM camera (x, y, z world), with colour (0–1) and
/// the human flag; fewer valid pixels than `count` repeat from the first.
fn frame_scene_points(
    ctx: &Ctx<'_>,
    calibrated: &CalibratedDepth,
    k: &crate::core::Intrinsics,
    traj: &Trajectory,
    f: usize,
    count: usize,
) -> Result<Vec<[f32; 7]>, StageError> {
    let depth = calibrated.frame(f)?;
    let rgb = images::read_rgb(&folders::decoded_frame_path(ctx.root, f))?;
    let masks = images::read_instance_mask(&folders::mask_path(ctx.root, f))?;
    let Some(world_from_cam) = traj.world_from_cam.get(f) else {
        return Err(StageError::Input(format!("no SLAM pose for frame {f}")));
    };
    let step = ((f64::from(depth.width) * f64::from(depth.height) / count.max(1) as f64)
        .sqrt()
        .floor() as u32)
        .max(1);
    let mut out = Vec::with_capacity(count);
    'rows: for y in (step / 2..depth.height).step_by(step as usize) {
        for x in (step / 2..depth.width).step_by(step as usize) {
            let (Some(&d), Some(c), Some(&id)) =
                (depth.get(x, y), rgb.get(x, y), masks.0.get(x, y))
            else {
                continue;
            };
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            let p = world_from_cam.transform_point(k.unproject(
                glam::DVec2::new(f64::from(x) + 0.5, f64::from(y) + 0.5),
                f64::from(d),
            ));
            out.push([
                p.x as f32,
                p.y as f32,
                p.z as f32,
                f32::from(c[0]) / 255.0,
                f32::from(c[1]) / 255.0,
                f32::from(c[2]) / 255.0,
                f32::from(u8::from(id > 0)),
            ]);
            if out.len() == count {
                break 'rows;
            }
        }
    }
    let valid = out.len();
    for i in valid..count {
        let p = out.get(i % valid.max(1)).copied().unwrap_or([0.0; 7]);
        out.push(p);
    }
    Ok(out)
}
