//! The static part of a synthetic scene: a room of real size (4–10 m) with a floor, walls and a
//! ceiling, furniture boxes along the walls, and procedural solid textures rich enough at every
//! scale for optical flow (tiles, plaster, wood, fabric, with fractal noise). World frame: y up,
//! floor at y = 0, the room centred on the origin in x and z.

use glam::{DVec2, DVec3, Vec3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::noise::{fbm3, rng_for, value3};

/// What a surface looks like.
#[derive(Clone, Copy, Debug)]
pub enum Pattern {
    /// Square tiles of `size` metres with grout lines.
    Tiles { size: f32 },
    /// Wooden planks `width` metres wide, running along x or z.
    Planks { width: f32 },
    /// Painted plaster with stains.
    Plaster,
    /// Woven fabric.
    Fabric,
}

#[derive(Clone, Copy, Debug)]
pub struct Material {
    pub base: Vec3,
    pub accent: Vec3,
    pub pattern: Pattern,
    pub seed: u64,
}

/// An axis-aligned box on the floor (furniture), for placing people and the camera.
#[derive(Clone, Copy, Debug)]
pub struct Obstacle {
    pub min: DVec3,
    pub max: DVec3,
}

/// The materials of the room's floor, walls and ceiling.
struct ShellMaterials {
    floor: u16,
    walls: [u16; 4],
    ceiling: u16,
}

/// A base colour varied by ±10–15 % so that rooms of different seeds differ.
fn tint(rng: &mut ChaCha8Rng, c: [f32; 3]) -> Vec3 {
    Vec3::from_array(c) * rng.random_range(0.85..1.1)
}

/// The room and its contents as one triangle mesh.
#[derive(Clone, Debug)]
pub struct StaticScene {
    /// Room extent: x ∈ [−size.x/2, size.x/2], y ∈ [0, size.y], z ∈ [−size.z/2, size.z/2].
    pub size: DVec3,
    pub vertices: Vec<DVec3>,
    pub triangles: Vec<[u32; 3]>,
    pub triangle_material: Vec<u16>,
    pub materials: Vec<Material>,
    pub obstacles: Vec<Obstacle>,
}

impl StaticScene {
    /// A random room of `width × depth` metres (drawn from `seed` when `None`).
    pub fn room(seed: u64, width_depth: Option<DVec2>) -> Self {
        let mut rng = rng_for(seed, 0x5CE4E, 0, 0);
        let wd = width_depth
            .unwrap_or_else(|| DVec2::new(rng.random_range(6.0..9.5), rng.random_range(5.0..8.5)));
        let size = DVec3::new(wd.x, rng.random_range(2.6..3.2), wd.y);
        let mut s = Self {
            size,
            vertices: Vec::new(),
            triangles: Vec::new(),
            triangle_material: Vec::new(),
            materials: Vec::new(),
            obstacles: Vec::new(),
        };
        // The draw order (materials, then furniture) fixes every seed's room: keep it.
        let shell = s.shell_materials(&mut rng);
        s.add_shell(&shell);
        s.add_furniture(&mut rng);
        s
    }

    fn shell_materials(&mut self, rng: &mut ChaCha8Rng) -> ShellMaterials {
        let floor = self.material(Material {
            base: tint(rng, [0.55, 0.45, 0.36]),
            accent: tint(rng, [0.30, 0.24, 0.20]),
            pattern: Pattern::Tiles {
                size: rng.random_range(0.4..0.8),
            },
            seed: rng.random(),
        });
        let wall_colours = [
            [0.70, 0.66, 0.58],
            [0.52, 0.62, 0.66],
            [0.72, 0.58, 0.50],
            [0.60, 0.66, 0.52],
        ];
        let walls = wall_colours.map(|c| {
            self.material(Material {
                base: tint(rng, c),
                accent: tint(rng, [0.25, 0.22, 0.2]),
                pattern: Pattern::Plaster,
                seed: rng.random(),
            })
        });
        let ceiling = self.material(Material {
            base: Vec3::splat(0.8),
            accent: Vec3::splat(0.6),
            pattern: Pattern::Plaster,
            seed: rng.random(),
        });
        ShellMaterials {
            floor,
            walls,
            ceiling,
        }
    }

    /// Floor, ceiling and the four walls, each wound so that its normal faces into the room.
    fn add_shell(&mut self, m: &ShellMaterials) {
        let (hx, hz, h) = (self.size.x / 2.0, self.size.z / 2.0, self.size.y);
        let p = |x: f64, y: f64, z: f64| DVec3::new(x, y, z);
        let faces = [
            (
                [
                    p(-hx, 0.0, -hz),
                    p(-hx, 0.0, hz),
                    p(hx, 0.0, hz),
                    p(hx, 0.0, -hz),
                ],
                m.floor,
            ),
            (
                [p(-hx, h, -hz), p(hx, h, -hz), p(hx, h, hz), p(-hx, h, hz)],
                m.ceiling,
            ),
            (
                [
                    p(-hx, 0.0, -hz),
                    p(hx, 0.0, -hz),
                    p(hx, h, -hz),
                    p(-hx, h, -hz),
                ],
                m.walls[0],
            ),
            (
                [p(hx, 0.0, hz), p(-hx, 0.0, hz), p(-hx, h, hz), p(hx, h, hz)],
                m.walls[1],
            ),
            (
                [
                    p(-hx, 0.0, hz),
                    p(-hx, 0.0, -hz),
                    p(-hx, h, -hz),
                    p(-hx, h, hz),
                ],
                m.walls[2],
            ),
            (
                [p(hx, 0.0, -hz), p(hx, 0.0, hz), p(hx, h, hz), p(hx, h, -hz)],
                m.walls[3],
            ),
        ];
        for (corners, material) in faces {
            self.quad(corners, material);
        }
    }

    /// Boxes against the walls (cabinets, tables, shelves): 4 to 7 drawn, those that would overlap
    /// one already placed left out.
    fn add_furniture(&mut self, rng: &mut ChaCha8Rng) {
        let (hx, hz) = (self.size.x / 2.0, self.size.z / 2.0);
        let count = rng.random_range(4..=7);
        let palette = [
            [0.45, 0.30, 0.18],
            [0.25, 0.28, 0.35],
            [0.60, 0.52, 0.40],
            [0.35, 0.20, 0.22],
            [0.30, 0.40, 0.30],
        ];
        for i in 0..count {
            let (w, d, bh) = (
                rng.random_range(0.6..1.8),
                rng.random_range(0.4..0.8),
                rng.random_range(0.5..2.0),
            );
            let along: f64 = rng.random_range(-0.8..0.8);
            let wall = i % 4;
            let centre = match wall {
                0 => DVec3::new(along * (hx - w / 2.0), 0.0, -hz + d / 2.0 + 0.02),
                1 => DVec3::new(along * (hx - w / 2.0), 0.0, hz - d / 2.0 - 0.02),
                2 => DVec3::new(-hx + d / 2.0 + 0.02, 0.0, along * (hz - w / 2.0)),
                _ => DVec3::new(hx - d / 2.0 - 0.02, 0.0, along * (hz - w / 2.0)),
            };
            let half = if wall < 2 {
                DVec3::new(w / 2.0, 0.0, d / 2.0)
            } else {
                DVec3::new(d / 2.0, 0.0, w / 2.0)
            };
            let min = DVec3::new(centre.x - half.x, 0.0, centre.z - half.z);
            let max = DVec3::new(centre.x + half.x, bh, centre.z + half.z);
            if self
                .obstacles
                .iter()
                .any(|o| o.min.x < max.x && o.max.x > min.x && o.min.z < max.z && o.max.z > min.z)
            {
                continue;
            }
            let c = palette[rng.random_range(0..palette.len())];
            let pattern = if rng.random_bool(0.6) {
                Pattern::Planks {
                    width: rng.random_range(0.08..0.2),
                }
            } else {
                Pattern::Fabric
            };
            let m = self.material(Material {
                base: tint(rng, c),
                accent: tint(rng, c) * 0.6,
                pattern,
                seed: rng.random(),
            });
            self.add_box(min, max, m);
        }
    }

    fn material(&mut self, m: Material) -> u16 {
        self.materials.push(m);
        (self.materials.len() - 1) as u16
    }

    /// A planar quad (corners in order), split into two triangles.
    fn quad(&mut self, c: [DVec3; 4], material: u16) {
        let base = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&c);
        self.triangles.push([base, base + 1, base + 2]);
        self.triangles.push([base, base + 2, base + 3]);
        self.triangle_material.extend([material, material]);
    }

    fn add_box(&mut self, min: DVec3, max: DVec3, material: u16) {
        let p = |x: f64, y: f64, z: f64| DVec3::new(x, y, z);
        let (a, b) = (min, max);
        self.quad(
            [
                p(a.x, b.y, a.z),
                p(a.x, b.y, b.z),
                p(b.x, b.y, b.z),
                p(b.x, b.y, a.z),
            ],
            material,
        );
        self.quad(
            [
                p(a.x, a.y, b.z),
                p(b.x, a.y, b.z),
                p(b.x, b.y, b.z),
                p(a.x, b.y, b.z),
            ],
            material,
        );
        self.quad(
            [
                p(b.x, a.y, a.z),
                p(a.x, a.y, a.z),
                p(a.x, b.y, a.z),
                p(b.x, b.y, a.z),
            ],
            material,
        );
        self.quad(
            [
                p(a.x, a.y, a.z),
                p(a.x, a.y, b.z),
                p(a.x, b.y, b.z),
                p(a.x, b.y, a.z),
            ],
            material,
        );
        self.quad(
            [
                p(b.x, a.y, b.z),
                p(b.x, a.y, a.z),
                p(b.x, b.y, a.z),
                p(b.x, b.y, b.z),
            ],
            material,
        );
        self.obstacles.push(Obstacle { min, max });
    }

    /// The unit normal of triangle `t` (world frame).
    pub fn normal(&self, t: usize) -> DVec3 {
        let [a, b, c] = self.triangles[t].map(|i| self.vertices[i as usize]);
        (b - a).cross(c - a).normalize_or_zero()
    }
}

/// Albedo of `material` at world point `p` on a surface with normal `n`: solid textures, so the
/// pattern is fixed to the surface as the camera moves.
pub fn albedo(m: &Material, p: Vec3, n: Vec3) -> Vec3 {
    // Planar coordinates on the surface: drop the axis the normal is closest to.
    let (u, v) = if n.y.abs() > 0.7 {
        (p.x, p.z)
    } else if n.x.abs() > n.z.abs() {
        (p.z, p.y)
    } else {
        (p.x, p.y)
    };
    let grain = || fbm3(m.seed, p.x * 3.0, p.y * 3.0, p.z * 3.0, 3);
    let fine = value3(m.seed ^ 0xF1, p.x * 40.0, p.y * 40.0, p.z * 40.0);
    match m.pattern {
        Pattern::Tiles { size } => {
            let (tu, tv) = (u / size, v / size);
            let (fu, fv) = (tu - tu.floor(), tv - tv.floor());
            let grout = fu < 0.04 || fv < 0.04;
            let parity = ((tu.floor() as i64 + tv.floor() as i64) & 1) as f32;
            let tile = value3(m.seed ^ 0x71, tu.floor(), tv.floor(), 0.0);
            if grout {
                m.accent * 0.6
            } else {
                m.base.lerp(m.accent, 0.35 * parity + 0.15 * tile)
                    * (0.8 + 0.25 * grain() + 0.06 * fine)
            }
        }
        Pattern::Planks { width } => {
            let k = u / width;
            let plank = value3(m.seed ^ 0x9A, k.floor(), 0.0, 0.0);
            let rings = (v * 18.0 + grain() * 6.0 + plank * 10.0).sin();
            let seam = k - k.floor() < 0.05;
            if seam {
                m.accent * 0.5
            } else {
                m.base.lerp(m.accent, 0.5 + 0.3 * rings) * (0.85 + 0.15 * plank + 0.05 * fine)
            }
        }
        Pattern::Plaster => {
            let stains = fbm3(m.seed ^ 0x33, u * 0.8, v * 0.8, 0.0, 2);
            let speckle = fbm3(m.seed ^ 0x55, u * 9.0, v * 9.0, 0.0, 2);
            m.base
                .lerp(m.accent, (0.25 + 0.45 * stains).clamp(0.0, 1.0))
                * (0.85 + 0.2 * speckle + 0.05 * fine)
        }
        Pattern::Fabric => {
            let weave = ((u * 120.0).sin() * (v * 120.0).sin()) * 0.5 + 0.5;
            m.base
                .lerp(m.accent, 0.3 * weave + 0.3 * (grain() * 0.5 + 0.5))
                * (0.9 + 0.1 * fine)
        }
    }
}
