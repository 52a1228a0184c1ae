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
    pub(crate) fn desired_force_n(&self, deflection_m: f64, deflection_rate_mps: f64) -> f64 {
        self.deflection_n_per_m * deflection_m + self.deflection_rate_ns_per_m * deflection_rate_mps
    }

    /// `[K₁, K₂]`, N/m and N·s/m.
    pub fn as_array(&self) -> [f64; 2] {
        [self.deflection_n_per_m, self.deflection_rate_ns_per_m]
    }
}

/// Weights of the performance vector of a weighted synthesis,
/// z = [w_c·Wk(z̈s), w_s·zdef/zmax, w_t·NDTL, w_f·u/((ms+mu)·g)]: what the
/// gain was designed to trade, recorded with its certificate
/// (`crate::offline::weighting`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerformanceWeights {
    /// w_c: on the ISO 2631-1 Wk-weighted body acceleration (m/s²).
    pub comfort: f64,
    /// w_s: on the stroke zdef/zmax.
    pub stroke: f64,
    /// w_t: on the dynamic tyre load / static load (NDTL).
    pub tyre_load: f64,
    /// w_f: on the controllable force u the gain asks for beyond the
    /// damper's linear a3·v part, per static corner load (u = 0 is the
    /// passive damper at 0 A).
    pub force: f64,
}
