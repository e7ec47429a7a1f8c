//! The stages of this build, one file each behind one [`Stage`] trait: a stage's name, version,
//! the stages it reads, its parameters, the files outside the reconstruction it reads, what it
//! writes and how it runs are defined in its file; the runner (`pipeline::Pipeline`) iterates over
//! them and owns keys, caching and events. Each is a pure function of its inputs and parameters:
//! it reads what it needs from the input or from earlier stages' folders (through
//! `io::folders`) and writes into its own. `decode` brings frames to the working resolution;
//! `depth`, `people` and `bodies` take their priors from the input (simulated or imported) or
//! compute them from the frames (`models`: the shipped people models and the landmark body fit of
//! src/people; no depth network ships, so without one `calibrate` has nothing to calibrate, SLAM
//! runs monocular with its scale from the people, and the scene is the BA's depths); `calibrate` is
//! §3.2.2 (E_depth + λ E_size over (s, o)); `slam` is §3.2.3 (src/slam); `place` is §3.3.1 with the
//! floor from the people (src/humans); `scene` builds the cloud (src/scene); `refine` is §3.3.2.

mod bodies;
mod calibrate;
mod decode;
mod depth;
mod people;
mod place;
mod refine;
mod scene;
mod slam;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use rayon::prelude::*;

use super::StageId;
use super::config::{Config, PriorSource};
use super::input::Input;
use crate::body::BodyModel;
use crate::calibrate::{CalibrateError, CalibratedDepth};
use crate::core::Progress;
use crate::io::bodies::read_track;
use crate::io::folders::{self, FolderError};
use crate::io::images::ImageError;
use crate::io::npz::NpzError;

pub use bodies::{read_bodies, read_edit_report};
pub use decode::{DecodeInfo, count, read_decode_info, working_size};

/// One stage of the pipeline (docs/PIPELINE.md's table). The runner keys a stage by its version,
/// its parameters, its dependencies' keys and the content of its sources; a stage whose sealed
/// outputs match its key is reused.
pub trait Stage: Sync {
    fn id(&self) -> StageId;
    /// Bumped when the output for the same inputs changes, so that old caches are not reused.
    fn version(&self) -> u32;
    /// The stages whose outputs this one reads.
    fn deps(&self) -> &'static [StageId];
    /// Its parameters as they enter its key: the config sections it reads.
    fn params(&self, config: &Config) -> serde_json::Value;
    /// Files outside the reconstruction whose content decides its output (frames, priors, model
    /// weights), hashed into its key; `frames` is the count decode will keep (0 for a video).
    fn sources(&self, _input: &Input, _config: &Config, _frames: usize) -> Vec<PathBuf> {
        Vec::new()
    }
    /// The files and folders it writes into its own folder (docs/FORMAT.md), besides the cache's
    /// record.
    fn writes(&self) -> &'static [&'static str];
    /// Runs it; returns the summary the report and the app show.
    fn run(&self, ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError>;
}

/// The stage behind an id.
pub fn stage(id: StageId) -> &'static dyn Stage {
    match id {
        StageId::Decode => &decode::Decode,
        StageId::Depth => &depth::Depth,
        StageId::People => &people::People,
        StageId::Bodies => &bodies::Bodies,
        StageId::Calibrate => &calibrate::Calibrate,
        StageId::Slam => &slam::Slam,
        StageId::Place => &place::Place,
        StageId::Scene => &scene::Scene,
        StageId::Refine => &refine::Refine,
    }
}

/// A config section as a stage's key parameter.
fn section<T: serde::Serialize>(value: &T) -> serde_json::Value {
    serde_json::to_value(value).unwrap_or_default()
}

#[derive(Debug, thiserror::Error)]
pub enum StageError {
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error(transparent)]
    Folder(#[from] FolderError),
    #[error(transparent)]
    Npz(#[from] NpzError),
    #[error(transparent)]
    Calibrate(#[from] CalibrateError),
    #[error(transparent)]
    Body(#[from] crate::body::BodyModelError),
    #[error(transparent)]
    Tum(#[from] crate::io::tum::TumError),
    #[error(transparent)]
    Ply(#[from] crate::io::ply::PlyError),
    #[error(transparent)]
    Video(#[from] crate::io::video::VideoError),
    /// A model file (depth, detector, HMR, flow, denoiser): missing, of another contract, failing.
    #[error(transparent)]
    Onnx(#[from] crate::onnx::OnnxError),
    #[error("{0}")]
    Input(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cancelled")]
    Cancelled,
}

impl From<crate::core::Cancelled> for StageError {
    fn from(_: crate::core::Cancelled) -> Self {
        StageError::Cancelled
    }
}

/// What a running stage sees: the reconstruction, its own folder, the input, the parameters, its
/// progress and cancel flag, and the run's body model (loaded by the first stage that asks).
pub struct Ctx<'a> {
    pub root: &'a Path,
    pub dir: PathBuf,
    pub input: &'a Input,
    pub config: &'a Config,
    pub progress: &'a Progress,
    pub body_model: &'a OnceLock<BodyModel>,
    /// `bundled` or a body model file's path (`Pipeline::body_model_source`).
    pub body_model_source: &'a str,
}

impl<'a> Ctx<'a> {
    fn stage(&self, name: &str) -> PathBuf {
        folders::stage_dir(self.root, name)
    }

    /// The run's body model; loaded once, by the first stage that poses bodies.
    pub fn model(&self) -> Result<&'a BodyModel, StageError> {
        if let Some(m) = self.body_model.get() {
            return Ok(m);
        }
        let m = BodyModel::named(self.body_model_source, Path::new(""))?;
        Ok(self.body_model.get_or_init(|| m))
    }
}

/// Resolves `auto` and checks that the input can provide the priors asked for. Returns the label
/// written into every output: `simulated` or `imported` (from the sequence folder), or `models`
/// (computed from the frames: the shipped people models, the landmark body fit, and a depth model
/// when one is configured).
pub fn prior_label(input: &Input, source: PriorSource) -> Result<&'static str, StageError> {
    let has = input.priors_source();
    match (source, has.as_deref()) {
        (PriorSource::Models, _) | (PriorSource::Auto, None) => Ok(MODELS),
        (PriorSource::Simulated, Some("simulated")) | (PriorSource::Auto, Some("simulated")) => {
            Ok("simulated")
        }
        (PriorSource::Simulated, other) => Err(StageError::Input(format!(
            "{}: --priors simulated needs a synthetic sequence with simulated priors; this input has {}",
            input.path().display(),
            other.map_or("no priors".to_owned(), |o| format!("{o} priors"))
        ))),
        (PriorSource::Import, None) => Err(StageError::Input(format!(
            "{}: --priors import needs a sequence folder with priors/ (docs/FORMAT.md)",
            input.path().display()
        ))),
        (PriorSource::Import | PriorSource::Auto, Some(_)) => Ok("imported"),
    }
}

/// The label of priors computed from the frames.
pub const MODELS: &str = "models";

fn from_models(ctx: &Ctx<'_>) -> Result<bool, StageError> {
    Ok(prior_label(ctx.input, ctx.config.priors.source)? == MODELS)
}

/// Whether the `depth` stage wrote a depth map per frame (it writes none without a depth model).
pub fn has_depth_prior(root: &Path) -> bool {
    folders::depth_frame_path(&folders::prior_depth_dir(root), 0).is_file()
}

/// Whether the `calibrate` stage calibrated the depth (its map read back by
/// `calibrate::CalibratedDepth`).
pub fn has_calibrated_depth(root: &Path) -> bool {
    folders::calibration_path(root).is_file()
}

/// The calibrated depth, or an error saying the calibrate stage gave none.
fn calibrated_depth(ctx: &Ctx<'_>) -> Result<CalibratedDepth, StageError> {
    CalibratedDepth::open(ctx.root)?.ok_or_else(|| {
        StageError::Input(format!(
            "{}: missing: the calibrate stage has not calibrated the depth",
            folders::calibration_path(ctx.root).display()
        ))
    })
}

fn sequence_of<'a>(ctx: &'a Ctx<'_>) -> Result<&'a folders::Sequence, StageError> {
    ctx.input.sequence().ok_or_else(|| {
        StageError::Input("priors can only be imported from a sequence folder".into())
    })
}

/// Imports one prior file per decoded frame with `copy(sequence, frame, (w, h))`, in parallel.
fn import_frames(
    ctx: &Ctx<'_>,
    copy: impl Fn(&folders::Sequence, usize, (u32, u32)) -> Result<(), StageError> + Sync,
) -> Result<&'static str, StageError> {
    let label = prior_label(ctx.input, ctx.config.priors.source)?;
    let seq = sequence_of(ctx)?;
    let info = read_decode_info(ctx.root)?;
    let size = (info.intrinsics.width, info.intrinsics.height);
    (0..info.frames)
        .into_par_iter()
        .try_for_each(|i| -> Result<(), StageError> {
            ctx.progress.check()?;
            copy(seq, i, size)
        })?;
    Ok(label)
}

/// The `.npz` tracks of a stage's folder, in file-name order (ids default to that order).
pub fn read_tracks_in(dir: &Path) -> Result<Vec<crate::core::BodyTrack>, StageError> {
    folders::npz_files(dir)?
        .iter()
        .enumerate()
        .map(|(n, p)| Ok(read_track(p, n as u32)?))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The runner visits `StageId::ALL` in order: a stage's dependencies must come before it, and
    /// each id must lead to its own stage.
    #[test]
    fn every_stage_is_its_own_and_runs_after_what_it_reads() {
        for (n, id) in StageId::ALL.into_iter().enumerate() {
            assert_eq!(stage(id).id(), id);
            for d in id.deps() {
                let at = StageId::ALL.iter().position(|s| s == d);
                assert!(
                    at.is_some_and(|at| at < n),
                    "{} reads {}, which runs after it",
                    id.name(),
                    d.name()
                );
            }
            assert!(
                !stage(id).writes().is_empty(),
                "{} writes nothing",
                id.name()
            );
        }
    }
}
