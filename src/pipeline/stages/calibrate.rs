//! calibrate: §3.2.2, human-aware depth calibration — the depth prior's (s, o) (or, for an
//! inverse-relative prior, its disparity map) fitted so that the people's pixels meet their
//! camera-frame meshes in depth (E_depth) and size (E_size), weighted by λ, and the prior's floor
//! meets the floor those bodies stand on (E_floor, `calibrate.floor_weight`; src/calibrate). Writes
//! the map alone (`calibration.json`): calibrated depth is read back through it
//! (`calibrate::CalibratedDepth`). Without a depth prior, or with nobody in the clip to calibrate
//! it against, it writes nothing and says why: the SLAM then runs monocular.

use super::{
    Ctx, DecodeInfo, Stage, StageError, has_depth_prior, read_bodies, read_decode_info,
    read_edit_report, section,
};
use crate::calibrate::{self, CalibrateError};
use crate::core::{DepthMap, InstanceMask};
use crate::io::folders;
use crate::io::images;
use crate::pipeline::StageId;
use crate::pipeline::config::Config;

pub struct Calibrate;

impl Stage for Calibrate {
    fn id(&self) -> StageId {
        StageId::Calibrate
    }
    // 2: calibrated depth as its map only. 3: the people's floor term (E_floor). 4: nobody to
    // calibrate against is no calibration, not an error.
    fn version(&self) -> u32 {
        4
    }
    fn deps(&self) -> &'static [StageId] {
        &[
            StageId::Decode,
            StageId::Depth,
            StageId::People,
            StageId::Bodies,
        ]
    }
    fn params(&self, config: &Config) -> serde_json::Value {
        section(&config.calibrate)
    }
    fn writes(&self) -> &'static [&'static str] {
        &[folders::CALIBRATION_FILE]
    }
    fn run(&self, ctx: &Ctx<'_>) -> Result<serde_json::Value, StageError> {
        if !has_depth_prior(ctx.root) {
            return Ok(
                serde_json::json!({ "mode": "none", "reason": "no depth prior (no depth model is configured): SLAM runs monocular and takes its scale from the people" }),
            );
        }
        let info = read_decode_info(ctx.root)?;
        let (obs, floor) = observe(ctx, &info)?;
        ctx.progress.check()?;
        if obs.is_empty() {
            // A clip with nobody in it still runs: without a calibration the SLAM runs monocular,
            // as it does without a depth prior. An error here would lose the whole run.
            return Ok(serde_json::json!({
                "mode": "none",
                "reason": "nobody to calibrate the depth against (no frame has a person whose body overlaps their mask): the depth prior is not used; SLAM runs monocular, up to scale where no one gives it one",
            }));
        }
        // Disparity space for an inverse-relative prior (what the depth stage said it wrote).
        let mut params = ctx.config.calibrate.clone();
        params.space = params.space.for_prior(&prior_depth_kind(ctx));
        let cal = calibrate::calibrate_with_floor(&obs, &floor, info.frames, &params, ctx.progress)
            .map_err(|e| match e {
                CalibrateError::Cancelled => StageError::Cancelled,
                e => e.into(),
            })?;
        folders::write_json(&ctx.dir.join(folders::CALIBRATION_FILE), &cal)?;
        Ok(serde_json::json!({
            "scale": cal.scale, "offset_m": cal.offset_m, "mode": cal.mode, "space": cal.space, "observations": cal.observations.len(),
            "outliers": cal.observations.iter().filter(|o| o.outlier).count(),
            "e_before": cal.energies_before.total, "e_after": cal.energies_after.total, "iterations": cal.iterations,
            "floor": cal.floor,
        }))
    }
}

/// The kind of depth prior the depth stage wrote (`depth_kind` of its record), "" if unknown.
fn prior_depth_kind(ctx: &Ctx<'_>) -> String {
    std::fs::read(ctx.stage("depth").join(crate::pipeline::cache::RECORD))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .and_then(|v| v["summary"]["depth_kind"].as_str().map(str::to_owned))
        .unwrap_or_default()
}

/// The people's observations in every frame: the prior's depth under each person's mask (S_nt
/// pairs track n with mask value n + 1, renamed as the user's edits renamed the tracks) against
/// their posed meshes; and, with `floor_weight` > 0, the prior's floor candidates against the
/// people's floor in each camera (`humans::ground`).
fn observe(
    ctx: &Ctx<'_>,
    info: &DecodeInfo,
) -> Result<(Vec<calibrate::Observation>, Vec<calibrate::FloorFrame>), StageError> {
    let report = read_edit_report(ctx.root)?;
    let prior_dir = folders::prior_depth_dir(ctx.root);
    let load = |f: usize| -> Result<(DepthMap, InstanceMask), calibrate::ObserveError> {
        let depth = images::read_depth(&folders::depth_frame_path(&prior_dir, f))?;
        let mut mask = images::read_instance_mask(&folders::mask_path(ctx.root, f))?;
        if let Some(report) = &report {
            for v in mask.0.data.iter_mut().filter(|v| **v > 0) {
                *v = (report.rename(u32::from(*v) - 1, f) + 1).min(u32::from(u16::MAX)) as u16;
            }
        }
        Ok((depth, mask))
    };
    let bodies = read_bodies(ctx.root)?;
    let frames = calibrate::Frames {
        count: info.frames,
        load: &load,
    };
    let fail = |e| match e {
        calibrate::ObserveError::Cancelled => StageError::Cancelled,
        e => StageError::Calibrate(e.into()),
    };
    let obs = calibrate::observe_frames(
        &info.intrinsics,
        &frames,
        &bodies,
        ctx.model()?,
        &[],
        ctx.config.calibrate.edge_reject,
        ctx.progress,
    )
    .map_err(fail)?;
    if ctx.config.calibrate.floor_weight <= 0.0 {
        return Ok((obs, Vec::new()));
    }
    let floors =
        crate::humans::ground::floor_in_cameras(ctx.model()?, &bodies, info.frames, info.fps);
    let floor = calibrate::observe_floor(&info.intrinsics, &frames, &floors, &[], ctx.progress)
        .map_err(fail)?;
    Ok((obs, floor))
}
