// Copies the compute-rasterised points (`points_raster.wgsl`) into the render pass: a full-screen
// triangle whose fragments take the nearest point whose pixel lies within the splat's radius
// (`viewport.z` / 2 pixels) and write its colour and depth, so that points are discs of the splat
// size and the meshes, lines and the frame image drawn after it depth-test against the cloud.
@group(1) @binding(0) var<storage, read> raster: array<u32>;

@vertex
fn vs_main(@builtin(vertex_index) vi: u32) -> @builtin(position) vec4<f32> {
    let uv = vec2<f32>(f32((vi << 1u) & 2u), f32(vi & 2u));
    return vec4<f32>(uv * 2.0 - 1.0, 0.0, 1.0);
}

struct Resolved {
    @location(0) color: vec4<f32>,
    @builtin(frag_depth) depth: f32,
};

@fragment
fn fs_main(@builtin(position) pixel: vec4<f32>) -> Resolved {
    let size = vec2<i32>(globals.viewport.xy);
    let here = vec2<i32>(pixel.xy);
    let r = max(globals.viewport.z * 0.5, 0.5);
    let reach = i32(floor(r));
    var best = 0u;
    var at = 0;
    for (var dy = -reach; dy <= reach; dy++) {
        for (var dx = -reach; dx <= reach; dx++) {
            let q = here + vec2<i32>(dx, dy);
            if f32(dx * dx + dy * dy) > r * r || q.x < 0 || q.y < 0 || q.x >= size.x || q.y >= size.y {
                continue;
            }
            let k = q.y * size.x + q.x;
            let key = raster[k];
            if key > best {
                best = key;
                at = k;
            }
        }
    }
    if best == 0u {
        discard;
    }
    var out: Resolved;
    out.color = vec4<f32>(to_linear(unpack_rgba(raster[u32(size.x * size.y + at)]).rgb), 1.0);
    out.depth = bitcast<f32>(0xffffffffu - best);
    return out;
}
