//! Reading and writing NumPy `.npz` archives with errors that name the file and the key. The
//! field stores body models (SMPL-family `v_template`, `shapedirs`, …) and body tracks
//! (`global_orient`, `body_pose`, …) this way, with whatever dtype the writer happened to use, so
//! readers here accept any float dtype as f64 and any integer dtype as i64, in C or Fortran order.

use std::fs::File;
use std::io::{BufReader, Cursor, Read, Seek};
use std::path::{Path, PathBuf};

use ndarray::{ArrayD, IxDyn};
use ndarray_npy::{NpzReader, NpzWriter, ReadNpyError, ReadNpzError, WritableElement};

#[derive(Debug, thiserror::Error)]
pub enum NpzError {
    #[error("{path}: cannot open: {source}")]
    Open {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a readable .npz archive: {reason}")]
    NotNpz { path: PathBuf, reason: String },
    #[error("{path}: key `{key}` is missing{hint}")]
    MissingKey {
        path: PathBuf,
        key: String,
        hint: String,
    },
    #[error("{path}: `{key}` has dtype {found}, expected {expected}")]
    Dtype {
        path: PathBuf,
        key: String,
        found: String,
        expected: &'static str,
    },
    #[error("{path}: `{key}` has shape {found:?}, expected {expected}")]
    Shape {
        path: PathBuf,
        key: String,
        found: Vec<usize>,
        expected: String,
    },
    #[error("{path}: `{key}`: {what}")]
    Values {
        path: PathBuf,
        key: String,
        what: String,
    },
    #[error("{path}: `{key}` contains a non-finite value (NaN or Inf) at flat index {index}")]
    NonFinite {
        path: PathBuf,
        key: String,
        index: usize,
    },
    #[error("{path}: `{key}` cannot be read: {reason}")]
    Read {
        path: PathBuf,
        key: String,
        reason: String,
    },
    #[error("{path}: cannot write: {reason}")]
    Write { path: PathBuf, reason: String },
}

trait ReadSeek: Read + Seek {}
impl<T: Read + Seek> ReadSeek for T {}

/// An open archive with its entry names.
pub struct Npz {
    path: PathBuf,
    reader: NpzReader<Box<dyn ReadSeek>>,
    names: Vec<String>,
}

impl Npz {
    pub fn open(path: &Path) -> Result<Self, NpzError> {
        let file = File::open(path).map_err(|source| NpzError::Open {
            path: path.to_owned(),
            source,
        })?;
        Self::from_reader(Box::new(BufReader::new(file)), path)
    }

    /// An archive held in memory (the bundled body model); `label` names it in errors.
    pub fn from_bytes(bytes: &'static [u8], label: &Path) -> Result<Self, NpzError> {
        Self::from_reader(Box::new(Cursor::new(bytes)), label)
    }

    fn from_reader(reader: Box<dyn ReadSeek>, path: &Path) -> Result<Self, NpzError> {
        let not_npz = |e: ReadNpzError| NpzError::NotNpz {
            path: path.to_owned(),
            reason: e.to_string(),
        };
        let mut reader = NpzReader::new(reader).map_err(not_npz)?;
        let names = reader
            .names()
            .map_err(not_npz)?
            .into_iter()
            .map(|n| n.strip_suffix(".npy").map(str::to_owned).unwrap_or(n))
            .collect();
        Ok(Self {
            path: path.to_owned(),
            reader,
            names,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn keys(&self) -> &[String] {
        &self.names
    }

    pub fn has(&self, key: &str) -> bool {
        self.names.iter().any(|n| n == key)
    }

    fn missing(&self, key: &str, hint: &str) -> NpzError {
        NpzError::MissingKey {
            path: self.path.clone(),
            key: key.to_owned(),
            hint: hint.to_owned(),
        }
    }

    /// A float array (f64 or f32 on disk) as f64. `hint` is appended to a missing-key error.
    pub fn floats(&mut self, key: &str, hint: &str) -> Result<ArrayD<f64>, NpzError> {
        if !self.has(key) {
            return Err(self.missing(key, hint));
        }
        match self.reader.by_name::<_, IxDyn>(key) {
            Ok(a) => return Ok(a),
            Err(e) if !is_wrong_dtype(&e) => return Err(self.read_error(key, e)),
            Err(_) => {}
        }
        match self.reader.by_name::<ndarray::OwnedRepr<f32>, IxDyn>(key) {
            Ok(a) => Ok(a.mapv(f64::from)),
            Err(e) => Err(self.dtype_error(key, e, "a float array (f4 or f8)")),
        }
    }

    /// An integer array of any width and signedness as i64.
    pub fn ints(&mut self, key: &str, hint: &str) -> Result<ArrayD<i64>, NpzError> {
        if !self.has(key) {
            return Err(self.missing(key, hint));
        }
        macro_rules! attempt {
            ($t:ty) => {
                match self.reader.by_name::<ndarray::OwnedRepr<$t>, IxDyn>(key) {
                    Ok(a) => return Ok(a.mapv(|v| v as i64)),
                    Err(e) if !is_wrong_dtype(&e) => return Err(self.read_error(key, e)),
                    Err(_) => {}
                }
            };
        }
        attempt!(i64);
        attempt!(i32);
        attempt!(u32);
        attempt!(u64);
        attempt!(i16);
        attempt!(u16);
        attempt!(u8);
        attempt!(i8);
        // Some writers store index arrays as floats; accept them when every value is integral.
        match self.reader.by_name::<ndarray::OwnedRepr<f64>, IxDyn>(key) {
            Ok(a) if a.iter().all(|v| v.fract() == 0.0 && v.is_finite()) => {
                Ok(a.mapv(|v| v as i64))
            }
            Ok(_) => Err(NpzError::Dtype {
                path: self.path.clone(),
                key: key.into(),
                found: "non-integral float".into(),
                expected: "an integer array",
            }),
            Err(e) => Err(self.dtype_error(key, e, "an integer array")),
        }
    }

    fn read_error(&self, key: &str, e: ReadNpzError) -> NpzError {
        NpzError::Read {
            path: self.path.clone(),
            key: key.to_owned(),
            reason: e.to_string(),
        }
    }

    fn dtype_error(&self, key: &str, e: ReadNpzError, expected: &'static str) -> NpzError {
        match e {
            ReadNpzError::Npy(ReadNpyError::WrongDescriptor(d)) => NpzError::Dtype {
                path: self.path.clone(),
                key: key.to_owned(),
                found: d.to_string(),
                expected,
            },
            other => self.read_error(key, other),
        }
    }
}

fn is_wrong_dtype(e: &ReadNpzError) -> bool {
    matches!(e, ReadNpzError::Npy(ReadNpyError::WrongDescriptor(_)))
}

/// Checks `a`'s shape against `expected` (`None` = any size on that axis) and that all values are finite.
pub fn check_floats(
    path: &Path,
    key: &str,
    a: &ArrayD<f64>,
    expected: &[Option<usize>],
) -> Result<(), NpzError> {
    check_shape(path, key, a.shape(), expected)?;
    if let Some(index) = a.iter().position(|v| !v.is_finite()) {
        return Err(NpzError::NonFinite {
            path: path.to_owned(),
            key: key.to_owned(),
            index,
        });
    }
    Ok(())
}

pub fn check_shape(
    path: &Path,
    key: &str,
    shape: &[usize],
    expected: &[Option<usize>],
) -> Result<(), NpzError> {
    let ok = shape.len() == expected.len()
        && shape
            .iter()
            .zip(expected)
            .all(|(s, e)| e.is_none_or(|e| *s == e));
    if ok {
        return Ok(());
    }
    let text = expected
        .iter()
        .map(|e| e.map_or("N".to_owned(), |v| v.to_string()))
        .collect::<Vec<_>>()
        .join(", ");
    Err(NpzError::Shape {
        path: path.to_owned(),
        key: key.to_owned(),
        found: shape.to_vec(),
        expected: format!("({text})"),
    })
}

/// Writes one array into an open archive.
type Entry = Box<dyn FnOnce(&mut NpzWriter<File>) -> Result<(), String>>;

/// Collects arrays and writes them as one compressed archive, atomically (temp file + rename).
pub struct NpzOut {
    entries: Vec<Entry>,
}

impl Default for NpzOut {
    fn default() -> Self {
        Self::new()
    }
}

impl NpzOut {
    pub fn new() -> Self {
        Self {
            entries: Vec::new(),
        }
    }

    pub fn add<T: WritableElement + 'static>(
        &mut self,
        key: &str,
        shape: &[usize],
        data: Vec<T>,
    ) -> &mut Self {
        let key = key.to_owned();
        let shape = shape.to_vec();
        self.entries.push(Box::new(move |w| {
            let a =
                ArrayD::from_shape_vec(IxDyn(&shape), data).map_err(|e| format!("`{key}`: {e}"))?;
            w.add_array(key.as_str(), &a)
                .map_err(|e| format!("`{key}`: {e}"))
        }));
        self
    }

    pub fn write(self, path: &Path) -> Result<(), NpzError> {
        let err = |reason: String| NpzError::Write {
            path: path.to_owned(),
            reason,
        };
        super::atomic::write_with(path, |file| {
            let mut w = NpzWriter::new_compressed(file);
            for entry in self.entries {
                entry(&mut w).map_err(std::io::Error::other)?;
            }
            w.finish().map_err(std::io::Error::other)?;
            Ok(())
        })
        .map_err(|e| err(e.to_string()))
    }
}
