//! The people of each scenario and their walks: the waypoints each scenario draws so that its
//! camera sees everyone (a straight walk and bystanders for the selfie, crossing paths for the
//! crowd, near-to-far walks for the pan and the tripod, loops inside the orbit).

use std::f64::consts::{PI, TAU};

use glam::DVec2;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::super::scene::StaticScene;
use super::{Person, Scenario};

/// Where a scenario's people may walk: half the room's free extent along x and z, inside the
/// orbiting camera's circle, over the clip's duration.
pub(super) struct WalkArea {
    pub(super) hx: f64,
    pub(super) hz: f64,
    pub(super) inside_orbit: f64,
    pub(super) duration: f64,
}

/// The scenario's people and their walks (waypoints drawn from `rng`).
pub(super) fn walkers(
    scenario: Scenario,
    seed: u64,
    people: usize,
    area: &WalkArea,
    scene: &StaticScene,
    rng: &mut ChaCha8Rng,
) -> Vec<Person> {
    match scenario {
        Scenario::Selfie => selfie_walkers(seed, people, area, rng),
        Scenario::Crowd => crossing_walkers(seed, people, area, rng),
        Scenario::Static => tripod_walkers(seed, people, area, scene.size.z / 2.0 - 0.8, rng),
        Scenario::Pan => near_far_walkers(seed, people, area, rng),
        _ => looping_walkers(seed, people, area, rng),
    }
}

/// One person walking a long straight line through the room, and bystanders behind them in the
/// camera's view (it looks back along the walk), 2.5–4 m further and a metre or two to the side,
/// strolling across.
fn selfie_walkers(seed: u64, people: usize, area: &WalkArea, rng: &mut ChaCha8Rng) -> Vec<Person> {
    let (hx, hz) = (area.hx, area.hz);
    let a = DVec2::new(-hx * 0.8, rng.random_range(-hz * 0.3..hz * 0.3));
    let b = DVec2::new(hx * 0.8, a.y + rng.random_range(-0.5..0.5));
    let mut persons = vec![Person::new(seed, 0, vec![a, b], area.duration, 0.0)];
    for i in 1..people {
        let dir = (b - a).normalize();
        let side = DVec2::new(-dir.y, dir.x)
            * rng.random_range(1.0..2.0)
            * if i % 2 == 1 { 1.0 } else { -1.0 };
        let back = a + dir * rng.random_range(0.5..1.5) + side;
        let across =
            back + DVec2::new(-dir.y, dir.x) * -side.dot(DVec2::new(-dir.y, dir.x)).signum() * 1.5;
        let clamp = |p: DVec2| DVec2::new(p.x.clamp(-hx, hx), p.y.clamp(-hz, hz));
        persons.push(Person::new(
            seed,
            i as u64,
            vec![clamp(back), clamp(across)],
            area.duration,
            0.5,
        ));
    }
    persons
}

/// Paths crossing near the centre at spread-out angles, with staggered starts along each line so
/// that people cross the centre at different times.
fn crossing_walkers(
    seed: u64,
    people: usize,
    area: &WalkArea,
    rng: &mut ChaCha8Rng,
) -> Vec<Person> {
    (0..people)
        .map(|i| {
            let angle = PI * (i as f64 + rng.random_range(0.0..0.5)) / people as f64;
            let dir = DVec2::new(angle.cos(), angle.sin());
            let reach = (DVec2::new(area.hx, area.hz).min_element() * 0.95).min(area.inside_orbit);
            let off = DVec2::new(rng.random_range(-0.4..0.4), rng.random_range(-0.4..0.4));
            let (a, b) = (off - dir * reach, off + dir * reach);
            let start = a.lerp(b, 0.1 + 0.8 * i as f64 / people as f64);
            Person::new(seed, i as u64, vec![start, b, a], area.duration, 0.15)
        })
        .collect()
}

/// Walks inside the tripod's view (it stands at `camera_z`, 0.8 m from the +z wall, looking
/// towards −z, turned 0.25 rad to +x), from 2 m away to the far wall, so that everyone is seen from
/// the first frame; near to far and back, as in pan: one person's depth range is what the
/// calibration's shift is seen through.
fn tripod_walkers(
    seed: u64,
    people: usize,
    area: &WalkArea,
    camera_z: f64,
    rng: &mut ChaCha8Rng,
) -> Vec<Person> {
    let (hx, hz) = (area.hx, area.hz);
    let (far, near) = (-hz, (camera_z - 2.0).max(0.5 - hz));
    let at = |rng: &mut ChaCha8Rng, z: f64| {
        let ahead = camera_z - z;
        let x = 0.25 * ahead + rng.random_range(-0.3..0.3) * ahead;
        DVec2::new(x.clamp(-hx * 0.85, hx * 0.85), z)
    };
    (0..people)
        .map(|i| {
            let mid = rng.random_range(far..near);
            let waypoints = vec![at(rng, near), at(rng, far), at(rng, mid)];
            Person::new(seed, i as u64, waypoints, area.duration, 0.2)
        })
        .collect()
}

/// Near-to-far walks across the room in front of the panning camera (at +z, looking to −z), so
/// people are seen from about 1.5 m to the far wall.
fn near_far_walkers(
    seed: u64,
    people: usize,
    area: &WalkArea,
    rng: &mut ChaCha8Rng,
) -> Vec<Person> {
    let (hx, hz) = (area.hx, area.hz);
    (0..people)
        .map(|i| {
            let x = |rng: &mut ChaCha8Rng| rng.random_range(-hx * 0.7..hx * 0.7);
            let waypoints = vec![
                DVec2::new(x(rng), hz * 0.55),
                DVec2::new(x(rng), -hz * 0.9),
                DVec2::new(x(rng), 0.0),
            ];
            Person::new(seed, i as u64, waypoints, area.duration, 0.2)
        })
        .collect()
}

/// Loops of 3–4 waypoints spread around the room centre, within a disc so that the orbiting
/// camera stays outside, and long walks.
fn looping_walkers(seed: u64, people: usize, area: &WalkArea, rng: &mut ChaCha8Rng) -> Vec<Person> {
    let r = DVec2::new(area.hx, area.hz)
        .min_element()
        .min(1.6)
        .min(area.inside_orbit);
    (0..people)
        .map(|i| {
            let (count, start): (usize, f64) =
                (rng.random_range(3..=4), rng.random_range(0.0..TAU));
            let waypoints = (0..count)
                .map(|k| {
                    let a = start + TAU * k as f64 / count as f64 + rng.random_range(-0.4..0.4);
                    DVec2::new(a.cos(), a.sin()) * r * rng.random_range(0.55..1.0)
                })
                .collect();
            Person::new(seed, i as u64, waypoints, area.duration, 0.35)
        })
        .collect()
}
