//! Dense scene point clouds: per-frame points P_t = G_t ∘ Π⁻¹(p, D_t(p)) lifted from a depth map
//! into the world with the frame's `world_from_cam` G_t (the paper's P^wm_t, §3.2.3), human
//! pixels left out (they move, the scene does not), and a fused cloud from many frames averaged
//! per voxel so that the density does not grow with the number of frames. The scene stage
//! (`consistent_cloud`) lifts the keyframes' depth, brought to the SLAM's scale, and keeps only
//! points that a neighbouring keyframe sees at the same depth (multi-view consistency), as the
//! paper filters its clouds; people's points are kept apart with their human flag.

pub mod floor;
pub mod support;

use std::collections::HashMap;

use glam::{DVec2, DVec3, Vec3};

use crate::core::{DepthMap, InstanceMask, Intrinsics, RgbImage, Se3};

/// A coloured point cloud in the world frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    pub points_in_world: Vec<Vec3>,
    pub rgb: Vec<[u8; 3]>,
    /// Per point, the fraction of the neighbouring keyframes that see it at the same depth (the
    /// scene stage's multi-view consistency); empty where not measured (`fuse`, people).
    pub confidence: Vec<f32>,
}

impl PointCloud {
    pub fn len(&self) -> usize {
        self.points_in_world.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points_in_world.is_empty()
    }

    /// At most `max` points, an even (deterministic) subsample of the cloud.
    pub fn thinned(mut self, max: usize) -> Self {
        let n = self.len();
        if n <= max {
            return self;
        }
        let keep: Vec<usize> = (0..max).map(|i| i * n / max).collect();
        self.points_in_world = keep.iter().map(|&i| self.points_in_world[i]).collect();
        self.rgb = keep.iter().map(|&i| self.rgb[i]).collect();
        if !self.confidence.is_empty() {
            self.confidence = keep
                .iter()
                .map(|&i| self.confidence.get(i).copied().unwrap_or(0.0))
                .collect();
        }
        self
    }
}

/// One frame to lift into the cloud.
pub struct FrameView<'a> {
    pub depth: &'a DepthMap,
    pub rgb: &'a RgbImage,
    /// Pixels of people (any non-zero id) are skipped.
    pub people: Option<&'a InstanceMask>,
    pub world_from_cam: Se3,
}

/// How densely frames are sampled and fused.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FuseParams {
    /// Every `pixel_stride`-th pixel in x and y.
    pub pixel_stride: u32,
    /// Edge of the averaging voxel in metres; 0 keeps every lifted point.
    pub voxel_m: f64,
    /// Depths beyond this are dropped (far, unreliable geometry).
    pub max_depth_m: f64,
}

impl Default for FuseParams {
    fn default() -> Self {
        Self {
            pixel_stride: 2,
            voxel_m: 0.02,
            max_depth_m: 30.0,
        }
    }
}

/// Lifts the frames' static pixels into the world and averages them per voxel. Frames whose size
/// differs from `intrinsics` are the caller's error; their pixels outside the depth map are skipped.
pub fn fuse<'a>(
    intrinsics: &Intrinsics,
    frames: impl IntoIterator<Item = FrameView<'a>>,
    params: &FuseParams,
) -> PointCloud {
    let stride = params.pixel_stride.max(1) as usize;
    let (mut points, mut colours) = (Vec::new(), Vec::new());
    for f in frames {
        for y in (0..f.depth.height).step_by(stride) {
            for x in (0..f.depth.width).step_by(stride) {
                let Some(&d) = f.depth.get(x, y) else {
                    continue;
                };
                if !(d.is_finite() && d > 0.0 && (d as f64) <= params.max_depth_m) {
                    continue;
                }
                if f.people
                    .and_then(|m| m.0.get(x, y))
                    .is_some_and(|&id| id != 0)
                {
                    continue;
                }
                colours.push(f.rgb.get(x, y).copied().unwrap_or([128; 3]));
                points.push(f.world_from_cam.transform_point(
                    intrinsics.unproject(DVec2::new(x as f64, y as f64), d as f64),
                ));
            }
        }
    }
    voxel_average(&points, &colours, None, params.voxel_m)
}

/// `[scene]` parameters.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneParams {
    /// Every Nth pixel in x and y of each keyframe.
    pub pixel_stride: u32,
    /// Edge of the averaging voxel of the fused cloud, metres.
    pub voxel_m: f64,
    /// A point is kept when a neighbouring keyframe's depth agrees within this fraction; its
    /// confidence is the fraction of the neighbours seeing it that agree.
    pub consistency: f64,
    /// Keyframes on each side checked for consistency.
    pub neighbours: usize,
    pub max_depth_m: f64,
}

impl Default for SceneParams {
    fn default() -> Self {
        Self {
            pixel_stride: 2,
            voxel_m: 0.02,
            consistency: 0.03,
            neighbours: 2,
            max_depth_m: 30.0,
        }
    }
}

impl SceneParams {
    pub fn validate(&self) -> Result<(), String> {
        if self.pixel_stride == 0 || self.pixel_stride > 64 {
            return Err(format!(
                "scene.pixel_stride = {} must be within 1..=64",
                self.pixel_stride
            ));
        }
        for (v, k) in [
            (self.voxel_m, "voxel_m"),
            (self.consistency, "consistency"),
            (self.max_depth_m, "max_depth_m"),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("scene.{k} = {v} must be 0 or a positive number"));
            }
        }
        if self.neighbours == 0 {
            return Err("scene.neighbours must be at least 1".into());
        }
        Ok(())
    }
}

/// Points averaged per voxel as they come (their colours and, when kept, confidences), in
/// first-seen order: memory follows the scene's extent, not the number of frames lifted into it.
pub struct VoxelGrid {
    voxel_m: f64,
    voxels: HashMap<[i64; 3], (DVec3, [u32; 3], f64, u32)>,
    order: Vec<[i64; 3]>,
    with_confidence: bool,
    /// `voxel_m` ≤ 0 keeps every point as it is.
    raw: PointCloud,
}

impl VoxelGrid {
    pub fn new(voxel_m: f64, with_confidence: bool) -> Self {
        Self {
            voxel_m,
            voxels: HashMap::new(),
            order: Vec::new(),
            with_confidence,
            raw: PointCloud::default(),
        }
    }

    pub fn add(&mut self, p: DVec3, c: [u8; 3], confidence: f32) {
        if self.voxel_m <= 0.0 {
            self.raw.points_in_world.push(p.as_vec3());
            self.raw.rgb.push(c);
            if self.with_confidence {
                self.raw.confidence.push(confidence);
            }
            return;
        }
        let q = (p / self.voxel_m).floor();
        let key = [q.x as i64, q.y as i64, q.z as i64];
        let order = &mut self.order;
        let e = self.voxels.entry(key).or_insert_with(|| {
            order.push(key);
            (DVec3::ZERO, [0; 3], 0.0, 0)
        });
        e.0 += p;
        for (sum, v) in e.1.iter_mut().zip(c) {
            *sum += v as u32;
        }
        e.2 += f64::from(confidence);
        e.3 += 1;
    }

    pub fn finish(self) -> PointCloud {
        if self.voxel_m <= 0.0 {
            return self.raw;
        }
        let mut cloud = PointCloud {
            points_in_world: Vec::with_capacity(self.order.len()),
            rgb: Vec::with_capacity(self.order.len()),
            confidence: Vec::new(),
        };
        for key in self.order {
            if let Some((sum, rgb, w, n)) = self.voxels.get(&key) {
                cloud.points_in_world.push((*sum / *n as f64).as_vec3());
                cloud.rgb.push(rgb.map(|c| ((c + n / 2) / n) as u8));
                if self.with_confidence {
                    cloud.confidence.push((*w / f64::from(*n)) as f32);
                }
            }
        }
        cloud
    }
}

/// Averages points (their colours and, when given, confidences) per voxel (edge `voxel_m`; 0
/// keeps them all), in first-seen order.
pub fn voxel_average(
    points: &[DVec3],
    rgb: &[[u8; 3]],
    confidence: Option<&[f32]>,
    voxel_m: f64,
) -> PointCloud {
    let mut grid = VoxelGrid::new(voxel_m, confidence.is_some());
    for (i, (p, c)) in points.iter().zip(rgb).enumerate() {
        grid.add(
            *p,
            *c,
            confidence.and_then(|w| w.get(i)).copied().unwrap_or(0.0),
        );
    }
    grid.finish()
}

/// What `consistent_cloud` made.
#[derive(Clone, Debug, Default)]
pub struct SceneCloud {
    /// Static points that passed the consistency check, voxel-averaged.
    pub static_points: PointCloud,
    /// People's points (not checked: they move), voxel-averaged per keyframe.
    pub human_points: PointCloud,
    /// Static samples lifted, and of those kept.
    pub lifted: usize,
    pub kept: usize,
}

/// The multi-view consistent cloud of the keyframes `views` (in time order).
pub fn consistent_cloud(
    k: &Intrinsics,
    views: &[FrameView<'_>],
    params: &SceneParams,
) -> SceneCloud {
    use rayon::prelude::*;
    let mut acc = CloudAccumulator::new(params);
    let lifted: Vec<Lifted> = (0..views.len())
        .into_par_iter()
        .map(|i| lift_checked(k, views, i, params))
        .collect();
    for l in lifted {
        acc.add(l);
    }
    acc.finish()
}

/// A keyframe for `consistent_cloud_with`, owned by the window that holds it.
pub struct OwnedView {
    pub depth: DepthMap,
    pub rgb: RgbImage,
    pub people: Option<InstanceMask>,
    pub world_from_cam: Se3,
}

impl OwnedView {
    pub fn view(&self) -> FrameView<'_> {
        FrameView {
            depth: &self.depth,
            rgb: &self.rgb,
            people: self.people.as_ref(),
            world_from_cam: self.world_from_cam,
        }
    }
}

/// Keyframes lifted at once by `consistent_cloud_with` (in parallel; their neighbours are held too).
const CLOUD_CHUNK: usize = 8;

/// `consistent_cloud` over `count` keyframes read by `load` as they are needed: only a chunk and
/// its neighbours are held, and the static points go into the voxel grid as they are checked, so
/// memory does not grow with the clip. The cloud is the same as `consistent_cloud`'s, point for
/// point. `progress(done)` is told after each chunk.
pub fn consistent_cloud_with<E: Send>(
    k: &Intrinsics,
    count: usize,
    load: &(dyn Fn(usize) -> Result<OwnedView, E> + Sync),
    params: &SceneParams,
    progress: &mut dyn FnMut(usize) -> Result<(), E>,
) -> Result<SceneCloud, E> {
    use rayon::prelude::*;
    let n = params.neighbours;
    let mut window: std::collections::BTreeMap<usize, OwnedView> = Default::default();
    let mut acc = CloudAccumulator::new(params);
    for start in (0..count).step_by(CLOUD_CHUNK) {
        let end = (start + CLOUD_CHUNK).min(count);
        let need = start.saturating_sub(n)..(end + n).min(count);
        window.retain(|j, _| need.contains(j));
        let missing: Vec<usize> = need.clone().filter(|j| !window.contains_key(j)).collect();
        let loaded: Vec<(usize, OwnedView)> = missing
            .into_par_iter()
            .map(|j| load(j).map(|v| (j, v)))
            .collect::<Result<_, _>>()?;
        window.extend(loaded);
        let views: Vec<FrameView<'_>> = window.values().map(OwnedView::view).collect();
        let lifted: Vec<Lifted> = (start..end)
            .into_par_iter()
            .map(|i| lift_checked(k, &views, i - need.start, params))
            .collect();
        for l in lifted {
            acc.add(l);
        }
        progress(end)?;
    }
    Ok(acc.finish())
}

/// One keyframe's lift: kept static points, colours and confidences, people's points and colours,
/// static samples.
type Lifted = (
    Vec<DVec3>,
    Vec<[u8; 3]>,
    Vec<f32>,
    Vec<DVec3>,
    Vec<[u8; 3]>,
    usize,
);

/// Keyframe `i` of `views` lifted and checked against its `params.neighbours` on either side.
fn lift_checked(k: &Intrinsics, views: &[FrameView<'_>], i: usize, params: &SceneParams) -> Lifted {
    let stride = params.pixel_stride.max(1) as usize;
    let v = &views[i];
    let lo = i.saturating_sub(params.neighbours);
    let hi = (i + params.neighbours + 1).min(views.len());
    let others: Vec<(Se3, &FrameView<'_>)> = (lo..hi)
        .filter(|&j| j != i)
        .map(|j| (views[j].world_from_cam.inverse(), &views[j]))
        .collect();
    let (mut sp, mut sc, mut sw, mut hp, mut hc, mut lifted) = (
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        0,
    );
    for y in (0..v.depth.height).step_by(stride) {
        for x in (0..v.depth.width).step_by(stride) {
            let Some(&d) = v.depth.get(x, y) else {
                continue;
            };
            if !(d.is_finite() && d > 0.0 && (d as f64) <= params.max_depth_m) {
                continue;
            }
            let c = v.rgb.get(x, y).copied().unwrap_or([128; 3]);
            let pw = v
                .world_from_cam
                .transform_point(k.unproject(DVec2::new(x as f64, y as f64), d as f64));
            if v.people
                .and_then(|m| m.0.get(x, y))
                .is_some_and(|&id| id != 0)
            {
                hp.push(pw);
                hc.push(c);
                continue;
            }
            lifted += 1;
            // Of the neighbours that see the point on their static background, how many
            // measure the same depth.
            let (mut seen, mut same) = (0u32, 0u32);
            for (cam_from_world, o) in &others {
                let pc = cam_from_world.transform_point(pw);
                let Some(q) = k.project(pc) else { continue };
                let (u, w) = (q.x.round(), q.y.round());
                if u < 0.0
                    || w < 0.0
                    || o.people
                        .and_then(|m| m.0.get(u as u32, w as u32))
                        .is_some_and(|&id| id != 0)
                {
                    continue;
                }
                let Some(&dj) = o
                    .depth
                    .get(u as u32, w as u32)
                    .filter(|d| d.is_finite() && **d > 0.0)
                else {
                    continue;
                };
                seen += 1;
                if ((pc.z - f64::from(dj)).abs() / f64::from(dj)) < params.consistency {
                    same += 1;
                }
            }
            if same > 0 {
                sp.push(pw);
                sc.push(c);
                sw.push(same as f32 / seen as f32);
            }
        }
    }
    (sp, sc, sw, hp, hc, lifted)
}

/// The cloud as keyframes are added in time order.
struct CloudAccumulator {
    statics: VoxelGrid,
    humans: PointCloud,
    voxel_m: f64,
    lifted: usize,
    kept: usize,
}

impl CloudAccumulator {
    fn new(params: &SceneParams) -> Self {
        Self {
            statics: VoxelGrid::new(params.voxel_m, true),
            humans: PointCloud::default(),
            voxel_m: params.voxel_m,
            lifted: 0,
            kept: 0,
        }
    }

    fn add(&mut self, (sp, sc, sw, hp, hc, lifted): Lifted) {
        self.kept += sp.len();
        self.lifted += lifted;
        for ((p, c), w) in sp.into_iter().zip(sc).zip(sw) {
            self.statics.add(p, c, w);
        }
        // People move: averaging them across keyframes would smear them, so per keyframe.
        let h = voxel_average(&hp, &hc, None, self.voxel_m);
        self.humans.points_in_world.extend(h.points_in_world);
        self.humans.rgb.extend(h.rgb);
    }

    fn finish(self) -> SceneCloud {
        SceneCloud {
            static_points: self.statics.finish(),
            human_points: self.humans,
            lifted: self.lifted,
            kept: self.kept,
        }
    }
}

/// Brings a keyframe's calibrated depth D^m to the bundle adjustment's depths, "upsampling the BA
/// depths guided by D^m": on the BA grid (one cell per `stride` pixels, centred) the ratio
/// BA depth / D^m is taken at static cells, smoothed by a 5 × 5 median (cells without a ratio
/// take their neighbours', or the frame's median), and interpolated bilinearly to every pixel,
/// so the low frequencies come from the BA and the detail from D^m. `ba_depth(gx, gy)` gives the
/// BA depth (metres, ≤ 0 where unknown); `is_static(x, y)` whether a pixel is background.
/// Returns the frame's median ratio (for the stage's summary); a frame without any static ratio
/// is left as it is (ratio 1).
pub fn rescale_to_ba(
    depth: &mut DepthMap,
    stride: u32,
    grid: (usize, usize),
    ba_depth: impl Fn(usize, usize) -> f64,
    is_static: impl Fn(u32, u32) -> bool,
) -> f64 {
    let (gw, gh) = grid;
    let mut raw = vec![f64::NAN; gw * gh];
    for gy in 0..gh {
        for gx in 0..gw {
            let (x, y) = (
                gx as u32 * stride + stride / 2,
                gy as u32 * stride + stride / 2,
            );
            let d = ba_depth(gx, gy);
            if let Some(&dm) = depth.get(x, y)
                && is_static(x, y)
                && dm.is_finite()
                && dm > 0.0
                && d > 0.0
            {
                raw[gy * gw + gx] = d / f64::from(dm);
            }
        }
    }
    let mut all: Vec<f64> = raw.iter().copied().filter(|r| r.is_finite()).collect();
    if all.is_empty() {
        return 1.0;
    }
    let mid = all.len() / 2;
    let median = *all.select_nth_unstable_by(mid, f64::total_cmp).1;
    let mut field = vec![median; gw * gh];
    let mut window = Vec::with_capacity(25);
    for gy in 0..gh {
        for gx in 0..gw {
            window.clear();
            for y in gy.saturating_sub(2)..(gy + 3).min(gh) {
                for x in gx.saturating_sub(2)..(gx + 3).min(gw) {
                    let r = raw[y * gw + x];
                    if r.is_finite() {
                        window.push(r);
                    }
                }
            }
            if window.len() >= 3 {
                let m = window.len() / 2;
                field[gy * gw + gx] = *window.select_nth_unstable_by(m, f64::total_cmp).1;
            }
        }
    }
    let at = |gx: usize, gy: usize| field[gy.min(gh - 1) * gw + gx.min(gw - 1)];
    for y in 0..depth.height {
        let fy = ((f64::from(y) + 0.5) / f64::from(stride) - 0.5).clamp(0.0, (gh - 1) as f64);
        let (y0, ty) = (fy.floor() as usize, fy.fract());
        for x in 0..depth.width {
            let fx = ((f64::from(x) + 0.5) / f64::from(stride) - 0.5).clamp(0.0, (gw - 1) as f64);
            let (x0, tx) = (fx.floor() as usize, fx.fract());
            let r = (at(x0, y0) * (1.0 - tx) + at(x0 + 1, y0) * tx) * (1.0 - ty)
                + (at(x0, y0 + 1) * (1.0 - tx) + at(x0 + 1, y0 + 1) * tx) * ty;
            if let Some(v) = depth.data.get_mut((y * depth.width + x) as usize) {
                *v *= r as f32;
            }
        }
    }
    median
}

#[cfg(test)]
mod tests;
