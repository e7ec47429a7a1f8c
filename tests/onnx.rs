//! The ONNX Runtime plumbing on models the test builds: a model that fits its contract runs and
//! returns what the graph computes; one that does not is refused with a message naming the file
//! and the mismatch.

mod common;

use common::onnx_builder::{Graph, D};
use synchmr::onnx::{Contract, Dim, Model, OnnxError, TensorSpec};

const CONTRACT: Contract = Contract {
    name: "test",
    inputs: &[TensorSpec { name: "x", dims: &[Dim::Fixed(1), Dim::Any("N"), Dim::Fixed(3)], meaning: "points" }],
    outputs: &[TensorSpec { name: "y", dims: &[Dim::Fixed(1), Dim::Any("N"), Dim::Fixed(3)], meaning: "moved points" }],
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
    assert!(err.contains("affine.onnx") && err.contains("does not hold 12 values"), "{err}");
}

#[test]
fn models_that_do_not_fit_are_refused_naming_the_file_and_the_mismatch() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, Vec<u8>, &[&str]); 4] = [
        ("renamed input.onnx", affine_model("points", 3), &["no input named `x`", "`points`"]),
        ("wrong shape.onnx", affine_model("x", 4), &["input `x` has shape [1, ?, 4], expected [1, N, 3]"]),
        ("garbage.onnx", b"this is not a protobuf".to_vec(), &["not a loadable ONNX model"]),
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
    assert!(matches!(Model::load(&missing, CONTRACT), Err(OnnxError::ModelMissing { .. })));
}
