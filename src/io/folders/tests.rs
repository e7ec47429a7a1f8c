//! Unit tests of `io::folders`.

use super::*;

fn manifest() -> SequenceManifest {
    SequenceManifest {
        format: SEQUENCE_FORMAT.into(),
        version: 1,
        name: "t".into(),
        fps: 30.0,
        frame_count: 2,
        intrinsics: Intrinsics::default_for(4, 3),
        body_model: "bundled".into(),
        ground_truth: false,
        priors: None,
        floor: None,
    }
}

#[test]
fn sequence_manifest_is_checked() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let e = Sequence::open(root).unwrap_err().to_string();
    assert!(e.contains("sequence.json: not found"), "{e}");
    write_json(&root.join(SEQUENCE_MANIFEST), &manifest()).unwrap();
    let e = Sequence::open(root).unwrap_err().to_string();
    assert!(e.contains("frames/000000.png: missing"), "{e}");
    let img = crate::core::Grid::new(4, 3, [0u8; 3]);
    for i in 0..2 {
        images::write_rgb(&root.join("frames").join(frame_file(i, "png")), &img).unwrap();
    }
    let seq = Sequence::open(root).unwrap();
    assert_eq!(seq.frame(1).unwrap().width, 4);
    write_json(
        &root.join(SEQUENCE_MANIFEST),
        &SequenceManifest {
            fps: 0.0,
            ..manifest()
        },
    )
    .unwrap();
    assert!(
        Sequence::open(root)
            .unwrap_err()
            .to_string()
            .contains("`fps` = 0 must be a positive number")
    );
    std::fs::write(
        root.join(SEQUENCE_MANIFEST),
        r#"{"format": "synchmr-sequence", "version": 1, "nmae": "x"}"#,
    )
    .unwrap();
    let e = Sequence::open(root).unwrap_err().to_string();
    assert!(
        e.contains("sequence.json: invalid JSON: unknown field `nmae`"),
        "{e}"
    );
    // A frame of the wrong size is named.
    write_json(&root.join(SEQUENCE_MANIFEST), &manifest()).unwrap();
    images::write_rgb(
        &root.join("frames").join(frame_file(1, "png")),
        &crate::core::Grid::new(5, 3, [0u8; 3]),
    )
    .unwrap();
    let e = Sequence::open(root)
        .unwrap()
        .frame(1)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("000001.png: is 5x3, but the sequence is 4x3"),
        "{e}"
    );
}
