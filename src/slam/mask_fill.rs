//! The people a detector missed for a few frames, kept out of the SLAM's static pixels anyway.
//! §3.2.3 takes the human pixels out of the BA's weights (Σ' = diag((1 − [M_i, M_j]) ⊙ w)), so a
//! person missing from M_t counts as static scene in frame t. Real detectors drop a person for a
//! frame or two (a turn, motion blur, an occluder passing), and a tracker reports a new person only
//! once it is confirmed; a person walking past the lens then fills much of a frame that the SLAM
//! reads as scene (docs/SLAM.md, "A view of nearly all people"). For the SLAM only, the mask of
//! frame t is the union of its people and of every track seen within `max_gap` frames of t but not
//! in t: where it is seen on both sides, its masks of the nearest frame before and after, each moved
//! to the centroid interpolated between the two (constant velocity, the tracker's own motion model);
//! where it is seen on one side only (it entered or left the view, or was not yet confirmed), its
//! nearest mask as it is. Calibration keeps the people's own masks: its S_nt must be a person's
//! pixels, not a guess.

use std::collections::BTreeMap;

use glam::DVec2;

use crate::core::{InstanceMask, Mask};

/// Each track's mask centroid (pixels) in each frame of a clip: which tracks a frame shows.
#[derive(Clone, Debug, Default)]
pub struct TrackSightings {
    frames: Vec<BTreeMap<u32, DVec2>>,
}

/// One track's pixels of frame `from`, moved by `shift` pixels, added to another frame's mask.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fill {
    pub track: u32,
    pub from: usize,
    pub shift: DVec2,
}

impl TrackSightings {
    /// The sightings of a clip from its frames' instance masks, in frame order.
    pub fn from_centroids(frames: Vec<BTreeMap<u32, DVec2>>) -> Self {
        Self { frames }
    }

    /// Frames in the clip.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Each track's centroid in one frame's instance mask.
    pub fn centroids(mask: &InstanceMask) -> BTreeMap<u32, DVec2> {
        let w = mask.0.width as usize;
        let mut sums: BTreeMap<u32, (DVec2, f64)> = BTreeMap::new();
        for (i, &v) in mask.0.data.iter().enumerate() {
            if v == 0 {
                continue;
            }
            let p = DVec2::new((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            let s = sums.entry(u32::from(v) - 1).or_insert((DVec2::ZERO, 0.0));
            s.0 += p;
            s.1 += 1.0;
        }
        sums.into_iter().map(|(t, (s, n))| (t, s / n)).collect()
    }

    /// What frame `t`'s SLAM mask adds: each track missing in `t` but seen within `max_gap`
    /// frames of it (see the module's text). Empty for `max_gap = 0`.
    pub fn fills(&self, t: usize, max_gap: usize) -> Vec<Fill> {
        let Some(here) = self.frames.get(t) else {
            return Vec::new();
        };
        let before = |track: u32| {
            (t.saturating_sub(max_gap)..t)
                .rev()
                .find_map(|j| Some((j, *self.frames.get(j)?.get(&track)?)))
        };
        let after = |track: u32| {
            (t + 1..=t.saturating_add(max_gap))
                .find_map(|k| Some((k, *self.frames.get(k)?.get(&track)?)))
        };
        let lo = t.saturating_sub(max_gap);
        let hi = t
            .saturating_add(max_gap)
            .min(self.frames.len().saturating_sub(1));
        let mut nearby: Vec<u32> = (lo..=hi)
            .filter_map(|j| self.frames.get(j))
            .flat_map(|f| f.keys().copied())
            .filter(|track| !here.contains_key(track))
            .collect();
        nearby.sort_unstable();
        nearby.dedup();
        let mut out = Vec::new();
        for track in nearby {
            match (before(track), after(track)) {
                (Some((j, cj)), Some((k, ck))) => {
                    let a = (t - j) as f64 / (k - j) as f64;
                    let at_t = cj.lerp(ck, a);
                    out.push(Fill {
                        track,
                        from: j,
                        shift: at_t - cj,
                    });
                    out.push(Fill {
                        track,
                        from: k,
                        shift: at_t - ck,
                    });
                }
                (Some((from, _)), None) | (None, Some((from, _))) => out.push(Fill {
                    track,
                    from,
                    shift: DVec2::ZERO,
                }),
                (None, None) => {}
            }
        }
        out
    }
}

/// Sets the pixels of `fill.track` in `source` (the instance mask of frame `fill.from`), moved by
/// `fill.shift` (rounded to whole pixels), in `people`; what moves out of the frame is dropped.
pub fn add_fill(people: &mut Mask, source: &InstanceMask, fill: &Fill) {
    let Ok(id) = u16::try_from(fill.track + 1) else {
        return;
    };
    let (w, h) = (people.width as i64, people.height as i64);
    let (sw, sh) = (source.0.width as i64, source.0.height as i64);
    let (dx, dy) = (fill.shift.x.round() as i64, fill.shift.y.round() as i64);
    for y in 0..sh {
        for x in 0..sw {
            if source.0.data[(y * sw + x) as usize] != id {
                continue;
            }
            let (tx, ty) = (x + dx, y + dy);
            if (0..w).contains(&tx) && (0..h).contains(&ty) {
                people.data[(ty * w + tx) as usize] = true;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::Grid;

    /// A 20 × 10 clip of one person, a 2 × 2 block whose left edge is at `x[t]` (`None`: missed).
    fn clip(xs: &[Option<u32>]) -> Vec<InstanceMask> {
        xs.iter()
            .map(|x| {
                let mut g = Grid::new(20, 10, 0u16);
                if let Some(x) = *x {
                    for (yy, xx) in [(4, x), (4, x + 1), (5, x), (5, x + 1)] {
                        g.data[yy * 20 + xx as usize] = 3;
                    }
                }
                InstanceMask(g)
            })
            .collect()
    }

    fn sightings(masks: &[InstanceMask]) -> TrackSightings {
        TrackSightings::from_centroids(masks.iter().map(TrackSightings::centroids).collect())
    }

    fn filled(masks: &[InstanceMask], t: usize, max_gap: usize) -> Mask {
        let mut m = masks[t].union();
        for f in sightings(masks).fills(t, max_gap) {
            add_fill(&mut m, &masks[f.from], &f);
        }
        m
    }

    fn set(m: &Mask) -> Vec<(usize, usize)> {
        (0..m.data.len())
            .filter(|&i| m.data[i])
            .map(|i| (i % 20, i / 20))
            .collect()
    }

    #[test]
    fn a_person_missed_between_two_sightings_is_masked_where_they_walked_to() {
        // Walking 2 px a frame, missed in frames 2 and 3: both sides move the block to x = 4 and 6.
        let masks = clip(&[Some(0), Some(2), None, None, Some(8)]);
        assert_eq!(set(&filled(&masks, 2, 3)), [(4, 4), (5, 4), (4, 5), (5, 5)]);
        assert_eq!(set(&filled(&masks, 3, 3)), [(6, 4), (7, 4), (6, 5), (7, 5)]);
        // Beyond the allowed gap nothing is added; a seen frame keeps exactly its own mask.
        assert!(set(&filled(&masks, 2, 0)).is_empty());
        // Within one frame frame 3 sees the person only after it: that mask, unmoved.
        assert_eq!(set(&filled(&masks, 3, 1)), [(8, 4), (9, 4), (8, 5), (9, 5)]);
        assert_eq!(filled(&masks, 1, 3), masks[1].union());
    }

    #[test]
    fn a_track_seen_on_one_side_only_lends_its_nearest_mask_unmoved() {
        // Not yet confirmed in frames 0 and 1, then seen at x = 10 and 12.
        let masks = clip(&[None, None, Some(10), Some(12)]);
        assert_eq!(
            set(&filled(&masks, 0, 2)),
            [(10, 4), (11, 4), (10, 5), (11, 5)]
        );
        assert!(set(&filled(&masks, 0, 1)).is_empty());
        // A block moved out of the frame is dropped, not wrapped.
        let mut m = Grid::new(20, 10, false);
        let fill = Fill {
            track: 2,
            from: 3,
            shift: DVec2::new(7.0, 0.0),
        };
        add_fill(&mut m, &masks[3], &fill);
        assert_eq!(set(&m), [(19, 4), (19, 5)]);
    }
}
