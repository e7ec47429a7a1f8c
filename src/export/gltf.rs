//! glTF 2.0 writer (.glb, or .gltf with its .bin beside it), the document built with `gltf-json`.
//! Per track: a skeleton under one `person_NN_rig` node and a skinned mesh (the shaped rest mesh,
//! one node per joint, inverse bind matrices translate(−J_k(β̄)), 4 influences per vertex) and
//! animation channels for every joint's rotation and the pelvis translation, one key per frame; a
//! track absent from a frame is hidden by a STEP scale of 0 on its pelvis. The camera is an
//! animated glTF camera (looking down −z, +y up: the OpenCV axes turned half a turn about x), the
//! cloud a POINTS primitive with COLOR_0, and the trajectory (plus optional frusta) lines.

use std::io::Write;
use std::path::{Path, PathBuf};

use glam::{DQuat, Vec3};
use gltf_json as json;
use json::validation::{Checked::Valid, USize64};
use json::{Index, accessor, animation, mesh};

use super::rig::Rig;
use super::{ExportError, Scene, frustum_corners, opencv_to_gl_camera, track_colour, write_error};
use crate::io::atomic;

mod builder;
use builder::{Builder, Kind};

fn push_channel(
    channels: &mut Vec<animation::Channel>,
    samplers: &mut Vec<animation::Sampler>,
    node: Index<json::Node>,
    path: animation::Property,
    input: Index<accessor::Accessor>,
    output: Index<accessor::Accessor>,
    step: bool,
) {
    let sampler = Index::new(samplers.len() as u32);
    let interpolation = if step {
        animation::Interpolation::Step
    } else {
        animation::Interpolation::Linear
    };
    samplers.push(animation::Sampler {
        extensions: None,
        extras: Default::default(),
        input,
        interpolation: Valid(interpolation),
        output,
    });
    channels.push(animation::Channel {
        sampler,
        target: animation::Target {
            extensions: None,
            extras: Default::default(),
            node,
            path: Valid(path),
        },
        extensions: None,
        extras: Default::default(),
    });
}

fn f32q(q: DQuat) -> [f32; 4] {
    q.as_quat().normalize().to_array()
}

/// Adds the rig's skeleton (under one `person_NN_rig` node), skinned mesh and animation channels;
/// returns the scene's root nodes.
fn add_track(
    b: &mut Builder,
    scene: &Scene,
    rig: &Rig,
    channels: &mut Vec<animation::Channel>,
    samplers: &mut Vec<animation::Sampler>,
) -> Vec<Index<json::Node>> {
    let name = format!("person_{:02}", rig.id);
    let nj = rig.parents.len();
    // Joint nodes in index order: children always come after their parents.
    let first = b.root.nodes.len() as u32;
    let joint_node = |j: usize| Index::<json::Node>::new(first + j as u32);
    let rest_key = rig.keys.first();
    for j in 0..nj {
        let children: Vec<_> = rig.children(j).map(joint_node).collect();
        let translation = if j == 0 {
            rest_key.map_or(rig.rest_joints[0], |k| k.root_translation)
        } else {
            rig.rest_local_translation(j)
        };
        let rotation = rest_key.map_or(DQuat::IDENTITY, |k| k.rotations[j]);
        b.node(json::Node {
            name: Some(format!("{name}_{}", rig.joint_names[j])),
            children: (!children.is_empty()).then_some(children),
            translation: Some(translation.as_vec3().to_array()),
            rotation: Some(json::scene::UnitQuaternion(f32q(rotation))),
            ..Default::default()
        });
    }
    let mesh_node = add_skinned_mesh(b, rig, &name, first);
    if !rig.keys.is_empty() {
        add_animation(b, scene, rig, first, channels, samplers);
    }
    // One root node per track holding its skeleton: importers (Blender's among them) make one
    // armature per such subtree, where skeletons at the scene root are merged into one. The
    // skinned mesh stays a root node, as the spec asks (parent transforms do not move a skin).
    let rig_node = b.node(json::Node {
        name: Some(format!("{name}_rig")),
        children: Some(vec![joint_node(0)]),
        ..Default::default()
    });
    vec![rig_node, mesh_node]
}

/// Track `rig`'s skin (inverse bind matrices translate(−J_k(β̄)), joints from node `first`) and its
/// skinned rest mesh with 4 influences per vertex; returns the mesh's node.
fn add_skinned_mesh(b: &mut Builder, rig: &Rig, name: &str, first: u32) -> Index<json::Node> {
    let nj = rig.parents.len();
    let joint_node = |j: usize| Index::<json::Node>::new(first + j as u32);
    let ibm: Vec<[f32; 16]> = rig
        .rest_joints
        .iter()
        .map(|j| glam::Mat4::from_translation(-j.as_vec3()).to_cols_array())
        .collect();
    let ibm = b.accessor(
        bytemuck::cast_slice(&ibm),
        nj,
        accessor::ComponentType::F32,
        accessor::Type::Mat4,
        Kind::Other,
        false,
        None,
    );
    let skin = b.root.push(json::Skin {
        extensions: None,
        extras: Default::default(),
        inverse_bind_matrices: Some(ibm),
        joints: (0..nj).map(joint_node).collect(),
        name: Some(format!("{name}_skin")),
        skeleton: Some(joint_node(0)),
    });

    let positions = b.vec3s(&rig.rest_vertices, Kind::Vertex, true);
    let normals = b.vec3s(&rig.normals, Kind::Vertex, false);
    let joints: Vec<[u16; 4]> = rig.influences.iter().map(|s| s.map(|(j, _)| j)).collect();
    let joints = b.accessor(
        bytemuck::cast_slice(&joints),
        joints.len(),
        accessor::ComponentType::U16,
        accessor::Type::Vec4,
        Kind::Vertex,
        false,
        None,
    );
    let weights: Vec<[f32; 4]> = rig.influences.iter().map(|s| s.map(|(_, w)| w)).collect();
    let weights = b.vec4s(&weights, Kind::Vertex);
    let indices: Vec<u32> = rig.faces.iter().flatten().copied().collect();
    let indices = b.accessor(
        bytemuck::cast_slice(&indices),
        indices.len(),
        accessor::ComponentType::U32,
        accessor::Type::Scalar,
        Kind::Index,
        false,
        None,
    );
    let material = b.material(name, track_colour(rig.id), 0.7);
    let mesh = b.mesh(
        name,
        vec![
            (mesh::Semantic::Positions, positions),
            (mesh::Semantic::Normals, normals),
            (mesh::Semantic::Joints(0), joints),
            (mesh::Semantic::Weights(0), weights),
        ],
        Some(indices),
        mesh::Mode::Triangles,
        Some(material),
    );
    b.node(json::Node {
        name: Some(name.to_owned()),
        mesh: Some(mesh),
        skin: Some(skin),
        ..Default::default()
    })
}

/// Track `rig`'s animation: the pelvis translation and every joint's rotation that moves, one key
/// per frame, and its visibility as STEP scale keys (0 on the frames it is absent from).
fn add_animation(
    b: &mut Builder,
    scene: &Scene,
    rig: &Rig,
    first: u32,
    channels: &mut Vec<animation::Channel>,
    samplers: &mut Vec<animation::Sampler>,
) {
    let nj = rig.parents.len();
    let joint_node = |j: usize| Index::<json::Node>::new(first + j as u32);
    let times: Vec<f32> = rig
        .keys
        .iter()
        .map(|k| scene.time_of(k.frame) as f32)
        .collect();
    let input = b.times(&times);
    let root_t: Vec<Vec3> = rig
        .keys
        .iter()
        .map(|k| k.root_translation.as_vec3())
        .collect();
    let out = b.vec3s(&root_t, Kind::Other, false);
    push_channel(
        channels,
        samplers,
        joint_node(0),
        animation::Property::Translation,
        input,
        out,
        false,
    );
    for j in 0..nj {
        let q: Vec<[f32; 4]> = rig.keys.iter().map(|k| f32q(k.rotations[j])).collect();
        if q.iter().all(|x| *x == q[0]) && j > 0 {
            continue; // A joint that never moves (hands of a 21-joint source, extra joints).
        }
        let out = b.vec4s(&q, Kind::Other);
        push_channel(
            channels,
            samplers,
            joint_node(j),
            animation::Property::Rotation,
            input,
            out,
            false,
        );
    }
    // Visibility: scale 1 on frames the track has, 0 on the others (STEP keys at changes).
    let changes = rig.presence_changes(scene.frames.clone());
    let vis_t: Vec<f32> = changes
        .iter()
        .map(|(f, _)| scene.time_of(*f) as f32)
        .collect();
    let vis: Vec<Vec3> = changes
        .iter()
        .map(|(_, p)| Vec3::splat(if *p { 1.0 } else { 0.0 }))
        .collect();
    if vis.len() > 1 || vis.first().is_some_and(|v| v.x == 0.0) {
        let input = b.times(&vis_t);
        let out = b.vec3s(&vis, Kind::Other, false);
        push_channel(
            channels,
            samplers,
            joint_node(0),
            animation::Property::Scale,
            input,
            out,
            true,
        );
    }
}

fn add_camera(
    b: &mut Builder,
    scene: &Scene,
    channels: &mut Vec<animation::Channel>,
    samplers: &mut Vec<animation::Sampler>,
) -> Index<json::Node> {
    let k = &scene.intrinsics;
    let yfov = 2.0 * (k.height as f64 / (2.0 * k.fy)).atan();
    let aspect = (k.width as f64 / k.fx) / (k.height as f64 / k.fy);
    let camera = b.root.push(json::Camera {
        name: Some("camera".into()),
        orthographic: None,
        perspective: Some(json::camera::Perspective {
            aspect_ratio: Some(aspect as f32),
            yfov: yfov as f32,
            zfar: Some(1000.0),
            znear: 0.01,
            extensions: None,
            extras: Default::default(),
        }),
        type_: Valid(json::camera::Type::Perspective),
        extensions: None,
        extras: Default::default(),
    });
    let flip = opencv_to_gl_camera();
    let poses: Vec<(Vec3, [f32; 4])> = scene
        .frames
        .clone()
        .map(|f| scene.camera_y_up(f))
        .map(|g| (g.translation.as_vec3(), f32q(g.rotation * flip)))
        .collect();
    let (t0, r0) = poses[0];
    let node = b.node(json::Node {
        name: Some("camera".into()),
        camera: Some(camera),
        translation: Some(t0.to_array()),
        rotation: Some(json::scene::UnitQuaternion(r0)),
        ..Default::default()
    });
    if poses.len() > 1 {
        let times: Vec<f32> = scene
            .frames
            .clone()
            .map(|f| scene.time_of(f) as f32)
            .collect();
        let input = b.times(&times);
        let t: Vec<Vec3> = poses.iter().map(|p| p.0).collect();
        let mut r: Vec<[f32; 4]> = poses.iter().map(|p| p.1).collect();
        for i in 1..r.len() {
            if glam::Vec4::from(r[i]).dot(glam::Vec4::from(r[i - 1])) < 0.0 {
                r[i] = r[i].map(|x| -x);
            }
        }
        let t = b.vec3s(&t, Kind::Other, false);
        push_channel(
            channels,
            samplers,
            node,
            animation::Property::Translation,
            input,
            t,
            false,
        );
        let r = b.vec4s(&r, Kind::Other);
        push_channel(
            channels,
            samplers,
            node,
            animation::Property::Rotation,
            input,
            r,
            false,
        );
    }
    node
}

/// The trajectory as a line strip and, every `frusta_every` frames, a frustum as lines.
fn add_lines(b: &mut Builder, scene: &Scene) -> Vec<Index<json::Node>> {
    let mut nodes = Vec::new();
    let centres: Vec<Vec3> = scene
        .frames
        .clone()
        .map(|f| scene.camera_y_up(f).translation.as_vec3())
        .collect();
    if centres.len() > 1 {
        let pos = b.vec3s(&centres, Kind::Vertex, true);
        let material = b.material("trajectory", [0.95, 0.85, 0.1], 1.0);
        let mesh = b.mesh(
            "trajectory",
            vec![(mesh::Semantic::Positions, pos)],
            None,
            mesh::Mode::LineStrip,
            Some(material),
        );
        nodes.push(b.node(json::Node {
            name: Some("trajectory".into()),
            mesh: Some(mesh),
            ..Default::default()
        }));
    }
    if scene.frusta_every > 0 {
        let corners = frustum_corners(&scene.intrinsics, 0.15);
        let mut lines: Vec<Vec3> = Vec::new();
        for f in scene.frames.clone().step_by(scene.frusta_every) {
            let g = scene.camera_y_up(f);
            let c = [0, 1, 2, 3].map(|i| g.transform_point(corners[i]).as_vec3());
            let o = g.translation.as_vec3();
            for i in 0..4 {
                lines.extend_from_slice(&[o, c[i], c[i], c[(i + 1) % 4]]);
            }
        }
        let pos = b.vec3s(&lines, Kind::Vertex, true);
        let material = b.material("frusta", [0.9, 0.9, 0.9], 1.0);
        let mesh = b.mesh(
            "frusta",
            vec![(mesh::Semantic::Positions, pos)],
            None,
            mesh::Mode::Lines,
            Some(material),
        );
        nodes.push(b.node(json::Node {
            name: Some("frusta".into()),
            mesh: Some(mesh),
            ..Default::default()
        }));
    }
    nodes
}

fn document(scene: &Scene, rigs: &[Rig]) -> Builder {
    let mut b = Builder {
        root: json::Root::default(),
        bin: Vec::new(),
    };
    b.root.asset = json::Asset {
        generator: Some(format!("synchmr {}", env!("CARGO_PKG_VERSION"))),
        copyright: Some(scene.description.clone()),
        version: "2.0".into(),
        ..Default::default()
    };
    let mut channels = Vec::new();
    let mut samplers = Vec::new();
    let mut roots = Vec::new();
    for rig in rigs {
        roots.extend(add_track(&mut b, scene, rig, &mut channels, &mut samplers));
    }
    roots.push(add_camera(&mut b, scene, &mut channels, &mut samplers));
    if !scene.cloud.is_empty() {
        let pos = b.vec3s(&scene.cloud_y_up(), Kind::Vertex, true);
        let rgba: Vec<[u8; 4]> = scene
            .cloud
            .rgb
            .iter()
            .map(|c| [c[0], c[1], c[2], 255])
            .collect();
        let col = b.accessor(
            bytemuck::cast_slice(&rgba),
            rgba.len(),
            accessor::ComponentType::U8,
            accessor::Type::Vec4,
            Kind::Vertex,
            true,
            None,
        );
        let mesh = b.mesh(
            "scene_cloud",
            vec![
                (mesh::Semantic::Positions, pos),
                (mesh::Semantic::Colors(0), col),
            ],
            None,
            mesh::Mode::Points,
            None,
        );
        roots.push(b.node(json::Node {
            name: Some("scene_cloud".into()),
            mesh: Some(mesh),
            ..Default::default()
        }));
    }
    roots.extend(add_lines(&mut b, scene));
    if !channels.is_empty() {
        b.root.push(json::Animation {
            extensions: None,
            extras: Default::default(),
            channels,
            name: Some("reconstruction".into()),
            samplers,
        });
    }
    let scene_index = b.root.push(json::Scene {
        extensions: None,
        extras: Default::default(),
        name: Some(scene.name.clone()),
        nodes: roots,
    });
    b.root.scene = Some(scene_index);
    while !b.bin.len().is_multiple_of(4) {
        b.bin.push(0);
    }
    b
}

/// Writes `.glb` (`binary`) or `.gltf` + `.bin`; returns the files written.
pub fn write(
    scene: &Scene,
    rigs: &[Rig],
    path: &Path,
    binary: bool,
) -> Result<Vec<PathBuf>, ExportError> {
    let mut b = document(scene, rigs);
    let bin_path = path.with_extension("bin");
    b.root.push(json::Buffer {
        byte_length: USize64::from(b.bin.len()),
        name: None,
        uri: if binary {
            None
        } else {
            bin_path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
        },
        extensions: None,
        extras: Default::default(),
    });
    let text = json::serialize::to_vec(&b.root)
        .map_err(|e| ExportError::Invalid(format!("glTF document: {e}")))?;
    if binary {
        atomic::write_with(path, |f| write_glb(f, &text, &b.bin)).map_err(write_error(path))?;
        Ok(vec![path.to_owned()])
    } else {
        atomic::write_bytes(&bin_path, &b.bin).map_err(write_error(&bin_path))?;
        atomic::write_bytes(path, &text).map_err(write_error(path))?;
        Ok(vec![path.to_owned(), bin_path])
    }
}

/// The GLB container: a 12-byte header, the JSON chunk padded with spaces, the BIN chunk with zeros.
fn write_glb(file: std::fs::File, json_text: &[u8], bin: &[u8]) -> std::io::Result<()> {
    let pad = |n: usize| (4 - n % 4) % 4;
    let json_len = json_text.len() + pad(json_text.len());
    let bin_len = bin.len() + pad(bin.len());
    let total = 12 + 8 + json_len + if bin.is_empty() { 0 } else { 8 + bin_len };
    let total = u32::try_from(total).map_err(|_| std::io::Error::other("the scene is over the 4 GiB a .glb can hold: export .gltf, fewer points or fewer frames"))?;
    let mut w = std::io::BufWriter::new(file);
    w.write_all(b"glTF")?;
    w.write_all(&2u32.to_le_bytes())?;
    w.write_all(&total.to_le_bytes())?;
    w.write_all(&(json_len as u32).to_le_bytes())?;
    w.write_all(b"JSON")?;
    w.write_all(json_text)?;
    w.write_all(&b"   "[..pad(json_text.len())])?;
    if !bin.is_empty() {
        w.write_all(&(bin_len as u32).to_le_bytes())?;
        w.write_all(b"BIN\0")?;
        w.write_all(bin)?;
        w.write_all(&[0u8; 3][..pad(bin.len())])?;
    }
    w.flush()
}
