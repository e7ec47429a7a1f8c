//! Unit tests of `people::mediapipe`.

use super::*;

#[test]
fn there_are_2254_anchors_on_three_grids() {
    let a = anchors();
    assert_eq!(a.len(), ANCHORS);
    // 28 × 28 × 2, then 14 × 14 × 2, then 7 × 7 × 6.
    assert_eq!(a[0], DVec2::new(0.5 / 28.0, 0.5 / 28.0));
    assert_eq!(a[1568], DVec2::new(0.5 / 14.0, 0.5 / 14.0));
    assert_eq!(a[1568 + 392], DVec2::new(0.5 / 7.0, 0.5 / 7.0));
    assert_eq!(a[ANCHORS - 1], DVec2::new(6.5 / 7.0, 6.5 / 7.0));
}

#[test]
fn roi_maps_round_trip_and_an_upright_body_is_not_turned() {
    let d = Detection {
        min: DVec2::ZERO,
        max: DVec2::ONE,
        keypoints: [
            DVec2::new(100.0, 200.0),
            DVec2::new(100.0, 120.0),
            DVec2::ZERO,
            DVec2::ZERO,
        ],
        score: 1.0,
    };
    let roi = d.roi();
    assert!(roi.rotation.abs() < 1e-12, "{}", roi.rotation);
    assert!((roi.side - 200.0).abs() < 1e-9);
    let tilted = Roi {
        centre: DVec2::new(50.0, 60.0),
        side: 80.0,
        rotation: 0.7,
    };
    let p = DVec2::new(73.0, 41.0);
    assert!((tilted.to_image(tilted.to_crop(p)) - p).length() < 1e-9);
}

/// Landmarks of someone standing with their hip centre at `hips` (shoulders 60 px above, knees 50
/// px below, 20 px wide), in a region of side 400.
fn standing_at(hips: DVec2) -> PersonLandmarks {
    let mut image = [hips; LANDMARKS];
    for (k, dx, dy) in [
        (11, 10.0, -60.0),
        (12, -10.0, -60.0),
        (23, 10.0, 0.0),
        (24, -10.0, 0.0),
        (25, 10.0, 50.0),
        (26, -10.0, 50.0),
    ] {
        image[k] = hips + DVec2::new(dx, dy);
    }
    PersonLandmarks {
        roi: Roi {
            centre: hips,
            side: 400.0,
            rotation: 0.0,
        },
        image,
        z: [0.0; LANDMARKS],
        visibility: [1.0; LANDMARKS],
        presence: [1.0; LANDMARKS],
        world: [glam::DVec3::ZERO; LANDMARKS],
        pose_presence: 1.0,
        mask_logits: Vec::new(),
    }
}

fn detection_at(hips: DVec2) -> Detection {
    Detection {
        min: hips - 100.0,
        max: hips + 100.0,
        keypoints: [hips, hips - DVec2::new(0.0, 80.0), hips, hips],
        score: 0.5,
    }
}

#[test]
fn a_detection_beside_someone_found_owns_landmarks_near_its_hips_and_a_duplicate_none() {
    let found = standing_at(DVec2::new(300.0, 250.0));
    // Half behind them, 30 px to the left: the two bodies' landmarks lie within a tenth of the
    // region's side (40 px), so `same_person` cannot tell them apart.
    let behind = detection_at(DVec2::new(270.0, 245.0));
    assert!(behind.apart_from(&found));
    let slid = standing_at(DVec2::new(298.0, 250.0));
    let theirs = standing_at(DVec2::new(272.0, 246.0));
    assert!(found.same_person(&theirs));
    assert!(!behind.owns(&slid, &found));
    assert!(behind.owns(&theirs, &found));
    // A second detection of the one found: its hips within a twentieth of the side (20 px).
    assert!(!detection_at(DVec2::new(306.0, 252.0)).apart_from(&found));
}
