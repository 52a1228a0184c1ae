//! The gain file written by `damper-lab synth` and read by the daemon and
//! `damper-lab sim --gain`: the gain with how it was made, so a gain on a
//! vehicle can always be traced back to its synthesis.

use crate::control::OutputFeedbackGain;
use crate::error::FileError;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainFile {
    /// K = [K₁ (N/m), K₂ (N·s/m)], u = K·[zdef, żdef].
    pub k: [f64; 2],
    /// Control period the gain was designed for, s.
    pub td_s: f64,
    /// Where the gain came from: "paper" or "synth".
    pub source: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub certificate: Option<Certificate>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub design: Option<Design>,
}

/// What the independent checks found after solving.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Certificate {
    pub gamma: f64,
    pub spectral_radius: f64,
    pub hinf_norm: f64,
    pub lmi_max_eig: f64,
    pub q_min_eig: f64,
    pub solver_status: String,
}

/// The inputs of the synthesis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Design {
    pub eps1: f64,
    pub eps2: f64,
    pub vehicle_fingerprint: String,
    pub vehicle: crate::vehicle::Vehicle,
    pub created_unix_s: u64,
    pub solve_ms: f64,
}

impl GainFile {
    pub fn paper() -> Self {
        GainFile {
            k: OutputFeedbackGain::PAPER.as_array(),
            td_s: 1e-3,
            source: "paper".into(),
            certificate: None,
            design: None,
        }
    }

    pub fn gain(&self) -> OutputFeedbackGain {
        OutputFeedbackGain {
            deflection_n_per_m: self.k[0],
            deflection_rate_ns_per_m: self.k[1],
        }
    }

    pub fn load(path: &Path) -> Result<Self, FileError> {
        let text = std::fs::read_to_string(path).map_err(|e| FileError::io(path, &e))?;
        let file: GainFile =
            toml::from_str(&text).map_err(|e| FileError::from_toml(path, &text, &e))?;
        if !file.k.iter().all(|v| v.is_finite()) {
            return Err(FileError::at_key(
                path,
                &text,
                "",
                "k",
                "gain entries must be finite numbers",
            ));
        }
        if !(file.td_s > 0.0 && file.td_s.is_finite()) {
            return Err(FileError::at_key(
                path,
                &text,
                "",
                "td_s",
                "must be a finite number > 0",
            ));
        }
        Ok(file)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("gain file serialises")
    }
}
