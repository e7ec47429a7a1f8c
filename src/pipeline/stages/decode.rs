//! decode: the input's frames (a sequence folder, images or a video through FFmpeg) brought to the
//! working resolution (`decode.long_side`) as JPEG, with the frame rate and the camera (the
//! sequence's intrinsics scaled, else a default field of view) in `decode.json`.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{Ctx, Stage, StageError, section};
use crate::core::{Grid, Intrinsics};
use crate::io::folders::{self, frame_file};
use crate::io::images;
use crate::pipeline::StageId;
use crate::pipeline::config::Config;
use crate::pipeline::input::Input;

pub struct Decode;

impl Stage for Decode {
    fn id(&self) -> StageId {
        StageId::Decode
    }
    // 2: frames as JPEG.
    fn version(&self) -> u32 {
        2
    }
    fn deps(&self) -> &'static [StageId] {
        &[]
    }
    fn params(&self, config: &Config) -> serde_json::Value {
        section(&config.decode)
    }
    fn sources(&self, input: &Input, config: &Config, _frames: usize) -> Vec<PathBuf> {
        decode_sources(input, config)
    }
    fn writes(&self) -> &'static [&'static str] {
        &[folders::FRAMES_DIR, folders::DECODE_INFO_FILE]
    }
    fn run(&self, ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError> {
        let (fps, k, kind) = match ctx.input {
            Input::Video(path) => return decode_video(ctx, path),
            Input::Sequence(s) => (s.manifest.fps, Some(s.intrinsics()), "sequence"),
            Input::Images { .. } => (ctx.config.decode.fps, None, "images"),
        };
        decode_images(ctx, &frame_paths(ctx.input, ctx.config), fps, k, kind)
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

/// The decode stage's `decode.json` under reconstruction `root`.
pub fn read_decode_info(root: &Path) -> Result<DecodeInfo, StageError> {
    Ok(folders::read_json(&folders::decode_info_path(root))?)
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

/// The frame files of a sequence folder or a list of images that decode keeps (none for a video).
fn frame_paths(input: &Input, config: &Config) -> Vec<PathBuf> {
    match input {
        Input::Sequence(s) => (0..count(s.frame_count(), config.decode.max_frames))
            .map(|i| s.frame_path(i))
            .collect(),
        Input::Images { files, .. } => files
            .iter()
            .take(count(files.len(), config.decode.max_frames))
            .cloned()
            .collect(),
        Input::Video(_) => Vec::new(),
    }
}

/// The files `decode` reads, for its key.
fn decode_sources(input: &Input, config: &Config) -> Vec<PathBuf> {
    let mut v = frame_paths(input, config);
    match input {
        Input::Sequence(s) => v.push(s.root.join(folders::SEQUENCE_MANIFEST)),
        Input::Video(p) => v.push(p.clone()),
        Input::Images { .. } => {}
    }
    v
}

/// A sequence folder's or a list of images' frames (`paths`), decoded in parallel; `k_in` the
/// sequence's camera, else a default one for the working size.
fn decode_images(
    ctx: &Ctx<'_>,
    paths: &[PathBuf],
    fps: f64,
    k_in: Option<Intrinsics>,
    kind: &str,
) -> Result<serde_json::Value, StageError> {
    let long = ctx.config.decode.long_side;
    let Some(first_path) = paths.first() else {
        return Err(StageError::Input(format!(
            "{}: no frames to decode",
            ctx.input.path().display()
        )));
    };
    let first = images::read_rgb(first_path)?;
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
            return Err(StageError::Input(format!("{}: is {}x{}, but the first frame ({}) is {w0}x{h0}; all frames must have one size", p.display(), img.width, img.height, first_path.display())));
        }
        images::write_rgb_with(&ctx.dir.join(folders::FRAMES_DIR).join(frame_file(i, ctx.config.decode.frame_ext())), &resize_rgb(&img, w, h), ctx.config.decode.jpeg_quality)?;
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
    folders::write_json(&ctx.dir.join(folders::DECODE_INFO_FILE), &info)?;
    Ok(serde_json::json!({ "frames": info.frames, "width": w, "height": h }))
}

fn decode_video(ctx: &Ctx<'_>, path: &Path) -> Result<serde_json::Value, StageError> {
    let long = ctx.config.decode.long_side;
    let (mut out_w, mut out_h) = (0, 0);
    let (info, frames) = crate::io::video::decode(
        path,
        ctx.config.decode.max_frames,
        |w, h| working_size(w, h, long),
        |i, img| -> Result<(), StageError> {
            ctx.progress.check()?;
            (out_w, out_h) = (img.width, img.height);
            images::write_rgb_with(
                &ctx.dir
                    .join(folders::FRAMES_DIR)
                    .join(frame_file(i, ctx.config.decode.frame_ext())),
                &img,
                ctx.config.decode.jpeg_quality,
            )?;
            ctx.progress.step(0.5, &format!("frame {}", i + 1));
            Ok(())
        },
    )?;
    let k = Intrinsics::default_for(out_w, out_h);
    let decode_info = DecodeInfo {
        frames,
        fps: info.fps,
        intrinsics: k,
        input_size: [info.width, info.height],
        source_kind: "video".into(),
    };
    folders::write_json(&ctx.dir.join(folders::DECODE_INFO_FILE), &decode_info)?;
    Ok(serde_json::json!({ "frames": frames, "width": out_w, "height": out_h, "fps": info.fps }))
}
