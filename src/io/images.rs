//! Per-frame raster files: RGB frames (PNG/JPEG), instance masks (8- or 16-bit gray PNG, 0 =
//! background, k = track k − 1) and depth maps, either `.npy` (float32 or float64 (H, W), metres,
//! NaN = no value: what users hand in) or the compact depth PNG the pipeline writes (16-bit gray,
//! log-quantised: D = exp(ln_min + (v − 1) · step) for v ≥ 1, 0 = no value, `ln_min` and `step`
//! in a `synchmr-depth` text chunk; a relative step of 2⁻¹¹ keeps every depth within 0.025 % of
//! its float value, as float16 does at best and far below any depth network's error, in a
//! third of float32's bytes).
//! Writes are atomic.

use std::path::{Path, PathBuf};

use ndarray::Array2;
use ndarray_npy::{ReadNpyExt, WriteNpyExt};

use crate::core::{DepthMap, Grid, InstanceMask, RgbImage};

#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a readable image: {reason}")]
    Decode { path: PathBuf, reason: String },
    #[error("{path}: {what}")]
    Invalid { path: PathBuf, what: String },
    #[error("{path}: cannot write: {reason}")]
    Write { path: PathBuf, reason: String },
}

pub fn read_rgb(path: &Path) -> Result<RgbImage, ImageError> {
    let img = image::open(path)
        .map_err(|e| decode_error(path, e))?
        .to_rgb8();
    let (w, h) = img.dimensions();
    let data = img.pixels().map(|p| p.0).collect();
    Ok(Grid {
        width: w,
        height: h,
        data,
    })
}

fn decode_error(path: &Path, e: image::ImageError) -> ImageError {
    match e {
        image::ImageError::IoError(source) => ImageError::Io {
            path: path.into(),
            source,
        },
        other => ImageError::Decode {
            path: path.into(),
            reason: other.to_string(),
        },
    }
}

/// Writes an RGB image: JPEG (quality 95) for a `.jpg`/`.jpeg` path, PNG otherwise.
pub fn write_rgb(path: &Path, img: &RgbImage) -> Result<(), ImageError> {
    write_rgb_with(path, img, JPEG_QUALITY)
}

/// `write_rgb` with the JPEG quality (1–100) of a `.jpg` path.
pub fn write_rgb_with(path: &Path, img: &RgbImage, jpeg_quality: u8) -> Result<(), ImageError> {
    let buf = image::RgbImage::from_raw(
        img.width,
        img.height,
        img.data.iter().flatten().copied().collect(),
    )
    .ok_or_else(|| ImageError::Write {
        path: path.into(),
        reason: "pixel count does not match the size".into(),
    })?;
    let jpeg = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("jpg") || e.eq_ignore_ascii_case("jpeg"));
    if !jpeg {
        return encode_png(path, image::DynamicImage::ImageRgb8(buf));
    }
    let fail = |reason: String| ImageError::Write {
        path: path.into(),
        reason,
    };
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, jpeg_quality.clamp(1, 100))
        .encode_image(&buf)
        .map_err(|e| fail(e.to_string()))?;
    super::atomic::write_bytes(path, &bytes).map_err(|e| fail(e.to_string()))
}

/// The quality of `write_rgb`'s JPEGs: a mean error of about one grey level, a quarter of a
/// PNG's bytes.
const JPEG_QUALITY: u8 = 95;

fn encode_png(path: &Path, img: image::DynamicImage) -> Result<(), ImageError> {
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| ImageError::Write {
        path: path.into(),
        reason: e.to_string(),
    })?;
    super::atomic::write_bytes(path, &bytes).map_err(|e| ImageError::Write {
        path: path.into(),
        reason: e.to_string(),
    })
}

pub fn read_instance_mask(path: &Path) -> Result<InstanceMask, ImageError> {
    let img = image::open(path).map_err(|e| decode_error(path, e))?;
    let (w, h) = (img.width(), img.height());
    let data: Vec<u16> = match img {
        image::DynamicImage::ImageLuma8(b) => b.into_raw().into_iter().map(u16::from).collect(),
        image::DynamicImage::ImageLuma16(b) => b.into_raw(),
        other => {
            return Err(ImageError::Invalid {
                path: path.into(),
                what: format!(
                    "an instance mask must be a gray 8- or 16-bit PNG, this one is {:?}",
                    other.color()
                ),
            });
        }
    };
    Ok(InstanceMask(Grid {
        width: w,
        height: h,
        data,
    }))
}

pub fn write_instance_mask(path: &Path, mask: &InstanceMask) -> Result<(), ImageError> {
    let g = &mask.0;
    let img = if g.data.iter().all(|&v| v <= 255) {
        image::DynamicImage::ImageLuma8(
            image::GrayImage::from_raw(
                g.width,
                g.height,
                g.data.iter().map(|&v| v as u8).collect(),
            )
            .ok_or_else(|| size_error(path))?,
        )
    } else {
        image::DynamicImage::ImageLuma16(
            image::ImageBuffer::from_raw(g.width, g.height, g.data.clone())
                .ok_or_else(|| size_error(path))?,
        )
    };
    encode_png(path, img)
}

fn size_error(path: &Path) -> ImageError {
    ImageError::Write {
        path: path.into(),
        reason: "pixel count does not match the size".into(),
    }
}

fn read_depth_npy(path: &Path) -> Result<DepthMap, ImageError> {
    let open = || {
        std::fs::File::open(path).map_err(|source| ImageError::Io {
            path: path.into(),
            source,
        })
    };
    let arr: Array2<f32> = match Array2::<f32>::read_npy(open()?) {
        Ok(a) => a,
        Err(ndarray_npy::ReadNpyError::WrongDescriptor(_)) => Array2::<f64>::read_npy(open()?)
            .map_err(|e| ImageError::Invalid {
                path: path.into(),
                what: format!("a depth map must be a float32/float64 (H, W) .npy: {e}"),
            })?
            .mapv(|v| v as f32),
        Err(e) => {
            return Err(ImageError::Invalid {
                path: path.into(),
                what: format!("a depth map must be a float32/float64 (H, W) .npy: {e}"),
            });
        }
    };
    let (h, w) = arr.dim();
    if let Some(v) = arr
        .iter()
        .find(|v| v.is_infinite() || (v.is_finite() && **v < 0.0))
    {
        return Err(ImageError::Invalid {
            path: path.into(),
            what: format!("depth value {v} is negative or infinite (use NaN for no value)"),
        });
    }
    Ok(Grid {
        width: w as u32,
        height: h as u32,
        data: arr.iter().copied().collect(),
    })
}

/// The text chunk of a depth PNG that holds its quantisation.
const DEPTH_PNG_KEY: &str = "synchmr-depth";

/// The finest step of ln D a depth PNG stores (a relative step of 2⁻¹¹); coarser only where the
/// frame's depth range needs more than the 65,535 levels.
const DEPTH_LN_STEP: f64 = 1.0 / 2048.0;

/// Whether `path` is a depth PNG (by its extension; anything else is read as `.npy`).
fn is_png(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
}

/// Reads a depth map: a depth PNG (`.png`) or an `.npy`.
pub fn read_depth(path: &Path) -> Result<DepthMap, ImageError> {
    if is_png(path) {
        read_depth_png(path)
    } else {
        read_depth_npy(path)
    }
}

/// Writes a depth map: the compact depth PNG for a `.png` path, else float32 `.npy`.
pub fn write_depth(path: &Path, depth: &DepthMap) -> Result<(), ImageError> {
    if is_png(path) {
        write_depth_png(path, depth)
    } else {
        write_depth_npy(path, depth)
    }
}

fn write_depth_png(path: &Path, depth: &DepthMap) -> Result<(), ImageError> {
    let fail = |reason: String| ImageError::Write {
        path: path.into(),
        reason,
    };
    if depth.data.len() != depth.width as usize * depth.height as usize {
        return Err(size_error(path));
    }
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in depth.data.iter().filter(|v| v.is_finite() && **v > 0.0) {
        let l = f64::from(*v).ln();
        (lo, hi) = (lo.min(l), hi.max(l));
    }
    if !lo.is_finite() {
        (lo, hi) = (0.0, 0.0);
    }
    let step = DEPTH_LN_STEP.max((hi - lo) / 65_534.0);
    let mut bytes = Vec::with_capacity(depth.data.len() * 2);
    for v in &depth.data {
        // Zero depth has no logarithm: it is stored as the nearest depth the file can hold.
        let q: u16 = if v.is_finite() {
            let l = if *v > 0.0 { f64::from(*v).ln() } else { lo };
            (((l - lo) / step).round() as u32 + 1).min(65_535) as u16
        } else {
            0
        };
        bytes.extend_from_slice(&q.to_be_bytes());
    }
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, depth.width, depth.height);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Sixteen);
        enc.set_compression(png::Compression::Balanced);
        enc.set_filter(png::Filter::Paeth);
        enc.add_text_chunk(
            DEPTH_PNG_KEY.into(),
            format!("log ln_min={lo:e} step={step:e}"),
        )
        .map_err(|e| fail(e.to_string()))?;
        let mut w = enc.write_header().map_err(|e| fail(e.to_string()))?;
        w.write_image_data(&bytes)
            .map_err(|e| fail(e.to_string()))?;
        w.finish().map_err(|e| fail(e.to_string()))?;
    }
    super::atomic::write_bytes(path, &out).map_err(|e| fail(e.to_string()))
}

fn read_depth_png(path: &Path) -> Result<DepthMap, ImageError> {
    let invalid = |what: String| ImageError::Invalid {
        path: path.into(),
        what,
    };
    let file = std::fs::File::open(path).map_err(|source| ImageError::Io {
        path: path.into(),
        source,
    })?;
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .map_err(|e| ImageError::Decode {
            path: path.into(),
            reason: e.to_string(),
        })?;
    let info = reader.info();
    let (w, h) = (info.width, info.height);
    if (info.color_type, info.bit_depth) != (png::ColorType::Grayscale, png::BitDepth::Sixteen) {
        return Err(invalid(format!(
            "a depth PNG must be 16-bit gray, this one is {:?} {:?}",
            info.color_type, info.bit_depth
        )));
    }
    let text = info
        .uncompressed_latin1_text
        .iter()
        .find(|t| t.keyword == DEPTH_PNG_KEY)
        .map(|t| t.text.clone())
        .ok_or_else(|| {
            invalid(format!(
                "a depth PNG needs its `{DEPTH_PNG_KEY}` text chunk (ln_min, step); \
                 this PNG has none, so its values are not depths"
            ))
        })?;
    let (lo, step) = depth_quantisation(&text).map_err(invalid)?;
    let mut buf = vec![
        0u8;
        reader
            .output_buffer_size()
            .ok_or_else(|| size_error(path))?
    ];
    reader
        .next_frame(&mut buf)
        .map_err(|e| ImageError::Decode {
            path: path.into(),
            reason: e.to_string(),
        })?;
    let data = buf
        .chunks_exact(2)
        .take(w as usize * h as usize)
        .map(|b| match u16::from_be_bytes([b[0], b[1]]) {
            0 => f32::NAN,
            q => (lo + f64::from(q - 1) * step).exp() as f32,
        })
        .collect::<Vec<_>>();
    if data.len() != w as usize * h as usize {
        return Err(invalid("the image data is shorter than its size".into()));
    }
    Ok(Grid {
        width: w,
        height: h,
        data,
    })
}

/// `(ln_min, step)` of a depth PNG's text chunk (`log ln_min=… step=…`): depth = exp(ln_min +
/// (q − 1)·step) for a stored value q ≥ 1.
fn depth_quantisation(text: &str) -> Result<(f64, f64), String> {
    let field = |name: &str| -> Result<f64, String> {
        text.split_whitespace()
            .find_map(|kv| kv.strip_prefix(name)?.strip_prefix('='))
            .and_then(|v| v.parse::<f64>().ok())
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("`{DEPTH_PNG_KEY}` chunk `{text}`: no valid {name}"))
    };
    let (lo, step) = (field("ln_min")?, field("step")?);
    if !text.starts_with("log ") || step <= 0.0 {
        return Err(format!(
            "`{DEPTH_PNG_KEY}` chunk `{text}` is not a log quantisation"
        ));
    }
    if !((lo + 65_534.0 * step).exp() as f32).is_finite() {
        return Err(format!(
            "`{DEPTH_PNG_KEY}` chunk `{text}`: depths beyond float32"
        ));
    }
    Ok((lo, step))
}

fn write_depth_npy(path: &Path, depth: &DepthMap) -> Result<(), ImageError> {
    let arr = Array2::from_shape_vec(
        (depth.height as usize, depth.width as usize),
        depth.data.clone(),
    )
    .map_err(|_| size_error(path))?;
    super::atomic::write_with(path, |f| {
        arr.write_npy(std::io::BufWriter::new(f))
            .map_err(std::io::Error::other)
    })
    .map_err(|e| ImageError::Write {
        path: path.into(),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let rgb = Grid::from_vec(
            3,
            2,
            vec![
                [1, 2, 3],
                [4, 5, 6],
                [7, 8, 9],
                [10, 11, 12],
                [13, 14, 15],
                [16, 17, 18],
            ],
        )
        .unwrap();
        write_rgb(&dir.path().join("f.png"), &rgb).unwrap();
        assert_eq!(read_rgb(&dir.path().join("f.png")).unwrap(), rgb);
        // JPEG frames: a smooth image comes back within a few grey levels.
        let smooth = Grid::from_vec(
            64,
            48,
            (0..64 * 48)
                .map(|i| [(i % 64 * 3) as u8, (i / 64 * 4) as u8, 128])
                .collect(),
        )
        .unwrap();
        write_rgb(&dir.path().join("f.jpg"), &smooth).unwrap();
        let back = read_rgb(&dir.path().join("f.jpg")).unwrap();
        let err = smooth
            .data
            .iter()
            .zip(&back.data)
            .flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).abs()))
            .sum::<f64>()
            / (64.0 * 48.0 * 3.0);
        assert!(err < 2.0, "mean JPEG error {err} grey levels");
        for max_id in [3u16, 300] {
            let m = InstanceMask(Grid::from_vec(2, 2, vec![0, 1, max_id, 0]).unwrap());
            write_instance_mask(&dir.path().join("m.png"), &m).unwrap();
            assert_eq!(read_instance_mask(&dir.path().join("m.png")).unwrap(), m);
        }
        let e = read_rgb(&dir.path().join("none.png"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("none.png: cannot read"), "{e}");
    }

    #[test]
    fn depths_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let d = Grid::from_vec(2, 1, vec![1.5f32, f32::NAN]).unwrap();
        write_depth(&dir.path().join("d.npy"), &d).unwrap();
        let back = read_depth(&dir.path().join("d.npy")).unwrap();
        assert_eq!(back.data[0], 1.5);
        assert!(back.data[1].is_nan());
        // The depth PNG: every depth within half a step (2⁻¹² relative), NaN kept.
        let truth: Vec<f32> = (0..600)
            .map(|i| match i {
                7 => f32::NAN,
                _ => 0.3 + 0.07 * i as f32 + 0.013 * (i as f32 * 1.7).sin(),
            })
            .collect();
        let d = Grid::from_vec(30, 20, truth.clone()).unwrap();
        write_depth(&dir.path().join("d.png"), &d).unwrap();
        let back = read_depth(&dir.path().join("d.png")).unwrap();
        assert_eq!((back.width, back.height), (30, 20));
        for (t, b) in truth.iter().zip(&back.data) {
            if t.is_nan() {
                assert!(b.is_nan());
            } else {
                assert!(((b - t) / t).abs() < 2.5e-4, "{t} read back as {b}");
            }
        }
        // A range wider than 65,535 steps of 2⁻¹¹ coarsens the step instead of clipping.
        let wide = Grid::from_vec(3, 1, vec![1e-6f32, 1.0, 1e9]).unwrap();
        write_depth(&dir.path().join("w.png"), &wide).unwrap();
        let back = read_depth(&dir.path().join("w.png")).unwrap();
        for (t, b) in wide.data.iter().zip(&back.data) {
            assert!(((b - t) / t).abs() < 2.7e-4, "{t} read back as {b}");
        }
    }

    #[test]
    fn files_that_are_not_depth_maps_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        // An ordinary 16-bit PNG is not a depth map: it says so rather than invent depths.
        write_instance_mask(
            &dir.path().join("m16.png"),
            &InstanceMask(Grid::from_vec(2, 1, vec![0, 300]).unwrap()),
        )
        .unwrap();
        let e = read_depth(&dir.path().join("m16.png"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("m16.png") && e.contains("synchmr-depth"), "{e}");
        std::fs::write(dir.path().join("bad.npy"), b"garbage").unwrap();
        let e = read_depth(&dir.path().join("bad.npy"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("bad.npy") && e.contains("float32/float64 (H, W) .npy"),
            "{e}"
        );
    }
}
