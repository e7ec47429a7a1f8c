//! The SLAM's state: keyframes with their grids (people, measured depth), the keyframe pyramids
//! kept resident for the local window, the edges between keyframes with their correspondences,
//! and the operations the passes of `run_with` are made of — tracking a frame against a keyframe,
//! adding and re-tracking edges, the local BA over a window, and the depth measurement's re-fit
//! (paper §3.2.3: Σ' takes the people's pixels out of the weights; D^m is the measurement).

use glam::DVec2;

use super::ba::{self, BaParams, Edge, GridSpec, KeyframeState, SharedCorrection};
use super::flow::{Correspondence, Match};
use super::pyramid::Pyramid;
use super::seed::Seed;
use super::*;
use crate::core::median;
use crate::core::{DepthMap, Intrinsics, Mask, Se3};
use crate::io::images::ImageError;

pub(super) struct Keyframe {
    pub(super) frame: usize,
    /// Grid pixels that belong (or are next) to a person.
    pub(super) human: Vec<bool>,
    /// Median inverse depth of the measurement as it came (NaN without one): the BA's per-keyframe
    /// scales are re-centred on it.
    pub(super) measured: f64,
    /// What the people's floor says of each grid pixel (monocular modes): the next keyframe's seed
    /// is brought to the SLAM's units against this one's.
    pub(super) seed: Vec<Seed>,
}

/// Per grid pixel: near a person (a cell or 8-neighbour with a person pixel), from the cells'
/// `person_share` (none: nobody is masked).
pub(super) fn human_grid(grid: &GridSpec, share: Option<&[f64]>) -> Vec<bool> {
    let Some(share) = share else {
        return vec![false; grid.len()];
    };
    let cell: Vec<bool> = share.iter().map(|s| *s > 0.0).collect();
    let mut out = cell.clone();
    for gy in 0..grid.height as i64 {
        for gx in 0..grid.width as i64 {
            if !cell[(gy as usize) * grid.width + gx as usize] {
                continue;
            }
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let (x, y) = (gx + dx, gy + dy);
                    if x >= 0 && y >= 0 && (x as usize) < grid.width && (y as usize) < grid.height {
                        out[y as usize * grid.width + x as usize] = true;
                    }
                }
            }
        }
    }
    out
}

/// A frame's depth measurement on the grid.
pub(super) struct Measurement {
    /// Per grid pixel: 1 / (median valid depth of the cell), NaN where the cell has none.
    pub(super) inv_depth: Vec<f64>,
    /// The people's inverse depth: the median of `inv_depth` over the cells that are at least half
    /// a person (NaN: no people, or no measurement on them).
    pub(super) people: f64,
}

impl Measurement {
    /// `share`: the cells' `person_share` (none: nobody is masked).
    pub(super) fn new(grid: &GridSpec, depth: Option<&DepthMap>, share: Option<&[f64]>) -> Self {
        let inv_depth = prior_grid(grid, depth);
        let people = match share.filter(|_| depth.is_some()) {
            Some(share) => median(
                share
                    .iter()
                    .zip(&inv_depth)
                    .filter(|(share, m)| **share >= 0.5 && m.is_finite())
                    .map(|(_, m)| *m)
                    .collect(),
            )
            .unwrap_or(f64::NAN),
            None => f64::NAN,
        };
        Measurement { inv_depth, people }
    }
}

/// Per grid pixel: the share of its cell's pixels that are on a person.
pub fn person_share(grid: &GridSpec, mask: &Mask) -> Vec<f64> {
    let s = grid.stride;
    let area = f64::from(s * s);
    (0..grid.len())
        .map(|px| {
            let (gx, gy) = ((px % grid.width) as u32, (px / grid.width) as u32);
            let on = (gy * s..(gy + 1) * s)
                .flat_map(|y| (gx * s..(gx + 1) * s).map(move |x| (x, y)))
                .filter(|&(x, y)| mask.get(x, y).copied().unwrap_or(false))
                .count();
            on as f64 / area
        })
        .collect()
}

/// Per grid pixel: 1 / (median valid depth of the cell), NaN where the cell has none.
fn prior_grid(grid: &GridSpec, depth: Option<&DepthMap>) -> Vec<f64> {
    let Some(d) = depth else {
        return vec![f64::NAN; grid.len()];
    };
    let s = grid.stride;
    let mut out = Vec::with_capacity(grid.len());
    let mut vals = Vec::with_capacity((s * s) as usize);
    for gy in 0..grid.height as u32 {
        for gx in 0..grid.width as u32 {
            vals.clear();
            for y in gy * s..(gy + 1) * s {
                for x in gx * s..(gx + 1) * s {
                    if let Some(&v) = d.get(x, y)
                        && v.is_finite()
                        && v > 0.0
                    {
                        vals.push(v);
                    }
                }
            }
            if vals.len() * 2 < (s * s) as usize {
                out.push(f64::NAN);
                continue;
            }
            let mid = vals.len() / 2;
            vals.select_nth_unstable_by(mid, f32::total_cmp);
            out.push(1.0 / vals[mid] as f64);
        }
    }
    out
}

/// The field anchor of a local BA per keyframe left out of it (pixels² per unit² of log-depth), so
/// that one window cannot overturn what the earlier keyframes settled: without it the field of
/// `crowd` jumped to a wrong solution at one keyframe and the poses followed.
const FIELD_ANCHOR_PER_KEYFRAME: f64 = 1e4;

/// The keyframes' pyramids, a bounded number resident (the most recently used); the others are
/// rebuilt from their frames when an edge needs them (the backend's proximity edges and
/// re-tracking), so that memory follows the local window, not the length of the clip.
pub(super) struct Pyramids<'a> {
    pub(super) load: &'a (dyn Fn(usize) -> Result<FrameInput, ImageError> + Sync),
    pub(super) levels: usize,
    pub(super) capacity: usize,
    /// (keyframe, pyramid), least recently used first.
    pub(super) resident: std::sync::Mutex<Vec<(usize, std::sync::Arc<Pyramid>)>>,
}

impl Pyramids<'_> {
    pub(super) fn insert(&self, kf: usize, pyramid: std::sync::Arc<Pyramid>) {
        let mut r = self
            .resident
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        r.retain(|(k, _)| *k != kf);
        r.push((kf, pyramid));
        if r.len() > self.capacity {
            r.remove(0);
        }
    }

    /// Keyframe `kf`'s pyramid (its frame is `frame`), rebuilt when it is not resident.
    pub(super) fn get(
        &self,
        kf: usize,
        frame: usize,
    ) -> Result<std::sync::Arc<Pyramid>, SlamError> {
        let hit = {
            let r = self
                .resident
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            r.iter().find(|(k, _)| *k == kf).map(|(_, p)| p.clone())
        };
        let p = match hit {
            Some(p) => p,
            None => std::sync::Arc::new(Pyramid::new(&(self.load)(frame)?.rgb, self.levels)),
        };
        self.insert(kf, p.clone());
        Ok(p)
    }
}

/// A frame's correspondences, kept from the frontend until the frames are placed after the
/// global BA: targets at 1/16 px (a tenth of the flow's own accuracy) and weights at 1/255, five
/// bytes a grid point instead of twenty, so that a long clip's thousands of frames stay small.
pub(super) struct PackedEdge {
    pub(super) i: usize,
    /// Target × `scale`, rounded.
    pub(super) targets: Vec<[i16; 2]>,
    pub(super) weights: Vec<u8>,
    pub(super) scale: f64,
}

impl PackedEdge {
    /// `scale` keeps the image's width and height (plus a margin) inside an i16.
    pub(super) fn scale_for(k: &Intrinsics) -> f64 {
        (32_000.0 / (f64::from(k.width.max(k.height)) + 64.0)).min(16.0)
    }

    pub(super) fn pack(e: &Edge, scale: f64) -> Self {
        let q = |v: f64| (v * scale).round().clamp(-32_767.0, 32_767.0) as i16;
        Self {
            i: e.i,
            targets: e.targets.iter().map(|t| [q(t.x), q(t.y)]).collect(),
            weights: e
                .weights
                .iter()
                .map(|w| (w.clamp(0.0, 1.0) * 255.0).round() as u8)
                .collect(),
            scale,
        }
    }

    pub(super) fn unpack(&self) -> Edge {
        Edge {
            i: self.i,
            j: usize::MAX,
            targets: self
                .targets
                .iter()
                .map(|[x, y]| DVec2::new(f64::from(*x), f64::from(*y)) / self.scale)
                .collect(),
            weights: self.weights.iter().map(|w| f32::from(*w) / 255.0).collect(),
        }
    }
}

pub(super) struct Slam<'a> {
    pub(super) k: Intrinsics,
    pub(super) pyramids: Pyramids<'a>,
    pub(super) grid: GridSpec,
    pub(super) params: &'a SlamParams,
    pub(super) flow: &'a dyn Correspondence,
    /// Pixel thresholds at this resolution.
    pub(super) keyframe_px: f64,
    pub(super) proximity_px: f64,
    pub(super) ba: BaParams,
    pub(super) kfs: Vec<Keyframe>,
    pub(super) states: Vec<KeyframeState>,
    pub(super) edges: Vec<Edge>,
    /// The measurement's correction shared by all keyframes, solved by the BA.
    pub(super) shared: SharedCorrection,
}

impl Slam<'_> {
    /// Where grid pixels of keyframe `i` land in a camera at `cam_from_world` (the seed of the
    /// correspondence search), and whether they land inside the image.
    pub(super) fn induced(&self, i: usize, cam_from_world: &Se3) -> Vec<Option<DVec2>> {
        let st = &self.states[i];
        let t = *cam_from_world * st.cam_from_world.inverse();
        let (w, h) = (self.k.width as f64, self.k.height as f64);
        self.grid
            .points
            .iter()
            .zip(&st.inv_depth)
            .map(|(p, &d)| {
                let bar = glam::DVec3::new(
                    (p.x - self.k.cx) / self.k.fx,
                    (p.y - self.k.cy) / self.k.fy,
                    1.0,
                );
                let q = t.rotation * bar + t.translation * d;
                (q.z > 0.0)
                    .then(|| {
                        DVec2::new(
                            self.k.fx * q.x / q.z + self.k.cx,
                            self.k.fy * q.y / q.z + self.k.cy,
                        )
                    })
                    .filter(|q| q.x >= 0.0 && q.y >= 0.0 && q.x < w && q.y < h)
            })
            .collect()
    }

    /// Correspondences from keyframe `i` into a frame, masked: Σ' = (1 − [M_i, M_j]) ⊙ w.
    pub(super) fn track(
        &self,
        i: usize,
        dst: &Pyramid,
        dst_human: &[bool],
        cam_from_world: &Se3,
    ) -> Result<(Vec<DVec2>, Vec<f32>), SlamError> {
        let src_human = &self.kfs[i].human;
        let src = self.pyramids.get(i, self.kfs[i].frame)?;
        // People in the source are not searched: their weight is zero whatever they match.
        let guesses: Vec<Option<DVec2>> = self
            .induced(i, cam_from_world)
            .into_iter()
            .zip(src_human)
            .map(|(s, h)| s.filter(|_| !h))
            .collect();
        let matches = self.flow.track(&src, dst, &self.grid.points, &guesses);
        let s = self.grid.stride as f64;
        let mut targets = Vec::with_capacity(matches.len());
        let mut weights = Vec::with_capacity(matches.len());
        for (px, m) in matches.iter().enumerate() {
            let Match { target, confidence } = *m;
            let gx = (target.x / s).floor();
            let gy = (target.y / s).floor();
            let inside = gx >= 0.0
                && gy >= 0.0
                && (gx as usize) < self.grid.width
                && (gy as usize) < self.grid.height;
            let on_person = inside && dst_human[gy as usize * self.grid.width + gx as usize];
            let w = if !inside || src_human[px] || on_person {
                0.0
            } else {
                confidence
            };
            targets.push(target);
            weights.push(w);
        }
        Ok((targets, weights))
    }

    pub(super) fn add_edge(&mut self, i: usize, j: usize) -> Result<(), SlamError> {
        if self.edges.iter().any(|e| e.i == i && e.j == j) {
            return Ok(());
        }
        let dst = self.pyramids.get(j, self.kfs[j].frame)?;
        let (targets, weights) =
            self.track(i, &dst, &self.kfs[j].human, &self.states[j].cam_from_world)?;
        self.edges.push(Edge {
            i,
            j,
            targets,
            weights,
        });
        Ok(())
    }

    pub(super) fn retrack(&mut self, filter: impl Fn(&Edge) -> bool) -> Result<(), SlamError> {
        // In keyframe order, so that the pyramids rebuilt for one edge serve its neighbours too.
        let mut idx: Vec<usize> = (0..self.edges.len())
            .filter(|&e| filter(&self.edges[e]))
            .collect();
        idx.sort_by_key(|&e| (self.edges[e].i.min(self.edges[e].j), e));
        for e in idx {
            let (i, j) = (self.edges[e].i, self.edges[e].j);
            let dst = self.pyramids.get(j, self.kfs[j].frame)?;
            let (t, w) = self.track(i, &dst, &self.kfs[j].human, &self.states[j].cam_from_world)?;
            self.edges[e].targets = t;
            self.edges[e].weights = w;
        }
        Ok(())
    }

    /// The keyframes' frame numbers for the BA's motion prior (`slam.motion_prior`; empty: off).
    pub(super) fn motion_prior_frames(&self) -> Vec<usize> {
        if self.params.motion_prior {
            self.kfs.iter().map(|kf| kf.frame).collect()
        } else {
            Vec::new()
        }
    }

    /// BA over keyframes `from..`: their poses (except keyframe 0's, the gauge) and depths move.
    pub(super) fn local_ba(&mut self, from: usize, iterations: usize) {
        let n = self.states.len();
        let pose_free: Vec<bool> = (0..n).map(|i| i >= from && i > 0).collect();
        let depth_free: Vec<bool> = (0..n).map(|i| i >= from).collect();
        let lo = from.saturating_sub(self.params.neighbours);
        let edges: Vec<Edge> = self
            .edges
            .iter()
            .filter(|e| e.i >= lo && e.j >= lo)
            .cloned()
            .collect();
        // The field is the same in every keyframe: those before the window keep holding it.
        let p = BaParams {
            iterations,
            field_anchor: FIELD_ANCHOR_PER_KEYFRAME * lo as f64,
            ..self.ba
        };
        let frames = self.motion_prior_frames();
        let problem = ba::BaProblem {
            k: &self.k,
            grid: &self.grid,
            edges: &edges,
            pose_free: &pose_free,
            depth_free: &depth_free,
            params: &p,
            frames: &frames,
        };
        ba::bundle_adjust(&problem, &mut self.states, &mut self.shared);
    }

    /// Mean parallax of trusted correspondences from keyframe `i` into a camera at
    /// `cam_from_world`: the flow left after removing what the rotation alone explains. Rotation
    /// moves pixels without making depth observable, so it should not spawn keyframes.
    pub(super) fn mean_parallax(
        &self,
        i: usize,
        cam_from_world: &Se3,
        targets: &[DVec2],
        weights: &[f32],
    ) -> Option<f64> {
        let r = cam_from_world.rotation * self.states[i].cam_from_world.rotation.inverse();
        let (mut s, mut n) = (0.0, 0.0);
        for ((t, w), p) in targets.iter().zip(weights).zip(&self.grid.points) {
            if *w > PARALLAX_WEIGHT {
                let bar = glam::DVec3::new(
                    (p.x - self.k.cx) / self.k.fx,
                    (p.y - self.k.cy) / self.k.fy,
                    1.0,
                );
                let q = r * bar;
                if q.z <= 0.0 {
                    continue;
                }
                let rot_only = DVec2::new(
                    self.k.fx * q.x / q.z + self.k.cx,
                    self.k.fy * q.y / q.z + self.k.cy,
                );
                s += (*t - rot_only).length();
                n += 1.0;
            }
        }
        (n > 0.0).then(|| s / n)
    }
}

/// Re-fits the depth measurement to the BA's own depths where they disagree smoothly: per keyframe a
/// scale a_k (monocular depth flickers in scale from frame to frame), and with `Field` also one
/// image-space multiplicative field shared by all keyframes (a depth network's bias that depends
/// on where in the image a pixel is), each the median ratio of BA inverse depth to measured inverse
/// depth over static pixels, normalised so that the scales' geometric mean and the field's median
/// are 1: the metric scale stays the calibration's. The ratios are taken against the measurement
/// with the BA's shared correction applied, so what is re-fitted is what that correction leaves.
pub(super) fn refit_depth_measurement(
    states: &mut [KeyframeState],
    kfs: &[Keyframe],
    grid: &GridSpec,
    shared: &SharedCorrection,
    refit: DepthRefit,
) {
    if refit == DepthRefit::None {
        return;
    }
    let (gw, gh) = (grid.width, grid.height);
    let ratio = |st: &KeyframeState, kf: &Keyframe, px: usize| {
        let (d, m) = (
            st.inv_depth[px],
            shared.apply(st.prior[px], st.pivot, 0.0, &grid.field_basis[px]),
        );
        (!kf.human[px] && m.is_finite() && m > 0.0 && d > 0.0).then(|| d / m)
    };
    let scales: Vec<f64> = states
        .iter()
        .zip(kfs)
        .map(|(st, kf)| {
            median(
                (0..st.prior.len())
                    .filter_map(|px| ratio(st, kf, px))
                    .collect(),
            )
            .unwrap_or(1.0)
        })
        .collect();
    let log_mean = scales.iter().map(|a| a.ln()).sum::<f64>() / scales.len().max(1) as f64;
    let scales: Vec<f64> = scales.iter().map(|a| a / log_mean.exp()).collect();
    let mut field = vec![1.0; gw * gh];
    if refit == DepthRefit::Field {
        let raw: Vec<Option<f64>> = (0..gw * gh)
            .map(|px| {
                median(
                    states
                        .iter()
                        .zip(kfs)
                        .zip(&scales)
                        .filter_map(|((st, kf), a)| ratio(st, kf, px).map(|r| r / a))
                        .collect(),
                )
            })
            .collect();
        for gy in 0..gh {
            for gx in 0..gw {
                let near: Vec<f64> = (gy.saturating_sub(2)..(gy + 3).min(gh))
                    .flat_map(|y| (gx.saturating_sub(2)..(gx + 3).min(gw)).map(move |x| (x, y)))
                    .filter_map(|(x, y)| raw[y * gw + x])
                    .collect();
                field[gy * gw + gx] = median(near).unwrap_or(1.0);
            }
        }
        let mid = median(field.clone()).unwrap_or(1.0);
        for f in field.iter_mut() {
            *f /= mid;
        }
    }
    for (st, a) in states.iter_mut().zip(&scales) {
        for (m, f) in st.prior.iter_mut().zip(&field) {
            *m *= a * f;
        }
        st.pivot *= a;
    }
}

/// The BA solved each keyframe's measurement scale relative to keyframe 0's; the metric scale is
/// the measurement's on average, so the world is scaled (translations and depths together, which
/// the flow does not see) until the keyframes' scales have a geometric mean of 1.
pub(super) fn recentre_scale(states: &mut [KeyframeState], kfs: &[Keyframe]) {
    let logs: Vec<f64> = states
        .iter()
        .zip(kfs)
        .filter_map(|(st, kf)| {
            let now = median(st.prior.clone())?;
            let r = now / kf.measured;
            (r.is_finite() && r > 0.0).then(|| r.ln())
        })
        .collect();
    if logs.is_empty() {
        return;
    }
    // Inverse depths are a factor c too large on average: the world grows by c.
    let c = (logs.iter().sum::<f64>() / logs.len() as f64).exp();
    for st in states.iter_mut() {
        st.cam_from_world.translation *= c;
        st.inv_depth.iter_mut().for_each(|d| *d /= c);
        st.prior.iter_mut().for_each(|m| *m /= c);
        st.pivot /= c;
    }
}
