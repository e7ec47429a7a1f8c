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
//! measurement keeps the metric scale (the caller may re-centre the σ afterwards), and so does a
//! keyframe whose edges match under 5 % of the grid (`observes_scale`: a view of nearly all
//! people, where a free σ runs away with the depths and the path); such a keyframe's pose also
//! keeps to the camera's motion around it (`motion_prior`, a term of the reduced system). With
//! `depth_field` it is further e^(c·φ(p)): one smooth image-space field shared by all keyframes
//! (a depth network's bias that depends on where a pixel is in the image), c nine cubic
//! coefficients of the reduced system coupled to every host's depths. With `depth_slope` the
//! measurement m is first turned about the people's inverse depth q_i of its keyframe,
//! m + κ(m − q_i), κ one more shared coefficient: the people calibrated the measurement (§3.1), so
//! it is right at their depth, but they span a narrow range of depths and fix its slope poorly; the
//! flow sees the scene's relative depths and so κ, and the metric scale stays where the people put
//! it rather than wherever the scene's bias takes it. Gauss–Newton:
//! the depths are block-diagonal, so each host keyframe's depths are eliminated with the Schur
//! complement onto the poses, σ, c and κ they touch, the reduced camera system is solved with
//! faer's Cholesky, and the depths are back-substituted. Poses are `cam_from_world` T_i, updated
//! on the left: T ← exp(ξ) T, ξ = (ρ, ω).

use faer::linalg::solvers::Solve;
use glam::{DVec2, DVec3};
use rayon::prelude::*;

use crate::core::rotation::skew;
use crate::core::{Intrinsics, Se3};

mod correction;
mod host;
mod motion_prior;
pub use correction::{FIELD_TERMS, SHARED_TERMS, SharedCorrection, field_basis};
use host::HostSystem;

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
    /// The people's inverse depth in the measurement, in `prior`'s units (the point the
    /// measurement's slope turns about); NaN where the keyframe has none.
    pub pivot: f64,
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

impl Edge {
    /// How many of its correspondences are trusted (weight above `slam::TRUSTED_WEIGHT`).
    pub fn trusted(&self) -> usize {
        self.weights
            .iter()
            .filter(|w| **w > super::TRUSTED_WEIGHT)
            .count()
    }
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
    /// Solve the measurement's `SharedCorrection::slope` about each keyframe's people.
    pub depth_slope: bool,
    /// Weight of a prior holding the field at its value when the BA starts (pixels² per unit² of
    /// log-depth): the evidence of the keyframes a local BA leaves out.
    pub field_anchor: f64,
}

impl BaParams {
    /// How many of the `SharedCorrection`'s coefficients the BA solves: the field's with
    /// `depth_field`, and the slope after them with `depth_slope` (the field's then held at 0
    /// where `depth_field` is off).
    pub fn shared_terms(&self) -> usize {
        match (self.depth_field, self.depth_slope) {
            (_, true) => SHARED_TERMS,
            (true, false) => FIELD_TERMS,
            (false, false) => 0,
        }
    }
}

/// A keyframe's measurement scale is solved only where its edges' trusted correspondences cover
/// at least this share of the grid on average (`observes_scale`): 5 %, about 150 cells at 512 ×
/// 384, a view that is nearly all people.
const MIN_SCALE_SHARE: f64 = 0.05;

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

/// One reprojection of grid pixel `p` (of camera i) with inverse depth `d` into camera j through
/// `cam_j_from_cam_i` (T_ji, with its adjoint); returns the projected
/// pixel and the Jacobians (∂π/∂ξ_i, ∂π/∂ξ_j, ∂π/∂d), or `None` behind the camera.
#[inline]
pub fn project(
    k: &Intrinsics,
    cam_j_from_cam_i: &Se3,
    adj_ji: &[[f64; 6]; 6],
    p: DVec2,
    d: f64,
) -> Option<(DVec2, PoseJacobian, PoseJacobian, [f64; 2])> {
    let bar = DVec3::new((p.x - k.cx) / k.fx, (p.y - k.cy) / k.fy, 1.0);
    let r = cam_j_from_cam_i.rotation;
    let pt = r * bar + cam_j_from_cam_i.translation * d;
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
    let t = cam_j_from_cam_i.translation;
    let jd = [
        jp[0][0] * t.x + jp[0][2] * t.z,
        jp[1][1] * t.y + jp[1][2] * t.z,
    ];
    Some((proj, ji, jj, jd))
}

/// One BA problem: the camera, the grid, the edges, which keyframes' poses and depths may move,
/// and the parameters.
pub struct BaProblem<'a> {
    pub k: &'a Intrinsics,
    pub grid: &'a GridSpec,
    pub edges: &'a [Edge],
    pub pose_free: &'a [bool],
    pub depth_free: &'a [bool],
    pub params: &'a BaParams,
    /// Each keyframe's frame number, for the motion prior of keyframes that see almost nothing
    /// (`motion_prior`); empty: no prior.
    pub frames: &'a [usize],
}

impl BaProblem<'_> {
    /// Whether edge `e` touches anything that may move.
    fn active(&self, e: &Edge) -> bool {
        self.pose_free[e.i] || self.pose_free[e.j] || self.depth_free[e.i]
    }
}

/// Where each variable of the reduced camera system lives: 6 per free pose, then the free
/// measurement scales σ, then the shared correction's coefficients (when any host solves them).
struct Layout {
    pose_var: Vec<Option<usize>>,
    scale_var: Vec<Option<usize>>,
    shared_var: Option<usize>,
    dim: usize,
}

impl Layout {
    /// A host system's variable → the reduced system's (none where it is held).
    fn global_index(&self, sys: &HostSystem, local: usize) -> Option<usize> {
        let poses = 6 * sys.slots.len();
        if local < poses {
            return self.pose_var[sys.slots[local / 6]].map(|v| 6 * v + local % 6);
        }
        if sys.scale && local == poses {
            return self.scale_var[sys.slots[0]];
        }
        self.shared_var
            .filter(|_| sys.shared)
            .map(|f| f + local - poses - usize::from(sys.scale))
    }
}

/// Runs `params.iterations` Gauss–Newton steps. `pose_free[i]` / `depth_free[i]` say which
/// keyframes' poses and depths may move; edges touching nothing free are ignored. Returns the
/// robust cost before the last step.
/// `shared` is the measurement's shared correction: used in every depth term, and solved with
/// `params.depth_field`.
pub fn bundle_adjust(
    problem: &BaProblem<'_>,
    kfs: &mut [KeyframeState],
    shared: &mut SharedCorrection,
) -> f64 {
    let (params, pose_free, depth_free) = (problem.params, problem.pose_free, problem.depth_free);
    let n = kfs.len();
    let mut pose_var = vec![None; n];
    let mut np = 0;
    for i in 0..n {
        if pose_free[i] {
            pose_var[i] = Some(np);
            np += 1;
        }
    }
    let mut hosts: Vec<usize> = problem
        .edges
        .iter()
        .filter(|e| problem.active(e))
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
            if h > 0 && depth_free[h] && observes_scale(problem, h) {
                scale_var[h] = Some(6 * np + nscale);
                nscale += 1;
            }
        }
    }
    let start = *shared;
    let motion_links = motion_prior::links(problem);
    let mut cost = 0.0;
    // The poses' and scales' places are fixed; the field's exist when a host solves it.
    let mut layout = Layout {
        pose_var,
        scale_var,
        shared_var: None,
        dim: 6 * np + nscale,
    };
    for _ in 0..params.iterations {
        let systems: Vec<HostSystem> = hosts
            .par_iter()
            .map(|&host| {
                let es: Vec<&Edge> = problem
                    .edges
                    .iter()
                    .filter(|e| e.i == host && problem.active(e))
                    .collect();
                let ls = layout.scale_var[host].map(|_| log_scale[host]);
                HostSystem::new(problem, kfs, &es, host, ls, shared)
            })
            .collect();
        let motion: Vec<motion_prior::MotionTerm> = motion_links
            .iter()
            .map(|l| motion_prior::term(l, kfs))
            .collect();
        cost = systems.iter().map(|s| s.cost).sum::<f64>()
            + motion
                .iter()
                .map(motion_prior::MotionTerm::cost)
                .sum::<f64>();
        layout.shared_var = systems.iter().any(|s| s.shared).then_some(6 * np + nscale);
        layout.dim = 6 * np
            + nscale
            + if layout.shared_var.is_some() {
                params.shared_terms()
            } else {
                0
            };
        let delta = solve_reduced(&systems, &motion, &layout, shared, &start, params);
        apply_depth_steps(&systems, &layout, &delta, depth_free, kfs);
        apply_steps(kfs, &layout, &delta, &mut log_scale, shared);
    }
    for (kf, ls) in kfs.iter_mut().zip(&log_scale) {
        if *ls != 0.0 {
            let f = ls.exp();
            kf.prior.iter_mut().for_each(|m| *m *= f);
            kf.pivot *= f;
        }
    }
    cost
}

/// Whether keyframe `h`'s measurement scale is solved: only where its edges' trusted
/// correspondences cover at least `MIN_SCALE_SHARE` of the grid on average. A keyframe whose view
/// is nearly all people sees too little of the scene for the flow to tell its scale, and a free
/// scale there runs away with its depths and the poses that follow (crowd seed 2: ×0.09 against
/// its neighbours in one keyframe, the path 25× too long). It keeps the measurement's scale.
fn observes_scale(problem: &BaProblem<'_>, h: usize) -> bool {
    let (trusted, cells) = trusted_cells(problem, |e| e.i == h && problem.active(e));
    cells > 0 && trusted as f64 >= MIN_SCALE_SHARE * cells as f64
}

/// The trusted correspondences of the edges `select` picks, and the grid cells those edges span
/// (one grid per edge): what a keyframe's edges see of the scene.
fn trusted_cells(problem: &BaProblem<'_>, select: impl Fn(&Edge) -> bool) -> (usize, usize) {
    let (mut trusted, mut edges) = (0usize, 0usize);
    for e in problem.edges.iter().filter(|e| select(e)) {
        edges += 1;
        trusted += e.trusted();
    }
    (trusted, edges * problem.grid.len())
}

/// The reduced camera system (every host's Schur-reduced block, the motion priors, the field's
/// prior and anchor, Levenberg–Marquardt damping) solved by faer's Cholesky (LU where it is not
/// positive definite); non-finite steps are 0.
fn solve_reduced(
    systems: &[HostSystem],
    motion: &[motion_prior::MotionTerm],
    layout: &Layout,
    shared: &SharedCorrection,
    start: &SharedCorrection,
    params: &BaParams,
) -> Vec<f64> {
    let dim = layout.dim;
    let mut delta = vec![0.0; dim];
    if dim == 0 {
        return delta;
    }
    let mut s = faer::Mat::<f64>::zeros(dim, dim);
    let mut rhs = faer::Mat::<f64>::zeros(dim, 1);
    for sys in systems {
        let sd = sys.b.len();
        let map: Vec<Option<usize>> = (0..sd).map(|l| layout.global_index(sys, l)).collect();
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
    for term in motion {
        add_motion_term(&mut s, &mut rhs, layout, term);
    }
    if let Some(f) = layout.shared_var {
        let terms = shared.terms().into_iter().zip(start.terms());
        for (a, (c, c0)) in terms.take(params.shared_terms()).enumerate() {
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
    for (d, out) in delta.iter_mut().enumerate() {
        *out = if x[(d, 0)].is_finite() {
            x[(d, 0)]
        } else {
            0.0
        };
    }
    delta
}

/// Jᵀ J and −Jᵀ r of one motion prior into the reduced system (its held keyframes' blocks drop
/// out; their poses still anchor the residual).
fn add_motion_term(
    s: &mut faer::Mat<f64>,
    rhs: &mut faer::Mat<f64>,
    layout: &Layout,
    term: &motion_prior::MotionTerm,
) {
    for (ka, ja) in &term.blocks {
        let Some(va) = layout.pose_var[*ka] else {
            continue;
        };
        for c in 0..6 {
            let jr: f64 = (0..6).map(|row| ja[row][c] * term.residual[row]).sum();
            rhs[(6 * va + c, 0)] -= jr;
        }
        for (kb, jb) in &term.blocks {
            let Some(vb) = layout.pose_var[*kb] else {
                continue;
            };
            for c in 0..6 {
                for d in 0..6 {
                    s[(6 * va + c, 6 * vb + d)] +=
                        (0..6).map(|row| ja[row][c] * jb[row][d]).sum::<f64>();
                }
            }
        }
    }
}

/// The depths back-substituted from the reduced system's step (hosts whose depths are free).
fn apply_depth_steps(
    systems: &[HostSystem],
    layout: &Layout,
    delta: &[f64],
    depth_free: &[bool],
    kfs: &mut [KeyframeState],
) {
    let steps: Vec<(usize, Vec<f64>)> = systems
        .par_iter()
        .filter(|sys| depth_free[sys.slots[0]])
        .map(|sys| {
            let xs: Vec<f64> = (0..sys.b.len())
                .map(|l| layout.global_index(sys, l).map_or(0.0, |g| delta[g]))
                .collect();
            (sys.slots[0], sys.depth_steps(&xs))
        })
        .collect();
    for (host, dd) in steps {
        for (d, step) in kfs[host].inv_depth.iter_mut().zip(dd) {
            if step.is_finite() {
                *d = (*d + step).clamp(1e-3, 50.0);
            }
        }
    }
}

/// The pose steps (on the left: T ← exp(ξ) T), the measurement scales' (at most a third per
/// step) and the shared correction's (at most 0.1 per coefficient and step: 10 % of log-depth for
/// the field's).
fn apply_steps(
    kfs: &mut [KeyframeState],
    layout: &Layout,
    delta: &[f64],
    log_scale: &mut [f64],
    shared: &mut SharedCorrection,
) {
    for (i, kf) in kfs.iter_mut().enumerate() {
        if let Some(v) = layout.pose_var[i] {
            let x = &delta[6 * v..6 * v + 6];
            let step = Se3::exp(DVec3::new(x[0], x[1], x[2]), DVec3::new(x[3], x[4], x[5]));
            kf.cam_from_world = step * kf.cam_from_world;
        }
        if let Some(v) = layout.scale_var[i]
            && delta[v].is_finite()
        {
            log_scale[i] += delta[v].clamp(-0.3, 0.3);
        }
    }
    if let Some(f) = layout.shared_var {
        for a in 0..layout.dim - f {
            if delta[f + a].is_finite() {
                shared.add_term(a, delta[f + a].clamp(-0.1, 0.1));
            }
        }
    }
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
            let cam_from_host = cam_from_world * host.cam_from_world.inverse();
            let adj = adjoint(&cam_from_host);
            for ((px, &p), (&target, &w)) in grid
                .points
                .iter()
                .enumerate()
                .zip(e.targets.iter().zip(&e.weights))
            {
                if w <= 0.0 {
                    continue;
                }
                let Some((proj, _, jj, _)) =
                    project(k, &cam_from_host, &adj, p, host.inv_depth[px])
                else {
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
mod tests;
