//! A project: the input, its reconstruction folder and the parameters being edited (a TOML
//! document of every stage's section, docs/CONFIG.md), each stage's state against them (the
//! pipeline's keys: a changed parameter makes its stage and every stage that depends on it
//! stale), and the app's state persisted beside the reconstruction in `app.json` so that
//! reopening restores the view, the frame and parameters not yet run.

use std::path::{Path, PathBuf};

use crate::pipeline::{CONFIG_FILE, Config, Pipeline, StageId, StageStatus};

use super::viewport::ViewSettings;

pub const STATE_FILE: &str = "app.json";

/// What reopening a project restores.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ProjectState {
    pub frame: usize,
    pub selected_track: Option<u32>,
    pub view: ViewSettings,
    /// The parameters as edited (TOML), run or not.
    pub parameters: String,
}

pub struct Project {
    pub input: PathBuf,
    pub out: PathBuf,
    /// Every section's parameters, as the widgets edit them.
    pub doc: toml::Table,
    /// The document parsed and validated, or why it is not valid.
    pub config: Result<Config, String>,
    pub status: Vec<(StageId, StageStatus)>,
    pub status_error: Option<String>,
}

/// `NAME.synchmr` beside the input.
pub fn default_out_for(input: &Path) -> PathBuf {
    let name = input
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "input".into());
    input
        .parent()
        .unwrap_or(Path::new("."))
        .join(format!("{name}.synchmr"))
}

impl Project {
    /// Opens `path`: a reconstruction folder (with the input and the parameters it was run
    /// with), or an input with `out` (default [`default_out_for`]), whose earlier parameters are
    /// read if that folder has been run before.
    pub fn open(path: &Path, out: Option<&Path>) -> Result<(Self, Option<ProjectState>), String> {
        let (input, out, config) = if path.join("reconstruction.json").is_file() && out.is_none() {
            // The input is not opened here: it may have moved or be gone (a folder copied to
            // another machine), and the reconstruction still opens with what it holds (its
            // decoded frames are its own); the stages' states say why nothing can re-run.
            let (input, config) = Pipeline::recorded(path).map_err(|e| e.to_string())?;
            (input, path.to_owned(), config)
        } else {
            let out = out
                .map(Path::to_owned)
                .unwrap_or_else(|| default_out_for(path));
            let cfg_path = out.join(CONFIG_FILE);
            let config = match std::fs::read_to_string(&cfg_path) {
                Ok(text) => Config::from_sources(&[(cfg_path.display().to_string(), text)], &[])
                    .map_err(|e| e.to_string())?,
                Err(_) => Config::default(),
            };
            // Checks the input now, so a bad one is reported on opening.
            crate::pipeline::input::Input::open(path).map_err(|e| e.to_string())?;
            (path.to_owned(), out, config)
        };
        let doc: toml::Table = toml::from_str(&config.to_toml()).map_err(|e| e.to_string())?;
        let mut p = Self {
            input,
            out,
            doc,
            config: Ok(config),
            status: Vec::new(),
            status_error: None,
        };
        let state = p.load_state();
        if let Some(s) = &state
            && let Ok(doc) = toml::from_str::<toml::Table>(&s.parameters)
        {
            p.doc = doc;
            p.reparse();
        }
        p.refresh_status();
        Ok((p, state))
    }

    fn load_state(&self) -> Option<ProjectState> {
        let text = std::fs::read_to_string(self.out.join(STATE_FILE)).ok()?;
        serde_json::from_str(&text).ok()
    }

    pub fn save_state(&self, state: &ProjectState) -> Result<(), String> {
        if !self.out.is_dir() {
            return Ok(());
        }
        let path = self.out.join(STATE_FILE);
        let text = serde_json::to_string_pretty(state).map_err(|e| e.to_string())?;
        crate::io::atomic::write_bytes(&path, text.as_bytes())
            .map_err(|e| format!("{}: {e}", path.display()))
    }

    pub fn parameters_text(&self) -> String {
        toml::to_string_pretty(&self.doc).unwrap_or_default()
    }

    /// Parses the edited document again; call after every edit.
    pub fn reparse(&mut self) {
        self.config = Config::from_sources(
            &[("the parameters".to_owned(), self.parameters_text())],
            &[],
        )
        .map_err(|e| e.to_string());
    }

    /// Every stage's state against the edited parameters (nothing runs).
    pub fn refresh_status(&mut self) {
        let Ok(config) = &self.config else { return };
        if !self.input.exists() {
            self.status.clear();
            self.status_error = Some(format!(
                "{}: the input is not there (moved or deleted); the reconstruction is shown as it \
                 is, re-running needs the input",
                self.input.display()
            ));
            return;
        }
        match Pipeline::new(&self.input, &self.out, config.clone()).and_then(|p| p.status()) {
            Ok(s) => {
                self.status = s;
                self.status_error = None;
            }
            Err(e) => self.status_error = Some(e.to_string()),
        }
    }

    /// The track edits as edited (none while the parameters do not parse).
    pub fn edits(&self) -> crate::people::edits::TrackEdits {
        self.config
            .as_ref()
            .map(|c| c.edits.clone())
            .unwrap_or_default()
    }

    /// Changes the track edits (the `[edits]` table) and re-computes the stages' states: the
    /// bodies stage and everything after it go stale.
    pub fn edit(&mut self, change: impl FnOnce(&mut crate::people::edits::TrackEdits)) {
        let mut e = self.edits();
        change(&mut e);
        if let Ok(toml::Value::Table(t)) = toml::Value::try_from(&e) {
            self.doc.insert("edits".into(), toml::Value::Table(t));
        }
        self.reparse();
        self.refresh_status();
    }

    pub fn mark_done(&mut self, stage: StageId) {
        if let Some(e) = self.status.iter_mut().find(|(s, _)| *s == stage) {
            e.1 = StageStatus::Done;
        }
    }

    pub fn status_of(&self, stage: StageId) -> StageStatus {
        self.status
            .iter()
            .find(|(s, _)| *s == stage)
            .map_or(StageStatus::Missing, |(_, st)| st.clone())
    }
}
