//! Correspondence targets p*_ij with confidences w_ij for the dense bundle adjustment (the paper's
//! corrected correspondence field, eq. E_Σ). The default source is classical: pyramidal
//! inverse-compositional Lucas–Kanade on a patch around each grid pixel, seeded with the flow the
//! current poses and depths induce (as DROID-SLAM seeds its update operator), with confidence from
//! forward–backward consistency and zero-mean normalised cross-correlation. A learned flow network
//! can stand behind the same trait.

use glam::DVec2;
use rayon::prelude::*;

use super::pyramid::{Level, Pyramid};

/// A match of one source point: its target in the other frame and a confidence in [0, 1].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Match {
    pub target: DVec2,
    pub confidence: f32,
}

impl Match {
    pub const NONE: Match = Match {
        target: DVec2::ZERO,
        confidence: 0.0,
    };
}

/// A source of correspondences between two frames.
pub trait Correspondence: Send + Sync {
    /// For each `points[k]` of `src` (level-0 pixels), its match in `dst` searched from
    /// `guesses[k]`; points without a guess are not searched (no match).
    fn track(
        &self,
        src: &Pyramid,
        dst: &Pyramid,
        points: &[DVec2],
        guesses: &[Option<DVec2>],
    ) -> Vec<Match>;
}

/// Pyramidal inverse-compositional Lucas–Kanade with forward–backward checking.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LucasKanade {
    /// Patch half-size in pixels (the patch is (2r + 1)²).
    pub radius: i32,
    /// Pyramid levels used, coarsest first.
    pub levels: usize,
    pub iterations: usize,
    /// Forward–backward disagreement (level-0 pixels) at which confidence falls to e^-1.
    pub fb_scale_px: f64,
    /// ZNCC below this gives confidence 0.
    pub min_zncc: f64,
}

impl Default for LucasKanade {
    fn default() -> Self {
        Self {
            radius: 3,
            levels: 3,
            iterations: 8,
            fb_scale_px: 0.75,
            min_zncc: 0.6,
        }
    }
}

impl LucasKanade {
    /// Tracks `p` from `src` into `dst` starting at `guess` (both level-0 pixels).
    fn track_one(
        &self,
        src: &Pyramid,
        dst: &Pyramid,
        p: DVec2,
        guess: DVec2,
        buf: &mut Buffers,
    ) -> Option<DVec2> {
        let top = self.levels.min(src.levels.len()).min(dst.levels.len());
        let mut q = guess;
        for l in (0..top).rev() {
            let s = 0.5f64.powi(l as i32);
            let qq = self.refine(&src.levels[l], &dst.levels[l], p * s, q * s, buf)?;
            q = qq / s;
        }
        Some(q)
    }

    /// Inverse-compositional LK at one level, with the patch's mean removed (brightness offset).
    /// The template and its gradients come from a patch one pixel wider (central differences).
    fn refine(
        &self,
        src: &Level,
        dst: &Level,
        p: DVec2,
        mut q: DVec2,
        buf: &mut Buffers,
    ) -> Option<DVec2> {
        let r = self.radius;
        let n = (2 * r + 1) as usize;
        let wide = n + 2;
        if !src.patch(p.x, p.y, r + 1, &mut buf.wide) {
            return None;
        }
        buf.tmpl.clear();
        buf.grads.clear();
        for row in 1..=n {
            for c in 1..=n {
                let at = |y: usize, x: usize| buf.wide[y * wide + x] as f64;
                buf.tmpl.push(at(row, c));
                buf.grads.push((
                    0.5 * (at(row, c + 1) - at(row, c - 1)),
                    0.5 * (at(row + 1, c) - at(row - 1, c)),
                ));
            }
        }
        let m = (n * n) as f64;
        let mean_t = buf.tmpl.iter().sum::<f64>() / m;
        let (mgx, mgy) = buf
            .grads
            .iter()
            .fold((0.0, 0.0), |(a, b), g| (a + g.0 / m, b + g.1 / m));
        let (mut a, mut b, mut c) = (0.0, 0.0, 0.0);
        // The gradients of a zero-mean patch are the gradients minus their mean.
        for g in buf.grads.iter_mut() {
            g.0 -= mgx;
            g.1 -= mgy;
            a += g.0 * g.0;
            b += g.0 * g.1;
            c += g.1 * g.1;
        }
        let det = a * c - b * b;
        if det < 1e-10 {
            return None; // textureless or a pure edge: no 2D match
        }
        for _ in 0..self.iterations {
            if !dst.patch(q.x, q.y, r, &mut buf.vals) {
                return None;
            }
            let mean_i = buf.vals.iter().map(|v| *v as f64).sum::<f64>() / m;
            let (mut ex, mut ey) = (0.0, 0.0);
            for ((v, t), g) in buf.vals.iter().zip(&buf.tmpl).zip(&buf.grads) {
                let e = (*v as f64 - mean_i) - (t - mean_t);
                ex += g.0 * e;
                ey += g.1 * e;
            }
            let dx = (c * ex - b * ey) / det;
            let dy = (a * ey - b * ex) / det;
            q -= DVec2::new(dx, dy);
            if dx * dx + dy * dy < 1e-4 {
                break;
            }
        }
        Some(q)
    }

    /// Confidence of a match p → q with forward–backward disagreement `fb` (level-0 pixels):
    /// ZNCC of the patches mapped from [min_zncc, 1] to [0, 1], times exp(−(fb / fb_scale)²).
    /// `None` where a patch leaves the image or is flat.
    pub fn confidence(&self, src: &Level, dst: &Level, p: DVec2, q: DVec2, fb: f64) -> Option<f32> {
        self.score(src, dst, p, q, fb, &mut Buffers::default())
    }

    fn score(
        &self,
        src: &Level,
        dst: &Level,
        p: DVec2,
        q: DVec2,
        fb: f64,
        buf: &mut Buffers,
    ) -> Option<f32> {
        let z = self.zncc(src, dst, p, q, buf)?;
        let photometric = ((z - self.min_zncc) / (1.0 - self.min_zncc)).clamp(0.0, 1.0);
        let consistency = (-(fb / self.fb_scale_px).powi(2)).exp();
        Some((photometric * consistency) as f32)
    }

    /// Zero-mean normalised cross-correlation of the level-0 patches at p and q.
    fn zncc(&self, src: &Level, dst: &Level, p: DVec2, q: DVec2, buf: &mut Buffers) -> Option<f64> {
        if !src.patch(p.x, p.y, self.radius, &mut buf.wide)
            || !dst.patch(q.x, q.y, self.radius, &mut buf.vals)
        {
            return None;
        }
        let n = buf.wide.len() as f64;
        let ma = buf.wide.iter().map(|v| *v as f64).sum::<f64>() / n;
        let mb = buf.vals.iter().map(|v| *v as f64).sum::<f64>() / n;
        let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
        for (x, y) in buf.wide.iter().zip(&buf.vals) {
            let (x, y) = (*x as f64 - ma, *y as f64 - mb);
            sab += x * y;
            saa += x * x;
            sbb += y * y;
        }
        (saa > 1e-12 && sbb > 1e-12).then(|| sab / (saa * sbb).sqrt())
    }
}

/// Scratch space reused across the points of one thread.
#[derive(Default)]
struct Buffers {
    wide: Vec<f32>,
    vals: Vec<f32>,
    tmpl: Vec<f64>,
    grads: Vec<(f64, f64)>,
}

impl Correspondence for LucasKanade {
    fn track(
        &self,
        src: &Pyramid,
        dst: &Pyramid,
        points: &[DVec2],
        guesses: &[Option<DVec2>],
    ) -> Vec<Match> {
        points
            .par_iter()
            .zip(guesses)
            .map_init(Buffers::default, |buf, (&p, &g)| {
                let Some(g) = g else { return Match::NONE };
                let Some(q) = self.track_one(src, dst, p, g, buf) else {
                    return Match::NONE;
                };
                let Some(back) = self.track_one(dst, src, q, p, buf) else {
                    return Match::NONE;
                };
                let fb = (back - p).length();
                match self.score(&src.levels[0], &dst.levels[0], p, q, fb, buf) {
                    Some(confidence) => Match {
                        target: q,
                        confidence,
                    },
                    None => Match::NONE,
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::Grid;

    /// A smooth random texture shifted by (sx, sy) pixels.
    fn texture(w: u32, h: u32, sx: f64, sy: f64) -> crate::core::RgbImage {
        let mut img = Grid::new(w, h, [0u8; 3]);
        for y in 0..h {
            for x in 0..w {
                let (u, v) = (x as f64 - sx, y as f64 - sy);
                let f = 0.5
                    + 0.2 * (u * 0.31).sin() * (v * 0.17).cos()
                    + 0.15 * ((u + 2.0 * v) * 0.11).sin()
                    + 0.1 * (u * 0.05 - v * 0.23).cos();
                let g = (f.clamp(0.0, 1.0) * 255.0) as u8;
                img.set(x, y, [g, g, g]);
            }
        }
        img
    }

    #[test]
    fn recovers_a_known_shift_from_a_poor_guess_and_flags_a_wrong_match() {
        let a = Pyramid::new(&texture(160, 120, 0.0, 0.0), 3);
        let b = Pyramid::new(&texture(160, 120, 6.3, -4.6), 3);
        let lk = LucasKanade::default();
        let points: Vec<DVec2> = (0..5)
            .flat_map(|i| {
                (0..4).map(move |j| DVec2::new(40.0 + 20.0 * i as f64, 30.0 + 20.0 * j as f64))
            })
            .collect();
        let guesses: Vec<Option<DVec2>> = points
            .iter()
            .map(|p| Some(*p + DVec2::new(3.0, -1.0)))
            .collect();
        let m = lk.track(&a, &b, &points, &guesses);
        let mut sum = 0.0;
        for (p, m) in points.iter().zip(&m) {
            let err = (m.target - (*p + DVec2::new(6.3, -4.6))).length();
            // 8-bit quantisation of a low-contrast texture limits single points.
            assert!(err < 0.15, "error {err} px at {p}");
            assert!(m.confidence > 0.8, "confidence {}", m.confidence);
            sum += err;
        }
        assert!(
            sum / (points.len() as f64) < 0.06,
            "mean error {} px",
            sum / points.len() as f64
        );
        // Against an unrelated image the match is not trusted.
        // (A shifted or inverted copy of a sum of sinusoids is still the same texture elsewhere: the
        // unrelated image is value noise.)
        let mut noise = Grid::new(160, 120, [0u8; 3]);
        for y in 0..120u32 {
            for x in 0..160u32 {
                let cell = |x: u32, y: u32| {
                    ((x / 3).wrapping_mul(73_856_093) ^ (y / 3).wrapping_mul(19_349_663))
                        .wrapping_mul(2_654_435_761)
                        >> 24
                };
                let g = cell(x, y) as u8;
                noise.set(x, y, [g, g, g]);
            }
        }
        let c = Pyramid::new(&noise, 3);
        let seeds: Vec<Option<DVec2>> = points.iter().map(|p| Some(*p)).collect();
        let bad = lk.track(&a, &c, &points, &seeds);
        let trusted = bad.iter().filter(|m| m.confidence > 0.5).count();
        assert!(
            trusted <= 2,
            "{trusted} of {} wrong matches trusted",
            bad.len()
        );
    }
}
