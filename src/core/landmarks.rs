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

impl LandmarkFrame {
    /// How many image pixels a metre of this body spans: the RMS spread of the landmarks seen
    /// (visibility ≥ `min_visibility`) in the image over that of their metric world positions
    /// across the image plane (x, y). A crouch or a jump changes the body's extent, not this;
    /// `None` with fewer than 4 such landmarks or no spread.
    pub fn pixels_per_metre(&self, min_visibility: f32) -> Option<f64> {
        let seen: Vec<(DVec2, DVec2)> = self
            .image
            .iter()
            .zip(&self.world)
            .zip(&self.visibility)
            .filter(|((p, w), v)| **v >= min_visibility && p.is_finite() && w.is_finite())
            .map(|((p, w), _)| (*p, w.truncate()))
            .collect();
        if seen.len() < 4 {
            return None;
        }
        let n = seen.len() as f64;
        let (pc, wc) = seen
            .iter()
            .fold((DVec2::ZERO, DVec2::ZERO), |(a, b), (p, w)| {
                (a + *p / n, b + *w / n)
            });
        let spread = |f: &dyn Fn(&(DVec2, DVec2)) -> f64| seen.iter().map(f).sum::<f64>();
        let image = spread(&|(p, _)| (*p - pc).length_squared());
        let world = spread(&|(_, w)| (*w - wc).length_squared());
        let r = (image / world).sqrt();
        (world > 1e-12 && r.is_finite()).then_some(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_crouching_body_spans_as_many_pixels_per_metre_as_a_standing_one() {
        // A body 3 m from a camera of focal 600 px: 200 px per metre, whatever its pose.
        let frame = |world: [DVec3; LANDMARKS]| LandmarkFrame {
            frame: 0,
            image: world.map(|w| DVec2::new(320.0, 240.0) + 200.0 * w.truncate()),
            visibility: [0.9; LANDMARKS],
            world,
            size_px: 0.0,
        };
        let standing: [DVec3; LANDMARKS] =
            std::array::from_fn(|k| DVec3::new(0.1 * (k % 3) as f64, -0.05 * k as f64, 0.0));
        let crouching = standing.map(|w| DVec3::new(w.x, 0.4 * w.y, 0.3));
        for w in [standing, crouching] {
            let r = frame(w).pixels_per_metre(0.5).unwrap_or(f64::NAN);
            assert!((r - 200.0).abs() < 1e-9, "{r}");
        }
        let mut hidden = frame(standing);
        hidden.visibility = [0.1; LANDMARKS];
        assert_eq!(hidden.pixels_per_metre(0.5), None);
    }
}
