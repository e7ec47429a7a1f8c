//! synchmr: metric, world-frame reconstruction of the camera, the scene and every person from a
//! monocular video, after SynCHMR (Zhao et al., CVPR 2024). Modules follow the pipeline's stages;
//! dependencies point down (app → pipeline → stages → body/io → core).

pub mod app;
pub mod body;
pub mod calibrate;
pub mod core;
pub mod depth;
pub mod eval;
pub mod export;
pub mod humans;
pub mod io;
pub mod onnx;
pub mod people;
pub mod pipeline;
pub mod render;
pub mod scene;
pub mod slam;
pub mod synth;
