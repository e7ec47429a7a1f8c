//! `synchmr models install`: a depth model the test builds, served from 127.0.0.1 by a small HTTP
//! server that honours Range requests and can cut its first transfer short. The registry entries
//! come from `SYNCHMR_MODEL_REGISTRY`, the cache is `SYNCHMR_CACHE`: an install whose transfer is
//! interrupted and resumed, a download with the wrong checksum refused and deleted, `--from` a
//! wrong file refused naming both SHA-256s, and `synchmr run video.mp4` with the installed
//! disparity model by its name running calibrate and the calibrated SLAM.
#![allow(
    clippy::too_many_lines,
    reason = "each test is one scenario, read top to bottom: setup, action, every check"
)]

mod common;

use std::io::{Read, Write};
use std::net::TcpListener;
use std::path::Path;
use std::process::{Command, Output};
use std::sync::{Arc, Mutex};

use common::onnx_builder::{D, Graph, attr_int, attr_ints};

/// predicted_depth = mean over the channels + 4: a positive disparity, brighter = nearer.
fn disparity_model() -> Vec<u8> {
    let mut g = Graph::default();
    let x = g.input(
        "pixel_values",
        &[D::N(1), D::N(3), D::Sym("H"), D::Sym("W")],
    );
    let m = g.node(
        "ReduceMean",
        &[&x],
        vec![attr_ints("axes", &[1]), attr_int("keepdims", 0)],
        None,
    );
    let b = g.constant(&[1], vec![4.0]);
    g.node("Add", &[&m, &b], vec![], Some("predicted_depth"));
    g.output("predicted_depth", &[D::N(1), D::Sym("H"), D::Sym("W")]);
    g.encode()
}

/// Serves `body` at any path; the first response stops after `cut_first_at` bytes when given.
/// Returns the port and the `Range` header of every request (empty when none).
fn serve(body: Vec<u8>, cut_first_at: Option<usize>) -> (u16, Arc<Mutex<Vec<String>>>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let ranges = Arc::new(Mutex::new(Vec::new()));
    let seen = ranges.clone();
    std::thread::spawn(move || {
        for (i, stream) in listener.incoming().enumerate() {
            let Ok(mut s) = stream else { continue };
            let mut head = Vec::new();
            let mut byte = [0u8; 1];
            while !head.ends_with(b"\r\n\r\n") && s.read(&mut byte).is_ok_and(|n| n == 1) {
                head.push(byte[0]);
            }
            let head = String::from_utf8_lossy(&head).to_string();
            let range = head
                .lines()
                .find_map(|l| l.strip_prefix("Range: bytes="))
                .map(|r| r.trim().to_owned())
                .unwrap_or_default();
            seen.lock().unwrap().push(range.clone());
            let start: usize = range
                .strip_suffix('-')
                .and_then(|r| r.parse().ok())
                .unwrap_or(0);
            let n = body.len();
            let header = if range.is_empty() {
                format!("HTTP/1.1 200 OK\r\nContent-Length: {n}\r\nConnection: close\r\n\r\n")
            } else {
                format!(
                    "HTTP/1.1 206 Partial Content\r\nContent-Length: {}\r\nContent-Range: bytes {start}-{}/{n}\r\nConnection: close\r\n\r\n",
                    n - start,
                    n - 1
                )
            };
            let _ = s.write_all(header.as_bytes());
            let end = match cut_first_at {
                Some(cut) if i == 0 => cut,
                _ => n,
            };
            let _ = s.write_all(&body[start..end]);
        }
    });
    (port, ranges)
}

/// The CLI with its own cache folder; ONNX Runtime stays the one the setup installed.
fn synchmr(args: &[&str], cache: &Path, registry: &Path) -> Output {
    let runtime = std::env::var_os("ORT_DYLIB_PATH").unwrap_or_else(|| {
        synchmr::core::cache_dir()
            .unwrap()
            .join("onnxruntime/libonnxruntime.so.1.31.1")
            .into_os_string()
    });
    Command::new(env!("CARGO_BIN_EXE_synchmr"))
        .args(args)
        .env("SYNCHMR_CACHE", cache)
        .env("SYNCHMR_MODEL_REGISTRY", registry)
        .env("ORT_DYLIB_PATH", runtime)
        .output()
        .unwrap()
}

fn assert_succeeded(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn entry(name: &str, port: u16, sha256: &str) -> String {
    format!(
        "[[model]]\nname = \"{name}\"\nurl = \"http://127.0.0.1:{port}/models/{name}.onnx\"\nsize_mb = 0.001\nsha256 = \"{sha256}\"\nlicence = \"test\"\npreprocess = \"midas\"\noutput = \"inverse-relative\"\nabout = \"built by tests/install.rs\"\n\n"
    )
}

#[test]
fn a_model_is_installed_resumed_checked_and_used_by_its_name() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let model = disparity_model();
    let file = dir.path().join("built.onnx");
    std::fs::write(&file, &model).unwrap();
    let sha = synchmr::depth::registry::sha256_file(&file).unwrap();
    let half = model.len() / 2;
    let (port, ranges) = serve(model.clone(), Some(half));
    let registry = dir.path().join("registry.toml");
    std::fs::write(
        &registry,
        entry("tiny-disparity", port, &sha) + &entry("tiny-wrong", port, &"0".repeat(64)),
    )
    .unwrap();

    // The first transfer stops half way; the installer resumes it from there.
    let out = synchmr(&["models", "install", "tiny-disparity"], &cache, &registry);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("retrying") && err.contains("resuming tiny-disparity"),
        "{err}"
    );
    assert_eq!(
        *ranges.lock().unwrap(),
        vec![String::new(), format!("{half}-")],
        "one full request, then one for the rest"
    );
    let installed = cache.join("models/tiny-disparity.onnx");
    assert_eq!(std::fs::read(&installed).unwrap(), model);
    let listing = synchmr(&["models"], &cache, &registry);
    let text = String::from_utf8_lossy(&listing.stdout);
    assert!(
        text.contains(&format!("installed at {}", installed.display())),
        "{text}"
    );

    // A download whose SHA-256 is not the registry's is refused, named, and deleted.
    let out = synchmr(&["models", "install", "tiny-wrong"], &cache, &registry);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains(&format!(
            "http://127.0.0.1:{port}/models/tiny-wrong.onnx: SHA-256 {sha}"
        )) && err.contains("the download was deleted"),
        "{err}"
    );
    let left: Vec<_> = std::fs::read_dir(cache.join("models"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        left,
        vec!["tiny-disparity.onnx".to_string()],
        "nothing else stays"
    );

    // --from a file that is not the model: refused naming the file and both SHA-256s.
    let other = dir.path().join("other.onnx");
    std::fs::write(&other, b"not a model").unwrap();
    let out = synchmr(
        &[
            "models",
            "install",
            "tiny-disparity",
            "--from",
            other.to_str().unwrap(),
        ],
        &cache,
        &registry,
    );
    let err = String::from_utf8_lossy(&out.stderr);
    let other_sha = synchmr::depth::registry::sha256_file(&other).unwrap();
    assert!(!out.status.success());
    assert!(
        err.contains(&format!(
            "{}: SHA-256 {other_sha} is not the {sha} that tiny-disparity must have",
            other.display()
        )) && err.contains("not installed"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(&installed).unwrap(),
        model,
        "the installed file stays"
    );
    // --from the right file installs it without any transfer.
    std::fs::remove_file(&installed).unwrap();
    let requests = ranges.lock().unwrap().len();
    let out = synchmr(
        &[
            "models",
            "install",
            "tiny-disparity",
            "--from",
            file.to_str().unwrap(),
        ],
        &cache,
        &registry,
    );
    assert_succeeded(&out);
    assert_eq!(ranges.lock().unwrap().len(), requests);

    // A video run with the installed model by name: its disparity is calibrated against the
    // people and the SLAM runs calibrated.
    use synchmr::synth::{Scenario, SynthOptions, generate};
    let seq = dir.path().join("seq");
    let mut o = SynthOptions::new(Scenario::Orbit, 1);
    o.frames = 16;
    generate(o, &seq, &|_, _| {}).unwrap();
    let video = dir.path().join("orbit.mp4");
    common::encode_video(&seq.join("frames"), &video);
    let recon = dir.path().join("out");
    let out = synchmr(
        &[
            "run",
            video.to_str().unwrap(),
            "--out",
            recon.to_str().unwrap(),
            "--set",
            "depth.model=tiny-disparity",
        ],
        &cache,
        &registry,
    );
    assert_succeeded(&out);
    let json = |p: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(recon.join(p)).unwrap()).unwrap()
    };
    let cal = json("stages/calibrate/calibration.json");
    assert!(
        cal["scale"].as_f64().is_some_and(|s| s.is_finite()),
        "{cal}"
    );
    assert_eq!(cal["space"], "disparity", "{cal}");
    let slam = json("stages/slam/slam.json");
    assert_eq!(slam["mode"], "rgb-calibrated-mask", "{slam}");
    // A disparity calibration turns the measurement about the people (`slam.depth_slope = auto`).
    assert!(
        slam["depth_slope"].as_f64().is_some_and(f64::is_finite),
        "{slam}"
    );
}

/// A name that is neither known nor a file, and a known model not installed, are named with what
/// to do.
#[test]
fn unknown_and_uninstalled_models_say_what_to_do() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let registry = dir.path().join("registry.toml");
    std::fs::write(&registry, "").unwrap();
    let out = synchmr(&["models", "install", "midas-huge"], &cache, &registry);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no known model named \"midas-huge\"")
            && err.contains("depth-anything-v2-small, depth-anything-v2-small-int8"),
        "{err}"
    );
    let out = synchmr(
        &["models", "--set", "depth.model=depth-anything-v2-small"],
        &cache,
        &registry,
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("is a known model that is not installed here: run `synchmr models install depth-anything-v2-small`"),
        "{err}"
    );
}
