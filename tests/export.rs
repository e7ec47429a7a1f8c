//! `synchmr export`: what the files hold, read back with independent readers (the `gltf` crate,
//! a hand parser for PLY, our TUM/npz readers) against the sequence's ground truth, and the
//! errors a user sees. The format checkers and the skinning round trips (glTF-Validator,
//! usd-core) run in tools/check_exports.py, called by `make test`.
#![allow(
    clippy::too_many_lines,
    reason = "each test is one scenario, read top to bottom: setup, action, every check"
)]

use std::path::Path;
use std::process::Command;

use synchmr::export::{ExportOptions, Format, Scene, export};
use synchmr::io::bodies::read_track;
use synchmr::io::folders::Sequence;
use synchmr::io::tum::read_tum;
use synchmr::synth::{Scenario, SynthOptions, generate};

fn sequence(dir: &Path, scenario: Scenario, frames: usize) -> Sequence {
    let mut o = SynthOptions::new(scenario, 3);
    o.frames = frames;
    o.width = 96;
    o.height = 72;
    generate(o, dir, &|_, _| {}).unwrap();
    Sequence::open(dir).unwrap()
}

#[test]
fn gltf_holds_one_skin_per_track_an_animated_camera_and_the_cloud() {
    let dir = tempfile::tempdir().unwrap();
    let seq = sequence(&dir.path().join("seq"), Scenario::Crowd, 12);
    let opts = ExportOptions {
        frames: Some(2..12),
        frusta_every: 5,
        ..Default::default()
    };
    let scene = Scene::from_ground_truth(&seq, &opts).unwrap();
    let truth = seq.gt_bodies_world().unwrap();
    assert_eq!(scene.tracks.len(), truth.len());
    let path = dir.path().join("crowd.glb");
    let summary = export(&scene, Format::Glb, &path).unwrap();
    assert_eq!((summary.frames, summary.tracks), (10, truth.len()));
    assert_eq!(
        summary.max_shape_deviation_m, 0.0,
        "ground-truth tracks keep one shape"
    );

    let glb = gltf::Gltf::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    let buffers = [glb.blob.clone().unwrap()];
    let doc = glb.document;
    assert_eq!(doc.skins().count(), truth.len());
    for skin in doc.skins() {
        assert_eq!(skin.joints().count(), 24);
        let reader = skin.reader(|b| Some(&buffers[b.index()][..]));
        let ibm: Vec<_> = reader.read_inverse_bind_matrices().unwrap().collect();
        assert_eq!(ibm.len(), 24);
        // Inverse bind matrices are pure translations by −J_k.
        assert!(
            ibm.iter()
                .all(|m| m[0][0] == 1.0 && m[1][1] == 1.0 && m[2][2] == 1.0 && m[0][1] == 0.0)
        );
    }
    let anim = doc.animations().next().unwrap();
    let times: Vec<f32> = anim
        .channels()
        .flat_map(|c| {
            c.reader(|b| Some(&buffers[b.index()][..]))
                .read_inputs()
                .unwrap()
                .collect::<Vec<_>>()
        })
        .collect();
    let last = times.iter().copied().fold(0.0f32, f32::max);
    assert!(
        (last - 9.0 / 30.0).abs() < 1e-6,
        "the 10 exported frames span 9/30 s, got {last}"
    );
    let cam = doc.cameras().next().unwrap();
    let gltf::camera::Projection::Perspective(p) = cam.projection() else {
        panic!("perspective camera")
    };
    let k = seq.intrinsics();
    assert!((p.yfov() as f64 - 2.0 * (k.height as f64 / (2.0 * k.fy)).atan()).abs() < 1e-6);
    let modes: Vec<_> = doc
        .meshes()
        .map(|m| m.primitives().next().unwrap().mode())
        .collect();
    assert!(
        modes.contains(&gltf::mesh::Mode::Points)
            && modes.contains(&gltf::mesh::Mode::LineStrip)
            && modes.contains(&gltf::mesh::Mode::Lines)
    );
    let cloud = doc
        .meshes()
        .find(|m| m.name() == Some("scene_cloud"))
        .unwrap();
    let prim = cloud.primitives().next().unwrap();
    let n = prim
        .reader(|b| Some(&buffers[b.index()][..]))
        .read_positions()
        .unwrap()
        .count();
    assert_eq!(n, scene.cloud.len());
    assert!(n > 1000, "the fused cloud has {n} points");
}

#[test]
fn ply_tum_and_npz_carry_the_truth_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let seq = sequence(&dir.path().join("seq"), Scenario::Orbit, 8);
    let scene = Scene::from_ground_truth(&seq, &ExportOptions::default()).unwrap();

    let ply = dir.path().join("cloud.ply");
    export(&scene, Format::Ply, &ply).unwrap();
    let bytes = std::fs::read(&ply).unwrap();
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11;
    let header = std::str::from_utf8(&bytes[..end]).unwrap();
    assert!(header.starts_with("ply\nformat binary_little_endian 1.0\n"));
    let n: usize = header
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(n, scene.cloud.len());
    assert_eq!(bytes.len() - end, n * 15);
    let rec = &bytes[end + 15 * (n / 2)..end + 15 * (n / 2) + 15];
    let x = f32::from_le_bytes(rec[0..4].try_into().unwrap());
    assert_eq!(x, scene.cloud.points_in_world[n / 2].x);
    assert_eq!(&rec[12..15], &scene.cloud.rgb[n / 2]);
    // Every cloud point lies on the static scene: its distance to the camera of some frame's
    // depth is what the truth says (spot check: inside the room).
    assert!(
        scene
            .cloud
            .points_in_world
            .iter()
            .all(|p| p.y > -0.05 && p.y < 6.0),
        "points below the floor or above the ceiling"
    );

    let tum = dir.path().join("cameras.tum");
    export(&scene, Format::Tum, &tum).unwrap();
    let a = read_tum(&tum).unwrap();
    let b = seq.gt_cameras().unwrap();
    assert_eq!(a.len(), b.len());
    for (x, y) in a.world_from_cam.iter().zip(&b.world_from_cam) {
        assert!(
            (x.translation - y.translation).length() < 1e-6
                && x.rotation.angle_between(y.rotation) < 1e-6
        );
    }

    let npz = dir.path().join("bodies.npz");
    let s = export(&scene, Format::Npz, &npz).unwrap();
    let truth = seq.gt_bodies_world().unwrap();
    assert_eq!(s.files.len(), truth.len());
    for (f, t) in s.files.iter().zip(&truth) {
        assert!(
            f.to_string_lossy()
                .ends_with(&format!("bodies_person_{:02}.npz", t.id)),
            "{}",
            f.display()
        );
        assert_eq!(&read_track(f, 99).unwrap(), t);
    }
}

/// A BVH read back by hand: joint names, parents, OFFSETs, channel names, and the MOTION rows.
struct Bvh {
    names: Vec<String>,
    parents: Vec<i32>,
    offsets: Vec<glam::DVec3>,
    channels: Vec<Vec<String>>,
    frame_time: f64,
    rows: Vec<Vec<f64>>,
}

fn read_bvh(path: &Path) -> Bvh {
    let text = std::fs::read_to_string(path).unwrap();
    let (hier, motion) = text.split_once("MOTION").unwrap();
    let mut b = Bvh {
        names: vec![],
        parents: vec![],
        offsets: vec![],
        channels: vec![],
        frame_time: 0.0,
        rows: vec![],
    };
    // The innermost open block: Some(joint) or None (an End Site).
    let mut stack: Vec<Option<usize>> = vec![];
    let mut pending: Option<Option<usize>> = None;
    let mut tokens = hier.split_whitespace();
    while let Some(t) = tokens.next() {
        match t {
            "ROOT" | "JOINT" => {
                let parent = stack.iter().rev().find_map(|s| *s).map_or(-1, |p| p as i32);
                b.names.push(tokens.next().unwrap().to_owned());
                b.parents.push(parent);
                b.offsets.push(glam::DVec3::ZERO);
                b.channels.push(vec![]);
                pending = Some(Some(b.names.len() - 1));
            }
            "End" => {
                tokens.next();
                pending = Some(None);
            }
            "{" => stack.push(pending.take().unwrap()),
            "}" => {
                stack.pop();
            }
            "OFFSET" => {
                let v: Vec<f64> = (0..3)
                    .map(|_| tokens.next().unwrap().parse().unwrap())
                    .collect();
                if let Some(Some(j)) = stack.last() {
                    b.offsets[*j] = glam::DVec3::new(v[0], v[1], v[2]);
                }
            }
            "CHANNELS" => {
                let n: usize = tokens.next().unwrap().parse().unwrap();
                let j = stack.last().unwrap().unwrap();
                b.channels[j] = (0..n).map(|_| tokens.next().unwrap().to_owned()).collect();
            }
            _ => {}
        }
    }
    let mut lines = motion.lines().filter(|l| !l.trim().is_empty());
    let frames: usize = lines
        .next()
        .unwrap()
        .trim_start_matches("Frames:")
        .trim()
        .parse()
        .unwrap();
    b.frame_time = lines
        .next()
        .unwrap()
        .trim_start_matches("Frame Time:")
        .trim()
        .parse()
        .unwrap();
    b.rows = lines
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(
        b.rows.len(),
        frames,
        "{}: Frames: says {frames}",
        path.display()
    );
    b
}

/// Forward kinematics of one MOTION row, each joint's channels applied in the order listed.
fn bvh_joints(b: &Bvh, row: &[f64]) -> Vec<glam::DVec3> {
    let mut values = row.iter();
    let mut world: Vec<(glam::DQuat, glam::DVec3)> = Vec::new();
    for j in 0..b.names.len() {
        let mut r = glam::DQuat::IDENTITY;
        let mut t = b.offsets[j];
        for c in &b.channels[j] {
            let v = *values.next().unwrap();
            match c.as_str() {
                "Xposition" => t.x = v,
                "Yposition" => t.y = v,
                "Zposition" => t.z = v,
                "Xrotation" => r *= glam::DQuat::from_rotation_x(v.to_radians()),
                "Yrotation" => r *= glam::DQuat::from_rotation_y(v.to_radians()),
                "Zrotation" => r *= glam::DQuat::from_rotation_z(v.to_radians()),
                other => panic!("unknown channel {other}"),
            }
        }
        world.push(match b.parents[j] {
            p if p < 0 => (r, t),
            p => {
                let (pr, pt) = world[p as usize];
                (pr * r, pt + pr * t)
            }
        });
    }
    assert!(
        values.next().is_none(),
        "a row has more values than channels"
    );
    world.into_iter().map(|(_, t)| t).collect()
}

#[test]
fn bvh_skeletons_pose_as_the_body_model_on_every_exported_frame() {
    let dir = tempfile::tempdir().unwrap();
    let seq = sequence(&dir.path().join("seq"), Scenario::Crowd, 12);
    let opts = ExportOptions {
        frames: Some(2..12),
        ..Default::default()
    };
    let scene = Scene::from_ground_truth(&seq, &opts).unwrap();
    let path = dir.path().join("crowd.bvh");
    let summary = export(&scene, Format::Bvh, &path).unwrap();
    assert_eq!(summary.files.len(), scene.tracks.len() + 1);
    let script = dir.path().join("crowd.bvh.blender.py");
    assert_eq!(summary.files.last(), Some(&script));
    let script = std::fs::read_to_string(&script).unwrap();
    let model = synchmr::body::BodyModel::bundled().unwrap();
    let names: Vec<&str> = synchmr::body::model::JOINT_NAMES.to_vec();
    let mut worst = 0.0f64;
    for t in &scene.tracks {
        let file = dir.path().join(format!("crowd_person_{:02}.bvh", t.id));
        assert!(
            script.contains(&format!("crowd_person_{:02}.bvh", t.id)),
            "the script opens every file"
        );
        let b = read_bvh(&file);
        assert_eq!(b.names.len(), 24);
        assert_eq!(b.rows.len(), 10, "one row per exported frame");
        assert!((b.frame_time - 1.0 / 30.0).abs() < 1e-8);
        assert_eq!(b.channels[0].len(), 6);
        // The file's own order is depth first; map it back to the model's joints by name.
        let index: Vec<usize> = b
            .names
            .iter()
            .map(|n| names.iter().position(|m| m == n).unwrap())
            .collect();
        for (j, &m) in index.iter().enumerate() {
            let parent = model.parents[m];
            assert_eq!(
                b.parents[j],
                if parent < 0 {
                    -1
                } else {
                    index.iter().position(|&x| x as i32 == parent).unwrap() as i32
                }
            );
        }
        for (&f, p) in t.frame_ids.iter().zip(&t.params) {
            let got = bvh_joints(&b, &b.rows[f - 2]);
            let want = model.joints(p);
            for (j, &m) in index.iter().enumerate() {
                worst = worst.max(got[j].distance(want[m]));
            }
        }
    }
    // Six decimals in the file: metres to 1 µm, degrees to 1e-6.
    assert!(
        worst < 2e-5,
        "BVH joints are {:.4} mm from the body model's",
        worst * 1e3
    );
}

fn scene_with_cloud(seq: &Sequence) -> Scene {
    Scene::from_ground_truth(seq, &ExportOptions::default()).unwrap()
}

#[test]
fn bad_requests_are_named_and_nothing_is_half_written() {
    let dir = tempfile::tempdir().unwrap();
    let seq = sequence(&dir.path().join("seq"), Scenario::Orbit, 6);
    let err = |opts: ExportOptions| {
        Scene::from_ground_truth(&seq, &opts)
            .err()
            .unwrap()
            .to_string()
    };
    assert!(
        err(ExportOptions {
            frames: Some(4..9),
            ..Default::default()
        })
        .contains("frame range 4..9 is empty or outside the 6 frames")
    );
    assert!(
        err(ExportOptions {
            frames: Some(3..3),
            ..Default::default()
        })
        .contains("frame range 3..3 is empty")
    );
    assert!(
        err(ExportOptions {
            tracks: Some(vec![7]),
            ..Default::default()
        })
        .contains("track 7 is not in the reconstruction (tracks: [0, 1])")
    );
    let empty = Scene::from_ground_truth(
        &seq,
        &ExportOptions {
            max_points: 0,
            ..Default::default()
        },
    )
    .unwrap();
    let e = export(&empty, Format::Ply, &dir.path().join("c.ply"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("no point cloud"), "{e}");
    // A target under a regular file cannot be written: the error names it, an earlier export stays.
    let blocker = dir.path().join("file");
    std::fs::write(&blocker, b"x").unwrap();
    let e = export(&empty, Format::Glb, &blocker.join("a.glb"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("file/a.glb: cannot write"), "{e}");
    let good = dir.path().join("keep.glb");
    export(&empty, Format::Glb, &good).unwrap();
    let before = std::fs::read(&good).unwrap();
    // Block the writer's temp file (a directory in its place): the export fails, the old file stays.
    let tmp = dir
        .path()
        .join(format!(".keep.glb.{}.tmp", std::process::id()));
    std::fs::create_dir(&tmp).unwrap();
    let e = export(&scene_with_cloud(&seq), Format::Glb, &good)
        .unwrap_err()
        .to_string();
    assert!(e.contains("keep.glb: cannot write"), "{e}");
    assert_eq!(std::fs::read(&good).unwrap(), before);
    std::fs::remove_dir(&tmp).unwrap();

    // The CLI: a folder that is neither kind, an unknown format, a bad range.
    let bin = env!("CARGO_BIN_EXE_synchmr");
    let run = |args: &[&str]| {
        let o = Command::new(bin).args(args).output().unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let out = dir.path().join("x.glb");
    let (code, e) = run(&[
        "export",
        dir.path().to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, Some(1));
    assert!(e.contains("neither a reconstruction folder (reconstruction.json) nor a sequence folder (sequence.json)"), "{e}");
    let seq_dir = dir.path().join("seq");
    let (_, e) = run(&[
        "export",
        seq_dir.to_str().unwrap(),
        "--out",
        dir.path().join("x.fbx").to_str().unwrap(),
    ]);
    assert!(
        e.contains("cannot tell the format from") && e.contains("x.fbx"),
        "{e}"
    );
    let (_, e) = run(&[
        "export",
        seq_dir.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--frames",
        "2-4",
    ]);
    assert!(
        e.contains("--frames \"2-4\" must look like START:END"),
        "{e}"
    );
    let (code, _) = run(&[
        "export",
        seq_dir.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--frames",
        "2:",
    ]);
    assert_eq!(code, Some(0));
    assert!(out.is_file());
}
