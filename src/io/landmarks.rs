//! A person track's landmarks on disk (the `people` stage's `landmarks/person_NN.npz`):
//! `frame_ids (N,)`, `image (N,33,2)` pixels of the working resolution, `visibility (N,33)`,
//! `world (N,33,3)` metres (hip-centred, camera-aligned), `size_px (N,)` and scalar `track_id`.

use std::path::Path;

use glam::{DVec2, DVec3};

use super::npz::{self, Npz, NpzError, NpzOut};
use crate::core::landmarks::{LANDMARKS, LandmarkFrame};

const HINT: &str = " (expected a landmark .npz: frame_ids, image, visibility, world, size_px)";

pub fn write_landmarks(path: &Path, id: u32, frames: &[LandmarkFrame]) -> Result<(), NpzError> {
    let n = frames.len();
    let mut out = NpzOut::new();
    out.add(
        "frame_ids",
        &[n],
        frames.iter().map(|f| f.frame as i64).collect::<Vec<i64>>(),
    );
    out.add(
        "image",
        &[n, LANDMARKS, 2],
        frames
            .iter()
            .flat_map(|f| f.image.iter().flat_map(|p| p.to_array()))
            .collect::<Vec<f64>>(),
    );
    out.add(
        "visibility",
        &[n, LANDMARKS],
        frames
            .iter()
            .flat_map(|f| f.visibility.iter().map(|v| f64::from(*v)))
            .collect::<Vec<f64>>(),
    );
    out.add(
        "world",
        &[n, LANDMARKS, 3],
        frames
            .iter()
            .flat_map(|f| f.world.iter().flat_map(|p| p.to_array()))
            .collect::<Vec<f64>>(),
    );
    out.add(
        "size_px",
        &[n],
        frames.iter().map(|f| f.size_px).collect::<Vec<f64>>(),
    );
    out.add("track_id", &[], vec![i64::from(id)]);
    out.write(path)
}

/// Reads a landmark track: its id (`default_id` without `track_id`) and frames in file order.
pub fn read_landmarks(path: &Path, default_id: u32) -> Result<(u32, Vec<LandmarkFrame>), NpzError> {
    let mut f = Npz::open(path)?;
    let ids = f.ints("frame_ids", HINT)?;
    let n = ids.len();
    npz::check_shape(path, "frame_ids", ids.shape(), &[Some(n)])?;
    let image = f.floats("image", HINT)?;
    npz::check_floats(path, "image", &image, &[Some(n), Some(LANDMARKS), Some(2)])?;
    let vis = f.floats("visibility", HINT)?;
    npz::check_floats(path, "visibility", &vis, &[Some(n), Some(LANDMARKS)])?;
    let world = f.floats("world", HINT)?;
    npz::check_floats(path, "world", &world, &[Some(n), Some(LANDMARKS), Some(3)])?;
    let size = f.floats("size_px", HINT)?;
    npz::check_floats(path, "size_px", &size, &[Some(n)])?;
    let id = if f.has("track_id") {
        f.ints("track_id", HINT)?
            .iter()
            .next()
            .copied()
            .unwrap_or(i64::from(default_id))
    } else {
        i64::from(default_id)
    };
    let bad = |what: String| NpzError::Values {
        path: path.into(),
        key: "frame_ids".into(),
        what,
    };
    let mut frames = Vec::with_capacity(n);
    for i in 0..n {
        let frame = usize::try_from(ids[[i]]).map_err(|_| {
            bad(format!(
                "entry {i} is {}, expected a frame index ≥ 0",
                ids[[i]]
            ))
        })?;
        if frames
            .last()
            .is_some_and(|l: &LandmarkFrame| l.frame >= frame)
        {
            return Err(bad(format!(
                "entry {i} is {frame}, expected strictly increasing frame ids"
            )));
        }
        frames.push(LandmarkFrame {
            frame,
            image: std::array::from_fn(|k| DVec2::new(image[[i, k, 0]], image[[i, k, 1]])),
            visibility: std::array::from_fn(|k| vis[[i, k]] as f32),
            world: std::array::from_fn(|k| {
                DVec3::new(world[[i, k, 0]], world[[i, k, 1]], world[[i, k, 2]])
            }),
            size_px: size[[i]],
        });
    }
    Ok((u32::try_from(id).unwrap_or(default_id), frames))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn landmarks_round_trip_and_unsorted_frames_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("person_02.npz");
        let f = |frame: usize| LandmarkFrame {
            frame,
            image: std::array::from_fn(|k| DVec2::new(k as f64, 2.0)),
            visibility: [0.75; LANDMARKS],
            world: std::array::from_fn(|k| DVec3::new(0.0, k as f64 * 0.01, 1.0)),
            size_px: 120.0,
        };
        write_landmarks(&p, 2, &[f(3), f(5)]).unwrap();
        let (id, back) = read_landmarks(&p, 0).unwrap();
        assert_eq!((id, back), (2, vec![f(3), f(5)]));
        write_landmarks(&p, 2, &[f(5), f(3)]).unwrap();
        let e = read_landmarks(&p, 0).unwrap_err().to_string();
        assert!(
            e.contains("person_02.npz") && e.contains("strictly increasing"),
            "{e}"
        );
    }
}
