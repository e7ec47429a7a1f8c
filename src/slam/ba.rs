//! Dense bundle adjustment over keyframe poses and per-pixel inverse depths on a reduced grid
//! (DROID-SLAM's BA, the paper's E_Σ' of §3.2.3):
//!
//!   E = Σ_(i,j) Σ_p w'_ij(p) ρ(‖p*_ij − Π(T_j T_i⁻¹ ∘ Π⁻¹(p, 1/d_i(p)))‖²) + Σ_i Σ_p α² (d_i(p) − 1/D^m_i(p))²
//!
//! with w' = (1 − [M_i, M_j]) ⊙ w (human pixels carry no weight, decided by the caller), ρ Huber,
//! and the second term the RGB-D mode's depth measurement fed the calibrated depth D^m. With
//! `keyframe_scale` the measurement of each keyframe i > 0 is e^σ_i / D^m_i, σ_i solved jointly:
//! monocular depth flickers in scale from frame to frame, and a fixed measurement would pin the
//! keyframes' relative scales — which the flow observes only weakly — to that flicker; keyframe 0's
//! measurement keeps the metric scale (the caller may re-centre the σ afterwards). With
//! `depth_field` it is further e^(c·φ(p)): one smooth image-space field shared by all keyframes
//! (a depth network's bias that depends on where a pixel is in the image), c nine cubic
//! coefficients of the reduced system coupled to every host's depths. Gauss–Newton:
//! the depths are block-diagonal, so each host keyframe's depths are eliminated with the Schur
//! complement onto the poses, σ and c they touch, the reduced camera system is solved with
//! faer's Cholesky, and the depths are back-substituted. Poses are `cam_from_world` T_i, updated
//! on the left: T ← exp(ξ) T, ξ = (ρ, ω).

use faer::linalg::solvers::Solve;
use glam::{DVec2, DVec3};
use rayon::prelude::*;

use crate::core::rotation::skew;
use crate::core::{Intrinsics, Se3};

/// The reduced grid: the centre of every `stride` × `stride` cell, in working-resolution pixels.
#[derive(Clone, Debug)]
pub struct GridSpec {
    pub width: usize,
    pub height: usize,
    pub stride: u32,
    pub points: Vec<DVec2>,
    /// φ(p) of every grid pixel: the basis of the measurement's image-space field.
    pub field_basis: Vec<[f64; FIELD_TERMS]>,
}

/// Terms of the shared image-space field of the depth measurement: the cubic monomials of the
/// normalised image coordinates without the constant (the keyframes' scales hold that).
pub const FIELD_TERMS: usize = 9;

/// φ(u, v) for u, v ∈ [−1, 1] across the image; the even squares are centred on their mean over
/// the image so that the field moves the measurement's scale as little as possible.
pub fn field_basis(u: f64, v: f64) -> [f64; FIELD_TERMS] {
    [
        u,
        v,
        u * u - 1.0 / 3.0,
        u * v,
        v * v - 1.0 / 3.0,
        u * u * u,
        u * u * v,
        u * v * v,
        v * v * v,
    ]
}

/// The correction of the depth measurement shared by all keyframes, solved in the BA with
/// `BaParams::depth_field`: an image-space field, a depth network's bias that depends on where in
/// the image a pixel is.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SharedCorrection {
    /// c: the log-multiplicative field c·φ(p).
    pub field: [f64; FIELD_TERMS],
}

impl SharedCorrection {
    /// The corrected inverse-depth measurement e^(σ + c·φ) m of a pixel whose measured inverse
    /// depth is m (NaN stays NaN).
    pub fn apply(&self, m: f64, log_scale: f64, phi: &[f64; FIELD_TERMS]) -> f64 {
        m * (log_scale + self.field.iter().zip(phi).map(|(c, b)| c * b).sum::<f64>()).exp()
    }
}

impl GridSpec {
    pub fn new(k: &Intrinsics, stride: u32) -> Self {
        let (w, h) = (
            (k.width / stride).max(1) as usize,
            (k.height / stride).max(1) as usize,
        );
        let c = (stride as f64 - 1.0) / 2.0;
        let points: Vec<DVec2> = (0..h)
            .flat_map(|y| {
                (0..w).map(move |x| {
                    DVec2::new(x as f64 * stride as f64 + c, y as f64 * stride as f64 + c)
                })
            })
            .collect();
        let (iw, ih) = (k.width.max(1) as f64, k.height.max(1) as f64);
        let field_basis = points
            .iter()
            .map(|p| field_basis(2.0 * (p.x + 0.5) / iw - 1.0, 2.0 * (p.y + 0.5) / ih - 1.0))
            .collect();
        Self {
            width: w,
            height: h,
            stride,
            points,
            field_basis,
        }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// What the BA sees of a keyframe.
#[derive(Clone, Debug)]
pub struct KeyframeState {
    pub cam_from_world: Se3,
    /// Inverse depth d(p) per grid pixel (1/m).
    pub inv_depth: Vec<f64>,
    /// Inverse depth of the depth measurement per grid pixel; NaN = none.
    pub prior: Vec<f64>,
}

/// Correspondences of edge (i → j): for grid pixel p of keyframe i, its target in j.
#[derive(Clone, Debug)]
pub struct Edge {
    pub i: usize,
    pub j: usize,
    pub targets: Vec<DVec2>,
    /// w'_ij, zero where the pixel is not to be used.
    pub weights: Vec<f32>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BaParams {
    pub iterations: usize,
    /// Huber threshold of the reprojection residual, pixels.
    pub huber_px: f64,
    /// α: weight of the depth measurement, pixels per (1/m) of inverse-depth error.
    pub depth_weight: f64,
    /// Solve a scale e^σ of each keyframe's depth measurement (keyframe 0's fixed); the solved
    /// scales are folded into `KeyframeState::prior` at the end.
    pub keyframe_scale: bool,
    /// Solve the measurement's `SharedCorrection` (the field's coefficients c): the measurement of
    /// grid pixel p becomes e^(σ_i + c·φ(p)) / D^m_i(p).
    pub depth_field: bool,
    /// Weight of a prior holding the field at its value when the BA starts (pixels² per unit² of
    /// log-depth): the evidence of the keyframes a local BA leaves out.
    pub field_anchor: f64,
}

/// Prior weight on each field coefficient (pixels² per unit² of log-depth):
/// keeps the correction at zero where the flow does not see depth (a camera that only turns) and
/// is negligible beside the data where it does.
const FIELD_PRIOR: f64 = 1e3;

/// SE(3) adjoint for twists ordered (ρ, ω): [[R, [t]× R], [0, R]].
fn adjoint(t: &Se3) -> [[f64; 6]; 6] {
    let r = t.rotation_matrix();
    let tr = skew(t.translation) * r;
    let mut a = [[0.0; 6]; 6];
    for row in 0..3 {
        for col in 0..3 {
            a[row][col] = r.col(col)[row];
            a[row][col + 3] = tr.col(col)[row];
            a[row + 3][col + 3] = r.col(col)[row];
        }
    }
    a
}

/// Jacobian of a pixel (2 rows) with respect to a twist.
pub type PoseJacobian = [[f64; 6]; 2];

/// One reprojection of grid pixel `p` with inverse depth `d` through `t_ji`; returns the projected
/// pixel and the Jacobians (∂π/∂ξ_i, ∂π/∂ξ_j, ∂π/∂d), or `None` behind the camera.
#[inline]
pub fn project(
    k: &Intrinsics,
    t_ji: &Se3,
    adj_ji: &[[f64; 6]; 6],
    p: DVec2,
    d: f64,
) -> Option<(DVec2, PoseJacobian, PoseJacobian, [f64; 2])> {
    let bar = DVec3::new((p.x - k.cx) / k.fx, (p.y - k.cy) / k.fy, 1.0);
    let r = t_ji.rotation;
    let pt = r * bar + t_ji.translation * d;
    if pt.z <= 1e-6 * d.abs().max(1e-6) || pt.z <= 0.0 {
        return None;
    }
    let iz = 1.0 / pt.z;
    let proj = DVec2::new(k.fx * pt.x * iz + k.cx, k.fy * pt.y * iz + k.cy);
    let jp = [
        [k.fx * iz, 0.0, -k.fx * pt.x * iz * iz],
        [0.0, k.fy * iz, -k.fy * pt.y * iz * iz],
    ];
    // ∂P/∂ξ_j = [d I, −[P]×].
    let sp = skew(pt);
    let mut jj = [[0.0; 6]; 2];
    for row in 0..2 {
        for c in 0..3 {
            jj[row][c] = jp[row][c] * d;
            jj[row][c + 3] =
                -(jp[row][0] * sp.col(c).x + jp[row][1] * sp.col(c).y + jp[row][2] * sp.col(c).z);
        }
    }
    // ∂P/∂ξ_i = −∂P/∂ξ_j · Ad(T_ji).
    let mut ji = [[0.0; 6]; 2];
    for row in 0..2 {
        for c in 0..6 {
            ji[row][c] = -(0..6).map(|m| jj[row][m] * adj_ji[m][c]).sum::<f64>();
        }
    }
    let t = t_ji.translation;
    let jd = [
        jp[0][0] * t.x + jp[0][2] * t.z,
        jp[1][1] * t.y + jp[1][2] * t.z,
    ];
    Some((proj, ji, jj, jd))
}

/// Per host keyframe: the normal equations of its edges with its depths eliminated.
struct HostSystem {
    /// Keyframes whose poses these rows touch; slot 0 is the host.
    slots: Vec<usize>,
    /// Whether variable 6·slots is the host's measurement scale σ (after the pose ones).
    scale: bool,
    /// Whether the last `FIELD_TERMS` variables are the shared field's coefficients.
    field: bool,
    /// Reduced (6·slots + scale + field)² block and right-hand side.
    s: Vec<f64>,
    b: Vec<f64>,
    /// Kept for back-substitution: per grid pixel Hdd, bd and the coupling C (one per variable).
    hdd: Vec<f64>,
    bd: Vec<f64>,
    c: Vec<f64>,
    cost: f64,
}

#[allow(clippy::too_many_arguments)]
fn host_system(
    k: &Intrinsics,
    grid: &GridSpec,
    kfs: &[KeyframeState],
    edges: &[&Edge],
    host: usize,
    depth_free: bool,
    log_scale: Option<f64>,
    shared: &SharedCorrection,
    params: &BaParams,
) -> HostSystem {
    let mut slots = vec![host];
    for e in edges {
        if !slots.contains(&e.j) {
            slots.push(e.j);
        }
    }
    let ns = slots.len();
    let scale = depth_free && log_scale.is_some() && params.depth_weight > 0.0;
    let field_free = depth_free && params.depth_field && params.depth_weight > 0.0;
    let f0 = 6 * ns + usize::from(scale);
    let dim = f0 + if field_free { FIELD_TERMS } else { 0 };
    let g = grid.len();
    let mut h = vec![0.0; dim * dim];
    let mut b = vec![0.0; dim];
    let mut hdd = vec![0.0; g];
    let mut bd = vec![0.0; g];
    let mut c = vec![0.0; g * dim];
    let mut cost = 0.0;
    let kf = &kfs[host];
    let world_from_i = kf.cam_from_world.inverse();
    for e in edges {
        let sj = slots.iter().position(|&s| s == e.j).unwrap_or(0);
        let t_ji = kfs[e.j].cam_from_world * world_from_i;
        let adj = adjoint(&t_ji);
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
            let Some((proj, ji, jj, jd)) = project(k, &t_ji, &adj, p, d) else {
                continue;
            };
            let r = target - proj;
            let n = r.length();
            let robust = if n <= params.huber_px {
                1.0
            } else {
                params.huber_px / n
            };
            let wr = w as f64 * robust;
            cost += w as f64
                * if n <= params.huber_px {
                    0.5 * n * n
                } else {
                    params.huber_px * (n - 0.5 * params.huber_px)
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
                        b[6 * ba + a] += va * rr[row];
                        for &(bb, ob) in &blocks {
                            let base = (6 * ba + a) * dim + 6 * bb;
                            for q in 0..6 {
                                h[base + q] += va * jrow[ob + q];
                            }
                        }
                    }
                }
                if depth_free {
                    hdd[px] += wr * jd[row] * jd[row];
                    bd[px] += wr * jd[row] * rr[row];
                    for &(ba, oa) in &blocks {
                        for a in 0..6 {
                            c[px * dim + 6 * ba + a] += wr * jrow[oa + a] * jd[row];
                        }
                    }
                }
            }
        }
    }
    if depth_free {
        let a2 = params.depth_weight * params.depth_weight;
        let log_scale = log_scale.unwrap_or(0.0);
        let sv = 6 * ns;
        for px in 0..g {
            let phi = &grid.field_basis[px];
            let prior = shared.apply(kf.prior[px], log_scale, phi);
            if a2 > 0.0 && prior.is_finite() {
                let r = prior - kf.inv_depth[px];
                hdd[px] += a2;
                bd[px] += a2 * r;
                cost += 0.5 * a2 * r * r;
                // The residual d − μ, μ = e^(σ + c·φ) m, has ∂/∂σ = −μ and ∂/∂c = −μ φ.
                let js = -prior;
                if scale {
                    h[sv * dim + sv] += a2 * js * js;
                    b[sv] += a2 * js * r;
                    c[px * dim + sv] += a2 * js;
                }
                if field_free {
                    let jf = phi.map(|pa| js * pa);
                    for (a, ja) in jf.iter().enumerate() {
                        b[f0 + a] += a2 * ja * r;
                        c[px * dim + f0 + a] += a2 * ja;
                        if scale {
                            h[sv * dim + f0 + a] += a2 * js * ja;
                            h[(f0 + a) * dim + sv] += a2 * js * ja;
                        }
                        for (q, jq) in jf.iter().enumerate() {
                            h[(f0 + a) * dim + f0 + q] += a2 * ja * jq;
                        }
                    }
                }
            }
            // Levenberg-style damping keeps unobserved depths put.
            hdd[px] += 1e-2;
        }
        // Schur complement: S = H − Σ C Cᵀ / Hdd, b' = b − Σ C bd / Hdd.
        for px in 0..g {
            let cp = &c[px * dim..(px + 1) * dim];
            if cp.iter().all(|v| *v == 0.0) {
                continue;
            }
            let inv = 1.0 / hdd[px];
            for a in 0..dim {
                let ca = cp[a] * inv;
                if ca == 0.0 {
                    continue;
                }
                b[a] -= ca * bd[px];
                for q in 0..dim {
                    h[a * dim + q] -= ca * cp[q];
                }
            }
        }
    }
    if scale {
        // A whisper of a prior on σ keeps a keyframe without a measurement solvable.
        h[6 * ns * dim + 6 * ns] += 1e-9;
    }
    HostSystem {
        slots,
        scale,
        field: field_free,
        s: h,
        b,
        hdd,
        bd,
        c,
        cost,
    }
}

/// Runs `params.iterations` Gauss–Newton steps. `pose_free[i]` / `depth_free[i]` say which
/// keyframes' poses and depths may move; edges touching nothing free are ignored. Returns the
/// robust cost before the last step.
/// `shared` is the measurement's shared correction: used in every depth term, and solved with
/// `params.depth_field`.
#[allow(clippy::too_many_arguments)]
pub fn bundle_adjust(
    k: &Intrinsics,
    grid: &GridSpec,
    kfs: &mut [KeyframeState],
    edges: &[Edge],
    pose_free: &[bool],
    depth_free: &[bool],
    shared: &mut SharedCorrection,
    params: &BaParams,
) -> f64 {
    let n = kfs.len();
    let mut pose_var = vec![None; n];
    let mut np = 0;
    for i in 0..n {
        if pose_free[i] {
            pose_var[i] = Some(np);
            np += 1;
        }
    }
    let mut hosts: Vec<usize> = edges
        .iter()
        .filter(|e| pose_free[e.i] || pose_free[e.j] || depth_free[e.i])
        .map(|e| e.i)
        .collect();
    hosts.sort_unstable();
    hosts.dedup();
    // The measurement scales σ: keyframe 0's is the metric gauge; others move with their depths.
    let mut log_scale = vec![0.0f64; n];
    let mut scale_var = vec![None; n];
    let mut nscale = 0;
    if params.keyframe_scale && params.depth_weight > 0.0 {
        for &h in &hosts {
            if h > 0 && depth_free[h] {
                scale_var[h] = Some(6 * np + nscale);
                nscale += 1;
            }
        }
    }
    let start = *shared;
    let mut cost = 0.0;
    for _ in 0..params.iterations {
        let systems: Vec<HostSystem> = hosts
            .par_iter()
            .map(|&host| {
                let es: Vec<&Edge> = edges
                    .iter()
                    .filter(|e| {
                        e.i == host && (pose_free[e.i] || pose_free[e.j] || depth_free[e.i])
                    })
                    .collect();
                host_system(
                    k,
                    grid,
                    kfs,
                    &es,
                    host,
                    depth_free[host],
                    scale_var[host].map(|_| log_scale[host]),
                    shared,
                    params,
                )
            })
            .collect();
        cost = systems.iter().map(|s| s.cost).sum();
        let field_var = systems.iter().any(|s| s.field).then_some(6 * np + nscale);
        let dim = 6 * np + nscale + if field_var.is_some() { FIELD_TERMS } else { 0 };
        let mut delta = vec![0.0; dim];
        // A host system's variable → the reduced system's (none where it is held).
        let global_index = |sys: &HostSystem, local: usize| -> Option<usize> {
            let poses = 6 * sys.slots.len();
            if local < poses {
                return pose_var[sys.slots[local / 6]].map(|v| 6 * v + local % 6);
            }
            if sys.scale && local == poses {
                return scale_var[sys.slots[0]];
            }
            field_var
                .filter(|_| sys.field)
                .map(|f| f + local - poses - usize::from(sys.scale))
        };
        if dim > 0 {
            let mut s = faer::Mat::<f64>::zeros(dim, dim);
            let mut rhs = faer::Mat::<f64>::zeros(dim, 1);
            for sys in &systems {
                let sd = sys.b.len();
                let map: Vec<Option<usize>> = (0..sd).map(|l| global_index(sys, l)).collect();
                for (la, ga) in map.iter().enumerate() {
                    let Some(ga) = *ga else { continue };
                    rhs[(ga, 0)] += sys.b[la];
                    for (lb, gb) in map.iter().enumerate() {
                        if let Some(gb) = *gb {
                            s[(ga, gb)] += sys.s[la * sd + lb];
                        }
                    }
                }
            }
            if let Some(f) = field_var {
                for (a, (c, c0)) in shared.field.iter().zip(&start.field).enumerate() {
                    s[(f + a, f + a)] += FIELD_PRIOR + params.field_anchor;
                    rhs[(f + a, 0)] -= FIELD_PRIOR * c + params.field_anchor * (c - c0);
                }
            }
            // Damping relative to the diagonal (Levenberg–Marquardt with a fixed factor).
            for d in 0..dim {
                let v = s[(d, d)];
                s[(d, d)] = v * 1.0001 + 1e-4;
            }
            let x = match s.llt(faer::Side::Lower) {
                Ok(llt) => llt.solve(&rhs),
                Err(_) => s.partial_piv_lu().solve(&rhs),
            };
            for d in 0..dim {
                delta[d] = if x[(d, 0)].is_finite() {
                    x[(d, 0)]
                } else {
                    0.0
                };
            }
        }
        // Back-substitute the depths with the pose steps, then apply both.
        let steps: Vec<(usize, Vec<f64>)> = systems
            .par_iter()
            .filter(|sys| depth_free[sys.slots[0]])
            .map(|sys| {
                let sd = sys.b.len();
                let xs: Vec<f64> = (0..sd)
                    .map(|l| global_index(sys, l).map_or(0.0, |g| delta[g]))
                    .collect();
                let dd = (0..sys.hdd.len())
                    .map(|px| {
                        (sys.bd[px]
                            - sys.c[px * sd..(px + 1) * sd]
                                .iter()
                                .zip(&xs)
                                .map(|(c, x)| c * x)
                                .sum::<f64>())
                            / sys.hdd[px]
                    })
                    .collect();
                (sys.slots[0], dd)
            })
            .collect();
        for (host, dd) in steps {
            for (d, step) in kfs[host].inv_depth.iter_mut().zip(dd) {
                if step.is_finite() {
                    *d = (*d + step).clamp(1e-3, 50.0);
                }
            }
        }
        for i in 0..n {
            if let Some(v) = pose_var[i] {
                let x = &delta[6 * v..6 * v + 6];
                let step = Se3::exp(DVec3::new(x[0], x[1], x[2]), DVec3::new(x[3], x[4], x[5]));
                kfs[i].cam_from_world = step * kfs[i].cam_from_world;
            }
            if let Some(v) = scale_var[i]
                && delta[v].is_finite()
            {
                // A keyframe's measurement is not rescaled by more than a third per step.
                log_scale[i] += delta[v].clamp(-0.3, 0.3);
            }
        }
        if let Some(f) = field_var {
            // No more than 10 % of log-depth per coefficient and step, as the σ above.
            for (a, c) in shared.field.iter_mut().enumerate() {
                if delta[f + a].is_finite() {
                    *c += delta[f + a].clamp(-0.1, 0.1);
                }
            }
        }
    }
    for (kf, ls) in kfs.iter_mut().zip(&log_scale) {
        if *ls != 0.0 {
            let f = ls.exp();
            kf.prior.iter_mut().for_each(|m| *m *= f);
        }
    }
    cost
}

/// Motion-only BA: the pose of a frame from its correspondences with keyframes whose poses and
/// depths are held. `obs` lists (keyframe, edge from it to this frame).
pub fn motion_only(
    k: &Intrinsics,
    grid: &GridSpec,
    kfs: &[KeyframeState],
    obs: &[(usize, &Edge)],
    mut cam_from_world: Se3,
    iterations: usize,
    huber_px: f64,
) -> (Se3, f64) {
    let mut used = 0.0;
    for _ in 0..iterations {
        let mut h = [[0.0f64; 6]; 6];
        let mut b = [0.0f64; 6];
        used = 0.0;
        for &(kf, e) in obs {
            let host = &kfs[kf];
            let t_ji = cam_from_world * host.cam_from_world.inverse();
            let adj = adjoint(&t_ji);
            for ((px, &p), (&target, &w)) in grid
                .points
                .iter()
                .enumerate()
                .zip(e.targets.iter().zip(&e.weights))
            {
                if w <= 0.0 {
                    continue;
                }
                let Some((proj, _, jj, _)) = project(k, &t_ji, &adj, p, host.inv_depth[px]) else {
                    continue;
                };
                let r = target - proj;
                let n = r.length();
                let wr = w as f64 * if n <= huber_px { 1.0 } else { huber_px / n };
                used += w as f64;
                for (jrow, rr) in jj.iter().zip([r.x, r.y]) {
                    for a in 0..6 {
                        b[a] += wr * jrow[a] * rr;
                        for q in 0..6 {
                            h[a][q] += wr * jrow[a] * jrow[q];
                        }
                    }
                }
            }
        }
        let m = faer::Mat::<f64>::from_fn(6, 6, |r, c| {
            h[r][c] + if r == c { 1e-6 + 1e-4 * h[r][c] } else { 0.0 }
        });
        let rhs = faer::Mat::<f64>::from_fn(6, 1, |r, _| b[r]);
        let Ok(llt) = m.llt(faer::Side::Lower) else {
            break;
        };
        let x = llt.solve(&rhs);
        let xs: Vec<f64> = (0..6).map(|r| x[(r, 0)]).collect();
        if xs.iter().any(|v| !v.is_finite()) {
            break;
        }
        cam_from_world = Se3::exp(
            DVec3::new(xs[0], xs[1], xs[2]),
            DVec3::new(xs[3], xs[4], xs[5]),
        ) * cam_from_world;
        if xs.iter().map(|v| v * v).sum::<f64>() < 1e-14 {
            break;
        }
    }
    (cam_from_world, used)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DQuat;

    fn scene() -> (Intrinsics, GridSpec, Vec<Se3>, Vec<Vec<f64>>) {
        let k = Intrinsics::default_for(160, 120);
        let grid = GridSpec::new(&k, 8);
        // A wavy wall 3-5 m away seen from three cameras moving sideways and turning.
        let poses: Vec<Se3> = (0..3)
            .map(|i| {
                Se3::new(
                    DQuat::from_rotation_y(0.04 * i as f64),
                    DVec3::new(0.15 * i as f64, 0.02 * i as f64, 0.05 * i as f64),
                )
                .inverse()
            })
            .collect();
        let depth: Vec<Vec<f64>> = (0..3)
            .map(|_| {
                grid.points
                    .iter()
                    .map(|p| 1.0 / (4.0 + 0.8 * (p.x * 0.05).sin() * (p.y * 0.07).cos()))
                    .collect()
            })
            .collect();
        (k, grid, poses, depth)
    }

    /// Exact targets: where the true geometry sends each grid pixel of i in j.
    fn edges(k: &Intrinsics, grid: &GridSpec, poses: &[Se3], depth: &[Vec<f64>]) -> Vec<Edge> {
        let mut out = Vec::new();
        for i in 0..poses.len() {
            for j in 0..poses.len() {
                if i == j {
                    continue;
                }
                let t = poses[j] * poses[i].inverse();
                let adj = adjoint(&t);
                let mut targets = Vec::new();
                let mut weights = Vec::new();
                for (px, p) in grid.points.iter().enumerate() {
                    match project(k, &t, &adj, *p, depth[i][px]) {
                        Some((q, ..)) if q.x >= 0.0 && q.y >= 0.0 && q.x < 160.0 && q.y < 120.0 => {
                            targets.push(q);
                            weights.push(1.0);
                        }
                        _ => {
                            targets.push(*p);
                            weights.push(0.0);
                        }
                    }
                }
                out.push(Edge {
                    i,
                    j,
                    targets,
                    weights,
                });
            }
        }
        out
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let (k, grid, poses, depth) = scene();
        let t = poses[1] * poses[0].inverse();
        let adj = adjoint(&t);
        let p = grid.points[40];
        let d = depth[0][40];
        let (q0, ji, jj, jd) = project(&k, &t, &adj, p, d).unwrap();
        let h = 1e-6;
        for a in 0..6 {
            let mut x = [0.0; 6];
            x[a] = h;
            let e = Se3::exp(DVec3::new(x[0], x[1], x[2]), DVec3::new(x[3], x[4], x[5]));
            // ξ_j perturbs T_j on the left; ξ_i perturbs T_i on the left.
            let (qj, ..) = project(&k, &(e * poses[1] * poses[0].inverse()), &adj, p, d).unwrap();
            let (qi, ..) = project(&k, &(poses[1] * (e * poses[0]).inverse()), &adj, p, d).unwrap();
            for row in 0..2 {
                let fj = ((qj - q0) / h)[row];
                let fi = ((qi - q0) / h)[row];
                assert!(
                    (fj - jj[row][a]).abs() < 1e-3 * (1.0 + fj.abs()),
                    "∂/∂ξ_j[{a}] {fj} vs {}",
                    jj[row][a]
                );
                assert!(
                    (fi - ji[row][a]).abs() < 1e-3 * (1.0 + fi.abs()),
                    "∂/∂ξ_i[{a}] {fi} vs {}",
                    ji[row][a]
                );
            }
        }
        let (qd, ..) = project(&k, &t, &adj, p, d + h).unwrap();
        for (row, j) in jd.iter().enumerate() {
            assert!((((qd - q0) / h)[row] - j).abs() < 1e-3);
        }
    }

    #[test]
    fn recovers_poses_and_depths_from_exact_correspondences_and_a_depth_prior() {
        let (k, grid, poses, depth) = scene();
        let es = edges(&k, &grid, &poses, &depth);
        // Start from identity poses and flat depth 4 m, with the true depth as a noisy prior.
        let mut kfs: Vec<KeyframeState> = (0..3)
            .map(|i| KeyframeState {
                cam_from_world: if i == 0 { poses[0] } else { Se3::IDENTITY },
                inv_depth: vec![0.25; grid.len()],
                prior: depth[i]
                    .iter()
                    .enumerate()
                    .map(|(px, d)| d * (1.0 + 0.02 * ((px % 7) as f64 - 3.0) / 3.0))
                    .collect(),
            })
            .collect();
        let params = BaParams {
            iterations: 12,
            huber_px: 2.0,
            depth_weight: 1.0,
            keyframe_scale: false,
            depth_field: false,
            field_anchor: 0.0,
        };
        bundle_adjust(
            &k,
            &grid,
            &mut kfs,
            &es,
            &[false, true, true],
            &[true, true, true],
            &mut SharedCorrection::default(),
            &params,
        );
        for i in 1..3 {
            let err = (kfs[i].cam_from_world.inverse().translation
                - poses[i].inverse().translation)
                .length();
            let rot = kfs[i]
                .cam_from_world
                .rotation
                .angle_between(poses[i].rotation);
            assert!(err < 2e-3 && rot < 1e-3, "keyframe {i}: {err} m, {rot} rad");
        }
        let rel: f64 = kfs[0]
            .inv_depth
            .iter()
            .zip(&depth[0])
            .map(|(a, b)| ((a - b) / b).abs())
            .sum::<f64>()
            / grid.len() as f64;
        assert!(rel < 0.01, "mean inverse-depth error {rel}");
        // Motion-only BA recovers a frame's pose from the solved keyframes.
        let obs = [(0usize, &es[1])]; // edge 0 → 2
        let (pose, used) = motion_only(&k, &grid, &kfs, &obs, Se3::IDENTITY, 20, 2.0);
        assert!(used > 100.0);
        assert!((pose.inverse().translation - poses[2].inverse().translation).length() < 5e-3);
    }

    #[test]
    fn keyframe_scales_absorb_a_flickering_measurement() {
        let (k, grid, poses, depth) = scene();
        let es = edges(&k, &grid, &poses, &depth);
        // Keyframe 0's measurement is right; 1's says everything is 10 % nearer, 2's 8 % farther.
        let flicker = [1.0, 1.1, 0.92];
        let start = |i: usize| KeyframeState {
            cam_from_world: if i == 0 { poses[0] } else { Se3::IDENTITY },
            inv_depth: vec![0.25; grid.len()],
            prior: depth[i].iter().map(|d| d * flicker[i]).collect(),
        };
        let error = |kfs: &[KeyframeState]| {
            (1..3)
                .map(|i| {
                    (kfs[i].cam_from_world.inverse().translation - poses[i].inverse().translation)
                        .length()
                })
                .fold(0.0, f64::max)
        };
        let solve = |keyframe_scale: bool| {
            let mut kfs: Vec<KeyframeState> = (0..3).map(start).collect();
            let params = BaParams {
                iterations: 15,
                huber_px: 2.0,
                depth_weight: 3.0,
                keyframe_scale,
                depth_field: false,
                field_anchor: 0.0,
            };
            bundle_adjust(
                &k,
                &grid,
                &mut kfs,
                &es,
                &[false, true, true],
                &[true, true, true],
                &mut SharedCorrection::default(),
                &params,
            );
            kfs
        };
        let fixed = solve(false);
        let free = solve(true);
        assert!(
            error(&free) < 2e-3,
            "with keyframe scales: {} m",
            error(&free)
        );
        assert!(
            error(&fixed) > 5.0 * error(&free),
            "the fixed measurement should pull the poses: {} vs {} m",
            error(&fixed),
            error(&free)
        );
        // The solved scales undo the flicker: the folded measurement matches the truth.
        for (i, kf) in free.iter().enumerate() {
            let ratio = kf
                .prior
                .iter()
                .zip(&depth[i])
                .map(|(m, d)| m / d)
                .sum::<f64>()
                / grid.len() as f64;
            assert!(
                (ratio - 1.0).abs() < 0.01,
                "keyframe {i}: measurement / truth {ratio}"
            );
        }
    }

    #[test]
    fn a_shared_field_absorbs_an_image_space_bias_of_the_measurement() {
        let (k, grid, poses, depth) = scene();
        let es = edges(&k, &grid, &poses, &depth);
        // Every keyframe's measurement carries the same bias: depth 6 % too small at the left edge
        // and too large at the right, bowed from top to bottom.
        let truth = SharedCorrection {
            field: [0.06, 0.0, 0.0, 0.0, -0.04, 0.0, 0.02, 0.0, 0.0],
        };
        let warped = SharedCorrection {
            field: truth.field.map(|c| -c),
        };
        let start = |i: usize| KeyframeState {
            cam_from_world: if i == 0 { poses[0] } else { Se3::IDENTITY },
            inv_depth: vec![0.25; grid.len()],
            prior: depth[i]
                .iter()
                .zip(&grid.field_basis)
                .map(|(d, phi)| warped.apply(*d, 0.0, phi))
                .collect(),
        };
        let error = |kfs: &[KeyframeState]| {
            (1..3)
                .map(|i| {
                    (kfs[i].cam_from_world.inverse().translation - poses[i].inverse().translation)
                        .length()
                })
                .fold(0.0, f64::max)
        };
        let solve = |depth_field: bool| {
            let mut kfs: Vec<KeyframeState> = (0..3).map(start).collect();
            let mut shared = SharedCorrection::default();
            let params = BaParams {
                iterations: 20,
                huber_px: 2.0,
                depth_weight: 30.0,
                keyframe_scale: true,
                depth_field,
                field_anchor: 0.0,
            };
            bundle_adjust(
                &k,
                &grid,
                &mut kfs,
                &es,
                &[false, true, true],
                &[true, true, true],
                &mut shared,
                &params,
            );
            (kfs, shared)
        };
        let (fixed, _) = solve(false);
        let (free, shared) = solve(true);
        assert!(error(&free) < 2e-3, "with the field: {} m", error(&free));
        assert!(
            error(&fixed) > 5.0 * error(&free),
            "the biased measurement should pull the poses: {} vs {} m",
            error(&fixed),
            error(&free)
        );
        // The cubic terms are not orthogonal over the grid (u³ leans on u), so the field is
        // compared where it acts: its change of depth at every grid pixel.
        let off: Vec<f64> = grid
            .field_basis
            .iter()
            .map(|phi| shared.apply(1.0, 0.0, phi).ln() - truth.apply(1.0, 0.0, phi).ln())
            .collect();
        let worst = off.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let rms = (off.iter().map(|v| v * v).sum::<f64>() / off.len() as f64).sqrt();
        let bias_rms = (grid
            .field_basis
            .iter()
            .map(|phi| truth.apply(1.0, 0.0, phi).ln().powi(2))
            .sum::<f64>()
            / off.len() as f64)
            .sqrt();
        // The bias spans −9.5 … +7.2 %; the weak prior on c and the grid's corners leave a little.
        assert!(
            rms < 0.01 && worst < 0.025,
            "the solved field is off the bias by {:.2} % rms, {:.2} % at worst",
            100.0 * rms,
            100.0 * worst
        );
        assert!(
            bias_rms > 4.0 * rms,
            "the field should remove most of the bias: {bias_rms} rms before, {rms} after"
        );
    }
}
