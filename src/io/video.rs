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
/// and the number of frames delivered; the first error of `each` (the caller's own error type,
/// which a [`VideoError`] converts into) ends decoding and is returned.
pub fn decode<E: From<VideoError>>(
    path: &Path,
    max_frames: usize,
    size: impl Fn(u32, u32) -> (u32, u32),
    mut each: impl FnMut(usize, RgbImage) -> Result<(), E>,
) -> Result<(VideoInfo, usize), E> {
    let mut input = Input::open(path)?;
    let (w, h) = size(input.info.width, input.info.height);
    let mut out = Output {
        scaler: ffmpeg::software::scaling::Context::get(
            input.decoder.format(),
            input.info.width,
            input.info.height,
            ffmpeg::format::Pixel::RGB24,
            w,
            h,
            ffmpeg::software::scaling::Flags::BILINEAR,
        )
        .map_err(|e| decode_error(path, e))?,
        size: (w, h),
        count: 0,
        limit: if max_frames == 0 {
            usize::MAX
        } else {
            max_frames
        },
    };
    for (s, packet) in input.ictx.packets() {
        if out.count >= out.limit {
            break;
        }
        if s.index() != input.stream {
            continue;
        }
        // A corrupt packet is skipped (the decoder resyncs); a broken stream ends decoding.
        if input.decoder.send_packet(&packet).is_err() {
            continue;
        }
        out.drain(path, &mut input.decoder, &mut each)?;
    }
    let _ = input.decoder.send_eof();
    out.drain(path, &mut input.decoder, &mut each)?;
    if out.count == 0 {
        return Err(VideoError::Empty { path: path.into() }.into());
    }
    Ok((input.info, out.count))
}

fn decode_error(path: &Path, e: ffmpeg::Error) -> VideoError {
    VideoError::Decode {
        path: path.into(),
        reason: e.to_string(),
    }
}

/// The demuxer, the best video stream's index, its decoder and what the stream says.
struct Input {
    ictx: ffmpeg::format::context::Input,
    stream: usize,
    decoder: ffmpeg::decoder::Video,
    info: VideoInfo,
}

impl Input {
    fn open(path: &Path) -> Result<Self, VideoError> {
        let err_open = |e: ffmpeg::Error| VideoError::Open {
            path: path.into(),
            reason: e.to_string(),
        };
        ffmpeg::init().map_err(err_open)?;
        let ictx = ffmpeg::format::input(path).map_err(err_open)?;
        let stream = ictx
            .streams()
            .best(ffmpeg::media::Type::Video)
            .ok_or_else(|| VideoError::NoVideo { path: path.into() })?;
        let rate = stream.avg_frame_rate();
        // Streams without a frame rate (some image sequences) are read at the common 30 fps.
        let fps = if rate.denominator() != 0 && rate.numerator() > 0 {
            rate.numerator() as f64 / rate.denominator() as f64
        } else {
            30.0
        };
        let ctx = ffmpeg::codec::context::Context::from_parameters(stream.parameters())
            .map_err(|e| decode_error(path, e))?;
        let decoder = ctx.decoder().video().map_err(|e| decode_error(path, e))?;
        let (width, height) = (decoder.width(), decoder.height());
        if width == 0 || height == 0 {
            return Err(VideoError::Decode {
                path: path.into(),
                reason: "the stream reports a 0x0 picture".into(),
            });
        }
        let stream = stream.index();
        Ok(Self {
            ictx,
            stream,
            decoder,
            info: VideoInfo { width, height, fps },
        })
    }
}

/// Scaling to the working size and handing frames on, up to `limit` of them.
struct Output {
    scaler: ffmpeg::software::scaling::Context,
    size: (u32, u32),
    count: usize,
    limit: usize,
}

impl Output {
    /// Hands on every frame the decoder has ready.
    fn drain<E: From<VideoError>>(
        &mut self,
        path: &Path,
        decoder: &mut ffmpeg::decoder::Video,
        each: &mut impl FnMut(usize, RgbImage) -> Result<(), E>,
    ) -> Result<(), E> {
        let (w, h) = self.size;
        let mut frame = ffmpeg::util::frame::video::Video::empty();
        while self.count < self.limit && decoder.receive_frame(&mut frame).is_ok() {
            let mut rgb = ffmpeg::util::frame::video::Video::empty();
            self.scaler
                .run(&frame, &mut rgb)
                .map_err(|e| decode_error(path, e))?;
            let (stride, data) = (rgb.stride(0), rgb.data(0));
            let mut pixels = Vec::with_capacity(w as usize * h as usize);
            for y in 0..h as usize {
                let row = &data[y * stride..y * stride + 3 * w as usize];
                pixels.extend(row.chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
            }
            let image = Grid {
                width: w,
                height: h,
                data: pixels,
            };
            each(self.count, image)?;
            self.count += 1;
        }
        Ok(())
    }
}
