//! SLAM speed at 512×384 on this machine: seconds per 100 frames for each of the five modes on the
//! `orbit` scenario (100 frames), and the default mode on 600 frames of `long`, to show the cost
//! grows linearly with the frames. Each run is the SLAM stage itself (frames, masks and depth read
//! from the reconstruction folder as the stage reads them), after the pipeline has run up to
//! calibration. Target for the default mode: ≤ 10 s per 100 frames on 2 cores.
//! Run: cargo bench --bench slam

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use synchmr::pipeline::{Config, Pipeline};
use synchmr::slam::SlamMode;
use synchmr::synth::{Scenario, SynthOptions, generate};

fn prepare(dir: &Path, scenario: Scenario, frames: usize) {
    let mut o = SynthOptions::new(scenario, 1);
    o.frames = frames;
    generate(o, &dir.join("seq"), &|_, _| {}).expect("synth");
}

/// Runs the pipeline with `mode` and returns the SLAM stage's seconds.
fn slam_seconds(dir: &Path, mode: SlamMode) -> f64 {
    let config =
        Config::from_sources(&[], &[format!("slam.mode={}", mode.name())]).expect("config");
    let p = Pipeline::new(&dir.join("seq"), &dir.join("out"), config).expect("pipeline");
    let t0 = Instant::now();
    let report = p
        .run(None, Arc::new(|_| {}), Arc::new(AtomicBool::new(false)))
        .expect("run");
    let total = t0.elapsed().as_secs_f64();
    report
        .stages
        .iter()
        .find(|s| s.stage.name() == "slam")
        .map_or(total, |s| s.seconds)
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --benches` would too: only run when benchmarking.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let a = tempfile::tempdir().expect("temp dir");
    prepare(a.path(), Scenario::Orbit, 100);
    // Warm the stages before SLAM (decode, priors, calibration) so that only SLAM is timed.
    slam_seconds(a.path(), SlamMode::RgbCalibratedMask);
    println!("slam at 512x384, seconds per 100 frames (orbit, 100 frames):");
    for mode in SlamMode::ALL {
        // A changed mode re-runs only the SLAM stage; run twice and keep the faster.
        let _ = std::fs::remove_file(a.path().join("out/stages/slam/stage.json"));
        let t1 = slam_seconds(a.path(), mode);
        let _ = std::fs::remove_file(a.path().join("out/stages/slam/stage.json"));
        let t2 = slam_seconds(a.path(), mode);
        println!("  {:<22} {:>6.2} s", mode.name(), t1.min(t2));
    }
    let b = tempfile::tempdir().expect("temp dir");
    prepare(b.path(), Scenario::Long, 600);
    let t = slam_seconds(b.path(), SlamMode::RgbCalibratedMask);
    println!(
        "slam default mode, long, 600 frames: {t:.2} s = {:.2} s per 100 frames",
        t / 6.0
    );
}
