//! Files: atomic writes, `.npz` archives, TUM trajectories, body tracks, and the sequence and
//! reconstruction folders of docs/FORMAT.md. Every reader rejects malformed input with an error
//! that names the file and what is wrong.

pub mod atomic;
pub mod bodies;
pub mod folders;
pub mod images;
pub mod landmarks;
pub mod npz;
pub mod ply;
pub mod tum;
pub mod video;
