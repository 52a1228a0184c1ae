//! The persisted freshness state of authenticated frames
//! ([`crate::core::secoc`]), one file per process under the service's state
//! directory (`StateDirectory=damper-ecu`: `/var/lib/damper-ecu/freshness`).
//!
//! # Format
//!
//! ```text
//! # damper-ecu freshness state: written by the service, replaced atomically
//! trip = 42
//! clean = false
//!
//! [latest]
//! 0x0101 = "0x0000002a00012f3c"
//! ```
//!
//! `trip` is the sender's trip counter of the current (or last) run: a
//! process calls [`FreshnessState::start`] once at start, which raises it by
//! one and writes the file (with `fsync`) before the first authenticated
//! frame is sent, so no freshness value is ever used twice under a key.
//! `[latest]` holds the latest accepted freshness value per received data
//! id; `clean` tells whether it was written at a clean stop (the receiver
//! resumes from it as it is) or periodically while running (it resumes a
//! margin further on, [`crate::core::secoc::resume_floor`]). A missing file
//! is a first start: trip 0, no values. The file is written to a temporary
//! file beside it, flushed, renamed over it, and the directory flushed, so a
//! crash or power loss leaves the old file or the new one, never a mix.

use crate::core::secoc::{next_trip, resume_floor};
use crate::files::error::{FileError, FileErrorKind};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The freshness state of one process.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FreshnessState {
    /// The sender's trip counter of the current run.
    pub trip: u32,
    /// Whether the values were written at a clean stop.
    pub clean: bool,
    /// The latest accepted freshness value per received data id.
    pub latest: BTreeMap<u16, u64>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Stored {
    trip: u32,
    clean: bool,
    #[serde(default)]
    latest: BTreeMap<String, String>,
}

impl FreshnessState {
    /// Reads the state; a missing file is the state of a first start.
    pub fn load(path: &Path) -> Result<Self, FileError> {
        let text = match crate::files::read_bounded_text(path, crate::files::MAX_CONFIG_FILE_BYTES)
        {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Ok(FreshnessState::default())
            }
            Err(e) => return Err(FileError::io(path, &e)),
        };
        let stored: Stored =
            toml::from_str(&text).map_err(|e| FileError::from_toml(path, &text, &e))?;
        let mut latest = BTreeMap::new();
        for (id, value) in &stored.latest {
            let at = |reason: String| FileError::at_key(path, &text, "latest", id, reason);
            let data_id = parse_hex(id)
                .and_then(|v| u16::try_from(v).ok())
                .ok_or_else(|| at(format!("`{id}` is not a data id (0x0000..0xFFFF)")))?;
            let fv = parse_hex(value)
                .ok_or_else(|| at(format!("`{value}` is not a 64-bit hexadecimal value")))?;
            latest.insert(data_id, fv);
        }
        Ok(FreshnessState {
            trip: stored.trip,
            clean: stored.clean,
            latest,
        })
    }

    /// The start of a run: loads the state, raises the trip counter and
    /// stores it as not clean, before any frame is sent. Returns the state
    /// with the new trip and the values the receivers resume from.
    pub fn start(path: &Path) -> Result<Self, FileError> {
        let mut state = Self::load(path)?;
        state.trip = next_trip(state.trip)
            .map_err(|e| FileError::new(path, None, Some("trip"), e.to_string()))?;
        // What the file says from now on: a crash before the next store is
        // not a clean stop. The returned state keeps the stored cleanness
        // for the receivers' resume.
        FreshnessState {
            clean: false,
            ..state.clone()
        }
        .store(path)?;
        Ok(state)
    }

    /// The latest-accepted value receiver `data_id` resumes from: the
    /// stored one after a clean stop, `crash_margin_frames` further on
    /// otherwise; 0 (nothing accepted yet) when none is stored.
    pub fn resume(&self, data_id: u16, crash_margin_frames: u64) -> u64 {
        self.latest
            .get(&data_id)
            .map_or(0, |&fv| resume_floor(fv, self.clean, crash_margin_frames))
    }

    /// Writes the state atomically (temporary file, `fsync`, rename,
    /// directory `fsync`); the file is mode 0600.
    pub fn store(&self, path: &Path) -> Result<(), FileError> {
        let stored = Stored {
            trip: self.trip,
            clean: self.clean,
            latest: self
                .latest
                .iter()
                .map(|(id, fv)| (format!("0x{id:04x}"), format!("0x{fv:016x}")))
                .collect(),
        };
        let text = format!(
            "# damper-ecu freshness state: written by the service, replaced atomically\n{}",
            toml::to_string(&stored).map_err(|e| FileError::new(
                path,
                None,
                None,
                e.to_string()
            ))?
        );
        crate::files::write_atomically(path, text.as_bytes(), 0o600).map_err(|e| {
            FileError::new(path, None, None, format!("cannot write: {e}"))
                .with_kind(FileErrorKind::Io)
        })
    }
}

fn parse_hex(text: &str) -> Option<u64> {
    let digits = text
        .strip_prefix("0x")
        .or_else(|| text.strip_prefix("0X"))?;
    if digits.is_empty() || digits.len() > 16 {
        return None;
    }
    u64::from_str_radix(digits, 16).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::secoc::freshness;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn a_missing_file_is_a_first_start_and_each_start_raises_the_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("freshness");
        assert_eq!(
            FreshnessState::load(&path).unwrap(),
            FreshnessState::default()
        );
        assert_eq!(FreshnessState::start(&path).unwrap().trip, 1);
        assert_eq!(FreshnessState::start(&path).unwrap().trip, 2);
        let state = FreshnessState::load(&path).unwrap();
        assert_eq!((state.trip, state.clean), (2, false));
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        // No temporary file is left beside it.
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["freshness"]);
    }

    #[test]
    fn values_round_trip_and_resume_by_how_they_were_stored() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("freshness");
        let mut state = FreshnessState::start(&path).unwrap();
        state.latest.insert(0x0101, freshness(7, 5000));
        state.latest.insert(0x0fff, u64::MAX >> 1);
        state.store(&path).unwrap();
        let running = FreshnessState::load(&path).unwrap();
        assert_eq!(running, state);
        assert_eq!(
            running.resume(0x0101, 1000),
            freshness(7, 6000),
            "after a crash"
        );
        assert_eq!(running.resume(0x0202, 1000), 0, "never received");
        state.clean = true;
        state.store(&path).unwrap();
        assert_eq!(
            FreshnessState::load(&path).unwrap().resume(0x0101, 1000),
            freshness(7, 5000)
        );
        // The next start keeps the values and their cleanness for the
        // receivers, and marks the file as running.
        let next = FreshnessState::start(&path).unwrap();
        assert_eq!((next.trip, next.clean), (2, true));
        assert!(!FreshnessState::load(&path).unwrap().clean);
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("0x0101 = \"0x0000070000001388\""), "{text}");
    }

    #[test]
    fn a_malformed_file_is_an_error_with_its_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("freshness");
        for (text, line, reason) in [
            (
                "trip = 1\nclean = true\n[latest]\n0x0101 = \"12\"\n",
                Some(4),
                "not a 64-bit",
            ),
            (
                "trip = 1\nclean = true\n[latest]\n0x10000 = \"0x1\"\n",
                Some(4),
                "not a data id",
            ),
            ("trip = -1\nclean = true\n", Some(1), ""),
            ("trip = 1\n", Some(1), "missing field `clean`"),
        ] {
            std::fs::write(&path, text).unwrap();
            let err = FreshnessState::load(&path).unwrap_err();
            assert_eq!(err.line, line, "{err}");
            assert!(err.reason.contains(reason), "{err}");
        }
    }

    #[test]
    fn an_exhausted_trip_counter_refuses_to_start() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("freshness");
        let state = FreshnessState {
            trip: crate::core::secoc::MAX_TRIP,
            ..FreshnessState::default()
        };
        state.store(&path).unwrap();
        let err = FreshnessState::start(&path).unwrap_err();
        assert!(err.reason.contains("exhausted"), "{err}");
    }

    #[test]
    fn an_unwritable_directory_is_an_error_and_the_old_file_stays() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("freshness");
        FreshnessState::start(&path).unwrap();
        let missing_dir = dir.path().join("absent").join("freshness");
        assert!(FreshnessState::default().store(&missing_dir).is_err());
        assert_eq!(FreshnessState::load(&path).unwrap().trip, 1);
    }
}
