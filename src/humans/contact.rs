//! Scene constraints for the `optimize` refinement (paper §3.3.2's goal, "humans compatible with the
//! scene", without the paper's learned denoiser and without assuming a ground plane): the static
//! part of the reconstructed cloud is indexed in columns along the people's up direction, so that
//! for any body point the supporting surface under it (floor, stair, table top) is the robust
//! height of the static points in its column. A foot in contact should rest on that surface; no
//! body vertex should sink below it. The same query gives the penetration numbers the refine stage
//! reports (`penetration_mm`), and `eval` measures penetration against the true floor.

use glam::DVec3;

use crate::body::BodyModel;
use crate::core::BodyTrack;

/// Left and right foot chains (ankle, foot) of the 24 SMPL joints.
pub const FEET: [[usize; 2]; 2] = [[7, 10], [8, 11]];

/// Static scene points in columns along `up`: a dense grid over the plane across `up`, each cell
/// holding the sorted heights (`up · p`) of its points (one flat array, offsets per cell).
pub struct Support {
    up: DVec3,
    e1: DVec3,
    e2: DVec3,
    cell_m: f64,
    origin: (f64, f64),
    dims: (usize, usize),
    offsets: Vec<u32>,
    heights: Vec<f64>,
}

/// How a support query is made: the column radius and the height window around the query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SupportQuery {
    pub radius_m: f64,
    /// How far below the point a surface is still looked for (a floating foot).
    pub below_m: f64,
    /// How far above the point (a sunk foot: the surface is above it).
    pub above_m: f64,
    /// Spread (median absolute deviation) of the heights beyond which the column is not one
    /// surface (a wall, a chair's side): no support.
    pub max_spread_m: f64,
    pub min_points: usize,
}

impl Default for SupportQuery {
    fn default() -> Self {
        Self {
            radius_m: 0.1,
            below_m: 0.5,
            above_m: 0.3,
            max_spread_m: 0.04,
            min_points: 6,
        }
    }
}

/// Cells per side at most: a cloud wider than this many cells gets coarser cells.
const MAX_CELLS_PER_SIDE: f64 = 2048.0;

impl Support {
    /// Indexes `static_points` (world frame) in columns of `cell_m` along `up` (unit).
    pub fn new(static_points: impl IntoIterator<Item = DVec3>, up: DVec3, cell_m: f64) -> Self {
        let up = up.try_normalize().unwrap_or(DVec3::NEG_Y);
        let e1 = up.any_orthonormal_vector();
        let e2 = up.cross(e1);
        let pts: Vec<(f64, f64, f64)> = static_points
            .into_iter()
            .filter(|p| p.is_finite())
            .map(|p| (e1.dot(p), e2.dot(p), up.dot(p)))
            .collect();
        let (mut lo, mut hi) = (
            (f64::INFINITY, f64::INFINITY),
            (f64::NEG_INFINITY, f64::NEG_INFINITY),
        );
        for &(a, b, _) in &pts {
            lo = (lo.0.min(a), lo.1.min(b));
            hi = (hi.0.max(a), hi.1.max(b));
        }
        let extent = (hi.0 - lo.0).max(hi.1 - lo.1).max(0.0);
        let cell_m = cell_m.max(extent / MAX_CELLS_PER_SIDE).max(1e-3);
        let dims = if pts.is_empty() {
            (0, 0)
        } else {
            (
                (((hi.0 - lo.0) / cell_m) as usize) + 1,
                (((hi.1 - lo.1) / cell_m) as usize) + 1,
            )
        };
        let cell_of = |a: f64, b: f64| {
            (((b - lo.1) / cell_m) as usize) * dims.0 + ((a - lo.0) / cell_m) as usize
        };
        let mut counts = vec![0u32; dims.0 * dims.1 + 1];
        for &(a, b, _) in &pts {
            counts[cell_of(a, b) + 1] += 1;
        }
        for i in 1..counts.len() {
            counts[i] += counts[i - 1];
        }
        let offsets = counts;
        let mut fill = offsets.clone();
        let mut heights = vec![0.0; pts.len()];
        for &(a, b, h) in &pts {
            let c = cell_of(a, b);
            heights[fill[c] as usize] = h;
            fill[c] += 1;
        }
        for c in 0..dims.0 * dims.1 {
            heights[offsets[c] as usize..offsets[c + 1] as usize].sort_by(f64::total_cmp);
        }
        Self {
            up,
            e1,
            e2,
            cell_m,
            origin: lo,
            dims,
            offsets,
            heights,
        }
    }

    pub fn up(&self) -> DVec3 {
        self.up
    }

    pub fn is_empty(&self) -> bool {
        self.heights.is_empty()
    }

    /// The height (along `up`) of the surface under or around `p`, if the column holds one surface.
    pub fn height_at(&self, p: DVec3, q: &SupportQuery) -> Option<f64> {
        if self.is_empty() {
            return None;
        }
        let h = self.up.dot(p);
        let (a, b) = (
            (self.e1.dot(p) - self.origin.0) / self.cell_m,
            (self.e2.dot(p) - self.origin.1) / self.cell_m,
        );
        let r = q.radius_m / self.cell_m;
        let span = |centre: f64, n: usize| {
            (
                (centre - r).floor().max(0.0) as usize,
                ((centre + r).floor() as i64 + 1).clamp(0, n as i64) as usize,
            )
        };
        let ((x0, x1), (y0, y1)) = (span(a, self.dims.0), span(b, self.dims.1));
        let mut found = Vec::new();
        for y in y0..y1 {
            for x in x0..x1 {
                // Cells whose centre lies within the radius (plus half a cell's diagonal).
                if (x as f64 + 0.5 - a).hypot(y as f64 + 0.5 - b) > r + 0.71 {
                    continue;
                }
                let c = y * self.dims.0 + x;
                let col = &self.heights[self.offsets[c] as usize..self.offsets[c + 1] as usize];
                let lo = col.partition_point(|&v| v < h - q.below_m);
                let hi = col.partition_point(|&v| v <= h + q.above_m);
                found.extend_from_slice(&col[lo..hi]);
            }
        }
        if found.len() < q.min_points {
            return None;
        }
        let mid = found.len() / 2;
        let median = *found.select_nth_unstable_by(mid, f64::total_cmp).1;
        for x in found.iter_mut() {
            *x = (*x - median).abs();
        }
        let spread = *found.select_nth_unstable_by(mid, f64::total_cmp).1;
        (spread <= q.max_spread_m).then_some(median)
    }
}

/// The people's up direction in the world: the mean direction from the pelvis to the neck over
/// every frame of every track. The torso is upright in standing, walking and sitting people alike,
/// and it is what a per-frame body estimate gets best: the legs' rotation errors add up along the
/// chain to the ankles (measured on pan seeds 1 and 3: the ankles-to-neck mean was 7.6° and 5.2°
/// from the true up, the pelvis-to-neck one 3.1° and 1.3°).
pub fn up_from_bodies(model: &BodyModel, tracks: &[BodyTrack]) -> Option<DVec3> {
    let mut sum = DVec3::ZERO;
    for t in tracks {
        for p in &t.params {
            let j = model.joints(p);
            if j.len() > 12 {
                sum += (j[12] - j[0]).normalize_or_zero();
            }
        }
    }
    sum.try_normalize()
}

/// Vertices of each foot (dominant skinning joint in that foot's chain), left then right.
pub fn foot_vertices(model: &BodyModel) -> [Vec<usize>; 2] {
    let mut out = [Vec::new(), Vec::new()];
    for (v, w) in model.skin.iter().enumerate() {
        let Some(&(j, _)) = w.iter().max_by(|a, b| a.1.total_cmp(&b.1)) else {
            continue;
        };
        for (side, chain) in FEET.iter().enumerate() {
            if chain.contains(&usize::from(j)) {
                out[side].push(v);
            }
        }
    }
    out
}

/// Vertices within this height of a body's lowest vertex are the ones tested for penetration: a
/// body stands on what is under its lowest parts; a hand over a table top is not "in" the table.
pub const LOW_BAND_M: f64 = 0.25;

/// How far the deepest of `vertices` (every `stride`-th, within [`LOW_BAND_M`] of the lowest)
/// lies below the surface under it, metres (0 when none does).
pub fn penetration(support: &Support, vertices: &[DVec3], stride: usize, q: &SupportQuery) -> f64 {
    let up = support.up();
    let lowest = vertices
        .iter()
        .map(|v| up.dot(*v))
        .fold(f64::INFINITY, f64::min);
    vertices
        .iter()
        .step_by(stride.max(1))
        .filter(|v| up.dot(**v) <= lowest + LOW_BAND_M)
        .filter_map(|v| support.height_at(*v, q).map(|h| h - up.dot(*v)))
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A floor at height 0 and a 0.4 m step, sampled every 2 cm, with a wall at x = 2.
    fn room() -> Support {
        let mut pts = Vec::new();
        for i in -100..100 {
            for k in -100..100 {
                let (x, z) = (i as f64 * 0.02, k as f64 * 0.02);
                pts.push(DVec3::new(x, if x > 1.0 { 0.4 } else { 0.0 }, z));
            }
        }
        for i in 0..100 {
            for k in -100..100 {
                pts.push(DVec3::new(2.0, i as f64 * 0.02, k as f64 * 0.02));
            }
        }
        Support::new(pts, DVec3::Y, 0.05)
    }

    #[test]
    fn the_surface_under_a_point_is_found_above_and_below_and_walls_give_none() {
        let s = room();
        let q = SupportQuery::default();
        // Floating 0.3 m above the floor, sunk 0.1 m into the step.
        assert!(s.height_at(DVec3::new(0.0, 0.3, 0.0), &q).unwrap().abs() < 0.011);
        assert!((s.height_at(DVec3::new(1.5, 0.3, 0.5), &q).unwrap() - 0.4).abs() < 0.011);
        assert!(
            s.height_at(DVec3::new(1.98, 1.2, 0.0), &q).is_none(),
            "a wall is no support"
        );
        assert!(
            s.height_at(DVec3::new(5.0, 0.0, 0.0), &q).is_none(),
            "no points, no support"
        );
        let pen = penetration(
            &s,
            &[DVec3::new(0.0, -0.07, 0.0), DVec3::new(0.0, 0.2, 0.0)],
            1,
            &q,
        );
        assert!((pen - 0.07).abs() < 0.011, "{pen}");
        // A point sunk 0.1 m into the step but 0.37 m above the body's lowest point does not count;
        // one in the low band does.
        let high = penetration(
            &s,
            &[DVec3::new(0.0, -0.07, 0.0), DVec3::new(1.5, 0.3, 0.0)],
            1,
            &q,
        );
        assert!((high - 0.07).abs() < 0.011, "{high}");
        let low = penetration(
            &s,
            &[DVec3::new(0.0, -0.07, 0.0), DVec3::new(1.5, 0.15, 0.0)],
            1,
            &q,
        );
        assert!((low - 0.25).abs() < 0.011, "{low}");
    }
}
