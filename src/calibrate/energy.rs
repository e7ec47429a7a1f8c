//! The calibration's objective and its solver: the map of the prior per frame (P = s D + o, or
//! 1/P = a / D + b in disparity space), E_depth and E_size with their gradients (paper §3.2.2's
//! E = w_d E_depth + λ w_s E_size, plus the per-frame mode's smoothness), closed-form starts, and
//! L-BFGS with a More–Thuente line search (argmin).

use argmin::core::{CostFunction, Executor, Gradient, State};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;

use super::*;

/// The smallest a / D + b of disparity space: 1 / (1 km), so calibrated depth stays finite.
pub(super) const MIN_INVERSE_DEPTH: f64 = 1e-3;

/// One frame's map of the prior: (s, o) in depth space, (a, b) in disparity space.
#[derive(Clone, Copy, Debug)]
pub(super) struct Map {
    pub(super) disparity: bool,
    pub(super) p: [f64; 2],
}

impl Map {
    pub(super) fn new(space: CalibrationSpace, p0: f64, p1: f64) -> Self {
        Self {
            disparity: space == CalibrationSpace::Disparity,
            p: [p0, p1],
        }
    }

    /// P(D) and its derivatives in the two parameters.
    pub(super) fn eval(&self, d: f64) -> (f64, f64, f64) {
        let [p0, p1] = self.p;
        if !self.disparity {
            return (p0 * d + p1, d, 1.0);
        }
        let u = p0 / d + p1;
        if u < MIN_INVERSE_DEPTH {
            return (1.0 / MIN_INVERSE_DEPTH, 0.0, 0.0);
        }
        let f = 1.0 / u;
        (f, -f * f / d, -f * f)
    }

    pub(super) fn depth(&self, d: f64) -> f64 {
        self.eval(d).0
    }
}

pub(super) struct Problem<'a> {
    pub(super) obs: Vec<&'a Observation>,
    pub(super) frames: usize,
    pub(super) p: &'a CalibrateParams,
    pub(super) total_px: f64,
    /// Depth or Disparity (never Auto).
    pub(super) space: CalibrationSpace,
    /// The floor pixels of E_floor (frame, pixel: `z_mesh` is the plane's depth), empty without
    /// the term, and z̄², the people's mean squared depth, that brings it to metres².
    pub(super) floor: Vec<(usize, Pixel)>,
    pub(super) floor_scale: f64,
}

impl Problem<'_> {
    pub(super) fn so(&self, x: &[f64], frame: usize) -> (f64, f64, usize, usize) {
        match self.p.mode {
            CalibrationMode::Global => (x[0], x[1], 0, 1),
            CalibrationMode::PerFrame => {
                (x[frame], x[self.frames + frame], frame, self.frames + frame)
            }
        }
    }

    /// Energies at `x` and the gradient of the total.
    pub(super) fn eval(&self, x: &[f64]) -> (Energies, Vec<f64>) {
        let mut g = vec![0.0; x.len()];
        let (mut e_depth, mut e_size) = (0.0, 0.0);
        let n_obs = self.obs.len().max(1) as f64;
        let wd = self.p.depth_weight / self.total_px.max(1.0);
        let ws = self.p.lambda * self.p.size_weight / n_obs;
        for o in &self.obs {
            let (s, off, is, io) = self.so(x, o.frame);
            if self.space == CalibrationSpace::Disparity {
                let map = Map::new(self.space, s, off);
                let (ed, es) = disparity_terms(o, &map, self.p, [wd, ws], &mut g, [is, io]);
                e_depth += ed;
                e_size += es;
                continue;
            }
            self.add_depth_term(o, (s, off), wd, &mut e_depth, &mut g, [is, io]);
            self.add_size_term(o, (s, off), ws, &mut e_size, &mut g, [is, io]);
        }
        let e_depth = e_depth / self.total_px.max(1.0);
        let e_size = e_size / n_obs;
        let e_floor = self.add_floor_term(x, &mut g);
        let mut total = self.p.depth_weight * e_depth
            + self.p.lambda * self.p.size_weight * e_size
            + self.p.floor_weight * e_floor;
        if self.p.mode == CalibrationMode::PerFrame && self.frames > 1 {
            let mu = self.p.smoothness / (self.frames - 1) as f64;
            for t in 1..self.frames {
                for base in [0, self.frames] {
                    let d = x[base + t] - x[base + t - 1];
                    total += mu * d * d;
                    g[base + t] += 2.0 * mu * d;
                    g[base + t - 1] -= 2.0 * mu * d;
                }
            }
        }
        (
            Energies {
                e_depth,
                e_size,
                e_floor,
                total,
            },
            g,
        )
    }

    /// E_floor at `x` (floor.rs's module doc), its gradient weighted by `floor_weight` added to
    /// `g`: 0 without floor pixels.
    fn add_floor_term(&self, x: &[f64], g: &mut [f64]) -> f64 {
        if self.floor.is_empty() {
            return 0.0;
        }
        let norm = self.floor_scale / self.floor.len() as f64;
        let wf = self.p.floor_weight * norm;
        let mut e = 0.0;
        for (frame, px) in &self.floor {
            let (s, off, is, io) = self.so(x, *frame);
            let (f, f0, f1) = Map::new(self.space, s, off).eval(px.d());
            let z = px.z().max(1e-6);
            let r = (z - f) / z;
            e += r * r;
            g[is] -= wf * 2.0 * r * f0 / z;
            g[io] -= wf * 2.0 * r * f1 / z;
        }
        e * norm
    }

    /// E_depth's sum over `o`'s pixels at the map (s, o) added to `e`, and its gradient (weighted
    /// by `wd`) to the variables `idx` of `g`: in closed form from the moments without a robust
    /// loss, pixel by pixel with Huber's.
    fn add_depth_term(
        &self,
        o: &Observation,
        (s, off): (f64, f64),
        wd: f64,
        e: &mut f64,
        g: &mut [f64],
        [is, io]: [usize; 2],
    ) {
        match self.p.robust {
            RobustLoss::None => {
                let [n, sd, sdd, sz, szd, szz] = o.sums;
                *e += szz - 2.0 * s * szd - 2.0 * off * sz
                    + s * s * sdd
                    + 2.0 * s * off * sd
                    + off * off * n;
                g[is] += wd * (-2.0 * szd + 2.0 * s * sdd + 2.0 * off * sd);
                g[io] += wd * (-2.0 * sz + 2.0 * s * sd + 2.0 * off * n);
            }
            RobustLoss::Huber => {
                let delta = self.p.huber_delta_m;
                let w = o.sample_weight();
                for px in &o.samples {
                    let (z, d) = (px.z(), px.d());
                    let r = z - (s * d + off);
                    let (rho, drho) = if r.abs() <= delta {
                        (r * r, 2.0 * r)
                    } else {
                        (
                            2.0 * delta * r.abs() - delta * delta,
                            2.0 * delta * r.signum(),
                        )
                    };
                    *e += w * rho;
                    g[is] += wd * w * drho * -d;
                    g[io] += wd * w * -drho;
                }
            }
        }
    }

    /// E_size's two extents (width, height) of `o` at the map (s, o) added to `e`, and their
    /// gradient (weighted by `ws`) to `g`.
    fn add_size_term(
        &self,
        o: &Observation,
        (s, off): (f64, f64),
        ws: f64,
        e: &mut f64,
        g: &mut [f64],
        [is, io]: [usize; 2],
    ) {
        for k in 0..2 {
            let (mesh, ext, ds, d_o) = match self.p.size_extent {
                SizeExtent::Minmax => {
                    let (ext, hi, lo) = o.extent(k, s, off);
                    (o.mesh_extent[k], ext, hi[0] - lo[0], hi[1] - lo[1])
                }
                SizeExtent::Trimmed => {
                    let (ext, ds, d_o) = o.trimmed_extent(k, s, off);
                    (o.trimmed_mesh_extent(k), ext, ds, d_o)
                }
            };
            let diff = mesh - ext;
            *e += diff * diff;
            g[is] += ws * -2.0 * diff * ds;
            g[io] += ws * -2.0 * diff * d_o;
        }
    }
}

/// Squared residual (or Huber) and its derivative in the residual.
pub(super) fn loss(p: &CalibrateParams, r: f64) -> (f64, f64) {
    let delta = p.huber_delta_m;
    if p.robust == RobustLoss::None || r.abs() <= delta {
        (r * r, 2.0 * r)
    } else {
        (
            2.0 * delta * r.abs() - delta * delta,
            2.0 * delta * r.signum(),
        )
    }
}

/// One observation's unnormalised E_depth and E_size under a map that is not affine (disparity
/// space), with their weighted gradients added to `g` at `ix`: per pixel for E_depth, and for
/// the extents over the trimmed tails (or every pixel for `minmax`).
pub(super) fn disparity_terms(
    o: &Observation,
    map: &Map,
    p: &CalibrateParams,
    [wd, ws]: [f64; 2],
    g: &mut [f64],
    ix: [usize; 2],
) -> (f64, f64) {
    let mut e_depth = 0.0;
    let w = o.sample_weight();
    for px in &o.samples {
        let (f, f0, f1) = map.eval(px.d());
        let (rho, drho) = loss(p, px.z() - f);
        e_depth += w * rho;
        g[ix[0]] -= wd * w * drho * f0;
        g[ix[1]] -= wd * w * drho * f1;
    }
    let mut e_size = 0.0;
    for k in 0..2 {
        // a_k P over a set of pixels: its mean (trimmed) or its extreme (minmax), with gradient.
        let point = |px: &Pixel| {
            let (f, f0, f1) = map.eval(px.d());
            let a = px.a(k);
            (a * f, a * f0, a * f1)
        };
        let mean = |idx: &[Pixel]| {
            let n = idx.len().max(1) as f64;
            idx.iter().map(point).fold((0.0, 0.0, 0.0), |acc, v| {
                (acc.0 + v.0 / n, acc.1 + v.1 / n, acc.2 + v.2 / n)
            })
        };
        let (mesh, hi, lo) = match p.size_extent {
            SizeExtent::Trimmed => (
                o.trimmed_mesh_extent(k),
                mean(&o.tail_pixels[k][0]),
                mean(&o.tail_pixels[k][1]),
            ),
            SizeExtent::Minmax => {
                // The extremes of a_k P lie where a_k does (P varies little across one person):
                // the tails hold them, with the sample for the rare exception.
                let pts: Vec<(f64, f64, f64)> = o
                    .samples
                    .iter()
                    .chain(o.tail_pixels[k].iter().flatten())
                    .map(point)
                    .collect();
                let pick = |better: fn(f64, f64) -> bool| {
                    pts.iter()
                        .copied()
                        .reduce(|a, b| if better(b.0, a.0) { b } else { a })
                };
                let hi = pick(|a, b| a > b).unwrap_or_default();
                let lo = pick(|a, b| a < b).unwrap_or_default();
                (o.mesh_extent[k], hi, lo)
            }
        };
        let diff = mesh - (hi.0 - lo.0);
        e_size += diff * diff;
        g[ix[0]] += ws * -2.0 * diff * (hi.1 - lo.1);
        g[ix[1]] += ws * -2.0 * diff * (hi.2 - lo.2);
    }
    (e_depth, e_size)
}

/// Disparity space's starting point: (a, b) of 1/z(V) ≈ a / D + b by least squares weighted by
/// z(V)⁴ (a disparity error δ is a depth error z² δ), a > 0 kept.
pub(super) fn closed_form_disparity(obs: &[&Observation]) -> (f64, f64) {
    let (mut sw, mut sx, mut sxx, mut sy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for o in obs {
        let ws = o.sample_weight();
        for px in &o.samples {
            let (z, d) = (px.z(), px.d());
            if !(z > 0.0 && d > 0.0) {
                continue;
            }
            let (w, x, y) = (ws * z.powi(4), 1.0 / d, 1.0 / z);
            sw += w;
            sx += w * x;
            sxx += w * x * x;
            sy += w * y;
            sxy += w * x * y;
        }
    }
    let det = sw * sxx - sx * sx;
    if det.abs() > 1e-12 * sw * sxx.max(1e-12) {
        let a = (sw * sxy - sx * sy) / det;
        let b = (sy - a * sx) / sw;
        if a > 0.0 {
            return (a, b);
        }
    }
    // Degenerate (one depth) or inverted: the scale alone.
    (
        if sxx > 0.0 {
            (sxy / sxx).max(1e-6)
        } else {
            1.0
        },
        0.0,
    )
}

/// The least-squares (s, o) of E_depth alone, from the sufficient statistics: the starting point.
pub(super) fn closed_form(obs: &[&Observation]) -> (f64, f64) {
    let mut t = [0.0; 6];
    for o in obs {
        for (a, b) in t.iter_mut().zip(o.sums) {
            *a += b;
        }
    }
    let [n, sd, sdd, sz, szd, _] = t;
    let det = n * sdd - sd * sd;
    if det.abs() < 1e-12 * n * n.max(1.0) {
        return (1.0, if n > 0.0 { (sz - sd) / n } else { 0.0 });
    }
    let s = (n * szd - sd * sz) / det;
    (s, (sz - s * sd) / n)
}

pub(super) fn solve(
    problem: &Problem<'_>,
    x0: Vec<f64>,
) -> Result<(Vec<f64>, u64), CalibrateError> {
    let solver = LBFGS::new(MoreThuenteLineSearch::new(), 7);
    let res = Executor::new(ProblemRef(problem), solver)
        .configure(|s| s.param(x0.clone()).max_iters(problem.p.iterations as u64))
        .run()
        .map_err(|e| CalibrateError::Solver(e.to_string()))?;
    let state = res.state();
    let best = state.get_best_param().cloned().unwrap_or(x0);
    Ok((best, state.get_iter()))
}

/// argmin takes its problem by value; the caller keeps the problem, so argmin gets a borrow.
pub(super) struct ProblemRef<'a, 'b>(&'a Problem<'b>);

impl CostFunction for ProblemRef<'_, '_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, x: &Self::Param) -> Result<f64, argmin::core::Error> {
        Ok(self.0.eval(x).0.total)
    }
}

impl Gradient for ProblemRef<'_, '_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, x: &Self::Param) -> Result<Vec<f64>, argmin::core::Error> {
        Ok(self.0.eval(x).1)
    }
}

/// Mean |z(V) − P(D)| / z(V) over an observation's pixels.
pub(super) fn relative_residual(o: &Observation, map: &Map) -> f64 {
    o.samples
        .iter()
        .map(|px| (px.z() - map.depth(px.d())).abs() / px.z().max(1e-6))
        .sum::<f64>()
        / o.samples.len().max(1) as f64
}

pub(super) fn rms(o: &Observation, map: &Map) -> f64 {
    (o.samples
        .iter()
        .map(|px| (px.z() - map.depth(px.d())).powi(2))
        .sum::<f64>()
        / o.samples.len().max(1) as f64)
        .sqrt()
}
