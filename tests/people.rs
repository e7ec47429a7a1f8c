//! The shipped MediaPipe pose models through synchmr's ONNX Runtime integration, against the
//! golden outputs of Python onnxruntime (../shared/models/MODELS.md; copies in tests/fixtures/mediapipe/).
#![allow(
    clippy::too_many_lines,
    reason = "each test is one scenario, read top to bottom: setup, action, every check"
)]

use std::path::Path;

mod common;

use synchmr::io::npz::Npz;
use synchmr::onnx::Model;
use synchmr::people::mediapipe::{LANDMARKER, LANDMARKS, PoseModels, Roi};

/// IoU of a person's mask with true person `t`'s pixels of an instance mask.
fn mask_iou(mask: &synchmr::core::Grid<bool>, truth: &synchmr::core::InstanceMask, t: u16) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (m, v) in mask.data.iter().zip(&truth.0.data) {
        inter += usize::from(*m && *v == t);
        union += usize::from(*m || *v == t);
    }
    inter as f64 / union.max(1) as f64
}

/// Copies of ../shared/models/golden_* (Python onnxruntime 1.32 on the shipped models).
const SHARED: &str = "tests/fixtures/mediapipe";

fn golden_crop() -> Vec<f32> {
    let img = image::open(Path::new(SHARED).join("golden_person_256.png"))
        .unwrap()
        .to_rgb8();
    img.pixels()
        .flat_map(|p| p.0.map(|v| f32::from(v) / 255.0))
        .collect()
}

#[test]
fn the_landmark_model_matches_python_onnxruntime_on_the_golden_image() {
    let model = Model::load(
        Path::new("assets/models/pose_landmark_full.onnx"),
        LANDMARKER,
    )
    .unwrap();
    let out = model
        .run(vec![(vec![1, 256, 256, 3], golden_crop())])
        .unwrap();
    let mut golden = Npz::open(&Path::new(SHARED).join("golden_pose_landmark_full.npz")).unwrap();
    for ((shape, values), key) in
        out.iter()
            .zip(["landmarks", "presence", "mask_logits", "world_landmarks"])
    {
        let want = golden.floats(key, "").unwrap();
        assert_eq!(shape.as_slice(), want.shape(), "{key}");
        let worst = values
            .iter()
            .zip(want.iter())
            .map(|(a, b)| (f64::from(*a) - b).abs() / b.abs().max(1.0))
            .fold(0.0, f64::max);
        // The 256 × 256 mask comes out of the deepest chain of convolutions, whose sums ONNX
        // Runtime's CPU kernels order by the instruction set they find: 2.3e-4 on an AMD EPYC
        // without AVX-512 (the golden was made elsewhere), under 1e-4 for the other outputs.
        let tolerance = if key == "mask_logits" { 1e-3 } else { 1e-4 };
        assert!(
            worst < tolerance,
            "{key}: differs from Python onnxruntime by {worst} (relative above 1)"
        );
    }
    // Post-processing on the identity ROI (the crop is the image): landmarks stay in crop pixels.
    let models = PoseModels::bundled().unwrap();
    let roi = Roi {
        centre: glam::DVec2::new(128.0, 128.0),
        side: 256.0,
        rotation: 0.0,
    };
    let person = models.landmarks_of_crop(golden_crop(), roi).unwrap();
    let raw = golden.floats("landmarks", "").unwrap();
    for k in 0..LANDMARKS {
        assert!(
            (person.image[k].x - raw[[0, 5 * k]]).abs() < 1e-3
                && (person.image[k].y - raw[[0, 5 * k + 1]]).abs() < 1e-3,
            "landmark {k}"
        );
    }
    assert!(person.pose_presence > 0.99);
}

/// MoveNet MultiPose through our integration against the golden run of Python onnxruntime 1.31
/// (../shared/models/MODELS.md; copies in tests/fixtures/movenet/): the raw output on the golden
/// input, and the decoded people on the same frame letterboxed by `MoveNet::detect` itself.
#[test]
fn movenet_matches_python_onnxruntime_on_the_golden_frame() {
    use synchmr::people::movenet::{MoveNet, MoveNetParams, decode};
    let dir = Path::new("tests/fixtures/movenet");
    let img = image::open(dir.join("golden_movenet_input.png"))
        .unwrap()
        .to_rgb8();
    assert_eq!(img.dimensions(), (448, 256));
    let input: Vec<f32> = img.pixels().flat_map(|p| p.0.map(f32::from)).collect();
    let model = MoveNet::bundled().unwrap();
    let raw = model.run_input(input, 256, 448).unwrap();
    let want = Npz::open(&dir.join("golden_movenet_multipose.npz"))
        .unwrap()
        .floats("output_0", "")
        .unwrap();
    assert_eq!(want.shape(), &[1, 6, 56]);
    let worst = raw
        .iter()
        .zip(want.iter())
        .map(|(a, b)| (f64::from(*a) - b).abs())
        .fold(0.0, f64::max);
    assert!(worst < 1e-4, "differs from Python onnxruntime by {worst}");
    // Two people, scores 0.616 and 0.229 (MODELS.md), in input pixels at scale 1.
    let people = decode(&raw, (256, 448), 1.0, 0.2);
    assert_eq!(people.len(), 2);
    assert!((people[0].score - 0.616).abs() < 1e-3 && (people[1].score - 0.229).abs() < 1e-3);
    // The same frame through `detect`'s own letterbox (here the identity: 448 × 256 in, the
    // input size for that aspect) finds the same people at the same places.
    let frame = synchmr::core::RgbImage {
        width: 448,
        height: 256,
        data: img.pixels().map(|p| p.0).collect(),
    };
    let found = model.detect(&frame, &MoveNetParams::default()).unwrap();
    assert_eq!(found.len(), 2);
    for (a, b) in found.iter().zip(&people) {
        assert!((a.min - b.min).length() < 1.0 && (a.max - b.max).length() < 1.0);
    }
}

#[test]
fn a_detector_file_of_another_contract_is_a_named_error() {
    use synchmr::people::movenet::MoveNet;
    // The BlazePose detector has float inputs of another name: refused, naming the file.
    let path = Path::new("assets/models/pose_detection.onnx");
    let e = MoveNet::load(path).unwrap_err().to_string();
    assert!(
        e.contains("pose_detection.onnx")
            && e.contains("multi-person detector")
            && e.contains("input"),
        "{e}"
    );
}

/// People at the image border, half outside it, and detections with a zero-size box go through
/// the landmark region, the landmarks, the mask and the tracker without a panic.
#[test]
fn people_at_the_border_and_zero_size_boxes_do_not_panic() {
    use glam::DVec2;
    use synchmr::people::movenet::{KEYPOINTS, MoveNetPerson};
    use synchmr::people::track::{Observation, Tracker, TrackerParams};
    let models = PoseModels::bundled().unwrap();
    let img = synchmr::core::Grid::new(64, 48, [90u8, 120, 150]);
    let person = |min: DVec2, max: DVec2, at: DVec2| MoveNetPerson {
        min,
        max,
        keypoints: [(at, 0.9); KEYPOINTS],
        score: 0.9,
    };
    let candidates = [
        person(DVec2::ZERO, DVec2::ZERO, DVec2::ZERO),
        person(
            DVec2::new(64.0, 48.0),
            DVec2::new(64.0, 48.0),
            DVec2::new(64.0, 48.0),
        ),
        person(
            DVec2::new(-40.0, -30.0),
            DVec2::new(20.0, 60.0),
            DVec2::new(-10.0, 10.0),
        ),
        person(
            DVec2::new(50.0, 10.0),
            DVec2::new(400.0, 300.0),
            DVec2::new(200.0, 100.0),
        ),
    ];
    let detections: Vec<_> = candidates.iter().map(|c| c.detection(0.2)).collect();
    for d in &detections {
        let roi = d.roi();
        assert!(roi.side >= 1.0 && roi.side.is_finite(), "{roi:?}");
    }
    let people = models
        .people_at(&img, detections, &Default::default())
        .unwrap();
    let obs: Vec<Observation> = candidates
        .iter()
        .map(|c| Observation {
            min: c.min,
            max: c.max,
            keypoints: Vec::new(),
            score: c.score,
            look: None,
        })
        .collect();
    let mut t = Tracker::new(TrackerParams::default());
    for _ in 0..3 {
        assert_eq!(t.update(&obs).len(), 4);
    }
    for p in &people {
        assert_eq!((p.mask.width, p.mask.height), (64, 48));
    }
}

/// Detection, ROI, crop and back-projection end to end: on the golden image (a rendered body), the
/// detector finds one person, and the landmarks found through its rotated ROI land where the
/// landmark model puts them on the whole image (the golden run).
#[test]
fn detection_and_landmarks_through_the_roi_agree_with_the_direct_run() {
    use synchmr::people::mediapipe::{BODY_LANDMARKS, DetectParams};
    let img =
        synchmr::io::images::read_rgb(&Path::new(SHARED).join("golden_person_256.png")).unwrap();
    let models = PoseModels::bundled().unwrap();
    let dets = models.detect(&img, &DetectParams::default()).unwrap();
    assert_eq!(dets.len(), 1, "{dets:?}");
    let people = models.people(&img, &DetectParams::default()).unwrap();
    assert_eq!(people.len(), 1);
    let person = &people[0].landmarks;
    let mut golden = Npz::open(&Path::new(SHARED).join("golden_pose_landmark_full.npz")).unwrap();
    let raw = golden.floats("landmarks", "").unwrap();
    let mut errors: Vec<f64> = (0..BODY_LANDMARKS)
        .map(|k| {
            (person.image[k] - glam::DVec2::new(raw[[0, 5 * k]], raw[[0, 5 * k + 1]])).length()
        })
        .collect();
    errors.sort_by(f64::total_cmp);
    eprintln!(
        "ROI {:?}; landmark differences px: median {:.2}, max {:.2}",
        person.roi,
        errors[errors.len() / 2],
        errors[errors.len() - 1]
    );
    assert!(
        errors[errors.len() / 2] < 6.0,
        "median {:.2} px",
        errors[errors.len() / 2]
    );
}

/// The detector, landmarks, masks and tracker on the rendered people of synthetic scenes: how many
/// of the visible people are found, how well their masks overlap the true ones, and whether each
/// person keeps one id. (They are rendered bodies, not photographs: the detector is less sure of
/// them than of people in real video.)
#[test]
fn people_of_synthetic_scenes_are_found_masked_and_tracked() {
    use synchmr::people::track::{Observation, Tracker};
    use synchmr::people::{Detector, PeopleFinder, PeopleParams, observation, person_look};
    use synchmr::synth::{Scenario, SynthOptions, generate};
    let dir = tempfile::tempdir().unwrap();
    // BlazePose's detector, measured at seed 1, 24 frames, 512 × 384: orbit 42 of 48, crowd 46 of
    // 86 (its fourth person is never found), no false detections, median mask IoU 0.95 / 0.85, no
    // identity switches. MoveNet: orbit 48 of 48, crowd 54 of 86, mask IoU 0.95 / 0.86, no
    // identity switches. Both (MoveNet and a BlazePose pass): orbit 48 of 48; crowd 55 of 86 with one
    // extra id, which the stage's tracking from the landmarks (not run here) is there to avoid.
    let cases = [
        (Detector::Blazepose, Scenario::Orbit, 0.8, 0.9),
        (Detector::Blazepose, Scenario::Crowd, 0.5, 0.8),
        (Detector::Movenet, Scenario::Orbit, 0.8, 0.9),
        (Detector::Movenet, Scenario::Crowd, 0.5, 0.8),
        (Detector::Both, Scenario::Orbit, 0.8, 0.9),
    ];
    for (detector, scenario, min_recall, min_iou) in cases {
        let root = dir.path().join(format!("{scenario:?}"));
        if !root.exists() {
            let mut o = SynthOptions::new(scenario, 1);
            o.frames = 24;
            generate(o, &root, &|_, _| {}).unwrap();
        }
        let seq = synchmr::io::folders::Sequence::open(&root).unwrap();
        let params = PeopleParams {
            detector,
            ..Default::default()
        };
        let finder = PeopleFinder::new(&params).unwrap();
        let mut tracker = Tracker::new(params.tracker(seq.manifest.fps));
        let (mut visible, mut found, mut false_pos) = (0usize, 0usize, 0usize);
        let mut ious = Vec::new();
        // For each true person, the track ids given to their detections.
        let mut ids_of: std::collections::BTreeMap<u16, std::collections::BTreeSet<u32>> =
            Default::default();
        for f in 0..seq.frame_count() {
            let img = seq.frame(f).unwrap();
            let truth = seq.gt_masks(f).unwrap();
            let people = finder.find(&img).unwrap();
            let obs: Vec<Observation> = people
                .iter()
                .map(|p| observation(p, person_look(&img, p).0, &params))
                .collect();
            let ids = tracker.update(&obs);
            let mut area: std::collections::BTreeMap<u16, usize> = Default::default();
            for v in truth.0.data.iter().filter(|v| **v > 0) {
                *area.entry(*v).or_default() += 1;
            }
            // A person counts as visible with at least 3000 pixels (about 2 % of the frame).
            visible += area.values().filter(|a| **a >= 3000).count();
            for (person, id) in people.iter().zip(&ids) {
                let Some(id) = id else { continue };
                let mask = &person.mask;
                let best = area
                    .keys()
                    .map(|&t| (t, mask_iou(mask, &truth, t)))
                    .max_by(|a, b| a.1.total_cmp(&b.1));
                match best {
                    Some((t, iou)) if iou > 0.3 => {
                        found += usize::from(area[&t] >= 3000);
                        ious.push(iou);
                        ids_of.entry(t).or_default().insert(*id);
                    }
                    _ => false_pos += 1,
                }
            }
        }
        ious.sort_by(f64::total_cmp);
        let median_iou = ious.get(ious.len() / 2).copied().unwrap_or(0.0);
        let id_switches: usize = ids_of.values().map(|s| s.len().saturating_sub(1)).sum();
        eprintln!(
            "{detector:?} {scenario:?}: found {found} of {visible} visible people, {false_pos} false detections, median mask IoU {median_iou:.3}, {} true people tracked with {id_switches} extra ids",
            ids_of.len()
        );
        assert!(
            found as f64 >= min_recall * visible as f64,
            "{detector:?} {scenario:?}: found {found} of {visible}"
        );
        assert_eq!(false_pos, 0, "{detector:?} {scenario:?}");
        assert!(
            median_iou >= min_iou,
            "{detector:?} {scenario:?}: median mask IoU {median_iou}"
        );
        assert_eq!(id_switches, 0, "{detector:?} {scenario:?}");
    }
}

/// Two people walking one half behind the other (orbit seed 3): the landmark model run on the
/// hidden one's detection lands on the one in front. Looking again with the people found greyed
/// out finds the hidden one with their own landmarks and a mask of their own pixels: measured,
/// both found in 13 of the 19 frames (every third of 60) where both show 3000 pixels, 10 of 19
/// without the second look, and no one matched twice (3 times before the mask left out the grey
/// silhouettes).
#[test]
fn a_person_half_behind_another_is_found_with_their_own_landmarks() {
    use synchmr::people::{PeopleFinder, PeopleParams};
    use synchmr::synth::{Scenario, SynthOptions, generate};
    let dir = tempfile::tempdir().unwrap();
    let mut o = SynthOptions::new(Scenario::Orbit, 3);
    o.frames = 60;
    generate(o, dir.path(), &|_, _| {}).unwrap();
    let seq = synchmr::io::folders::Sequence::open(dir.path()).unwrap();
    let finder = PeopleFinder::new(&PeopleParams::default()).unwrap();
    // Frames where each true person shows at least 3000 pixels, and where they are found: a
    // person found whose mask is the true one's with IoU ≥ 0.5.
    let (mut both_visible, mut both_found, mut doubles) = (0usize, 0usize, 0usize);
    for f in (0..seq.frame_count()).step_by(3) {
        let img = seq.frame(f).unwrap();
        let truth = seq.gt_masks(f).unwrap();
        let people = finder.find(&img).unwrap();
        let mut area: std::collections::BTreeMap<u16, usize> = Default::default();
        for v in truth.0.data.iter().filter(|v| **v > 0) {
            *area.entry(*v).or_default() += 1;
        }
        let visible: Vec<u16> = area
            .iter()
            .filter(|(_, a)| **a >= 3000)
            .map(|(t, _)| *t)
            .collect();
        if visible.len() < 2 {
            continue;
        }
        both_visible += 1;
        let matched: Vec<u16> = people
            .iter()
            .filter_map(|q| {
                visible
                    .iter()
                    .copied()
                    .find(|&t| mask_iou(&q.mask, &truth, t) >= 0.5)
            })
            .collect();
        let distinct: std::collections::BTreeSet<u16> = matched.iter().copied().collect();
        both_found += usize::from(distinct.len() == 2);
        doubles += matched.len() - distinct.len();
    }
    eprintln!("both people found in {both_found} of {both_visible} frames, {doubles} found twice");
    assert!(both_visible >= 15, "{both_visible}");
    assert!(
        both_found as f64 >= 0.6 * both_visible as f64,
        "both people found in {both_found} of {both_visible} frames"
    );
    assert_eq!(doubles, 0);
}

/// The video smoke test: a synthetic sequence encoded to mp4 with ffmpeg runs end to end on
/// its pixels (decode → detection → landmarks → body fit → monocular SLAM scaled by the people →
/// scene → placement → refinement) with no priors, and what comes out is checked against the
/// sequence's truth. Measured (orbit, seed 1, 40 frames, 512 × 384): see the asserts' comments.
#[test]
fn a_synthetic_video_runs_end_to_end_on_its_pixels() {
    use synchmr::synth::{Scenario, SynthOptions, generate};
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("orbit seq");
    let mut o = SynthOptions::new(Scenario::Orbit, 1);
    o.frames = 40;
    generate(o, &seq, &|_, _| {}).unwrap();
    let video = dir.path().join("orbit video.mp4");
    common::encode_video(&seq.join("frames"), &video);
    let bin = env!("CARGO_BIN_EXE_synchmr");
    let out = dir.path().join("out");
    let run = std::process::Command::new(bin)
        .arg("run")
        .arg(&video)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let table = String::from_utf8_lossy(&run.stdout);
    assert!(table.contains("priors: models"), "{table}");
    let eval = std::process::Command::new(bin)
        .arg("eval")
        .arg(&out)
        .arg("--gt")
        .arg(&seq)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        eval.status.success(),
        "{}",
        String::from_utf8_lossy(&eval.stderr)
    );
    let m: serde_json::Value = serde_json::from_slice(&eval.stdout).unwrap();
    let get = |a: &str, b: &str| {
        m[a][b]
            .as_f64()
            .unwrap_or_else(|| panic!("{a}.{b} missing in {m}"))
    };
    eprintln!("{}", serde_json::to_string_pretty(&m).unwrap());
    // Both people are found and followed, one track each, in every frame they are visible in
    // (measured: IDF1 1.0, coverage 1.0, no switch; BlazePose's detector and the old tracker split
    // a person here, so this allowed up to four tracks before).
    assert_eq!(get("bodies_cam", "tracks_matched"), 2.0);
    assert_eq!(get("bodies_cam", "tracks"), 2.0, "{m}");
    assert_eq!(get("people", "tracks"), 2.0, "{m}");
    assert_eq!(get("people", "id_switches"), 0.0, "{m}");
    assert!(get("people", "idf1") >= 0.95, "{m}");
    assert!(get("people", "coverage_worst") >= 0.95, "{m}");
    // Bodies in metres: the fitted pose, the height and the depth of the pelvis.
    assert!(get("bodies_cam", "pa_mpjpe_mm") < 90.0, "{m}");
    assert!(get("bodies_cam", "stature_error_mm") < 300.0, "{m}");
    assert!(get("bodies_cam", "root_depth_error_pct") < 25.0, "{m}");
    // The camera: its shape from the frames, its scale from the people's size.
    assert!(get("camera", "ate_sim3_pct_of_path") < 1.0, "{m}");
    assert!(get("camera", "scale_error") < 0.15, "{m}");
    assert!(get("bodies", "wa_mpjpe_mm") < 200.0, "{m}");
}

/// Videos the models cannot do much with still run to the end and say what they could not do:
/// nobody in view (no tracks, no floor; the path is up to scale, and the run says so) and a camera that
/// does not move (a path of length ~0, the people still found and placed).
#[test]
fn a_video_with_nobody_in_it_and_one_from_a_static_camera_run_through() {
    use synchmr::synth::{Scenario, SynthOptions, generate};
    let dir = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_synchmr");
    let mut o = SynthOptions::new(Scenario::Orbit, 2);
    (o.frames, o.people, o.width, o.height) = (20, 0, 320, 240);
    let empty = dir.path().join("empty");
    generate(o, &empty, &|_, _| {}).unwrap();
    let video = dir.path().join("empty.mp4");
    common::encode_video(&empty.join("frames"), &video);
    let run = std::process::Command::new(bin)
        .arg("run")
        .arg(&video)
        .arg("--out")
        .arg(dir.path().join("empty-out"))
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        String::from_utf8_lossy(&run.stderr).contains("up to scale"),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let stage = |n: &str| {
        r["report"]["stages"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["stage"] == n)
            .unwrap()["summary"]
            .clone()
    };
    assert_eq!(stage("bodies")["tracks"], 0);
    assert_eq!(stage("refine")["tracks"].as_array().unwrap().len(), 0);
    // No floor from nobody: the SLAM's world is kept, and the run says why.
    assert_eq!(stage("place")["world"], "slam");
    let why = stage("place")["floor"].as_str().unwrap().to_owned();
    assert!(
        why.contains("nobody") && why.contains("SLAM world"),
        "{why}"
    );
    // A static camera: one frame of a scene with two people, twenty times.
    let mut o = SynthOptions::new(Scenario::Orbit, 1);
    o.frames = 1;
    let scene = dir.path().join("scene");
    generate(o, &scene, &|_, _| {}).unwrap();
    let frames = dir.path().join("still");
    for i in 0..20 {
        std::fs::create_dir_all(&frames).unwrap();
        std::fs::copy(
            scene.join("frames/000000.png"),
            frames.join(format!("{i:06}.png")),
        )
        .unwrap();
    }
    let video = dir.path().join("still.mp4");
    common::encode_video(&frames, &video);
    let run = std::process::Command::new(bin)
        .arg("run")
        .arg(&video)
        .arg("--out")
        .arg(dir.path().join("still-out"))
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let stage = |n: &str| {
        r["report"]["stages"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["stage"] == n)
            .unwrap()["summary"]
            .clone()
    };
    assert!(
        stage("slam")["path_length_m"].as_f64().unwrap() < 0.01,
        "{}",
        stage("slam")
    );
    assert!(
        stage("bodies")["tracks"].as_u64().unwrap() >= 1,
        "{}",
        stage("bodies")
    );
}
