//! Identities from a tracker for the simulated priors (`identities.tracker`, docs/SYNTH.md): the
//! priors' masks and bodies otherwise carry the true person indices, so no association error ever
//! reaches calibration or placement. Here every person the priors see in a frame becomes a
//! detection as a detector reports it — a box from the prior mask with jittered corners, a score
//! that falls with how much of the person is visible (an occluded or truncated person scores
//! low), keypoints from the prior body projected, the look (mean colour above and below the hips)
//! from the frame — some are missed outright and some false detections appear beside people (a
//! coat, a chair, a poster); then the people stage's own tracker runs over them
//! (`people::track::track_clip`: two rounds, confirmation, the wait for a lost person, the
//! tracklets joined). The ids it gives are the priors' ids, fragments and switches included.
//! Not simulated: the stage's landmark re-tracking of a person the detector missed (it finds some
//! misses again on real video), so these identities are somewhat harsher than the stage's.

use std::collections::BTreeMap;
use std::path::Path;

use glam::{DVec2, DVec3};
use rand::Rng;
use rand_distr::Distribution;
use rayon::prelude::*;

use super::noise::rng_for;
use super::priors::IdentityPriorConfig;
use crate::core::{BodyParams, BodyTrack, InstanceMask, Intrinsics, RgbImage};
use crate::io::folders::frame_file;
use crate::io::images::{self, ImageError};
use crate::people::track::{Look, Observation, TrackerParams, track_clip};

/// Random stream of the detections.
const STREAM: u64 = 0x1D5;

/// A person as the priors show them in one frame: the true index, the prior mask's box and pixel
/// count, the prior body's joints in the image, the look.
#[derive(Clone, Debug)]
pub struct Sighting {
    pub person: usize,
    pub min: DVec2,
    pub max: DVec2,
    pub pixels: usize,
    pub keypoints: Vec<(DVec2, f32)>,
    pub look: Look,
}

/// The sightings of one frame: every person with prior-mask pixels and a prior body
/// (`joints_in_cam[n]`, `None` where the prior has no body for them).
pub fn sightings(
    k: &Intrinsics,
    rgb: &RgbImage,
    masks: &InstanceMask,
    joints_in_cam: &[Option<Vec<DVec3>>],
) -> Vec<Sighting> {
    let mut out = Vec::new();
    for (n, joints) in joints_in_cam.iter().enumerate() {
        let Some(joints) = joints else { continue };
        let Ok(id) = u16::try_from(n + 1) else {
            continue;
        };
        let (w, h) = (f64::from(k.width), f64::from(k.height));
        let keypoints: Vec<(DVec2, f32)> = joints
            .iter()
            .map(|j| match k.project(*j) {
                Some(p) if p.x >= 0.0 && p.y >= 0.0 && p.x < w && p.y < h => (p, 1.0),
                Some(p) => (p, 0.0),
                None => (DVec2::ZERO, 0.0),
            })
            .collect();
        let hips_y = keypoints.first().map_or(h / 2.0, |(p, _)| p.y);
        let (mut min, mut max) = (DVec2::splat(f64::INFINITY), DVec2::splat(f64::NEG_INFINITY));
        let mut pixels = 0;
        for (i, _) in masks.0.data.iter().enumerate().filter(|(_, v)| **v == id) {
            let p = DVec2::new((i % k.width as usize) as f64, (i / k.width as usize) as f64);
            min = min.min(p);
            max = max.max(p + 1.0);
            pixels += 1;
        }
        if pixels == 0 {
            continue;
        }
        let (look, _) = crate::people::look_of(rgb, |p| masks.0.data.get(p) == Some(&id), hips_y);
        out.push(Sighting {
            person: n,
            min,
            max,
            pixels,
            keypoints,
            look,
        });
    }
    out
}

/// Per frame: (true person, id) of every sighting the tracker gave a confirmed track.
pub fn assign(
    cfg: &IdentityPriorConfig,
    seed: u64,
    tracker: TrackerParams,
    frames: &[Vec<Sighting>],
) -> Vec<Vec<(usize, u32)>> {
    let usual = usual_pixels(frames);
    let mut behind: Vec<Vec<Option<usize>>> = Vec::with_capacity(frames.len());
    let detections: Vec<Vec<Observation>> = frames
        .iter()
        .enumerate()
        .map(|(f, seen)| {
            let mut rng = rng_for(seed, STREAM, f as u64, 0);
            let (obs, who) = detect(cfg, &mut rng, seen, &usual);
            behind.push(who);
            obs
        })
        .collect();
    let ids = track_clip(&detections, tracker);
    ids.iter()
        .zip(&behind)
        .map(|(fid, who)| {
            fid.iter()
                .zip(who)
                .filter_map(|(id, person)| Some(((*person)?, (*id)?)))
                .collect()
        })
        .collect()
}

/// The prior bodies as the tracker's tracks: frame f's body of person n goes to the track the
/// tracker gave n's detection in f (frames where it gave none have no body).
pub fn tracks(priors: &[&[Option<BodyParams>]], ids: &[Vec<(usize, u32)>]) -> Vec<BodyTrack> {
    let mut by_id: BTreeMap<u32, BodyTrack> = BTreeMap::new();
    for (f, (bodies, fid)) in priors.iter().zip(ids).enumerate() {
        for &(n, id) in fid {
            let Some(Some(p)) = bodies.get(n) else {
                continue;
            };
            let t = by_id.entry(id).or_insert_with(|| BodyTrack {
                id,
                frame_ids: Vec::new(),
                params: Vec::new(),
                interpolated: Vec::new(),
            });
            t.frame_ids.push(f);
            t.params.push(p.clone());
            t.interpolated.push(false);
        }
    }
    by_id.into_values().collect()
}

/// Rewrites every frame's prior mask in `dir` with the tracker's ids (`id + 1`; 0 where a person's
/// detection got no track).
pub fn relabel_masks(dir: &Path, ids: &[Vec<(usize, u32)>]) -> Result<(), ImageError> {
    ids.par_iter().enumerate().try_for_each(|(f, fid)| {
        let path = dir.join(frame_file(f, "png"));
        let mut m = images::read_instance_mask(&path)?;
        let to: BTreeMap<u16, u16> = fid
            .iter()
            .filter_map(|&(n, id)| Some((u16::try_from(n + 1).ok()?, u16::try_from(id + 1).ok()?)))
            .collect();
        for v in m.0.data.iter_mut().filter(|v| **v > 0) {
            *v = to.get(v).copied().unwrap_or(0);
        }
        images::write_instance_mask(&path, &m)
    })
}

/// Each person's median prior-mask size over the frames they are seen in: "fully visible".
fn usual_pixels(frames: &[Vec<Sighting>]) -> Vec<f64> {
    let people = frames
        .iter()
        .flatten()
        .map(|s| s.person + 1)
        .max()
        .unwrap_or(0);
    (0..people)
        .map(|n| {
            let sizes: Vec<f64> = frames
                .iter()
                .flatten()
                .filter(|s| s.person == n)
                .map(|s| s.pixels as f64)
                .collect();
            crate::core::median(sizes).unwrap_or(1.0).max(1.0)
        })
        .collect()
}

/// One frame's detections and the true person behind each (`None`: a false detection).
fn detect(
    cfg: &IdentityPriorConfig,
    rng: &mut rand_chacha::ChaCha8Rng,
    seen: &[Sighting],
    usual: &[f64],
) -> (Vec<Observation>, Vec<Option<usize>>) {
    let jitter = super::priors::normal(cfg.box_jitter);
    let score_noise = super::priors::normal(cfg.score_noise);
    let (mut obs, mut who) = (Vec::new(), Vec::new());
    for s in seen {
        let visible = (s.pixels as f64 / usual.get(s.person).copied().unwrap_or(1.0)).min(1.0);
        let score = (0.2 + 0.75 * visible + score_noise.sample(rng)).clamp(0.0, 1.0);
        let size = s.max - s.min;
        let mut corner =
            |c: DVec2| c + DVec2::new(jitter.sample(rng) * size.x, jitter.sample(rng) * size.y);
        let (min, max) = (corner(s.min), corner(s.max));
        let missed = rng.random::<f64>() < cfg.miss_rate || score < cfg.min_score;
        if !missed && max.x > min.x && max.y > min.y {
            obs.push(Observation {
                min,
                max,
                keypoints: s.keypoints.clone(),
                score: score as f32,
                look: Some(s.look),
            });
            who.push(Some(s.person));
        }
        if rng.random::<f64>() < cfg.false_positive_rate {
            // Beside the person, their size: what a detector mistakes for someone.
            let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
            let shift = DVec2::new(side * rng.random_range(0.6..1.2) * size.x, 0.0);
            let look = Look::whole(
                std::array::from_fn(|_| rng.random::<f64>()),
                std::array::from_fn(|_| rng.random::<f64>()),
            );
            obs.push(Observation {
                min: s.min + shift,
                max: s.max + shift,
                keypoints: Vec::new(),
                score: rng.random_range(0.1..0.45),
                look: Some(look),
            });
            who.push(None);
        }
    }
    (obs, who)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sighting(person: usize, x: f64) -> Sighting {
        Sighting {
            person,
            min: DVec2::new(x, 100.0),
            max: DVec2::new(x + 40.0, 220.0),
            pixels: 3000,
            keypoints: vec![(DVec2::new(x + 20.0, 160.0), 1.0)],
            look: if person == 0 {
                Look::whole([0.8, 0.1, 0.1], [0.1, 0.1, 0.8])
            } else {
                Look::whole([0.1, 0.8, 0.1], [0.8, 0.8, 0.1])
            },
        }
    }

    /// Two people walking apart, seen in every frame.
    fn clip(frames: usize) -> Vec<Vec<Sighting>> {
        (0..frames)
            .map(|f| vec![sighting(0, 100.0 - f as f64), sighting(1, 300.0 + f as f64)])
            .collect()
    }

    #[test]
    fn clean_detections_keep_one_id_per_person_and_misses_leave_holes() {
        let clean = IdentityPriorConfig {
            tracker: true,
            miss_rate: 0.0,
            false_positive_rate: 0.0,
            box_jitter: 0.0,
            score_noise: 0.0,
            min_score: 0.1,
        };
        let ids = assign(&clean, 1, TrackerParams::default(), &clip(60));
        // Confirmation takes the first frames; every later frame has both people, one id each.
        let per_person = |ids: &[Vec<(usize, u32)>], n: usize| -> std::collections::BTreeSet<u32> {
            ids.iter()
                .flatten()
                .filter(|(p, _)| *p == n)
                .map(|(_, i)| *i)
                .collect()
        };
        assert_eq!(per_person(&ids, 0).len(), 1);
        assert_eq!(per_person(&ids, 1).len(), 1);
        assert_ne!(per_person(&ids, 0), per_person(&ids, 1));
        assert!(ids[10..].iter().all(|f| f.len() == 2));
        // A fifth of the detections missed: holes, and the same two people.
        let missing = IdentityPriorConfig {
            miss_rate: 0.2,
            ..clean
        };
        let ids = assign(&missing, 1, TrackerParams::default(), &clip(60));
        let seen = ids.iter().flatten().count();
        assert!((80..=104).contains(&seen), "{seen} of 120 kept");
        assert_eq!(per_person(&ids, 0).len(), 1);
    }

    #[test]
    fn the_same_seed_gives_the_same_ids_and_false_detections_get_no_person() {
        let noisy = IdentityPriorConfig {
            tracker: true,
            false_positive_rate: 0.5,
            ..Default::default()
        };
        let a = assign(&noisy, 7, TrackerParams::default(), &clip(40));
        let b = assign(&noisy, 7, TrackerParams::default(), &clip(40));
        assert_eq!(a, b);
        assert!(a.iter().all(|f| f.iter().all(|(p, _)| *p < 2)));
    }
}
