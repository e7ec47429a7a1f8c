//! Who the people stage finds and follows, on footage without truth and on synthetic video with
//! it (`make bench-tracking`, or `cargo bench --bench tracking -- [real] [synth]`):
//! - `real`: each clip of ../shared/data/real/ (skipped where absent) through decode → people →
//!   bodies (the models' priors, as `synchmr run CLIP` does); prints the tracks observed (detected
//!   and fitted, the bodies stage's frames, not the frames placement fills in) in ≥ 10 frames and
//!   each one's coverage of the clip, and the people stage's frames per second.
//! - `synth`: every scenario × `SEEDS` seeds (default 3) × each detector setting: the sequence's frames
//!   encoded to MPEG-4 with ffmpeg (the video path a user's clip takes), decode → people, then the
//!   identity metrics of `synchmr eval` (people.idf1, id_switches, coverage, tracks) against the
//!   truth; a markdown table of the median and worst per scenario and detector. `FRAMES` sets the
//!   length (default 120; `long` is 600 frames by default and runs at this length too),
//!   `DETECTORS` (movenet,blazepose,both) and `SCENARIOS` (all) what runs.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use synchmr::eval::report::{Metrics, add_people};
use synchmr::io::folders::{Reconstruction, Sequence};
use synchmr::pipeline::{Config, Pipeline, StageId};
use synchmr::synth::{Scenario, SynthOptions, generate};

const REAL: &str = "../shared/data/real";

fn run_until(input: &Path, out: &Path, until: StageId, sets: &[String]) -> f64 {
    let config = Config::from_sources(&[], sets).expect("config");
    let p = Pipeline::new(input, out, config).expect("pipeline");
    let report = p
        .run_until(
            None,
            Some(until),
            Arc::new(|_| {}),
            Arc::new(AtomicBool::new(false)),
        )
        .expect("run");
    report
        .stages
        .iter()
        .find(|s| s.stage == StageId::People)
        .and_then(|s| s.frames_per_s)
        .unwrap_or(f64::NAN)
}

fn real(tmp: &Path) {
    let Ok(dir) = std::fs::read_dir(REAL) else {
        println!("real clips: skipped: {REAL} not present");
        return;
    };
    let mut clips: Vec<PathBuf> = dir
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mp4"))
        .collect();
    clips.sort();
    println!("| clip | frames | people fps | tracks ≥ 10 frames (id: observed frames, coverage) |");
    println!("|---|---|---|---|");
    for clip in clips {
        let name = clip
            .file_stem()
            .unwrap_or_default()
            .to_string_lossy()
            .to_string();
        let out = tmp.join(format!("real-{name}"));
        let fps = run_until(&clip, &out, StageId::Bodies, &[]);
        let recon = Reconstruction::open(&out).expect("reconstruction");
        let frames = recon.manifest.frame_count;
        let bodies = recon.camera_bodies().expect("bodies");
        let tracks: Vec<String> = bodies
            .iter()
            .filter(|t| t.frame_ids.len() >= 10)
            .map(|t| {
                format!(
                    "{}: {} ({:.1} %)",
                    t.id,
                    t.frame_ids.len(),
                    100.0 * t.frame_ids.len() as f64 / frames.max(1) as f64
                )
            })
            .collect();
        println!(
            "| {name} | {frames} | {fps:.1} | {} tracks: {} |",
            tracks.len(),
            tracks.join(", ")
        );
    }
}

fn median_and_worst(values: &mut [f64], higher_is_better: bool) -> (f64, f64) {
    values.sort_by(f64::total_cmp);
    let median = values.get(values.len() / 2).copied().unwrap_or(f64::NAN);
    let worst = if higher_is_better {
        values.first()
    } else {
        values.last()
    };
    (median, worst.copied().unwrap_or(f64::NAN))
}

/// The synthetic sequence of `scenario` and `seed` under `tmp`, and its frames as an MPEG-4 video.
fn render(tmp: &Path, scenario: Scenario, seed: u64, frames: usize) -> (PathBuf, PathBuf) {
    let root = tmp.join(format!("{}-{seed}", scenario.name()));
    let mut o = SynthOptions::new(scenario, seed);
    o.frames = frames;
    generate(o, &root, &|_, _| {}).expect("synthetic sequence");
    let video = root.join("video.mp4");
    let status = std::process::Command::new("ffmpeg")
        .args(["-y", "-loglevel", "error", "-framerate", "30", "-i"])
        .arg(root.join("frames").join("%06d.png"))
        .args(["-c:v", "mpeg4", "-q:v", "2", "-pix_fmt", "yuv420p"])
        .arg(&video)
        .status()
        .expect("ffmpeg (tools/setup.sh installs it)");
    assert!(status.success(), "ffmpeg failed on {}", root.display());
    (root, video)
}

/// One seed's identity metrics in a line.
fn seed_summary(m: &Metrics) -> String {
    let f = |k: &str| m.get_f64(k).unwrap_or(f64::NAN);
    format!(
        "IDF1 {:.3}, ID switches {}, tracks {}, coverage of the worst person {:.3}",
        f("people.idf1"),
        f("people.id_switches"),
        f("people.tracks"),
        f("people.coverage_worst"),
    )
}

fn synth(tmp: &Path) {
    let seeds: u64 = std::env::var("SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let frames: usize = std::env::var("FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(120);
    let detectors = std::env::var("DETECTORS").unwrap_or_else(|_| "movenet,blazepose,both".into());
    let scenarios: Vec<Scenario> = match std::env::var("SCENARIOS") {
        Ok(list) => list.split(',').filter_map(Scenario::parse).collect(),
        Err(_) => Scenario::ALL.to_vec(),
    };
    println!("\n{seeds} seeds × {frames} frames, mp4 (mpeg4 q2): median (worst) over the seeds\n");
    println!(
        "| scenario | detector | true people | tracks ≥ 10 frames (most) | IDF1 | ID switches | coverage (mean) | coverage (worst person) | people fps |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    // Each seed's numbers after the table: a median of three hides which seed moved.
    let mut per_seed = Vec::new();
    for scenario in scenarios {
        let seqs: Vec<(PathBuf, PathBuf)> = (1..=seeds)
            .map(|seed| render(tmp, scenario, seed, frames))
            .collect();
        for detector in detectors.split(',') {
            let mut rows: Vec<Metrics> = Vec::new();
            let mut speeds = Vec::new();
            for (root, video) in &seqs {
                let out = root.with_extension(format!("out-{detector}"));
                speeds.push(run_until(
                    video,
                    &out,
                    StageId::People,
                    &[format!("people.detector={detector}")],
                ));
                let mut m = Metrics::default();
                let recon = Reconstruction::open(&out).expect("reconstruction");
                add_people(&mut m, &recon, &Sequence::open(root).expect("sequence"))
                    .expect("identity metrics");
                per_seed.push(format!(
                    "{} {detector} seed {}: {}",
                    scenario.name(),
                    rows.len() + 1,
                    seed_summary(&m)
                ));
                rows.push(m);
            }
            let get = |key: &str| -> Vec<f64> {
                rows.iter()
                    .map(|m| m.get_f64(key).unwrap_or(f64::NAN))
                    .collect()
            };
            let cell = |key: &str, higher: bool, digits: usize| {
                let (m, w) = median_and_worst(&mut get(key), higher);
                format!("{m:.digits$} ({w:.digits$})")
            };
            let (fps, _) = median_and_worst(&mut speeds, true);
            println!(
                "| {} | {detector} | {} | {} | {} | {} | {} | {} | {fps:.1} |",
                scenario.name(),
                cell("people.true_people", true, 0),
                cell("people.tracks", false, 0),
                cell("people.idf1", true, 3),
                cell("people.id_switches", false, 0),
                cell("people.coverage", true, 3),
                cell("people.coverage_worst", true, 3),
            );
        }
    }
    println!();
    for line in per_seed {
        println!("{line}");
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    // `cargo bench` passes --bench; `cargo test --all-targets` runs this without it: nothing then.
    if !args.iter().any(|a| a == "--bench") {
        return;
    }
    let parts: Vec<&str> = args
        .iter()
        .skip(1)
        .map(String::as_str)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let want = |p: &str| parts.is_empty() || parts.contains(&p);
    let tmp = tempfile::tempdir().expect("temp dir");
    if want("real") {
        real(tmp.path());
    }
    if want("synth") {
        synth(tmp.path());
    }
}
