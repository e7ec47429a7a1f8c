//! What `synchmr run` accepts: a sequence folder (docs/FORMAT.md; from `synchmr synth` or a user,
//! possibly with priors), or a folder of images (PNG/JPEG, sorted by name, all the same size).
//! Or a video file (mp4, mov, mkv, …), decoded with FFmpeg.

use std::path::{Path, PathBuf};

use crate::io::folders::{SEQUENCE_MANIFEST, Sequence};

#[derive(Clone, Debug)]
pub enum Input {
    Sequence(Sequence),
    Images { dir: PathBuf, files: Vec<PathBuf> },
    Video(PathBuf),
}

#[derive(Debug, thiserror::Error)]
pub enum InputError {
    #[error("{0}: does not exist")]
    Missing(PathBuf),
    #[error("{0}: not a sequence folder (no sequence.json) and has no .png/.jpg images")]
    Empty(PathBuf),
    #[error("{0}: not a folder or a video file synchmr reads")]
    Unknown(PathBuf),
    #[error("{path}: cannot read: {reason}")]
    Read { path: PathBuf, reason: String },
    #[error(transparent)]
    Folder(#[from] crate::io::folders::FolderError),
}

const VIDEO_EXTENSIONS: [&str; 8] = ["mp4", "mov", "mkv", "avi", "webm", "m4v", "mpg", "mpeg"];
const IMAGE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

fn has_ext(p: &Path, exts: &[&str]) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| exts.iter().any(|x| e.eq_ignore_ascii_case(x)))
}

impl Input {
    pub fn open(path: &Path) -> Result<Self, InputError> {
        if !path.exists() {
            return Err(InputError::Missing(path.into()));
        }
        if path.is_file() {
            return if has_ext(path, &VIDEO_EXTENSIONS) {
                Ok(Input::Video(path.into()))
            } else {
                Err(InputError::Unknown(path.into()))
            };
        }
        if path.join(SEQUENCE_MANIFEST).is_file() {
            return Ok(Input::Sequence(Sequence::open(path)?));
        }
        let entries = std::fs::read_dir(path).map_err(|e| InputError::Read {
            path: path.into(),
            reason: e.to_string(),
        })?;
        let mut files: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && has_ext(p, &IMAGE_EXTENSIONS))
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(InputError::Empty(path.into()));
        }
        Ok(Input::Images {
            dir: path.into(),
            files,
        })
    }

    pub fn path(&self) -> &Path {
        match self {
            Input::Sequence(s) => &s.root,
            Input::Images { dir, .. } => dir,
            Input::Video(p) => p,
        }
    }

    /// The sequence's priors, if it has any.
    pub fn priors_source(&self) -> Option<String> {
        match self {
            Input::Sequence(s) => s.manifest.priors.as_ref().map(|p| p.source.clone()),
            Input::Images { .. } | Input::Video(_) => None,
        }
    }

    pub fn sequence(&self) -> Option<&Sequence> {
        match self {
            Input::Sequence(s) => Some(s),
            Input::Images { .. } | Input::Video(_) => None,
        }
    }
}
