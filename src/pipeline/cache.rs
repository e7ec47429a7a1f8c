//! The stage cache. Each stage keeps its outputs in `stages/<name>/` of the reconstruction folder
//! and, written last, `stage.json`: the stage's key (a BLAKE3 hash of its version, parameters, the
//! keys of the stages it reads and the content of the input files it reads), and the size and
//! BLAKE3 hash of every file it wrote. A stage is reused only when its record exists, its key
//! matches and every file still hashes the same, so an interrupted write (no record yet) or a
//! corrupted file is recomputed, never trusted.

use std::collections::BTreeMap;
use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::io::atomic;

pub const RECORD: &str = "stage.json";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FileRecord {
    /// Relative to the stage folder, `/`-separated.
    pub path: String,
    pub bytes: u64,
    pub blake3: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageRecord {
    pub stage: String,
    pub version: u32,
    pub key: String,
    pub params: serde_json::Value,
    pub inputs: BTreeMap<String, String>,
    pub files: Vec<FileRecord>,
    pub seconds: f64,
    /// Stage-specific numbers for reports (e.g. the calibration's s and o).
    pub summary: serde_json::Value,
}

/// What the cache holds for a stage.
#[derive(Clone, Debug, PartialEq)]
pub enum CacheState {
    Missing,
    /// A record for other inputs or parameters.
    Stale,
    /// A file is missing or does not hash as recorded.
    Corrupt {
        file: String,
    },
    Valid(Box<StageRecord>),
}

/// BLAKE3 of a file's content, with its size.
pub fn hash_file(path: &Path) -> std::io::Result<(u64, String)> {
    let mut f = fs::File::open(path)?;
    let mut h = blake3::Hasher::new();
    let mut buf = vec![0u8; 1 << 16];
    let mut n = 0u64;
    loop {
        let k = f.read(&mut buf)?;
        if k == 0 {
            break;
        }
        n += k as u64;
        h.update(&buf[..k]);
    }
    Ok((n, h.finalize().to_hex().to_string()))
}

/// A key from any serialisable description (canonical JSON, then BLAKE3).
pub fn key_of(value: &serde_json::Value) -> String {
    blake3::hash(value.to_string().as_bytes()).to_hex()[..32].to_owned()
}

pub fn check(dir: &Path, key: &str) -> CacheState {
    let Ok(text) = fs::read_to_string(dir.join(RECORD)) else {
        return CacheState::Missing;
    };
    let Ok(record) = serde_json::from_str::<StageRecord>(&text) else {
        return CacheState::Corrupt {
            file: RECORD.into(),
        };
    };
    if record.key != key {
        return CacheState::Stale;
    }
    for f in &record.files {
        match hash_file(&dir.join(&f.path)) {
            Ok((bytes, hash)) if bytes == f.bytes && hash == f.blake3 => {}
            _ => {
                return CacheState::Corrupt {
                    file: f.path.clone(),
                };
            }
        }
    }
    CacheState::Valid(Box::new(record))
}

/// Removes a stage's record and outputs before it runs again (the record first, so that a crash
/// half-way leaves an unsealed folder).
pub fn invalidate(dir: &Path) -> std::io::Result<()> {
    match fs::remove_file(dir.join(RECORD)) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    if dir.exists() {
        fs::remove_dir_all(dir)?;
    }
    fs::create_dir_all(dir)
}

fn list(dir: &Path, base: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    for e in fs::read_dir(dir)? {
        let p = e?.path();
        if p.is_dir() {
            list(&p, base, out)?;
        } else if p
            .file_name()
            .is_some_and(|n| n != RECORD && !n.to_string_lossy().ends_with(".tmp"))
        {
            out.push(p.strip_prefix(base).unwrap_or(&p).to_path_buf());
        }
    }
    Ok(())
}

/// Hashes everything the stage wrote and writes its record, which makes the outputs valid.
pub fn seal(dir: &Path, mut record: StageRecord) -> std::io::Result<StageRecord> {
    let mut files = Vec::new();
    list(dir, dir, &mut files)?;
    files.sort();
    record.files = files
        .iter()
        .map(|rel| {
            let (bytes, blake3) = hash_file(&dir.join(rel))?;
            Ok(FileRecord {
                path: rel.to_string_lossy().replace('\\', "/"),
                bytes,
                blake3,
            })
        })
        .collect::<std::io::Result<_>>()?;
    let text = serde_json::to_string_pretty(&record).map_err(std::io::Error::other)?;
    atomic::write_bytes(&dir.join(RECORD), text.as_bytes())?;
    Ok(record)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sealed_outputs_are_valid_until_a_byte_changes() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().join("stage");
        invalidate(&d).unwrap();
        fs::create_dir_all(d.join("sub")).unwrap();
        fs::write(d.join("sub/a.bin"), b"hello").unwrap();
        let rec = StageRecord {
            stage: "x".into(),
            version: 1,
            key: "k1".into(),
            params: serde_json::json!({}),
            inputs: Default::default(),
            files: vec![],
            seconds: 0.0,
            summary: serde_json::json!(null),
        };
        let sealed = seal(&d, rec).unwrap();
        assert_eq!(sealed.files.len(), 1);
        assert!(matches!(check(&d, "k1"), CacheState::Valid(_)));
        assert_eq!(check(&d, "k2"), CacheState::Stale);
        fs::write(d.join("sub/a.bin"), b"hellO").unwrap();
        assert_eq!(
            check(&d, "k1"),
            CacheState::Corrupt {
                file: "sub/a.bin".into()
            }
        );
        invalidate(&d).unwrap();
        assert_eq!(check(&d, "k1"), CacheState::Missing);
    }
}
