//! Malformed inputs through the CLI, one table: each case must fail with exit status 1 and a
//! message that names the file (or key) and what is wrong — never a panic — or, for inputs that
//! are odd but valid, run through. (Issue: bad input and faults; the ONNX cases are in
//! tests/onnx.rs, the config parser's own cases in src/pipeline/config.rs.)
#![allow(
    clippy::too_many_lines,
    reason = "each test is one scenario, read top to bottom: setup, action, every check"
)]

mod common;

use std::ffi::OsString;
use std::os::unix::ffi::OsStringExt;
use std::path::{Path, PathBuf};

use synchmr::io::npz::NpzOut;
use synchmr::synth::{Scenario, SynthOptions, generate};

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), target).unwrap();
        }
    }
}

/// A copy of `seq` whose first camera-frame body prior is replaced by `write(path)`.
fn with_body_prior(seq: &Path, at: &Path, write: impl Fn(&Path)) -> PathBuf {
    copy_dir(seq, at);
    let p = at.join("priors/bodies_cam/person_00.npz");
    std::fs::remove_file(&p).unwrap();
    write(&p);
    at.to_owned()
}

/// A body track of `n` frames with the given `transl` values and frame ids as `ids`.
fn track_npz(path: &Path, n: usize, transl: (Vec<usize>, Vec<f64>), ids: Option<Vec<f64>>) {
    let mut o = NpzOut::new();
    o.add("global_orient", &[n, 3], vec![0.0f64; 3 * n]);
    o.add("body_pose", &[n, 69], vec![0.0f64; 69 * n]);
    o.add("betas", &[n, 10], vec![0.0f64; 10 * n]);
    o.add("transl", &transl.0, transl.1);
    match ids {
        Some(f) => o.add("frame_ids", &[n], f),
        None => o.add("frame_ids", &[n], (0..n as i64).collect::<Vec<i64>>()),
    };
    o.write(path).unwrap();
}

#[test]
fn malformed_inputs_fail_with_the_file_and_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let seq = d.join("seq with spaces");
    let mut o = SynthOptions::new(Scenario::Orbit, 1);
    (o.frames, o.width, o.height) = (8, 128, 96);
    generate(o, &seq, &|_, _| {}).unwrap();
    let n = 8;

    // Videos: empty, cut short.
    let video = d.join("walk.mp4");
    common::encode_video(&seq.join("frames"), &video);
    std::fs::write(d.join("empty.mp4"), b"").unwrap();
    let bytes = std::fs::read(&video).unwrap();
    std::fs::write(d.join("cut.mp4"), &bytes[..bytes.len().min(3000)]).unwrap();
    // Images of two sizes.
    let mixed = d.join("mixed");
    std::fs::create_dir_all(&mixed).unwrap();
    std::fs::copy(seq.join("frames/000000.png"), mixed.join("000000.png")).unwrap();
    std::fs::copy(seq.join("frames/000001.png"), mixed.join("000001.png")).unwrap();
    synchmr::io::images::write_rgb(
        &mixed.join("000002.png"),
        &synchmr::core::Grid::new(64, 48, [90u8; 3]),
    )
    .unwrap();
    // Trajectories.
    let tum = |name: &str, text: &str| {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let gt = PathBuf::from("tests/fixtures/evo/rigid_gt.txt");
    let unsorted = tum(
        "unsorted.txt",
        "0 0 0 0 0 0 0 1\n0.2 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n",
    );
    let duplicate = tum(
        "duplicate.txt",
        "0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n0.1 1 0 0 0 0 0 1\n",
    );
    let short_line = tum("short.txt", "0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 1\n");
    let not_finite = tum("nan.txt", "0 0 0 0 0 0 0 1\n0.1 0 0 nan 0 0 0 1\n");
    // Body priors: a key missing, a wrong shape, a NaN, a wrong dtype, not an archive.
    let missing_key = with_body_prior(&seq, &d.join("missing key"), |p| {
        let mut o = NpzOut::new();
        o.add("global_orient", &[n, 3], vec![0.0f64; 3 * n]);
        o.write(p).unwrap();
    });
    let wrong_shape = with_body_prior(&seq, &d.join("wrong shape"), |p| {
        track_npz(p, n, (vec![n, 2], vec![0.0; 2 * n]), None)
    });
    let nan = with_body_prior(&seq, &d.join("nan"), |p| {
        let mut t = vec![1.0; 3 * n];
        t[4] = f64::NAN;
        track_npz(p, n, (vec![n, 3], t), None)
    });
    // Integral floats are accepted as frame ids (some writers store them so); halves are not.
    let wrong_dtype = with_body_prior(&seq, &d.join("wrong dtype"), |p| {
        track_npz(
            p,
            n,
            (vec![n, 3], vec![1.0; 3 * n]),
            Some((0..n).map(|i| i as f64 + 0.5).collect()),
        )
    });
    let garbage = with_body_prior(&seq, &d.join("garbage"), |p| {
        std::fs::write(p, b"PK\x03\x04 not really").unwrap()
    });
    let bad_toml = d.join("bad.toml");
    std::fs::write(&bad_toml, "[calibrate]\nlambda = \"big\"\n").unwrap();

    let os = |s: &str| OsString::from(s);
    let run = |input: &Path, extra: &[&str]| -> Vec<OsString> {
        let mut v = vec![
            os("run"),
            input.as_os_str().to_owned(),
            os("--out"),
            d.join(format!(
                "out-{}",
                input.file_name().unwrap().to_string_lossy()
            ))
            .into_os_string(),
        ];
        v.extend(extra.iter().map(|s| os(s)));
        v
    };
    let eval = |est: &Path| {
        vec![
            os("eval"),
            os("--est-traj"),
            est.as_os_str().to_owned(),
            os("--gt-traj"),
            gt.as_os_str().to_owned(),
        ]
    };
    let cases: Vec<(&str, Vec<OsString>, Vec<&str>)> = vec![
        (
            "empty video",
            run(&d.join("empty.mp4"), &[]),
            vec!["stage decode", "empty.mp4: cannot open as a video"],
        ),
        (
            "video cut short",
            run(&d.join("cut.mp4"), &[]),
            vec!["stage decode", "cut.mp4: cannot open as a video"],
        ),
        (
            "images of two sizes",
            run(&mixed, &[]),
            vec![
                "000002.png: is 64x48, but the first frame",
                "000000.png) is 128x96",
            ],
        ),
        (
            "no such input",
            run(&d.join("nothing here"), &[]),
            vec!["nothing here: does not exist"],
        ),
        (
            "unsorted timestamps",
            eval(&unsorted),
            vec!["unsorted.txt:3: timestamp 0.1 comes after 0.2"],
        ),
        (
            "duplicate timestamps",
            eval(&duplicate),
            vec!["duplicate.txt:3: duplicate timestamp 0.1"],
        ),
        (
            "a short TUM line",
            eval(&short_line),
            vec!["short.txt:2: expected 8 values", "found 7"],
        ),
        (
            "a NaN in a trajectory",
            eval(&not_finite),
            vec!["nan.txt:2: value 4 `nan` is not finite"],
        ),
        (
            "npz without a key",
            run(&missing_key, &["--priors", "import"]),
            vec!["stage bodies", "person_00.npz: key `body_pose` is missing"],
        ),
        (
            "npz of the wrong shape",
            run(&wrong_shape, &["--priors", "import"]),
            vec!["person_00.npz: `transl` has shape [8, 2], expected (8, 3)"],
        ),
        (
            "npz with a NaN",
            run(&nan, &["--priors", "import"]),
            vec![
                "person_00.npz: `transl` contains a non-finite value (NaN or Inf) at flat index 4",
            ],
        ),
        (
            "npz of the wrong dtype",
            run(&wrong_dtype, &["--priors", "import"]),
            vec![
                "person_00.npz: `frame_ids` has dtype non-integral float, expected an integer array",
            ],
        ),
        (
            "not an npz",
            run(&garbage, &["--priors", "import"]),
            vec!["person_00.npz: not a readable .npz archive"],
        ),
        (
            "unknown config key",
            run(&seq, &["--set", "slam.mood=rgb"]),
            vec!["--set slam.mood=rgb: unknown key `slam.mood`", "mode"],
        ),
        (
            "config value out of range",
            run(&seq, &["--set", "decode.long_side=5"]),
            vec!["decode.long_side = 5: must be 0 (keep) or in 32..=8192"],
        ),
        (
            "config of the wrong type",
            vec![
                os("run"),
                seq.as_os_str().to_owned(),
                os("--out"),
                d.join("o").into_os_string(),
                os("--config"),
                bad_toml.as_os_str().to_owned(),
            ],
            vec!["bad.toml: `calibrate.lambda` must be a number, got a string"],
        ),
        (
            "a stage that does not exist",
            run(&seq, &["--from", "dance"]),
            vec!["--from \"dance\": no such stage", "calibrate"],
        ),
    ];
    let bin = env!("CARGO_BIN_EXE_synchmr");
    let mut failures = Vec::new();
    for (name, args, wanted) in &cases {
        let out = std::process::Command::new(bin).args(args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        if out.status.code() != Some(1)
            || err.contains("panicked")
            || !wanted.iter().all(|w| err.contains(w))
        {
            failures.push(format!(
                "{name}: exit {:?}, stderr: {err}",
                out.status.code()
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Odd but valid inputs run through: a one-frame video (nothing to reconstruct; the run says the
/// result is up to scale), a sequence folder whose path has spaces and bytes that are not UTF-8,
/// a tiny one whose camera never moves, and one with a depth prior and nobody found in it.
#[test]
fn odd_but_valid_inputs_run_through() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let name = OsString::from_vec(b"seq \xff\xfe odd".to_vec());
    let seq = d.join(&name);
    let mut o = SynthOptions::new(Scenario::Orbit, 1);
    (o.frames, o.width, o.height) = (8, 128, 96);
    generate(o, &seq, &|_, _| {}).unwrap();
    let bin = env!("CARGO_BIN_EXE_synchmr");
    let out = std::process::Command::new(bin)
        .arg("run")
        .arg(&seq)
        .arg("--out")
        .arg(d.join(OsString::from_vec(b"out \xff".to_vec())))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let single = d.join("single");
    std::fs::create_dir_all(&single).unwrap();
    std::fs::copy(seq.join("frames/000000.png"), single.join("000000.png")).unwrap();
    let video = d.join("one frame.mp4");
    common::encode_video(&single, &video);
    let out = std::process::Command::new(bin)
        .arg("run")
        .arg(&video)
        .arg("--out")
        .arg(d.join("one-out"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && err.contains("up to scale"), "{err}");
    // A sequence so small that its SLAM camera never moves (found while seeding tests/fuzz.rs):
    // the reconstruction stands, and its camera is measured with the rigid alignment, which is
    // the similarity one for a single position (docs/METRICS.md). With the true ids (affine.json):
    // at 64 × 48 the default priors' simulated detector keeps the tracker from confirming anyone
    // in 6 frames, which is the next case.
    let run_tiny = |name: &str, priors: synchmr::synth::SimPriorsConfig| {
        let tiny = d.join(name);
        let mut o = SynthOptions::new(Scenario::Orbit, 5);
        (o.frames, o.width, o.height) = (6, 64, 48);
        o.priors = priors;
        generate(o, &tiny, &|_, _| {}).unwrap();
        let out_dir = d.join(format!("{name}-out"));
        let out = std::process::Command::new(bin)
            .arg("run")
            .arg(&tiny)
            .arg("--out")
            .arg(&out_dir)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{name}: {err}");
        let read = |f: &str| -> serde_json::Value {
            serde_json::from_str(&std::fs::read_to_string(out_dir.join(f)).expect(f)).unwrap()
        };
        (read("metrics.json"), read("report.json"))
    };
    let (metrics, _) = run_tiny("tiny", synchmr::synth::SimPriorsConfig::affine());
    let camera = &metrics["camera"];
    assert_eq!(camera["scale"], 1.0, "{camera}");
    assert_eq!(camera["ate_sim3_m"], camera["ate_se3_m"], "{camera}");
    // Nobody confirmed, a depth prior there: nothing to calibrate it against, and the run goes on
    // without a calibration (the SLAM monocular) instead of failing.
    let (_, report) = run_tiny("nobody", synchmr::synth::SimPriorsConfig::default());
    let calibrate = report["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["stage"] == "calibrate")
        .expect("the calibrate stage in the report");
    assert_eq!(calibrate["summary"]["mode"], "none", "{calibrate}");
    assert!(
        calibrate["summary"]["reason"]
            .as_str()
            .is_some_and(|r| r.starts_with("nobody to calibrate")),
        "{calibrate}"
    );
}
