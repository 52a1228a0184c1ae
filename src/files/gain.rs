//! The gain file written by `damper-lab synth` and read by the daemon and
//! `damper-lab sim --gain`: the gain with how it was made, so a gain on a
//! vehicle can always be traced back to its synthesis.

use crate::core::control::OutputFeedbackGain;
use crate::files::error::FileError;
use crate::model::full_car::Axle;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A gain file: K and the Td it was made for, and, for a synthesised gain,
/// its certificate and the inputs of its design.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainFile {
    /// K = [K₁ (N/m), K₂ (N·s/m)], u = K·[zdef, żdef].
    pub k: [f64; 2],
    /// Control period the gain was designed for, s.
    pub td_s: f64,
    /// Where the gain came from: "paper" or "synth".
    pub source: String,
    /// The checks the synthesis passed (absent for the paper's gain).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub certificate: Option<Certificate>,
    /// What the gain was made from (absent for the paper's gain).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub design: Option<Design>,
}

/// What a gain file holds: one gain for every corner, or one per axle
/// (`[front]` and `[rear]` tables, each a whole gain with its own
/// certificate and design, made for that axle's corner of the full car:
/// [`crate::model::vehicle::Vehicle::axle_corner`]).
///
/// Both payloads are boxed: a gain file with its design record is over
/// 500 bytes and a per-axle set twice that, so unboxed the shared case
/// would carry the per-axle one's size; a set is read once at load and
/// then moved, so the allocation costs nothing that matters.
#[derive(Debug, Clone, PartialEq)]
pub enum GainSet {
    /// `k = [...]` at the top level: every corner runs this gain.
    Shared(Box<GainFile>),
    /// `[front]` and `[rear]`: each axle's corners run the axle's gain.
    PerAxle(Box<AxleGains>),
}

/// The `[front]` and `[rear]` gains of a per-axle gain file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxleGains {
    /// The gain of FL and FR.
    pub front: GainFile,
    /// The gain of RL and RR.
    pub rear: GainFile,
}

impl AxleGains {
    /// The gain of `axle`.
    pub fn for_axle(&self, axle: Axle) -> &GainFile {
        match axle {
            Axle::Front => &self.front,
            Axle::Rear => &self.rear,
        }
    }
}

impl GainSet {
    /// Reads a gain file of either form: `[front]`/`[rear]` tables make it
    /// per axle, a top-level `k` shared. Each gain is checked as
    /// [`GainFile::load`] checks one, with the line of its table.
    pub fn load(path: &Path) -> Result<Self, FileError> {
        let text = crate::files::read_bounded_text(path, crate::files::MAX_CONFIG_FILE_BYTES)
            .map_err(|e| FileError::io(path, &e))?;
        let raw: toml::Table =
            toml::from_str(&text).map_err(|e| FileError::from_toml(path, &text, &e))?;
        if raw.contains_key("front") || raw.contains_key("rear") {
            let gains: AxleGains =
                toml::from_str(&text).map_err(|e| FileError::from_toml(path, &text, &e))?;
            for axle in Axle::BOTH {
                let table = raw.get(axle.name()).and_then(|v| v.as_table());
                GainFile::check_values(gains.for_axle(axle), table, path, &text, axle.name())?;
            }
            Ok(GainSet::PerAxle(Box::new(gains)))
        } else {
            GainFile::parse(path, &text).map(|g| GainSet::Shared(Box::new(g)))
        }
    }

    /// The gain a corner on `axle` runs.
    pub fn for_axle(&self, axle: Axle) -> &GainFile {
        match self {
            GainSet::Shared(gain) => gain,
            GainSet::PerAxle(gains) => gains.for_axle(axle),
        }
    }

    /// The file as TOML text.
    pub fn to_toml(&self) -> String {
        match self {
            GainSet::Shared(gain) => gain.to_toml(),
            GainSet::PerAxle(gains) => toml::to_string(gains).expect("gain file serialises"),
        }
    }
}

/// What the independent checks found after solving ([`crate::offline::lmi::verify`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Certificate {
    /// γ of the solution: the H∞ bound from road velocity to z it certifies.
    pub gamma: f64,
    /// Spectral radius of Ad + Bd·K·Cy (worst vertex).
    pub spectral_radius: f64,
    /// Independently computed H∞ norm (worst vertex), ≤ γ.
    pub hinf_norm: f64,
    /// Where the H∞ peak is, Hz.
    #[serde(default)]
    pub hinf_frequency_hz: f64,
    /// Largest eigenvalue of LMI (14), equilibrated to a unit diagonal, < 0.
    pub lmi_max_eig: f64,
    /// Smallest eigenvalue of Q, > 0.
    pub q_min_eig: f64,
    /// Clarabel's status for the pass that gave the answer.
    pub solver_status: String,
}

/// The inputs of the synthesis, so a gain can be made again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Design {
    /// ε1 of (14).
    pub eps1: f64,
    /// ε2 of (14).
    pub eps2: f64,
    /// [`crate::model::vehicle::Vehicle::fingerprint`] of `vehicle`.
    pub vehicle_fingerprint: String,
    /// The nominal vehicle the gain was made for.
    pub vehicle: crate::model::vehicle::Vehicle,
    /// Further parameter sets the same K and Q were certified for
    /// (`--vertices`), each verified on its own.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub vertices: Vec<VertexRecord>,
    /// When it was made, seconds since the Unix epoch.
    pub created_unix_s: u64,
    /// The same instant, ISO 8601 UTC, for people.
    #[serde(default)]
    pub created_utc: String,
    /// Solver wall time, ms.
    pub solve_ms: f64,
    /// The tool and version that wrote the file.
    #[serde(default)]
    pub tool: String,
    /// The axle whose corner model (`Vehicle::axle_corner`) `vehicle` is,
    /// for a gain of a per-axle file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub axle: Option<Axle>,
    /// The weights of a weighted synthesis (Wk comfort, stroke, tyre load);
    /// absent for the paper's z of eq. (7).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<crate::model::gain::PerformanceWeights>,
}

/// One vertex of a robust design.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VertexRecord {
    /// The vertex's name.
    pub name: String,
    /// [`crate::model::vehicle::Vehicle::fingerprint`] of `vehicle`.
    pub vehicle_fingerprint: String,
    /// Its parameters.
    pub vehicle: crate::model::vehicle::Vehicle,
    /// Spectral radius of Ad + Bd·K·Cy at this vertex.
    pub spectral_radius: f64,
    /// Closed-loop H∞ norm from ω to z at this vertex.
    pub hinf_norm: f64,
}

/// ISO 8601 UTC text of a Unix time (civil-from-days, H. Hinnant's
/// algorithm), to keep a date dependency out of the daemon.
pub fn utc_text(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        secs / 3600,
        secs / 60 % 60,
        secs % 60
    )
}

/// What [`GainFile::check_against`] found: a gain that destabilises the
/// linear loop is an error; a gain made for another vehicle or period is a
/// warning the user should see.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GainCheck {
    /// Recomputed spectral radius of Ad + Bd·K·Cy.
    pub spectral_radius: f64,
    /// Reasons not to use the gain.
    pub errors: Vec<String>,
    /// What the user should know (other vehicle, other Td, edited file).
    pub warnings: Vec<String>,
}

impl GainFile {
    /// The paper's gain K = [−2303.97, 955.70] at Td = 1 ms, with no
    /// certificate or design.
    pub fn paper() -> Self {
        GainFile {
            k: OutputFeedbackGain::PAPER.as_array(),
            td_s: 1e-3,
            source: "paper".into(),
            certificate: None,
            design: None,
        }
    }

    /// K as the controller uses it.
    pub fn gain(&self) -> OutputFeedbackGain {
        OutputFeedbackGain {
            deflection_n_per_m: self.k[0],
            deflection_rate_ns_per_m: self.k[1],
        }
    }

    /// Reads a gain file. Unknown keys, non-finite K and a Td that is not > 0
    /// are errors with the line; stability is not checked here (see
    /// [`Self::check_against`]).
    pub fn load(path: &Path) -> Result<Self, FileError> {
        let text = crate::files::read_bounded_text(path, crate::files::MAX_CONFIG_FILE_BYTES)
            .map_err(|e| FileError::io(path, &e))?;
        Self::parse(path, &text)
    }

    /// [`Self::load`] of text already read from `path`.
    fn parse(path: &Path, text: &str) -> Result<Self, FileError> {
        let file: GainFile =
            toml::from_str(text).map_err(|e| FileError::from_toml(path, text, &e))?;
        let raw: toml::Table =
            toml::from_str(text).map_err(|e| FileError::from_toml(path, text, &e))?;
        Self::check_values(&file, Some(&raw), path, text, "")?;
        Ok(file)
    }

    /// The checks serde cannot make: `k` of exactly two finite entries below
    /// 1e9, `td_s` in [1e-5, 1] s. `raw` is the gain's table as written and
    /// `section` its name (`""` at the top level).
    fn check_values(
        file: &GainFile,
        raw: Option<&toml::Table>,
        path: &Path,
        text: &str,
        section: &str,
    ) -> Result<(), FileError> {
        // `k` is [K1, K2]: a longer array must not be cut to two silently.
        if raw
            .and_then(|t| t.get("k"))
            .and_then(|k| k.as_array())
            .is_some_and(|k| k.len() != 2)
        {
            return Err(FileError::at_key(
                path,
                text,
                section,
                "k",
                "must have exactly two entries [K1 (N/m), K2 (N·s/m)]: the gain uses deflection and its rate",
            ));
        }
        if !file.k.iter().all(|v| v.is_finite() && v.abs() < 1e9) {
            return Err(FileError::at_key(
                path,
                text,
                section,
                "k",
                "gain entries must be finite numbers below 1e9 in magnitude",
            ));
        }
        if !(file.td_s >= 1e-5 && file.td_s <= 1.0) {
            return Err(FileError::at_key(
                path,
                text,
                section,
                "td_s",
                "must be a finite period in [1e-5, 1] s",
            ));
        }
        Ok(())
    }

    /// Checks the gain, without trusting its certificate, against the vehicle
    /// and control period it is about to run with: the Euler closed loop
    /// Ad + Bd·K·Cy must be stable (spectral radius < 1). A design vehicle
    /// that differs from `vehicle`, a different Td, or a certificate whose
    /// spectral radius disagrees with the recomputed one are warnings.
    pub fn check_against(&self, vehicle: &crate::model::vehicle::Vehicle, td_s: f64) -> GainCheck {
        let sys = crate::model::state_space::StateSpace::continuous(vehicle).euler(td_s);
        let cl = sys.closed_loop(&self.gain());
        let radius = crate::model::analysis::spectral_radius(&cl.a);
        let mut check = GainCheck {
            spectral_radius: radius,
            ..GainCheck::default()
        };
        if !(radius < 1.0) {
            check.errors.push(format!(
                "K = [{}, {}] makes the linear closed loop unstable for this vehicle at Td = {td_s} s (spectral radius {radius:.6})",
                self.k[0], self.k[1]
            ));
        }
        if (self.td_s - td_s).abs() > 1e-9 * td_s {
            check.warnings.push(format!(
                "the gain was designed for Td = {} s, the loop runs at {td_s} s",
                self.td_s
            ));
        }
        if let Some(design) = &self.design {
            let fp = vehicle.fingerprint();
            let known = design.vehicle_fingerprint == fp
                || design.vertices.iter().any(|v| v.vehicle_fingerprint == fp);
            if !known {
                check.warnings.push(format!(
                    "the gain was designed for vehicle {} , this vehicle is {fp}: re-run damper-lab synth",
                    design.vehicle_fingerprint
                ));
            }
        }
        if let Some(cert) = &self.certificate {
            if (self.td_s - td_s).abs() <= 1e-9 * td_s
                && self.design.as_ref().is_some_and(|d| {
                    d.vertices.is_empty() && d.vehicle_fingerprint == vehicle.fingerprint()
                })
                && (cert.spectral_radius - radius).abs() > 1e-6
            {
                check.warnings.push(format!(
                    "the certificate says spectral radius {}, recomputed {radius:.9}: the file was edited after synthesis",
                    cert.spectral_radius
                ));
            }
        }
        check
    }

    /// The file as TOML text.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("gain file serialises")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::vehicle::Vehicle;

    #[test]
    fn utc_text_matches_known_dates() {
        assert_eq!(utc_text(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc_text(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc_text(1_797_266_096), "2026-12-14T16:34:56Z");
    }

    #[test]
    fn the_shipped_gain_file_is_the_built_in_paper_gain() {
        // damper-lab's built-in default and config/gain.toml must not drift.
        let shipped = GainFile::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config/gain.toml"
        )))
        .unwrap();
        let paper = GainFile::paper();
        assert_eq!(
            (shipped.k, shipped.td_s, shipped.source.as_str()),
            (paper.k, paper.td_s, paper.source.as_str())
        );
    }

    #[test]
    fn paper_gain_is_stable_and_a_sign_flip_of_the_rate_gain_is_caught() {
        let v = Vehicle::paper();
        let paper = GainFile::paper();
        let c = paper.check_against(&v, 1e-3);
        assert!(c.errors.is_empty(), "{c:?}");
        assert!(c.spectral_radius < 1.0);
        let mut wrong = paper.clone();
        wrong.k = [-2303.97, -955.70 * 2.0];
        let c = wrong.check_against(&v, 1e-3);
        assert_eq!(c.errors.len(), 1, "{c:?}");
        assert!(c.errors[0].contains("unstable"));
        let c = paper.check_against(&v, 2e-3);
        assert!(c.warnings.iter().any(|w| w.contains("Td")), "{c:?}");
    }

    #[test]
    fn a_per_axle_file_gives_each_axle_its_gain_and_a_bad_entry_names_its_table() {
        let dir = std::env::temp_dir().join(format!("gainset-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("axles.toml");
        std::fs::write(
            &path,
            "[front]\nk = [1782.0, -304.0]\ntd_s = 0.001\nsource = \"synth\"\n\n[rear]\nk = [-7928.0, 239.0]\ntd_s = 0.001\nsource = \"synth\"\n",
        )
        .unwrap();
        let set = GainSet::load(&path).unwrap();
        assert_eq!(set.for_axle(Axle::Front).k, [1782.0, -304.0]);
        assert_eq!(set.for_axle(Axle::Rear).k, [-7928.0, 239.0]);
        // It writes back as it reads.
        std::fs::write(&path, set.to_toml()).unwrap();
        assert_eq!(GainSet::load(&path).unwrap(), set);

        std::fs::write(
            &path,
            "[front]\nk = [1.0, 2.0]\ntd_s = 0.001\nsource = \"synth\"\n\n[rear]\nk = [1.0, 2.0, 3.0]\ntd_s = 0.001\nsource = \"synth\"\n",
        )
        .unwrap();
        let e = GainSet::load(&path).unwrap_err().to_string();
        assert!(e.contains("rear.k") && e.contains(":7"), "{e}");
        // One axle only is not a gain set.
        std::fs::write(
            &path,
            "[front]\nk = [1.0, 2.0]\ntd_s = 0.001\nsource = \"synth\"\n",
        )
        .unwrap();
        let e = GainSet::load(&path).unwrap_err().to_string();
        assert!(e.contains("rear"), "{e}");
        // The shipped file is the shared form.
        let shipped = GainSet::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config/gain.toml"
        )))
        .unwrap();
        assert_eq!(shipped, GainSet::Shared(Box::new(GainFile::paper())));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
