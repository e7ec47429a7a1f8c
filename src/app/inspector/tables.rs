//! The inspector's tabs that show numbers rather than the frame: the calibration (its map, energies
//! before and after, per-frame values and residuals), the SLAM's confidence, the metrics against
//! the ground truth, and the tracks with the world's note.

use eframe::egui;
use egui_plot::{Legend, Line, Plot, PlotPoints, Points};

use super::*;

fn f64_at(v: &serde_json::Value, path: &[&str]) -> Option<f64> {
    let mut x = v;
    for k in path {
        x = x.get(k)?;
    }
    x.as_f64()
}

pub(super) fn calibration_tab(ui: &mut egui::Ui, d: &SceneData, frame: usize) {
    let Some(c) = &d.calibration else {
        ui.label(
            egui::RichText::new("no calibration (it runs when there is a depth prior)").weak(),
        );
        slam_plot(ui, d, frame);
        return;
    };
    // The two values are (s, o) in depth space and (a, b) in disparity space (1/P = a / D + b).
    let disparity = c.space == crate::calibrate::CalibrationSpace::Disparity;
    calibration_grid(ui, c, disparity);
    if !c.per_frame.is_empty() {
        let series = |k: usize| -> PlotPoints {
            c.per_frame
                .iter()
                .enumerate()
                .map(|(i, v)| [i as f64, v[k]])
                .collect()
        };
        let (n0, n1) = if disparity {
            ("a", "b (1/m)")
        } else {
            ("s", "o (m)")
        };
        ui.label(format!("per-frame {n0} and {n1}"));
        Plot::new("s_o")
            .height(140.0)
            .legend(Legend::default())
            .show(ui, |p| {
                p.line(Line::new(n0, series(0)));
                p.line(Line::new(n1, series(1)));
                p.vline(egui_plot::VLine::new("frame", frame as f64));
            });
    }
    if !c.observations.is_empty() {
        residual_plot(ui, &c.observations, frame);
    }
    slam_plot(ui, d, frame);
}

/// The calibration's map, energies before and after, and iterations.
fn calibration_grid(ui: &mut egui::Ui, c: &crate::calibrate::Calibration, disparity: bool) {
    let (p0, p1) = if disparity {
        ("a (disparity scale)", "b (disparity offset, 1/m)")
    } else {
        ("s (scale)", "o (offset, m)")
    };
    egui::Grid::new("calibration")
        .num_columns(2)
        .striped(true)
        .show(ui, |ui| {
            let mode = match c.mode {
                crate::calibrate::CalibrationMode::Global => "global",
                crate::calibrate::CalibrationMode::PerFrame => "per-frame",
            };
            let floor = c.floor.map_or_else(
                || "none".to_owned(),
                |f| {
                    let refused = if f.applied {
                        ""
                    } else {
                        " (refused: it reversed the depth order)"
                    };
                    format!(
                        "{} px, ×{:.3} before, ×{:.3} after{refused}",
                        f.kept, f.ratio_before, f.ratio_after
                    )
                },
            );
            let rows: [(&str, String); 12] = [
                ("space", c.space.name().to_owned()),
                ("mode", mode.to_owned()),
                (p0, format!("{:.4}", c.scale)),
                (p1, format!("{:.4}", c.offset_m)),
                (
                    "E_depth before",
                    format!("{:.4}", c.energies_before.e_depth),
                ),
                ("E_depth after", format!("{:.4}", c.energies_after.e_depth)),
                ("E_size before", format!("{:.4}", c.energies_before.e_size)),
                ("E_size after", format!("{:.4}", c.energies_after.e_size)),
                (
                    "E_floor before",
                    format!("{:.4}", c.energies_before.e_floor),
                ),
                ("E_floor after", format!("{:.4}", c.energies_after.e_floor)),
                ("floor / prior", floor),
                ("iterations", c.iterations.to_string()),
            ];
            for (label, value) in rows {
                ui.label(label);
                ui.label(value);
                ui.end_row();
            }
        });
}

/// Each observation's depth residual after calibration, the outliers in red.
fn residual_plot(
    ui: &mut egui::Ui,
    observations: &[crate::calibrate::ObservationReport],
    frame: usize,
) {
    let point = |o: &crate::calibrate::ObservationReport| [o.frame as f64, o.depth_rms_after_m];
    let pts: PlotPoints = observations.iter().map(point).collect();
    let out: PlotPoints = observations
        .iter()
        .filter(|o| o.outlier)
        .map(point)
        .collect();
    ui.label("depth residual after calibration per observation (m); outliers in red");
    Plot::new("residuals").height(140.0).show(ui, |p| {
        p.points(Points::new("residual", pts).radius(2.0));
        p.points(
            Points::new("outlier", out)
                .radius(3.0)
                .color(egui::Color32::RED),
        );
        p.vline(egui_plot::VLine::new("frame", frame as f64));
    });
}

fn slam_plot(ui: &mut egui::Ui, d: &SceneData, frame: usize) {
    let Some(slam) = &d.slam else {
        return;
    };
    let pts: PlotPoints = slam
        .confidence
        .iter()
        .enumerate()
        .map(|(i, v)| [i as f64, *v])
        .collect();
    let (mode, metric) = (slam.mode.name(), slam.metric);
    ui.label(format!(
        "SLAM confidence per frame ({mode}{})",
        if metric { ", metric" } else { ", up to scale" }
    ));
    Plot::new("slam_conf").height(120.0).show(ui, |p| {
        p.line(Line::new("confidence", pts));
        p.vline(egui_plot::VLine::new("frame", frame as f64));
    });
}

pub(super) fn metrics_tab(ui: &mut egui::Ui, d: &SceneData) {
    let Some(m) = &d.metrics else {
        ui.label(egui::RichText::new("no metrics.json: `synchmr run` writes it for inputs with ground truth (or `synchmr eval OUT --gt SEQ`)").weak());
        return;
    };
    let mut rows = Vec::new();
    flatten("", m, &mut rows);
    egui::Grid::new("metrics")
        .num_columns(2)
        .striped(true)
        .show(ui, |ui| {
            for (k, v) in rows {
                ui.label(k);
                ui.label(v);
                ui.end_row();
            }
        });
    if let Some(ate) = f64_at(m, &["trajectory", "ate_sim3", "rmse_m"]) {
        ui.label(format!("ATE (Sim3) RMSE {ate:.4} m"));
    }
}

fn flatten(prefix: &str, v: &serde_json::Value, out: &mut Vec<(String, String)>) {
    match v {
        serde_json::Value::Object(map) => {
            for (k, x) in map {
                flatten(
                    &if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    },
                    x,
                    out,
                );
            }
        }
        serde_json::Value::Number(n) => out.push((
            prefix.to_owned(),
            n.as_f64().map_or(n.to_string(), |f| format!("{f:.4}")),
        )),
        serde_json::Value::Array(a) if a.len() > 8 => {
            out.push((prefix.to_owned(), format!("[{} values]", a.len())))
        }
        other => out.push((prefix.to_owned(), other.to_string())),
    }
}

pub(super) fn tracks_tab(ui: &mut egui::Ui, d: &SceneData, app: &mut App) {
    ui.label(if d.tracks_in_world {
        "world-frame tracks (refined, else placed)"
    } else {
        "camera-frame tracks (SLAM has not run)"
    });
    if let Some(w) = &d.world {
        ui.label(format!(
            "world: {} — {}",
            if w.world_from_slam().is_some() {
                "gravity-aligned (+y up, floor at 0)"
            } else {
                "the SLAM's (first camera's frame)"
            },
            w.note
        ));
    }
    if ui
        .selectable_label(app.selected_track.is_none(), "all tracks")
        .clicked()
    {
        app.selected_track = None;
    }
    let frame = app.frame;
    let ids: Vec<u32> = d.tracks.iter().map(|t| t.id).collect();
    for t in &d.tracks {
        let [r, g, b] = track_rgb(t.id);
        let interp = t.interpolated.iter().filter(|&&x| x).count();
        let first = t.frame_ids.first().copied().unwrap_or(0);
        let last = t.frame_ids.last().copied().unwrap_or(0);
        let text = egui::RichText::new(format!(
            "track {} · frames {first}–{last} · {} bodies · {interp} interpolated",
            t.id,
            t.len()
        ))
        .color(egui::Color32::from_rgb(r, g, b));
        if ui
            .selectable_label(app.selected_track == Some(t.id), text)
            .clicked()
        {
            app.selected_track = Some(t.id);
            if t.frame_ids.binary_search(&app.frame).is_err() {
                app.frame = first;
            }
        }
        if let Some(p) = app.project.as_mut() {
            track_edits(ui, p, t, frame, &ids);
        }
    }
    if let Some(p) = app.project.as_mut() {
        frame_edits(ui, p, frame);
    }
    if d.gt.is_some() {
        ui.label(
            egui::RichText::new(
                "ground truth shown in grey-green, aligned by Sim(3) on the camera centres",
            )
            .weak(),
        );
    }
    for w in &d.warnings {
        ui.colored_label(egui::Color32::from_rgb(240, 170, 80), w);
    }
}

/// A track's edit buttons: split it at the current frame, delete it, merge another into it.
fn track_edits(
    ui: &mut egui::Ui,
    p: &mut crate::app::Project,
    t: &crate::core::BodyTrack,
    frame: usize,
    ids: &[u32],
) {
    let first = t.frame_ids.first().copied().unwrap_or(0);
    let last = t.frame_ids.last().copied().unwrap_or(0);
    ui.horizontal(|ui| {
        ui.add_space(12.0);
        let splittable = first < frame && frame <= last;
        if ui
            .add_enabled(
                splittable,
                egui::Button::new(format!("Split {} at {frame}", t.id)).small(),
            )
            .on_hover_text("the rows from this frame on become a new track (an identity swap)")
            .clicked()
        {
            p.edit(|e| e.split.push([t.id, frame as u32]));
        }
        if ui
            .add(egui::Button::new(format!("Delete {}", t.id)).small())
            .clicked()
        {
            p.edit(|e| e.delete.push(t.id));
        }
        egui::ComboBox::from_id_salt(("merge", t.id))
            .selected_text(format!("Merge {} into…", t.id))
            .show_ui(ui, |ui| {
                for &other in ids.iter().filter(|&&o| o != t.id) {
                    if ui
                        .selectable_label(false, format!("track {other}"))
                        .clicked()
                    {
                        p.edit(|e| e.merge.push([other, t.id]));
                    }
                }
            });
    });
}

/// Marking the current frame bad, and the edits so far (applied on the next run).
fn frame_edits(ui: &mut egui::Ui, p: &mut crate::app::Project, frame: usize) {
    ui.separator();
    let mut bad = p.edits().bad_frames.contains(&frame);
    if ui
        .checkbox(
            &mut bad,
            format!("frame {frame} is bad (no body used for calibration or refinement)"),
        )
        .changed()
    {
        p.edit(|e| {
            if bad {
                e.bad_frames.push(frame);
                e.bad_frames.sort_unstable();
            } else {
                e.bad_frames.retain(|&f| f != frame);
            }
        });
    }
    let e = p.edits();
    if !e.is_empty() {
        ui.label(format!("edits (applied by the bodies stage on the next run): split {:?} · merge {:?} · delete {:?} · bad frames {:?}", e.split, e.merge, e.delete, e.bad_frames));
        if ui.small_button("Clear edits").clicked() {
            p.edit(|e| *e = Default::default());
        }
    }
}
