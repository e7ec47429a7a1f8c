//! Metric scale from the people, for SLAM without a depth measurement (monocular modes): the
//! camera-frame bodies are metric (the body model has a real size), and a person's pelvis in the
//! world, x_t = R_t p^c_t + σ c_t (R_t, c_t from the up-to-scale `world_from_cam`), must move
//! smoothly. A wrong σ makes every person copy the camera's accelerations, so σ minimises the
//! second differences Σ ‖Q (D(R p^c) + σ D(c))‖² over people and frames, in closed form
//! σ = −Σ Q D(R p^c)·Q D(c) / Σ ‖Q D(c)‖², with D the lag-k second difference for short lags
//! (2–4 frames: long enough for the camera to move, short enough that people walk straight) and Q
//! the projection across the viewing ray: a per-frame body estimate is good across the ray and
//! poor along it (its depth), so that direction is left out. On the orbit scenario's simulated
//! bodies this takes the monocular scale error from 35 % (no projection, lags 4–12) to 2–3 %.

use glam::DVec3;

use crate::body::BodyModel;
use crate::core::{BodyTrack, Se3};

const LAGS: [usize; 3] = [2, 3, 4];

/// σ such that `σ · translation` of every pose is metric, or `None` when the camera's motion
/// gives nothing to measure (no people, or a camera without accelerations where they are seen).
pub fn scale_from_people(
    world_from_cam: &[Se3],
    tracks: &[BodyTrack],
    model: &BodyModel,
) -> Option<f64> {
    let (mut ab, mut bb) = (0.0, 0.0);
    for t in tracks {
        let pelvis: Vec<(usize, DVec3)> = t
            .frame_ids
            .iter()
            .zip(&t.params)
            .filter(|(f, _)| **f < world_from_cam.len())
            .map(|(&f, p)| (f, model.joints(p)[0]))
            .collect();
        let at = |f: usize| {
            pelvis
                .binary_search_by_key(&f, |x| x.0)
                .ok()
                .map(|i| pelvis[i].1)
        };
        for &k in &LAGS {
            for &(f, p) in &pelvis {
                if f < k {
                    continue;
                }
                let (Some(prev), Some(next)) = (at(f - k), at(f + k)) else {
                    continue;
                };
                let g = |f: usize| world_from_cam[f];
                let a =
                    g(f + k).rotation * next - 2.0 * (g(f).rotation * p) + g(f - k).rotation * prev;
                let b = g(f + k).translation - 2.0 * g(f).translation + g(f - k).translation;
                let Some(ray) = (g(f).rotation * p).try_normalize() else {
                    continue;
                };
                let (a, b) = (a - ray * ray.dot(a), b - ray * ray.dot(b));
                ab += a.dot(b);
                bb += b.dot(b);
            }
        }
    }
    let s = -ab / bb;
    (bb > 1e-12 && s.is_finite() && s > 0.0).then_some(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::BodyParams;
    use glam::DQuat;

    #[test]
    fn recovers_the_scale_of_a_shaky_camera_from_a_walker() {
        let model = BodyModel::bundled().unwrap();
        let n = 90;
        // The truth: a walker at constant velocity, a camera swaying and turning.
        let cams: Vec<Se3> = (0..n)
            .map(|f| {
                let t = f as f64 / 30.0;
                Se3::new(
                    DQuat::from_rotation_y(0.3 * (1.3 * t).sin()),
                    DVec3::new(
                        0.4 * (2.1 * t).sin(),
                        0.05 * (5.0 * t).cos(),
                        0.3 * (1.7 * t).cos(),
                    ),
                )
            })
            .collect();
        let c0 = model.pelvis(&[0.0; 10]);
        let mut params = Vec::new();
        for (f, g) in cams.iter().enumerate() {
            let world_pelvis = DVec3::new(-1.0 + 0.04 * f as f64, 0.9, 4.0);
            let p_cam = g.inverse().transform_point(world_pelvis);
            // Per-frame noise of a body estimate: ±2 cm.
            let noise = DVec3::new(
                ((f * 7) % 5) as f64 - 2.0,
                ((f * 3) % 5) as f64 - 2.0,
                ((f * 11) % 5) as f64 - 2.0,
            ) * 0.01;
            params.push(BodyParams {
                transl: p_cam - c0 + noise,
                ..Default::default()
            });
        }
        let track = BodyTrack {
            id: 0,
            frame_ids: (0..n).collect(),
            params,
            interpolated: vec![false; n],
        };
        // SLAM's trajectory is the truth at a third of the scale.
        let est: Vec<Se3> = cams
            .iter()
            .map(|g| Se3::new(g.rotation, g.translation / 3.0))
            .collect();
        let s = scale_from_people(&est, &[track], &model).unwrap();
        assert!((s - 3.0).abs() < 0.1, "scale {s}");
        assert!(scale_from_people(&est, &[], &model).is_none());
    }
}
