//! `damper-ecu.toml`: read, validated and resolved against the DBC into the
//! core's [`EcuSettings`]. Any problem stops start-up (or a reload) with the
//! file, line and reason; nothing is half-applied.

use crate::core::contract::{CommandLayout, LvdtLayout, Mode, StatusLayout, MAX_CORNERS};
use crate::core::control::Controller;
use crate::core::ecu::{CornerConfig, EcuSettings};
use crate::files::dbc::{corner_signal_name, Database};
use crate::files::error::FileError;
use crate::files::gain::{GainFile, GainSet};
use crate::model::damper::MrDamper;
use crate::model::full_car::Axle;
use crate::model::vehicle::Vehicle;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// `damper-ecu.toml` as written, before validation. Relative paths are
/// relative to the config file's directory.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EcuFile {
    /// CAN network interface, e.g. `vcan0` (1–15 characters).
    pub interface: String,
    /// The DBC of the bus contract.
    pub dbc: PathBuf,
    /// The vehicle file (parameters the gain is checked against).
    pub vehicle: PathBuf,
    /// A gain file: one shared gain (`k = [...]`) or one per axle
    /// (`[front]` and `[rear]` tables). Give exactly one of `gain` and
    /// `inline_gain`, unless every `[[corner]]` names its own.
    #[serde(default)]
    pub gain: Option<PathBuf>,
    /// An inline gain `[K1 (N/m), K2 (N·s/m)]`, taken as made for `period_ms`.
    #[serde(default)]
    pub inline_gain: Option<[f64; 2]>,
    /// `semi_active` (default) or `passive`.
    #[serde(default = "default_controller")]
    pub controller: String,
    /// Fixed current of the `passive` controller, A (default 0, within the limits).
    #[serde(default)]
    pub passive_current_a: f64,
    /// DBC name of the status message; absent: no status frame is sent.
    #[serde(default)]
    pub status_message: Option<String>,
    /// Tracing filter (default `info`), see [`validate_log_level`].
    #[serde(default = "default_log_level")]
    pub log_level: String,
    /// `[bus]`: the bus the schedule runs on; its budget is checked at
    /// start-up and on every reload.
    #[serde(default)]
    pub bus: Option<BusTable>,
    /// `[limits]`.
    pub limits: Limits,
    /// `[timing]`.
    pub timing: Timing,
    /// `[plausibility]`.
    pub plausibility: Plausibility,
    /// `[[corner]]`: one to four entries.
    pub corner: Vec<CornerEntry>,
}

impl EcuFile {
    /// Whether the daemon opens a CAN FD socket: the `[bus]` table has a
    /// `data_bitrate` (and only then may messages be longer than 8 bytes).
    pub fn uses_fd(&self) -> bool {
        self.bus.as_ref().is_some_and(|b| b.data_bitrate.is_some())
    }
}

fn default_controller() -> String {
    "semi_active".into()
}
fn default_log_level() -> String {
    "info".into()
}

/// `[limits]`: the currents every command stays within, each from 0 to
/// [`MAX_CURRENT_A`] A.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// Lowest current ever commanded, A.
    pub min_current_a: f64,
    /// Highest current ever commanded, A (at most the vehicle's damper maximum).
    pub max_current_a: f64,
    /// Current commanded without trusted LVDT data and on shutdown, A.
    pub fail_safe_current_a: f64,
    /// How far the setpoint signal may put the limits and the fail-safe
    /// current from their configured values, A (default 0.001: 1 mA; at
    /// most [`MAX_SETPOINT_RESOLUTION_A`]). The encoded maximum never
    /// exceeds `max_current_a`, whatever this says.
    #[serde(default = "default_setpoint_resolution")]
    pub setpoint_resolution_a: f64,
}

fn default_setpoint_resolution() -> f64 {
    0.001
}

/// Coarsest setpoint resolution a config may accept, A.
pub const MAX_SETPOINT_RESOLUTION_A: f64 = 0.01;

/// Checks a network interface name as the kernel does (`dev_valid_name`):
/// 1 to 15 bytes, not `.` or `..`, no `/`, `:`, whitespace (Unicode's,
/// which includes the kernel's ASCII `isspace`) or NUL.
pub fn validate_interface_name(name: &str) -> Result<(), String> {
    if name.is_empty() || name.len() > 15 {
        return Err(format!(
            "`{}` must be a network interface name of 1 to 15 bytes (got {})",
            name.escape_debug(),
            name.len()
        ));
    }
    if name == "." || name == ".." {
        return Err(format!("`{name}` is not a network interface name"));
    }
    if let Some(bad) = name
        .chars()
        .find(|c| *c == '/' || *c == ':' || *c == '\0' || c.is_whitespace())
    {
        return Err(format!(
            "`{}` is not a network interface name: it contains {:?} (no /, :, whitespace or NUL)",
            name.escape_debug(),
            bad
        ));
    }
    Ok(())
}

/// `[timing]`: the control loop's periods and timeouts.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Timing {
    /// Control period, ms, from [`MIN_PERIOD_MS`] to [`MAX_PERIOD_MS`].
    pub period_ms: f64,
    /// No valid LVDT frame for this many periods: fail-safe.
    pub lvdt_timeout_periods: u32,
    /// Valid frames in a row needed to leave fail-safe.
    pub recovery_frames: u32,
    /// Period of the status frame, ms (at least `period_ms`).
    pub status_period_ms: f64,
    /// How often the counters are logged, s (default 10).
    #[serde(default = "default_stats_period")]
    pub stats_log_period_s: f64,
    /// A command message that carries several corners goes out once every
    /// corner in `Ok` has fresh data, or this many periods after the first
    /// did (default 0.5, at most 1): a lost LVDT frame of one axle delays
    /// the other axle's setpoints by at most this much.
    #[serde(default = "default_command_holdoff")]
    pub command_holdoff_periods: f64,
}

fn default_command_holdoff() -> f64 {
    0.5
}

fn default_stats_period() -> f64 {
    10.0
}

/// `[plausibility]`: what an LVDT frame must satisfy to be used.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plausibility {
    /// Largest plausible |deflection|, m.
    pub max_abs_deflection_m: f64,
    /// Largest plausible change of deflection between consecutive frames, m.
    pub max_deflection_step_m: f64,
    /// Derive the rate from the deflection instead of reading
    /// `DeflectionRate` (default false).
    #[serde(default)]
    pub derive_rate: bool,
    /// Cut-off of the derived rate's low-pass, Hz (default 100; below the
    /// loop's Nyquist frequency).
    #[serde(default = "default_cutoff")]
    pub rate_filter_cutoff_hz: f64,
}

fn default_cutoff() -> f64 {
    100.0
}

/// One `[[corner]]` entry.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CornerEntry {
    /// `FL`, `FR`, `RL` or `RR`.
    pub name: String,
    /// DBC name of the corner's LVDT message.
    pub lvdt_message: String,
    /// DBC name of the corner's damper command message.
    pub command_message: String,
    /// The corner's deflection signal in its LVDT message. Default:
    /// `Deflection` if the message has it (one corner per message), else
    /// `Deflection_<name>` (`Deflection_FL`: several corners per message).
    #[serde(default)]
    pub deflection_signal: Option<String>,
    /// The corner's rate signal; default `DeflectionRate` or
    /// `DeflectionRate_<name>`, as for `deflection_signal`.
    #[serde(default)]
    pub deflection_rate_signal: Option<String>,
    /// The corner's setpoint signal in its command message; default
    /// `CurrentSetpoint` or `CurrentSetpoint_<name>`.
    #[serde(default)]
    pub setpoint_signal: Option<String>,
    /// The corner's mode signal; default `Mode` or `Mode_<name>`.
    #[serde(default)]
    pub mode_signal: Option<String>,
    /// The corner's own gain file (shared or per axle: a per-axle file
    /// gives the corner its axle's gain), in place of the top-level one.
    #[serde(default)]
    pub gain: Option<PathBuf>,
    /// The corner's own inline gain `[K1, K2]`, in place of the top-level one.
    #[serde(default)]
    pub inline_gain: Option<[f64; 2]>,
}

/// Where the gain a corner runs comes from, and what it was checked on.
#[derive(Debug, Clone, PartialEq)]
pub struct CornerGain {
    /// `FL`, `FR`, `RL` or `RR`.
    pub corner: &'static str,
    /// The corner's axle (from its name).
    pub axle: Axle,
    /// The config key that gave it: `gain` or `inline_gain` at the top
    /// level, `corner.gain` or `corner.inline_gain` for the corner's own.
    pub key: &'static str,
    /// The gain file, as resolved (none for an inline gain).
    pub file: Option<PathBuf>,
    /// The table of a per-axle gain file the gain is (`[front]`, `[rear]`).
    pub table: Option<Axle>,
    /// The gain.
    pub gain: GainFile,
    /// Spectral radius of the Euler closed loop on the plant it was
    /// checked on, recomputed at load.
    pub spectral_radius: f64,
}

impl CornerGain {
    /// The plant the gain was checked on: the vehicle's quarter car for a
    /// shared gain, the axle's corner of the full car for a per-axle one.
    pub fn checked_on(&self) -> &'static str {
        match self.table {
            None => "vehicle",
            Some(Axle::Front) => "front axle corner",
            Some(Axle::Rear) => "rear axle corner",
        }
    }

    /// Where it came from, in a few words: `inline_gain`, `gain.toml`,
    /// `axles.toml [rear]`; a corner's own says so (`the corner's own
    /// inline_gain`, `rl.toml (the corner's own)`).
    pub fn origin(&self) -> String {
        let own = self.key.starts_with("corner.");
        let mut text = match (&self.file, own) {
            (None, false) => "inline_gain".to_string(),
            (None, true) => "the corner's own inline_gain".to_string(),
            (Some(f), _) => f.display().to_string(),
        };
        if let Some(axle) = self.table {
            text.push_str(&format!(" [{}]", axle.name()));
        }
        if own && self.file.is_some() {
            text.push_str(" (the corner's own)");
        }
        text
    }

    /// One line: `FL: K = [-2303.97, 955.7] (paper) from gain.toml,
    /// spectral radius 0.998639 on the vehicle's quarter car`.
    pub fn describe(&self) -> String {
        let plant = match self.table {
            None => "the vehicle's quarter car".to_string(),
            Some(axle) => format!("the {} axle's corner of the full car", axle.name()),
        };
        format!(
            "{}: K = [{}, {}] ({}) from {}, spectral radius {:.6} on {plant}",
            self.corner,
            self.gain.k[0],
            self.gain.k[1],
            self.gain.source,
            self.origin(),
            self.spectral_radius,
        )
    }

    /// What `--check-config --json` prints of it.
    pub fn report(&self) -> CornerGainReport {
        CornerGainReport {
            corner: self.corner,
            axle: self.axle.name(),
            k: self.gain.k,
            td_s: self.gain.td_s,
            source: self.gain.source.clone(),
            key: self.key,
            file: self.file.clone(),
            table: self.table.map(Axle::name),
            checked_on: self.checked_on(),
            spectral_radius: self.spectral_radius,
        }
    }
}

/// [`CornerGain`] as reported: the gain's K, Td and source, where it came
/// from and what it was checked on.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CornerGainReport {
    /// `FL`, `FR`, `RL` or `RR`.
    pub corner: &'static str,
    /// `front` or `rear`.
    pub axle: &'static str,
    /// K = [K1 (N/m), K2 (N·s/m)].
    pub k: [f64; 2],
    /// Td the gain was made for, s.
    pub td_s: f64,
    /// The gain's `source` (`paper`, `synth`, `inline`).
    pub source: String,
    /// The config key that gave it ([`CornerGain::key`]).
    pub key: &'static str,
    /// The gain file, if any.
    pub file: Option<PathBuf>,
    /// The table of a per-axle file (`front`, `rear`), if any.
    pub table: Option<&'static str>,
    /// [`CornerGain::checked_on`].
    pub checked_on: &'static str,
    /// Recomputed spectral radius on that plant.
    pub spectral_radius: f64,
}

/// `[bus]`: the CAN bus the daemon's schedule must fit.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusTable {
    /// Nominal (arbitration) bit rate, bit/s.
    pub bitrate: f64,
    /// CAN FD data-phase bit rate, bit/s. Its presence means a CAN FD bus.
    #[serde(default)]
    pub data_bitrate: Option<f64>,
    /// Largest fraction of the bus the whole schedule may use (worst-case
    /// stuffing): 0.5 by default, the usual design margin for error frames,
    /// retransmissions and the other nodes.
    #[serde(default = "default_max_load")]
    pub max_load: f64,
}

fn default_max_load() -> f64 {
    0.5
}

/// One message of the bus budget.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MessageBudget {
    /// DBC message name.
    pub name: String,
    /// Frames per second the schedule puts on the bus.
    pub frames_per_s: f64,
    /// Worst-case bits per frame (stuffing and intermission included, after
    /// the kernel's `linux/can/length.h`; for CAN FD, both phases).
    pub bits: u32,
    /// Worst-case time on the bus per frame, µs (each phase at its rate).
    pub tx_time_us: f64,
    /// Fraction of the bus this message uses.
    pub load: f64,
}

/// The bus budget of a configuration: every message the schedule sends or
/// receives, per period or per status period.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BusReport {
    /// Nominal bit rate, bit/s.
    pub bitrate: f64,
    /// CAN FD data bit rate, bit/s, or none for Classical CAN.
    pub data_bitrate: Option<f64>,
    /// Worst-case total load, fraction of the bus.
    pub load: f64,
    /// The configured limit.
    pub max_load: f64,
    /// Per message.
    pub messages: Vec<MessageBudget>,
    /// The shortest control period that fits `max_load` at this bit rate, ms.
    pub shortest_period_ms: Option<f64>,
    /// The (nominal) bit rate this control period needs within `max_load`, bit/s.
    pub bitrate_needed: Option<f64>,
    /// With CAN FD, the data bit rate needed with it (same data/nominal
    /// ratio as configured), bit/s.
    pub data_bitrate_needed: Option<f64>,
}

impl BusReport {
    /// Whether the schedule fits the limit.
    pub fn fits(&self) -> bool {
        self.load <= self.max_load
    }

    /// One line of what is wrong and what would fit.
    pub fn refusal(&self) -> String {
        let mut text = format!(
            "the schedule needs {:.1} % of the bus at {} bit/s, above max_load = {:.0} %",
            100.0 * self.load,
            self.bitrate,
            100.0 * self.max_load
        );
        if let Some(p) = self.shortest_period_ms {
            text.push_str(&format!("; it fits with period_ms >= {p:.3}"));
        }
        if let Some(b) = self.bitrate_needed {
            text.push_str(&format!(", or at {:.0} bit/s with this period", b));
        }
        text
    }
}

/// A validated configuration, ready to run.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedConfig {
    /// The config file it was loaded from.
    pub path: PathBuf,
    /// The file as parsed.
    pub file: EcuFile,
    /// What the core runs with.
    pub settings: EcuSettings,
    /// The vehicle file the gains were checked against.
    pub vehicle: Vehicle,
    /// The top-level gain, from its file (shared or per axle) or inline;
    /// none when every corner names its own.
    pub gain: Option<GainSet>,
    /// The gain each corner runs, in the order of `settings.corners`.
    pub corner_gains: Vec<CornerGain>,
    /// How often the counters are logged.
    pub stats_log_period: Duration,
    /// The bus budget, when the config has a `[bus]` table.
    pub bus: Option<BusReport>,
    /// The DBC the layouts were resolved from (for names in reports).
    pub database: Database,
    /// Things the user should know that do not stop start-up (a gain made
    /// for another vehicle or period); logged at start and by --check-config.
    pub warnings: Vec<String>,
}

const CORNER_NAMES: [&str; MAX_CORNERS] = ["FL", "FR", "RL", "RR"];

/// Shortest control period: 0.1 ms (10 kHz), beyond any LVDT front-end.
pub const MIN_PERIOD_MS: f64 = 0.1;
/// Longest control period: 1 s (the loop is meaningless slower).
pub const MAX_PERIOD_MS: f64 = 1000.0;
/// Longest LVDT timeout, in periods.
pub const MAX_TIMEOUT_PERIODS: u32 = 10_000;
/// Most valid frames asked for before leaving fail-safe.
pub const MAX_RECOVERY_FRAMES: u32 = 100_000;
/// Longest status period: 60 s.
pub const MAX_STATUS_PERIOD_MS: f64 = 60_000.0;
/// Stats lines at most ten a second, at least once a day.
pub const MIN_STATS_PERIOD_S: f64 = 0.1;
/// See [`MIN_STATS_PERIOD_S`].
pub const MAX_STATS_PERIOD_S: f64 = 86_400.0;
/// Largest `[bus] max_load`: above 1 the schedule is allowed to overload
/// the bus, to see what that does on an emulated one.
pub const MAX_MAX_LOAD: f64 = 10.0;
/// Highest coil current any setting may name, A (MR dampers run below 5 A).
pub const MAX_CURRENT_A: f64 = 10.0;

/// A tracing filter: comma-separated `level` or `target=level` directives,
/// each level one of off, error, warn, info, debug, trace. Checked here so a
/// typo does not silently turn the log off.
pub fn validate_log_level(text: &str) -> Result<(), String> {
    const LEVELS: [&str; 6] = ["off", "error", "warn", "info", "debug", "trace"];
    if text.trim().is_empty() {
        return Err("must name a level: off, error, warn, info, debug or trace".into());
    }
    for directive in text.split(',') {
        let directive = directive.trim();
        let (target, level) = match directive.split_once('=') {
            Some((t, l)) => (Some(t), l),
            None => (None, directive),
        };
        if let Some(t) = target {
            if t.is_empty()
                || !t
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == ':')
            {
                return Err(format!(
                    "`{directive}`: target must be a module path like damper_ecu::shell"
                ));
            }
        }
        if !LEVELS.contains(&level.to_ascii_lowercase().as_str()) {
            return Err(format!(
                "`{directive}`: level must be one of off, error, warn, info, debug, trace"
            ));
        }
    }
    Ok(())
}

impl LoadedConfig {
    /// The DBC's name of message `id`, or the id in hex if it has none.
    pub fn message_name(&self, id: u32) -> String {
        self.database.message_name(id)
    }

    /// Whether the daemon opens a CAN FD socket ([`EcuFile::uses_fd`]).
    pub fn uses_fd(&self) -> bool {
        self.file.uses_fd()
    }

    /// The gain of every corner on one line, for the start-up and reload
    /// log: `FL K=[-2303.97, 955.7] gain.toml; FR ...` (with the table of a
    /// per-axle file, and `(the corner's own)` for an override).
    pub fn gains_summary(&self) -> String {
        self.corner_gains
            .iter()
            .map(|g| {
                format!(
                    "{} K=[{}, {}] {}",
                    g.corner,
                    g.gain.k[0],
                    g.gain.k[1],
                    g.origin()
                )
            })
            .collect::<Vec<_>>()
            .join("; ")
    }

    /// Reads and validates the config at `path` and the vehicle, gain and
    /// DBC files it names, resolves each corner's messages, and refuses a
    /// schedule that does not fit its `[bus]`: what start-up and SIGHUP use.
    /// The first problem is returned with its file, line and key.
    pub fn load(path: &Path) -> Result<Self, FileError> {
        let loaded = Self::load_without_bus_check(path)?;
        if let Some(report) = loaded.bus.as_ref().filter(|b| !b.fits()) {
            let text = crate::files::read_bounded_text(path, crate::files::MAX_CONFIG_FILE_BYTES)
                .unwrap_or_default();
            return Err(FileError::at_key(
                path,
                &text,
                "bus",
                "max_load",
                report.refusal(),
            ));
        }
        Ok(loaded)
    }

    /// As [`LoadedConfig::load`], but a schedule over the bus budget is
    /// returned, not refused: for `--check-config`, which prints the budget
    /// also when it refuses.
    pub fn load_without_bus_check(path: &Path) -> Result<Self, FileError> {
        let text = crate::files::read_bounded_text(path, crate::files::MAX_CONFIG_FILE_BYTES)
            .map_err(|e| FileError::io(path, &e))?;
        let file: EcuFile =
            toml::from_str(&text).map_err(|e| FileError::from_toml(path, &text, &e))?;
        let at = |section: &str, key: &str, reason: String| {
            FileError::at_key(path, &text, section, key, reason)
        };
        // An array longer than its type must not be cut silently.
        if let Ok(raw) = toml::from_str::<toml::Table>(&text) {
            if raw
                .get("inline_gain")
                .and_then(|k| k.as_array())
                .is_some_and(|k| k.len() != 2)
            {
                return Err(at(
                    "",
                    "inline_gain",
                    "must have exactly two entries [K1 (N/m), K2 (N·s/m)]".into(),
                ));
            }
        }
        let base = path.parent().unwrap_or(Path::new("."));
        let resolve = |p: &Path| {
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                base.join(p)
            }
        };

        let l = &file.limits;
        for (key, v) in [
            ("min_current_a", l.min_current_a),
            ("max_current_a", l.max_current_a),
            ("fail_safe_current_a", l.fail_safe_current_a),
        ] {
            if !v.is_finite() || !(0.0..=MAX_CURRENT_A).contains(&v) {
                return Err(at(
                    "limits",
                    key,
                    format!("must be a finite current in [0, {MAX_CURRENT_A}] A, got {v}"),
                ));
            }
        }
        if l.min_current_a >= l.max_current_a {
            return Err(at(
                "limits",
                "max_current_a",
                "must be above min_current_a".into(),
            ));
        }
        if l.fail_safe_current_a < l.min_current_a || l.fail_safe_current_a > l.max_current_a {
            return Err(at(
                "limits",
                "fail_safe_current_a",
                "must lie within [min_current_a, max_current_a]".into(),
            ));
        }
        let t = &file.timing;
        // Every number with the range the loop and the bus can keep: finite,
        // and bounded so every Duration built from it exists and every
        // deadline computed from it stays far from Instant's end.
        let range = |section: &str, key: &str, v: f64, lo: f64, hi: f64, unit: &str| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(at(
                    section,
                    key,
                    format!("must be a finite number in [{lo}, {hi}] {unit}, got {v}"),
                ))
            }
        };
        range(
            "timing",
            "period_ms",
            t.period_ms,
            MIN_PERIOD_MS,
            MAX_PERIOD_MS,
            "ms",
        )?;
        if !(1..=MAX_TIMEOUT_PERIODS).contains(&t.lvdt_timeout_periods) {
            return Err(at(
                "timing",
                "lvdt_timeout_periods",
                format!(
                    "must be in [1, {MAX_TIMEOUT_PERIODS}], got {}",
                    t.lvdt_timeout_periods
                ),
            ));
        }
        if !(1..=MAX_RECOVERY_FRAMES).contains(&t.recovery_frames) {
            return Err(at(
                "timing",
                "recovery_frames",
                format!(
                    "must be in [1, {MAX_RECOVERY_FRAMES}], got {}",
                    t.recovery_frames
                ),
            ));
        }
        range(
            "timing",
            "status_period_ms",
            t.status_period_ms,
            t.period_ms,
            MAX_STATUS_PERIOD_MS,
            "ms (at least period_ms)",
        )?;
        range(
            "timing",
            "stats_log_period_s",
            t.stats_log_period_s,
            MIN_STATS_PERIOD_S,
            MAX_STATS_PERIOD_S,
            "s",
        )?;
        let p = &file.plausibility;
        range(
            "plausibility",
            "max_abs_deflection_m",
            p.max_abs_deflection_m,
            1e-4,
            1.0,
            "m",
        )?;
        range(
            "plausibility",
            "max_deflection_step_m",
            p.max_deflection_step_m,
            1e-6,
            1.0,
            "m",
        )?;
        // The rate filter, when it is used, must lie below the Nyquist
        // frequency of the loop; unused, it only has to be a number.
        if p.derive_rate {
            let nyquist_hz = 500.0 / t.period_ms;
            range(
                "plausibility",
                "rate_filter_cutoff_hz",
                p.rate_filter_cutoff_hz,
                0.1,
                nyquist_hz,
                "Hz (below the loop's Nyquist frequency, with derive_rate)",
            )?;
        } else {
            range(
                "plausibility",
                "rate_filter_cutoff_hz",
                p.rate_filter_cutoff_hz,
                0.1,
                1e5,
                "Hz",
            )?;
        }
        range(
            "",
            "passive_current_a",
            file.passive_current_a,
            0.0,
            MAX_CURRENT_A,
            "A",
        )?;
        validate_log_level(&file.log_level).map_err(|reason| at("", "log_level", reason))?;
        validate_interface_name(&file.interface).map_err(|reason| at("", "interface", reason))?;
        range(
            "limits",
            "setpoint_resolution_a",
            l.setpoint_resolution_a,
            1e-6,
            MAX_SETPOINT_RESOLUTION_A,
            "A",
        )?;

        let vehicle = Vehicle::load(&resolve(&file.vehicle))?;
        if l.max_current_a > vehicle.damper.max_current_a {
            return Err(at(
                "limits",
                "max_current_a",
                format!(
                    "exceeds the damper's max_current_a ({} A) in the vehicle file",
                    vehicle.damper.max_current_a
                ),
            ));
        }
        let td_s = t.period_ms / 1000.0;
        let inline = |k: [f64; 2]| GainFile {
            k,
            td_s,
            source: "inline".into(),
            certificate: None,
            design: None,
        };
        let every_corner_has_its_own = !file.corner.is_empty()
            && file
                .corner
                .iter()
                .all(|c| c.gain.is_some() || c.inline_gain.is_some());
        let top_gain: Option<(GainSet, &'static str, Option<PathBuf>)> =
            match (&file.gain, &file.inline_gain) {
                (Some(g), None) => {
                    let resolved = resolve(g);
                    Some((GainSet::load(&resolved)?, "gain", Some(resolved)))
                }
                (None, Some(k)) if k.iter().all(|v| v.is_finite() && v.abs() < 1e9) => {
                    Some((GainSet::Shared(inline(*k)), "inline_gain", None))
                }
                (None, Some(_)) => {
                    return Err(at("", "inline_gain", "gain entries must be finite".into()))
                }
                (None, None) if every_corner_has_its_own => None,
                _ => {
                    return Err(at(
                        "",
                        "gain",
                        "give exactly one of `gain` (a gain file) or `inline_gain`".into(),
                    ))
                }
            };
        // The gains are checked against the plant they will run on,
        // whatever their files claim: an unstable linear loop stops start-up.
        let mut warnings = Vec::new();
        let mut top_radius = [0.0; 2];
        if let Some((set, key, gain_file)) = &top_gain {
            top_radius = check_gain_set(set, &vehicle, td_s, gain_file.as_deref(), None)
                .map_err(|e| at("", key, e))
                .map(|(radius, w)| {
                    warnings.extend(w);
                    radius
                })?;
        }
        let mut damper_params = vehicle.damper;
        damper_params.min_current_a = l.min_current_a;
        damper_params.max_current_a = l.max_current_a;
        let semi_active = match file.controller.as_str() {
            "semi_active" => true,
            "passive" => {
                if file.passive_current_a < l.min_current_a
                    || file.passive_current_a > l.max_current_a
                {
                    return Err(at(
                        "",
                        "passive_current_a",
                        "must lie within the limits".into(),
                    ));
                }
                false
            }
            other => {
                return Err(at(
                    "",
                    "controller",
                    format!("`{other}`: expected \"semi_active\" or \"passive\""),
                ))
            }
        };
        let controller_for = |gain: &GainFile| {
            if semi_active {
                Controller::SemiActive {
                    gain: gain.gain(),
                    damper: MrDamper::new(damper_params),
                }
            } else {
                Controller::Passive {
                    current_a: file.passive_current_a,
                }
            }
        };
        let mut corner_gains: Vec<CornerGain> = Vec::with_capacity(file.corner.len());

        let db = Database::load(&resolve(&file.dbc))?;
        if file.corner.is_empty() || file.corner.len() > MAX_CORNERS {
            return Err(at(
                "",
                "corner",
                format!(
                    "need 1 to {MAX_CORNERS} [[corner]] entries, got {}",
                    file.corner.len()
                ),
            ));
        }
        let mut corners = Vec::with_capacity(file.corner.len());
        // 0-based line of each `[[corner]]` header: an entry's keys are
        // searched for from its own header, as several entries may name the
        // same message (or, by mistake, the same corner).
        let corner_headers: Vec<usize> = text
            .lines()
            .enumerate()
            .filter(|(_, l)| l.trim() == "[[corner]]")
            .map(|(i, _)| i)
            .collect();
        // (message, signal, role, corner) of every command signal a corner owns.
        let mut owned_command_signals: Vec<(String, String, &str, &str)> = Vec::new();
        for (entry_index, entry) in file.corner.iter().enumerate() {
            let corner_err = |key: &str, reason: String| {
                let needle = format!(
                    "{key} = \"{}\"",
                    match key {
                        "name" => &entry.name,
                        "lvdt_message" => &entry.lvdt_message,
                        _ => &entry.command_message,
                    }
                );
                let from = corner_headers.get(entry_index).copied().unwrap_or(0);
                let line = text
                    .lines()
                    .enumerate()
                    .skip(from)
                    .find(|(_, l)| l.trim() == needle)
                    .or_else(|| text.lines().enumerate().find(|(_, l)| l.trim() == needle))
                    .map(|(i, _)| i + 1);
                FileError::new(path, line, Some(&format!("corner.{key}")), reason)
            };
            let Some(position) = CORNER_NAMES.iter().position(|n| *n == entry.name) else {
                return Err(corner_err(
                    "name",
                    format!("`{}`: expected one of FL, FR, RL, RR", entry.name),
                ));
            };
            if corners
                .iter()
                .any(|c: &CornerConfig| c.position == position)
            {
                return Err(corner_err(
                    "name",
                    format!("corner {} configured twice", entry.name),
                ));
            }
            let name = CORNER_NAMES[position];
            let signal = |given: &Option<String>, message: &str, plain: &str| {
                given
                    .clone()
                    .unwrap_or_else(|| corner_signal_name(&db, message, plain, name))
            };
            let deflection_signal =
                signal(&entry.deflection_signal, &entry.lvdt_message, "Deflection");
            let rate_signal = signal(
                &entry.deflection_rate_signal,
                &entry.lvdt_message,
                "DeflectionRate",
            );
            let setpoint_signal = signal(
                &entry.setpoint_signal,
                &entry.command_message,
                "CurrentSetpoint",
            );
            let mode_signal = signal(&entry.mode_signal, &entry.command_message, "Mode");
            let lvdt = LvdtLayout::from_dbc(
                &db,
                &entry.lvdt_message,
                &deflection_signal,
                (!p.derive_rate).then_some(rate_signal.as_str()),
            )
            // The DBC's kind (a missing message or signal) is kept for callers.
            .map_err(|e| corner_err("lvdt_message", format!("{e}")).with_kind(e.kind))?;
            let command = CommandLayout::from_dbc(
                &db,
                &entry.command_message,
                &setpoint_signal,
                &mode_signal,
            )
            .map_err(|e| corner_err("command_message", format!("{e}")).with_kind(e.kind))?;
            for (key, name) in [
                ("lvdt_message", &entry.lvdt_message),
                ("command_message", &entry.command_message),
            ] {
                if db.message(name).is_some_and(|m| m.extended) {
                    return Err(corner_err(
                        key,
                        format!("{name} has an extended id: the bus contract uses 11-bit ids (its CRC covers an 11-bit id)"),
                    ));
                }
                if db.message(name).is_some_and(|m| m.dlc > 8) && !file.uses_fd() {
                    return Err(corner_err(
                        key,
                        format!("{name} is {} bytes, a CAN FD frame: set [bus] data_bitrate (which opens CAN FD sockets)", db.message(name).map_or(0, |m| m.dlc)),
                    ));
                }
            }
            // Corners may share a message (one counter and CRC for all), but
            // never a signal: checked below, once every corner is resolved.
            for other in &corners {
                let other: &CornerConfig = other;
                if other.lvdt.id == command.id || other.command.id == lvdt.id {
                    return Err(corner_err(
                        "command_message",
                        "one message cannot be both an LVDT message and a command message".into(),
                    ));
                }
            }
            // The rolling counters are 4-bit on both sides (0..15, +1 per frame).
            for (key, name, counter) in [
                ("lvdt_message", &entry.lvdt_message, lvdt.counter),
                ("command_message", &entry.command_message, command.counter),
            ] {
                if counter.length != 4 || counter.signed {
                    return Err(corner_err(
                        key,
                        format!("{name}.Counter must be a 4-bit unsigned signal (the contract's rolling counter), got {} bits", counter.length),
                    ));
                }
            }
            if lvdt.id == command.id {
                return Err(corner_err(
                    "command_message",
                    "the command message is the LVDT message".into(),
                ));
            }
            // Every current the daemon may send must come back from the
            // frame as itself within the setpoint resolution, and the
            // largest never above the limit: a setpoint signal too short,
            // too coarse or offset cannot carry the limits.
            check_setpoint_signal(&command, l).map_err(|reason| {
                corner_err(
                    "command_message",
                    format!("{}.{setpoint_signal}: {reason}", entry.command_message),
                )
            })?;
            for (role, signal) in [("setpoint", &setpoint_signal), ("mode", &mode_signal)] {
                owned_command_signals.push((
                    entry.command_message.clone(),
                    signal.clone(),
                    role,
                    name,
                ));
            }
            // The corner's gain: its own, or the top-level one; a per-axle
            // file gives it its axle's (the axle from its name).
            let axle = crate::model::full_car::Corner::ALL[position].axle();
            let key_line = |key: &str| {
                let from = corner_headers.get(entry_index).copied().unwrap_or(0);
                let to = corner_headers
                    .get(entry_index + 1)
                    .copied()
                    .unwrap_or(usize::MAX);
                text.lines()
                    .enumerate()
                    .skip(from)
                    .take_while(|(i, _)| *i < to)
                    .find(|(_, l)| {
                        l.trim()
                            .strip_prefix(key)
                            .is_some_and(|rest| rest.trim_start().starts_with('='))
                    })
                    .map(|(i, _)| i + 1)
                    .or_else(|| corner_headers.get(entry_index).map(|h| h + 1))
            };
            let gain_err = |key: &str, reason: String| {
                FileError::new(path, key_line(key), Some(&format!("corner.{key}")), reason)
            };
            let own: Option<(GainSet, &'static str, Option<PathBuf>)> =
                match (&entry.gain, &entry.inline_gain) {
                    (Some(_), Some(_)) => {
                        return Err(gain_err(
                            "gain",
                            format!(
                        "corner {name}: give at most one of `gain` (a gain file) or `inline_gain`"
                    ),
                        ))
                    }
                    (Some(g), None) => {
                        let resolved = resolve(g);
                        Some((GainSet::load(&resolved)?, "corner.gain", Some(resolved)))
                    }
                    (None, Some(k)) => {
                        let raw_len = raw_corner_inline_len(&text, entry_index);
                        if raw_len.is_some_and(|n| n != 2) {
                            return Err(gain_err(
                                "inline_gain",
                                "must have exactly two entries [K1 (N/m), K2 (N·s/m)]".into(),
                            ));
                        }
                        if !k.iter().all(|v| v.is_finite() && v.abs() < 1e9) {
                            return Err(gain_err(
                                "inline_gain",
                                "gain entries must be finite numbers below 1e9 in magnitude".into(),
                            ));
                        }
                        Some((GainSet::Shared(inline(*k)), "corner.inline_gain", None))
                    }
                    (None, None) => None,
                };
            let (set, key, gain_file, radius) = match own {
                Some((set, key, gain_file)) => {
                    let short = key.trim_start_matches("corner.");
                    let (radius, w) =
                        check_gain_set(&set, &vehicle, td_s, gain_file.as_deref(), Some(name))
                            .map_err(|e| gain_err(short, e))?;
                    warnings.extend(w);
                    (set, key, gain_file, radius)
                }
                None => {
                    let (set, key, gain_file) = top_gain
                        .clone()
                        .expect("a corner without its own gain has the top-level one");
                    (set, key, gain_file, top_radius)
                }
            };
            let table = matches!(set, GainSet::PerAxle(_)).then_some(axle);
            let gain = set.for_axle(axle).clone();
            let controller = controller_for(&gain);
            corner_gains.push(CornerGain {
                corner: name,
                axle,
                key,
                file: gain_file,
                table,
                spectral_radius: radius[axle as usize],
                gain,
            });
            corners.push(CornerConfig {
                name,
                position,
                lvdt,
                command,
                controller,
            });
        }
        // Within a message every corner's signals are its own and none is
        // the counter or the CRC (the DBC already refuses overlapping
        // signals, so the same signal named twice is what is left).
        let mut used: Vec<(u32, crate::core::codec::SignalCodec, String)> = Vec::new();
        for (c, entry) in corners.iter().zip(&file.corner) {
            let roles = [
                (
                    c.lvdt.id,
                    Some(c.lvdt.deflection),
                    &entry.lvdt_message,
                    "lvdt_message",
                ),
                (
                    c.lvdt.id,
                    c.lvdt.deflection_rate,
                    &entry.lvdt_message,
                    "lvdt_message",
                ),
                (
                    c.command.id,
                    Some(c.command.current_setpoint),
                    &entry.command_message,
                    "command_message",
                ),
                (
                    c.command.id,
                    Some(c.command.mode),
                    &entry.command_message,
                    "command_message",
                ),
            ];
            for (id, codec, message, key) in roles {
                let Some(codec) = codec else { continue };
                let clash = used
                    .iter()
                    .find(|(i, u, _)| *i == id && *u == codec)
                    .map(|(_, _, who)| who.clone());
                let reserved =
                    [c.lvdt.counter, c.lvdt.crc, c.command.counter, c.command.crc].contains(&codec);
                if clash.is_some() || reserved {
                    let line = text
                        .lines()
                        .position(|l| l.trim() == format!("name = \"{}\"", entry.name))
                        .map(|i| i + 1);
                    return Err(FileError::new(
                        path,
                        line,
                        Some(&format!("corner.{key}")),
                        format!(
                            "corner {} uses a signal of {message} that {}: each corner of a shared message needs its own signals (deflection_signal, deflection_rate_signal, setpoint_signal, mode_signal)",
                            c.name,
                            clash.map_or("is the message's Counter or CRC".to_string(), |who| format!("corner {who} uses too"))
                        ),
                    ));
                }
                used.push((id, codec, c.name.to_string()));
            }
            // Every mode value must come back from the frame as itself.
            for mode in [Mode::Passive, Mode::SemiActive, Mode::FailSafe] {
                let mut data = [0u8; crate::core::contract::MAX_PAYLOAD];
                c.command.mode.write_raw(mode as u64, &mut data);
                if c.command.mode.raw(&data) != mode as u64 || c.command.mode.signed {
                    return Err(at(
                        "",
                        "corner",
                        format!("{}: the mode signal of corner {} cannot carry {:?} ({}): it needs 2 unsigned bits or more", entry.command_message, c.name, mode, mode as u8),
                    ));
                }
            }
        }
        // Every signal of a command message the daemon sends is written by
        // a corner it controls: a slot left to the zeroed payload would be a
        // valid 0 A `passive` setpoint for a damper nobody controls, and its
        // driver would never fall back to its own safe current.
        check_command_slots_owned(&db, &owned_command_signals).map_err(|(message, reason)| {
            let line = text
                .lines()
                .position(|l| {
                    let l = l.trim();
                    l.starts_with("command_message") && l.contains(&format!("\"{message}\""))
                })
                .map(|i| i + 1);
            FileError::new(path, line, Some("corner.command_message"), reason)
        })?;
        let status = match &file.status_message {
            Some(name) => {
                if db.message(name).is_some_and(|m| m.extended) {
                    return Err(at(
                        "",
                        "status_message",
                        format!("{name} has an extended id: the daemon sends 11-bit ids only"),
                    ));
                }
                let status = StatusLayout::from_dbc(&db, name)
                    .map_err(|e| at("", "status_message", e.to_string()))?;
                if corners
                    .iter()
                    .any(|c| c.lvdt.id == status.id || c.command.id == status.id)
                {
                    return Err(at(
                        "",
                        "status_message",
                        format!("{name} shares its id with a corner's message"),
                    ));
                }
                Some(status)
            }
            None => None,
        };
        let duration = |section: &str, key: &str, seconds: f64| {
            Duration::try_from_secs_f64(seconds).map_err(|e| at(section, key, e.to_string()))
        };
        let period = duration("timing", "period_ms", t.period_ms / 1000.0)?;
        let status_period = duration("timing", "status_period_ms", t.status_period_ms / 1000.0)?;
        let stats_log_period = duration("timing", "stats_log_period_s", t.stats_log_period_s)?;
        range(
            "timing",
            "command_holdoff_periods",
            t.command_holdoff_periods,
            0.0,
            1.0,
            "periods (a longer wait would let the next period's data overtake the frame)",
        )?;
        let command_holdoff = duration(
            "timing",
            "command_holdoff_periods",
            t.period_ms * t.command_holdoff_periods / 1000.0,
        )?;
        let lvdt_timeout = period
            .checked_mul(t.lvdt_timeout_periods)
            .ok_or_else(|| at("timing", "lvdt_timeout_periods", "timeout too long".into()))?;
        // The same warning (a shared gain made for another Td, say) once.
        let mut seen = Vec::new();
        warnings.retain(|w: &String| {
            let first = !seen.contains(w);
            seen.push(w.clone());
            first
        });
        let settings = EcuSettings {
            corners,
            status,
            min_current_a: l.min_current_a,
            max_current_a: l.max_current_a,
            fail_safe_current_a: l.fail_safe_current_a,
            period,
            lvdt_timeout,
            recovery_frames: t.recovery_frames,
            status_period,
            command_holdoff,
            max_abs_deflection_m: p.max_abs_deflection_m,
            max_deflection_step_m: p.max_deflection_step_m,
            rate_filter_cutoff_hz: p.rate_filter_cutoff_hz,
        };
        let bus = match &file.bus {
            None => None,
            Some(table) => {
                range(
                    "bus",
                    "bitrate",
                    table.bitrate,
                    10_000.0,
                    1_000_000.0,
                    "bit/s (the nominal rate: 10 k to 1 M)",
                )?;
                range(
                    "bus",
                    "max_load",
                    table.max_load,
                    0.01,
                    MAX_MAX_LOAD,
                    "(a fraction of the bus; above 1 only to study an overloaded bus)",
                )?;
                if table.max_load > 1.0 {
                    warnings.push(format!(
                        "[bus] max_load = {} lets a schedule start that needs more than the whole bus: frames will queue, setpoints come late, LVDT periods are missed (for studying overload on an emulated bus, never for a vehicle)",
                        table.max_load
                    ));
                }
                if let Some(d) = table.data_bitrate {
                    range(
                        "bus",
                        "data_bitrate",
                        d,
                        table.bitrate,
                        8_000_000.0,
                        "bit/s (CAN FD data phase: from bitrate to 8 M)",
                    )?;
                }
                Some(bus_report(table, &settings, &db))
            }
        };
        Ok(LoadedConfig {
            database: db,
            path: path.to_path_buf(),
            stats_log_period,
            bus,
            file,
            settings,
            vehicle,
            gain: top_gain.map(|(set, _, _)| set),
            corner_gains,
            warnings,
        })
    }
}

/// Checks every gain of `set` against the plant it runs on at `td_s`: a
/// shared gain against `vehicle` (its quarter car), each gain of a per-axle
/// set against that axle's corner of the full car
/// ([`Vehicle::axle_corner`]). Returns the spectral radius per axle (front,
/// rear) and the warnings, each saying whose gain it is unless it is the
/// top-level shared one; or the first error.
fn check_gain_set(
    set: &GainSet,
    vehicle: &Vehicle,
    td_s: f64,
    file: Option<&Path>,
    corner: Option<&str>,
) -> Result<([f64; 2], Vec<String>), String> {
    let whose = |axle: Option<Axle>| {
        let mut text = String::new();
        if let Some(c) = corner {
            text.push_str(&format!("corner {c}'s gain"));
        }
        if let Some(a) = axle {
            if !text.is_empty() {
                text.push_str(", ");
            }
            text.push_str(&format!("the [{}] gain", a.name()));
        }
        if let (Some(f), false) = (file, text.is_empty()) {
            text.push_str(&format!(" of {}", f.display()));
        }
        text
    };
    let mut radius = [0.0; 2];
    let mut warnings = Vec::new();
    for axle in Axle::BOTH {
        if matches!(set, GainSet::Shared(_)) && axle == Axle::Rear {
            radius[1] = radius[0];
            break;
        }
        let (gain, plant, label) = match set {
            GainSet::Shared(gain) => (gain, *vehicle, whose(None)),
            GainSet::PerAxle(gains) => (
                gains.for_axle(axle),
                vehicle.axle_corner(axle),
                whose(Some(axle)),
            ),
        };
        let mut check = gain.check_against(&plant, td_s);
        // A table designed for the other axle (a file with its tables
        // swapped) is refused: its certificate is for another plant.
        if let (GainSet::PerAxle(_), Some(designed)) =
            (set, gain.design.as_ref().and_then(|d| d.axle))
        {
            if designed != axle {
                check.errors.insert(
                    0,
                    format!(
                        "was designed for the {} axle's corner, not the {} axle's",
                        designed.name(),
                        axle.name()
                    ),
                );
            }
        }
        let say = |text: &str| {
            if label.is_empty() {
                text.to_string()
            } else {
                format!("{label}: {text}")
            }
        };
        if let Some(e) = check.errors.first() {
            let on = match set {
                GainSet::Shared(_) => String::new(),
                GainSet::PerAxle(_) => format!(
                    " (checked on the {} axle's corner of the full car)",
                    axle.name()
                ),
            };
            return Err(format!("{}{on}", say(e)));
        }
        warnings.extend(check.warnings.iter().map(|w| say(w)));
        radius[axle as usize] = check.spectral_radius;
    }
    Ok((radius, warnings))
}

/// The length of `inline_gain` in the `index`-th `[[corner]]` as written
/// (an array longer than two must not be cut to two silently).
fn raw_corner_inline_len(text: &str, index: usize) -> Option<usize> {
    let raw: toml::Table = toml::from_str(text).ok()?;
    raw.get("corner")?
        .as_array()?
        .get(index)?
        .get("inline_gain")?
        .as_array()
        .map(Vec::len)
}

/// The worst-case budget of the schedule `settings` puts on the bus: each
/// corner's LVDT frame and setpoint per period, `ECU_STATUS` per status period.
/// The setpoint signal of `command` carries `limits`: the minimum, the
/// maximum and the fail-safe current encode within the setpoint resolution,
/// and the maximum never above itself (rounding to the signal's steps is
/// monotonic, so no current within the limits encodes above the maximum).
pub fn check_setpoint_signal(command: &CommandLayout, limits: &Limits) -> Result<(), String> {
    let tolerance = limits.setpoint_resolution_a;
    // Every current between the limits is rounded to the signal's step:
    // half a step at most from what the controller meant.
    let step = command.current_setpoint.resolution();
    if step / 2.0 > tolerance + 1e-12 {
        let amperes = |x: f64| {
            if (1e-6..1e3).contains(&x) {
                format!("{x}")
            } else {
                format!("{x:e}")
            }
        };
        return Err(format!(
            "its step of {} A puts a current up to {} A from what the controller commands, more than {tolerance} A (setpoint_resolution_a)",
            amperes(step),
            amperes(step / 2.0)
        ));
    }
    let encoded = |current: f64| {
        let (data, fits) = command.encode(current, crate::core::contract::Mode::FailSafe, 0);
        (fits, command.decode(data.payload()).ok().map(|s| s.current_a))
    };
    for (what, current) in [
        ("min_current_a", limits.min_current_a),
        ("max_current_a", limits.max_current_a),
        ("fail_safe_current_a", limits.fail_safe_current_a),
    ] {
        let (fits, back) = encoded(current);
        match back {
            Some(b) if fits && (b - current).abs() <= tolerance + 1e-12 => {}
            _ => {
                return Err(format!(
                    "cannot carry {what} = {current} A within {tolerance} A (setpoint_resolution_a): it encodes as {} (the signal's step is {} A)",
                    back.map_or("nothing".to_string(), |b| format!("{b} A")),
                    command.current_setpoint.resolution()
                ))
            }
        }
    }
    let (_, top) = encoded(limits.max_current_a);
    if top.is_some_and(|t| t > limits.max_current_a + 1e-12) {
        return Err(format!(
            "max_current_a = {} A encodes as {} A, above the limit",
            limits.max_current_a,
            top.unwrap_or_default()
        ));
    }
    Ok(())
}

/// Every signal of each command message in `owned` (message, signal, role,
/// corner) is owned by a corner, or is the message's counter or CRC.
/// Refused: the message and the signals nobody writes.
fn check_command_slots_owned(
    db: &Database,
    owned: &[(String, String, &str, &str)],
) -> Result<(), (String, String)> {
    let mut messages: Vec<&str> = owned.iter().map(|o| o.0.as_str()).collect();
    messages.dedup();
    messages.sort();
    messages.dedup();
    for message in messages {
        let Some(def) = db.message(message) else {
            continue;
        };
        let unowned: Vec<&str> = def
            .signals
            .iter()
            .map(|s| s.name.as_str())
            .filter(|name| *name != "Counter" && *name != "CRC")
            .filter(|name| !owned.iter().any(|o| o.0 == message && o.1 == *name))
            .collect();
        if !unowned.is_empty() {
            let corners: Vec<&str> = owned
                .iter()
                .filter(|o| o.0 == message && o.2 == "setpoint")
                .map(|o| o.3)
                .collect();
            return Err((
                message.to_string(),
                format!(
                    "{message} carries {} that no configured corner writes (corners {}): every slot of a command message the daemon sends must belong to a corner it controls, or a damper driver would take the zeroed payload as a valid 0 A passive setpoint; configure those corners or use a DBC whose command message carries only the configured ones",
                    unowned.join(", "),
                    corners.join(", ")
                ),
            ));
        }
    }
    Ok(())
}

fn bus_report(table: &BusTable, settings: &EcuSettings, db: &Database) -> BusReport {
    use crate::core::bus::{
        bus_budget, required_bitrates, schedule_at_period, shortest_control_period_s, BusBitrates,
        FrameSpec, MessageRate, ScheduledMessage,
    };
    let name_of = |id: u32| db.message_name(id);
    let mut names: Vec<(String, u32, u8, MessageRate)> = Vec::new();
    let mut add = |id: u32, dlc: u8, rate: MessageRate| {
        if !names.iter().any(|(_, i, _, _)| *i == id) {
            names.push((name_of(id), id, dlc, rate));
        }
    };
    for c in &settings.corners {
        add(
            c.lvdt.id,
            c.lvdt.dlc,
            MessageRate::PerControlPeriod { frames: 1 },
        );
    }
    for c in &settings.corners {
        add(
            c.command.id,
            c.command.dlc,
            MessageRate::PerControlPeriod { frames: 1 },
        );
    }
    if let Some(status) = &settings.status {
        add(
            status.id,
            status.dlc,
            MessageRate::FixedPeriod {
                period_s: settings.status_period.as_secs_f64(),
            },
        );
    }
    let schedule: Vec<ScheduledMessage> = names
        .iter()
        .map(|(name, id, dlc, rate)| ScheduledMessage {
            name,
            frame: FrameSpec::for_payload(*id, *dlc),
            rate: *rate,
        })
        .collect();
    let rates = BusBitrates::new(table.bitrate, table.data_bitrate);
    let period_s = settings.period.as_secs_f64();
    let periodic = schedule_at_period(&schedule, period_s);
    let (messages, load) = match bus_budget(&periodic, rates) {
        Ok(b) => (
            b.messages
                .iter()
                .map(|m| MessageBudget {
                    name: m.name.to_string(),
                    frames_per_s: m.frames_per_s,
                    bits: m.worst_case_bits,
                    tx_time_us: if m.frames_per_s > 0.0 {
                        m.load_fraction / m.frames_per_s * 1e6
                    } else {
                        0.0
                    },
                    load: m.load_fraction,
                })
                .collect(),
            b.total_load_fraction,
        ),
        Err(_) => (Vec::new(), f64::INFINITY),
    };
    let ratio = table.data_bitrate.map_or(1.0, |d| d / table.bitrate);
    let needed = required_bitrates(&schedule, period_s, table.max_load, ratio).ok();
    BusReport {
        bitrate: table.bitrate,
        data_bitrate: table.data_bitrate,
        load,
        max_load: table.max_load,
        messages,
        shortest_period_ms: shortest_control_period_s(&schedule, rates, table.max_load)
            .ok()
            .map(|s| s * 1000.0),
        bitrate_needed: needed.map(|r| r.nominal_bitrate_bps),
        data_bitrate_needed: needed
            .filter(|_| table.data_bitrate.is_some())
            .map(|r| r.data_bitrate_bps),
    }
}

/// The shipped configurations for the unit tests of every room (core,
/// files, sim, shell): the one place that finds `config/NAME`, edits it and
/// makes the paths it names absolute so it can be written anywhere.
#[cfg(test)]
pub(crate) mod test_support {
    use super::LoadedConfig;
    use std::path::{Path, PathBuf};

    /// `config/NAME` in the repository.
    pub(crate) fn shipped_path(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config")
            .join(name)
    }

    /// `config/NAME` loaded where it is.
    pub(crate) fn load_shipped(name: &str) -> LoadedConfig {
        LoadedConfig::load(&shipped_path(name)).unwrap()
    }

    /// The text of `config/NAME` with `edit` applied (to the text as
    /// shipped), then the DBC, vehicle and gain it names made absolute.
    pub(crate) fn shipped_text(name: &str, edit: impl FnOnce(String) -> String) -> String {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(shipped_path(name)).unwrap();
        edit(text)
            .replace(
                "dbc = \"../dbc/",
                &format!("dbc = \"{}/dbc/", root.display()),
            )
            .replace(
                "vehicle = \"vehicle.toml\"",
                &format!("vehicle = \"{}/config/vehicle.toml\"", root.display()),
            )
            .replace(
                "gain = \"gain.toml\"",
                &format!("gain = \"{}/config/gain.toml\"", root.display()),
            )
    }

    /// [`shipped_text`] written to `NAME` in a temporary directory.
    pub(crate) fn write_shipped(
        name: &str,
        edit: impl FnOnce(String) -> String,
    ) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(name);
        std::fs::write(&path, shipped_text(name, edit)).unwrap();
        (dir, path)
    }

    /// `text` (a config) with only its first `corners` `[[corner]]` tables.
    pub(crate) fn keep_corners(text: &str, corners: usize) -> String {
        let parts: Vec<&str> = text.split("[[corner]]").collect();
        let mut out = parts[0].to_string();
        for p in parts.iter().skip(1).take(corners) {
            out.push_str("[[corner]]");
            out.push_str(p);
        }
        out
    }
}

#[cfg(test)]
pub(crate) mod bus_budget {
    use super::*;

    /// The shipped config with a `[bus]` table, `corners` corners and `period_ms`.
    fn with_bus(
        bitrate: u32,
        max_load: f64,
        corners: usize,
        period_ms: f64,
    ) -> (tempfile::TempDir, PathBuf) {
        test_support::write_shipped("damper-ecu-per-corner.toml", |text| {
            let text = text
                .replace(
                    "[limits]",
                    &format!("[bus]\nbitrate = {bitrate}\nmax_load = {max_load}\n\n[limits]"),
                )
                .replace("period_ms = 1.0", &format!("period_ms = {period_ms}"));
            test_support::keep_corners(&text, corners)
        })
    }

    #[test]
    fn four_corners_at_1_ms_do_not_fit_classic_can_and_the_refusal_says_what_would() {
        // 8 frames of 135 bits (kernel length.h, worst-case stuffing) per ms
        // plus ECU_STATUS at 10 Hz: 1 081 350 bit/s.
        for (bitrate, load) in [(500_000, 2.1627), (1_000_000, 1.08135)] {
            let (_dir, path) = with_bus(bitrate, 0.5, 4, 1.0);
            let report = LoadedConfig::load_without_bus_check(&path)
                .unwrap()
                .bus
                .unwrap();
            assert!(
                (report.load - load).abs() < 1e-9,
                "{} vs {load}",
                report.load
            );
            assert_eq!(report.messages.len(), 9);
            assert!(report.messages.iter().all(|m| m.bits == 135));
            let err = LoadedConfig::load(&path).unwrap_err();
            assert_eq!(err.key.as_deref(), Some("bus.max_load"));
            assert!(err.line.is_some());
            assert!(err.reason.contains("fits with period_ms >="), "{err}");
            // What would fit, fits.
            let period = report.shortest_period_ms.unwrap();
            let (_d, fitting) =
                with_bus(bitrate, 0.5, 4, (period * 1.001 * 1000.0).ceil() / 1000.0);
            assert!(LoadedConfig::load(&fitting).is_ok());
        }
    }

    #[test]
    fn two_corners_at_5_ms_fit_500_kbit() {
        let (_dir, path) = with_bus(500_000, 0.5, 2, 5.0);
        let loaded = LoadedConfig::load(&path).unwrap();
        let report = loaded.bus.unwrap();
        // 4 frames × 135 bits per 5 ms + 1.35 bit/ms of status: 0.2187.
        assert!((report.load - (4.0 * 135.0 / 0.005 + 1350.0) / 500_000.0).abs() < 1e-12);
        assert!(report.fits());
    }

    /// A shipped config (paths relative to config/), with `edit` applied,
    /// in a temporary directory next to copies of what it names.
    pub(crate) fn shipped(
        name: &str,
        edit: impl Fn(String) -> String,
    ) -> (tempfile::TempDir, PathBuf) {
        test_support::write_shipped(name, edit)
    }

    #[test]
    fn the_packed_layout_fits_1_mbit_at_1_ms_and_not_500_kbit() {
        // Three classic 8-byte frames of 135 bits (kernel length.h) per ms,
        // ECU_STATUS at 10 Hz: 406 350 bit/s.
        let loaded = test_support::load_shipped("damper-ecu.toml");
        let report = loaded.bus.as_ref().unwrap();
        assert!((report.load - 0.40635).abs() < 1e-12, "{}", report.load);
        let names: Vec<&str> = report.messages.iter().map(|m| m.name.as_str()).collect();
        assert_eq!(
            names,
            ["LVDT_FRONT", "LVDT_REAR", "DAMPER_CMD", "ECU_STATUS"]
        );
        assert!(report.messages.iter().all(|m| m.bits == 135));
        assert_eq!(loaded.settings.corners.len(), 4);
        assert!(!loaded.uses_fd());
        let (_dir, path) = shipped("damper-ecu.toml", |t| {
            t.replace("bitrate = 1_000_000", "bitrate = 500_000")
        });
        let err = LoadedConfig::load(&path).unwrap_err();
        assert_eq!(err.key.as_deref(), Some("bus.max_load"));
        assert!(err.reason.contains("81.3 %"), "{err}");
    }

    #[test]
    fn the_fd_layout_fits_500_kbit_2_mbit_at_1_ms_and_opens_fd_sockets() {
        let loaded = test_support::load_shipped("damper-ecu-fd.toml");
        assert!(loaded.uses_fd());
        let report = loaded.bus.as_ref().unwrap();
        assert_eq!(report.data_bitrate, Some(2_000_000.0));
        // Each frame's time from the bus model, classic ECU_STATUS at 135
        // bits: the total is their sum at the schedule's rates.
        use crate::core::bus::{BusBitrates, FrameSpec};
        let rates = BusBitrates::fd(500_000.0, 2_000_000.0);
        let expected = 1000.0 * FrameSpec::fd(0x100, 20, true).worst_case_tx_time_s(rates)
            + 1000.0 * FrameSpec::fd(0x108, 12, true).worst_case_tx_time_s(rates)
            + 10.0 * 135.0 / 500_000.0;
        assert!(
            (report.load - expected).abs() < 1e-12,
            "{} vs {expected}",
            report.load
        );
        assert!(report.fits() && report.load < 0.35, "{}", report.load);
        // The same layout without CAN FD cannot be: its frames are over 8 bytes.
        let (_dir, path) = shipped("damper-ecu-fd.toml", |t| {
            t.replace("data_bitrate = 2_000_000\n", "")
        });
        let err = LoadedConfig::load(&path).unwrap_err();
        assert!(err.reason.contains("CAN FD"), "{err}");
    }

    #[test]
    fn the_per_corner_layout_is_refused_at_1_ms_with_four_corners_at_500_kbit_and_1_mbit() {
        for bitrate in ["500_000", "1_000_000"] {
            let (_dir, path) = shipped("damper-ecu-per-corner.toml", |t| {
                t.replace(
                    "[limits]",
                    &format!("[bus]\nbitrate = {bitrate}\n\n[limits]"),
                )
            });
            let err = LoadedConfig::load(&path).unwrap_err();
            assert_eq!(err.key.as_deref(), Some("bus.max_load"), "{err}");
        }
    }

    #[test]
    fn corners_may_share_a_message_but_never_a_signal() {
        let (_dir, path) = shipped("damper-ecu.toml", |t| {
            t.replace(
                "name = \"FR\"\nlvdt_message = \"LVDT_FRONT\"",
                "name = \"FR\"\nlvdt_message = \"LVDT_FRONT\"\ndeflection_signal = \"Deflection_FL\"",
            )
        });
        let err = LoadedConfig::load(&path).unwrap_err();
        assert_eq!(err.key.as_deref(), Some("corner.lvdt_message"), "{err}");
        assert!(
            err.reason.contains("LVDT_FRONT") && err.reason.contains("corner FL"),
            "{err}"
        );
        let (_dir, path) = shipped("damper-ecu.toml", |t| {
            t.replace(
                "name = \"RR\"\nlvdt_message = \"LVDT_REAR\"\ncommand_message = \"DAMPER_CMD\"",
                "name = \"RR\"\nlvdt_message = \"LVDT_REAR\"\ncommand_message = \"DAMPER_CMD\"\nmode_signal = \"Mode_RL\"",
            )
        });
        let err = LoadedConfig::load(&path).unwrap_err();
        assert_eq!(err.key.as_deref(), Some("corner.command_message"), "{err}");
        // A role signal on another corner's setpoint, or on the counter.
        for wrong in ["CurrentSetpoint_FL", "Counter"] {
            let (_dir, path) = shipped("damper-ecu.toml", |t| {
                t.replace(
                    "name = \"RR\"\nlvdt_message = \"LVDT_REAR\"\ncommand_message = \"DAMPER_CMD\"",
                    &format!("name = \"RR\"\nlvdt_message = \"LVDT_REAR\"\ncommand_message = \"DAMPER_CMD\"\nmode_signal = \"{wrong}\""),
                )
            });
            let err = LoadedConfig::load(&path).unwrap_err();
            assert_eq!(
                err.key.as_deref(),
                Some("corner.command_message"),
                "{wrong}: {err}"
            );
        }
    }

    #[test]
    fn a_command_message_with_slots_no_corner_owns_is_refused() {
        // The packed layout with the front axle only: DAMPER_CMD would carry
        // RL and RR at a zeroed 0 A "passive" with a valid CRC.
        let (_dir, path) = shipped("damper-ecu.toml", |t| {
            let cut = t.find("[[corner]]\nname = \"RL\"").unwrap();
            t[..cut].to_string()
        });
        let err = LoadedConfig::load(&path).unwrap_err();
        let text = err.to_string();
        assert_eq!(err.key.as_deref(), Some("corner.command_message"), "{text}");
        for signal in [
            "DAMPER_CMD",
            "CurrentSetpoint_RL",
            "Mode_RL",
            "CurrentSetpoint_RR",
            "Mode_RR",
        ] {
            assert!(text.contains(signal), "{signal} named: {text}");
        }
        assert!(err.line.is_some(), "{text}");
    }

    /// Every shipped configuration's setpoint signals carry every current
    /// within the limits to within half their step and never above the
    /// maximum, and the limits and fail-safe current within 1 mA.
    #[test]
    fn every_shipped_setpoint_signal_carries_the_limits() {
        for name in [
            "damper-ecu.toml",
            "damper-ecu-per-corner.toml",
            "damper-ecu-fd.toml",
        ] {
            let (_dir, path) = shipped(name, |t| t);
            let config = LoadedConfig::load(&path).unwrap();
            let s = &config.settings;
            for corner in &s.corners {
                let command = corner.command;
                let step = command.current_setpoint.resolution();
                let mut current = s.min_current_a;
                while current <= s.max_current_a {
                    let (frame, fits) = command.encode(current, Mode::SemiActive, 0);
                    let back = command.decode(frame.payload()).unwrap().current_a;
                    assert!(fits, "{name} {}: {current} A", corner.name);
                    assert!(
                        back <= s.max_current_a + 1e-12,
                        "{name} {}: {current} A encodes as {back}",
                        corner.name
                    );
                    assert!(
                        (back - current).abs() <= step / 2.0 + 1e-9,
                        "{name} {}: {current} A as {back}",
                        corner.name
                    );
                    current += 1e-4;
                }
                for limit in [s.min_current_a, s.max_current_a, s.fail_safe_current_a] {
                    let (frame, _) = command.encode(limit, Mode::FailSafe, 0);
                    let back = command.decode(frame.payload()).unwrap().current_a;
                    assert!(
                        (back - limit).abs() <= 0.001,
                        "{name} {}: {limit} A as {back}",
                        corner.name
                    );
                }
            }
        }
    }

    #[test]
    fn a_setpoint_signal_too_coarse_for_the_limits_is_refused() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let dbc = std::fs::read_to_string(root.join("dbc/damper-packed.dbc")).unwrap();
        // 0.004 carries 0, 0.5 and 1.8 A exactly, but rounds every current
        // between them by up to 2 mA.
        for factor in ["1", "4", "1E308", "0.007", "0.004"] {
            let dir = tempfile::tempdir().unwrap();
            let coarse = dbc.replace(
                "SG_ CurrentSetpoint_FL : 0|11@1+ (0.001,0)",
                &format!("SG_ CurrentSetpoint_FL : 0|11@1+ ({factor},0)"),
            );
            assert_ne!(coarse, dbc);
            std::fs::write(dir.path().join("coarse.dbc"), coarse).unwrap();
            let (_cfg_dir, path) = shipped("damper-ecu.toml", |t| {
                t.replace(
                    "dbc = \"../dbc/damper-packed.dbc\"",
                    &format!("dbc = \"{}\"", dir.path().join("coarse.dbc").display()),
                )
            });
            let err = LoadedConfig::load(&path).unwrap_err();
            let text = err.to_string();
            assert_eq!(
                err.key.as_deref(),
                Some("corner.command_message"),
                "factor {factor}: {text}"
            );
            assert!(
                text.contains("CurrentSetpoint_FL"),
                "factor {factor}: {text}"
            );
        }
    }

    #[test]
    fn a_coarser_setpoint_resolution_can_be_accepted_by_name() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let dbc = std::fs::read_to_string(root.join("dbc/damper-packed.dbc")).unwrap();
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("coarse.dbc"),
            dbc.replace("(0.001,0) [0|2.047] \"A\"", "(0.007,0) [0|14.329] \"A\""),
        )
        .unwrap();
        // 7 mA steps round a current by up to 3.5 mA and put the 0.5 A
        // fail-safe current at 0.497 A: refused at the default 1 mA,
        // accepted when the config says 5 mA will do.
        let config = |resolution: &str| {
            shipped("damper-ecu.toml", |t| {
                t.replace(
                    "dbc = \"../dbc/damper-packed.dbc\"",
                    &format!("dbc = \"{}\"", dir.path().join("coarse.dbc").display()),
                )
                .replace(
                    "fail_safe_current_a = 0.5",
                    &format!("fail_safe_current_a = 0.5\n{resolution}"),
                )
            })
        };
        let (_d1, strict) = config("");
        let err = LoadedConfig::load(&strict).unwrap_err();
        assert!(err.to_string().contains("setpoint_resolution_a"), "{err}");
        let (_d2, relaxed) = config("setpoint_resolution_a = 0.005");
        LoadedConfig::load(&relaxed).unwrap();
    }

    #[test]
    fn interface_names_are_checked_as_the_kernel_does() {
        for bad in [
            "",
            "vcan0\u{0}x",
            "a/b",
            "vc an",
            ".",
            "..",
            "vcan0:1",
            "tab\tname",
            "sixteen_chars_xx",
        ] {
            assert!(validate_interface_name(bad).is_err(), "{bad:?} accepted");
            let (_dir, path) = shipped("damper-ecu.toml", |t| {
                t.replace(
                    "interface = \"vcan0\"",
                    &format!("interface = {}", toml::Value::from(bad)),
                )
            });
            let err = LoadedConfig::load(&path).unwrap_err();
            assert_eq!(err.key.as_deref(), Some("interface"), "{bad:?}: {err}");
        }
        for good in ["vcan0", "can1", "can-fd_2", "fifteen_chars_x"] {
            assert_eq!(validate_interface_name(good), Ok(()), "{good:?}");
        }
    }

    #[test]
    fn the_holdoff_is_at_most_one_period() {
        let (_dir, path) = shipped("damper-ecu.toml", |t| {
            t.replace(
                "command_holdoff_periods = 0.5",
                "command_holdoff_periods = 1.5",
            )
        });
        let err = LoadedConfig::load(&path).unwrap_err();
        assert_eq!(
            err.key.as_deref(),
            Some("timing.command_holdoff_periods"),
            "{err}"
        );
    }

    /// A per-axle gain file in `dir`: `front` and `rear` K at 1 ms.
    pub(crate) fn per_axle_gain(dir: &Path, front: [f64; 2], rear: [f64; 2]) -> PathBuf {
        let path = dir.join("axles.toml");
        std::fs::write(
            &path,
            format!(
                "[front]\nk = [{}, {}]\ntd_s = 0.001\nsource = \"synth\"\n\n[rear]\nk = [{}, {}]\ntd_s = 0.001\nsource = \"synth\"\n",
                front[0], front[1], rear[0], rear[1]
            ),
        )
        .unwrap();
        path
    }

    const FRONT_K: [f64; 2] = [-2303.97, 955.7];
    const REAR_K: [f64; 2] = [-1800.0, 700.0];

    /// The K a corner's controller runs.
    fn k_of(c: &CornerConfig) -> [f64; 2] {
        match c.controller {
            Controller::SemiActive { gain, .. } => gain.as_array(),
            other => panic!("{}: {other:?}", c.name),
        }
    }

    #[test]
    fn every_shipped_config_runs_the_shared_paper_gain_at_every_corner() {
        for name in [
            "damper-ecu.toml",
            "damper-ecu-per-corner.toml",
            "damper-ecu-fd.toml",
        ] {
            let (_dir, path) = shipped(name, |t| t);
            let config = LoadedConfig::load(&path).unwrap();
            let radius = GainFile::paper()
                .check_against(&config.vehicle, 1e-3)
                .spectral_radius;
            assert!(matches!(config.gain, Some(GainSet::Shared(_))), "{name}");
            assert_eq!(config.corner_gains.len(), config.settings.corners.len());
            for (g, c) in config.corner_gains.iter().zip(&config.settings.corners) {
                assert_eq!(g.corner, c.name);
                assert_eq!((g.key, g.table), ("gain", None), "{name}");
                assert_eq!(g.gain.k, GainFile::paper().k);
                assert_eq!(k_of(c), GainFile::paper().k);
                assert_eq!(g.spectral_radius, radius);
                assert_eq!(g.checked_on(), "vehicle");
            }
        }
    }

    #[test]
    fn a_per_axle_gain_file_gives_each_axle_its_k_checked_on_its_own_corner() {
        let dir = tempfile::tempdir().unwrap();
        let gains = per_axle_gain(dir.path(), FRONT_K, REAR_K);
        for name in ["damper-ecu.toml", "damper-ecu-per-corner.toml"] {
            let (_d, path) = shipped(name, |t| {
                t.replace(
                    "gain = \"gain.toml\"",
                    &format!("gain = \"{}\"", gains.display()),
                )
            });
            let config = LoadedConfig::load(&path).unwrap();
            assert!(matches!(config.gain, Some(GainSet::PerAxle(_))));
            for (g, c) in config.corner_gains.iter().zip(&config.settings.corners) {
                let (axle, k) = if c.position < 2 {
                    (Axle::Front, FRONT_K)
                } else {
                    (Axle::Rear, REAR_K)
                };
                assert_eq!((g.axle, g.table), (axle, Some(axle)), "{}", c.name);
                assert_eq!(k_of(c), k, "{}", c.name);
                assert_eq!(g.gain.k, k);
                let on_axle = g
                    .gain
                    .check_against(&config.vehicle.axle_corner(axle), 1e-3);
                assert_eq!(g.spectral_radius, on_axle.spectral_radius, "{}", c.name);
                assert!(
                    g.describe().contains(&format!("[{}]", axle.name())),
                    "{}",
                    g.describe()
                );
            }
            // FL and FR are one axle's, RL and RR the other's: two K.
            assert_ne!(
                config.corner_gains[0].spectral_radius,
                config.corner_gains[3].spectral_radius
            );
        }
    }

    #[test]
    fn a_corner_may_name_its_own_gain_and_the_others_keep_the_shared_one() {
        let (_d, path) = shipped("damper-ecu-per-corner.toml", |t| {
            t.replace(
                "name = \"RL\"\nlvdt_message = \"LVDT_RL\"",
                &format!(
                    "name = \"RL\"\nlvdt_message = \"LVDT_RL\"\ninline_gain = [{}, {}]",
                    REAR_K[0], REAR_K[1]
                ),
            )
        });
        let config = LoadedConfig::load(&path).unwrap();
        let ks: Vec<[f64; 2]> = config.settings.corners.iter().map(k_of).collect();
        assert_eq!(ks, [FRONT_K, FRONT_K, REAR_K, FRONT_K]);
        let rl = &config.corner_gains[2];
        assert_eq!(
            (rl.key, rl.gain.source.as_str()),
            ("corner.inline_gain", "inline")
        );
        assert!(rl.origin().contains("the corner's own"), "{}", rl.origin());
        // A corner's own per-axle file: the corner takes its axle's gain.
        let dir = tempfile::tempdir().unwrap();
        let gains = per_axle_gain(dir.path(), REAR_K, FRONT_K);
        let (_d, path) = shipped("damper-ecu-per-corner.toml", |t| {
            t.replace(
                "name = \"FR\"\nlvdt_message = \"LVDT_FR\"",
                &format!(
                    "name = \"FR\"\nlvdt_message = \"LVDT_FR\"\ngain = \"{}\"",
                    gains.display()
                ),
            )
        });
        let config = LoadedConfig::load(&path).unwrap();
        let ks: Vec<[f64; 2]> = config.settings.corners.iter().map(k_of).collect();
        assert_eq!(ks, [FRONT_K, REAR_K, FRONT_K, FRONT_K]);
        assert_eq!(config.corner_gains[1].table, Some(Axle::Front));
        // Every corner with its own gain: no top-level one is needed.
        let (_d, path) = shipped("damper-ecu-per-corner.toml", |t| {
            t.replace("gain = \"gain.toml\"\n", "").replace(
                "lvdt_message = \"LVDT_",
                "inline_gain = [-2303.97, 955.7]\nlvdt_message = \"LVDT_",
            )
        });
        let config = LoadedConfig::load(&path).unwrap();
        assert_eq!(config.gain, None);
        assert!(config
            .corner_gains
            .iter()
            .all(|g| g.key == "corner.inline_gain"));
        // One corner without: the top-level gain is asked for, as always.
        let (_d, path) = shipped("damper-ecu-per-corner.toml", |t| {
            t.replace("gain = \"gain.toml\"\n", "").replace(
                "name = \"RL\"\nlvdt_message",
                "name = \"RL\"\ninline_gain = [-2303.97, 955.7]\nlvdt_message",
            )
        });
        let err = LoadedConfig::load(&path).unwrap_err();
        assert_eq!(err.key.as_deref(), Some("gain"), "{err}");
    }

    /// The 1-based line of the first line of `path` that starts with `start`
    /// after the line holding `after`.
    fn line_after(path: &Path, after: &str, start: &str) -> usize {
        let text = std::fs::read_to_string(path).unwrap();
        let from = text.lines().position(|l| l.contains(after)).unwrap();
        from + 1
            + text
                .lines()
                .skip(from)
                .position(|l| l.starts_with(start))
                .unwrap()
    }

    #[test]
    fn a_bad_corner_gain_is_refused_at_its_own_line() {
        let corner = |extra: &str| {
            shipped("damper-ecu-per-corner.toml", |t| {
                t.replace(
                    "name = \"RR\"\nlvdt_message = \"LVDT_RR\"",
                    &format!("name = \"RR\"\nlvdt_message = \"LVDT_RR\"\n{extra}"),
                )
            })
        };
        for (extra, key, start, reason) in [
            (
                "gain = \"gain.toml\"\ninline_gain = [1.0, 2.0]",
                "corner.gain",
                "gain",
                "at most one",
            ),
            (
                "inline_gain = [-2303.97, -1911.4]",
                "corner.inline_gain",
                "inline_gain",
                "unstable",
            ),
            (
                "inline_gain = [-2303.97, 955.7, 1.0]",
                "corner.inline_gain",
                "inline_gain",
                "exactly two",
            ),
        ] {
            let (_d, path) = corner(extra);
            let err = LoadedConfig::load(&path).unwrap_err();
            assert_eq!(err.key.as_deref(), Some(key), "{extra}: {err}");
            assert_eq!(
                err.line,
                Some(line_after(&path, "name = \"RR\"", start)),
                "{extra}: {err}"
            );
            assert!(err.reason.contains(reason), "{extra}: {err}");
            assert!(err.reason.contains("RR") || reason != "unstable", "{err}");
        }
    }

    #[test]
    fn a_per_axle_gain_unstable_on_its_axle_is_refused_naming_the_axle() {
        let dir = tempfile::tempdir().unwrap();
        let gains = per_axle_gain(dir.path(), FRONT_K, [-2303.97, -1911.4]);
        let (_d, path) = shipped("damper-ecu.toml", |t| {
            t.replace(
                "gain = \"gain.toml\"",
                &format!("gain = \"{}\"", gains.display()),
            )
        });
        let err = LoadedConfig::load(&path).unwrap_err();
        assert_eq!(err.key.as_deref(), Some("gain"), "{err}");
        assert!(err.line.is_some(), "{err}");
        for word in ["[rear]", "unstable", "rear axle's corner"] {
            assert!(err.reason.contains(word), "{word}: {err}");
        }
    }

    #[test]
    fn a_per_axle_file_with_its_tables_swapped_is_refused_naming_both_axles() {
        // The shipped per-axle gain with [front] and [rear] exchanged: each
        // table's design names the axle it was made for.
        let shipped_gains = match crate::files::gain::GainSet::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config/gain-axles.toml"
        )))
        .unwrap()
        {
            crate::files::gain::GainSet::PerAxle(g) => g,
            other => panic!("{other:?}"),
        };
        let swapped = crate::files::gain::GainSet::PerAxle(crate::files::gain::AxleGains {
            front: shipped_gains.rear.clone(),
            rear: shipped_gains.front.clone(),
        });
        let dir = tempfile::tempdir().unwrap();
        let gains = dir.path().join("swapped.toml");
        std::fs::write(&gains, swapped.to_toml()).unwrap();
        let (_d, path) = shipped("damper-ecu.toml", |t| {
            t.replace(
                "gain = \"gain.toml\"",
                &format!("gain = \"{}\"", gains.display()),
            )
        });
        let err = LoadedConfig::load(&path).unwrap_err();
        assert_eq!(err.key.as_deref(), Some("gain"), "{err}");
        for word in ["[front]", "designed for the rear axle's corner"] {
            assert!(err.reason.contains(word), "{word}: {err}");
        }
        // The shipped file as it is loads, each table on its own axle.
        let (_d, path) = shipped("damper-ecu.toml", |t| {
            t.replace(
                "gain = \"gain.toml\"",
                &format!(
                    "gain = \"{}/config/gain-axles.toml\"",
                    env!("CARGO_MANIFEST_DIR")
                ),
            )
        });
        LoadedConfig::load(&path).unwrap();
    }

    #[test]
    fn a_per_axle_gain_made_for_another_period_warns_once_per_axle() {
        let dir = tempfile::tempdir().unwrap();
        let gains = per_axle_gain(dir.path(), FRONT_K, REAR_K);
        let text = std::fs::read_to_string(&gains).unwrap();
        std::fs::write(&gains, text.replace("td_s = 0.001", "td_s = 0.002")).unwrap();
        let (_d, path) = shipped("damper-ecu.toml", |t| {
            t.replace(
                "gain = \"gain.toml\"",
                &format!("gain = \"{}\"", gains.display()),
            )
        });
        let config = LoadedConfig::load(&path).unwrap();
        let td: Vec<&String> = config
            .warnings
            .iter()
            .filter(|w| w.contains("Td"))
            .collect();
        assert_eq!(td.len(), 2, "{td:?}");
        assert!(
            td[0].contains("[front]") && td[1].contains("[rear]"),
            "{td:?}"
        );
    }
}
