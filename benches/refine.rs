//! Refinement (`optimize` backend) of 4 people × 300 frames: placed world-frame tracks with the
//! per-frame depth noise of a body regressor, without and with a scene (a floor of 250 000 static
//! points at 2 cm under the people, as the scene stage's cloud gives). Target < 2 s on 2 cores.

use std::f64::consts::TAU;

use criterion::{Criterion, criterion_group, criterion_main};
use glam::{DQuat, DVec3};
use synchmr::body::BodyModel;
use synchmr::body::motion::walk_pose;
use synchmr::core::{BodyParams, BodyTrack, Se3};
use synchmr::humans::contact::{Support, up_from_bodies};
use synchmr::humans::refine::{RefineParams, SceneConstraint, refine_track};

fn bench(c: &mut Criterion) {
    let model = BodyModel::bundled().expect("bundled model");
    let frames = 300;
    let cams: Vec<Se3> = (0..frames)
        .map(|f| {
            Se3::new(
                DQuat::from_rotation_y(0.002 * f as f64),
                DVec3::new(0.01 * f as f64, 1.5, -4.0),
            )
        })
        .collect();
    let tracks: Vec<BodyTrack> = (0..4u32)
        .map(|id| {
            let params = (0..frames)
                .map(|f| {
                    let t = f as f64 / 30.0;
                    let jitter = 1.0 + 0.08 * ((f * 7 + id as usize * 3) % 5) as f64 / 4.0 - 0.04;
                    BodyParams {
                        global_orient: DVec3::new(0.0, 0.3 * t, 0.0),
                        body_pose: walk_pose(TAU * 0.9 * t + id as f64, 1.0),
                        transl: DVec3::new(id as f64 - 1.5 + 0.5 * t, 0.0, 2.0) * jitter,
                        ..Default::default()
                    }
                })
                .collect();
            BodyTrack {
                id,
                frame_ids: (0..frames).collect(),
                params,
                interpolated: vec![false; frames],
            }
        })
        .collect();
    let p = RefineParams::default();
    let floor_y = tracks
        .iter()
        .flat_map(|t| model.forward(&t.params[0], false).vertices)
        .map(|v| v.y)
        .fold(f64::INFINITY, f64::min);
    let floor: Vec<DVec3> = (0..500 * 500)
        .map(|i| {
            DVec3::new(
                -5.0 + 0.02 * (i % 500) as f64,
                floor_y,
                -3.0 + 0.02 * (i / 500) as f64,
            )
        })
        .collect();
    let up = up_from_bodies(&model, &tracks).expect("upright bodies");
    let scene = SceneConstraint::new(&model, Support::new(floor.iter().copied(), up, 0.05));
    let mut g = c.benchmark_group("refine_4_people_300_frames");
    g.sample_size(10);
    g.bench_function("optimize", |b| {
        b.iter(|| {
            tracks
                .iter()
                .map(|t| refine_track(&model, t, &cams, None, &p).0.len())
                .sum::<usize>()
        })
    });
    g.bench_function("optimize_with_scene", |b| {
        b.iter(|| {
            tracks
                .iter()
                .map(|t| refine_track(&model, t, &cams, Some(&scene), &p).0.len())
                .sum::<usize>()
        })
    });
    g.bench_function("index_scene_cloud", |b| {
        b.iter(|| Support::new(floor.iter().copied(), up, 0.05).is_empty())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
