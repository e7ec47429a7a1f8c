//! The inspector of the current frame: the image with the instance masks, the bodies projected
//! through the camera (K · G_t⁻¹ · M(Φ^w, θ, β, Γ^w), so a misplaced body shows as a
//! misalignment) and their joints; the depth map, raw (the prior D_t) or calibrated
//! (D^m_t = s D_t + o, Eq. 4); the calibration's s, o and energies E_depth, E_size (Eq. 5–6)
//! with per-frame plots; SLAM confidence; metrics against the ground truth; the tracks.

use eframe::egui;

use super::App;
use super::data::SceneData;
use super::viewport::track_rgb;
use crate::io::folders::Reconstruction;

mod tables;
use tables::{calibration_tab, metrics_tab, tracks_tab};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
enum Tab {
    #[default]
    Frame,
    Depth,
    Calibration,
    Metrics,
    Tracks,
}

#[derive(Default)]
pub struct Inspector {
    tab: Tab,
    show_masks: bool,
    show_bodies: bool,
    show_landmarks: bool,
    calibrated_depth: bool,
    /// The decoded frame (RGBA8) and which frame it is.
    rgba: Option<(usize, Vec<u8>, u32, u32)>,
    image: Option<(usize, bool, egui::TextureHandle)>,
    depth: Option<(usize, bool, Option<egui::TextureHandle>, [f32; 2])>,
    initialised: bool,
}

impl Inspector {
    pub fn invalidate(&mut self) {
        self.rgba = None;
        self.image = None;
        self.depth = None;
    }

    /// The frame's image as RGBA8, cached.
    pub fn frame_rgba(&mut self, d: &SceneData, frame: usize) -> Option<(&[u8], u32, u32)> {
        if self.rgba.as_ref().is_none_or(|(f, ..)| *f != frame) {
            let recon = Reconstruction::open(&d.root).ok()?;
            let img = recon.frame(frame).ok()?;
            let px: Vec<u8> = img
                .data
                .iter()
                .flat_map(|c| [c[0], c[1], c[2], 255])
                .collect();
            self.rgba = Some((frame, px, img.width, img.height));
        }
        self.rgba
            .as_ref()
            .map(|(_, px, w, h)| (px.as_slice(), *w, *h))
    }

    pub fn panel(&mut self, app: &mut App, ui: &mut egui::Ui) {
        if !self.initialised {
            self.show_masks = true;
            self.show_bodies = true;
            self.show_landmarks = true;
            self.calibrated_depth = true;
            self.initialised = true;
        }
        ui.horizontal(|ui| {
            for (t, name) in [
                (Tab::Frame, "Frame"),
                (Tab::Depth, "Depth"),
                (Tab::Calibration, "Calibration"),
                (Tab::Metrics, "Metrics"),
                (Tab::Tracks, "Tracks"),
            ] {
                ui.selectable_value(&mut self.tab, t, name);
            }
        });
        ui.separator();
        let Some(d) = app.data.take() else {
            ui.label(egui::RichText::new("no reconstruction loaded yet").weak());
            return;
        };
        egui::ScrollArea::vertical().show(ui, |ui| match self.tab {
            Tab::Frame => self.frame_tab(ui, &d, app.frame, app.selected_track),
            Tab::Depth => self.depth_tab(ui, &d, app.frame),
            Tab::Calibration => calibration_tab(ui, &d, app.frame),
            Tab::Metrics => metrics_tab(ui, &d),
            Tab::Tracks => tracks_tab(ui, &d, app),
        });
        app.data = Some(d);
    }

    fn frame_tab(&mut self, ui: &mut egui::Ui, d: &SceneData, frame: usize, selected: Option<u32>) {
        ui.horizontal(|ui| {
            ui.checkbox(&mut self.show_masks, "masks");
            ui.checkbox(&mut self.show_bodies, "projected bodies");
            if !d.landmarks.is_empty() {
                ui.checkbox(&mut self.show_landmarks, "landmarks");
            }
        });
        let masks = self.show_masks;
        if self
            .image
            .as_ref()
            .is_none_or(|(f, m, _)| *f != frame || *m != masks)
        {
            let Some(tex) = self.frame_texture(ui.ctx(), d, frame, masks) else {
                ui.label(
                    egui::RichText::new(format!("frame {frame}: no decoded image (run decode)"))
                        .weak(),
                );
                return;
            };
            self.image = Some((frame, masks, tex));
        }
        let Some((_, _, tex)) = &self.image else {
            return;
        };
        let size = tex.size_vec2();
        let w = ui.available_width();
        let scale = w / size.x.max(1.0);
        let (rect, _) = ui.allocate_exact_size(size * scale, egui::Sense::hover());
        ui.painter().image(
            tex.id(),
            rect,
            egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0)),
            egui::Color32::WHITE,
        );
        if self.show_bodies {
            draw_projected_bodies(ui.painter(), rect, d, frame, selected, size);
        }
        if self.show_landmarks {
            draw_landmarks(ui.painter(), rect, d, frame, size);
        }
        let bodies = d.bodies_at(frame);
        ui.label(format!(
            "frame {frame} · {} people · image {}×{}",
            bodies.len(),
            size.x,
            size.y
        ));
        flags_line(ui, d, frame);
    }

    /// The decoded frame as a texture, each person's mask blended in its track colour when
    /// `masks`; `None` when the frame was not decoded.
    fn frame_texture(
        &mut self,
        ctx: &egui::Context,
        d: &SceneData,
        frame: usize,
        masks: bool,
    ) -> Option<egui::TextureHandle> {
        let mask = Reconstruction::open(&d.root)
            .ok()
            .and_then(|r| r.masks(frame).ok().flatten());
        let (px, w, h) = self.frame_rgba(d, frame)?;
        let mut px = px.to_vec();
        if let (true, Some(m)) = (masks, mask)
            && m.0.width == w
            && m.0.height == h
        {
            for (i, &v) in m.0.data.iter().enumerate() {
                if v > 0 {
                    let c = track_rgb(u32::from(v) - 1);
                    for k in 0..3 {
                        px[i * 4 + k] = ((u16::from(px[i * 4 + k]) + u16::from(c[k])) / 2) as u8;
                    }
                }
            }
        }
        let img = egui::ColorImage::from_rgba_unmultiplied([w as usize, h as usize], &px);
        Some(ctx.load_texture(format!("frame-{frame}"), img, egui::TextureOptions::LINEAR))
    }

    fn depth_tab(&mut self, ui: &mut egui::Ui, d: &SceneData, frame: usize) {
        ui.horizontal(|ui| {
            ui.radio_value(&mut self.calibrated_depth, false, "raw prior D");
            ui.radio_value(&mut self.calibrated_depth, true, "calibrated D_m = s·D + o");
        });
        let calibrated = self.calibrated_depth;
        if self
            .depth
            .as_ref()
            .is_none_or(|(f, c, ..)| *f != frame || *c != calibrated)
        {
            let (tex, range) = match read_depth_frame(d, frame, calibrated) {
                Ok(depth) => {
                    let (tex, range) = depth_texture(ui.ctx(), &depth, frame);
                    (Some(tex), range)
                }
                Err(_) => (None, [0.0, 0.0]),
            };
            self.depth = Some((frame, calibrated, tex, range));
        }
        match &self.depth {
            Some((_, _, Some(tex), [lo, hi])) => {
                let size = tex.size_vec2();
                let scale = ui.available_width() / size.x.max(1.0);
                ui.image((tex.id(), size * scale));
                ui.label(format!(
                    "{lo:.2} m (blue) … {hi:.2} m (red), 2nd–98th percentile"
                ));
            }
            _ => {
                ui.label(egui::RichText::new(if calibrated { "no calibrated depth for this frame (calibrate runs when there is a depth prior)" } else { "no depth prior for this frame (no depth network set: docs/MODELS.md)" }).weak());
            }
        }
    }
}

/// The flags of `frame`, if it has any, on one line.
fn flags_line(ui: &mut egui::Ui, d: &SceneData, frame: usize) {
    let flags: Vec<String> = d
        .flags
        .iter()
        .filter(|f| f.frame == frame)
        .map(|f| {
            format!(
                "{}{}",
                f.kind.label(),
                f.track.map(|t| format!(" (track {t})")).unwrap_or_default()
            )
        })
        .collect();
    if !flags.is_empty() {
        ui.colored_label(
            egui::Color32::from_rgb(240, 170, 80),
            format!("flags: {}", flags.join(", ")),
        );
    }
}

/// Frame `frame`'s depth prior, or its calibrated depth D_m = s·D + o.
fn read_depth_frame(
    d: &SceneData,
    frame: usize,
    calibrated: bool,
) -> Result<crate::core::DepthMap, String> {
    let prior_dir = crate::io::folders::prior_depth_dir(&d.root);
    if calibrated {
        let c = d
            .calibration
            .as_ref()
            .ok_or_else(|| "the depth is not calibrated".to_owned())?;
        crate::calibrate::calibrated_frame(&prior_dir, c, frame).map_err(|e| e.to_string())
    } else {
        let path = crate::io::folders::depth_frame_path(&prior_dir, frame);
        crate::io::images::read_depth(&path).map_err(|e| e.to_string())
    }
}

/// A depth map as a texture on the blue → red ramp between its 2nd and 98th percentile (returned
/// in metres); pixels without depth black.
fn depth_texture(
    ctx: &egui::Context,
    depth: &crate::core::DepthMap,
    frame: usize,
) -> (egui::TextureHandle, [f32; 2]) {
    let mut v: Vec<f32> = depth
        .data
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .collect();
    v.sort_by(f32::total_cmp);
    let lo = v.get(v.len() / 50).copied().unwrap_or(0.0);
    let hi = v
        .get(v.len() * 49 / 50)
        .copied()
        .unwrap_or(1.0)
        .max(lo + 1e-3);
    let px: Vec<egui::Color32> = depth
        .data
        .iter()
        .map(|&z| {
            if z.is_finite() {
                ramp(((z - lo) / (hi - lo)).clamp(0.0, 1.0))
            } else {
                egui::Color32::BLACK
            }
        })
        .collect();
    let img = egui::ColorImage {
        size: [depth.width as usize, depth.height as usize],
        source_size: egui::vec2(depth.width as f32, depth.height as f32),
        pixels: px,
    };
    let tex = ctx.load_texture(format!("depth-{frame}"), img, egui::TextureOptions::NEAREST);
    (tex, [lo, hi])
}

/// A blue → red ramp for depth maps.
fn ramp(t: f32) -> egui::Color32 {
    let r = (255.0 * (1.5 - (4.0 * t - 3.0).abs()).clamp(0.0, 1.0)) as u8;
    let g = (255.0 * (1.5 - (4.0 * t - 2.0).abs()).clamp(0.0, 1.0)) as u8;
    let b = (255.0 * (1.5 - (4.0 * t - 1.0).abs()).clamp(0.0, 1.0)) as u8;
    egui::Color32::from_rgb(r, g, b)
}

/// Each body's mesh (filled, translucent), every 40th vertex and its skeleton, projected through
/// the frame's camera.
fn draw_projected_bodies(
    painter: &egui::Painter,
    rect: egui::Rect,
    d: &SceneData,
    frame: usize,
    selected: Option<u32>,
    image_size: egui::Vec2,
) {
    let Some(model) = &d.model else { return };
    let k = d
        .intrinsics
        .scaled_to(image_size.x as u32, image_size.y as u32);
    let cam_from_world = if d.tracks_in_world {
        d.camera(frame).inverse()
    } else {
        crate::core::Se3::IDENTITY
    };
    let sx = rect.width() / image_size.x.max(1.0);
    let to_screen = |p: glam::DVec3| -> Option<egui::Pos2> {
        let px = k.project(cam_from_world.transform_point(p))?;
        // Pixel centres: (0, 0) is the centre of the top-left pixel.
        Some(rect.min + egui::vec2((px.x as f32 + 0.5) * sx, (px.y as f32 + 0.5) * sx))
    };
    for (id, p) in d.bodies_at(frame) {
        let [r, g, b] = track_rgb(id);
        let alpha = if selected.is_some_and(|s| s != id) {
            90
        } else {
            220
        };
        let c = egui::Color32::from_rgba_unmultiplied(r, g, b, alpha);
        let posed = model.forward(p, false);
        // The mesh filled, translucent: where it leaves the person's pixels, the body is off.
        let fill = egui::Color32::from_rgba_unmultiplied(r, g, b, alpha / 4);
        let screen: Vec<Option<egui::Pos2>> =
            posed.vertices.iter().map(|v| to_screen(*v)).collect();
        let mut mesh = egui::Mesh::default();
        for p in &screen {
            mesh.colored_vertex(p.unwrap_or(rect.min), fill);
        }
        for f in &model.faces {
            if f.iter()
                .all(|&i| screen.get(i as usize).is_some_and(Option::is_some))
            {
                mesh.add_triangle(f[0], f[1], f[2]);
            }
        }
        painter.add(egui::Shape::mesh(mesh));
        for v in posed.vertices.iter().step_by(40) {
            if let Some(s) = to_screen(*v) {
                painter.circle_filled(s, 0.8, c);
            }
        }
        for (j, &parent) in crate::body::model::SMPL_PARENTS.iter().enumerate() {
            if parent < 0 {
                continue;
            }
            if let (Some(a), Some(b)) = (
                posed.joints.get(j).and_then(|x| to_screen(*x)),
                posed
                    .joints
                    .get(parent as usize)
                    .and_then(|x| to_screen(*x)),
            ) {
                painter.line_segment(
                    [a, b],
                    egui::Stroke::new(
                        2.0,
                        egui::Color32::WHITE.gamma_multiply(alpha as f32 / 255.0),
                    ),
                );
            }
        }
    }
}

/// The people stage's MediaPipe landmarks of this frame (visible ones), as small squares.
fn draw_landmarks(
    painter: &egui::Painter,
    rect: egui::Rect,
    d: &SceneData,
    frame: usize,
    image_size: egui::Vec2,
) {
    let sx = rect.width() / image_size.x.max(1.0);
    for (id, frames) in &d.landmarks {
        let Some(lf) = frames.iter().find(|f| f.frame == frame) else {
            continue;
        };
        let [r, g, b] = track_rgb(*id);
        let stroke = egui::Stroke::new(1.0, egui::Color32::from_rgb(r, g, b));
        for (p, v) in lf.image.iter().zip(&lf.visibility) {
            if *v < 0.5 {
                continue;
            }
            let c = rect.min + egui::vec2((p.x as f32 + 0.5) * sx, (p.y as f32 + 0.5) * sx);
            painter.rect_stroke(
                egui::Rect::from_center_size(c, egui::vec2(4.0, 4.0)),
                0.0,
                stroke,
                egui::StrokeKind::Middle,
            );
        }
    }
}
