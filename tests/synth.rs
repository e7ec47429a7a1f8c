//! Synthetic scenes: the truth checked against itself (reprojection, masks, camera-frame joints),
//! determinism, the scenarios' properties, and the simulated priors' difficulty.
#![allow(
    clippy::too_many_lines,
    reason = "each test is one scenario, read top to bottom: setup, action, every check"
)]

mod common;

use std::path::Path;

use glam::{DVec2, DVec3};
use synchmr::body::BodyModel;
use synchmr::core::raster::Raster;
use synchmr::io::folders::Sequence;
use synchmr::io::npz::Npz;
use synchmr::synth::{Scenario, SynthOptions, generate};

fn make(dir: &Path, scenario: Scenario, frames: usize, size: (u32, u32)) -> Sequence {
    let mut o = SynthOptions::new(scenario, 3);
    o.frames = frames;
    (o.width, o.height) = size;
    generate(o, dir, &|_, _| {}).unwrap();
    Sequence::open(dir).unwrap()
}

fn bilinear(d: &synchmr::core::DepthMap, p: DVec2) -> Option<f64> {
    let (x0, y0) = (p.x.floor(), p.y.floor());
    if x0 < 0.0 || y0 < 0.0 || x0 + 1.0 >= d.width as f64 || y0 + 1.0 >= d.height as f64 {
        return None;
    }
    let (fx, fy) = (p.x - x0, p.y - y0);
    let g = |dx: u32, dy: u32| *d.get(x0 as u32 + dx, y0 as u32 + dy).unwrap() as f64;
    let v = [g(0, 0), g(1, 0), g(0, 1), g(1, 1)];
    // Near an occlusion edge the four samples disagree; interpolating across it means nothing.
    let (lo, hi) = v
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(*x), b.max(*x)));
    if !lo.is_finite() || hi - lo > 0.05 * lo {
        return None;
    }
    Some(
        v[0] * (1.0 - fx) * (1.0 - fy)
            + v[1] * fx * (1.0 - fy)
            + v[2] * (1.0 - fx) * fy
            + v[3] * fx * fy,
    )
}

#[test]
fn truth_is_consistent_with_itself() {
    let dir = tempfile::tempdir().unwrap();
    let seq = make(dir.path(), Scenario::Orbit, 12, (256, 192));
    let k = seq.intrinsics();
    let cams = seq.gt_cameras().unwrap();
    let model = BodyModel::bundled().unwrap();

    // Reprojection: static pixels of frame i, lifted with the true depth and pose, land in frame
    // j on the same surface point: lifting there and projecting back returns to the pixel.
    let (i, j) = (2, 9);
    let (di, dj) = (seq.gt_depth(i).unwrap(), seq.gt_depth(j).unwrap());
    let (mi, mj) = (
        seq.gt_masks(i).unwrap().union(),
        seq.gt_masks(j).unwrap().union(),
    );
    let (pi, pj) = (cams.world_from_cam[i], cams.world_from_cam[j]);
    let mut errors = Vec::new();
    for y in (0..k.height).step_by(3) {
        for x in (0..k.width).step_by(3) {
            if *mi.get(x, y).unwrap() {
                continue;
            }
            let p = DVec2::new(x as f64, y as f64);
            let world = pi.transform_point(k.unproject(p, *di.get(x, y).unwrap() as f64));
            let in_j = pj.inverse().transform_point(world);
            let Some(q) = k.project(in_j) else { continue };
            let Some(zj) = bilinear(&dj, q) else { continue };
            if *mj
                .get(
                    q.x.round().min(k.width as f64 - 1.0) as u32,
                    q.y.round().min(k.height as f64 - 1.0) as u32,
                )
                .unwrap()
                || (zj - in_j.z).abs() > 0.02 * in_j.z
            {
                continue; // occluded in frame j, or a person there
            }
            let back = k
                .project(
                    pi.inverse()
                        .transform_point(pj.transform_point(k.unproject(q, zj))),
                )
                .unwrap();
            errors.push((back - p).length());
        }
    }
    errors.sort_by(f64::total_cmp);
    assert!(errors.len() > 1500, "{} pixels checked", errors.len());
    let (median, p95) = (errors[errors.len() / 2], errors[errors.len() * 95 / 100]);
    println!(
        "reprojection of {} static pixels, frame {i} → {j}: median {median:.4} px, 95th percentile {p95:.4} px",
        errors.len()
    );
    assert!(
        median < 0.05 && p95 < 0.5,
        "reprojection error: median {median} px, 95th percentile {p95} px"
    );

    // Masks are exactly the pixels where each body, rendered alone from its true parameters, is
    // the nearest surface of the true depth.
    let bodies = seq.gt_bodies_world().unwrap();
    for f in [0, 7] {
        let masks = seq.gt_masks(f).unwrap();
        let depth = seq.gt_depth(f).unwrap();
        let cam_from_world = cams.world_from_cam[f].inverse();
        for b in &bodies {
            let posed = model.forward(b.at(f).unwrap(), false);
            let v: Vec<DVec3> = posed
                .vertices
                .iter()
                .map(|p| cam_from_world.transform_point(*p))
                .collect();
            let mut r = Raster::new(k);
            r.near_m = 0.02;
            r.draw(&v, &model.faces, 0);
            let alone = r.depth_of(0);
            let (mut same, mut total) = (0, 0);
            for (idx, (&m, (&za, &zt))) in masks
                .0
                .data
                .iter()
                .zip(alone.data.iter().zip(&depth.data))
                .enumerate()
            {
                // gt/depth is a depth PNG: within half its step, 2⁻¹² of the depth.
                let stored = 2.5e-4 * za.abs();
                let visible = za.is_finite() && (za - zt).abs() < 1e-5 + stored;
                let in_mask = m == b.id as u16 + 1;
                // Where another surface is within the stored precision, depth cannot tell whose
                // pixel it is: only the pixels it can tell are counted.
                let ambiguous = visible != in_mask && (za - zt).abs() < 1e-3 + stored;
                total += ((visible || in_mask) && !ambiguous) as usize;
                same += (visible && in_mask) as usize;
                assert!(
                    visible == in_mask || (za - zt).abs() < 1e-3 + stored,
                    "frame {f} person {} pixel {idx}",
                    b.id
                );
            }
            assert!(
                total == 0 || same as f64 / total as f64 > 0.999,
                "frame {f} person {}: {same}/{total}",
                b.id
            );
        }
    }

    // Camera-frame joints (from the camera-frame parameters) = cam_from_world · world joints.
    let cam_bodies = seq.gt_bodies_cam().unwrap();
    let mut joints = Npz::open(&dir.path().join("gt/joints/person_00.npz")).unwrap();
    let jw = joints.floats("joints_world", "").unwrap();
    for (bw, bc) in bodies.iter().zip(&cam_bodies) {
        for f in 0..12 {
            let world = model.joints(bw.at(f).unwrap());
            let cam = model.joints(bc.at(f).unwrap());
            let c = cams.world_from_cam[f].inverse();
            for (w, cj) in world.iter().zip(&cam) {
                assert!((c.transform_point(*w) - *cj).length() < 1e-6);
            }
            if bw.id == 0 {
                for j in 0..24 {
                    let stored = DVec3::new(jw[[f, j, 0]], jw[[f, j, 1]], jw[[f, j, 2]]);
                    assert!((stored - world[j]).length() < 1e-9);
                }
            }
        }
    }
    // Feet on the floor: the lowest vertex of every body is at y = 0 (world is y up).
    for b in &bodies {
        let lowest = model
            .forward(b.at(5).unwrap(), false)
            .vertices
            .iter()
            .map(|v| v.y)
            .fold(f64::MAX, f64::min);
        assert!(lowest.abs() < 1e-9, "{lowest}");
    }
}

#[test]
fn same_arguments_give_byte_identical_files() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    make(a.path(), Scenario::Crowd, 5, (96, 72));
    make(b.path(), Scenario::Crowd, 5, (96, 72));
    let mut files = Vec::new();
    let mut stack = vec![a.path().to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p)
            } else {
                files.push(p)
            }
        }
    }
    assert!(files.len() > 30, "{} files", files.len());
    for f in files {
        let rel = f.strip_prefix(a.path()).unwrap();
        assert_eq!(
            std::fs::read(&f).unwrap(),
            std::fs::read(b.path().join(rel)).unwrap(),
            "{} differs",
            rel.display()
        );
    }
}

#[test]
fn scenarios_have_their_properties_and_priors_are_as_hard_as_real_networks() {
    use synchmr::eval::report::evaluate_priors;
    for scenario in Scenario::ALL {
        let dir = tempfile::tempdir().unwrap();
        let seq = make(dir.path(), scenario, 30, (512, 384));
        let cams = seq.gt_cameras().unwrap();
        let m = evaluate_priors(&seq).unwrap();
        let get = |k: &str| m.get_f64(k).unwrap_or_else(|| panic!("{k} missing"));
        let name = scenario.name();
        eprintln!(
            "{name}: REL {:.3} δ1 {:.3} PA-MPJPE {:.1} mm root depth {:.1} % mask IoU {:.3}",
            get("priors.depth.rel"),
            get("priors.depth.delta1"),
            get("priors.bodies.pa_mpjpe_mm"),
            get("priors.bodies.root_depth_error_pct"),
            get("priors.masks.iou")
        );
        assert!(
            (0.2..0.4).contains(&get("priors.depth.rel")),
            "{name}: depth REL {}",
            get("priors.depth.rel")
        );
        // The structural errors lower δ1 further on short sequences: selfie seed 1 at 30 frames
        // 0.343, so the bound moved from 0.35 to 0.3.
        assert!(
            (0.3..0.7).contains(&get("priors.depth.delta1")),
            "{name}: depth δ1 {}",
            get("priors.depth.delta1")
        );
        // Persistent errors (AR(1), ρ 0.9) and failure bursts average out less over 30 frames:
        // pan seed 1 70.9 mm (under the old bound of 70 with independent errors), so the bound
        // moved from 70 to 75.
        assert!(
            (42.0..75.0).contains(&get("priors.bodies.pa_mpjpe_mm")),
            "{name}: PA-MPJPE {}",
            get("priors.bodies.pa_mpjpe_mm")
        );
        assert!(
            (5.0..15.0).contains(&get("priors.bodies.root_depth_error_pct")),
            "{name}: root depth {}",
            get("priors.bodies.root_depth_error_pct")
        );
        // With the tracker's ids (the default) a person's frames before their track is confirmed,
        // and those it gives them no id in, lose their masks: orbit's IoU at 30 frames is 0.843
        // (above the old bound of 0.85 with the true ids, `affine.json`), so the bound moved from
        // 0.85 to 0.8.
        assert!(
            (0.8..0.98).contains(&get("priors.masks.iou")),
            "{name}: mask IoU {}",
            get("priors.masks.iou")
        );
        // Rooms of real size.
        let size = synchmr::synth::scene::StaticScene::room(3, None).size;
        assert!((4.0..=10.0).contains(&size.x) && (4.0..=10.0).contains(&size.z));
        let path = cams.path_length_m();
        match scenario {
            // Rotation-dominant: a few centimetres of translation, tens of degrees of rotation.
            Scenario::Pan => {
                let ends = cams
                    .world_from_cam
                    .iter()
                    .map(|p| (p.translation - cams.world_from_cam[0].translation).length())
                    .fold(0.0, f64::max);
                let turn = cams
                    .world_from_cam
                    .iter()
                    .map(|p| {
                        synchmr::core::rotation::angle_between(
                            p.rotation,
                            cams.world_from_cam[0].rotation,
                        )
                    })
                    .fold(0.0, f64::max);
                assert!(
                    ends < 0.08 && turn > 0.3,
                    "pan: moved {ends} m, turned {turn} rad"
                );
            }
            // One person filling more than 40 % of the frame on average.
            Scenario::Selfie => {
                let frac: f64 = (0..30)
                    .map(|f| {
                        seq.gt_masks(f)
                            .unwrap()
                            .union()
                            .data
                            .iter()
                            .filter(|v| **v)
                            .count() as f64
                            / (512.0 * 384.0)
                    })
                    .sum::<f64>()
                    / 30.0;
                assert!(frac > 0.4, "selfie: person covers {frac}");
            }
            Scenario::Crowd => assert!(seq.gt_bodies_world().unwrap().len() >= 3),
            // A tripod: not a millimetre of motion, not a hundredth of a degree of turn.
            Scenario::Static => {
                let first = cams.world_from_cam[0];
                for p in &cams.world_from_cam {
                    assert!((p.translation - first.translation).length() < 1e-9);
                    assert!(
                        synchmr::core::rotation::angle_between(p.rotation, first.rotation) < 1e-9
                    );
                }
            }
            _ => assert!(path > 0.5, "{name}: camera path {path} m"),
        }
    }
    assert!(Scenario::Long.default_frames() >= 600);
}

#[test]
fn cli_synth_and_eval_priors_write_their_files() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("seq with space");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_synchmr"))
        .args([
            "synth",
            "--scenario",
            "pan",
            "--seed",
            "2",
            "--frames",
            "4",
            "--size",
            "128x96",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(String::from_utf8_lossy(&run.stdout).contains("4 frames, 2 people"));
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_synchmr"))
        .args(["eval", "--priors"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    for k in ["rel", "delta1"] {
        assert!(m["priors"]["depth"][k].is_number());
    }
    assert!(
        m["priors"]["masks"]["iou"].is_number() && m["priors"]["bodies"]["pa_mpjpe_mm"].is_number()
    );
    assert_eq!(m["priors"]["source"], "simulated");
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_synchmr"))
        .args(["synth", "--scenario", "moon", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown scenario \"moon\""));
}

#[test]
fn the_default_priors_are_the_realistic_file_and_the_first_milestones_the_affine_file() {
    use synchmr::synth::priors::SimPriorsConfig;
    assert_eq!(common::realistic_priors(), SimPriorsConfig::default());
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/priors/affine.json");
    let affine: SimPriorsConfig =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    assert_eq!(affine, SimPriorsConfig::affine());
    assert_ne!(affine, SimPriorsConfig::default());
}

#[test]
fn realistic_priors_keep_errors_that_no_affine_map_removes_and_persist_in_time() {
    use synchmr::eval::report::evaluate_priors;
    use synchmr::synth::priors::SimPriorsConfig;
    let realistic = SimPriorsConfig::default();
    for scenario in Scenario::ALL {
        let name = scenario.name();
        let measure = |priors: &SimPriorsConfig| {
            let dir = tempfile::tempdir().unwrap();
            let mut o = SynthOptions::new(scenario, 4);
            (o.frames, o.width, o.height) = (60, 384, 288);
            o.priors = priors.clone();
            generate(o, dir.path(), &|_, _| {}).unwrap();
            evaluate_priors(&Sequence::open(dir.path()).unwrap()).unwrap()
        };
        let (real, affine) = (measure(&realistic), measure(&SimPriorsConfig::affine()));
        let get = |m: &synchmr::eval::report::Metrics, k: &str| {
            m.get_f64(k)
                .unwrap_or_else(|| panic!("{name}: {k} missing"))
        };
        let (rel, d1) = (
            get(&real, "priors.depth.rel_affine"),
            get(&real, "priors.depth.delta1_affine"),
        );
        let per_frame = get(&real, "priors.depth.rel_affine_per_frame");
        eprintln!(
            "{name}: after the best affine map REL {rel:.3} δ1 {d1:.3} (per frame REL \
             {per_frame:.3}); the affine priors REL {:.3} δ1 {:.3}",
            get(&affine, "priors.depth.rel_affine"),
            get(&affine, "priors.depth.delta1_affine")
        );
        // The ranges (REL 0.12–0.20, δ1 0.80–0.90) hold on the medians at full length
        // (docs/SYNTH.md); one short sequence gets a margin.
        assert!(
            (0.09..0.22).contains(&rel),
            "{name}: REL after the affine map {rel}"
        );
        assert!(
            (0.72..0.93).contains(&d1),
            "{name}: δ1 after the affine map {d1}"
        );
        assert!(
            per_frame > 0.07,
            "{name}: REL after per-frame maps {per_frame}"
        );
        // The first milestone's priors are the truth's shape under one affine map (and a warp).
        assert!(get(&affine, "priors.depth.rel_affine") < 0.06);
        assert!(get(&affine, "priors.depth.delta1_affine") > 0.97);
        // Persistent body errors: AR(1) with ρ = 0.9 against independent ones.
        let lag =
            |m: &synchmr::eval::report::Metrics| get(m, "priors.bodies.root_depth_error_lag1");
        assert!(lag(&real) > 0.5, "{name}: lag-1 {}", lag(&real));
        assert!(
            lag(&affine).abs() < 0.3,
            "{name}: lag-1 affine priors {}",
            lag(&affine)
        );
    }
}

#[test]
fn priors_with_a_trackers_identities_carry_its_ids_in_masks_and_bodies_alike() {
    use synchmr::eval::report::evaluate_priors;
    use synchmr::synth::priors::SimPriorsConfig;
    let run = |tracker: bool| {
        let dir = tempfile::tempdir().unwrap();
        let mut o = SynthOptions::new(Scenario::Crowd, 4);
        (o.frames, o.width, o.height) = (60, 384, 288);
        o.priors = SimPriorsConfig::affine();
        o.priors.identities.tracker = tracker;
        generate(o, dir.path(), &|_, _| {}).unwrap();
        let seq = Sequence::open(dir.path()).unwrap();
        // With the tracker's ids every prior body stands where its track's mask is: the ids of
        // masks and bodies agree (the true ids' masks go missing on their own, `masks.miss_rate`).
        let tracks = seq.prior_bodies_cam().unwrap();
        for t in tracks.iter().filter(|_| tracker) {
            for &f in &t.frame_ids {
                let pixels = seq
                    .prior_masks(f)
                    .unwrap()
                    .of_track(t.id)
                    .data
                    .iter()
                    .filter(|v| **v)
                    .count();
                assert!(
                    pixels > 0,
                    "track {} frame {f}: a body without its mask",
                    t.id
                );
            }
        }
        let m = evaluate_priors(&seq).unwrap();
        let get = |k: &str| m.get_f64(k).unwrap_or_else(|| panic!("{k} missing"));
        eprintln!(
            "tracker {tracker}: {} prior tracks, IDF1 {:.3}, {} switches, coverage {:.3}, \
             body PA-MPJPE {:.1} mm",
            tracks.len(),
            get("priors.people.idf1"),
            get("priors.people.id_switches"),
            get("priors.people.coverage"),
            get("priors.bodies.pa_mpjpe_mm")
        );
        (
            tracks.len(),
            get("priors.people.idf1"),
            get("priors.people.id_switches"),
            get("priors.bodies.pa_mpjpe_mm"),
        )
    };
    // The true ids: one track per person, no switch (IDF1 below 1 only by the masks' misses).
    let (tracks, idf1, switches, pa) = run(false);
    assert_eq!(tracks, 4);
    assert!(
        switches == 0.0 && idf1 > 0.95,
        "IDF1 {idf1}, {switches} switches with the true ids"
    );
    // The tracker's: people still followed (IDF1 well above chance), the bodies as good per
    // frame (each compared with the person it follows).
    let (tracks, idf1_tracked, _, pa_tracked) = run(true);
    assert!(tracks >= 4, "{tracks} tracks for 4 people");
    assert!(
        (0.6..=1.0).contains(&idf1_tracked),
        "IDF1 with the tracker's ids {idf1_tracked}"
    );
    assert!(
        pa_tracked < 1.5 * pa,
        "body PA-MPJPE {pa_tracked} mm with the tracker's ids, {pa} mm with the true ones"
    );
}
