//! Placement (paper §3.3.1): a camera-frame body (Φ^c, θ, β, Γ^c) at frame t goes into the world
//! with G_t = `world_from_cam` = [R_t | t_t] as
//!
//!   Φ^w = R_t Φ^c,   Γ^w = R_t (Γ^c + c(β)) + t_t − c(β),   θ and β unchanged,
//!
//! where c(β) is the pelvis of the shaped rest mesh (SMPL rotates Φ about it, so translating the
//! rotated pelvis, not the origin, keeps the mesh where the camera saw it). Frames missing inside
//! a track are filled by slerp on SO(3) for Φ and every joint of θ and linear interpolation for β
//! and Γ, and flagged as interpolated.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::body::BodyModel;
use crate::core::rotation::{axis_angle_from_matrix, matrix_from_axis_angle, slerp_axis_angle};
use crate::core::sequence::{BODY_JOINTS, NUM_BETAS};
use crate::core::{BodyParams, BodyTrack, Se3};

/// How a track's shape is kept.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ShapeMode {
    /// β as the per-frame estimate gave it (the paper).
    #[default]
    PerFrame,
    /// One shape per track: the per-coefficient median over its observed frames.
    TrackMedian,
}

/// `[place]` parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlaceParams {
    /// Gaps up to this many frames inside a track are filled; longer ones split nothing but stay
    /// empty (0 = never fill).
    pub max_gap: usize,
    pub shape: ShapeMode,
    /// Where the world's floor comes from (src/humans/floor/mod.rs).
    pub floor: super::floor::FloorSource,
    /// A foot contact within this of the floor plane is an inlier, metres.
    pub floor_inlier_m: f64,
    /// Fewer inlier contacts than this give no floor (the SLAM world is kept).
    pub floor_min_contacts: usize,
    /// A lower foot whose height changes faster than this is no contact (a jump, stairs), m/s.
    pub floor_max_rise_m_s: f64,
    /// Check the people's floor against the measured scene's dominant plane where the camera
    /// translates, and take its tilt where they agree (src/scene/support.rs).
    pub floor_scene: bool,
    /// The scene's plane gives the tilt only within this angle of the people's, degrees.
    pub floor_scene_agree_deg: f64,
    /// ... and only where at least this share of the static points near the people's floor lie
    /// on it (within 3 cm).
    pub floor_scene_min_share: f64,
}

impl Default for PlaceParams {
    fn default() -> Self {
        Self {
            max_gap: 30,
            shape: ShapeMode::PerFrame,
            floor: super::floor::FloorSource::People,
            floor_inlier_m: 0.05,
            floor_min_contacts: 10,
            floor_max_rise_m_s: 0.5,
            floor_scene: true,
            floor_scene_agree_deg: 5.0,
            floor_scene_min_share: 0.4,
        }
    }
}

impl PlaceParams {
    pub fn validate(&self) -> Result<(), String> {
        for (v, k) in [
            (self.floor_inlier_m, "floor_inlier_m"),
            (self.floor_max_rise_m_s, "floor_max_rise_m_s"),
            (self.floor_scene_agree_deg, "floor_scene_agree_deg"),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("place.{k} = {v}: must be > 0"));
            }
        }
        if !(0.0..=1.0).contains(&self.floor_scene_min_share) {
            return Err(format!(
                "place.floor_scene_min_share = {}: must be in [0, 1]",
                self.floor_scene_min_share
            ));
        }
        if self.floor_min_contacts < 3 {
            return Err(format!(
                "place.floor_min_contacts = {}: must be at least 3 (a plane)",
                self.floor_min_contacts
            ));
        }
        Ok(())
    }

    /// The contact and plane settings of the floor fit at `fps`.
    pub fn floor_fit(&self, fps: f64) -> super::floor::FloorFit {
        super::floor::FloorFit {
            inlier_m: self.floor_inlier_m,
            min_contacts: self.floor_min_contacts,
            max_rise_m_s: self.floor_max_rise_m_s,
            fps,
        }
    }
}

/// One body from the camera frame into the world.
pub fn place_body(model: &BodyModel, cam: &BodyParams, world_from_cam: &Se3) -> BodyParams {
    let r = world_from_cam.rotation_matrix();
    let c = model.pelvis(&cam.betas);
    BodyParams {
        global_orient: axis_angle_from_matrix(r * matrix_from_axis_angle(cam.global_orient)),
        body_pose: cam.body_pose,
        betas: cam.betas,
        transl: r * (cam.transl + c) + world_from_cam.translation - c,
    }
}

/// A world-frame track carried into another world by `new_from_old` (the gravity-aligned world of
/// `core::world`): each body as `place_body` moves a camera-frame one.
pub fn move_track(model: &BodyModel, track: &BodyTrack, new_from_old: &Se3) -> BodyTrack {
    BodyTrack {
        params: track
            .params
            .iter()
            .map(|p| place_body(model, p, new_from_old))
            .collect(),
        ..track.clone()
    }
}

/// The parameters a fraction `u` of the way from `a` to `b`.
pub fn interpolate(a: &BodyParams, b: &BodyParams, u: f64) -> BodyParams {
    let mut body_pose = [DVec3::ZERO; BODY_JOINTS];
    for (j, v) in body_pose.iter_mut().enumerate() {
        *v = slerp_axis_angle(a.body_pose[j], b.body_pose[j], u);
    }
    let mut betas = [0.0; NUM_BETAS];
    for (k, v) in betas.iter_mut().enumerate() {
        *v = a.betas[k] + (b.betas[k] - a.betas[k]) * u;
    }
    BodyParams {
        global_orient: slerp_axis_angle(a.global_orient, b.global_orient, u),
        body_pose,
        betas,
        transl: a.transl.lerp(b.transl, u),
    }
}

/// Places a camera-frame track with per-frame cameras (`world_from_cam[f]` for frame f) and fills
/// its gaps. Entries at frames without a camera are dropped.
pub fn place_track(
    model: &BodyModel,
    track: &BodyTrack,
    world_from_cam: &[Se3],
    params: &PlaceParams,
) -> BodyTrack {
    let mut frames = Vec::new();
    let mut placed: Vec<BodyParams> = Vec::new();
    let mut flags = Vec::new();
    let median_shape = (params.shape == ShapeMode::TrackMedian).then(|| {
        let mut betas = [0.0; NUM_BETAS];
        for (k, b) in betas.iter_mut().enumerate() {
            let mut v: Vec<f64> = track
                .params
                .iter()
                .zip(&track.interpolated)
                .filter(|(_, i)| !**i)
                .map(|(p, _)| p.betas[k])
                .collect();
            v.sort_by(f64::total_cmp);
            *b = v.get(v.len() / 2).copied().unwrap_or(0.0);
        }
        betas
    });
    for ((&f, p), &interp) in track
        .frame_ids
        .iter()
        .zip(&track.params)
        .zip(&track.interpolated)
    {
        let Some(g) = world_from_cam.get(f) else {
            continue;
        };
        let mut cam = p.clone();
        if let Some(b) = median_shape {
            cam.betas = b;
        }
        let w = place_body(model, &cam, g);
        if let (Some(&last_f), Some(last)) = (frames.last(), placed.last()) {
            let gap: usize = f - last_f - 1;
            if gap > 0 && gap <= params.max_gap {
                let last = last.clone();
                for k in 1..=gap {
                    frames.push(last_f + k);
                    placed.push(interpolate(&last, &w, k as f64 / (gap + 1) as f64));
                    flags.push(true);
                }
            }
        }
        frames.push(f);
        placed.push(w);
        flags.push(interp);
    }
    BodyTrack {
        id: track.id,
        frame_ids: frames,
        params: placed,
        interpolated: flags,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DQuat;

    #[test]
    fn placing_keeps_the_mesh_where_the_camera_saw_it() {
        let model = BodyModel::bundled().unwrap();
        let mut cam = BodyParams {
            global_orient: DVec3::new(0.3, -1.2, 0.4),
            transl: DVec3::new(0.2, -0.1, 3.5),
            ..Default::default()
        };
        cam.betas[0] = 1.5;
        cam.body_pose[3] = DVec3::new(0.5, 0.0, 0.1);
        let g = Se3::new(
            DQuat::from_euler(glam::EulerRot::YXZ, 0.7, -0.2, 0.1),
            DVec3::new(1.0, 1.5, -2.0),
        );
        let w = place_body(&model, &cam, &g);
        let a = model.forward(&cam, false).vertices;
        let b = model.forward(&w, false).vertices;
        let worst = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (g.transform_point(*x) - *y).length())
            .fold(0.0, f64::max);
        assert!(worst < 1e-9, "{worst} m");
    }

    #[test]
    fn gaps_are_filled_on_the_sphere_and_flagged() {
        let model = BodyModel::bundled().unwrap();
        let a = BodyParams {
            global_orient: DVec3::new(0.0, 0.2, 0.0),
            transl: DVec3::new(0.0, 0.0, 3.0),
            ..Default::default()
        };
        let b = BodyParams {
            global_orient: DVec3::new(0.0, 1.0, 0.0),
            transl: DVec3::new(1.0, 0.0, 3.0),
            ..Default::default()
        };
        let track = BodyTrack {
            id: 3,
            frame_ids: vec![0, 4, 60],
            params: vec![a, b.clone(), b],
            interpolated: vec![false; 3],
        };
        let cams = vec![Se3::IDENTITY; 61];
        let placed = place_track(&model, &track, &cams, &PlaceParams::default());
        // 1..=3 filled; the 55-frame gap is longer than max_gap and stays empty.
        assert_eq!(placed.frame_ids, vec![0, 1, 2, 3, 4, 60]);
        assert_eq!(
            placed.interpolated,
            vec![false, true, true, true, false, false]
        );
        let mid = &placed.params[2];
        assert!((mid.global_orient.y - 0.6).abs() < 1e-9 && (mid.transl.x - 0.5).abs() < 1e-9);
    }
}
