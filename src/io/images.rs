//! Per-frame raster files: RGB frames (PNG/JPEG), instance masks (8- or 16-bit gray PNG, 0 =
//! background, k = track k − 1) and depth maps (`.npy`, float32 or float64 (H, W), metres, NaN =
//! no value). Writes are atomic.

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

pub fn write_rgb(path: &Path, img: &RgbImage) -> Result<(), ImageError> {
    let buf = image::RgbImage::from_raw(
        img.width,
        img.height,
        img.data.iter().flatten().copied().collect(),
    )
    .ok_or_else(|| ImageError::Write {
        path: path.into(),
        reason: "pixel count does not match the size".into(),
    })?;
    encode_png(path, image::DynamicImage::ImageRgb8(buf))
}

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

pub fn read_depth(path: &Path) -> Result<DepthMap, ImageError> {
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

pub fn write_depth(path: &Path, depth: &DepthMap) -> Result<(), ImageError> {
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
    fn rasters_round_trip() {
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
        for max_id in [3u16, 300] {
            let m = InstanceMask(Grid::from_vec(2, 2, vec![0, 1, max_id, 0]).unwrap());
            write_instance_mask(&dir.path().join("m.png"), &m).unwrap();
            assert_eq!(read_instance_mask(&dir.path().join("m.png")).unwrap(), m);
        }
        let d = Grid::from_vec(2, 1, vec![1.5f32, f32::NAN]).unwrap();
        write_depth(&dir.path().join("d.npy"), &d).unwrap();
        let back = read_depth(&dir.path().join("d.npy")).unwrap();
        assert_eq!(back.data[0], 1.5);
        assert!(back.data[1].is_nan());
        std::fs::write(dir.path().join("bad.npy"), b"garbage").unwrap();
        let e = read_depth(&dir.path().join("bad.npy"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("bad.npy") && e.contains("float32/float64 (H, W) .npy"),
            "{e}"
        );
        let e = read_rgb(&dir.path().join("none.png"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("none.png: cannot read"), "{e}");
    }
}
