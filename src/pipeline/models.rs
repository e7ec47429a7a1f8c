//! The model backends of this build, for `synchmr models` and the app: which stage each backs,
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
}

/// Every ONNX backend with the files `config` selects.
pub fn backends(config: &Config) -> Vec<Backend> {
    let file = |s: &str| (!s.is_empty()).then(|| PathBuf::from(s));
    vec![
        Backend {
            stage: "slam",
            key: "slam.flow_model",
            contract: crate::slam::learned_flow::FLOW,
            file: (config.slam.flow == FlowBackend::Onnx).then(|| file(&config.slam.flow_model)).flatten(),
            unused_because: "slam.flow = \"lucas-kanade\" (the classical default)".into(),
        },
        Backend {
            stage: "refine",
            key: "refine.onnx_model",
            contract: crate::humans::denoise::DENOISER,
            file: (config.refine.backend == RefineBackend::Onnx).then(|| file(&config.refine.onnx_model)).flatten(),
            unused_because: format!("refine.backend = \"{}\"", serde_json::to_value(config.refine.backend).ok().and_then(|v| v.as_str().map(str::to_owned)).unwrap_or_default()),
        },
    ]
}

impl Backend {
    /// Loads the selected file against the contract (`None` when no file is selected).
    pub fn check(&self) -> Option<Result<(), OnnxError>> {
        self.file.as_ref().map(|f| Model::load(f, self.contract).map(|_| ()))
    }
}
