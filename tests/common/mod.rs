//! Helpers shared by the integration tests (each test binary uses some of them).

#![allow(dead_code)]

pub mod onnx_builder;

/// `assets/priors/realistic.json`: simulated priors with the errors real networks make.
pub fn realistic_priors() -> synchmr::synth::SimPriorsConfig {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/priors/realistic.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Encodes a sequence's frames (`frames/%06d.png`) to an MPEG-4 video with the ffmpeg program the
/// setup installs, at high quality.
pub fn encode_video(frames: &std::path::Path, out: &std::path::Path) {
    let status = std::process::Command::new("ffmpeg")
        .args(["-y", "-loglevel", "error", "-framerate", "30", "-i"])
        .arg(frames.join("%06d.png"))
        .args(["-c:v", "mpeg4", "-q:v", "2", "-pix_fmt", "yuv420p"])
        .arg(out)
        .status()
        .expect("ffmpeg is installed by tools/setup.sh");
    assert!(status.success());
}
