//! People in the world (paper §3.3): placement of the camera-frame bodies with the SLAM cameras
//! and gap filling (`place`), refinement of the placed bodies (`refine`, with the scene's support
//! surfaces from `contact`), the floor and up direction from the people's foot contacts
//! (`floor`), and the learned denoiser backend (`denoise`).

pub mod contact;
pub mod denoise;
pub mod floor;
pub mod ground;
pub mod place;
pub mod refine;
