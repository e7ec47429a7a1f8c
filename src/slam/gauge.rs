//! The people's floor as a check of a metric SLAM's scale (issues #19, #20). With a depth
//! measurement the SLAM's metres are the calibrated depth's (§3.2.2–3.2.3): the calibration makes
//! that depth right on the people's pixels (Eq. 4–6) and the floor's (`calibrate::floor`), but a
//! monocular network errs between objects and compresses far depth, and the BA's scale follows
//! every static cell's measurement, so the scene the SLAM measures can sit 10–30 % nearer or
//! farther than the people who stand in it, and the camera's path takes the scene's scale. The people's feet
//! are on the floor, so the floor each frame's camera-frame bodies give (`humans::ground`, metric
//! as the bodies are) says where the SLAM's floor should be: the keyframes' bundle-adjusted depths
//! on the floor's cells against that plane give the factor between the SLAM's units and the
//! people's (the same ratio that makes a monocular SLAM metric, `seed::seed_ratio`).
//!
//! Two estimates of one scale then disagree: the measurement's (the SLAM as it ran) and the
//! people's floor. Neither is the truth: the people's floor is off by their statures' and depths'
//! error, a few per cent over a clip (σ, `slam.floor_gauge_people_error`). With that spread known
//! and the measurement's unknown, the measurement's error variance is estimated from the
//! disagreement d itself (d² − σ², at least 0), and the combination that minimises the expected
//! squared error takes the weight w = max(0, 1 − σ² / d²) on the floor (the positive-part
//! James–Stein shrinkage): a disagreement within σ changes nothing, a large one is mostly believed.

use super::ba::GridSpec;
use super::graph::{human_grid, person_share};
use super::seed::ground_grid;
use crate::core::{CameraFloor, Intrinsics, Mask, log_ratio_peak, median};

/// Fewest floor cells (over all keyframes) that make a gauge: fewer say too little of the floor.
const MIN_CELLS: usize = 200;

/// Log-ratio histogram: bin width and how far from the peak a cell still counts as floor. Cells
/// in front of the floor (furniture, a wall's foot) lie nearer than the floor's ray says and
/// spread to one side; the floor's own cells agree with each other to its depth noise.
const BIN: f64 = 0.02;
const PEAK_HALF_WIDTH: f64 = 0.08;
const LOG_RANGE: f64 = 1.5;

/// One keyframe as the gauge reads it.
pub struct GaugeKeyframe<'a> {
    /// Bundle-adjusted inverse depths on the grid, the SLAM's units.
    pub inv_depth: &'a [f64],
    /// Grid cells on or next to a person (their depth is not the floor's).
    pub human: Vec<bool>,
    /// The people's floor in this keyframe's camera, where they give one.
    pub ground: Option<CameraFloor>,
}

/// The grid cells on or next to one of the people in `mask`, as the SLAM leaves them out.
pub fn human_cells(grid: &GridSpec, mask: &Mask) -> Vec<bool> {
    human_grid(grid, Some(&person_share(grid, mask)))
}

/// What the people's floor says of the SLAM's scale.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FloorGauge {
    /// Floor depth over the SLAM's depth on the floor's cells: `ratio · translation` is metric
    /// by the people's floor.
    pub ratio: f64,
    /// Floor cells that agreed (within the peak) and keyframes that had a floor.
    pub cells: usize,
    pub keyframes: usize,
    /// Weight the floor got against the measurement (module doc; 0 where the camera does not
    /// translate, set by the slam stage), and the factor applied to the SLAM's translations and
    /// depths (1: none).
    pub weight: f64,
    pub applied: f64,
}

/// The floor's ratio over `keyframes` (`None` with fewer than [`MIN_CELLS`] floor cells), and
/// the factor to apply given the people's own error `people_error` (log scale; 0 takes the floor
/// as it is).
pub fn floor_gauge(
    k: &Intrinsics,
    grid: &GridSpec,
    keyframes: &[GaugeKeyframe<'_>],
    people_error: f64,
) -> Option<FloorGauge> {
    let mut logs = Vec::new();
    let mut used = 0;
    for kf in keyframes {
        let before = logs.len();
        let seeds = ground_grid(grid, k, kf.ground.as_ref());
        for ((seed, d), h) in seeds.iter().zip(kf.inv_depth).zip(&kf.human) {
            if let Some(s) = seed.floor().filter(|s| !*h && *d > 0.0 && *s > 0.0) {
                let l = (d / s).ln();
                if l.is_finite() && l.abs() < LOG_RANGE {
                    logs.push(l);
                }
            }
        }
        used += usize::from(logs.len() > before);
    }
    let peak = log_ratio_peak(&logs, BIN, LOG_RANGE)?;
    let near: Vec<f64> = logs
        .iter()
        .copied()
        .filter(|l| (l - peak).abs() <= PEAK_HALF_WIDTH)
        .collect();
    let cells = near.len();
    let d = median(near).filter(|_| cells >= MIN_CELLS)?;
    let weight = shrinkage(d, people_error);
    Some(FloorGauge {
        ratio: d.exp(),
        cells,
        keyframes: used,
        weight,
        applied: (weight * d).exp(),
    })
}

/// w = max(0, 1 − σ² / d²): the floor's weight against a measurement whose error is estimated
/// from the disagreement `d` itself (module doc).
pub fn shrinkage(d: f64, sigma: f64) -> f64 {
    if d == 0.0 {
        return 0.0;
    }
    (1.0 - (sigma * sigma) / (d * d)).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    fn camera() -> (Intrinsics, GridSpec) {
        let k = Intrinsics {
            width: 256,
            height: 192,
            fx: 224.0,
            fy: 224.0,
            cx: 128.0,
            cy: 96.0,
        };
        let grid = GridSpec::new(&k, 8);
        (k, grid)
    }

    /// The camera 1.5 m above a floor, looking level, and a wall 5 m ahead: more of the cells
    /// below the horizon are wall than floor, and they lie nearer than the floor's rays say.
    fn scene(k: &Intrinsics, grid: &GridSpec, slam_units: f64) -> Vec<f64> {
        grid.points
            .iter()
            .map(|p| {
                let y = (p.y - k.cy) / k.fy;
                let floor = if y > 0.0 { 1.5 / y } else { f64::INFINITY };
                let z = floor.min(5.0);
                slam_units / z
            })
            .collect()
    }

    #[test]
    fn a_slam_a_fifth_too_small_is_measured_against_the_peoples_floor_despite_a_wall() {
        let (k, grid) = camera();
        let ground = CameraFloor {
            up_in_cam: DVec3::new(0.0, -1.0, 0.0),
            height_m: -1.5,
        };
        // The SLAM's depths are 0.8 × the true ones: its inverse depths 1.25 × the floor's.
        let inv = scene(&k, &grid, 1.25);
        let kfs: Vec<GaugeKeyframe<'_>> = (0..3)
            .map(|_| GaugeKeyframe {
                inv_depth: &inv,
                human: vec![false; grid.len()],
                ground: Some(ground),
            })
            .collect();
        let g = floor_gauge(&k, &grid, &kfs, 0.04).unwrap();
        assert!((g.ratio - 1.25).abs() < 0.01, "{g:?}");
        assert_eq!(g.keyframes, 3);
        // 1 − (0.04 / ln 1.25)² = 0.968: mostly believed.
        assert!((g.weight - 0.968).abs() < 0.01, "{g:?}");
        assert!((g.applied - 1.25_f64.powf(g.weight)).abs() < 1e-9);
        // Without a floor in any keyframe there is no gauge.
        let none: Vec<GaugeKeyframe<'_>> = (0..3)
            .map(|_| GaugeKeyframe {
                inv_depth: &inv,
                human: vec![false; grid.len()],
                ground: None,
            })
            .collect();
        assert!(floor_gauge(&k, &grid, &none, 0.04).is_none());
    }

    #[test]
    fn a_disagreement_within_the_peoples_error_changes_nothing() {
        assert_eq!(shrinkage(0.03, 0.04), 0.0);
        assert_eq!(shrinkage(0.0, 0.04), 0.0);
        assert!((shrinkage(-0.08, 0.04) - 0.75).abs() < 1e-12);
        assert_eq!(shrinkage(0.2, 0.0), 1.0);
    }
}
