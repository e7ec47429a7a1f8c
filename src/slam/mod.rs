//! Human-aware metric SLAM (paper §3.2.3): DROID-SLAM's structure with classical parts. A
//! frontend tracks every frame against the last keyframe (correspondences seeded by the flow the
//! current estimate induces, motion-only BA), makes a keyframe when the mean flow grows past a
//! threshold, and runs a local dense BA over a window of keyframes; a backend adds edges between
//! keyframes close in view and runs a global BA; non-keyframes then get their poses by motion-only
//! BA against their two neighbouring keyframes. Human pixels are taken out of the weights
//! (Σ' = diag((1 − [M_i, M_j]) ⊙ w)) and the calibrated depth D^m enters as the RGB-D mode's depth
//! measurement, which makes the result metric; without any depth the result is up to scale. The
//! measurement gets a scale per keyframe in the local BAs and one image-space field shared by all
//! keyframes (`ba::SharedCorrection`), both solved with the poses and depths.

pub mod ba;
pub mod flow;
pub mod learned_flow;
pub mod motion;
pub mod pyramid;
pub mod scale;

use std::path::Path;

use glam::DVec2;
use serde::{Deserialize, Serialize};

use crate::io::npz::{self, Npz, NpzError, NpzOut};

use crate::core::{Cancelled, DepthMap, Intrinsics, Mask, Progress, RgbImage, Se3};
use ba::{BaParams, Edge, GridSpec, KeyframeState, SharedCorrection};
use flow::{Correspondence, LucasKanade, Match};
use pyramid::Pyramid;

/// The paper's Table 3 rows: which inputs the SLAM uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SlamMode {
    /// Frames only (DROID-SLAM's monocular mode): up to scale, people included.
    Rgb,
    /// Frames, human pixels removed from the weights.
    RgbMask,
    /// Frames and the raw depth prior as the depth measurement.
    RgbDepth,
    /// Raw depth prior and human masks.
    RgbDepthMask,
    /// Calibrated depth D^m and human masks: the paper's human-aware metric SLAM (the default).
    RgbCalibratedMask,
}

impl SlamMode {
    pub const ALL: [SlamMode; 5] = [
        SlamMode::Rgb,
        SlamMode::RgbMask,
        SlamMode::RgbDepth,
        SlamMode::RgbDepthMask,
        SlamMode::RgbCalibratedMask,
    ];

    pub fn name(self) -> &'static str {
        match self {
            SlamMode::Rgb => "rgb",
            SlamMode::RgbMask => "rgb-mask",
            SlamMode::RgbDepth => "rgb-depth",
            SlamMode::RgbDepthMask => "rgb-depth-mask",
            SlamMode::RgbCalibratedMask => "rgb-calibrated-mask",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == s)
    }

    pub fn uses_masks(self) -> bool {
        matches!(
            self,
            SlamMode::RgbMask | SlamMode::RgbDepthMask | SlamMode::RgbCalibratedMask
        )
    }

    /// Which depth feeds the measurement term.
    pub fn depth(self) -> DepthInput {
        match self {
            SlamMode::Rgb | SlamMode::RgbMask => DepthInput::None,
            SlamMode::RgbDepth | SlamMode::RgbDepthMask => DepthInput::Prior,
            SlamMode::RgbCalibratedMask => DepthInput::Calibrated,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DepthInput {
    None,
    /// The depth stage's output as it is.
    Prior,
    /// The calibrate stage's D^m.
    Calibrated,
}

/// SLAM parameters (`[slam]` in the config; docs/CONFIG.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlamParams {
    pub mode: SlamMode,
    /// A new keyframe when the mean parallax (flow not explained by rotation) from the last one
    /// exceeds this (pixels at 512 px width), or half of its view is gone.
    pub keyframe_flow_px: f64,
    /// Keyframes in the frontend's local BA.
    pub window: usize,
    /// Edges from a new keyframe to this many previous ones.
    pub neighbours: usize,
    /// Extra edges in the global pass between keyframes whose induced mean flow is below this
    /// (pixels at 512 px width).
    pub proximity_flow_px: f64,
    /// Most such extra edges per keyframe.
    pub proximity_edges: usize,
    pub local_iterations: usize,
    pub global_iterations: usize,
    /// α: weight of the depth measurement (pixels per 1/m of inverse depth).
    pub depth_weight: f64,
    /// Huber threshold of reprojection residuals (pixels).
    pub huber_px: f64,
    /// The BA grid's cell size (8: DROID-SLAM's 1/8 resolution).
    pub grid_stride: u32,
    /// Where the correspondences come from.
    pub flow: FlowBackend,
    /// After the global BA, re-fit the depth measurement to the BA's depths and re-run the global
    /// BA, this many rounds (depth modes only).
    pub depth_refit: DepthRefit,
    pub depth_refit_rounds: usize,
    /// Solve a scale of each keyframe's depth measurement jointly in the frontend's local BAs
    /// (keyframe 0's is the metric anchor, the world re-centred on their mean afterwards): the
    /// flow between neighbouring keyframes, not the depth network's frame-to-frame flicker, decides
    /// their relative scales. The global BA holds them.
    pub keyframe_scale: bool,
    /// Solve one smooth image-space field of the depth measurement jointly in the BA, shared by all
    /// keyframes (a depth network's bias that depends on where in the image a pixel is): a cubic
    /// in the image coordinates, its scale left to the keyframes' scales.
    pub depth_field: bool,
    /// `flow = "onnx"`: path of the flow network's .onnx file (contract in docs/MODELS.md).
    pub flow_model: String,
    /// Frames per window of the motion classification (`motion::classify`).
    pub motion_window: usize,
    /// A window whose parallax after the best pure rotation stays below this (pixels at 512 px
    /// width) does not translate: its motion shows no depth.
    pub motion_parallax_px: f64,
    /// A window whose median flow stays below this (pixels at 512 px width) does not move.
    pub motion_static_px: f64,
    /// What a monocular SLAM does when the sequence does not translate.
    pub static_motion: StaticMotion,
}

/// The monocular SLAM on a sequence that only turns or stands still (`SlamParams::static_motion`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StaticMotion {
    /// The rotations kept, the camera's position held at the origin, and no depths from flow: the
    /// BA's translation and depths are then fitted to noise.
    Hold,
    /// The BA's estimate kept as it is.
    Estimate,
}

/// How the depth measurement is re-fitted after the global BA (`refit_depth_measurement`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DepthRefit {
    None,
    /// One scale per keyframe.
    Scale,
    /// One scale per keyframe and one image-space field shared by all.
    Field,
}

/// The source of the correspondence targets p*_ij.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FlowBackend {
    /// Pyramidal inverse-compositional Lucas–Kanade (`flow::LucasKanade`), seeded by the poses.
    LucasKanade,
    /// A learned flow network run with ONNX Runtime (`learned_flow::OnnxFlow`).
    Onnx,
}

impl Default for SlamParams {
    fn default() -> Self {
        Self {
            mode: SlamMode::RgbCalibratedMask,
            keyframe_flow_px: 20.0,
            window: 7,
            neighbours: 3,
            proximity_flow_px: 40.0,
            proximity_edges: 3,
            local_iterations: 4,
            global_iterations: 8,
            depth_weight: 30.0,
            huber_px: 2.0,
            grid_stride: 8,
            flow: FlowBackend::LucasKanade,
            flow_model: String::new(),
            depth_refit: DepthRefit::Field,
            depth_refit_rounds: 4,
            keyframe_scale: true,
            depth_field: true,
            motion_window: 30,
            motion_parallax_px: 2.0,
            motion_static_px: 1.0,
            static_motion: StaticMotion::Hold,
        }
    }
}

impl SlamParams {
    pub fn validate(&self) -> Result<(), String> {
        let pos = |v: f64, k: &str| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("slam.{k} = {v} must be a positive number"))
            }
        };
        pos(self.keyframe_flow_px, "keyframe_flow_px")?;
        pos(self.proximity_flow_px, "proximity_flow_px")?;
        pos(self.huber_px, "huber_px")?;
        pos(self.motion_parallax_px, "motion_parallax_px")?;
        pos(self.motion_static_px, "motion_static_px")?;
        if self.motion_window < 2 {
            return Err(format!(
                "slam.motion_window = {} must be at least 2",
                self.motion_window
            ));
        }
        if !(self.depth_weight.is_finite() && self.depth_weight >= 0.0) {
            return Err(format!(
                "slam.depth_weight = {} must be 0 or positive",
                self.depth_weight
            ));
        }
        if self.window < 2 {
            return Err(format!("slam.window = {} must be at least 2", self.window));
        }
        if self.depth_refit_rounds > 20 {
            return Err(format!(
                "slam.depth_refit_rounds = {} must be at most 20",
                self.depth_refit_rounds
            ));
        }
        if self.flow == FlowBackend::Onnx && self.flow_model.is_empty() {
            return Err("slam.flow = \"onnx\" needs slam.flow_model, the path of the flow network's .onnx file".into());
        }
        if self.neighbours == 0 {
            return Err("slam.neighbours must be at least 1".into());
        }
        if !(4..=32).contains(&self.grid_stride) {
            return Err(format!(
                "slam.grid_stride = {} must be within 4..=32",
                self.grid_stride
            ));
        }
        Ok(())
    }
}

/// One frame as the SLAM reads it.
pub struct FrameInput {
    pub rgb: RgbImage,
    /// Pixels of people (used only in the masked modes).
    pub people: Option<Mask>,
    /// The depth measurement (metres), in the modes that use one.
    pub depth: Option<DepthMap>,
}

#[derive(Debug, thiserror::Error)]
pub enum SlamError {
    #[error(transparent)]
    Cancelled(#[from] Cancelled),
    #[error("{0}")]
    Input(String),
}

/// What SLAM returns.
#[derive(Clone, Debug)]
pub struct SlamResult {
    /// `world_from_cam` of every frame; the world is the first frame's camera.
    pub world_from_cam: Vec<Se3>,
    pub keyframes: Vec<usize>,
    /// Inverse depth grids of the keyframes (`grid_width` × `grid_height`, 1/m).
    pub keyframe_inv_depth: Vec<Vec<f64>>,
    pub grid_width: usize,
    pub grid_height: usize,
    /// Per frame: the fraction of static grid pixels with a trusted correspondence (> 0.5).
    pub confidence: Vec<f64>,
    pub edges: usize,
    /// Whether the result is metric (a depth measurement was used).
    pub metric: bool,
    /// The measurement's shared image-space field the BA solved (`ba::field_basis` coefficients;
    /// `None` where it was not solved).
    pub depth_field: Option<[f64; ba::FIELD_TERMS]>,
    /// The field's effect on depth over the grid, lowest and highest, in percent (−3 = the
    /// measurement's depth made 3 % smaller).
    pub depth_field_range_pct: Option<[f64; 2]>,
    /// How the camera moved (static, rotation only, translating), per window and overall.
    pub motion: motion::MotionSummary,
    /// Whether the translation was held at the origin (`StaticMotion::Hold` on a monocular
    /// sequence that does not translate); the keyframe depths are then 0 (none).
    pub translation_held: bool,
}

struct Keyframe {
    frame: usize,
    /// Grid pixels that belong (or are next) to a person.
    human: Vec<bool>,
    /// Median inverse depth of the measurement as it came (NaN without one): the BA's per-keyframe
    /// scales are re-centred on it.
    measured: f64,
}

/// Per grid pixel: near a person (cell or 8-neighbour with a person pixel).
fn human_grid(grid: &GridSpec, mask: Option<&Mask>) -> Vec<bool> {
    let Some(m) = mask else {
        return vec![false; grid.len()];
    };
    let s = grid.stride;
    let mut cell = vec![false; grid.len()];
    for gy in 0..grid.height {
        for gx in 0..grid.width {
            let mut any = false;
            'c: for y in gy as u32 * s..(gy as u32 + 1) * s {
                for x in gx as u32 * s..(gx as u32 + 1) * s {
                    if m.get(x, y).copied().unwrap_or(false) {
                        any = true;
                        break 'c;
                    }
                }
            }
            cell[gy * grid.width + gx] = any;
        }
    }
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

use crate::core::median;

/// The keyframes' pyramids, a bounded number resident (the most recently used); the others are
/// rebuilt from their frames when an edge needs them (the backend's proximity edges and
/// re-tracking), so that memory follows the local window, not the length of the clip.
struct Pyramids<'a> {
    load: &'a (dyn Fn(usize) -> Result<FrameInput, String> + Sync),
    levels: usize,
    capacity: usize,
    /// (keyframe, pyramid), least recently used first.
    resident: std::sync::Mutex<Vec<(usize, std::sync::Arc<Pyramid>)>>,
}

impl Pyramids<'_> {
    fn insert(&self, kf: usize, pyramid: std::sync::Arc<Pyramid>) {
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
    fn get(&self, kf: usize, frame: usize) -> Result<std::sync::Arc<Pyramid>, SlamError> {
        let hit = {
            let r = self
                .resident
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            r.iter().find(|(k, _)| *k == kf).map(|(_, p)| p.clone())
        };
        let p = match hit {
            Some(p) => p,
            None => std::sync::Arc::new(Pyramid::new(
                &(self.load)(frame).map_err(SlamError::Input)?.rgb,
                self.levels,
            )),
        };
        self.insert(kf, p.clone());
        Ok(p)
    }
}

/// A frame's correspondences, kept from the frontend until the frames are placed after the
/// global BA: targets at 1/16 px (a tenth of the flow's own accuracy) and weights at 1/255, five
/// bytes a grid point instead of twenty, so that a long clip's thousands of frames stay small.
struct PackedEdge {
    i: usize,
    /// Target × `scale`, rounded.
    targets: Vec<[i16; 2]>,
    weights: Vec<u8>,
    scale: f64,
}

impl PackedEdge {
    /// `scale` keeps the image's width and height (plus a margin) inside an i16.
    fn scale_for(k: &Intrinsics) -> f64 {
        (32_000.0 / (f64::from(k.width.max(k.height)) + 64.0)).min(16.0)
    }

    fn pack(e: &Edge, scale: f64) -> Self {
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

    fn unpack(&self) -> Edge {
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

struct Slam<'a> {
    k: Intrinsics,
    pyramids: Pyramids<'a>,
    grid: GridSpec,
    params: &'a SlamParams,
    flow: &'a dyn Correspondence,
    /// Pixel thresholds at this resolution.
    keyframe_px: f64,
    proximity_px: f64,
    ba: BaParams,
    kfs: Vec<Keyframe>,
    states: Vec<KeyframeState>,
    edges: Vec<Edge>,
    /// The measurement's correction shared by all keyframes, solved by the BA.
    shared: SharedCorrection,
}

impl Slam<'_> {
    /// Where grid pixels of keyframe `i` land in a camera at `cam_from_world` (the seed of the
    /// correspondence search), and whether they land inside the image.
    fn induced(&self, i: usize, cam_from_world: &Se3) -> Vec<Option<DVec2>> {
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
    fn track(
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

    fn add_edge(&mut self, i: usize, j: usize) -> Result<(), SlamError> {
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

    fn retrack(&mut self, filter: impl Fn(&Edge) -> bool) -> Result<(), SlamError> {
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

    /// BA over keyframes `from..`: their poses (except keyframe 0's, the gauge) and depths move.
    fn local_ba(&mut self, from: usize, iterations: usize) {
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
        ba::bundle_adjust(
            &self.k,
            &self.grid,
            &mut self.states,
            &edges,
            &pose_free,
            &depth_free,
            &mut self.shared,
            &p,
        );
    }

    /// A new keyframe's starting inverse depths: its measurement with the shared correction solved
    /// so far, else `fallback`.
    fn initial_depths(&self, prior: &[f64], fallback: f64) -> Vec<f64> {
        prior
            .iter()
            .zip(&self.grid.field_basis)
            .map(|(p, phi)| {
                Some(self.shared.apply(*p, 0.0, phi))
                    .filter(|d| d.is_finite())
                    .unwrap_or(fallback)
            })
            .collect()
    }

    /// Mean parallax of trusted correspondences from keyframe `i` into a camera at
    /// `cam_from_world`: the flow left after removing what the rotation alone explains. Rotation
    /// moves pixels without making depth observable, so it should not spawn keyframes.
    fn mean_parallax(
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
fn refit_depth_measurement(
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
            shared.apply(st.prior[px], 0.0, &grid.field_basis[px]),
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
    }
}

/// The BA solved each keyframe's measurement scale relative to keyframe 0's; the metric scale is
/// the measurement's on average, so the world is scaled (translations and depths together, which
/// the flow does not see) until the keyframes' scales have a geometric mean of 1.
fn recentre_scale(states: &mut [KeyframeState], kfs: &[Keyframe]) {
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
    }
}

/// Runs SLAM over `frames` frames read by `load`, with the default (Lucas–Kanade) correspondences.
pub fn run(
    k: &Intrinsics,
    frames: usize,
    load: &(dyn Fn(usize) -> Result<FrameInput, String> + Sync),
    params: &SlamParams,
    progress: &Progress,
) -> Result<SlamResult, SlamError> {
    run_with(k, frames, load, params, &LucasKanade::default(), progress)
}

/// Runs SLAM with the given source of correspondences (a learned flow: `learned_flow::OnnxFlow`).
pub fn run_with(
    k: &Intrinsics,
    frames: usize,
    load: &(dyn Fn(usize) -> Result<FrameInput, String> + Sync),
    params: &SlamParams,
    flow: &dyn Correspondence,
    progress: &Progress,
) -> Result<SlamResult, SlamError> {
    params.validate().map_err(SlamError::Input)?;
    if frames == 0 {
        return Err(SlamError::Input("no frames".into()));
    }
    let res_scale = f64::from(k.width) / REFERENCE_WIDTH_PX;
    let grid = GridSpec::new(k, params.grid_stride);
    let cells = grid.clone();
    let levels = 3;
    let mut slam = Slam {
        k: *k,
        pyramids: Pyramids {
            load,
            levels,
            // The local window and its neighbours, with room for the frame being placed.
            capacity: 2 * (params.window + params.neighbours) + 2,
            resident: Default::default(),
        },
        grid,
        params,
        flow,
        keyframe_px: params.keyframe_flow_px * res_scale,
        proximity_px: params.proximity_flow_px * res_scale,
        ba: BaParams {
            iterations: params.local_iterations,
            huber_px: params.huber_px,
            depth_weight: if params.mode.depth() == DepthInput::None {
                0.0
            } else {
                params.depth_weight
            },
            keyframe_scale: params.keyframe_scale,
            depth_field: params.depth_field,
            field_anchor: 0.0,
        },
        kfs: Vec::new(),
        states: Vec::new(),
        edges: Vec::new(),
        shared: SharedCorrection::default(),
    };
    let masks = params.mode.uses_masks();
    let prepare = |f: FrameInput| -> (Pyramid, Vec<bool>, Vec<f64>) {
        let human = human_grid(&cells, if masks { f.people.as_ref() } else { None });
        let prior = prior_grid(
            &cells,
            if params.mode.depth() == DepthInput::None {
                None
            } else {
                f.depth.as_ref()
            },
        );
        (Pyramid::new(&f.rgb, levels), human, prior)
    };
    let check_size = |f: &FrameInput, i: usize| -> Result<(), SlamError> {
        if (f.rgb.width, f.rgb.height) != (k.width, k.height) {
            return Err(SlamError::Input(format!(
                "frame {i} is {}x{}, the intrinsics are for {}x{}",
                f.rgb.width, f.rgb.height, k.width, k.height
            )));
        }
        Ok(())
    };

    // Frontend.
    let f0 = load(0).map_err(SlamError::Input)?;
    check_size(&f0, 0)?;
    let (pyr, human, prior) = prepare(f0);
    slam.pyramids.insert(0, std::sync::Arc::new(pyr));
    let init = median(prior.clone()).unwrap_or(1.0);
    let measured = median(prior.clone()).unwrap_or(f64::NAN);
    slam.states.push(KeyframeState {
        cam_from_world: Se3::IDENTITY,
        inv_depth: prior
            .iter()
            .map(|p| if p.is_finite() { *p } else { init })
            .collect(),
        prior,
    });
    slam.kfs.push(Keyframe {
        frame: 0,
        human,
        measured,
    });
    let mut cam_from_world = vec![Se3::IDENTITY; frames];
    let mut confidence = vec![0.0; frames];
    confidence[0] = 1.0;
    // Per non-keyframe: its correspondences from the keyframe it was tracked against.
    let mut tracked: Vec<Option<PackedEdge>> = (0..frames).map(|_| None).collect();
    // Flow and parallax of each frame against the keyframe it was tracked against (then of each
    // edge between keyframes), at the later frame.
    let mut parallax_samples: Vec<(usize, motion::ParallaxSample)> = Vec::new();
    let pack_scale = PackedEdge::scale_for(k);
    let mut velocity = Se3::IDENTITY;
    // The share of static grid pixels the last keyframe matched when it was made.
    let mut kf_confidence = 1.0;
    for t in 1..frames {
        progress.check()?;
        progress.step(
            0.7 * t as f64 / frames as f64,
            &format!("tracking frame {t}/{frames}, {} keyframes", slam.kfs.len()),
        );
        let f = load(t).map_err(SlamError::Input)?;
        check_size(&f, t)?;
        let (pyr, human, prior) = prepare(f);
        let last = slam.kfs.len() - 1;
        let predicted = velocity * cam_from_world[t - 1];
        let (targets, weights) = slam.track(last, &pyr, &human, &predicted)?;
        let edge = Edge {
            i: last,
            j: usize::MAX,
            targets,
            weights,
        };
        let (pose, _) = ba::motion_only(
            k,
            &slam.grid,
            &slam.states,
            &[(last, &edge)],
            predicted,
            10,
            params.huber_px,
        );
        parallax_samples.extend(
            motion::rotation_parallax(
                k,
                &slam.grid.points,
                &edge.targets,
                &edge.weights,
                &slam.kfs[last].human,
            )
            .map(|s| (t, s)),
        );
        let static_px = slam.kfs[last].human.iter().filter(|h| !**h).count().max(1);
        let trusted = edge.weights.iter().filter(|w| **w > TRUSTED_WEIGHT).count() as f64;
        confidence[t] = trusted / static_px as f64;
        cam_from_world[t] = pose;
        velocity = pose * cam_from_world[t - 1].inverse();
        let parallax = slam
            .mean_parallax(last, &pose, &edge.targets, &edge.weights)
            .unwrap_or(f64::INFINITY);
        // The view also changes by turning: a keyframe once half of what the last one saw is gone.
        if parallax > slam.keyframe_px
            || confidence[t] < VIEW_KEPT_SHARE * kf_confidence
            || confidence[t] < LOST_CONFIDENCE
            || t == frames - 1
        {
            // A new keyframe: depths from the measurement, else carried over from the last one.
            let carried = median(slam.states[last].inv_depth.clone()).unwrap_or(1.0);
            let inv_depth = slam.initial_depths(&prior, carried);
            let measured = median(prior.clone()).unwrap_or(f64::NAN);
            slam.states.push(KeyframeState {
                cam_from_world: pose,
                inv_depth,
                prior,
            });
            slam.kfs.push(Keyframe {
                frame: t,
                human,
                measured,
            });
            let new = slam.kfs.len() - 1;
            slam.pyramids.insert(new, std::sync::Arc::new(pyr));
            for back in 1..=params.neighbours.min(new) {
                slam.add_edge(new - back, new)?;
                slam.add_edge(new, new - back)?;
            }
            let from = new.saturating_sub(params.window - 1);
            slam.local_ba(from, params.local_iterations);
            slam.retrack(|e| e.i == new || e.j == new)?;
            slam.local_ba(from, params.local_iterations);
            cam_from_world[t] = slam.states[new].cam_from_world;
            kf_confidence = confidence[t].max(MIN_KEYFRAME_CONFIDENCE);
        } else {
            tracked[t] = Some(PackedEdge::pack(&edge, pack_scale));
        }
    }

    // Backend: edges between keyframes close in view, re-tracked from the current estimate, and a
    // global BA.
    progress.step(
        0.75,
        &format!("global BA over {} keyframes", slam.kfs.len()),
    );
    let n = slam.kfs.len();
    let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
    for a in 0..n {
        for b in a + params.neighbours + 1..n {
            let seeds = slam.induced(a, &slam.states[b].cam_from_world);
            let inside = seeds.iter().filter(|s| s.is_some()).count();
            if inside * 2 < seeds.len() {
                continue;
            }
            let mean = seeds
                .iter()
                .zip(&slam.grid.points)
                .filter_map(|(s, p)| s.map(|s| (s - *p).length()))
                .sum::<f64>()
                / inside.max(1) as f64;
            if mean < slam.proximity_px {
                candidates.push((mean, a, b));
            }
        }
    }
    // The closest views first, a few per keyframe: a rotating camera sees the same wall from
    // every keyframe, and all pairs would make the global BA quadratic in the keyframes.
    candidates.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut extra = vec![0usize; n];
    for (_, a, b) in candidates {
        if extra[a] < params.proximity_edges && extra[b] < params.proximity_edges {
            slam.add_edge(a, b)?;
            slam.add_edge(b, a)?;
            extra[a] += 1;
            extra[b] += 1;
        }
    }
    progress.check()?;
    slam.retrack(|_| true)?;
    let all_free: Vec<bool> = (0..n).map(|i| i > 0).collect();
    let depth_free = vec![true; n];
    // The keyframes' measurement scales stay as the local BAs left them: each was solved against
    // its neighbours, and freed over the whole graph they let the flow's slow scale drift bend a
    // long path (long: 2.7 mm ATE-Sim(3) held, 10.4 mm freed).
    let global = BaParams {
        iterations: params.global_iterations,
        keyframe_scale: false,
        ..slam.ba
    };
    ba::bundle_adjust(
        k,
        &slam.grid,
        &mut slam.states,
        &slam.edges,
        &all_free,
        &depth_free,
        &mut slam.shared,
        &global,
    );
    progress.check()?;
    for _ in 0..params.depth_refit_rounds {
        if params.mode.depth() == DepthInput::None {
            break;
        }
        refit_depth_measurement(
            &mut slam.states,
            &slam.kfs,
            &slam.grid,
            &slam.shared,
            params.depth_refit,
        );
        ba::bundle_adjust(
            k,
            &slam.grid,
            &mut slam.states,
            &slam.edges,
            &all_free,
            &depth_free,
            &mut slam.shared,
            &global,
        );
        progress.check()?;
    }
    if params.keyframe_scale && params.mode.depth() != DepthInput::None {
        recentre_scale(&mut slam.states, &slam.kfs);
    }

    // Frames: keyframes from the BA; the others by motion-only BA against the keyframe before
    // (the frontend's correspondences) and after (tracked now), started from the frontend's pose
    // relative to the keyframe before.
    let kf_frames: Vec<usize> = slam.kfs.iter().map(|kf| kf.frame).collect();
    let front: Vec<Se3> = cam_from_world.clone();
    for (i, &f) in kf_frames.iter().enumerate() {
        cam_from_world[f] = slam.states[i].cam_from_world;
    }
    for t in 0..frames {
        let Some(packed) = tracked[t].take() else {
            continue;
        };
        let (a, edge_a) = (packed.i, packed.unpack());
        if t % 16 == 0 {
            progress.check()?;
            progress.step(
                0.8 + 0.2 * t as f64 / frames as f64,
                &format!("placing frame {t}/{frames}"),
            );
        }
        let start = front[t] * front[kf_frames[a]].inverse() * slam.states[a].cam_from_world;
        let mut obs: Vec<(usize, Edge)> = vec![(a, edge_a)];
        if a + 1 < n {
            let f = load(t).map_err(SlamError::Input)?;
            let (pyr, human, _) = prepare(f);
            let (targets, weights) = slam.track(a + 1, &pyr, &human, &start)?;
            obs.push((
                a + 1,
                Edge {
                    i: a + 1,
                    j: usize::MAX,
                    targets,
                    weights,
                },
            ));
        }
        let refs: Vec<(usize, &Edge)> = obs.iter().map(|(i, e)| (*i, e)).collect();
        let (pose, _) = ba::motion_only(
            k,
            &slam.grid,
            &slam.states,
            &refs,
            start,
            10,
            params.huber_px,
        );
        cam_from_world[t] = pose;
    }
    progress.step(1.0, "done");
    let field_solved =
        params.depth_field && params.mode.depth() != DepthInput::None && params.depth_weight > 0.0;
    let mut world_from_cam: Vec<Se3> = cam_from_world.iter().map(|t| t.inverse()).collect();
    for e in &slam.edges {
        let (Some(a), Some(b)) = (slam.kfs.get(e.i), slam.kfs.get(e.j)) else {
            continue;
        };
        parallax_samples.extend(
            motion::rotation_parallax(k, &slam.grid.points, &e.targets, &e.weights, &a.human)
                .map(|s| (a.frame.max(b.frame), s)),
        );
    }
    let motion = motion::classify(
        frames,
        &parallax_samples,
        &motion::MotionParams {
            window: params.motion_window,
            parallax_px: params.motion_parallax_px,
            static_px: params.motion_static_px,
            translating_share: MOTION_TRANSLATING_SHARE,
        },
    );
    let mut keyframe_inv_depth: Vec<Vec<f64>> =
        slam.states.iter().map(|s| s.inv_depth.clone()).collect();
    // Without a depth measurement, a camera that does not translate leaves depth and translation
    // unobservable: what the BA made of them is noise, and would show as a sheet of a scene and a
    // camera wandering on a tripod.
    let translation_held = params.mode.depth() == DepthInput::None
        && params.static_motion == StaticMotion::Hold
        && !motion.sequence.translates();
    if translation_held {
        for g in &mut world_from_cam {
            g.translation = glam::DVec3::ZERO;
        }
        // 0: no depth (the keyframe file's values must be finite).
        for d in keyframe_inv_depth.iter_mut().flatten() {
            *d = 0.0;
        }
    }
    Ok(SlamResult {
        world_from_cam,
        keyframes: kf_frames,
        keyframe_inv_depth,
        motion,
        translation_held,
        grid_width: slam.grid.width,
        grid_height: slam.grid.height,
        confidence,
        edges: slam.edges.len(),
        metric: params.mode.depth() != DepthInput::None,
        depth_field: field_solved.then_some(slam.shared.field),
        depth_field_range_pct: field_solved.then(|| {
            // The corrected inverse depth is e^(c·φ) times the measured one: depth × e^(−c·φ).
            let pct = |phi: &[f64; ba::FIELD_TERMS]| {
                100.0 * (slam.shared.apply(1.0, 0.0, phi).recip() - 1.0)
            };
            slam.grid
                .field_basis
                .iter()
                .map(pct)
                .fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], v| {
                    [lo.min(v), hi.max(v)]
                })
        }),
    })
}

/// The width the pixel thresholds of `SlamParams` are given at (they scale with the image).
pub const REFERENCE_WIDTH_PX: f64 = 512.0;
/// A correspondence with a weight above this is trusted: it counts towards a frame's confidence
/// and the share of the keyframe's view that is kept.
pub const TRUSTED_WEIGHT: f32 = 0.5;
/// Correspondences above this weight measure the parallax that makes keyframes: looser than
/// trusted, so that a view going soft still shows its parallax.
const PARALLAX_WEIGHT: f32 = 0.3;
/// A frame with fewer trusted correspondences than this share of its static grid is lost: it
/// becomes a keyframe, so that tracking restarts from it.
const LOST_CONFIDENCE: f64 = 0.15;
/// A keyframe when the trusted share falls below this fraction of what the last keyframe had: half
/// of its view is gone (turning also changes the view without parallax).
const VIEW_KEPT_SHARE: f64 = 0.5;
/// The last keyframe's trusted share is taken as at least this, so that a keyframe made while
/// nearly lost does not make a keyframe of every frame after it.
const MIN_KEYFRAME_CONFIDENCE: f64 = 0.2;

/// The sequence translates (`motion::MotionSummary::sequence`) when at least this share of its
/// windows do: a walk that pauses is still a walk, a tripod bumped once is not.
const MOTION_TRANSLATING_SHARE: f64 = 0.25;

/// The SLAM stage's keyframe file: `frame_ids (K,)`, `inv_depth (K, H/s, W/s)` in 1/m,
/// `grid_stride` s.
pub const KEYFRAMES_FILE: &str = "keyframes.npz";

/// The keyframes' BA depth as stored.
#[derive(Clone, Debug)]
pub struct KeyframeGrids {
    pub frames: Vec<usize>,
    /// (K, grid height, grid width).
    pub inv_depth: ndarray::ArrayD<f64>,
    pub stride: u32,
}

pub fn write_keyframes(path: &Path, r: &SlamResult, stride: u32) -> Result<(), NpzError> {
    let mut out = NpzOut::new();
    out.add(
        "frame_ids",
        &[r.keyframes.len()],
        r.keyframes.iter().map(|&f| f as i64).collect::<Vec<i64>>(),
    );
    out.add(
        "inv_depth",
        &[r.keyframes.len(), r.grid_height, r.grid_width],
        r.keyframe_inv_depth
            .iter()
            .flatten()
            .map(|&d| d as f32)
            .collect::<Vec<f32>>(),
    );
    out.add("grid_stride", &[], vec![stride as i64]);
    out.write(path)
}

/// Reads a keyframe file of a sequence of `frame_count` frames, checking shapes and frame ids.
pub fn read_keyframes(path: &Path, frame_count: usize) -> Result<KeyframeGrids, NpzError> {
    let mut f = Npz::open(path)?;
    let ids = f.ints("frame_ids", "")?;
    let inv_depth = f.floats("inv_depth", "")?;
    npz::check_floats(
        path,
        "inv_depth",
        &inv_depth,
        &[Some(ids.len()), None, None],
    )?;
    let stride = f
        .ints("grid_stride", "")?
        .iter()
        .next()
        .copied()
        .unwrap_or(8)
        .clamp(1, 64) as u32;
    let mut frames = Vec::with_capacity(ids.len());
    for &id in ids.iter() {
        match usize::try_from(id).ok().filter(|&i| i < frame_count) {
            Some(i) => frames.push(i),
            None => {
                return Err(NpzError::Read {
                    path: path.into(),
                    key: "frame_ids".into(),
                    reason: format!("keyframe {id} is not one of the {frame_count} frames"),
                });
            }
        }
    }
    Ok(KeyframeGrids {
        frames,
        inv_depth,
        stride,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_depth_refit_recovers_per_keyframe_scales_and_a_shared_image_field() {
        let grid = GridSpec::new(&Intrinsics::default_for(128, 96), 8);
        let (gw, gh) = (grid.width, grid.height);
        assert_eq!((gw, gh), (16, 12));
        let no_field = SharedCorrection::default();
        // The BA's inverse depths = measurement × scale_k × field(p): scales with geometric mean
        // 1, a smooth field with median 1 (a sinusoid across the image, odd about the centre).
        let scales = [0.95, 1.0, 1.0 / 0.95];
        let field = |px: usize| {
            1.0 + 0.08
                * ((px % gw) as f64 / (gw - 1) as f64 * std::f64::consts::PI
                    - std::f64::consts::FRAC_PI_2)
                    .sin()
        };
        let mut states = Vec::new();
        let mut kfs = Vec::new();
        for (k, a) in scales.iter().enumerate() {
            let prior: Vec<f64> = (0..gw * gh)
                .map(|px| 0.2 + 0.01 * ((px * 7 + k) % 13) as f64)
                .collect();
            let inv_depth = prior
                .iter()
                .enumerate()
                .map(|(px, m)| m * a * field(px))
                .collect();
            states.push(KeyframeState {
                cam_from_world: Se3::IDENTITY,
                inv_depth,
                prior,
            });
            kfs.push(Keyframe {
                frame: k,
                human: (0..gw * gh).map(|px| px == 5).collect(),
                measured: f64::NAN,
            });
        }
        let mut scale_only = states.clone();
        refit_depth_measurement(&mut states, &kfs, &grid, &no_field, DepthRefit::Field);
        let worst = states
            .iter()
            .flat_map(|s| {
                s.prior
                    .iter()
                    .zip(&s.inv_depth)
                    .map(|(m, d)| (m / d - 1.0).abs())
            })
            .fold(0.0, f64::max);
        // The 5 × 5 median smooths the field's curvature a little.
        assert!(worst < 0.01, "measurement off the BA depth by {worst}");
        refit_depth_measurement(&mut scale_only, &kfs, &grid, &no_field, DepthRefit::Scale);
        for (st, a) in scale_only.iter().zip(scales) {
            let ratio = median(
                st.inv_depth
                    .iter()
                    .zip(&st.prior)
                    .map(|(d, m)| d / m)
                    .collect(),
            )
            .unwrap();
            assert!(
                (ratio - 1.0).abs() < 0.01,
                "scale {a}: median ratio after the refit {ratio}"
            );
        }
    }
}
