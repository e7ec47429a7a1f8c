//! Grey-level image pyramids for the correspondence search: luminance in [0, 1], each level
//! blurred (binomial 1-2-1) and halved, with bilinear sampling and central-difference gradients.
//! Level 0 is the working resolution.

use crate::core::RgbImage;

/// One level: a row-major grey image.
#[derive(Clone, Debug)]
pub struct Level {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Level {
    fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Bilinear value at (x, y) in this level's pixels; `None` outside the image (with a margin
    /// of one pixel so that gradients stay inside).
    #[inline]
    pub fn sample(&self, x: f64, y: f64) -> Option<f32> {
        if !(x >= 0.0 && y >= 0.0 && x <= (self.width - 1) as f64 && y <= (self.height - 1) as f64)
        {
            return None;
        }
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let top = self.at(x0, y0) * (1.0 - fx) + self.at(x1, y0) * fx;
        let bottom = self.at(x0, y1) * (1.0 - fx) + self.at(x1, y1) * fx;
        Some(top * (1.0 - fy) + bottom * fy)
    }

    /// Value and gradient (∂/∂x, ∂/∂y) at (x, y), the gradient by central differences.
    #[inline]
    pub fn sample_grad(&self, x: f64, y: f64) -> Option<(f32, f32, f32)> {
        let v = self.sample(x, y)?;
        let gx = (self.sample(x + 1.0, y)? - self.sample(x - 1.0, y)?) * 0.5;
        let gy = (self.sample(x, y + 1.0)? - self.sample(x, y - 1.0)?) * 0.5;
        Some((v, gx, gy))
    }

    /// The (2r + 1)² patch centred at (x, y), bilinear with the weights shared by the whole patch,
    /// row-major into `out`; `false` when any of it falls outside the image.
    #[inline]
    pub fn patch(&self, x: f64, y: f64, r: i32, out: &mut Vec<f32>) -> bool {
        out.clear();
        let (x0f, y0f) = (x - r as f64, y - r as f64);
        let n = 2 * r as usize + 1;
        if !(x0f >= 0.0 && y0f >= 0.0) {
            return false;
        }
        let (bx, by) = (x0f as usize, y0f as usize);
        if bx + n >= self.width || by + n >= self.height {
            return false;
        }
        let (fx, fy) = ((x0f - bx as f64) as f32, (y0f - by as f64) as f32);
        let (w00, w10, w01, w11) = (
            (1.0 - fx) * (1.0 - fy),
            fx * (1.0 - fy),
            (1.0 - fx) * fy,
            fx * fy,
        );
        for row in 0..n {
            let a = &self.data[(by + row) * self.width + bx..(by + row) * self.width + bx + n + 1];
            let b = &self.data
                [(by + row + 1) * self.width + bx..(by + row + 1) * self.width + bx + n + 1];
            for c in 0..n {
                out.push(w00 * a[c] + w10 * a[c + 1] + w01 * b[c] + w11 * b[c + 1]);
            }
        }
        true
    }

    fn down(&self) -> Level {
        // Separable 1-2-1 blur, then every other pixel.
        let (w, h) = (self.width, self.height);
        let mut tmp = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let l = self.at(x.saturating_sub(1), y);
                let r = self.at((x + 1).min(w - 1), y);
                tmp[y * w + x] = 0.25 * l + 0.5 * self.at(x, y) + 0.25 * r;
            }
        }
        let (nw, nh) = (w.div_ceil(2), h.div_ceil(2));
        let mut data = Vec::with_capacity(nw * nh);
        for y in 0..nh {
            let (ya, yb, yc) = ((2 * y).saturating_sub(1), 2 * y, (2 * y + 1).min(h - 1));
            for x in 0..nw {
                let xx = 2 * x;
                data.push(
                    0.25 * tmp[ya * w + xx] + 0.5 * tmp[yb * w + xx] + 0.25 * tmp[yc * w + xx],
                );
            }
        }
        Level {
            width: nw,
            height: nh,
            data,
        }
    }
}

/// Levels 0 (full) to `levels − 1` (coarsest).
#[derive(Clone, Debug)]
pub struct Pyramid {
    pub levels: Vec<Level>,
}

impl Pyramid {
    pub fn new(rgb: &RgbImage, levels: usize) -> Self {
        let data = rgb
            .data
            .iter()
            .map(|p| (0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32) / 255.0)
            .collect();
        let mut out = vec![Level {
            width: rgb.width as usize,
            height: rgb.height as usize,
            data,
        }];
        while out.len() < levels.max(1) {
            let Some(last) = out.last() else { break };
            if last.width < 16 || last.height < 16 {
                break;
            }
            let next = last.down();
            out.push(next);
        }
        Self { levels: out }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::Grid;

    #[test]
    fn sampling_and_gradients_of_a_ramp() {
        let mut img = Grid::new(32, 24, [0u8; 3]);
        for y in 0..24 {
            for x in 0..32 {
                let v = (x * 4 + y * 2) as u8;
                img.set(x, y, [v, v, v]);
            }
        }
        let p = Pyramid::new(&img, 3);
        assert_eq!(
            p.levels.len(),
            2,
            "a 16x12 level is the last one above the minimum size"
        );
        let (v, gx, gy) = p.levels[0].sample_grad(10.5, 7.25).unwrap();
        assert!((v - (42.0 + 14.5) / 255.0).abs() < 1e-4, "{v}");
        assert!((gx - 4.0 / 255.0).abs() < 1e-4 && (gy - 2.0 / 255.0).abs() < 1e-4);
        assert!(
            p.levels[0].sample(-0.1, 3.0).is_none() && p.levels[0].sample(31.0, 23.0).is_some()
        );
        // The half-size level keeps the ramp: twice the slope per (coarser) pixel.
        let (_, gx1, _) = p.levels[1].sample_grad(6.0, 5.0).unwrap();
        assert!((gx1 - 8.0 / 255.0).abs() < 1e-3, "{gx1}");
    }
}
