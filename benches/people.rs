//! Per-frame time of the people stage's parts at 512 × 288 on the rendered frames of a synthetic
//! scene with two people (`cargo bench --bench people`): MoveNet detection (letterbox + model +
//! decoding), BlazePose landmarks and mask per person (crop + model + mask), the look and the
//! tracker, and all of it per frame as the stage runs it (frames/s; target ≥ 10 on 2 cores);
//! then BlazePose's own detector in rounds for comparison, and the landmark body fit per
//! person-frame (`people::fit`).
#![allow(
    clippy::too_many_lines,
    reason = "a bench measures one setup top to bottom"
)]

use std::time::Instant;

use synchmr::body::BodyModel;
use synchmr::io::folders::Sequence;
use synchmr::people::fit::{FitParams, fit_track};
use synchmr::people::mediapipe::{PoseModels, person_mask};
use synchmr::people::movenet::MoveNet;
use synchmr::people::track::{Observation, Tracker};
use synchmr::people::{PeopleParams, observation, person_look};
use synchmr::synth::{Scenario, SynthOptions, generate};

fn ms(t: Instant, n: usize) -> f64 {
    t.elapsed().as_secs_f64() * 1000.0 / n.max(1) as f64
}

fn main() {
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let mut o = SynthOptions::new(Scenario::Orbit, 1);
    (o.frames, o.people, o.width, o.height) = (30, 2, 512, 288);
    generate(o, dir.path(), &|_, _| {}).expect("synthetic sequence");
    let seq = Sequence::open(dir.path()).expect("sequence");
    let frames: Vec<_> = (0..seq.frame_count())
        .map(|f| seq.frame(f).expect("frame"))
        .collect();
    let models = PoseModels::bundled().expect("shipped models and ONNX Runtime (tools/setup.sh)");
    let movenet = MoveNet::bundled().expect("shipped MoveNet");
    let p = PeopleParams::default();
    let (mp, lp) = (p.movenet(), p.landmarks());
    // Warm-up: the first inference allocates.
    let _ = movenet.detect(&frames[0], &mp);

    let t = Instant::now();
    let dets: Vec<_> = frames
        .iter()
        .map(|f| movenet.detect(f, &mp).expect("detect"))
        .collect();
    let detect_ms = ms(t, frames.len());

    let t = Instant::now();
    let mut people = Vec::new();
    for (f, d) in frames.iter().zip(&dets) {
        let d = d.iter().map(|x| x.detection(mp.keypoint_score)).collect();
        people.push(models.people_at(f, d, &lp).expect("landmarks"));
    }
    let n: usize = people.iter().map(Vec::len).sum();
    let landmark_ms = ms(t, n);

    let t = Instant::now();
    let mut obs = Vec::new();
    for (f, ps) in frames.iter().zip(&people) {
        let o: Vec<Observation> = ps
            .iter()
            .map(|q| observation(q, person_look(f, q).0, &p))
            .collect();
        obs.push(o);
    }
    let look_ms = ms(t, n);
    let t = Instant::now();
    let mut tracker = Tracker::new(p.tracker(seq.manifest.fps));
    for o in &obs {
        tracker.update(o);
    }
    let track_ms = ms(t, frames.len());
    let per_frame = detect_ms + (landmark_ms + look_ms) * n as f64 / frames.len() as f64 + track_ms;

    let t = Instant::now();
    let mut rounds = 0;
    for f in &frames {
        rounds += models.people(f, &lp).expect("people").len();
    }
    let blazepose_ms = ms(t, frames.len());

    let t = Instant::now();
    for (f, ps) in frames.iter().zip(&people) {
        for q in ps {
            let _ = person_mask(&q.landmarks, f.width, f.height);
        }
    }
    let mask_ms = ms(t, n);

    let body = BodyModel::bundled().expect("bundled body model");
    let k = seq.intrinsics();
    let track: Vec<_> = people
        .iter()
        .enumerate()
        .filter_map(|(i, ps)| ps.first().map(|q| q.landmarks.to_frame(i)))
        .collect();
    let t = Instant::now();
    let (fitted, _) = fit_track(&body, &k, 0, &track, &FitParams::default());
    let fit_ms = ms(t, fitted.len());

    println!(
        "people at {}x{}, {} frames of `orbit` with two people (MoveNet input {:?}):",
        frames[0].width,
        frames[0].height,
        frames.len(),
        synchmr::people::movenet::input_size(frames[0].width, frames[0].height, mp.long_side)
    );
    println!("  MoveNet detection     {detect_ms:7.1} ms/frame");
    println!(
        "  landmarks + mask      {landmark_ms:7.1} ms/person ({:.2} people/frame; the mask alone {mask_ms:.1})",
        n as f64 / frames.len() as f64
    );
    println!("  look                  {look_ms:7.2} ms/person");
    println!("  tracker               {track_ms:7.3} ms/frame");
    println!(
        "  people stage          {per_frame:7.1} ms/frame ({:.1} frames/s)",
        1000.0 / per_frame
    );
    println!(
        "  BlazePose in rounds   {blazepose_ms:7.1} ms/frame ({:.1} frames/s, {:.2} people/frame, landmarks included)",
        1000.0 / blazepose_ms,
        rounds as f64 / frames.len() as f64
    );
    println!(
        "  body fit              {fit_ms:7.1} ms/person-frame ({} frames, shape included)",
        fitted.len()
    );
}
