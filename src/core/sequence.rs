//! Sequence-level containers: per-frame body parameters (the paper's {Φ, θ, β, Γ}) and person
//! tracks over frames. Body parameters are SMPL-style and axis-angle, the layout GVHMR, WHAM and
//! TRAM write to disk: `global_orient` Φ (3), `body_pose` θ (23 × 3, hands included; files with
//! 21 joints (63 values) get zero hand rotations), `betas` β (10), `transl` Γ (3).

use glam::DVec3;

/// Index of a frame in its sequence.
pub type FrameIndex = usize;

/// Number of body joints below the pelvis in SMPL's kinematic tree.
pub const BODY_JOINTS: usize = 23;
/// Number of shape coefficients the project uses.
pub const NUM_BETAS: usize = 10;

/// One person in one frame, in some frame of reference (camera or world: the owner says which).
#[derive(Clone, Debug, PartialEq)]
pub struct BodyParams {
    /// Φ: root orientation, axis-angle.
    pub global_orient: DVec3,
    /// θ: 23 joint rotations relative to their parents, axis-angle.
    pub body_pose: [DVec3; BODY_JOINTS],
    /// β: shape coefficients.
    pub betas: [f64; NUM_BETAS],
    /// Γ: root translation, metres (SMPL's `transl`: added after posing about the pelvis).
    pub transl: DVec3,
}

impl Default for BodyParams {
    fn default() -> Self {
        Self {
            global_orient: DVec3::ZERO,
            body_pose: [DVec3::ZERO; BODY_JOINTS],
            betas: [0.0; NUM_BETAS],
            transl: DVec3::ZERO,
        }
    }
}

impl BodyParams {
    /// Every value finite.
    pub fn is_finite(&self) -> bool {
        self.global_orient.is_finite()
            && self.transl.is_finite()
            && self.body_pose.iter().all(|v| v.is_finite())
            && self.betas.iter().all(|b| b.is_finite())
    }
}

/// One person over time: parameters at the frames where the person was observed (or filled in).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct BodyTrack {
    /// Stable id of the person (0-based; instance masks store `id + 1`).
    pub id: u32,
    /// Frame of each entry, strictly increasing.
    pub frame_ids: Vec<FrameIndex>,
    pub params: Vec<BodyParams>,
    /// Entry was interpolated over a gap rather than observed.
    pub interpolated: Vec<bool>,
}

impl BodyTrack {
    pub fn len(&self) -> usize {
        self.frame_ids.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frame_ids.is_empty()
    }

    /// Parameters at `frame`, if the track has that frame.
    pub fn at(&self, frame: FrameIndex) -> Option<&BodyParams> {
        self.frame_ids
            .binary_search(&frame)
            .ok()
            .map(|i| &self.params[i])
    }

    /// Keeps the rows whose frame passes `keep` (frame ids, parameters and flags together).
    pub fn retain_frames(&mut self, keep: impl Fn(FrameIndex) -> bool) {
        let rows: Vec<usize> = (0..self.len())
            .filter(|&i| keep(self.frame_ids[i]))
            .collect();
        self.frame_ids = rows.iter().map(|&i| self.frame_ids[i]).collect();
        self.params = rows
            .iter()
            .filter_map(|&i| self.params.get(i).cloned())
            .collect();
        self.interpolated = rows
            .iter()
            .map(|&i| self.interpolated.get(i).copied().unwrap_or(false))
            .collect();
    }

    /// Checks the invariants a file could break; returns what is wrong.
    pub fn validate(&self) -> Result<(), String> {
        if self.params.len() != self.frame_ids.len()
            || self.interpolated.len() != self.frame_ids.len()
        {
            return Err(format!(
                "{} frame ids but {} parameter sets and {} interpolation flags",
                self.frame_ids.len(),
                self.params.len(),
                self.interpolated.len()
            ));
        }
        if let Some(w) = self.frame_ids.windows(2).find(|w| w[0] >= w[1]) {
            return Err(format!(
                "frame_ids are not strictly increasing ({} then {})",
                w[0], w[1]
            ));
        }
        if let Some(i) = self.params.iter().position(|p| !p.is_finite()) {
            return Err(format!(
                "non-finite body parameters at frame {}",
                self.frame_ids[i]
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn track_lookup_and_validation() {
        let mut t = BodyTrack {
            id: 2,
            frame_ids: vec![3, 5, 9],
            params: vec![BodyParams::default(); 3],
            interpolated: vec![false; 3],
        };
        assert!(t.validate().is_ok());
        assert!(t.at(5).is_some() && t.at(4).is_none());
        t.frame_ids[2] = 5;
        assert!(t.validate().unwrap_err().contains("strictly increasing"));
        t.frame_ids[2] = 9;
        t.params[1].transl.x = f64::NAN;
        assert!(t.validate().unwrap_err().contains("frame 5"));
    }
}
