//! The static output feedback gain of eq. (12). It lives with the models
//! because the state-space closed loop and the analysis take it; the
//! controller in [`crate::core::control`] uses it from here, so
//! dependencies point one way (core on model, never back).

/// Static output feedback gain K of eq. (12): `u = K·y`, y = [zdef, żdef].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OutputFeedbackGain {
    /// K₁, N/m.
    pub deflection_n_per_m: f64,
    /// K₂, N·s/m.
    pub deflection_rate_ns_per_m: f64,
}

impl OutputFeedbackGain {
    /// The paper's gain, K = [−2303.97, 955.70] (Section 3.2), at Td = 1 ms.
    pub const PAPER: OutputFeedbackGain = OutputFeedbackGain {
        deflection_n_per_m: -2303.97,
        deflection_rate_ns_per_m: 955.70,
    };

    /// The force the controller asks for, `u = K·y`, N.
    #[inline]
    pub fn desired_force_n(&self, deflection_m: f64, deflection_rate_mps: f64) -> f64 {
        self.deflection_n_per_m * deflection_m + self.deflection_rate_ns_per_m * deflection_rate_mps
    }

    /// `[K₁, K₂]`, N/m and N·s/m.
    pub fn as_array(&self) -> [f64; 2] {
        [self.deflection_n_per_m, self.deflection_rate_ns_per_m]
    }
}
