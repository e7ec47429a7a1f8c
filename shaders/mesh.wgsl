// Body meshes: per-vertex normals and colour, a head light plus ambient, so shapes read well
// from every orbit angle without a lighting setup.
struct MeshIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) color: u32,
};

struct MeshOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) normal_in_view: vec3<f32>,
    @location(1) color: vec4<f32>,
};

@vertex
fn vs_main(v: MeshIn) -> MeshOut {
    var out: MeshOut;
    out.clip = globals.clip_from_world * vec4<f32>(v.position, 1.0);
    out.normal_in_view = (globals.view_from_world * vec4<f32>(v.normal, 0.0)).xyz;
    out.color = unpack_rgba(v.color);
    return out;
}

@fragment
fn fs_main(in: MeshOut, @builtin(front_facing) front: bool) -> @location(0) vec4<f32> {
    var n = normalize(in.normal_in_view);
    if !front {
        n = -n;
    }
    let diffuse = abs(n.z);
    let shade = 0.35 + 0.65 * diffuse;
    return vec4<f32>(to_linear(in.color.rgb) * shade, 1.0);
}
