//! Row-major 2D grids and the image types built on them: RGB frames, depth maps (metres, z along
//! the optical axis, NaN = no value), binary masks and instance-id masks. The paper's M_nt is an
//! `InstanceMask` selecting one id; the union M_t = ∪_n M_nt is `InstanceMask::union`.

/// A row-major `width` × `height` grid of values.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid<T> {
    pub width: u32,
    pub height: u32,
    pub data: Vec<T>,
}

impl<T: Clone> Grid<T> {
    pub fn new(width: u32, height: u32, fill: T) -> Self {
        Self {
            width,
            height,
            data: vec![fill; width as usize * height as usize],
        }
    }

    /// Wraps existing data; `None` when the length does not match the size.
    pub fn from_vec(width: u32, height: u32, data: Vec<T>) -> Option<Self> {
        (data.len() == width as usize * height as usize).then_some(Self {
            width,
            height,
            data,
        })
    }

    #[inline]
    pub fn index(&self, x: u32, y: u32) -> usize {
        y as usize * self.width as usize + x as usize
    }

    #[inline]
    pub fn get(&self, x: u32, y: u32) -> Option<&T> {
        (x < self.width && y < self.height).then(|| &self.data[self.index(x, y)])
    }

    #[inline]
    pub fn set(&mut self, x: u32, y: u32, value: T) {
        if x < self.width && y < self.height {
            let i = self.index(x, y);
            self.data[i] = value;
        }
    }

    pub fn same_size<U>(&self, other: &Grid<U>) -> bool {
        self.width == other.width && self.height == other.height
    }

    /// Nearest-neighbour resampling (for depth and ids: no mixing across edges).
    pub fn resize_nearest(&self, w: u32, h: u32) -> Self {
        if (self.width, self.height) == (w, h) || self.data.is_empty() {
            return self.clone();
        }
        let mut data = Vec::with_capacity(w as usize * h as usize);
        for y in 0..h {
            let sy =
                (((y as f64 + 0.5) * self.height as f64 / h as f64) as u32).min(self.height - 1);
            for x in 0..w {
                let sx =
                    (((x as f64 + 0.5) * self.width as f64 / w as f64) as u32).min(self.width - 1);
                data.push(self.data[self.index(sx, sy)].clone());
            }
        }
        Grid {
            width: w,
            height: h,
            data,
        }
    }

    pub fn map<U>(&self, f: impl Fn(&T) -> U) -> Grid<U> {
        Grid {
            width: self.width,
            height: self.height,
            data: self.data.iter().map(f).collect(),
        }
    }
}

/// Metric depth in metres along the optical axis; NaN where nothing was measured.
pub type DepthMap = Grid<f32>;

impl Grid<f32> {
    /// Bilinear resampling with pixel centres aligned and edges clamped (for a network's smooth
    /// output; unlike `image`'s resize it keeps values outside 0–1).
    pub fn resize_bilinear(&self, w: u32, h: u32) -> Self {
        if (self.width, self.height) == (w, h) || self.data.is_empty() {
            return self.clone();
        }
        let coord = |d: u32, n: u32, m: u32| {
            let s = ((d as f64 + 0.5) * n as f64 / m as f64 - 0.5).clamp(0.0, (n - 1) as f64);
            let i = (s.floor() as u32).min(n - 1);
            (i, (i + 1).min(n - 1), (s - i as f64) as f32)
        };
        let mut data = Vec::with_capacity(w as usize * h as usize);
        for y in 0..h {
            let (y0, y1, fy) = coord(y, self.height, h);
            for x in 0..w {
                let (x0, x1, fx) = coord(x, self.width, w);
                let at = |xx: u32, yy: u32| self.data[self.index(xx, yy)];
                let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
                let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
                data.push(top * (1.0 - fy) + bottom * fy);
            }
        }
        Grid {
            width: w,
            height: h,
            data,
        }
    }
}
/// A binary mask.
pub type Mask = Grid<bool>;
/// An RGB8 image.
pub type RgbImage = Grid<[u8; 3]>;

/// Per-pixel instance ids: 0 is background, `k > 0` is person track `k − 1`.
#[derive(Clone, Debug, PartialEq)]
pub struct InstanceMask(pub Grid<u16>);

impl InstanceMask {
    pub fn empty(width: u32, height: u32) -> Self {
        Self(Grid::new(width, height, 0))
    }

    /// M_nt: the pixels of one track.
    pub fn of_track(&self, track: u32) -> Mask {
        let id = track as u16 + 1;
        self.0.map(|&v| v == id)
    }

    /// M_t = ∪_n M_nt: every person pixel.
    pub fn union(&self) -> Mask {
        self.0.map(|&v| v != 0)
    }

    /// Track ids present in the mask, ascending.
    pub fn tracks(&self) -> Vec<u32> {
        let mut seen = std::collections::BTreeSet::new();
        for &v in &self.0.data {
            if v != 0 {
                seen.insert(v as u32 - 1);
            }
        }
        seen.into_iter().collect()
    }
}

/// Intersection over union of two masks of the same size (1 when both are empty).
pub fn mask_iou(a: &Mask, b: &Mask) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (&x, &y) in a.data.iter().zip(&b.data) {
        inter += (x && y) as usize;
        union += (x || y) as usize;
    }
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn instance_masks_split_and_union() {
        let mut m = InstanceMask::empty(4, 3);
        m.0.set(1, 1, 1);
        m.0.set(2, 1, 3);
        m.0.set(3, 2, 3);
        assert_eq!(m.tracks(), vec![0, 2]);
        assert_eq!(m.of_track(2).data.iter().filter(|v| **v).count(), 2);
        assert_eq!(m.union().data.iter().filter(|v| **v).count(), 3);
        assert!((mask_iou(&m.of_track(2), &m.union()) - 2.0 / 3.0).abs() < 1e-12);
        assert!(Grid::<u8>::from_vec(2, 2, vec![0; 3]).is_none());
        assert_eq!(m.0.get(4, 0), None);
    }
}
