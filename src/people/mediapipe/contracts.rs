//! The shipped MediaPipe pose models (assets/models/, Apache-2.0) and their input/output contracts,
//! checked when a model is loaded so that a user's file of another layout is a named error.

use crate::onnx::{Contract, Dim, Elem, TensorSpec};

pub const DETECTOR_SIZE: usize = 224;
pub const LANDMARK_SIZE: usize = 256;
pub const ANCHORS: usize = 2254;
/// Landmarks per person: 33 BlazePose body landmarks and 6 auxiliary (the last two of which are
/// MediaPipe's ROI points for the next frame).
pub const LANDMARKS: usize = 39;
pub const BODY_LANDMARKS: usize = crate::core::landmarks::LANDMARKS;

pub(super) const BUNDLED_DETECTOR: &[u8] =
    include_bytes!("../../../assets/models/pose_detection.onnx");
pub(super) const BUNDLED_LANDMARKER: &[u8] =
    include_bytes!("../../../assets/models/pose_landmark_full.onnx");
pub const BUNDLED_DETECTOR_LABEL: &str = "<bundled>/pose_detection.onnx";
pub const BUNDLED_LANDMARKER_LABEL: &str = "<bundled>/pose_landmark_full.onnx";

/// The shipped models: label, bytes, contract.
pub fn bundled_models() -> [(&'static str, &'static [u8], Contract); 2] {
    [
        (BUNDLED_DETECTOR_LABEL, BUNDLED_DETECTOR, DETECTOR),
        (BUNDLED_LANDMARKER_LABEL, BUNDLED_LANDMARKER, LANDMARKER),
    ]
}

pub const DETECTOR: Contract = Contract {
    name: "pose detector",
    inputs: &[TensorSpec {
        name: "input_1",
        dims: &[
            Dim::Fixed(1),
            Dim::Fixed(224),
            Dim::Fixed(224),
            Dim::Fixed(3),
        ],
        meaning: "letterboxed RGB, −1…1",
        elem: Elem::F32,
    }],
    outputs: &[
        TensorSpec {
            name: "Identity",
            dims: &[Dim::Fixed(1), Dim::Fixed(2254), Dim::Fixed(12)],
            meaning: "per anchor: box cx, cy, w, h and 4 keypoints, input pixels relative to the anchor",
            elem: Elem::F32,
        },
        TensorSpec {
            name: "Identity_1",
            dims: &[Dim::Fixed(1), Dim::Fixed(2254), Dim::Fixed(1)],
            meaning: "score logits",
            elem: Elem::F32,
        },
    ],
};

pub const LANDMARKER: Contract = Contract {
    name: "pose landmarks",
    inputs: &[TensorSpec {
        name: "input_1",
        dims: &[
            Dim::Fixed(1),
            Dim::Fixed(256),
            Dim::Fixed(256),
            Dim::Fixed(3),
        ],
        meaning: "the rotated ROI crop, RGB 0…1",
        elem: Elem::F32,
    }],
    outputs: &[
        TensorSpec {
            name: "Identity",
            dims: &[Dim::Fixed(1), Dim::Fixed(195)],
            meaning: "39 × (x, y, z, visibility logit, presence logit), crop pixels",
            elem: Elem::F32,
        },
        TensorSpec {
            name: "Identity_1",
            dims: &[Dim::Fixed(1), Dim::Fixed(1)],
            meaning: "pose presence, 0…1",
            elem: Elem::F32,
        },
        TensorSpec {
            name: "Identity_2",
            dims: &[
                Dim::Fixed(1),
                Dim::Fixed(256),
                Dim::Fixed(256),
                Dim::Fixed(1),
            ],
            meaning: "segmentation logits over the crop",
            elem: Elem::F32,
        },
        TensorSpec {
            name: "Identity_4",
            dims: &[Dim::Fixed(1), Dim::Fixed(117)],
            meaning: "39 × 3 world landmarks, metres, hip-centred",
            elem: Elem::F32,
        },
    ],
};
