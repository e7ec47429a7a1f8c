//! People from real pixels with the shipped MediaPipe pose models (Apache-2.0, assets/models/NOTICE):
//! BlazePose detection (an SSD over 2254 anchors of a letterboxed 224 × 224 input, weighted
//! non-maximum suppression, a rotated region of interest from the hip centre and the full-body
//! circle point) and, per region, the landmark model (33 BlazePose landmarks + 6 auxiliary with
//! visibility, 3D world landmarks in metres, a segmentation mask). These give the paper's inputs of
//! §3.2.1 for a real video: per-person masks M_nt and the 2D/3D keypoints the body fitting uses.
//! Pre- and post-processing follow MediaPipe's pose graph (pose_detection_cpu, pose_landmark_cpu).

use glam::DVec2;

use crate::core::{Grid, RgbImage};
use crate::onnx::{Model, OnnxError};

mod contracts;
pub use contracts::*;

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x.clamp(-100.0, 100.0)).exp())
}

/// SSD anchor centres for the 224 × 224 detector (MediaPipe's SsdAnchorsCalculator with the pose
/// options: strides 8, 16, 32, 32, 32, fixed anchor size, two anchors per cell and layer; layers
/// of equal stride share a grid), in normalised input coordinates.
pub fn anchors() -> Vec<DVec2> {
    let strides = [8usize, 16, 32, 32, 32];
    let mut out = Vec::with_capacity(ANCHORS);
    let mut layer = 0;
    while layer < strides.len() {
        let mut same = 0;
        while layer + same < strides.len() && strides[layer + same] == strides[layer] {
            same += 1;
        }
        let cells = DETECTOR_SIZE.div_ceil(strides[layer]);
        for y in 0..cells {
            for x in 0..cells {
                for _ in 0..2 * same {
                    out.push(DVec2::new(
                        (x as f64 + 0.5) / cells as f64,
                        (y as f64 + 0.5) / cells as f64,
                    ));
                }
            }
        }
        layer += same;
    }
    out
}

/// A detected person in image pixels: box, the 4 keypoints (hip centre, full-body circle point,
/// shoulder centre, upper-body circle point), score.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    pub min: DVec2,
    pub max: DVec2,
    pub keypoints: [DVec2; 4],
    pub score: f32,
}

impl Detection {
    pub fn iou(&self, o: &Detection) -> f64 {
        super::box_iou((self.min, self.max), (o.min, o.max))
    }

    /// Whether this detection's hip centre is clear of `found`'s (by a twentieth of their
    /// region's side): a second detection of the same person is not.
    pub fn apart_from(&self, found: &PersonLandmarks) -> bool {
        (self.keypoints[0] - found.hip_centre()).length() > 0.05 * found.roi.side
    }

    /// Whether landmarks `l` are this detection's person rather than `found`: their hip centre
    /// is nearer this detection's.
    pub fn owns(&self, l: &PersonLandmarks, found: &PersonLandmarks) -> bool {
        let hips = l.hip_centre();
        (hips - self.keypoints[0]).length() < (hips - found.hip_centre()).length()
    }

    /// The landmark model's rotated square ROI (MediaPipe's AlignmentPointsRects with target
    /// angle 90°, then ×1.25): centred on the hip centre, side 2.5 × its distance to the body
    /// circle point, turned so that the body is upright in the crop.
    pub fn roi(&self) -> Roi {
        let (c, s) = (self.keypoints[0], self.keypoints[1]);
        let side = 2.0 * (s - c).length() * 1.25;
        let angle = std::f64::consts::FRAC_PI_2 - (-(s.y - c.y)).atan2(s.x - c.x);
        Roi {
            centre: c,
            side,
            rotation: normalize_angle(angle),
        }
    }
}

fn normalize_angle(a: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    a - tau * ((a + std::f64::consts::PI) / tau).floor()
}

/// A rotated square region of an image, pixels and radians.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Roi {
    pub centre: DVec2,
    pub side: f64,
    pub rotation: f64,
}

impl Roi {
    /// Image pixel of crop coordinates (u, v) in 0…1 (the crop's corners).
    pub fn to_image(&self, uv: DVec2) -> DVec2 {
        let o = (uv - 0.5) * self.side;
        let (s, c) = self.rotation.sin_cos();
        self.centre + DVec2::new(c * o.x - s * o.y, s * o.x + c * o.y)
    }

    /// Crop coordinates (0…1) of an image pixel.
    pub fn to_crop(&self, p: DVec2) -> DVec2 {
        let d = p - self.centre;
        let (s, c) = self.rotation.sin_cos();
        DVec2::new(c * d.x + s * d.y, -s * d.x + c * d.y) / self.side + 0.5
    }
}

/// Bilinear RGB (0…1) at image pixel centre coordinates; black outside.
pub(crate) fn sample_rgb(img: &RgbImage, p: DVec2) -> [f32; 3] {
    let (x, y) = (p.x - 0.5, p.y - 0.5);
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
    let px = |xi: f64, yi: f64| -> [f32; 3] {
        if xi < 0.0 || yi < 0.0 {
            return [0.0; 3];
        }
        img.get(xi as u32, yi as u32)
            .map_or([0.0; 3], |c| c.map(|v| f32::from(v) / 255.0))
    };
    let (a, b, c, d) = (
        px(x0, y0),
        px(x0 + 1.0, y0),
        px(x0, y0 + 1.0),
        px(x0 + 1.0, y0 + 1.0),
    );
    std::array::from_fn(|k| {
        (a[k] * (1.0 - fx) + b[k] * fx) * (1.0 - fy) + (c[k] * (1.0 - fx) + d[k] * fx) * fy
    })
}

/// One person's landmarks in image pixels (x, y; z relative, in the crop's pixel scale mapped to
/// image pixels), visibility and presence (0…1), world landmarks (metres, hip-centred, turned by
/// the ROI), the pose presence, and the segmentation of the crop.
#[derive(Clone, Debug)]
pub struct PersonLandmarks {
    pub roi: Roi,
    pub image: [DVec2; LANDMARKS],
    pub z: [f64; LANDMARKS],
    pub visibility: [f32; LANDMARKS],
    pub presence: [f32; LANDMARKS],
    pub world: [glam::DVec3; LANDMARKS],
    pub pose_presence: f32,
    /// Segmentation logits over the 256 × 256 crop, row-major.
    pub mask_logits: Vec<f32>,
}

impl PersonLandmarks {
    /// Whether image pixel `p` is this person (segmentation > 0.5 inside the ROI).
    pub fn is_person(&self, p: DVec2) -> bool {
        let uv = self.roi.to_crop(p);
        if !(0.0..1.0).contains(&uv.x) || !(0.0..1.0).contains(&uv.y) {
            return false;
        }
        let n = LANDMARK_SIZE as f64;
        let (x, y) = (
            (uv.x * n - 0.5).clamp(0.0, n - 1.0),
            (uv.y * n - 0.5).clamp(0.0, n - 1.0),
        );
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = (
            (x0 + 1).min(LANDMARK_SIZE - 1),
            (y0 + 1).min(LANDMARK_SIZE - 1),
        );
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let at = |xx: usize, yy: usize| self.mask_logits[yy * LANDMARK_SIZE + xx];
        let v = (at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx) * (1.0 - fy)
            + (at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx) * fy;
        v > 0.0
    }
}

impl PersonLandmarks {
    /// The 33 body landmarks of frame `frame` in the stages' form: the cameras' pixel convention
    /// ((0, 0) the centre of the top-left pixel; the model's pixel centres are at +0.5), the
    /// 6 auxiliary ROI points left out, the ROI's side as the person's size.
    pub fn to_frame(&self, frame: usize) -> crate::core::landmarks::LandmarkFrame {
        crate::core::landmarks::LandmarkFrame {
            frame,
            image: std::array::from_fn(|k| self.image[k] - 0.5),
            visibility: std::array::from_fn(|k| self.visibility[k]),
            world: std::array::from_fn(|k| self.world[k]),
            size_px: self.roi.side,
        }
    }
}

impl PersonLandmarks {
    /// The region to look for this person in the next frame (MediaPipe's pose tracking: the
    /// landmark model's two auxiliary alignment points, 33 the hip centre and 34 the full-body
    /// circle point, turned into a region as a detection's are).
    pub fn next_roi(&self) -> Roi {
        Detection {
            min: self.image[33],
            max: self.image[33],
            keypoints: [
                self.image[33],
                self.image[34],
                self.image[33],
                self.image[34],
            ],
            score: self.pose_presence,
        }
        .roi()
    }

    /// The body landmarks' extent (those with visibility ≥ 0.5; all of them where fewer than four
    /// are), for a person found without a detection box.
    pub fn extent(&self) -> (DVec2, DVec2) {
        let seen: Vec<DVec2> = (0..BODY_LANDMARKS)
            .filter(|k| self.visibility[*k] >= 0.5)
            .map(|k| self.image[k])
            .collect();
        if seen.len() >= 4 {
            crate::core::raster::bounds(seen)
        } else {
            crate::core::raster::bounds(self.image[..BODY_LANDMARKS].iter().copied())
        }
    }

    /// The middle of the two hip landmarks, in image pixels.
    pub fn hip_centre(&self) -> DVec2 {
        // MediaPipe's left and right hip.
        0.5 * (self.image[23] + self.image[24])
    }

    /// Whether `other` is this person found again: their body landmarks coincide (median
    /// distance under a tenth of the larger region's side).
    pub fn same_person(&self, other: &PersonLandmarks) -> bool {
        let mut d: Vec<f64> = (0..BODY_LANDMARKS)
            .map(|k| (self.image[k] - other.image[k]).length())
            .collect();
        d.sort_by(f64::total_cmp);
        d[BODY_LANDMARKS / 2] < 0.1 * self.roi.side.max(other.roi.side)
    }
}

/// One person found in a frame: the detection, its landmarks, and its mask at the frame's size.
#[derive(Clone, Debug)]
pub struct Person {
    pub detection: Detection,
    pub landmarks: PersonLandmarks,
    pub mask: Grid<bool>,
}

/// The two MediaPipe models.
#[derive(Debug)]
pub struct PoseModels {
    detector: Model,
    landmarker: Model,
    anchors: Vec<DVec2>,
}

/// Detection thresholds (MediaPipe's defaults for the pose graph).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DetectParams {
    pub min_score: f32,
    pub nms_iou: f64,
    /// A landmark result with a pose presence below this is dropped.
    pub min_presence: f32,
    /// People per frame at most.
    pub max_people: usize,
}

impl Default for DetectParams {
    fn default() -> Self {
        Self {
            min_score: 0.5,
            nms_iou: 0.3,
            min_presence: 0.5,
            max_people: 8,
        }
    }
}

impl PoseModels {
    pub fn load(
        detector: &std::path::Path,
        landmarker: &std::path::Path,
    ) -> Result<Self, OnnxError> {
        Ok(Self {
            detector: Model::load(detector, DETECTOR)?,
            landmarker: Model::load(landmarker, LANDMARKER)?,
            anchors: anchors(),
        })
    }

    /// The models shipped in the binary (assets/models/, NOTICE there).
    pub fn bundled() -> Result<Self, OnnxError> {
        Ok(Self {
            detector: Model::from_memory(
                BUNDLED_DETECTOR,
                std::path::Path::new(BUNDLED_DETECTOR_LABEL),
                DETECTOR,
            )?,
            landmarker: Model::from_memory(
                BUNDLED_LANDMARKER,
                std::path::Path::new(BUNDLED_LANDMARKER_LABEL),
                LANDMARKER,
            )?,
            anchors: anchors(),
        })
    }

    /// People in `img`: detection on the letterboxed frame, weighted NMS.
    pub fn detect(&self, img: &RgbImage, p: &DetectParams) -> Result<Vec<Detection>, OnnxError> {
        let n = DETECTOR_SIZE as f64;
        let (w, h) = (f64::from(img.width), f64::from(img.height));
        let scale = w.max(h) / n; // image pixels per input pixel
        let pad = DVec2::new((n * scale - w) / 2.0, (n * scale - h) / 2.0);
        let mut input = Vec::with_capacity(DETECTOR_SIZE * DETECTOR_SIZE * 3);
        for y in 0..DETECTOR_SIZE {
            for x in 0..DETECTOR_SIZE {
                let q = DVec2::new(x as f64 + 0.5, y as f64 + 0.5) * scale - pad;
                input.extend(sample_rgb(img, q).map(|v| v * 2.0 - 1.0));
            }
        }
        let out = self
            .detector
            .run(vec![(vec![1, DETECTOR_SIZE, DETECTOR_SIZE, 3], input)])?;
        let (raw, scores) = (&out[0].1, &out[1].1);
        let to_image = |u: DVec2| u * n * scale - pad;
        let mut cands: Vec<Detection> = Vec::new();
        for (a, anchor) in self.anchors.iter().enumerate() {
            let score = sigmoid(scores[a]);
            if score < p.min_score {
                continue;
            }
            let r = &raw[a * 12..a * 12 + 12];
            let v = |i: usize| f64::from(r[i]) / n;
            let c = DVec2::new(v(0), v(1)) + *anchor;
            let half = DVec2::new(v(2), v(3)) / 2.0;
            let kp =
                std::array::from_fn(|k| to_image(DVec2::new(v(4 + 2 * k), v(5 + 2 * k)) + *anchor));
            cands.push(Detection {
                min: to_image(c - half),
                max: to_image(c + half),
                keypoints: kp,
                score,
            });
        }
        Ok(weighted_nms(cands, p.nms_iou))
    }

    /// The landmark model on one ROI.
    pub fn landmarks(&self, img: &RgbImage, roi: Roi) -> Result<PersonLandmarks, OnnxError> {
        let n = LANDMARK_SIZE as f64;
        let mut input = Vec::with_capacity(LANDMARK_SIZE * LANDMARK_SIZE * 3);
        for y in 0..LANDMARK_SIZE {
            for x in 0..LANDMARK_SIZE {
                input.extend(sample_rgb(
                    img,
                    roi.to_image(DVec2::new((x as f64 + 0.5) / n, (y as f64 + 0.5) / n)),
                ));
            }
        }
        self.landmarks_of_crop(input, roi)
    }

    /// The landmark model on a prepared crop (NHWC, 0…1) of `roi`.
    pub fn landmarks_of_crop(
        &self,
        crop: Vec<f32>,
        roi: Roi,
    ) -> Result<PersonLandmarks, OnnxError> {
        let n = LANDMARK_SIZE as f64;
        let out = self
            .landmarker
            .run(vec![(vec![1, LANDMARK_SIZE, LANDMARK_SIZE, 3], crop)])?;
        let (lm, presence, mask, world) = (&out[0].1, out[1].1[0], &out[2].1, &out[3].1);
        let (s, c) = roi.rotation.sin_cos();
        let mut r = PersonLandmarks {
            roi,
            image: [DVec2::ZERO; LANDMARKS],
            z: [0.0; LANDMARKS],
            visibility: [0.0; LANDMARKS],
            presence: [0.0; LANDMARKS],
            world: [glam::DVec3::ZERO; LANDMARKS],
            pose_presence: presence,
            mask_logits: mask.clone(),
        };
        for k in 0..LANDMARKS {
            let v = &lm[k * 5..k * 5 + 5];
            r.image[k] = roi.to_image(DVec2::new(f64::from(v[0]), f64::from(v[1])) / n);
            r.z[k] = f64::from(v[2]) / n * roi.side;
            r.visibility[k] = sigmoid(v[3]);
            r.presence[k] = sigmoid(v[4]);
            let w = &world[k * 3..k * 3 + 3];
            let (x, y) = (f64::from(w[0]), f64::from(w[1]));
            r.world[k] = glam::DVec3::new(c * x - s * y, s * x + c * y, f64::from(w[2]));
        }
        Ok(r)
    }

    /// Landmarks and masks of the people at `detections` (another detector's, best first): a
    /// landmark result with a pose presence below `min_presence` is dropped. One whose body
    /// landmarks coincide with a person already accepted (`PersonLandmarks::same_person`) is a
    /// second detection of them when the detection's hips are on theirs (dropped), else someone
    /// half behind them whom the landmark model passed over for the one in front: they get a
    /// second look with the people accepted greyed out (`Detection::apart_from`, `owns`).
    pub fn people_at(
        &self,
        img: &RgbImage,
        detections: Vec<Detection>,
        p: &DetectParams,
    ) -> Result<Vec<Person>, OnnxError> {
        let mut out: Vec<Person> = Vec::new();
        for d in detections {
            if out.len() >= p.max_people {
                break;
            }
            let mut l = self.landmarks(img, d.roi())?;
            let looked_again = out.iter().any(|o| o.landmarks.same_person(&l));
            if looked_again {
                // The landmark model follows the most prominent person in its region, so for
                // someone half behind another it finds the one in front. Where the detection's
                // hips are not that person's, look again with the people found greyed out (as
                // the detector's rounds do, `people`) and keep what is nearer this detection
                // than anyone found.
                if !out.iter().all(|o| d.apart_from(&o.landmarks)) {
                    continue;
                }
                let mut work = img.clone();
                for o in &out {
                    grey_out(&mut work, &o.mask);
                }
                l = self.landmarks(&work, d.roi())?;
                if !out.iter().all(|o| d.owns(&l, &o.landmarks)) {
                    continue;
                }
            }
            if l.pose_presence >= p.min_presence {
                let mut mask = person_mask(&l, img.width, img.height);
                if looked_again {
                    // The grey silhouettes of the people found are segmented as a person too.
                    for o in &out {
                        for (m, other) in mask.data.iter_mut().zip(&o.mask.data) {
                            *m &= !*other;
                        }
                    }
                }
                out.push(Person {
                    detection: d,
                    landmarks: l,
                    mask,
                });
            }
        }
        Ok(out)
    }

    /// The person in `roi` without a detection (MediaPipe's pose tracking: the region their
    /// landmarks gave in the last frame), if the landmark model finds one there with a pose
    /// presence of at least `min_presence` who is none of `found`.
    pub fn person_in(
        &self,
        img: &RgbImage,
        roi: Roi,
        found: &[&PersonLandmarks],
        p: &DetectParams,
    ) -> Result<Option<Person>, OnnxError> {
        let l = self.landmarks(img, roi)?;
        if l.pose_presence < p.min_presence || found.iter().any(|o| o.same_person(&l)) {
            return Ok(None);
        }
        let (min, max) = l.extent();
        let mask = person_mask(&l, img.width, img.height);
        Ok(Some(Person {
            detection: Detection {
                min,
                max,
                keypoints: [roi.centre; 4],
                score: l.pose_presence,
            },
            landmarks: l,
            mask,
        }))
    }

    /// Everyone in a frame. The detector is trained on one prominent person per image, so people
    /// are found in rounds: detect, run the landmarks on each new detection (one that does not
    /// overlap a person already found), then grey out the found people's masks and detect again,
    /// until a round finds nobody new or `max_people` are found.
    pub fn people(&self, img: &RgbImage, p: &DetectParams) -> Result<Vec<Person>, OnnxError> {
        let mut out: Vec<Person> = Vec::new();
        let mut work = img.clone();
        for _ in 0..p.max_people {
            let mut new = false;
            for d in self.detect(&work, p)? {
                if out.len() >= p.max_people || out.iter().any(|o| o.detection.iou(&d) > p.nms_iou)
                {
                    continue;
                }
                let l = self.landmarks(img, d.roi())?;
                if l.pose_presence >= p.min_presence {
                    let mask = person_mask(&l, img.width, img.height);
                    grey_out(&mut work, &mask);
                    out.push(Person {
                        detection: d,
                        landmarks: l,
                        mask,
                    });
                    new = true;
                }
            }
            if !new {
                break;
            }
        }
        Ok(out)
    }
}

/// `img` with the pixels of `mask` mid-grey: a person the models should no longer see.
fn grey_out(img: &mut RgbImage, mask: &Grid<bool>) {
    for (px, m) in img.data.iter_mut().zip(&mask.data) {
        if *m {
            *px = [128; 3];
        }
    }
}

/// MediaPipe's weighted NMS: the best remaining candidate and every one overlapping it by more
/// than `iou` form a cluster whose box and keypoints are the score-weighted mean.
fn weighted_nms(mut cands: Vec<Detection>, iou: f64) -> Vec<Detection> {
    cands.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut out = Vec::new();
    while let Some(top) = cands.first().cloned() {
        let (cluster, rest): (Vec<Detection>, Vec<Detection>) =
            cands.into_iter().partition(|c| c.iou(&top) > iou);
        cands = rest;
        let total: f64 = cluster.iter().map(|c| f64::from(c.score)).sum();
        let mean = |f: &dyn Fn(&Detection) -> DVec2| {
            cluster
                .iter()
                .map(|c| f(c) * f64::from(c.score))
                .sum::<DVec2>()
                / total
        };
        out.push(Detection {
            min: mean(&|c| c.min),
            max: mean(&|c| c.max),
            keypoints: std::array::from_fn(|k| mean(&|c| c.keypoints[k])),
            score: top.score,
        });
    }
    out
}

/// A person's mask rasterised into an image-size grid (only the ROI's bounding box is visited).
pub fn person_mask(l: &PersonLandmarks, width: u32, height: u32) -> Grid<bool> {
    let mut m = Grid::new(width, height, false);
    let corners = [DVec2::ZERO, DVec2::X, DVec2::Y, DVec2::ONE].map(|c| l.roi.to_image(c));
    let (lo, hi) = crate::core::raster::bounds(corners);
    let span = |a: f64, b: f64, n: u32| {
        (
            a.floor().clamp(0.0, f64::from(n)) as u32,
            (b.ceil().clamp(0.0, f64::from(n))) as u32,
        )
    };
    let ((x0, x1), (y0, y1)) = (span(lo.x, hi.x, width), span(lo.y, hi.y, height));
    for y in y0..y1 {
        for x in x0..x1 {
            if l.is_person(DVec2::new(f64::from(x) + 0.5, f64::from(y) + 0.5)) {
                m.set(x, y, true);
            }
        }
    }
    m
}

#[cfg(test)]
mod tests;
