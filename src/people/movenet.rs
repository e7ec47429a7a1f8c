//! People from real pixels with MoveNet MultiPose Lightning (Google, Apache-2.0; the shipped ONNX
//! conversion in assets/models/, NOTICE there): up to six people per frame, each with a box,
//! 17 COCO keypoints and a score, found from any side — BlazePose's detector is driven by the face
//! and misses people seen from behind, small or turned away, and every miss splits a track. These
//! detections give the paper's §3.2.1 inputs for a real video through BlazePose's landmark model:
//! each person's keypoints (hip centre, shoulder centre, extent) set the rotated region the
//! landmarks, world landmarks and mask are computed in (`Detection` in MediaPipe's terms).
//!
//! The frame is letterboxed (aspect kept, padded at the bottom and right) into an input whose
//! sides are multiples of 32, `long_side` along the frame's long side (448 × 256 for 16:9).

use glam::DVec2;

use super::mediapipe::{Detection, sample_rgb};
use crate::core::RgbImage;
use crate::onnx::{Contract, Dim, Elem, Model, OnnxError, TensorSpec};

/// COCO keypoints per person: nose, eyes, ears, shoulders, elbows, wrists, hips, knees, ankles.
pub const KEYPOINTS: usize = 17;
/// Candidate people per frame (the model's fixed output).
pub const CANDIDATES: usize = 6;
const VALUES: usize = 3 * KEYPOINTS + 5;
const LEFT_SHOULDER: usize = 5;
const RIGHT_SHOULDER: usize = 6;
const LEFT_HIP: usize = 11;
const RIGHT_HIP: usize = 12;

pub const BUNDLED: &[u8] = include_bytes!("../../assets/models/movenet_multipose.onnx");
pub const BUNDLED_LABEL: &str = "<bundled>/movenet_multipose.onnx";

pub const MOVENET: Contract = Contract {
    name: "multi-person detector",
    inputs: &[TensorSpec {
        name: "input",
        dims: &[Dim::Fixed(1), Dim::Any("H"), Dim::Any("W"), Dim::Fixed(3)],
        meaning: "the letterboxed frame, RGB 0…255 (H, W multiples of 32)",
        elem: Elem::I32,
    }],
    outputs: &[TensorSpec {
        name: "output_0",
        dims: &[Dim::Fixed(1), Dim::Fixed(6), Dim::Fixed(56)],
        meaning: "per candidate: 17 × (y, x, score) keypoints and the box (ymin, xmin, ymax, xmax), normalised to the input, then the person score",
        elem: Elem::F32,
    }],
};

/// Detection thresholds (the `[people]` keys `min_score`, `keypoint_score`, `long_side`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MoveNetParams {
    /// Candidates below this person score are dropped.
    pub min_score: f32,
    /// Keypoints below this score do not shape the landmark region.
    pub keypoint_score: f32,
    /// The input's size along the frame's long side (a multiple of 32).
    pub long_side: usize,
}

impl Default for MoveNetParams {
    fn default() -> Self {
        // 0.2 found every person in four real clips (../shared/models/MODELS.md); 448 is where
        // MoveNet's scores on 16:9 frames rise from ~0.3 to ~0.5.
        Self {
            min_score: 0.2,
            keypoint_score: 0.2,
            long_side: 448,
        }
    }
}

/// One person MoveNet found, in image pixels: box, keypoints with their scores, person score.
#[derive(Clone, Debug, PartialEq)]
pub struct MoveNetPerson {
    pub min: DVec2,
    pub max: DVec2,
    pub keypoints: [(DVec2, f32); KEYPOINTS],
    pub score: f32,
}

impl MoveNetPerson {
    /// The landmark model's region in MediaPipe's terms: centred on the hip centre, turned so the
    /// hip → shoulder direction is up, its radius 1.15 × the farthest confident keypoint (joints
    /// lie inside the body's outline: the head's top is above the eyes, the soles below the
    /// ankles). A person whose hips or shoulders are hidden (out of frame, behind someone) gets
    /// the box's centre and extent, upright.
    pub fn detection(&self, keypoint_score: f32) -> Detection {
        let seen =
            |k: usize| (self.keypoints[k].1 >= keypoint_score).then_some(self.keypoints[k].0);
        let mean = |a: usize, b: usize| match (seen(a), seen(b)) {
            (Some(p), Some(q)) => Some(0.5 * (p + q)),
            _ => None,
        };
        let extent = self.max - self.min;
        let up_right = DVec2::new(0.0, -1.0);
        let (centre, up, radius) = match (
            mean(LEFT_HIP, RIGHT_HIP),
            mean(LEFT_SHOULDER, RIGHT_SHOULDER),
        ) {
            (Some(hips), Some(shoulders)) if (shoulders - hips).length() > 1.0 => {
                let far = self
                    .keypoints
                    .iter()
                    .filter(|(_, s)| *s >= keypoint_score)
                    .map(|(p, _)| (*p - hips).length())
                    .fold(0.0, f64::max);
                (hips, (shoulders - hips).normalize(), 1.15 * far)
            }
            _ => (
                0.5 * (self.min + self.max),
                up_right,
                0.5 * extent.max_element(),
            ),
        };
        // Never smaller than the box: a crouching person's keypoints sit close to the hips.
        let radius = radius.max(0.5 * extent.max_element()).max(1.0);
        let shoulders = mean(LEFT_SHOULDER, RIGHT_SHOULDER).unwrap_or(centre + up * 0.5 * radius);
        Detection {
            min: self.min,
            max: self.max,
            keypoints: [
                centre,
                centre + up * radius,
                shoulders,
                shoulders + up * 0.5 * radius,
            ],
            score: self.score,
        }
    }
}

/// The input size (height, width) for a frame: `long_side` along its long side, the other side
/// rounded up to a multiple of 32.
pub fn input_size(width: u32, height: u32, long_side: usize) -> (usize, usize) {
    let long = long_side.max(32).div_ceil(32) * 32;
    let (w, h) = (f64::from(width.max(1)), f64::from(height.max(1)));
    let short = |s: f64, l: f64| {
        (((s / l) * long as f64).ceil() as usize)
            .div_ceil(32)
            .max(1)
            * 32
    };
    if w >= h {
        (short(h, w), long)
    } else {
        (long, short(w, h))
    }
}

/// The shipped (or a user's) MoveNet MultiPose model.
#[derive(Debug)]
pub struct MoveNet {
    model: Model,
}

impl MoveNet {
    pub fn load(path: &std::path::Path) -> Result<Self, OnnxError> {
        Ok(Self {
            model: Model::load(path, MOVENET)?,
        })
    }

    /// The model shipped in the binary (assets/models/, NOTICE there).
    pub fn bundled() -> Result<Self, OnnxError> {
        Ok(Self {
            model: Model::from_memory(BUNDLED, std::path::Path::new(BUNDLED_LABEL), MOVENET)?,
        })
    }

    /// The raw output (6 × 56) on an already letterboxed input (NHWC, 0…255).
    pub fn run_input(
        &self,
        input: Vec<f32>,
        height: usize,
        width: usize,
    ) -> Result<Vec<f32>, OnnxError> {
        let out = self.model.run(vec![(vec![1, height, width, 3], input)])?;
        Ok(out.into_iter().next().map(|(_, d)| d).unwrap_or_default())
    }

    /// The people in `img`, best first.
    pub fn detect(
        &self,
        img: &RgbImage,
        p: &MoveNetParams,
    ) -> Result<Vec<MoveNetPerson>, OnnxError> {
        let (ih, iw) = input_size(img.width, img.height, p.long_side);
        let (w, h) = (f64::from(img.width), f64::from(img.height));
        // Image pixels per input pixel; the image fills the input's top-left corner.
        let scale = (w / iw as f64).max(h / ih as f64);
        let mut input = Vec::with_capacity(ih * iw * 3);
        for y in 0..ih {
            for x in 0..iw {
                let q = DVec2::new(x as f64 + 0.5, y as f64 + 0.5) * scale;
                if q.x > w || q.y > h {
                    input.extend([0.0; 3]);
                } else {
                    input.extend(sample_rgb(img, q).map(|v| (v * 255.0).round()));
                }
            }
        }
        let raw = self.run_input(input, ih, iw)?;
        Ok(decode(&raw, (ih, iw), scale, p.min_score))
    }
}

/// Candidates above `min_score` in image pixels, best first. `raw` is the 6 × 56 output over an
/// input of `(height, width)` whose pixel is `scale` image pixels.
pub fn decode(
    raw: &[f32],
    (height, width): (usize, usize),
    scale: f64,
    min_score: f32,
) -> Vec<MoveNetPerson> {
    let to_image = |y: f32, x: f32| {
        DVec2::new(f64::from(x) * width as f64, f64::from(y) * height as f64) * scale
    };
    let mut out: Vec<MoveNetPerson> = raw
        .chunks_exact(VALUES)
        .take(CANDIDATES)
        .filter(|c| c[VALUES - 1] >= min_score && c.iter().all(|v| v.is_finite()))
        .map(|c| {
            let b = &c[3 * KEYPOINTS..];
            let (p, q) = (to_image(b[0], b[1]), to_image(b[2], b[3]));
            MoveNetPerson {
                min: p.min(q),
                max: p.max(q),
                keypoints: std::array::from_fn(|k| {
                    (to_image(c[3 * k], c[3 * k + 1]), c[3 * k + 2])
                }),
                score: c[VALUES - 1],
            }
        })
        .collect();
    out.sort_by(|a, b| b.score.total_cmp(&a.score));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn input_sizes_keep_the_aspect_in_multiples_of_32() {
        assert_eq!(input_size(960, 540, 448), (256, 448));
        assert_eq!(input_size(512, 288, 448), (256, 448));
        assert_eq!(input_size(512, 384, 448), (352, 448));
        assert_eq!(input_size(288, 512, 448), (448, 256));
        assert_eq!(input_size(0, 0, 0), (32, 32));
    }

    fn person(keypoint_score: f32) -> MoveNetPerson {
        // Standing upright: hips at (100, 200), shoulders 60 px above, ankles 110 px below.
        let mut keypoints = [(DVec2::new(100.0, 200.0), keypoint_score); KEYPOINTS];
        keypoints[LEFT_SHOULDER].0 = DVec2::new(90.0, 140.0);
        keypoints[RIGHT_SHOULDER].0 = DVec2::new(110.0, 140.0);
        keypoints[LEFT_HIP].0 = DVec2::new(92.0, 200.0);
        keypoints[RIGHT_HIP].0 = DVec2::new(108.0, 200.0);
        keypoints[0].0 = DVec2::new(100.0, 110.0);
        keypoints[15].0 = DVec2::new(95.0, 310.0);
        MoveNetPerson {
            min: DVec2::new(80.0, 95.0),
            max: DVec2::new(120.0, 320.0),
            keypoints,
            score: 0.8,
        }
    }

    #[test]
    fn the_landmark_region_is_centred_on_the_hips_upright_and_holds_the_whole_body() {
        let roi = person(0.9).detection(0.2).roi();
        assert!((roi.centre - DVec2::new(100.0, 200.0)).length() < 1e-9);
        assert!(roi.rotation.abs() < 1e-9, "{}", roi.rotation);
        // The farthest joint (an ankle, 110 px) × 1.15, the side 2.5 × that radius.
        assert!(
            (roi.side - 2.5 * 1.15 * 110.0_f64.hypot(5.0)).abs() < 1e-6,
            "{}",
            roi.side
        );
        // Hidden hips and shoulders: the box, upright.
        let roi = person(0.1).detection(0.2).roi();
        assert!((roi.centre - DVec2::new(100.0, 207.5)).length() < 1e-9);
        assert!((roi.side - 2.5 * 112.5).abs() < 1e-9);
        assert!(roi.rotation.abs() < 1e-9);
    }

    #[test]
    fn decoding_keeps_confident_candidates_in_image_pixels_best_first() {
        let mut raw = vec![0.0f32; CANDIDATES * VALUES];
        for (c, score) in [(1usize, 0.3f32), (4, 0.7), (5, 0.1)] {
            let r = &mut raw[c * VALUES..(c + 1) * VALUES];
            r[VALUES - 1] = score;
            r[3 * KEYPOINTS..3 * KEYPOINTS + 4].copy_from_slice(&[0.25, 0.5, 0.75, 0.625]);
        }
        raw[4 * VALUES] = f32::NAN;
        let mut people = decode(&raw, (256, 448), 2.0, 0.2);
        assert_eq!(
            people.len(),
            1,
            "the NaN candidate and the one below 0.2 are dropped"
        );
        raw[4 * VALUES] = 0.5;
        people = decode(&raw, (256, 448), 2.0, 0.2);
        assert_eq!(
            people.iter().map(|p| p.score).collect::<Vec<_>>(),
            vec![0.7, 0.3]
        );
        assert_eq!(people[0].min, DVec2::new(448.0, 128.0));
        assert_eq!(people[0].max, DVec2::new(560.0, 384.0));
        assert_eq!(people[0].keypoints[0].0, DVec2::new(0.0, 256.0));
    }
}
