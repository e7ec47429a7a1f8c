//! A picture of a synthetic sequence for README and review: one frame with the instance masks
//! overlaid, beside a top view of the room (outline and furniture), the camera path with a few
//! viewing directions, and each person's path in their mask colour.

use glam::{DVec2, DVec3};

use super::scene::StaticScene;
use crate::core::{Grid, InstanceMask, RgbImage, Se3};

/// Distinct colours for person tracks (the app uses the same order).
pub const TRACK_COLOURS: [[u8; 3]; 8] = [
    [230, 60, 50],
    [50, 130, 230],
    [60, 190, 90],
    [240, 190, 40],
    [170, 80, 200],
    [40, 200, 200],
    [240, 120, 170],
    [140, 140, 140],
];

fn blend(dst: &mut [u8; 3], c: [u8; 3], a: f32) {
    for k in 0..3 {
        dst[k] = (dst[k] as f32 * (1.0 - a) + c[k] as f32 * a) as u8;
    }
}

/// The frame with each person's mask tinted in its track colour and outlined.
pub fn overlay_masks(rgb: &RgbImage, masks: &InstanceMask) -> RgbImage {
    let mut out = rgb.clone();
    let g = &masks.0;
    for y in 0..g.height {
        for x in 0..g.width {
            let v = *g.get(x, y).unwrap_or(&0);
            if v == 0 {
                continue;
            }
            let c = TRACK_COLOURS[(v as usize - 1) % TRACK_COLOURS.len()];
            let edge = [(1i32, 0i32), (-1, 0), (0, 1), (0, -1)]
                .iter()
                .any(|(dx, dy)| {
                    g.get((x as i32 + dx).max(0) as u32, (y as i32 + dy).max(0) as u32) != Some(&v)
                });
            let i = out.index(x, y);
            blend(&mut out.data[i], c, if edge { 1.0 } else { 0.45 });
        }
    }
    out
}

struct Canvas {
    img: RgbImage,
    origin: DVec2,
    px_per_m: f64,
}

impl Canvas {
    fn to_px(&self, p: DVec2) -> (f64, f64) {
        // Top view: x to the right, z downwards on the picture.
        (
            (p.x - self.origin.x) * self.px_per_m,
            (p.y - self.origin.y) * self.px_per_m,
        )
    }

    fn dot(&mut self, x: f64, y: f64, r: f64, c: [u8; 3]) {
        let ri = r.ceil() as i64;
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                if (dx * dx + dy * dy) as f64 <= r * r {
                    let (px, py) = (x.round() as i64 + dx, y.round() as i64 + dy);
                    if px >= 0
                        && py >= 0
                        && (px as u32) < self.img.width
                        && (py as u32) < self.img.height
                    {
                        self.img.set(px as u32, py as u32, c);
                    }
                }
            }
        }
    }

    fn line(&mut self, a: DVec2, b: DVec2, width: f64, c: [u8; 3]) {
        let (pa, pb) = (self.to_px(a), self.to_px(b));
        let steps = ((pb.0 - pa.0).abs().max((pb.1 - pa.1).abs()).ceil() as usize).max(1);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            self.dot(
                pa.0 + (pb.0 - pa.0) * t,
                pa.1 + (pb.1 - pa.1) * t,
                width / 2.0,
                c,
            );
        }
    }
}

/// Top view of the room, the camera path and the people's paths.
pub fn top_view(
    scene: &StaticScene,
    world_from_cam: &[Se3],
    people_paths: &[Vec<DVec3>],
    height_px: u32,
) -> RgbImage {
    let margin = 0.3;
    let extent = DVec2::new(scene.size.x + 2.0 * margin, scene.size.z + 2.0 * margin);
    let px_per_m = height_px as f64 / extent.y;
    let width_px = (extent.x * px_per_m).ceil() as u32;
    let mut c = Canvas {
        img: Grid::new(width_px, height_px, [250, 250, 248]),
        origin: DVec2::new(-scene.size.x / 2.0 - margin, -scene.size.z / 2.0 - margin),
        px_per_m,
    };
    let xz = |p: DVec3| DVec2::new(p.x, p.z);
    for o in &scene.obstacles {
        let (a, b) = (xz(o.min), xz(o.max));
        let steps = ((b.y - a.y) * px_per_m).ceil() as usize;
        for s in 0..=steps {
            let z = a.y + (b.y - a.y) * s as f64 / steps.max(1) as f64;
            c.line(DVec2::new(a.x, z), DVec2::new(b.x, z), 1.0, [205, 195, 180]);
        }
    }
    let (hx, hz) = (scene.size.x / 2.0, scene.size.z / 2.0);
    let corners = [
        DVec2::new(-hx, -hz),
        DVec2::new(hx, -hz),
        DVec2::new(hx, hz),
        DVec2::new(-hx, hz),
    ];
    for i in 0..4 {
        c.line(corners[i], corners[(i + 1) % 4], 3.0, [60, 60, 60]);
    }
    for (n, path) in people_paths.iter().enumerate() {
        let col = TRACK_COLOURS[n % TRACK_COLOURS.len()];
        for w in path.windows(2) {
            c.line(xz(w[0]), xz(w[1]), 3.0, col);
        }
        if let Some(last) = path.last() {
            let (x, y) = c.to_px(xz(*last));
            c.dot(x, y, 5.0, col);
        }
    }
    for w in world_from_cam.windows(2) {
        c.line(
            xz(w[0].translation),
            xz(w[1].translation),
            2.0,
            [20, 20, 20],
        );
    }
    let every = (world_from_cam.len() / 8).max(1);
    for p in world_from_cam.iter().step_by(every) {
        let fwd = p.transform_vector(DVec3::Z);
        let a = xz(p.translation);
        c.line(
            a,
            a + DVec2::new(fwd.x, fwd.z).normalize_or_zero() * 0.5,
            2.0,
            [110, 110, 110],
        );
        let (x, y) = c.to_px(a);
        c.dot(x, y, 3.0, [20, 20, 20]);
    }
    c.img
}

/// Side by side: `left` and `right`, top-aligned, on a white background.
pub fn side_by_side(left: &RgbImage, right: &RgbImage) -> RgbImage {
    let gap = 8;
    let (w, h) = (
        left.width + gap + right.width,
        left.height.max(right.height),
    );
    let mut out = Grid::new(w, h, [255, 255, 255]);
    for (img, x0) in [(left, 0), (right, left.width + gap)] {
        for y in 0..img.height {
            for x in 0..img.width {
                out.set(x0 + x, y, img.data[img.index(x, y)]);
            }
        }
    }
    out
}
