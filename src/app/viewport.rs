//! The 3D viewport: builds the renderer's geometry for the current frame — bodies posed by LBS
//! (Eq. 1's M(Φ, θ, β, Γ), per track in its colour, the selected one brighter, ground truth in
//! grey-green), the trajectory and frusta of G_t with the frame's image on the near plane, grid
//! and axes — renders into a texture egui shows, and turns mouse input into orbit/pan/dolly.

use eframe::egui;
use glam::{DVec3, Mat4, Vec3};

use super::data::SceneData;
use crate::export::{frustum_corners, track_colour};
use crate::render::{
    LineVertex, MeshVertex, OrbitCamera, PointColor, View, camera::view_through, grid_lines,
    pack_color, vertex_normals,
};

/// What the viewport shows; persisted with the project.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct ViewSettings {
    pub camera: OrbitCamera,
    pub point_size_px: f32,
    pub point_color: PointColor,
    /// Per-frame cloud (the frame's calibrated depth) instead of the fused one.
    pub frame_cloud: bool,
    pub show_cloud: bool,
    /// The cloud's points on people (the scene stage flags them; they smear along each walk).
    pub show_human_points: bool,
    pub show_bodies: bool,
    pub show_cameras: bool,
    pub show_gt: bool,
    pub show_grid: bool,
    /// Look through the reconstructed camera of the current frame.
    pub follow_camera: bool,
    /// Points drawn while the camera moves (all of them once it stops).
    pub moving_point_budget: u32,
}

impl Default for ViewSettings {
    fn default() -> Self {
        Self {
            camera: OrbitCamera::default(),
            point_size_px: 3.0,
            point_color: PointColor::Rgb,
            frame_cloud: false,
            show_cloud: true,
            show_human_points: false,
            show_bodies: true,
            show_cameras: true,
            show_gt: true,
            show_grid: true,
            follow_camera: false,
            moving_point_budget: 300_000,
        }
    }
}

pub const GT_COLOUR: [u8; 3] = [150, 200, 150];

fn srgb8(c: [f32; 3]) -> [u8; 3] {
    c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
}

pub fn track_rgb(id: u32) -> [u8; 3] {
    srgb8(track_colour(id))
}

/// Posed meshes of the bodies at `frame` (and the truth's when asked) as one vertex/index list.
pub fn body_meshes(
    data: &SceneData,
    frame: usize,
    selected: Option<u32>,
    with_gt: bool,
) -> (Vec<MeshVertex>, Vec<u32>) {
    let mut vertices = Vec::new();
    let mut indices = Vec::new();
    let Some(model) = &data.model else {
        return (vertices, indices);
    };
    let faces = &model.faces;
    let mut push = |positions: Vec<Vec3>, rgb: [u8; 3]| {
        let base = vertices.len() as u32;
        let normals = vertex_normals(&positions, faces);
        vertices.extend(positions.iter().zip(&normals).map(|(p, n)| MeshVertex {
            position: p.to_array(),
            normal: n.to_array(),
            color: pack_color(rgb, 255),
            _pad: 0,
        }));
        indices.extend(faces.iter().flat_map(|f| f.map(|i| base + i)));
    };
    for (id, p) in data.bodies_at(frame) {
        let posed = model.forward(p, model.has_pose_correctives());
        let mut rgb = track_rgb(id);
        if selected.is_some_and(|s| s != id) {
            rgb = rgb.map(|c| (f32::from(c) * 0.55) as u8);
        }
        // Camera-frame bodies (before SLAM) are shown in the still camera's world.
        let g = if data.tracks_in_world {
            crate::core::Se3::IDENTITY
        } else {
            data.camera(frame)
        };
        push(
            posed
                .vertices
                .iter()
                .map(|v| g.transform_point(*v).as_vec3())
                .collect(),
            rgb,
        );
    }
    if let (true, Some(gt)) = (with_gt, &data.gt) {
        for t in &gt.tracks {
            if let Some(p) = t.at(frame) {
                let posed = model.forward(p, model.has_pose_correctives());
                push(
                    posed
                        .vertices
                        .iter()
                        .map(|v| gt.to_recon.transform_point(*v).as_vec3())
                        .collect(),
                    GT_COLOUR,
                );
            }
        }
    }
    (vertices, indices)
}

/// Grid, axes, the trajectory, frusta (every `every`-th and the current one) and the truth's
/// trajectory. Returns the lines and the current frame's near-plane corners for its image.
pub fn lines(
    data: &SceneData,
    frame: usize,
    settings: &ViewSettings,
) -> (Vec<LineVertex>, Option<[Vec3; 4]>) {
    let mut v = Vec::new();
    if settings.show_grid {
        floor_grid_and_axes(&mut v, data);
    }
    let mut image_quad = None;
    if settings.show_cameras {
        if let Some(cams) = &data.cameras {
            trajectory(&mut v, cams, pack_color([240, 200, 60], 255));
        }
        let scale = (data.radius * 0.04).clamp(0.08, 0.5) as f64;
        let every = (data.frame_count / 12).max(1);
        let frusta: Vec<usize> = (0..data.frame_count)
            .step_by(every)
            .filter(|_| data.cameras.is_some())
            .chain(std::iter::once(frame))
            .collect();
        for f in frusta {
            let current = f == frame;
            let w = frustum(
                &mut v,
                data,
                f,
                if current { scale * 2.0 } else { scale },
                current,
            );
            if current {
                image_quad = Some(w);
            }
        }
        if let (true, Some(gt)) = (settings.show_gt, &data.gt) {
            trajectory(&mut v, &gt.cameras, pack_color(GT_COLOUR, 255));
        }
    }
    (v, image_quad)
}

/// A grid on the floor around the scene and the world axes at the origin (x red, y green, z blue).
fn floor_grid_and_axes(v: &mut Vec<LineVertex>, data: &SceneData) {
    let up = data.up;
    let floor_centre = data.centre - up * (data.centre.dot(up) - data.floor_height);
    let half = (data.radius * 1.5).clamp(2.0, 50.0).ceil();
    v.extend(grid_lines(
        floor_centre,
        up,
        half,
        if half > 10.0 { 1.0 } else { 0.5 },
        pack_color([90, 90, 100], 140),
    ));
    for (axis, c) in [
        (Vec3::X, [230, 60, 60]),
        (Vec3::Y, [60, 200, 60]),
        (Vec3::Z, [70, 110, 240]),
    ] {
        v.push(LineVertex {
            position: [0.0; 3],
            color: pack_color(c, 255),
        });
        v.push(LineVertex {
            position: (axis * 0.5).to_array(),
            color: pack_color(c, 255),
        });
    }
}

/// Frame `f`'s camera as a pyramid `depth` deep (white when `current`); returns the base's
/// corners in the world.
fn frustum(
    v: &mut Vec<LineVertex>,
    data: &SceneData,
    f: usize,
    depth: f64,
    current: bool,
) -> [Vec3; 4] {
    let g = data.camera(f);
    let o = g.translation.as_vec3();
    let w = frustum_corners(&data.intrinsics, depth).map(|c| g.transform_point(c).as_vec3());
    let rgb = if current {
        [255, 255, 255]
    } else {
        [200, 160, 60]
    };
    let color = pack_color(rgb, 255);
    for i in 0..4 {
        for p in [o, w[i], w[i], w[(i + 1) % 4]] {
            v.push(LineVertex {
                position: p.to_array(),
                color,
            });
        }
    }
    w
}

/// The camera centres as a polyline (line-list pairs).
fn trajectory(v: &mut Vec<LineVertex>, cameras: &[crate::core::Se3], color: u32) {
    for w in cameras.windows(2) {
        v.push(LineVertex {
            position: w[0].translation.as_vec3().to_array(),
            color,
        });
        v.push(LineVertex {
            position: w[1].translation.as_vec3().to_array(),
            color,
        });
    }
}

/// The renderer's view for these settings and a target of `size` pixels.
pub fn view(data: &SceneData, frame: usize, settings: &ViewSettings, size: [u32; 2]) -> View {
    let aspect = size[0] as f32 / size[1].max(1) as f32;
    let (view_from_world, clip_from_view) = if settings.follow_camera {
        let g = data.camera(frame);
        let m = Mat4::from_cols_array(&g.to_mat4().to_cols_array().map(|x| x as f32));
        let fov = data.intrinsics.fov_y() as f32;
        (
            view_through(m),
            crate::render::camera::perspective(fov, aspect, 0.02, 500.0),
        )
    } else {
        (
            settings.camera.view_from_world(),
            settings.camera.clip_from_view(aspect),
        )
    };
    let eye = view_from_world.inverse().transform_point3(Vec3::ZERO);
    let d = eye.distance(data.centre);
    View {
        view_from_world,
        clip_from_view,
        point_size_px: settings.point_size_px,
        point_color: settings.point_color,
        up: data.up,
        floor_height: data.floor_height,
        depth_ramp_m: [(d - data.radius).max(0.1), d + data.radius],
        height_ramp_m: 2.5,
        background: [0.11, 0.115, 0.13],
        point_budget: 0,
    }
}

/// A camera looking at the whole reconstruction from above and behind the first camera.
pub fn home_camera(data: &SceneData) -> OrbitCamera {
    let mut c = OrbitCamera {
        up: data.up.to_array(),
        ..OrbitCamera::default()
    };
    // Face the direction the first camera looks, from behind it.
    let forward = data.camera(0).transform_vector(DVec3::Z).as_vec3();
    let up = data.up;
    let flat = (forward - up * forward.dot(up)).normalize_or_zero();
    let reference = if up.dot(Vec3::Z).abs() < 0.9 {
        Vec3::Z
    } else {
        Vec3::X
    };
    let a = (reference - up * reference.dot(up)).normalize_or_zero();
    let b = up.cross(a);
    if flat != Vec3::ZERO {
        c.yaw = (-flat).dot(b).atan2((-flat).dot(a));
    }
    c.pitch = 0.5;
    c.focus(data.centre, data.radius);
    c
}

/// The viewport panel of the app: mouse navigation, the renderer's geometry kept in step with the
/// frame and the view settings, the rendered texture, and the `--screenshot` capture.
impl super::App {
    pub(super) fn viewport(&mut self, ui: &mut egui::Ui, frame: &eframe::Frame) {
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
            centred_note(ui, rect, msg, 16.0);
            return;
        }
        let moving = self.navigate(ui, &response, rect);
        if response.double_clicked() {
            self.focus_selection();
            return;
        }
        let ppp = ui.ctx().pixels_per_point();
        let size = [
            (rect.width() * ppp).round().max(1.0) as u32,
            (rect.height() * ppp).round().max(1.0) as u32,
        ];
        let (Some(rs), true) = (frame.wgpu_render_state(), self.renderer.is_some()) else {
            centred_note(ui, rect, "the 3D view needs the wgpu renderer", 14.0);
            return;
        };
        self.update_geometry();
        let Some(id) = self.render_texture(ui, rs, size, moving) else {
            return;
        };
        self.viewport_texture = Some((id, size));
        ui.painter().image(
            id,
            rect,
            egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0)),
            egui::Color32::WHITE,
        );
        let (Some(d), Some(renderer)) = (&self.data, &self.renderer) else {
            return;
        };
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

    /// Blender-like navigation: middle or left drag orbits, shift+drag or right drag pans, the
    /// wheel dollies. Returns whether the camera is moving (the point budget applies then).
    fn navigate(&mut self, ui: &egui::Ui, response: &egui::Response, rect: egui::Rect) -> bool {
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
        moving
    }

    /// Re-uploads what changed since the last frame: the cloud (shown or not, with or without the
    /// people's points, the whole scene or one frame's depth), the bodies, lines and the image.
    fn update_geometry(&mut self) {
        let (Some(d), Some(renderer)) = (&self.data, &mut self.renderer) else {
            return;
        };
        let key = super::GeometryKey {
            frame: self.frame,
            selected: self.selected_track,
            view: ViewSettings {
                camera: Default::default(),
                ..self.view.clone()
            },
        };
        if self.geometry_key.as_ref() == Some(&key) {
            return;
        }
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
            body_meshes(d, self.frame, self.selected_track, self.view.show_gt)
        } else {
            (Vec::new(), Vec::new())
        };
        renderer.set_meshes(&v, &i);
        let (line_vertices, quad) = lines(d, self.frame, &self.view);
        renderer.set_lines(&line_vertices);
        let img = self.inspector.frame_rgba(d, self.frame);
        renderer.set_image(match (quad, img) {
            (Some(q), Some((px, w, h))) => Some((px, [w, h], q)),
            _ => None,
        });
        self.geometry_key = Some(key);
    }

    /// The viewport's egui texture: rendered again when the geometry, the camera or the size
    /// changed, else the last one.
    fn render_texture(
        &mut self,
        ui: &egui::Ui,
        rs: &eframe::egui_wgpu::RenderState,
        size: [u32; 2],
        moving: bool,
    ) -> Option<egui::TextureId> {
        let (Some(d), Some(renderer)) = (&self.data, &mut self.renderer) else {
            return None;
        };
        let shown = self
            .geometry_key
            .clone()
            .map(|k| (k, self.view.camera, size, moving));
        let id = match self.viewport_texture {
            Some((id, _)) if shown.is_some() && self.last_render == shown => id,
            texture => {
                let mut v = view(d, self.frame, &self.view, size);
                if moving {
                    v.point_budget = self.view.moving_point_budget;
                    // The full cloud follows once the camera stops.
                    ui.ctx().request_repaint();
                }
                let target = renderer.render(size, &v);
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
        Some(id)
    }

    pub(super) fn take_screenshot(&mut self, ctx: &egui::Context) {
        let Some(path) = self.screenshot.clone() else {
            return;
        };
        match self.screenshot_state {
            // An error is shown too: a screenshot run must end, not wait for data that never comes.
            super::ScreenshotState::Waiting
                if (self.data.is_some() || self.error.is_some()) && !self.busy() =>
            {
                self.screenshot_state = super::ScreenshotState::Requested(0);
            }
            super::ScreenshotState::Requested(n) if n < 3 => {
                // A few frames for the textures and the layout to settle.
                self.screenshot_state = super::ScreenshotState::Requested(n + 1);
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
                    self.screenshot_state = super::ScreenshotState::Done;
                }
            }
            _ => {}
        }
        ctx.request_repaint();
    }
}

/// A line of text in the middle of the viewport (nothing to show, or no renderer).
fn centred_note(ui: &egui::Ui, rect: egui::Rect, text: &str, size: f32) {
    ui.painter().text(
        rect.center(),
        egui::Align2::CENTER_CENTER,
        text,
        egui::FontId::proportional(size),
        ui.visuals().weak_text_color(),
    );
}
