//! People from real pixels (paper §3.2.1's inputs for a video without priors): detection,
//! landmarks and masks with the shipped MediaPipe pose models (`mediapipe`), and tracks with stable
//! ids across frames (`track`).

pub mod mediapipe;
pub mod track;
