//! Human-aware depth calibration (paper §3.2.2) on synthetic sequences: exactness with exact
//! priors, accuracy with the default simulated priors on every scenario, per-frame against global
//! on drifting depth, what λ does, and the errors.

mod common;

use std::path::Path;

use synchmr::body::BodyModel;
use synchmr::calibrate::{self, CalibrateParams, CalibrationMode};
use synchmr::core::{BodyTrack, DepthMap, InstanceMask, Progress};
use synchmr::eval::metrics::DepthAccumulator;
use synchmr::io::folders::Sequence;
use synchmr::synth::{Scenario, SimPriorsConfig, SynthOptions, generate};

struct Data {
    seq: Sequence,
    depth: Vec<DepthMap>,
    masks: Vec<InstanceMask>,
    bodies: Vec<BodyTrack>,
    truth: (f64, f64),
}

fn make(dir: &Path, scenario: Scenario, frames: usize, priors: SimPriorsConfig, seed: u64) -> Data {
    let mut o = SynthOptions::new(scenario, seed);
    o.frames = frames;
    o.priors = priors;
    generate(o, dir, &|_, _| {}).unwrap();
    let seq = Sequence::open(dir).unwrap();
    let depth = (0..frames).map(|i| seq.prior_depth(i).unwrap()).collect();
    let masks = (0..frames).map(|i| seq.prior_masks(i).unwrap()).collect();
    let bodies = seq.prior_bodies_cam().unwrap();
    let t: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("gt/depth_prior_truth.json")).unwrap(),
    )
    .unwrap();
    Data {
        seq,
        depth,
        masks,
        bodies,
        truth: (
            t["scale"].as_f64().unwrap(),
            t["offset_m"].as_f64().unwrap(),
        ),
    }
}

/// The people's observations of `d` (S_nt, as the calibrate stage gathers them).
fn observations(d: &Data, p: &CalibrateParams, model: &BodyModel) -> Vec<calibrate::Observation> {
    calibrate::observe(
        &d.seq.intrinsics(),
        &d.depth,
        &d.masks,
        &d.bodies,
        model,
        &[],
        p.edge_reject,
        &Progress::none(),
    )
    .unwrap()
}

fn solve(d: &Data, p: &CalibrateParams) -> calibrate::Calibration {
    let obs = observations(d, p, &BodyModel::bundled().unwrap());
    calibrate::calibrate(&obs, d.depth.len(), p, &Progress::none()).unwrap()
}

/// The calibration the pipeline runs by default: the people and their floor (E_floor), and the
/// floor's observations it used.
fn solve_with_floor(d: &Data, p: &CalibrateParams) -> (calibrate::Calibration, usize) {
    let model = BodyModel::bundled().unwrap();
    let obs = observations(d, p, &model);
    let floors = synchmr::humans::ground::floor_in_cameras(&model, &d.bodies, d.depth.len(), 30.0);
    let frames = calibrate::Frames {
        count: d.depth.len(),
        load: &|t| Ok((d.depth[t].clone(), d.masks[t].clone())),
    };
    let k = d.seq.intrinsics();
    let floor = calibrate::observe_floor(&k, &frames, &floors, &[], &Progress::none()).unwrap();
    let cal =
        calibrate::calibrate_with_floor(&obs, &floor, d.depth.len(), p, &Progress::none()).unwrap();
    (cal, floor.len())
}

fn depth_quality(d: &Data, cal: &calibrate::Calibration) -> (f64, f64) {
    let mut acc = DepthAccumulator::default();
    for (i, prior) in d.depth.iter().enumerate() {
        acc.add(
            &calibrate::apply(cal, i, prior),
            &d.seq.gt_depth(i).unwrap(),
            None,
        );
    }
    let s = acc.finish().unwrap();
    (s.delta1, s.rel)
}

#[test]
fn exact_priors_give_back_scale_and_offset_to_half_a_percent() {
    for (scenario, seed) in [
        (Scenario::Orbit, 3),
        (Scenario::Pan, 5),
        (Scenario::Selfie, 7),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let d = make(dir.path(), scenario, 16, SimPriorsConfig::exact(), seed);
        for mode in [CalibrationMode::Global, CalibrationMode::PerFrame] {
            let cal = solve(
                &d,
                &CalibrateParams {
                    mode,
                    ..Default::default()
                },
            );
            let (s, o) = d.truth;
            assert!(
                (cal.scale - s).abs() / s < 0.005,
                "{scenario:?} {mode:?}: scale {} vs {s}",
                cal.scale
            );
            // The offset to 0.5 % of the scene depth it acts on (o* itself can be near zero).
            assert!(
                (cal.offset_m - o).abs() < 0.005 * 3.0,
                "{scenario:?} {mode:?}: offset {} vs {o}",
                cal.offset_m
            );
            assert!(cal.energies_after.total < 1e-6 * cal.energies_before.total.max(1e-9));
        }
    }
}

/// On the first milestone's priors (assets/priors/affine.json) the depth prior is the truth under
/// one affine map and a warp, so the calibration's own map recovers it: the mechanics, to δ1 0.95.
#[test]
fn affine_priors_calibrate_to_delta1_095_and_rel_008_on_every_scenario() {
    let mut table =
        String::from("scenario  s*      s       o*      o       prior REL  prior δ1  REL    δ1\n");
    for scenario in Scenario::ALL {
        let dir = tempfile::tempdir().unwrap();
        let d = make(dir.path(), scenario, 60, SimPriorsConfig::affine(), 1);
        let cal = solve(&d, &CalibrateParams::default());
        let (d1, rel) = depth_quality(&d, &cal);
        let mut raw = DepthAccumulator::default();
        for (i, p) in d.depth.iter().enumerate() {
            raw.add(p, &d.seq.gt_depth(i).unwrap(), None);
        }
        let raw = raw.finish().unwrap();
        table.push_str(&format!(
            "{:<9} {:.3}  {:.3}  {:+.3}  {:+.3}  {:.3}      {:.3}     {:.3}  {:.3}\n",
            scenario.name(),
            d.truth.0,
            cal.scale,
            d.truth.1,
            cal.offset_m,
            raw.rel,
            raw.delta1,
            rel,
            d1
        ));
        assert!(
            d1 >= 0.95 && rel <= 0.08,
            "{scenario:?}: δ1 {d1}, REL {rel}\n{table}"
        );
        assert!(
            raw.rel > 0.2,
            "{scenario:?}: the prior was too easy (REL {})",
            raw.rel
        );
    }
    println!("{table}");
}

/// On the default priors (real networks' errors, docs/SYNTH.md) no affine map fits the whole
/// scene. The default calibration (the people and their floor) against the raw prior, the people
/// alone (the paper's two terms) and the best affine map of the sequence to the truth
/// (`priors.depth.*_affine`, an oracle fitted in least squares, so that a map fitted otherwise can
/// have a lower REL: pan's); REL / δ1 each.
#[test]
fn default_priors_calibrate_towards_the_best_affine_map_on_every_scenario() {
    use synchmr::eval::report::evaluate_priors;
    let mut table =
        String::from("scenario  prior          people alone   people + floor  best affine\n");
    let mut rows = Vec::new();
    for scenario in Scenario::ALL {
        let dir = tempfile::tempdir().unwrap();
        let d = make(dir.path(), scenario, 60, SimPriorsConfig::default(), 1);
        let p = CalibrateParams::default();
        let people = depth_quality(&d, &solve(&d, &p));
        let floor = depth_quality(&d, &solve_with_floor(&d, &p).0);
        let m = evaluate_priors(&d.seq).unwrap();
        let get = |k: &str| m.get_f64(k).unwrap();
        let raw = (get("priors.depth.delta1"), get("priors.depth.rel"));
        let best = (
            get("priors.depth.delta1_affine"),
            get("priors.depth.rel_affine"),
        );
        let cell = |(d1, rel): (f64, f64)| format!("{rel:.3} / {d1:.3}  ");
        table.push_str(&format!(
            "{:<9} {} {} {}  {}\n",
            scenario.name(),
            cell(raw),
            cell(people),
            cell(floor),
            cell(best)
        ));
        rows.push((scenario, raw, floor, best));
    }
    println!("{table}");
    // Measured (seed 1, 60 frames), REL / δ1: prior → people + floor → best affine map:
    // orbit 0.299 / 0.508 → 0.173 / 0.622 → 0.111 / 0.851, pan 0.307 / 0.532 → 0.142 / 0.834 →
    // 0.148 / 0.804, selfie 0.259 / 0.613 → 0.187 / 0.582 → 0.130 / 0.876, crowd 0.261 / 0.548 →
    // 0.115 / 0.887 → 0.106 / 0.910, long 0.256 / 0.572 → 0.133 / 0.787 → 0.118 / 0.822, static
    // 0.297 / 0.441 → 0.198 / 0.510 → 0.108 / 0.908. The people alone: δ1 0.186 on pan, 0.336 on
    // static, below the raw prior's. What the old test asked on the affine priors (δ1 ≥ 0.95, REL ≤
    // 0.08) is the test above.
    for (scenario, raw, (d1, rel), best) in rows {
        assert!(
            rel < 0.8 * raw.1 && rel < 2.0 * best.1 && d1 > best.0 - 0.45,
            "{scenario:?}: REL {rel:.3}, δ1 {d1:.3}\n{table}"
        );
    }
}

#[test]
fn per_frame_mode_beats_global_when_the_depth_prior_drifts() {
    let dir = tempfile::tempdir().unwrap();
    let mut priors = SimPriorsConfig::default();
    priors.depth.drift_per_frame = 0.05;
    let d = make(dir.path(), Scenario::Orbit, 60, priors, 11);
    let global = solve(&d, &CalibrateParams::default());
    let per_frame = solve(
        &d,
        &CalibrateParams {
            mode: CalibrationMode::PerFrame,
            ..Default::default()
        },
    );
    let (g1, grel) = depth_quality(&d, &global);
    let (p1, prel) = depth_quality(&d, &per_frame);
    println!(
        "drifting prior (5 %/frame random walk): global REL {grel:.4} δ1 {g1:.4}; per-frame REL {prel:.4} δ1 {p1:.4}"
    );
    assert!(
        prel < grel && p1 >= g1,
        "per-frame REL {prel} δ1 {p1} vs global REL {grel} δ1 {g1}"
    );
    // The per-frame scales follow the drift: they vary along the sequence.
    let spread = per_frame
        .per_frame
        .iter()
        .map(|p| p[0])
        .fold(f64::MIN, f64::max)
        - per_frame
            .per_frame
            .iter()
            .map(|p| p[0])
            .fold(f64::MAX, f64::min);
    assert!(spread > 0.02, "{spread}");
}

#[test]
fn lambda_moves_the_solution_when_body_depths_are_biased_but_sizes_are_right() {
    let dir = tempfile::tempdir().unwrap();
    let mut d = make(
        dir.path(),
        Scenario::Orbit,
        30,
        SimPriorsConfig::exact(),
        13,
    );
    // Push every body 10 % further along its viewing ray: same shape (size right), wrong depth.
    let model = BodyModel::bundled().unwrap();
    for t in d.bodies.iter_mut() {
        for p in t.params.iter_mut() {
            let c = model.pelvis(&p.betas);
            let pelvis = p.transl + c;
            p.transl = pelvis * 1.1 - c;
        }
    }
    let at = |lambda: f64| {
        solve(
            &d,
            &CalibrateParams {
                lambda,
                outlier_mads: 0.0,
                ..Default::default()
            },
        )
    };
    let (c0, c1, c10) = (at(0.0), at(1.0), at(10.0));
    // E_depth alone follows the biased meshes: 10 % too deep.
    assert!((c0.scale * 3.0 + c0.offset_m) / (d.truth.0 * 3.0 + d.truth.1) > 1.05);
    // E_size changes the solution, more with larger λ.
    let moved =
        |c: &calibrate::Calibration| (c.scale - c0.scale).abs() + (c.offset_m - c0.offset_m).abs();
    assert!(
        moved(&c1) > 1e-3 && moved(&c10) > moved(&c1),
        "λ=1 moved {}, λ=10 moved {}",
        moved(&c1),
        moved(&c10)
    );
    println!(
        "λ=0: s {:.4} o {:.4}; λ=1: s {:.4} o {:.4}; λ=10: s {:.4} o {:.4}; truth s {:.4} o {:.4}",
        c0.scale, c0.offset_m, c1.scale, c1.offset_m, c10.scale, c10.offset_m, d.truth.0, d.truth.1
    );
}

#[test]
fn bad_inputs_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = make(dir.path(), Scenario::Pan, 4, SimPriorsConfig::exact(), 2);
    let model = BodyModel::bundled().unwrap();
    let k = d.seq.intrinsics();
    let observe = |depth: &[DepthMap], masks: &[InstanceMask], bodies: &[BodyTrack]| {
        calibrate::observe(
            &k,
            depth,
            masks,
            bodies,
            &model,
            &[],
            0.25,
            &Progress::none(),
        )
    };
    // Nobody in any frame.
    let empty: Vec<InstanceMask> = d
        .masks
        .iter()
        .map(|m| InstanceMask::empty(m.0.width, m.0.height))
        .collect();
    let obs = observe(&d.depth, &empty, &d.bodies).unwrap();
    let e = calibrate::calibrate(&obs, 4, &CalibrateParams::default(), &Progress::none())
        .unwrap_err()
        .to_string();
    assert!(e.contains("no frame has a person"), "{e}");
    // All-NaN depth.
    let mut nan = d.depth.clone();
    nan[2].data.iter_mut().for_each(|v| *v = f32::NAN);
    assert!(
        observe(&nan, &d.masks, &d.bodies)
            .unwrap_err()
            .to_string()
            .contains("frame 2: the depth map has no finite value")
    );
    // Masks of the wrong size.
    let mut small = d.masks.clone();
    small[1] = InstanceMask::empty(10, 10);
    let e = observe(&d.depth, &small, &d.bodies)
        .unwrap_err()
        .to_string();
    assert!(e.contains("frame 1: the mask is (10, 10) pixels"), "{e}");
    let e = observe(&d.depth[..3], &d.masks, &d.bodies)
        .unwrap_err()
        .to_string();
    assert!(e.contains("3 depth maps but 4 masks"), "{e}");
    let bad = CalibrateParams {
        lambda: f64::NAN,
        ..Default::default()
    };
    let obs = observe(&d.depth, &d.masks, &d.bodies).unwrap();
    assert!(
        calibrate::calibrate(&obs, 4, &bad, &Progress::none())
            .unwrap_err()
            .to_string()
            .contains("calibrate.lambda")
    );
}

/// A disparity prior (1/D affine in 1/depth, as Depth Anything and MiDaS give): disparity space
/// gives its (a, b) back and the truth's depth; depth space's (s, o) fits it only to first order.
#[test]
fn disparity_space_calibrates_an_inverse_depth_prior_exactly_where_depth_space_cannot() {
    use synchmr::calibrate::CalibrationSpace;
    let dir = tempfile::tempdir().unwrap();
    let mut d = make(dir.path(), Scenario::Orbit, 16, SimPriorsConfig::exact(), 3);
    let (a, b) = (0.5, 0.05);
    // 1/truth = a / D + b: D = a / (1/truth − b), every truth below 1/b = 20 m.
    d.depth = (0..d.depth.len())
        .map(|i| {
            d.seq
                .gt_depth(i)
                .unwrap()
                .map(|z| (a / (1.0 / *z as f64 - b)) as f32)
        })
        .collect();
    let solve_in = |space| {
        solve(
            &d,
            &CalibrateParams {
                space,
                ..Default::default()
            },
        )
    };
    let disp = solve_in(CalibrationSpace::Disparity);
    assert_eq!(disp.space, CalibrationSpace::Disparity);
    assert!(
        (disp.scale - a).abs() / a < 0.005,
        "a {} vs {a}",
        disp.scale
    );
    assert!(
        (disp.offset_m - b).abs() < 0.005 * a,
        "b {} vs {b}",
        disp.offset_m
    );
    let (delta1, rel) = depth_quality(&d, &disp);
    let depth = solve_in(CalibrationSpace::Depth);
    let (delta1_depth, rel_depth) = depth_quality(&d, &depth);
    eprintln!(
        "disparity space δ1 {delta1:.3} REL {rel:.4}; depth space δ1 {delta1_depth:.3} REL {rel_depth:.4}"
    );
    assert!(delta1 > 0.999 && rel < 0.005, "δ1 {delta1}, REL {rel}");
    assert!(
        rel_depth > 4.0 * rel,
        "depth space REL {rel_depth} vs disparity {rel}"
    );
    // Auto picks disparity for an inverse-relative prior only.
    assert_eq!(
        CalibrationSpace::Auto.for_prior("inverse-relative"),
        CalibrationSpace::Disparity
    );
    assert_eq!(
        CalibrationSpace::Auto.for_prior("relative"),
        CalibrationSpace::Depth
    );
}

/// The realistic priors (assets/priors/realistic.json: each object's depth off by its own 10–20 %,
/// far depth compressed) calibrated by the people alone are right on them and off on the rest of
/// the scene; the people's floor (E_floor, src/calibrate/floor.rs) brings the prior's floor, the
/// scene's largest surface, towards the plane the bodies stand on, and the scene's depth with it.
#[test]
fn the_peoples_floor_calibrates_the_scene_the_people_alone_leave_off() {
    let dir = tempfile::tempdir().unwrap();
    let d = make(
        dir.path(),
        Scenario::Crowd,
        60,
        common::realistic_priors(),
        1,
    );
    let p = CalibrateParams::default();
    let (with, floor_frames) = solve_with_floor(&d, &p);
    assert!(floor_frames > 50, "{floor_frames} frames with a floor");
    let people = solve(&d, &p);
    let (off, _) = solve_with_floor(
        &d,
        &CalibrateParams {
            floor_weight: 0.0,
            ..p.clone()
        },
    );
    assert_eq!(off, people, "floor_weight 0 is the people alone");
    let (d1_people, rel_people) = depth_quality(&d, &people);
    let (d1_floor, rel_floor) = depth_quality(&d, &with);
    let report = with.floor.expect("a floor term");
    eprintln!(
        "crowd seed 1, realistic priors: δ1 {d1_people:.3} → {d1_floor:.3}, REL {rel_people:.3} → {rel_floor:.3}; floor / prior {:.3} → {:.3} over {} of {} pixels",
        report.ratio_before, report.ratio_after, report.kept, report.candidates
    );
    // Measured: δ1 0.654 → 0.887, REL 0.179 → 0.115; floor / prior 1.183 → 1.047.
    assert!(with.energies_after.e_floor > 0.0 && people.energies_after.e_floor == 0.0);
    assert!(
        (report.ratio_after - 1.0).abs() < 0.5 * (report.ratio_before - 1.0).abs(),
        "{report:?}"
    );
    assert!(
        d1_floor > 0.8 && d1_floor > d1_people + 0.15 && rel_floor < rel_people - 0.04,
        "δ1 {d1_people:.3} → {d1_floor:.3}, REL {rel_people:.3} → {rel_floor:.3}"
    );
}
