//! Human-aware depth calibration of 100 frames at 512×384 with two people (the `orbit` scenario
//! with default simulated priors): gathering S_nt (rasterizing every body) and the L-BFGS solve,
//! in memory. Target < 1 s on 2 cores.

use criterion::{Criterion, criterion_group, criterion_main};
use synchmr::body::BodyModel;
use synchmr::calibrate::{self, CalibrateParams};
use synchmr::core::Progress;
use synchmr::io::folders::Sequence;
use synchmr::synth::{Scenario, SynthOptions, generate};

fn bench(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut o = SynthOptions::new(Scenario::Orbit, 1);
    o.frames = 100;
    generate(o, dir.path(), &|_, _| {}).expect("synth");
    let seq = Sequence::open(dir.path()).expect("sequence");
    let depth: Vec<_> = (0..100)
        .map(|i| seq.prior_depth(i).expect("depth"))
        .collect();
    let masks: Vec<_> = (0..100)
        .map(|i| seq.prior_masks(i).expect("masks"))
        .collect();
    let bodies = seq.prior_bodies_cam().expect("bodies");
    let model = BodyModel::bundled().expect("model");
    let k = seq.intrinsics();
    let p = CalibrateParams::default();
    let mut g = c.benchmark_group("calibrate_100_frames_512x384_2_people");
    g.sample_size(10);
    g.bench_function("observe_and_solve", |b| {
        b.iter(|| {
            let obs = calibrate::observe(
                &k,
                &depth,
                &masks,
                &bodies,
                &model,
                &[],
                p.edge_reject,
                &Progress::none(),
            )
            .expect("observe");
            calibrate::calibrate(&obs, 100, &p, &Progress::none())
                .expect("calibrate")
                .scale
        })
    });
    let obs = calibrate::observe(
        &k,
        &depth,
        &masks,
        &bodies,
        &model,
        &[],
        p.edge_reject,
        &Progress::none(),
    )
    .expect("observe");
    g.bench_function("solve_only", |b| {
        b.iter(|| {
            calibrate::calibrate(&obs, 100, &p, &Progress::none())
                .expect("calibrate")
                .scale
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
