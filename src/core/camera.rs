//! Pinhole intrinsics in the OpenCV convention (x right, y down, z forward; pixel (u, v) = (0, 0)
//! is the centre of the top-left pixel). The default focal length
//! is (W + H) / 2 with the principal point at the image centre, the assumption the paper (and
//! 4DHumans) make for in-the-wild video with unknown intrinsics. Π and Π⁻¹ of the paper's SLAM
//! equations are `project` and `unproject`.

use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

/// The floor in one frame's camera, as the camera-frame bodies give it (`humans::ground`): floor
/// points x have `up_in_cam · x = height_m`, negative with the camera above the floor. The SLAM
/// seeds and gauges on it and the calibration's E_floor holds the prior's floor to it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraFloor {
    pub up_in_cam: DVec3,
    pub height_m: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// The paper's default camera for an image of `width` × `height`: f = (W + H) / 2.
    pub fn default_for(width: u32, height: u32) -> Self {
        let f = (width as f64 + height as f64) / 2.0;
        Self {
            width,
            height,
            fx: f,
            fy: f,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
        }
    }

    /// Π: camera-frame point to pixel. `None` behind (or on) the image plane.
    pub fn project(&self, point_in_cam: DVec3) -> Option<DVec2> {
        if point_in_cam.z <= 1e-9 {
            return None;
        }
        Some(DVec2::new(
            self.fx * point_in_cam.x / point_in_cam.z + self.cx,
            self.fy * point_in_cam.y / point_in_cam.z + self.cy,
        ))
    }

    /// Π⁻¹: pixel and depth (z, metres) to a camera-frame point.
    pub fn unproject(&self, pixel: DVec2, depth_m: f64) -> DVec3 {
        DVec3::new(
            (pixel.x - self.cx) / self.fx * depth_m,
            (pixel.y - self.cy) / self.fy * depth_m,
            depth_m,
        )
    }

    /// Intrinsics of the same camera at another resolution (both axes scaled independently).
    pub fn scaled_to(&self, width: u32, height: u32) -> Self {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Self {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: self.cx * sx,
            cy: self.cy * sy,
        }
    }

    /// Vertical field of view in radians (glTF and USD cameras want it).
    pub fn fov_y(&self) -> f64 {
        2.0 * (self.height as f64 / (2.0 * self.fy)).atan()
    }

    /// The centre of the image in pixel coordinates: ((W − 1)/2, (H − 1)/2), since (0, 0) is the
    /// centre of the top-left pixel. The default (cx, cy) = (W/2, H/2) is half a pixel off it.
    pub fn image_centre(&self) -> (f64, f64) {
        (
            (self.width as f64 - 1.0) / 2.0,
            (self.height as f64 - 1.0) / 2.0,
        )
    }

    /// Checks the values a file could get wrong; returns what is wrong.
    pub fn validate(&self) -> Result<(), String> {
        if self.width == 0 || self.height == 0 {
            return Err(format!(
                "image size {}x{} is empty",
                self.width, self.height
            ));
        }
        for (name, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !v.is_finite() || v <= 0.0 {
                return Err(format!("{name} = {v} must be a positive finite number"));
            }
        }
        for (name, v) in [("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() {
                return Err(format!("{name} = {v} must be finite"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_focal_is_the_papers() {
        let k = Intrinsics::default_for(512, 384);
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (448.0, 448.0, 256.0, 192.0));
    }

    #[test]
    fn project_inverts_unproject() {
        let k = Intrinsics {
            width: 640,
            height: 480,
            fx: 500.0,
            fy: 510.0,
            cx: 321.5,
            cy: 239.0,
        };
        let p = k.unproject(DVec2::new(100.25, 400.5), 3.7);
        let back = k.project(p).unwrap();
        assert!((back - DVec2::new(100.25, 400.5)).length() < 1e-12);
        assert!((p.z - 3.7).abs() < 1e-15);
        assert!(k.project(DVec3::new(0.0, 0.0, -1.0)).is_none());
        let half = k.scaled_to(320, 240);
        assert!((half.fx - 250.0).abs() < 1e-12 && (half.cy - 119.5).abs() < 1e-12);
        assert!(Intrinsics { fx: -1.0, ..k }.validate().is_err());
    }
}
