//! The app's menu bar and start screen, and the dialogs behind them: open a video, images, a
//! sequence or a reconstruction; export the scene (glTF, USD, BVH, TUM, NPZ, PLY with the Blender
//! script); run the bundled demo; and, where no depth network is installed, its install command.

use std::path::Path;

use eframe::egui;

use super::*;

impl App {
    pub(super) fn poll_dialog(&mut self) {
        let Some(rx) = &self.dialog else { return };
        let Ok(d) = rx.try_recv() else { return };
        self.dialog = None;
        match d {
            Dialog::Input(Some(p)) | Dialog::Reconstruction(Some(p)) => self.open(&p, None),
            Dialog::Export(Some(p)) => self.export(&p),
            _ => {}
        }
    }

    pub(super) fn ask(&mut self, what: &'static str) {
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

    pub(super) fn menu(&mut self, ui: &mut egui::Ui) {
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

    pub(super) fn welcome(&mut self, ui: &mut egui::Ui) {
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
}
