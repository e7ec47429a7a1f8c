//! Point clouds as binary little-endian PLY: `x y z` float32, `red green blue` uint8 and, when
//! given, a `human` uint8 flag (the paper's human-mask channel of P^wm) and a `confidence`
//! float32 (the scene stage's multi-view agreement, 0–1), and an `assumed` uint8 flag (geometry
//! assumed, not measured: the floor from the people). The reader takes exactly
//! what the writer writes (any order of those properties, nothing else) and names the file and the
//! problem otherwise.

use std::path::{Path, PathBuf};

use glam::Vec3;

use super::atomic;

#[derive(Debug, thiserror::Error)]
pub enum PlyError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {what}")]
    Invalid { path: PathBuf, what: String },
    #[error("{path}: cannot write: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// A cloud as stored: positions, colours, optional human flags.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlyCloud {
    pub points: Vec<Vec3>,
    pub rgb: Vec<[u8; 3]>,
    pub human: Option<Vec<u8>>,
    pub confidence: Option<Vec<f32>>,
    /// 1 where the point's geometry is assumed, not measured (the floor from the people seen by
    /// a camera that does not translate).
    pub assumed: Option<Vec<u8>>,
}

pub fn write_ply(path: &Path, cloud: &PlyCloud, comment: &str) -> Result<(), PlyError> {
    let n = cloud.points.len();
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment {}\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n",
        comment.replace('\n', " ")
    );
    if cloud.human.is_some() {
        header.push_str("property uchar human\n");
    }
    if cloud.confidence.is_some() {
        header.push_str("property float confidence\n");
    }
    if cloud.assumed.is_some() {
        header.push_str("property uchar assumed\n");
    }
    header.push_str("end_header\n");
    let stride = 15
        + usize::from(cloud.human.is_some())
        + 4 * usize::from(cloud.confidence.is_some())
        + usize::from(cloud.assumed.is_some());
    let mut bytes = Vec::with_capacity(header.len() + n * stride);
    bytes.extend_from_slice(header.as_bytes());
    for i in 0..n {
        for v in cloud.points[i].to_array() {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        bytes.extend_from_slice(&cloud.rgb.get(i).copied().unwrap_or([128; 3]));
        if let Some(h) = &cloud.human {
            bytes.push(h.get(i).copied().unwrap_or(0));
        }
        if let Some(w) = &cloud.confidence {
            bytes.extend_from_slice(&w.get(i).copied().unwrap_or(0.0).to_le_bytes());
        }
        if let Some(a) = &cloud.assumed {
            bytes.push(a.get(i).copied().unwrap_or(0));
        }
    }
    atomic::write_bytes(path, &bytes).map_err(|source| PlyError::Write {
        path: path.into(),
        source,
    })
}

/// The header's vertex count and properties (name, bytes), of the one layout this reader takes:
/// binary little-endian vertices with float x y z (confidence) and uchar red green blue (human,
/// assumed).
fn parse_header(
    header: &str,
    bad: &dyn Fn(String) -> PlyError,
) -> Result<(usize, Vec<(String, usize)>), PlyError> {
    let mut lines = header.lines();
    if lines.next() != Some("ply") {
        return Err(bad("does not start with `ply`".into()));
    }
    let mut n = None;
    let mut props: Vec<(String, usize)> = Vec::new();
    for line in lines {
        let w: Vec<&str> = line.split_whitespace().collect();
        match w.as_slice() {
            ["format", "binary_little_endian", "1.0"] | ["comment", ..] | ["end_header"] => {}
            ["format", f, ..] => {
                return Err(bad(format!(
                    "format `{f}` is not supported (binary_little_endian 1.0 only)"
                )));
            }
            ["element", "vertex", c] => {
                n = Some(
                    c.parse::<usize>()
                        .map_err(|_| bad(format!("bad vertex count `{c}`")))?,
                )
            }
            ["element", e, ..] => {
                return Err(bad(format!(
                    "element `{e}` is not supported (a point cloud has vertices only)"
                )));
            }
            ["property", "float", name] if ["x", "y", "z", "confidence"].contains(name) => {
                props.push(((*name).into(), 4))
            }
            ["property", "uchar", name]
                if ["red", "green", "blue", "human", "assumed"].contains(name) =>
            {
                props.push(((*name).into(), 1))
            }
            ["property", t, name] => {
                return Err(bad(format!("property `{t} {name}` is not supported")));
            }
            _ => return Err(bad(format!("unexpected header line `{line}`"))),
        }
    }
    let n = n.ok_or_else(|| bad("no `element vertex` line".into()))?;
    Ok((n, props))
}

pub fn read_ply(path: &Path) -> Result<PlyCloud, PlyError> {
    let bytes = std::fs::read(path).map_err(|source| PlyError::Io {
        path: path.into(),
        source,
    })?;
    let bad = |what: String| PlyError::Invalid {
        path: path.into(),
        what,
    };
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .ok_or_else(|| bad("no `end_header` line: not a PLY file".into()))?
        + 11;
    let header =
        std::str::from_utf8(&bytes[..end]).map_err(|_| bad("the header is not text".into()))?;
    let (n, props) = parse_header(header, &bad)?;
    for need in ["x", "y", "z"] {
        if !props.iter().any(|p| p.0 == need) {
            return Err(bad(format!("no `{need}` property")));
        }
    }
    let stride: usize = props.iter().map(|p| p.1).sum();
    let body = &bytes[end..];
    if body.len() != n * stride {
        return Err(bad(format!(
            "{} bytes of vertex data for {n} vertices of {stride} bytes: truncated or padded",
            body.len()
        )));
    }
    let has = |name: &str| props.iter().any(|p| p.0 == name);
    let mut cloud = PlyCloud {
        points: Vec::with_capacity(n),
        rgb: Vec::with_capacity(n),
        human: has("human").then(|| Vec::with_capacity(n)),
        confidence: has("confidence").then(|| Vec::with_capacity(n)),
        assumed: has("assumed").then(|| Vec::with_capacity(n)),
    };
    for rec in body.chunks_exact(stride) {
        let (mut p, mut c, mut h, mut w, mut a, mut off) =
            ([0f32; 3], [128u8; 3], 0u8, 0f32, 0u8, 0);
        for (name, size) in &props {
            let v = &rec[off..off + size];
            match name.as_str() {
                "x" | "y" | "z" => {
                    let x = f32::from_le_bytes([v[0], v[1], v[2], v[3]]);
                    p[(name.as_bytes()[0] - b'x') as usize] = x;
                }
                "red" => c[0] = v[0],
                "green" => c[1] = v[0],
                "blue" => c[2] = v[0],
                "confidence" => w = f32::from_le_bytes([v[0], v[1], v[2], v[3]]),
                "assumed" => a = v[0],
                _ => h = v[0],
            }
            off += size;
        }
        if !p.iter().all(|x| x.is_finite()) {
            return Err(bad(format!("vertex {} is not finite", cloud.points.len())));
        }
        cloud.points.push(Vec3::from_array(p));
        cloud.rgb.push(c);
        if let Some(hs) = cloud.human.as_mut() {
            hs.push(h);
        }
        if let Some(xs) = cloud.assumed.as_mut() {
            xs.push(a);
        }
        if let Some(ws) = cloud.confidence.as_mut() {
            if !w.is_finite() {
                return Err(bad(format!(
                    "vertex {}'s confidence is not finite",
                    cloud.points.len()
                )));
            }
            ws.push(w);
        }
    }
    Ok(cloud)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_bad_files() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.ply");
        let cloud = PlyCloud {
            points: vec![Vec3::new(1.0, -2.0, 3.5), Vec3::ZERO],
            rgb: vec![[1, 2, 3], [250, 0, 9]],
            human: Some(vec![0, 1]),
            confidence: None,
            assumed: None,
        };
        write_ply(&p, &cloud, "test").unwrap();
        assert_eq!(read_ply(&p).unwrap(), cloud);
        let with_confidence = PlyCloud {
            confidence: Some(vec![0.25, 1.0]),
            assumed: Some(vec![1, 0]),
            ..cloud.clone()
        };
        write_ply(&p, &with_confidence, "test").unwrap();
        assert_eq!(read_ply(&p).unwrap(), with_confidence);
        write_ply(&p, &cloud, "test").unwrap();
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 3]).unwrap();
        assert!(
            read_ply(&p)
                .unwrap_err()
                .to_string()
                .contains("c.ply: 29 bytes of vertex data for 2 vertices of 16 bytes")
        );
        std::fs::write(&p, b"ply\nformat ascii 1.0\nend_header\n").unwrap();
        assert!(
            read_ply(&p)
                .unwrap_err()
                .to_string()
                .contains("format `ascii` is not supported")
        );
        std::fs::write(&p, b"hello").unwrap();
        assert!(
            read_ply(&p)
                .unwrap_err()
                .to_string()
                .contains("no `end_header`")
        );
    }
}
