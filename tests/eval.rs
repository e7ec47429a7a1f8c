//! Evaluation tests: our ATE against evo's own numbers (tools/evo_fixtures.py →
//! tests/fixtures/evo), through the library and the CLI, and `synchmr eval RESULT --gt SEQUENCE`
//! on folders with known errors.
#![allow(
    clippy::too_many_lines,
    reason = "each test is one scenario, read top to bottom: setup, action, every check"
)]

use std::path::{Path, PathBuf};
use std::process::Command;

use glam::DVec3;
use synchmr::core::{BodyParams, BodyTrack, Grid, Intrinsics, Se3};
use synchmr::eval::metrics::compare_trajectories;
use synchmr::io::bodies::write_track;
use synchmr::io::folders::{
    self, ReconstructionManifest, SequenceManifest, frame_file, write_json,
};
use synchmr::io::images::{write_depth, write_rgb};
use synchmr::io::tum::{Trajectory, read_tum, write_tum};

const CASES: [&str; 4] = ["sim3_noisy", "rigid", "scaled_up", "assoc"];

fn expected() -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string("tests/fixtures/evo/expected.json").unwrap())
        .unwrap()
}

fn fixture(case: &str, which: &str) -> PathBuf {
    PathBuf::from(format!("tests/fixtures/evo/{case}_{which}.txt"))
}

#[test]
fn ate_agrees_with_evo_to_1e6() {
    let exp = expected();
    for case in CASES {
        let est = read_tum(&fixture(case, "est")).unwrap();
        let gt = read_tum(&fixture(case, "gt")).unwrap();
        let r = compare_trajectories(&est, &gt, 0.01).unwrap();
        for (mode, ate) in [("sim3", r.ate_sim3), ("se3", r.ate_se3)] {
            for (stat, ours) in [
                ("rmse", ate.stats.rmse),
                ("mean", ate.stats.mean),
                ("median", ate.stats.median),
                ("max", ate.stats.max),
            ] {
                let theirs = exp["cases"][case][mode][stat].as_f64().unwrap();
                assert!(
                    (ours - theirs).abs() < 1e-6,
                    "{case} {mode} {stat}: ours {ours}, evo {theirs}"
                );
            }
        }
    }
}

fn synchmr() -> Command {
    Command::new(env!("CARGO_BIN_EXE_synchmr"))
}

#[test]
fn cli_prints_evo_compatible_json() {
    let exp = expected();
    let out = synchmr()
        .args(["eval", "--json", "--est-traj"])
        .arg(fixture("assoc", "est"))
        .arg("--gt-traj")
        .arg(fixture("assoc", "gt"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let m: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let ours = m["camera"]["ate_sim3_m"].as_f64().unwrap();
    let theirs = exp["cases"]["assoc"]["sim3"]["rmse"].as_f64().unwrap();
    assert!((ours - theirs).abs() < 1e-6);
    assert!(
        (m["camera"]["ate_se3_m"].as_f64().unwrap()
            - exp["cases"]["assoc"]["se3"]["rmse"].as_f64().unwrap())
        .abs()
            < 1e-6
    );
    // The fixture's estimate was scaled by 0.8 from the truth: the Sim(3) scale back is 1.25.
    assert!((m["camera"]["scale"].as_f64().unwrap() - 1.25).abs() < 0.01);
}

#[test]
fn cli_rejects_bad_trajectories_with_the_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad traj.txt");
    std::fs::write(&bad, "0 0 0 0 0 0 0 1\n0.1 0 0 oops 0 0 0 1\n").unwrap();
    let out = synchmr()
        .args(["eval", "--est-traj"])
        .arg(&bad)
        .arg("--gt-traj")
        .arg(fixture("rigid", "gt"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad traj.txt:2: value 4 `oops` is not a number"),
        "{err}"
    );
}

/// A sequence folder with ground-truth cameras, depth and one body track, and a reconstruction
/// whose cameras are the truth scaled by 0.5, whose depth is 10 % too far, and whose body is the
/// truth moved by a constant 20 cm.
fn folders_with_known_errors(root: &Path) -> (PathBuf, PathBuf) {
    let (seq, rec) = (root.join("seq"), root.join("rec"));
    let n = 150;
    let k = Intrinsics::default_for(8, 6);
    write_json(
        &seq.join(folders::SEQUENCE_MANIFEST),
        &SequenceManifest {
            format: folders::SEQUENCE_FORMAT.into(),
            version: 1,
            name: "known".into(),
            fps: 30.0,
            frame_count: n,
            intrinsics: k,
            body_model: "bundled".into(),
            ground_truth: true,
            priors: None,
            floor: None,
        },
    )
    .unwrap();
    let poses: Vec<Se3> = (0..n)
        .map(|i| {
            let a = i as f64 * 0.02;
            Se3::new(
                synchmr::core::rotation::quat_from_axis_angle(DVec3::new(0.0, a, 0.0)),
                DVec3::new(3.0 * a.sin(), 0.1 * (3.0 * a).sin(), 3.0 * a.cos()),
            )
        })
        .collect();
    let stamps: Vec<f64> = (0..n).map(|i| i as f64 / 30.0).collect();
    write_tum(
        &seq.join("gt/cameras.tum"),
        &Trajectory {
            timestamps: stamps.clone(),
            world_from_cam: poses.clone(),
        },
    )
    .unwrap();
    let halved = poses
        .iter()
        .map(|p| Se3 {
            rotation: p.rotation,
            translation: p.translation * 0.5,
        })
        .collect();
    write_tum(
        &rec.join("stages/slam/cameras.tum"),
        &Trajectory {
            timestamps: stamps,
            world_from_cam: halved,
        },
    )
    .unwrap();
    let img = Grid::new(8, 6, [128u8; 3]);
    for i in 0..n {
        write_rgb(&seq.join("frames").join(frame_file(i, "png")), &img).unwrap();
        let d: Vec<f32> = (0..48).map(|p| 1.0 + p as f32 * 0.1).collect();
        write_depth(
            &seq.join("gt/depth").join(frame_file(i, "npy")),
            &Grid::from_vec(8, 6, d.clone()).unwrap(),
        )
        .unwrap();
        // Calibrated depth is the prior through calibration.json's map: here 1.1 D (the prior as
        // `.npy`, exact, as folders of earlier builds have it).
        write_depth(
            &rec.join("stages/depth/depth").join(frame_file(i, "npy")),
            &Grid::from_vec(8, 6, d.clone()).unwrap(),
        )
        .unwrap();
    }
    let calibration = synchmr::calibrate::Calibration {
        mode: synchmr::calibrate::CalibrationMode::Global,
        space: synchmr::calibrate::CalibrationSpace::Depth,
        scale: 1.1,
        offset_m: 0.0,
        per_frame: vec![[1.1, 0.0]; n],
        energies_before: Default::default(),
        energies_after: Default::default(),
        observations: vec![],
        iterations: 0,
        floor: None,
    };
    synchmr::io::folders::write_json(&rec.join("stages/calibrate/calibration.json"), &calibration)
        .unwrap();
    let walk = |offset: DVec3| {
        let params = (0..n)
            .map(|i| {
                let t = i as f64 / 30.0;
                let mut p = BodyParams {
                    global_orient: DVec3::new(0.0, 0.3 * t, 0.0),
                    ..Default::default()
                };
                p.body_pose[0] = DVec3::new(0.4 * (4.0 * t).sin(), 0.0, 0.0);
                p.body_pose[1] = DVec3::new(-0.4 * (4.0 * t).sin(), 0.0, 0.0);
                p.transl = DVec3::new(t, 0.0, 0.5 * t) + offset;
                p
            })
            .collect();
        BodyTrack {
            id: 0,
            frame_ids: (0..n).collect(),
            params,
            interpolated: vec![false; n],
        }
    };
    write_track(&seq.join("gt/bodies/person_00.npz"), &walk(DVec3::ZERO)).unwrap();
    write_track(
        &rec.join("stages/place/bodies/person_00.npz"),
        &walk(DVec3::new(0.2, 0.0, 0.0)),
    )
    .unwrap();
    folders::Reconstruction::create(
        &rec,
        ReconstructionManifest {
            format: folders::RECONSTRUCTION_FORMAT.into(),
            version: 1,
            input: seq.display().to_string(),
            fps: 30.0,
            frame_count: n,
            intrinsics: k,
            body_model: "bundled".into(),
            priors: "test".into(),
        },
    )
    .unwrap();
    (seq, rec)
}

#[test]
fn eval_of_a_reconstruction_measures_the_known_errors() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, rec) = folders_with_known_errors(dir.path());
    let out = synchmr()
        .arg("eval")
        .arg(&rec)
        .arg("--gt")
        .arg(&seq)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        table.contains("camera.ate_sim3_m") && table.contains("bodies.wa_mpjpe_mm"),
        "{table}"
    );
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rec.join("metrics.json")).unwrap()).unwrap();
    let get = |g: &str, k: &str| {
        m[g][k]
            .as_f64()
            .unwrap_or_else(|| panic!("{g}.{k} missing in {m}"))
    };
    // Cameras: a pure scale error. Sim(3) removes it; SE(3) cannot; the scale back is 2.
    assert!(get("camera", "ate_sim3_m") < 1e-9);
    assert!(get("camera", "ate_se3_m") > 0.1);
    assert!((get("camera", "scale") - 2.0).abs() < 1e-9);
    assert!((get("camera", "scale_error") - 1.0).abs() < 1e-9);
    // Depth 10 % too far everywhere: REL = 0.1, all within 1.25, RMSE = 0.1 × RMS depth.
    assert!((get("depth", "rel") - 0.1).abs() < 1e-6);
    assert_eq!(get("depth", "delta1"), 1.0);
    let rms: f64 = ((0..48).map(|p| (1.0 + p as f64 * 0.1).powi(2)).sum::<f64>() / 48.0).sqrt();
    assert!((get("depth", "rmse_m") - 0.1 * rms).abs() < 1e-5);
    // Bodies moved by a constant 20 cm: every world-aligned metric removes a translation, the
    // per-frame pose is exact, and accelerations are unchanged.
    for k in [
        "pa_mpjpe_mm",
        "wa_mpjpe_mm",
        "wa_mpjpe100_mm",
        "fa_mpjpe_mm",
        "w_mpjpe100_mm",
        "accel_error_mm",
    ] {
        assert!(get("bodies", k) < 1e-3, "bodies.{k} = {}", get("bodies", k));
    }
    assert_eq!(get("bodies", "tracks_matched"), 1.0);
}
