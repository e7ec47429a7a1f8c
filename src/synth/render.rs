//! Renders one synthetic frame with the shared rasterizer: the room and every body in one
//! z-buffer, so the ground-truth depth, the instance masks and the RGB image agree exactly.
//! Surfaces are Lambert-shaded under a sky-like directional light plus ambient; the room's
//! textures are solid textures fixed to the world, the bodies' are fixed to the body (looked up
//! at the rest-pose position of the surface point), so optical flow on a person follows the person.

use glam::{DVec3, Vec3};
use rayon::prelude::*;

use super::depth_errors::{NO_SURFACE, PERSON_SURFACE, SCENE_SURFACE, SurfaceId};
use super::noise::{fbm3, mix};
use super::scene::{StaticScene, albedo};
use crate::body::{BodyModel, Posed};
use crate::core::raster::{Fragment, NO_OBJECT, Raster};
use crate::core::{DepthMap, Grid, InstanceMask, Intrinsics, RgbImage, Se3};

/// What a body part is dressed in.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Dress {
    Skin,
    Shirt,
    Trousers,
    Shoes,
}

/// Per-triangle dress of a body model, from each triangle's most influential joint.
pub fn dress_of_triangles(model: &BodyModel) -> Vec<Dress> {
    let joint_dress = |j: u16| match j {
        12 | 15 | 20..=23 => Dress::Skin,
        3 | 6 | 9 | 13 | 14 | 16..=19 => Dress::Shirt,
        7 | 8 | 10 | 11 => Dress::Shoes,
        _ => Dress::Trousers,
    };
    let vertex_dress: Vec<Dress> = model
        .skin
        .iter()
        .map(|w| {
            w.iter()
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .map_or(Dress::Trousers, |(j, _)| joint_dress(*j))
        })
        .collect();
    model
        .faces
        .iter()
        .map(|f| vertex_dress[f[0] as usize])
        .collect()
}

/// One person as the renderer needs them.
pub struct BodyInstance<'a> {
    pub posed: &'a Posed,
    pub colours: [Vec3; 2],
    pub seed: u64,
}

/// The rendered frame.
pub struct Rendered {
    pub rgb: RgbImage,
    pub depth: DepthMap,
    pub masks: InstanceMask,
    /// Which quad of the room or which person each pixel shows (the depth prior's per-surface errors).
    pub surfaces: Grid<SurfaceId>,
}

const SKIN: Vec3 = Vec3::new(0.78, 0.56, 0.44);
const SHOES: Vec3 = Vec3::new(0.12, 0.1, 0.1);

pub fn render(
    scene: &StaticScene,
    model: &BodyModel,
    dress: &[Dress],
    bodies: &[BodyInstance<'_>],
    world_from_cam: Se3,
    k: Intrinsics,
    frame_seed: u64,
) -> Rendered {
    let cam_from_world = world_from_cam.inverse();
    let to_cam = |v: &DVec3| cam_from_world.transform_point(*v);
    let mut raster = Raster::new(k);
    raster.near_m = 0.02;
    let scene_in_cam: Vec<DVec3> = scene.vertices.iter().map(to_cam).collect();
    raster.draw(&scene_in_cam, &scene.triangles, 0);
    for (n, b) in bodies.iter().enumerate() {
        let v: Vec<DVec3> = b.posed.vertices.par_iter().map(to_cam).collect();
        raster.draw(&v, &model.faces, n as u32 + 1);
    }

    let shader = Shader {
        scene,
        model,
        dress,
        bodies,
        light: Vec3::new(0.35, 1.0, 0.25).normalize(),
        eye: world_from_cam.translation.as_vec3(),
        frame_seed,
    };
    let width = k.width as usize;
    let mut rgb = Grid::new(k.width, k.height, [0u8; 3]);
    rgb.data
        .par_chunks_mut(width)
        .enumerate()
        .for_each(|(y, row)| {
            for (x, out) in row.iter_mut().enumerate() {
                if let Some(f) = raster.fragments.get(x as u32, y as u32)
                    && f.object != NO_OBJECT
                {
                    *out = shader.pixel(f, (y * width + x) as u64);
                }
            }
        });
    let depth = raster.depth();
    let masks = InstanceMask(raster.fragments.map(|f| {
        if f.object == NO_OBJECT || f.object == 0 {
            0
        } else {
            f.object as u16
        }
    }));
    let surfaces = raster.fragments.map(|f| match f.object {
        NO_OBJECT => NO_SURFACE,
        // The room is drawn as quads, two triangles each.
        0 => SCENE_SURFACE + f.triangle / 2,
        n => PERSON_SURFACE + (n - 1),
    });
    Rendered {
        rgb,
        depth,
        masks,
        surfaces,
    }
}

/// What shading a pixel needs: the scene, the bodies, the light and the eye (world frame).
struct Shader<'a> {
    scene: &'a StaticScene,
    model: &'a BodyModel,
    dress: &'a [Dress],
    bodies: &'a [BodyInstance<'a>],
    light: Vec3,
    eye: Vec3,
    frame_seed: u64,
}

impl Shader<'_> {
    /// The sRGB colour of the surface fragment `f` shows at pixel number `pixel`.
    fn pixel(&self, f: &Fragment, pixel: u64) -> [u8; 3] {
        let (colour, p, n) = self.surface(f);
        // Two-sided Lambert: use the side of the surface that faces the camera.
        let n = if n.dot(self.eye - p) < 0.0 { -n } else { n };
        let shade = 0.42 + 0.58 * n.dot(self.light).max(0.0);
        let grain = ((mix(self.frame_seed ^ pixel) >> 56) as f32 / 255.0 - 0.5) * 0.02;
        let c = (colour * shade + Vec3::splat(grain)).clamp(Vec3::ZERO, Vec3::ONE);
        // Linear to sRGB-ish gamma so the image looks like a photograph.
        [c.x, c.y, c.z].map(|v| (v.powf(1.0 / 2.2) * 255.0 + 0.5) as u8)
    }

    /// The albedo, the world point and the world normal of the surface under `f`.
    fn surface(&self, f: &Fragment) -> (Vec3, Vec3, Vec3) {
        let b = [1.0 - f.bary[0] - f.bary[1], f.bary[0], f.bary[1]];
        let interp = |tri: [u32; 3], pts: &[DVec3]| -> Vec3 {
            (0..3).map(|i| pts[tri[i] as usize].as_vec3() * b[i]).sum()
        };
        let t = f.triangle as usize;
        if f.object == 0 {
            let scene = self.scene;
            let p = interp(scene.triangles[t], &scene.vertices);
            let n = scene.normal(t).as_vec3();
            let material = &scene.materials[scene.triangle_material[t] as usize];
            return (albedo(material, p, n), p, n);
        }
        let body = &self.bodies[f.object as usize - 1];
        let tri = self.model.faces[t];
        let p = interp(tri, &body.posed.vertices);
        let [a, bb, c] = tri.map(|i| body.posed.vertices[i as usize]);
        let n = (bb - a).cross(c - a).normalize_or_zero().as_vec3();
        // Body-attached texture: the rest-pose position of this surface point.
        let rest = interp(tri, &self.model.v_template);
        let cloth = 0.85 + 0.15 * fbm3(body.seed, rest.x * 14.0, rest.y * 14.0, rest.z * 14.0, 3);
        let base = match self.dress[t] {
            Dress::Skin => SKIN,
            Dress::Shirt => body.colours[0],
            Dress::Trousers => body.colours[1],
            Dress::Shoes => SHOES,
        };
        (base * cloth, p, n)
    }
}
