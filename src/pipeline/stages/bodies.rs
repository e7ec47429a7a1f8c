//! bodies: camera-frame body tracks (§3.2.1's V^c_nt; the paper's 4DHumans) — imported from a
//! sequence folder, or from the people stage's landmark tracks by the landmark fit
//! (`people::fit`) or a user's HMR network (`people::hmr`); the user's track edits (`[edits]`)
//! are applied last.

use std::path::{Path, PathBuf};

use rayon::prelude::*;

use super::{
    Ctx, MODELS, Stage, StageError, from_models, prior_label, read_decode_info, read_tracks_in,
    sequence_of,
};
use crate::body::BodyModel;
use crate::core::BodyTrack;
use crate::core::landmarks::LandmarkFrame;
use crate::io::bodies::{read_track, write_track};
use crate::io::folders;
use crate::io::images;
use crate::people::BodiesBackend;
use crate::people::fit::FitReport;
use crate::pipeline::StageId;
use crate::pipeline::config::Config;
use crate::pipeline::input::Input;

pub struct Bodies;

impl Stage for Bodies {
    fn id(&self) -> StageId {
        StageId::Bodies
    }
    fn version(&self) -> u32 {
        1
    }
    /// Fitted to the people's landmarks when the priors come from the models.
    fn deps(&self) -> &'static [StageId] {
        &[StageId::Decode, StageId::People]
    }
    /// Edits enter the key only when there are some, so unedited reconstructions keep theirs.
    fn params(&self, config: &Config) -> serde_json::Value {
        if config.edits.is_empty() {
            serde_json::json!({ "priors": config.priors, "bodies": config.bodies })
        } else {
            serde_json::json!({ "priors": config.priors, "bodies": config.bodies, "edits": config.edits })
        }
    }
    /// The imported bodies, the HMR network's weights, and the body model file: every later
    /// stage poses bodies with it and reads this stage's key.
    fn sources(&self, input: &Input, config: &Config, _frames: usize) -> Vec<PathBuf> {
        let mut v = prior_body_files(input);
        if config.bodies.backend == BodiesBackend::Hmr {
            v.push(PathBuf::from(&config.bodies.hmr_model));
        }
        if !config.bodies.body_model.is_empty() {
            v.push(PathBuf::from(&config.bodies.body_model));
        }
        v
    }
    fn writes(&self) -> &'static [&'static str] {
        &[folders::BODIES_DIR, folders::EDITS_FILE]
    }
    fn run(&self, ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError> {
        if from_models(ctx)? {
            return bodies_from_landmarks(ctx, ctx.model()?);
        }
        let label = prior_label(ctx.input, ctx.config.priors.source)?;
        sequence_of(ctx)?;
        let info = read_decode_info(ctx.root)?;
        let mut read = Vec::new();
        for (n, path) in prior_body_files(ctx.input).iter().enumerate() {
            ctx.progress.check()?;
            let mut t = read_track(path, n as u32)?;
            // Keep the frames that were decoded.
            t.retain_frames(|f| f < info.frames);
            read.push(t);
        }
        let (tracks, edits) = apply_edits(ctx, read)?;
        write_tracks(ctx, &tracks)?;
        Ok(serde_json::json!({ "priors": label, "tracks": tracks.len(), "edits": edits }))
    }
}

/// A sequence folder's camera-frame body priors, in file-name order (ids default to it).
fn prior_body_files(input: &Input) -> Vec<PathBuf> {
    input
        .sequence()
        .map(|s| folders::npz_files(&s.prior_bodies_dir()).unwrap_or_default())
        .unwrap_or_default()
}

/// The tracks into `bodies/person_NN.npz`.
fn write_tracks(ctx: &Ctx<'_>, tracks: &[BodyTrack]) -> Result<(), StageError> {
    let dir = ctx.dir.join(folders::BODIES_DIR);
    std::fs::create_dir_all(&dir).map_err(|source| StageError::Io {
        path: dir.clone(),
        source,
    })?;
    for t in tracks {
        write_track(&dir.join(folders::track_file(t.id)), t)?;
    }
    Ok(())
}

/// Tracks seen in fewer frames than this get no body (a spurious detection, or too little to fit).
const MIN_TRACK_FRAMES: usize = 5;

/// Camera-frame bodies for the `people` stage's landmark tracks: fitted to the landmarks
/// (`people::fit`) or regressed from crops around them (`people::hmr`).
fn bodies_from_landmarks(
    ctx: &Ctx<'_>,
    model: &BodyModel,
) -> Result<serde_json::Value, StageError> {
    use crate::people::fit::{FitParams, fit_track};
    let info = read_decode_info(ctx.root)?;
    let tracks: Vec<(u32, Vec<LandmarkFrame>)> =
        folders::npz_files(&folders::landmarks_dir(ctx.root))?
            .iter()
            .enumerate()
            .map(|(n, p)| crate::io::landmarks::read_landmarks(p, n as u32))
            .collect::<Result<_, _>>()?;
    let long: Vec<_> = tracks
        .iter()
        .filter(|(_, frames)| frames.len() >= MIN_TRACK_FRAMES)
        .collect();
    let fitted: Vec<_> = match ctx.config.bodies.backend {
        BodiesBackend::LandmarkFit => long
            .par_iter()
            .map(|(id, frames)| {
                ctx.progress.check()?;
                Ok(fit_track(
                    model,
                    &info.intrinsics,
                    *id,
                    frames,
                    &FitParams::default(),
                ))
            })
            .collect::<Result<_, StageError>>()?,
        BodiesBackend::Hmr => regress_tracks(ctx, &long, &info.intrinsics)?,
    };
    let mut summary = Vec::new();
    for (track, report) in &fitted {
        if track.is_empty() {
            continue;
        }
        summary.push(serde_json::json!({
            "id": track.id, "frames": report.frames_fitted, "skipped": report.frames_skipped,
            "median_reprojection_px": report.median_reprojection_px, "height_m": model.stature(&report.betas),
        }));
    }
    let (edited, edits) = apply_edits(
        ctx,
        fitted
            .into_iter()
            .map(|(t, _)| t)
            .filter(|t| !t.is_empty())
            .collect(),
    )?;
    write_tracks(ctx, &edited)?;
    Ok(
        serde_json::json!({ "priors": MODELS, "backend": ctx.config.bodies.backend, "tracks": edited.len(), "fits": summary, "short_tracks_dropped": tracks.len() - summary.len(), "edits": edits }),
    )
}

/// Bodies regressed by the user's HMR network from crops around each track's landmarks.
fn regress_tracks(
    ctx: &Ctx<'_>,
    long: &[&(u32, Vec<LandmarkFrame>)],
    k: &crate::core::Intrinsics,
) -> Result<Vec<(BodyTrack, FitReport)>, StageError> {
    let hmr = crate::people::hmr::Regressor::load(Path::new(&ctx.config.bodies.hmr_model))?;
    let image_of = |f: usize| -> Result<_, StageError> {
        Ok(images::read_rgb(&folders::decoded_frame_path(ctx.root, f))?)
    };
    let mut out = Vec::new();
    for (n, (id, frames)) in long.iter().enumerate() {
        ctx.progress.check()?;
        let t = hmr.track(*id, frames, &image_of, k)?;
        let report = FitReport {
            frames_fitted: t.len(),
            frames_skipped: frames.len() - t.len(),
            median_reprojection_px: f64::NAN,
            betas: t
                .params
                .first()
                .map_or([0.0; crate::core::sequence::NUM_BETAS], |p| p.betas),
        };
        out.push((t, report));
        ctx.progress
            .step((n + 1) as f64 / long.len() as f64, "regressing bodies");
    }
    Ok(out)
}

/// The user's track edits (`[edits]`), applied to the bodies stage's tracks; what they did is
/// written to `edits.json` beside them (absent without edits) for the stages that pair masks
/// with bodies.
fn apply_edits(
    ctx: &Ctx<'_>,
    tracks: Vec<BodyTrack>,
) -> Result<(Vec<BodyTrack>, serde_json::Value), StageError> {
    let edits = &ctx.config.edits;
    if edits.is_empty() {
        return Ok((tracks, serde_json::Value::Null));
    }
    let (tracks, report) = edits.apply(tracks).map_err(StageError::Input)?;
    folders::write_json(&ctx.dir.join(folders::EDITS_FILE), &report)?;
    let summary = serde_json::json!({ "new_ids": report.new_ids, "id_changes": report.id_changes.len(), "rows_dropped_bad_frames": report.rows_dropped_bad_frames });
    Ok((tracks, summary))
}

/// What the track edits did (`stages/bodies/edits.json`), if there were any.
pub fn read_edit_report(
    root: &Path,
) -> Result<Option<crate::people::edits::EditReport>, StageError> {
    let path = folders::edits_path(root);
    match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| StageError::Input(format!("{}: {e}", path.display()))),
        Err(_) => Ok(None),
    }
}

/// Reads the camera-frame tracks the `bodies` stage wrote.
pub fn read_bodies(root: &Path) -> Result<Vec<BodyTrack>, StageError> {
    read_tracks_in(&folders::camera_bodies_dir(root))
}
