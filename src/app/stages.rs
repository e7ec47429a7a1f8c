//! The stages panel: each stage with its state (done, stale, missing, running with progress,
//! failed with the error), its parameters as widgets (the stage's section of the config; λ and
//! the calibration weights of Eq. 6 as sliders) and "Run from here"; an edit re-computes every
//! stage's key, so the edited stage and all that depend on it show stale until re-run.

use eframe::egui;

use super::App;
use crate::pipeline::{StageId, StageStatus};

#[derive(Clone, Debug, PartialEq)]
pub enum StageState {
    Done,
    Stale,
    Missing,
    Running(f64),
    Failed(String),
}

impl StageState {
    pub fn label(&self) -> String {
        match self {
            StageState::Done => "done".into(),
            StageState::Stale => "stale".into(),
            StageState::Missing => "not run".into(),
            StageState::Running(f) => format!("running {:.0} %", f * 100.0),
            StageState::Failed(_) => "failed".into(),
        }
    }
}

/// The config section each stage's parameters live in: the stage's own name.
pub fn section_of(stage: StageId) -> &'static str {
    stage.name()
}

/// Keys shown as sliders, with their ranges; every other number is a drag value.
const SLIDERS: [(&str, &str, f64, f64, &str); 4] = [
    ("calibrate", "lambda", 0.0, 10.0, "λ"),
    ("calibrate", "depth_weight", 0.0, 10.0, "depth weight"),
    ("calibrate", "size_weight", 0.0, 10.0, "size weight"),
    ("calibrate", "floor_weight", 0.0, 10.0, "floor weight"),
];

pub fn state_of(app: &App, s: StageId) -> StageState {
    if app.run.running && app.run.current == Some(s) {
        return StageState::Running(app.run.progress);
    }
    if let Some((f, e)) = &app.run.failed
        && *f == s
    {
        return StageState::Failed(e.clone());
    }
    match app.project.as_ref().map(|p| p.status_of(s)) {
        Some(StageStatus::Done) => StageState::Done,
        Some(StageStatus::Stale) => StageState::Stale,
        _ => StageState::Missing,
    }
}

fn state_colour(ui: &egui::Ui, s: &StageState) -> egui::Color32 {
    match s {
        StageState::Done => egui::Color32::from_rgb(110, 190, 110),
        StageState::Stale => egui::Color32::from_rgb(230, 170, 60),
        StageState::Missing => ui.visuals().weak_text_color(),
        StageState::Running(_) => egui::Color32::from_rgb(90, 160, 240),
        StageState::Failed(_) => ui.visuals().error_fg_color,
    }
}

pub fn panel(app: &mut App, ui: &mut egui::Ui) {
    header(app, ui);
    ui.separator();
    let mut run_from = None;
    let mut edited = Edit::default();
    egui::ScrollArea::vertical().show(ui, |ui| {
        for s in StageId::ALL {
            let state = state_of(app, s);
            let colour = state_colour(ui, &state);
            let header =
                egui::RichText::new(format!("{}  ·  {}", s.name(), state.label())).color(colour);
            let failed = matches!(state, StageState::Failed(_));
            // A failed stage opens, so its error is in view.
            egui::CollapsingHeader::new(header)
                .id_salt(s.name())
                .default_open(s == StageId::Calibrate)
                .open(failed.then_some(true))
                .show(ui, |ui| {
                    if let StageState::Running(f) = state {
                        ui.add(egui::ProgressBar::new(f as f32).text(app.run.message.clone()));
                    }
                    if let StageState::Failed(e) = &state {
                        ui.colored_label(ui.visuals().error_fg_color, e);
                    }
                    if let Some(p) = &mut app.project {
                        edited = edited.or(parameters(ui, &mut p.doc, s));
                    }
                    ui.add_enabled_ui(!app.run.running, |ui| {
                        if ui
                            .button(format!("Run from {}", s.name()))
                            .on_hover_text("runs this stage and every later one again")
                            .clicked()
                        {
                            run_from = Some(s);
                        }
                    });
                });
        }
    });
    if edited.changed {
        if let Some(p) = &mut app.project {
            p.reparse();
        }
        app.run.failed = None;
    }
    // The stages' keys hash their source files: once a drag settles, not on every frame of it.
    if edited.settled
        && let Some(p) = &mut app.project
    {
        p.refresh_status();
    }
    if let Some(s) = run_from {
        app.start_run(Some(s));
    }
}

/// The heading with Run or Cancel, and the errors of the config, the status and the last run.
fn header(app: &mut App, ui: &mut egui::Ui) {
    ui.horizontal(|ui| {
        ui.heading("Stages");
        ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
            if app.run.running {
                if ui.button("Cancel").clicked() {
                    app.cancel();
                }
            } else if ui
                .button("Run")
                .on_hover_text("runs every stage that is not done")
                .clicked()
            {
                app.start_run(None);
            }
        });
    });
    if let Some(p) = &app.project {
        if let Err(e) = &p.config {
            ui.colored_label(ui.visuals().error_fg_color, e.clone());
        }
        if let Some(e) = &p.status_error {
            ui.colored_label(ui.visuals().error_fg_color, e.clone());
        }
    }
    if let Some(Err(e)) = &app.run.last_result {
        ui.colored_label(ui.visuals().error_fg_color, e.clone());
    }
}

/// The stage's section of the config document as a grid of widgets.
fn parameters(ui: &mut egui::Ui, doc: &mut toml::Table, s: StageId) -> Edit {
    let section = section_of(s);
    let mut edited = Edit::default();
    if let Some(toml::Value::Table(t)) = doc.get_mut(section) {
        egui::Grid::new(("params", s.name()))
            .num_columns(2)
            .striped(true)
            .show(ui, |ui| {
                for (key, value) in t.iter_mut() {
                    edited = edited.or(value_widget(ui, section, key, value));
                    ui.end_row();
                }
            });
    }
    edited
}

/// What a parameter's widget did this frame.
#[derive(Clone, Copy, Default)]
struct Edit {
    /// The value changed.
    changed: bool,
    /// An edit is complete (not in the middle of a drag): the stages' states are worth updating.
    settled: bool,
}

impl Edit {
    fn of(r: &egui::Response) -> Self {
        Self {
            changed: r.changed(),
            settled: (r.changed() && !r.dragged()) || r.drag_stopped(),
        }
    }

    fn or(self, other: Edit) -> Self {
        Self {
            changed: self.changed || other.changed,
            settled: self.settled || other.settled,
        }
    }
}

/// One parameter's widget.
fn value_widget(ui: &mut egui::Ui, section: &str, key: &str, value: &mut toml::Value) -> Edit {
    let slider = SLIDERS.iter().find(|(s, k, ..)| *s == section && *k == key);
    let label = ui
        .label(key)
        .on_hover_text(format!("{section}.{key} (docs/CONFIG.md)"))
        .id;
    match value {
        toml::Value::Float(f) => {
            let r = if let Some((_, _, lo, hi, label)) = slider {
                ui.add(
                    egui::Slider::new(f, *lo..=*hi)
                        .text(*label)
                        .clamping(egui::SliderClamping::Never),
                )
            } else {
                {
                    let speed = (f.abs() * 0.01).max(1e-3);
                    ui.add(egui::DragValue::new(f).speed(speed))
                        .labelled_by(label)
                }
            };
            Edit::of(&r)
        }
        toml::Value::Integer(i) => Edit::of(
            &ui.add(egui::DragValue::new(i).speed(1.0))
                .labelled_by(label),
        ),
        toml::Value::Boolean(b) => Edit::of(&ui.checkbox(b, "").labelled_by(label)),
        // Checked when the field is left: a half-typed value is not an error yet.
        toml::Value::String(s) => {
            let left = ui
                .add(egui::TextEdit::singleline(s).desired_width(150.0))
                .labelled_by(label)
                .lost_focus();
            Edit {
                changed: left,
                settled: left,
            }
        }
        other => {
            ui.label(egui::RichText::new(other.to_string()).weak());
            Edit::default()
        }
    }
}
