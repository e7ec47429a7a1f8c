// Points rasterised in compute (after Schütz et al., "Rendering Point Clouds with Compute
// Shaders", 2021): one invocation and one pixel per point instead of two triangles per point,
// which is what makes millions of points cheap on a GPU and on a software rasteriser alike. Two
// passes over the cloud: `depth` keeps the nearest point of each pixel with an atomic max on a
// depth key, `colour` lets the point that owns the key write its colour. `points_resolve.wgsl` then
// grows each pixel's point into a disc of the splat size (the nearest point within the radius
// wins) and writes colour and depth into the render pass's targets, so that meshes and lines
// depth-test against the points. The splat's cost is per pixel, not per point.
struct Point {
    x: f32,
    y: f32,
    z: f32,
    // RGB in the low three bytes; the top byte holds the human flag (bit 7) and the confidence
    // (bits 0–6, 0–127).
    color: u32,
};

@group(1) @binding(0) var<storage, read> points: array<Point>;
// Width × height depth keys (0: empty; larger is nearer), then width × height colours.
@group(1) @binding(1) var<storage, read_write> raster: array<atomic<u32>>;

struct Splat {
    centre: vec2<f32>,
    key: u32,
    visible: bool,
};

fn pixel_of(s: Splat) -> u32 {
    return u32(s.centre.y) * u32(globals.viewport.x) + u32(s.centre.x);
}

fn splat_of(p: Point) -> Splat {
    var s: Splat;
    s.visible = false;
    let clip = globals.clip_from_world * vec4<f32>(p.x, p.y, p.z, 1.0);
    // Written as "not inside" so that a NaN position is dropped too.
    if !(clip.w > 0.0) {
        return s;
    }
    let ndc = clip.xyz / clip.w;
    if !(ndc.z >= 0.0 && ndc.z <= 1.0) {
        return s;
    }
    let size = globals.viewport.xy;
    s.centre = vec2<f32>((ndc.x * 0.5 + 0.5) * size.x, (0.5 - ndc.y * 0.5) * size.y);
    if !(s.centre.x >= 0.0 && s.centre.y >= 0.0 && s.centre.x < size.x && s.centre.y < size.y) {
        return s;
    }
    // Positive floats order as their bits; inverted so that a cleared (zero) buffer is "far".
    s.key = 0xffffffffu - bitcast<u32>(ndc.z);
    s.visible = true;
    return s;
}

fn point_index(gid: vec3<u32>, groups: vec3<u32>) -> u32 {
    return gid.x + gid.y * groups.x * 256u;
}

@compute @workgroup_size(256)
fn depth(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = point_index(gid, groups);
    if i >= arrayLength(&points) {
        return;
    }
    let s = splat_of(points[i]);
    if s.visible {
        atomicMax(&raster[pixel_of(s)], s.key);
    }
}

@compute @workgroup_size(256)
fn colour(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = point_index(gid, groups);
    if i >= arrayLength(&points) {
        return;
    }
    let p = points[i];
    let s = splat_of(p);
    if !s.visible {
        return;
    }
    let k = pixel_of(s);
    if atomicLoad(&raster[k]) == s.key {
        let c = point_colour(vec3<f32>(p.x, p.y, p.z), p.color);
        let n = u32(globals.viewport.x) * u32(globals.viewport.y);
        atomicStore(&raster[n + k], u32(c.r * 255.0 + 0.5) | (u32(c.g * 255.0 + 0.5) << 8u) | (u32(c.b * 255.0 + 0.5) << 16u));
    }
}
