//! A CPU triangle rasterizer: z-buffered, perspective-correct, multi-threaded. It renders the
//! synthetic scenes, and it is the paper's ρ(V) (the rendered body mask) and z(V) (the rendered
//! body depth) in human-aware depth calibration (§3.2.2), so it lives here, below every stage.
//!
//! How it works: triangles are transformed into the camera frame by the caller, clipped against
//! the near plane (so walls that pass behind the camera still render), projected, and set up once
//! (edge functions, 1/z per vertex). The image is split into bands of rows that rayon renders in
//! parallel; each band walks the triangles whose bounding box overlaps it, tests pixel centres
//! (pixel (u, v) is centred at (u, v), as in `Intrinsics`) against the edge functions with a
//! top-left fill rule so that shared edges are drawn exactly once, interpolates 1/z linearly in
//! screen space and keeps the nearest fragment. Each pixel stores camera-frame depth z, the
//! object id, the triangle index and perspective-correct barycentrics, from which callers shade
//! or interpolate attributes.

use glam::{DVec3, Vec2, Vec3};
use rayon::prelude::*;

use super::camera::Intrinsics;
use super::image::{DepthMap, Grid, Mask};

/// No object covers this pixel.
/// The axis-aligned box (min, max corners) around `points`; infinite bounds for none.
pub fn bounds(points: impl IntoIterator<Item = glam::DVec2>) -> (glam::DVec2, glam::DVec2) {
    points.into_iter().fold(
        (glam::DVec2::INFINITY, glam::DVec2::NEG_INFINITY),
        |(lo, hi), p| (lo.min(p), hi.max(p)),
    )
}

pub const NO_OBJECT: u32 = u32::MAX;

/// Rows per parallel band: large enough to amortise the per-band triangle walk.
const BAND_ROWS: usize = 16;

/// What the rasterizer keeps per pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fragment {
    /// Camera-frame z in metres (infinity where empty).
    pub depth: f32,
    pub object: u32,
    pub triangle: u32,
    /// Perspective-correct barycentrics of vertices 1 and 2 (vertex 0 gets 1 − b1 − b2).
    pub bary: [f32; 2],
}

impl Fragment {
    pub const EMPTY: Self = Self {
        depth: f32::INFINITY,
        object: NO_OBJECT,
        triangle: u32::MAX,
        bary: [0.0; 2],
    };
}

/// A depth/id buffer that several meshes can be drawn into.
pub struct Raster {
    pub intrinsics: Intrinsics,
    pub near_m: f32,
    /// Skip triangles whose projected area has this sign (`Some(true)`: positive). For closed,
    /// consistently wound meshes such as bodies, culling the back faces halves the work and
    /// changes nothing in the result.
    pub cull_positive_area: Option<bool>,
    pub fragments: Grid<Fragment>,
}

/// A projected (and possibly clipped) triangle ready for scan conversion.
#[derive(Clone, Copy)]
struct Setup {
    /// Vertex positions in fixed point (1/256 pixel), so edge functions are exact and a shared
    /// edge evaluates to exactly opposite values in its two triangles.
    p: [[i64; 2]; 3],
    inv_z: [f32; 3],
    /// Barycentrics of each (clipped) vertex with respect to the original triangle.
    orig_bary: [Vec3; 3],
    triangle: u32,
    min_y: i32,
    max_y: i32,
    min_x: i32,
    max_x: i32,
    area: i64,
}

/// Sub-pixel precision of the fixed-point vertex positions.
const SUBPIXEL: f32 = 256.0;
/// Projected positions are clamped to this many pixels so fixed-point products fit in i64.
const MAX_PIXELS: f32 = 1.0e6;

impl Raster {
    pub fn new(intrinsics: Intrinsics) -> Self {
        Self {
            intrinsics,
            near_m: 0.05,
            cull_positive_area: None,
            fragments: Grid::new(intrinsics.width, intrinsics.height, Fragment::EMPTY),
        }
    }

    pub fn clear(&mut self) {
        self.fragments.data.fill(Fragment::EMPTY);
    }

    /// Draws a mesh whose vertices are already in the camera frame (OpenCV axes, metres).
    pub fn draw(&mut self, vertices_in_cam: &[DVec3], triangles: &[[u32; 3]], object: u32) {
        let k = self.intrinsics;
        let near = self.near_m;
        let cull = self.cull_positive_area;
        let verts: Vec<Vec3> = vertices_in_cam.iter().map(|v| v.as_vec3()).collect();
        // Chunks of triangles per task: one output vector per chunk, not per triangle.
        const CHUNK: usize = 4096;
        let chunks: Vec<Vec<Setup>> = triangles
            .par_chunks(CHUNK)
            .enumerate()
            .map(|(c, tris)| {
                let mut out = Vec::with_capacity(tris.len());
                for (j, tri) in tris.iter().enumerate() {
                    let corner = |i: usize| verts.get(tri[i] as usize).copied();
                    if let (Some(a), Some(b), Some(cc)) = (corner(0), corner(1), corner(2)) {
                        let before = out.len();
                        clip_and_setup(&k, near, [a, b, cc], (c * CHUNK + j) as u32, &mut out);
                        if let Some(positive) = cull
                            && out.len() > before
                            && (out[before].area > 0) == positive
                        {
                            out.truncate(before);
                        }
                    }
                }
                out
            })
            .collect();
        let setups: Vec<Setup> = chunks.concat();
        if setups.is_empty() {
            return;
        }
        let width = self.fragments.width as usize;
        // Bin the triangles by band, so each band walks only its own.
        let bands = (self.fragments.height as usize).div_ceil(BAND_ROWS);
        let mut bins: Vec<Vec<u32>> = vec![Vec::new(); bands];
        for (i, s) in setups.iter().enumerate() {
            let (b0, b1) = (
                s.min_y.max(0) as usize / BAND_ROWS,
                (s.max_y.max(0) as usize / BAND_ROWS).min(bands - 1),
            );
            for bin in &mut bins[b0..=b1] {
                bin.push(i as u32);
            }
        }
        self.fragments
            .data
            .par_chunks_mut(BAND_ROWS * width)
            .zip(bins.par_iter())
            .enumerate()
            .for_each(|(band, (rows, bin))| {
                let y0 = (band * BAND_ROWS) as i32;
                let y1 = y0 + (rows.len() / width) as i32 - 1;
                for &i in bin {
                    let s = &setups[i as usize];
                    scan(s, rows, width, y0.max(s.min_y), y1.min(s.max_y), object);
                }
            });
    }

    /// z(V): the rendered depth of `object` (NaN elsewhere).
    pub fn depth_of(&self, object: u32) -> DepthMap {
        self.fragments.map(|f| {
            if f.object == object {
                f.depth
            } else {
                f32::NAN
            }
        })
    }

    /// ρ(V): the pixels where `object` is the nearest surface.
    pub fn mask_of(&self, object: u32) -> Mask {
        self.fragments.map(|f| f.object == object)
    }

    /// The nearest depth of any object (NaN where empty).
    pub fn depth(&self) -> DepthMap {
        self.fragments.map(|f| {
            if f.object == NO_OBJECT {
                f32::NAN
            } else {
                f.depth
            }
        })
    }
}

fn clip_and_setup(k: &Intrinsics, near: f32, v: [Vec3; 3], triangle: u32, out: &mut Vec<Setup>) {
    let bary = [Vec3::X, Vec3::Y, Vec3::Z];
    let inside = v.map(|p| p.z >= near);
    let count = inside.iter().filter(|x| **x).count();
    if count == 0 {
        return;
    }
    if count == 3 {
        push_setup(k, v, bary, triangle, out);
        return;
    }
    // Sutherland–Hodgman against z = near: a polygon of 3 or 4 vertices, fanned into triangles.
    let mut poly = [(Vec3::ZERO, Vec3::ZERO); 4];
    let mut n = 0;
    for i in 0..3 {
        let j = (i + 1) % 3;
        let (a, b) = ((v[i], bary[i]), (v[j], bary[j]));
        if inside[i] {
            poly[n] = a;
            n += 1;
        }
        if inside[i] != inside[j] {
            let t = (near - a.0.z) / (b.0.z - a.0.z);
            poly[n] = (a.0.lerp(b.0, t), a.1.lerp(b.1, t));
            n += 1;
        }
    }
    for i in 1..n.saturating_sub(1) {
        push_setup(
            k,
            [poly[0].0, poly[i].0, poly[i + 1].0],
            [poly[0].1, poly[i].1, poly[i + 1].1],
            triangle,
            out,
        );
    }
}

fn push_setup(
    k: &Intrinsics,
    v: [Vec3; 3],
    orig_bary: [Vec3; 3],
    triangle: u32,
    out: &mut Vec<Setup>,
) {
    let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
    let pf = v.map(|q| Vec2::new(fx * q.x / q.z + cx, fy * q.y / q.z + cy));
    if pf.iter().any(|p| !p.is_finite()) {
        return;
    }
    let p = pf.map(|q| {
        let c = q.clamp(Vec2::splat(-MAX_PIXELS), Vec2::splat(MAX_PIXELS)) * SUBPIXEL;
        [c.x.round() as i64, c.y.round() as i64]
    });
    let area = edge(p[0], p[1], p[2]);
    if area == 0 {
        return;
    }
    let min = pf[0].min(pf[1]).min(pf[2]);
    let max = pf[0].max(pf[1]).max(pf[2]);
    let (w, h) = (k.width as f32, k.height as f32);
    if max.x < 0.0 || max.y < 0.0 || min.x > w - 1.0 || min.y > h - 1.0 {
        return;
    }
    out.push(Setup {
        p,
        inv_z: v.map(|q| 1.0 / q.z),
        orig_bary,
        triangle,
        min_x: (min.x.floor().max(0.0)) as i32,
        max_x: (max.x.ceil().min(w - 1.0)) as i32,
        min_y: (min.y.floor().max(0.0)) as i32,
        max_y: (max.y.ceil().min(h - 1.0)) as i32,
        area,
    });
}

#[inline]
fn edge(a: [i64; 2], b: [i64; 2], p: [i64; 2]) -> i64 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

/// Top-left rule (for either winding): an edge owns the pixels exactly on it when it is a top
/// edge or a left edge of the triangle as seen with positive area.
#[inline]
fn owns_edge(a: [i64; 2], b: [i64; 2], positive: bool) -> bool {
    let (dx, dy) = if positive {
        (b[0] - a[0], b[1] - a[1])
    } else {
        (a[0] - b[0], a[1] - b[1])
    };
    (dy == 0 && dx < 0) || dy > 0
}

fn scan(s: &Setup, rows: &mut [Fragment], width: usize, y_start: i32, y_end: i32, object: u32) {
    let positive = s.area > 0;
    let inv_area = 1.0 / s.area as f64;
    let owns = [
        owns_edge(s.p[1], s.p[2], positive),
        owns_edge(s.p[2], s.p[0], positive),
        owns_edge(s.p[0], s.p[1], positive),
    ];
    // Inside when every edge function has the triangle's sign, or is zero on an owned edge.
    let inside = |e: i64, own: bool| {
        if positive {
            e > 0 || (e == 0 && own)
        } else {
            e < 0 || (e == 0 && own)
        }
    };
    let band_y0 = (y_start - (y_start % BAND_ROWS as i32)) as usize;
    let step = SUBPIXEL as i64;
    // Edge functions are linear in x along a row: e_k(x) = a_k x + b_k(y). Their common positive
    // interval bounds the pixels to test, so large triangles cost their area, not their box.
    let edges = [(s.p[1], s.p[2]), (s.p[2], s.p[0]), (s.p[0], s.p[1])];
    let sign = if positive { 1.0 } else { -1.0 };
    for y in y_start..=y_end {
        let row = (y as usize - band_y0) * width;
        let (mut lo, mut hi) = (s.min_x as f64, s.max_x as f64);
        let qy = (y as i64 * step) as f64;
        for (a, b) in edges {
            // e(x) = (b.x − a.x)(qy − a.y) − (b.y − a.y)(x·step − a.x), times the triangle's sign.
            let slope = -sign * (b[1] - a[1]) as f64 * step as f64;
            let at0 = sign
                * ((b[0] - a[0]) as f64 * (qy - a[1] as f64) + (b[1] - a[1]) as f64 * a[0] as f64);
            if slope.abs() < 1e-9 {
                if at0 < 0.0 {
                    hi = lo - 1.0;
                }
                continue;
            }
            let root = -at0 / slope;
            if slope > 0.0 {
                lo = lo.max(root.floor() - 1.0);
            } else {
                hi = hi.min(root.ceil() + 1.0);
            }
        }
        if hi < lo {
            continue;
        }
        for x in (lo as i32).max(s.min_x)..=(hi as i32).min(s.max_x) {
            let q = [x as i64 * step, y as i64 * step];
            let e0 = edge(s.p[1], s.p[2], q);
            let e1 = edge(s.p[2], s.p[0], q);
            let e2 = edge(s.p[0], s.p[1], q);
            if !(inside(e0, owns[0]) && inside(e1, owns[1]) && inside(e2, owns[2])) {
                continue;
            }
            let (w0, w1, w2) = (
                (e0 as f64 * inv_area) as f32,
                (e1 as f64 * inv_area) as f32,
                (e2 as f64 * inv_area) as f32,
            );
            let inv_z = w0 * s.inv_z[0] + w1 * s.inv_z[1] + w2 * s.inv_z[2];
            let z = 1.0 / inv_z;
            let f = &mut rows[row + x as usize];
            if z < f.depth {
                // Perspective-correct weights of the clipped vertices, mapped to the original's.
                let c0 = w0 * s.inv_z[0] * z;
                let c1 = w1 * s.inv_z[1] * z;
                let c2 = w2 * s.inv_z[2] * z;
                let b = s.orig_bary[0] * c0 + s.orig_bary[1] * c1 + s.orig_bary[2] * c2;
                *f = Fragment {
                    depth: z,
                    object,
                    triangle: s.triangle,
                    bary: [b.y, b.z],
                };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> Intrinsics {
        Intrinsics::default_for(64, 48)
    }

    /// A square of side `half * 2` at depth `z`, facing the camera, as two triangles.
    fn quad(half: f64, z: f64) -> (Vec<DVec3>, Vec<[u32; 3]>) {
        let v = vec![
            DVec3::new(-half, -half, z),
            DVec3::new(half, -half, z),
            DVec3::new(half, half, z),
            DVec3::new(-half, half, z),
        ];
        (v, vec![[0, 1, 2], [0, 2, 3]])
    }

    #[test]
    fn fronto_parallel_quad_has_exact_depth_and_no_double_coverage() {
        let mut r = Raster::new(camera());
        let (v, f) = quad(0.5, 2.0);
        r.draw(&v, &f, 7);
        let covered: Vec<_> = r.fragments.data.iter().filter(|f| f.object == 7).collect();
        // The quad spans ±0.5 m at 2 m with f = 56: ±14 px around the centre, 29 × 29 centres,
        // minus the right and bottom edges that the fill rule leaves to the neighbour: 28 × 28.
        assert_eq!(covered.len(), 28 * 28);
        assert!(covered.iter().all(|f| (f.depth - 2.0).abs() < 1e-6));
    }

    #[test]
    fn slanted_plane_depth_is_perspective_correct() {
        // Plane z = 2 + 0.5 x: the depth at each pixel is exact, not linear in screen space.
        let k = camera();
        let v = vec![
            DVec3::new(-1.0, -1.0, 1.5),
            DVec3::new(1.0, -1.0, 2.5),
            DVec3::new(1.0, 1.0, 2.5),
            DVec3::new(-1.0, 1.0, 1.5),
        ];
        let mut r = Raster::new(k);
        r.draw(&v, &[[0, 1, 2], [0, 2, 3]], 0);
        let mut checked = 0;
        for y in 0..k.height {
            for x in 0..k.width {
                let f = r.fragments.get(x, y).unwrap();
                if f.object == 0 {
                    // Ray (a, b, 1) meets z = 2 + 0.5 a z at z = 2 / (1 − 0.5 a).
                    let a = (x as f64 - k.cx) / k.fx;
                    let expected = 2.0 / (1.0 - 0.5 * a);
                    assert!(
                        (f.depth as f64 - expected).abs() < 1e-4,
                        "{x},{y}: {} vs {expected}",
                        f.depth
                    );
                    checked += 1;
                }
            }
        }
        assert!(checked > 500);
    }

    #[test]
    fn nearer_surface_wins_and_near_plane_clipping_keeps_the_visible_part() {
        let mut r = Raster::new(camera());
        let (far, f) = quad(0.5, 3.0);
        let (near, _) = quad(0.1, 1.0);
        r.draw(&far, &f, 1);
        r.draw(&near, &f, 2);
        let centre = r.fragments.get(32, 24).unwrap();
        assert_eq!(centre.object, 2);
        assert!(r.mask_of(1).data.iter().any(|m| *m));
        // A floor that starts behind the camera and runs forward still covers the bottom rows.
        let floor = vec![
            DVec3::new(-5.0, 1.0, -2.0),
            DVec3::new(5.0, 1.0, -2.0),
            DVec3::new(5.0, 1.0, 10.0),
            DVec3::new(-5.0, 1.0, 10.0),
        ];
        let mut r2 = Raster::new(camera());
        r2.draw(&floor, &[[0, 1, 2], [0, 2, 3]], 3);
        let bottom = r2.fragments.get(32, 47).unwrap();
        assert_eq!(bottom.object, 3);
        // Row 47 looks down at (47 − 24) / 56 per metre of depth: the floor 1 m below is at z = 56 / 23.
        assert!((bottom.depth - 56.0 / 23.0).abs() < 1e-3);
    }

    #[test]
    fn barycentrics_interpolate_attributes() {
        let mut r = Raster::new(camera());
        let (v, f) = quad(0.5, 2.0);
        r.draw(&v, &f, 0);
        let frag = r.fragments.get(36, 30).unwrap();
        let tri = f[frag.triangle as usize];
        let b = [
            1.0 - frag.bary[0] - frag.bary[1],
            frag.bary[0],
            frag.bary[1],
        ];
        let p: DVec3 = (0..3).map(|i| v[tri[i] as usize] * b[i] as f64).sum();
        // The interpolated point projects back onto the pixel.
        let px = camera().project(p).unwrap();
        assert!((px.x - 36.0).abs() < 1e-3 && (px.y - 30.0).abs() < 1e-3);
    }
}
