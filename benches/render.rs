//! The viewport's renderer: ms per frame at 1280×720 for 0.5M / 2M / 5M cloud points with 4 posed
//! bodies, frusta and a grid, on whatever adapter wgpu picks (a GPU when there is one, else
//! lavapipe; the adapter is printed). Each iteration renders one frame and waits for the GPU.
//! Both point paths are measured: the compute rasteriser (the default where the device has compute
//! shaders) and the instanced quads (the fallback). Interactive means ≤ 33 ms per frame (30 fps)
//! at 2M points; while the camera moves the viewer draws a 300k-point budget of the (shuffled)
//! cloud, measured last.
#![allow(
    clippy::too_many_lines,
    reason = "a bench measures one setup top to bottom"
)]

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use glam::{DVec3, Vec3};
use rand::{Rng, SeedableRng};
use synchmr::body::BodyModel;
use synchmr::body::motion::walk_pose;
use synchmr::core::BodyParams;
use synchmr::render::{
    MeshVertex, OrbitCamera, PointColor, PointVertex, Renderer, View, grid_lines, pack_color,
    vertex_normals,
};

fn scene_points(n: usize) -> Vec<PointVertex> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    // A 10 × 3 × 8 m room's walls and floor, as the scene stage's cloud is.
    (0..n)
        .map(|_| {
            let (u, v): (f32, f32) = (rng.random(), rng.random());
            let p = match rng.random_range(0..3) {
                0 => Vec3::new(-5.0 + 10.0 * u, 0.0, -4.0 + 8.0 * v),
                1 => Vec3::new(-5.0 + 10.0 * u, 3.0 * v, 4.0),
                _ => Vec3::new(5.0, 3.0 * v, -4.0 + 8.0 * u),
            };
            PointVertex {
                position: p.to_array(),
                color: pack_color([(u * 255.0) as u8, 120, (v * 255.0) as u8], 0),
            }
        })
        .collect()
}

fn bodies(model: &BodyModel) -> (Vec<MeshVertex>, Vec<u32>) {
    let mut vertices = Vec::new();
    let mut indices = Vec::new();
    for id in 0..4u32 {
        let p = BodyParams {
            body_pose: walk_pose(id as f64, 1.0),
            transl: DVec3::new(id as f64 - 1.5, 0.9, 0.0),
            ..Default::default()
        };
        let posed = model.forward(&p, false);
        let pos: Vec<Vec3> = posed.vertices.iter().map(|v| v.as_vec3()).collect();
        let n = vertex_normals(&pos, &model.faces);
        let base = vertices.len() as u32;
        vertices.extend(pos.iter().zip(&n).map(|(p, n)| MeshVertex {
            position: p.to_array(),
            normal: n.to_array(),
            color: pack_color([200, 120, 80], 255),
            _pad: 0,
        }));
        indices.extend(model.faces.iter().flat_map(|f| f.map(|i| base + i)));
    }
    (vertices, indices)
}

fn bench(c: &mut Criterion) {
    let mut renderer = match Renderer::headless() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("render bench skipped: {e}");
            return;
        }
    };
    eprintln!("render bench adapter: {}", renderer.adapter_info());
    let model = BodyModel::bundled().expect("bundled model");
    let (v, i) = bodies(&model);
    renderer.set_meshes(&v, &i);
    renderer.set_lines(&grid_lines(
        Vec3::ZERO,
        Vec3::Y,
        6.0,
        0.5,
        pack_color([90, 90, 100], 140),
    ));
    let camera = OrbitCamera {
        target: [0.0, 1.0, 0.0],
        distance: 9.0,
        ..Default::default()
    };
    let size = [1280u32, 720];
    let view = View {
        view_from_world: camera.view_from_world(),
        clip_from_view: camera.clip_from_view(size[0] as f32 / size[1] as f32),
        point_size_px: 3.0,
        point_color: PointColor::Rgb,
        up: Vec3::Y,
        floor_height: 0.0,
        depth_ramp_m: [2.0, 16.0],
        height_ramp_m: 2.5,
        background: [0.1, 0.1, 0.1],
        point_budget: 0,
    };
    let mut g = c.benchmark_group("render_1280x720_4_bodies");
    g.sample_size(10);
    // What every frame costs besides the points: the bodies, grid and clearing the targets.
    renderer.set_points(&[]);
    g.bench_function("no_points", |b| {
        b.iter(|| {
            renderer.render(size, &view);
            renderer.wait().expect("gpu");
        })
    });
    let paths: &[bool] = if renderer.point_raster() == "compute" {
        &[true, false]
    } else {
        &[false]
    };
    for n in [500_000usize, 2_000_000, 5_000_000] {
        renderer.set_points(&scene_points(n));
        for &compute in paths {
            renderer.set_compute_points(compute);
            g.bench_with_input(
                BenchmarkId::new(format!("points_{}", renderer.point_raster()), n),
                &n,
                |b, _| {
                    b.iter(|| {
                        renderer.render(size, &view);
                        renderer.wait().expect("gpu");
                    })
                },
            );
        }
    }
    renderer.set_compute_points(true);
    // What the viewer draws while the camera moves: its default budget of a shuffled cloud.
    let mut points = scene_points(2_000_000);
    synchmr::render::shuffle_points(&mut points);
    renderer.set_points(&points);
    let moving = View {
        point_budget: 300_000,
        ..view
    };
    g.bench_function(
        format!(
            "points_{}/2000000_moving_budget_300000",
            renderer.point_raster()
        ),
        |b| {
            b.iter(|| {
                renderer.render(size, &moving);
                renderer.wait().expect("gpu");
            })
        },
    );
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
