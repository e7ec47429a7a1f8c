//! The tracker over a whole clip's detections given at once (the simulated priors' identities,
//! `synth::identities`): the same `Tracker` frame by frame as the people stage, tracks never
//! confirmed dropped as the stage drops them, then the tracklets of one person joined by `stitch`
//! with the tracker's own wait for a lost person. The stage itself interleaves its landmark
//! re-tracking with the tracker, so it runs these steps inline.

use std::collections::BTreeMap;

use super::{Ends, Look, Observation, Tracker, TrackerParams, stitch};

/// Each frame's observations' ids (`None`: no confirmed track), after joining.
pub fn track_clip(frames: &[Vec<Observation>], params: TrackerParams) -> Vec<Vec<Option<u32>>> {
    let mut tracker = Tracker::new(params);
    let mut ids: Vec<Vec<Option<u32>>> = frames.iter().map(|obs| tracker.update(obs)).collect();
    for id in ids.iter_mut().flatten() {
        if id.is_some_and(|i| !tracker.confirmed().contains(&i)) {
            *id = None;
        }
    }
    let joined = stitch(&ends(frames, &ids), params.max_lost_frames);
    for id in ids.iter_mut().flatten() {
        if let Some(to) = id.and_then(|i| joined.get(&i)) {
            *id = Some(*to);
        }
    }
    ids
}

/// Every track's two ends: its first and last frame, the box's centre and larger side there, and
/// its mean look over 5 frames at each end (tracks without looks are left out: they cannot be
/// told from someone else).
fn ends(frames: &[Vec<Observation>], ids: &[Vec<Option<u32>>]) -> Vec<Ends> {
    let mut seen: BTreeMap<u32, Vec<(usize, &Observation)>> = BTreeMap::new();
    for (f, (obs, fid)) in frames.iter().zip(ids).enumerate() {
        for (o, id) in obs.iter().zip(fid) {
            if let Some(id) = id {
                seen.entry(*id).or_default().push((f, o));
            }
        }
    }
    let at = |o: &Observation| {
        let e = o.max - o.min;
        (0.5 * (o.min + o.max), e.x.max(e.y))
    };
    let mean_look = |v: &[(usize, &Observation)]| -> Option<Look> {
        let looks: Vec<Look> = v.iter().filter_map(|(_, o)| o.look).collect();
        (!looks.is_empty()).then(|| super::mean_look(&looks))
    };
    seen.iter()
        .filter_map(|(id, v)| {
            let (first, last) = (v.first()?, v.last()?);
            let n = v.len().min(5);
            Some(Ends {
                id: *id,
                first: first.0,
                last: last.0,
                first_at: at(first.1),
                last_at: at(last.1),
                first_look: mean_look(&v[..n])?,
                last_look: mean_look(&v[v.len() - n..])?,
            })
        })
        .collect()
}
