//! Deterministic noise for textures and simulated errors: a 64-bit integer hash, value noise on a
//! 3D lattice with smooth interpolation, and fractal sums of it. Every random draw in `synth` goes
//! through a seed derived from (sequence seed, stream, frame, track), so frames can be generated in
//! parallel and the same arguments give byte-identical files.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// SplitMix64 finaliser: a well-mixed 64-bit hash of a 64-bit value.
#[inline]
pub fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A seed for one purpose: `stream` names what the draws are for, `a` and `b` index it.
pub fn seed_for(seed: u64, stream: u64, a: u64, b: u64) -> u64 {
    mix(
        mix(mix(seed ^ mix(stream)) ^ a.wrapping_mul(0x2545_F491_4F6C_DD1D))
            ^ b.wrapping_mul(0x9E37_79B9_7F4A_7C15),
    )
}

pub fn rng_for(seed: u64, stream: u64, a: u64, b: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed_for(seed, stream, a, b))
}

#[inline]
fn lattice(seed: u64, x: i64, y: i64, z: i64) -> f32 {
    let h = mix(seed
        ^ (x as u64).wrapping_mul(0x8CB9_2BA7_2F3D_8DD7)
        ^ (y as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93)
        ^ (z as u64).wrapping_mul(0xA076_1D64_78BD_642F));
    (h >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
}

#[inline]
fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// Value noise in [−1, 1] at a 3D point, smooth between lattice points.
pub fn value3(seed: u64, x: f32, y: f32, z: f32) -> f32 {
    let (xf, yf, zf) = (x.floor(), y.floor(), z.floor());
    let (xi, yi, zi) = (xf as i64, yf as i64, zf as i64);
    let (u, v, w) = (smooth(x - xf), smooth(y - yf), smooth(z - zf));
    let mut acc = 0.0;
    for (dz, wz) in [(0, 1.0 - w), (1, w)] {
        for (dy, wy) in [(0, 1.0 - v), (1, v)] {
            for (dx, wx) in [(0, 1.0 - u), (1, u)] {
                acc += wx * wy * wz * lattice(seed, xi + dx, yi + dy, zi + dz);
            }
        }
    }
    acc
}

/// Fractal sum of `octaves` value-noise layers, each twice the frequency and half the amplitude;
/// roughly in [−1, 1].
pub fn fbm3(seed: u64, x: f32, y: f32, z: f32, octaves: u32) -> f32 {
    let (mut sum, mut amp, mut freq, mut norm) = (0.0, 1.0, 1.0, 0.0);
    for o in 0..octaves {
        sum += amp
            * value3(
                seed.wrapping_add(o as u64 * 0x9E37),
                x * freq,
                y * freq,
                z * freq,
            );
        norm += amp;
        amp *= 0.5;
        freq *= 2.03;
    }
    sum / norm
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_deterministic_bounded_and_continuous() {
        let a = fbm3(7, 1.25, -3.5, 0.75, 4);
        assert_eq!(a, fbm3(7, 1.25, -3.5, 0.75, 4));
        assert_ne!(a, fbm3(8, 1.25, -3.5, 0.75, 4));
        for i in 0..1000 {
            let x = i as f32 * 0.137;
            let v = value3(3, x, 0.5 * x, -x);
            assert!((-1.0..=1.0).contains(&v));
            assert!((value3(3, x + 1e-3, 0.5 * x, -x) - v).abs() < 0.02);
        }
    }
}
