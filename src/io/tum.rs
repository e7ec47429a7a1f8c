//! TUM RGB-D trajectory files (`timestamp tx ty tz qx qy qz qw`, one pose per line, `#` comments):
//! the format evo and every SLAM tool read. Poses are `world_from_cam` (camera to world), metres.
//! Also the timestamp association evo uses (`evo.core.sync.associate_trajectories`), so that our
//! ATE and evo's pair the same poses.

use std::path::{Path, PathBuf};

use glam::{DQuat, DVec3};

use crate::core::Se3;

#[derive(Debug, thiserror::Error)]
pub enum TumError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}: {what}")]
    Line {
        path: PathBuf,
        line: usize,
        what: String,
    },
    #[error("{path}: no poses (a TUM file has lines `t tx ty tz qx qy qz qw`)")]
    Empty { path: PathBuf },
    #[error("{path}: cannot write: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// A timestamped camera trajectory.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trajectory {
    /// Seconds, strictly increasing.
    pub timestamps: Vec<f64>,
    pub world_from_cam: Vec<Se3>,
}

impl Trajectory {
    pub fn len(&self) -> usize {
        self.timestamps.len()
    }

    pub fn is_empty(&self) -> bool {
        self.timestamps.is_empty()
    }

    /// Camera centres in the world frame.
    pub fn positions(&self) -> Vec<DVec3> {
        self.world_from_cam.iter().map(|p| p.translation).collect()
    }

    /// Total length of the camera path in metres.
    pub fn path_length_m(&self) -> f64 {
        self.world_from_cam
            .windows(2)
            .map(|w| (w[1].translation - w[0].translation).length())
            .sum()
    }

    /// Poses `subset` of this trajectory, in order.
    pub fn select(&self, subset: &[usize]) -> Self {
        Self {
            timestamps: subset.iter().map(|&i| self.timestamps[i]).collect(),
            world_from_cam: subset.iter().map(|&i| self.world_from_cam[i]).collect(),
        }
    }
}

pub fn read_tum(path: &Path) -> Result<Trajectory, TumError> {
    let text = std::fs::read_to_string(path).map_err(|source| TumError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_tum(&text, path)
}

/// Parses TUM text; `path` names the source in errors.
pub fn parse_tum(text: &str, path: &Path) -> Result<Trajectory, TumError> {
    let mut out = Trajectory::default();
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let err = |what: String| TumError::Line {
            path: path.to_owned(),
            line: line_no,
            what,
        };
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        // evo accepts spaces and commas as separators.
        let fields: Vec<&str> = line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|f| !f.is_empty())
            .collect();
        if fields.len() != 8 {
            return Err(err(format!(
                "expected 8 values `t tx ty tz qx qy qz qw`, found {}",
                fields.len()
            )));
        }
        let mut v = [0.0f64; 8];
        for (k, f) in fields.iter().enumerate() {
            v[k] = f
                .parse::<f64>()
                .map_err(|_| err(format!("value {} `{f}` is not a number", k + 1)))?;
            if !v[k].is_finite() {
                return Err(err(format!("value {} `{f}` is not finite", k + 1)));
            }
        }
        let q = DQuat::from_xyzw(v[4], v[5], v[6], v[7]);
        let norm = q.length();
        if !(0.5..=1.5).contains(&norm) {
            return Err(err(format!(
                "quaternion ({}, {}, {}, {}) has norm {norm:.4}, not a rotation",
                v[4], v[5], v[6], v[7]
            )));
        }
        let t = v[0];
        if let Some(&prev) = out.timestamps.last() {
            if t == prev {
                return Err(err(format!("duplicate timestamp {t}")));
            }
            if t < prev {
                return Err(err(format!(
                    "timestamp {t} comes after {prev}: timestamps must increase"
                )));
            }
        }
        out.timestamps.push(t);
        out.world_from_cam
            .push(Se3::new(q / norm, DVec3::new(v[1], v[2], v[3])));
    }
    if out.is_empty() {
        return Err(TumError::Empty {
            path: path.to_owned(),
        });
    }
    Ok(out)
}

/// The TUM text of a trajectory (quaternions with w ≥ 0, full precision).
pub fn format_tum(traj: &Trajectory) -> String {
    let mut s = String::from("# timestamp tx ty tz qx qy qz qw  (world_from_cam, metres)\n");
    for (t, p) in traj.timestamps.iter().zip(&traj.world_from_cam) {
        let q = if p.rotation.w < 0.0 {
            -p.rotation
        } else {
            p.rotation
        };
        let x = p.translation;
        s.push_str(&format!(
            "{t:.6} {} {} {} {} {} {} {}\n",
            x.x, x.y, x.z, q.x, q.y, q.z, q.w
        ));
    }
    s
}

pub fn write_tum(path: &Path, traj: &Trajectory) -> Result<(), TumError> {
    super::atomic::write_bytes(path, format_tum(traj).as_bytes()).map_err(|source| {
        TumError::Write {
            path: path.to_owned(),
            source,
        }
    })
}

/// Pairs poses by timestamp as evo does: each stamp of the shorter trajectory takes the nearest
/// stamp of the longer one if it lies within `max_diff_s` (evo's default is 0.01 s). Returns
/// index pairs (into `a`, into `b`).
pub fn associate(a: &Trajectory, b: &Trajectory, max_diff_s: f64) -> Vec<(usize, usize)> {
    let b_longer = b.len() > a.len();
    let (short, long) = if b_longer { (a, b) } else { (b, a) };
    let mut pairs = Vec::new();
    for (i, &t) in short.timestamps.iter().enumerate() {
        // Nearest stamp in the sorted longer list (ties go to the earlier one, as argmin does).
        let k = long.timestamps.partition_point(|&x| x < t);
        let best = [k.checked_sub(1), (k < long.len()).then_some(k)]
            .into_iter()
            .flatten()
            .min_by(|&x, &y| {
                (long.timestamps[x] - t)
                    .abs()
                    .total_cmp(&(long.timestamps[y] - t).abs())
            });
        if let Some(j) = best.filter(|&j| (long.timestamps[j] - t).abs() <= max_diff_s) {
            pairs.push(if b_longer { (i, j) } else { (j, i) });
        }
    }
    pairs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_normalises() {
        let text = "# comment\n0.0 1 2 3 0 0 0 1\n0.1 1.5 2 3 0 0 0.7071068 0.7071068\n";
        let t = parse_tum(text, Path::new("a.txt")).unwrap();
        assert_eq!(t.len(), 2);
        let back = parse_tum(&format_tum(&t), Path::new("b.txt")).unwrap();
        assert!(
            (back.world_from_cam[1]
                .rotation
                .dot(t.world_from_cam[1].rotation)
                - 1.0)
                .abs()
                < 1e-12
        );
        assert!((t.path_length_m() - 0.5).abs() < 1e-12);
    }

    #[test]
    fn bad_lines_are_named() {
        let cases = [
            ("0 1 2 3 0 0 0\n", "a.txt:1: expected 8 values"),
            ("0 1 2 x 0 0 0 1\n", "a.txt:1: value 4 `x` is not a number"),
            (
                "0 1 2 3 0 0 0 1\n0 1 2 3 0 0 0 1\n",
                "a.txt:2: duplicate timestamp 0",
            ),
            (
                "1 1 2 3 0 0 0 1\n0.5 1 2 3 0 0 0 1\n",
                "a.txt:2: timestamp 0.5 comes after 1",
            ),
            (
                "0 1 2 3 0 0 0 0\n",
                "a.txt:1: quaternion (0, 0, 0, 0) has norm 0.0000",
            ),
            (
                "0 nan 2 3 0 0 0 1\n",
                "a.txt:1: value 2 `nan` is not finite",
            ),
            ("# only a comment\n", "a.txt: no poses"),
        ];
        for (text, expected) in cases {
            let e = parse_tum(text, Path::new("a.txt")).unwrap_err().to_string();
            assert!(
                e.starts_with(expected),
                "{e:?} should start with {expected:?}"
            );
        }
    }

    #[test]
    fn association_takes_the_nearest_stamp_within_tolerance() {
        let mk = |ts: &[f64]| Trajectory {
            timestamps: ts.to_vec(),
            world_from_cam: vec![Se3::IDENTITY; ts.len()],
        };
        let a = mk(&[0.0, 0.1, 0.2, 0.3, 0.4]);
        let b = mk(&[0.004, 0.2049, 0.33]);
        assert_eq!(associate(&a, &b, 0.01), vec![(0, 0), (2, 1)]);
        assert_eq!(associate(&b, &a, 0.01), vec![(0, 0), (1, 2)]);
    }
}
