// Point splats, the fallback where compute shaders are missing (`points_raster.wgsl` is the
// default): one screen-aligned quad per point (instanced), a disc of `viewport.z` pixels,
// depth-tested (no geometry shader, no sorting).
struct PointIn {
    @location(0) position: vec3<f32>,
    // As `point_colour` reads it (common.wgsl).
    @location(1) color: u32,
};

struct PointOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) color: vec3<f32>,
    @location(1) corner: vec2<f32>,
};

@vertex
fn vs_main(@builtin(vertex_index) vi: u32, p: PointIn) -> PointOut {
    var corners = array<vec2<f32>, 6>(vec2(-1.0, -1.0), vec2(1.0, -1.0), vec2(1.0, 1.0), vec2(-1.0, -1.0), vec2(1.0, 1.0), vec2(-1.0, 1.0));
    let corner = corners[vi % 6u];
    var out: PointOut;
    let clip = globals.clip_from_world * vec4<f32>(p.position, 1.0);
    // Pixels to clip units: 2 / size per pixel, times w so the offset survives the divide.
    let offset = corner * globals.viewport.z / globals.viewport.xy * clip.w;
    out.clip = vec4<f32>(clip.xy + offset, clip.z, clip.w);
    out.corner = corner;
    out.color = point_colour(p.position, p.color);
    return out;
}

@fragment
fn fs_main(in: PointOut) -> @location(0) vec4<f32> {
    if dot(in.corner, in.corner) > 1.0 {
        discard;
    }
    return vec4<f32>(to_linear(in.color), 1.0);
}
