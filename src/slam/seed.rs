//! Where a new keyframe's depths start in a monocular SLAM (no depth measurement; issue #20). The
//! paper's SLAM is RGB-D and starts every keyframe from the calibrated depth; without one, a flat
//! sheet facing the camera lets forward motion over the ground be explained as pitch. So the first
//! keyframe starts on the floor the people stand on in its camera (`humans::ground`), and each
//! later one from the last keyframe's bundle-adjusted depths warped into its view (the depth-map
//! propagation of LSD-SLAM and DSO): the SLAM's own multi-view estimate, where the floor from a
//! per-frame body fit is off by its lean (the tilt towards or away from the camera that a monocular
//! fit barely sees: 5–7° on the rendered orbit video, where a seed 6° off lost the path). The floor
//! fills what the warp does not cover (newly seen ground), in the SLAM's units; a starting point
//! only, never a BA measurement.

use glam::{DVec2, DVec3};

use super::ba::{GridSpec, KeyframeState};
use super::graph::{Keyframe, Measurement, Slam};
use crate::core::{CameraFloor, Intrinsics, Se3, median};

/// A seed's depth is at most this many camera heights: the floor near the horizon is far, and a
/// ray that would meet it farther away is more likely to meet something else first.
pub(super) const SEED_MAX_HEIGHTS: f64 = 10.0;

/// What the people's floor in a keyframe's camera says of one grid pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Seed {
    /// No floor (none in this frame, or a mode with a depth measurement).
    None,
    /// The ray meets the floor at this inverse depth (1/m).
    Floor(f64),
    /// The ray points above the horizon or meets the floor beyond [`SEED_MAX_HEIGHTS`] camera
    /// heights: not the floor, at a depth nothing here says.
    Off,
}

impl Seed {
    pub(super) fn floor(self) -> Option<f64> {
        match self {
            Seed::Floor(d) => Some(d),
            _ => None,
        }
    }
}

/// Per grid pixel: where its ray meets the floor `ground` (all [`Seed::None`] without one).
pub(super) fn ground_grid(
    grid: &GridSpec,
    k: &Intrinsics,
    ground: Option<&CameraFloor>,
) -> Vec<Seed> {
    let Some(g) = ground.filter(|g| g.height_m < 0.0 && g.up_in_cam.is_finite()) else {
        return vec![Seed::None; grid.len()];
    };
    let far = SEED_MAX_HEIGHTS * -g.height_m;
    grid.points
        .iter()
        .map(|p| {
            // Depth along the optical axis where up · (z ray) = height.
            let c = g.up_in_cam.dot(ray(k, *p));
            match g.height_m / c {
                z if c < 0.0 && z < far => Seed::Floor(1.0 / z),
                _ => Seed::Off,
            }
        })
        .collect()
}

/// The ray through pixel `p` with z = 1.
fn ray(k: &Intrinsics, p: DVec2) -> DVec3 {
    DVec3::new((p.x - k.cx) / k.fx, (p.y - k.cy) / k.fy, 1.0)
}

/// The median ratio of a keyframe's inverse depths to its floor seed over the static pixels on the
/// floor: the factor from the SLAM's units to the people's metres.
pub(super) fn seed_ratio(kf: &Keyframe, st: &KeyframeState) -> Option<f64> {
    median(
        st.inv_depth
            .iter()
            .zip(&kf.seed)
            .zip(&kf.human)
            .filter_map(|((d, s), h)| {
                s.floor()
                    .filter(|s| !*h && *d > 0.0 && *s > 0.0)
                    .map(|s| d / s)
            })
            .collect(),
    )
}

impl Slam<'_> {
    /// A new keyframe's starting inverse depths: its measurement with the shared correction solved
    /// so far; else (seeded keyframes after the first) the last keyframe's depths warped into it;
    /// else, with a floor, its floor seed in the SLAM's units (the last keyframe's depths against
    /// its own seed) and, off the floor, the median of its floor seeds; else the last keyframe's
    /// median.
    pub(super) fn initial_depths(
        &self,
        prior: &Measurement,
        seed: &[Seed],
        warped: Option<&[f64]>,
    ) -> Vec<f64> {
        let last = self
            .kfs
            .len()
            .checked_sub(1)
            .map(|l| (&self.kfs[l], &self.states[l]));
        let carried = last
            .and_then(|(_, st)| median(st.inv_depth.clone()))
            // The first keyframe has no last one: its measurement's median.
            .or_else(|| median(prior.inv_depth.clone()))
            .unwrap_or(1.0);
        let to_slam = last.and_then(|(kf, st)| seed_ratio(kf, st)).unwrap_or(1.0);
        let off_floor =
            median(seed.iter().filter_map(|s| s.floor()).collect()).map(|d| d * to_slam);
        let usable = |d: &f64| d.is_finite() && *d > 0.0;
        let pivot = self.pivot(prior);
        prior
            .inv_depth
            .iter()
            .zip(seed)
            .zip(&self.grid.field_basis)
            .enumerate()
            .map(|(i, ((p, s), phi))| {
                let seeded = match s {
                    Seed::Floor(d) => Some(d * to_slam),
                    Seed::Off => off_floor,
                    Seed::None => None,
                };
                Some(self.shared.apply(*p, pivot, 0.0, phi))
                    .filter(|d| d.is_finite())
                    .or(warped.and_then(|w| w.get(i).copied()).filter(usable))
                    .or(seeded.filter(usable))
                    .unwrap_or(carried)
            })
            .collect()
    }

    /// The last keyframe's static inverse depths seen from a camera at `cam_from_world` ([`warp`]).
    pub(super) fn warped_from_last(&self, cam_from_world: &Se3) -> Vec<f64> {
        match self.kfs.last().zip(self.states.last()) {
            Some((kf, st)) => warp(
                &self.k,
                &self.grid,
                &st.inv_depth,
                &kf.human,
                &(*cam_from_world * st.cam_from_world.inverse()),
            ),
            None => vec![f64::NAN; self.grid.len()],
        }
    }
}

/// Inverse depths on the grid of a camera `new_from_old` from the one that has `inv_depth`, per
/// grid cell (NaN where none lands; people's pixels are not carried): the nearest wins where
/// several land in one cell, as a z-buffer would have it.
pub(super) fn warp(
    k: &Intrinsics,
    grid: &GridSpec,
    inv_depth: &[f64],
    human: &[bool],
    new_from_old: &Se3,
) -> Vec<f64> {
    let mut out = vec![f64::NAN; grid.len()];
    let s = grid.stride as f64;
    for ((p, &d), human) in grid.points.iter().zip(inv_depth).zip(human) {
        // q = (the point in the new camera) · d, so its inverse depth there is d / q.z.
        let q = new_from_old.rotation * ray(k, *p) + new_from_old.translation * d;
        if *human || d <= 0.0 || q.z <= 0.0 {
            continue;
        }
        let x = (k.fx * q.x / q.z + k.cx) / s;
        let y = (k.fy * q.y / q.z + k.cy) / s;
        if !(x >= 0.0 && y >= 0.0 && x < grid.width as f64 && y < grid.height as f64) {
            continue;
        }
        let Some(cell) = out.get_mut(y as usize * grid.width + x as usize) else {
            continue;
        };
        let inv = d / q.z;
        if cell.is_nan() || inv > *cell {
            *cell = inv;
        }
    }
    out
}
