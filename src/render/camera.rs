//! The viewport's camera: an orbit camera about a target (Blender-like: orbit, pan, dolly, focus)
//! in a world whose up is given (a SLAM world is frame 0's OpenCV camera, so up is −y there), and
//! the view through a reconstructed camera G_t (OpenCV axes turned to the renderer's −z forward).

use glam::{Mat4, Vec3};

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OrbitCamera {
    pub target: [f32; 3],
    pub distance: f32,
    /// Angles about up and above the horizon, radians.
    pub yaw: f32,
    pub pitch: f32,
    pub up: [f32; 3],
    pub fov_y: f32,
}

impl Default for OrbitCamera {
    fn default() -> Self {
        Self {
            target: [0.0; 3],
            distance: 6.0,
            yaw: 0.6,
            pitch: 0.45,
            up: [0.0, 1.0, 0.0],
            fov_y: 50f32.to_radians(),
        }
    }
}

impl OrbitCamera {
    /// Two horizontal axes and up: a right-handed basis of the world.
    fn basis(&self) -> (Vec3, Vec3, Vec3) {
        let up = Vec3::from(self.up).normalize_or(Vec3::Y);
        // A fixed horizontal reference so yaw 0 means the same direction every time.
        let reference = if up.dot(Vec3::Z).abs() < 0.9 {
            Vec3::Z
        } else {
            Vec3::X
        };
        let a = (reference - up * reference.dot(up)).normalize();
        let b = up.cross(a);
        (a, b, up)
    }

    pub fn eye(&self) -> Vec3 {
        let (a, b, up) = self.basis();
        let dir = a * (self.pitch.cos() * self.yaw.cos())
            + b * (self.pitch.cos() * self.yaw.sin())
            + up * self.pitch.sin();
        Vec3::from(self.target) + dir * self.distance
    }

    pub fn view_from_world(&self) -> Mat4 {
        glam::camera::rh::view::look_at_mat4(
            self.eye(),
            Vec3::from(self.target),
            Vec3::from(self.up).normalize_or(Vec3::Y),
        )
    }

    pub fn clip_from_view(&self, aspect: f32) -> Mat4 {
        // Near and far follow the distance, so close-ups and whole rooms both keep depth precision.
        let near = (self.distance * 0.01).clamp(0.005, 1.0);
        perspective(self.fov_y, aspect, near, near * 10_000.0)
    }

    /// Mouse drag in pixels: turns about the target.
    pub fn orbit(&mut self, dx: f32, dy: f32) {
        self.yaw -= dx * 0.008;
        self.pitch = (self.pitch + dy * 0.008).clamp(-1.55, 1.55);
    }

    /// Mouse drag in pixels of a viewport `height_px` tall: moves the target in the view plane so
    /// the point under the cursor follows it.
    pub fn pan(&mut self, dx: f32, dy: f32, height_px: f32) {
        let view = self.view_from_world().inverse();
        let right = view.x_axis.truncate();
        let up = view.y_axis.truncate();
        let per_px = 2.0 * self.distance * (self.fov_y * 0.5).tan() / height_px.max(1.0);
        let t = Vec3::from(self.target) - right * dx * per_px + up * dy * per_px;
        self.target = t.to_array();
    }

    /// Scroll: positive moves closer.
    pub fn dolly(&mut self, amount: f32) {
        self.distance = (self.distance * (-amount * 0.0015).exp()).clamp(0.05, 5_000.0);
    }

    /// Looks at `centre` from the same direction, at a distance that fits `radius`.
    pub fn focus(&mut self, centre: Vec3, radius: f32) {
        self.target = centre.to_array();
        self.distance = (radius.max(0.1) / (self.fov_y * 0.5).tan() * 1.2).clamp(0.2, 5_000.0);
    }
}

/// A right-handed perspective projection to wgpu's clip space (z in [0, 1], y up).
pub fn perspective(fov_y: f32, aspect: f32, near: f32, far: f32) -> Mat4 {
    glam::camera::rh::proj::directx::perspective(fov_y, aspect.max(1e-3), near, far)
}

/// The view through a reconstructed camera: world_from_cam (OpenCV) → the renderer's view
/// matrix (x right, y up, −z forward).
pub fn view_through(world_from_cam: Mat4) -> Mat4 {
    Mat4::from_scale(Vec3::new(1.0, -1.0, -1.0)) * world_from_cam.inverse()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orbit_keeps_the_distance_and_looks_at_the_target() {
        let mut c = OrbitCamera {
            target: [1.0, 2.0, 3.0],
            up: [0.0, -1.0, 0.0],
            ..Default::default()
        };
        c.orbit(120.0, -40.0);
        let eye = c.eye();
        assert!((eye.distance(Vec3::from(c.target)) - c.distance).abs() < 1e-4);
        let target_in_view = c.view_from_world().transform_point3(Vec3::from(c.target));
        assert!(target_in_view.x.abs() < 1e-4 && target_in_view.y.abs() < 1e-4);
        assert!((target_in_view.z + c.distance).abs() < 1e-3);
        // Pitch up with −y up: the eye is at smaller y than the target.
        c.pitch = 0.5;
        assert!(c.eye().y < c.target[1]);
    }

    #[test]
    fn view_through_a_camera_sees_its_optical_axis_ahead() {
        let world_from_cam = Mat4::from_translation(Vec3::new(0.5, 0.0, -2.0));
        let v = view_through(world_from_cam);
        // A point 3 m along the camera's +z (OpenCV forward) is 3 m along the view's −z.
        let p = v.transform_point3(Vec3::new(0.5, 0.0, 1.0));
        assert!((p - Vec3::new(0.0, 0.0, -3.0)).length() < 1e-5);
        // OpenCV +y (down) is the view's −y.
        let q = v.transform_point3(Vec3::new(0.5, 1.0, 1.0));
        assert!((q.y + 1.0).abs() < 1e-5);
    }
}
