//! The passes of `run_with` (paper §3.2.3, after DROID-SLAM): the frontend tracks every frame
//! against the last keyframe and makes keyframes with a local BA over a window; the backend adds
//! edges between keyframes close in view, re-tracks them and runs the global BA (with the depth
//! measurement's re-fits); the non-keyframes are then placed by motion-only BA against their two
//! keyframes; last, the camera's motion is classified and the result assembled.

use super::ba::{self, BaParams, Edge, GridSpec, KeyframeState, SharedCorrection};
use super::flow::Correspondence;
use super::graph::{
    Keyframe, Measurement, PackedEdge, Pyramids, Slam, human_grid, person_share, recentre_scale,
    refit_depth_measurement,
};
use super::pyramid::Pyramid;
use super::seed::{Seed, ground_grid, seed_ratio};
use super::*;
use crate::core::{Intrinsics, Progress, Se3, median};
use crate::io::images::ImageError;

/// Pyramid levels of the correspondence search.
const PYRAMID_LEVELS: usize = 3;

/// What the frontend leaves for the later passes.
pub(super) struct Frontend {
    pub(super) cam_from_world: Vec<Se3>,
    pub(super) confidence: Vec<f64>,
    /// Per non-keyframe: its correspondences from the keyframe it was tracked against.
    pub(super) tracked: Vec<Option<PackedEdge>>,
    /// Flow and parallax of each frame against the keyframe it was tracked against (then of each
    /// edge between keyframes), at the later frame.
    pub(super) parallax_samples: Vec<(usize, motion::ParallaxSample)>,
}

impl<'a> Slam<'a> {
    pub(super) fn new(
        k: &Intrinsics,
        load: &'a (dyn Fn(usize) -> Result<FrameInput, ImageError> + Sync),
        params: &'a SlamParams,
        flow: &'a dyn Correspondence,
    ) -> Self {
        let res_scale = f64::from(k.width) / REFERENCE_WIDTH_PX;
        Slam {
            k: *k,
            pyramids: Pyramids {
                load,
                levels: PYRAMID_LEVELS,
                // The local window and its neighbours, with room for the frame being placed.
                capacity: 2 * (params.window + params.neighbours) + 2,
                resident: Default::default(),
            },
            grid: GridSpec::new(k, params.grid_stride),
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
                depth_slope: params.depth_slope.solved(false),
                field_anchor: 0.0,
            },
            kfs: Vec::new(),
            states: Vec::new(),
            edges: Vec::new(),
            shared: SharedCorrection::default(),
        }
    }

    /// Frame `i` as loaded, checked against the intrinsics' size.
    fn load_checked(&self, i: usize) -> Result<FrameInput, SlamError> {
        let f = (self.pyramids.load)(i)?;
        if (f.rgb.width, f.rgb.height) != (self.k.width, self.k.height) {
            return Err(SlamError::Input(format!(
                "frame {i} is {}x{}, the intrinsics are for {}x{}",
                f.rgb.width, f.rgb.height, self.k.width, self.k.height
            )));
        }
        Ok(f)
    }

    /// Frames after which the frontend makes a keyframe whatever the parallax (monocular modes).
    fn max_keyframe_gap(&self) -> usize {
        match self.params.keyframe_max_gap {
            g if g > 0 && self.params.mode.depth() == DepthInput::None => g,
            _ => usize::MAX,
        }
    }

    /// A frame's pyramid, its people on the grid (masked modes), its depth measurement on the
    /// grid (the modes with depth; the people's depth in it in masked modes), and its floor seeds
    /// (seeded modes).
    fn prepare(&self, f: FrameInput) -> (Pyramid, Vec<bool>, Measurement, Vec<Seed>) {
        let mode = self.params.mode;
        let people = if mode.uses_masks() {
            f.people.as_ref()
        } else {
            None
        };
        // One pass over the mask serves the people's cells and their depth.
        let share = people.map(|m| person_share(&self.grid, m));
        let human = human_grid(&self.grid, share.as_deref());
        let prior = Measurement::new(
            &self.grid,
            if mode.depth() == DepthInput::None {
                None
            } else {
                f.depth.as_ref()
            },
            share.as_deref(),
        );
        let seed = if self.params.floor_seeded() {
            ground_grid(&self.grid, &self.k, f.ground.as_ref())
        } else {
            vec![Seed::None; self.grid.len()]
        };
        (
            Pyramid::new(&f.rgb, self.pyramids.levels),
            human,
            prior,
            seed,
        )
    }

    /// Where a new keyframe's measurement turns (`SharedCorrection::slope`): about its people, or
    /// where it shows none, about the last keyframe's.
    pub(super) fn pivot(&self, prior: &Measurement) -> f64 {
        match self.states.last() {
            Some(last) if !prior.people.is_finite() => last.pivot,
            _ => prior.people,
        }
    }

    /// A new keyframe at frame `frame` with pose `cam_from_world` and depths `inv_depth`.
    fn push_keyframe(
        &mut self,
        frame: usize,
        cam_from_world: Se3,
        inv_depth: Vec<f64>,
        human: Vec<bool>,
        prior: Measurement,
        seed: Vec<Seed>,
    ) {
        let measured = median(prior.inv_depth.clone()).unwrap_or(f64::NAN);
        let pivot = self.pivot(&prior);
        self.states.push(KeyframeState {
            cam_from_world,
            inv_depth,
            prior: prior.inv_depth,
            pivot,
        });
        self.kfs.push(Keyframe {
            frame,
            human,
            measured,
            seed,
        });
    }

    /// Tracks every frame against the last keyframe (motion-only BA from a constant-velocity
    /// prediction) and makes a keyframe where the parallax grows past `keyframe_px`, the view
    /// changes by half, tracking is nearly lost, or the clip ends; each keyframe gets edges to
    /// its neighbours and a local BA over the window.
    pub(super) fn frontend(
        &mut self,
        frames: usize,
        progress: &Progress,
    ) -> Result<Frontend, SlamError> {
        let k = self.k;
        let f0 = self.load_checked(0)?;
        let (pyr, human, prior, seed) = self.prepare(f0);
        self.pyramids.insert(0, std::sync::Arc::new(pyr));
        let inv_depth = self.initial_depths(&prior, &seed, None);
        self.push_keyframe(0, Se3::IDENTITY, inv_depth, human, prior, seed);
        let mut out = Frontend {
            cam_from_world: vec![Se3::IDENTITY; frames],
            confidence: vec![0.0; frames],
            tracked: (0..frames).map(|_| None).collect(),
            parallax_samples: Vec::new(),
        };
        out.confidence[0] = 1.0;
        let pack_scale = PackedEdge::scale_for(&k);
        let mut velocity = Se3::IDENTITY;
        // The share of static grid pixels the last keyframe matched when it was made.
        let mut kf_confidence = 1.0;
        for t in 1..frames {
            progress.check()?;
            progress.step(
                0.7 * t as f64 / frames as f64,
                &format!("tracking frame {t}/{frames}, {} keyframes", self.kfs.len()),
            );
            let f = self.load_checked(t)?;
            let (pyr, human, prior, seed) = self.prepare(f);
            let last = self.kfs.len() - 1;
            let predicted = velocity * out.cam_from_world[t - 1];
            let (edge, pose) = self.track_against(last, &pyr, &human, predicted)?;
            out.parallax_samples.extend(
                motion::rotation_parallax(
                    &k,
                    &self.grid.points,
                    &edge.targets,
                    &edge.weights,
                    &self.kfs[last].human,
                )
                .map(|s| (t, s)),
            );
            let static_px = self.kfs[last].human.iter().filter(|h| !**h).count().max(1);
            let trusted = edge.trusted() as f64;
            let confidence = trusted / static_px as f64;
            // A frame that matched next to nothing says nothing of its pose (the motion-only BA
            // then fits noise: 300 m in one frame on crowd seed 2): it coasts on the motion model.
            let pose = if confidence < COAST_CONFIDENCE {
                predicted
            } else {
                pose
            };
            out.confidence[t] = confidence;
            out.cam_from_world[t] = pose;
            velocity = pose * out.cam_from_world[t - 1].inverse();
            let parallax = self
                .mean_parallax(last, &pose, &edge.targets, &edge.weights)
                .unwrap_or(f64::INFINITY);
            // The view also changes by turning: a keyframe once half of what the last one saw is
            // gone.
            if parallax > self.keyframe_px
                || confidence < VIEW_KEPT_SHARE * kf_confidence
                || confidence < LOST_CONFIDENCE
                || t - self.kfs[last].frame >= self.max_keyframe_gap()
                || t == frames - 1
            {
                out.cam_from_world[t] = self.make_keyframe(t, pose, pyr, human, (prior, seed))?;
                kf_confidence = confidence.max(MIN_KEYFRAME_CONFIDENCE);
            } else {
                out.tracked[t] = Some(PackedEdge::pack(&edge, pack_scale));
            }
        }
        Ok(out)
    }

    /// A frame's correspondences from keyframe `kf` (seeded by `predicted`) and its pose from them
    /// by motion-only BA.
    fn track_against(
        &self,
        kf: usize,
        pyr: &Pyramid,
        human: &[bool],
        predicted: Se3,
    ) -> Result<(Edge, Se3), SlamError> {
        let (targets, weights) = self.track(kf, pyr, human, &predicted)?;
        let edge = Edge {
            i: kf,
            j: usize::MAX,
            targets,
            weights,
        };
        let (pose, _) = ba::motion_only(
            &self.k,
            &self.grid,
            &self.states,
            &[(kf, &edge)],
            predicted,
            10,
            self.params.huber_px,
        );
        Ok((edge, pose))
    }

    /// Frame `t` (tracked to `pose`) as a new keyframe: depths from the measurement, else carried
    /// over from the last keyframe; edges to its neighbours, then local BAs over the window before
    /// and after its edges are re-tracked. Returns its pose after them.
    fn make_keyframe(
        &mut self,
        t: usize,
        pose: Se3,
        pyr: Pyramid,
        human: Vec<bool>,
        (prior, seed): (Measurement, Vec<Seed>),
    ) -> Result<Se3, SlamError> {
        let params = self.params;
        let warped = self
            .params
            .floor_seeded()
            .then(|| self.warped_from_last(&pose));
        let inv_depth = self.initial_depths(&prior, &seed, warped.as_deref());
        self.push_keyframe(t, pose, inv_depth, human, prior, seed);
        let new = self.kfs.len() - 1;
        self.pyramids.insert(new, std::sync::Arc::new(pyr));
        for back in 1..=params.neighbours.min(new) {
            self.add_edge(new - back, new)?;
            self.add_edge(new, new - back)?;
        }
        let from = new.saturating_sub(params.window - 1);
        self.local_ba(from, params.local_iterations);
        self.retrack(|e| e.i == new || e.j == new)?;
        self.local_ba(from, params.local_iterations);
        Ok(self.states[new].cam_from_world)
    }

    /// Edges between keyframes close in view (mean induced flow under `proximity_px`, more than
    /// half the grid inside), the closest first and at most `proximity_edges` per keyframe.
    pub(super) fn add_proximity_edges(&mut self) -> Result<(), SlamError> {
        let n = self.kfs.len();
        let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
        for a in 0..n {
            for b in a + self.params.neighbours + 1..n {
                let seeds = self.induced(a, &self.states[b].cam_from_world);
                let inside = seeds.iter().filter(|s| s.is_some()).count();
                if inside * 2 < seeds.len() {
                    continue;
                }
                let mean = seeds
                    .iter()
                    .zip(&self.grid.points)
                    .filter_map(|(s, p)| s.map(|s| (s - *p).length()))
                    .sum::<f64>()
                    / inside.max(1) as f64;
                if mean < self.proximity_px {
                    candidates.push((mean, a, b));
                }
            }
        }
        // A rotating camera sees the same wall from every keyframe, and all pairs would make the
        // global BA quadratic in the keyframes.
        candidates.sort_by(|x, y| x.0.total_cmp(&y.0));
        let mut extra = vec![0usize; n];
        for (_, a, b) in candidates {
            if extra[a] < self.params.proximity_edges && extra[b] < self.params.proximity_edges {
                self.add_edge(a, b)?;
                self.add_edge(b, a)?;
                extra[a] += 1;
                extra[b] += 1;
            }
        }
        Ok(())
    }

    /// Every edge re-tracked from the current estimate, then the global BA over all keyframes
    /// (the first held), the depth measurement's re-fits each followed by another, and the
    /// keyframes' measurement scales re-centred. Where the frontend's frames show the camera does
    /// not translate, the measurement's slope is put back to 0 and held.
    pub(super) fn global_ba(
        &mut self,
        front: &Frontend,
        progress: &Progress,
    ) -> Result<(), SlamError> {
        let params = self.params;
        let n = self.kfs.len();
        // Without translation the flow sees no depth, and the slope the local BAs solved fitted the
        // flow's noise (pan seed 2: κ 0.20 on disparity priors, ATE-SE(3) 13.9 → 19.3 %; 0.44 on
        // metric ones, 15.2 → 69 %).
        let frames = front.cam_from_world.len();
        if self.ba.depth_slope
            && !self
                .motion(frames, &front.parallax_samples)
                .sequence
                .translates()
        {
            self.ba.depth_slope = false;
            self.shared.slope = 0.0;
        }
        self.retrack(|_| true)?;
        let all_free: Vec<bool> = (0..n).map(|i| i > 0).collect();
        let depth_free = vec![true; n];
        let frames = self.motion_prior_frames();
        // The keyframes' measurement scales stay as the local BAs left them: each was solved
        // against its neighbours, and freed over the whole graph they let the flow's slow scale
        // drift bend a long path (long: 2.7 mm ATE-Sim(3) held, 10.4 mm freed).
        let global = BaParams {
            iterations: params.global_iterations,
            keyframe_scale: false,
            ..self.ba
        };
        let rounds = if params.mode.depth() == DepthInput::None {
            0
        } else {
            params.depth_refit_rounds
        };
        for round in 0..=rounds {
            if round > 0 {
                refit_depth_measurement(
                    &mut self.states,
                    &self.kfs,
                    &self.grid,
                    &self.shared,
                    params.depth_refit,
                );
            }
            let problem = ba::BaProblem {
                k: &self.k,
                grid: &self.grid,
                edges: &self.edges,
                pose_free: &all_free,
                depth_free: &depth_free,
                params: &global,
                frames: &frames,
            };
            ba::bundle_adjust(&problem, &mut self.states, &mut self.shared);
            progress.check()?;
        }
        if params.keyframe_scale && params.mode.depth() != DepthInput::None {
            recentre_scale(&mut self.states, &self.kfs);
        }
        Ok(())
    }

    /// Every frame's pose: keyframes from the BA; the others by motion-only BA against the
    /// keyframe before (the frontend's correspondences) and after (tracked now), started from the
    /// frontend's pose relative to the keyframe before.
    pub(super) fn place_frames(
        &self,
        front: &mut Frontend,
        progress: &Progress,
    ) -> Result<Vec<Se3>, SlamError> {
        let frames = front.cam_from_world.len();
        let n = self.kfs.len();
        let mut cam_from_world = front.cam_from_world.clone();
        for (kf, state) in self.kfs.iter().zip(&self.states) {
            cam_from_world[kf.frame] = state.cam_from_world;
        }
        let before = &front.cam_from_world;
        for t in 0..frames {
            let Some(packed) = front.tracked[t].take() else {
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
            let start =
                before[t] * before[self.kfs[a].frame].inverse() * self.states[a].cam_from_world;
            let mut obs: Vec<(usize, Edge)> = vec![(a, edge_a)];
            if a + 1 < n {
                let f = (self.pyramids.load)(t)?;
                let (pyr, human, ..) = self.prepare(f);
                let (targets, weights) = self.track(a + 1, &pyr, &human, &start)?;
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
                &self.k,
                &self.grid,
                &self.states,
                &refs,
                start,
                10,
                self.params.huber_px,
            );
            cam_from_world[t] = pose;
        }
        Ok(cam_from_world)
    }

    /// The result: poses as world_from_cam, the camera's motion classified from the parallax
    /// of every frame and edge, and — without a depth measurement on a camera that does not
    /// translate (`StaticMotion::Hold`) — the translation held at the origin and no depths.
    pub(super) fn result(self, cam_from_world: &[Se3], front: Frontend) -> SlamResult {
        let (k, params) = (&self.k, self.params);
        let frames = cam_from_world.len();
        let measured = params.mode.depth() != DepthInput::None && params.depth_weight > 0.0;
        let field_solved = params.depth_field && measured;
        let mut world_from_cam: Vec<Se3> = cam_from_world.iter().map(|t| t.inverse()).collect();
        let mut parallax_samples = front.parallax_samples;
        for e in &self.edges {
            let (Some(a), Some(b)) = (self.kfs.get(e.i), self.kfs.get(e.j)) else {
                continue;
            };
            parallax_samples.extend(
                motion::rotation_parallax(k, &self.grid.points, &e.targets, &e.weights, &a.human)
                    .map(|s| (a.frame.max(b.frame), s)),
            );
        }
        let motion = self.motion(frames, &parallax_samples);
        let mut keyframe_inv_depth: Vec<Vec<f64>> =
            self.states.iter().map(|s| s.inv_depth.clone()).collect();
        // Without a depth measurement, a camera that does not translate leaves depth and
        // translation unobservable: what the BA made of them is noise, and would show as a sheet
        // of a scene and a camera wandering on a tripod.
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
        let depth_field_range_pct = field_solved.then(|| self.field_range_pct());
        // The floor seeds are metric as the bodies are: every keyframe's depths against its seed
        // say how far the SLAM's units are from metres.
        let floor_scale = median(
            self.kfs
                .iter()
                .zip(&self.states)
                .filter_map(|(kf, st)| seed_ratio(kf, st))
                .collect(),
        )
        .filter(|s| !translation_held && *s > 0.0);
        SlamResult {
            world_from_cam,
            keyframes: self.kfs.iter().map(|kf| kf.frame).collect(),
            keyframe_inv_depth,
            motion,
            translation_held,
            grid_width: self.grid.width,
            grid_height: self.grid.height,
            confidence: front.confidence,
            edges: self.edges.len(),
            metric: params.mode.depth() != DepthInput::None,
            depth_field: field_solved.then_some(self.shared.field),
            depth_field_range_pct,
            depth_slope: (measured && self.ba.depth_slope).then_some(self.shared.slope),
            floor_scale,
        }
    }

    /// How the camera moved over `frames` frames, from the parallax samples (frame, sample).
    fn motion(
        &self,
        frames: usize,
        parallax_samples: &[(usize, motion::ParallaxSample)],
    ) -> motion::MotionSummary {
        motion::classify(
            frames,
            parallax_samples,
            &motion::MotionParams {
                window: self.params.motion_window,
                parallax_px: self.params.motion_parallax_px,
                static_px: self.params.motion_static_px,
                translating_share: MOTION_TRANSLATING_SHARE,
            },
        )
    }

    /// The shared field's effect on depth over the grid, lowest and highest, in percent: the
    /// corrected inverse depth is e^(c·φ) times the measured one, so depth × e^(−c·φ).
    fn field_range_pct(&self) -> [f64; 2] {
        let pct = |phi: &[f64; ba::FIELD_TERMS]| {
            100.0 * (self.shared.apply(1.0, f64::NAN, 0.0, phi).recip() - 1.0)
        };
        self.grid
            .field_basis
            .iter()
            .map(pct)
            .fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], v| {
                [lo.min(v), hi.max(v)]
            })
    }
}
