//! The observations of human-aware depth calibration (paper §3.2.2): for every person n in frame
//! t, the pixels S_nt = ρ(V^c_nt) ∩ M_nt where the rasterized camera-frame mesh and the instance
//! mask agree, with the mesh depth z(V) and the prior depth D there, plus what the energies need
//! precomputed: sufficient statistics of E_depth (so the quadratic costs O(1) per evaluation) and
//! the convex hulls that give the extents Δ_x, Δ_y of the unprojected points for any (s, o).
//! Frames are read one at a time, and an observation keeps a bounded sample of its pixels (the
//! sums, hulls and tails are over all of them), so memory grows with the people seen, not with
//! their pixels or the frames' maps.

use rayon::prelude::*;

use crate::body::BodyModel;
use crate::core::raster::Raster;
use crate::core::{BodyTrack, DepthMap, InstanceMask, Intrinsics, Progress};

/// The fraction of S at each end of an axis that a trimmed extent averages over.
const TAIL: f64 = 0.02;

/// The most pixels of S an observation keeps for the terms that need them one by one (Huber,
/// disparity space, residuals): a uniform sample of 512 estimates a person's mean residual to a
/// few per mille of its spread, and 1,000 people-frames give the fit far more than that.
pub const MAX_SAMPLES: usize = 512;

/// The most pixels each tail keeps for disparity space's trimmed extents.
const MAX_TAIL_SAMPLES: usize = 64;

/// One pixel of S.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pixel {
    /// Normalised image coordinates a = ((u − cx)/fx, (v − cy)/fy).
    pub a: [f32; 2],
    /// z(V): rasterized mesh depth, metres.
    pub z_mesh: f32,
    /// D: prior depth.
    pub d: f32,
}

impl Pixel {
    pub fn a(&self, k: usize) -> f64 {
        f64::from(self.a[k])
    }
    pub fn z(&self) -> f64 {
        f64::from(self.z_mesh)
    }
    pub fn d(&self) -> f64 {
        f64::from(self.d)
    }
}

/// One (frame, person) pair with a non-empty S.
#[derive(Clone, Debug)]
pub struct Observation {
    pub frame: usize,
    pub track: u32,
    /// |S|: the pixel count the energies normalise by.
    pub pixels: usize,
    /// A uniform sample of S (all of it up to `MAX_SAMPLES` pixels), each standing for
    /// `pixels / samples.len()` pixels in the sums of per-pixel terms.
    pub samples: Vec<Pixel>,
    /// Δ_x(V, S), Δ_y(V, S): extents of the mesh's own points on S, metres.
    pub mesh_extent: [f64; 2],
    /// Hull vertices of {(a_k d, a_k)} for k = x, y: the extent of a_k (s d + o) over S is the
    /// support function of this hull in direction (s, o) minus that in (−s, −o).
    pub hulls: [Vec<[f64; 2]>; 2],
    /// Σ1, Σd, Σd², Σz, Σzd, Σz² over S.
    pub sums: [f64; 6],
    /// Trimmed extents: for k = x, y, the mean of a_k z(V), a_k d and a_k over the pixels of S
    /// in the highest and in the lowest `tail` fraction of a_k (the image's outermost columns or
    /// rows of the person): [hi_z, hi_d, hi_a, lo_z, lo_d, lo_a].
    pub tails: [[f64; 6]; 2],
    /// The pixels of those tails (a uniform sample of each, at most 64), [k][0] highest and
    /// [k][1] lowest: what a map of D that is not affine (disparity space) averages over.
    pub tail_pixels: [[Vec<Pixel>; 2]; 2],
}

impl Observation {
    pub fn pixels(&self) -> usize {
        self.pixels
    }

    /// How many pixels of S each sample stands for.
    pub fn sample_weight(&self) -> f64 {
        self.pixels as f64 / self.samples.len().max(1) as f64
    }

    /// Trimmed extent of a_k (s d + o) over S, and its derivatives in s and o; the mesh's trimmed
    /// extent is `trimmed_mesh_extent(k)`.
    pub fn trimmed_extent(&self, k: usize, s: f64, o: f64) -> (f64, f64, f64) {
        let [_, hd, ha, _, ld, la] = self.tails[k];
        (s * (hd - ld) + o * (ha - la), hd - ld, ha - la)
    }

    pub fn trimmed_mesh_extent(&self, k: usize) -> f64 {
        self.tails[k][0] - self.tails[k][3]
    }

    /// Extent of a_k (s d + o) over S for k = x, y, with the hull points attaining the max and min.
    pub fn extent(&self, k: usize, s: f64, o: f64) -> (f64, [f64; 2], [f64; 2]) {
        let hull = &self.hulls[k];
        let val = |p: &[f64; 2]| s * p[0] + o * p[1];
        let mut hi = hull[0];
        let mut lo = hull[0];
        for p in hull {
            if val(p) > val(&hi) {
                hi = *p;
            }
            if val(p) < val(&lo) {
                lo = *p;
            }
        }
        (val(&hi) - val(&lo), hi, lo)
    }
}

/// Why observations could not be gathered.
#[derive(Debug, thiserror::Error)]
pub enum ObserveError {
    #[error("frame {frame}: the mask is {found:?} pixels, the depth map {expected:?}")]
    MaskSize {
        frame: usize,
        found: (u32, u32),
        expected: (u32, u32),
    },
    #[error("frame {frame}: the depth map is {found:?} pixels, the camera {expected:?}")]
    DepthSize {
        frame: usize,
        found: (u32, u32),
        expected: (u32, u32),
    },
    #[error("frame {frame}: the depth map has no finite value")]
    AllNanDepth { frame: usize },
    #[error("{depth} depth maps but {masks} masks: one of each per frame is needed")]
    FrameCount { depth: usize, masks: usize },
    #[error(transparent)]
    Read(#[from] crate::io::images::ImageError),
    #[error("cancelled")]
    Cancelled,
}

/// Monotone-chain convex hull (counter-clockwise, no repeated end point).
fn hull(mut pts: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut lower: Vec<[f64; 2]> = Vec::new();
    for &p in &pts {
        while lower.len() >= 2 && cross(lower[lower.len() - 2], lower[lower.len() - 1], p) <= 0.0 {
            lower.pop();
        }
        lower.push(p);
    }
    let mut upper: Vec<[f64; 2]> = Vec::new();
    for &p in pts.iter().rev() {
        while upper.len() >= 2 && cross(upper[upper.len() - 2], upper[upper.len() - 1], p) <= 0.0 {
            upper.pop();
        }
        upper.push(p);
    }
    lower.pop();
    upper.pop();
    lower.extend(upper);
    lower
}

/// Gathers S_nt for every frame and every body track that has parameters in that frame.
/// `excluded` frames (marked bad by the user) give no observations; `edge_reject` is
/// `CalibrateParams::edge_reject`.
#[allow(clippy::too_many_arguments)]
pub fn observe(
    k: &Intrinsics,
    depth: &[DepthMap],
    masks: &[InstanceMask],
    bodies_cam: &[BodyTrack],
    model: &BodyModel,
    excluded: &[usize],
    edge_reject: f64,
    progress: &Progress,
) -> Result<Vec<Observation>, ObserveError> {
    if depth.len() != masks.len() {
        return Err(ObserveError::FrameCount {
            depth: depth.len(),
            masks: masks.len(),
        });
    }
    let frames = Frames {
        count: depth.len(),
        load: &|t| Ok((depth[t].clone(), masks[t].clone())),
    };
    observe_frames(
        k,
        &frames,
        bodies_cam,
        model,
        excluded,
        edge_reject,
        progress,
    )
}

/// The frames `observe_frames` reads: `load(t)` gives frame t's prior depth and instance mask.
pub struct Frames<'a> {
    pub count: usize,
    #[allow(clippy::type_complexity)]
    pub load: &'a (dyn Fn(usize) -> Result<(DepthMap, InstanceMask), ObserveError> + Sync),
}

/// `observe` over frames read one at a time (a few at once, one per worker), so that memory does
/// not grow with the clip's maps.
pub fn observe_frames(
    k: &Intrinsics,
    frames: &Frames<'_>,
    bodies_cam: &[BodyTrack],
    model: &BodyModel,
    excluded: &[usize],
    edge_reject: f64,
    progress: &Progress,
) -> Result<Vec<Observation>, ObserveError> {
    let done = std::sync::atomic::AtomicUsize::new(0);
    let per_frame: Vec<Vec<Observation>> = (0..frames.count)
        .into_par_iter()
        .map(|t| {
            if progress.is_cancelled() {
                return Err(ObserveError::Cancelled);
            }
            let mut out = Vec::new();
            let wanted = !excluded.contains(&t) && bodies_cam.iter().any(|b| b.at(t).is_some());
            if wanted {
                let (d, m) = (frames.load)(t)?;
                check_frame(k, t, &d, &m)?;
                for track in bodies_cam {
                    let Some(p) = track.at(t) else { continue };
                    if let Some(o) = observe_one(k, &d, &m, model, t, track.id, p, edge_reject) {
                        out.push(o);
                    }
                }
            }
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress.step(n as f64 / frames.count.max(1) as f64, "rasterizing bodies");
            Ok(out)
        })
        .collect::<Result<_, _>>()?;
    Ok(per_frame.into_iter().flatten().collect())
}

fn check_frame(
    k: &Intrinsics,
    t: usize,
    d: &DepthMap,
    m: &InstanceMask,
) -> Result<(), ObserveError> {
    if (d.width, d.height) != (k.width, k.height) {
        return Err(ObserveError::DepthSize {
            frame: t,
            found: (d.width, d.height),
            expected: (k.width, k.height),
        });
    }
    if !m.0.same_size(d) {
        return Err(ObserveError::MaskSize {
            frame: t,
            found: (m.0.width, m.0.height),
            expected: (d.width, d.height),
        });
    }
    if !d.data.iter().any(|v| v.is_finite()) {
        return Err(ObserveError::AllNanDepth { frame: t });
    }
    Ok(())
}

/// At most `max` of `idx`, evenly spaced (all of them when there are fewer).
fn spread<T: Copy>(idx: &[T], max: usize) -> Vec<T> {
    if idx.len() <= max {
        return idx.to_vec();
    }
    (0..max).map(|i| idx[i * idx.len() / max]).collect()
}

/// A person's pixels of S_nt: normalised image coordinates, mesh depth, prior depth.
type BodyPixels = (Vec<[f64; 2]>, Vec<f64>, Vec<f64>);

/// S_nt = ρ(V^c_nt) ∩ M_nt: the pixels where the posed mesh, rasterised, and person `id`'s mask
/// agree and the prior depth is finite — their normalised image coordinates, mesh depth and prior
/// depth. `None` when the body falls outside the image.
fn body_pixels(
    k: &Intrinsics,
    depth: &DepthMap,
    mask: &InstanceMask,
    model: &BodyModel,
    p: &crate::core::BodyParams,
    id: u16,
) -> Option<BodyPixels> {
    let posed = model.forward(p, true);
    // Rasterize only the body's box on the image: the cost follows the person, not the frame.
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for v in &posed.vertices {
        if let Some(q) = k.project(*v) {
            (x0, y0, x1, y1) = (x0.min(q.x), y0.min(q.y), x1.max(q.x), y1.max(q.y));
        }
    }
    if posed.vertices.iter().any(|v| v.z <= 0.01) {
        // Partly behind the camera: the projected box is meaningless, use the whole frame.
        (x0, y0, x1, y1) = (0.0, 0.0, k.width as f64, k.height as f64);
    }
    let bx0 = (x0.floor().max(0.0) as u32).min(k.width);
    let by0 = (y0.floor().max(0.0) as u32).min(k.height);
    let bx1 = ((x1.ceil() + 1.0).max(0.0) as u32).min(k.width);
    let by1 = ((y1.ceil() + 1.0).max(0.0) as u32).min(k.height);
    if bx1 <= bx0 || by1 <= by0 {
        return None;
    }
    let crop = Intrinsics {
        width: bx1 - bx0,
        height: by1 - by0,
        cx: k.cx - bx0 as f64,
        cy: k.cy - by0 as f64,
        ..*k
    };
    let mut r = Raster::new(crop);
    r.near_m = 0.01;
    r.cull_positive_area = Some(crate::body::BACK_FACE_POSITIVE);
    r.draw(&posed.vertices, &model.faces, 0);
    let (mut a, mut z_mesh, mut d) = (Vec::new(), Vec::new(), Vec::new());
    for (ci, f) in r.fragments.data.iter().enumerate() {
        if f.object != 0 {
            continue;
        }
        let (u, v) = (
            (ci % crop.width as usize) as u32 + bx0,
            (ci / crop.width as usize) as u32 + by0,
        );
        let i = (v * k.width + u) as usize;
        if mask.0.data[i] != id || !depth.data[i].is_finite() {
            continue;
        }
        a.push([(u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy]);
        z_mesh.push(f.depth as f64);
        d.push(depth.data[i] as f64);
    }
    Some((a, z_mesh, d))
}

/// Pixels of S whose prior depth jumps away from the person's median by more than `edge_reject`
/// of it (the mask or the mesh spilling onto the background at a depth edge) are not the person's
/// surface: dropped from all three lists.
fn reject_depth_edges(
    a: &mut Vec<[f64; 2]>,
    z_mesh: &mut Vec<f64>,
    d: &mut Vec<f64>,
    edge_reject: f64,
) {
    if d.is_empty() {
        return;
    }
    let mut sorted = d.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let keep: Vec<bool> = d
        .iter()
        .map(|v| (v - median).abs() <= edge_reject * median)
        .collect();
    let filter = |v: &mut Vec<f64>| {
        let mut i = 0;
        v.retain(|_| {
            i += 1;
            keep[i - 1]
        });
    };
    filter(z_mesh);
    filter(d);
    let mut i = 0;
    a.retain(|_| {
        i += 1;
        keep[i - 1]
    });
}

#[allow(clippy::too_many_arguments)]
fn observe_one(
    k: &Intrinsics,
    depth: &DepthMap,
    mask: &InstanceMask,
    model: &BodyModel,
    frame: usize,
    track: u32,
    p: &crate::core::BodyParams,
    edge_reject: f64,
) -> Option<Observation> {
    let id = track as u16 + 1;
    if !mask.0.data.contains(&id) {
        return None;
    }
    let (mut a, mut z_mesh, mut d) = body_pixels(k, depth, mask, model, p, id)?;
    if edge_reject > 0.0 {
        reject_depth_edges(&mut a, &mut z_mesh, &mut d, edge_reject);
    }
    if z_mesh.len() < 3 {
        return None;
    }
    Some(summarise(frame, track, &a, &z_mesh, &d))
}

/// What the energies need of one (frame, person): the body's extent, the hulls that give the
/// prior's extent under any map, the moment sums of E_depth, the tails of the trimmed extent, and
/// a spread-out sample of the pixels (normalised image coordinates `a`, the mesh's depth `z_mesh`
/// and the prior's `d` of each).
fn summarise(frame: usize, track: u32, a: &[[f64; 2]], z_mesh: &[f64], d: &[f64]) -> Observation {
    let mut mesh_extent = [0.0; 2];
    let mut hulls = [Vec::new(), Vec::new()];
    for kk in 0..2 {
        let coord: Vec<f64> = a.iter().zip(z_mesh).map(|(a, z)| a[kk] * z).collect();
        let (lo, hi) = coord
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), c| (l.min(*c), h.max(*c)));
        mesh_extent[kk] = hi - lo;
        hulls[kk] = hull(a.iter().zip(d).map(|(a, d)| [a[kk] * d, a[kk]]).collect());
    }
    let pixel = |i: usize| Pixel {
        a: [a[i][0] as f32, a[i][1] as f32],
        z_mesh: z_mesh[i] as f32,
        d: d[i] as f32,
    };
    let mut tails = [[0.0; 6]; 2];
    let mut tail_pixels: [[Vec<Pixel>; 2]; 2] = Default::default();
    for (kk, t) in tails.iter_mut().enumerate() {
        let mut order: Vec<usize> = (0..a.len()).collect();
        order.sort_by(|&i, &j| a[i][kk].total_cmp(&a[j][kk]));
        let m = ((order.len() as f64 * TAIL).ceil() as usize).clamp(1, order.len());
        let mean = |idx: &[usize]| {
            let n = idx.len() as f64;
            let f = |g: &dyn Fn(usize) -> f64| idx.iter().map(|&i| g(i)).sum::<f64>() / n;
            [
                f(&|i| a[i][kk] * z_mesh[i]),
                f(&|i| a[i][kk] * d[i]),
                f(&|i| a[i][kk]),
            ]
        };
        let (lo, hi) = (mean(&order[..m]), mean(&order[order.len() - m..]));
        *t = [hi[0], hi[1], hi[2], lo[0], lo[1], lo[2]];
        tail_pixels[kk] = [&order[order.len() - m..], &order[..m]].map(|tail| {
            spread(tail, MAX_TAIL_SAMPLES)
                .into_iter()
                .map(pixel)
                .collect()
        });
    }
    let mut sums = [0.0; 6];
    for (z, dd) in z_mesh.iter().zip(d) {
        sums[0] += 1.0;
        sums[1] += dd;
        sums[2] += dd * dd;
        sums[3] += z;
        sums[4] += z * dd;
        sums[5] += z * z;
    }
    let all: Vec<usize> = (0..z_mesh.len()).collect();
    Observation {
        frame,
        track,
        pixels: z_mesh.len(),
        samples: spread(&all, MAX_SAMPLES).into_iter().map(pixel).collect(),
        mesh_extent,
        hulls,
        sums,
        tails,
        tail_pixels,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_support_gives_the_extent_of_any_affine_map() {
        let pts: Vec<[f64; 2]> = (0..200)
            .map(|i| {
                let t = i as f64 * 0.37;
                [t.sin() * (1.0 + 0.3 * t.cos()), (t * 1.3).cos()]
            })
            .collect();
        let h = hull(pts.clone());
        assert!(h.len() < pts.len());
        let obs = Observation {
            frame: 0,
            track: 0,
            pixels: 0,
            samples: vec![],
            mesh_extent: [0.0; 2],
            hulls: [h.clone(), h],
            sums: [0.0; 6],
            tails: [[0.0; 6]; 2],
            tail_pixels: Default::default(),
        };
        for (s, o) in [(1.0, 0.0), (0.7, -0.4), (1.3, 2.0)] {
            let vals: Vec<f64> = pts.iter().map(|p| s * p[0] + o * p[1]).collect();
            let brute = vals.iter().cloned().fold(f64::MIN, f64::max)
                - vals.iter().cloned().fold(f64::MAX, f64::min);
            assert!((obs.extent(0, s, o).0 - brute).abs() < 1e-12);
        }
    }
}
