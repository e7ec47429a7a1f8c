//! The SLAM stage's keyframe file: the keyframes' frame ids and their BA inverse depths on the
//! grid, written by the slam stage and read by the scene stage and the ablation tool.

use std::path::Path;

use super::SlamResult;
use crate::io::npz::{self, Npz, NpzError, NpzOut};

/// The SLAM stage's keyframe file (`io::folders::slam_keyframes_path`): `frame_ids (K,)`,
/// `inv_depth (K, H/s, W/s)` in 1/m, `grid_stride` s.
pub use crate::io::folders::KEYFRAMES_FILE;

/// The keyframes' BA depth as stored.
#[derive(Clone, Debug)]
pub struct KeyframeGrids {
    pub frames: Vec<usize>,
    /// (K, grid height, grid width).
    pub inv_depth: ndarray::ArrayD<f64>,
    pub stride: u32,
}

pub fn write_keyframes(path: &Path, r: &SlamResult, stride: u32) -> Result<(), NpzError> {
    let mut out = NpzOut::new();
    out.add(
        "frame_ids",
        &[r.keyframes.len()],
        r.keyframes.iter().map(|&f| f as i64).collect::<Vec<i64>>(),
    );
    out.add(
        "inv_depth",
        &[r.keyframes.len(), r.grid_height, r.grid_width],
        r.keyframe_inv_depth
            .iter()
            .flatten()
            .map(|&d| d as f32)
            .collect::<Vec<f32>>(),
    );
    out.add("grid_stride", &[], vec![stride as i64]);
    out.write(path)
}

/// Reads a keyframe file of a sequence of `frame_count` frames, checking shapes and frame ids.
pub fn read_keyframes(path: &Path, frame_count: usize) -> Result<KeyframeGrids, NpzError> {
    let mut f = Npz::open(path)?;
    let ids = f.ints("frame_ids", "")?;
    let inv_depth = f.floats("inv_depth", "")?;
    npz::check_floats(
        path,
        "inv_depth",
        &inv_depth,
        &[Some(ids.len()), None, None],
    )?;
    let stride = f
        .ints("grid_stride", "")?
        .iter()
        .next()
        .copied()
        .unwrap_or(8)
        .clamp(1, 64) as u32;
    let mut frames = Vec::with_capacity(ids.len());
    for &id in ids.iter() {
        match usize::try_from(id).ok().filter(|&i| i < frame_count) {
            Some(i) => frames.push(i),
            None => {
                return Err(NpzError::Read {
                    path: path.into(),
                    key: "frame_ids".into(),
                    reason: format!("keyframe {id} is not one of the {frame_count} frames"),
                });
            }
        }
    }
    Ok(KeyframeGrids {
        frames,
        inv_depth,
        stride,
    })
}
