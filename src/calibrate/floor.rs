//! The people's floor as a third term of the calibration (issues #19, #21). Eq. 4–6 fit the map
//! of the prior on the people's pixels alone, which pins it where they stand: a monocular network
//! errs between objects (each object's depth off by its own few per cent) and compresses far
//! depth, so a map fitted on the people can leave the rest of the scene 10–50 % off, and the
//! people's narrow range of depths barely fixes the offset. The people stand on the floor, and the
//! floor each frame's camera-frame bodies give (`humans::ground`, metric as the bodies are) says
//! where the prior's floor pixels should be: along each such pixel's ray, at the plane. So
//!
//!   E_floor = z̄² · Σ_t Σ_{p ∈ F_t} ((z_F(p) − P(D_t(p))) / z_F(p))² / Σ_t |F_t|,
//!
//! a relative residual (the plane's error from the bodies is a share of the depth, and far
//! pixels, where networks compress, must not outweigh near ones) brought to metres² at the
//! people's mean depth z̄ so that its weight `floor_weight` compares with E_depth's.
//!
//! F_t is found, not assumed: the non-person pixels below the horizon whose ray meets the plane
//! within `FAR_HEIGHTS` camera heights are candidates, and furniture, walls and people's legs in
//! front of the floor lie nearer than the plane says. With the current map, ln(z_F / P(D)) of
//! the floor's own pixels agree to its depth noise while the rest spread to one side: the kept
//! pixels are those within `PEAK_HALF_WIDTH` of the histogram's peak (as the SLAM's floor gauge,
//! `slam::gauge`, reads its cells), and the selection is made again after each solve.

use glam::DVec3;
use rayon::prelude::*;

use super::observe::{Frames, ObserveError, Pixel};
use crate::core::{CameraFloor, DepthMap, InstanceMask, Intrinsics, Progress, log_ratio_peak};

/// A ray meets the floor at most this many camera heights away: the floor near the horizon is
/// far, thin in the image, and where a network compresses depth most.
const FAR_HEIGHTS: f64 = 6.0;

/// Pixels this close to a person (in pixels at 512 px width) are not floor: a mask's edge and
/// the feet's shadow carry the person's depth or a blend.
const PERSON_MARGIN_PX: f64 = 4.0;

/// The most candidates one frame keeps (evenly spread over its floor).
const MAX_SAMPLES: usize = 512;

/// Fewest kept floor pixels over the clip that make a term.
pub const MIN_KEPT: usize = 200;

/// Histogram of ln(z_F / P(D)): bin width and the half-width around the peak that is floor.
const BIN: f64 = 0.02;
const PEAK_HALF_WIDTH: f64 = 0.08;
const LOG_RANGE: f64 = 1.5;

/// One frame's floor candidates: `z_mesh` is the depth where the pixel's ray meets the plane.
#[derive(Clone, Debug)]
pub struct FloorFrame {
    pub frame: usize,
    pub samples: Vec<Pixel>,
}

/// What the floor term did, for the calibration's record.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FloorReport {
    /// Frames with a floor and candidates, candidates over them, and those kept as floor.
    pub frames: usize,
    pub candidates: usize,
    pub kept: usize,
    /// Median z_F / P(D) over the kept pixels before the floor term (the people-only map) and
    /// after: how far the people's map had left the floor, and what is left.
    pub ratio_before: f64,
    pub ratio_after: f64,
    /// False where the solution with the floor reversed the prior's depth order (a scale s or a
    /// of 0 or below in some frame): no map of a depth network does that, so the people's map
    /// was kept (`ratio_after` is then under it) and the floor said nothing.
    #[serde(default = "yes")]
    pub applied: bool,
}

fn yes() -> bool {
    true
}

/// The floor candidates of every frame that has a floor (read one frame at a time, as
/// `observe_frames` reads them).
pub fn observe_floor(
    k: &Intrinsics,
    frames: &Frames<'_>,
    floors: &[Option<CameraFloor>],
    excluded: &[usize],
    progress: &Progress,
) -> Result<Vec<FloorFrame>, ObserveError> {
    let done = std::sync::atomic::AtomicUsize::new(0);
    let per_frame: Vec<Option<FloorFrame>> = (0..frames.count)
        .into_par_iter()
        .map(|t| {
            if progress.is_cancelled() {
                return Err(ObserveError::Cancelled);
            }
            let found = match floors.get(t).copied().flatten() {
                Some(floor) if !excluded.contains(&t) => {
                    let (d, m) = (frames.load)(t)?;
                    floor_frame(k, &d, &m, &floor, t)
                }
                _ => None,
            };
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress.step(n as f64 / frames.count.max(1) as f64, "the people's floor");
            Ok(found)
        })
        .collect::<Result<_, _>>()?;
    Ok(per_frame.into_iter().flatten().collect())
}

/// Frame `frame`'s candidates: non-person pixels on a grid whose ray meets `floor` in front of
/// the camera within `FAR_HEIGHTS` heights, with a finite positive prior depth.
pub fn floor_frame(
    k: &Intrinsics,
    depth: &DepthMap,
    mask: &InstanceMask,
    floor: &CameraFloor,
    frame: usize,
) -> Option<FloorFrame> {
    if !(floor.height_m < 0.0 && floor.up_in_cam.is_finite())
        || (depth.width, depth.height) != (k.width, k.height)
        || !mask.0.same_size(depth)
    {
        return None;
    }
    let scale = f64::from(k.width) / 512.0;
    let step = (4.0 * scale).round().max(1.0) as u32;
    let margin = (PERSON_MARGIN_PX * scale).round().max(1.0) as i64;
    let far = FAR_HEIGHTS * -floor.height_m;
    let on_person = |x: i64, y: i64| {
        [(0, 0), (margin, 0), (-margin, 0), (0, margin), (0, -margin)]
            .iter()
            .any(|(dx, dy)| {
                let (u, v) = (x + dx, y + dy);
                u >= 0
                    && v >= 0
                    && u < i64::from(k.width)
                    && v < i64::from(k.height)
                    && mask.0.get(u as u32, v as u32).is_some_and(|m| *m > 0)
            })
    };
    let mut found = Vec::new();
    for y in (step / 2..k.height).step_by(step as usize) {
        for x in (step / 2..k.width).step_by(step as usize) {
            let a = [
                (f64::from(x) + 0.5 - k.cx) / k.fx,
                (f64::from(y) + 0.5 - k.cy) / k.fy,
            ];
            let c = floor.up_in_cam.dot(DVec3::new(a[0], a[1], 1.0));
            let z = floor.height_m / c;
            let d = depth.get(x, y).map_or(f64::NAN, |d| f64::from(*d));
            if c >= 0.0 || !(z > 0.0 && z < far) || !(d.is_finite() && d > 0.0) {
                continue;
            }
            if on_person(i64::from(x), i64::from(y)) {
                continue;
            }
            found.push(Pixel {
                a: [a[0] as f32, a[1] as f32],
                z_mesh: z as f32,
                d: d as f32,
            });
        }
    }
    if found.is_empty() {
        return None;
    }
    let samples = if found.len() <= MAX_SAMPLES {
        found
    } else {
        (0..MAX_SAMPLES)
            .map(|i| found[i * found.len() / MAX_SAMPLES])
            .collect()
    };
    Some(FloorFrame { frame, samples })
}

/// Which of `floor`'s samples are the floor under the maps `depth_at(frame, D)`: those within
/// `PEAK_HALF_WIDTH` of the peak of ln(z_F / P(D)), with that peak's median ratio. `None` when
/// fewer than `MIN_KEPT` agree.
pub fn select(
    floor: &[FloorFrame],
    depth_at: impl Fn(usize, f64) -> f64,
) -> Option<(Vec<Vec<bool>>, f64)> {
    let logs: Vec<Vec<f64>> = floor
        .iter()
        .map(|f| {
            f.samples
                .iter()
                .map(|px| {
                    let p = depth_at(f.frame, px.d());
                    if p > 0.0 { (px.z() / p).ln() } else { f64::NAN }
                })
                .collect()
        })
        .collect();
    let all: Vec<f64> = logs
        .iter()
        .flatten()
        .copied()
        .filter(|l| l.is_finite())
        .collect();
    let peak = log_ratio_peak(&all, BIN, LOG_RANGE)?;
    let kept: Vec<Vec<bool>> = logs
        .iter()
        .map(|f| {
            f.iter()
                .map(|l| (l - peak).abs() <= PEAK_HALF_WIDTH)
                .collect()
        })
        .collect();
    let inside: Vec<f64> = all
        .into_iter()
        .filter(|l| (l - peak).abs() <= PEAK_HALF_WIDTH)
        .collect();
    if inside.len() < MIN_KEPT {
        return None;
    }
    Some((kept, crate::core::median(inside)?.exp()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::Grid;

    fn camera() -> Intrinsics {
        Intrinsics {
            width: 128,
            height: 96,
            fx: 112.0,
            fy: 112.0,
            cx: 64.0,
            cy: 48.0,
        }
    }

    /// A level camera 1.5 m above the floor (OpenCV: y down, so up is −y).
    fn level_floor() -> CameraFloor {
        CameraFloor {
            up_in_cam: DVec3::NEG_Y,
            height_m: -1.5,
        }
    }

    #[test]
    fn candidates_lie_below_the_horizon_on_the_plane_and_off_the_people() {
        let k = camera();
        let depth = Grid::new(k.width, k.height, 3.0_f32);
        let mut mask = InstanceMask(Grid::new(k.width, k.height, 0u16));
        // A person over the lower middle of the image.
        for y in 60..96 {
            for x in 56..72 {
                mask.0.set(x, y, 1);
            }
        }
        let f = floor_frame(&k, &depth, &mask, &level_floor(), 7).unwrap();
        assert_eq!(f.frame, 7);
        assert!(!f.samples.is_empty());
        for px in &f.samples {
            // Below the horizon (y > cy), where the level ray meets y = 1.5 m.
            assert!(px.a(1) > 0.0);
            assert!(
                (px.z() * px.a(1) - 1.5).abs() < 1e-4,
                "{}",
                px.z() * px.a(1)
            );
            assert!(px.z() < FAR_HEIGHTS * 1.5 + 1e-6);
            let u = px.a(0) * k.fx + k.cx;
            let v = px.a(1) * k.fy + k.cy;
            // The margin is 4 px at 512 px width: 1 px here.
            assert!(
                !((55.0..73.0).contains(&u) && v >= 59.0),
                "{u} {v} is on the person"
            );
        }
    }

    #[test]
    fn a_camera_below_its_floor_or_a_mismatched_map_gives_no_candidates() {
        let k = camera();
        let depth = Grid::new(k.width, k.height, 3.0_f32);
        let mask = InstanceMask(Grid::new(k.width, k.height, 0u16));
        let above = CameraFloor {
            height_m: 0.5,
            ..level_floor()
        };
        assert!(floor_frame(&k, &depth, &mask, &above, 0).is_none());
        let small = Grid::new(64, 48, 3.0_f32);
        assert!(floor_frame(&k, &small, &mask, &level_floor(), 0).is_none());
    }

    #[test]
    fn the_floor_is_told_from_what_stands_on_it_by_the_peak() {
        // 600 floor pixels whose prior is 20 % too near under the map, and 400 of furniture in
        // front of the floor, spread from 30 to 70 % nearer than the plane.
        let px = |z: f64, d: f64| Pixel {
            a: [0.0, 0.1],
            z_mesh: z as f32,
            d: d as f32,
        };
        let mut samples: Vec<Pixel> = (0..600)
            .map(|i| {
                let z = 2.0 + 0.01 * i as f64;
                px(z, z / 1.25 * (1.0 + 0.01 * ((i % 7) as f64 - 3.0) / 3.0))
            })
            .collect();
        samples.extend((0..400).map(|i| {
            let z = 3.0 + 0.005 * i as f64;
            px(z, z * (0.3 + 0.001 * i as f64))
        }));
        let floor = [FloorFrame { frame: 0, samples }];
        let (kept, ratio) = select(&floor, |_, d| d).unwrap();
        assert!((ratio - 1.25).abs() < 0.01, "{ratio}");
        let on_floor = kept[0][..600].iter().filter(|k| **k).count();
        let furniture = kept[0][600..].iter().filter(|k| **k).count();
        assert_eq!(on_floor, 600);
        assert_eq!(furniture, 0);
        // Too few pixels agree: no term.
        let few = [FloorFrame {
            frame: 0,
            samples: floor[0].samples[..150].to_vec(),
        }];
        assert!(select(&few, |_, d| d).is_none());
    }
}
