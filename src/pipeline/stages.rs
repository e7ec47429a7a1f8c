//! The stages of this build as pure functions of their inputs and parameters: each reads what it
//! needs from the input or from earlier stages' folders and writes its outputs into its own folder;
//! the runner (mod.rs) owns keys, caching and threads. `decode` brings frames to the working
//! resolution; `depth`, `people` and `bodies` take their priors from the input (simulated or
//! imported) or compute them from the frames (`models`: the shipped MediaPipe people models and the
//! landmark body fit of src/people; no depth network ships, so without one `calibrate` has nothing
//! to calibrate, SLAM runs monocular with its scale from the people, and the scene is the BA's
//! depths); `calibrate` is §3.2.2; `slam` is §3.2.3 (src/slam); `scene` builds its cloud
//! (src/scene); `place` is §3.3.1 and `refine` §3.3.2 (src/humans).

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::config::{Config, PriorSource};
use super::input::Input;
use crate::body::BodyModel;
use crate::calibrate::{self, CalibrateError};
use crate::core::{DepthMap, Grid, InstanceMask, Intrinsics, Progress};
use crate::io::bodies::{read_track, write_track};
use crate::io::folders::{self, FolderError, frame_file};
use crate::io::images::{self, ImageError};
use crate::io::npz::NpzError;

#[derive(Debug, thiserror::Error)]
pub enum StageError {
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error(transparent)]
    Folder(#[from] FolderError),
    #[error(transparent)]
    Npz(#[from] NpzError),
    #[error(transparent)]
    Calibrate(#[from] CalibrateError),
    #[error(transparent)]
    Body(#[from] crate::body::BodyModelError),
    #[error(transparent)]
    Tum(#[from] crate::io::tum::TumError),
    #[error("{0}")]
    Input(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cancelled")]
    Cancelled,
}

impl From<crate::core::Cancelled> for StageError {
    fn from(_: crate::core::Cancelled) -> Self {
        StageError::Cancelled
    }
}

/// What `decode` found: the working frames' count, rate and camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DecodeInfo {
    pub frames: usize,
    pub fps: f64,
    pub intrinsics: Intrinsics,
    /// Size of the input frames before resizing.
    pub input_size: [u32; 2],
    pub source_kind: String,
}

pub const DECODE_INFO: &str = "decode.json";

pub fn read_decode_info(root: &Path) -> Result<DecodeInfo, StageError> {
    let p = folders::stage_dir(root, "decode").join(DECODE_INFO);
    let text = std::fs::read_to_string(&p).map_err(|source| StageError::Io {
        path: p.clone(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| StageError::Io {
        path: p,
        source: std::io::Error::other(e),
    })
}

pub struct Ctx<'a> {
    pub root: &'a Path,
    pub dir: PathBuf,
    pub input: &'a Input,
    pub config: &'a Config,
    pub progress: &'a Progress,
}

impl Ctx<'_> {
    fn stage(&self, name: &str) -> PathBuf {
        folders::stage_dir(self.root, name)
    }
}

/// The working size for an input of `w` × `h`: the long side brought down to `long_side` (0 or a
/// smaller input keeps the input's size; frames are never upsampled).
pub fn working_size(w: u32, h: u32, long_side: u32) -> (u32, u32) {
    if long_side == 0 || w.max(h) <= long_side {
        return (w, h);
    }
    let s = long_side as f64 / w.max(h) as f64;
    (
        ((w as f64 * s).round() as u32).max(1),
        ((h as f64 * s).round() as u32).max(1),
    )
}

fn resize_rgb(img: &crate::core::RgbImage, w: u32, h: u32) -> crate::core::RgbImage {
    if (img.width, img.height) == (w, h) {
        return img.clone();
    }
    let buf = image::RgbImage::from_raw(
        img.width,
        img.height,
        img.data.iter().flatten().copied().collect(),
    )
    .unwrap_or_default();
    let out = image::imageops::resize(&buf, w, h, image::imageops::FilterType::Triangle);
    Grid {
        width: w,
        height: h,
        data: out.pixels().map(|p| p.0).collect(),
    }
}

/// How many of `frames` frames are used with `decode.max_frames = max` (0 = all).
pub fn count(frames: usize, max: usize) -> usize {
    if max == 0 { frames } else { frames.min(max) }
}

/// The files `decode` reads, for its key.
pub fn decode_sources(input: &Input, config: &Config) -> Vec<PathBuf> {
    match input {
        Input::Sequence(s) => {
            let mut v: Vec<PathBuf> = (0..count(s.frame_count(), config.decode.max_frames))
                .map(|i| s.frame_path(i))
                .collect();
            v.push(s.root.join(crate::io::folders::SEQUENCE_MANIFEST));
            v
        }
        Input::Images { files, .. } => files
            .iter()
            .take(count(files.len(), config.decode.max_frames))
            .cloned()
            .collect(),
        Input::Video(p) => vec![p.clone()],
    }
}

pub fn decode(ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError> {
    let long = ctx.config.decode.long_side;
    if let Input::Video(path) = ctx.input {
        return decode_video(ctx, path);
    }
    let (paths, fps, k_in, kind): (Vec<PathBuf>, f64, Option<Intrinsics>, &str) = match ctx.input {
        Input::Video(_) => unreachable!("handled above"),
        Input::Sequence(s) => (
            (0..count(s.frame_count(), ctx.config.decode.max_frames))
                .map(|i| s.frame_path(i))
                .collect(),
            s.manifest.fps,
            Some(s.intrinsics()),
            "sequence",
        ),
        Input::Images { files, .. } => (
            files
                .iter()
                .take(count(files.len(), ctx.config.decode.max_frames))
                .cloned()
                .collect(),
            ctx.config.decode.fps,
            None,
            "images",
        ),
    };
    let first = images::read_rgb(&paths[0])?;
    let (w0, h0) = (first.width, first.height);
    let (w, h) = working_size(w0, h0, long);
    let k = match k_in {
        Some(k) => k.scaled_to(w, h),
        None => Intrinsics::default_for(w, h),
    };
    let done = std::sync::atomic::AtomicUsize::new(0);
    paths.par_iter().enumerate().try_for_each(|(i, p)| -> Result<(), StageError> {
        ctx.progress.check()?;
        let img = images::read_rgb(p)?;
        if (img.width, img.height) != (w0, h0) {
            return Err(StageError::Input(format!("{}: is {}x{}, but the first frame ({}) is {w0}x{h0}; all frames must have one size", p.display(), img.width, img.height, paths[0].display())));
        }
        images::write_rgb_with(&ctx.dir.join("frames").join(frame_file(i, ctx.config.decode.frame_ext())), &resize_rgb(&img, w, h), ctx.config.decode.jpeg_quality)?;
        let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        ctx.progress.step(n as f64 / paths.len() as f64, "frames");
        Ok(())
    })?;
    let info = DecodeInfo {
        frames: paths.len(),
        fps,
        intrinsics: k,
        input_size: [w0, h0],
        source_kind: kind.into(),
    };
    crate::io::folders::write_json(&ctx.dir.join(DECODE_INFO), &info)?;
    Ok(serde_json::json!({ "frames": info.frames, "width": w, "height": h }))
}

fn decode_video(ctx: &Ctx<'_>, path: &Path) -> Result<serde_json::Value, StageError> {
    let long = ctx.config.decode.long_side;
    let (mut out_w, mut out_h) = (0, 0);
    let (info, frames) = crate::io::video::decode(
        path,
        ctx.config.decode.max_frames,
        |w, h| working_size(w, h, long),
        |i, img| {
            ctx.progress.check().map_err(|_| "cancelled".to_owned())?;
            (out_w, out_h) = (img.width, img.height);
            images::write_rgb_with(
                &ctx.dir
                    .join("frames")
                    .join(frame_file(i, ctx.config.decode.frame_ext())),
                &img,
                ctx.config.decode.jpeg_quality,
            )
            .map_err(|e| e.to_string())?;
            ctx.progress.step(0.5, &format!("frame {}", i + 1));
            Ok(())
        },
    )
    .map_err(|e| match e {
        crate::io::video::VideoError::Consumer(m) if m == "cancelled" => StageError::Cancelled,
        e => StageError::Input(e.to_string()),
    })?;
    let k = Intrinsics::default_for(out_w, out_h);
    let decode_info = DecodeInfo {
        frames,
        fps: info.fps,
        intrinsics: k,
        input_size: [info.width, info.height],
        source_kind: "video".into(),
    };
    crate::io::folders::write_json(&ctx.dir.join(DECODE_INFO), &decode_info)?;
    Ok(serde_json::json!({ "frames": frames, "width": out_w, "height": out_h, "fps": info.fps }))
}

/// Resolves `auto` and checks that the input can provide the priors asked for. Returns the label
/// written into every output: `simulated` or `imported` (from the sequence folder), or `models`
/// (computed from the frames: the shipped people models, the landmark body fit, and a depth model
/// when one is configured).
pub fn prior_label(input: &Input, source: PriorSource) -> Result<&'static str, StageError> {
    let has = input.priors_source();
    match (source, has.as_deref()) {
        (PriorSource::Models, _) | (PriorSource::Auto, None) => Ok(MODELS),
        (PriorSource::Simulated, Some("simulated")) | (PriorSource::Auto, Some("simulated")) => {
            Ok("simulated")
        }
        (PriorSource::Simulated, other) => Err(StageError::Input(format!(
            "{}: --priors simulated needs a synthetic sequence with simulated priors; this input has {}",
            input.path().display(),
            other.map_or("no priors".to_owned(), |o| format!("{o} priors"))
        ))),
        (PriorSource::Import, None) => Err(StageError::Input(format!(
            "{}: --priors import needs a sequence folder with priors/ (docs/FORMAT.md)",
            input.path().display()
        ))),
        (PriorSource::Import | PriorSource::Auto, Some(_)) => Ok("imported"),
    }
}

/// The label of priors computed from the frames.
pub const MODELS: &str = "models";

fn from_models(ctx: &Ctx<'_>) -> Result<bool, StageError> {
    Ok(prior_label(ctx.input, ctx.config.priors.source)? == MODELS)
}

/// Whether the `depth` stage wrote a depth map per frame (it writes none without a depth model).
pub fn has_depth_prior(root: &Path) -> bool {
    folders::depth_frame_path(&folders::prior_depth_dir(root), 0).is_file()
}

/// Whether the `calibrate` stage calibrated the depth (its map read back by
/// `calibrate::CalibratedDepth`).
pub fn has_calibrated_depth(root: &Path) -> bool {
    folders::calibration_path(root).is_file()
}

/// The calibrated depth, or an error saying the calibrate stage gave none.
fn calibrated_depth(ctx: &Ctx<'_>) -> Result<calibrate::CalibratedDepth, StageError> {
    calibrate::CalibratedDepth::open(ctx.root)?.ok_or_else(|| {
        StageError::Input(format!(
            "{}: missing: the calibrate stage has not calibrated the depth",
            folders::calibration_path(ctx.root).display()
        ))
    })
}

/// The prior files a stage imports, for its key.
pub fn prior_sources(input: &Input, stage: &str, frames: usize) -> Vec<PathBuf> {
    let Some(s) = input.sequence() else {
        return Vec::new();
    };
    match stage {
        "depth" => (0..frames)
            .map(|i| folders::depth_frame_path(&s.root.join("priors/depth"), i))
            .collect(),
        "people" => (0..frames)
            .map(|i| s.root.join("priors/masks").join(frame_file(i, "png")))
            .collect(),
        _ => {
            let dir = s.root.join("priors/bodies_cam");
            let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
                .map(|r| {
                    r.filter_map(|e| e.ok().map(|e| e.path()))
                        .filter(|p| p.extension().is_some_and(|e| e == "npz"))
                        .collect()
                })
                .unwrap_or_default();
            v.sort();
            v
        }
    }
}

fn sequence_of<'a>(ctx: &'a Ctx<'_>) -> Result<&'a crate::io::folders::Sequence, StageError> {
    ctx.input.sequence().ok_or_else(|| {
        StageError::Input("priors can only be imported from a sequence folder".into())
    })
}

/// Imports one prior file per decoded frame with `copy(sequence, frame, (w, h))`, in parallel.
fn import_frames(
    ctx: &Ctx<'_>,
    copy: impl Fn(&crate::io::folders::Sequence, usize, (u32, u32)) -> Result<(), StageError> + Sync,
) -> Result<&'static str, StageError> {
    let label = prior_label(ctx.input, ctx.config.priors.source)?;
    let seq = sequence_of(ctx)?;
    let info = read_decode_info(ctx.root)?;
    let size = (info.intrinsics.width, info.intrinsics.height);
    (0..info.frames)
        .into_par_iter()
        .try_for_each(|i| -> Result<(), StageError> {
            ctx.progress.check()?;
            copy(seq, i, size)
        })?;
    Ok(label)
}

pub fn depth(ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError> {
    if from_models(ctx)? {
        return depth_from_model(ctx);
    }
    if !ctx.config.priors.depth {
        return Ok(
            serde_json::json!({ "priors": "none", "reason": "priors.depth = false: the input's depth priors are not used (as without a depth network)" }),
        );
    }
    let label = import_frames(ctx, |seq, i, (w, h)| {
        Ok(images::write_depth(
            &ctx.dir
                .join("depth")
                .join(frame_file(i, folders::DEPTH_EXT)),
            &seq.prior_depth(i)?.resize_nearest(w, h),
        )?)
    })?;
    let kind = sequence_of(ctx)?
        .manifest
        .priors
        .as_ref()
        .map_or("metric-with-bias".to_owned(), |p| p.depth_kind.clone());
    Ok(serde_json::json!({ "priors": label, "depth_kind": kind }))
}

/// D^m from the configured depth network, frame by frame; without one (none ships with synchmr,
/// docs/MODELS.md) nothing is written and SLAM runs monocular with its scale from the people.
fn depth_from_model(ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError> {
    let p = &ctx.config.depth;
    if p.model.is_empty() {
        return Ok(serde_json::json!({ "priors": MODELS, "depth_kind": "none" }));
    }
    let model = crate::depth::DepthModel::load(Path::new(&p.model), p.output, p.preprocess)
        .map_err(|e| StageError::Input(e.to_string()))?;
    let info = read_decode_info(ctx.root)?;
    let mut valid = 0usize;
    for i in 0..info.frames {
        ctx.progress.check()?;
        let d = model
            .predict(&images::read_rgb(&folders::decoded_frame_path(
                ctx.root, i,
            ))?)
            .map_err(|e| StageError::Input(e.to_string()))?;
        valid += d.data.iter().filter(|v| v.is_finite()).count();
        images::write_depth(
            &ctx.dir
                .join("depth")
                .join(frame_file(i, folders::DEPTH_EXT)),
            &d,
        )?;
        ctx.progress.step(
            (i + 1) as f64 / info.frames as f64,
            &format!("frame {}", i + 1),
        );
    }
    let pixels = info.frames * (info.intrinsics.width * info.intrinsics.height) as usize;
    Ok(
        serde_json::json!({ "priors": MODELS, "depth_kind": p.output.name(), "model": p.model, "preprocess": p.preprocess, "valid_fraction": valid as f64 / pixels.max(1) as f64 }),
    )
}

pub fn people(ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError> {
    if from_models(ctx)? {
        return people_from_frames(ctx);
    }
    let label = import_frames(ctx, |seq, i, (w, h)| {
        Ok(images::write_instance_mask(
            &ctx.dir.join("masks").join(frame_file(i, "png")),
            &InstanceMask(seq.prior_masks(i)?.0.resize_nearest(w, h)),
        )?)
    })?;
    Ok(serde_json::json!({ "priors": label }))
}

pub fn bodies(ctx: &Ctx<'_>, model: &BodyModel) -> Result<serde_json::Value, StageError> {
    if from_models(ctx)? {
        return bodies_from_landmarks(ctx, model);
    }
    let label = prior_label(ctx.input, ctx.config.priors.source)?;
    sequence_of(ctx)?;
    let info = read_decode_info(ctx.root)?;
    let mut read = Vec::new();
    for (n, path) in prior_sources(ctx.input, "bodies", info.frames)
        .iter()
        .enumerate()
    {
        ctx.progress.check()?;
        let mut t = read_track(path, n as u32)?;
        // Keep the frames that were decoded.
        t.retain_frames(|f| f < info.frames);
        read.push(t);
    }
    let (tracks, edits) = apply_edits(ctx, read)?;
    for t in &tracks {
        write_track(
            &ctx.dir
                .join("bodies")
                .join(format!("person_{:02}.npz", t.id)),
            t,
        )?;
    }
    Ok(serde_json::json!({ "priors": label, "tracks": tracks.len(), "edits": edits }))
}

/// People from the frames with the shipped models: everyone in each frame (MoveNet MultiPose, or
/// BlazePose's detector in rounds; BlazePose landmarks and masks in each person's region),
/// associated into tracks (`people::track`), tracklets of one person joined. Where two people's
/// masks overlap, the nearer one owns the pixels: the one whose mask reaches lower in the frame
/// (people stand on a common floor, and the nearer one's feet are lower in the image). Writes
/// `masks/` (instance ids = track id + 1) and `landmarks/person_NN.npz` for the confirmed tracks.
fn people_from_frames(ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError> {
    use crate::core::landmarks::LandmarkFrame;
    use crate::people::track::{Observation, Tracker};
    use crate::people::{PeopleFinder, observation, person_look};
    let info = read_decode_info(ctx.root)?;
    let p = &ctx.config.people;
    let onnx = |e: crate::onnx::OnnxError| StageError::Input(e.to_string());
    let finder = PeopleFinder::new(p).map_err(onnx)?;
    let mut tracker = Tracker::new(p.tracker(info.fps));
    let mut tracks: std::collections::BTreeMap<u32, Vec<LandmarkFrame>> = Default::default();
    let mut looks: std::collections::BTreeMap<u32, Vec<[f64; 6]>> = Default::default();
    let (mut found, mut frames_with_people, mut retracked) = (0usize, 0usize, 0usize);
    // Each track's region for the next frame, from the landmarks of the frame just done.
    let mut next_roi: std::collections::BTreeMap<u32, crate::people::mediapipe::Roi> =
        Default::default();
    for i in 0..info.frames {
        ctx.progress.check()?;
        let img = images::read_rgb(&folders::decoded_frame_path(ctx.root, i))?;
        let mut people = finder.find(&img).map_err(onnx)?;
        let mut seen: Vec<(crate::people::track::Look, u32)> =
            people.iter().map(|q| person_look(&img, q)).collect();
        let obs: Vec<Observation> = people
            .iter()
            .zip(&seen)
            .map(|(q, (look, _))| observation(q, *look))
            .collect();
        let mut ids = tracker.update(&obs);
        // People the detector missed in this frame but seen in the last one: looked for where their
        // landmarks put them (MediaPipe's own pose tracking), and kept if they look like themselves.
        for id in tracker.just_missed() {
            let Some(roi) = next_roi.get(&id) else {
                continue;
            };
            let kept: Vec<_> = people
                .iter()
                .zip(&ids)
                .filter(|(_, i)| i.is_some())
                .map(|(q, _)| &q.landmarks)
                .collect();
            let Some(person) = finder.person_in(&img, *roi, &kept).map_err(onnx)? else {
                continue;
            };
            let look = person_look(&img, &person);
            if tracker.continue_track(id, &observation(&person, look.0)) {
                people.push(person);
                seen.push(look);
                ids.push(Some(id));
                retracked += 1;
            }
        }
        next_roi = people
            .iter()
            .zip(&ids)
            .filter_map(|(q, i)| i.map(|i| (i, q.landmarks.next_roi())))
            .collect();
        // Nearest first (lowest mask bottom in the image): it keeps the pixels it overlaps.
        let mut order: Vec<usize> = (0..people.len()).filter(|&k| ids[k].is_some()).collect();
        order.sort_by_key(|&k| std::cmp::Reverse(seen[k].1));
        let mut mask = Grid::new(img.width, img.height, 0u16);
        for &k in &order {
            let Some(id) = ids[k] else { continue };
            let Ok(value) = u16::try_from(id + 1) else {
                continue;
            };
            for (px, on) in mask.data.iter_mut().zip(&people[k].mask.data) {
                if *on && *px == 0 {
                    *px = value;
                }
            }
            looks.entry(id).or_default().push(seen[k].0);
            tracks
                .entry(id)
                .or_default()
                .push(people[k].landmarks.to_frame(i));
        }
        found += order.len();
        frames_with_people += usize::from(!order.is_empty());
        images::write_instance_mask(
            &ctx.dir.join("masks").join(frame_file(i, "png")),
            &InstanceMask(mask),
        )?;
        ctx.progress.step(
            (i + 1) as f64 / info.frames as f64,
            &format!("frame {}: {} people", i + 1, order.len()),
        );
    }
    // Tracks never confirmed were spurious detections: no landmarks, so no body.
    let unconfirmed = tracks.len();
    tracks.retain(|id, _| tracker.confirmed().contains(id));
    let unconfirmed = unconfirmed - tracks.len();
    let joined = stitch_tracks(ctx, &mut tracks, &looks, info.frames, info.fps)?;
    let dir = ctx.dir.join("landmarks");
    std::fs::create_dir_all(&dir).map_err(|source| StageError::Io {
        path: dir.clone(),
        source,
    })?;
    for (id, frames) in &tracks {
        crate::io::landmarks::write_landmarks(
            &dir.join(format!("person_{id:02}.npz")),
            *id,
            frames,
        )?;
    }
    Ok(serde_json::json!({
        "priors": MODELS, "detector": p.detector, "detections": found, "frames_with_people": frames_with_people,
        "unconfirmed_tracks": unconfirmed, "tracklets_joined": joined, "found_by_tracking": retracked,
        "tracks": tracks.iter().map(|(id, f)| serde_json::json!({
            "id": id, "frames": f.len(), "coverage": f.len() as f64 / info.frames.max(1) as f64,
        })).collect::<Vec<_>>(),
    }))
}

/// Joins the tracklets of one person (`people::track::stitch`): their landmarks become one track
/// and the masks of the frames they cover are rewritten with the joined id. Returns how many
/// tracklets were joined to an earlier one.
fn stitch_tracks(
    ctx: &Ctx<'_>,
    tracks: &mut std::collections::BTreeMap<u32, Vec<crate::core::landmarks::LandmarkFrame>>,
    looks: &std::collections::BTreeMap<u32, Vec<[f64; 6]>>,
    frames: usize,
    fps: f64,
) -> Result<usize, StageError> {
    use crate::people::track::{Ends, stitch};
    let at = |f: &crate::core::landmarks::LandmarkFrame| {
        crate::people::hmr::crop_box(f, 0.5).unwrap_or((glam::DVec2::ZERO, 0.0))
    };
    // A tracklet's look at an end: the mean over its 5 frames there.
    let look = |v: &[[f64; 6]]| -> [f64; 6] {
        std::array::from_fn(|k| v.iter().map(|l| l[k]).sum::<f64>() / v.len().max(1) as f64)
    };
    let ends: Vec<Ends> = tracks
        .iter()
        .filter_map(|(id, fs)| {
            let l = looks.get(id)?;
            let n = l.len().min(5);
            Some(Ends {
                id: *id,
                first: fs.first()?.frame,
                last: fs.last()?.frame,
                first_at: at(fs.first()?),
                last_at: at(fs.last()?),
                first_look: look(&l[..n]),
                last_look: look(&l[l.len() - n..]),
            })
        })
        .filter(|e| e.first_at.1 > 0.0 && e.last_at.1 > 0.0)
        .collect();
    // Across as long a gap as the tracker waits for a lost person (`people.lost_seconds`).
    let joined = stitch(&ends, ctx.config.people.tracker(fps).max_lost_frames);
    let mut touched = std::collections::BTreeSet::new();
    for (from, to) in &joined {
        if let Some(mut moved) = tracks.remove(from) {
            touched.extend(moved.iter().map(|f| f.frame));
            let target = tracks.entry(*to).or_default();
            target.append(&mut moved);
            target.sort_by_key(|f| f.frame);
        }
    }
    let masks = ctx.dir.join("masks");
    for f in touched.into_iter().filter(|f| *f < frames) {
        let path = masks.join(frame_file(f, "png"));
        let mut m = images::read_instance_mask(&path)?;
        for v in m.0.data.iter_mut().filter(|v| **v > 0) {
            if let Some(to) = joined.get(&(u32::from(*v) - 1)) {
                *v = u16::try_from(to + 1).unwrap_or(*v);
            }
        }
        images::write_instance_mask(&path, &m)?;
    }
    Ok(joined.len())
}

/// Tracks seen in fewer frames than this get no body (a spurious detection, or too little to fit).
const MIN_TRACK_FRAMES: usize = 5;

/// Camera-frame bodies for the `people` stage's landmark tracks: fitted to the landmarks
/// (`people::fit`) or regressed from crops around them (`people::hmr`).
fn bodies_from_landmarks(
    ctx: &Ctx<'_>,
    model: &BodyModel,
) -> Result<serde_json::Value, StageError> {
    use crate::people::fit::{FitParams, fit_track};
    let info = read_decode_info(ctx.root)?;
    let dir = ctx.stage("people").join("landmarks");
    let tracks: Vec<(u32, Vec<crate::core::landmarks::LandmarkFrame>)> = npz_files_in(&dir)?
        .iter()
        .enumerate()
        .map(|(n, p)| crate::io::landmarks::read_landmarks(p, n as u32))
        .collect::<Result<_, _>>()?;
    let long: Vec<_> = tracks
        .iter()
        .filter(|(_, frames)| frames.len() >= MIN_TRACK_FRAMES)
        .collect();
    let fitted: Vec<_> = match ctx.config.bodies.backend {
        crate::people::BodiesBackend::LandmarkFit => long
            .par_iter()
            .map(|(id, frames)| {
                ctx.progress.check()?;
                Ok(fit_track(
                    model,
                    &info.intrinsics,
                    *id,
                    frames,
                    &FitParams::default(),
                ))
            })
            .collect::<Result<_, StageError>>()?,
        crate::people::BodiesBackend::Hmr => {
            let hmr = crate::people::hmr::Regressor::load(Path::new(&ctx.config.bodies.hmr_model))
                .map_err(|e| StageError::Input(e.to_string()))?;
            let image_of = |f: usize| {
                images::read_rgb(&folders::decoded_frame_path(ctx.root, f))
                    .map_err(|e| e.to_string())
            };
            let mut out = Vec::new();
            for (n, (id, frames)) in long.iter().enumerate() {
                ctx.progress.check()?;
                let t = hmr
                    .track(*id, frames, &image_of, &info.intrinsics)
                    .map_err(StageError::Input)?;
                let report = crate::people::fit::FitReport {
                    frames_fitted: t.len(),
                    frames_skipped: frames.len() - t.len(),
                    median_reprojection_px: f64::NAN,
                    betas: t
                        .params
                        .first()
                        .map_or([0.0; crate::core::sequence::NUM_BETAS], |p| p.betas),
                };
                out.push((t, report));
                ctx.progress
                    .step((n + 1) as f64 / long.len() as f64, "regressing bodies");
            }
            out
        }
    };
    let bodies_dir = ctx.dir.join("bodies");
    std::fs::create_dir_all(&bodies_dir).map_err(|source| StageError::Io {
        path: bodies_dir.clone(),
        source,
    })?;
    let mut summary = Vec::new();
    for (track, report) in &fitted {
        if track.is_empty() {
            continue;
        }
        summary.push(serde_json::json!({
            "id": track.id, "frames": report.frames_fitted, "skipped": report.frames_skipped,
            "median_reprojection_px": report.median_reprojection_px, "height_m": model.stature(&report.betas),
        }));
    }
    let (edited, edits) = apply_edits(
        ctx,
        fitted
            .into_iter()
            .map(|(t, _)| t)
            .filter(|t| !t.is_empty())
            .collect(),
    )?;
    for track in &edited {
        write_track(
            &bodies_dir.join(format!("person_{:02}.npz", track.id)),
            track,
        )?;
    }
    Ok(
        serde_json::json!({ "priors": MODELS, "backend": ctx.config.bodies.backend, "tracks": edited.len(), "fits": summary, "short_tracks_dropped": tracks.len() - summary.len(), "edits": edits }),
    )
}

pub const EDITS_FILE: &str = "edits.json";

/// The user's track edits (`[edits]`), applied to the bodies stage's tracks; what they did is
/// written to `edits.json` beside them (absent without edits) for the stages that pair masks
/// with bodies.
fn apply_edits(
    ctx: &Ctx<'_>,
    tracks: Vec<crate::core::BodyTrack>,
) -> Result<(Vec<crate::core::BodyTrack>, serde_json::Value), StageError> {
    let edits = &ctx.config.edits;
    if edits.is_empty() {
        return Ok((tracks, serde_json::Value::Null));
    }
    let (tracks, report) = edits.apply(tracks).map_err(StageError::Input)?;
    crate::io::folders::write_json(&ctx.dir.join(EDITS_FILE), &report)?;
    let summary = serde_json::json!({ "new_ids": report.new_ids, "id_changes": report.id_changes.len(), "rows_dropped_bad_frames": report.rows_dropped_bad_frames });
    Ok((tracks, summary))
}

/// What the track edits did (`stages/bodies/edits.json`), if there were any.
pub fn read_edit_report(
    root: &Path,
) -> Result<Option<crate::people::edits::EditReport>, StageError> {
    let path = folders::stage_dir(root, "bodies").join(EDITS_FILE);
    match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| StageError::Input(format!("{}: {e}", path.display()))),
        Err(_) => Ok(None),
    }
}

/// Reads the camera-frame tracks the `bodies` stage wrote.
pub fn read_bodies(root: &Path) -> Result<Vec<crate::core::BodyTrack>, StageError> {
    read_tracks_in(&folders::camera_bodies_dir(root))
}

/// The `.npz` files of a folder, sorted by name.
fn npz_files_in(dir: &Path) -> Result<Vec<PathBuf>, StageError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|source| StageError::Io {
            path: dir.into(),
            source,
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "npz"))
        .collect();
    files.sort();
    Ok(files)
}

/// The `.npz` tracks of a stage's folder, in file-name order (ids default to that order).
pub fn read_tracks_in(dir: &Path) -> Result<Vec<crate::core::BodyTrack>, StageError> {
    npz_files_in(dir)?
        .iter()
        .enumerate()
        .map(|(n, p)| Ok(read_track(p, n as u32)?))
        .collect()
}

/// The kind of depth prior the depth stage wrote (`depth_kind` of its record), "" if unknown.
fn prior_depth_kind(ctx: &Ctx<'_>) -> String {
    std::fs::read(ctx.stage("depth").join(super::cache::RECORD))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .and_then(|v| v["summary"]["depth_kind"].as_str().map(str::to_owned))
        .unwrap_or_default()
}

pub fn calibrate(ctx: &Ctx<'_>, model: &BodyModel) -> Result<serde_json::Value, StageError> {
    if !has_depth_prior(ctx.root) {
        return Ok(
            serde_json::json!({ "mode": "none", "reason": "no depth prior (no depth model is configured): SLAM runs monocular and takes its scale from the people" }),
        );
    }
    let info = read_decode_info(ctx.root)?;
    // S_nt pairs track n with mask value n + 1: rename the masks as the edits renamed the tracks.
    let report = read_edit_report(ctx.root)?;
    let prior_dir = folders::prior_depth_dir(ctx.root);
    let load = |f: usize| -> Result<(DepthMap, InstanceMask), calibrate::ObserveError> {
        let depth = images::read_depth(&folders::depth_frame_path(&prior_dir, f))?;
        let mut mask = images::read_instance_mask(&folders::mask_path(ctx.root, f))?;
        if let Some(report) = &report {
            for v in mask.0.data.iter_mut().filter(|v| **v > 0) {
                *v = (report.rename(u32::from(*v) - 1, f) + 1).min(u32::from(u16::MAX)) as u16;
            }
        }
        Ok((depth, mask))
    };
    let bodies = read_bodies(ctx.root)?;
    let obs = calibrate::observe_frames(
        &info.intrinsics,
        &calibrate::Frames {
            count: info.frames,
            load: &load,
        },
        &bodies,
        model,
        &[],
        ctx.config.calibrate.edge_reject,
        ctx.progress,
    )
    .map_err(|e| match e {
        calibrate::ObserveError::Cancelled => StageError::Cancelled,
        e => StageError::Calibrate(e.into()),
    })?;
    ctx.progress.check()?;
    // Disparity space for an inverse-relative prior (what the depth stage said it wrote).
    let mut params = ctx.config.calibrate.clone();
    params.space = params.space.for_prior(&prior_depth_kind(ctx));
    let cal =
        calibrate::calibrate(&obs, info.frames, &params, ctx.progress).map_err(|e| match e {
            CalibrateError::Cancelled => StageError::Cancelled,
            e => e.into(),
        })?;
    // The map alone: calibrated depth is read back through it (`calibrate::CalibratedDepth`).
    folders::write_json(&ctx.dir.join("calibration.json"), &cal)?;
    Ok(serde_json::json!({
        "scale": cal.scale, "offset_m": cal.offset_m, "mode": cal.mode, "space": cal.space, "observations": cal.observations.len(),
        "outliers": cal.observations.iter().filter(|o| o.outlier).count(),
        "e_before": cal.energies_before.total, "e_after": cal.energies_after.total, "iterations": cal.iterations,
    }))
}

/// A frame whose trusted share of the static grid is below this is listed as low confidence
/// (slam.json, the app's timeline): its pose rests on less than a third of the view.
const LOW_CONFIDENCE: f64 = 0.3;

/// §3.2.3: camera poses (and keyframe depths) from the frames, the people's masks and the depth
/// the mode asks for; without a depth, the scale is fitted to the people (`slam::scale`). Writes
/// `cameras.tum`, `slam.json` and `keyframes.npz`.
pub fn slam(ctx: &Ctx<'_>, model: &BodyModel) -> Result<serde_json::Value, StageError> {
    use crate::slam::{self, DepthInput, FrameInput, SlamError};
    let info = read_decode_info(ctx.root)?;
    let requested = ctx.config.slam.mode;
    // Without a depth prior the depth modes fall back to their monocular counterpart.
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
    let params = &slam::SlamParams {
        mode: if available { requested } else { fallback },
        ..ctx.config.slam.clone()
    };
    let prior_dir = folders::prior_depth_dir(ctx.root);
    let calibrated = match params.mode.depth() {
        DepthInput::Calibrated => Some(calibrated_depth(ctx)?),
        _ => None,
    };
    let load = |i: usize| -> Result<FrameInput, String> {
        let rgb = images::read_rgb(&folders::decoded_frame_path(ctx.root, i))
            .map_err(|e| e.to_string())?;
        let people = if params.mode.uses_masks() {
            Some(
                images::read_instance_mask(&folders::mask_path(ctx.root, i))
                    .map_err(|e| e.to_string())?
                    .union(),
            )
        } else {
            None
        };
        let depth = match (params.mode.depth(), &calibrated) {
            (DepthInput::None, _) => None,
            (DepthInput::Calibrated, Some(c)) => Some(c.frame(i).map_err(|e| e.to_string())?),
            _ => Some(
                images::read_depth(&folders::depth_frame_path(&prior_dir, i))
                    .map_err(|e| e.to_string())?,
            ),
        }
        .map(|d| d.resize_nearest(rgb.width, rgb.height));
        Ok(FrameInput { rgb, people, depth })
    };
    let learned = match params.flow {
        slam::FlowBackend::Onnx => Some(
            slam::learned_flow::OnnxFlow::load(Path::new(&params.flow_model))
                .map_err(|e| StageError::Input(e.to_string()))?,
        ),
        slam::FlowBackend::LucasKanade => None,
    };
    let lk = slam::flow::LucasKanade::default();
    let flow: &dyn slam::flow::Correspondence = match &learned {
        Some(f) => f,
        None => &lk,
    };
    let result = slam::run_with(
        &info.intrinsics,
        info.frames,
        &load,
        params,
        flow,
        ctx.progress,
    );
    if let Some(e) = learned.as_ref().and_then(|f| f.take_error()) {
        return Err(StageError::Input(e.to_string()));
    }
    let mut r = result.map_err(|e| match e {
        SlamError::Cancelled(_) => StageError::Cancelled,
        SlamError::Input(m) => StageError::Input(m),
    })?;
    // Monocular: metric scale from the people's smooth motion, when they give one.
    let mut scale_from_people = None;
    if !r.metric && !r.translation_held {
        let tracks = read_bodies(ctx.root)?;
        if let Some(s) = slam::scale::scale_from_people(&r.world_from_cam, &tracks, model) {
            for g in r.world_from_cam.iter_mut() {
                g.translation *= s;
            }
            for d in r.keyframe_inv_depth.iter_mut().flatten() {
                *d /= s;
            }
            scale_from_people = Some(s);
        }
    }
    let traj = crate::io::tum::Trajectory {
        timestamps: (0..info.frames).map(|i| i as f64 / info.fps).collect(),
        world_from_cam: r.world_from_cam.clone(),
    };
    crate::io::tum::write_tum(&ctx.dir.join(folders::CAMERAS_FILE), &traj)?;
    slam::write_keyframes(&ctx.dir.join(slam::KEYFRAMES_FILE), &r, params.grid_stride)?;
    let mean_conf = r.confidence.iter().sum::<f64>() / r.confidence.len().max(1) as f64;
    let low: Vec<usize> = r
        .confidence
        .iter()
        .enumerate()
        .filter(|(_, c)| **c < LOW_CONFIDENCE)
        .map(|(i, _)| i)
        .collect();
    crate::io::folders::write_json(
        &ctx.dir.join("slam.json"),
        &serde_json::json!({ "mode": params.mode, "requested_mode": requested, "metric": r.metric, "scale_from_people": scale_from_people, "keyframes": r.keyframes, "edges": r.edges, "confidence": r.confidence, "low_confidence_frames": low, "depth_field": r.depth_field, "depth_field_range_pct": r.depth_field_range_pct, "motion": r.motion, "translation_held": r.translation_held }),
    )?;
    Ok(serde_json::json!({
        "mode": params.mode, "requested_mode": requested, "metric": r.metric, "scale_from_people": scale_from_people, "keyframes": r.keyframes.len(), "edges": r.edges,
        "path_length_m": traj.path_length_m(), "mean_confidence": mean_conf, "low_confidence_frames": low.len(), "depth_field_range_pct": r.depth_field_range_pct,
        "motion": r.motion.sequence, "translation_held": r.translation_held,
    }))
}

/// §3.3.1: the camera-frame tracks into the SLAM world, gaps filled. Writes `bodies/person_NN.npz`
/// (GVHMR-style keys, world frame) and `joints/person_NN.npz` (`joints_world (N, 24, 3)`,
/// `frame_ids`), and `world.json`: the floor from the people's foot contacts and the
/// gravity-aligned world it defines (src/humans/floor.rs, src/core/world.rs).
pub fn place(ctx: &Ctx<'_>, model: &BodyModel) -> Result<serde_json::Value, StageError> {
    use crate::humans::place::place_track;
    let info = read_decode_info(ctx.root)?;
    let traj = crate::io::tum::read_tum(&folders::slam_cameras_path(ctx.root))?;
    if traj.len() != info.frames {
        return Err(StageError::Input(format!(
            "{}: {} poses for {} frames",
            folders::slam_cameras_path(ctx.root).display(),
            traj.len(),
            info.frames
        )));
    }
    let tracks = read_bodies(ctx.root)?;
    create_body_dirs(&ctx.dir)?;
    let mut filled = 0;
    let mut summary = Vec::new();
    let mut placed = Vec::new();
    for t in &tracks {
        ctx.progress.check()?;
        let w = place_track(model, t, &traj.world_from_cam, &ctx.config.place);
        filled += w.interpolated.iter().filter(|i| **i).count();
        write_world_track(&ctx.dir, model, &w)?;
        summary.push(serde_json::json!({ "id": w.id, "frames": w.len(), "interpolated": w.interpolated.iter().filter(|i| **i).count() }));
        placed.push(w);
    }
    ctx.progress.check()?;
    let world = world_of(model, &placed, &traj, &ctx.config.place, info.fps);
    crate::io::folders::write_json(&ctx.dir.join(folders::WORLD_FILE), &world)
        .map_err(|e| StageError::Input(e.to_string()))?;
    Ok(serde_json::json!({
        "tracks": summary, "interpolated_frames": filled,
        "world": world.frame, "floor": world.note,
        "camera_height_m": world.floor.as_ref().map(|f| f.camera_height_m),
        "people_stature_m": world.floor.as_ref().and_then(|f| f.people_stature_m),
    }))
}

/// The place stage's `world.json`, if it wrote one.
fn read_world(ctx: &Ctx<'_>) -> Result<Option<crate::core::world::WorldFile>, StageError> {
    folders::read_world(ctx.root).map_err(|e| StageError::Input(e.to_string()))
}

/// The gravity-aligned world of the placed tracks' floor, or the SLAM world with the reason.
fn world_of(
    model: &BodyModel,
    placed: &[crate::core::BodyTrack],
    traj: &crate::io::tum::Trajectory,
    params: &crate::humans::place::PlaceParams,
    fps: f64,
) -> crate::core::world::WorldFile {
    use crate::core::world::WorldFile;
    use crate::humans::floor::{FloorSource, describe, find_floor};
    if params.floor == FloorSource::None {
        return WorldFile::slam(
            "place.floor = \"none\": the SLAM world (the first camera's frame) is kept",
        );
    }
    let cam0 = traj.world_from_cam.first().copied().unwrap_or_default();
    match find_floor(model, placed, &cam0, &params.floor_fit(fps)) {
        Ok(floor) => {
            let note = describe(&floor);
            WorldFile::gravity(floor, &cam0, note)
        }
        Err(why) => WorldFile::slam(format!(
            "{why}; the SLAM world (the first camera's frame) is kept"
        )),
    }
}

/// The scene's cloud: each keyframe's calibrated depth brought to the BA's depths by a smooth ratio
/// field (`scene::rescale_to_ba`: the BA gives the scale and the low frequencies, D^m the detail),
/// lifted with the SLAM poses, kept where a neighbouring keyframe agrees, voxel-averaged. Writes
/// `cloud.ply` (x y z, rgb, human flag, confidence; static points first, people's with confidence
/// 0: they are not checked). Where depth was not observable (a monocular camera that does not
/// translate) the static points are the people's floor instead, flagged `assumed`
/// (src/scene/floor.rs); otherwise the measured cloud is checked against that floor.
pub fn scene(ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError> {
    use crate::io::ply::{PlyCloud, write_ply};
    use crate::scene::{OwnedView, consistent_cloud_with};
    let info = read_decode_info(ctx.root)?;
    let slam_dir = ctx.stage("slam");
    let traj = crate::io::tum::read_tum(&slam_dir.join(folders::CAMERAS_FILE))?;
    let kfs = crate::slam::read_keyframes(
        &slam_dir.join(crate::slam::KEYFRAMES_FILE),
        info.frames.min(traj.len()),
    )?;
    let (frames, inv, stride) = (&kfs.frames, &kfs.inv_depth, kfs.stride);
    let (gh, gw) = (inv.shape()[1], inv.shape()[2]);
    let ratios_used = std::sync::Mutex::new(Vec::new());
    let calibrated_depth = calibrate::CalibratedDepth::open(ctx.root)?;
    let calibrated = calibrated_depth.is_some();
    let load = |k: usize| -> Result<OwnedView, StageError> {
        ctx.progress.check()?;
        let f = frames[k];
        // Without calibrated depth the cloud is the BA's depths, upsampled (ratio to a depth of 1);
        // a keyframe with none (a monocular camera held in place: depth was not observable) gives
        // no points rather than a sheet at the ratio's fallback.
        let mut depth = match &calibrated_depth {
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
    let mut ratios_used = ratios_used
        .into_inner()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    ctx.progress.check()?;
    let (ns, nh) = (cloud.static_points.len(), cloud.human_points.len());
    let mut sorted = cloud.static_points.confidence.clone();
    sorted.sort_by(f32::total_cmp);
    let confidence_median = sorted.get(sorted.len() / 2).copied();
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
    // The people's floor: the scene where depth was not observable, else checked against the
    // measured cloud's points near it.
    let world = read_world(ctx)?;
    let floor = world.as_ref().and_then(|w| w.floor.as_ref());
    let observed = calibrated || inv.iter().any(|d| *d > 0.0);
    let mut assumed_points = 0;
    let mut floor_check = serde_json::Value::Null;
    if let (Some(f), false) = (floor, observed) {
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
            f.normal(),
            f.height_in_slam,
            &ctx.config.scene,
        );
        assumed_points = assumed.points_in_world.len();
        // Static points first: the assumed floor joins them before the people's points.
        let at = ns;
        out.points.splice(at..at, assumed.points_in_world);
        out.rgb.splice(at..at, assumed.rgb);
        if let Some(h) = out.human.as_mut() {
            h.splice(at..at, std::iter::repeat_n(0u8, assumed_points));
        }
        if let Some(c) = out.confidence.as_mut() {
            c.splice(at..at, assumed.confidence);
        }
        let mut flags = vec![0u8; out.points.len()];
        flags[at..at + assumed_points].fill(1);
        out.assumed = Some(flags);
    } else if let Some(f) = floor {
        let measured = &out.points[..ns];
        floor_check = match crate::scene::floor::cloud_against_floor(
            measured,
            f.normal(),
            f.height_in_slam,
            ctx.config.place.floor_inlier_m,
        ) {
            Some((share, median)) => serde_json::json!({
                "kept": "the people's floor: the bodies stand on it and it defines the world (world.json)",
                "cloud_share_on_floor": share, "cloud_median_height_near_floor_m": median,
                "agrees": median.abs() <= ctx.config.place.floor_inlier_m,
            }),
            None => serde_json::json!({
                "kept": "the people's floor: the measured cloud has no points within 0.3 m of it",
            }),
        };
    }
    write_ply(
        &ctx.dir.join("cloud.ply"),
        &out,
        "synchmr scene: static points (human 0) then people (human 1), world frame of the SLAM",
    )
    .map_err(|e| StageError::Input(e.to_string()))?;
    ratios_used.sort_by(f64::total_cmp);
    Ok(serde_json::json!({
        "keyframes": frames.len(), "static_points": ns, "human_points": nh,
        "consistent_fraction": cloud.kept as f64 / cloud.lifted.max(1) as f64,
        "confidence_median": confidence_median,
        "depth": if calibrated { "calibrated, brought to the BA" } else if observed { "the BA's, upsampled (no calibrated depth)" } else if assumed_points > 0 { "none: the camera does not translate and no depth network measured it (slam.json's motion); the scene is the people's floor, assumed geometry (`assumed` points)" } else { "none: the camera does not translate and no depth network measured it (slam.json's motion)" },
        "assumed_points": assumed_points, "floor_check": floor_check,
        "depth_to_slam_scale_median": if calibrated { ratios_used.get(ratios_used.len() / 2).copied() } else { None },
    }))
}

/// The (possibly empty: a video with nobody in it) `bodies/` and `joints/` of a stage that writes
/// world-frame tracks.
fn create_body_dirs(dir: &Path) -> Result<(), StageError> {
    for sub in ["bodies", "joints"] {
        let d = dir.join(sub);
        std::fs::create_dir_all(&d).map_err(|source| StageError::Io {
            path: d.clone(),
            source,
        })?;
    }
    Ok(())
}

/// A world-frame track and its joints: `bodies/person_NN.npz`, `joints/person_NN.npz`.
fn write_world_track(
    dir: &Path,
    model: &BodyModel,
    w: &crate::core::BodyTrack,
) -> Result<(), StageError> {
    write_track(
        &dir.join("bodies").join(format!("person_{:02}.npz", w.id)),
        w,
    )?;
    let joints: Vec<f64> = w
        .params
        .iter()
        .flat_map(|p| {
            model.joints(p)[..24]
                .iter()
                .flat_map(|j| j.to_array())
                .collect::<Vec<f64>>()
        })
        .collect();
    let mut npz = crate::io::npz::NpzOut::new();
    npz.add("joints_world", &[w.len(), 24, 3], joints);
    npz.add(
        "frame_ids",
        &[w.len()],
        w.frame_ids.iter().map(|&f| f as i64).collect::<Vec<i64>>(),
    );
    npz.write(&dir.join("joints").join(format!("person_{:02}.npz", w.id)))?;
    Ok(())
}

/// §3.3.2: the placed tracks refined by the configured backend — `optimize` (src/humans/refine.rs:
/// temporal terms, feet on the static cloud, no penetration, pose prior) or `onnx` (the learned
/// denoiser, src/humans/denoise.rs) — or kept (`none`). Writes the same files as `place`; the
/// summary has each track's mean deepest penetration into the static cloud before and after.
pub fn refine(ctx: &Ctx<'_>, model: &BodyModel) -> Result<serde_json::Value, StageError> {
    use crate::humans::contact::{Support, up_from_bodies};
    use crate::humans::refine::{
        RefineBackend, SceneConstraint, joints_beyond_range, refine_track, track_penetration,
    };
    let params = &ctx.config.refine;
    let traj = crate::io::tum::read_tum(&folders::slam_cameras_path(ctx.root))?;
    let placed_tracks = read_tracks_in(&ctx.stage("place").join("bodies"))?;
    create_body_dirs(&ctx.dir)?;
    let cloud_path = ctx.stage("scene").join("cloud.ply");
    let cloud =
        crate::io::ply::read_ply(&cloud_path).map_err(|e| StageError::Input(e.to_string()))?;
    let is_static = |i: usize| cloud.human.as_ref().is_none_or(|h| h.get(i) == Some(&0));
    let static_count = (0..cloud.points.len()).filter(|i| is_static(*i)).count();
    let static_points = cloud
        .points
        .iter()
        .enumerate()
        .filter(|(i, _)| is_static(*i))
        .map(|(_, p)| p.as_dvec3());
    // The floor's normal where the people gave one (world.json), else their mean upright.
    let up = read_world(ctx)?
        .and_then(|w| w.floor)
        .map(|f| f.normal())
        .or_else(|| up_from_bodies(model, &placed_tracks))
        .unwrap_or(glam::DVec3::NEG_Y);
    let scene = SceneConstraint::new(model, Support::new(static_points, up, 0.05));
    let denoiser = match params.backend {
        RefineBackend::Onnx => Some(
            crate::onnx::Model::load(
                Path::new(&params.onnx_model),
                crate::humans::denoise::DENOISER,
            )
            .map_err(|e| StageError::Input(e.to_string()))?,
        ),
        _ => None,
    };
    let mean = |v: &[f64]| 1000.0 * v.iter().sum::<f64>() / v.len().max(1) as f64;
    let k = read_decode_info(ctx.root)?.intrinsics;
    // Each frame's scene points for the denoiser, lifted once for all the tracks that see it.
    let mut points: std::collections::HashMap<usize, Vec<[f32; 7]>> =
        std::collections::HashMap::new();
    let mut moved = Vec::new();
    for (n, placed) in placed_tracks.iter().enumerate() {
        ctx.progress.check()?;
        let (refined, contact_rows) = match &denoiser {
            Some(m) => {
                let l = crate::humans::denoise::scene_points_per_frame(m, params.onnx_scene_points);
                let calibrated = calibrated_depth(ctx)?;
                for &f in &placed.frame_ids {
                    if let std::collections::hash_map::Entry::Vacant(e) = points.entry(f) {
                        e.insert(frame_scene_points(ctx, &calibrated, &k, &traj, f, l)?);
                    }
                }
                let t = crate::humans::denoise::denoise_track(m, placed, l, &|f| {
                    points.get(&f).cloned().unwrap_or_default()
                })
                .map_err(|e| StageError::Input(e.to_string()))?;
                (t, 0)
            }
            None => {
                let (t, r) = refine_track(
                    model,
                    placed,
                    &traj.world_from_cam,
                    (!scene.support.is_empty()).then_some(&scene),
                    params,
                );
                (t, r.contact_rows)
            }
        };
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

/// `count` points of frame `f`'s dynamic cloud for the denoiser: a regular grid of pixels with a
/// valid calibrated depth, lifted with the SLAM camera (x, y, z world), with colour (0–1) and
/// the human flag; fewer valid pixels than `count` repeat from the first.
fn frame_scene_points(
    ctx: &Ctx<'_>,
    calibrated: &calibrate::CalibratedDepth,
    k: &crate::core::Intrinsics,
    traj: &crate::io::tum::Trajectory,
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
