//! The GPU structs the shaders read (`#[repr(C)]` + bytemuck, sizes checked at compile time) and
//! the packing of a point's colour, people flag and confidence into one u32.

use bytemuck::{Pod, Zeroable};

/// Per-view uniforms; `common.wgsl`'s `Globals`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct Globals {
    pub clip_from_world: [[f32; 4]; 4],
    pub view_from_world: [[f32; 4]; 4],
    /// Target width, height (px), splat diameter (px), colour mode.
    pub viewport: [f32; 4],
    /// The world's up, and the floor's height along it.
    pub up: [f32; 4],
    /// Depth ramp near, far (m); height ramp span (m); unused.
    pub ramp: [f32; 4],
}
const _: () = assert!(std::mem::size_of::<Globals>() == 176);

/// One point of the cloud: position and sRGB colour with the human flag in the top byte.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct PointVertex {
    pub position: [f32; 3],
    pub color: u32,
}
const _: () = assert!(std::mem::size_of::<PointVertex>() == 16);

#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct MeshVertex {
    pub position: [f32; 3],
    pub normal: [f32; 3],
    pub color: u32,
    pub _pad: u32,
}
const _: () = assert!(std::mem::size_of::<MeshVertex>() == 32);

#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct LineVertex {
    pub position: [f32; 3],
    pub color: u32,
}
const _: () = assert!(std::mem::size_of::<LineVertex>() == 16);

#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct ImageVertex {
    pub position: [f32; 3],
    pub uv: [f32; 2],
}
const _: () = assert!(std::mem::size_of::<ImageVertex>() == 20);

/// Packs an sRGB colour and a flag into a vertex colour.
pub fn pack_color(rgb: [u8; 3], flag: u8) -> u32 {
    u32::from_le_bytes([rgb[0], rgb[1], rgb[2], flag])
}

/// A cloud point's colour: sRGB, the human flag (bit 7 of the top byte) and a confidence in
/// [0, 1] (bits 0–6), as `point_colour` in `shaders/common.wgsl` reads them.
pub fn pack_point_color(rgb: [u8; 3], human: bool, confidence: f32) -> u32 {
    let c = (confidence.clamp(0.0, 1.0) * 127.0).round() as u8;
    pack_color(rgb, if human { 0x80 | c } else { c })
}

/// The human flag of a colour made by [`pack_point_color`].
pub fn point_is_human(color: u32) -> bool {
    color >> 31 == 1
}

/// The confidence (0–1, in steps of 1/127) of a colour made by [`pack_point_color`].
pub fn point_confidence(color: u32) -> f32 {
    ((color >> 24) & 0x7f) as f32 / 127.0
}

/// How the cloud's points are coloured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum PointColor {
    #[default]
    Rgb,
    /// Distance along the viewing axis.
    Depth,
    /// Height above the floor along the world's up.
    Height,
    /// Points the scene stage marked as on a person.
    Human,
    /// The scene stage's confidence in the point (how many keyframes agree on its depth).
    Confidence,
}

impl PointColor {
    pub const ALL: [PointColor; 5] = [
        PointColor::Rgb,
        PointColor::Depth,
        PointColor::Height,
        PointColor::Human,
        PointColor::Confidence,
    ];

    pub fn label(self) -> &'static str {
        match self {
            PointColor::Rgb => "RGB",
            PointColor::Depth => "depth",
            PointColor::Height => "height",
            PointColor::Human => "human flag",
            PointColor::Confidence => "confidence",
        }
    }

    pub(super) fn code(self) -> f32 {
        match self {
            PointColor::Rgb => 0.0,
            PointColor::Depth => 1.0,
            PointColor::Height => 2.0,
            PointColor::Human => 3.0,
            PointColor::Confidence => 4.0,
        }
    }
}
