//! One host keyframe's share of the BA's normal equations: the reprojection terms of its edges
//! (Huber-weighted), its depth measurement's terms (with the keyframe's scale σ and the shared
//! correction's coefficients: the field's c and the slope κ), and its per-pixel depths eliminated
//! by the Schur complement onto the poses, σ, c and κ they touch (the depths are block-diagonal:
//! one variable per grid pixel).

use super::SHARED_TERMS;
use super::{BaProblem, Edge, FIELD_TERMS, KeyframeState, SharedCorrection, adjoint, project};

/// Per host keyframe: the normal equations of its edges with its depths eliminated.
pub(super) struct HostSystem {
    /// Keyframes whose poses these rows touch; slot 0 is the host.
    pub(super) slots: Vec<usize>,
    /// Whether variable 6·slots is the host's measurement scale σ (after the pose ones).
    pub(super) scale: bool,
    /// Whether the last `BaParams::shared_terms` variables are the shared correction's
    /// coefficients.
    pub(super) shared: bool,
    /// Reduced (6·slots + scale + shared)² block and right-hand side.
    pub(super) s: Vec<f64>,
    pub(super) b: Vec<f64>,
    /// Kept for back-substitution: per grid pixel Hdd, bd and the coupling C (one per variable).
    pub(super) hdd: Vec<f64>,
    pub(super) bd: Vec<f64>,
    pub(super) c: Vec<f64>,
    pub(super) cost: f64,
}

impl HostSystem {
    /// The host's system over `edges` (all from `host`): its depths are free with `depth_free`,
    /// its measurement scale is solved where `log_scale` is given (its current value).
    pub(super) fn new(
        problem: &BaProblem<'_>,
        kfs: &[KeyframeState],
        edges: &[&Edge],
        host: usize,
        log_scale: Option<f64>,
        shared: &SharedCorrection,
    ) -> Self {
        let params = problem.params;
        let depth_free = problem.depth_free[host];
        let mut slots = vec![host];
        for e in edges {
            if !slots.contains(&e.j) {
                slots.push(e.j);
            }
        }
        let scale = depth_free && log_scale.is_some() && params.depth_weight > 0.0;
        let shared_terms = if depth_free && params.depth_weight > 0.0 {
            params.shared_terms()
        } else {
            0
        };
        let dim = 6 * slots.len() + usize::from(scale) + shared_terms;
        let g = problem.grid.len();
        let mut sys = HostSystem {
            slots,
            scale,
            shared: shared_terms > 0,
            s: vec![0.0; dim * dim],
            b: vec![0.0; dim],
            hdd: vec![0.0; g],
            bd: vec![0.0; g],
            c: vec![0.0; g * dim],
            cost: 0.0,
        };
        sys.add_reprojections(problem, kfs, edges, host, depth_free);
        if depth_free {
            sys.add_measurement(problem, &kfs[host], log_scale.unwrap_or(0.0), shared);
            sys.eliminate_depths();
        }
        if scale {
            // A whisper of a prior on σ keeps a keyframe without a measurement solvable.
            let sv = 6 * sys.slots.len();
            sys.s[sv * dim + sv] += 1e-9;
        }
        sys
    }

    fn dim(&self) -> usize {
        self.b.len()
    }

    /// The reprojection terms of every edge: poses of the host (slot 0) and the target, and the
    /// host's depths (kept per pixel for the elimination).
    fn add_reprojections(
        &mut self,
        problem: &BaProblem<'_>,
        kfs: &[KeyframeState],
        edges: &[&Edge],
        host: usize,
        depth_free: bool,
    ) {
        let (k, grid, huber) = (problem.k, problem.grid, problem.params.huber_px);
        let dim = self.dim();
        let kf = &kfs[host];
        let world_from_i = kf.cam_from_world.inverse();
        for e in edges {
            let sj = self.slots.iter().position(|&s| s == e.j).unwrap_or(0);
            let cam_j_from_cam_i = kfs[e.j].cam_from_world * world_from_i;
            let adj = adjoint(&cam_j_from_cam_i);
            for (px, ((&p, &target), &w)) in grid
                .points
                .iter()
                .zip(&e.targets)
                .zip(&e.weights)
                .enumerate()
            {
                if w <= 0.0 {
                    continue;
                }
                let d = kf.inv_depth[px];
                let Some((proj, ji, jj, jd)) = project(k, &cam_j_from_cam_i, &adj, p, d) else {
                    continue;
                };
                let r = target - proj;
                let n = r.length();
                let robust = if n <= huber { 1.0 } else { huber / n };
                let wr = w as f64 * robust;
                self.cost += w as f64
                    * if n <= huber {
                        0.5 * n * n
                    } else {
                        huber * (n - 0.5 * huber)
                    };
                let rr = [r.x, r.y];
                // Stack the two pose Jacobians into the slot layout: host block 0, target block sj.
                for row in 0..2 {
                    let mut jrow = [0.0f64; 12];
                    jrow[..6].copy_from_slice(&ji[row]);
                    jrow[6..].copy_from_slice(&jj[row]);
                    let blocks = [(0usize, 0usize), (sj, 6usize)];
                    for &(ba, oa) in &blocks {
                        for a in 0..6 {
                            let va = jrow[oa + a] * wr;
                            self.b[6 * ba + a] += va * rr[row];
                            for &(bb, ob) in &blocks {
                                let base = (6 * ba + a) * dim + 6 * bb;
                                for q in 0..6 {
                                    self.s[base + q] += va * jrow[ob + q];
                                }
                            }
                        }
                    }
                    if depth_free {
                        self.hdd[px] += wr * jd[row] * jd[row];
                        self.bd[px] += wr * jd[row] * rr[row];
                        for &(ba, oa) in &blocks {
                            for a in 0..6 {
                                self.c[px * dim + 6 * ba + a] += wr * jrow[oa + a] * jd[row];
                            }
                        }
                    }
                }
            }
        }
    }

    /// The depth measurement's terms α² (d − μ)², μ = e^(σ + c·φ) (m + κ(m − q)), with σ, c and
    /// κ where they are solved, and the damping that keeps unobserved depths put.
    fn add_measurement(
        &mut self,
        problem: &BaProblem<'_>,
        kf: &KeyframeState,
        log_scale: f64,
        shared: &SharedCorrection,
    ) {
        let dim = self.dim();
        let a2 = problem.params.depth_weight * problem.params.depth_weight;
        let sv = 6 * self.slots.len();
        let f0 = sv + usize::from(self.scale);
        let nf = dim - f0;
        for px in 0..self.hdd.len() {
            let phi = &problem.grid.field_basis[px];
            let prior = shared.apply(kf.prior[px], kf.pivot, log_scale, phi);
            if a2 > 0.0 && prior.is_finite() {
                let r = prior - kf.inv_depth[px];
                self.hdd[px] += a2;
                self.bd[px] += a2 * r;
                self.cost += 0.5 * a2 * r * r;
                // The residual d − μ has ∂/∂σ = −μ, ∂/∂c = −μ φ and ∂/∂κ = −e^(σ + c·φ)(m − q).
                let js = -prior;
                if self.scale {
                    self.s[sv * dim + sv] += a2 * js * js;
                    self.b[sv] += a2 * js * r;
                    self.c[px * dim + sv] += a2 * js;
                }
                if self.shared {
                    let mut jf = [0.0; SHARED_TERMS];
                    if problem.params.depth_field {
                        for (j, pa) in jf.iter_mut().zip(phi) {
                            *j = js * pa;
                        }
                    }
                    if problem.params.depth_slope {
                        jf[FIELD_TERMS] =
                            -shared.slope_jacobian(kf.prior[px], kf.pivot, log_scale, phi);
                    }
                    let jf = &jf[..nf];
                    for (a, ja) in jf.iter().enumerate() {
                        self.b[f0 + a] += a2 * ja * r;
                        self.c[px * dim + f0 + a] += a2 * ja;
                        if self.scale {
                            self.s[sv * dim + f0 + a] += a2 * js * ja;
                            self.s[(f0 + a) * dim + sv] += a2 * js * ja;
                        }
                        for (q, jq) in jf.iter().enumerate() {
                            self.s[(f0 + a) * dim + f0 + q] += a2 * ja * jq;
                        }
                    }
                }
            }
            // Levenberg-style damping keeps unobserved depths put.
            self.hdd[px] += 1e-2;
        }
    }

    /// Schur complement: S = H − Σ C Cᵀ / Hdd, b' = b − Σ C bd / Hdd.
    fn eliminate_depths(&mut self) {
        let dim = self.dim();
        for px in 0..self.hdd.len() {
            let cp = &self.c[px * dim..(px + 1) * dim];
            if cp.iter().all(|v| *v == 0.0) {
                continue;
            }
            let inv = 1.0 / self.hdd[px];
            for a in 0..dim {
                let ca = cp[a] * inv;
                if ca == 0.0 {
                    continue;
                }
                self.b[a] -= ca * self.bd[px];
                for (q, c) in cp.iter().enumerate() {
                    self.s[a * dim + q] -= ca * c;
                }
            }
        }
    }

    /// The host's depth steps given the reduced system's solution `x` in this system's variables.
    pub(super) fn depth_steps(&self, x: &[f64]) -> Vec<f64> {
        let sd = self.dim();
        (0..self.hdd.len())
            .map(|px| {
                (self.bd[px]
                    - self.c[px * sd..(px + 1) * sd]
                        .iter()
                        .zip(x)
                        .map(|(c, x)| c * x)
                        .sum::<f64>())
                    / self.hdd[px]
            })
            .collect()
    }
}
