//! The desktop app, headless (egui_kittest with the wgpu renderer on lavapipe): open a synthetic
//! sequence and run it; move λ and see calibrate and every later stage go stale; "Run from
//! calibrate" re-runs exactly those; scrubbing changes the frame shown; snapshots of the main
//! views under tests/snapshots/ (regenerate with UPDATE_SNAPSHOTS=1 after a deliberate change).
#![allow(
    clippy::too_many_lines,
    reason = "each test is one scenario, read top to bottom: setup, action, every check"
)]

use std::path::Path;
use std::time::{Duration, Instant};

use eframe::egui;
use egui::accesskit::Role;
use egui_kittest::kittest::Queryable;
use egui_kittest::{Harness, SnapshotOptions};
use synchmr::app::{App, AppOptions, StageState};
use synchmr::pipeline::StageId;
use synchmr::synth::{Scenario, SynthOptions, generate};

const SIZE: [f32; 2] = [1280.0, 800.0];

fn harness(options: AppOptions) -> Harness<'static, App> {
    Harness::builder()
        .with_size(SIZE)
        .wgpu()
        .build_eframe(move |cc| App::new(cc, options))
}

/// Steps the UI until the worker and the loader are idle.
fn settle(h: &mut Harness<'_, App>) {
    let start = Instant::now();
    while h.state().busy() {
        h.step();
        assert!(
            start.elapsed() < Duration::from_secs(900),
            "the app did not finish: {:?}",
            h.state().log
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    h.run_steps(4);
}

/// Snapshots tolerate a few text-antialiasing and float-order pixels, not a changed view.
fn snapshot_options() -> SnapshotOptions {
    SnapshotOptions::new()
        .threshold(2.0)
        .max_failed_pixels(4000)
}

fn small_sequence(dir: &Path) -> std::path::PathBuf {
    let seq = dir.join("orbit");
    let mut o = SynthOptions::new(Scenario::Orbit, 3);
    o.frames = 24;
    o.width = 256;
    o.height = 192;
    o.people = 2;
    generate(o, &seq, &|_, _| {}).expect("synth");
    seq
}

#[test]
fn start_screen_offers_the_ways_in() {
    let mut h = harness(AppOptions::default());
    // As on a machine without a depth network, whatever this one has installed.
    h.state_mut().depth_network_installed = false;
    h.run_steps(3);
    for label in [
        "Open video…",
        "Open folder…",
        "Open reconstruction…",
        "Run the demo",
        "synchmr models install depth-anything-v2-small",
    ] {
        h.get_by_label(label);
    }
    h.snapshot_options("start_screen", &snapshot_options());
}

#[test]
fn run_then_edit_lambda_then_rerun_from_calibrate_then_scrub() {
    let dir = tempfile::tempdir().expect("tempdir");
    let seq = small_sequence(dir.path());
    let out = dir.path().join("orbit.synchmr");
    let mut h = harness(AppOptions {
        input: Some(seq.clone()),
        out: Some(out.clone()),
        ..Default::default()
    });
    h.run_steps(2);
    // Nothing has run: every stage is missing.
    for s in StageId::ALL {
        assert_eq!(
            h.state().stage_state(s),
            StageState::Missing,
            "{}",
            s.name()
        );
    }
    h.get_by_role_and_label(Role::Button, "Run").click();
    h.step();
    assert!(h.state().run.running, "Run starts the worker");
    settle(&mut h);
    assert_eq!(
        h.state().run.last_result.as_ref().map(|r| r.is_ok()),
        Some(true),
        "{:?}",
        h.state().log
    );
    for s in StageId::ALL {
        assert_eq!(h.state().stage_state(s), StageState::Done, "{}", s.name());
    }
    assert_eq!(h.state().run.ran, StageId::ALL.to_vec());
    let data = h
        .state()
        .data
        .as_ref()
        .expect("the reconstruction is loaded after the run");
    assert_eq!(data.frame_count, 24);
    assert!(
        !data.cloud.is_empty()
            && data.cameras.is_some()
            && data.tracks.len() == 2
            && data.gt.is_some()
    );
    let (confident, points) = (
        data.cloud
            .iter()
            .filter(|p| synchmr::render::point_confidence(p.color) > 0.0)
            .count(),
        data.cloud.len(),
    );
    h.snapshot_options("after_run", &snapshot_options());
    // The scene stage's confidence reaches the viewer (bits 0–6 of the colour's top byte) and
    // colours the cloud.
    assert!(
        confident * 2 > points,
        "{confident} of {points} points have a confidence"
    );
    h.state_mut().view.point_color = synchmr::render::PointColor::Confidence;
    h.run_steps(2);
    h.snapshot_options("confidence_colour", &snapshot_options());
    h.state_mut().view.point_color = synchmr::render::PointColor::Rgb;
    h.run_steps(2);

    // The Calibration tab shows the people's floor term: its energy, and the floor's pixels with
    // the floor / prior ratio before and after it.
    h.get_by_label("Calibration").click();
    h.run_steps(2);
    h.get_by_label("E_floor after");
    h.get_by_label("floor / prior");
    h.get_by_label_contains(" px, ×");
    h.get_by_label("Frame").click();
    h.run_steps(2);

    // λ: calibrate and everything after it go stale, nothing before it.
    h.get_by_role_and_label(Role::Slider, "λ")
        .set_value_accesskit(3.0);
    h.run_steps(2);
    let lambda = h
        .state()
        .project
        .as_ref()
        .and_then(|p| p.config.as_ref().ok())
        .map(|c| c.calibrate.lambda);
    assert_eq!(lambda, Some(3.0));
    for s in StageId::ALL {
        let expect = if s.depends_on(StageId::Calibrate) || s == StageId::Calibrate {
            StageState::Stale
        } else {
            StageState::Done
        };
        assert_eq!(
            h.state().stage_state(s),
            expect,
            "{} after moving λ",
            s.name()
        );
    }
    let stale: Vec<StageId> = StageId::ALL
        .into_iter()
        .filter(|s| h.state().stage_state(*s) == StageState::Stale)
        .collect();
    assert_eq!(
        stale,
        vec![
            StageId::Calibrate,
            StageId::Slam,
            StageId::Place,
            StageId::Scene,
            StageId::Refine
        ]
    );

    h.get_by_label("Run from calibrate").click();
    h.step();
    settle(&mut h);
    assert_eq!(
        h.state().run.ran,
        stale,
        "Run from calibrate re-runs only calibrate and later"
    );
    for s in StageId::ALL {
        assert_eq!(
            h.state().stage_state(s),
            StageState::Done,
            "{} after the re-run",
            s.name()
        );
    }
    let saved = std::fs::read_to_string(out.join("config.toml")).expect("config.toml");
    assert!(
        saved.contains("lambda = 3.0"),
        "the run's parameters are saved: {saved}"
    );

    // Scrubbing: the timeline's slider moves the frame and the views follow.
    assert_eq!(h.state().frame, 0);
    let before = h.render().expect("render");
    h.get_by_role_and_label(Role::Slider, "frame")
        .set_value_accesskit(12.0);
    h.run_steps(3);
    assert_eq!(h.state().frame, 12);
    let after = h.render().expect("render");
    let changed = before
        .pixels()
        .zip(after.pixels())
        .filter(|(a, b)| a != b)
        .count();
    assert!(
        changed > 2000,
        "scrubbing to frame 12 changed only {changed} pixels"
    );
    h.snapshot_options("scrubbed_frame_12", &snapshot_options());
    h.get_by_label("Next").click();
    h.run_steps(2);
    assert_eq!(h.state().frame, 13);

    // Editing: split track 0 at frame 13 (an identity swap); the bodies stage and everything
    // after it go stale; a run applies it and gives three tracks.
    h.get_by_label("Tracks").click();
    h.run_steps(2);
    h.get_by_label("Split 0 at 13").click();
    h.run_steps(2);
    for s in StageId::ALL {
        let expect = if s == StageId::Bodies || s.depends_on(StageId::Bodies) {
            StageState::Stale
        } else {
            StageState::Done
        };
        assert_eq!(
            h.state().stage_state(s),
            expect,
            "{} after a split",
            s.name()
        );
    }
    h.get_by_role_and_label(Role::Button, "Run").click();
    h.step();
    settle(&mut h);
    let after_split: Vec<StageId> = StageId::ALL
        .into_iter()
        .filter(|s| *s == StageId::Bodies || s.depends_on(StageId::Bodies))
        .collect();
    assert_eq!(h.state().run.ran, after_split);
    let tracks: Vec<(u32, usize, usize)> = h
        .state()
        .data
        .as_ref()
        .map(|d| {
            d.tracks
                .iter()
                .map(|t| (t.id, t.frame_ids[0], *t.frame_ids.last().unwrap_or(&0)))
                .collect()
        })
        .unwrap_or_default();
    assert_eq!(tracks.len(), 3, "{tracks:?}");
    assert!(
        tracks.iter().any(|&(id, first, _)| id == 2 && first == 13),
        "the split-off track starts at frame 13: {tracks:?}"
    );
    assert!(
        tracks.iter().any(|&(id, _, last)| id == 0 && last == 12),
        "track 0 ends at frame 12: {tracks:?}"
    );

    // Reopening the reconstruction folder restores the frame and the parameters.
    drop(h);
    let h2 = {
        let mut h2 = harness(AppOptions {
            input: Some(out.clone()),
            ..Default::default()
        });
        settle(&mut h2);
        h2
    };
    assert_eq!(h2.state().frame, 13);
    assert_eq!(
        h2.state()
            .project
            .as_ref()
            .and_then(|p| p.config.as_ref().ok())
            .map(|c| c.calibrate.lambda),
        Some(3.0)
    );
    assert_eq!(
        h2.state().project.as_ref().map(|p| p.edits().split),
        Some(vec![[0, 13]])
    );
    for s in StageId::ALL {
        assert_eq!(
            h2.state().stage_state(s),
            StageState::Done,
            "{} on reopening",
            s.name()
        );
    }
}

#[test]
fn an_edit_naming_no_track_fails_the_bodies_stage_with_the_reason() {
    let dir = tempfile::tempdir().expect("tempdir");
    let seq = small_sequence(dir.path());
    let mut h = harness(AppOptions {
        input: Some(seq),
        out: Some(dir.path().join("out")),
        ..Default::default()
    });
    h.run_steps(2);
    if let Some(p) = h.state_mut().project.as_mut() {
        p.edit(|e| e.delete.push(9));
    }
    h.get_by_role_and_label(Role::Button, "Run").click();
    h.step();
    settle(&mut h);
    match h.state().stage_state(StageId::Bodies) {
        StageState::Failed(e) => {
            assert!(e.contains("edits.delete: no track 9 (tracks: 0, 1)"), "{e}")
        }
        other => panic!("bodies is {other:?}, expected failed: {:?}", h.state().log),
    }
    // The stages before it stay done, the message is on screen.
    assert_eq!(h.state().stage_state(StageId::People), StageState::Done);
    assert!(
        h.query_all_by_label_contains("edits.delete: no track 9")
            .next()
            .is_some(),
        "the error is on screen"
    );
}

#[test]
fn a_bad_input_is_an_error_banner_not_a_crash() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bad = dir.path().join("not-a-sequence");
    std::fs::create_dir_all(&bad).expect("mkdir");
    std::fs::write(bad.join("sequence.json"), "{ not json").expect("write");
    let mut h = harness(AppOptions {
        input: Some(bad.clone()),
        ..Default::default()
    });
    h.run_steps(3);
    let e = h.state().error.clone().expect("an error is shown");
    assert!(e.contains("sequence.json"), "the error names the file: {e}");
    h.get_by_label_contains("sequence.json");
}

#[test]
fn a_reconstruction_whose_input_moved_still_opens_and_scrubs() {
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;
    let dir = tempfile::tempdir().expect("tempdir");
    let seq = small_sequence(dir.path());
    let out = dir.path().join("orbit.synchmr");
    synchmr::pipeline::Pipeline::new(&seq, &out, synchmr::pipeline::Config::default())
        .expect("pipeline")
        .run(None, Arc::new(|_| {}), Arc::new(AtomicBool::new(false)))
        .expect("run");
    // As when the folder is copied to another machine without the sequence.
    std::fs::rename(&seq, dir.path().join("moved")).expect("move the input away");
    let mut h = harness(AppOptions {
        input: Some(out.clone()),
        ..Default::default()
    });
    h.run_steps(2);
    settle(&mut h);
    assert!(h.state().error.is_none(), "{:?}", h.state().error);
    let status = h
        .state()
        .project
        .as_ref()
        .and_then(|p| p.status_error.clone())
        .expect("the stages say why nothing can re-run");
    assert!(
        status.contains("the input is not there") && status.contains("orbit"),
        "{status}"
    );
    h.get_by_label_contains("the input is not there");
    let data = h
        .state()
        .data
        .as_ref()
        .expect("the reconstruction is shown");
    assert_eq!(data.frame_count, 24);
    assert!(data.cameras.is_some() && data.tracks.len() == 2 && data.gt.is_none());
    // Scrubbing reads the frame the reconstruction decoded, not the moved input.
    h.get_by_label("Next").click();
    h.run_steps(3);
    assert_eq!(h.state().frame, 1);
}

#[test]
fn a_monocular_camera_that_does_not_move_is_explained_in_a_banner() {
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;
    let dir = tempfile::tempdir().expect("tempdir");
    let seq = dir.path().join("tripod");
    let mut o = SynthOptions::new(Scenario::Static, 2);
    (o.frames, o.width, o.height) = (24, 256, 192);
    generate(o, &seq, &|_, _| {}).expect("synth");
    let out = dir.path().join("tripod.synchmr");
    // No depth: the SLAM runs monocular, as on a video without a depth network.
    let config = synchmr::pipeline::Config::from_sources(
        &[],
        &["slam.mode=rgb-mask".into(), "priors.depth=false".into()],
    )
    .expect("config");
    synchmr::pipeline::Pipeline::new(&seq, &out, config)
        .expect("pipeline")
        .run(None, Arc::new(|_| {}), Arc::new(AtomicBool::new(false)))
        .expect("run");
    let mut h = harness(AppOptions {
        input: Some(out),
        ..Default::default()
    });
    h.run_steps(2);
    settle(&mut h);
    let note = h
        .state()
        .data
        .as_ref()
        .and_then(|d| d.motion_note())
        .expect("a note on the motion");
    assert!(
        note.contains("does not move")
            && note.contains("held in place")
            && note.contains("the floor found from the people"),
        "{note}"
    );
    // The scene is that floor, drawn tinted as assumed geometry, in the gravity-aligned world.
    let d = h.state().data.as_ref().expect("data");
    assert!(d.assumed_points > 0 && d.assumed_points == d.cloud.len());
    assert_eq!(d.up, glam::Vec3::Y);
    assert_eq!(d.floor_height, 0.0);
    h.get_by_label_contains("MOTION: the camera does not move");
    h.get_by_label_contains("depth-anything-v2-small");
}
