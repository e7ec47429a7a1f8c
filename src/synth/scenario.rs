//! Scenarios: how the camera moves and what the people do. They reproduce the three SLAM
//! ambiguities the paper names (§1, §3.2.3) and add scale: `orbit` (general handheld motion),
//! `pan` (rotation-dominant, a few cm of translation: depth ambiguity), `selfie` (one person
//! filling > 40 % of the frame, moving with the camera: dynamic ambiguity), `crowd` (3+ people
//! crossing), `long` (600+ frames). People walk (a gait whose phase follows the distance walked),
//! turn in place and stand with their arms moving; their feet stay on the floor.

use std::f64::consts::{PI, TAU};

use glam::{DMat3, DQuat, DVec2, DVec3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::noise::rng_for;
use super::scene::StaticScene;
use crate::core::Se3;

mod walkers;
use walkers::{WalkArea, walkers};

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scenario {
    Orbit,
    Pan,
    Selfie,
    Crowd,
    Long,
    /// A camera on a tripod: it neither turns nor moves while people walk in front of it.
    Static,
}

impl Scenario {
    pub const ALL: [Scenario; 6] = [
        Scenario::Orbit,
        Scenario::Pan,
        Scenario::Selfie,
        Scenario::Crowd,
        Scenario::Long,
        Scenario::Static,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Scenario::Orbit => "orbit",
            Scenario::Pan => "pan",
            Scenario::Selfie => "selfie",
            Scenario::Crowd => "crowd",
            Scenario::Long => "long",
            Scenario::Static => "static",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|x| x.name() == s)
    }

    pub fn default_frames(self) -> usize {
        match self {
            Scenario::Long => 600,
            _ => 120,
        }
    }

    pub fn default_people(self) -> usize {
        match self {
            Scenario::Orbit => 2,
            Scenario::Pan => 2,
            // The walker at arm's length, and someone in the background.
            Scenario::Selfie => 2,
            Scenario::Crowd => 4,
            Scenario::Long => 2,
            Scenario::Static => 2,
        }
    }
}

/// One segment of a person's schedule.
#[derive(Clone, Copy, Debug)]
enum Segment {
    Walk { from: DVec2, to: DVec2 },
    Turn { at: DVec2, from: f64, to: f64 },
    Stand { at: DVec2, heading: f64 },
}

/// What a person does over time.
#[derive(Clone, Debug)]
pub struct Person {
    pub betas: [f64; 10],
    /// Clothing colours (shirt, trousers) in linear RGB.
    pub colours: [glam::Vec3; 2],
    segments: Vec<(f64, f64, Segment)>,
    speed_m_s: f64,
}

/// A person's state at one instant.
#[derive(Clone, Copy, Debug)]
pub struct PersonState {
    /// Floor position (x, z).
    pub position: DVec2,
    /// Walking direction: the body's +z turned by `heading` about +y.
    pub heading: f64,
    /// Gait phase (radians) and amplitude (1 walking, ~0.3 turning, small standing).
    pub phase: f64,
    pub amplitude: f64,
}

const STRIDE_M: f64 = 1.35;
const TURN_S: f64 = 0.9;

fn heading_of(d: DVec2) -> f64 {
    d.x.atan2(d.y)
}

impl Person {
    /// Walks back and forth between waypoints, turning at each and sometimes standing.
    fn new(seed: u64, index: u64, waypoints: Vec<DVec2>, duration_s: f64, stand_prob: f64) -> Self {
        let mut rng = rng_for(seed, 0xB0D1, index, 0);
        let mut betas = [0.0; 10];
        for b in betas.iter_mut().take(4) {
            *b = rng.random_range(-1.2..1.2);
        }
        let palette = [
            [0.7, 0.15, 0.12],
            [0.12, 0.35, 0.7],
            [0.15, 0.55, 0.25],
            [0.85, 0.7, 0.15],
            [0.5, 0.2, 0.6],
            [0.9, 0.9, 0.88],
            [0.2, 0.2, 0.22],
        ];
        let colours = [
            palette[rng.random_range(0..palette.len())],
            palette[rng.random_range(0..palette.len())],
        ]
        .map(glam::Vec3::from_array);
        let speed = rng.random_range(0.9..1.35);
        let mut segments = Vec::new();
        let mut t = 0.0;
        let mut heading = heading_of(waypoints[1] - waypoints[0]);
        let mut k = 0;
        while t < duration_s + 1.0 {
            let (a, b) = (
                waypoints[k % waypoints.len()],
                waypoints[(k + 1) % waypoints.len()],
            );
            let target = heading_of(b - a);
            if (target - heading).abs() > 1e-6 {
                segments.push((
                    t,
                    TURN_S,
                    Segment::Turn {
                        at: a,
                        from: heading,
                        to: target,
                    },
                ));
                t += TURN_S;
            }
            if rng.random_bool(stand_prob) {
                let d = rng.random_range(0.8..2.0);
                segments.push((
                    t,
                    d,
                    Segment::Stand {
                        at: a,
                        heading: target,
                    },
                ));
                t += d;
            }
            let d = (b - a).length() / speed;
            segments.push((t, d, Segment::Walk { from: a, to: b }));
            t += d;
            heading = target;
            k += 1;
        }
        Self {
            betas,
            colours,
            segments,
            speed_m_s: speed,
        }
    }

    pub fn state(&self, t: f64) -> PersonState {
        let i = self
            .segments
            .partition_point(|s| s.0 <= t)
            .saturating_sub(1);
        let (start, dur, seg) = self.segments[i];
        let u = ((t - start) / dur).clamp(0.0, 1.0);
        // Distance-driven gait phase, continuous across segments.
        let walked: f64 = self.segments[..i]
            .iter()
            .map(|s| match s.2 {
                Segment::Walk { from, to } => (to - from).length(),
                _ => 0.0,
            })
            .sum();
        match seg {
            Segment::Walk { from, to } => {
                let d = (to - from).length() * u;
                PersonState {
                    position: from.lerp(to, u),
                    heading: heading_of(to - from),
                    phase: TAU * (walked + d) / STRIDE_M,
                    amplitude: 1.0,
                }
            }
            Segment::Turn { at, from, to } => {
                let mut delta = (to - from) % TAU;
                if delta > PI {
                    delta -= TAU;
                } else if delta < -PI {
                    delta += TAU;
                }
                let s = u * u * (3.0 - 2.0 * u);
                PersonState {
                    position: at,
                    heading: from + delta * s,
                    phase: TAU * walked / STRIDE_M + PI * u,
                    amplitude: 0.3,
                }
            }
            Segment::Stand { at, heading } => PersonState {
                position: at,
                heading,
                phase: TAU * walked / STRIDE_M + 1.5 * (t - start),
                amplitude: 0.12,
            },
        }
    }

    pub fn speed_m_s(&self) -> f64 {
        self.speed_m_s
    }
}

/// The whole motion of a scenario.
#[derive(Clone, Debug)]
pub struct Motion {
    pub people: Vec<Person>,
    pub world_from_cam: Vec<Se3>,
}

/// `world_from_cam` of a camera at `eye` looking at `target`, world y up, with `roll` radians.
pub fn look_at(eye: DVec3, target: DVec3, roll: f64) -> Se3 {
    let z = (target - eye).normalize();
    let x = z.cross(DVec3::Y).normalize();
    let y = z.cross(x);
    let r = DMat3::from_cols(x, y, z) * DMat3::from_rotation_z(roll);
    Se3::new(DQuat::from_mat3(&r), eye)
}

/// Smooth handheld wobble: a sum of a few sinusoids with random phases, unit amplitude.
fn wobble<R: Rng>(rng: &mut R) -> impl Fn(f64) -> DVec3 + use<R> {
    let terms: Vec<(DVec3, DVec3)> = (0..3)
        .map(|_| {
            (
                DVec3::new(
                    rng.random_range(0.3..1.4),
                    rng.random_range(0.3..1.4),
                    rng.random_range(0.3..1.4),
                ),
                DVec3::new(
                    rng.random_range(0.0..TAU),
                    rng.random_range(0.0..TAU),
                    rng.random_range(0.0..TAU),
                ),
            )
        })
        .collect();
    move |t| {
        terms
            .iter()
            .map(|(f, p)| {
                DVec3::new(
                    (f.x * TAU * t + p.x).sin(),
                    (f.y * TAU * t + p.y).sin(),
                    (f.z * TAU * t + p.z).sin(),
                )
            })
            .sum::<DVec3>()
            / 3.0
    }
}

/// The orbit radius, shrunk until the camera's arc keeps 0.6 m from every piece of furniture: a
/// handheld operator walks around a cabinet, not through it (a camera inside a box sees one
/// blurred face and no real video looks like that).
fn orbit_radius(mut radius: f64, sweep: f64, scene: &StaticScene) -> f64 {
    let clear = |r: f64| {
        (0..=64).all(|k| {
            let a = sweep * (k as f64 / 64.0 - 0.5) + PI / 2.0;
            let p = DVec2::new(r * a.cos(), r * a.sin());
            scene.obstacles.iter().all(|o| {
                let d = DVec2::new(
                    (o.min.x - p.x).max(p.x - o.max.x).max(0.0),
                    (o.min.z - p.y).max(p.y - o.max.z).max(0.0),
                );
                d.length() >= 0.6
            })
        })
    };
    while radius > 1.2 && !clear(radius) {
        radius -= 0.05;
    }
    radius
}

/// Where a camera operator aims at time `t`: the people's centroid on the floor, smoothed over
/// ±1 s (the room's centre when there is nobody).
fn people_centroid(persons: &[Person], t: f64, duration: f64) -> DVec3 {
    if persons.is_empty() {
        return DVec3::ZERO;
    }
    let samples = 9;
    let mut sum = DVec2::ZERO;
    for k in 0..samples {
        let tt = t + (k as f64 / (samples - 1) as f64 - 0.5) * 2.0;
        sum += persons
            .iter()
            .map(|p| p.state(tt.clamp(0.0, duration)).position)
            .sum::<DVec2>()
            / persons.len() as f64;
    }
    let c = sum / samples as f64;
    DVec3::new(c.x, 0.0, c.y)
}

/// The camera's path: an orbit (`orbit`: its radius and sweep), a pan from one spot, a tripod,
/// or a selfie at arm's length; handheld shake and aim drawn from `rng`.
fn camera_path(
    scenario: Scenario,
    frames: usize,
    fps: f64,
    persons: &[Person],
    orbit: Option<(f64, f64)>,
    scene: &StaticScene,
    rng: &mut ChaCha8Rng,
) -> Vec<Se3> {
    let duration = frames as f64 / fps;
    let shake = wobble(rng);
    let aim = wobble(rng);
    let centre = DVec3::ZERO;
    let centroid = |t: f64| people_centroid(persons, t, duration);
    (0..frames)
        .map(|f| {
            let t = f as f64 / fps;
            let u = if frames > 1 {
                f as f64 / (frames - 1) as f64
            } else {
                0.0
            };
            match scenario {
                Scenario::Orbit | Scenario::Crowd | Scenario::Long => {
                    let (radius, sweep) = orbit.unwrap_or((2.9, 0.55 * PI));
                    let a = sweep * (u - 0.5) + PI / 2.0;
                    let eye = centre
                        + DVec3::new(
                            radius * a.cos(),
                            1.55 + 0.08 * (0.7 * TAU * t).sin(),
                            radius * a.sin(),
                        )
                        + 0.03 * shake(t);
                    let target = 0.3 * centre
                        + 0.7 * centroid(t)
                        + DVec3::new(0.0, 1.0, 0.0)
                        + 0.2 * aim(t * 0.5);
                    look_at(eye, target, 0.02 * shake(t * 0.7).x)
                }
                Scenario::Pan => {
                    // Standing still, turning the camera: a few centimetres of translation only.
                    let eye = DVec3::new(0.0, 1.6, scene.size.z / 2.0 - 0.8) + 0.02 * shake(t);
                    let yaw = 0.7 * (TAU * t / duration.max(1.0) * 0.9).sin() + PI;
                    let pitch = -0.12 + 0.05 * aim(t).y;
                    let dir = DVec3::new(
                        yaw.sin() * pitch.cos(),
                        pitch.sin(),
                        yaw.cos() * pitch.cos(),
                    );
                    look_at(eye, eye + dir, 0.02 * shake(t * 0.5).z)
                }
                Scenario::Static => {
                    // Where pan's operator stands, on a tripod, looking a little down the room.
                    let eye = DVec3::new(0.0, 1.5, scene.size.z / 2.0 - 0.8);
                    let dir = DVec3::new(0.25f64.sin(), -0.12f64.sin(), -0.25f64.cos()).normalize();
                    look_at(eye, eye + dir, 0.0)
                }
                Scenario::Selfie => {
                    // Arm's length in front of the walker, facing them, moving with them.
                    let s = persons[0].state(t);
                    let fwd = DVec3::new(s.heading.sin(), 0.0, s.heading.cos());
                    let body = DVec3::new(s.position.x, 0.0, s.position.y);
                    let eye = body + fwd * 0.6 + DVec3::new(0.0, 1.4, 0.0) + 0.03 * shake(t);
                    let target = body + DVec3::new(0.0, 1.25, 0.0) + 0.05 * aim(t);
                    look_at(eye, target, 0.03 * shake(t * 0.6).y)
                }
            }
        })
        .collect()
}

/// Builds the people and the camera path of a scenario.
pub fn motion(
    scenario: Scenario,
    seed: u64,
    frames: usize,
    fps: f64,
    people: usize,
    scene: &StaticScene,
) -> Motion {
    let mut rng = rng_for(seed, 0xCA3E4A, scenario as u64, 0);
    let duration = frames as f64 / fps;
    let (hx, hz) = (scene.size.x / 2.0 - 1.3, scene.size.z / 2.0 - 1.3);
    // The orbiting camera's radius and sweep, decided first: people walk inside it with a metre to
    // spare, so nobody walks through the camera.
    let orbit = match scenario {
        Scenario::Orbit | Scenario::Crowd | Scenario::Long => {
            let (radius, sweep): (f64, f64) = match scenario {
                Scenario::Long => (3.0, 1.6 * PI),
                Scenario::Crowd => (3.4, 0.5 * PI),
                _ => (2.9, 0.55 * PI),
            };
            Some((
                orbit_radius(
                    radius.min(scene.size.x.min(scene.size.z) / 2.0 - 0.4),
                    sweep,
                    scene,
                ),
                sweep,
            ))
        }
        _ => None,
    };
    let inside_orbit = orbit.map_or(f64::INFINITY, |(r, _)| (r - 1.0).max(0.5));
    let area = WalkArea {
        hx,
        hz,
        inside_orbit,
        duration,
    };
    let persons = walkers(scenario, seed, people, &area, scene, &mut rng);
    let world_from_cam = camera_path(scenario, frames, fps, &persons, orbit, scene, &mut rng);
    Motion {
        people: persons,
        world_from_cam,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_points_the_optical_axis_at_the_target_with_y_down() {
        let eye = DVec3::new(0.0, 1.5, 3.0);
        let target = DVec3::new(0.0, 1.0, 0.0);
        let p = look_at(eye, target, 0.0);
        let fwd = p.transform_vector(DVec3::Z);
        assert!((fwd - (target - eye).normalize()).length() < 1e-9, "{fwd}");
        // Image down (+y) is world down (−y) for a level camera.
        assert!(p.transform_vector(DVec3::Y).y < -0.9);
        // The target projects onto the principal point.
        let t = p.inverse().transform_point(target);
        assert!(t.x.abs() < 1e-9 && t.y.abs() < 1e-9 && t.z > 0.0);
    }
}
