//! SLAM against the ground truth of small synthetic sequences with the default simulated priors
//! (noisy calibrated depth, imperfect masks), through the pipeline as `synchmr run` runs it.
//! The full numbers for every scenario and mode at 512×384 are `synchmr ablate`'s (docs/SLAM.md).

mod common;

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use synchmr::eval::metrics::{TrajectoryReport, compare_trajectories};
use synchmr::io::folders::{Reconstruction, Sequence};
use synchmr::pipeline::{Config, Pipeline};
use synchmr::synth::{Scenario, SynthOptions, generate};

/// Seed 1 is the project's default seed (`synchmr synth`); the metric scale comes from the
/// calibration, whose error on a short, low-resolution clip varies by seed (2–11 % at 320×240 and
/// 64 frames over seeds 1–3), so the test fixes one.
fn sequence(dir: &Path, scenario: Scenario, frames: usize) -> Sequence {
    let mut o = SynthOptions::new(scenario, 1);
    o.frames = frames;
    (o.width, o.height) = (320, 240);
    generate(o, dir, &|_, _| {}).unwrap();
    Sequence::open(dir).unwrap()
}

fn slam(seq: &Sequence, out: &Path, mode: &str) -> TrajectoryReport {
    slam_with(seq, out, &[format!("slam.mode={mode}")])
}

fn slam_with(seq: &Sequence, out: &Path, sets: &[String]) -> TrajectoryReport {
    let config = Config::from_sources(&[], sets).unwrap();
    Pipeline::new(&seq.root, out, config)
        .unwrap()
        .run(None, Arc::new(|_| {}), Arc::new(AtomicBool::new(false)))
        .unwrap();
    let est = Reconstruction::open(out)
        .unwrap()
        .cameras()
        .unwrap()
        .expect("cameras.tum");
    assert_eq!(est.len(), seq.frame_count());
    compare_trajectories(&est, &seq.gt_cameras().unwrap(), 0.01).unwrap()
}

fn pct(r: &TrajectoryReport) -> (f64, f64) {
    (
        100.0 * r.ate_sim3.stats.rmse / r.gt_path_length_m,
        100.0 * r.ate_se3.stats.rmse / r.gt_path_length_m,
    )
}

#[test]
fn human_aware_metric_slam_tracks_a_handheld_camera_to_a_percent_and_in_metres() {
    let dir = tempfile::tempdir().unwrap();
    let seq = sequence(&dir.path().join("seq"), Scenario::Orbit, 64);
    let full = slam(&seq, &dir.path().join("out"), "rgb-calibrated-mask");
    let (sim3, se3) = pct(&full);
    eprintln!(
        "orbit full: sim3 {sim3:.2} %, se3 {se3:.2} %, scale {:.3}",
        full.scale
    );
    assert!(sim3 < 1.0, "ATE-Sim(3) {sim3:.2} % of the path");
    assert!(se3 < 3.0, "ATE-SE(3) {se3:.2} % of the path");
    assert!((full.scale - 1.0).abs() < 0.05, "scale {}", full.scale);
    // Without depth the SLAM is up to scale; the stage takes the scale from the people.
    let mono = slam(&seq, &dir.path().join("out"), "rgb-mask");
    let (mono_sim3, mono_se3) = pct(&mono);
    eprintln!(
        "orbit rgb-mask: sim3 {mono_sim3:.2} %, se3 {mono_se3:.2} %, scale {:.3}",
        mono.scale
    );
    let info: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("out/stages/slam/slam.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(info["metric"], false);
    // An orbit translates: the class says so, and the monocular estimate is kept.
    assert_eq!(
        info["motion"]["sequence"], "translating",
        "{}",
        info["motion"]
    );
    assert_eq!(info["translation_held"], false);
    let s = info["scale_from_people"]
        .as_f64()
        .expect("a scale from the people");
    assert!(s > 0.0 && mono_sim3 < 1.0, "{info}");
    assert!(
        (mono.scale - 1.0).abs() < 0.1,
        "scale after fitting it to the people: {}",
        mono.scale
    );
}

#[test]
fn masks_keep_a_person_filling_the_frame_out_of_the_camera_motion() {
    let dir = tempfile::tempdir().unwrap();
    let seq = sequence(&dir.path().join("seq"), Scenario::Selfie, 48);
    let full = slam(&seq, &dir.path().join("out"), "rgb-calibrated-mask");
    let unmasked = slam(&seq, &dir.path().join("out"), "rgb-depth");
    let ((a, _), (b, _)) = (pct(&full), pct(&unmasked));
    eprintln!("selfie: masked {a:.2} %, unmasked {b:.2} %");
    // 0.95 % before the BA's motion prior, 1.16 % with it: the walker fills most of this small
    // clip's keyframes, and the ones that see under 5 % of the scene now keep to constant
    // velocity while the carried camera bobs with the gait (on the five seeds at 512 × 384 the
    // prior lowered selfie's worst run, 4.55 → 4.01 %; docs/SLAM.md).
    assert!(a < 1.5, "masked ATE-Sim(3) {a:.2} %");
    assert!(
        b > 2.0 * a,
        "the person should pull the unmasked camera: {b:.2} % vs {a:.2} %"
    );
}

/// The motion class of slam.json, and whether the translation was held (`slam.static_motion`).
fn motion_of(out: &Path) -> (String, bool) {
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("stages/slam/slam.json")).unwrap())
            .unwrap();
    (
        info["motion"]["sequence"].as_str().unwrap().to_owned(),
        info["translation_held"].as_bool().unwrap(),
    )
}

/// Largest angle between the estimated and the true rotation from frame 0, degrees.
fn rotation_drift_deg(seq: &Sequence, out: &Path) -> f64 {
    let est = Reconstruction::open(out)
        .unwrap()
        .cameras()
        .unwrap()
        .unwrap();
    let gt = seq.gt_cameras().unwrap();
    let (e0, g0) = (
        est.world_from_cam[0].rotation,
        gt.world_from_cam[0].rotation,
    );
    est.world_from_cam
        .iter()
        .zip(&gt.world_from_cam)
        .map(|(e, g)| {
            synchmr::core::rotation::angle_between(
                e0.inverse() * e.rotation,
                g0.inverse() * g.rotation,
            )
            .to_degrees()
        })
        .fold(0.0, f64::max)
}

#[test]
fn a_camera_that_does_not_translate_is_classified_and_held_in_place_without_depth() {
    let dir = tempfile::tempdir().unwrap();
    // A tripod, and a pan with a few centimetres of handheld translation.
    for (scenario, class) in [(Scenario::Static, "static"), (Scenario::Pan, "rotation")] {
        let seq = sequence(&dir.path().join(scenario.name()), scenario, 40);
        let out = dir.path().join(format!("{}-mono", scenario.name()));
        let mono = slam(&seq, &out, "rgb-mask");
        let (motion, held) = motion_of(&out);
        let drift = rotation_drift_deg(&seq, &out);
        eprintln!(
            "{}: {motion}, held {held}, ATE-SE(3) {:.3} m, rotation drift {drift:.2}°",
            scenario.name(),
            mono.ate_se3.stats.rmse
        );
        assert_eq!((motion.as_str(), held), (class, true));
        let est = Reconstruction::open(&out)
            .unwrap()
            .cameras()
            .unwrap()
            .unwrap();
        assert!(
            est.world_from_cam
                .iter()
                .all(|g| g.translation.length() == 0.0)
        );
        // Where the camera stood, to its handheld shake; turned as it truly turned.
        assert!(
            mono.ate_se3.stats.rmse < 0.03,
            "{}",
            mono.ate_se3.stats.rmse
        );
        assert!(drift < 1.0, "rotation drift {drift:.2}°");
        // With the calibrated depth the SLAM is metric and keeps its own estimate.
        let out = dir.path().join(format!("{}-full", scenario.name()));
        slam(&seq, &out, "rgb-calibrated-mask");
        assert_eq!(motion_of(&out), (class.to_owned(), false));
    }
}

/// A disparity prior (Depth Anything's kind) calibrated by the people is right at their depth and
/// off in slope about it, the scene nearer and farther extrapolated: the SLAM solves that slope
/// (`slam.depth_slope = auto` turns it on for a disparity calibration) and its metric scale is the
/// people's, not the scene's bias. On the first milestone's priors, whose disparity is the truth's
/// under one affine map, so that the slope is the only error: on the default priors each surface's
/// own error adds to it (orbit seed 1: scale error 0.122 with the slope; docs/MODELS.md measures
/// them over seeds).
#[test]
fn a_disparity_prior_takes_its_metric_scale_from_the_people_not_from_the_scene() {
    let dir = tempfile::tempdir().unwrap();
    let mut o = SynthOptions::new(Scenario::Orbit, 1);
    o.frames = 64;
    (o.width, o.height) = (320, 240);
    o.priors = synchmr::synth::SimPriorsConfig::affine();
    o.priors.depth.kind = synchmr::synth::priors::DepthPriorKind::Disparity;
    generate(o, &dir.path().join("seq"), &|_, _| {}).unwrap();
    let seq = Sequence::open(&dir.path().join("seq")).unwrap();
    // The people's floor would also move the scale (the next test): off, to see the slope alone.
    let gauge_off = "slam.floor_gauge=false".to_string();
    let turned = slam_with(
        &seq,
        &dir.path().join("out"),
        std::slice::from_ref(&gauge_off),
    );
    let held = slam_with(
        &seq,
        &dir.path().join("out"),
        &["slam.depth_slope=never".to_string(), gauge_off],
    );
    let (turned_err, held_err) = ((turned.scale - 1.0).abs(), (held.scale - 1.0).abs());
    eprintln!(
        "orbit, disparity prior: scale error {turned_err:.3} with the slope, {held_err:.3} without; ATE-SE(3) {:.2} / {:.2} %",
        pct(&turned).1,
        pct(&held).1
    );
    assert!(turned_err < 0.05, "scale {} with the slope", turned.scale);
    assert!(
        held_err > 2.0 * turned_err,
        "the scene's bias should set the scale without the slope: {held_err:.3} vs {turned_err:.3}"
    );
    let slope = |out: &Path| -> serde_json::Value {
        let info: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("stages/slam/slam.json")).unwrap(),
        )
        .unwrap();
        info["depth_slope"].clone()
    };
    assert!(
        slope(&dir.path().join("out")).is_null(),
        "never: not solved"
    );
    slam_with(&seq, &dir.path().join("out"), &[]);
    assert!(slope(&dir.path().join("out")).is_f64(), "auto: solved");
    // A camera that only turns shows no depth: the slope is held at 0 and reported as not solved.
    // (At 32 and 60 frames pan's sweep is fast enough to lose tracking at the start, and the
    // parallax of the lost frames classifies it as translating; at its default 120 it turns.)
    let mut o = SynthOptions::new(Scenario::Pan, 1);
    (o.width, o.height) = (320, 240);
    o.priors.depth.kind = synchmr::synth::priors::DepthPriorKind::Disparity;
    generate(o, &dir.path().join("pan"), &|_, _| {}).unwrap();
    let pan = Sequence::open(&dir.path().join("pan")).unwrap();
    slam_with(&pan, &dir.path().join("pan-out"), &[]);
    assert!(slope(&dir.path().join("pan-out")).is_null());
}

/// The realistic priors (assets/priors/realistic.json: each object's depth off by its own 10–20 %,
/// far depth compressed, bodies whose errors persist) calibrated by the people are right on them
/// and off on the scene, whose scale the SLAM takes. The people's floor against the keyframes'
/// depths (`slam.floor_gauge`, src/slam/gauge.rs) brings the scale back.
#[test]
fn the_peoples_floor_corrects_a_metric_slam_that_took_the_scenes_wrong_scale() {
    let dir = tempfile::tempdir().unwrap();
    let mut o = SynthOptions::new(Scenario::Orbit, 1);
    (o.frames, o.width, o.height) = (64, 320, 240);
    o.priors = common::realistic_priors();
    generate(o, &dir.path().join("seq"), &|_, _| {}).unwrap();
    let seq = Sequence::open(&dir.path().join("seq")).unwrap();
    let out = dir.path().join("out");
    let off = slam_with(&seq, &out, &["slam.floor_gauge=false".to_string()]);
    let on = slam_with(&seq, &out, &[]);
    let (on_err, off_err) = ((on.scale - 1.0).abs(), (off.scale - 1.0).abs());
    eprintln!(
        "orbit, realistic priors: scale error {on_err:.3} with the floor's gauge, {off_err:.3} without; ATE-SE(3) {:.2} / {:.2} %",
        pct(&on).1,
        pct(&off).1
    );
    // Measured: 0.041 with, 0.200 without (ATE-SE(3) 1.30 / 4.68 %).
    assert!(
        off_err > 0.15,
        "the scene's scale should be off: {off_err:.3}"
    );
    assert!(on_err < 0.07, "scale error {on_err:.3} with the gauge");
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("stages/slam/slam.json")).unwrap())
            .unwrap();
    let g = &info["floor_gauge"];
    assert!(g["weight"].as_f64().unwrap() > 0.9, "{g}");
    // `scale` takes the estimate to the truth: the factor the gauge applied.
    assert!(
        (g["applied"].as_f64().unwrap() - off.scale).abs() < 0.07,
        "{g}"
    );
}
