//! Tests of the floor from the people: planes from contacts, a person off the floor, the
//! slope prior across a straight walk, and the tilt of a measured scene plane.

use super::*;

fn fit() -> FloorFit {
    FloorFit {
        inlier_m: 0.05,
        min_contacts: 10,
        max_rise_m_s: 0.5,
        fps: 30.0,
    }
}

fn contact(track: u32, sole: DVec3) -> Contact {
    Contact {
        track,
        frame: 0,
        sole,
    }
}

#[test]
fn a_tilted_floor_is_found_and_a_person_on_a_bed_is_named_not_fitted() {
    let normal = DVec3::new(0.1, -1.0, 0.05).normalize();
    let e1 = normal.any_orthonormal_vector();
    let e2 = normal.cross(e1);
    let mut cs = Vec::new();
    for i in 0..60 {
        let (x, y) = ((i % 10) as f64 * 0.4 - 2.0, (i / 10) as f64 * 0.5);
        let noise = 0.01 * ((i * 7919) % 13) as f64 / 13.0 - 0.005;
        cs.push(contact(0, e1 * x + e2 * y + normal * (-1.4 + noise)));
    }
    // Someone on a bed 0.5 m up, 30 contacts.
    for i in 0..30 {
        cs.push(contact(1, e1 * (i as f64 * 0.02) + e2 + normal * (-0.9)));
    }
    // The people's upright, 4° off the true normal: the spread contacts win.
    let up = (normal + 0.07 * e1).normalize();
    let (plane, inliers) = fit_plane(&cs, up, UPRIGHT_SIGMA_RAD, &fit()).unwrap();
    assert!(
        plane.normal.angle_between(normal).to_degrees() < 0.3,
        "{plane:?}"
    );
    assert!((plane.height + 1.4).abs() < 0.005, "{plane:?}");
    assert!(inliers[..60].iter().all(|i| *i) && inliers[60..].iter().all(|i| !*i));
}

#[test]
fn a_measured_scene_plane_gives_the_tilt_and_the_contacts_keep_the_height() {
    // The true floor is 3° off the bodies' upright, across a walk straight away from the
    // camera, so the contacts alone cannot see it.
    let true_up = DVec3::new(3f64.to_radians().tan(), -1.0, 0.0).normalize();
    let up = DVec3::NEG_Y;
    let cs: Vec<Contact> = (0..40)
        .map(|i| {
            contact(
                0,
                DVec3::new(0.0, 0.0, 2.0 + 0.1 * i as f64) + true_up * (-1.4),
            )
        })
        .collect();
    let (plane, inliers) = fit_plane(&cs, up, UPRIGHT_SIGMA_RAD, &fit()).unwrap();
    let people = PeopleFloor {
        up,
        contacts: cs,
        plane,
        inliers,
    };
    assert!(
        people.plane().normal.angle_between(true_up).to_degrees() > 2.5,
        "{plane:?}"
    );
    let with_scene = people.with_scene_tilt(true_up, &fit()).unwrap();
    let p = with_scene.plane();
    assert!(p.normal.angle_between(true_up).to_degrees() < 0.05, "{p:?}");
    assert!((p.height + 1.4).abs() < 0.005, "{p:?}");
    // The report still measures the tilt against the bodies' upright.
    let report = with_scene.report(&BodyModel::bundled().unwrap(), &[], &Se3::IDENTITY);
    assert!(
        (report.tilt_from_people_deg - 3.0).abs() < 0.1,
        "{report:?}"
    );
    assert!((report.camera_height_m - 1.4).abs() < 0.005, "{report:?}");
}

#[test]
fn contacts_on_one_line_keep_the_peoples_upright_across_it() {
    let up = DVec3::NEG_Y;
    // A walker going straight away on a floor sloping 5° along the walk.
    let along = DVec3::new(0.0, -5f64.to_radians().sin(), 5f64.to_radians().cos());
    let cs: Vec<Contact> = (0..40)
        .map(|i| contact(0, DVec3::new(0.0, 1.5, 2.0) + along * (i as f64 * 0.1)))
        .collect();
    let (plane, _) = fit_plane(&cs, up, UPRIGHT_SIGMA_RAD, &fit()).unwrap();
    let true_normal = DVec3::X.cross(along).normalize();
    let true_normal = if true_normal.dot(up) < 0.0 {
        -true_normal
    } else {
        true_normal
    };
    assert!(
        plane.normal.angle_between(true_normal).to_degrees() < 0.5,
        "{plane:?} vs {true_normal}"
    );
    // Across the line nothing is measured: the normal has no x component.
    assert!(plane.normal.x.abs() < 1e-6, "{plane:?}");
    assert!(
        fit_plane(&cs[..5], up, UPRIGHT_SIGMA_RAD, &fit()).is_none(),
        "too few contacts"
    );
}
