//! Faults: a run killed (SIGKILL) in each stage, a run cancelled in each stage, a full disk
//! (simulated by a file-size limit) and a read-only reconstruction folder. Each must leave a
//! folder that opens, keep every stage finished before the fault valid, and make the next run
//! recompute only what was lost.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use synchmr::pipeline::{Config, Event, Pipeline, StageId, StageStatus};
use synchmr::synth::{Scenario, SynthOptions, generate};

fn sequence(dir: &Path) -> std::path::PathBuf {
    let seq = dir.join("seq");
    let mut o = SynthOptions::new(Scenario::Orbit, 2);
    (o.frames, o.width, o.height) = (10, 128, 96);
    generate(o, &seq, &|_, _| {}).expect("synth");
    seq
}

fn status(seq: &Path, out: &Path) -> BTreeMap<StageId, StageStatus> {
    Pipeline::new(seq, out, Config::default())
        .and_then(|p| p.status())
        .expect("status")
        .into_iter()
        .collect()
}

/// Runs to the end and returns which stages ran (not from the cache).
fn rerun(seq: &Path, out: &Path) -> Vec<StageId> {
    let ran = Arc::new(Mutex::new(Vec::new()));
    let r = ran.clone();
    let events = Arc::new(move |e: Event| {
        if let Event::Finished {
            stage,
            cached: false,
            ..
        } = e
            && let Ok(mut v) = r.lock()
        {
            v.push(stage);
        }
    });
    Pipeline::new(seq, out, Config::default())
        .and_then(|p| p.run(None, events, Arc::new(AtomicBool::new(false))))
        .expect("the run after the fault");

    ran.lock().map(|v| v.clone()).unwrap_or_default()
}

#[test]
fn a_run_killed_in_each_stage_recomputes_only_what_was_lost() {
    let dir = tempfile::tempdir().expect("tempdir");
    let seq = sequence(dir.path());
    let bin = env!("CARGO_BIN_EXE_synchmr");
    let mut report = Vec::new();
    for (k, s) in StageId::ALL.into_iter().enumerate() {
        let out = dir.path().join(format!("out-{}", s.name()));
        let mut child = Command::new(bin)
            .arg("run")
            .arg(&seq)
            .arg("--out")
            .arg(&out)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn");
        let stage_dir = out.join("stages").join(s.name());
        let start = Instant::now();
        // The stage has started once its folder exists without its record.
        while !stage_dir.is_dir() || stage_dir.join("stage.json").exists() {
            if child.try_wait().expect("wait").is_some()
                || start.elapsed() > Duration::from_secs(120)
            {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        child.kill().ok();
        child.wait().expect("wait");
        let st = status(&seq, &out);
        // Every stage before the killed one was sealed before it started, and still verifies.
        for before in &StageId::ALL[..k] {
            assert_eq!(
                st[before],
                StageStatus::Done,
                "killed in {}: {} is not intact",
                s.name(),
                before.name()
            );
        }
        // The folder opens as a reconstruction once decode has finished.
        if k > 0 {
            synchmr::io::folders::Reconstruction::open(&out)
                .expect("the folder opens after the kill");
        }
        let lost: Vec<StageId> = StageId::ALL
            .into_iter()
            .filter(|x| st[x] != StageStatus::Done)
            .collect();
        let ran = rerun(&seq, &out);
        assert_eq!(
            ran,
            lost,
            "killed in {}: the next run must recompute exactly the stages that were not done",
            s.name()
        );
        report.push(format!("{}: {} lost", s.name(), lost.len()));
    }
    eprintln!("{}", report.join(", "));
}

/// Cancel from the background worker (what the app's Cancel button calls) as each stage starts.
#[test]
fn a_run_cancelled_in_each_stage_keeps_what_finished() {
    use synchmr::pipeline::worker::{Message, Worker};
    let dir = tempfile::tempdir().expect("tempdir");
    let seq = sequence(dir.path());
    let worker = Worker::spawn();
    for s in StageId::ALL {
        let out = dir.path().join(format!("out-{}", s.name()));
        worker.run(seq.clone(), out.clone(), Config::default(), None);
        let result = loop {
            match worker
                .messages
                .recv_timeout(Duration::from_secs(300))
                .expect("the worker answers")
            {
                Message::Event(Event::Started { stage }) if stage == s => worker.cancel(),
                Message::Event(_) => {}
                Message::Done(r) => break r,
            }
        };
        // The stage stops at its first check; one that never checks finishes and the next one stops.
        let message = match result {
            Err(e) => e,
            Ok(_) => panic!("cancel in {}: the run completed", s.name()),
        };
        let stopped = StageId::ALL
            .into_iter()
            .find(|x| {
                message
                    == format!(
                        "cancelled during {}; the stages finished before it are kept",
                        x.name()
                    )
            })
            .unwrap_or_else(|| panic!("cancel in {}: {message}", s.name()));
        assert!(
            stopped >= s,
            "cancelled in {} but {} stopped",
            s.name(),
            stopped.name()
        );
        eprintln!(
            "cancel at the start of {}: {} stopped",
            s.name(),
            stopped.name()
        );
        let st = status(&seq, &out);
        for x in StageId::ALL {
            if x < stopped {
                assert_eq!(
                    st[&x],
                    StageStatus::Done,
                    "cancel in {}: {} must stay done",
                    s.name(),
                    x.name()
                );
            } else {
                assert_ne!(
                    st[&x],
                    StageStatus::Done,
                    "cancel in {}: {} cannot be done",
                    s.name(),
                    x.name()
                );
            }
        }
        let ran = rerun(&seq, &out);
        assert_eq!(
            ran,
            StageId::ALL
                .into_iter()
                .filter(|x| *x >= stopped)
                .collect::<Vec<_>>()
        );
    }
}

/// A full disk, simulated by a file-size limit (RLIMIT_FSIZE, with SIGXFSZ ignored so a write
/// past it fails with EFBIG instead of killing the process): the run fails naming the file, and
/// the stages it finished before stay valid.
#[test]
fn a_full_disk_fails_with_the_file_and_keeps_finished_stages() {
    let dir = tempfile::tempdir().expect("tempdir");
    let seq = sequence(dir.path());
    let out = dir.path().join("out");
    let bin = env!("CARGO_BIN_EXE_synchmr");
    // Decode writes frames of ~20 KB: a 40 KB limit lets the small files through and stops the
    // first big one (calibrated depth maps are 48 KB).
    let r = Command::new("bash")
        .arg("-c")
        .arg("trap '' XFSZ; ulimit -f 40; exec \"$0\" run \"$1\" --out \"$2\"")
        .arg(bin)
        .arg(&seq)
        .arg(&out)
        .output()
        .expect("bash");
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        err.contains("File too large") && err.contains(out.to_string_lossy().as_ref()),
        "the error names the file and the reason: {err}"
    );
    let st = status(&seq, &out);
    let lost: Vec<StageId> = StageId::ALL
        .into_iter()
        .filter(|x| st[x] != StageStatus::Done)
        .collect();
    assert!(!lost.is_empty());
    eprintln!(
        "full disk: {} — {} stages to redo",
        err.lines().last().unwrap_or(""),
        lost.len()
    );
    let ran = rerun(&seq, &out);
    assert_eq!(
        ran, lost,
        "with room again, only the stages that did not finish run"
    );
}

/// A read-only reconstruction folder (immutable as root, where permissions do not apply): a run
/// with new parameters fails naming the folder's file, and the reconstruction in it is unchanged.
#[test]
fn a_read_only_folder_fails_with_the_file_and_loses_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let seq = sequence(dir.path());
    let out = dir.path().join("out");
    rerun(&seq, &out);
    let before = std::fs::read(out.join("stages/slam/cameras.tum")).expect("cameras");
    let root = std::process::Command::new("id")
        .arg("-u")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
        .unwrap_or(false);
    let locked = if root {
        Command::new("chattr")
            .arg("+i")
            .arg(&out)
            .status()
            .is_ok_and(|s| s.success())
    } else {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&out, std::fs::Permissions::from_mode(0o555)).is_ok()
    };
    if !locked {
        eprintln!(
            "skipped: as root without CAP_LINUX_IMMUTABLE a folder cannot be made read-only here"
        );
        return;
    }
    let bin = env!("CARGO_BIN_EXE_synchmr");
    let r = Command::new(bin)
        .arg("run")
        .arg(&seq)
        .arg("--out")
        .arg(&out)
        .arg("--set")
        .arg("calibrate.lambda=2")
        .output()
        .expect("run");
    if root {
        let _ = Command::new("chattr").arg("-i").arg(&out).status();
    } else {
        use std::os::unix::fs::PermissionsExt;
        let _ = std::fs::set_permissions(&out, std::fs::Permissions::from_mode(0o755));
    }
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        err.contains("config.toml")
            && (err.contains("Operation not permitted") || err.contains("Permission denied")),
        "the error names the file and the reason: {err}"
    );
    assert_eq!(
        std::fs::read(out.join("stages/slam/cameras.tum")).expect("cameras"),
        before,
        "the reconstruction is unchanged"
    );
    eprintln!("read-only: {}", err.trim());
    assert!(
        status(&seq, &out).values().all(|s| *s == StageStatus::Done),
        "every stage still verifies"
    );
}
