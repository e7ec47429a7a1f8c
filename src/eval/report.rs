//! `metrics.json`: every number `synchmr eval` measures, grouped by what it measures, with stable
//! snake_case keys that carry their unit (`camera.ate_sim3_m`, `bodies.pa_mpjpe_mm`, …; the full
//! list is docs/METRICS.md). Also the evaluation of a reconstruction folder against the ground
//! truth of its sequence folder.

use std::collections::BTreeMap;

use glam::DVec3;

use super::metrics::{self, DepthAccumulator, TrajectoryReport};
use crate::body::{BodyModel, BodyModelError};
use crate::io::folders::{FolderError, Reconstruction, Sequence};

/// Metrics by dotted path (`camera.ate_sim3_m`, `priors.depth.rel`); serialises to the nested
/// `metrics.json` object (`{"camera": {"ate_sim3_m": …}}`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Metrics(pub BTreeMap<String, serde_json::Value>);

impl Metrics {
    pub fn set(&mut self, path: &str, value: impl Into<serde_json::Value>) {
        self.0.insert(path.to_owned(), value.into());
    }

    /// A float, written as `null` when it is not finite (JSON has no NaN).
    pub fn set_f64(&mut self, path: &str, value: f64) {
        let v = if value.is_finite() {
            serde_json::json!(value)
        } else {
            serde_json::Value::Null
        };
        self.set(path, v);
    }

    pub fn get_f64(&self, path: &str) -> Option<f64> {
        self.0.get(path)?.as_f64()
    }

    /// The nested JSON object.
    pub fn to_json(&self) -> serde_json::Value {
        let mut root = serde_json::Map::new();
        for (path, v) in &self.0 {
            let mut node = &mut root;
            let mut parts = path.split('.').peekable();
            while let Some(part) = parts.next() {
                if parts.peek().is_none() {
                    node.insert(part.to_owned(), v.clone());
                } else {
                    let entry = node
                        .entry(part.to_owned())
                        .or_insert_with(|| serde_json::Value::Object(Default::default()));
                    if !entry.is_object() {
                        *entry = serde_json::Value::Object(Default::default());
                    }
                    let serde_json::Value::Object(next) = entry else {
                        unreachable!("made an object above")
                    };
                    node = next;
                }
            }
        }
        serde_json::Value::Object(root)
    }

    /// An aligned, human-readable table.
    pub fn table(&self) -> String {
        let width = self.0.keys().map(|k| k.len()).max().unwrap_or(0);
        let mut s = String::new();
        for (k, v) in &self.0 {
            let text = match v {
                serde_json::Value::Number(n) => n.as_f64().map_or(n.to_string(), |x| {
                    if x.fract() == 0.0 && x.abs() < 1e15 {
                        format!("{x:.0}")
                    } else {
                        format!("{x:.6}")
                    }
                }),
                serde_json::Value::Null => "n/a".to_owned(),
                serde_json::Value::String(t) => t.clone(),
                other => other.to_string(),
            };
            s.push_str(&format!("{k:<width$}  {text}\n"));
        }
        s
    }
}

impl serde::Serialize for Metrics {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.to_json().serialize(s)
    }
}

/// Writes the camera group of a trajectory comparison.
pub fn add_trajectory(m: &mut Metrics, r: &TrajectoryReport) {
    m.set("camera.poses_matched", r.pairs);
    m.set_f64("camera.ate_sim3_m", r.ate_sim3.stats.rmse);
    m.set_f64("camera.ate_sim3_mean_m", r.ate_sim3.stats.mean);
    m.set_f64("camera.ate_se3_m", r.ate_se3.stats.rmse);
    m.set_f64("camera.ate_se3_mean_m", r.ate_se3.stats.mean);
    m.set_f64("camera.scale", r.scale);
    m.set_f64("camera.scale_error", (r.scale - 1.0).abs());
    m.set_f64("camera.rpe_trans_m", r.rpe_trans.rmse);
    m.set_f64("camera.rpe_rot_deg", r.rpe_rot.rmse.to_degrees());
    m.set_f64("camera.gt_path_length_m", r.gt_path_length_m);
    if r.gt_path_length_m > 0.0 {
        m.set_f64(
            "camera.ate_sim3_pct_of_path",
            100.0 * r.ate_sim3.stats.rmse / r.gt_path_length_m,
        );
        m.set_f64(
            "camera.ate_se3_pct_of_path",
            100.0 * r.ate_se3.stats.rmse / r.gt_path_length_m,
        );
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Folder(#[from] FolderError),
    #[error(transparent)]
    Body(#[from] BodyModelError),
    #[error("{0}")]
    Mismatch(String),
}

/// SMPL joints whose motion defines foot contact (ankles and feet).
const FOOT_JOINTS: [usize; 4] = [7, 8, 10, 11];
/// A ground-truth foot that moves less than this per frame is in contact.
const CONTACT_M_PER_FRAME: f64 = 0.005;

/// Evaluates whatever the reconstruction has (cameras, depth, bodies) against the sequence's truth.
pub fn evaluate(recon: &Reconstruction, seq: &Sequence) -> Result<Metrics, EvalError> {
    let mut m = Metrics::default();
    m.set("input.priors", recon.manifest.priors.clone());
    m.set("input.frames", seq.frame_count());
    let mut world_alignment = None;
    if let Some(est) = recon.cameras()? {
        let gt = seq.gt_cameras()?;
        let r = metrics::compare_trajectories(&est, &gt, 0.01)
            .map_err(|e| EvalError::Mismatch(format!("{}: {e}", recon.cameras_path().display())))?;
        add_trajectory(&mut m, &r);
        world_alignment = Some(r.ate_sim3.alignment);
        add_world(&mut m, recon, seq, &est, &gt)?;
    }
    let calibrated = crate::calibrate::CalibratedDepth::open(&recon.root)?;
    if let (Some(calibrated), true) = (calibrated, seq.has_gt_depth()) {
        let mut acc = DepthAccumulator::default();
        // The reconstruction may be at a lower working resolution: compare at the truth's.
        let mut raw = DepthAccumulator::default();
        let frames = recon.manifest.frame_count.min(seq.frame_count());
        for i in 0..frames {
            let gt = seq.gt_depth(i)?;
            acc.add(
                &calibrated
                    .frame(i)
                    .map_err(FolderError::from)?
                    .resize_nearest(gt.width, gt.height),
                &gt,
                None,
            );
            if let Ok(prior) = seq.prior_depth(i) {
                raw.add(&prior, &gt, None);
            }
        }
        for (prefix, a) in [("depth", acc), ("priors.depth", raw)] {
            if let Some(d) = a.finish() {
                m.set_f64(&format!("{prefix}.delta1"), d.delta1);
                m.set_f64(&format!("{prefix}.rel"), d.rel);
                m.set_f64(&format!("{prefix}.rmse_m"), d.rmse_m);
            }
        }
    }
    add_people(&mut m, recon, seq)?;
    let mut est_tracks = recon.bodies()?;
    let est_cam = recon.camera_bodies()?;
    if !est_cam.is_empty() || !est_tracks.is_empty() {
        let model = BodyModel::named(&seq.manifest.body_model, &seq.root)?;
        let gt_cam = seq.gt_bodies_cam()?;
        // Tracks found in the frames have ids of their own: each takes the id of the true person
        // it follows (camera-frame bodies, before any later stage could move them); one that
        // follows nobody gets an id no true person has. Without camera-frame bodies the ids are
        // taken as they are.
        let mut est_cam = est_cam;
        if !est_cam.is_empty() {
            let ids = match_to_truth(&model, &est_cam, &gt_cam);
            for t in est_cam.iter_mut().chain(est_tracks.iter_mut()) {
                t.id = ids.get(&t.id).copied().unwrap_or(u32::MAX - t.id);
            }
        }
        add_camera_bodies(&mut m, &model, &est_cam, &gt_cam);
        let gt_tracks = seq.gt_bodies_world()?;
        add_bodies(&mut m, &model, &est_tracks, &gt_tracks, seq.manifest.fps);
        if let (Some(floor), Some(alignment)) = (seq.manifest.floor, world_alignment) {
            m.set_f64(
                "bodies.penetration_mm",
                1000.0 * floor_penetration(&model, &est_tracks, floor, &alignment),
            );
        }
    }
    Ok(m)
}

/// The gravity-aligned world against the true floor (`world.*`, docs/METRICS.md): the angle
/// between the reconstruction's up and the true floor's normal, and the true floor's height at
/// the reconstruction's origin (the floor point below its first camera), with the worlds aligned
/// at the first camera (rigidly: the reconstruction claims metres). Not the trajectory's Sim(3)
/// of the camera metrics: a straight path (a walker followed, a selfie) leaves its rotation about
/// the path free and a camera that does not move gives it none, while the gravity world is built
/// from the first camera, as W-MPJPE's first-frame alignment is.
fn add_world(
    m: &mut Metrics,
    recon: &Reconstruction,
    seq: &Sequence,
    est: &crate::io::tum::Trajectory,
    gt: &crate::io::tum::Trajectory,
) -> Result<(), EvalError> {
    let Some(world) = recon.world()? else {
        return Ok(());
    };
    m.set("world.frame", world.frame.clone());
    let (Some(true_floor), Some(world_from_slam), Some(floor)) = (
        seq.manifest.floor,
        world.world_from_slam(),
        world.floor.as_ref(),
    ) else {
        return Ok(());
    };
    let (Some(e0), Some(g0)) = (est.world_from_cam.first(), gt.world_from_cam.first()) else {
        return Ok(());
    };
    let true_from_slam = *g0 * e0.inverse();
    let normal = DVec3::new(true_floor[0], true_floor[1], true_floor[2]);
    let up = true_from_slam.transform_vector(floor.normal());
    m.set_f64("world.up_error_deg", up.angle_between(normal).to_degrees());
    let origin = true_from_slam.transform_point(world_from_slam.inverse().translation);
    m.set_f64(
        "world.floor_error_m",
        (normal.dot(origin) + true_floor[3]).abs(),
    );
    m.set_f64("world.camera_height_m", floor.camera_height_m);
    Ok(())
}

/// Identities of the people stage's masks against the true masks (`people.*`, src/eval/identity.rs).
pub fn add_people(
    m: &mut Metrics,
    recon: &Reconstruction,
    seq: &Sequence,
) -> Result<(), EvalError> {
    if !seq.has_gt_masks() {
        return Ok(());
    }
    let frames = recon.manifest.frame_count.min(seq.frame_count());
    let mut acc = super::identity::IdentityAccumulator::default();
    let mut any = false;
    for i in 0..frames {
        let Some(est) = recon.masks(i)? else {
            continue;
        };
        acc.add(&est, &seq.gt_masks(i)?);
        any = true;
    }
    if any {
        let r = acc.finish();
        m.set_f64("people.idf1", r.idf1);
        m.set_f64("people.idp", r.idp);
        m.set_f64("people.idr", r.idr);
        m.set("people.id_switches", r.id_switches);
        m.set_f64("people.coverage", r.coverage_mean);
        m.set_f64("people.coverage_worst", r.coverage_worst);
        m.set("people.tracks", r.tracks);
        m.set("people.true_people", r.true_people);
    }
    Ok(())
}

/// Each estimated track's true person: pairs by increasing mean pelvis distance over the frames
/// both have (at least 3, closer than 1 m), each true person taken once. Tracks without a match
/// are left out of the map.
pub fn match_to_truth(
    model: &BodyModel,
    est: &[crate::core::BodyTrack],
    gt: &[crate::core::BodyTrack],
) -> BTreeMap<u32, u32> {
    let mut pairs = Vec::new();
    for e in est {
        for g in gt {
            let d: Vec<f64> = e
                .frame_ids
                .iter()
                .zip(&e.params)
                .filter_map(|(f, p)| {
                    g.at(*f)
                        .map(|q| (model.joints(p)[0] - model.joints(q)[0]).length())
                })
                .collect();
            if d.len() >= 3 {
                let mean = d.iter().sum::<f64>() / d.len() as f64;
                if mean < 1.0 {
                    pairs.push((mean, e.id, g.id));
                }
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out = BTreeMap::new();
    for (_, e, g) in pairs {
        if !out.contains_key(&e) && !out.values().any(|v| *v == g) {
            out.insert(e, g);
        }
    }
    out
}

/// The camera-frame bodies against the true camera-frame bodies (`bodies_cam.*`): PA-MPJPE,
/// pelvis-aligned MPJPE, the pelvis's error (3D and along z as a percentage of its true depth)
/// and the error of the track's standing height, averaged over matched (track, frame) pairs.
pub fn add_camera_bodies(
    m: &mut Metrics,
    model: &BodyModel,
    est: &[crate::core::BodyTrack],
    gt: &[crate::core::BodyTrack],
) {
    m.set("bodies_cam.tracks", est.len());
    let (mut pa, mut mpjpe, mut root, mut depth, mut stature, mut n, mut matched) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0usize, 0usize);
    for e in est {
        let Some(g) = gt.iter().find(|g| g.id == e.id) else {
            continue;
        };
        matched += 1;
        for (f, p) in e.frame_ids.iter().zip(&e.params) {
            let Some(q) = g.at(*f) else { continue };
            let (pj, gj) = (
                model.joints(p)[..24].to_vec(),
                model.joints(q)[..24].to_vec(),
            );
            pa += metrics::pa_mpjpe(std::slice::from_ref(&pj), std::slice::from_ref(&gj));
            mpjpe += pj
                .iter()
                .zip(&gj)
                .map(|(a, b)| ((*a - pj[0]) - (*b - gj[0])).length())
                .sum::<f64>()
                / 24.0;
            root += (pj[0] - gj[0]).length();
            depth += (pj[0].z - gj[0].z).abs() / gj[0].z.abs().max(1e-6);
            stature += (model.stature(&p.betas) - model.stature(&q.betas)).abs();
            n += 1;
        }
    }
    m.set("bodies_cam.tracks_matched", matched);
    m.set("bodies_cam.frames_matched", n);
    if n > 0 {
        let n = n as f64;
        m.set_f64("bodies_cam.pa_mpjpe_mm", 1000.0 * pa / n);
        m.set_f64("bodies_cam.mpjpe_mm", 1000.0 * mpjpe / n);
        m.set_f64("bodies_cam.root_error_mm", 1000.0 * root / n);
        m.set_f64("bodies_cam.root_depth_error_pct", 100.0 * depth / n);
        m.set_f64("bodies_cam.stature_error_mm", 1000.0 * stature / n);
    }
}

/// Penetration into the true floor: per (track, frame) the depth of the body's deepest vertex
/// below the plane `floor` (0 when none is below), averaged, with the bodies mapped into the
/// truth's world by the cameras' Sim(3) alignment (`world_from_est`), metres.
pub fn floor_penetration(
    model: &BodyModel,
    tracks: &[crate::core::BodyTrack],
    floor: [f64; 4],
    world_from_est: &crate::core::Sim3,
) -> f64 {
    let normal = glam::DVec3::new(floor[0], floor[1], floor[2]);
    use rayon::prelude::*;
    // One body at a time: a whole track's meshes would be 165 kB a frame.
    let lowest: Vec<f64> = tracks
        .iter()
        .flat_map(|t| &t.params)
        .collect::<Vec<_>>()
        .par_iter()
        .map(|p| {
            model
                .forward(p, false)
                .vertices
                .iter()
                .map(|v| normal.dot(world_from_est.transform_point(*v)) + floor[3])
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    let depths: Vec<f64> = lowest
        .into_iter()
        .filter(|l| l.is_finite())
        .map(|l| (-l).max(0.0))
        .collect();
    if depths.is_empty() {
        0.0
    } else {
        depths.iter().sum::<f64>() / depths.len() as f64
    }
}

/// Body metrics over every estimated track that has a ground-truth track of the same id,
/// averaged over tracks weighted by their common frames.
pub fn add_bodies(
    m: &mut Metrics,
    model: &BodyModel,
    est: &[crate::core::BodyTrack],
    gt: &[crate::core::BodyTrack],
    fps: f64,
) {
    type Acc = BTreeMap<&'static str, (f64, f64)>;
    let mut acc: Acc = BTreeMap::new();
    let mut add = |k: &'static str, v: f64, w: f64| {
        if v.is_finite() {
            let e = acc.entry(k).or_insert((0.0, 0.0));
            e.0 += v * w;
            e.1 += w;
        }
    };
    let mut matched = 0;
    for e in est {
        let Some(g) = gt.iter().find(|g| g.id == e.id) else {
            continue;
        };
        let frames: Vec<usize> = e
            .frame_ids
            .iter()
            .copied()
            .filter(|f| g.at(*f).is_some())
            .collect();
        if frames.len() < 2 {
            continue;
        }
        matched += 1;
        let joints = |t: &crate::core::BodyTrack| -> Vec<Vec<DVec3>> {
            frames
                .iter()
                .filter_map(|f| t.at(*f))
                .map(|p| model.joints(p)[..24].to_vec())
                .collect()
        };
        let (pj, gj) = (joints(e), joints(g));
        let w = frames.len() as f64;
        add("pa_mpjpe_mm", 1000.0 * metrics::pa_mpjpe(&pj, &gj), w);
        add("wa_mpjpe_mm", 1000.0 * metrics::wa_mpjpe(&pj, &gj, None), w);
        add(
            "wa_mpjpe100_mm",
            1000.0 * metrics::wa_mpjpe(&pj, &gj, Some(100)),
            w,
        );
        add("fa_mpjpe_mm", 1000.0 * metrics::fa_mpjpe(&pj, &gj), w);
        add("w_mpjpe100_mm", 1000.0 * metrics::w_mpjpe100(&pj, &gj), w);
        let roots = |j: &[Vec<DVec3>]| j.iter().map(|f| f[0]).collect::<Vec<_>>();
        add("rte_pct", metrics::rte_percent(&roots(&pj), &roots(&gj)), w);
        add(
            "accel_error_mm",
            1000.0 * metrics::wa_accel_error(&pj, &gj),
            w,
        );
        add("jitter_m_s3", metrics::jitter(&pj, fps), w);
        add(
            "foot_sliding_mm",
            1000.0 * metrics::foot_sliding(&pj, &gj, &FOOT_JOINTS, CONTACT_M_PER_FRAME),
            w,
        );
    }
    m.set("bodies.tracks_matched", matched);
    for (k, (sum, w)) in acc {
        m.set_f64(&format!("bodies.{k}"), sum / w);
    }
}

mod priors;
pub use priors::evaluate_priors;
