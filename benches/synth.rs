//! Synthetic frame generation at 512×384: the render (scene + bodies, RGB, depth, masks) and the
//! simulated priors of one frame, as `synchmr synth` does them per frame. Target ≥ 20 frames/s on
//! 2 cores. Criterion reports time per frame; frames/s = 1 / that.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use synchmr::synth::{Scenario, SynthOptions, World, priors};

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("synth_512x384");
    g.throughput(Throughput::Elements(1));
    g.sample_size(20);
    for scenario in [Scenario::Orbit, Scenario::Crowd] {
        let opts = SynthOptions::new(scenario, 1);
        let world = World::new(opts.clone()).expect("world");
        let depth_truth = world.depth_prior_truth();
        let mut f = 0;
        g.bench_function(format!("{}_frame_with_priors", scenario.name()), |b| {
            b.iter(|| {
                f = (f + 7) % opts.frames;
                let t = world.render_frame(f);
                let view = world.view(f, &t.rendered.surfaces);
                let d = priors::depth_prior(
                    &opts.priors.depth,
                    &depth_truth,
                    1,
                    &view,
                    &t.rendered.depth,
                );
                let m = priors::mask_prior(&opts.priors.masks, 1, f, &t.rendered.masks);
                (t.rendered.rgb.data.len(), d.data.len(), m.0.data.len())
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
