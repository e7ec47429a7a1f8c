//! The pipeline's parameters: one TOML document with a table per stage (docs/CONFIG.md lists every
//! key with its default). `--config FILE` reads one, `--set key=value` overrides single keys
//! (`--set calibrate.lambda=3`). Unknown keys, wrong types and out-of-range values are rejected
//! with the key named. Only stages that exist in this build have a table.

use serde::{Deserialize, Serialize};

use crate::calibrate::CalibrateParams;
use crate::depth::DepthParams;
use crate::humans::place::PlaceParams;
use crate::humans::refine::RefineParams;
use crate::scene::SceneParams;
use crate::slam::SlamParams;

/// Where the depth, people and body priors come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum PriorSource {
    /// The input's own priors if it has any, else the model backends.
    #[default]
    Auto,
    /// Simulated priors of a synthetic sequence (labelled `simulated` in every output).
    Simulated,
    /// Priors imported with the sequence folder (`priors/`).
    Import,
    /// The ONNX model backends.
    Models,
}

impl PriorSource {
    pub fn name(self) -> &'static str {
        match self {
            PriorSource::Auto => "auto",
            PriorSource::Simulated => "simulated",
            PriorSource::Import => "import",
            PriorSource::Models => "models",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DecodeParams {
    /// Long side of the working resolution in pixels; frames are resized to it (0 keeps the input's).
    pub long_side: u32,
    /// Use at most this many frames (0 = all).
    pub max_frames: usize,
    /// Frame rate for image folders (videos and sequences carry their own).
    pub fps: f64,
    /// The decoded frames' JPEG quality (1–100); 0 keeps them as PNG (lossless, about 4× the disk).
    pub jpeg_quality: u8,
}

impl Default for DecodeParams {
    fn default() -> Self {
        Self {
            long_side: 512,
            max_frames: 0,
            fps: 30.0,
            jpeg_quality: 95,
        }
    }
}

impl DecodeParams {
    /// The decoded frames' file extension.
    pub fn frame_ext(&self) -> &'static str {
        if self.jpeg_quality == 0 { "png" } else { "jpg" }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PriorsParams {
    pub source: PriorSource,
    /// Use the input's depth priors; `false` runs a sequence with simulated or imported priors as
    /// a video without a depth network (no depth: monocular SLAM, scale from the people).
    pub depth: bool,
}

impl Default for PriorsParams {
    fn default() -> Self {
        Self {
            source: PriorSource::Auto,
            depth: true,
        }
    }
}

/// Every stage's parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub decode: DecodeParams,
    pub priors: PriorsParams,
    pub people: crate::people::PeopleParams,
    pub depth: DepthParams,
    pub bodies: crate::people::BodiesParams,
    pub calibrate: CalibrateParams,
    pub slam: SlamParams,
    pub scene: SceneParams,
    pub place: PlaceParams,
    pub refine: RefineParams,
    /// Track edits (split, merge, delete, bad frames), applied by the bodies stage.
    pub edits: crate::people::edits::TrackEdits,
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{origin}: not valid TOML: {reason}")]
    Syntax { origin: String, reason: String },
    #[error("{origin}: unknown key `{key}` (known keys{within}: {known})")]
    UnknownKey {
        origin: String,
        key: String,
        within: String,
        known: String,
    },
    #[error("{origin}: `{key}` must be {expected}, got {found}")]
    Type {
        origin: String,
        key: String,
        expected: String,
        found: String,
    },
    #[error("{origin}: {what}")]
    Value { origin: String, what: String },
    #[error("--set {0:?}: expected key=value, e.g. calibrate.lambda=3")]
    SetSyntax(String),
}

fn type_name(v: &toml::Value) -> &'static str {
    match v {
        toml::Value::String(_) => "a string",
        toml::Value::Integer(_) => "an integer",
        toml::Value::Float(_) => "a number",
        toml::Value::Boolean(_) => "true or false",
        toml::Value::Datetime(_) => "a date",
        toml::Value::Array(_) => "an array",
        toml::Value::Table(_) => "a table",
    }
}

/// Checks `user` key by key against the defaults' shape: unknown keys and wrong types, named.
fn check_shape(
    origin: &str,
    prefix: &str,
    user: &toml::Table,
    defaults: &toml::Table,
) -> Result<(), ConfigError> {
    for (k, v) in user {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        let Some(d) = defaults.get(k) else {
            let mut known: Vec<&str> = defaults.keys().map(String::as_str).collect();
            known.sort();
            let within = if prefix.is_empty() {
                String::new()
            } else {
                format!(" in [{prefix}]")
            };
            return Err(ConfigError::UnknownKey {
                origin: origin.into(),
                key,
                within,
                known: known.join(", "),
            });
        };
        match (d, v) {
            (toml::Value::Table(dt), toml::Value::Table(ut)) => check_shape(origin, &key, ut, dt)?,
            (toml::Value::Float(_), toml::Value::Integer(_) | toml::Value::Float(_)) => {}
            (toml::Value::Integer(_), toml::Value::Integer(i)) if *i < 0 => {
                return Err(ConfigError::Type {
                    origin: origin.into(),
                    key,
                    expected: "a whole number ≥ 0".into(),
                    found: i.to_string(),
                });
            }
            (toml::Value::Integer(_), toml::Value::Integer(_)) => {}
            (toml::Value::String(_), toml::Value::String(_))
            | (toml::Value::Boolean(_), toml::Value::Boolean(_)) => {}
            // The elements' types are checked when the table is read into the config.
            (toml::Value::Array(_), toml::Value::Array(_)) => {}
            (d, v) => {
                return Err(ConfigError::Type {
                    origin: origin.into(),
                    key,
                    expected: type_name(d).into(),
                    found: format!("{} ({v})", type_name(v)),
                });
            }
        }
    }
    Ok(())
}

/// Integers where the defaults have floats become floats, so `lambda = 3` works.
fn widen(user: &mut toml::Table, defaults: &toml::Table) {
    for (k, v) in user.iter_mut() {
        match (defaults.get(k), v) {
            (Some(toml::Value::Table(dt)), toml::Value::Table(ut)) => widen(ut, dt),
            (Some(toml::Value::Float(_)), v @ toml::Value::Integer(_)) => {
                if let toml::Value::Integer(i) = *v {
                    *v = toml::Value::Float(i as f64);
                }
            }
            _ => {}
        }
    }
}

impl Config {
    fn defaults_table() -> toml::Table {
        toml::Table::try_from(Config::default()).unwrap_or_default()
    }

    /// Builds a configuration from a TOML document (`origin` names it in errors) plus overrides.
    pub fn from_sources(
        documents: &[(String, String)],
        sets: &[String],
    ) -> Result<Self, ConfigError> {
        let defaults = Self::defaults_table();
        let mut merged = toml::Table::new();
        for (origin, text) in documents {
            let t: toml::Table =
                text.parse()
                    .map_err(|e: toml::de::Error| ConfigError::Syntax {
                        origin: origin.clone(),
                        reason: e.message().to_owned(),
                    })?;
            check_shape(origin, "", &t, &defaults)?;
            merge(&mut merged, t);
        }
        for s in sets {
            let origin = format!("--set {s}");
            let (key, value) = s
                .split_once('=')
                .ok_or_else(|| ConfigError::SetSyntax(s.clone()))?;
            let key = key.trim();
            let value = value.trim();
            // A bare word is a string (`calibrate.mode=per-frame`); anything else is TOML.
            let parsed: toml::Value = format!("v = {value}")
                .parse::<toml::Table>()
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(value.to_owned()));
            let mut t = toml::Table::new();
            let mut node = &mut t;
            let parts: Vec<&str> = key.split('.').collect();
            for (i, p) in parts.iter().enumerate() {
                if i + 1 == parts.len() {
                    node.insert((*p).to_owned(), parsed.clone());
                } else {
                    node = node
                        .entry((*p).to_owned())
                        .or_insert_with(|| toml::Value::Table(Default::default()))
                        .as_table_mut()
                        .ok_or_else(|| ConfigError::SetSyntax(s.clone()))?;
                }
            }
            check_shape(&origin, "", &t, &defaults)?;
            merge(&mut merged, t);
        }
        widen(&mut merged, &defaults);
        let origin = documents
            .last()
            .map(|d| d.0.clone())
            .unwrap_or_else(|| "--set".into());
        let mut config: Config =
            toml::Value::Table(merged.clone())
                .try_into()
                .map_err(|e: toml::de::Error| {
                    // Name the table the bad value is in: deserialise the sections one at a time.
                    let section = merged.iter().find(|(k, v)| {
                        let mut one = toml::Table::new();
                        one.insert((*k).clone(), (*v).clone());
                        toml::Value::Table(one).try_into::<Config>().is_err()
                    });
                    let what = match section {
                        Some((k, _)) => format!("[{k}]: {}", e.message()),
                        None => e.message().to_owned(),
                    };
                    ConfigError::Value {
                        origin: origin.clone(),
                        what,
                    }
                })?;
        config.validate().map_err(|what| ConfigError::Value {
            origin: origin.clone(),
            what,
        })?;
        config
            .depth
            .resolve_known_model()
            .map_err(|what| ConfigError::Value { origin, what })?;
        Ok(config)
    }

    /// Range checks, with the key named.
    pub fn validate(&self) -> Result<(), String> {
        if self.decode.long_side != 0 && !(32..=8192).contains(&self.decode.long_side) {
            return Err(format!(
                "decode.long_side = {}: must be 0 (keep) or in 32..=8192",
                self.decode.long_side
            ));
        }
        if !(self.decode.fps.is_finite() && self.decode.fps > 0.0) {
            return Err(format!("decode.fps = {}: must be > 0", self.decode.fps));
        }
        self.people.validate()?;
        self.calibrate.validate()?;
        self.slam.validate()?;
        self.scene.validate()?;
        self.place.validate()?;
        self.refine.validate()
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }
}

/// The keys of a `models.toml` and what each sets: which file backs each model stage (paths
/// relative to the file's folder), as a shorthand for the config keys it stands for.
pub const MODELS_FILE_KEYS: [(&str, &str); 7] = [
    (
        "people",
        "people.detector = \"movenet\", people.detector_model: a MoveNet MultiPose file of the same contract",
    ),
    (
        "depth",
        "depth.model (used when the priors come from the models: a video, images, or --priors models)",
    ),
    (
        "depth_output",
        "depth.output: metric, relative or inverse-relative",
    ),
    (
        "depth_preprocess",
        "depth.preprocess: depth-anything, midas or zoedepth",
    ),
    ("hmr", "bodies.backend = hmr and bodies.hmr_model"),
    ("flow", "slam.flow = onnx and slam.flow_model"),
    ("denoiser", "refine.backend = onnx and refine.onnx_model"),
];

/// The `--set` overrides of a run: those a `models.toml` stands for, if one is given, then the
/// user's own (which win).
pub fn sets_with_models(
    models: Option<&std::path::Path>,
    sets: &[String],
) -> Result<Vec<String>, ConfigError> {
    let mut out = match models {
        Some(p) => models_file_sets(p)?,
        None => Vec::new(),
    };
    out.extend(sets.iter().cloned());
    Ok(out)
}

/// Reads a `models.toml` into the `--set` overrides it stands for.
pub fn models_file_sets(path: &std::path::Path) -> Result<Vec<String>, ConfigError> {
    let origin = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Value {
        origin: origin.clone(),
        what: format!("cannot read: {e}"),
    })?;
    let t: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| ConfigError::Syntax {
            origin: origin.clone(),
            reason: e.message().to_owned(),
        })?;
    let base = path.parent().unwrap_or(std::path::Path::new("."));
    let quoted = |s: &str| toml::Value::String(s.to_owned()).to_string();
    let mut sets = Vec::new();
    for (k, v) in &t {
        let Some(text) = v.as_str() else {
            return Err(ConfigError::Type {
                origin: origin.clone(),
                key: k.clone(),
                expected: "a string".into(),
                found: type_name(v).into(),
            });
        };
        let file = || quoted(&base.join(text).display().to_string());
        match k.as_str() {
            "depth" => sets.push(format!("depth.model={}", file())),
            "people" => sets.extend([
                "people.detector=movenet".to_owned(),
                format!("people.detector_model={}", file()),
            ]),
            "depth_output" => sets.push(format!("depth.output={}", quoted(text))),
            "depth_preprocess" => sets.push(format!("depth.preprocess={}", quoted(text))),
            "hmr" => sets.extend([
                "bodies.backend=hmr".to_owned(),
                format!("bodies.hmr_model={}", file()),
            ]),
            "flow" => sets.extend([
                "slam.flow=onnx".to_owned(),
                format!("slam.flow_model={}", file()),
            ]),
            "denoiser" => sets.extend([
                "refine.backend=onnx".to_owned(),
                format!("refine.onnx_model={}", file()),
            ]),
            _ => {
                let known = MODELS_FILE_KEYS
                    .iter()
                    .map(|(k, _)| *k)
                    .collect::<Vec<_>>()
                    .join(", ");
                return Err(ConfigError::UnknownKey {
                    origin,
                    key: k.clone(),
                    within: " of a models.toml".into(),
                    known,
                });
            }
        }
    }
    Ok(sets)
}

fn merge(into: &mut toml::Table, from: toml::Table) {
    for (k, v) in from {
        match (into.get_mut(&k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            (_, v) => {
                into.insert(k, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(docs: &[(&str, &str)], sets: &[&str]) -> String {
        let docs: Vec<(String, String)> = docs
            .iter()
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .collect();
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Config::from_sources(&docs, &sets).unwrap_err().to_string()
    }

    #[test]
    fn defaults_sets_and_files_combine() {
        let c = Config::from_sources(
            &[(
                "a.toml".into(),
                "[calibrate]\nlambda = 2\niterations = 50\n".into(),
            )],
            &[
                "calibrate.lambda=3".into(),
                "calibrate.mode=per-frame".into(),
            ],
        )
        .unwrap();
        assert_eq!(c.calibrate.lambda, 3.0);
        assert_eq!(c.calibrate.iterations, 50);
        assert_eq!(
            c.calibrate.mode,
            crate::calibrate::CalibrationMode::PerFrame
        );
        let back = Config::from_sources(&[("round trip".into(), c.to_toml())], &[]).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn bad_keys_types_and_values_are_named() {
        let e = err(&[], &["calibrate.lamda=3"]);
        assert!(
            e.contains("--set calibrate.lamda=3: unknown key `calibrate.lamda`")
                && e.contains("lambda"),
            "{e}"
        );
        let e = err(&[("my.toml", "[calibrate]\nlambda = \"big\"\n")], &[]);
        assert!(
            e.contains("my.toml: `calibrate.lambda` must be a number, got a string"),
            "{e}"
        );
        let e = err(&[], &["calibrate.lambda=-1"]);
        assert!(
            e.contains("calibrate.lambda = -1: must be a finite number ≥ 0"),
            "{e}"
        );
        let e = err(&[], &["calibrate.iterations=0"]);
        assert!(e.contains("calibrate.iterations = 0"), "{e}");
        let e = err(&[], &["slam.keyframes=4"]);
        assert!(
            e.contains("unknown key `slam.keyframes`") && e.contains("keyframe_flow_px"),
            "{e}"
        );
        let e = err(&[], &["slam.window=1"]);
        assert!(e.contains("slam.window = 1 must be at least 2"), "{e}");
        let e = err(&[], &["slam.mode=stereo"]);
        assert!(e.contains("stereo"), "{e}");
        let e = err(&[], &["calibrate.mode=sideways"]);
        assert!(e.contains("sideways"), "{e}");
        let e = err(&[("x.toml", "[calibrate\n")], &[]);
        assert!(e.contains("x.toml: not valid TOML"), "{e}");
        let e = err(&[], &["priors.source=guess"]);
        assert!(e.contains("guess"), "{e}");
        assert!(err(&[], &["nonsense"]).contains("expected key=value"));
    }

    #[test]
    fn a_models_file_names_each_stage_file_relative_to_itself() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("models.toml");
        std::fs::write(&p, "depth = \"nets/depth anything.onnx\"\ndepth_output = \"inverse-relative\"\ndenoiser = \"/abs/denoiser.onnx\"\n").unwrap();
        let c = Config::from_sources(&[], &models_file_sets(&p).unwrap()).unwrap();
        assert_eq!(
            c.depth.model,
            dir.path()
                .join("nets/depth anything.onnx")
                .display()
                .to_string()
        );
        assert_eq!(c.depth.output, crate::depth::DepthOutput::InverseRelative);
        assert_eq!(
            (c.refine.backend, c.refine.onnx_model.as_str()),
            (
                crate::humans::refine::RefineBackend::Onnx,
                "/abs/denoiser.onnx"
            )
        );
        std::fs::write(&p, "smpl = \"x.onnx\"\n").unwrap();
        let e = models_file_sets(&p).unwrap_err().to_string();
        assert!(
            e.contains("models.toml: unknown key `smpl`") && e.contains("depth, depth_output"),
            "{e}"
        );
        std::fs::write(&p, "depth_output = \"sideways\"\n").unwrap();
        let e = Config::from_sources(&[], &models_file_sets(&p).unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("sideways"), "{e}");
    }
}
