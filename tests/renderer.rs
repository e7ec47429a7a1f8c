//! The viewport renderer on the headless adapter (lavapipe in CI): the compute point rasteriser
//! puts each point on the pixel its projection names, keeps the nearest point per pixel,
//! depth-tests against meshes both ways, and draws what a CPU reference of its definition draws.
#![allow(
    clippy::too_many_lines,
    reason = "each test is one scenario, read top to bottom: setup, action, every check"
)]

use glam::{Vec3, Vec4};
use synchmr::render::{
    MeshVertex, OrbitCamera, PointColor, PointVertex, Renderer, View, pack_color, pack_point_color,
};

const SIZE: [u32; 2] = [160, 120];

fn view(camera: &OrbitCamera, size_px: f32) -> View {
    View {
        view_from_world: camera.view_from_world(),
        clip_from_view: camera.clip_from_view(SIZE[0] as f32 / SIZE[1] as f32),
        point_size_px: size_px,
        point_color: PointColor::Rgb,
        up: Vec3::Y,
        floor_height: 0.0,
        depth_ramp_m: [1.0, 10.0],
        height_ramp_m: 2.0,
        background: [0.0, 0.0, 0.0],
        point_budget: 0,
    }
}

/// The pixel a world point projects to (OpenGL-style NDC, y up, to rows from the top).
fn pixel_of(v: &View, p: Vec3) -> (u32, u32) {
    let c: Vec4 = v.clip_from_view * v.view_from_world * p.extend(1.0);
    let n = c / c.w;
    (
        ((n.x * 0.5 + 0.5) * SIZE[0] as f32) as u32,
        ((0.5 - n.y * 0.5) * SIZE[1] as f32) as u32,
    )
}

fn renderer() -> Renderer {
    match Renderer::headless() {
        Ok(r) => r,
        Err(e) => panic!("no headless adapter (tools/setup.sh installs lavapipe): {e}"),
    }
}

fn rgb_at(image: &image::RgbaImage, (x, y): (u32, u32)) -> [u8; 3] {
    let p = image.get_pixel(x, y).0;
    [p[0], p[1], p[2]]
}

#[test]
fn points_land_on_their_pixels_nearest_first_and_depth_test_against_meshes() {
    let mut r = renderer();
    assert_eq!(
        r.point_raster(),
        "compute",
        "lavapipe has compute shaders: the default path must be the compute one"
    );
    let camera = OrbitCamera {
        target: [0.0, 0.0, 0.0],
        distance: 5.0,
        yaw: 0.0,
        pitch: 0.0,
        ..Default::default()
    };
    let v = view(&camera, 3.0);
    let eye = camera.eye();
    let towards = (Vec3::ZERO - eye).normalize();
    let red = [255, 0, 0];
    let green = [0, 255, 0];
    let blue = [0, 0, 255];
    // Two points on one ray: the nearer (green) must win whatever the order in the buffer.
    let far = Vec3::new(0.8, 0.3, 0.0);
    let near = eye + (far - eye) * 0.6;
    // A point behind a mesh (hidden) and one in front of it (drawn).
    let behind = Vec3::new(-0.8, -0.3, -0.5);
    let in_front = Vec3::new(-0.8, 0.5, 0.5);
    let points = [
        PointVertex {
            position: far.to_array(),
            color: pack_point_color(red, false, 1.0),
        },
        PointVertex {
            position: near.to_array(),
            color: pack_point_color(green, false, 1.0),
        },
        PointVertex {
            position: behind.to_array(),
            color: pack_point_color(red, false, 1.0),
        },
        PointVertex {
            position: in_front.to_array(),
            color: pack_point_color(green, false, 1.0),
        },
    ];
    // A quad facing the camera at z = 0 around x = -0.8 (the mesh shader shades it; not black).
    let n = (-towards).to_array();
    let quad = [
        Vec3::new(-1.3, -0.8, 0.0),
        Vec3::new(-0.3, -0.8, 0.0),
        Vec3::new(-0.3, 0.8, 0.0),
        Vec3::new(-1.3, 0.8, 0.0),
    ];
    let vertices: Vec<MeshVertex> = quad
        .iter()
        .map(|p| MeshVertex {
            position: p.to_array(),
            normal: n,
            color: pack_color(blue, 255),
            _pad: 0,
        })
        .collect();
    r.set_meshes(&vertices, &[0, 1, 2, 0, 2, 3]);
    for order in [[0usize, 1, 2, 3], [1, 0, 3, 2]] {
        r.set_points(&order.map(|i| points[i]));
        r.render(SIZE, &v);
        let image = r.read_back().expect("read back");
        assert_eq!(
            rgb_at(&image, pixel_of(&v, far)),
            green,
            "the nearer point wins its pixel (order {order:?})"
        );
        assert_eq!(
            rgb_at(&image, pixel_of(&v, in_front)),
            green,
            "a point in front of the mesh is drawn over it"
        );
        let hidden = rgb_at(&image, pixel_of(&v, behind));
        assert!(
            hidden[2] > hidden[0] && hidden[0] < 50,
            "the mesh hides the point behind it: {hidden:?}"
        );
        // A splat of 3 px covers its pixel's neighbours, not pixels two away.
        let (x, y) = pixel_of(&v, far);
        assert_eq!(rgb_at(&image, (x + 1, y)), green);
        assert_eq!(rgb_at(&image, (x, y + 3)), [0, 0, 0]);
    }
}

/// sRGB output of a point colour as the shaders write it: decoded with γ 2.2 (`to_linear`), encoded
/// by the sRGB target.
fn through_target(c: [u8; 3]) -> [u8; 3] {
    c.map(|v| {
        let x = (f64::from(v) / 255.0).powf(2.2);
        let e = if x <= 0.003_130_8 {
            12.92 * x
        } else {
            1.055 * x.powf(1.0 / 2.4) - 0.055
        };
        (e * 255.0).round() as u8
    })
}

/// The compute path's definition, on the CPU: each point lands on the pixel of its projection, the
/// nearest one per pixel wins, and every pixel shows the nearest winner within the splat radius.
fn reference(points: &[PointVertex], v: &View) -> Vec<Option<[u8; 3]>> {
    let (w, h) = (SIZE[0] as i64, SIZE[1] as i64);
    let clip_from_world = v.clip_from_view * v.view_from_world;
    let mut nearest: Vec<Option<(f32, [u8; 3])>> = vec![None; (w * h) as usize];
    for p in points {
        let c = clip_from_world * Vec3::from(p.position).extend(1.0);
        if c.w <= 0.0 {
            continue;
        }
        let n = c / c.w;
        let (x, y) = ((n.x * 0.5 + 0.5) * w as f32, (0.5 - n.y * 0.5) * h as f32);
        if !(0.0..=1.0).contains(&n.z) || x < 0.0 || y < 0.0 || x >= w as f32 || y >= h as f32 {
            continue;
        }
        let k = (y as i64 * w + x as i64) as usize;
        let rgb = p.color.to_le_bytes();
        if nearest[k].is_none_or(|(z, _)| n.z < z) {
            nearest[k] = Some((n.z, [rgb[0], rgb[1], rgb[2]]));
        }
    }
    let r = (v.point_size_px * 0.5).max(0.5);
    let reach = r.floor() as i64;
    (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .map(|(x, y)| {
            let mut best: Option<(f32, [u8; 3])> = None;
            for dy in -reach..=reach {
                for dx in -reach..=reach {
                    let (qx, qy) = (x + dx, y + dy);
                    if ((dx * dx + dy * dy) as f32) > r * r
                        || qx < 0
                        || qy < 0
                        || qx >= w
                        || qy >= h
                    {
                        continue;
                    }
                    if let Some((z, c)) = nearest[(qy * w + qx) as usize]
                        && best.is_none_or(|(bz, _)| z < bz)
                    {
                        best = Some((z, c));
                    }
                }
            }
            best.map(|(_, c)| through_target(c))
        })
        .collect()
}

#[test]
fn the_compute_rasteriser_matches_a_cpu_reference_and_the_quads_cover_less() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let points: Vec<PointVertex> = (0..20_000)
        .map(|_| {
            let p = Vec3::new(
                rng.random_range(-2.0..2.0),
                rng.random_range(-1.5..1.5),
                rng.random_range(-2.0..2.0),
            );
            PointVertex {
                position: p.to_array(),
                color: pack_point_color(
                    [rng.random(), rng.random(), rng.random()],
                    rng.random_bool(0.5),
                    rng.random(),
                ),
            }
        })
        // A point without a position is dropped, not drawn at a corner.
        .chain([PointVertex {
            position: [f32::NAN; 3],
            color: pack_point_color([255; 3], false, 1.0),
        }])
        .collect();
    let camera = OrbitCamera {
        target: [0.0, 0.0, 0.0],
        distance: 6.0,
        yaw: 0.4,
        pitch: 0.3,
        ..Default::default()
    };
    let mut r = renderer();
    r.set_points(&points);
    let covered =
        |image: &image::RgbaImage| image.pixels().filter(|p| p.0[..3] != [0, 0, 0]).count();
    for size in [1.0, 3.0, 6.0] {
        let v = view(&camera, size);
        r.render(SIZE, &v);
        let image = r.read_back().expect("read back");
        let expected = reference(&points, &v);
        let drawn = expected.iter().filter(|e| e.is_some()).count();
        assert!(
            drawn > 3000,
            "{size} px: the cloud covers the view ({drawn} px)"
        );
        let differ = image
            .pixels()
            .zip(&expected)
            .filter(|(got, want)| match want {
                Some(c) => got.0[..3].iter().zip(c).any(|(a, b)| a.abs_diff(*b) > 2),
                None => got.0[..3] != [0, 0, 0],
            })
            .count();
        // Only points within float rounding of a pixel edge or of another point's depth may differ.
        assert!(
            (differ as f64) < 0.01 * drawn as f64,
            "{size} px: {differ} of {drawn} pixels differ from the reference"
        );
    }
    // The colour modes: depth, height, human flag and confidence each colour the same pixels.
    let rgb = covered(&r.read_back().expect("read back"));
    for mode in [
        PointColor::Depth,
        PointColor::Height,
        PointColor::Human,
        PointColor::Confidence,
    ] {
        r.render(
            SIZE,
            &View {
                point_color: mode,
                ..view(&camera, 6.0)
            },
        );
        let image = r.read_back().expect("read back");
        assert!(
            covered(&image).abs_diff(rgb) < rgb / 50,
            "{mode:?}: {} vs {rgb} pixels",
            covered(&image)
        );
    }
    // At 1 px a quad's disc misses its pixel's centre for about a fifth of the points (1 − π/4);
    // the compute path always draws the point's own pixel (here many points share pixels).
    let v = view(&camera, 1.0);
    r.set_compute_points(true);
    r.render(SIZE, &v);
    let compute = covered(&r.read_back().expect("read back"));
    r.set_compute_points(false);
    r.render(SIZE, &v);
    let quads = covered(&r.read_back().expect("read back"));
    assert!(
        compute as f64 > 1.05 * quads as f64,
        "1 px: compute {compute} px, quads {quads} px"
    );
    // A budget draws a prefix: with none of the points, nothing but the background.
    let empty = View {
        point_budget: 1,
        ..view(&camera, 2.0)
    };
    r.set_compute_points(true);
    r.render(SIZE, &empty);
    let image = r.read_back().expect("read back");
    assert!(covered(&image) <= 9);
}
