//! ONNX Runtime backends: finding and loading the runtime library, checking a user's model against
//! the contract of the stage it backs, and running it on f32 tensors. No paper equation lives here;
//! the learned parts of the method (the flow network behind the SLAM's correspondences, the
//! scene-aware denoiser of §3.3.2) sit behind these contracts, and each stage converts its own
//! data to and from the tensors the contract names.
//!
//! The runtime is loaded at run time (`ort`'s `load-dynamic`), never downloaded: `ORT_DYLIB_PATH`
//! if set, else `$SYNCHMR_CACHE/onnxruntime/` (default `~/.cache/synchmr`), where `tools/setup.sh`
//! puts `libonnxruntime.so.1.31.1` from the PyPI wheel. Runtimes older than 1.31 are refused.

use std::borrow::Cow;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use ort::session::{Session, SessionInputValue};
use ort::value::{Tensor, TensorElementType, ValueType};

/// The runtime version the setup script installs (the oldest `ort`'s API level accepts is 1.31).
pub const RUNTIME_VERSION: &str = "1.31.1";

#[derive(Debug, thiserror::Error)]
pub enum OnnxError {
    #[error(
        "ONNX Runtime {RUNTIME_VERSION} was not found (looked at {}); run tools/setup.sh or set ORT_DYLIB_PATH to libonnxruntime.so",
        list_paths(.searched)
    )]
    RuntimeMissing { searched: Vec<PathBuf> },
    #[error("{path}: cannot load ONNX Runtime: {message}")]
    RuntimeLoad { path: PathBuf, message: String },
    #[error("{path}: no such model file{}", for_what(.what))]
    ModelMissing { path: PathBuf, what: String },
    #[error("{path}: not a loadable ONNX model: {message}")]
    ModelLoad { path: PathBuf, message: String },
    #[error("{path}: does not fit the {contract} contract: {problem} (see docs/MODELS.md)")]
    Contract {
        path: PathBuf,
        contract: &'static str,
        problem: String,
    },
    #[error("{path}: inference failed: {message}")]
    Run { path: PathBuf, message: String },
}

fn list_paths(paths: &[PathBuf]) -> String {
    paths
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

fn for_what(what: &str) -> String {
    if what.is_empty() {
        String::new()
    } else {
        format!(" (the {what} model)")
    }
}

/// One dimension of a contract's tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dim {
    /// Exactly this size; a model may also leave it dynamic.
    Fixed(i64),
    /// Any size (the model's own fixed size is then read back with [`Model::input_shape`]).
    Any(&'static str),
}

impl fmt::Display for Dim {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Dim::Fixed(n) => write!(f, "{n}"),
            Dim::Any(name) => f.write_str(name),
        }
    }
}

/// The element type of a contract's tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Elem {
    F32,
    /// Integer inputs (MoveNet's 0–255 pixels): the stage passes f32 values, rounded on the way
    /// in (exact for the integers an f32 holds).
    I32,
}

impl Elem {
    fn ort(self) -> TensorElementType {
        match self {
            Elem::F32 => TensorElementType::Float32,
            Elem::I32 => TensorElementType::Int32,
        }
    }
}

/// A named tensor of a contract.
#[derive(Clone, Copy, Debug)]
pub struct TensorSpec {
    pub name: &'static str,
    pub dims: &'static [Dim],
    /// What it holds, for `synchmr models` and docs/MODELS.md.
    pub meaning: &'static str,
    /// Outputs are read as f32 only.
    pub elem: Elem,
}

/// What a stage needs of a model: its f32 inputs and the outputs it reads (by name; a model may
/// have more outputs, never fewer).
#[derive(Clone, Copy, Debug)]
pub struct Contract {
    pub name: &'static str,
    pub inputs: &'static [TensorSpec],
    pub outputs: &'static [TensorSpec],
}

fn spec_shape(dims: &[Dim]) -> String {
    format!(
        "[{}]",
        dims.iter()
            .map(|d| d.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    )
}

fn model_shape(shape: &[i64]) -> String {
    format!(
        "[{}]",
        shape
            .iter()
            .map(|d| if *d < 0 {
                "?".to_string()
            } else {
                d.to_string()
            })
            .collect::<Vec<_>>()
            .join(", ")
    )
}

impl Contract {
    /// A one-line description per tensor: `in  name [1, 3, H, W]: meaning`.
    pub fn describe(&self) -> Vec<String> {
        let row = |dir: &str, t: &TensorSpec| {
            let elem = if t.elem == Elem::I32 { " int32" } else { "" };
            format!(
                "{dir} {} {}{elem}: {}",
                t.name,
                spec_shape(t.dims),
                t.meaning
            )
        };
        self.inputs
            .iter()
            .map(|t| row("in ", t))
            .chain(self.outputs.iter().map(|t| row("out", t)))
            .collect()
    }
}

/// Where the runtime library is looked for, in order.
pub fn runtime_candidates() -> Vec<PathBuf> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        return vec![PathBuf::from(p)];
    }
    crate::core::cache_dir()
        .map(|c| {
            vec![
                c.join("onnxruntime")
                    .join(format!("libonnxruntime.so.{RUNTIME_VERSION}")),
            ]
        })
        .unwrap_or_default()
}

/// The runtime once loaded: the environment and the library's path, or what went wrong (the path
/// tried, the message, every path searched).
type Loaded =
    Result<(ort::environment::Environment, PathBuf), (Option<PathBuf>, String, Vec<PathBuf>)>;

/// Tensors in or out of a model: (shape, values) in contract order.
pub type Tensors = Vec<(Vec<usize>, Vec<f32>)>;

/// The process-wide runtime, loaded on first use. A failure is remembered: `ort` can load one
/// library per process, so a second attempt with another path would not take effect either.
pub fn runtime() -> Result<(&'static ort::environment::Environment, &'static Path), OnnxError> {
    static RUNTIME: OnceLock<Loaded> = OnceLock::new();
    let loaded = RUNTIME.get_or_init(|| {
        let searched = runtime_candidates();
        let Some(path) = searched.iter().find(|p| p.is_file()).cloned() else {
            return Err((None, String::new(), searched));
        };
        let built = ort::init_from(&path)
            .map_err(|e| e.to_string())
            .and_then(|b| b.with_name("synchmr").build().map_err(|e| e.to_string()));
        match built {
            Ok(env) => Ok((env, path)),
            Err(message) => Err((Some(path), message, searched)),
        }
    });
    match loaded {
        Ok((env, path)) => Ok((env, path.as_path())),
        Err((None, _, searched)) => Err(OnnxError::RuntimeMissing {
            searched: searched.clone(),
        }),
        Err((Some(path), message, _)) => Err(OnnxError::RuntimeLoad {
            path: path.clone(),
            message: message.clone(),
        }),
    }
}

/// A loaded model that fits its contract. Runs are serialised (one session, `&mut` to run):
/// the stages call it from one worker thread and let ONNX Runtime use the cores.
pub struct Model {
    path: PathBuf,
    contract: Contract,
    session: Mutex<Session>,
    /// The model's own shapes of the contract's inputs (−1 where dynamic), in contract order.
    input_shapes: Vec<Vec<i64>>,
}

impl fmt::Debug for Model {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Model")
            .field("path", &self.path)
            .field("contract", &self.contract.name)
            .finish()
    }
}

fn tensor_info(t: &ValueType) -> Option<(TensorElementType, Vec<i64>)> {
    match t {
        ValueType::Tensor { ty, shape, .. } => Some((*ty, shape.iter().copied().collect())),
        _ => None,
    }
}

/// Checks one side (inputs or outputs) of a model against the contract's specs.
fn check_side(
    side: &str,
    have: &[(String, ValueType)],
    want: &[TensorSpec],
) -> Result<Vec<Vec<i64>>, String> {
    let names = || {
        have.iter()
            .map(|(n, _)| format!("`{n}`"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut shapes = Vec::with_capacity(want.len());
    for spec in want {
        let Some((_, ty)) = have.iter().find(|(n, _)| n == spec.name) else {
            return Err(format!(
                "it has no {side} named `{}` (its {side}s: {})",
                spec.name,
                names()
            ));
        };
        let Some((elem, shape)) = tensor_info(ty) else {
            return Err(format!("{side} `{}` is not a tensor", spec.name));
        };
        if elem != spec.elem.ort() {
            return Err(format!(
                "{side} `{}` is {elem:?}, expected {:?}",
                spec.name,
                spec.elem.ort()
            ));
        }
        let fits = shape.len() == spec.dims.len()
            && shape.iter().zip(spec.dims).all(|(m, d)| match d {
                Dim::Fixed(n) => *m < 0 || m == n,
                Dim::Any(_) => true,
            });
        if !fits {
            return Err(format!(
                "{side} `{}` has shape {}, expected {}",
                spec.name,
                model_shape(&shape),
                spec_shape(spec.dims)
            ));
        }
        shapes.push(shape);
    }
    Ok(shapes)
}

impl Model {
    /// Loads `path` and checks it against `contract`; every failure names the file.
    pub fn load(path: &Path, contract: Contract) -> Result<Model, OnnxError> {
        if !path.is_file() {
            return Err(OnnxError::ModelMissing {
                path: path.to_path_buf(),
                what: contract.name.to_string(),
            });
        }
        Self::build(path, None, contract)
    }

    /// A model compiled into the binary; `label` names it in errors and listings.
    pub fn from_memory(bytes: &[u8], label: &Path, contract: Contract) -> Result<Model, OnnxError> {
        Self::build(label, Some(bytes), contract)
    }

    fn build(path: &Path, bytes: Option<&[u8]>, contract: Contract) -> Result<Model, OnnxError> {
        let (env, _) = runtime()?;
        let load = |message: String| OnnxError::ModelLoad {
            path: path.to_path_buf(),
            message,
        };
        // Each session has its own thread pool; the stages alternate between models (detector,
        // landmarks) frame by frame, and a pool left spinning after its run takes the cores from
        // the next model's pool (measured: 105 instead of 61 ms per frame for the people stage).
        let mut builder = Session::builder(env)
            .map_err(|e| load(e.to_string()))?
            .with_intra_op_spinning(false)
            .map_err(|e| load(e.to_string()))?;
        let session = match bytes {
            Some(b) => builder.commit_from_memory(b),
            None => builder.commit_from_file(path),
        }
        .map_err(|e| load(e.to_string()))?;
        let io = |outlets: &[ort::value::Outlet]| {
            outlets
                .iter()
                .map(|o| (o.name().to_string(), o.dtype().clone()))
                .collect::<Vec<_>>()
        };
        let contract_err = |problem: String| OnnxError::Contract {
            path: path.to_path_buf(),
            contract: contract.name,
            problem,
        };
        let input_shapes =
            check_side("input", &io(session.inputs()), contract.inputs).map_err(contract_err)?;
        check_side("output", &io(session.outputs()), contract.outputs).map_err(contract_err)?;
        let extra: Vec<&str> = session
            .inputs()
            .iter()
            .map(|o| o.name())
            .filter(|n| !contract.inputs.iter().any(|s| s.name == *n))
            .collect();
        if !extra.is_empty() {
            return Err(contract_err(format!(
                "it needs inputs the contract does not provide: {}",
                extra.join(", ")
            )));
        }
        Ok(Model {
            path: path.to_path_buf(),
            contract,
            session: Mutex::new(session),
            input_shapes,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The model's declared shape of contract input `index` (−1 for a dynamic dimension).
    pub fn input_shape(&self, index: usize) -> &[i64] {
        self.input_shapes.get(index).map_or(&[], |s| s.as_slice())
    }

    /// Runs the model: `inputs` in contract order as (shape, data); returns the contract's outputs
    /// in contract order as (shape, data). Shapes that disagree with the contract are errors.
    pub fn run(&self, inputs: Tensors) -> Result<Tensors, OnnxError> {
        let fail = |message: String| OnnxError::Run {
            path: self.path.clone(),
            message,
        };
        if inputs.len() != self.contract.inputs.len() {
            return Err(fail(format!(
                "{} inputs given, the contract has {}",
                inputs.len(),
                self.contract.inputs.len()
            )));
        }
        let mut values: Vec<(Cow<'_, str>, SessionInputValue<'_>)> =
            Vec::with_capacity(inputs.len());
        for (spec, (shape, data)) in self.contract.inputs.iter().zip(inputs) {
            if shape.iter().product::<usize>() != data.len() {
                return Err(fail(format!(
                    "input `{}`: shape {shape:?} does not hold {} values",
                    spec.name,
                    data.len()
                )));
            }
            let value: SessionInputValue<'_> = match spec.elem {
                Elem::F32 => Tensor::from_array((shape, data))
                    .map_err(|e| fail(e.to_string()))?
                    .into(),
                Elem::I32 => {
                    let ints: Vec<i32> = data.iter().map(|v| v.round() as i32).collect();
                    Tensor::from_array((shape, ints))
                        .map_err(|e| fail(e.to_string()))?
                        .into()
                }
            };
            values.push((Cow::Borrowed(spec.name), value));
        }
        let mut session = self
            .session
            .lock()
            .map_err(|_| fail("an earlier run panicked".into()))?;
        let outputs = session.run(values).map_err(|e| fail(e.to_string()))?;
        let mut out = Vec::with_capacity(self.contract.outputs.len());
        for spec in self.contract.outputs {
            let Some(value) = outputs.get(spec.name) else {
                return Err(fail(format!("output `{}` is missing", spec.name)));
            };
            let (shape, data) = value
                .try_extract_tensor::<f32>()
                .map_err(|e| fail(format!("output `{}`: {e}", spec.name)))?;
            let shape: Vec<usize> = shape.iter().map(|&d| d.max(0) as usize).collect();
            let fits = shape.len() == spec.dims.len()
                && shape
                    .iter()
                    .zip(spec.dims)
                    .all(|(s, d)| !matches!(d, Dim::Fixed(n) if *s as i64 != *n));
            if !fits {
                return Err(fail(format!(
                    "output `{}` has shape {shape:?}, expected {}",
                    spec.name,
                    spec_shape(spec.dims)
                )));
            }
            if let Some(bad) = data.iter().position(|v| !v.is_finite()) {
                return Err(fail(format!(
                    "output `{}` holds a non-finite value at index {bad}",
                    spec.name
                )));
            }
            out.push((shape, data.to_vec()));
        }
        Ok(out)
    }
}
