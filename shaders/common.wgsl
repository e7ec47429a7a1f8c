// Shared by every pipeline of src/render: the per-view uniforms (Globals in src/render/mod.rs).
struct Globals {
    clip_from_world: mat4x4<f32>,
    view_from_world: mat4x4<f32>,
    // x, y: target size in pixels; z: point splat diameter in pixels; w: point colour mode
    // (0 RGB, 1 depth, 2 height along up, 3 human flag, 4 confidence).
    viewport: vec4<f32>,
    // xyz: the world's up (unit); w: height of the floor along it.
    up: vec4<f32>,
    // x: near and y: far end of the depth colour ramp (m); z: height ramp span (m).
    ramp: vec4<f32>,
};

@group(0) @binding(0) var<uniform> globals: Globals;

fn unpack_rgba(c: u32) -> vec4<f32> {
    return vec4<f32>(f32(c & 0xffu), f32((c >> 8u) & 0xffu), f32((c >> 16u) & 0xffu), f32(c >> 24u)) / 255.0;
}

// A perceptually ordered ramp (approximates turbo) for depth and height colouring.
fn ramp(t_in: f32) -> vec3<f32> {
    let t = clamp(t_in, 0.0, 1.0);
    let r = 0.13572 + t * (4.6153 + t * (-42.6603 + t * (132.1311 + t * (-152.9424 + t * 59.2864))));
    let g = 0.09140 + t * (2.1942 + t * (4.8430 + t * (-14.1850 + t * (4.2773 + t * 2.8296))));
    let b = 0.10667 + t * (12.6419 + t * (-60.5820 + t * (110.3628 + t * (-89.9031 + t * 27.3482))));
    return clamp(vec3<f32>(r, g, b), vec3<f32>(0.0), vec3<f32>(1.0));
}

// Colours arrive sRGB-encoded (frames, the cloud, the palette); targets are sRGB, so shading
// happens in linear light.
fn to_linear(c: vec3<f32>) -> vec3<f32> {
    return pow(c, vec3<f32>(2.2));
}

// A cloud point's colour in the view's colour mode. `color` holds sRGB in its low three bytes and,
// in the top byte, the human flag (bit 7) and the scene stage's confidence (bits 0–6, 0–127).
fn point_colour(position: vec3<f32>, color: u32) -> vec3<f32> {
    let mode = u32(globals.viewport.w);
    if mode == 1u {
        let z = -(globals.view_from_world * vec4<f32>(position, 1.0)).z;
        return ramp((z - globals.ramp.x) / max(globals.ramp.y - globals.ramp.x, 1e-3));
    } else if mode == 2u {
        let h = dot(position, globals.up.xyz) - globals.up.w;
        return ramp(h / max(globals.ramp.z, 1e-3));
    } else if mode == 3u {
        return select(vec3<f32>(0.55, 0.57, 0.62), vec3<f32>(1.0, 0.35, 0.2), (color >> 31u) == 1u);
    } else if mode == 4u {
        return ramp(f32((color >> 24u) & 0x7fu) / 127.0);
    }
    return unpack_rgba(color).rgb;
}
