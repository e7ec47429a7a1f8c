//! Video files through FFmpeg (ffmpeg-next over Debian's libav* libraries): the best video stream
//! is decoded frame by frame, converted to RGB and scaled to the working resolution by swscale,
//! and handed to the caller one frame at a time, so a long video never sits in memory. Errors
//! name the file: not a video, no video stream, a codec FFmpeg lacks, a stream that breaks off.

use std::path::{Path, PathBuf};

use ffmpeg_next as ffmpeg;

use crate::core::{Grid, RgbImage};

#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    #[error("{path}: cannot open as a video: {reason}")]
    Open { path: PathBuf, reason: String },
    #[error("{path}: has no video stream")]
    NoVideo { path: PathBuf },
    #[error("{path}: cannot decode the video stream: {reason}")]
    Decode { path: PathBuf, reason: String },
    #[error("{path}: contains no decodable frame")]
    Empty { path: PathBuf },
    #[error("{0}")]
    Consumer(String),
}

/// What the stream says about itself.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VideoInfo {
    pub width: u32,
    pub height: u32,
    pub fps: f64,
}

/// Decodes `path`, scaling each frame with `size(width, height) -> (w, h)`, and calls `each` with
/// the frame index and the RGB frame, up to `max_frames` frames (0 = all). Returns the stream's info
/// and the number of frames delivered.
pub fn decode(
    path: &Path,
    max_frames: usize,
    size: impl Fn(u32, u32) -> (u32, u32),
    mut each: impl FnMut(usize, RgbImage) -> Result<(), String>,
) -> Result<(VideoInfo, usize), VideoError> {
    let err_open = |reason: String| VideoError::Open {
        path: path.into(),
        reason,
    };
    let err_dec = |e: ffmpeg::Error| VideoError::Decode {
        path: path.into(),
        reason: e.to_string(),
    };
    ffmpeg::init().map_err(|e| err_open(e.to_string()))?;
    let mut ictx = ffmpeg::format::input(path).map_err(|e| err_open(e.to_string()))?;
    let stream = ictx
        .streams()
        .best(ffmpeg::media::Type::Video)
        .ok_or_else(|| VideoError::NoVideo { path: path.into() })?;
    let index = stream.index();
    let rate = stream.avg_frame_rate();
    let fps = if rate.denominator() != 0 && rate.numerator() > 0 {
        rate.numerator() as f64 / rate.denominator() as f64
    } else {
        30.0
    };
    let ctx =
        ffmpeg::codec::context::Context::from_parameters(stream.parameters()).map_err(err_dec)?;
    let mut decoder = ctx.decoder().video().map_err(err_dec)?;
    let (w0, h0) = (decoder.width(), decoder.height());
    if w0 == 0 || h0 == 0 {
        return Err(VideoError::Decode {
            path: path.into(),
            reason: "the stream reports a 0x0 picture".into(),
        });
    }
    let (w, h) = size(w0, h0);
    let mut scaler = ffmpeg::software::scaling::Context::get(
        decoder.format(),
        w0,
        h0,
        ffmpeg::format::Pixel::RGB24,
        w,
        h,
        ffmpeg::software::scaling::Flags::BILINEAR,
    )
    .map_err(err_dec)?;
    let info = VideoInfo {
        width: w0,
        height: h0,
        fps,
    };
    let mut count = 0usize;
    let limit = if max_frames == 0 {
        usize::MAX
    } else {
        max_frames
    };
    let mut drain =
        |decoder: &mut ffmpeg::decoder::Video, count: &mut usize| -> Result<(), VideoError> {
            let mut frame = ffmpeg::util::frame::video::Video::empty();
            while *count < limit && decoder.receive_frame(&mut frame).is_ok() {
                let mut rgb = ffmpeg::util::frame::video::Video::empty();
                scaler.run(&frame, &mut rgb).map_err(err_dec)?;
                let (stride, data) = (rgb.stride(0), rgb.data(0));
                let mut pixels = Vec::with_capacity(w as usize * h as usize);
                for y in 0..h as usize {
                    let row = &data[y * stride..y * stride + 3 * w as usize];
                    pixels.extend(row.chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
                }
                each(
                    *count,
                    Grid {
                        width: w,
                        height: h,
                        data: pixels,
                    },
                )
                .map_err(VideoError::Consumer)?;
                *count += 1;
            }
            Ok(())
        };
    for (s, packet) in ictx.packets() {
        if count >= limit {
            break;
        }
        if s.index() != index {
            continue;
        }
        // A corrupt packet is skipped (the decoder resyncs); a broken stream ends decoding.
        if decoder.send_packet(&packet).is_err() {
            continue;
        }
        drain(&mut decoder, &mut count)?;
    }
    let _ = decoder.send_eof();
    drain(&mut decoder, &mut count)?;
    if count == 0 {
        return Err(VideoError::Empty { path: path.into() });
    }
    Ok((info, count))
}
