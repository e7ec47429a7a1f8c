//! The depth measurement's corrections shared by every keyframe of the BA (`SharedCorrection`):
//! one smooth image-space field, log-multiplicative in the cubic monomials φ of the image
//! coordinates (a depth network's bias that depends on where in the image a pixel is), and a slope
//! κ of the measured inverse depth about the people's (the measurement the people calibrated, §3.1,
//! is right at their depth and extrapolated elsewhere). Both enter the depth term of E_Σ'.

/// Terms of the shared image-space field of the depth measurement: the cubic monomials of the
/// normalised image coordinates without the constant (the keyframes' scales hold that).
pub const FIELD_TERMS: usize = 9;

/// Coefficients of the `SharedCorrection` in the reduced system: the field's, then the slope κ.
pub const SHARED_TERMS: usize = FIELD_TERMS + 1;

/// The slope may not bring a pixel's measurement below this share of what was measured: a far
/// pixel under a steep negative slope would otherwise get a depth at infinity or behind the camera.
const MIN_SLOPED_SHARE: f64 = 0.1;

/// φ(u, v) for u, v ∈ [−1, 1] across the image; the even squares are centred on their mean over
/// the image so that the field moves the measurement's scale as little as possible.
pub fn field_basis(u: f64, v: f64) -> [f64; FIELD_TERMS] {
    [
        u,
        v,
        u * u - 1.0 / 3.0,
        u * v,
        v * v - 1.0 / 3.0,
        u * u * u,
        u * u * v,
        u * v * v,
        v * v * v,
    ]
}

/// The correction of the depth measurement shared by all keyframes, solved in the BA with
/// `BaParams::depth_field` and `BaParams::depth_slope`: an image-space field, a depth network's
/// bias that depends on where in the image a pixel is, and a slope about the people's depth.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SharedCorrection {
    /// c: the log-multiplicative field c·φ(p).
    pub field: [f64; FIELD_TERMS],
    /// κ: the measured inverse depth m becomes m + κ(m − q) about the people's q.
    pub slope: f64,
}

impl SharedCorrection {
    /// The corrected inverse-depth measurement e^(σ + c·φ) (m + κ(m − q)) of a pixel whose measured
    /// inverse depth is m, in a keyframe whose people are at inverse depth q (`pivot`; NaN: no
    /// people, no slope). NaN stays NaN.
    pub fn apply(&self, m: f64, pivot: f64, log_scale: f64, phi: &[f64; FIELD_TERMS]) -> f64 {
        self.gain(log_scale, phi) * self.sloped(m, pivot)
    }

    /// ∂/∂κ of `apply`: e^(σ + c·φ) (m − q), 0 where the slope does not act (no people, or held at
    /// its floor).
    pub fn slope_jacobian(
        &self,
        m: f64,
        pivot: f64,
        log_scale: f64,
        phi: &[f64; FIELD_TERMS],
    ) -> f64 {
        let turned = m + self.slope * (m - pivot);
        if pivot.is_finite() && turned > MIN_SLOPED_SHARE * m {
            self.gain(log_scale, phi) * (m - pivot)
        } else {
            0.0
        }
    }

    /// The coefficients in the reduced system's order (`SHARED_TERMS`).
    pub fn terms(&self) -> [f64; SHARED_TERMS] {
        let mut t = [0.0; SHARED_TERMS];
        t[..FIELD_TERMS].copy_from_slice(&self.field);
        t[FIELD_TERMS] = self.slope;
        t
    }

    fn gain(&self, log_scale: f64, phi: &[f64; FIELD_TERMS]) -> f64 {
        (log_scale + self.field.iter().zip(phi).map(|(c, b)| c * b).sum::<f64>()).exp()
    }

    fn sloped(&self, m: f64, pivot: f64) -> f64 {
        if self.slope == 0.0 || !pivot.is_finite() {
            return m;
        }
        (m + self.slope * (m - pivot)).max(MIN_SLOPED_SHARE * m)
    }

    /// Adds `step` to coefficient `term` (`SHARED_TERMS` order).
    pub(super) fn add_term(&mut self, term: usize, step: f64) {
        match self.field.get_mut(term) {
            Some(c) => *c += step,
            None => self.slope += step,
        }
    }
}
