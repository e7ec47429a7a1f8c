//! A learned optical-flow network (RAFT-style) as the source of the correspondence targets p*_ij
//! of the dense bundle adjustment (the paper's E_Σ; DROID-SLAM's own update operator is a learned
//! flow), run with ONNX Runtime behind the same [`Correspondence`] trait as the classical default.
//! The network gets both frames whole and returns a dense flow field; the targets are that field
//! sampled at the grid points, and the confidences are computed as for Lucas–Kanade, from the
//! forward–backward consistency of two runs (i → j, j → i) and the patches' ZNCC, so both backends
//! weigh their matches the same way. Contract: [`FLOW`] (docs/MODELS.md).

use std::sync::Mutex;

use glam::DVec2;

use super::flow::{Correspondence, LucasKanade, Match};
use super::pyramid::{Level, Pyramid};
use crate::onnx::{Contract, Dim, Elem, Model, OnnxError, TensorSpec};

/// The contract of a flow model. H and W may be fixed by the model (the frames are resampled to
/// them and the flow scaled back) or dynamic (the frames go in at working resolution).
pub const FLOW: Contract = Contract {
    name: "optical flow",
    inputs: &[
        TensorSpec {
            name: "image1",
            dims: &[Dim::Fixed(1), Dim::Fixed(3), Dim::Any("H"), Dim::Any("W")],
            meaning: "the source frame, RGB in 0–1 (the SLAM's grey frame in all three channels)",
            elem: Elem::F32,
        },
        TensorSpec {
            name: "image2",
            dims: &[Dim::Fixed(1), Dim::Fixed(3), Dim::Any("H"), Dim::Any("W")],
            meaning: "the target frame, same layout",
            elem: Elem::F32,
        },
    ],
    outputs: &[TensorSpec {
        name: "flow",
        dims: &[Dim::Fixed(1), Dim::Fixed(2), Dim::Any("H"), Dim::Any("W")],
        meaning: "(dx, dy) in pixels of the model's input: where each pixel of image1 is in image2",
        elem: Elem::F32,
    }],
};

/// A flow network behind [`Correspondence`].
pub struct OnnxFlow {
    model: Model,
    /// Supplies the confidence (ZNCC and forward–backward scale) exactly as the default backend.
    scorer: LucasKanade,
    /// The first inference failure; the trait cannot return errors, the SLAM stage reports it.
    error: Mutex<Option<OnnxError>>,
}

/// A dense flow field at some resolution, and the factor from level-0 pixels to its pixels.
struct Field {
    scale: DVec2,
    dx: Level,
    dy: Level,
}

impl Field {
    /// The flow (level-0 pixels) at level-0 point `p`, bilinear; `None` outside.
    fn at(&self, p: DVec2) -> Option<DVec2> {
        let q = (p + 0.5) * self.scale - 0.5;
        let (dx, dy) = (self.dx.sample(q.x, q.y)?, self.dy.sample(q.x, q.y)?);
        Some(DVec2::new(f64::from(dx), f64::from(dy)) / self.scale)
    }
}

impl OnnxFlow {
    pub fn load(path: &std::path::Path) -> Result<Self, OnnxError> {
        Ok(Self {
            model: Model::load(path, FLOW)?,
            scorer: LucasKanade::default(),
            error: Mutex::new(None),
        })
    }

    /// The first inference error, if any run failed (its matches were reported as none).
    pub fn take_error(&self) -> Option<OnnxError> {
        self.error.lock().ok().and_then(|mut e| e.take())
    }

    /// The model's input size for a frame of `w × h`: its fixed H, W, or the frame's.
    fn input_size(&self, w: usize, h: usize) -> (usize, usize) {
        let shape = self.model.input_shape(0);
        let fixed = |i: usize, dflt: usize| {
            shape
                .get(i)
                .copied()
                .filter(|d| *d > 0)
                .map_or(dflt, |d| d as usize)
        };
        (fixed(3, w), fixed(2, h))
    }

    /// Level 0 of `p` resampled to `w × h` (pixel centres aligned), three equal channels, NCHW.
    fn tensor(p: &Level, w: usize, h: usize) -> Vec<f32> {
        let (sx, sy) = (p.width as f64 / w as f64, p.height as f64 / h as f64);
        let mut grey = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let (u, v) = (
                    ((x as f64 + 0.5) * sx - 0.5).clamp(0.0, (p.width - 1) as f64),
                    ((y as f64 + 0.5) * sy - 0.5).clamp(0.0, (p.height - 1) as f64),
                );
                grey.push(p.sample(u, v).unwrap_or(0.0));
            }
        }
        [grey.as_slice(), grey.as_slice(), grey.as_slice()].concat()
    }

    fn field(&self, src: &Level, dst: &Level) -> Result<Field, OnnxError> {
        let (w, h) = self.input_size(src.width, src.height);
        let out = self.model.run(vec![
            (vec![1, 3, h, w], Self::tensor(src, w, h)),
            (vec![1, 3, h, w], Self::tensor(dst, w, h)),
        ])?;
        let Some((shape, data)) = out.into_iter().next() else {
            return Err(OnnxError::Run {
                path: self.model.path().to_path_buf(),
                message: "no flow output".into(),
            });
        };
        let (fh, fw) = (shape[2], shape[3]);
        if fh < 2 || fw < 2 || data.len() != 2 * fh * fw {
            return Err(OnnxError::Run {
                path: self.model.path().to_path_buf(),
                message: format!("flow has shape {shape:?}"),
            });
        }
        let (dx, dy) = data.split_at(fh * fw);
        // Flow is in the model's input pixels; its own size may differ again (a 1/8-resolution head).
        let out_scale = DVec2::new(fw as f64 / w as f64, fh as f64 / h as f64);
        let dx: Vec<f32> = dx
            .iter()
            .map(|v| (f64::from(*v) * out_scale.x) as f32)
            .collect();
        let dy: Vec<f32> = dy
            .iter()
            .map(|v| (f64::from(*v) * out_scale.y) as f32)
            .collect();
        Ok(Field {
            scale: DVec2::new(fw as f64 / src.width as f64, fh as f64 / src.height as f64),
            dx: Level {
                width: fw,
                height: fh,
                data: dx,
            },
            dy: Level {
                width: fw,
                height: fh,
                data: dy,
            },
        })
    }
}

impl Correspondence for OnnxFlow {
    fn track(
        &self,
        src: &Pyramid,
        dst: &Pyramid,
        points: &[DVec2],
        guesses: &[Option<DVec2>],
    ) -> Vec<Match> {
        let (Some(s0), Some(d0)) = (src.levels.first(), dst.levels.first()) else {
            return vec![Match::NONE; points.len()];
        };
        let fields = self
            .field(s0, d0)
            .and_then(|f| Ok((f, self.field(d0, s0)?)));
        let (forward, backward) = match fields {
            Ok(f) => f,
            Err(e) => {
                if let Ok(mut slot) = self.error.lock() {
                    slot.get_or_insert(e);
                }
                return vec![Match::NONE; points.len()];
            }
        };
        points
            .iter()
            .zip(guesses)
            .map(|(&p, g)| {
                // The trait's promise: points without a guess (people, outside the view) are not matched.
                if g.is_none() {
                    return Match::NONE;
                }
                let Some(f) = forward.at(p) else {
                    return Match::NONE;
                };
                let q = p + f;
                let Some(b) = backward.at(q) else {
                    return Match::NONE;
                };
                let fb = (q + b - p).length();
                match self.scorer.confidence(s0, d0, p, q, fb) {
                    Some(c) => Match {
                        target: q,
                        confidence: c,
                    },
                    None => Match::NONE,
                }
            })
            .collect()
    }
}
