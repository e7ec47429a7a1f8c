//! The pipeline runner: which stages run when something changes, cancellation, corrupted caches,
//! configuration errors, reopening a reconstruction, and `synchmr run` end to end.
#![allow(
    clippy::too_many_lines,
    reason = "each test is one scenario, read top to bottom: setup, action, every check"
)]

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

mod common;

use synchmr::pipeline::worker::{Message, Worker};
use synchmr::pipeline::{Config, Event, Pipeline, StageId, StageStatus};
use synchmr::synth::{Scenario, SynthOptions, generate};

fn sequence(dir: &Path) {
    let mut o = SynthOptions::new(Scenario::Orbit, 4);
    o.frames = 10;
    (o.width, o.height) = (256, 192);
    generate(o, dir, &|_, _| {}).unwrap();
}

fn config(sets: &[&str]) -> Config {
    Config::from_sources(&[], &sets.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap()
}

/// Runs and returns the stages that actually ran.
fn ran(seq: &Path, out: &Path, sets: &[&str], from: Option<StageId>) -> Vec<StageId> {
    let p = Pipeline::new(seq, out, config(sets)).unwrap();
    let report = p
        .run(from, Arc::new(|_| {}), Arc::new(AtomicBool::new(false)))
        .unwrap();
    report
        .stages
        .iter()
        .filter(|s| s.ran)
        .map(|s| s.stage)
        .collect()
}

/// Every entry of every stage's folder is one the stage declares it writes (`Stage::writes`), or
/// the cache's record.
fn assert_declared_outputs(out: &Path) {
    for s in StageId::ALL {
        let dir = synchmr::io::folders::stage_dir(out, s.name());
        let declared = s.stage().writes();
        for e in std::fs::read_dir(&dir).unwrap() {
            let name = e.unwrap().file_name().to_string_lossy().into_owned();
            assert!(
                name == synchmr::pipeline::cache::RECORD || declared.contains(&name.as_str()),
                "stage {}: wrote {name}, which it does not declare ({declared:?})",
                s.name()
            );
        }
    }
}

#[test]
fn a_changed_parameter_reruns_exactly_its_stage_and_the_ones_after() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, out) = (dir.path().join("seq"), dir.path().join("out"));
    sequence(&seq);
    use StageId::*;
    assert_eq!(
        ran(&seq, &out, &[], None),
        vec![
            Decode, Depth, People, Bodies, Calibrate, Slam, Place, Scene, Refine
        ]
    );
    assert_declared_outputs(&out);
    assert_eq!(ran(&seq, &out, &[], None), vec![]);
    assert_eq!(
        ran(&seq, &out, &["calibrate.lambda=3"], None),
        vec![Calibrate, Slam, Place, Scene, Refine]
    );
    assert_eq!(ran(&seq, &out, &["calibrate.lambda=3"], None), vec![]);
    assert_eq!(
        ran(
            &seq,
            &out,
            &["calibrate.lambda=3", "slam.depth_weight=10"],
            None
        ),
        vec![Slam, Place, Scene, Refine]
    );
    assert_eq!(
        ran(
            &seq,
            &out,
            &["calibrate.lambda=3", "decode.max_frames=8"],
            None
        ),
        vec![
            Decode, Depth, People, Bodies, Calibrate, Slam, Place, Scene, Refine
        ]
    );
    assert_eq!(
        ran(
            &seq,
            &out,
            &["calibrate.lambda=3", "decode.max_frames=8"],
            Some(People)
        ),
        vec![People, Bodies, Calibrate, Slam, Place, Scene, Refine]
    );
    // A changed input file changes the keys of the stages that read it, and of those after them.
    let prior = seq.join("priors/depth/000002.png");
    let mut d = synchmr::io::images::read_depth(&prior).unwrap();
    d.data[100] += 0.5;
    synchmr::io::images::write_depth(&prior, &d).unwrap();
    assert_eq!(
        ran(
            &seq,
            &out,
            &["calibrate.lambda=3", "decode.max_frames=8"],
            None
        ),
        vec![Depth, Calibrate, Slam, Place, Scene, Refine]
    );
    // The folder reopens with its parameters and says everything is done, running nothing.
    let reopened = Pipeline::open(&out).unwrap();
    assert_eq!(reopened.config.calibrate.lambda, 3.0);
    assert!(
        reopened
            .status()
            .unwrap()
            .iter()
            .all(|(_, s)| *s == StageStatus::Done)
    );
}

/// `--to STAGE`: only that stage and the ones it reads run; a later full run reuses them and a
/// `people.*` change re-runs people and what depends on it, not decode or depth.
#[test]
fn running_to_a_stage_runs_only_what_it_reads_and_people_keys_follow_people_params() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, out) = (dir.path().join("seq"), dir.path().join("out"));
    sequence(&seq);
    let p = Pipeline::new(&seq, &out, config(&[])).unwrap();
    let report = p
        .run_until(
            None,
            Some(StageId::People),
            Arc::new(|_| {}),
            Arc::new(AtomicBool::new(false)),
        )
        .unwrap();
    let stages: Vec<StageId> = report.stages.iter().map(|s| s.stage).collect();
    assert_eq!(stages, vec![StageId::Decode, StageId::People]);
    assert!(!out.join("stages").join("bodies").exists());
    let all = ran(&seq, &out, &[], None);
    assert!(
        !all.contains(&StageId::Decode) && !all.contains(&StageId::People),
        "{all:?}"
    );
    assert!(
        all.contains(&StageId::Depth) && all.contains(&StageId::Refine),
        "{all:?}"
    );
    let again = ran(&seq, &out, &["people.high_score=0.5"], None);
    assert_eq!(
        again,
        vec![
            StageId::People,
            StageId::Bodies,
            StageId::Calibrate,
            StageId::Slam,
            StageId::Place,
            StageId::Scene,
            StageId::Refine
        ]
    );
}

#[test]
fn corrupted_outputs_are_recomputed_not_trusted() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, out) = (dir.path().join("seq"), dir.path().join("out"));
    sequence(&seq);
    ran(&seq, &out, &[], None);
    let f = out.join("stages/calibrate/calibration.json");
    let mut bytes = std::fs::read(&f).unwrap();
    let n = bytes.len();
    bytes[n / 2] ^= 0x01;
    std::fs::write(&f, &bytes).unwrap();
    let p = Pipeline::new(&seq, &out, config(&[])).unwrap();
    let status = p.status().unwrap();
    assert_eq!(
        status.iter().find(|s| s.0 == StageId::Calibrate).unwrap().1,
        StageStatus::Stale
    );
    // Only the damaged stage: its recomputed output is the same, so later stages stay valid.
    assert_eq!(ran(&seq, &out, &[], None), vec![StageId::Calibrate]);
    // A truncated record (a write interrupted by a crash) is not trusted either.
    std::fs::write(out.join("stages/people/stage.json"), b"{\"stage\": \"peo").unwrap();
    assert_eq!(ran(&seq, &out, &[], None), vec![StageId::People]);
    // A missing output file too.
    std::fs::remove_file(out.join("stages/decode/frames/000004.jpg")).unwrap();
    assert_eq!(ran(&seq, &out, &[], None), vec![StageId::Decode]);
    std::fs::remove_file(out.join("stages/slam/cameras.tum")).unwrap();
    assert_eq!(ran(&seq, &out, &[], None), vec![StageId::Slam]);
}

#[test]
fn cancel_stops_the_running_stage_keeps_the_earlier_ones_and_the_next_run_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, out) = (dir.path().join("seq"), dir.path().join("out"));
    sequence(&seq);
    let worker = Worker::spawn();
    worker.run(seq.clone(), out.clone(), config(&[]), None);
    let mut events = Vec::new();
    let result = loop {
        match worker
            .messages
            .recv_timeout(std::time::Duration::from_secs(120))
            .expect("the worker answers")
        {
            Message::Event(e) => {
                if matches!(
                    e,
                    Event::Progress {
                        stage: StageId::Calibrate,
                        ..
                    }
                ) {
                    worker.cancel();
                }
                events.push(e);
            }
            Message::Done(r) => break r,
        }
    };
    let err = result.expect_err("the run was cancelled");
    assert!(err.contains("cancelled during calibrate"), "{err}");
    assert!(events.iter().any(|e| matches!(
        e,
        Event::Cancelled {
            stage: StageId::Calibrate
        }
    )));
    let p = Pipeline::new(&seq, &out, config(&[])).unwrap();
    let status = p.status().unwrap();
    for (s, st) in &status {
        let expected = if *s >= StageId::Calibrate {
            StageStatus::Missing
        } else {
            StageStatus::Done
        };
        assert_eq!(*st, expected, "{s:?}");
    }
    assert_eq!(
        ran(&seq, &out, &[], None),
        vec![
            StageId::Calibrate,
            StageId::Slam,
            StageId::Place,
            StageId::Scene,
            StageId::Refine
        ]
    );
    // Cancelling SLAM keeps calibration.
    worker.run(
        seq.clone(),
        out.clone(),
        config(&["slam.depth_weight=5"]),
        None,
    );
    let result = loop {
        match worker
            .messages
            .recv_timeout(std::time::Duration::from_secs(120))
            .expect("the worker answers")
        {
            Message::Event(e) => {
                if matches!(
                    e,
                    Event::Progress {
                        stage: StageId::Slam,
                        ..
                    }
                ) {
                    worker.cancel();
                }
            }
            Message::Done(r) => break r,
        }
    };
    assert!(
        result
            .expect_err("cancelled")
            .contains("cancelled during slam")
    );
    assert_eq!(
        ran(&seq, &out, &["slam.depth_weight=5"], None),
        vec![
            StageId::Slam,
            StageId::Place,
            StageId::Scene,
            StageId::Refine
        ]
    );
}

#[test]
fn run_cli_writes_a_reconstruction_its_report_and_metrics_and_rejects_bad_config() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, out) = (dir.path().join("seq"), dir.path().join("out put"));
    sequence(&seq);
    let bin = env!("CARGO_BIN_EXE_synchmr");
    let o = std::process::Command::new(bin)
        .arg("run")
        .arg(&seq)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    for s in [
        "decode",
        "depth",
        "people",
        "bodies",
        "calibrate",
        "peak memory",
        "depth.rel",
        "priors: simulated",
    ] {
        assert!(text.contains(s), "missing {s:?} in\n{text}");
    }
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    // Calibration quality is tested on longer sequences (tests/calibrate.rs); here the plumbing:
    // the calibrated depth and the raw prior are both measured.
    assert!(
        m["depth"]["delta1"].as_f64().is_some() && m["priors"]["depth"]["rel"].as_f64().is_some(),
        "{m}"
    );
    assert_eq!(m["input"]["priors"], "simulated");
    let o = std::process::Command::new(bin)
        .arg("run")
        .arg(&seq)
        .arg("--out")
        .arg(&out)
        .args(["--set", "calibrate.lamda=3"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("unknown key `calibrate.lamda`"), "{err}");
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "[calibrate]\niterations = -3\n").unwrap();
    let o = std::process::Command::new(bin)
        .arg("run")
        .arg(&seq)
        .arg("--out")
        .arg(&out)
        .arg("--config")
        .arg(&cfg)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.code() == Some(1) && err.contains("bad.toml") && err.contains("iterations"),
        "{err}"
    );
    // An image folder has no simulated priors to give.
    let o = std::process::Command::new(bin)
        .arg("run")
        .arg(seq.join("frames"))
        .arg("--out")
        .arg(dir.path().join("img"))
        .args(["--priors", "simulated"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.code() == Some(1)
            && err.contains("needs a synthetic sequence with simulated priors")
            && err.contains("frames"),
        "{err}"
    );
}

#[test]
fn events_arrive_in_order_for_every_stage() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, out) = (dir.path().join("seq"), dir.path().join("out"));
    sequence(&seq);
    let log: Arc<Mutex<Vec<Event>>> = Arc::default();
    let l2 = log.clone();
    let p = Pipeline::new(&seq, &out, config(&[])).unwrap();
    p.run(
        None,
        Arc::new(move |e| l2.lock().unwrap().push(e)),
        Arc::new(AtomicBool::new(false)),
    )
    .unwrap();
    let log = log.lock().unwrap();
    for s in StageId::ALL {
        let start = log
            .iter()
            .position(|e| *e == Event::Started { stage: s })
            .unwrap();
        let end = log
            .iter()
            .position(|e| matches!(e, Event::Finished { stage, cached: false, .. } if *stage == s))
            .unwrap();
        assert!(start < end);
        assert!(log[start..end].iter().all(|e| !matches!(e, Event::Progress { stage, fraction, .. } if *stage == s && !(0.0..=1.0).contains(fraction))));
    }
}

#[test]
fn video_input_is_decoded_to_working_frames_and_broken_videos_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("seq");
    sequence(&seq);
    let video = dir.path().join("walk.mp4");
    common::encode_video(&seq.join("frames"), &video);
    let out = dir.path().join("out");
    let p = Pipeline::new(&video, &out, config(&["decode.long_side=128"])).unwrap();
    // Without priors the frames feed the model backends (tests/people.rs checks what they find).
    let report = p
        .run(None, Arc::new(|_| {}), Arc::new(AtomicBool::new(false)))
        .unwrap();
    assert_eq!(report.priors, "models");
    assert_declared_outputs(&out);
    // A body model of the user's that is not there fails the first stage that needs one.
    let missing = dir.path().join("no such body.npz");
    let set = format!("bodies.body_model={}", missing.display());
    let err = Pipeline::new(&video, &out, config(&["decode.long_side=128", &set]))
        .unwrap()
        .run(None, Arc::new(|_| {}), Arc::new(AtomicBool::new(false)))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("stage bodies") && err.contains("no such body.npz"),
        "{err}"
    );
    let info = synchmr::pipeline::stages::read_decode_info(&out).unwrap();
    assert_eq!(
        (info.frames, info.intrinsics.width, info.intrinsics.height),
        (10, 128, 96)
    );
    assert!((info.fps - 30.0).abs() < 1e-6);
    assert_eq!(info.intrinsics.fx, (128.0 + 96.0) / 2.0);
    // The decoded frame looks like the source frame (MPEG-4 at high quality, then downscaled).
    let src = synchmr::io::images::read_rgb(&seq.join("frames/000005.png")).unwrap();
    let dec = synchmr::io::images::read_rgb(&out.join("stages/decode/frames/000005.jpg")).unwrap();
    let (mut err_sum, mut n) = (0.0, 0.0);
    for y in 0..96 {
        for x in 0..128 {
            let a = dec.data[dec.index(x, y)];
            let b = src.data[src.index(x * 2, y * 2)];
            err_sum += (0..3)
                .map(|c| (a[c] as f64 - b[c] as f64).abs())
                .sum::<f64>()
                / 3.0;
            n += 1.0;
        }
    }
    assert!(err_sum / n < 12.0, "mean abs difference {}", err_sum / n);
    assert_eq!(p.status().unwrap()[0], (StageId::Decode, StageStatus::Done));

    // Truncated and garbage videos fail in decode with the file named.
    let bytes = std::fs::read(&video).unwrap();
    let cut = dir.path().join("cut.mp4");
    std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
    let junk = dir.path().join("junk.mp4");
    std::fs::write(&junk, b"this is not a video at all").unwrap();
    for (f, what) in [(&cut, "cut.mp4"), (&junk, "junk.mp4")] {
        let p = Pipeline::new(f, &dir.path().join(format!("o-{what}")), config(&[])).unwrap();
        let e = p
            .run(None, Arc::new(|_| {}), Arc::new(AtomicBool::new(false)))
            .unwrap_err()
            .to_string();
        assert!(e.contains("stage decode") && e.contains(what), "{e}");
    }
}

#[test]
fn the_documented_defaults_are_the_defaults() {
    let doc = std::fs::read_to_string("docs/CONFIG.md").unwrap();
    let block = doc
        .split("```toml")
        .nth(1)
        .and_then(|b| b.split("```").next())
        .expect("a toml block in docs/CONFIG.md");
    let parsed = Config::from_sources(&[("docs/CONFIG.md".into(), block.into())], &[]).unwrap();
    assert_eq!(parsed, Config::default());
    // And every default key is documented (a new key must be added to the page).
    let table: toml::Table = block.parse().unwrap();
    let defaults = toml::Table::try_from(Config::default()).unwrap();
    for (section, keys) in &defaults {
        for key in keys.as_table().unwrap().keys() {
            assert!(
                table.get(section).and_then(|t| t.get(key)).is_some(),
                "{section}.{key} is not in docs/CONFIG.md"
            );
        }
    }
}
