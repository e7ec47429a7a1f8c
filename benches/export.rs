//! Export of 1000 frames with 4 people and 1M cloud points: the rigs (shape, skin, per-frame
//! rotations) and each writer (with its Blender script), to a temp folder. Target < 3 s on 2 cores
//! for the glTF binary; USD, BVH and PLY are reported beside it, and each format's size in MiB is
//! printed once before the timings (`cargo bench --profile dev --locked --bench export`).

use std::f64::consts::TAU;

use criterion::{Criterion, criterion_group, criterion_main};
use glam::{DQuat, DVec3, Vec3};
use synchmr::body::BodyModel;
use synchmr::body::motion::walk_pose;
use synchmr::core::{BodyParams, BodyTrack, Intrinsics, Se3};
use synchmr::export::{Format, Scene, Up, export};
use synchmr::scene::PointCloud;

const FRAMES: usize = 1000;
const PEOPLE: u32 = 4;
const POINTS: usize = 1_000_000;

fn scene() -> Scene {
    let tracks = (0..PEOPLE)
        .map(|id| {
            let params = (0..FRAMES)
                .map(|f| {
                    let t = f as f64 / 30.0;
                    let mut betas = [0.0; 10];
                    betas[0] = 0.5 * id as f64 - 0.5;
                    BodyParams {
                        global_orient: DVec3::new(0.0, 0.3 * t, 0.0),
                        body_pose: walk_pose(TAU * 0.9 * t + id as f64, 1.0),
                        betas,
                        transl: DVec3::new(id as f64 - 1.5 + 0.8 * t.sin(), 0.0, 0.5 * t),
                    }
                })
                .collect();
            BodyTrack {
                id,
                frame_ids: (0..FRAMES).collect(),
                params,
                interpolated: vec![false; FRAMES],
            }
        })
        .collect();
    let cameras = (0..FRAMES)
        .map(|f| {
            Se3::new(
                DQuat::from_rotation_y(f as f64 * 0.002),
                DVec3::new((f as f64 * 0.01).sin(), 1.5, -4.0),
            )
        })
        .collect();
    // A deterministic spread of points over a 10 m room.
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    let points_in_world = (0..POINTS)
        .map(|_| Vec3::new(10.0 * next() - 5.0, 3.0 * next(), 10.0 * next() - 5.0))
        .collect();
    let rgb = (0..POINTS)
        .map(|i| [(i % 251) as u8, (i % 241) as u8, (i % 239) as u8])
        .collect();
    Scene {
        name: "bench".into(),
        fps: 30.0,
        intrinsics: Intrinsics::default_for(512, 384),
        frames: 0..FRAMES,
        cameras,
        tracks,
        model: BodyModel::bundled().expect("bundled model"),
        cloud: PointCloud {
            points_in_world,
            rgb,
            confidence: Vec::new(),
        },
        up: Up::PosY,
        frusta_every: 30,
        description: "benchmark scene".into(),
        blender_script: true,
    }
}

fn bench(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("temp dir");
    let scene = scene();
    let formats = [Format::Glb, Format::Usda, Format::Bvh, Format::Ply];
    // Sizes only when benchmarking (`cargo test --all-targets` runs each bench once, quietly).
    for format in formats
        .iter()
        .filter(|_| std::env::args().any(|a| a == "--bench"))
    {
        let format = *format;
        let path = dir.path().join(format!("scene.{}", format.extension()));
        let s = export(&scene, format, &path).expect("export");
        println!(
            "{}: {} files, {:.1} MiB",
            format.extension(),
            s.files.len(),
            s.bytes as f64 / (1024.0 * 1024.0)
        );
    }
    let mut g = c.benchmark_group("export_1000_frames_4_people_1M_points");
    g.sample_size(10);
    for format in formats {
        let path = dir.path().join(format!("scene.{}", format.extension()));
        g.bench_function(format.extension(), |b| {
            b.iter(|| export(&scene, format, &path).expect("export").bytes)
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
