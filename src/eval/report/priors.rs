//! `synchmr eval --priors`: how good a sequence's priors are before any stage uses them
//! (`priors.*` of docs/METRICS.md): the depth prior raw and after the best affine map, the
//! camera-frame body prior, the masks and the ids they carry.

use super::{EvalError, Metrics, match_to_truth};
use crate::body::BodyModel;
use crate::eval::identity::IdentityAccumulator;
use crate::eval::metrics::{self, AffineFit, AffineSpace, DepthAccumulator, apply_affine};
use crate::io::folders::Sequence;

/// How good a sequence's priors are before any stage uses them: the raw depth prior against the
/// true depth (`priors.depth.*`, also after the best affine map to the truth over the whole
/// sequence and per frame: what no calibration of the prior's ambiguity can remove), the
/// camera-frame body prior against the true camera-frame bodies (`priors.bodies.pa_mpjpe_mm`,
/// `priors.bodies.root_depth_error_pct`: the pelvis's error along z as a percentage of its true
/// depth, and how long that error persists: its lag-1 autocorrelation), the mask prior against
/// the true masks (`priors.masks.iou`, mean over every (frame, person) with a visible true mask)
/// and the ids the masks carry (`priors.people.*`).
pub fn evaluate_priors(seq: &Sequence) -> Result<Metrics, EvalError> {
    let mut m = Metrics::default();
    let (source, kind) = seq
        .manifest
        .priors
        .as_ref()
        .map_or(("none".to_owned(), String::new()), |p| {
            (p.source.clone(), p.depth_kind.clone())
        });
    m.set("priors.source", source);
    depth_and_mask_priors(seq, AffineSpace::for_kind(&kind), &mut m)?;
    body_priors(seq, &mut m)?;
    Ok(m)
}

/// `priors.depth.*` (raw, and after the best affine map in `space` over the sequence and per
/// frame), `priors.masks.iou` and `priors.people.*`.
fn depth_and_mask_priors(
    seq: &Sequence,
    space: AffineSpace,
    m: &mut Metrics,
) -> Result<(), EvalError> {
    let mut depth = DepthAccumulator::default();
    let mut sequence_fit = AffineFit::default();
    let mut frame_fits = Vec::with_capacity(seq.frame_count());
    let (mut iou_sum, mut iou_n) = (0.0, 0usize);
    let mut identities = IdentityAccumulator::default();
    for i in 0..seq.frame_count() {
        let (prior, gt) = (seq.prior_depth(i)?, seq.gt_depth(i)?);
        depth.add(&prior, &gt, None);
        let mut fit = AffineFit::default();
        fit.add(&prior, &gt, space);
        sequence_fit.merge(&fit);
        frame_fits.push(fit.solve());
        // Each true person against the prior's instance that overlaps them most: the priors may
        // carry a tracker's ids (`identities.tracker`), so the ids need not be the true ones.
        let (gt, prior) = (seq.gt_masks(i)?, seq.prior_masks(i)?);
        let candidates: Vec<_> = prior.tracks().iter().map(|t| prior.of_track(*t)).collect();
        for t in gt.tracks() {
            let truth = gt.of_track(t);
            iou_sum += candidates
                .iter()
                .map(|c| crate::core::image::mask_iou(c, &truth))
                .fold(0.0, f64::max);
            iou_n += 1;
        }
        identities.add(&prior, &gt);
    }
    if let Some(d) = depth.finish() {
        m.set_f64("priors.depth.delta1", d.delta1);
        m.set_f64("priors.depth.rel", d.rel);
        m.set_f64("priors.depth.rmse_m", d.rmse_m);
    }
    // A second pass: the maps are known only once every frame has been read.
    if let Some(map) = sequence_fit.solve() {
        let (mut whole, mut per_frame) = (DepthAccumulator::default(), DepthAccumulator::default());
        for (i, frame_map) in frame_fits.iter().enumerate() {
            let (prior, gt) = (seq.prior_depth(i)?, seq.gt_depth(i)?);
            whole.add(&apply_affine(&prior, map, space), &gt, None);
            if let Some(fm) = frame_map {
                per_frame.add(&apply_affine(&prior, *fm, space), &gt, None);
            }
        }
        m.set("priors.depth.affine_space", space.label());
        if let Some(d) = whole.finish() {
            m.set_f64("priors.depth.rel_affine", d.rel);
            m.set_f64("priors.depth.delta1_affine", d.delta1);
        }
        if let Some(d) = per_frame.finish() {
            m.set_f64("priors.depth.rel_affine_per_frame", d.rel);
            m.set_f64("priors.depth.delta1_affine_per_frame", d.delta1);
        }
    }
    if iou_n > 0 {
        m.set_f64("priors.masks.iou", iou_sum / iou_n as f64);
        // The ids the priors carry (the true ones, or a tracker's: `identities.tracker`).
        let r = identities.finish();
        m.set_f64("priors.people.idf1", r.idf1);
        m.set("priors.people.id_switches", r.id_switches);
        m.set_f64("priors.people.coverage", r.coverage_mean);
        m.set("priors.people.tracks", r.tracks);
    }
    Ok(())
}

/// `priors.bodies.*`: the camera-frame body prior against the true camera-frame bodies.
fn body_priors(seq: &Sequence, m: &mut Metrics) -> Result<(), EvalError> {
    let model = BodyModel::named(&seq.manifest.body_model, &seq.root)?;
    let (gt_tracks, prior_tracks) = (seq.gt_bodies_cam()?, seq.prior_bodies_cam()?);
    // Priors with a tracker's ids (`identities.tracker`) are matched as a reconstruction's are.
    let ids = match_to_truth(&model, &prior_tracks, &gt_tracks);
    let (mut pa, mut depth_err, mut n) = (0.0, 0.0, 0usize);
    // The signed relative root depth error per track, (frame, error).
    let mut series: Vec<Vec<(usize, f64)>> = Vec::new();
    for p in &prior_tracks {
        let Some(g) = ids
            .get(&p.id)
            .and_then(|id| gt_tracks.iter().find(|g| g.id == *id))
        else {
            continue;
        };
        let mut track = Vec::new();
        for (f, pp) in p.frame_ids.iter().zip(&p.params) {
            let Some(gp) = g.at(*f) else { continue };
            let (pj, gj) = (model.joints(pp), model.joints(gp));
            pa += metrics::pa_mpjpe(&[pj[..24].to_vec()], &[gj[..24].to_vec()]);
            let signed = (pj[0].z - gj[0].z) / gj[0].z.abs().max(1e-6);
            depth_err += signed.abs();
            n += 1;
            track.push((*f, signed));
        }
        series.push(track);
    }
    m.set("priors.bodies.frames", n);
    if n > 0 {
        m.set_f64("priors.bodies.pa_mpjpe_mm", 1000.0 * pa / n as f64);
        m.set_f64(
            "priors.bodies.root_depth_error_pct",
            100.0 * depth_err / n as f64,
        );
    }
    if let Some(r) = metrics::lag1_autocorrelation(&series) {
        m.set_f64("priors.bodies.root_depth_error_lag1", r);
    }
    Ok(())
}
