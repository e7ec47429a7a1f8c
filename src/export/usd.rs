//! USD writer (.usda text, written by hand; the pure-Rust `openusd` crate was not evaluated for
//! authoring UsdSkel — the text is small and usd-core's validators and skinning check it in
//! `make test`). Stage metadata: upAxis Y, metersPerUnit 1, timeCodesPerSecond = fps,
//! defaultPrim `/World`. Per track a SkelRoot with a Skeleton (bind transforms translate(J_k(β̄)),
//! rest transforms the local rest offsets), a SkelAnimation with one time sample per frame (joint
//! rotations, the pelvis translation J_0(β̄) + Γ), a skinned Mesh (4 influences per vertex) and
//! time-sampled visibility for frames without the person. The cloud is a UsdGeomPoints, the camera
//! a UsdGeomCamera with a time-sampled transform and the intrinsics as focal length and apertures.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use glam::{DMat4, DQuat, Vec3};

use super::rig::{MAX_INFLUENCES, Rig};
use super::{ExportError, Scene, opencv_to_gl_camera, track_colour, write_error};
use crate::io::atomic;

/// Horizontal film width the intrinsics are scaled to (a full-frame 36 mm back).
const FILM_WIDTH: f64 = 36.0;

fn vec3(out: &mut String, v: Vec3) {
    let _ = write!(out, "({}, {}, {})", v.x, v.y, v.z);
}

fn list<T>(
    out: &mut String,
    items: impl IntoIterator<Item = T>,
    mut item: impl FnMut(&mut String, T),
) {
    out.push('[');
    for (i, x) in items.into_iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        item(out, x);
    }
    out.push(']');
}

/// USD matrices are row-vector: row i is the image of basis vector i, the last row the translation
/// (glam's columns, written as rows).
fn matrix(out: &mut String, m: DMat4) {
    let c = m.to_cols_array_2d();
    let _ = write!(out, "( ");
    for (i, col) in c.iter().enumerate() {
        let _ = write!(
            out,
            "{}({}, {}, {}, {})",
            if i > 0 { ", " } else { "" },
            col[0],
            col[1],
            col[2],
            col[3]
        );
    }
    out.push_str(" )");
}

fn quat(out: &mut String, q: DQuat) {
    // USD writes quaternions real part first.
    let q = q.as_quat();
    let _ = write!(out, "({}, {}, {}, {})", q.w, q.x, q.y, q.z);
}

fn extent(points: &[Vec3]) -> (Vec3, Vec3) {
    let lo = points
        .iter()
        .copied()
        .fold(Vec3::splat(f32::INFINITY), Vec3::min);
    let hi = points
        .iter()
        .copied()
        .fold(Vec3::splat(f32::NEG_INFINITY), Vec3::max);
    (lo, hi)
}

fn write_extent(out: &mut String, indent: &str, points: &[Vec3]) {
    let (lo, hi) = extent(points);
    let _ = write!(out, "{indent}float3[] extent = [");
    vec3(out, lo);
    out.push_str(", ");
    vec3(out, hi);
    out.push_str("]\n");
}

fn quoted(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

fn add_track(out: &mut String, scene: &Scene, rig: &Rig) {
    let name = format!("person_{:02}", rig.id);
    let root = format!("/World/{name}");
    let nj = rig.parents.len();
    let joints: Vec<String> = (0..nj).map(|j| quoted(&rig.joint_path(j))).collect();
    let _ = writeln!(
        out,
        "    def SkelRoot \"{name}\" (\n        prepend apiSchemas = [\"SkelBindingAPI\"]\n    )\n    {{"
    );
    let _ = writeln!(out, "        rel skel:skeleton = <{root}/Skeleton>");
    // Visibility keys where presence changes, as in the glTF.
    let vis = rig
        .presence_changes(scene.frames.clone())
        .iter()
        .map(|(f, p)| {
            format!(
                "{}: \"{}\"",
                f - scene.frames.start,
                if *p { "inherited" } else { "invisible" }
            )
        })
        .collect::<Vec<_>>()
        .join(", ");
    let _ = writeln!(out, "        token visibility.timeSamples = {{ {vis} }}");

    write_skeleton(out, scene, rig, &root, &joints);
    write_body_mesh(out, rig);
    let _ = writeln!(
        out,
        "\n            rel skel:skeleton = <{root}/Skeleton>\n        }}\n    }}\n"
    );
}

/// The track's Skeleton (rest and bind transforms) and its SkelAnimation: per frame the pelvis
/// translation and every joint's rotation.
fn write_skeleton(out: &mut String, scene: &Scene, rig: &Rig, root: &str, joints: &[String]) {
    let nj = rig.parents.len();
    let _ = writeln!(
        out,
        "\n        def Skeleton \"Skeleton\" (\n            prepend apiSchemas = [\"SkelBindingAPI\"]\n        )\n        {{"
    );
    let _ = write!(out, "            uniform token[] joints = ");
    list(out, joints, |o, j| o.push_str(j));
    let _ = write!(out, "\n            uniform matrix4d[] bindTransforms = ");
    list(out, &rig.rest_joints, |o, j| {
        matrix(o, DMat4::from_translation(*j))
    });
    let _ = write!(out, "\n            uniform matrix4d[] restTransforms = ");
    list(out, 0..nj, |o, j| {
        matrix(o, DMat4::from_translation(rig.rest_local_translation(j)))
    });
    let _ = writeln!(
        out,
        "\n            rel skel:animationSource = <{root}/Skeleton/Motion>"
    );

    let _ = writeln!(
        out,
        "\n            def SkelAnimation \"Motion\"\n            {{"
    );
    let _ = write!(out, "                uniform token[] joints = ");
    list(out, joints, |o, j| o.push_str(j));
    let _ = write!(out, "\n                half3[] scales = ");
    list(out, 0..nj, |o, _| o.push_str("(1, 1, 1)"));
    let _ = write!(
        out,
        "\n                float3[] translations.timeSamples = {{\n"
    );
    for k in &rig.keys {
        let _ = write!(
            out,
            "                    {}: ",
            k.frame - scene.frames.start
        );
        list(out, 0..nj, |o, j| {
            vec3(
                o,
                if j == 0 {
                    k.root_translation
                } else {
                    rig.rest_local_translation(j)
                }
                .as_vec3(),
            )
        });
        out.push_str(",\n");
    }
    let _ = write!(
        out,
        "                }}\n                quatf[] rotations.timeSamples = {{\n"
    );
    for k in &rig.keys {
        let _ = write!(
            out,
            "                    {}: ",
            k.frame - scene.frames.start
        );
        list(out, &k.rotations, |o, q| quat(o, *q));
        out.push_str(",\n");
    }
    let _ = writeln!(out, "                }}\n            }}\n        }}");
}

/// The track's skinned rest mesh: faces, points, normals, its colour, 4 joint influences per
/// vertex.
fn write_body_mesh(out: &mut String, rig: &Rig) {
    let [r, g, b] = track_colour(rig.id);
    let _ = writeln!(
        out,
        "\n        def Mesh \"Body\" (\n            prepend apiSchemas = [\"SkelBindingAPI\"]\n        )\n        {{"
    );
    let _ = writeln!(
        out,
        "            uniform token subdivisionScheme = \"none\"\n            uniform token orientation = \"rightHanded\""
    );
    write_extent(out, "            ", &rig.rest_vertices);
    let _ = write!(out, "            int[] faceVertexCounts = ");
    list(out, &rig.faces, |o, _| o.push('3'));
    let _ = write!(out, "\n            int[] faceVertexIndices = ");
    list(out, rig.faces.iter().flatten(), |o, i| {
        let _ = write!(o, "{i}");
    });
    let _ = write!(out, "\n            point3f[] points = ");
    list(out, &rig.rest_vertices, |o, v| vec3(o, *v));
    let _ = write!(out, "\n            normal3f[] normals = ");
    list(out, &rig.normals, |o, v| vec3(o, *v));
    let _ = writeln!(
        out,
        " (\n                interpolation = \"vertex\"\n            )"
    );
    let _ = writeln!(
        out,
        "            color3f[] primvars:displayColor = [({r}, {g}, {b})] (\n                interpolation = \"constant\"\n            )"
    );
    let _ = write!(out, "            int[] primvars:skel:jointIndices = ");
    list(out, rig.influences.iter().flatten(), |o, (j, _)| {
        let _ = write!(o, "{j}");
    });
    let _ = writeln!(
        out,
        " (\n                elementSize = {MAX_INFLUENCES}\n                interpolation = \"vertex\"\n            )"
    );
    let _ = write!(out, "            float[] primvars:skel:jointWeights = ");
    list(out, rig.influences.iter().flatten(), |o, (_, w)| {
        let _ = write!(o, "{w}");
    });
    let _ = writeln!(
        out,
        " (\n                elementSize = {MAX_INFLUENCES}\n                interpolation = \"vertex\"\n            )"
    );
    let _ = write!(
        out,
        "            matrix4d primvars:skel:geomBindTransform = "
    );
    matrix(out, DMat4::IDENTITY);
}

fn add_camera(out: &mut String, scene: &Scene) {
    let k = &scene.intrinsics;
    let mm = FILM_WIDTH / k.width as f64;
    let vertical = mm * k.fx / k.fy;
    let _ = writeln!(out, "    def Camera \"Camera\"\n    {{");
    let _ = writeln!(out, "        float focalLength = {}", (k.fx * mm) as f32);
    let _ = writeln!(
        out,
        "        float horizontalAperture = {}",
        FILM_WIDTH as f32
    );
    let _ = writeln!(
        out,
        "        float verticalAperture = {}",
        (k.height as f64 * vertical) as f32
    );
    // The principal point off the image centre shifts the film back. Pixel centres are at integer
    // (u, v), so the centre of the image is ((W − 1)/2, (H − 1)/2); v grows downward, USD's y up.
    let (u0, v0) = k.image_centre();
    let _ = writeln!(
        out,
        "        float horizontalApertureOffset = {}",
        ((u0 - k.cx) * mm) as f32
    );
    let _ = writeln!(
        out,
        "        float verticalApertureOffset = {}",
        ((k.cy - v0) * vertical) as f32
    );
    let _ = writeln!(out, "        float2 clippingRange = (0.01, 1000)");
    let _ = writeln!(out, "        token projection = \"perspective\"");
    let flip = opencv_to_gl_camera();
    let pose = |f: usize| {
        let g = scene.camera_y_up(f);
        DMat4::from_rotation_translation(g.rotation * flip, g.translation)
    };
    let _ = writeln!(out, "        matrix4d xformOp:transform.timeSamples = {{");
    for f in scene.frames.clone() {
        let _ = write!(out, "            {}: ", f - scene.frames.start);
        matrix(out, pose(f));
        out.push_str(",\n");
    }
    let _ = writeln!(
        out,
        "        }}\n        uniform token[] xformOpOrder = [\"xformOp:transform\"]\n    }}\n"
    );
}

fn add_cloud(out: &mut String, scene: &Scene) {
    let points = scene.cloud_y_up();
    let _ = writeln!(out, "    def Points \"SceneCloud\"\n    {{");
    write_extent(out, "        ", &points);
    let _ = write!(out, "        point3f[] points = ");
    list(out, &points, |o, p| vec3(o, *p));
    let _ = write!(out, "\n        color3f[] primvars:displayColor = ");
    list(out, &scene.cloud.rgb, |o, c| {
        let _ = write!(
            o,
            "({}, {}, {})",
            srgb_to_linear(c[0]),
            srgb_to_linear(c[1]),
            srgb_to_linear(c[2])
        );
    });
    let _ = writeln!(out, " (\n            interpolation = \"vertex\"\n        )");
    let _ = writeln!(
        out,
        "        float[] widths = [0.01] (\n            interpolation = \"constant\"\n        )\n    }}\n"
    );
}

fn add_trajectory(out: &mut String, scene: &Scene) {
    let centres: Vec<Vec3> = scene
        .frames
        .clone()
        .map(|f| scene.camera_y_up(f).translation.as_vec3())
        .collect();
    if centres.len() < 2 {
        return;
    }
    let _ = writeln!(
        out,
        "    def BasisCurves \"Trajectory\"\n    {{\n        uniform token type = \"linear\""
    );
    write_extent(out, "        ", &centres);
    let _ = writeln!(out, "        int[] curveVertexCounts = [{}]", centres.len());
    let _ = write!(out, "        point3f[] points = ");
    list(out, &centres, |o, p| vec3(o, *p));
    let _ = writeln!(
        out,
        "\n        float[] widths = [0.005] (\n            interpolation = \"constant\"\n        )\n        color3f[] primvars:displayColor = [(0.95, 0.85, 0.1)] (\n            interpolation = \"constant\"\n        )\n    }}\n"
    );
}

/// 8-bit sRGB to linear, the colour space of `displayColor`.
fn srgb_to_linear(c: u8) -> f32 {
    let c = c as f32 / 255.0;
    let l = if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    };
    (l * 1e4).round() / 1e4
}

pub fn write(scene: &Scene, rigs: &[Rig], path: &Path) -> Result<Vec<PathBuf>, ExportError> {
    let points = scene.cloud.len();
    let mut out = String::with_capacity(
        4096 + points * 64
            + rigs.len()
                * (rigs
                    .first()
                    .map_or(0, |r| r.rest_vertices.len() * 200 + r.keys.len() * 2400)),
    );
    let end = scene.frames.len().saturating_sub(1);
    let _ = writeln!(
        out,
        "#usda 1.0\n(\n    defaultPrim = \"World\"\n    doc = {}\n    startTimeCode = 0\n    endTimeCode = {end}\n    framesPerSecond = {fps}\n    timeCodesPerSecond = {fps}\n    metersPerUnit = 1\n    upAxis = \"Y\"\n)\n",
        quoted(&format!(
            "synchmr {}: {}",
            env!("CARGO_PKG_VERSION"),
            scene.description
        )),
        fps = scene.fps
    );
    let _ = writeln!(out, "def Xform \"World\" (\n    kind = \"assembly\"\n)\n{{");
    for rig in rigs {
        add_track(&mut out, scene, rig);
    }
    add_camera(&mut out, scene);
    if points > 0 {
        add_cloud(&mut out, scene);
    }
    add_trajectory(&mut out, scene);
    let _ = writeln!(out, "}}");
    atomic::write_bytes(path, out.as_bytes()).map_err(write_error(path))?;
    Ok(vec![path.to_owned()])
}
