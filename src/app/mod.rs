//! The desktop app (eframe/egui on wgpu): a 3D viewport of the reconstruction's world, a timeline,
//! the stages panel that edits each stage's parameters and re-runs from a stage, and an inspector
//! of the current frame (masks, projected bodies, raw and calibrated depth, the calibration's s, o
//! and energies of Eq. 4–6, metrics against ground truth, per-frame plots). The pipeline runs on
//! the background [`Worker`]; the UI only sends commands and reads its events, so it never blocks
//! on a stage. Everything shown is read from the reconstruction folder, which `synchmr run`
//! writes the same way: the app and the CLI are two views of one pipeline.

mod data;
mod inspector;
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
                    "opened {} → {}",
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

    fn poll_dialog(&mut self) {
        let Some(rx) = &self.dialog else { return };
        let Ok(d) = rx.try_recv() else { return };
        self.dialog = None;
        match d {
            Dialog::Input(Some(p)) | Dialog::Reconstruction(Some(p)) => self.open(&p, None),
            Dialog::Export(Some(p)) => self.export(&p),
            _ => {}
        }
    }

    fn ask(&mut self, what: &'static str) {
        let (tx, rx) = channel();
        let start = self
            .project
            .as_ref()
            .and_then(|p| p.out.parent().map(Path::to_owned));
        let _ = std::thread::Builder::new()
            .name("synchmr-dialog".into())
            .spawn(move || {
                let mut d = rfd::FileDialog::new();
                if let Some(s) = start {
                    d = d.set_directory(s);
                }
                let r = match what {
                    "video" => Dialog::Input(
                        d.add_filter("video", &["mp4", "mov", "mkv", "avi", "webm"])
                            .pick_file(),
                    ),
                    "folder" => Dialog::Input(d.pick_folder()),
                    "reconstruction" => Dialog::Reconstruction(d.pick_folder()),
                    _ => Dialog::Export(
                        d.add_filter("glTF", &["glb", "gltf"])
                            .add_filter("USD", &["usda"])
                            .add_filter("BVH", &["bvh"])
                            .add_filter("PLY", &["ply"])
                            .add_filter("TUM", &["tum"])
                            .add_filter("NPZ", &["npz"])
                            .set_file_name("scene.glb")
                            .save_file(),
                    ),
                };
                let _ = tx.send(r);
            });
        self.dialog = Some(rx);
    }

    /// File ▸ Export: the same library call as `synchmr export`.
    pub fn export(&mut self, path: &Path) {
        let Some(p) = &self.project else { return };
        let result = (|| -> Result<String, String> {
            let recon =
                crate::io::folders::Reconstruction::open(&p.out).map_err(|e| e.to_string())?;
            let format = crate::export::Format::from_path(path).ok_or_else(|| {
                format!(
                    "{}: the extension names no export format ({})",
                    path.display(),
                    crate::export::Format::names()
                )
            })?;
            let scene = crate::export::Scene::from_reconstruction(
                &recon,
                &crate::export::ExportOptions::default(),
            )
            .map_err(|e| e.to_string())?;
            let s = crate::export::export(&scene, format, path).map_err(|e| e.to_string())?;
            Ok(format!(
                "exported {} ({} frames, {} tracks, {} points, {} bytes)",
                path.display(),
                s.frames,
                s.tracks,
                s.points,
                s.bytes
            ))
        })();
        match result {
            Ok(m) => self.log(m),
            Err(e) => {
                self.log(format!("error: {e}"));
                self.error = Some(e);
            }
        }
    }

    /// Makes the demo (the orbit synthetic scene) under the cache folder and runs it.
    pub fn run_demo(&mut self) {
        let Some(cache) = crate::core::cache_dir() else {
            self.error = Some("the demo needs a cache folder: set SYNCHMR_CACHE or HOME".into());
            return;
        };
        let root = cache.join("demo");
        let seq = root.join("orbit");
        if !seq.join("sequence.json").is_file() {
            self.log(format!("making the demo sequence in {}", seq.display()));
            let o = crate::synth::SynthOptions::new(crate::synth::Scenario::Orbit, 1);
            if let Err(e) = crate::synth::generate(o, &seq, &|_, _| {}) {
                self.error = Some(format!("demo: {e}"));
                return;
            }
        }
        self.open(&seq, Some(&root.join("orbit.synchmr")));
        self.start_run(None);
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

    fn menu(&mut self, ui: &mut egui::Ui) {
        egui::MenuBar::new().ui(ui, |ui| {
            ui.menu_button("File", |ui| {
                if ui.button("Open video…").clicked() {
                    self.ask("video");
                }
                if ui.button("Open folder…").on_hover_text("a sequence folder or a folder of images").clicked() {
                    self.ask("folder");
                }
                if ui.button("Open reconstruction…").clicked() {
                    self.ask("reconstruction");
                }
                ui.separator();
                if ui.add_enabled(self.data.is_some(), egui::Button::new("Export…")).on_hover_text("glTF, USD, BVH, PLY, TUM or NPZ: the same export as `synchmr export` (glTF, USD and BVH with a Blender import script beside them)").clicked() {
                    self.ask("export");
                }
                ui.separator();
                if ui.button("Run the demo").clicked() {
                    self.run_demo();
                }
                if ui.button("Quit").clicked() {
                    ui.ctx().send_viewport_cmd(egui::ViewportCommand::Close);
                }
            });
            ui.menu_button("View", |ui| {
                ui.checkbox(&mut self.view.show_cloud, "Point cloud");
                ui.checkbox(&mut self.view.frame_cloud, "This frame's depth instead of the fused cloud");
                ui.checkbox(&mut self.view.show_human_points, "Points on people");
                egui::ComboBox::from_label("point colour").selected_text(self.view.point_color.label()).show_ui(ui, |ui| {
                    for c in crate::render::PointColor::ALL {
                        ui.selectable_value(&mut self.view.point_color, c, c.label());
                    }
                })
                .response
                .on_hover_text("confidence: the fraction of neighbouring keyframes that see a scene-cloud point at the same depth (blue 0 … red 1); this frame's depth and people's points have none (0)");
                ui.add(egui::Slider::new(&mut self.view.point_size_px, 1.0..=12.0).text("point size (px)"));
                ui.add(egui::Slider::new(&mut self.view.moving_point_budget, 50_000..=5_000_000).logarithmic(true).text("points while moving"));
                ui.checkbox(&mut self.view.show_bodies, "Bodies");
                ui.checkbox(&mut self.view.show_cameras, "Cameras");
                ui.checkbox(&mut self.view.show_gt, "Ground truth");
                ui.checkbox(&mut self.view.show_grid, "Grid and axes");
                ui.checkbox(&mut self.view.follow_camera, "Through the camera");
                ui.checkbox(&mut self.show_log, "Log");
            });
            if let Some(p) = &self.project {
                ui.separator();
                let name = p.out.file_name().map_or_else(|| p.out.display().to_string(), |n| n.to_string_lossy().into_owned());
                ui.label(egui::RichText::new(name).weak()).on_hover_text(format!("input {}\nreconstruction {}", p.input.display(), p.out.display()));
            }
        });
    }

    fn welcome(&mut self, ui: &mut egui::Ui) {
        ui.vertical_centered(|ui| {
            ui.add_space(ui.available_height() * 0.25);
            ui.heading("synchmr");
            ui.label("Metric, world-frame cameras, scene and people from one video.");
            ui.add_space(16.0);
            if ui.button("Open video…").clicked() {
                self.ask("video");
            }
            if ui.button("Open folder…").clicked() {
                self.ask("folder");
            }
            if ui.button("Open reconstruction…").clicked() {
                self.ask("reconstruction");
            }
            ui.add_space(8.0);
            if ui
                .button("Run the demo")
                .on_hover_text("a synthetic room with people and its ground truth")
                .clicked()
            {
                self.run_demo();
            }
            if !self.depth_network_installed {
                ui.add_space(16.0);
                let cmd = "synchmr models install depth-anything-v2-small";
                ui.label(
                    egui::RichText::new(
                        "No depth network is installed: on a video the scene's scale and depth come from the people alone.",
                    )
                    .weak(),
                );
                ui.horizontal(|ui| {
                    ui.add_space((ui.available_width() - 420.0).max(0.0) / 2.0);
                    ui.code(cmd);
                    if ui
                        .small_button("Copy")
                        .on_hover_text("then use it with depth.model = \"depth-anything-v2-small\" (docs/MODELS.md)")
                        .clicked()
                    {
                        ui.ctx().copy_text(cmd.to_owned());
                    }
                });
            }
        });
    }

    fn viewport(&mut self, ui: &mut egui::Ui, frame: &eframe::Frame) {
        let rect = ui.available_rect_before_wrap();
        let response = ui.allocate_rect(rect, egui::Sense::click_and_drag());
        if self.data.is_none() {
            let msg = if self.loading.is_some() {
                "loading…"
            } else if self.run.running {
                "running…"
            } else {
                "nothing to show yet: run the pipeline"
            };
            ui.painter().text(
                rect.center(),
                egui::Align2::CENTER_CENTER,
                msg,
                egui::FontId::proportional(16.0),
                ui.visuals().weak_text_color(),
            );
            return;
        }
        // Blender-like: middle or left drag orbits, shift+drag or right drag pans, wheel dollies.
        let shift = ui.input(|i| i.modifiers.shift);
        let delta = response.drag_delta();
        let pans = response.dragged_by(egui::PointerButton::Secondary)
            || (shift
                && (response.dragged_by(egui::PointerButton::Primary)
                    || response.dragged_by(egui::PointerButton::Middle)));
        if pans {
            self.view.camera.pan(delta.x, delta.y, rect.height());
            self.view.follow_camera = false;
        } else if response.dragged_by(egui::PointerButton::Primary)
            || response.dragged_by(egui::PointerButton::Middle)
        {
            self.view.camera.orbit(delta.x, delta.y);
            self.view.follow_camera = false;
        }
        let mut moving = response.dragged();
        if response.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            if scroll != 0.0 {
                self.view.camera.dolly(scroll);
                moving = true;
            }
        }
        if response.double_clicked() {
            self.focus_selection();
            return;
        }
        let Some(d) = &self.data else { return };
        let ppp = ui.ctx().pixels_per_point();
        let size = [
            (rect.width() * ppp).round().max(1.0) as u32,
            (rect.height() * ppp).round().max(1.0) as u32,
        ];
        let (Some(renderer), Some(rs)) = (&mut self.renderer, frame.wgpu_render_state()) else {
            ui.painter().text(
                rect.center(),
                egui::Align2::CENTER_CENTER,
                "the 3D view needs the wgpu renderer",
                egui::FontId::proportional(14.0),
                ui.visuals().weak_text_color(),
            );
            return;
        };
        let key = GeometryKey {
            frame: self.frame,
            selected: self.selected_track,
            view: ViewSettings {
                camera: Default::default(),
                ..self.view.clone()
            },
        };
        if self.geometry_key.as_ref() != Some(&key) {
            let cloud_changed = self.geometry_key.as_ref().is_none_or(|k| {
                k.view.show_cloud != key.view.show_cloud
                    || k.view.show_human_points != key.view.show_human_points
                    || k.view.frame_cloud != key.view.frame_cloud
                    || (key.view.frame_cloud && k.frame != key.frame)
            });
            if cloud_changed {
                if !self.view.show_cloud {
                    renderer.set_points(&[]);
                } else {
                    let frame_points;
                    let points = if self.view.frame_cloud {
                        frame_points = d.frame_cloud(self.frame, 1);
                        &frame_points
                    } else {
                        &d.cloud
                    };
                    if self.view.show_human_points {
                        renderer.set_points(points);
                    } else {
                        let keep: Vec<_> = points
                            .iter()
                            .copied()
                            .filter(|p| !crate::render::point_is_human(p.color))
                            .collect();
                        renderer.set_points(&keep);
                    }
                }
            }
            let (v, i) = if self.view.show_bodies {
                viewport::body_meshes(d, self.frame, self.selected_track, self.view.show_gt)
            } else {
                (Vec::new(), Vec::new())
            };
            renderer.set_meshes(&v, &i);
            let (lines, quad) = viewport::lines(d, self.frame, &self.view);
            renderer.set_lines(&lines);
            let img = self.inspector.frame_rgba(d, self.frame);
            renderer.set_image(match (quad, img) {
                (Some(q), Some((px, w, h))) => Some((px, [w, h], q)),
                _ => None,
            });
            self.geometry_key = Some(key);
        }
        let shown = self
            .geometry_key
            .clone()
            .map(|k| (k, self.view.camera, size, moving));
        let id = match self.viewport_texture {
            Some((id, _)) if shown.is_some() && self.last_render == shown => id,
            texture => {
                let mut view = viewport::view(d, self.frame, &self.view, size);
                if moving {
                    view.point_budget = self.view.moving_point_budget;
                    // The full cloud follows once the camera stops.
                    ui.ctx().request_repaint();
                }
                let target = renderer.render(size, &view);
                let mut egui_renderer = rs.renderer.write();
                let id = match texture {
                    Some((id, s)) if s == size => id,
                    Some((id, _)) => {
                        egui_renderer.update_egui_texture_from_wgpu_texture(
                            &rs.device,
                            target,
                            eframe::wgpu::FilterMode::Linear,
                            id,
                        );
                        id
                    }
                    None => egui_renderer.register_native_texture(
                        &rs.device,
                        target,
                        eframe::wgpu::FilterMode::Linear,
                    ),
                };
                self.last_render = shown;
                id
            }
        };
        self.viewport_texture = Some((id, size));
        ui.painter().image(
            id,
            rect,
            egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0)),
            egui::Color32::WHITE,
        );
        let info = format!(
            "{} points · {} tracks{}",
            renderer.point_count(),
            d.bodies_at(self.frame).len(),
            if self.view.follow_camera {
                " · through the camera"
            } else {
                ""
            }
        );
        ui.painter().text(
            rect.left_top() + egui::vec2(8.0, 6.0),
            egui::Align2::LEFT_TOP,
            info,
            egui::FontId::proportional(12.0),
            egui::Color32::from_gray(200),
        );
    }

    fn take_screenshot(&mut self, ctx: &egui::Context) {
        let Some(path) = self.screenshot.clone() else {
            return;
        };
        match self.screenshot_state {
            // An error is shown too: a screenshot run must end, not wait for data that never comes.
            ScreenshotState::Waiting
                if (self.data.is_some() || self.error.is_some()) && !self.busy() =>
            {
                self.screenshot_state = ScreenshotState::Requested(0);
            }
            ScreenshotState::Requested(n) if n < 3 => {
                // A few frames for the textures and the layout to settle.
                self.screenshot_state = ScreenshotState::Requested(n + 1);
                if n == 2 {
                    let ctx2 = ctx.clone();
                    ctx.request_screenshot(move |image| {
                        let [w, h] = image.size;
                        let bytes: Vec<u8> =
                            image.pixels.iter().flat_map(|c| c.to_array()).collect();
                        let result = image::RgbaImage::from_raw(w as u32, h as u32, bytes)
                            .ok_or_else(|| "bad screenshot size".to_owned())
                            .and_then(|img| {
                                let tmp = path.with_extension("png.tmp");
                                img.save_with_format(&tmp, image::ImageFormat::Png)
                                    .map_err(|e| e.to_string())?;
                                std::fs::rename(&tmp, &path).map_err(|e| e.to_string())
                            });
                        match result {
                            Ok(()) => println!("screenshot: {}", path.display()),
                            Err(e) => eprintln!("error: screenshot {}: {e}", path.display()),
                        }
                        ctx2.send_viewport_cmd(egui::ViewportCommand::Close);
                    });
                    self.screenshot_state = ScreenshotState::Done;
                }
            }
            _ => {}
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
