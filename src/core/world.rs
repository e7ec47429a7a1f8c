//! The gravity-aligned world of a reconstruction (issue #20; the paper's world is the SLAM's,
//! frame 0's camera, whose "up" is wherever that camera looked). `world.json` holds the rigid
//! transform `world_from_slam` that takes the SLAM world to one whose +y is the floor's normal
//! (up), whose floor is the plane y = 0, whose origin is the floor point below the first camera
//! and whose +x is that camera's forward direction projected on the floor; stage files stay in the
//! SLAM world and readers (the app, exports, eval) apply the transform. Without a floor the file
//! says why and carries no transform: the SLAM world is kept.

use glam::{DMat3, DQuat, DVec3};
use serde::{Deserialize, Serialize};

use super::Se3;

/// One person's contacts against the floor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrackFloor {
    pub id: u32,
    pub contacts: usize,
    /// Contacts within the inlier distance of the floor.
    pub inliers: usize,
    /// Median signed height of its contacts above the floor, metres.
    pub median_height_m: f64,
    /// Most of its contacts are off the floor (on a bed, a stair, a chair).
    pub outlier: bool,
}

/// The floor found from the people's foot contacts, in the SLAM world.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FloorReport {
    /// Unit normal (up) in the SLAM world.
    pub normal_in_slam: [f64; 3],
    /// The floor is { x : normal · x = height_in_slam }.
    pub height_in_slam: f64,
    pub contacts: usize,
    pub inliers: usize,
    /// Root mean square distance of the inliers to the plane, metres.
    pub rmse_m: f64,
    /// Angle between the plane's normal and the people's mean upright direction, degrees.
    pub tilt_from_people_deg: f64,
    /// The first camera's height above the floor, metres (a metric cross-check: a handheld or
    /// tripod camera is 1–2 m up; compare with the people's statures).
    pub camera_height_m: f64,
    /// Median stature of the tracks' shapes, metres.
    pub people_stature_m: Option<f64>,
    pub tracks: Vec<TrackFloor>,
    /// The people's floor against the measured scene's dominant plane (src/scene/support.rs),
    /// where the SLAM measured the scene's depth and the camera translates; absent in files
    /// written before it.
    #[serde(default)]
    pub scene: Option<SceneFloorCheck>,
}

/// The measured scene's floor against the people's, and which one gave the floor's tilt.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneFloorCheck {
    /// Static keyframe points (the SLAM's grid) within 0.3 m of the people's floor.
    pub candidates: usize,
    /// Those on the scene's plane (0 where none was found).
    pub inliers: usize,
    /// Angle between the scene's plane and the people's, degrees (`None`: no plane found).
    pub angle_to_people_deg: Option<f64>,
    /// How far the scene's plane lies above the people's below the first camera, metres
    /// (negative: below it).
    pub height_to_people_m: Option<f64>,
    /// The floor's tilt is the scene's (its height is still the people's contacts').
    pub tilt_from_scene: bool,
    /// Why that one won, for the user.
    pub why: String,
}

impl FloorReport {
    pub fn normal(&self) -> DVec3 {
        DVec3::from_array(self.normal_in_slam)
    }
}

/// `stages/place/world.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldFile {
    /// `gravity` (floor found: the transform below applies) or `slam` (kept as it was).
    pub frame: String,
    /// What happened, for the user (why there is no floor, which tracks are off it).
    pub note: String,
    pub floor: Option<FloorReport>,
    /// Rotation as a quaternion `[x, y, z, w]`, then the translation: p_world = R p_slam + t.
    pub world_from_slam: Option<[f64; 7]>,
}

impl WorldFile {
    /// The SLAM world kept, with the reason.
    pub fn slam(note: impl Into<String>) -> Self {
        Self {
            frame: "slam".into(),
            note: note.into(),
            floor: None,
            world_from_slam: None,
        }
    }

    /// The gravity-aligned world of `floor`, anchored below the first camera `slam_from_cam0`.
    pub fn gravity(floor: FloorReport, slam_from_cam0: &Se3, note: impl Into<String>) -> Self {
        let t = gravity_from_slam(&floor, slam_from_cam0);
        let q = t.rotation;
        let p = t.translation;
        Self {
            frame: "gravity".into(),
            note: note.into(),
            floor: Some(floor),
            world_from_slam: Some([q.x, q.y, q.z, q.w, p.x, p.y, p.z]),
        }
    }

    /// The transform, when the world is the gravity-aligned one.
    pub fn world_from_slam(&self) -> Option<Se3> {
        self.world_from_slam
            .map(|[x, y, z, w, tx, ty, tz]| {
                Se3::new(DQuat::from_xyzw(x, y, z, w), DVec3::new(tx, ty, tz))
            })
            .filter(|t| t.rotation.is_finite() && t.translation.is_finite())
    }
}

/// The frame described in the module header: rows of R are the world axes in SLAM coordinates.
fn gravity_from_slam(floor: &FloorReport, slam_from_cam0: &Se3) -> Se3 {
    let up = floor.normal().try_normalize().unwrap_or(DVec3::NEG_Y);
    let centre = slam_from_cam0.translation;
    let origin = centre - up * (up.dot(centre) - floor.height_in_slam);
    let forward = slam_from_cam0.transform_vector(DVec3::Z);
    // A camera looking straight down has no forward on the floor: its image "up" (−y) then is.
    let x = [forward, slam_from_cam0.transform_vector(DVec3::NEG_Y)]
        .into_iter()
        .map(|v| v - up * up.dot(v))
        .find(|v| v.length() > 1e-3)
        .unwrap_or_else(|| up.any_orthonormal_vector())
        .normalize();
    let z = x.cross(up);
    let r = DMat3::from_cols(x, up, z).transpose();
    Se3::from_rotation_matrix(r, -(r * origin))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gravity_world_puts_the_floor_at_zero_below_the_first_camera() {
        // The SLAM world is an OpenCV camera frame (y down) tilted 20° down over a floor 1.5 m
        // below the camera.
        let tilt = DQuat::from_rotation_x(-20f64.to_radians());
        let up_in_slam = tilt * DVec3::NEG_Y;
        let floor = FloorReport {
            normal_in_slam: up_in_slam.to_array(),
            height_in_slam: -1.5,
            contacts: 10,
            inliers: 10,
            rmse_m: 0.0,
            tilt_from_people_deg: 0.0,
            camera_height_m: 1.5,
            people_stature_m: None,
            tracks: Vec::new(),
            scene: None,
        };
        let w = WorldFile::gravity(floor, &Se3::IDENTITY, "");
        let t = w.world_from_slam().unwrap();
        let camera = t.transform_point(DVec3::ZERO);
        assert!(
            (camera - DVec3::new(0.0, 1.5, 0.0)).length() < 1e-9,
            "{camera}"
        );
        assert!((t.transform_vector(up_in_slam) - DVec3::Y).length() < 1e-9);
        let on_floor = t.transform_point(up_in_slam * -1.5 + tilt * DVec3::new(2.0, 0.0, 3.0));
        assert!(on_floor.y.abs() < 1e-9, "{on_floor}");
        // The camera's forward lies in the x–y plane, pointing +x.
        let f = t.transform_vector(DVec3::Z);
        assert!(f.z.abs() < 1e-9 && f.x > 0.9, "{f}");
        assert!(t.rotation_matrix().determinant() > 0.999);
    }
}
