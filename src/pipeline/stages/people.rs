//! people: every person in every frame as an instance mask (`masks/`, ids = track id + 1) and,
//! from the frames, a landmark track per person (`landmarks/`) — §3.2.1's masks M_nt. Imported
//! from a sequence folder, or found by the shipped models (MoveNet MultiPose or BlazePose's
//! detector, BlazePose landmarks and masks; src/people) and followed by the tracker
//! (`people::track`); tracklets of one person are joined at the end.

use std::collections::BTreeMap;
use std::path::PathBuf;

use super::{Ctx, MODELS, Stage, StageError, from_models, import_frames, read_decode_info};
use crate::core::landmarks::LandmarkFrame;
use crate::core::{Grid, InstanceMask, RgbImage};
use crate::io::folders::{self, frame_file};
use crate::io::images;
use crate::people::mediapipe::{Person, Roi};
use crate::people::track::{Look, Observation, Tracker};
use crate::people::{PeopleFinder, PeopleParams, observation, person_look};
use crate::pipeline::StageId;
use crate::pipeline::config::Config;
use crate::pipeline::input::Input;

pub struct People;

impl Stage for People {
    fn id(&self) -> StageId {
        StageId::People
    }
    // 2: MoveNet detection, the Kalman/two-round tracker, masks owned by the nearer person.
    // 3: a second look, with the people found greyed out, for someone half behind another.
    // 4: detections the landmark model confirms start tracks; tracklets joined on a pose-free size.
    // 5: looks compared on the halves both show; the gate also on the box's top or bottom edge.
    fn version(&self) -> u32 {
        5
    }
    fn deps(&self) -> &'static [StageId] {
        &[StageId::Decode]
    }
    fn params(&self, config: &Config) -> serde_json::Value {
        serde_json::json!({ "priors": config.priors, "people": config.people })
    }
    /// The imported masks, and a user's detector file when one is set.
    fn sources(&self, input: &Input, config: &Config, frames: usize) -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = input
            .sequence()
            .map(|s| (0..frames).map(|i| s.prior_mask_path(i)).collect())
            .unwrap_or_default();
        if !config.people.detector_model.is_empty() {
            v.push(PathBuf::from(&config.people.detector_model));
        }
        v
    }
    fn writes(&self) -> &'static [&'static str] {
        &[folders::MASKS_DIR, folders::LANDMARKS_DIR]
    }
    fn run(&self, ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError> {
        if from_models(ctx)? {
            return people_from_frames(ctx);
        }
        let label = import_frames(ctx, |seq, i, (w, h)| {
            Ok(images::write_instance_mask(
                &ctx.dir.join(folders::MASKS_DIR).join(frame_file(i, "png")),
                &InstanceMask(seq.prior_masks(i)?.0.resize_nearest(w, h)),
            )?)
        })?;
        Ok(serde_json::json!({ "priors": label }))
    }
}

/// One frame's people and the track each continues (`None`: not associated, so not kept), with
/// their looks and mask bottoms (`people::person_look`).
struct FramePeople {
    people: Vec<Person>,
    seen: Vec<(Look, u32)>,
    ids: Vec<Option<u32>>,
    /// How many of them the detector missed and landmark tracking found.
    retracked: usize,
}

/// The detector's people in `img`, associated by the tracker; then the confirmed tracks the
/// detector missed, looked for where their landmarks put them in the last frame (`next_roi`,
/// MediaPipe's own pose tracking) and kept if they look like themselves.
fn find_people(
    finder: &PeopleFinder,
    tracker: &mut Tracker,
    next_roi: &BTreeMap<u32, Roi>,
    img: &RgbImage,
    p: &PeopleParams,
) -> Result<FramePeople, StageError> {
    let mut people = finder.find(img)?;
    let mut seen: Vec<(Look, u32)> = people.iter().map(|q| person_look(img, q)).collect();
    let obs: Vec<Observation> = people
        .iter()
        .zip(&seen)
        .map(|(q, (look, _))| observation(q, *look, p))
        .collect();
    let mut ids = tracker.update(&obs);
    let mut retracked = 0;
    for id in tracker.just_missed() {
        let Some(roi) = next_roi.get(&id) else {
            continue;
        };
        let kept: Vec<_> = people
            .iter()
            .zip(&ids)
            .filter(|(_, i)| i.is_some())
            .map(|(q, _)| &q.landmarks)
            .collect();
        let Some(person) = finder.person_in(img, *roi, &kept)? else {
            continue;
        };
        let look = person_look(img, &person);
        if tracker.continue_track(id, &observation(&person, look.0, p)) {
            people.push(person);
            seen.push(look);
            ids.push(Some(id));
            retracked += 1;
        }
    }
    Ok(FramePeople {
        people,
        seen,
        ids,
        retracked,
    })
}

impl FramePeople {
    /// The tracked people, nearest first (lowest mask bottom in the image).
    fn nearest_first(&self) -> Vec<(usize, u32)> {
        let mut order: Vec<(usize, u32)> = self
            .ids
            .iter()
            .enumerate()
            .filter_map(|(k, id)| id.map(|id| (k, id)))
            .collect();
        order.sort_by_key(|&(k, _)| std::cmp::Reverse(self.seen[k].1));
        order
    }

    /// The frame's instance mask: where masks overlap the nearer person keeps the pixels.
    fn mask(&self, order: &[(usize, u32)], width: u32, height: u32) -> InstanceMask {
        let mut mask = Grid::new(width, height, 0u16);
        for &(k, id) in order {
            let Ok(value) = u16::try_from(id + 1) else {
                continue;
            };
            for (px, on) in mask.data.iter_mut().zip(&self.people[k].mask.data) {
                if *on && *px == 0 {
                    *px = value;
                }
            }
        }
        InstanceMask(mask)
    }
}

/// People from the frames with the shipped models: everyone in each frame (MoveNet MultiPose, or
/// BlazePose's detector in rounds; BlazePose landmarks and masks in each person's region),
/// associated into tracks (`people::track`), tracklets of one person joined. Where two people's
/// masks overlap, the nearer one owns the pixels: the one whose mask reaches lower in the frame
/// (people stand on a common floor, and the nearer one's feet are lower in the image). Writes
/// `masks/` (instance ids = track id + 1) and `landmarks/person_NN.npz` for the confirmed tracks.
fn people_from_frames(ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError> {
    let info = read_decode_info(ctx.root)?;
    let p = &ctx.config.people;
    let finder = PeopleFinder::new(p)?;
    let mut tracker = Tracker::new(p.tracker(info.fps));
    let mut tracks: BTreeMap<u32, Vec<LandmarkFrame>> = Default::default();
    let mut looks: BTreeMap<u32, Vec<Look>> = Default::default();
    let (mut found, mut frames_with_people, mut retracked) = (0usize, 0usize, 0usize);
    // Each track's region for the next frame, from the landmarks of the frame just done.
    let mut next_roi: BTreeMap<u32, Roi> = Default::default();
    for i in 0..info.frames {
        ctx.progress.check()?;
        let img = images::read_rgb(&folders::decoded_frame_path(ctx.root, i))?;
        let frame = find_people(&finder, &mut tracker, &next_roi, &img, p)?;
        retracked += frame.retracked;
        next_roi = frame
            .people
            .iter()
            .zip(&frame.ids)
            .filter_map(|(q, i)| i.map(|i| (i, q.landmarks.next_roi())))
            .collect();
        let order = frame.nearest_first();
        for &(k, id) in &order {
            looks.entry(id).or_default().push(frame.seen[k].0);
            tracks
                .entry(id)
                .or_default()
                .push(frame.people[k].landmarks.to_frame(i));
        }
        found += order.len();
        frames_with_people += usize::from(!order.is_empty());
        images::write_instance_mask(
            &ctx.dir.join(folders::MASKS_DIR).join(frame_file(i, "png")),
            &frame.mask(&order, img.width, img.height),
        )?;
        ctx.progress.step(
            (i + 1) as f64 / info.frames as f64,
            &format!("frame {}: {} people", i + 1, order.len()),
        );
    }
    // Tracks never confirmed were spurious detections: no landmarks, so no body.
    let unconfirmed = tracks.len();
    tracks.retain(|id, _| tracker.confirmed().contains(id));
    let unconfirmed = unconfirmed - tracks.len();
    let joined = stitch_tracks(ctx, &mut tracks, &looks, info.frames, info.fps)?;
    let dir = ctx.dir.join(folders::LANDMARKS_DIR);
    std::fs::create_dir_all(&dir).map_err(|source| StageError::Io {
        path: dir.clone(),
        source,
    })?;
    for (id, frames) in &tracks {
        crate::io::landmarks::write_landmarks(&dir.join(folders::track_file(*id)), *id, frames)?;
    }
    Ok(serde_json::json!({
        "priors": MODELS, "detector": p.detector, "detections": found, "frames_with_people": frames_with_people,
        "unconfirmed_tracks": unconfirmed, "tracklets_joined": joined, "found_by_tracking": retracked,
        "tracks": tracks.iter().map(|(id, f)| serde_json::json!({
            "id": id, "frames": f.len(), "coverage": f.len() as f64 / info.frames.max(1) as f64,
        })).collect::<Vec<_>>(),
    }))
}

/// A standing adult's crop side in metres (1.2 × ~1.7 m): the unit of a tracklet end's size, so
/// that `stitch`'s distances in person sizes keep the scale of the crops they were set on.
const STANDING_CROP_M: f64 = 2.0;

/// Joins the tracklets of one person (`people::track::stitch`): their landmarks become one track
/// and the masks of the frames they cover are rewritten with the joined id. Returns how many
/// tracklets were joined to an earlier one.
fn stitch_tracks(
    ctx: &Ctx<'_>,
    tracks: &mut BTreeMap<u32, Vec<LandmarkFrame>>,
    looks: &BTreeMap<u32, Vec<Look>>,
    frames: usize,
    fps: f64,
) -> Result<usize, StageError> {
    use crate::people::track::{Ends, mean_look, stitch};
    // A tracklet's end: where the person is in its end frame, and their size as the median over
    // its 5 frames there of a pose-free scale (pixels per metre of the body) in units of a
    // standing adult's crop. The crop's own side follows the pose: bedroom.mp4's second child
    // spans 83–200 px in ten frames as they crouch and jump, 98–146 px per metre.
    let at = |end: &LandmarkFrame, near: &[LandmarkFrame]| {
        let centre = crate::people::hmr::crop_box(end, 0.5).map(|(c, _)| c);
        let scales = near
            .iter()
            .filter_map(|f| f.pixels_per_metre(0.5))
            .collect();
        match (centre, crate::core::median(scales)) {
            (Some(c), Some(s)) => (c, s * STANDING_CROP_M),
            _ => (glam::DVec2::ZERO, 0.0),
        }
    };
    let ends: Vec<Ends> = tracks
        .iter()
        .filter_map(|(id, fs)| {
            let l = looks.get(id)?;
            let n = l.len().min(5);
            let m = fs.len().min(5);
            Some(Ends {
                id: *id,
                first: fs.first()?.frame,
                last: fs.last()?.frame,
                first_at: at(fs.first()?, &fs[..m]),
                last_at: at(fs.last()?, &fs[fs.len() - m..]),
                // A tracklet's look at an end: the mean over its 5 frames there.
                first_look: mean_look(&l[..n]),
                last_look: mean_look(&l[l.len() - n..]),
            })
        })
        .filter(|e| e.first_at.1 > 0.0 && e.last_at.1 > 0.0)
        .collect();
    // Across as long a gap as the tracker waits for a lost person (`people.lost_seconds`).
    let joined = stitch(&ends, ctx.config.people.tracker(fps).max_lost_frames);
    let mut touched = std::collections::BTreeSet::new();
    for (from, to) in &joined {
        if let Some(mut moved) = tracks.remove(from) {
            touched.extend(moved.iter().map(|f| f.frame));
            let target = tracks.entry(*to).or_default();
            target.append(&mut moved);
            target.sort_by_key(|f| f.frame);
        }
    }
    let masks = ctx.dir.join(folders::MASKS_DIR);
    for f in touched.into_iter().filter(|f| *f < frames) {
        let path = masks.join(frame_file(f, "png"));
        let mut m = images::read_instance_mask(&path)?;
        for v in m.0.data.iter_mut().filter(|v| **v > 0) {
            if let Some(to) = joined.get(&(u32::from(*v) - 1)) {
                *v = u16::try_from(to + 1).unwrap_or(*v);
            }
        }
        images::write_instance_mask(&path, &m)?;
    }
    Ok(joined.len())
}
