//! Evaluation against ground truth, with the definitions peers use (../docs/METRICS.md):
//! ATE after Umeyama Sim(3)/SE(3) alignment (RMSE and mean, as evo and TRAM report), RPE, scale
//! error; PA-, WA-, FA-MPJPE, W-MPJPE100, RTE, acceleration error, jitter and foot sliding for
//! bodies; δ1, REL and RMSE for depth.

pub mod align;
pub mod identity;
pub mod metrics;
pub mod report;

pub use align::{Alignment, umeyama};
