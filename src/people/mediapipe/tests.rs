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
