//! Associating people across frames into tracks with stable ids (the paper's per-person index n
//! of M_nt and V_nt needs them), after ByteTrack (Zhang et al., ECCV 2022) with DeepSORT's motion
//! model (Wojke et al., ICIP 2017):
//! - a Kalman filter per track over the box centre and size with constant velocity (four
//!   independent position/velocity filters: the model's covariances are diagonal per coordinate,
//!   noise proportional to the box height), whose prediction gates matches by Mahalanobis distance
//!   of the box's centre or of its top or bottom edge (a person hidden from the waist down keeps
//!   their head where it was), and which starts afresh when the box's height jumps;
//! - two association rounds per frame, each an exact assignment (Hungarian, `pathfinding`):
//!   confident detections first, against every live track, on a similarity that combines box IoU
//!   with the prediction, keypoint agreement (OKS), appearance (mean colour of the person's mask
//!   above and below the hips, compared on the halves both show) and the Kalman likelihood; then
//!   the low-score detections against the tracks still unmatched, on box IoU (a person half
//!   hidden scores low but is still there; one lost for a while must also look like themselves);
//! - tracks are tentative until seen `confirm_frames` frames in a row (a spurious detection dies
//!   there), kept `max_lost_frames` after their person is lost, and re-identified by appearance
//!   and predicted position when the person comes back (a person missed for only a few frames is
//!   continued on the predicted box as if seen: their look changes more from frame to frame than
//!   a strict re-identification allows).
//!
//! After the last frame, `stitch` joins tracklets that are one person lost for longer than that.

use glam::DVec2;
use pathfinding::prelude::{Matrix, kuhn_munkres};

mod clip;
mod look;
pub use clip::track_clip;
pub use look::{Look, mean_look};

/// What the tracker needs of a person in one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    pub min: DVec2,
    pub max: DVec2,
    /// Landmarks in image pixels and their visibility (0…1).
    pub keypoints: Vec<(DVec2, f32)>,
    /// The detector's score (0…1), raised to `TrackerParams::high_score` where the landmark model
    /// confirms the person (`people::observation`): below that it only continues a track.
    pub score: f32,
    pub look: Option<Look>,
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

    fn iou(&self, o: &Observation) -> f64 {
        super::box_iou((self.min, self.max), (o.min, o.max))
    }

    /// The Kalman filter's measurement: box centre x, y, width, height.
    fn measurement(&self) -> [f64; 4] {
        let (c, e) = (0.5 * (self.min + self.max), self.max - self.min);
        [c.x, c.y, e.x.max(1.0), e.y.max(1.0)]
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackerParams {
    /// Detections at or above this score start tracks and take part in the first round.
    pub high_score: f32,
    /// Frames in a row a new track must be seen before it is confirmed.
    pub confirm_frames: usize,
    /// Frames a confirmed track waits for its person.
    pub max_lost_frames: usize,
    /// First-round matches below this similarity are refused.
    pub min_similarity: f64,
    /// Second-round matches (low-score detections) need at least this box IoU.
    pub low_iou: f64,
}

impl Default for TrackerParams {
    fn default() -> Self {
        Self {
            high_score: 0.35,
            confirm_frames: 3,
            // 5 s at 30 fps: a person walks behind a pillar or another person and comes back.
            max_lost_frames: 150,
            min_similarity: 0.25,
            low_iou: 0.4,
        }
    }
}

/// χ² quantile (2 degrees of freedom, 0.99): a box centre farther than this from the prediction
/// (squared Mahalanobis distance) is not the track's person. Only the centre is gated: a person
/// who bends, turns or walks behind a table changes the box's size far more than its centre, and
/// the size still counts through the IoU.
const GATE: f64 = 9.21;
/// Appearance scale of the similarity: looks this far apart (RMS, 0–1 colour) count e^−½.
const LOOK_SIGMA: f64 = 0.06;
/// A lost track is re-identified only by a person who looks like it.
const MAX_REID_LOOK: f64 = 0.1;
/// Frames a track may go unseen and still be continued on its predicted box alone, as a track
/// seen in the last frame is: a detector misses a person for a frame or two all the time, and
/// their look then changes with the frame's pose, light and crop (the hips' row splits it) as much
/// as between people; re-identification by look is for a person lost for longer.
const BRIEF_LOSS_FRAMES: usize = 5;
/// How well a briefly lost track's keypoints must fit the detection's to skip the look test: six
/// of seven returns of a walker after a miss scored 0.42–0.67, the person half hidden behind a
/// missed one 0.20 (rendered long and crowd, docs/MODELS.md).
const BRIEF_LOSS_OKS: f64 = 0.3;

/// Position and velocity of one box coordinate with its 2 × 2 covariance.
#[derive(Clone, Copy, Debug)]
struct Axis {
    x: f64,
    v: f64,
    p: [[f64; 2]; 2],
}

impl Axis {
    fn new(x: f64, pos_std: f64, vel_std: f64) -> Self {
        Self {
            x,
            v: 0.0,
            p: [[pos_std * pos_std, 0.0], [0.0, vel_std * vel_std]],
        }
    }

    /// One frame ahead, with process noise of these standard deviations.
    fn predict(&mut self, pos_std: f64, vel_std: f64) {
        self.x += self.v;
        let [[a, b], [_, d]] = self.p;
        let a = a + 2.0 * b + d + pos_std * pos_std;
        let b = b + d;
        let d = d + vel_std * vel_std;
        self.p = [[a, b], [b, d]];
    }

    /// Squared Mahalanobis distance of a measurement of variance `r`.
    fn distance2(&self, z: f64, r: f64) -> f64 {
        (z - self.x).powi(2) / (self.p[0][0] + r)
    }

    fn update(&mut self, z: f64, r: f64) {
        let s = self.p[0][0] + r;
        let (k0, k1) = (self.p[0][0] / s, self.p[1][0] / s);
        let innovation = z - self.x;
        self.x += k0 * innovation;
        self.v += k1 * innovation;
        let [[a, b], [_, d]] = self.p;
        self.p = [
            [(1.0 - k0) * a, (1.0 - k0) * b],
            [(1.0 - k0) * b, d - k1 * b],
        ];
    }
}

/// Per-frame factor on a lost track's velocity.
const LOST_VELOCITY_DECAY: f64 = 0.9;

// DeepSORT's noise model: standard deviations proportional to the box height.
const POS_STD: f64 = 1.0 / 20.0;
const VEL_STD: f64 = 1.0 / 160.0;

#[derive(Clone, Debug)]
struct Track {
    id: u32,
    /// Centre x, centre y, width, height.
    axes: [Axis; 4],
    last: Observation,
    look: Option<Look>,
    hits: usize,
    confirmed: bool,
    /// Frames since the person was last matched (0: seen in the last frame).
    missed: usize,
}

impl Track {
    fn height(&self) -> f64 {
        self.axes[3].x.max(1.0)
    }

    fn predicted(&self) -> Observation {
        let c = DVec2::new(self.axes[0].x, self.axes[1].x);
        let half = 0.5 * DVec2::new(self.axes[2].x.max(1.0), self.axes[3].x.max(1.0));
        let shift = c - 0.5 * (self.last.min + self.last.max);
        Observation {
            min: c - half,
            max: c + half,
            keypoints: self
                .last
                .keypoints
                .iter()
                .map(|(p, v)| (*p + shift, *v))
                .collect(),
            score: self.last.score,
            look: self.look,
        }
    }

    fn measurement_variance(&self) -> f64 {
        (POS_STD * self.height()).powi(2)
    }

    /// Squared Mahalanobis distance of `o`'s box from the prediction: of its centre, or of the
    /// centre of its top or bottom edge where that is nearer. A person hidden from the waist down
    /// behind someone nearer, or whose legs leave the frame's bottom edge, keeps the top of their
    /// box (the head), and one seen only below the waist its bottom (the feet), while its centre
    /// jumps by half the lost height: on the simulated crowd (seed 2) a person's box went from
    /// 237 px to 73 px tall in one frame, its centre 66 px up, past any gate on the centre alone.
    fn distance2(&self, o: &Observation) -> f64 {
        let r = self.measurement_variance();
        let [x, y, _, _] = o.measurement();
        let (cy, half) = (self.axes[1].x, 0.5 * self.height());
        let vertical =
            |z: f64, predicted: f64| (z - predicted).powi(2) / (self.axes[1].p[0][0] + r);
        let along = vertical(y, cy)
            .min(vertical(o.min.y, cy - half))
            .min(vertical(o.max.y, cy + half));
        self.axes[0].distance2(x, r) + along
    }

    /// How much `o` looks like this track's person, 0…1 (high-score round).
    fn similarity(&self, o: &Observation) -> Option<f64> {
        let d2 = self.distance2(o);
        if d2 > GATE {
            return None;
        }
        let p = self.predicted();
        let oks = p.keypoint_similarity(o);
        // Without a half both show, the look says nothing either way (as without a look).
        let look = match self.look_distance(o) {
            Some(d) => {
                if self.missed > 0 && !self.brief_loss(oks) && d > MAX_REID_LOOK {
                    return None;
                }
                (-0.5 * (d / LOOK_SIGMA).powi(2)).exp()
            }
            None => 0.5,
        };
        Some(0.35 * p.iou(o) + 0.25 * oks + 0.25 * look + 0.15 * (-0.5 * d2 / 2.0).exp())
    }

    /// A person missed for a frame or two comes back in about the pose they left in: their
    /// keypoints fit the prediction (`oks` ≥ `BRIEF_LOSS_OKS`) and they are continued without the
    /// look test. Someone else half hidden near them, as large and as coloured, does not.
    fn brief_loss(&self, oks: f64) -> bool {
        self.missed <= BRIEF_LOSS_FRAMES && oks >= BRIEF_LOSS_OKS
    }

    /// How far `o`'s look is from this track's; `None` where either has none or they share no
    /// half.
    fn look_distance(&self, o: &Observation) -> Option<f64> {
        self.look.zip(o.look).and_then(|(a, b)| a.distance(&b))
    }

    fn predict(&mut self) {
        let h = self.height();
        for a in &mut self.axes {
            // A person no one sees is more likely to have stopped behind whatever hides them than
            // to walk on at the speed they had: the velocity decays while the uncertainty grows.
            if self.missed > 0 {
                a.v *= LOST_VELOCITY_DECAY;
            }
            a.predict(POS_STD * h, VEL_STD * h);
        }
    }

    fn update(&mut self, o: &Observation, crowded: bool) {
        let z = o.measurement();
        let ratio = z[3] / self.height();
        if (1.0 / MAX_HEIGHT_STEP..=MAX_HEIGHT_STEP).contains(&ratio) {
            let r = self.measurement_variance();
            for (a, z) in self.axes.iter_mut().zip(z) {
                a.update(z, r);
            }
        } else {
            // The box now spans another part of the person (hidden to the chest, or whole
            // again): filtered, the jump would become a velocity the person does not have.
            // Start the box afresh, keeping the person's sideways speed.
            let v = self.axes[0].v;
            self.axes = fresh_axes(z);
            self.axes[0].v = v;
        }
        // A look taken while someone overlaps the person mixes the two: keep the old one.
        if !crowded && let Some(l) = o.look {
            self.look = Some(match self.look {
                Some(old) => old.blend(&l, 0.1),
                None => l,
            });
        }
        self.last = o.clone();
        self.hits += 1;
        self.missed = 0;
    }
}

/// The filter of a box first seen at `z` (centre x, y, width, height): DeepSORT's initial
/// uncertainty, twice the position noise and ten times the velocity noise.
fn fresh_axes(z: [f64; 4]) -> [Axis; 4] {
    let h = z[3];
    std::array::from_fn(|k| Axis::new(z[k], 2.0 * POS_STD * h, 10.0 * VEL_STD * h))
}

/// Largest factor by which a box's height may change from the prediction and still be filtered
/// as the same extent of the person.
const MAX_HEIGHT_STEP: f64 = 1.5;

/// Frame-by-frame tracker.
pub struct Tracker {
    params: TrackerParams,
    tracks: Vec<Track>,
    next_id: u32,
    confirmed: std::collections::BTreeSet<u32>,
}

/// Best assignment of rows to columns by `weight` (None: not allowed); pairs (row, column).
fn assign(
    rows: usize,
    cols: usize,
    weight: impl Fn(usize, usize) -> Option<f64>,
) -> Vec<(usize, usize)> {
    if rows == 0 || cols == 0 {
        return Vec::new();
    }
    let n = rows.max(cols);
    // Integer weights for the exact solver; forbidden and padding pairs weigh 0 and are dropped.
    let mut w = Matrix::new(n, n, 0i64);
    for r in 0..rows {
        for c in 0..cols {
            if let Some(s) = weight(r, c) {
                w[(r, c)] = 1 + (s * 1e6).round() as i64;
            }
        }
    }
    let (_, assignment) = kuhn_munkres(&w);
    assignment
        .iter()
        .enumerate()
        .filter(|&(r, &c)| r < rows && c < cols && w[(r, c)] > 0)
        .map(|(r, &c)| (r, c))
        .collect()
}

/// Someone else's box overlaps observation `o`'s: its look is mixed.
fn crowded(observations: &[Observation], o: usize) -> bool {
    observations
        .iter()
        .enumerate()
        .any(|(q, other)| q != o && other.iou(&observations[o]) > 0.1)
}

impl Tracker {
    pub fn new(params: TrackerParams) -> Self {
        Self {
            params,
            tracks: Vec::new(),
            next_id: 0,
            confirmed: Default::default(),
        }
    }

    /// The id of each of this frame's observations; `None` for a low-score one that continues no
    /// track (it is not a person, or not one we know).
    pub fn update(&mut self, observations: &[Observation]) -> Vec<Option<u32>> {
        let p = self.params;
        for t in &mut self.tracks {
            t.predict();
        }
        let mut ids: Vec<Option<u32>> = vec![None; observations.len()];
        let mut matched = vec![false; self.tracks.len()];
        let high: Vec<usize> = (0..observations.len())
            .filter(|&o| observations[o].score >= p.high_score)
            .collect();
        for (t, o) in self.associate(observations, &high) {
            let c = crowded(observations, o);
            let track = &mut self.tracks[t];
            track.update(&observations[o], c);
            track.confirmed |= track.hits >= p.confirm_frames;
            if track.confirmed {
                self.confirmed.insert(track.id);
            }
            matched[t] = true;
            ids[o] = Some(track.id);
        }
        for (t, m) in self.tracks.iter_mut().zip(&matched) {
            if !m {
                t.missed += 1;
            }
        }
        // A tentative track that misses a frame was no one; a confirmed one waits.
        self.tracks
            .retain(|t| t.missed == 0 || (t.confirmed && t.missed <= p.max_lost_frames));
        for &o in &high {
            if ids[o].is_none() {
                ids[o] = Some(self.start_track(&observations[o], crowded(observations, o)));
            }
        }
        ids
    }

    /// ByteTrack's two rounds: (track, observation) pairs of the confident observations `high`
    /// by similarity, then of the low-score ones with the tracks still open by box overlap.
    fn associate(&self, observations: &[Observation], high: &[usize]) -> Vec<(usize, usize)> {
        let p = self.params;
        let low: Vec<usize> = (0..observations.len())
            .filter(|&o| observations[o].score < p.high_score)
            .collect();
        let tracks = &self.tracks;
        let first = assign(tracks.len(), high.len(), |t, c| {
            tracks[t]
                .similarity(&observations[high[c]])
                .filter(|s| *s >= p.min_similarity)
        });
        let mut pairs: Vec<(usize, usize)> = first.into_iter().map(|(t, c)| (t, high[c])).collect();
        let open: Vec<usize> = (0..tracks.len())
            .filter(|t| {
                !pairs.iter().any(|(m, _)| m == t)
                    && (tracks[*t].missed == 0 || tracks[*t].confirmed)
            })
            .collect();
        // A lost person seen again only faintly (half hidden) must also look like themselves.
        let second = assign(open.len(), low.len(), |t, c| {
            let (track, o) = (&tracks[open[t]], &observations[low[c]]);
            let iou = track.predicted().iou(o);
            let looks_alike =
                track.missed == 0 || track.look_distance(o).is_some_and(|d| d <= MAX_REID_LOOK);
            (iou >= p.low_iou && track.distance2(o) <= GATE && looks_alike).then_some(iou)
        });
        pairs.extend(second.into_iter().map(|(t, c)| (open[t], low[c])));
        pairs
    }

    /// A new (tentative) track for `obs`; its look is not kept when someone overlaps it.
    fn start_track(&mut self, obs: &Observation, crowded: bool) -> u32 {
        let p = self.params;
        let z = obs.measurement();
        let id = self.next_id;
        self.next_id += 1;
        self.tracks.push(Track {
            id,
            axes: fresh_axes(z),
            last: obs.clone(),
            look: if crowded { None } else { obs.look },
            hits: 1,
            confirmed: p.confirm_frames <= 1,
            missed: 0,
        });
        if p.confirm_frames <= 1 {
            self.confirmed.insert(id);
        }
        id
    }

    /// Confirmed tracks that this frame's `update` left unmatched although their person was seen
    /// in the frame before: where to look for them without a detection.
    pub fn just_missed(&self) -> Vec<u32> {
        self.tracks
            .iter()
            .filter(|t| t.confirmed && t.missed == 1)
            .map(|t| t.id)
            .collect()
    }

    /// Records `o` as this frame's observation of track `id` (found after `update`, without a
    /// detection), if its person looks like the track's; returns whether it was taken.
    pub fn continue_track(&mut self, id: u32, o: &Observation) -> bool {
        let Some(t) = self.tracks.iter_mut().find(|t| t.id == id) else {
            return false;
        };
        let alike = t.look_distance(o).is_none_or(|d| d <= MAX_REID_LOOK);
        // Its look is not learnt from: a region carried over from the last frame may have slid
        // onto whoever hides the person.
        if alike && t.distance2(o) <= GATE {
            t.update(o, true);
        }
        alike && t.missed == 0
    }

    /// The ids of every track confirmed so far; the others' frames were spurious detections.
    pub fn confirmed(&self) -> &std::collections::BTreeSet<u32> {
        &self.confirmed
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
    pub first_look: Look,
    pub last_look: Look,
}

/// Largest difference of looks (RMS over the colour values of the halves both show) for two
/// tracklets to be one person.
const MAX_LOOK: f64 = 0.08;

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
            // Looks that share no half cannot vouch for one person.
            let Some(look) = a.last_look.distance(&b.first_look) else {
                continue;
            };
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
mod tests;
