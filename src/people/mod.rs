//! People from real pixels (paper §3.2.1's inputs for a video without priors): detection,
//! landmarks and masks with the shipped MediaPipe pose models (`mediapipe`), and tracks with stable
//! ids across frames (`track`); camera-frame bodies fitted to the landmarks (`fit`, the default) or
//! regressed by a user's HMR2.0-style network (`hmr`).

pub mod edits;
pub mod fit;
pub mod hmr;
pub mod mediapipe;
pub mod movenet;
pub mod track;

use glam::DVec2;
use serde::{Deserialize, Serialize};

/// Where the camera-frame bodies of the models' priors come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum BodiesBackend {
    /// The body model fitted to the MediaPipe landmarks (`fit`; needs no weights).
    #[default]
    LandmarkFit,
    /// A user-supplied HMR2.0-style regressor (`hmr`).
    Hmr,
}

/// The `[bodies]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct BodiesParams {
    pub backend: BodiesBackend,
    /// backend = "hmr": the regressor's ONNX file.
    pub hmr_model: String,
    /// An SMPL-family `.npz` (docs/FORMAT.md) to fit and pose with instead of the input's own
    /// ("" = a sequence's `body_model`, else the bundled one).
    pub body_model: String,
}

/// Which detector finds the people whose landmarks, masks and bodies the later stages use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Detector {
    /// MoveNet MultiPose Lightning (`movenet`): up to six people, from any side.
    #[default]
    Movenet,
    /// BlazePose's own detector (`mediapipe`), in rounds: driven by the face, one person at a time.
    Blazepose,
    /// MoveNet, and one pass of BlazePose's detector for the faces it found no one at: a
    /// close-up of a head and shoulders is a face to BlazePose and too little body for MoveNet.
    Both,
}

/// The `[people]` table: detection, landmarks and tracking of the models' priors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PeopleParams {
    pub detector: Detector,
    /// detector = "movenet": a MoveNet MultiPose ONNX file of the same contract ("" = the shipped one).
    pub detector_model: String,
    /// MoveNet candidates below this person score are dropped.
    pub min_score: f32,
    /// Detections at or above this score start tracks; lower ones only continue a track.
    pub high_score: f32,
    /// MoveNet keypoints below this score do not shape the landmark region.
    pub keypoint_score: f32,
    /// MoveNet's input along the frame's long side (a multiple of 32).
    pub long_side: usize,
    /// A landmark result with a pose presence below this is dropped.
    pub min_presence: f32,
    /// A detection below `high_score` whose landmarks have a pose presence above this counts as
    /// confident (starts a track): the landmark model has confirmed the person (1 = never).
    pub verify_presence: f32,
    /// People per frame at most.
    pub max_people: usize,
    /// Frames in a row a new track must be seen to be confirmed (unconfirmed tracks get no body).
    pub confirm_frames: usize,
    /// Seconds a lost track waits for its person to come back.
    pub lost_seconds: f64,
}

impl Default for PeopleParams {
    fn default() -> Self {
        let m = movenet::MoveNetParams::default();
        let t = track::TrackerParams::default();
        Self {
            detector: Detector::default(),
            detector_model: String::new(),
            min_score: m.min_score,
            high_score: t.high_score,
            keypoint_score: m.keypoint_score,
            long_side: m.long_side,
            min_presence: mediapipe::DetectParams::default().min_presence,
            verify_presence: 0.9,
            max_people: movenet::CANDIDATES,
            confirm_frames: t.confirm_frames,
            lost_seconds: 5.0,
        }
    }
}

impl PeopleParams {
    pub fn validate(&self) -> Result<(), String> {
        let unit = |name: &str, v: f32| {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(format!("people.{name} = {v}: must be in 0..=1"))
            }
        };
        unit("min_score", self.min_score)?;
        unit("high_score", self.high_score)?;
        unit("keypoint_score", self.keypoint_score)?;
        unit("min_presence", self.min_presence)?;
        unit("verify_presence", self.verify_presence)?;
        if self.high_score < self.min_score {
            return Err(format!(
                "people.high_score = {} is below people.min_score = {}: no detection would start a track",
                self.high_score, self.min_score
            ));
        }
        if !(32..=1920).contains(&self.long_side) || !self.long_side.is_multiple_of(32) {
            return Err(format!(
                "people.long_side = {}: must be a multiple of 32 in 32..=1920",
                self.long_side
            ));
        }
        if self.max_people == 0 || self.confirm_frames == 0 {
            return Err("people.max_people and people.confirm_frames must be ≥ 1".into());
        }
        if !(self.lost_seconds.is_finite() && self.lost_seconds >= 0.0) {
            return Err(format!(
                "people.lost_seconds = {}: must be ≥ 0",
                self.lost_seconds
            ));
        }
        Ok(())
    }

    pub fn movenet(&self) -> movenet::MoveNetParams {
        movenet::MoveNetParams {
            min_score: self.min_score,
            keypoint_score: self.keypoint_score,
            long_side: self.long_side,
        }
    }

    pub fn landmarks(&self) -> mediapipe::DetectParams {
        mediapipe::DetectParams {
            min_presence: self.min_presence,
            max_people: self.max_people,
            ..Default::default()
        }
    }

    pub fn tracker(&self, fps: f64) -> track::TrackerParams {
        track::TrackerParams {
            high_score: self.high_score,
            confirm_frames: self.confirm_frames,
            max_lost_frames: (self.lost_seconds * fps.max(1.0)).round() as usize,
            ..Default::default()
        }
    }
}

/// A person's look (mean colour of their mask above and below the hips, 0–1) for the tracker
/// and the tracklet joining, and the lowest image row their mask reaches (which of two
/// overlapping people is nearer).
pub fn person_look(img: &crate::core::RgbImage, person: &mediapipe::Person) -> (track::Look, u32) {
    look_of(
        img,
        |p| person.mask.data.get(p).copied().unwrap_or(false),
        person.landmarks.hip_centre().y,
    )
}

/// The look of the pixels `on` selects (by index into `img`): their mean colour (0–1) above and
/// below the row `hips_y`, and the lowest row among them. A half with fewer than
/// `MIN_HALF_SHARE` of the pixels is not shown (`None`): a few pixels of it are the mask's
/// ragged edge or a sliver of someone else, not the clothes.
pub fn look_of(
    img: &crate::core::RgbImage,
    on: impl Fn(usize) -> bool,
    hips_y: f64,
) -> (track::Look, u32) {
    let width = img.width.max(1) as usize;
    let (mut sums, mut counts, mut bottom) = ([[0.0f64; 3]; 2], [0usize; 2], 0u32);
    for (p, px) in img.data.iter().enumerate() {
        if on(p) {
            let row = p / width;
            bottom = bottom.max(row as u32);
            let half = usize::from(row as f64 + 0.5 > hips_y);
            for c in 0..3 {
                sums[half][c] += f64::from(px[c]) / 255.0;
            }
            counts[half] += 1;
        }
    }
    let total = (counts[0] + counts[1]) as f64;
    let shown = |h: usize| {
        let n = counts[h] as f64;
        (n > 0.0 && n >= MIN_HALF_SHARE * total).then(|| sums[h].map(|s| s / n))
    };
    (
        track::Look {
            upper: shown(0),
            lower: shown(1),
        },
        bottom,
    )
}

/// Least share of a person's mask pixels a half of their look needs to count as shown.
const MIN_HALF_SHARE: f64 = 0.1;

/// The shipped (or configured) models behind `[people]`, and everyone they find in a frame.
pub struct PeopleFinder {
    pub pose: mediapipe::PoseModels,
    movenet: Option<movenet::MoveNet>,
    detector: Detector,
    movenet_params: movenet::MoveNetParams,
    landmark_params: mediapipe::DetectParams,
}

impl PeopleFinder {
    pub fn new(p: &PeopleParams) -> Result<Self, crate::onnx::OnnxError> {
        let movenet = match p.detector {
            Detector::Blazepose => None,
            _ if p.detector_model.is_empty() => Some(movenet::MoveNet::bundled()?),
            _ => Some(movenet::MoveNet::load(std::path::Path::new(
                &p.detector_model,
            ))?),
        };
        Ok(Self {
            pose: mediapipe::PoseModels::bundled()?,
            movenet,
            detector: p.detector,
            movenet_params: p.movenet(),
            landmark_params: p.landmarks(),
        })
    }

    /// Everyone in `img` with landmarks and a mask, best first (see `Detector`).
    pub fn find(
        &self,
        img: &crate::core::RgbImage,
    ) -> Result<Vec<mediapipe::Person>, crate::onnx::OnnxError> {
        let Some(m) = &self.movenet else {
            return self.pose.people(img, &self.landmark_params);
        };
        let mut detections: Vec<mediapipe::Detection> = m
            .detect(img, &self.movenet_params)?
            .iter()
            .map(|d| d.detection(self.movenet_params.keypoint_score))
            .collect();
        if self.detector == Detector::Both {
            for d in self.pose.detect(img, &Default::default())? {
                if !detections.iter().any(|m| m.iou(&d) > 0.5) {
                    detections.push(d);
                }
            }
        }
        self.pose.people_at(img, detections, &self.landmark_params)
    }

    /// The person in `roi` (the region their landmarks gave in the last frame) who is none of
    /// `found`, if the landmark model sees one there (`PoseModels::person_in`).
    pub fn person_in(
        &self,
        img: &crate::core::RgbImage,
        roi: mediapipe::Roi,
        found: &[&mediapipe::PersonLandmarks],
    ) -> Result<Option<mediapipe::Person>, crate::onnx::OnnxError> {
        self.pose.person_in(img, roi, found, &self.landmark_params)
    }
}

/// What the tracker needs of a person found in a frame. A detection the landmark model confirms
/// (pose presence above `p.verify_presence`) counts as confident whatever its score: MoveNet
/// scores someone half hidden, crouching or at the frame's edge 0.2–0.35 for frames on end (the
/// second child on bedroom.mp4, the rendered people of `synchmr synth`), and under ByteTrack's
/// rule that such a detection only continues a track their track would never start. A second
/// model that finds a whole body there is the evidence against a false positive that a high
/// score would be.
pub fn observation(
    person: &mediapipe::Person,
    look: track::Look,
    p: &PeopleParams,
) -> track::Observation {
    let score = person.detection.score;
    track::Observation {
        min: person.detection.min,
        max: person.detection.max,
        keypoints: (0..mediapipe::BODY_LANDMARKS)
            .map(|k| (person.landmarks.image[k], person.landmarks.visibility[k]))
            .collect(),
        score: if person.landmarks.pose_presence > p.verify_presence {
            score.max(p.high_score)
        } else {
            score
        },
        look: Some(look),
    }
}

/// Intersection over union of two axis-aligned boxes given by their corners.
pub fn box_iou(a: (DVec2, DVec2), b: (DVec2, DVec2)) -> f64 {
    let inter = (a.1.min(b.1) - a.0.max(b.0))
        .max(DVec2::ZERO)
        .element_product();
    let area = |(lo, hi): (DVec2, DVec2)| (hi - lo).max(DVec2::ZERO).element_product();
    let union = area(a) + area(b) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    fn person(score: f32, pose_presence: f32) -> mediapipe::Person {
        mediapipe::Person {
            detection: mediapipe::Detection {
                min: DVec2::new(10.0, 20.0),
                max: DVec2::new(60.0, 160.0),
                keypoints: [DVec2::new(35.0, 90.0); 4],
                score,
            },
            landmarks: mediapipe::PersonLandmarks {
                roi: mediapipe::Roi {
                    centre: DVec2::new(35.0, 90.0),
                    side: 160.0,
                    rotation: 0.0,
                },
                image: [DVec2::new(35.0, 90.0); mediapipe::LANDMARKS],
                z: [0.0; mediapipe::LANDMARKS],
                visibility: [0.9; mediapipe::LANDMARKS],
                presence: [0.9; mediapipe::LANDMARKS],
                world: [DVec3::ZERO; mediapipe::LANDMARKS],
                pose_presence,
                mask_logits: Vec::new(),
            },
            mask: crate::core::Grid::new(4, 4, false),
        }
    }

    #[test]
    fn a_half_with_a_sliver_of_the_mask_is_not_shown() {
        // 10 × 10: red rows 0–4, blue rows 5–9.
        let mut img = crate::core::Grid::new(10, 10, [255u8, 0, 0]);
        for px in &mut img.data[50..] {
            *px = [0, 0, 255];
        }
        // Column 0, rows 2–9, hips at row 5: both halves shown.
        let (look, bottom) = look_of(&img, |p| p % 10 == 0 && p >= 20, 5.0);
        assert_eq!(bottom, 9);
        assert_eq!(look.upper, Some([1.0, 0.0, 0.0]));
        assert_eq!(look.lower, Some([0.0, 0.0, 1.0]));
        // Rows 0–8 and one pixel of row 9, hips at row 9: 1 of 91 pixels below them is no half.
        let (look, _) = look_of(&img, |p| p < 91, 9.0);
        assert_eq!(look.lower, None);
        assert!(look.upper.is_some());
    }

    #[test]
    fn a_low_score_detection_the_landmarks_confirm_is_confident_for_the_tracker() {
        let p = PeopleParams::default();
        let look = track::Look::whole([0.5; 3], [0.5; 3]);
        // MoveNet's 0.25 for a half-hidden person, the landmark model sure of a body there.
        let confirmed = observation(&person(0.25, 0.98), look, &p);
        assert_eq!(confirmed.score, p.high_score);
        // Without that confirmation it only continues a track; a confident one keeps its score.
        assert_eq!(observation(&person(0.25, 0.6), look, &p).score, 0.25);
        assert_eq!(observation(&person(0.7, 0.98), look, &p).score, 0.7);
        let off = PeopleParams {
            verify_presence: 1.0,
            ..p.clone()
        };
        assert_eq!(observation(&person(0.25, 1.0), look, &off).score, 0.25);
        let mut tracker = track::Tracker::new(p.tracker(30.0));
        let ids = tracker.update(&[confirmed]);
        assert!(ids[0].is_some(), "a confirmed detection starts a track");
    }
}
