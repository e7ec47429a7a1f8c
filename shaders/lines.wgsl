// Grid, axes, camera trajectory and frusta: coloured line lists.
struct LineIn {
    @location(0) position: vec3<f32>,
    @location(1) color: u32,
};

struct LineOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) color: vec4<f32>,
};

@vertex
fn vs_main(v: LineIn) -> LineOut {
    var out: LineOut;
    out.clip = globals.clip_from_world * vec4<f32>(v.position, 1.0);
    out.color = unpack_rgba(v.color);
    return out;
}

@fragment
fn fs_main(in: LineOut) -> @location(0) vec4<f32> {
    return vec4<f32>(to_linear(in.color.rgb), in.color.a);
}
