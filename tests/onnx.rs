//! The ONNX Runtime plumbing on models the test builds: a model that fits its contract runs and
//! returns what the graph computes; one that does not is refused with a message naming the file
//! and the mismatch.

mod common;

use common::onnx_builder::{D, Graph};
use synchmr::onnx::{Contract, Dim, Elem, Model, OnnxError, TensorSpec};

const CONTRACT: Contract = Contract {
    name: "test",
    inputs: &[TensorSpec {
        name: "x",
        dims: &[Dim::Fixed(1), Dim::Any("N"), Dim::Fixed(3)],
        meaning: "points",
        elem: Elem::F32,
    }],
    outputs: &[TensorSpec {
        name: "y",
        dims: &[Dim::Fixed(1), Dim::Any("N"), Dim::Fixed(3)],
        meaning: "moved points",
        elem: Elem::F32,
    }],
};

/// y = 2 x + [1, 2, 3], with the given input name and last dimension.
fn affine_model(input: &str, last: i64) -> Vec<u8> {
    let mut g = Graph::default();
    let x = g.input(input, &[D::N(1), D::Sym("N"), D::N(last)]);
    let two = g.constant(&[1], vec![2.0]);
    let offset = g.constant(&[last], (1..=last).map(|v| v as f32).collect());
    let scaled = g.node("Mul", &[&x, &two], vec![], None);
    g.node("Add", &[&scaled, &offset], vec![], Some("y"));
    g.output("y", &[D::N(1), D::Sym("N"), D::N(last)]);
    g.encode()
}

#[test]
fn a_model_that_fits_runs_and_computes_its_graph() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("affine.onnx");
    std::fs::write(&path, affine_model("x", 3)).unwrap();
    let model = Model::load(&path, CONTRACT).unwrap();
    assert_eq!(model.input_shape(0), &[1, -1, 3]);
    let x: Vec<f32> = (0..12).map(|v| v as f32 * 0.5).collect();
    let out = model.run(vec![(vec![1, 4, 3], x.clone())]).unwrap();
    assert_eq!(out[0].0, vec![1, 4, 3]);
    for (i, (y, x)) in out[0].1.iter().zip(&x).enumerate() {
        assert_eq!(*y, 2.0 * x + (i % 3 + 1) as f32);
    }
    // A shape that does not hold its data is refused before the runtime sees it.
    let err = model.run(vec![(vec![1, 5, 3], x)]).unwrap_err().to_string();
    assert!(
        err.contains("affine.onnx") && err.contains("does not hold 12 values"),
        "{err}"
    );
}

#[test]
fn models_that_do_not_fit_are_refused_naming_the_file_and_the_mismatch() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, Vec<u8>, &[&str]); 4] = [
        (
            "renamed input.onnx",
            affine_model("points", 3),
            &["no input named `x`", "`points`"],
        ),
        (
            "wrong shape.onnx",
            affine_model("x", 4),
            &["input `x` has shape [1, ?, 4], expected [1, N, 3]"],
        ),
        (
            "garbage.onnx",
            b"this is not a protobuf".to_vec(),
            &["not a loadable ONNX model"],
        ),
        ("empty.onnx", Vec::new(), &["not a loadable ONNX model"]),
    ];
    for (name, bytes, wanted) in cases {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let err = Model::load(&path, CONTRACT).unwrap_err();
        let msg = err.to_string();
        assert!(msg.starts_with(&path.display().to_string()), "{msg}");
        for w in wanted {
            assert!(msg.contains(w), "{name}: {msg}");
        }
    }
    let missing = dir.path().join("absent.onnx");
    assert!(matches!(
        Model::load(&missing, CONTRACT),
        Err(OnnxError::ModelMissing { .. })
    ));
}

/// The denoiser that tools/denoiser_reference.py exports (width 32, 2 layers, random weights)
/// fits the `onnx` refinement backend's contract, and ONNX Runtime reproduces PyTorch's outputs
/// on the inputs saved beside it (tests/fixtures/denoiser/, made by
/// `denoiser_reference.py --export … --golden … --width 32 --layers 2 --heads 4 --randomize-heads`).
#[test]
fn the_pytorch_reference_denoiser_fits_the_contract_and_matches_pytorch() {
    use synchmr::humans::denoise::DENOISER;
    use synchmr::io::npz::Npz;
    let dir = std::path::Path::new("tests/fixtures/denoiser");
    let model = Model::load(&dir.join("reference_tiny.onnx"), DENOISER).unwrap();
    let mut golden = Npz::open(&dir.join("reference_tiny_golden.npz")).unwrap();
    let mut input = |key: &str| {
        let a = golden.floats(key, "").unwrap();
        (
            a.shape().to_vec(),
            a.iter().map(|v| *v as f32).collect::<Vec<f32>>(),
        )
    };
    let inputs = vec![input("smpl"), input("valid"), input("scene")];
    assert_eq!(inputs[2].0, vec![1, 100, 16, 7]);
    let outputs = model.run(inputs).unwrap();
    for ((shape, values), key) in
        outputs
            .iter()
            .zip(["d_global_orient", "d_body_pose", "d_betas", "d_transl"])
    {
        let want = golden.floats(key, "").unwrap();
        assert_eq!(shape, want.shape(), "{key}");
        let worst = values
            .iter()
            .zip(want.iter())
            .map(|(a, b)| (f64::from(*a) - b).abs())
            .fold(0.0, f64::max);
        assert!(
            worst < 1e-4,
            "{key}: ONNX Runtime differs from PyTorch by {worst}"
        );
        // Random heads: the residuals are not the identity, so the comparison is not trivial.
        let spread = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(spread > 0.01, "{key}");
    }
}

/// A flow "network" that answers a constant flow proportional to the frames' brightness change:
/// (mean(image2) − mean(image1)) · k, so that image1 → image2 and back are consistent. With
/// `fixed` the model takes 80 × 60 inputs (the frames are resampled to it).
fn brightness_flow_model(k: [f32; 2], fixed: bool) -> Vec<u8> {
    use common::onnx_builder::{Graph, attr_int};
    let mut g = Graph::default();
    let (h, w) = if fixed {
        (D::N(60), D::N(80))
    } else {
        (D::Sym("H"), D::Sym("W"))
    };
    let (h2, w2) = if fixed {
        (D::N(60), D::N(80))
    } else {
        (D::Sym("H"), D::Sym("W"))
    };
    let a = g.input("image1", &[D::N(1), D::N(3), h, w]);
    let b = g.input("image2", &[D::N(1), D::N(3), h2, w2]);
    let ma = g.node("ReduceMean", &[&a], vec![attr_int("keepdims", 0)], None);
    let mb = g.node("ReduceMean", &[&b], vec![attr_int("keepdims", 0)], None);
    let diff = g.node("Sub", &[&mb, &ma], vec![], None);
    let kc = g.constant(&[1, 2, 1, 1], k.to_vec());
    let per_pixel = g.node("Mul", &[&diff, &kc], vec![], None);
    let (s, e, ax) = (
        g.constant_i64(vec![0]),
        g.constant_i64(vec![2]),
        g.constant_i64(vec![1]),
    );
    let two = g.node("Slice", &[&a, &s, &e, &ax], vec![], None);
    let zero = g.constant(&[1], vec![0.0]);
    let zeros = g.node("Mul", &[&two, &zero], vec![], None);
    g.node("Add", &[&zeros, &per_pixel], vec![], Some("flow"));
    let (h3, w3) = if fixed {
        (D::N(60), D::N(80))
    } else {
        (D::Sym("H"), D::Sym("W"))
    };
    g.output("flow", &[D::N(1), D::N(2), h3, w3]);
    g.encode()
}

#[test]
fn a_learned_flow_model_gives_the_slam_its_targets_and_confidences() {
    use glam::DVec2;
    use synchmr::core::Grid;
    use synchmr::slam::flow::Correspondence;
    use synchmr::slam::learned_flow::OnnxFlow;
    use synchmr::slam::pyramid::Pyramid;
    // A smooth texture and the same texture moved by (3, −2) pixels and brightened by 20 levels.
    let texture = |sx: f64, sy: f64, lift: f64| {
        let mut img = Grid::new(160, 120, [0u8; 3]);
        for y in 0..120u32 {
            for x in 0..160u32 {
                let (u, v) = (x as f64 - sx, y as f64 - sy);
                let f = 0.45
                    + 0.2 * (u * 0.31).sin() * (v * 0.17).cos()
                    + 0.15 * ((u + 2.0 * v) * 0.11).sin();
                let g = (f * 255.0 + lift).clamp(0.0, 255.0).round() as u8;
                img.set(x, y, [g, g, g]);
            }
        }
        img
    };
    let (a, b) = (
        Pyramid::new(&texture(0.0, 0.0, 0.0), 3),
        Pyramid::new(&texture(3.0, -2.0, 20.0), 3),
    );
    let c = Pyramid::new(&texture(-5.0, 4.0, 20.0), 3);
    let mean = |p: &Pyramid| {
        p.levels[0].data.iter().map(|v| f64::from(*v)).sum::<f64>() / p.levels[0].data.len() as f64
    };
    let dm = (mean(&b) - mean(&a)) as f32;
    let dir = tempfile::tempdir().unwrap();
    let points: Vec<DVec2> = (0..6)
        .flat_map(|i| {
            (0..4).map(move |j| DVec2::new(30.0 + 20.0 * i as f64, 25.0 + 20.0 * j as f64))
        })
        .collect();
    let mut guesses: Vec<Option<DVec2>> = points.iter().map(|p| Some(*p)).collect();
    guesses[5] = None;
    // Dynamic input size: flow in frame pixels. Fixed 80 × 60: flow in half-size pixels.
    for (fixed, k) in [
        (false, [3.0 / dm, -2.0 / dm]),
        (true, [1.5 / dm, -1.0 / dm]),
    ] {
        let path = dir.path().join(format!("flow_{fixed}.onnx"));
        std::fs::write(&path, brightness_flow_model(k, fixed)).unwrap();
        let flow = OnnxFlow::load(&path).unwrap();
        let matches = flow.track(&a, &b, &points, &guesses);
        assert!(flow.take_error().is_none());
        for (i, (p, m)) in points.iter().zip(&matches).enumerate() {
            if i == 5 {
                assert_eq!(m.confidence, 0.0, "a point without a guess is not matched");
                continue;
            }
            assert!(
                (m.target - (*p + DVec2::new(3.0, -2.0))).length() < 1e-3,
                "fixed {fixed}: {p} → {}",
                m.target
            );
            assert!(
                m.confidence > 0.9,
                "fixed {fixed}: confidence {}",
                m.confidence
            );
        }
        // A frame moved the other way (same brightness change, so the same flow answer): the
        // answer is wrong there, and the patches' ZNCC says so.
        let wrong = flow.track(&a, &c, &points, &guesses);
        let mean_conf =
            wrong.iter().map(|m| f64::from(m.confidence)).sum::<f64>() / wrong.len() as f64;
        assert!(
            mean_conf < 0.3,
            "wrong matches trusted: mean confidence {mean_conf}"
        );
    }
}

/// A stage backed by a model that does not fit stops with the model's path and the mismatch, and
/// the stages before it stay done.
#[test]
fn a_stage_backed_by_a_wrong_or_missing_model_fails_naming_the_file() {
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;
    use synchmr::pipeline::{Config, Pipeline, StageId, StageStatus};
    use synchmr::synth::{Scenario, SynthOptions, generate};
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("seq");
    let mut o = SynthOptions::new(Scenario::Pan, 1);
    o.frames = 12;
    (o.width, o.height) = (128, 96);
    generate(o, &root, &|_, _| {}).unwrap();
    let wrong = dir.path().join("flow net.onnx");
    std::fs::write(&wrong, affine_model("x", 3)).unwrap();
    let missing = dir.path().join("no denoiser.onnx");
    let cases = [
        (
            vec![
                "priors.source=models".to_string(),
                format!("depth.model={}", wrong.display()),
            ],
            "stage depth",
            "does not fit the monocular depth contract: it has no input named `pixel_values`",
            &wrong,
            StageId::Decode,
        ),
        (
            vec![
                "slam.flow=onnx".to_string(),
                format!("slam.flow_model={}", wrong.display()),
            ],
            "stage slam",
            "does not fit the optical flow contract: it has no input named `image1`",
            &wrong,
            StageId::Calibrate,
        ),
        (
            vec![
                "refine.backend=onnx".to_string(),
                format!("refine.onnx_model={}", missing.display()),
            ],
            "stage refine",
            "no such model file (the scene-aware denoiser model)",
            &missing,
            StageId::Place,
        ),
    ];
    for (sets, stage, wanted, path, last_done) in cases {
        let out = dir.path().join(format!("out-{stage}"));
        let config = Config::from_sources(&[], &sets).unwrap();
        let p = Pipeline::new(&root, &out, config).unwrap();
        let err = p
            .run(None, Arc::new(|_| {}), Arc::new(AtomicBool::new(false)))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(stage)
                && err.contains(wanted)
                && err.contains(&path.display().to_string()),
            "{err}"
        );
        let status = p.status().unwrap();
        assert!(
            status
                .iter()
                .filter(|(s, _)| *s <= last_done)
                .all(|(_, st)| *st == StageStatus::Done),
            "{status:?}"
        );
    }
}

/// `synchmr models`: the runtime, each backend's selected file and whether it loads; exit 1 when a
/// selected model or its runtime does not load (a runtime that is missing, or not a library).
#[test]
fn synchmr_models_reports_the_runtime_and_each_selected_model() {
    let exe = env!("CARGO_BIN_EXE_synchmr");
    let dir = tempfile::tempdir().unwrap();
    let wrong = dir.path().join("wrong.onnx");
    std::fs::write(&wrong, affine_model("x", 3)).unwrap();
    let reference = "tests/fixtures/denoiser/reference_tiny.onnx";
    let run = |sets: &[String], runtime: Option<&str>| {
        let mut cmd = std::process::Command::new(exe);
        cmd.arg("models");
        for s in sets {
            cmd.args(["--set", s]);
        }
        if let Some(r) = runtime {
            cmd.env("ORT_DYLIB_PATH", r);
        }
        let out = cmd.output().unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
        )
    };
    let (code, text) = run(&[], None);
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains("(loads)")
            && text.contains("in  smpl [1, 100, 109]")
            && text.contains("out flow [1, 2, H, W]"),
        "{text}"
    );
    let denoiser = [
        "refine.backend=onnx".to_string(),
        format!("refine.onnx_model={reference}"),
    ];
    let (code, text) = run(&denoiser, None);
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains(&format!("{reference} (loads, fits the contract)")),
        "{text}"
    );
    let (code, text) = run(
        &[
            "slam.flow=onnx".to_string(),
            format!("slam.flow_model={}", wrong.display()),
        ],
        None,
    );
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains("does not fit the optical flow contract: it has no input named `image1`"),
        "{text}"
    );
    let (code, text) = run(&denoiser, Some("/nonexistent/libonnxruntime.so.1.31.1"));
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("ONNX Runtime 1.31.1 was not found (looked at /nonexistent/libonnxruntime.so.1.31.1); run tools/setup.sh"), "{text}");
    let (code, text) = run(&denoiser, Some("Cargo.toml"));
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains("Cargo.toml: cannot load ONNX Runtime"),
        "{text}"
    );
    // Nothing selected: a missing runtime is reported but not an error.
    let (code, _) = run(&[], Some("/nonexistent/libonnxruntime.so.1.31.1"));
    assert_eq!(code, Some(0));
}

/// predicted_depth = a · (mean over the channels) + b, at the input's size; `fixed` pins the
/// input to 48 × 64.
fn channel_mean_depth_model(a: f32, b: f32, fixed: bool) -> Vec<u8> {
    use common::onnx_builder::{attr_int, attr_ints};
    let mut g = Graph::default();
    let (h, w) = if fixed {
        (D::N(48), D::N(64))
    } else {
        (D::Sym("H"), D::Sym("W"))
    };
    let x = g.input("pixel_values", &[D::N(1), D::N(3), h, w]);
    let m = g.node(
        "ReduceMean",
        &[&x],
        vec![attr_ints("axes", &[1]), attr_int("keepdims", 0)],
        None,
    );
    let (ca, cb) = (g.constant(&[1], vec![a]), g.constant(&[1], vec![b]));
    let scaled = g.node("Mul", &[&m, &ca], vec![], None);
    g.node("Add", &[&scaled, &cb], vec![], Some("predicted_depth"));
    let (h, w) = if fixed {
        (D::N(48), D::N(64))
    } else {
        (D::Sym("H"), D::Sym("W"))
    };
    g.output("predicted_depth", &[D::N(1), h, w]);
    g.encode()
}

/// Each model family's normalisation reaches the network (a uniform frame stays uniform through
/// any resize, so the output is known exactly), a fixed input size is honoured, the output comes
/// back at the frame's size, and each output kind is read as documented.
#[test]
fn a_depth_model_gets_its_familys_preprocessing_and_its_output_comes_back_at_frame_size() {
    use synchmr::core::Grid;
    use synchmr::depth::{DepthModel, DepthOutput, Preprocess};
    let dir = tempfile::tempdir().unwrap();
    let colour = [200u8, 100, 50];
    let frame = Grid::new(80, 60, colour);
    let normalised = |mean: [f32; 3], std: [f32; 3]| {
        (0..3)
            .map(|c| (f32::from(colour[c]) / 255.0 - mean[c]) / std[c])
            .sum::<f32>()
            / 3.0
    };
    let families = [
        (
            Preprocess::DepthAnything,
            normalised([0.485, 0.456, 0.406], [0.229, 0.224, 0.225]),
        ),
        (Preprocess::Midas, normalised([0.5; 3], [0.5; 3])),
        (Preprocess::Zoedepth, normalised([0.5; 3], [0.5; 3])),
    ];
    for fixed in [false, true] {
        let path = dir.path().join(format!("depth_{fixed}.onnx"));
        std::fs::write(&path, channel_mean_depth_model(2.0, 3.0, fixed)).unwrap();
        for (pre, m) in families {
            let d = DepthModel::load(&path, DepthOutput::Metric, pre)
                .unwrap()
                .predict(&frame)
                .unwrap();
            assert_eq!((d.width, d.height), (80, 60));
            let want = 2.0 * m + 3.0;
            assert!(
                d.data.iter().all(|v| (v - want).abs() < 1e-4),
                "{pre:?} fixed {fixed}: {} vs {want}",
                d.data[0]
            );
        }
        // Disparity: normalised to a median of 1 and inverted.
        let d = DepthModel::load(&path, DepthOutput::InverseRelative, Preprocess::Midas)
            .unwrap()
            .predict(&frame)
            .unwrap();
        assert!(
            d.data.iter().all(|v| (v - 1.0).abs() < 1e-5),
            "{}",
            d.data[0]
        );
    }
    // A non-positive depth is no depth.
    let path = dir.path().join("negative.onnx");
    std::fs::write(&path, channel_mean_depth_model(1.0, -10.0, false)).unwrap();
    let d = DepthModel::load(&path, DepthOutput::Relative, Preprocess::Midas)
        .unwrap()
        .predict(&frame)
        .unwrap();
    assert!(d.data.iter().all(|v| v.is_nan()));
}

/// With a depth network the frames' priors get calibrated: `depth` writes D^m per frame from the
/// network, `calibrate` solves (s, o) against the fitted people, and the SLAM runs in its
/// calibrated mode.
#[test]
fn a_depth_network_feeds_calibration_and_the_calibrated_slam() {
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;
    use synchmr::pipeline::{Config, Pipeline};
    use synchmr::synth::{Scenario, SynthOptions, generate};
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("seq");
    let mut o = SynthOptions::new(Scenario::Orbit, 1);
    o.frames = 16;
    generate(o, &root, &|_, _| {}).unwrap();
    let model = dir.path().join("depth.onnx");
    // A relative depth that grows with brightness: wrong, but a depth the calibration can scale.
    std::fs::write(&model, channel_mean_depth_model(1.0, 4.0, false)).unwrap();
    let sets = [
        "priors.source=models".to_string(),
        format!("depth.model={}", model.display()),
        "depth.output=relative".into(),
    ];
    let p = Pipeline::new(
        &root,
        &dir.path().join("out"),
        Config::from_sources(&[], &sets).unwrap(),
    )
    .unwrap();
    let report = p
        .run(None, Arc::new(|_| {}), Arc::new(AtomicBool::new(false)))
        .unwrap();
    let summary = |name: &str| {
        report
            .stages
            .iter()
            .find(|s| s.stage.name() == name)
            .unwrap()
            .summary
            .clone()
    };
    assert_eq!(summary("depth")["depth_kind"], "relative");
    assert!(summary("depth")["valid_fraction"].as_f64().unwrap() > 0.99);
    let cal = summary("calibrate");
    assert!(
        cal["observations"].as_u64().unwrap() > 0
            && cal["scale"]
                .as_f64()
                .is_some_and(|s| s.is_finite() && s > 0.0),
        "{cal}"
    );
    // This "network" is brightness, not geometry: the floor's tiles fit it best reversed (s < 0
    // measured), which the calibration refuses, keeping the people's map.
    assert_eq!(cal["floor"]["applied"], false, "{cal}");
    assert_eq!(summary("slam")["mode"], "rgb-calibrated-mask");
    assert!(
        dir.path()
            .join("out/stages/depth/depth/000015.png")
            .is_file()
    );
}

/// An HMR2.0-style regressor that sees the crop (its mean enters β₀ with weight 0) and answers
/// with fixed rotations (Φ = π about x: upright in OpenCV axes, θ = rest), β = (0.5, 0, …) and the
/// crop camera (0.8, 0.1, −0.2).
fn fixed_hmr_model() -> Vec<u8> {
    use common::onnx_builder::attr_int;
    let mut g = Graph::default();
    let x = g.input("image", &[D::N(1), D::N(3), D::N(256), D::N(256)]);
    let mean = g.node("ReduceMean", &[&x], vec![attr_int("keepdims", 0)], None);
    let zero = g.constant(&[1], vec![0.0]);
    let nothing = g.node("Mul", &[&mean, &zero], vec![], None);
    let out = |g: &mut Graph, name: &str, dims: &[i64], values: Vec<f32>| {
        let c = g.constant(dims, values);
        g.node("Add", &[&c, &nothing], vec![], Some(name));
        g.output(name, &dims.iter().map(|d| D::N(*d)).collect::<Vec<_>>());
    };
    out(
        &mut g,
        "global_orient",
        &[1, 1, 3, 3],
        vec![1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0],
    );
    out(
        &mut g,
        "body_pose",
        &[1, 23, 3, 3],
        (0..23)
            .flat_map(|_| [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
            .collect(),
    );
    out(
        &mut g,
        "betas",
        &[1, 10],
        (0..10).map(|i| if i == 0 { 0.5 } else { 0.0 }).collect(),
    );
    out(&mut g, "pred_cam", &[1, 3], vec![0.8, 0.1, -0.2]);
    g.encode()
}

/// `bodies.backend = "hmr"`: each tracked person's crop goes through the regressor and its crop
/// camera becomes the full-frame translation of 4DHumans' `cam_crop_to_full`.
#[test]
fn a_body_regressor_gives_camera_frame_bodies_from_crops_around_each_track() {
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;
    use synchmr::people::hmr::{cam_crop_to_full, crop_box};
    use synchmr::pipeline::{Config, Pipeline};
    use synchmr::synth::{Scenario, SynthOptions, generate};
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("seq");
    let mut o = SynthOptions::new(Scenario::Orbit, 1);
    o.frames = 12;
    generate(o, &root, &|_, _| {}).unwrap();
    let model = dir.path().join("hmr.onnx");
    std::fs::write(&model, fixed_hmr_model()).unwrap();
    let models_toml = dir.path().join("models.toml");
    std::fs::write(&models_toml, "hmr = \"hmr.onnx\"\n").unwrap();
    let mut sets = synchmr::pipeline::config::models_file_sets(&models_toml).unwrap();
    sets.push("priors.source=models".into());
    let out = dir.path().join("out");
    let p = Pipeline::new(&root, &out, Config::from_sources(&[], &sets).unwrap()).unwrap();
    let report = p
        .run(None, Arc::new(|_| {}), Arc::new(AtomicBool::new(false)))
        .unwrap();
    let bodies = report
        .stages
        .iter()
        .find(|s| s.stage.name() == "bodies")
        .unwrap()
        .summary
        .clone();
    assert_eq!(bodies["backend"], "hmr");
    let k = synchmr::pipeline::stages::read_decode_info(&out)
        .unwrap()
        .intrinsics;
    let tracks = synchmr::pipeline::stages::read_bodies(&out).unwrap();
    assert!(!tracks.is_empty(), "{bodies}");
    let mut checked = 0;
    for t in &tracks {
        let (_, landmarks) = synchmr::io::landmarks::read_landmarks(
            &out.join(format!("stages/people/landmarks/person_{:02}.npz", t.id)),
            0,
        )
        .unwrap();
        for (f, params) in t.frame_ids.iter().zip(&t.params) {
            let l = landmarks.iter().find(|l| l.frame == *f).unwrap();
            let (centre, side) = crop_box(l, 0.5).unwrap();
            let want = cam_crop_to_full([0.8, 0.1, -0.2], centre, side, &k).unwrap();
            assert!(
                (params.transl - want).length() < 1e-4,
                "frame {f}: {} vs {want}",
                params.transl
            );
            assert!(
                (params.global_orient - glam::DVec3::new(std::f64::consts::PI, 0.0, 0.0)).length()
                    < 1e-4,
                "{}",
                params.global_orient
            );
            assert!(params.body_pose.iter().all(|j| j.length() < 1e-6));
            assert!((params.betas[0] - 0.5).abs() < 1e-6);
            checked += 1;
        }
    }
    assert!(checked >= 10, "{checked}");
}
