//! The desktop app (eframe/egui on wgpu): a 3D viewport of the reconstruction's world, a timeline,
//! the stages panel that edits each stage's parameters and re-runs from a stage, and an inspector
//! of the current frame (masks, projected bodies, raw and calibrated depth, the calibration's s, o
//! and energies of Eq. 4–6, metrics against ground truth, per-frame plots). The pipeline runs on
//! the background [`Worker`]; the UI only sends commands and reads its events, so it never blocks
//! on a stage. Everything shown is read from the reconstruction folder, which `synchmr run`
//! writes the same way: the app and the CLI are two views of one pipeline.

mod data;
mod inspector;
mod menu;
mod project;
mod stages;
mod timeline;
pub mod viewport;

use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use eframe::egui;

pub use data::{Flag, FlagKind, SceneData};
pub use project::{Project, ProjectState, default_out_for};
pub use stages::StageState;

use crate::pipeline::worker::{Message, Worker};
use crate::pipeline::{Event, StageId};
use crate::render::Renderer;
use viewport::ViewSettings;

/// How the app was started.
#[derive(Clone, Debug, Default)]
pub struct AppOptions {
    /// A video, an image folder, a sequence folder, or a reconstruction folder.
    pub input: Option<PathBuf>,
    /// Where the reconstruction goes (default: beside the input, `NAME.synchmr`).
    pub out: Option<PathBuf>,
    /// Start the pipeline right away.
    pub run: bool,
    /// Save a screenshot of the window here once the reconstruction is shown, then quit.
    pub screenshot: Option<PathBuf>,
    /// Frame to show first.
    pub frame: Option<usize>,
}

/// A stage's events in the current run, for the panel and the tests.
#[derive(Clone, Debug, Default)]
pub struct RunState {
    pub running: bool,
    pub current: Option<StageId>,
    pub progress: f64,
    pub message: String,
    /// Stages that ran (not from cache) in the last run.
    pub ran: Vec<StageId>,
    pub failed: Option<(StageId, String)>,
    pub started: Option<Instant>,
    pub last_result: Option<Result<String, String>>,
}

enum Dialog {
    Input(Option<PathBuf>),
    Reconstruction(Option<PathBuf>),
    Export(Option<PathBuf>),
}

pub struct App {
    worker: Worker,
    pub project: Option<Project>,
    pub data: Option<SceneData>,
    loading: Option<Receiver<Result<SceneData, String>>>,
    renderer: Option<Renderer>,
    viewport_texture: Option<(egui::TextureId, [u32; 2])>,
    geometry_key: Option<GeometryKey>,
    /// What the viewport texture shows: re-rendered only when the geometry, the camera or the
    /// size changes (a software rasterizer spends ~0.5 s on 0.5M points).
    last_render: Option<(GeometryKey, crate::render::OrbitCamera, [u32; 2], bool)>,
    pub frame: usize,
    pub playing: bool,
    pub speed: f32,
    pub looping: bool,
    play_clock: f64,
    pub selected_track: Option<u32>,
    pub view: ViewSettings,
    inspector: inspector::Inspector,
    pub log: Vec<String>,
    /// Whether any known depth network is installed (`synchmr models install`): the start screen
    /// offers the install when none is.
    pub depth_network_installed: bool,
    show_log: bool,
    pub run: RunState,
    dialog: Option<Receiver<Dialog>>,
    /// The last error that is not a stage's (opening, exporting); shown in a banner.
    pub error: Option<String>,
    screenshot: Option<PathBuf>,
    screenshot_state: ScreenshotState,
    saved_state: Option<ProjectState>,
    last_save: Instant,
}

#[derive(Clone, Copy, Debug, PartialEq, Default)]
enum ScreenshotState {
    #[default]
    Waiting,
    Requested(u32),
    Done,
}

#[derive(Clone, Debug, PartialEq)]
struct GeometryKey {
    frame: usize,
    selected: Option<u32>,
    view: ViewSettings,
}

impl App {
    pub fn new(cc: &eframe::CreationContext<'_>, options: AppOptions) -> Self {
        let renderer = cc
            .wgpu_render_state
            .as_ref()
            .map(|rs| Renderer::new(&rs.device, &rs.queue));
        let mut app = Self {
            worker: Worker::spawn(),
            project: None,
            data: None,
            loading: None,
            renderer,
            viewport_texture: None,
            geometry_key: None,
            last_render: None,
            frame: 0,
            playing: false,
            speed: 1.0,
            looping: true,
            play_clock: 0.0,
            selected_track: None,
            view: ViewSettings::default(),
            inspector: inspector::Inspector::default(),
            log: Vec::new(),
            depth_network_installed: crate::depth::registry::registry()
                .unwrap_or_default()
                .iter()
                .any(|m| crate::depth::registry::installed(&m.name).is_some()),
            show_log: false,
            run: RunState::default(),
            dialog: None,
            error: None,
            screenshot: options.screenshot.clone(),
            screenshot_state: ScreenshotState::Waiting,
            saved_state: None,
            last_save: Instant::now(),
        };
        if app.renderer.is_none() {
            app.log("no wgpu device: the 3D viewport is off (start with the wgpu renderer)".into());
        }
        if let Some(input) = &options.input {
            app.open(input, options.out.as_deref());
            if let Some(f) = options.frame {
                app.frame = f;
            }
            if options.run {
                app.start_run(None);
            }
        }
        app
    }

    fn log(&mut self, line: String) {
        self.log.push(line);
        if self.log.len() > 2000 {
            self.log.drain(..1000);
        }
    }

    /// Opens an input (a reconstruction folder opens with its own input and parameters).
    pub fn open(&mut self, path: &Path, out: Option<&Path>) {
        match Project::open(path, out) {
            Ok((p, state)) => {
                self.log(format!(
                    "opened {}, results in {}",
                    p.input.display(),
                    p.out.display()
                ));
                self.error = None;
                self.data = None;
                self.geometry_key = None;
                self.run = RunState::default();
                self.frame = state.as_ref().map_or(0, |s| s.frame);
                self.selected_track = state.as_ref().and_then(|s| s.selected_track);
                self.view = state.as_ref().map(|s| s.view.clone()).unwrap_or_default();
                let restore_view = state.is_some();
                self.saved_state = state;
                self.project = Some(p);
                self.reload(!restore_view);
            }
            Err(e) => {
                self.log(format!("error: {e}"));
                self.error = Some(e);
            }
        }
    }

    /// Reads the reconstruction folder again, off the UI thread.
    fn reload(&mut self, reset_view: bool) {
        let Some(p) = &self.project else { return };
        if !p.out.join("reconstruction.json").is_file() {
            return;
        }
        let (tx, rx) = channel();
        let (out, input) = (p.out.clone(), p.input.clone());
        let _ = std::thread::Builder::new()
            .name("synchmr-load".into())
            .spawn(move || {
                let _ = tx.send(SceneData::load(&out, Some(&input)));
            });
        self.loading = Some(rx);
        if reset_view {
            self.view.camera.distance = -1.0;
        }
    }

    /// Starts the pipeline: everything that is not done (`from` = None) or from a stage on.
    pub fn start_run(&mut self, from: Option<StageId>) {
        if self.run.running {
            return;
        }
        let Some(p) = &self.project else { return };
        let config = match &p.config {
            Ok(c) => c.clone(),
            Err(e) => {
                self.error = Some(format!("the parameters are not valid: {e}"));
                return;
            }
        };
        self.worker
            .run(p.input.clone(), p.out.clone(), config, from);
        self.run = RunState {
            running: true,
            started: Some(Instant::now()),
            ..Default::default()
        };
        let what = from.map_or("run".to_owned(), |s| format!("run from {}", s.name()));
        self.log(what);
    }

    pub fn cancel(&mut self) {
        if self.run.running {
            self.worker.cancel();
            self.log("cancel requested".into());
        }
    }

    /// Whether a run is going or data is loading.
    pub fn busy(&self) -> bool {
        self.run.running || self.loading.is_some()
    }

    pub fn stage_state(&self, s: StageId) -> StageState {
        stages::state_of(self, s)
    }

    fn poll_worker(&mut self) {
        let mut finished = false;
        while let Ok(m) = self.worker.messages.try_recv() {
            match m {
                Message::Event(e) => self.on_event(e),
                Message::Done(r) => {
                    self.run.running = false;
                    self.run.current = None;
                    let secs = self.run.started.map_or(0.0, |t| t.elapsed().as_secs_f64());
                    match &r {
                        Ok(rep) => self.log(format!(
                            "run finished in {secs:.1} s ({} stages ran, peak {:.0} MiB)",
                            self.run.ran.len(),
                            rep.peak_rss_mb.unwrap_or(0.0)
                        )),
                        Err(e) => self.log(format!("run stopped: {e}")),
                    }
                    self.run.last_result = Some(r.map(|_| format!("finished in {secs:.1} s")));
                    finished = true;
                }
            }
        }
        if finished {
            if let Some(p) = &mut self.project {
                p.refresh_status();
            }
            self.reload(self.data.is_none());
        }
    }

    fn on_event(&mut self, e: Event) {
        match e {
            Event::Started { stage } => {
                self.run.current = Some(stage);
                self.run.progress = 0.0;
                self.run.message.clear();
                self.log(format!("{}: started", stage.name()));
            }
            Event::Progress {
                stage,
                fraction,
                message,
            } => {
                self.run.current = Some(stage);
                self.run.progress = fraction;
                self.run.message = message;
            }
            Event::Finished {
                stage,
                seconds,
                cached,
            } => {
                if !cached {
                    self.run.ran.push(stage);
                    self.log(format!("{}: done in {seconds:.2} s", stage.name()));
                }
                if let Some(p) = &mut self.project {
                    p.mark_done(stage);
                }
            }
            Event::Failed { stage, error } => {
                self.log(format!("{}: failed: {error}", stage.name()));
                self.run.failed = Some((stage, error));
            }
            Event::Cancelled { stage } => {
                self.log(format!("{}: cancelled", stage.name()));
            }
        }
    }

    fn poll_loading(&mut self) {
        let Some(rx) = &self.loading else { return };
        match rx.try_recv() {
            Ok(Ok(d)) => {
                for w in &d.warnings {
                    self.log.push(format!("warning: {w}"));
                }
                if self.view.camera.distance < 0.0
                    || self.data.is_none() && self.saved_state.is_none()
                {
                    self.view.camera = viewport::home_camera(&d);
                }
                self.frame = self.frame.min(d.frame_count.saturating_sub(1));
                self.data = Some(d);
                self.geometry_key = None;
                self.inspector.invalidate();
                self.loading = None;
            }
            Ok(Err(e)) => {
                self.log(format!("error: {e}"));
                self.error = Some(e);
                self.loading = None;
            }
            Err(std::sync::mpsc::TryRecvError::Empty) => {}
            Err(std::sync::mpsc::TryRecvError::Disconnected) => self.loading = None,
        }
    }

    fn project_state(&self) -> Option<ProjectState> {
        self.project.as_ref().map(|p| ProjectState {
            frame: self.frame,
            selected_track: self.selected_track,
            view: self.view.clone(),
            parameters: p.parameters_text(),
        })
    }

    fn save_state(&mut self, force: bool) {
        // Throttled before the state is built: building it serialises every parameter.
        if !force && self.last_save.elapsed() < Duration::from_secs(1) {
            return;
        }
        let Some(state) = self.project_state() else {
            return;
        };
        if self.saved_state.as_ref() == Some(&state) {
            return;
        }
        if let Some(p) = &self.project
            && let Err(e) = p.save_state(&state)
        {
            self.log(format!("warning: {e}"));
        }
        self.last_save = Instant::now();
        self.saved_state = Some(state);
    }

    fn handle_keys(&mut self, ctx: &egui::Context) {
        // A focused widget (a text field, a slider) takes the keys itself.
        if ctx.egui_wants_keyboard_input() {
            return;
        }
        let n = self.data.as_ref().map_or(0, |d| d.frame_count);
        ctx.input(|i| {
            if i.key_pressed(egui::Key::Space) {
                self.playing = !self.playing;
            }
            if i.key_pressed(egui::Key::ArrowRight) && n > 0 {
                self.frame = (self.frame + 1).min(n - 1);
            }
            if i.key_pressed(egui::Key::ArrowLeft) {
                self.frame = self.frame.saturating_sub(1);
            }
            if i.key_pressed(egui::Key::Home) {
                self.frame = 0;
            }
            if i.key_pressed(egui::Key::End) && n > 0 {
                self.frame = n - 1;
            }
        });
        if ctx.input(|i| i.key_pressed(egui::Key::F)) {
            self.focus_selection();
        }
    }

    /// Centres the orbit on the selected track's body at this frame (else the whole scene).
    pub fn focus_selection(&mut self) {
        let Some(d) = &self.data else { return };
        let body = self
            .selected_track
            .and_then(|id| d.bodies_at(self.frame).into_iter().find(|(t, _)| *t == id))
            .and_then(|(_, p)| d.model.as_ref().map(|m| m.joints(p)));
        match body {
            Some(j) if !j.is_empty() => {
                let c = if d.tracks_in_world {
                    j[0]
                } else {
                    d.camera(self.frame).transform_point(j[0])
                };
                self.view.camera.focus(c.as_vec3(), 1.2);
            }
            _ => self.view.camera.focus(d.centre, d.radius),
        }
    }

    fn advance_playback(&mut self, ctx: &egui::Context) {
        let Some(d) = &self.data else { return };
        if !self.playing || d.frame_count == 0 {
            return;
        }
        let dt = ctx.input(|i| i.stable_dt).min(0.1) as f64;
        self.play_clock += dt * d.fps * f64::from(self.speed);
        while self.play_clock >= 1.0 {
            self.play_clock -= 1.0;
            if self.frame + 1 >= d.frame_count {
                if self.looping {
                    self.frame = 0;
                } else {
                    self.playing = false;
                    break;
                }
            } else {
                self.frame += 1;
            }
        }
        ctx.request_repaint();
    }
}

impl eframe::App for App {
    fn ui(&mut self, ui: &mut egui::Ui, frame: &mut eframe::Frame) {
        let ctx = ui.ctx().clone();
        self.poll_worker();
        self.poll_loading();
        self.poll_dialog();
        self.handle_keys(&ctx);
        self.advance_playback(&ctx);
        if self.busy() || self.dialog.is_some() {
            ctx.request_repaint_after(Duration::from_millis(50));
        }
        egui::Panel::top("menu").show(ui, |ui| self.menu(ui));
        if let Some(e) = self.error.clone() {
            egui::Panel::top("error").show(ui, |ui| {
                ui.horizontal(|ui| {
                    ui.colored_label(ui.visuals().error_fg_color, format!("error: {e}"));
                    if ui.small_button("dismiss").clicked() {
                        self.error = None;
                    }
                });
            });
        }
        if let Some(note) = self.data.as_ref().and_then(|d| d.motion_note()) {
            egui::Panel::top("motion").show(ui, |ui| {
                ui.horizontal_wrapped(|ui| {
                    ui.colored_label(ui.visuals().warn_fg_color, format!("MOTION: {note}."));
                    let cmd = "synchmr models install depth-anything-v2-small";
                    ui.label("A depth network gives it depth:");
                    ui.code(cmd);
                    if ui.small_button("Copy").clicked() {
                        ui.ctx().copy_text(cmd.to_owned());
                    }
                });
            });
        }
        if self.project.is_none() {
            egui::CentralPanel::default().show(ui, |ui| self.welcome(ui));
            return;
        }
        egui::Panel::left("stages")
            .default_size(290.0)
            .show(ui, |ui| stages::panel(self, ui));
        egui::Panel::right("inspector")
            .default_size(380.0)
            .show(ui, |ui| {
                let mut inspector = std::mem::take(&mut self.inspector);
                inspector.panel(self, ui);
                self.inspector = inspector;
            });
        egui::Panel::bottom("timeline").show(ui, |ui| timeline::panel(self, ui));
        if self.show_log {
            egui::Panel::bottom("log")
                .default_size(140.0)
                .show(ui, |ui| {
                    egui::ScrollArea::vertical()
                        .stick_to_bottom(true)
                        .show(ui, |ui| {
                            for l in &self.log {
                                ui.label(egui::RichText::new(l).monospace().size(11.0));
                            }
                        });
                });
        }
        egui::CentralPanel::default()
            .frame(egui::Frame::NONE)
            .show(ui, |ui| self.viewport(ui, frame));
        self.save_state(false);
        self.take_screenshot(&ctx);
    }

    fn on_exit(&mut self) {
        self.save_state(true);
    }
}

impl Drop for App {
    // eframe calls on_exit only for a closed window; a dropped app (tests, a panic unwinding) keeps
    // its state too.
    fn drop(&mut self) {
        self.save_state(true);
    }
}

/// Opens the window (`synchmr`, `synchmr view`).
pub fn run_native(options: AppOptions) -> Result<(), String> {
    let native = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_inner_size([1440.0, 900.0])
            .with_title("synchmr"),
        renderer: eframe::Renderer::Wgpu,
        ..Default::default()
    };
    eframe::run_native(
        "synchmr",
        native,
        Box::new(move |cc| Ok(Box::new(App::new(cc, options)))),
    )
    .map_err(|e| format!("cannot open the window: {e}"))
}
