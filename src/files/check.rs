//! `damper-ecu --check-config` as a library type: what the check of one
//! configuration found, as the JSON document `--json` prints
//! (`Serialize`) and as the text a person reads (the bus budget and the
//! summary, [`ConfigCheck::stdout_text`] and [`ConfigCheck::summary`]). The
//! binary only prints it, so a script, a test or another tool reads the same
//! verdict the daemon would reach at start-up.

use crate::files::config::{BusReport, ControllerKind, CornerGainReport, LoadedConfig};
use serde::Serialize;
use std::fmt;
use std::path::Path;

/// The verdict of `--check-config` on one file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConfigCheck {
    /// The file checked, as given.
    #[serde(skip)]
    pub path: String,
    /// Whether the daemon would start with it.
    pub valid: bool,
    /// Why not: the loader's refusal (file, line, key, reason), or the bus
    /// budget's.
    pub error: Option<String>,
    /// What the daemon would log as warnings at start-up.
    pub warnings: Vec<String>,
    /// The schedule's bus budget, with a `[bus]` table.
    pub bus: Option<BusReport>,
    /// What the configuration sets up, when it loaded.
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub loaded: Option<LoadedSummary>,
}

/// What a configuration that loaded sets up.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoadedSummary {
    /// Corners configured.
    pub corners: usize,
    /// The CAN interface.
    pub interface: String,
    /// The control law.
    pub controller: ControllerKind,
    /// Each corner's gain, in the config's corner order.
    pub gains: Vec<CornerGainReport>,
    /// The authenticated messages and the key file's check, with `[secoc]`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub secoc: Option<SecocReport>,
    /// The summary line and one line per corner's gain.
    #[serde(skip)]
    pub text: String,
}

/// What `[secoc]` sets up: never a key, only names and check results.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SecocReport {
    /// Where the keys are read from (a path, or `credential NAME`).
    pub keys: String,
    /// Whether the key file was read and holds every named key (each
    /// matching its `key_check`); `false` when it could not be read here (a
    /// credential outside its service).
    pub keys_checked: bool,
    /// The secured messages.
    pub messages: Vec<SecuredMessageReport>,
}

/// One secured message.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SecuredMessageReport {
    /// The DBC message.
    pub message: String,
    /// Who sends it.
    pub sent_by: crate::files::secoc::SentBy,
    /// Its data id.
    pub data_id: u16,
    /// Bytes of signals (authentic payload) and of the whole frame.
    pub authentic_bytes: usize,
    /// Bytes on the wire.
    pub secured_bytes: usize,
    /// Bits of truncated freshness value.
    pub freshness_bits: u32,
    /// Bits of truncated MAC.
    pub mac_bits: u32,
    /// The key's name.
    pub key: String,
}

/// `[secoc]` checked as start-up checks it: the key file read, unless it is
/// a systemd credential and this process is not the service.
fn check_secoc(config: &LoadedConfig) -> Result<Option<SecocReport>, String> {
    use crate::files::secoc::KeySource;
    let Some(secoc) = &config.secoc else {
        return Ok(None);
    };
    let outside_service = matches!(secoc.keys, KeySource::Credential(_))
        && std::env::var_os(crate::files::key::CREDENTIALS_DIRECTORY).is_none();
    let keys = match &secoc.keys {
        KeySource::File(path) => path.display().to_string(),
        KeySource::Credential(name) => format!("credential {name}"),
    };
    if !outside_service {
        secoc.load_keys().map_err(|e| e.to_string())?;
    }
    Ok(Some(SecocReport {
        keys,
        keys_checked: !outside_service,
        messages: secoc
            .messages
            .iter()
            .map(|m| SecuredMessageReport {
                message: m.name.clone(),
                sent_by: m.sent_by,
                data_id: m.profile.data_id(),
                authentic_bytes: m.profile.authentic_bytes(),
                secured_bytes: m.profile.secured_bytes(),
                freshness_bits: m.profile.freshness_bits(),
                mac_bits: m.profile.mac_bits(),
                key: m.key.clone(),
            })
            .collect(),
    }))
}

impl ConfigCheck {
    /// Checks `path` as the daemon's start-up does.
    pub fn of(path: &Path) -> Self {
        let shown = path.display().to_string();
        let config = match LoadedConfig::load_without_bus_check(path) {
            Ok(c) => c,
            Err(e) => {
                return ConfigCheck {
                    path: shown,
                    valid: false,
                    error: Some(e.to_string()),
                    warnings: Vec::new(),
                    bus: None,
                    loaded: None,
                }
            }
        };
        let mut warnings = config.warnings.clone();
        if config.bus.is_none() {
            warnings.push("no [bus] table: the schedule's bus load is not checked".to_string());
        }
        let fits = config.bus.as_ref().is_none_or(|b| b.fits());
        let mut error = (!fits).then(|| {
            let reason = config.bus.as_ref().map(|b| b.refusal()).unwrap_or_default();
            format!("{shown}: bus.max_load: {reason}")
        });
        let secoc = match check_secoc(&config) {
            Ok(report) => report,
            Err(e) => {
                error.get_or_insert(e);
                None
            }
        };
        if secoc.as_ref().is_some_and(|s| !s.keys_checked) {
            warnings.push(
                "[secoc] keys are a systemd credential: not read here, the service reads them at start (run under the service, or with $CREDENTIALS_DIRECTORY set, to check them)".to_string(),
            );
        }
        let mut text = summary_text(&shown, &config);
        if let Some(s) = &secoc {
            for m in &s.messages {
                text.push_str(&format!(
                    "\n  {}: authenticated ({} bytes of signals + {}-bit freshness value + {}-bit MAC = {} bytes), data id {:#06x}, key `{}`",
                    m.message, m.authentic_bytes, m.freshness_bits, m.mac_bits, m.secured_bytes, m.data_id, m.key
                ));
            }
            text.push_str(&format!(
                "\n  keys: {} ({})",
                s.keys,
                if s.keys_checked {
                    "read: every named key present and matching its check value"
                } else {
                    "not read here"
                }
            ));
        }
        let valid = error.is_none();
        ConfigCheck {
            valid,
            error,
            warnings,
            bus: config.bus.clone(),
            loaded: Some(LoadedSummary {
                corners: config.settings.corners.len(),
                interface: config.file.interface.get_ref().clone(),
                controller: config.file.controller,
                gains: config.corner_gains.iter().map(|g| g.report()).collect(),
                secoc,
                text,
            }),
            path: shown,
        }
    }

    /// The exit code: 0 valid, 2 refused (bad input).
    pub fn exit_code(&self) -> u8 {
        if self.valid {
            0
        } else {
            2
        }
    }

    /// `<file>: ok (...)` and one line per corner's gain, for a valid
    /// configuration.
    pub fn summary(&self) -> Option<&str> {
        self.loaded
            .as_ref()
            .filter(|_| self.valid)
            .map(|l| l.text.as_str())
    }

    /// What the text run prints on stdout: the bus budget (also for a
    /// schedule that does not fit, so the refusal can be read against it),
    /// then the summary of a valid configuration.
    pub fn stdout_text(&self) -> String {
        let mut out = String::new();
        if let Some(bus) = &self.bus {
            out.push_str(&bus.to_string());
        }
        if let Some(summary) = self.summary() {
            out.push_str(summary);
            out.push('\n');
        }
        out
    }
}

/// One K for every corner is said as such; gains per axle or per corner are
/// listed, one line per corner, after the summary.
fn summary_text(shown: &str, config: &LoadedConfig) -> String {
    let gains = &config.corner_gains;
    let one_k = gains.windows(2).all(|w| w[0].gain.k == w[1].gain.k);
    let k_text = match gains.first() {
        Some(g) if one_k => format!("K = [{}, {}]", g.gain.k[0], g.gain.k[1]),
        _ => "K per corner".to_string(),
    };
    let mut text = format!(
        "{shown}: ok ({} corner(s) on {}, {k_text}, current {}..{} A, fail-safe {} A)",
        config.settings.corners.len(),
        config.file.interface.get_ref(),
        config.settings.min_current_a,
        config.settings.max_current_a,
        config.settings.fail_safe_current_a
    );
    for g in gains {
        text.push_str(&format!("\n  {}", g.describe()));
    }
    text
}

/// The bus budget as `--check-config` prints it: the load per message, the
/// total, and what the period or the bit rate would have to be.
impl fmt::Display for BusReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let kind = match self.data_bitrate {
            Some(d) => {
                format!("CAN FD, data phase {d} bit/s (frames over 8 bytes with bit-rate switch)")
            }
            None => "Classical CAN".to_string(),
        };
        writeln!(
            f,
            "bus budget: {} bit/s {kind}, worst-case stuffing, max_load {:.0} %",
            self.bitrate,
            100.0 * self.max_load
        )?;
        writeln!(
            f,
            "  {:<16} {:>10} {:>6} {:>9} {:>9}",
            "message", "frames/s", "bits", "time", "load"
        )?;
        for m in &self.messages {
            writeln!(
                f,
                "  {:<16} {:>10.1} {:>6} {:>6.1} µs {:>8.2} %",
                m.name,
                m.frames_per_s,
                m.bits,
                m.tx_time_us,
                100.0 * m.load
            )?;
        }
        writeln!(
            f,
            "  {:<16} {:>10} {:>6} {:>9} {:>8.2} %",
            "total",
            "",
            "",
            "",
            100.0 * self.load
        )?;
        if let Some(p) = self.shortest_period_ms {
            writeln!(f, "  shortest period that fits at this bit rate: {p:.3} ms")?;
        }
        match (self.bitrate_needed, self.data_bitrate_needed) {
            (Some(b), Some(d)) => writeln!(
                f,
                "  bit rates this period needs (same data/nominal ratio): {b:.0} / {d:.0} bit/s"
            ),
            (Some(b), None) => writeln!(f, "  bit rate this period needs: {b:.0} bit/s"),
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::files::config::test_support::{shipped_path, write_shipped};

    #[test]
    fn the_shipped_config_checks_valid_with_its_summary_and_each_corners_gain() {
        let check = ConfigCheck::of(&shipped_path("damper-ecu.toml"));
        assert!(check.valid, "{check:?}");
        assert_eq!(check.exit_code(), 0);
        let summary = check.summary().unwrap();
        assert!(
            summary.contains(": ok (4 corner(s) on vcan0, K = [-2303.97, 955.7]"),
            "{summary}"
        );
        assert_eq!(summary.lines().count(), 5, "{summary}");
        let json = serde_json::to_value(&check).unwrap();
        let mut keys: Vec<&str> = json
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        keys.sort_unstable();
        assert_eq!(
            keys,
            [
                "bus",
                "controller",
                "corners",
                "error",
                "gains",
                "interface",
                "valid",
                "warnings"
            ]
        );
        assert_eq!(json["controller"], "semi_active");
        assert_eq!(json["gains"].as_array().unwrap().len(), 4);
        assert!(check.stdout_text().ends_with(&format!("{summary}\n")));
    }

    #[test]
    fn a_refused_file_gives_exit_2_the_loaders_reason_and_no_summary() {
        let (_dir, path) = write_shipped("damper-ecu.toml", |t| {
            t.replace("max_current_a = 1.8", "max_current_a = 90")
        });
        let check = ConfigCheck::of(&path);
        assert_eq!(check.exit_code(), 2);
        assert!(
            check.error.as_deref().unwrap().contains("max_current_a"),
            "{check:?}"
        );
        assert!(check.summary().is_none());
        assert_eq!(check.stdout_text(), "");
        let json = serde_json::to_value(&check).unwrap();
        assert_eq!(json["valid"], false);
        assert!(json.get("gains").is_none(), "{json}");
    }

    #[test]
    fn a_schedule_over_its_bus_limit_is_refused_with_its_budget_printed() {
        let (_dir, path) = write_shipped("damper-ecu-per-corner.toml", |t| {
            t.replace(
                "[limits]",
                "[bus]\nbitrate = 500000\nmax_load = 0.5\n\n[limits]",
            )
        });
        let check = ConfigCheck::of(&path);
        assert_eq!(check.exit_code(), 2, "{check:?}");
        assert!(
            check.error.as_deref().unwrap().contains("bus.max_load"),
            "{check:?}"
        );
        let text = check.stdout_text();
        assert!(
            text.starts_with("bus budget: 500000 bit/s Classical CAN"),
            "{text}"
        );
        assert!(!text.contains(": ok ("), "{text}");
    }
}
