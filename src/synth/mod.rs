//! Synthetic sequences with ground truth (`synchmr synth`): no public dataset with people, a
//! moving camera, depth and ground truth can be fetched here, so the project makes its own, and
//! every accuracy claim of the later stages is measured on it. A sequence is a textured room of
//! real size, bodies of real size from `body` driven by human motion with their feet on the
//! floor, and a camera moving as the scenario says; it is rendered by the shared rasterizer and
//! written as a sequence folder (docs/FORMAT.md) with the truth (cameras, depth, masks, bodies in
//! world and camera frames, joints) and simulated priors beside it (docs/SYNTH.md).
//!
//! Frames are generated in parallel; every random draw is seeded from (seed, purpose, frame,
//! track), so the same arguments give byte-identical files.

pub mod depth_errors;
pub mod identities;
pub mod noise;
pub mod preview;
pub mod priors;
pub mod render;
pub mod scenario;
pub mod scene;
mod tracks;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use glam::{DQuat, DVec3};
use rayon::prelude::*;

use crate::body::motion::walk_pose;
use crate::body::{BodyModel, BodyModelError, Posed};
use crate::core::rotation::{axis_angle_from_quat, quat_from_axis_angle};
use crate::core::{BodyParams, DepthMap, Grid, Intrinsics, Se3};
use crate::eval::metrics::{AffineFit, AffineSpace, DepthAccumulator, apply_affine};
use crate::io::folders::{
    DEPTH_EXT, FolderError, PriorsInfo, SEQUENCE_FORMAT, SEQUENCE_MANIFEST, SequenceManifest,
    frame_file, seq, write_json,
};
use crate::io::images::{self, ImageError};
use crate::io::npz::NpzError;
use crate::io::tum::{Trajectory, TumError, write_tum};
use depth_errors::{SurfaceId, View};
pub use priors::SimPriorsConfig;
use render::{BodyInstance, Rendered};
pub use scenario::Scenario;
use scene::StaticScene;

#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("{0}")]
    Options(String),
    #[error(transparent)]
    Body(#[from] BodyModelError),
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error(transparent)]
    Npz(#[from] NpzError),
    #[error(transparent)]
    Tum(#[from] TumError),
    #[error(transparent)]
    Folder(#[from] FolderError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// What to generate.
#[derive(Clone, Debug)]
pub struct SynthOptions {
    pub scenario: Scenario,
    pub seed: u64,
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    pub people: usize,
    pub fps: f64,
    pub priors: SimPriorsConfig,
}

impl SynthOptions {
    /// The scenario's defaults: 512×384 at 30 fps, its own frame and people counts.
    pub fn new(scenario: Scenario, seed: u64) -> Self {
        Self {
            scenario,
            seed,
            frames: scenario.default_frames(),
            width: 512,
            height: 384,
            people: scenario.default_people(),
            fps: 30.0,
            priors: SimPriorsConfig::default(),
        }
    }

    fn validate(&self) -> Result<(), SynthError> {
        let bad = |m: String| Err(SynthError::Options(m));
        if self.frames == 0 {
            return bad("--frames must be at least 1".into());
        }
        if self.width < 16 || self.height < 16 || self.width > 8192 || self.height > 8192 {
            return bad(format!(
                "--size {}x{} is out of range (16..8192 on each side)",
                self.width, self.height
            ));
        }
        if self.people == 0 && self.scenario == Scenario::Selfie {
            return bad("the selfie scenario needs at least one person".into());
        }
        if self.people > 16 {
            return bad(format!(
                "--people {} is more than the 16 a room holds",
                self.people
            ));
        }
        if self.scenario == Scenario::Crowd && self.people < 3 {
            return bad(format!(
                "the crowd scenario needs at least 3 people (got {})",
                self.people
            ));
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return bad(format!("fps {} must be positive", self.fps));
        }
        let focal = self.priors.camera.focal_error;
        if !(focal.is_finite() && focal > -0.9) {
            return bad(format!(
                "priors camera.focal_error {focal} must be a relative error above -0.9"
            ));
        }
        Ok(())
    }
}

/// What was generated, for the CLI's report.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SynthSummary {
    pub frames: usize,
    pub people: usize,
    pub camera_path_m: f64,
    pub room_m: [f64; 3],
    pub depth_scale: f64,
    pub depth_offset_m: f64,
    pub seconds: f64,
}

/// A generated world: scene, people motion, cameras. Frames are rendered from it on demand.
pub struct World {
    pub options: SynthOptions,
    pub intrinsics: Intrinsics,
    pub model: BodyModel,
    pub scene: StaticScene,
    pub motion: scenario::Motion,
    dress: Vec<render::Dress>,
}

/// One rendered frame with its truth.
pub struct FrameTruth {
    pub rendered: Rendered,
    /// World-frame parameters of every person (feet on the floor).
    pub bodies_world: Vec<BodyParams>,
    pub posed_world: Vec<Posed>,
}

impl World {
    pub fn new(options: SynthOptions) -> Result<Self, SynthError> {
        options.validate()?;
        let model = BodyModel::bundled()?;
        let scene = StaticScene::room(options.seed, None);
        let motion = scenario::motion(
            options.scenario,
            options.seed,
            options.frames,
            options.fps,
            options.people,
            &scene,
        );
        let dress = render::dress_of_triangles(&model);
        let intrinsics = Intrinsics::default_for(options.width, options.height);
        Ok(Self {
            options,
            intrinsics,
            model,
            scene,
            motion,
            dress,
        })
    }

    /// World-frame body parameters of person `n` at frame `f`, with the lowest vertex on the floor.
    fn body_at(&self, n: usize, f: usize) -> (BodyParams, Posed) {
        let person = &self.motion.people[n];
        let s = person.state(f as f64 / self.options.fps);
        let mut p = BodyParams {
            global_orient: axis_angle_from_quat(DQuat::from_rotation_y(s.heading)),
            body_pose: walk_pose(s.phase, s.amplitude),
            betas: person.betas,
            transl: DVec3::ZERO,
        };
        let c = self.model.pelvis(&p.betas);
        p.transl = DVec3::new(s.position.x - c.x, 0.0, s.position.y - c.z);
        let mut posed = self.model.forward(&p, false);
        let lowest = posed
            .vertices
            .iter()
            .map(|v| v.y)
            .fold(f64::INFINITY, f64::min);
        p.transl.y -= lowest;
        posed.vertices.iter_mut().for_each(|v| v.y -= lowest);
        posed.joints.iter_mut().for_each(|v| v.y -= lowest);
        (p, posed)
    }

    /// The per-sequence draws of the depth prior, from the first, middle and last frames: the
    /// structural errors (redrawn until the whole prior's error after the best affine map is in
    /// its target ranges, the nearest of `STRUCTURE_DRAWS` otherwise), then (s*, o*) and the warp.
    pub fn depth_prior_truth(&self) -> priors::DepthTruth {
        const STRUCTURE_DRAWS: u64 = 40;
        let (o, cfg) = (&self.options, &self.options.priors.depth);
        let probes: Vec<(usize, Rendered)> = [0, o.frames / 2, o.frames - 1]
            .into_iter()
            .map(|f| (f, self.render_frame(f).rendered))
            .collect();
        let truths: Vec<DepthMap> = probes.iter().map(|(_, r)| r.depth.clone()).collect();
        let st = &cfg.structure;
        let centre = |r: [f64; 2]| 0.5 * (r[0] + r[1]);
        let (mut best, mut first): (Option<(f64, priors::DepthTruth)>, _) = (None, None);
        for attempt in 0..STRUCTURE_DRAWS {
            let structure = depth_errors::draw_structure(st, o.seed, attempt, &truths);
            let pairs: Vec<(DepthMap, DepthMap)> = probes
                .iter()
                .map(|(f, r)| {
                    let view = self.view(*f, &r.surfaces);
                    (
                        r.depth.clone(),
                        depth_errors::apply(st, &structure, &view, &r.depth),
                    )
                })
                .collect();
            let truth = priors::draw_depth_truth(cfg, o.seed, o.frames, &pairs, structure);
            if st.is_none() {
                return truth;
            }
            if first.is_none() {
                first = Some(truth.clone());
            }
            let (mut fit, mut stats) = (AffineFit::default(), DepthAccumulator::default());
            let space = AffineSpace::for_kind(cfg.kind.label());
            let maps: Vec<DepthMap> = probes
                .iter()
                .zip(pairs)
                .map(|((f, r), (_, believed))| {
                    let prior = priors::depth_prior_of_believed(cfg, &truth, o.seed, *f, believed);
                    fit.add(&prior, &r.depth, space);
                    prior
                })
                .collect();
            let Some(map) = fit.solve() else { continue };
            for (prior, gt) in maps.iter().zip(&truths) {
                stats.add(&apply_affine(prior, map, space), gt, None);
            }
            let Some(d) = stats.finish() else { continue };
            let inside = (st.target_rel_affine[0]..=st.target_rel_affine[1]).contains(&d.rel)
                && (st.target_delta1_affine[0]..=st.target_delta1_affine[1]).contains(&d.delta1);
            if inside {
                return truth;
            }
            let miss = (d.rel - centre(st.target_rel_affine)).abs() / 0.04
                + (d.delta1 - centre(st.target_delta1_affine)).abs() / 0.05;
            if best.as_ref().is_none_or(|(m, _)| miss < *m) {
                best = Some((miss, truth));
            }
        }
        match (best, first) {
            (Some((_, truth)), _) => truth,
            // No draw left the probes a fit (no valid pixel to fit): the first draw.
            (None, Some(truth)) => truth,
            (None, None) => unreachable!("at least one draw was made"),
        }
    }

    /// Where frame `f` is seen from, for the depth prior's errors that follow the scene.
    pub fn view<'a>(&self, f: usize, surfaces: &'a Grid<SurfaceId>) -> View<'a> {
        View {
            frame: f,
            world_from_cam: self.motion.world_from_cam[f],
            k: self.intrinsics,
            surfaces,
        }
    }

    pub fn render_frame(&self, f: usize) -> FrameTruth {
        let (bodies_world, posed_world): (Vec<_>, Vec<_>) = (0..self.motion.people.len())
            .map(|n| self.body_at(n, f))
            .unzip();
        let instances: Vec<BodyInstance<'_>> = posed_world
            .iter()
            .zip(&self.motion.people)
            .enumerate()
            .map(|(n, (posed, person))| BodyInstance {
                posed,
                colours: person.colours,
                seed: noise::seed_for(self.options.seed, 0xC10, n as u64, 0),
            })
            .collect();
        let rendered = render::render(
            &self.scene,
            &self.model,
            &self.dress,
            &instances,
            self.motion.world_from_cam[f],
            self.intrinsics,
            noise::seed_for(self.options.seed, 0xF4A, f as u64, 0),
        );
        FrameTruth {
            rendered,
            bodies_world,
            posed_world,
        }
    }
}

/// Camera-frame parameters of a world-frame body: the inverse of the paper's placement (§3.3.1),
/// Φ^c = R_cw Φ^w, Γ^c = R_cw (Γ^w + c) + t_cw − c.
pub fn to_camera_frame(world: &BodyParams, cam_from_world: Se3, pelvis: DVec3) -> BodyParams {
    let mut p = world.clone();
    p.global_orient =
        axis_angle_from_quat(cam_from_world.rotation * quat_from_axis_angle(world.global_orient));
    p.transl =
        cam_from_world.rotation * (world.transl + pelvis) + cam_from_world.translation - pelvis;
    p
}

struct FrameOut {
    world: Vec<BodyParams>,
    cam: Vec<BodyParams>,
    joints_world: Vec<Vec<DVec3>>,
    prior: Vec<Option<BodyParams>>,
    /// The people as a detector would see them in the priors (`identities.tracker` only).
    sightings: Vec<identities::Sighting>,
}

/// Frame `f`: its image, true depth and masks, and its priors (depth, masks) written; the true
/// bodies in both frames and the body prior returned for the tracks.
fn write_frame(
    world: &World,
    f: usize,
    out: &Path,
    depth_truth: &priors::DepthTruth,
    noises: &[priors::BodyNoise],
) -> Result<FrameOut, SynthError> {
    let o = &world.options;
    let truth = world.render_frame(f);
    let r = &truth.rendered;
    let name = |dir: &str, ext: &str| out.join(dir).join(frame_file(f, ext));
    images::write_rgb(&name(seq::FRAMES_DIR, "png"), &r.rgb)?;
    images::write_depth(&name(seq::GT_DEPTH_DIR, DEPTH_EXT), &r.depth)?;
    images::write_instance_mask(&name(seq::GT_MASKS_DIR, "png"), &r.masks)?;
    images::write_depth(
        &name(seq::PRIOR_DEPTH_DIR, DEPTH_EXT),
        &priors::depth_prior(
            &o.priors.depth,
            depth_truth,
            o.seed,
            &world.view(f, &r.surfaces),
            &r.depth,
        ),
    )?;
    let prior_masks = priors::mask_prior(&o.priors.masks, o.seed, f, &r.masks);
    images::write_instance_mask(&name(seq::PRIOR_MASKS_DIR, "png"), &prior_masks)?;
    let cam_from_world = world.motion.world_from_cam[f].inverse();
    let mut fo = FrameOut {
        world: Vec::new(),
        cam: Vec::new(),
        joints_world: Vec::new(),
        prior: Vec::new(),
        sightings: Vec::new(),
    };
    for (n, (pw, posed)) in truth
        .bodies_world
        .iter()
        .zip(&truth.posed_world)
        .enumerate()
    {
        let pc = to_camera_frame(pw, cam_from_world, world.model.pelvis(&pw.betas));
        let visible = r
            .masks
            .0
            .data
            .iter()
            .filter(|v| **v == n as u16 + 1)
            .count();
        let prior = (visible >= o.priors.bodies.min_visible_px)
            .then(|| priors::body_prior(&noises[n], &world.model, f, &pc))
            .flatten();
        fo.world.push(pw.clone());
        fo.cam.push(pc);
        fo.joints_world.push(posed.joints[..24].to_vec());
        fo.prior.push(prior);
    }
    if o.priors.identities.tracker {
        let joints: Vec<Option<Vec<DVec3>>> = fo
            .prior
            .iter()
            .map(|p| p.as_ref().map(|p| world.model.joints(p)))
            .collect();
        fo.sightings = identities::sightings(&world.intrinsics, &r.rgb, &prior_masks, &joints);
    }
    Ok(fo)
}

/// `preview.png`: the middle frame with its masks beside a top view of the room, the camera path
/// and the people's paths.
fn write_preview(world: &World, out: &Path, frames: &[FrameOut]) -> Result<(), SynthError> {
    let o = &world.options;
    let n_people = world.motion.people.len();
    let mid = o.frames / 2;
    let (mid_rgb, mid_masks) = (
        images::read_rgb(&out.join(seq::FRAMES_DIR).join(frame_file(mid, "png")))?,
        images::read_instance_mask(&out.join(seq::GT_MASKS_DIR).join(frame_file(mid, "png")))?,
    );
    let paths: Vec<Vec<DVec3>> = (0..n_people)
        .map(|n| frames.iter().map(|f| f.joints_world[n][0]).collect())
        .collect();
    let left = preview::overlay_masks(&mid_rgb, &mid_masks);
    let right = preview::top_view(&world.scene, &world.motion.world_from_cam, &paths, o.height);
    images::write_rgb(
        &out.join(seq::PREVIEW_FILE),
        &preview::side_by_side(&left, &right),
    )?;
    Ok(())
}

/// The depth prior's drawn map and structure, for the tests and the curious.
fn write_depth_prior_truth(
    out: &Path,
    kind: priors::DepthPriorKind,
    t: &priors::DepthTruth,
) -> Result<(), SynthError> {
    let doc = match kind {
        priors::DepthPriorKind::MetricWithBias => {
            serde_json::json!({ "kind": "depth", "scale": t.scale, "offset_m": t.offset_m, "drift": t.drift, "structure": t.structure, "note": "D* = scale * D + offset_m, before warp, drift and noise; structure: the structural errors' gamma and reference depth (docs/SYNTH.md)" })
        }
        priors::DepthPriorKind::Disparity => {
            serde_json::json!({ "kind": "disparity", "scale": t.scale, "offset_m": t.offset_m, "drift": t.drift, "structure": t.structure, "note": "1/D* = scale / D + offset_m (1/m), before warp, drift and noise; structure: the structural errors' gamma and reference depth (docs/SYNTH.md)" })
        }
    };
    write_json(&out.join(seq::DEPTH_PRIOR_TRUTH_FILE), &doc)?;
    Ok(())
}

/// The true intrinsics beside the other ground truth, and the manifest with the intrinsics the
/// sequence states (a wrong focal when the priors ask for one). Written last: a folder with a
/// manifest is complete.
fn write_manifest(world: &World, out: &Path) -> Result<(), SynthError> {
    let o = &world.options;
    let mut stated = world.intrinsics;
    stated.fx *= 1.0 + o.priors.camera.focal_error;
    stated.fy *= 1.0 + o.priors.camera.focal_error;
    write_json(&out.join(seq::GT_INTRINSICS_FILE), &world.intrinsics)?;
    let manifest = SequenceManifest {
        format: SEQUENCE_FORMAT.into(),
        version: 1,
        name: format!("{}-seed{}", o.scenario.name(), o.seed),
        fps: o.fps,
        frame_count: o.frames,
        intrinsics: stated,
        body_model: "bundled".into(),
        ground_truth: true,
        priors: Some(PriorsInfo {
            source: "simulated".into(),
            depth_kind: o.priors.depth.kind.label().into(),
        }),
        floor: Some([0.0, 1.0, 0.0, 0.0]),
    };
    write_json(&out.join(SEQUENCE_MANIFEST), &manifest)?;
    Ok(())
}

/// Generates a sequence folder at `out`; `progress(done, total)` is called as frames finish.
pub fn generate(
    options: SynthOptions,
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SynthSummary, SynthError> {
    let start = std::time::Instant::now();
    let world = World::new(options.clone())?;
    let o = &world.options;
    let n_people = world.motion.people.len();
    std::fs::create_dir_all(out).map_err(|source| SynthError::Io {
        path: out.into(),
        source,
    })?;

    let depth_truth = world.depth_prior_truth();
    let noises: Vec<priors::BodyNoise> = (0..n_people)
        .map(|n| priors::body_track_noise(&o.priors.bodies, o.seed, n, o.frames))
        .collect();
    let done = AtomicUsize::new(0);
    let mut frames: Vec<FrameOut> = (0..o.frames)
        .into_par_iter()
        .map(|f| -> Result<FrameOut, SynthError> {
            let fo = write_frame(&world, f, out, &depth_truth, &noises)?;
            progress(done.fetch_add(1, Ordering::Relaxed) + 1, o.frames);
            Ok(fo)
        })
        .collect::<Result<_, _>>()?;

    // The tracker's ids in place of the true ones (`identities.tracker`).
    let ids = o.priors.identities.tracker.then(|| {
        let sightings: Vec<Vec<identities::Sighting>> = frames
            .iter_mut()
            .map(|f| std::mem::take(&mut f.sightings))
            .collect();
        let tracker = crate::people::PeopleParams::default().tracker(o.fps);
        identities::assign(&o.priors.identities, o.seed, tracker, &sightings)
    });
    if let Some(ids) = &ids {
        identities::relabel_masks(&out.join(seq::PRIOR_MASKS_DIR), ids)?;
    }
    tracks::write_tracks(out, &frames, n_people, ids.as_deref())?;
    let timestamps: Vec<f64> = (0..o.frames).map(|f| f as f64 / o.fps).collect();
    let traj = Trajectory {
        timestamps,
        world_from_cam: world.motion.world_from_cam.clone(),
    };
    write_tum(&crate::io::folders::gt_cameras_path(out), &traj)?;
    write_json(&out.join(seq::PRIORS_CONFIG_FILE), &o.priors)?;
    write_depth_prior_truth(out, o.priors.depth.kind, &depth_truth)?;

    write_preview(&world, out, &frames)?;

    write_manifest(&world, out)?;
    Ok(SynthSummary {
        frames: o.frames,
        people: n_people,
        camera_path_m: traj.path_length_m(),
        room_m: world.scene.size.to_array(),
        depth_scale: depth_truth.scale,
        depth_offset_m: depth_truth.offset_m,
        seconds: start.elapsed().as_secs_f64(),
    })
}
