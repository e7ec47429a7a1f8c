//! How well the people stage found and followed each true person (`people.*` in metrics.json),
//! the way the multi-object-tracking literature scores it, on instance masks instead of boxes:
//! in each frame an estimated person matches a true one when their masks overlap with IoU ≥ 0.5
//! (unique, since masks of one frame do not overlap). Then
//! - IDF1, IDP, IDR (Ristani et al., ECCV 2016 workshops): the one-to-one map between true and
//!   estimated identities that maximises the frames where they match (IDTP), over the whole clip;
//!   IDF1 = 2·IDTP / (true detections + estimated detections);
//! - identity switches (CLEAR MOT, Bernardin & Stiefelhagen 2008): a true person matched to another
//!   estimated id than at their last match;
//! - coverage: the fraction of a true person's visible frames in which their mapped track matches
//!   them (mean and worst over the people);
//! - tracks: estimated identities present in at least `MIN_TRACK_FRAMES` frames.
//!
//! A true person counts in a frame when at least `MIN_VISIBLE` of the frame is theirs; an
//! estimate that matches a person below that is ignored (neither right nor wrong), as MOT
//! benchmarks ignore heavily occluded targets.

use std::collections::BTreeMap;

use pathfinding::prelude::{Matrix, kuhn_munkres};

use crate::core::InstanceMask;

/// Fraction of the frame a true person must cover to count as visible.
pub const MIN_VISIBLE: f64 = 0.01;
/// Frames a track must be present in to count in `people.tracks` (as the real-clip check counts).
pub const MIN_TRACK_FRAMES: usize = 10;
const MATCH_IOU: f64 = 0.5;

/// Per-frame matches accumulated over a clip.
#[derive(Debug, Default)]
pub struct IdentityAccumulator {
    /// (true id, estimated id) → frames they match.
    pairs: BTreeMap<(u16, u16), usize>,
    /// Frames each true person is visible in, each estimated id counted in.
    truth_frames: BTreeMap<u16, usize>,
    est_frames: BTreeMap<u16, usize>,
    /// Frames each estimated id is present in at all.
    est_present: BTreeMap<u16, usize>,
    last_match: BTreeMap<u16, u16>,
    switches: usize,
}

/// The scores of a clip.
#[derive(Clone, Debug, PartialEq)]
pub struct IdentityReport {
    pub idf1: f64,
    pub idp: f64,
    pub idr: f64,
    pub id_switches: usize,
    pub coverage_mean: f64,
    pub coverage_worst: f64,
    pub tracks: usize,
    pub true_people: usize,
}

impl IdentityAccumulator {
    /// One frame: the estimate's masks (resized to the truth's size) against the truth's.
    pub fn add(&mut self, est: &InstanceMask, truth: &InstanceMask) {
        let est = if (est.0.width, est.0.height) == (truth.0.width, truth.0.height) {
            est.clone()
        } else {
            InstanceMask(est.0.resize_nearest(truth.0.width, truth.0.height))
        };
        let mut inter: BTreeMap<(u16, u16), usize> = BTreeMap::new();
        let (mut area_t, mut area_e): (BTreeMap<u16, usize>, BTreeMap<u16, usize>) =
            Default::default();
        for (t, e) in truth.0.data.iter().zip(&est.0.data) {
            if *t > 0 {
                *area_t.entry(*t).or_default() += 1;
            }
            if *e > 0 {
                *area_e.entry(*e).or_default() += 1;
                if *t > 0 {
                    *inter.entry((*t, *e)).or_default() += 1;
                }
            }
        }
        let pixels = truth.0.data.len().max(1) as f64;
        let visible = |t: u16| {
            area_t
                .get(&t)
                .is_some_and(|a| *a as f64 >= MIN_VISIBLE * pixels)
        };
        let mut matched_est = Vec::new();
        let mut ignored_est = Vec::new();
        for (&(t, e), &n) in &inter {
            let union = area_t[&t] + area_e[&e] - n;
            if n as f64 >= MATCH_IOU * union as f64 {
                if visible(t) {
                    *self.pairs.entry((t, e)).or_default() += 1;
                    matched_est.push(e);
                    if let Some(last) = self.last_match.insert(t, e) {
                        self.switches += usize::from(last != e);
                    }
                } else {
                    ignored_est.push(e);
                }
            }
        }
        for &t in area_t.keys().filter(|t| visible(**t)) {
            *self.truth_frames.entry(t).or_default() += 1;
        }
        for &e in area_e.keys() {
            *self.est_present.entry(e).or_default() += 1;
            if !ignored_est.contains(&e) {
                *self.est_frames.entry(e).or_default() += 1;
            }
        }
    }

    pub fn finish(&self) -> IdentityReport {
        let truths: Vec<u16> = self.truth_frames.keys().copied().collect();
        let ests: Vec<u16> = self.est_frames.keys().copied().collect();
        let n = truths.len().max(ests.len());
        // The identity map of most matched frames: a maximum-weight assignment.
        let mut mapped: BTreeMap<u16, (u16, usize)> = BTreeMap::new();
        if n > 0 {
            let mut w = Matrix::new(n, n, 0i64);
            for (i, t) in truths.iter().enumerate() {
                for (j, e) in ests.iter().enumerate() {
                    w[(i, j)] = self.pairs.get(&(*t, *e)).copied().unwrap_or(0) as i64;
                }
            }
            let (_, assignment) = kuhn_munkres(&w);
            for (i, &j) in assignment.iter().enumerate() {
                if i < truths.len() && j < ests.len() && w[(i, j)] > 0 {
                    mapped.insert(truths[i], (ests[j], w[(i, j)] as usize));
                }
            }
        }
        let idtp: usize = mapped.values().map(|(_, n)| n).sum();
        let gt_total: usize = self.truth_frames.values().sum();
        let est_total: usize = self.est_frames.values().sum();
        let ratio = |a: usize, b: usize| if b > 0 { a as f64 / b as f64 } else { f64::NAN };
        let coverage: Vec<f64> = self
            .truth_frames
            .iter()
            .map(|(t, frames)| ratio(mapped.get(t).map_or(0, |(_, n)| *n), *frames))
            .collect();
        IdentityReport {
            idf1: ratio(2 * idtp, gt_total + est_total),
            idp: ratio(idtp, est_total),
            idr: ratio(idtp, gt_total),
            id_switches: self.switches,
            coverage_mean: if coverage.is_empty() {
                f64::NAN
            } else {
                coverage.iter().sum::<f64>() / coverage.len() as f64
            },
            coverage_worst: coverage.iter().copied().fold(f64::NAN, f64::min),
            tracks: self
                .est_present
                .values()
                .filter(|f| **f >= MIN_TRACK_FRAMES)
                .count(),
            true_people: truths.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::Grid;

    /// A 200 × 10 frame with people given as (id, first column, last column + 1).
    fn frame(people: &[(u16, usize, usize)]) -> InstanceMask {
        let mut g = Grid::new(200, 10, 0u16);
        for y in 0..10 {
            for &(id, a, b) in people {
                for x in a..b {
                    g.data[y * 200 + x] = id;
                }
            }
        }
        InstanceMask(g)
    }

    #[test]
    fn a_switch_and_a_fragment_cost_what_the_literature_says() {
        let mut acc = IdentityAccumulator::default();
        // Two true people over 20 frames. Person 1 is followed by track 5 for frames 0–9 and
        // track 6 for 10–19 (one switch); person 2 by track 7 throughout, but its mask is off
        // (IoU < 0.5) in frames 0–3; a ghost (track 9) in frames 0–1; a sliver of a third person
        // (below the visible fraction) matched by track 8: ignored.
        for f in 0..20 {
            let truth = frame(&[(1, 0, 20), (2, 40, 60), (3, 90, 90 + usize::from(f < 5))]);
            let p1 = if f < 10 { 5 } else { 6 };
            let p2 = if f < 4 { (7, 55, 75) } else { (7, 41, 60) };
            let mut est = vec![(p1, 0, 19), p2];
            if f < 2 {
                est.push((9, 70, 80));
            }
            if f < 5 {
                est.push((8, 90, 91));
            }
            acc.add(&frame(&est), &truth);
        }
        let r = acc.finish();
        assert_eq!(r.true_people, 2);
        assert_eq!(r.id_switches, 1);
        // IDTP: person 1 ↔ track 5 (10 frames), person 2 ↔ track 7 (16); the truth has 40 person-
        // frames, the estimate 10 + 10 + 20 + 2 = 42 (track 8's are ignored).
        assert!((r.idf1 - 2.0 * 26.0 / 82.0).abs() < 1e-12, "{}", r.idf1);
        assert!((r.coverage_mean - (10.0 / 20.0 + 16.0 / 20.0) / 2.0).abs() < 1e-12);
        assert!((r.coverage_worst - 0.5).abs() < 1e-12);
        // Tracks present in ≥ 10 frames: 5, 6, 7.
        assert_eq!(r.tracks, 3);
        // The estimate at another resolution is compared at the truth's.
        let mut half = IdentityAccumulator::default();
        let est = frame(&[(4, 0, 20)]);
        half.add(
            &InstanceMask(est.0.resize_nearest(100, 5)),
            &frame(&[(1, 0, 20)]),
        );
        assert_eq!(half.finish().idf1, 1.0);
    }
}
