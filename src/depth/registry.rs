//! Depth networks installed by name (`synchmr models install NAME [--from FILE]`): a small registry
//! of known models (where each is published, its size, SHA-256, licence, pre-processing family and
//! output kind), the download, the SHA-256 check before anything uses the file, and the atomic move
//! into the cache (`$SYNCHMR_CACHE/models/NAME.onnx`). `depth.model = "NAME"` then names the
//! installed file with the registry's pre-processing and output kind (the network's D^m of §3.2.1).
//!
//! The transfer is the system's `curl` (HTTPS, redirects and proxies as curl handles them; it ships
//! with Linux distributions, macOS and Windows 10+), so no TLS stack is compiled into synchmr: a
//! partial file is resumed (`--continue-at -`), an interrupted transfer retried, progress shown on a
//! terminal. Without curl or a network the error names the URL and the `--from FILE` alternative.
//! `SYNCHMR_MODEL_REGISTRY` names a TOML file of further `[[model]]` entries (same keys as
//! [`KnownModel`]) that add to or replace the built-in ones: other mirrors, and the tests' local
//! server.

use std::io::{IsTerminal, Read};
use std::path::{Path, PathBuf};
use std::process::Command;

use serde::Deserialize;
use sha2::{Digest, Sha256};

use super::{DepthOutput, Preprocess};

/// One installable model.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KnownModel {
    pub name: String,
    pub url: String,
    /// Size in MB as the publisher lists it (for messages; the SHA-256 decides).
    pub size_mb: f64,
    /// Lower-case hex.
    pub sha256: String,
    pub licence: String,
    pub preprocess: Preprocess,
    pub output: DepthOutput,
    pub about: String,
}

/// The registry's environment override: a TOML file of `[[model]]` entries.
pub const REGISTRY_ENV: &str = "SYNCHMR_MODEL_REGISTRY";

const REPO: &str = "https://huggingface.co/onnx-community/depth-anything-v2-small/resolve/main";

fn built_in() -> Vec<KnownModel> {
    let about = "Depth Anything V2 Small (Apache-2.0; the Base and Large models are CC BY-NC), \
                 ONNX export by onnx-community: relative inverse depth";
    vec![
        KnownModel {
            name: "depth-anything-v2-small".into(),
            url: format!("{REPO}/onnx/model.onnx"),
            size_mb: 99.1,
            sha256: "afb6a5c28f3b6bf1618c6e43f02073ef9dfdc70e937502d51603e57b0a1df10c".into(),
            licence: "Apache-2.0".into(),
            preprocess: Preprocess::DepthAnything,
            output: DepthOutput::InverseRelative,
            about: format!("{about}, float32"),
        },
        KnownModel {
            name: "depth-anything-v2-small-int8".into(),
            url: format!("{REPO}/onnx/model_int8.onnx"),
            size_mb: 27.3,
            sha256: "01aa7a23de3f4a0ee1a2bb9997e6918104c85a9f95dea46d27b9b3fb0c6b9001".into(),
            licence: "Apache-2.0".into(),
            preprocess: Preprocess::DepthAnything,
            output: DepthOutput::InverseRelative,
            about: format!("{about}, weights quantised to int8"),
        },
    ]
}

#[derive(Debug, thiserror::Error)]
pub enum InstallError {
    #[error(
        "no known model named {name:?}; known: {known} (any other ONNX file: give its path as depth.model)"
    )]
    Unknown { name: String, known: String },
    #[error("{path} (named by {REGISTRY_ENV}): {what}")]
    Registry { path: PathBuf, what: String },
    #[error("no cache folder to install into: set SYNCHMR_CACHE or HOME")]
    NoCache,
    #[error("{path}: cannot {what}: {source}")]
    Io {
        path: PathBuf,
        what: &'static str,
        source: std::io::Error,
    },
    #[error(
        "{path}: SHA-256 {actual} is not the {expected} that {name} must have ({size_mb} MB); {what}"
    )]
    Checksum {
        path: PathBuf,
        name: String,
        expected: String,
        actual: String,
        size_mb: f64,
        what: &'static str,
    },
    #[error(
        "cannot download {url}: {reason}. Without a network here, fetch the file on another machine and run `synchmr models install {name} --from FILE`"
    )]
    Download {
        url: String,
        name: String,
        reason: String,
    },
}

fn io<'a>(path: &'a Path, what: &'static str) -> impl FnOnce(std::io::Error) -> InstallError + 'a {
    move |source| InstallError::Io {
        path: path.to_owned(),
        what,
        source,
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RegistryFile {
    #[serde(default)]
    model: Vec<KnownModel>,
}

/// The built-in models, with the entries of `$SYNCHMR_MODEL_REGISTRY` added or put in their place.
pub fn registry() -> Result<Vec<KnownModel>, InstallError> {
    let mut list = built_in();
    if let Some(path) = std::env::var_os(REGISTRY_ENV).map(PathBuf::from) {
        let bad = |what: String| InstallError::Registry {
            path: path.clone(),
            what,
        };
        let text = std::fs::read_to_string(&path).map_err(|e| bad(format!("cannot read: {e}")))?;
        let file: RegistryFile = toml::from_str(&text).map_err(|e| bad(e.message().to_owned()))?;
        for m in file.model {
            if m.sha256.len() != 64 || !m.sha256.bytes().all(|b| b.is_ascii_hexdigit()) {
                return Err(bad(format!("{}: sha256 must be 64 hex digits", m.name)));
            }
            list.retain(|k| k.name != m.name);
            list.push(m);
        }
    }
    Ok(list)
}

/// The known model called `name`, if any.
pub fn find(name: &str) -> Result<Option<KnownModel>, InstallError> {
    Ok(registry()?.into_iter().find(|m| m.name == name))
}

/// The known model called `name`, or an error listing the known ones.
pub fn known(name: &str) -> Result<KnownModel, InstallError> {
    let list = registry()?;
    let names: Vec<&str> = list.iter().map(|m| m.name.as_str()).collect();
    let known = names.join(", ");
    list.iter()
        .find(|m| m.name == name)
        .cloned()
        .ok_or_else(|| InstallError::Unknown {
            name: name.to_owned(),
            known,
        })
}

/// Where installed models live: `$SYNCHMR_CACHE/models`.
pub fn models_dir() -> Result<PathBuf, InstallError> {
    crate::core::cache_dir()
        .map(|c| c.join("models"))
        .ok_or(InstallError::NoCache)
}

/// The installed file of `name` (whether or not it is there).
pub fn install_path(name: &str) -> Result<PathBuf, InstallError> {
    Ok(models_dir()?.join(format!("{name}.onnx")))
}

/// The installed file of `name`, if it has been installed.
pub fn installed(name: &str) -> Option<PathBuf> {
    install_path(name).ok().filter(|p| p.is_file())
}

/// SHA-256 of a file, lower-case hex.
pub fn sha256_file(path: &Path) -> Result<String, InstallError> {
    let mut f = std::fs::File::open(path).map_err(io(path, "read"))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf).map_err(io(path, "read"))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// Installs `model` from its URL, or from `from` (a file fetched elsewhere), after checking its
/// SHA-256; returns the installed path. `say` gets one line per step.
pub fn install(
    model: &KnownModel,
    from: Option<&Path>,
    say: &dyn Fn(&str),
) -> Result<PathBuf, InstallError> {
    let dest = install_path(&model.name)?;
    let dir = models_dir()?;
    std::fs::create_dir_all(&dir).map_err(io(&dir, "create the folder"))?;
    match from {
        Some(file) => {
            let actual = sha256_file(file)?;
            if actual != model.sha256 {
                return Err(InstallError::Checksum {
                    path: file.to_owned(),
                    name: model.name.clone(),
                    expected: model.sha256.clone(),
                    actual,
                    size_mb: model.size_mb,
                    what: "not installed",
                });
            }
            let tmp = dir.join(format!(".{}.onnx.copy", model.name));
            std::fs::copy(file, &tmp).map_err(io(&tmp, "copy into the cache"))?;
            std::fs::rename(&tmp, &dest).map_err(io(&dest, "move into place"))?;
        }
        None => {
            let part = dir.join(format!(".{}.onnx.part", model.name));
            download(model, &part, say)?;
            let actual = sha256_file(&part)?;
            if actual != model.sha256 {
                let _ = std::fs::remove_file(&part);
                return Err(InstallError::Checksum {
                    path: PathBuf::from(&model.url),
                    name: model.name.clone(),
                    expected: model.sha256.clone(),
                    actual,
                    size_mb: model.size_mb,
                    what: "the download was deleted",
                });
            }
            std::fs::rename(&part, &dest).map_err(io(&dest, "move into place"))?;
        }
    }
    say(&format!(
        "installed {} ({:.1} MB, SHA-256 verified) at {}",
        model.name,
        std::fs::metadata(&dest).map_or(0, |m| m.len()) as f64 / 1e6,
        dest.display()
    ));
    Ok(dest)
}

/// Transfers `model.url` into `part`, resuming what an earlier attempt left there.
fn download(model: &KnownModel, part: &Path, say: &dyn Fn(&str)) -> Result<(), InstallError> {
    const ATTEMPTS: usize = 4;
    let fail = |reason: String| InstallError::Download {
        url: model.url.clone(),
        name: model.name.clone(),
        reason,
    };
    for attempt in 1..=ATTEMPTS {
        let have = std::fs::metadata(part).map_or(0, |m| m.len());
        if have > 0 && sha256_file(part)? == model.sha256 {
            return Ok(()); // A complete earlier transfer.
        }
        if have > 0 {
            say(&format!(
                "resuming {} at {:.1} of about {:.1} MB",
                model.name,
                have as f64 / 1e6,
                model.size_mb
            ));
        } else {
            say(&format!(
                "downloading {} (about {:.1} MB) from {}",
                model.name, model.size_mb, model.url
            ));
        }
        let status = curl(&model.url, part).map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => {
                fail("curl, which synchmr downloads with, is not installed".into())
            }
            _ => fail(format!("cannot run curl: {e}")),
        })?;
        if status.success() {
            return Ok(());
        }
        let code = status.code().unwrap_or(-1);
        match code {
            // Ended early, receive error, HTTP/2 stream error, timeout: resume from what came.
            18 | 56 | 92 | 28 if attempt < ATTEMPTS => {
                say(&format!(
                    "the transfer stopped ({}); retrying",
                    curl_reason(code)
                ));
            }
            // The server cannot resume, or refuses the range (416: the partial file is already
            // as long as the file but not it): start again from nothing.
            33 | 22 if have > 0 && attempt < ATTEMPTS => {
                let _ = std::fs::remove_file(part);
            }
            _ => {
                let kept = std::fs::metadata(part).map_or(0, |m| m.len());
                let resume = if kept > 0 {
                    format!(
                        " ({:.1} MB kept in {}: the same command resumes)",
                        kept as f64 / 1e6,
                        part.display()
                    )
                } else {
                    String::new()
                };
                return Err(fail(format!("{}{resume}", curl_reason(code))));
            }
        }
    }
    Err(fail("the transfer kept stopping".into()))
}

/// Runs curl to fetch `url` into `part`, continuing where `part` ends; a progress bar on a
/// terminal.
fn curl(url: &str, part: &Path) -> std::io::Result<std::process::ExitStatus> {
    let mut cmd = Command::new("curl");
    cmd.args([
        "--fail",
        "--location",
        "--show-error",
        "--connect-timeout",
        "30",
    ])
    .args(["--continue-at", "-", "--output"])
    .arg(part)
    .arg(url);
    cmd.arg(if std::io::stderr().is_terminal() {
        "--progress-bar"
    } else {
        "--silent"
    });
    cmd.status()
}

/// curl's exit codes that users meet, in words (curl(1), EXIT CODES).
fn curl_reason(code: i32) -> String {
    let what = match code {
        6 => "the host name does not resolve (no network?)",
        7 => "cannot connect to the server (no network?)",
        18 => "the transfer ended early",
        22 => "the server answered with an HTTP error",
        23 => "cannot write the file",
        28 => "the transfer timed out",
        33 => "the server cannot resume a transfer",
        35 | 60 => "the TLS connection failed",
        56 => "the connection broke while receiving",
        92 => "the HTTP/2 stream broke",
        _ => "",
    };
    if what.is_empty() {
        format!("curl exited with status {code}")
    } else {
        format!("{what} (curl status {code})")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_registry_holds_the_depth_anything_v2_small_files() {
        let m = built_in();
        assert_eq!(m.len(), 2);
        assert!(m.iter().all(|k| {
            k.sha256.len() == 64
                && k.output == DepthOutput::InverseRelative
                && k.licence == "Apache-2.0"
                && k.url
                    .starts_with("https://huggingface.co/onnx-community/depth-anything-v2-small/")
        }));
    }

    #[test]
    fn sha256_of_a_known_text() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("abc");
        std::fs::write(&p, b"abc").unwrap();
        assert_eq!(
            sha256_file(&p).unwrap(),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
