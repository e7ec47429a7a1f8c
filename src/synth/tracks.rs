//! The per-person track files of a sequence: the truth in the world and camera frames and its
//! joints over every frame, and the camera-frame body prior where the person was detected, under
//! the true ids or the tracker's (`identities.tracker`).

use std::path::Path;

use super::{FrameOut, SynthError, identities, seq};
use crate::core::{BodyParams, BodyTrack};
use crate::io::bodies::write_track;
use crate::io::npz::NpzOut;

/// Per-person tracks: the truth in both frames over every frame, the prior where detected, and
/// the true joints.
pub(super) fn write_tracks(
    out: &Path,
    frames: &[FrameOut],
    n_people: usize,
    ids: Option<&[Vec<(usize, u32)>]>,
) -> Result<(), SynthError> {
    let all: Vec<usize> = (0..frames.len()).collect();
    for n in 0..n_people {
        let track = |params: Vec<BodyParams>, ids: Vec<usize>| BodyTrack {
            id: n as u32,
            interpolated: vec![false; ids.len()],
            frame_ids: ids,
            params,
        };
        let file = crate::io::folders::track_file(n as u32);
        write_track(
            &out.join(seq::GT_BODIES_DIR).join(&file),
            &track(
                frames.iter().map(|f| f.world[n].clone()).collect(),
                all.clone(),
            ),
        )?;
        write_track(
            &out.join(seq::GT_BODIES_CAM_DIR).join(&file),
            &track(
                frames.iter().map(|f| f.cam[n].clone()).collect(),
                all.clone(),
            ),
        )?;
        if ids.is_none() {
            let (ids, params): (Vec<usize>, Vec<BodyParams>) = frames
                .iter()
                .enumerate()
                .filter_map(|(i, f)| f.prior[n].clone().map(|p| (i, p)))
                .unzip();
            write_track(
                &out.join(seq::PRIOR_BODIES_CAM_DIR).join(&file),
                &track(params, ids),
            )?;
        }
        let mut joints = NpzOut::new();
        joints.add(
            "joints_world",
            &[frames.len(), 24, 3],
            frames
                .iter()
                .flat_map(|f| f.joints_world[n].iter().flat_map(|j| j.to_array()))
                .collect::<Vec<f64>>(),
        );
        joints.add(
            "frame_ids",
            &[frames.len()],
            all.iter().map(|&i| i as i64).collect::<Vec<i64>>(),
        );
        joints.write(&out.join(seq::GT_JOINTS_DIR).join(&file))?;
    }
    if let Some(ids) = ids {
        let priors: Vec<&[Option<BodyParams>]> = frames.iter().map(|f| &f.prior[..]).collect();
        for t in identities::tracks(&priors, ids) {
            let file = crate::io::folders::track_file(t.id);
            write_track(&out.join(seq::PRIOR_BODIES_CAM_DIR).join(&file), &t)?;
        }
    }
    Ok(())
}
