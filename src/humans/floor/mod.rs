//! The floor from the people (issue #20; the paper's premise, §3.2, that humans calibrate the
//! scene, taken to its simplest geometry): where no depth network measures the scene, the placed
//! bodies still stand on it. Each frame's lower foot, when it is nearly still, is a contact (its
//! sole: the mean of the foot's lowest vertices, smoothed over a quarter second); a robust plane
//! through every person's contacts (RANSAC, then least squares on the inliers) is the floor, its
//! normal the up direction.
//!
//! The plane is fitted as a height field over the people's mean upright direction u, with a
//! height offset δ_p per person: minimise Σ (h_i − a·x_i − b·y_i − c − δ_p(i))² / σ_h² +
//! Σ δ_p² / σ_δ² + (a² + b²) / σ_u². The offsets are what a monocular body estimate does: its
//! distance is off by a few per cent for a whole track (size and distance trade off), which puts
//! all of that person's feet a few centimetres too high or too low; without them two such people
//! standing a metre apart tilt the floor by degrees. So the slopes come from each person's own
//! path and from the prior, and the common height c from the people together. One person walking a
//! straight line fixes the slope along it and nothing across it; the prior then keeps the normal
//! on the bodies' upright direction (σ_u ≈ 3°, how far a walker's mean torso leans). A RANSAC over
//! all contacts first finds the dominant plane; a person whose contacts are mostly off it (on a
//! bed, a stair) is named, not fitted. Where a measured scene gives a better tilt (its floor plane,
//! src/scene/support.rs), `PeopleFloor::with_scene_tilt` fits the same contacts again with the
//! slope prior centred on the scene's normal, tightly: the tilt is the scene's, the height the
//! people's.

use glam::DVec3;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::body::BodyModel;
use crate::core::world::{FloorReport, TrackFloor};
use crate::core::{BodyTrack, Se3, median};

use super::contact::{foot_vertices, up_from_bodies};

/// Where the world's floor comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum FloorSource {
    /// The people's foot contacts: a gravity-aligned world with the floor at y = 0.
    #[default]
    People,
    /// No floor: the SLAM world (frame 0's camera) is kept.
    None,
}

/// How contacts are found and the plane is fitted (`place.floor_*`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FloorFit {
    /// A contact is within this of the plane, metres.
    pub inlier_m: f64,
    /// Fewer contacts than this give no floor.
    pub min_contacts: usize,
    /// A lower foot whose height changes faster than this is no contact, m/s.
    pub max_rise_m_s: f64,
    pub fps: f64,
}

/// A foot on the floor: its sole in the world, which track and frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Contact {
    pub track: u32,
    pub frame: usize,
    pub sole: DVec3,
}

/// How many of a foot's lowest vertices make its sole point.
const SOLE_VERTICES: usize = 8;
/// The slope prior's spread: how far the people's mean upright direction is from gravity, rad.
const UPRIGHT_SIGMA_RAD: f64 = 0.052;
/// The slope prior's spread about a measured scene plane's normal, rad (0.5°): thousands of floor
/// points leave the SLAM's own drift as its error; on the orbit, selfie and crowd runs of
/// docs/BENCH.md's floor table that a throwaway script checked, the keyframe grids' plane was
/// 0.03–1.0° from the true floor with the depth prior (up to 1.9° without it).
const SCENE_SLOPE_SIGMA_RAD: f64 = 0.0087;
/// A contact's height noise after its local fit, metres (the inliers' rms is 2–3 cm).
const CONTACT_SIGMA_M: f64 = 0.03;
/// Spread of a person's height offset above the common floor, metres: a monocular body's
/// distance is off by a few per cent for all its frames (its size and its distance trade off), so
/// its feet sit that share of the camera's height too low or too high.
const PERSON_OFFSET_SIGMA_M: f64 = 0.05;
/// A person whose contacts are further than this from the dominant plane (median) stands on
/// something else.
const OFF_FLOOR_M: f64 = 0.15;
/// A RANSAC hypothesis tilted more than this from the people's upright is no floor, rad.
const MAX_TILT_RAD: f64 = 0.35;
const RANSAC_ROUNDS: usize = 400;
/// A track is named off the floor when fewer than this share of its contacts are inliers.
const OUTLIER_TRACK_SHARE: f64 = 0.5;

/// Every track's contacts (observed frames only: interpolated ones are guesses). A frame's lower
/// foot along `up` is the one standing in a walk (the swing foot is above it); per-frame bodies
/// jitter by decimetres (a monocular HMR's depth), so each foot's sole is a local linear fit over
/// ±[`WINDOW_S`] (the fitted height at the frame and the window's mean position across `up`), and
/// the lower of the two fits is the contact. Taking the lower foot frame by frame before the fit
/// would bias the floor low: the lower of two feet on the floor that each jitter by σ lies
/// σ / √π ≈ 0.56 σ below it on average (a standing person). A frame whose fitted height
/// changes faster than `max_rise_m_s` (a jump, climbing, a fall of the estimate) is no contact.
pub fn contacts(
    model: &BodyModel,
    tracks: &[BodyTrack],
    up: DVec3,
    fit: &FloorFit,
) -> Vec<Contact> {
    let feet = foot_vertices(model);
    let half = (WINDOW_S * fit.fps).round().max(1.0) as usize;
    let mut out = Vec::new();
    for t in tracks {
        let observed: Vec<usize> = (0..t.len())
            .filter(|&i| !t.interpolated.get(i).copied().unwrap_or(false))
            .collect();
        // One posed mesh at a time: a long track's meshes together would not fit in memory.
        let soles: Vec<[DVec3; 2]> = observed
            .par_iter()
            .map(|&i| {
                let v = model.forward(&t.params[i], false).vertices;
                [0, 1].map(|side| sole(&v, &feet[side], up))
            })
            .collect();
        let frames: Vec<usize> = observed.iter().map(|&i| t.frame_ids[i]).collect();
        for k in 0..soles.len() {
            // Frame ids increase: the window is a contiguous run around k.
            let first = frames.partition_point(|&f| f + half < frames[k]);
            let end = frames.partition_point(|&f| f <= frames[k] + half);
            let lower = [0, 1]
                .into_iter()
                .filter_map(|side| {
                    let window: Vec<(f64, DVec3)> = (first..end)
                        .filter(|&j| soles[j][side].is_finite())
                        .map(|j| {
                            (
                                (frames[j] as f64 - frames[k] as f64) / fit.fps.max(1e-6),
                                soles[j][side],
                            )
                        })
                        .collect();
                    if window.len() <= half {
                        return None;
                    }
                    let (height, rate) = line_fit(window.iter().map(|(dt, p)| (*dt, up.dot(*p))))?;
                    let mean = window.iter().map(|(_, p)| *p).sum::<DVec3>() / window.len() as f64;
                    Some((height, rate, mean))
                })
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let Some((height, rate, mean)) = lower else {
                continue;
            };
            if rate.abs() > fit.max_rise_m_s {
                continue;
            }
            out.push(Contact {
                track: t.id,
                frame: frames[k],
                sole: mean + up * (height - up.dot(mean)),
            });
        }
    }
    out
}

/// Half the window of a contact's local fit, seconds.
const WINDOW_S: f64 = 0.25;

/// Least-squares line y = a + b x: (a, b).
fn line_fit(xy: impl Iterator<Item = (f64, f64)>) -> Option<(f64, f64)> {
    let (mut n, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (x, y) in xy {
        n += 1.0;
        sx += x;
        sy += y;
        sxx += x * x;
        sxy += x * y;
    }
    let det = n * sxx - sx * sx;
    if n < 2.0 || det.abs() < 1e-12 {
        return None;
    }
    let b = (n * sxy - sx * sy) / det;
    Some(((sy - b * sx) / n, b))
}

/// The mean of a foot's lowest vertices along `up`.
pub(super) fn sole(vertices: &[DVec3], foot: &[usize], up: DVec3) -> DVec3 {
    let mut v: Vec<DVec3> = foot
        .iter()
        .filter_map(|&i| vertices.get(i).copied())
        .collect();
    v.sort_by(|a, b| up.dot(*a).total_cmp(&up.dot(*b)));
    v.truncate(SOLE_VERTICES);
    v.iter().sum::<DVec3>() / v.len().max(1) as f64
}

/// A plane { x : n · x = h } with n unit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    pub normal: DVec3,
    pub height: f64,
}

impl Plane {
    pub fn distance(&self, p: DVec3) -> f64 {
        self.normal.dot(p) - self.height
    }
}

/// The ridge-regularised height field through `points` over `up` (module header), as a plane.
fn ridge_plane(points: &[DVec3], up: DVec3, weight: f64) -> Option<Plane> {
    let e1 = up.any_orthonormal_vector();
    let e2 = up.cross(e1);
    let n = points.len() as f64;
    if n < 1.0 {
        return None;
    }
    // Centred coordinates decouple the offset from the slopes.
    let mean = points.iter().sum::<DVec3>() / n;
    let (mut sxx, mut sxy, mut syy, mut sxh, mut syh) = (weight, 0.0, weight, 0.0, 0.0);
    for p in points {
        let d = *p - mean;
        let (x, y, h) = (e1.dot(d), e2.dot(d), up.dot(d));
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
        sxh += x * h;
        syh += y * h;
    }
    let det = sxx * syy - sxy * sxy;
    if det.abs() < 1e-18 {
        return None;
    }
    let a = (syy * sxh - sxy * syh) / det;
    let b = (sxx * syh - sxy * sxh) / det;
    // h − h̄ = a x + b y  ⇔  (u − a e1 − b e2) · (p − p̄) = 0.
    let normal = (up - a * e1 - b * e2).try_normalize()?;
    Some(Plane {
        normal,
        height: normal.dot(mean),
    })
}

fn slope_weight(count: usize, slope_sigma_rad: f64) -> f64 {
    count as f64 * (CONTACT_SIGMA_M / slope_sigma_rad).powi(2)
}

/// The floor through `contacts` (RANSAC over ridge fits of three for the dominant plane, then the
/// fit with a height offset per person over the people on it, three times, re-selecting the
/// inliers), its slopes drawn to `up` with a prior of spread `slope_sigma_rad`, or `None` with too
/// few contacts or no hypothesis near `up`. The flags say which contacts the final fit used.
pub fn fit_plane(
    contacts: &[Contact],
    up: DVec3,
    slope_sigma_rad: f64,
    fit: &FloorFit,
) -> Option<(Plane, Vec<bool>)> {
    if contacts.len() < fit.min_contacts.max(3) {
        return None;
    }
    let points: Vec<DVec3> = contacts.iter().map(|c| c.sole).collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(20);
    let mut best: Option<(usize, f64, Plane)> = None;
    for _ in 0..RANSAC_ROUNDS {
        let sample: Vec<DVec3> = (0..3)
            .map(|_| points[rng.random_range(0..points.len())])
            .collect();
        let Some(plane) = ridge_plane(&sample, up, slope_weight(3, slope_sigma_rad)) else {
            continue;
        };
        if plane.normal.angle_between(up) > MAX_TILT_RAD {
            continue;
        }
        let mut count = 0;
        let mut cost = 0.0;
        for p in &points {
            let d = plane.distance(*p).abs();
            if d <= fit.inlier_m {
                count += 1;
                cost += d * d;
            }
        }
        if best
            .as_ref()
            .is_none_or(|(c, e, _)| count > *c || (count == *c && cost < *e))
        {
            best = Some((count, cost, plane));
        }
    }
    let (_, _, dominant) = best?;
    // The people standing on the dominant plane; the others stand on something (a bed, a stair).
    let on_floor: std::collections::HashSet<u32> = tracks_of(contacts)
        .into_iter()
        .filter(|&t| {
            median(
                contacts
                    .iter()
                    .filter(|c| c.track == t)
                    .map(|c| dominant.distance(c.sole))
                    .collect(),
            )
            .is_some_and(|h| h.abs() <= OFF_FLOOR_M)
        })
        .collect();
    let mut used: Vec<bool> = contacts
        .iter()
        .map(|c| on_floor.contains(&c.track) && dominant.distance(c.sole).abs() <= OFF_FLOOR_M)
        .collect();
    let mut plane = dominant;
    for _ in 0..3 {
        let (p, offsets) = offset_plane(contacts, &used, up, slope_sigma_rad, fit)?;
        plane = p;
        used = contacts
            .iter()
            .map(|c| {
                offsets.get(&c.track).is_some_and(|o| {
                    on_floor.contains(&c.track)
                        && (plane.distance(c.sole) - o).abs() <= fit.inlier_m
                })
            })
            .collect();
    }
    (used.iter().filter(|i| **i).count() >= fit.min_contacts.max(3)).then_some((plane, used))
}

fn tracks_of<'a>(contacts: impl IntoIterator<Item = &'a Contact>) -> Vec<u32> {
    let mut t: Vec<u32> = contacts.into_iter().map(|c| c.track).collect();
    t.sort_unstable();
    t.dedup();
    t
}

/// The floor with a height offset per person (module header): weighted least squares for
/// (a, b, c, δ_1 … δ_T) over the `used` contacts, with the slope prior of spread
/// `slope_sigma_rad` about `up` and the offsets' prior of [`PERSON_OFFSET_SIGMA_M`]; contacts
/// sharing their local fit's window count together as one. The plane, and each person's offset
/// above it.
fn offset_plane(
    contacts: &[Contact],
    used: &[bool],
    up: DVec3,
    slope_sigma_rad: f64,
    fit: &FloorFit,
) -> Option<(Plane, std::collections::HashMap<u32, f64>)> {
    let chosen: Vec<&Contact> = contacts
        .iter()
        .zip(used)
        .filter(|(_, u)| **u)
        .map(|(c, _)| c)
        .collect();
    if chosen.len() < 3 {
        return None;
    }
    let tracks = tracks_of(chosen.iter().copied());
    let index = |t: u32| tracks.binary_search(&t).ok();
    let e1 = up.any_orthonormal_vector();
    let e2 = up.cross(e1);
    let mean = chosen.iter().map(|c| c.sole).sum::<DVec3>() / chosen.len() as f64;
    let dim = 3 + tracks.len();
    let window = 2.0 * (WINDOW_S * fit.fps).round().max(1.0) + 1.0;
    let w = 1.0 / (CONTACT_SIGMA_M * CONTACT_SIGMA_M * window);
    let mut a = faer::Mat::<f64>::zeros(dim, dim);
    let mut rhs = faer::Mat::<f64>::zeros(dim, 1);
    for c in &chosen {
        let d = c.sole - mean;
        let (x, y, h) = (e1.dot(d), e2.dot(d), up.dot(d));
        let k = 3 + index(c.track)?;
        let f = [(0, x), (1, y), (2, 1.0), (k, 1.0)];
        for &(i, fi) in &f {
            rhs[(i, 0)] += w * fi * h;
            for &(j, fj) in &f {
                a[(i, j)] += w * fi * fj;
            }
        }
    }
    for i in 0..2 {
        a[(i, i)] += 1.0 / (slope_sigma_rad * slope_sigma_rad);
    }
    for i in 3..dim {
        a[(i, i)] += 1.0 / (PERSON_OFFSET_SIGMA_M * PERSON_OFFSET_SIGMA_M);
    }
    use faer::linalg::solvers::Solve;
    let x = a.llt(faer::Side::Lower).ok()?.solve(&rhs);
    let (slope_a, slope_b, c) = (x[(0, 0)], x[(1, 0)], x[(2, 0)]);
    let normal = (up - slope_a * e1 - slope_b * e2).try_normalize()?;
    let plane = Plane {
        normal,
        height: normal.dot(mean + up * c),
    };
    let offsets = tracks
        .iter()
        .enumerate()
        .map(|(i, &t)| (t, x[(3 + i, 0)] * normal.dot(up)))
        .collect();
    plane.normal.is_finite().then_some((plane, offsets))
}

/// The people's floor before it is reported: the contacts it was fitted to, so that it can be
/// fitted again with the tilt of a measured scene plane ([`PeopleFloor::with_scene_tilt`]).
#[derive(Clone, Debug)]
pub struct PeopleFloor {
    /// The bodies' mean upright direction.
    up: DVec3,
    contacts: Vec<Contact>,
    plane: Plane,
    inliers: Vec<bool>,
}

/// The floor of world-frame `tracks`, or why there is none (the people's contacts alone).
pub fn people_floor(
    model: &BodyModel,
    tracks: &[BodyTrack],
    fit: &FloorFit,
) -> Result<PeopleFloor, String> {
    let Some(up) = up_from_bodies(model, tracks) else {
        return Err("nobody in the video: no floor from people".into());
    };
    let contacts = contacts(model, tracks, up, fit);
    let Some((plane, inliers)) = fit_plane(&contacts, up, UPRIGHT_SIGMA_RAD, fit) else {
        return Err(format!(
            "{} foot contacts of {} people agree on no floor (at least {} within {:.0} cm are needed)",
            contacts.len(),
            tracks.len(),
            fit.min_contacts,
            100.0 * fit.inlier_m
        ));
    };
    Ok(PeopleFloor {
        up,
        contacts,
        plane,
        inliers,
    })
}

impl PeopleFloor {
    pub fn plane(&self) -> Plane {
        self.plane
    }

    /// The floor fitted to the same contacts with its slopes drawn to a measured scene plane's
    /// `normal` (spread [`SCENE_SLOPE_SIGMA_RAD`]) instead of the bodies' upright: the tilt is
    /// the scene's, the height and each person's offset still the contacts'. The scene's height
    /// is not taken: it carries the SLAM's scale error (a few per cent of the camera's height),
    /// where the bodies' feet carry only their own depth error. `None` where the contacts agree on
    /// no plane with that tilt.
    pub fn with_scene_tilt(&self, normal: DVec3, fit: &FloorFit) -> Option<PeopleFloor> {
        let (plane, inliers) = fit_plane(&self.contacts, normal, SCENE_SLOPE_SIGMA_RAD, fit)?;
        Some(PeopleFloor {
            plane,
            inliers,
            ..self.clone()
        })
    }

    /// The report of this floor for `tracks` (those it was fitted to), seen from the first
    /// camera `slam_from_cam0`.
    pub fn report(
        &self,
        model: &BodyModel,
        tracks: &[BodyTrack],
        slam_from_cam0: &Se3,
    ) -> FloorReport {
        let (plane, found, inliers) = (self.plane, &self.contacts, &self.inliers);
        let inside: Vec<f64> = found
            .iter()
            .zip(inliers)
            .filter(|(_, i)| **i)
            .map(|(c, _)| plane.distance(c.sole).powi(2))
            .collect();
        let mut per_track = tracks
            .iter()
            .map(|t| {
                let mine: Vec<(f64, bool)> = found
                    .iter()
                    .zip(inliers)
                    .filter(|(c, _)| c.track == t.id)
                    .map(|(c, i)| (plane.distance(c.sole), *i))
                    .collect();
                let n_in = mine.iter().filter(|(_, i)| *i).count();
                TrackFloor {
                    id: t.id,
                    contacts: mine.len(),
                    inliers: n_in,
                    median_height_m: median(mine.iter().map(|(d, _)| *d).collect()).unwrap_or(0.0),
                    outlier: !mine.is_empty()
                        && (n_in as f64) < OUTLIER_TRACK_SHARE * mine.len() as f64,
                }
            })
            .collect::<Vec<TrackFloor>>();
        // A person is off the floor only against others on it; when nobody agrees with the
        // plane, the contacts are not on one plane at all (describe says so).
        if per_track.iter().all(|t| t.outlier || t.contacts == 0) {
            for t in per_track.iter_mut() {
                t.outlier = false;
            }
        }
        let statures = tracks
            .iter()
            .filter_map(|t| median(t.params.iter().map(|p| model.stature(&p.betas)).collect()))
            .collect();
        FloorReport {
            normal_in_slam: plane.normal.to_array(),
            height_in_slam: plane.height,
            contacts: found.len(),
            inliers: inside.len(),
            rmse_m: (inside.iter().sum::<f64>() / inside.len().max(1) as f64).sqrt(),
            tilt_from_people_deg: plane.normal.angle_between(self.up).to_degrees(),
            camera_height_m: plane.distance(slam_from_cam0.translation),
            people_stature_m: median(statures),
            tracks: per_track,
            scene: None,
        }
    }
}

/// The user's line about the floor: which people are off it.
pub fn describe(floor: &FloorReport) -> String {
    let mut s = format!(
        "floor from {} of {} foot contacts (rms {:.1} cm); first camera {:.2} m above it",
        floor.inliers,
        floor.contacts,
        100.0 * floor.rmse_m,
        floor.camera_height_m
    );
    if let Some(h) = floor.people_stature_m {
        s.push_str(&format!(", people's median stature {h:.2} m"));
    }
    if (floor.inliers as f64) < OUTLIER_TRACK_SHARE * floor.contacts as f64 {
        s.push_str(&format!(
            "; WARNING: only {} of {} contacts lie on one plane: the camera's path (SLAM) bends the people's path, or the ground is not flat",
            floor.inliers, floor.contacts
        ));
    }
    for t in floor.tracks.iter().filter(|t| t.outlier) {
        s.push_str(&format!(
            "; person {} stands off it ({} of {} contacts within the floor, median {:+.2} m: a bed, stairs, a chair?)",
            t.id, t.inliers, t.contacts, t.median_height_m
        ));
    }
    if let Some(c) = &floor.scene {
        s.push_str("; ");
        s.push_str(&c.why);
    }
    s
}

#[cfg(test)]
mod tests;
