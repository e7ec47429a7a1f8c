//! What of a reconstruction goes into an export: the frame range, the tracks asked for, and the
//! cloud (the scene stage's static points, or calibrated depth fused over a few frames).

use std::ops::Range;

use super::*;

/// The exported cloud: the scene stage's static points (thinned to `max_points`) when the whole
/// clip is exported, else the calibrated depth of `cloud_frames` fused with the cameras; none
/// without either (or with `max_points` 0).
pub(super) fn export_cloud(
    recon: &Reconstruction,
    opts: &ExportOptions,
    has_slam: bool,
    cameras: &[Se3],
    frames: &std::ops::Range<usize>,
    cloud_frames: &[usize],
) -> Result<PointCloud, ExportError> {
    let k = recon.manifest.intrinsics;
    let scene_cloud = if has_slam && opts.frames.is_none() {
        recon.scene_cloud()?
    } else {
        None
    };
    let cloud = if opts.max_points == 0 {
        PointCloud::default()
    } else if let Some(c) = scene_cloud {
        // The scene stage's multi-view consistent cloud, its static points only.
        let keep: Vec<usize> = (0..c.points.len())
            .filter(|&i| c.human.as_ref().is_none_or(|h| h[i] == 0))
            .collect();
        let confidence = c
            .confidence
            .as_ref()
            .map(|w| keep.iter().map(|&i| w[i]).collect())
            .unwrap_or_default();
        PointCloud {
            points_in_world: keep.iter().map(|&i| c.points[i]).collect(),
            rgb: keep.iter().map(|&i| c.rgb[i]).collect(),
            confidence,
        }
        .thinned(opts.max_points)
    } else if let Some(depth) = crate::calibrate::CalibratedDepth::open(&recon.root)? {
        let mut views = Vec::new();
        for &f in cloud_frames {
            let g = cameras[f - frames.start];
            let d = depth.frame(f).map_err(FolderError::from)?;
            views.push((d, recon.frame(f)?, recon.masks(f)?, g));
        }
        scene::fuse(
            &k,
            views.iter().map(|(d, c, m, g)| FrameView {
                depth: d,
                rgb: c,
                people: m.as_ref(),
                world_from_cam: *g,
            }),
            &opts.fuse,
        )
        .thinned(opts.max_points)
    } else {
        PointCloud::default()
    };
    Ok(cloud)
}

pub(super) fn frame_range(opts: &ExportOptions, n: usize) -> Result<Range<usize>, ExportError> {
    let r = opts.frames.clone().unwrap_or(0..n);
    if r.start >= r.end || r.end > n {
        return Err(ExportError::Invalid(format!(
            "frame range {}..{} is empty or outside the {n} frames (0..{n})",
            r.start, r.end
        )));
    }
    Ok(r)
}

pub(super) fn cloud_frame_ids(frames: &Range<usize>, count: usize) -> Vec<usize> {
    let n = frames.len();
    let count = count.clamp(1, n);
    let mut ids: Vec<usize> = (0..count).map(|i| frames.start + i * n / count).collect();
    ids.dedup();
    ids
}

/// Keeps the asked-for tracks and their entries inside `frames`; unknown ids are an error.
pub(super) fn select_tracks(
    tracks: Vec<BodyTrack>,
    opts: &ExportOptions,
    frames: &Range<usize>,
) -> Result<Vec<BodyTrack>, ExportError> {
    if let Some(want) = &opts.tracks {
        let have: Vec<u32> = tracks.iter().map(|t| t.id).collect();
        if let Some(missing) = want.iter().find(|id| !have.contains(id)) {
            return Err(ExportError::Invalid(format!(
                "track {missing} is not in the reconstruction (tracks: {have:?})"
            )));
        }
    }
    Ok(tracks
        .into_iter()
        .filter(|t| opts.tracks.as_ref().is_none_or(|w| w.contains(&t.id)))
        .map(|mut t| {
            t.retain_frames(|f| frames.contains(&f));
            t
        })
        .filter(|t| !t.is_empty())
        .collect())
}
