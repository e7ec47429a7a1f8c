//! The errors of a real monocular depth network that no affine map removes (#19), applied to the
//! true depth before the simulated prior's affine ambiguity (`priors::depth_prior`). What real
//! networks are seen to do, each a knob of `DepthStructureConfig`:
//! - **relative depth between objects**: each surface (a wall, the floor, a face of a piece of
//!   furniture) and each person gets a relative error of its own (Depth Anything and MiDaS order
//!   objects right but misjudge their gaps: errors of 5–15 % per object);
//! - **that error moves with the viewpoint**: a network sees a wall differently from another
//!   angle, so each surface's error changes with the camera's viewing direction instead of staying
//!   fixed in the image or in the world;
//! - **bent planes**: a smooth field fixed to the scene, drifting as the camera moves;
//! - **bleeding across discontinuities**: log depth smoothed over a few pixels, so the edge of a
//!   person or a table takes a mix of the depths on either side;
//! - **compressed far depth**: D ↦ D_ref (D / D_ref)^γ with γ < 1 drawn per sequence (networks
//!   trained on relative depth flatten the far field);
//! - **flicker**: a per-frame scale and offset, independent from frame to frame.
//!
//! None of these is the correction model of any stage: the SLAM's depth field is a cubic in the
//! image and the calibration an affine map per sequence, and these errors follow the surfaces.

use glam::DVec3;
use rand::Rng;
use rand_distr::Distribution;
use serde::{Deserialize, Serialize};

use super::noise::{fbm3, rng_for, seed_for};
use crate::core::{DepthMap, Grid, Intrinsics, Se3};

/// What a pixel of a rendered frame shows, for the per-surface errors: nothing, a quad of the room
/// (`SCENE_SURFACE + quad`) or a person (`PERSON_SURFACE + index`).
pub type SurfaceId = u32;
pub const NO_SURFACE: SurfaceId = 0;
pub const SCENE_SURFACE: SurfaceId = 1;
pub const PERSON_SURFACE: SurfaceId = 0x8000_0000;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DepthStructureConfig {
    /// Relative error of each surface and each person: its size uniform in this range, its sign
    /// at random.
    pub surface_error: [f64; 2],
    /// How much each surface's error changes with the viewing direction: the error is
    /// e + view_error · (u · forward), u a random unit vector per surface.
    pub view_error: f64,
    /// Amplitude of the smooth bending of surfaces (relative): a field over the scene, its own on
    /// each surface and person.
    pub bend_amplitude: f64,
    /// Length scale of the bending field, metres.
    pub bend_scale_m: f64,
    /// Bleeding across depth discontinuities: σ of a Gaussian smoothing of log depth, pixels.
    pub bleed_px: f64,
    /// Compression of far depth: γ drawn per sequence in this range (1 = none).
    pub far_gamma: [f64; 2],
    /// Per-frame flicker of the scale: standard deviation (relative).
    pub flicker_scale: f64,
    /// Per-frame flicker of the offset: standard deviation as a fraction of D_ref.
    pub flicker_offset: f64,
    /// The draws are repeated until the whole prior of the first, middle and last frames has,
    /// after the best affine map to the truth over those frames, a REL in this range…
    pub target_rel_affine: [f64; 2],
    /// … and a δ1 in this one, so that no seed is accidentally easy or hopeless (a few large
    /// surfaces decide most pixels, so one draw's difficulty varies widely).
    pub target_delta1_affine: [f64; 2],
}

impl DepthStructureConfig {
    /// No structural error at all: the prior is the truth under its affine map (and the warp,
    /// drift and noise of `DepthPriorConfig`).
    pub fn none() -> Self {
        Self {
            surface_error: [0.0, 0.0],
            view_error: 0.0,
            bend_amplitude: 0.0,
            bend_scale_m: 1.5,
            bleed_px: 0.0,
            far_gamma: [1.0, 1.0],
            flicker_scale: 0.0,
            flicker_offset: 0.0,
            target_rel_affine: [0.12, 0.20],
            target_delta1_affine: [0.80, 0.90],
        }
    }

    /// Whether every error is off (then the truth passes through untouched, so sequences without
    /// them are bit for bit what they were).
    pub fn is_none(&self) -> bool {
        self.surface_error[1] <= 0.0
            && self.view_error == 0.0
            && self.bend_amplitude == 0.0
            && self.bleed_px <= 0.0
            && self.far_gamma == [1.0, 1.0]
            && self.flicker_scale == 0.0
            && self.flicker_offset == 0.0
    }
}

impl Default for DepthStructureConfig {
    /// The errors of a real monocular network, sized (docs/BENCH.md) so that after the best affine
    /// map of the whole sequence to the truth the prior keeps REL 0.12–0.17 and δ1 0.83–0.90:
    /// the paper's calibrated ZoeDepth⁺ ends at δ1 0.797 (Table 3).
    fn default() -> Self {
        Self {
            surface_error: [0.1, 0.2],
            view_error: 0.05,
            bend_amplitude: 0.3,
            bend_scale_m: 1.5,
            bleed_px: 2.0,
            far_gamma: [0.7, 0.9],
            flicker_scale: 0.03,
            flicker_offset: 0.02,
            target_rel_affine: [0.12, 0.17],
            target_delta1_affine: [0.83, 0.9],
        }
    }
}

/// The per-sequence draws of the structural errors.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StructureTruth {
    pub gamma: f64,
    /// D_ref: the median true depth of the probe frames, metres.
    pub reference_m: f64,
    seed: u64,
}

/// Draws γ and the seed of every per-surface error (the `attempt`-th draw) and takes D_ref from
/// `gt_depths` (a few frames spread over the sequence).
pub fn draw_structure(
    cfg: &DepthStructureConfig,
    seed: u64,
    attempt: u64,
    gt_depths: &[DepthMap],
) -> StructureTruth {
    let mut rng = rng_for(seed, 0x57C7, attempt, 0);
    let [lo, hi] = cfg.far_gamma;
    let gamma = if hi > lo {
        rng.random_range(lo..=hi)
    } else {
        lo
    };
    let mut depths: Vec<f32> = gt_depths
        .iter()
        .flat_map(|g| g.data.iter().step_by(5).copied())
        .filter(|d| d.is_finite() && *d > 0.0)
        .collect();
    let reference_m = if depths.is_empty() {
        1.0
    } else {
        let mid = depths.len() / 2;
        *depths.select_nth_unstable_by(mid, f32::total_cmp).1 as f64
    };
    StructureTruth {
        gamma: if gamma.is_finite() && gamma > 0.0 {
            gamma
        } else {
            1.0
        },
        reference_m,
        seed: seed_for(seed, 0x57C8, attempt, 0),
    }
}

/// Where the frame was seen from, for the errors that follow the scene and the viewpoint.
pub struct View<'a> {
    pub frame: usize,
    pub world_from_cam: Se3,
    pub k: Intrinsics,
    pub surfaces: &'a Grid<SurfaceId>,
}

/// One surface's error as seen along `forward`.
fn surface_error(cfg: &DepthStructureConfig, seed: u64, surface: SurfaceId, forward: DVec3) -> f64 {
    let mut rng = rng_for(seed, 0x5F, surface as u64, 0);
    let [lo, hi] = cfg.surface_error;
    let size = if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo.max(0.0)
    };
    let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    let unit = DVec3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    )
    .normalize_or_zero();
    sign * size + cfg.view_error * unit.dot(forward)
}

/// The true depth of one frame with the structural errors: what the network believes the scene
/// is, before its affine ambiguity.
pub fn apply(
    cfg: &DepthStructureConfig,
    truth: &StructureTruth,
    view: &View<'_>,
    gt: &DepthMap,
) -> DepthMap {
    if cfg.is_none() {
        return gt.clone();
    }
    let bled = bleed(gt, cfg.bleed_px);
    let forward = view.world_from_cam.rotation * DVec3::Z;
    let centre = view.world_from_cam.translation;
    let mut errors: std::collections::HashMap<SurfaceId, f64> = Default::default();
    let mut rng = rng_for(truth.seed, 0xF11C, view.frame as u64, 0);
    let flicker_scale = 1.0 + super::priors::normal(cfg.flicker_scale).sample(&mut rng);
    let flicker_offset =
        super::priors::normal(cfg.flicker_offset).sample(&mut rng) * truth.reference_m;
    let bend_seed = seed_for(truth.seed, 0xBE4D, 0, 0);
    let w = gt.width as usize;
    let mut out = gt.clone();
    for (i, d) in out.data.iter_mut().enumerate() {
        let true_z = gt.data[i] as f64;
        if !(true_z.is_finite() && true_z > 0.0) {
            continue;
        }
        let surface = view.surfaces.data.get(i).copied().unwrap_or(NO_SURFACE);
        let e = *errors
            .entry(surface)
            .or_insert_with(|| surface_error(cfg, truth.seed, surface, forward));
        let bend = if cfg.bend_amplitude != 0.0 {
            let pixel = glam::DVec2::new((i % w) as f64, (i / w) as f64);
            let cam = view.k.unproject(pixel, true_z);
            // Fixed to the scene, drifting at half the camera's motion (what a network bends
            // changes as it sees the room from elsewhere), and a field of its own on each surface,
            // so that neighbouring surfaces bend apart.
            let q = (view.world_from_cam.transform_point(cam) + 0.5 * centre) / cfg.bend_scale_m;
            let seed = bend_seed ^ (surface as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            cfg.bend_amplitude * fbm3(seed, q.x as f32, q.y as f32, q.z as f32, 2) as f64
        } else {
            0.0
        };
        let believed = bled.data[i] as f64 * (1.0 + e).max(0.2) * (1.0 + bend).max(0.2);
        let compressed = truth.reference_m * (believed / truth.reference_m).powf(truth.gamma);
        *d = (compressed * flicker_scale + flicker_offset).max(0.01) as f32;
    }
    out
}

/// Log depth smoothed by a Gaussian of σ `sigma_px` over the valid pixels (normalised
/// convolution, rows then columns): flat inside a surface, a mix across its edges.
fn bleed(gt: &DepthMap, sigma_px: f64) -> DepthMap {
    if sigma_px.is_nan() || sigma_px <= 0.0 {
        return gt.clone();
    }
    let radius = (3.0 * sigma_px).ceil() as i64;
    let kernel: Vec<f64> = (-radius..=radius)
        .map(|d| (-0.5 * (d as f64 / sigma_px).powi(2)).exp())
        .collect();
    let (w, h) = (gt.width as i64, gt.height as i64);
    let valid = |d: f32| d.is_finite() && d > 0.0;
    // (Σ w ln d, Σ w) per pixel after each pass.
    let mut sums: Vec<(f64, f64)> = gt
        .data
        .iter()
        .map(|&d| {
            if valid(d) {
                ((d as f64).ln(), 1.0)
            } else {
                (0.0, 0.0)
            }
        })
        .collect();
    for (dx, dy) in [(1i64, 0i64), (0, 1)] {
        let prev = sums.clone();
        for y in 0..h {
            for x in 0..w {
                let mut acc = (0.0, 0.0);
                for (j, kw) in kernel.iter().enumerate() {
                    let o = j as i64 - radius;
                    let (xx, yy) = (x + o * dx, y + o * dy);
                    if xx < 0 || yy < 0 || xx >= w || yy >= h {
                        continue;
                    }
                    let (s, n) = prev[(yy * w + xx) as usize];
                    acc.0 += kw * s;
                    acc.1 += kw * n;
                }
                sums[(y * w + x) as usize] = acc;
            }
        }
    }
    let mut out = gt.clone();
    for (d, (s, n)) in out.data.iter_mut().zip(sums) {
        if valid(*d) && n > 0.0 {
            *d = (s / n).exp() as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_planes() -> (DepthMap, Grid<SurfaceId>) {
        // Left half a wall at 2 m, right half a person at 4 m.
        let (w, h) = (40u32, 10u32);
        let depth: Vec<f32> = (0..w * h)
            .map(|i| if i % w < 20 { 2.0 } else { 4.0 })
            .collect();
        let surfaces: Vec<SurfaceId> = (0..w * h)
            .map(|i| {
                if i % w < 20 {
                    SCENE_SURFACE
                } else {
                    PERSON_SURFACE
                }
            })
            .collect();
        (
            DepthMap::from_vec(w, h, depth).unwrap(),
            Grid {
                width: w,
                height: h,
                data: surfaces,
            },
        )
    }

    fn view(surfaces: &Grid<SurfaceId>) -> View<'_> {
        View {
            frame: 0,
            world_from_cam: Se3::IDENTITY,
            k: Intrinsics::default_for(surfaces.width, surfaces.height),
            surfaces,
        }
    }

    #[test]
    fn no_structure_is_the_truth() {
        let (gt, surfaces) = two_planes();
        let cfg = DepthStructureConfig::none();
        let truth = draw_structure(&cfg, 1, 0, std::slice::from_ref(&gt));
        assert_eq!(apply(&cfg, &truth, &view(&surfaces), &gt).data, gt.data);
    }

    #[test]
    fn each_surface_keeps_one_relative_error() {
        let (gt, surfaces) = two_planes();
        let cfg = DepthStructureConfig {
            surface_error: [0.1, 0.1],
            ..DepthStructureConfig::none()
        };
        let truth = draw_structure(&cfg, 3, 0, std::slice::from_ref(&gt));
        let out = apply(&cfg, &truth, &view(&surfaces), &gt);
        for (o, g) in out.data.iter().zip(&gt.data) {
            assert!(((o / g - 1.0).abs() - 0.1).abs() < 1e-5, "{o} {g}");
        }
    }

    #[test]
    fn bleeding_mixes_only_near_the_edge_and_compression_keeps_the_reference() {
        let (gt, surfaces) = two_planes();
        let cfg = DepthStructureConfig {
            bleed_px: 1.5,
            far_gamma: [0.8, 0.8],
            ..DepthStructureConfig::none()
        };
        let truth = draw_structure(&cfg, 3, 0, std::slice::from_ref(&gt));
        let out = apply(&cfg, &truth, &view(&surfaces), &gt);
        let at = |x: usize| out.data[5 * 40 + x] as f64;
        let compress = |d: f64| truth.reference_m * (d / truth.reference_m).powf(0.8);
        // Far from the edge, only the compression; at it, between the two sides.
        assert!((at(2) - compress(2.0)).abs() < 1e-4, "{}", at(2));
        assert!((at(37) - compress(4.0)).abs() < 1e-4, "{}", at(37));
        assert!(at(19) > compress(2.0) + 0.05 && at(20) < compress(4.0) - 0.05);
    }
}
