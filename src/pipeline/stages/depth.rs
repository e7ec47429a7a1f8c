//! depth: the per-frame depth prior D of §3.2.1 — imported from a sequence folder (simulated or
//! handed in), or predicted by the configured depth network (`depth.model`, docs/MODELS.md); with
//! neither, nothing is written and the later stages run without depth.

use std::path::{Path, PathBuf};

use super::{Ctx, MODELS, Stage, StageError, from_models, import_frames, sequence_of};
use crate::io::folders::{self, frame_file};
use crate::io::images;
use crate::pipeline::StageId;
use crate::pipeline::config::Config;
use crate::pipeline::input::Input;

pub struct Depth;

impl Stage for Depth {
    fn id(&self) -> StageId {
        StageId::Depth
    }
    // 2: depth maps as depth PNGs.
    fn version(&self) -> u32 {
        2
    }
    fn deps(&self) -> &'static [StageId] {
        &[StageId::Decode]
    }
    fn params(&self, config: &Config) -> serde_json::Value {
        serde_json::json!({ "priors": config.priors, "depth": config.depth })
    }
    /// The imported priors, and the network's weights when one is set.
    fn sources(&self, input: &Input, config: &Config, frames: usize) -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = input
            .sequence()
            .map(|s| (0..frames).map(|i| s.prior_depth_path(i)).collect())
            .unwrap_or_default();
        if !config.depth.model.is_empty() {
            v.push(PathBuf::from(&config.depth.model));
        }
        v
    }
    fn writes(&self) -> &'static [&'static str] {
        &[folders::DEPTH_DIR]
    }
    fn run(&self, ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError> {
        if from_models(ctx)? {
            return depth_from_model(ctx);
        }
        if !ctx.config.priors.depth {
            return Ok(
                serde_json::json!({ "priors": "none", "reason": "priors.depth = false: the input's depth priors are not used (as without a depth network)" }),
            );
        }
        let label = import_frames(ctx, |seq, i, (w, h)| {
            Ok(images::write_depth(
                &ctx.dir
                    .join(folders::DEPTH_DIR)
                    .join(frame_file(i, folders::DEPTH_EXT)),
                &seq.prior_depth(i)?.resize_nearest(w, h),
            )?)
        })?;
        let kind = sequence_of(ctx)?
            .manifest
            .priors
            .as_ref()
            .map_or("metric-with-bias".to_owned(), |p| p.depth_kind.clone());
        Ok(serde_json::json!({ "priors": label, "depth_kind": kind }))
    }
}

/// D^m from the configured depth network, frame by frame; without one (none ships with synchmr,
/// docs/MODELS.md) nothing is written and SLAM runs monocular with its scale from the people.
fn depth_from_model(ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError> {
    let p = &ctx.config.depth;
    if p.model.is_empty() {
        return Ok(serde_json::json!({ "priors": MODELS, "depth_kind": "none" }));
    }
    let model = crate::depth::DepthModel::load(Path::new(&p.model), p.output, p.preprocess)?;
    let info = super::read_decode_info(ctx.root)?;
    let mut valid = 0usize;
    for i in 0..info.frames {
        ctx.progress.check()?;
        let d = model.predict(&images::read_rgb(&folders::decoded_frame_path(
            ctx.root, i,
        ))?)?;
        valid += d.data.iter().filter(|v| v.is_finite()).count();
        images::write_depth(
            &ctx.dir
                .join(folders::DEPTH_DIR)
                .join(frame_file(i, folders::DEPTH_EXT)),
            &d,
        )?;
        ctx.progress.step(
            (i + 1) as f64 / info.frames as f64,
            &format!("frame {}", i + 1),
        );
    }
    let pixels = info.frames * (info.intrinsics.width * info.intrinsics.height) as usize;
    Ok(
        serde_json::json!({ "priors": MODELS, "depth_kind": p.output.name(), "model": p.model, "preprocess": p.preprocess, "valid_fraction": valid as f64 / pixels.max(1) as f64 }),
    )
}
