//! Core types every stage shares: pinhole cameras, rigid and similarity transforms, rotation
//! conversions, images, depth maps, masks, and the body-parameter and track containers. Nothing
//! in here knows about stages, files or the GUI.

pub mod camera;
pub mod image;
pub mod landmarks;
pub mod progress;
pub mod raster;
pub mod rotation;
pub mod sequence;
pub mod transform;
pub mod world;

pub use camera::{CameraFloor, Intrinsics};
pub use image::{DepthMap, Grid, InstanceMask, Mask, RgbImage};
pub use progress::{Cancelled, Progress};
pub use sequence::{BodyParams, BodyTrack, FrameIndex};
pub use transform::{Se3, Sim3};

/// synchmr's cache folder: `$SYNCHMR_CACHE`, else `~/.cache/synchmr` (the ONNX Runtime that
/// `tools/setup.sh` installs, the app's demo).
pub fn cache_dir() -> Option<std::path::PathBuf> {
    std::env::var_os("SYNCHMR_CACHE")
        .map(std::path::PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME").map(|h| std::path::PathBuf::from(h).join(".cache/synchmr"))
        })
}

/// The upper median of the finite values, `None` when there are none.
pub fn median(mut v: Vec<f64>) -> Option<f64> {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return None;
    }
    let mid = v.len() / 2;
    v.select_nth_unstable_by(mid, f64::total_cmp);
    Some(v[mid])
}

/// The centre of the most populated bin (width `bin`, over ±`range`) of log ratios, the counts
/// smoothed over five bins: where the values of one surface agree while others spread to one
/// side (the SLAM's floor gauge, calibration's floor term). `None` when no value is in range.
pub fn log_ratio_peak(logs: &[f64], bin: f64, range: f64) -> Option<f64> {
    let bins = (2.0 * range / bin).ceil() as usize;
    let mut hist = vec![0usize; bins];
    for l in logs.iter().filter(|l| l.abs() < range) {
        let b = ((l + range) / bin) as usize;
        if let Some(h) = hist.get_mut(b) {
            *h += 1;
        }
    }
    let smooth = |i: usize| -> usize { hist[i.saturating_sub(2)..(i + 3).min(bins)].iter().sum() };
    (0..bins)
        .filter(|&i| hist[i] > 0)
        .max_by_key(|&i| smooth(i))
        .map(|i| -range + (i as f64 + 0.5) * bin)
}
