//! The model backends of this build, for `synchmr models` and the app: which stage each backs
//! (the shipped MediaPipe pose models, and the user-supplied ONNX files),
//! the config key naming its file, the file the current config would load, and its contract
//! (docs/MODELS.md). Checking a backend loads the model exactly as its stage would.

use std::path::PathBuf;

use super::Config;
use crate::humans::refine::RefineBackend;
use crate::onnx::{Contract, Model, OnnxError};
use crate::slam::FlowBackend;

/// One model backend.
#[derive(Clone, Debug)]
pub struct Backend {
    pub stage: &'static str,
    pub key: &'static str,
    pub contract: Contract,
    /// The file the config names, if the config selects this backend.
    pub file: Option<PathBuf>,
    /// Why no file is used, when `file` is `None` (the classical default is selected, …).
    pub unused_because: String,
    /// A model shipped in the binary instead of a file: its label and bytes.
    pub bundled: Option<(&'static str, &'static [u8])>,
}

/// Every ONNX backend with the files `config` selects.
pub fn backends(config: &Config) -> Vec<Backend> {
    let file = |s: &str| (!s.is_empty()).then(|| PathBuf::from(s));
    let mut list: Vec<Backend> = crate::people::mediapipe::bundled_models()
        .into_iter()
        .map(|(label, bytes, contract)| Backend {
            stage: "people",
            key: "shipped",
            contract,
            file: None,
            unused_because: String::new(),
            bundled: Some((label, bytes)),
        })
        .collect();
    let movenet = config.people.detector != crate::people::Detector::Blazepose;
    list.push(Backend {
        stage: "people",
        key: "people.detector_model",
        contract: crate::people::movenet::MOVENET,
        file: movenet
            .then(|| file(&config.people.detector_model))
            .flatten(),
        unused_because: "people.detector = \"blazepose\" (BlazePose's own detector, shipped)"
            .into(),
        bundled: (movenet && config.people.detector_model.is_empty()).then_some((
            crate::people::movenet::BUNDLED_LABEL,
            crate::people::movenet::BUNDLED,
        )),
    });
    list.extend([
        Backend {
            stage: "depth",
            key: "depth.model",
            contract: crate::depth::DEPTH,
            file: file(&config.depth.model),
            unused_because: "depth.model = \"\" (none: SLAM runs monocular and takes its scale from the people)".into(),
            bundled: None,
        },
        Backend {
            stage: "bodies",
            key: "bodies.hmr_model",
            contract: crate::people::hmr::HMR,
            file: (config.bodies.backend == crate::people::BodiesBackend::Hmr).then(|| file(&config.bodies.hmr_model)).flatten(),
            unused_because: "bodies.backend = \"landmark-fit\" (the default: the body model fitted to the MediaPipe landmarks)".into(),
            bundled: None,
        },
        Backend {
            stage: "slam",
            key: "slam.flow_model",
            contract: crate::slam::learned_flow::FLOW,
            file: (config.slam.flow == FlowBackend::Onnx).then(|| file(&config.slam.flow_model)).flatten(),
            unused_because: "slam.flow = \"lucas-kanade\" (the classical default)".into(),
            bundled: None,
        },
        Backend {
            stage: "refine",
            key: "refine.onnx_model",
            contract: crate::humans::denoise::DENOISER,
            file: (config.refine.backend == RefineBackend::Onnx).then(|| file(&config.refine.onnx_model)).flatten(),
            unused_because: format!("refine.backend = \"{}\"", serde_json::to_value(config.refine.backend).ok().and_then(|v| v.as_str().map(str::to_owned)).unwrap_or_default()),
            bundled: None,
        },
    ]);
    list
}

impl Backend {
    /// Loads the selected file (or the shipped model) against the contract; `None` when neither
    /// is selected.
    pub fn check(&self) -> Option<Result<(), OnnxError>> {
        if let Some((label, bytes)) = self.bundled {
            return Some(
                Model::from_memory(bytes, std::path::Path::new(label), self.contract).map(|_| ()),
            );
        }
        self.file
            .as_ref()
            .map(|f| Model::load(f, self.contract).map(|_| ()))
    }
}
