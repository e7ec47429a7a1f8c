//! BVH (Biovision Hierarchy) writer, the skeleton-only format that mocap and retargeting tools
//! read: per track the body model's joint tree (SMPL's 24 joints for the bundled model) with each
//! joint's OFFSET from its parent in the track's rest pose J(β̄), and one MOTION row per exported
//! frame holding the pelvis position J_0(β̄) + Γ_t and every joint's local rotation (Φ_t for the
//! pelvis, θ_t below, §3.1.2) as Euler angles. The tree and rotations are the [`Rig`]'s, in the
//! exported +Y-up frame, so the skeleton poses exactly as the glTF and USD skins do.
//!
//! Conventions (docs/EXPORT.md): metres; channels `Zrotation Xrotation Yrotation` (R = R_z R_x R_y,
//! the order most BVH tools write), degrees, unwrapped over the frames so that no angle jumps by
//! 360°; the pelvis also has `Xposition Yposition Zposition`, absolute (its OFFSET is its rest
//! position, as importers expect). BVH has no visibility, so frames where a track is absent repeat
//! its nearest earlier pose (before its first frame: its first pose), and every file has one row per
//! exported frame: all tracks' files line up with each other and with the glTF/USD timeline.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use glam::{DQuat, DVec3, EulerRot};

use super::rig::{Rig, RigKey};
use super::{ExportError, Scene, per_track_path, write_error};
use crate::io::atomic;

/// The Euler order of the rotation channels: R = R_z(a) R_x(b) R_y(c).
const ORDER: EulerRot = EulerRot::ZXY;

/// One track: `path`; several: `<stem>_person_NN.bvh` beside it.
pub fn write(scene: &Scene, rigs: &[Rig], path: &Path) -> Result<Vec<PathBuf>, ExportError> {
    if rigs.is_empty() {
        return Err(ExportError::Invalid(
            "the scene has no body tracks to export as BVH".into(),
        ));
    }
    let mut files = Vec::new();
    for rig in rigs {
        let p = per_track_path(path, rigs.len(), rig.id);
        atomic::write_bytes(&p, document(scene, rig).as_bytes()).map_err(write_error(&p))?;
        files.push(p);
    }
    Ok(files)
}

/// The whole file of one track.
pub fn document(scene: &Scene, rig: &Rig) -> String {
    let mut out = String::with_capacity(4096 + scene.frames.len() * rig.parents.len() * 40);
    out.push_str("HIERARCHY\n");
    // MOTION rows list the channels in the order the hierarchy declares the joints (depth first),
    // not in the model's joint order.
    let mut order = Vec::with_capacity(rig.parents.len());
    hierarchy(&mut out, rig, 0, 0, &mut order);
    let _ = writeln!(
        out,
        "MOTION\nFrames: {}\nFrame Time: {:.8}",
        scene.frames.len(),
        1.0 / scene.fps
    );
    let mut previous: Option<Vec<[f64; 3]>> = None;
    for f in scene.frames.clone() {
        let Some(key) = key_at(&rig.keys, f) else {
            break;
        };
        let angles: Vec<[f64; 3]> = order
            .iter()
            .enumerate()
            .map(|(i, &j)| {
                let a = euler_degrees(key.rotations[j]);
                match &previous {
                    Some(p) => unwrap(a, p[i]),
                    None => a,
                }
            })
            .collect();
        let p = key.root_translation;
        let _ = write!(out, "{} {} {}", num(p.x), num(p.y), num(p.z));
        for a in &angles {
            let _ = write!(out, " {} {} {}", num(a[0]), num(a[1]), num(a[2]));
        }
        out.push('\n');
        previous = Some(angles);
    }
    out
}

/// Writes joint `j`'s subtree and appends its joints to `order` as they are declared.
fn hierarchy(out: &mut String, rig: &Rig, j: usize, depth: usize, order: &mut Vec<usize>) {
    order.push(j);
    let pad = "  ".repeat(depth);
    let o = rig.rest_local_translation(j);
    if depth == 0 {
        let _ = writeln!(out, "ROOT {}", rig.joint_names[j]);
    } else {
        let _ = writeln!(out, "{pad}JOINT {}", rig.joint_names[j]);
    }
    let _ = writeln!(
        out,
        "{pad}{{\n{pad}  OFFSET {} {} {}",
        num(o.x),
        num(o.y),
        num(o.z)
    );
    if depth == 0 {
        let _ = writeln!(
            out,
            "{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"
        );
    } else {
        let _ = writeln!(out, "{pad}  CHANNELS 3 Zrotation Xrotation Yrotation");
    }
    let children: Vec<usize> = rig.children(j).collect();
    for &c in &children {
        hierarchy(out, rig, c, depth + 1, order);
    }
    if children.is_empty() {
        // Importers draw a leaf's bone towards its End Site: carry the bone from its parent on by
        // half its length (straight up for a lone root).
        let tip = if depth == 0 { DVec3::Y * 0.1 } else { 0.5 * o };
        let _ = writeln!(
            out,
            "{pad}  End Site\n{pad}  {{\n{pad}    OFFSET {} {} {}\n{pad}  }}",
            num(tip.x),
            num(tip.y),
            num(tip.z)
        );
    }
    let _ = writeln!(out, "{pad}}}");
}

/// Six decimals (µm, µ°), without the `-0.000000` of values that round to zero.
fn num(v: f64) -> String {
    let s = format!("{v:.6}");
    if s.trim_start_matches('-')
        .bytes()
        .all(|b| b == b'0' || b == b'.')
    {
        "0.000000".into()
    } else {
        s
    }
}

/// The key shown at frame `f`: the latest at or before it, else the first.
fn key_at(keys: &[RigKey], f: usize) -> Option<&RigKey> {
    match keys.binary_search_by_key(&f, |k| k.frame) {
        Ok(i) => keys.get(i),
        Err(0) => keys.first(),
        Err(i) => keys.get(i - 1),
    }
}

/// (z, x, y) in degrees with R = R_z R_x R_y.
pub fn euler_degrees(q: DQuat) -> [f64; 3] {
    let (a, b, c) = q.normalize().to_euler(ORDER);
    [a.to_degrees(), b.to_degrees(), c.to_degrees()]
}

/// Each angle moved by whole turns to lie within 180° of the previous frame's.
fn unwrap(a: [f64; 3], previous: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|i| a[i] + 360.0 * ((previous[i] - a[i]) / 360.0).round())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn from_degrees(a: [f64; 3]) -> DQuat {
        DQuat::from_rotation_z(a[0].to_radians())
            * DQuat::from_rotation_x(a[1].to_radians())
            * DQuat::from_rotation_y(a[2].to_radians())
    }

    #[test]
    fn euler_angles_rebuild_the_rotation_as_rz_rx_ry() {
        // Random rotations and the gimbal-locked ones (x = ±90°) all come back to 1e-9 rad.
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut qs: Vec<DQuat> = (0..2000)
            .map(|_| {
                let axis = DVec3::new(next() - 0.5, next() - 0.5, next() - 0.5).normalize();
                DQuat::from_axis_angle(axis, std::f64::consts::TAU * next())
            })
            .collect();
        qs.push(from_degrees([30.0, 90.0, 10.0]));
        qs.push(from_degrees([-70.0, -90.0, 45.0]));
        for q in qs {
            let back = from_degrees(euler_degrees(q));
            // q and −q are one rotation.
            let angle = 2.0 * back.dot(q).abs().min(1.0).acos();
            assert!(angle < 1e-7, "{q:?} came back as {back:?}");
        }
    }

    #[test]
    fn unwrapping_keeps_the_rotation_and_removes_turns() {
        let a = unwrap([-179.0, 10.0, 181.0], [179.0, 10.0, -179.0]);
        assert_eq!(a, [181.0, 10.0, -179.0]);
    }
}
