//! Per-frame time of the people models at 512 × 384 on the rendered frames of a synthetic scene:
//! detection (letterbox + detector + decoding), landmarks per person (crop + model + masks), and
//! everything `PoseModels::people` does (the detection rounds), and the landmark body fit per
//! person-frame (`people::fit`). Target ≥ 10 frames/s for one person (issue: real priors).

use std::time::Instant;

use synchmr::body::BodyModel;
use synchmr::io::folders::Sequence;
use synchmr::people::fit::{FitParams, fit_track};
use synchmr::people::mediapipe::{DetectParams, PoseModels, person_mask};
use synchmr::synth::{Scenario, SynthOptions, generate};

fn main() {
    let dir = tempfile::tempdir().expect("temp dir");
    // One person walking in full view (the selfie's close-up hides the legs the fit needs).
    let mut o = SynthOptions::new(Scenario::Orbit, 1);
    o.frames = 20;
    o.people = 1;
    generate(o, dir.path(), &|_, _| {}).expect("synthetic sequence");
    let seq = Sequence::open(dir.path()).expect("sequence");
    let frames: Vec<_> = (0..seq.frame_count())
        .map(|f| seq.frame(f).expect("frame"))
        .collect();
    let models = PoseModels::bundled().expect("shipped models and ONNX Runtime (tools/setup.sh)");
    let p = DetectParams::default();
    // Warm-up: the first inference allocates.
    let _ = models.people(&frames[0], &p);
    let t = Instant::now();
    let mut dets = Vec::new();
    for f in &frames {
        dets.push(models.detect(f, &p).expect("detect"));
    }
    let detect_ms = t.elapsed().as_secs_f64() * 1000.0 / frames.len() as f64;
    let t = Instant::now();
    let mut n = 0;
    for (f, d) in frames.iter().zip(&dets) {
        for det in d {
            let l = models.landmarks(f, det.roi()).expect("landmarks");
            let _ = person_mask(&l, f.width, f.height);
            n += 1;
        }
    }
    let landmark_ms = t.elapsed().as_secs_f64() * 1000.0 / n.max(1) as f64;
    let t = Instant::now();
    let mut people = 0;
    let mut track = Vec::new();
    for (i, f) in frames.iter().enumerate() {
        let found = models.people(f, &p).expect("people");
        people += found.len();
        // The one person, for the fit below.
        if let Some(person) = found.first() {
            track.push(person.landmarks.to_frame(i));
        }
    }
    let frame_ms = t.elapsed().as_secs_f64() * 1000.0 / frames.len() as f64;
    let body = BodyModel::bundled().expect("bundled body model");
    let k = seq.intrinsics();
    let t = Instant::now();
    let (fitted, _) = fit_track(&body, &k, 0, &track, &FitParams::default());
    let fit_ms = t.elapsed().as_secs_f64() * 1000.0 / fitted.len().max(1) as f64;
    println!(
        "people at {}x{}, {} frames of `orbit` with one person:",
        frames[0].width,
        frames[0].height,
        frames.len()
    );
    println!("  detection            {detect_ms:7.1} ms/frame");
    println!("  landmarks + mask     {landmark_ms:7.1} ms/person ({n} people)");
    println!(
        "  people() per frame   {frame_ms:7.1} ms ({:.1} frames/s, {:.2} people/frame, detection rounds included)",
        1000.0 / frame_ms,
        people as f64 / frames.len() as f64
    );
    println!(
        "  body fit             {fit_ms:7.1} ms/person-frame ({} frames, shape included)",
        fitted.len()
    );
    println!(
        "  one person, all      {:7.1} ms/frame ({:.1} frames/s: people() + fit)",
        frame_ms + fit_ms,
        1000.0 / (frame_ms + fit_ms)
    );
}
