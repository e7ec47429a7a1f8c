//! Track edits a QA user makes in the app (or with `--set edits.…`): split a track at a frame (an
//! identity swap), merge two tracks (one person in two pieces), delete a track (a false
//! detection), and mark frames bad (no body is trusted there: calibration (Eq. 5–6) gets no
//! observation and placement fills the frame as a gap, so refinement treats it as interpolated).
//! They are applied to the camera-frame tracks the bodies stage writes, in the order split →
//! merge → delete → bad frames; each id names a track as it is after the steps before. The id
//! changes are kept so that instance masks (value = id + 1) can be renamed the same way where a
//! stage pairs a mask with a body.

use serde::{Deserialize, Serialize};

use crate::core::BodyTrack;

/// The `[edits]` table (docs/CONFIG.md).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct TrackEdits {
    /// `[track, frame]`: the track's rows from `frame` on become a new track (the next free id).
    pub split: Vec<[u32; 2]>,
    /// `[keep, absorb]`: `absorb`'s rows join `keep` (where `keep` has none), `absorb` goes.
    pub merge: Vec<[u32; 2]>,
    /// Tracks removed.
    pub delete: Vec<u32>,
    /// Frames whose bodies are dropped from every track.
    pub bad_frames: Vec<usize>,
}

/// One renaming of an id, from a frame on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct IdChange {
    pub from: u32,
    pub to: u32,
    pub first_frame: usize,
}

/// What applying the edits did.
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct EditReport {
    pub id_changes: Vec<IdChange>,
    /// The ids split created, in the order of `split`.
    pub new_ids: Vec<u32>,
    pub rows_dropped_bad_frames: usize,
}

impl EditReport {
    /// The id a mask pixel of `id` at `frame` has after the edits.
    pub fn rename(&self, id: u32, frame: usize) -> u32 {
        self.id_changes.iter().fold(id, |id, c| {
            if id == c.from && frame >= c.first_frame {
                c.to
            } else {
                id
            }
        })
    }
}

fn ids(tracks: &[BodyTrack]) -> String {
    tracks
        .iter()
        .map(|t| t.id.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

impl TrackEdits {
    pub fn is_empty(&self) -> bool {
        self.split.is_empty()
            && self.merge.is_empty()
            && self.delete.is_empty()
            && self.bad_frames.is_empty()
    }

    /// Applies the edits; an id that names no track is an error that says which.
    pub fn apply(
        &self,
        mut tracks: Vec<BodyTrack>,
    ) -> Result<(Vec<BodyTrack>, EditReport), String> {
        let mut report = EditReport::default();
        for &[id, frame] in &self.split {
            split(&mut tracks, id, frame as usize, &mut report)?;
        }
        for &[keep, absorb] in &self.merge {
            merge(&mut tracks, keep, absorb, &mut report)?;
        }
        for &id in &self.delete {
            let Some(i) = tracks.iter().position(|t| t.id == id) else {
                return Err(format!(
                    "edits.delete: no track {id} (tracks: {})",
                    ids(&tracks)
                ));
            };
            tracks.remove(i);
        }
        if !self.bad_frames.is_empty() {
            for t in &mut tracks {
                let before = t.len();
                t.retain_frames(|f| !self.bad_frames.contains(&f));
                report.rows_dropped_bad_frames += before - t.len();
            }
            tracks.retain(|t| !t.is_empty());
        }
        tracks.sort_by_key(|t| t.id);
        Ok((tracks, report))
    }
}

/// Track `id`'s rows from `frame` on become a new track (the next free id).
fn split(
    tracks: &mut Vec<BodyTrack>,
    id: u32,
    frame: usize,
    report: &mut EditReport,
) -> Result<(), String> {
    let next = tracks.iter().map(|t| t.id + 1).max().unwrap_or(0);
    let Some(t) = tracks.iter_mut().find(|t| t.id == id) else {
        return Err(format!(
            "edits.split: no track {id} (tracks: {})",
            ids(tracks)
        ));
    };
    let at = t.frame_ids.partition_point(|&f| f < frame);
    if at == 0 || at == t.len() {
        return Err(format!(
            "edits.split: track {id} has frames {}–{}; splitting at {frame} leaves one side empty",
            t.frame_ids.first().copied().unwrap_or(0),
            t.frame_ids.last().copied().unwrap_or(0)
        ));
    }
    let tail = BodyTrack {
        id: next,
        frame_ids: t.frame_ids.split_off(at),
        params: t.params.split_off(at),
        interpolated: t.interpolated.split_off(at.min(t.interpolated.len())),
    };
    tracks.push(tail);
    report.id_changes.push(IdChange {
        from: id,
        to: next,
        first_frame: frame,
    });
    report.new_ids.push(next);
    Ok(())
}

/// Track `absorb`'s rows join track `keep` where `keep` has none.
fn merge(
    tracks: &mut Vec<BodyTrack>,
    keep: u32,
    absorb: u32,
    report: &mut EditReport,
) -> Result<(), String> {
    if keep == absorb {
        return Err(format!(
            "edits.merge: [{keep}, {absorb}] merges a track with itself"
        ));
    }
    let Some(ai) = tracks.iter().position(|t| t.id == absorb) else {
        return Err(format!(
            "edits.merge: no track {absorb} (tracks: {})",
            ids(tracks)
        ));
    };
    if !tracks.iter().any(|t| t.id == keep) {
        return Err(format!(
            "edits.merge: no track {keep} (tracks: {})",
            ids(tracks)
        ));
    }
    let a = tracks.remove(ai);
    let Some(k) = tracks.iter_mut().find(|t| t.id == keep) else {
        return Err(format!("edits.merge: no track {keep}"));
    };
    let mut rows: Vec<(usize, crate::core::BodyParams, bool)> = (0..k.len())
        .map(|i| {
            (
                k.frame_ids[i],
                k.params[i].clone(),
                k.interpolated.get(i).copied().unwrap_or(false),
            )
        })
        .collect();
    for i in 0..a.len() {
        if k.frame_ids.binary_search(&a.frame_ids[i]).is_err() {
            rows.push((
                a.frame_ids[i],
                a.params[i].clone(),
                a.interpolated.get(i).copied().unwrap_or(false),
            ));
        }
    }
    rows.sort_by_key(|r| r.0);
    k.frame_ids = rows.iter().map(|r| r.0).collect();
    k.params = rows.iter().map(|r| r.1.clone()).collect();
    k.interpolated = rows.iter().map(|r| r.2).collect();
    report.id_changes.push(IdChange {
        from: absorb,
        to: keep,
        first_frame: 0,
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::BodyParams;

    fn track(id: u32, frames: std::ops::Range<usize>) -> BodyTrack {
        let n = frames.len();
        BodyTrack {
            id,
            frame_ids: frames.collect(),
            params: (0..n)
                .map(|i| BodyParams {
                    transl: glam::DVec3::new(id as f64, i as f64, 0.0),
                    ..Default::default()
                })
                .collect(),
            interpolated: vec![false; n],
        }
    }

    #[test]
    fn split_then_merge_then_delete_then_bad_frames() {
        // Track 0 swaps identity with track 1 at frame 10: split both, merge crosswise.
        let tracks = vec![track(0, 0..20), track(1, 0..20), track(2, 5..8)];
        let edits = TrackEdits {
            split: vec![[0, 10], [1, 10]],
            merge: vec![[0, 4], [1, 3]],
            delete: vec![2],
            bad_frames: vec![0, 15],
        };
        let (out, report) = edits.apply(tracks).expect("valid edits");
        assert_eq!(report.new_ids, vec![3, 4]);
        assert_eq!(out.iter().map(|t| t.id).collect::<Vec<_>>(), vec![0, 1]);
        // Track 0: its own frames 1–9 (0 is bad), then old track 1's 10–19 without 15.
        let t0 = &out[0];
        assert_eq!(
            t0.frame_ids,
            (1..10).chain(10..15).chain(16..20).collect::<Vec<_>>()
        );
        assert_eq!(t0.params[0].transl.x, 0.0);
        assert_eq!(
            t0.params[9].transl.x, 1.0,
            "frame 10 of track 0 is old track 1's"
        );
        assert_eq!(report.rows_dropped_bad_frames, 4);
        // Masks follow: old id 1 at frame 12 is track 0 now, at frame 3 still 1.
        assert_eq!(report.rename(1, 12), 0);
        assert_eq!(report.rename(1, 3), 1);
        assert_eq!(report.rename(0, 12), 1);
        assert_eq!(report.rename(2, 6), 2);
    }

    #[test]
    fn bad_ids_and_empty_splits_are_named() {
        let tracks = vec![track(0, 0..5)];
        let e = TrackEdits {
            delete: vec![7],
            ..Default::default()
        }
        .apply(tracks.clone())
        .unwrap_err();
        assert!(e.contains("edits.delete: no track 7 (tracks: 0)"), "{e}");
        let e = TrackEdits {
            split: vec![[0, 0]],
            ..Default::default()
        }
        .apply(tracks.clone())
        .unwrap_err();
        assert!(e.contains("leaves one side empty"), "{e}");
        let e = TrackEdits {
            merge: vec![[0, 0]],
            ..Default::default()
        }
        .apply(tracks)
        .unwrap_err();
        assert!(e.contains("itself"), "{e}");
    }
}
