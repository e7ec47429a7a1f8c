//! The timeline: scrub, play/pause (space), step (arrows), speed and loop; one presence bar per
//! track (lighter where the body was interpolated); markers for flagged frames (calibration
//! residual, SLAM confidence, interpolation, foot sliding) — click one to jump there.

use eframe::egui;

use super::App;
use super::data::{Flag, FlagKind};
use super::viewport::track_rgb;

fn flag_colour(k: FlagKind) -> egui::Color32 {
    match k {
        FlagKind::CalibrationResidual => egui::Color32::from_rgb(240, 90, 80),
        FlagKind::SlamConfidence => egui::Color32::from_rgb(250, 200, 60),
        FlagKind::Interpolated => egui::Color32::from_rgb(160, 160, 170),
        FlagKind::FootSliding => egui::Color32::from_rgb(200, 110, 240),
    }
}

pub fn panel(app: &mut App, ui: &mut egui::Ui) {
    let Some(n) = app.data.as_ref().map(|d| d.frame_count) else {
        ui.label(egui::RichText::new("timeline: nothing loaded").weak());
        return;
    };
    let last = n.saturating_sub(1);
    controls(app, ui, last);
    let Some(d) = &app.data else { return };
    let rows = d.tracks.len() + 1;
    let (rect, response) = ui.allocate_exact_size(
        egui::vec2(ui.available_width(), 10.0 * rows as f32 + 6.0),
        egui::Sense::click(),
    );
    let strip = Strip {
        rect,
        frames: n.max(1),
        painter: ui.painter_at(rect),
    };
    strip.presence_bars(&d.tracks, app.selected_track);
    let flag_y = rect.top() + 10.0 * d.tracks.len() as f32 + 1.0;
    let hovered_flag = strip.flag_markers(&d.flags, flag_y, response.hover_pos());
    // Frames marked bad by the user (an edit, applied on the next run).
    if let Some(p) = &app.project {
        let bad = egui::Color32::from_rgba_unmultiplied(255, 60, 60, 120);
        for f in p.edits().bad_frames {
            strip.frame_line(f, egui::Stroke::new(strip.width().max(2.0), bad));
        }
    }
    strip.frame_line(app.frame, egui::Stroke::new(1.5, egui::Color32::WHITE));
    if let Some(fl) = &hovered_flag {
        response.clone().on_hover_text(format!(
            "frame {}: {}{}",
            fl.frame,
            fl.kind.label(),
            fl.track
                .map(|t| format!(" (track {t})"))
                .unwrap_or_default()
        ));
    }
    if response.clicked()
        && let Some(p) = response.interact_pointer_pos()
    {
        let f = hovered_flag.map(|fl| fl.frame).unwrap_or_else(|| {
            (((p.x - rect.left()) / rect.width()) * n as f32)
                .floor()
                .clamp(0.0, last as f32) as usize
        });
        app.frame = f;
    }
    ui.horizontal(|ui| {
        for k in FlagKind::ALL {
            let count = d.flags.iter().filter(|f| f.kind == k).count();
            ui.colored_label(flag_colour(k), format!("{} ({count})", k.label()));
        }
    });
}

/// The timeline's strip: one column per frame across `rect`.
struct Strip {
    rect: egui::Rect,
    frames: usize,
    painter: egui::Painter,
}

impl Strip {
    fn x_of(&self, f: usize) -> f32 {
        self.rect.left() + (f as f32 + 0.5) / self.frames as f32 * self.rect.width()
    }

    /// One frame's width, at least a pixel.
    fn width(&self) -> f32 {
        (self.rect.width() / self.frames as f32).max(1.0)
    }

    /// A vertical line over the whole strip at frame `f`.
    fn frame_line(&self, f: usize, stroke: egui::Stroke) {
        let x = self.x_of(f);
        self.painter.line_segment(
            [
                egui::pos2(x, self.rect.top()),
                egui::pos2(x, self.rect.bottom()),
            ],
            stroke,
        );
    }

    /// One row per track: its colour where it is observed, lighter where interpolated, dimmed
    /// when another track is selected.
    fn presence_bars(&self, tracks: &[crate::core::sequence::BodyTrack], selected: Option<u32>) {
        let w = self.width();
        for (row, t) in tracks.iter().enumerate() {
            let y = self.rect.top() + 10.0 * row as f32 + 1.0;
            let [r, g, b] = track_rgb(t.id);
            let c = egui::Color32::from_rgb(r, g, b);
            let dim = if selected.is_some_and(|s| s != t.id) {
                0.4
            } else {
                1.0
            };
            for (i, &f) in t.frame_ids.iter().enumerate() {
                let interp = t.interpolated.get(i).copied().unwrap_or(false);
                let col = c.gamma_multiply(if interp { 0.35 * dim } else { dim });
                let at = egui::pos2(self.x_of(f) - w * 0.5, y);
                self.painter.rect_filled(
                    egui::Rect::from_min_size(at, egui::vec2(w, 7.0)),
                    0.0,
                    col,
                );
            }
        }
    }

    /// The flagged frames' markers in the row at `y`; returns the one under the pointer.
    fn flag_markers(&self, flags: &[Flag], y: f32, pointer: Option<egui::Pos2>) -> Option<Flag> {
        let mut hovered = None;
        for fl in flags {
            let size = egui::vec2(self.width().max(3.0), 8.0);
            let r = egui::Rect::from_center_size(egui::pos2(self.x_of(fl.frame), y + 4.0), size);
            self.painter.rect_filled(r, 1.0, flag_colour(fl.kind));
            if pointer.is_some_and(|p| r.expand(2.0).contains(p)) {
                hovered = Some(fl.clone());
            }
        }
        hovered
    }
}

/// Play/pause, step, the frame slider, speed and loop.
fn controls(app: &mut App, ui: &mut egui::Ui, last: usize) {
    ui.horizontal(|ui| {
        if ui
            .button(if app.playing { "Pause" } else { "Play" })
            .on_hover_text("play / pause (space)")
            .clicked()
        {
            app.playing = !app.playing;
        }
        if ui
            .button("Prev")
            .on_hover_text("previous frame (left arrow key)")
            .clicked()
        {
            app.frame = app.frame.saturating_sub(1);
        }
        if ui
            .button("Next")
            .on_hover_text("next frame (right arrow key)")
            .clicked()
        {
            app.frame = (app.frame + 1).min(last);
        }
        let mut f = app.frame;
        ui.spacing_mut().slider_width = (ui.available_width() - 330.0).max(100.0);
        if ui
            .add(egui::Slider::new(&mut f, 0..=last).text("frame"))
            .changed()
        {
            app.frame = f;
        }
        egui::ComboBox::from_id_salt("speed")
            .selected_text(format!("{}×", app.speed))
            .width(60.0)
            .show_ui(ui, |ui| {
                for s in [0.25f32, 0.5, 1.0, 2.0, 4.0] {
                    ui.selectable_value(&mut app.speed, s, format!("{s}×"));
                }
            });
        ui.checkbox(&mut app.looping, "loop");
        if let Some(d) = &app.data {
            ui.label(format!("{:.2} s", app.frame as f64 / d.fps.max(1e-6)));
        }
    });
}
