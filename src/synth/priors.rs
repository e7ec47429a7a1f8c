//! Simulated priors: what real networks would give for a synthetic sequence, with their typical
//! errors, written beside the ground truth and labelled `simulated` everywhere. Each knob is in
//! `SimPriorsConfig` (defaults documented in docs/SYNTH.md); the defaults are tuned to be as hard
//! as the networks the paper used: ZoeDepth+-like depth (REL ≈ 0.3, δ1 ≈ 0.55 before calibration),
//! 4DHumans-like camera-frame bodies (PA-MPJPE ≈ 50–60 mm, root depth off by ≈ 10 %), and
//! Mask2Former-like masks (IoU ≈ 0.9).
//!
//! Depth: D = ((D* − o*) / s*) · (1 + warp) · (1 + drift_t) · (1 + ε), so the calibration of
//! §3.2.2 (D^m = s D + o) recovers (s*, o*) exactly when warp, drift and noise are off. With
//! `depth.kind = "disparity"` the prior is affine-invariant inverse depth instead, as Depth
//! Anything and MiDaS give it: q = (1/D* − b*) / a* · (1 + warp) · (1 + drift_t) · (1 + ε), written
//! as D = 1/q (what the depth stage makes of a network's disparity) and labelled `inverse-relative`,
//! so that 1/D^m = a / D + b recovers (a*, b*) exactly when warp, drift and noise are off.

use std::f64::consts::TAU;

use glam::DVec3;
use rand::Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::depth_errors::{self, DepthStructureConfig, StructureTruth, View};
use super::noise::{fbm3, rng_for};
use crate::body::BodyModel;
use crate::core::rotation::{axis_angle_from_quat, quat_from_axis_angle};
use crate::core::sequence::BODY_JOINTS;
use crate::core::{BodyParams, DepthMap, InstanceMask};

/// A zero-mean normal with standard deviation `std` (negative or NaN configured values give 0).
pub(super) fn normal(std: f64) -> Normal<f64> {
    let std = if std.is_finite() { std.max(0.0) } else { 0.0 };
    Normal::new(0.0, std).unwrap_or_else(|_| Normal::new(0.0, 0.0).expect("a zero std is valid"))
}

mod config;
pub use config::{
    BodyPriorConfig, CameraPriorConfig, DepthPriorConfig, DepthPriorKind, IdentityPriorConfig,
    MaskPriorConfig, SimPriorsConfig,
};

/// The per-sequence draws of the depth prior.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct DepthTruth {
    /// D* = scale · D + offset (before warp, drift and noise).
    pub scale: f64,
    pub offset_m: f64,
    /// Relative scale drift of each frame.
    pub drift: Vec<f64>,
    warp: [[f64; 3]; 2],
    /// The draws of the structural errors (γ, D_ref).
    pub structure: StructureTruth,
}

/// (u, v, believed depth, true depth) of every 7th pixel with a depth in `probes` (u, v normalised
/// to the image).
fn depth_samples(probes: &[(DepthMap, DepthMap)]) -> Vec<(f64, f64, f64, f64)> {
    probes
        .iter()
        .flat_map(|(g, believed)| {
            let w = g.width as usize;
            g.data
                .iter()
                .zip(&believed.data)
                .enumerate()
                .step_by(7)
                .filter(|(_, (d, _))| d.is_finite() && **d > 0.0)
                .map(move |(i, (d, b))| {
                    (
                        (i % w) as f64 / g.width as f64,
                        (i / w) as f64 / g.height as f64,
                        *b as f64,
                        *d as f64,
                    )
                })
        })
        .collect()
}

/// Draws (s*, o*) (and the warp) so that the prior of `probes` (a few frames spread over the
/// sequence: the truth, and the depth the network believes with its structural errors), before
/// drift and noise, has a REL and a δ1 in the target ranges; when no draw in 10 000 does, the one
/// nearest to both ranges' centres.
pub fn draw_depth_truth(
    cfg: &DepthPriorConfig,
    seed: u64,
    frames: usize,
    probes: &[(DepthMap, DepthMap)],
    structure: StructureTruth,
) -> DepthTruth {
    let mut rng = rng_for(seed, 0xDE97, 0, 0);
    let samples = depth_samples(probes);
    let score = |t: &DepthTruth| {
        let (mut rel, mut good) = (0.0, 0usize);
        for &(u, v, b, d) in &samples {
            let p = t.affine_warped(cfg, u, v, b);
            rel += (p - d).abs() / d;
            good += ((p / d).max(d / p) < 1.25) as usize;
        }
        let n = samples.len().max(1) as f64;
        (rel / n, good as f64 / n)
    };
    let centre = |r: [f64; 2]| 0.5 * (r[0] + r[1]);
    let mut best: Option<(f64, DepthTruth)> = None;
    for _ in 0..10_000 {
        let (scale, offset) = match cfg.kind {
            DepthPriorKind::MetricWithBias => (cfg.scale_range, cfg.offset_range_m),
            DepthPriorKind::Disparity => (cfg.disparity_scale_range, cfg.disparity_offset_range),
        };
        let t = DepthTruth {
            scale: rng.random_range(scale[0]..=scale[1]),
            offset_m: rng.random_range(offset[0]..=offset[1]),
            drift: Vec::new(),
            warp: [0, 1].map(|_| {
                [
                    rng.random_range(-0.8..0.8),
                    rng.random_range(-0.8..0.8),
                    rng.random_range(0.0..TAU),
                ]
            }),
            structure: structure.clone(),
        };
        let (rel, d1) = score(&t);
        let inside = (cfg.target_rel[0]..=cfg.target_rel[1]).contains(&rel)
            && (cfg.target_delta1[0]..=cfg.target_delta1[1]).contains(&d1);
        let miss = (rel - centre(cfg.target_rel)).abs() / 0.05
            + (d1 - centre(cfg.target_delta1)).abs() / 0.1;
        if inside {
            best = Some((miss, t));
            break;
        }
        if best.as_ref().is_none_or(|(m, _)| miss < *m) {
            best = Some((miss, t));
        }
    }
    let Some((_, mut truth)) = best else {
        unreachable!("10 000 draws were made")
    };
    let step = normal(cfg.drift_per_frame);
    let mut d = 0.0;
    for _ in 0..frames {
        truth.drift.push(d);
        d += step.sample(&mut rng);
    }
    truth
}

impl DepthTruth {
    /// The prior at normalised image position (u, v) of true depth `d`, before drift and noise.
    fn affine_warped(&self, cfg: &DepthPriorConfig, u: f64, v: f64, d: f64) -> f64 {
        let warp = 1.0
            + cfg.warp_amplitude
                * 0.5
                * self
                    .warp
                    .iter()
                    .map(|[a, b, p]| (TAU * (a * u + b * v) + p).sin())
                    .sum::<f64>();
        match cfg.kind {
            DepthPriorKind::MetricWithBias => ((d - self.offset_m) / self.scale * warp).max(0.01),
            DepthPriorKind::Disparity => {
                // A disparity at or below 0 is the infinitely far: the 100 m a network tops out at.
                let q = (1.0 / d - self.offset_m) / self.scale * warp;
                1.0 / q.max(0.01)
            }
        }
    }

    /// The prior with drift and noise: depth is multiplied by them, disparity divided.
    fn with_errors(cfg: &DepthPriorConfig, p: f64, factor: f64) -> f64 {
        match cfg.kind {
            DepthPriorKind::MetricWithBias => (p * factor).max(0.01),
            DepthPriorKind::Disparity => (p / factor).max(0.01),
        }
    }
}

/// The depth prior of one frame seen from `view`: the structural errors on the truth, then the
/// affine ambiguity, the warp, the drift and the noise.
pub fn depth_prior(
    cfg: &DepthPriorConfig,
    truth: &DepthTruth,
    seed: u64,
    view: &View<'_>,
    gt: &DepthMap,
) -> DepthMap {
    let believed = depth_errors::apply(&cfg.structure, &truth.structure, view, gt);
    depth_prior_of_believed(cfg, truth, seed, view.frame, believed)
}

/// `depth_prior` from the depth the network believes (`depth_errors::apply` of the truth).
pub fn depth_prior_of_believed(
    cfg: &DepthPriorConfig,
    truth: &DepthTruth,
    seed: u64,
    frame: usize,
    believed: DepthMap,
) -> DepthMap {
    let noise = normal(cfg.noise_rel);
    let (w, h) = (believed.width as f64, believed.height as f64);
    let drift = 1.0 + truth.drift.get(frame).copied().unwrap_or(0.0);
    let mut out = believed;
    // One generator per row, so rows are independent and the result does not depend on threads.
    let width = out.width as usize;
    out.data
        .par_chunks_mut(width)
        .enumerate()
        .for_each(|(y, row)| {
            let mut rng = rng_for(seed, 0xDE98, frame as u64, y as u64);
            let v = y as f64 / h;
            for (x, d) in row.iter_mut().enumerate() {
                let eps = noise.sample(&mut rng);
                if !d.is_finite() {
                    continue;
                }
                let p = truth.affine_warped(cfg, x as f64 / w, v, *d as f64);
                *d = DepthTruth::with_errors(cfg, p, drift * (1.0 + eps)) as f32;
            }
        });
    out
}

/// One frame's draws of a person's body prior errors, in the order they were drawn when the
/// errors were independent from frame to frame (so ρ = 0 gives those priors exactly).
#[derive(Clone, Copy)]
struct FrameErrors {
    dropped: bool,
    shape: [f64; 10],
    orient: DVec3,
    joints: [DVec3; BODY_JOINTS],
    along: f64,
    lateral: [f64; 2],
}

impl FrameErrors {
    fn draw(cfg: &BodyPriorConfig, seed: u64, frame: usize, track: usize) -> Self {
        let mut rng = rng_for(seed, 0xB0D8, frame as u64, track as u64);
        let dropped = rng.random_bool(cfg.drop_rate.clamp(0.0, 1.0));
        let mut shape = [0.0; 10];
        let sn = normal(cfg.shape_noise_std);
        shape.iter_mut().for_each(|b| *b = sn.sample(&mut rng));
        let rot = |rng: &mut rand_chacha::ChaCha8Rng, deg: f64| {
            let d = normal(deg.to_radians());
            DVec3::new(d.sample(rng), d.sample(rng), d.sample(rng))
        };
        let orient = rot(&mut rng, cfg.orient_noise_deg);
        let mut joints = [DVec3::ZERO; BODY_JOINTS];
        joints
            .iter_mut()
            .for_each(|j| *j = rot(&mut rng, cfg.joint_noise_deg));
        let along = normal(cfg.depth_noise_std).sample(&mut rng);
        let ln = normal(cfg.lateral_noise_m);
        let lateral = [ln.sample(&mut rng), ln.sample(&mut rng)];
        Self {
            dropped,
            shape,
            orient,
            joints,
            along,
            lateral,
        }
    }

    /// ρ self + √(1 − ρ²) innovation, component by component (the drop decision is the frame's own).
    fn ar1(&self, rho: f64, innovation: &FrameErrors) -> FrameErrors {
        let c = (1.0 - rho * rho).max(0.0).sqrt();
        let f = |a: f64, b: f64| rho * a + c * b;
        let v = |a: DVec3, b: DVec3| rho * a + c * b;
        FrameErrors {
            dropped: innovation.dropped,
            shape: std::array::from_fn(|i| f(self.shape[i], innovation.shape[i])),
            orient: v(self.orient, innovation.orient),
            joints: std::array::from_fn(|i| v(self.joints[i], innovation.joints[i])),
            along: f(self.along, innovation.along),
            lateral: [
                f(self.lateral[0], innovation.lateral[0]),
                f(self.lateral[1], innovation.lateral[1]),
            ],
        }
    }
}

/// A gross failure of the per-frame HMR in one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Failure {
    /// Facing the other way: the root turned by 180° about the body's vertical axis.
    Flipped,
    /// The root depth off by this relative amount.
    Depth(f64),
}

/// The per-track draws of a person's body prior: biases, and every frame's errors.
pub struct BodyNoise {
    depth_bias: f64,
    shape_bias: [f64; 10],
    frames: Vec<FrameErrors>,
    failures: Vec<Option<Failure>>,
}

pub fn body_track_noise(
    cfg: &BodyPriorConfig,
    seed: u64,
    track: usize,
    frames: usize,
) -> BodyNoise {
    let mut rng = rng_for(seed, 0xB0D7, track as u64, 0);
    let n = normal;
    let mut shape_bias = [0.0; 10];
    for b in shape_bias.iter_mut().take(4) {
        *b = n(cfg.shape_bias_std).sample(&mut rng);
    }
    let size = if cfg.depth_bias[1] > cfg.depth_bias[0] {
        rng.random_range(cfg.depth_bias[0]..cfg.depth_bias[1])
    } else {
        cfg.depth_bias[0]
    };
    let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    let rho = cfg.temporal_correlation.clamp(0.0, 0.999);
    let mut series: Vec<FrameErrors> = Vec::with_capacity(frames);
    for f in 0..frames {
        let innovation = FrameErrors::draw(cfg, seed, f, track);
        series.push(match series.last() {
            Some(prev) if rho > 0.0 => prev.ar1(rho, &innovation),
            _ => innovation,
        });
    }
    // Bursts start at a rate that puts `failure_rate` of the frames inside one.
    let mut failures = vec![None; frames];
    let [lo, hi] = cfg.failure_frames;
    let (lo, hi) = (lo.max(1), hi.max(lo.max(1)));
    let mean_len = 0.5 * (lo + hi) as f64;
    let start = (cfg.failure_rate / mean_len).clamp(0.0, 1.0);
    let mut burst = rng_for(seed, 0xFA11, track as u64, 0);
    let mut f = 0;
    while f < frames {
        if start > 0.0 && burst.random_bool(start) {
            let len = burst.random_range(lo..=hi);
            let kind = if burst.random_bool(0.5) {
                Failure::Flipped
            } else {
                let s = if burst.random_bool(0.5) { 1.0 } else { -1.0 };
                Failure::Depth(s * cfg.failure_depth)
            };
            for slot in failures.iter_mut().skip(f).take(len) {
                *slot = Some(kind);
            }
            f += len;
        } else {
            f += 1;
        }
    }
    BodyNoise {
        depth_bias: sign * size,
        shape_bias,
        frames: series,
        failures,
    }
}

/// The noisy camera-frame parameters of a person seen in `frame` (`truth_cam` are exact), or
/// `None` when the detector missed them.
pub fn body_prior(
    noise: &BodyNoise,
    model: &BodyModel,
    frame: usize,
    truth_cam: &BodyParams,
) -> Option<BodyParams> {
    let e = noise.frames.get(frame)?;
    if e.dropped {
        return None;
    }
    let failure = noise.failures.get(frame).copied().flatten();
    let mut p = truth_cam.clone();
    for ((b, bias), ds) in p.betas.iter_mut().zip(noise.shape_bias).zip(e.shape) {
        *b += bias + ds;
    }
    let mut orient = quat_from_axis_angle(e.orient) * quat_from_axis_angle(p.global_orient);
    if failure == Some(Failure::Flipped) {
        // The body's own vertical axis (SMPL's +y), turned half a circle.
        orient *= quat_from_axis_angle(DVec3::new(0.0, std::f64::consts::PI, 0.0));
    }
    p.global_orient = axis_angle_from_quat(orient);
    for (j, dj) in p.body_pose.iter_mut().zip(e.joints) {
        *j = axis_angle_from_quat(quat_from_axis_angle(*j) * quat_from_axis_angle(dj));
    }
    // The root moves along its viewing ray (HMR's depth is its weakest output) and a little across.
    let pelvis_cam = truth_cam.transl + model.pelvis(&truth_cam.betas);
    let gross = match failure {
        Some(Failure::Depth(d)) => d,
        _ => 0.0,
    };
    let along = 1.0 + noise.depth_bias + e.along + gross;
    let lateral = DVec3::new(e.lateral[0], e.lateral[1], 0.0);
    let noisy_pelvis = pelvis_cam * along.max(0.2) + lateral;
    p.transl = noisy_pelvis - model.pelvis(&p.betas);
    Some(p)
}

/// The box `[x0, y0, x1, y1]` around every person's pixels (x1 < 0 when there are none) and the
/// people's mean area in pixels.
fn people_bounds(g: &crate::core::Grid<u16>) -> ([i64; 4], f64) {
    let (w, h) = (g.width as i64, g.height as i64);
    let (mut x0, mut y0, mut x1, mut y1) = (w, h, -1i64, -1i64);
    let mut areas: std::collections::BTreeMap<u16, usize> = Default::default();
    for (i, &v) in g.data.iter().enumerate() {
        if v != 0 {
            let (x, y) = (i as i64 % w, i as i64 / w);
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
            *areas.entry(v).or_insert(0) += 1;
        }
    }
    let mean_area = if areas.is_empty() {
        0.0
    } else {
        areas.values().sum::<usize>() as f64 / areas.len() as f64
    };
    ([x0, y0, x1, y1], mean_area)
}

/// The first value other than `here` within `reach` pixels of (x, y) (a person's when not
/// `any`, anything including the background when `any`).
fn different_within(
    g: &crate::core::Grid<u16>,
    (x, y): (i64, i64),
    reach: i64,
    here: u16,
    any: bool,
) -> Option<u16> {
    let (w, h) = (g.width as i64, g.height as i64);
    for dy in -reach..=reach {
        for dx in -reach..=reach {
            if dx * dx + dy * dy > reach * reach {
                continue;
            }
            let (xx, yy) = (x + dx, y + dy);
            if xx < 0 || yy < 0 || xx >= w || yy >= h {
                continue;
            }
            let v = g.data[(yy * w + xx) as usize];
            if v != here && (any || v != 0) {
                return Some(v);
            }
        }
    }
    None
}

/// The mask prior of one frame: boundaries moved by a smooth random field, some masks missing.
pub fn mask_prior(
    cfg: &MaskPriorConfig,
    seed: u64,
    frame: usize,
    gt: &InstanceMask,
) -> InstanceMask {
    let mut rng = rng_for(seed, 0x3A5C, frame as u64, 0);
    let tracks = gt.tracks();
    let missing: Vec<u16> = tracks
        .iter()
        .filter(|_| rng.random_bool(cfg.miss_rate.clamp(0.0, 1.0)))
        .map(|t| *t as u16 + 1)
        .collect();
    let g = &gt.0;
    let (w, h) = (g.width as i64, g.height as i64);
    let mut out = g.clone();
    // Only pixels within `radius` of a person can change.
    let ([x0, y0, x1, y1], mean_area) = people_bounds(g);
    let boundary_px = (cfg.boundary_frac * mean_area.sqrt()).min(8.0);
    let radius = boundary_px.ceil() as i64;
    if radius > 0 && x1 >= 0 {
        let field_seed = super::noise::seed_for(seed, 0x3A5D, frame as u64, 0);
        let (ya, yb) = ((y0 - radius).max(0), (y1 + radius).min(h - 1));
        let (xa, xb) = ((x0 - radius).max(0), (x1 + radius).min(w - 1));
        out.data
            .par_chunks_mut(w as usize)
            .enumerate()
            .for_each(|(y, row)| {
                let y = y as i64;
                if y < ya || y > yb {
                    return;
                }
                for x in xa..=xb {
                    let here = g.data[(y * w + x) as usize];
                    let r = boundary_px
                        * fbm3(field_seed, x as f32 / 18.0, y as f32 / 18.0, 0.0, 2) as f64
                        * 1.6;
                    let reach = r.abs().round() as i64;
                    if reach == 0 {
                        continue;
                    }
                    // Dilate (r > 0): take a person found within reach; erode (r < 0): drop the pixel
                    // if anything else lies within reach.
                    let found = different_within(g, (x, y), reach, here, r < 0.0);
                    if let Some(v) = found {
                        if r > 0.0 && here == 0 {
                            row[x as usize] = v;
                        } else if r < 0.0 && here != 0 {
                            row[x as usize] = 0;
                        }
                    }
                }
            });
    }
    for v in out.data.iter_mut() {
        if missing.contains(v) {
            *v = 0;
        }
    }
    InstanceMask(out)
}
