//! The pipeline runner, the spine the CLI and the GUI share: the stage graph (paper §3, the
//! stage table of docs/PIPELINE.md), keys and caching (`cache`), parameters (`config`), inputs
//! (`input`) and the background worker (`worker`). A stage that is not built yet is absent from
//! the graph. Running computes every stage's key from its version, parameters, the keys of the
//! stages it reads and the content of the input files it reads; a stage whose sealed outputs
//! match its key is reused, any other runs, so a changed λ re-runs calibrate and what follows.

pub mod cache;
pub mod config;
pub mod input;
pub mod models;
pub mod stages;
pub mod worker;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use cache::{CacheState, StageRecord};
pub use config::{Config, ConfigError, PriorSource};
pub use input::{Input, InputError};
use stages::{Ctx, StageError};

use crate::body::BodyModel;
use crate::core::Progress;
use crate::io::folders::{
    FORMAT_VERSION, FolderError, RECONSTRUCTION_FORMAT, Reconstruction, ReconstructionManifest,
    write_json,
};

/// The stages of this build, in run order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StageId {
    Decode,
    Depth,
    People,
    Bodies,
    Calibrate,
    Slam,
    Place,
    Scene,
    Refine,
}

impl StageId {
    pub const ALL: [StageId; 9] = [
        StageId::Decode,
        StageId::Depth,
        StageId::People,
        StageId::Bodies,
        StageId::Calibrate,
        StageId::Slam,
        StageId::Place,
        StageId::Scene,
        StageId::Refine,
    ];

    pub fn name(self) -> &'static str {
        match self {
            StageId::Decode => "decode",
            StageId::Depth => "depth",
            StageId::People => "people",
            StageId::Bodies => "bodies",
            StageId::Calibrate => "calibrate",
            StageId::Slam => "slam",
            StageId::Scene => "scene",
            StageId::Place => "place",
            StageId::Refine => "refine",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|x| x.name() == s)
    }

    /// Bumped when a stage's output for the same inputs changes, so old caches are not reused.
    pub fn version(self) -> u32 {
        match self {
            // 2: the depth measurement re-fitted to the BA's depths (slam.depth_refit).
            // 3: per-keyframe scales of the measurement solved in the BA (slam.keyframe_scale).
            // 4: the measurement's shared image-space field solved in the BA (slam.depth_field).
            StageId::Slam => 4,
            // 2: depth brought to the BA by a ratio field instead of one median ratio.
            // 3: a per-point confidence in cloud.ply.
            // 4: the assumed floor (`assumed` points) where depth was not observable.
            StageId::Scene => 4,
            // 2: scene terms, pose prior, the onnx backend.
            StageId::Refine => 2,
            // 2: the floor from the people and the gravity-aligned world (world.json).
            StageId::Place => 2,
            // 2: MoveNet detection, the Kalman/two-round tracker, masks owned by the nearer person.
            StageId::People => 2,
            // Frames as JPEG, depth maps as depth PNGs, calibrated depth as its map only.
            StageId::Decode | StageId::Depth | StageId::Calibrate => 2,
            _ => 1,
        }
    }

    /// The stages whose outputs this one reads.
    pub fn deps(self) -> &'static [StageId] {
        match self {
            StageId::Decode => &[],
            StageId::Depth | StageId::People => &[StageId::Decode],
            // Fitted to the people's landmarks when the priors come from the models.
            StageId::Bodies => &[StageId::Decode, StageId::People],
            StageId::Calibrate => &[
                StageId::Decode,
                StageId::Depth,
                StageId::People,
                StageId::Bodies,
            ],
            StageId::Slam => &[
                StageId::Decode,
                StageId::Depth,
                StageId::People,
                StageId::Bodies,
                StageId::Calibrate,
            ],
            // The place stage's floor: the assumed floor of a camera that does not translate.
            StageId::Scene => &[
                StageId::Decode,
                StageId::People,
                StageId::Calibrate,
                StageId::Slam,
                StageId::Place,
            ],
            StageId::Place => &[StageId::Decode, StageId::Bodies, StageId::Slam],
            StageId::Refine => &[
                StageId::Decode,
                StageId::Slam,
                StageId::Scene,
                StageId::Place,
            ],
        }
    }

    /// Whether `self` reads, directly or not, the output of `other`.
    pub fn depends_on(self, other: StageId) -> bool {
        self.deps()
            .iter()
            .any(|d| *d == other || d.depends_on(other))
    }

    /// This stage's parameters as they enter its key.
    fn params(self, c: &Config) -> serde_json::Value {
        match self {
            StageId::Decode => serde_json::to_value(&c.decode),
            StageId::Depth => {
                serde_json::to_value(serde_json::json!({ "priors": c.priors, "depth": c.depth }))
            }
            StageId::People => {
                serde_json::to_value(serde_json::json!({ "priors": c.priors, "people": c.people }))
            }
            // Edits enter the key only when there are some, so unedited reconstructions keep theirs.
            StageId::Bodies if c.edits.is_empty() => {
                serde_json::to_value(serde_json::json!({ "priors": c.priors, "bodies": c.bodies }))
            }
            StageId::Bodies => serde_json::to_value(
                serde_json::json!({ "priors": c.priors, "bodies": c.bodies, "edits": c.edits }),
            ),
            StageId::Calibrate => serde_json::to_value(&c.calibrate),
            StageId::Slam => serde_json::to_value(&c.slam),
            StageId::Scene => serde_json::to_value(&c.scene),
            StageId::Place => serde_json::to_value(&c.place),
            StageId::Refine => serde_json::to_value(&c.refine),
        }
        .unwrap_or_default()
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Input(#[from] InputError),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Folder(#[from] FolderError),
    #[error("stage {stage}: {source}")]
    Stage {
        stage: &'static str,
        source: StageError,
    },
    #[error("cancelled during {0}; the stages finished before it are kept")]
    Cancelled(&'static str),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// What happens in a run, for the CLI's bars and the GUI's stage panel.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    Started {
        stage: StageId,
    },
    Progress {
        stage: StageId,
        fraction: f64,
        message: String,
    },
    Finished {
        stage: StageId,
        seconds: f64,
        cached: bool,
    },
    Failed {
        stage: StageId,
        error: String,
    },
    Cancelled {
        stage: StageId,
    },
}

/// A stage's state without running anything.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum StageStatus {
    Done,
    /// Outputs exist for other parameters or inputs, or were corrupted.
    Stale,
    Missing,
}

#[derive(Clone, Debug, Serialize)]
pub struct StageReport {
    pub stage: StageId,
    pub ran: bool,
    pub seconds: f64,
    pub frames_per_s: Option<f64>,
    /// Peak resident memory while the stage ran (Linux), MiB; `None` when cached.
    pub peak_rss_mb: Option<f64>,
    /// What the stage's folder holds on disk, MiB.
    pub disk_mb: Option<f64>,
    pub summary: serde_json::Value,
}

#[derive(Clone, Debug, Serialize)]
pub struct RunReport {
    pub stages: Vec<StageReport>,
    pub seconds: f64,
    pub peak_rss_mb: Option<f64>,
    pub priors: String,
}

/// Starts a new peak for `peak_rss_mb` (Linux: `clear_refs` 5 resets `VmHWM` to the current
/// resident size), so that each stage's peak is its own.
fn reset_peak_rss() {
    // Elsewhere, or where /proc is read-only, the peaks are the process's so far.
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// Bytes in the files under `dir`, MiB.
fn disk_mb(dir: &Path) -> Option<f64> {
    fn walk(d: &Path) -> u64 {
        std::fs::read_dir(d)
            .map(|r| {
                r.filter_map(Result::ok)
                    .map(|e| match e.file_type() {
                        Ok(t) if t.is_dir() => walk(&e.path()),
                        _ => e.metadata().map_or(0, |m| m.len()),
                    })
                    .sum()
            })
            .unwrap_or(0)
    }
    dir.is_dir().then(|| walk(dir) as f64 / (1024.0 * 1024.0))
}

/// Peak resident memory of this process (Linux `VmHWM`), MiB.
pub fn peak_rss_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

pub const CONFIG_FILE: &str = "config.toml";

/// A reconstruction: its input, its folder and its parameters.
pub struct Pipeline {
    pub input: Input,
    pub out: PathBuf,
    pub config: Config,
}

impl Pipeline {
    pub fn new(input: &Path, out: &Path, config: Config) -> Result<Self, PipelineError> {
        Ok(Self {
            input: Input::open(input)?,
            out: out.to_owned(),
            config,
        })
    }

    /// Opens an existing reconstruction folder with the parameters it was last run with.
    pub fn open(out: &Path) -> Result<Self, PipelineError> {
        let (input, config) = Self::recorded(out)?;
        Ok(Self {
            input: Input::open(&input)?,
            out: out.to_owned(),
            config,
        })
    }

    /// The input path and the parameters a reconstruction folder was run with, without opening
    /// the input (which may have moved since: the folder still shows what it holds).
    pub fn recorded(out: &Path) -> Result<(PathBuf, Config), PipelineError> {
        let recon = Reconstruction::open(out)?;
        let cfg_path = out.join(CONFIG_FILE);
        let text = std::fs::read_to_string(&cfg_path).map_err(|source| PipelineError::Io {
            path: cfg_path.clone(),
            source,
        })?;
        let config = Config::from_sources(&[(cfg_path.display().to_string(), text)], &[])?;
        Ok((PathBuf::from(&recon.manifest.input), config))
    }

    /// The body model of this run: `bodies.body_model` if set, else the sequence's, else the
    /// bundled one (`bundled` or a file's path).
    fn body_model_source(&self) -> String {
        if !self.config.bodies.body_model.is_empty() {
            return self.config.bodies.body_model.clone();
        }
        self.input.sequence().map_or("bundled".to_owned(), |s| {
            if s.manifest.body_model == "bundled" {
                "bundled".to_owned()
            } else {
                s.root.join(&s.manifest.body_model).display().to_string()
            }
        })
    }

    fn stage_dir(&self, s: StageId) -> PathBuf {
        crate::io::folders::stage_dir(&self.out, s.name())
    }

    /// Every stage's key, in order (keys of inputs come first).
    pub fn keys(&self) -> Result<BTreeMap<StageId, String>, PipelineError> {
        let mut keys = BTreeMap::new();
        let frames = match &self.input {
            Input::Sequence(s) => stages::count(s.frame_count(), self.config.decode.max_frames),
            Input::Images { files, .. } => {
                stages::count(files.len(), self.config.decode.max_frames)
            }
            Input::Video(_) => 0,
        };
        for s in StageId::ALL {
            let sources = match s {
                StageId::Decode => stages::decode_sources(&self.input, &self.config),
                StageId::Depth if !self.config.depth.model.is_empty() => {
                    let mut v = stages::prior_sources(&self.input, s.name(), frames);
                    v.push(PathBuf::from(&self.config.depth.model));
                    v
                }
                StageId::Bodies => {
                    let mut v = stages::prior_sources(&self.input, s.name(), frames);
                    if self.config.bodies.backend == crate::people::BodiesBackend::Hmr {
                        v.push(PathBuf::from(&self.config.bodies.hmr_model));
                    }
                    // Every later stage poses bodies with it, and reads the bodies stage's key.
                    if !self.config.bodies.body_model.is_empty() {
                        v.push(PathBuf::from(&self.config.bodies.body_model));
                    }
                    v
                }
                StageId::People => {
                    let mut v = stages::prior_sources(&self.input, s.name(), frames);
                    if !self.config.people.detector_model.is_empty() {
                        v.push(PathBuf::from(&self.config.people.detector_model));
                    }
                    v
                }
                StageId::Depth => stages::prior_sources(&self.input, s.name(), frames),
                // A network's weights decide the output as much as its parameters do.
                StageId::Slam if self.config.slam.flow == crate::slam::FlowBackend::Onnx => {
                    vec![PathBuf::from(&self.config.slam.flow_model)]
                }
                StageId::Refine
                    if self.config.refine.backend == crate::humans::refine::RefineBackend::Onnx =>
                {
                    vec![PathBuf::from(&self.config.refine.onnx_model)]
                }
                StageId::Calibrate
                | StageId::Slam
                | StageId::Scene
                | StageId::Place
                | StageId::Refine => Vec::new(),
            };
            let mut hashes = Vec::with_capacity(sources.len());
            for p in &sources {
                // A missing source file gets no hash: the stage itself reports it when it runs.
                hashes.push(
                    cache::hash_file(p)
                        .map(|(n, h)| format!("{n}:{h}"))
                        .unwrap_or_else(|_| "missing".into()),
                );
            }
            let deps: BTreeMap<&str, &String> =
                s.deps().iter().map(|d| (d.name(), &keys[d])).collect();
            let desc = serde_json::json!({ "stage": s.name(), "version": s.version(), "params": s.params(&self.config), "deps": deps, "sources": hashes });
            keys.insert(s, cache::key_of(&desc));
        }
        Ok(keys)
    }

    /// The state of every stage, without running anything.
    pub fn status(&self) -> Result<Vec<(StageId, StageStatus)>, PipelineError> {
        let keys = self.keys()?;
        Ok(StageId::ALL
            .iter()
            .map(|&s| {
                let st = match cache::check(&self.stage_dir(s), &keys[&s]) {
                    CacheState::Valid(_) => StageStatus::Done,
                    CacheState::Missing => StageStatus::Missing,
                    CacheState::Stale | CacheState::Corrupt { .. } => StageStatus::Stale,
                };
                (s, st)
            })
            .collect())
    }

    /// Runs what is needed. `from` forces that stage and every later one to run again.
    pub fn run(
        &self,
        from: Option<StageId>,
        events: Arc<dyn Fn(Event) + Send + Sync>,
        cancel: Arc<AtomicBool>,
    ) -> Result<RunReport, PipelineError> {
        self.run_until(from, None, events, cancel)
    }

    /// As `run`, but only `until` and the stages it reads (all of them: None).
    pub fn run_until(
        &self,
        from: Option<StageId>,
        until: Option<StageId>,
        events: Arc<dyn Fn(Event) + Send + Sync>,
        cancel: Arc<AtomicBool>,
    ) -> Result<RunReport, PipelineError> {
        let start = Instant::now();
        std::fs::create_dir_all(&self.out).map_err(|source| PipelineError::Io {
            path: self.out.clone(),
            source,
        })?;
        // Checked again by the prior stages, which fail with the reason; decode runs regardless.
        let label = stages::prior_label(&self.input, self.config.priors.source).unwrap_or("none");
        // The manifest and the parameters first, so the folder can be opened whatever happens next.
        let cfg_path = self.out.join(CONFIG_FILE);
        crate::io::atomic::write_bytes(&cfg_path, self.config.to_toml().as_bytes()).map_err(
            |source| PipelineError::Io {
                path: cfg_path,
                source,
            },
        )?;
        let keys = self.keys()?;
        let mut reports = Vec::new();
        let mut model: Option<BodyModel> = None;
        let mut forced = false;
        let mut run_peak = 0.0f64;
        // The decoded frame count, for frames/s; known once decode is done or cached.
        let mut frames: Option<f64> = None;
        let wanted = |s: StageId| until.is_none_or(|u| u == s || u.depends_on(s));
        for s in StageId::ALL.into_iter().filter(|s| wanted(*s)) {
            forced |= from == Some(s);
            let dir = self.stage_dir(s);
            let state = cache::check(&dir, &keys[&s]);
            if let (false, CacheState::Valid(rec)) = (forced, &state) {
                events(Event::Finished {
                    stage: s,
                    seconds: 0.0,
                    cached: true,
                });
                reports.push(StageReport {
                    stage: s,
                    ran: false,
                    seconds: rec.seconds,
                    frames_per_s: None,
                    peak_rss_mb: None,
                    disk_mb: disk_mb(&dir),
                    summary: rec.summary.clone(),
                });
                continue;
            }
            events(Event::Started { stage: s });
            cache::invalidate(&dir).map_err(|source| PipelineError::Io {
                path: dir.clone(),
                source,
            })?;
            // The run's peak is kept across the resets.
            run_peak = run_peak.max(peak_rss_mb().unwrap_or(0.0));
            reset_peak_rss();
            let t0 = Instant::now();
            let sink = events.clone();
            let progress = Progress::new(
                move |f, m| {
                    sink(Event::Progress {
                        stage: s,
                        fraction: f,
                        message: m.to_owned(),
                    })
                },
                cancel.clone(),
            );
            let ctx = Ctx {
                root: &self.out,
                dir: dir.clone(),
                input: &self.input,
                config: &self.config,
                progress: &progress,
            };
            let result = match s {
                StageId::Decode => stages::decode(&ctx),
                StageId::Depth => stages::depth(&ctx),
                StageId::Scene => stages::scene(&ctx),
                StageId::People => stages::people(&ctx),
                StageId::Bodies
                | StageId::Calibrate
                | StageId::Slam
                | StageId::Place
                | StageId::Refine => {
                    if model.is_none() {
                        model = Some(
                            crate::body::BodyModel::named(&self.body_model_source(), Path::new(""))
                                .map_err(|e| PipelineError::Stage {
                                    stage: s.name(),
                                    source: e.into(),
                                })?,
                        );
                    }
                    let m = model.as_ref().expect("loaded above");
                    match s {
                        StageId::Bodies => stages::bodies(&ctx, m),
                        StageId::Calibrate => stages::calibrate(&ctx, m),
                        StageId::Slam => stages::slam(&ctx, m),
                        StageId::Place => stages::place(&ctx, m),
                        _ => stages::refine(&ctx, m),
                    }
                }
            };
            let summary = match result {
                Ok(v) => v,
                Err(StageError::Cancelled) => {
                    events(Event::Cancelled { stage: s });
                    return Err(PipelineError::Cancelled(s.name()));
                }
                Err(e) => {
                    events(Event::Failed {
                        stage: s,
                        error: e.to_string(),
                    });
                    return Err(PipelineError::Stage {
                        stage: s.name(),
                        source: e,
                    });
                }
            };
            let seconds = t0.elapsed().as_secs_f64();
            let stage_peak = peak_rss_mb();
            let inputs = s
                .deps()
                .iter()
                .map(|d| (d.name().to_owned(), keys[d].clone()))
                .collect();
            let record = StageRecord {
                stage: s.name().into(),
                version: s.version(),
                key: keys[&s].clone(),
                params: s.params(&self.config),
                inputs,
                files: vec![],
                seconds,
                summary: summary.clone(),
            };
            cache::seal(&dir, record).map_err(|source| PipelineError::Io {
                path: dir.clone(),
                source,
            })?;
            if s == StageId::Decode {
                self.write_manifest(label)?;
            }
            if frames.is_none() {
                frames = stages::read_decode_info(&self.out)
                    .ok()
                    .map(|i| i.frames as f64);
            }
            events(Event::Finished {
                stage: s,
                seconds,
                cached: false,
            });
            reports.push(StageReport {
                stage: s,
                ran: true,
                seconds,
                frames_per_s: frames.map(|n| n / seconds.max(1e-9)),
                peak_rss_mb: stage_peak,
                disk_mb: disk_mb(&dir),
                summary,
            });
        }
        let report = RunReport {
            stages: reports,
            seconds: start.elapsed().as_secs_f64(),
            peak_rss_mb: peak_rss_mb().map(|p| p.max(run_peak)),
            priors: label.into(),
        };
        write_json(&self.out.join("report.json"), &report)?;
        Ok(report)
    }

    fn write_manifest(&self, priors: &str) -> Result<(), PipelineError> {
        let info = stages::read_decode_info(&self.out).map_err(|source| PipelineError::Stage {
            stage: "decode",
            source,
        })?;
        let input = std::fs::canonicalize(self.input.path())
            .unwrap_or_else(|_| self.input.path().to_owned());
        let body_model = self.body_model_source();
        Reconstruction::create(
            &self.out,
            ReconstructionManifest {
                format: RECONSTRUCTION_FORMAT.into(),
                version: FORMAT_VERSION,
                input: input.display().to_string(),
                fps: info.fps,
                frame_count: info.frames,
                intrinsics: info.intrinsics,
                body_model,
                priors: priors.into(),
            },
        )?;
        Ok(())
    }
}
