//! Monocular depth from a user-supplied ONNX network: the paper's D^m_t (§3.2.1, ZoeDepth there),
//! which `calibrate` then brings to metric scale with the people (§3.2.2, D = s·D^m + o). The
//! network is run on each frame with the pre-processing of the model family it came from
//! (Hugging Face's image processors: Depth-Anything, MiDaS/DPT, ZoeDepth) and its output is
//! brought to the working resolution and to a depth-like quantity: metric and relative depth as
//! they are, inverse-relative depth (disparity, as MiDaS and Depth-Anything's base models give)
//! inverted after normalising its median to 1, so that the calibration's affine (s, o) fits it to
//! first order. Contract: [`DEPTH`] (docs/MODELS.md).

pub mod registry;

use serde::{Deserialize, Serialize};

use crate::core::{DepthMap, Grid, RgbImage};
use crate::onnx::{Contract, Dim, Elem, Model, OnnxError, TensorSpec};

/// The contract of a depth model, in Hugging Face Optimum's export names.
pub const DEPTH: Contract = Contract {
    name: "monocular depth",
    inputs: &[TensorSpec {
        name: "pixel_values",
        dims: &[Dim::Fixed(1), Dim::Fixed(3), Dim::Any("H"), Dim::Any("W")],
        meaning: "the frame, RGB, resized and normalised as `depth.preprocess` says (fixed H, W are used as they are)",
        elem: Elem::F32,
    }],
    outputs: &[TensorSpec {
        name: "predicted_depth",
        dims: &[Dim::Fixed(1), Dim::Any("H'"), Dim::Any("W'")],
        meaning: "depth over the input image, of the kind `depth.output` says (metric, relative or inverse-relative)",
        elem: Elem::F32,
    }],
};

/// What the network's output means.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum DepthOutput {
    /// Metres (ZoeDepth, Depth-Anything's metric models).
    #[default]
    Metric,
    /// Depth up to an affine map.
    Relative,
    /// Inverse depth up to an affine map (MiDaS, Depth-Anything's base models).
    InverseRelative,
}

impl DepthOutput {
    pub fn name(self) -> &'static str {
        match self {
            DepthOutput::Metric => "metric",
            DepthOutput::Relative => "relative",
            DepthOutput::InverseRelative => "inverse-relative",
        }
    }

    /// The network's values as depth-like ones (NaN where there is nothing usable): metric and
    /// relative depth as they are, inverse depth inverted after dividing by its median.
    fn to_depth_like(self, values: &mut [f32]) {
        match self {
            DepthOutput::Metric | DepthOutput::Relative => {
                for v in values.iter_mut().filter(|v| **v <= 0.0) {
                    *v = f32::NAN;
                }
            }
            DepthOutput::InverseRelative => {
                let mut positive: Vec<f32> = values.iter().copied().filter(|v| *v > 0.0).collect();
                let median = if positive.is_empty() {
                    1.0
                } else {
                    let mid = positive.len() / 2;
                    *positive.select_nth_unstable_by(mid, f32::total_cmp).1
                };
                // Disparity near 0 is the far background: capped at 100 × the median depth.
                for v in values.iter_mut() {
                    *v = 1.0 / (*v / median).max(0.01);
                }
            }
        }
    }
}

/// The model family's pre-processing (Hugging Face's processor defaults for it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Preprocess {
    /// 518 × 518 target, sides multiples of 14, ImageNet mean and std.
    #[default]
    DepthAnything,
    /// 384 × 384 target, sides multiples of 32, mean = std = 0.5.
    Midas,
    /// 384 × 512 target, sides multiples of 32, mean = std = 0.5.
    Zoedepth,
}

struct Recipe {
    target: (usize, usize),
    multiple: usize,
    mean: [f32; 3],
    std: [f32; 3],
}

impl Preprocess {
    fn recipe(self) -> Recipe {
        let half = Recipe {
            target: (384, 384),
            multiple: 32,
            mean: [0.5; 3],
            std: [0.5; 3],
        };
        match self {
            Preprocess::DepthAnything => Recipe {
                target: (518, 518),
                multiple: 14,
                mean: [0.485, 0.456, 0.406],
                std: [0.229, 0.224, 0.225],
            },
            Preprocess::Midas => half,
            Preprocess::Zoedepth => Recipe {
                target: (384, 512),
                ..half
            },
        }
    }

    /// The network's input size (H, W) for a frame of `h × w`: DPT's keep-aspect resize (the
    /// scale of the side that changes least, both sides rounded to the multiple).
    pub fn input_size(self, h: usize, w: usize) -> (usize, usize) {
        let r = self.recipe();
        let (sh, sw) = (r.target.0 as f64 / h as f64, r.target.1 as f64 / w as f64);
        let s = if (1.0 - sw).abs() < (1.0 - sh).abs() {
            sw
        } else {
            sh
        };
        let round = |v: f64| (((v / r.multiple as f64).round() as usize).max(1)) * r.multiple;
        (round(h as f64 * s), round(w as f64 * s))
    }
}

/// The `[depth]` table: which network, if any, gives D^m when the priors come from the models.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct DepthParams {
    /// ONNX file of a monocular depth network ("" = none: SLAM runs monocular and takes its scale
    /// from the people).
    pub model: String,
    pub output: DepthOutput,
    pub preprocess: Preprocess,
}

impl DepthParams {
    /// A registry name in `model` (`depth-anything-v2-small`, docs/MODELS.md) becomes its
    /// installed file, with the registry's pre-processing and output kind (facts of the file, so
    /// they replace `output` and `preprocess`); a path stays as it is.
    pub fn resolve_known_model(&mut self) -> Result<(), String> {
        let m = &self.model;
        if m.is_empty() || m.contains('/') || m.contains('\\') || m.ends_with(".onnx") {
            return Ok(());
        }
        let Some(known) = registry::find(m).map_err(|e| e.to_string())? else {
            return Ok(()); // A file name in the working folder: checked when it is loaded.
        };
        let Some(path) = registry::installed(&known.name) else {
            return Err(format!(
                "depth.model = {m:?} is a known model that is not installed here: run `synchmr models install {m}` (or give a path to an .onnx file)"
            ));
        };
        self.model = path.display().to_string();
        self.output = known.output;
        self.preprocess = known.preprocess;
        Ok(())
    }
}

/// A loaded depth network and how to read it.
pub struct DepthModel {
    model: Model,
    pub output: DepthOutput,
    pub preprocess: Preprocess,
}

impl DepthModel {
    pub fn load(
        path: &std::path::Path,
        output: DepthOutput,
        preprocess: Preprocess,
    ) -> Result<Self, OnnxError> {
        Ok(Self {
            model: Model::load(path, DEPTH)?,
            output,
            preprocess,
        })
    }

    pub fn path(&self) -> &std::path::Path {
        self.model.path()
    }

    /// The depth-like map of `frame` at the frame's size (NaN where the network gives nothing
    /// usable: a non-positive metric or relative depth).
    pub fn predict(&self, frame: &RgbImage) -> Result<DepthMap, OnnxError> {
        let (w0, h0) = (frame.width as usize, frame.height as usize);
        let shape = self.model.input_shape(0);
        let fixed = |i: usize| shape.get(i).copied().filter(|d| *d > 0).map(|d| d as usize);
        let (h, w) = match (fixed(2), fixed(3)) {
            (Some(h), Some(w)) => (h, w),
            _ => self.preprocess.input_size(h0, w0),
        };
        let input = self.input_tensor(frame, (h, w))?;
        let out = self.model.run(vec![(vec![1, 3, h, w], input)])?;
        let Some((oshape, data)) = out.into_iter().next() else {
            return Err(OnnxError::Run {
                path: self.path().into(),
                message: "no depth output".into(),
            });
        };
        // The contract's [1, H', W'] (docs/MODELS.md); any other rank is refused below.
        let (oh, ow) = match oshape.as_slice() {
            [_, oh, ow] => (*oh, *ow),
            _ => (0, 0),
        };
        if oh == 0 || ow == 0 || data.len() != oh * ow {
            return Err(OnnxError::Run {
                path: self.path().into(),
                message: format!("predicted_depth has shape {oshape:?}"),
            });
        }
        let mut values = Grid {
            width: ow as u32,
            height: oh as u32,
            data,
        }
        .resize_bilinear(frame.width, frame.height)
        .data;
        self.output.to_depth_like(&mut values);
        Ok(Grid {
            width: frame.width,
            height: frame.height,
            data: values,
        })
    }

    /// The frame resized to the network's `(h, w)` input, normalised by its family's recipe, as
    /// a (3, h, w) tensor.
    fn input_tensor(
        &self,
        frame: &RgbImage,
        (h, w): (usize, usize),
    ) -> Result<Vec<f32>, OnnxError> {
        let rgb = image::RgbImage::from_raw(
            frame.width,
            frame.height,
            frame.data.iter().flatten().copied().collect(),
        )
        .ok_or_else(|| OnnxError::Run {
            path: self.path().into(),
            message: "the frame's pixel buffer does not match its size".into(),
        })?;
        let resized = image::imageops::resize(
            &rgb,
            w as u32,
            h as u32,
            image::imageops::FilterType::CatmullRom,
        );
        let r = self.preprocess.recipe();
        let mut input = vec![0f32; 3 * h * w];
        for (i, p) in resized.pixels().enumerate() {
            for c in 0..3 {
                input[c * h * w + i] = (f32::from(p.0[c]) / 255.0 - r.mean[c]) / r.std[c];
            }
        }
        Ok(input)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_keep_aspect_resize_rounds_to_the_family_multiple() {
        // 512 × 384 frames: Depth-Anything scales by 518 / 512 (the smaller change), 388.5 rounds to 392 = 28 × 14.
        assert_eq!(Preprocess::DepthAnything.input_size(384, 512), (392, 518));
        assert_eq!(Preprocess::Midas.input_size(384, 512), (384, 512));
        assert_eq!(Preprocess::Zoedepth.input_size(384, 512), (384, 512));
        assert_eq!(Preprocess::Zoedepth.input_size(720, 1280), (384, 672));
    }
}
