//! Body tracks on disk: one `.npz` per person with the keys GVHMR, WHAM and TRAM use —
//! `global_orient (N,3)`, `body_pose (N,69)` (or `(N,63)`: 21 joints, no hands), `betas (N,10)`
//! (or `(10,)`, one shape for the track), `transl (N,3)`, `frame_ids (N,)`, all axis-angle and
//! metres — plus our optional `interpolated (N,)` flags and scalar `track_id`.

use std::path::Path;

use glam::DVec3;

use super::npz::{self, Npz, NpzError, NpzOut};
use crate::core::sequence::{BODY_JOINTS, NUM_BETAS};
use crate::core::{BodyParams, BodyTrack};

const HINT: &str =
    " (expected a body-track .npz: global_orient, body_pose, betas, transl, frame_ids)";

/// Reads a track; `default_id` is used when the file has no `track_id`.
pub fn read_track(path: &Path, default_id: u32) -> Result<BodyTrack, NpzError> {
    let mut f = Npz::open(path)?;
    let orient = f.floats("global_orient", HINT)?;
    npz::check_floats(path, "global_orient", &orient, &[None, Some(3)])?;
    let n = orient.shape()[0];
    let pose = f.floats("body_pose", HINT)?;
    npz::check_floats(path, "body_pose", &pose, &[Some(n), None])?;
    let pose_width = pose.shape()[1];
    if pose_width != 3 * BODY_JOINTS && pose_width != 63 {
        return Err(NpzError::Shape {
            path: path.into(),
            key: "body_pose".into(),
            found: pose.shape().to_vec(),
            expected: format!("({n}, 69) or ({n}, 63)"),
        });
    }
    let transl = f.floats("transl", HINT)?;
    npz::check_floats(path, "transl", &transl, &[Some(n), Some(3)])?;
    let betas = f.floats("betas", HINT)?;
    let shared_betas = betas.ndim() == 1;
    if shared_betas {
        npz::check_floats(path, "betas", &betas, &[None])?;
    } else {
        npz::check_floats(path, "betas", &betas, &[Some(n), None])?;
    }
    let frame_ids = f.ints("frame_ids", HINT)?;
    npz::check_shape(path, "frame_ids", frame_ids.shape(), &[Some(n)])?;
    let interpolated = if f.has("interpolated") {
        let a = f.ints("interpolated", HINT)?;
        npz::check_shape(path, "interpolated", a.shape(), &[Some(n)])?;
        a.iter().map(|v| *v != 0).collect()
    } else {
        vec![false; n]
    };
    let id = if f.has("track_id") {
        f.ints("track_id", HINT)?
            .iter()
            .next()
            .copied()
            .unwrap_or(default_id as i64) as u32
    } else {
        default_id
    };
    let mut track = BodyTrack {
        id,
        frame_ids: Vec::with_capacity(n),
        params: Vec::with_capacity(n),
        interpolated,
    };
    for i in 0..n {
        let fid = frame_ids[[i]];
        if fid < 0 {
            return Err(NpzError::Read {
                path: path.into(),
                key: "frame_ids".into(),
                reason: format!("entry {i} is negative ({fid})"),
            });
        }
        track.frame_ids.push(fid as usize);
        track
            .params
            .push(body_params(i, &orient, &pose, &transl, &betas));
    }
    track.validate().map_err(|reason| NpzError::Read {
        path: path.into(),
        key: "frame_ids".into(),
        reason,
    })?;
    Ok(track)
}

/// Row `i` of the checked arrays as body parameters (`betas` one row for the track when 1-D; a
/// 63-wide pose leaves the hands at rest).
fn body_params(
    i: usize,
    orient: &ndarray::ArrayD<f64>,
    pose: &ndarray::ArrayD<f64>,
    transl: &ndarray::ArrayD<f64>,
    betas: &ndarray::ArrayD<f64>,
) -> BodyParams {
    let mut p = BodyParams {
        global_orient: DVec3::new(orient[[i, 0]], orient[[i, 1]], orient[[i, 2]]),
        transl: DVec3::new(transl[[i, 0]], transl[[i, 1]], transl[[i, 2]]),
        ..Default::default()
    };
    for j in 0..pose.shape()[1] / 3 {
        p.body_pose[j] = DVec3::new(pose[[i, 3 * j]], pose[[i, 3 * j + 1]], pose[[i, 3 * j + 2]]);
    }
    let shared_betas = betas.ndim() == 1;
    let nb = if shared_betas {
        betas.shape()[0]
    } else {
        betas.shape()[1]
    }
    .min(NUM_BETAS);
    for b in 0..nb {
        p.betas[b] = if shared_betas {
            betas[[b]]
        } else {
            betas[[i, b]]
        };
    }
    p
}

/// Writes a track atomically with 69-wide `body_pose` and per-frame `betas`.
pub fn write_track(path: &Path, track: &BodyTrack) -> Result<(), NpzError> {
    let n = track.len();
    let mut out = NpzOut::new();
    let v3 = |f: &dyn Fn(&BodyParams) -> DVec3| {
        track
            .params
            .iter()
            .flat_map(|p| f(p).to_array())
            .collect::<Vec<f64>>()
    };
    out.add("global_orient", &[n, 3], v3(&|p| p.global_orient));
    out.add(
        "body_pose",
        &[n, 3 * BODY_JOINTS],
        track
            .params
            .iter()
            .flat_map(|p| p.body_pose.iter().flat_map(|v| v.to_array()))
            .collect::<Vec<f64>>(),
    );
    out.add(
        "betas",
        &[n, NUM_BETAS],
        track
            .params
            .iter()
            .flat_map(|p| p.betas)
            .collect::<Vec<f64>>(),
    );
    out.add("transl", &[n, 3], v3(&|p| p.transl));
    out.add(
        "frame_ids",
        &[n],
        track
            .frame_ids
            .iter()
            .map(|&f| f as i64)
            .collect::<Vec<i64>>(),
    );
    out.add(
        "interpolated",
        &[n],
        track
            .interpolated
            .iter()
            .map(|&b| b as u8)
            .collect::<Vec<u8>>(),
    );
    out.add("track_id", &[], vec![track.id as i64]);
    out.write(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_bad_shapes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("person_00.npz");
        let mut params = BodyParams::default();
        params.body_pose[22] = DVec3::new(0.1, 0.2, 0.3);
        params.betas[9] = -1.5;
        params.transl = DVec3::new(1.0, 2.0, 3.0);
        let track = BodyTrack {
            id: 4,
            frame_ids: vec![2, 3, 7],
            params: vec![params; 3],
            interpolated: vec![false, true, false],
        };
        write_track(&p, &track).unwrap();
        assert_eq!(read_track(&p, 0).unwrap(), track);

        let mut bad = NpzOut::new();
        bad.add("global_orient", &[2, 3], vec![0.0f64; 6]);
        bad.add("body_pose", &[2, 60], vec![0.0f64; 120]);
        bad.write(&p).unwrap();
        let e = read_track(&p, 0).unwrap_err().to_string();
        assert!(
            e.contains("person_00.npz")
                && e.contains("`body_pose` has shape [2, 60], expected (2, 69) or (2, 63)"),
            "{e}"
        );
    }
}
