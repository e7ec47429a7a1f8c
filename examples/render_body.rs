//! Renders the bundled body model in a walking pose with the project's CPU rasterizer, shaded by
//! face normals, to `screenshots/body_walking.png` (or the path given). A visual check of the
//! 24-joint reduction: the pose parameters below are plain SMPL θ.
//!
//! cargo run --example render_body [-- OUT.png]

use glam::{DQuat, DVec3};
use synchmr::body::BodyModel;
use synchmr::body::motion::walk_pose;
use synchmr::core::raster::{NO_OBJECT, Raster};
use synchmr::core::rotation::{axis_angle_from_quat, quat_from_axis_angle};
use synchmr::core::{BodyParams, Grid, Intrinsics};

fn main() -> anyhow::Result<()> {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "screenshots/body_walking.png".into());
    let model = BodyModel::bundled()?;
    let k = Intrinsics::default_for(480, 640);
    let mut p = BodyParams {
        body_pose: walk_pose(std::f64::consts::FRAC_PI_2, 1.0),
        ..Default::default()
    };
    // Body y-up/+z-forward into the OpenCV camera (y down, looking along +z), turned 60° so the
    // stride shows: R = R_y(60°) · R_x(180°).
    let r = DQuat::from_rotation_y(60f64.to_radians())
        * quat_from_axis_angle(DVec3::new(std::f64::consts::PI, 0.0, 0.0));
    p.global_orient = axis_angle_from_quat(r);
    let pelvis = model.pelvis(&p.betas);
    p.transl = DVec3::new(0.0, 0.0, 2.6) - pelvis;
    let posed = model.forward(&p, true);
    let mut raster = Raster::new(k);
    raster.draw(&posed.vertices, &model.faces, 0);
    let img = shade(&raster, &posed.vertices, &model.faces);
    synchmr::io::images::write_rgb(std::path::Path::new(&out), &img)?;
    println!("wrote {out}");
    Ok(())
}

/// Lambert shading with a head light, on a light grey background.
fn shade(r: &Raster, v: &[DVec3], f: &[[u32; 3]]) -> Grid<[u8; 3]> {
    let light = DVec3::new(-0.3, -0.5, -1.0).normalize();
    r.fragments.map(|frag| {
        if frag.object == NO_OBJECT {
            return [235, 235, 238];
        }
        let t = f[frag.triangle as usize];
        let (a, b, c) = (v[t[0] as usize], v[t[1] as usize], v[t[2] as usize]);
        let n = (b - a).cross(c - a).normalize_or_zero();
        let lambert = n.dot(light).abs();
        let s = 0.25 + 0.75 * lambert;
        [(200.0 * s) as u8, (140.0 * s) as u8, (110.0 * s) as u8]
    })
}
