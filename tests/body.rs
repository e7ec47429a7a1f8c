//! Body model tests: the loader, LBS against an independent numpy reference
//! (tools/lbs_reference.py → tests/fixtures/lbs_golden.npz), the pelvis c(β), and the shape of the
//! bundled Anny-derived model.

use std::path::Path;

use glam::DVec3;
use synchmr::body::model::{JOINT_NAMES, SMPL_PARENTS};
use synchmr::body::{BodyModel, BodyModelError};
use synchmr::core::BodyParams;
use synchmr::io::npz::{Npz, NpzOut};

fn golden() -> Npz {
    Npz::open(Path::new("tests/fixtures/lbs_golden.npz")).unwrap()
}

fn vec3s(a: &ndarray::ArrayD<f64>) -> Vec<DVec3> {
    a.outer_iter()
        .map(|r| DVec3::new(r[0], r[1], r[2]))
        .collect()
}

fn case(g: &mut Npz, i: usize) -> BodyParams {
    let betas = g.floats(&format!("case_{i}_betas"), "").unwrap();
    let pose = g.floats(&format!("case_{i}_pose"), "").unwrap();
    let transl = g.floats(&format!("case_{i}_transl"), "").unwrap();
    let pose: Vec<f64> = pose.iter().copied().collect();
    let mut p = BodyParams {
        global_orient: DVec3::new(pose[0], pose[1], pose[2]),
        ..Default::default()
    };
    for j in 0..23 {
        p.body_pose[j] = DVec3::new(pose[3 + 3 * j], pose[4 + 3 * j], pose[5 + 3 * j]);
    }
    for (b, v) in p.betas.iter_mut().zip(betas.iter()) {
        *b = *v;
    }
    p.transl = DVec3::new(transl[0], transl[1], transl[2]);
    p
}

fn max_err(a: &[DVec3], b: &[DVec3]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (*x - *y).length())
        .fold(0.0, f64::max)
}

#[test]
fn zero_pose_and_shape_give_the_template() {
    let m = BodyModel::bundled().unwrap();
    let posed = m.forward(&BodyParams::default(), true);
    assert!(max_err(&posed.vertices, &m.v_template) < 1e-12);
    let rest = m.rest_joints(&[0.0; 10]);
    assert!(max_err(&posed.joints, &rest) < 1e-12);
}

#[test]
fn lbs_matches_the_numpy_reference_to_1e5_m() {
    let bundled = BodyModel::bundled().unwrap();
    let tiny = BodyModel::load(Path::new("tests/fixtures/tiny_smpl.npz")).unwrap();
    assert!(tiny.has_pose_correctives() && !bundled.has_pose_correctives());
    let mut g = golden();
    let ids: Vec<usize> = g
        .ints("bundled_vertex_ids", "")
        .unwrap()
        .iter()
        .map(|v| *v as usize)
        .collect();
    for i in 0..3 {
        let p = case(&mut g, i);
        let posed = bundled.forward(&p, false);
        let subset: Vec<DVec3> = ids.iter().map(|&v| posed.vertices[v]).collect();
        let e = max_err(
            &subset,
            &vec3s(&g.floats(&format!("bundled_{i}_vertices"), "").unwrap()),
        );
        assert!(e < 1e-5, "bundled case {i}: {e} m");
        let e = max_err(
            &posed.joints,
            &vec3s(&g.floats(&format!("bundled_{i}_joints"), "").unwrap()),
        );
        assert!(e < 1e-5, "bundled case {i} joints: {e} m");
        for (name, correctives) in [("tiny", true), ("tiny_nocorr", false)] {
            let posed = tiny.forward(&p, correctives);
            let e = max_err(
                &posed.vertices,
                &vec3s(&g.floats(&format!("{name}_{i}_vertices"), "").unwrap()),
            );
            assert!(e < 1e-5, "{name} case {i}: {e} m");
            let e = max_err(
                &posed.joints,
                &vec3s(&g.floats(&format!("{name}_{i}_joints"), "").unwrap()),
            );
            assert!(e < 1e-5, "{name} case {i} joints: {e} m");
        }
    }
    // The correctives change the tiny model's mesh in the posed cases, so the test above sees them.
    let p = case(&mut g, 1);
    assert!(
        max_err(
            &tiny.forward(&p, true).vertices,
            &tiny.forward(&p, false).vertices
        ) > 1e-3
    );
}

#[test]
fn pelvis_is_the_rotation_centre_and_joints_agree_with_skinning() {
    let m = BodyModel::bundled().unwrap();
    let mut g = golden();
    let p = case(&mut g, 2);
    let c = m.pelvis(&p.betas);
    assert!((c - m.rest_joints(&p.betas)[0]).length() < 1e-12);
    // Φ turns the body about c(β): the posed pelvis sits at c(β) + Γ whatever Φ and θ are.
    let posed = m.forward(&p, false);
    assert!((posed.joints[0] - (c + p.transl)).length() < 1e-12);
    assert!(max_err(&m.joints(&p), &posed.joints) < 1e-12);
    // Shape moves the pelvis: c(β) is not a constant.
    assert!(
        (m.pelvis(&[2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]) - m.pelvis(&[0.0; 10]))
            .length()
            > 1e-3
    );
}

#[test]
fn bundled_model_is_smpl_shaped_t_posed_y_up_and_real_sized() {
    let m = BodyModel::bundled().unwrap();
    assert_eq!(m.num_joints(), 24);
    assert_eq!(m.parents, SMPL_PARENTS.to_vec());
    assert_eq!(m.num_betas, 10);
    let j = m.rest_joints(&[0.0; 10]);
    let idx = |n: &str| JOINT_NAMES.iter().position(|x| *x == n).unwrap();
    let ys: Vec<f64> = m.v_template.iter().map(|v| v.y).collect();
    let height =
        ys.iter().cloned().fold(f64::MIN, f64::max) - ys.iter().cloned().fold(f64::MAX, f64::min);
    assert!((1.6..1.85).contains(&height), "height {height}");
    // y up: head above pelvis above ankles; the subject's left at +x.
    assert!(j[idx("head")].y > j[idx("pelvis")].y && j[idx("pelvis")].y > j[idx("left_ankle")].y);
    assert!(j[idx("left_wrist")].x > 0.5 && j[idx("right_wrist")].x < -0.5);
    // T-pose: arms horizontal (wrists within 5 cm of shoulder height), legs straight down
    // (ankles within 6 cm of the hips' x).
    for (s, w) in [
        ("left_shoulder", "left_wrist"),
        ("right_shoulder", "right_wrist"),
    ] {
        assert!(
            (j[idx(s)].y - j[idx(w)].y).abs() < 0.05,
            "{s}: {} vs {}",
            j[idx(s)].y,
            j[idx(w)].y
        );
    }
    for (h, a) in [("left_hip", "left_ankle"), ("right_hip", "right_ankle")] {
        assert!(
            (j[idx(h)].x - j[idx(a)].x).abs() < 0.06,
            "{h}: {} vs {}",
            j[idx(h)].x,
            j[idx(a)].x
        );
    }
    // Faces +z: the toes point forward of the ankles.
    assert!(j[idx("left_foot")].z > j[idx("left_ankle")].z + 0.05);
    // β spans real people: ±2σ on the first direction changes height by several centimetres.
    let tall = m.shaped_vertices(&[2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let short = m.shaped_vertices(&[-2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let h = |v: &[DVec3]| {
        v.iter().map(|p| p.y).fold(f64::MIN, f64::max)
            - v.iter().map(|p| p.y).fold(f64::MAX, f64::min)
    };
    assert!((h(&tall) - h(&short)).abs() > 0.05);
}

fn write_model(path: &Path, drop: Option<&str>, nan_in: Option<&str>, bad_shape: Option<&str>) {
    let mut npz = Npz::open(Path::new("tests/fixtures/tiny_smpl.npz")).unwrap();
    let mut out = NpzOut::new();
    for key in [
        "v_template",
        "shapedirs",
        "posedirs",
        "J_regressor",
        "weights",
    ] {
        if drop == Some(key) {
            continue;
        }
        let a = npz.floats(key, "").unwrap();
        let mut shape = a.shape().to_vec();
        let mut data: Vec<f64> = a.iter().copied().collect();
        if nan_in == Some(key) {
            data[4] = f64::NAN;
        }
        if bad_shape == Some(key) {
            shape[0] -= 1;
            data.truncate(shape.iter().product());
        }
        out.add(key, &shape, data);
    }
    for key in ["kintree_table", "f"] {
        if drop == Some(key) {
            continue;
        }
        let a = npz.ints(key, "").unwrap();
        out.add(key, a.shape(), a.iter().copied().collect::<Vec<i64>>());
    }
    out.write(path).unwrap();
}

#[test]
fn malformed_model_files_name_the_file_and_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("model.npz");
    let err = |p: &Path| match BodyModel::load(p) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("loaded a malformed model"),
    };

    write_model(&p, None, None, None);
    assert!(BodyModel::load(&p).is_ok());

    write_model(&p, Some("J_regressor"), None, None);
    let e = err(&p);
    assert!(
        e.contains("model.npz") && e.contains("`J_regressor` is missing"),
        "{e}"
    );

    write_model(&p, None, Some("v_template"), None);
    let e = err(&p);
    assert!(
        e.contains("model.npz") && e.contains("`v_template`") && e.contains("non-finite"),
        "{e}"
    );

    write_model(&p, None, None, Some("weights"));
    let e = err(&p);
    assert!(
        e.contains("`weights` has shape [59, 24], expected (60, 24)"),
        "{e}"
    );

    // posedirs is optional: a model without it loads and has no correctives.
    write_model(&p, Some("posedirs"), None, None);
    assert!(!BodyModel::load(&p).unwrap().has_pose_correctives());

    std::fs::write(&p, b"not a zip").unwrap();
    let e = err(&p);
    assert!(
        e.contains("model.npz") && e.contains("not a readable .npz"),
        "{e}"
    );
    let missing = dir.path().join("nope.npz");
    assert!(matches!(
        BodyModel::load(&missing),
        Err(BodyModelError::Npz(_))
    ));
    assert!(err(&missing).contains("nope.npz: cannot open"));
}

#[test]
fn walking_pose_is_plausible_and_renders() {
    use synchmr::body::motion::walk_pose;
    use synchmr::core::Intrinsics;
    use synchmr::core::raster::Raster;
    let m = BodyModel::bundled().unwrap();
    let idx = |n: &str| JOINT_NAMES.iter().position(|x| *x == n).unwrap();
    let p = BodyParams {
        body_pose: walk_pose(std::f64::consts::FRAC_PI_2, 1.0),
        ..Default::default()
    };
    let posed = m.forward(&p, false);
    let j = &posed.joints;
    // Mid-stride: the left foot is well ahead (+z) of the right, both hands hang below the
    // shoulders, and the lowest vertex is a foot.
    assert!(
        j[idx("left_ankle")].z - j[idx("right_ankle")].z > 0.3,
        "stride {}",
        j[idx("left_ankle")].z - j[idx("right_ankle")].z
    );
    for side in ["left", "right"] {
        assert!(j[idx(&format!("{side}_wrist"))].y < j[idx(&format!("{side}_shoulder"))].y - 0.4);
    }
    let lowest = posed
        .vertices
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.y.total_cmp(&b.1.y))
        .unwrap()
        .1;
    let near_foot = [
        idx("left_foot"),
        idx("right_foot"),
        idx("left_ankle"),
        idx("right_ankle"),
    ]
    .iter()
    .any(|&f| (j[f] - *lowest).length() < 0.2);
    assert!(near_foot);
    // Rendered 3 m in front of a 480×640 camera (body upright in OpenCV axes), the silhouette is
    // as tall as the projection of the body's height, and the rendered depth is the body's.
    let k = Intrinsics::default_for(480, 640);
    let to_cam = |v: &DVec3| DVec3::new(v.x, -v.y, 3.0 - v.z);
    let verts: Vec<DVec3> = posed.vertices.iter().map(to_cam).collect();
    let mut r = Raster::new(k);
    r.draw(&verts, &m.faces, 0);
    let mask = r.mask_of(0);
    let rows: Vec<u32> = (0..k.height)
        .filter(|&y| (0..k.width).any(|x| *mask.get(x, y).unwrap()))
        .collect();
    let px_height = (rows.last().unwrap() - rows.first().unwrap()) as f64;
    let ys: Vec<f64> = verts.iter().map(|v| k.project(*v).unwrap().y).collect();
    let expected =
        ys.iter().cloned().fold(f64::MIN, f64::max) - ys.iter().cloned().fold(f64::MAX, f64::min);
    assert!(
        (px_height - expected).abs() < 2.0,
        "{px_height} vs {expected}"
    );
    let depth = r.depth_of(0);
    let (zmin, zmax) = verts
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v.z), b.max(v.z)));
    let finite: Vec<f64> = depth
        .data
        .iter()
        .filter(|d| d.is_finite())
        .map(|d| *d as f64)
        .collect();
    assert!(finite.iter().all(|d| *d > zmin - 1e-4 && *d < zmax + 1e-4));
    // The visible surface is the front of the body: on average nearer than the pelvis.
    let mean = finite.iter().sum::<f64>() / finite.len() as f64;
    assert!(
        mean < to_cam(&j[0]).z && mean > to_cam(&j[0]).z - 0.3,
        "{mean}"
    );
}

#[test]
fn body_back_faces_can_be_culled_without_changing_the_render() {
    use synchmr::body::motion::walk_pose;
    use synchmr::core::Intrinsics;
    use synchmr::core::raster::Raster;
    let m = BodyModel::bundled().unwrap();
    let k = Intrinsics::default_for(320, 240);
    for (phase, turn) in [(0.3, 0.0), (2.0, 1.2), (4.0, 3.0)] {
        let mut p = BodyParams {
            body_pose: walk_pose(phase, 1.0),
            ..Default::default()
        };
        p.global_orient = synchmr::core::rotation::axis_angle_from_quat(
            glam::DQuat::from_rotation_y(turn) * glam::DQuat::from_rotation_x(std::f64::consts::PI),
        );
        p.transl = DVec3::new(0.2, 0.1, 3.0);
        let v = m.forward(&p, false).vertices;
        let render = |cull| {
            let mut r = Raster::new(k);
            r.cull_positive_area = cull;
            r.draw(&v, &m.faces, 0);
            r.depth_of(0)
        };
        let (full, culled) = (
            render(None),
            render(Some(synchmr::body::BACK_FACE_POSITIVE)),
        );
        let same = full
            .data
            .iter()
            .zip(&culled.data)
            .filter(|(a, b)| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()))
            .count();
        assert!(
            same as f64 / full.data.len() as f64 > 0.9995,
            "{same} of {}",
            full.data.len()
        );
    }
}
