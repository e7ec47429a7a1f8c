//! The shipped MediaPipe pose models through synchmr's ONNX Runtime integration, against the
//! golden outputs of Python onnxruntime (../shared/models/MODELS.md; copies in tests/fixtures/mediapipe/).

use std::path::Path;

mod common;

use synchmr::io::npz::Npz;
use synchmr::onnx::Model;
use synchmr::people::mediapipe::{LANDMARKER, LANDMARKS, PoseModels, Roi};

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
        assert!(
            worst < 1e-4,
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
    use synchmr::people::mediapipe::DetectParams;
    use synchmr::people::track::{Observation, Tracker, TrackerParams};
    use synchmr::synth::{Scenario, SynthOptions, generate};
    let models = PoseModels::bundled().unwrap();
    let dir = tempfile::tempdir().unwrap();
    // Measured at seed 1, 24 frames, 512 × 384: orbit 42 of 48, crowd 46 of 86 (its fourth person
    // is never found), no false detections, median mask IoU 0.95 / 0.85, no identity switches.
    for (scenario, min_recall, min_iou) in
        [(Scenario::Orbit, 0.8, 0.9), (Scenario::Crowd, 0.5, 0.8)]
    {
        let root = dir.path().join(format!("{scenario:?}"));
        let mut o = SynthOptions::new(scenario, 1);
        o.frames = 24;
        generate(o, &root, &|_, _| {}).unwrap();
        let seq = synchmr::io::folders::Sequence::open(&root).unwrap();
        let mut tracker = Tracker::new(TrackerParams::default());
        let (mut visible, mut found, mut false_pos) = (0usize, 0usize, 0usize);
        let mut ious = Vec::new();
        // For each true person, the track ids given to their detections.
        let mut ids_of: std::collections::BTreeMap<u16, std::collections::BTreeSet<u32>> =
            Default::default();
        for f in 0..seq.frame_count() {
            let img = seq.frame(f).unwrap();
            let truth = seq.gt_masks(f).unwrap();
            let people = models.people(&img, &DetectParams::default()).unwrap();
            let obs: Vec<Observation> = people
                .iter()
                .map(|p| Observation {
                    min: p.detection.min,
                    max: p.detection.max,
                    keypoints: (0..33)
                        .map(|k| (p.landmarks.image[k], p.landmarks.visibility[k]))
                        .collect(),
                })
                .collect();
            let ids = tracker.update(&obs);
            let mut area: std::collections::BTreeMap<u16, usize> = Default::default();
            for v in truth.0.data.iter().filter(|v| **v > 0) {
                *area.entry(*v).or_default() += 1;
            }
            // A person counts as visible with at least 3000 pixels (about 2 % of the frame).
            visible += area.values().filter(|a| **a >= 3000).count();
            for (person, id) in people.iter().zip(&ids) {
                let mask = &person.mask;
                let best = area
                    .keys()
                    .map(|&t| {
                        let (mut inter, mut union) = (0usize, 0usize);
                        for (m, v) in mask.data.iter().zip(&truth.0.data) {
                            let tv = *v == t;
                            inter += usize::from(*m && tv);
                            union += usize::from(*m || tv);
                        }
                        (t, inter as f64 / union.max(1) as f64)
                    })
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
            "{scenario:?}: found {found} of {visible} visible people, {false_pos} false detections, median mask IoU {median_iou:.3}, {} true people tracked with {id_switches} extra ids",
            ids_of.len()
        );
        assert!(
            found as f64 >= min_recall * visible as f64,
            "{scenario:?}: found {found} of {visible}"
        );
        assert_eq!(false_pos, 0, "{scenario:?}");
        assert!(
            median_iou >= min_iou,
            "{scenario:?}: median mask IoU {median_iou}"
        );
        assert_eq!(id_switches, 0, "{scenario:?}");
    }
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
    // Both people are found and followed (a person may be split into two tracks where the detector
    // loses them for a while: at most one extra track each).
    assert_eq!(get("bodies_cam", "tracks_matched"), 2.0);
    assert!((2.0..=4.0).contains(&get("bodies_cam", "tracks")), "{m}");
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
/// nobody in view (no tracks; the path is up to scale, and the run says so) and a camera that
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
