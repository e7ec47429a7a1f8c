//! slam: §3.2.3, the human-aware metric SLAM — camera poses and keyframe depths from the frames,
//! with the people's masks out of the static grid and the depth the mode asks for (the calibrated
//! depth by default; src/slam). Without depth (no depth network) it runs monocular and takes its
//! metric scale from the people's smooth motion (`slam::scale`). Writes `cameras.tum`,
//! `keyframes.npz` and `slam.json`.

use std::path::{Path, PathBuf};

use super::{
    Ctx, DecodeInfo, Stage, StageError, calibrated_depth, has_calibrated_depth, has_depth_prior,
    read_bodies, read_decode_info, section,
};
use crate::calibrate::{CalibratedDepth, CalibrationSpace};
use crate::core::{CameraFloor, Mask};
use crate::io::folders;
use crate::io::images::{self, ImageError};
use crate::pipeline::StageId;
use crate::pipeline::config::Config;
use crate::pipeline::input::Input;
use crate::slam::mask_fill::{self, TrackSightings};
use crate::slam::{self, DepthInput, DepthSlope, FrameInput, SlamError, SlamParams, SlamResult};

pub struct Slam;

impl Stage for Slam {
    fn id(&self) -> StageId {
        StageId::Slam
    }
    // 4: the depth measurement re-fitted to the BA's depths, with per-keyframe scales and a shared
    // image-space field solved in the BA. 5: monocular keyframes start on the people's floor and
    // the last keyframe's warped depths, and come at least every `keyframe_max_gap` frames. 6: the
    // measurement's slope about the people's depth solved in the BA where the calibration ran in
    // disparity space (`slam.depth_slope`). 7: a metric SLAM's scale checked against the people's
    // floor and moved towards it where they disagree (`slam.floor_gauge`). 8: a keyframe whose view
    // is nearly all people keeps its measurement's scale (`ba::observes_scale`). 9: a track the
    // masks miss for a moment is masked from the frames around it (`slam::mask_fill`).
    fn version(&self) -> u32 {
        9
    }
    fn deps(&self) -> &'static [StageId] {
        &[
            StageId::Decode,
            StageId::Depth,
            StageId::People,
            StageId::Bodies,
            StageId::Calibrate,
        ]
    }
    fn params(&self, config: &Config) -> serde_json::Value {
        section(&config.slam)
    }
    /// A flow network's weights decide the output as much as its parameters do.
    fn sources(&self, _input: &Input, config: &Config, _frames: usize) -> Vec<PathBuf> {
        match config.slam.flow {
            slam::FlowBackend::Onnx => vec![PathBuf::from(&config.slam.flow_model)],
            slam::FlowBackend::LucasKanade => Vec::new(),
        }
    }
    fn writes(&self) -> &'static [&'static str] {
        &[
            folders::CAMERAS_FILE,
            folders::KEYFRAMES_FILE,
            folders::SLAM_REPORT_FILE,
        ]
    }
    fn run(&self, ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError> {
        let info = read_decode_info(ctx.root)?;
        let params = &effective_params(ctx);
        let masks = PeopleMasks::new(ctx, params, &info)?;
        let mut r = track(ctx, params, &info, &masks)?;
        // Monocular: metric scale from the people — their floor under the seeded keyframes where
        // there is one, else their smooth motion.
        let mut scales = Scales::default();
        if !r.metric && !r.translation_held {
            let tracks = read_bodies(ctx.root)?;
            scales.people =
                slam::scale::scale_from_people(&r.world_from_cam, &tracks, ctx.model()?);
            scales.floor = r.floor_scale;
            if let Some(s) = scales.floor.or(scales.people) {
                rescale(&mut r, s);
            }
        }
        // With depth: the measurement's metres checked against the people's floor. A camera that
        // does not translate has no path whose scale the scene could have set (on `pan` the
        // floor's check then only moved a path of a few centimetres): reported, not applied.
        if r.metric && params.floor_gauge {
            scales.gauge = floor_gauge(ctx, params, &r, &info, &masks)?;
            if let Some(g) = scales.gauge.as_mut() {
                if !r.motion.sequence.translates() {
                    (g.weight, g.applied) = (0.0, 1.0);
                }
                rescale(&mut r, g.applied);
            }
        }
        write_outputs(ctx, params, &r, &info, scales, masks.filled_frames())
    }
}

/// The people's masks as the SLAM reads them: each frame's own, with the tracks it misses for a
/// moment filled in from the frames around it (`slam::mask_fill`, `slam.mask_fill_s`).
struct PeopleMasks<'a> {
    root: &'a Path,
    sightings: TrackSightings,
    max_gap: usize,
}

impl<'a> PeopleMasks<'a> {
    /// Reads every frame's mask once for the tracks it shows (none where the mode uses no masks
    /// or the fill is off).
    fn new(ctx: &Ctx<'a>, params: &SlamParams, info: &DecodeInfo) -> Result<Self, StageError> {
        let max_gap = (params.mask_fill_s * info.fps).round() as usize;
        let sightings = if max_gap > 0 && params.mode.uses_masks() {
            use rayon::prelude::*;
            let centroids = (0..info.frames)
                .into_par_iter()
                .map(|i| {
                    ctx.progress.check()?;
                    let m = images::read_instance_mask(&folders::mask_path(ctx.root, i))?;
                    Ok(TrackSightings::centroids(&m))
                })
                .collect::<Result<Vec<_>, StageError>>()?;
            TrackSightings::from_centroids(centroids)
        } else {
            TrackSightings::default()
        };
        Ok(Self {
            root: ctx.root,
            sightings,
            max_gap,
        })
    }

    /// Frame `i`'s people: its own masks' union and the fills (each source frame read once).
    fn union(&self, i: usize) -> Result<Mask, ImageError> {
        let mut people = images::read_instance_mask(&folders::mask_path(self.root, i))?.union();
        let mut by_source: std::collections::BTreeMap<usize, Vec<mask_fill::Fill>> =
            Default::default();
        for fill in self.sightings.fills(i, self.max_gap) {
            by_source.entry(fill.from).or_default().push(fill);
        }
        for (from, fills) in by_source {
            let source = images::read_instance_mask(&folders::mask_path(self.root, from))?;
            for fill in &fills {
                mask_fill::add_fill(&mut people, &source, fill);
            }
        }
        Ok(people)
    }

    /// How many frames get a fill.
    fn filled_frames(&self) -> usize {
        (0..self.sightings.len())
            .filter(|&i| !self.sightings.fills(i, self.max_gap).is_empty())
            .count()
    }
}

/// `s · translation` for every pose, the keyframes' depths with them.
fn rescale(r: &mut SlamResult, s: f64) {
    for g in r.world_from_cam.iter_mut() {
        g.translation *= s;
    }
    for d in r.keyframe_inv_depth.iter_mut().flatten() {
        *d /= s;
    }
}

/// The scale's sources (`slam.json`): monocular, the floor seeds' wins where there is one; with
/// depth, the people's floor's check.
#[derive(Clone, Copy, Debug, Default)]
struct Scales {
    people: Option<f64>,
    floor: Option<f64>,
    gauge: Option<slam::gauge::FloorGauge>,
}

/// The people's floor in each keyframe's camera against its bundle-adjusted depths
/// (`slam::gauge`), off the people's cells.
fn floor_gauge(
    ctx: &Ctx<'_>,
    params: &SlamParams,
    r: &SlamResult,
    info: &DecodeInfo,
    masks: &PeopleMasks<'_>,
) -> Result<Option<slam::gauge::FloorGauge>, StageError> {
    let grounds = grounds(ctx, info.frames, info.fps)?;
    let grid = slam::ba::GridSpec::new(&info.intrinsics, params.grid_stride);
    let mut kfs = Vec::with_capacity(r.keyframes.len());
    for (&f, inv_depth) in r.keyframes.iter().zip(&r.keyframe_inv_depth) {
        ctx.progress.check()?;
        kfs.push(slam::gauge::GaugeKeyframe {
            inv_depth,
            human: slam::gauge::human_cells(&grid, &masks.union(f)?),
            ground: grounds.get(f).copied().flatten(),
        });
    }
    Ok(slam::gauge::floor_gauge(
        &info.intrinsics,
        &grid,
        &kfs,
        params.floor_gauge_people_error,
    ))
}

/// A frame whose trusted share of the static grid is below this is listed as low confidence
/// (slam.json, the app's timeline): its pose rests on less than a third of the view.
const LOW_CONFIDENCE: f64 = 0.3;

/// A frame whose trusted share is below this has lost the scene (slam.json `lost_frames`, the
/// run's note): over the 25 moving runs of docs/SLAM.md's five-seed table, frames matched on
/// 0.1–0.3 of the view had 1.3–2× the per-frame error of better-matched ones, those under 0.1
/// 4–10×.
const LOST_TRACKING: f64 = 0.1;

/// The configured parameters, with a depth mode whose depth is missing (no depth prior, or none
/// calibrated) replaced by its monocular counterpart.
fn effective_params(ctx: &Ctx<'_>) -> SlamParams {
    let requested = ctx.config.slam.mode;
    let available = match requested.depth() {
        DepthInput::None => true,
        DepthInput::Prior => has_depth_prior(ctx.root),
        DepthInput::Calibrated => has_calibrated_depth(ctx.root),
    };
    let fallback = if requested.uses_masks() {
        slam::SlamMode::RgbMask
    } else {
        slam::SlamMode::Rgb
    };
    SlamParams {
        mode: if available { requested } else { fallback },
        ..ctx.config.slam.clone()
    }
}

/// Frame `i` as the SLAM reads it: the frame, the people's union mask and the depth its mode uses.
fn load_frame(
    ctx: &Ctx<'_>,
    params: &SlamParams,
    calibrated: Option<&CalibratedDepth>,
    grounds: &[Option<CameraFloor>],
    masks: &PeopleMasks<'_>,
    i: usize,
) -> Result<FrameInput, ImageError> {
    let rgb = images::read_rgb(&folders::decoded_frame_path(ctx.root, i))?;
    let people = if params.mode.uses_masks() {
        Some(masks.union(i)?)
    } else {
        None
    };
    let depth = match (params.mode.depth(), calibrated) {
        (DepthInput::None, _) => None,
        (DepthInput::Calibrated, Some(c)) => Some(c.frame(i)?),
        _ => Some(images::read_depth(&folders::depth_frame_path(
            &folders::prior_depth_dir(ctx.root),
            i,
        ))?),
    }
    .map(|d| d.resize_nearest(rgb.width, rgb.height));
    Ok(FrameInput {
        rgb,
        people,
        depth,
        ground: grounds.get(i).copied().flatten(),
    })
}

/// The floor in each frame's camera from the camera-frame bodies (`humans::ground`), which a
/// monocular SLAM starts its keyframes' depths on.
fn grounds(ctx: &Ctx<'_>, frames: usize, fps: f64) -> Result<Vec<Option<CameraFloor>>, StageError> {
    Ok(crate::humans::ground::floor_in_cameras(
        ctx.model()?,
        &read_bodies(ctx.root)?,
        frames,
        fps,
    ))
}

/// The SLAM over every frame with the configured correspondence (Lucas–Kanade or a flow network).
fn track(
    ctx: &Ctx<'_>,
    params: &SlamParams,
    info: &DecodeInfo,
    masks: &PeopleMasks<'_>,
) -> Result<SlamResult, StageError> {
    let (k, frames) = (&info.intrinsics, info.frames);
    let calibrated = match params.mode.depth() {
        DepthInput::Calibrated => Some(calibrated_depth(ctx)?),
        _ => None,
    };
    let disparity = calibrated
        .as_ref()
        .is_some_and(|c| c.calibration().space == CalibrationSpace::Disparity);
    let params = &SlamParams {
        depth_slope: if params.depth_slope.solved(disparity) {
            DepthSlope::Always
        } else {
            DepthSlope::Never
        },
        ..params.clone()
    };
    let grounds = if params.floor_seeded() {
        grounds(ctx, frames, info.fps)?
    } else {
        Vec::new()
    };
    let load = |i: usize| load_frame(ctx, params, calibrated.as_ref(), &grounds, masks, i);
    let learned = match params.flow {
        slam::FlowBackend::Onnx => Some(slam::learned_flow::OnnxFlow::load(Path::new(
            &params.flow_model,
        ))?),
        slam::FlowBackend::LucasKanade => None,
    };
    let lk = slam::flow::LucasKanade::default();
    let flow: &dyn slam::flow::Correspondence = match &learned {
        Some(f) => f,
        None => &lk,
    };
    let result = slam::run_with(k, frames, &load, params, flow, ctx.progress);
    if let Some(e) = learned.as_ref().and_then(|f| f.take_error()) {
        return Err(e.into());
    }
    result.map_err(|e| match e {
        SlamError::Cancelled(_) => StageError::Cancelled,
        SlamError::Frame(e) => StageError::Image(e),
        SlamError::Input(m) => StageError::Input(m),
    })
}

/// `cameras.tum`, `keyframes.npz` and `slam.json`; returns the stage's summary.
fn write_outputs(
    ctx: &Ctx<'_>,
    params: &SlamParams,
    r: &SlamResult,
    info: &DecodeInfo,
    scales: Scales,
    masks_filled_frames: usize,
) -> Result<serde_json::Value, StageError> {
    let requested = ctx.config.slam.mode;
    let traj = crate::io::tum::Trajectory {
        timestamps: (0..info.frames).map(|i| i as f64 / info.fps).collect(),
        world_from_cam: r.world_from_cam.clone(),
    };
    crate::io::tum::write_tum(&ctx.dir.join(folders::CAMERAS_FILE), &traj)?;
    slam::write_keyframes(
        &ctx.dir.join(folders::KEYFRAMES_FILE),
        r,
        params.grid_stride,
    )?;
    let mean_conf = r.confidence.iter().sum::<f64>() / r.confidence.len().max(1) as f64;
    let below = |limit: f64| -> Vec<usize> {
        r.confidence
            .iter()
            .enumerate()
            .filter(|(_, c)| **c < limit)
            .map(|(i, _)| i)
            .collect()
    };
    let (low, lost) = (below(LOW_CONFIDENCE), below(LOST_TRACKING));
    let report = slam::SlamReport {
        mode: params.mode,
        requested_mode: requested,
        metric: r.metric,
        scale_from_people: scales.people,
        scale_from_floor: scales.floor,
        floor_gauge: scales.gauge,
        keyframes: r.keyframes.clone(),
        edges: r.edges,
        confidence: r.confidence.clone(),
        low_confidence_frames: low.clone(),
        lost_frames: lost.clone(),
        depth_field: r.depth_field,
        depth_field_range_pct: r.depth_field_range_pct,
        depth_slope: r.depth_slope,
        motion: Some(r.motion.clone()),
        translation_held: r.translation_held,
        masks_filled_frames,
    };
    folders::write_json(&ctx.dir.join(folders::SLAM_REPORT_FILE), &report)?;
    Ok(serde_json::json!({
        "mode": params.mode, "requested_mode": requested, "metric": r.metric, "scale_from_people": scales.people, "scale_from_floor": scales.floor, "floor_gauge": scales.gauge, "keyframes": r.keyframes.len(), "edges": r.edges,
        "path_length_m": traj.path_length_m(), "mean_confidence": mean_conf, "low_confidence_frames": low.len(), "lost_frames": lost.len(), "depth_field_range_pct": r.depth_field_range_pct, "depth_slope": r.depth_slope,
        "motion": r.motion.sequence, "translation_held": r.translation_held, "masks_filled_frames": masks_filled_frames,
    }))
}
