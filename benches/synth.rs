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
        let truth0 = world.render_frame(0);
        let depth_truth = priors::draw_depth_truth(
            &opts.priors.depth,
            1,
            opts.frames,
            std::slice::from_ref(&truth0.rendered.depth),
        );
        let mut f = 0;
        g.bench_function(format!("{}_frame_with_priors", scenario.name()), |b| {
            b.iter(|| {
                f = (f + 7) % opts.frames;
                let t = world.render_frame(f);
                let d =
                    priors::depth_prior(&opts.priors.depth, &depth_truth, 1, f, &t.rendered.depth);
                let m = priors::mask_prior(&opts.priors.masks, 1, f, &t.rendered.masks);
                (t.rendered.rgb.data.len(), d.data.len(), m.0.data.len())
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
