//! A person's 2D and 3D landmarks in one frame, in MediaPipe's 33-point layout (the `people`
//! stage writes them, the `bodies` stage fits the body model to them).

use glam::{DVec2, DVec3};

/// MediaPipe's 33 pose landmarks.
pub const LANDMARKS: usize = 33;

/// One person's landmarks in one frame, as the landmark model gives them.
#[derive(Clone, Debug, PartialEq)]
pub struct LandmarkFrame {
    pub frame: usize,
    /// Image pixels of the working resolution, (0, 0) the centre of the top-left pixel (OpenCV).
    pub image: [DVec2; LANDMARKS],
    pub visibility: [f32; LANDMARKS],
    /// Metres, hip-centred, camera-aligned axes (x right, y down, z away from the camera).
    pub world: [DVec3; LANDMARKS],
    /// The person's size in the image (the ROI's side), pixels: the 2D term's scale.
    pub size_px: f64,
}
