//! Associating people across frames into tracks with stable ids (the paper's per-person index n
//! of M_nt and V_nt needs them): each frame's detections are matched to the live tracks by the
//! Hungarian algorithm (`pathfinding::kuhn_munkres`) on a similarity of box overlap and keypoint
//! agreement (an OKS-like score on the landmarks both see), against where each track's person is
//! predicted to be (constant velocity); a track survives `memory` frames without a match
//! (occlusion) and keeps its id when the person comes back. After the last frame, `stitch` joins
//! tracklets that are one person lost for longer than that (the detector misses a person for a
//! second or two more often than people swap places).

use glam::DVec2;
use pathfinding::prelude::{Matrix, kuhn_munkres};

/// What the tracker needs of a person in one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    pub min: DVec2,
    pub max: DVec2,
    /// Landmarks in image pixels and their visibility (0…1).
    pub keypoints: Vec<(DVec2, f32)>,
}

impl Observation {
    /// Mean over the landmarks both see of exp(−d² / 2(κ s)²), s the box diagonal.
    fn keypoint_similarity(&self, o: &Observation) -> f64 {
        let s = (self.max - self.min)
            .length()
            .max((o.max - o.min).length())
            .max(1.0);
        let kappa = 0.1;
        let (mut sum, mut n) = (0.0, 0.0);
        for ((p, vp), (q, vq)) in self.keypoints.iter().zip(&o.keypoints) {
            if *vp > 0.5 && *vq > 0.5 {
                sum += (-(*p - *q).length_squared() / (2.0 * (kappa * s).powi(2))).exp();
                n += 1.0;
            }
        }
        if n > 0.0 { sum / n } else { 0.0 }
    }

    fn similarity(&self, o: &Observation) -> f64 {
        0.5 * super::box_iou((self.min, self.max), (o.min, o.max))
            + 0.5 * self.keypoint_similarity(o)
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackerParams {
    /// Frames a track waits for its person without a match.
    pub memory: usize,
    /// Matches below this similarity start a new track instead.
    pub min_similarity: f64,
}

impl Default for TrackerParams {
    fn default() -> Self {
        Self {
            memory: 15,
            min_similarity: 0.2,
        }
    }
}

struct Live {
    id: u32,
    last: Observation,
    /// Box-centre motion per frame, for predicting where a hidden person is.
    velocity: DVec2,
    missed: usize,
}

impl Live {
    /// The last observation moved on by the velocity to the current frame.
    fn predicted(&self) -> Observation {
        let shift = self.velocity * (self.missed + 1) as f64;
        Observation {
            min: self.last.min + shift,
            max: self.last.max + shift,
            keypoints: self
                .last
                .keypoints
                .iter()
                .map(|(p, v)| (*p + shift, *v))
                .collect(),
        }
    }
}

fn centre(o: &Observation) -> DVec2 {
    0.5 * (o.min + o.max)
}

/// Frame-by-frame tracker.
pub struct Tracker {
    params: TrackerParams,
    live: Vec<Live>,
    next_id: u32,
}

impl Tracker {
    pub fn new(params: TrackerParams) -> Self {
        Self {
            params,
            live: Vec::new(),
            next_id: 0,
        }
    }

    /// The id of each of this frame's observations.
    pub fn update(&mut self, observations: &[Observation]) -> Vec<u32> {
        let (nt, no) = (self.live.len(), observations.len());
        let mut ids: Vec<Option<u32>> = vec![None; no];
        let mut matched = vec![false; nt];
        if nt > 0 && no > 0 {
            let n = nt.max(no);
            // Integer weights for the exact Hungarian solver; padding rows/columns weigh 0.
            let mut w = Matrix::new(n, n, 0i64);
            for (t, live) in self.live.iter().enumerate() {
                let predicted = live.predicted();
                for (o, obs) in observations.iter().enumerate() {
                    w[(t, o)] = (predicted.similarity(obs) * 1e6).round() as i64;
                }
            }
            let (_, assignment) = kuhn_munkres(&w);
            for (t, &o) in assignment.iter().enumerate().take(nt) {
                if o < no && w[(t, o)] as f64 / 1e6 >= self.params.min_similarity {
                    let live = &mut self.live[t];
                    ids[o] = Some(live.id);
                    matched[t] = true;
                    live.velocity =
                        (centre(&observations[o]) - centre(&live.last)) / (live.missed + 1) as f64;
                    live.last = observations[o].clone();
                    live.missed = 0;
                }
            }
        }
        for (live, m) in self.live.iter_mut().zip(&matched) {
            if !m {
                live.missed += 1;
            }
        }
        let memory = self.params.memory;
        self.live.retain(|l| l.missed <= memory);
        ids.iter()
            .zip(observations)
            .map(|(id, obs)| {
                id.unwrap_or_else(|| {
                    let id = self.next_id;
                    self.next_id += 1;
                    self.live.push(Live {
                        id,
                        last: obs.clone(),
                        velocity: DVec2::ZERO,
                        missed: 0,
                    });
                    id
                })
            })
            .collect()
    }
}

/// A tracklet's two ends: first and last frame, the person's box centre and size there, and
/// their look there (mean colour of the mask above and below the hips, 0–1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ends {
    pub id: u32,
    pub first: usize,
    pub last: usize,
    pub first_at: (DVec2, f64),
    pub last_at: (DVec2, f64),
    pub first_look: [f64; 6],
    pub last_look: [f64; 6],
}

/// Largest difference of looks (RMS over the six colour values) for two tracklets to be one person.
const MAX_LOOK: f64 = 0.08;

fn look_distance(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    (a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / 6.0).sqrt()
}

/// Joins tracklets across gaps of up to `max_gap` frames: B can continue A when B starts after A
/// ends, their sizes agree within 1.5×, B's first centre is within (0.5 + gap / 30) person sizes
/// of A's last one, and they look alike (clothes: `MAX_LOOK`). Candidate pairs are taken cheapest
/// first (size-relative distance plus the gap's share of `max_gap` plus the look difference in
/// units of `MAX_LOOK`), each tracklet continuing at most one and continued by at most one. Returns each joined tracklet's id → the id of the chain's first tracklet.
pub fn stitch(ends: &[Ends], max_gap: usize) -> std::collections::BTreeMap<u32, u32> {
    let mut pairs = Vec::new();
    for a in ends {
        for b in ends {
            if b.first <= a.last || b.first - a.last > max_gap {
                continue;
            }
            let gap = (b.first - a.last) as f64;
            let size = a.last_at.1.max(b.first_at.1).max(1.0);
            let ratio = a.last_at.1.max(1e-9) / b.first_at.1.max(1e-9);
            let d = (b.first_at.0 - a.last_at.0).length() / size;
            let look = look_distance(&a.last_look, &b.first_look);
            if (1.0 / 1.5..=1.5).contains(&ratio) && d <= 0.5 + gap / 30.0 && look <= MAX_LOOK {
                pairs.push((
                    d + gap / max_gap.max(1) as f64 + look / MAX_LOOK,
                    a.id,
                    b.id,
                ));
            }
        }
    }
    pairs.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut next: std::collections::BTreeMap<u32, u32> = Default::default();
    let mut prev: std::collections::BTreeMap<u32, u32> = Default::default();
    for (_, a, b) in pairs {
        if !next.contains_key(&a) && !prev.contains_key(&b) {
            next.insert(a, b);
            prev.insert(b, a);
        }
    }
    let mut out = std::collections::BTreeMap::new();
    for &b in prev.keys() {
        let mut root = b;
        while let Some(&p) = prev.get(&root) {
            root = p;
        }
        out.insert(b, root);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tracklets_of_one_person_lost_for_a_while_are_joined_and_others_are_not() {
        let e = |id, first, last, a: (f64, f64), b: (f64, f64)| Ends {
            id,
            first,
            last,
            first_at: (DVec2::new(a.0, a.1), 300.0),
            last_at: (DVec2::new(b.0, b.1), 300.0),
            first_look: [0.5; 6],
            last_look: [0.5; 6],
        };
        let ends = [
            e(0, 0, 100, (50.0, 200.0), (340.0, 150.0)),
            e(1, 0, 300, (260.0, 180.0), (330.0, 230.0)),
            e(2, 120, 170, (300.0, 190.0), (290.0, 210.0)), // 0 lost for 20 frames, 55 px on
            e(3, 180, 260, (320.0, 240.0), (270.0, 200.0)), // then 2 for 10
            e(4, 200, 210, (900.0, 200.0), (905.0, 200.0)), // someone else, far away
            e(5, 400, 420, (275.0, 205.0), (280.0, 205.0)), // too long after anyone
        ];
        let m = stitch(&ends, 45);
        assert_eq!(m.into_iter().collect::<Vec<_>>(), vec![(2, 0), (3, 0)]);
        // Someone in other trousers where person 0 was lost is not person 0 (but may still be
        // continued by tracklet 3, whose look at its start is that tracklet's at its end).
        let mut other = ends;
        other[2].first_look = [0.5, 0.5, 0.5, 0.2, 0.2, 0.6];
        assert_eq!(
            stitch(&other, 45).into_iter().collect::<Vec<_>>(),
            vec![(3, 2)]
        );
    }

    fn person(x: f64, y: f64) -> Observation {
        let keypoints = (0..10)
            .map(|k| (DVec2::new(x + 3.0 * k as f64, y + 10.0 * k as f64), 0.9))
            .collect();
        Observation {
            min: DVec2::new(x - 20.0, y - 10.0),
            max: DVec2::new(x + 50.0, y + 110.0),
            keypoints,
        }
    }

    #[test]
    fn two_people_crossing_keep_their_ids_through_an_occlusion() {
        let mut t = Tracker::new(TrackerParams::default());
        let mut seen: Vec<Vec<u32>> = Vec::new();
        for f in 0..40 {
            let (a, b) = (
                person(50.0 + 4.0 * f as f64, 100.0),
                person(300.0 - 4.0 * f as f64, 100.0),
            );
            // Person b is hidden for frames 18–25 (behind a), and the detector lists them in
            // either order.
            let obs = if (18..26).contains(&f) {
                vec![a.clone()]
            } else if f % 2 == 0 {
                vec![a.clone(), b.clone()]
            } else {
                vec![b.clone(), a.clone()]
            };
            let ids = t.update(&obs);
            let (ia, ib) = if (18..26).contains(&f) {
                (ids[0], u32::MAX)
            } else if f % 2 == 0 {
                (ids[0], ids[1])
            } else {
                (ids[1], ids[0])
            };
            seen.push(vec![ia, ib]);
        }
        assert!(seen.iter().all(|s| s[0] == 0), "{seen:?}");
        assert!(
            seen.iter().filter(|s| s[1] != u32::MAX).all(|s| s[1] == 1),
            "{seen:?}"
        );
        // Someone new far away gets a new id.
        assert_eq!(
            t.update(&[person(50.0 + 160.0, 100.0), person(900.0, 400.0)]),
            vec![0, 2]
        );
    }
}
