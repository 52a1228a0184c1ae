//! `damper-ecu.toml`: read, validated and resolved against the DBC into the
//! core's [`EcuSettings`]. Any problem stops start-up (or a reload) with the
//! file, line and reason; nothing is half-applied.

use crate::core::contract::{CommandLayout, LvdtLayout, Mode, StatusLayout, MAX_CORNERS};
use crate::core::control::Controller;
use crate::core::ecu::{CornerConfig, EcuSettings};
use crate::files::dbc::{corner_signal_name, Database};
use crate::files::error::{line_of_offset, FileError};
use crate::files::gain::{GainFile, GainSet};
use crate::model::damper::MrDamper;
use crate::model::full_car::Axle;
use crate::model::vehicle::{MrDamperParams, Vehicle};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::time::Duration;
use toml::Spanned;

/// `damper-ecu.toml` as written, before validation. Relative paths are
/// relative to the config file's directory.
///
/// Every value that is checked is a [`Spanned`]: where it is written, so a
/// refusal names its line however the key is spelled (`key=value`, quoted,
/// dotted). A key left to its default has an empty span (see [`unwritten`]).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EcuFile {
    /// CAN network interface, e.g. `vcan0` (1–15 characters).
    pub interface: Spanned<String>,
    /// The DBC of the bus contract.
    pub dbc: PathBuf,
    /// The vehicle file (parameters the gain is checked against).
    pub vehicle: PathBuf,
    /// A gain file: one shared gain (`k = [...]`) or one per axle
    /// (`[front]` and `[rear]` tables). Give exactly one of `gain` and
    /// `inline_gain`, unless every `[[corner]]` names its own.
    #[serde(default)]
    pub gain: Option<Spanned<PathBuf>>,
    /// An inline gain `[K1 (N/m), K2 (N·s/m)]`, taken as made for
    /// `period_ms`. Read as written, so an array of another length is
    /// refused rather than cut to two.
    #[serde(default)]
    pub inline_gain: Option<Spanned<Vec<f64>>>,
    /// `semi_active` (default) or `passive`.
    #[serde(default)]
    pub controller: ControllerKind,
    /// Fixed current of the `passive` controller, A (default 0, within the limits).
    #[serde(default = "default_passive_current")]
    pub passive_current_a: Spanned<f64>,
    /// DBC name of the status message; absent: no status frame is sent.
    #[serde(default)]
    pub status_message: Option<Spanned<String>>,
    /// Tracing filter (default `info`), see [`validate_log_level`].
    #[serde(default = "default_log_level")]
    pub log_level: Spanned<String>,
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
    /// `[secoc]`: authenticated messages; absent: none.
    #[serde(default)]
    pub secoc: Option<crate::files::secoc::SecocTable>,
}

impl EcuFile {
    /// Whether the daemon opens a CAN FD socket: the `[bus]` table has a
    /// `data_bitrate` (and only then may messages be longer than 8 bytes).
    pub fn uses_fd(&self) -> bool {
        self.bus.as_ref().is_some_and(|b| b.data_bitrate.is_some())
    }
}

/// `controller`: the control law every corner runs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerKind {
    /// K and the inverse MR model (the paper's controller).
    #[default]
    SemiActive,
    /// A fixed current, `passive_current_a`.
    Passive,
}

impl ControllerKind {
    /// The name a config writes: `semi_active` or `passive`.
    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::SemiActive => "semi_active",
            ControllerKind::Passive => "passive",
        }
    }

    /// What a config that names another controller is told, from the
    /// deserialiser's message about it (serde names the variants, not the
    /// key); `None` for any other message.
    fn unknown(message: &str) -> Option<String> {
        let name = message
            .strip_prefix("unknown variant `")?
            .strip_suffix("`, expected `semi_active` or `passive`")?;
        Some(format!("`{name}`: expected \"semi_active\" or \"passive\""))
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The value of a key left to its default: an empty span, which the
/// errors about it read as "not written" (they name the key's table).
pub fn unwritten<T>(value: T) -> Spanned<T> {
    Spanned::new(0..0, value)
}

fn default_passive_current() -> Spanned<f64> {
    unwritten(0.0)
}
fn default_log_level() -> Spanned<String> {
    unwritten("info".into())
}

/// `[limits]`: the currents every command stays within, each from 0 to
/// [`MAX_CURRENT_A`] A.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// Lowest current ever commanded, A.
    pub min_current_a: Spanned<f64>,
    /// Highest current ever commanded, A (at most the vehicle's damper maximum).
    pub max_current_a: Spanned<f64>,
    /// Current commanded without trusted LVDT data and on shutdown, A.
    pub fail_safe_current_a: Spanned<f64>,
    /// How far the setpoint signal may put the limits and the fail-safe
    /// current from their configured values, A (default 0.001: 1 mA; at
    /// most [`MAX_SETPOINT_RESOLUTION_A`]). The encoded maximum never
    /// exceeds `max_current_a`, whatever this says.
    #[serde(default = "default_setpoint_resolution")]
    pub setpoint_resolution_a: Spanned<f64>,
}

fn default_setpoint_resolution() -> Spanned<f64> {
    unwritten(0.001)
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
    pub period_ms: Spanned<f64>,
    /// No valid LVDT frame for this many periods: fail-safe.
    pub lvdt_timeout_periods: Spanned<u32>,
    /// Valid frames in a row needed to leave fail-safe.
    pub recovery_frames: Spanned<u32>,
    /// Period of the status frame, ms (at least `period_ms`).
    pub status_period_ms: Spanned<f64>,
    /// How often the counters are logged, s (default 10).
    #[serde(default = "default_stats_period")]
    pub stats_log_period_s: Spanned<f64>,
    /// A command message that carries several corners goes out once every
    /// corner in `Ok` has fresh data, or this many periods after the first
    /// did (default 0.5, at most 1): a lost LVDT frame of one axle delays
    /// the other axle's setpoints by at most this much.
    #[serde(default = "default_command_holdoff")]
    pub command_holdoff_periods: Spanned<f64>,
}

fn default_command_holdoff() -> Spanned<f64> {
    unwritten(0.5)
}

fn default_stats_period() -> Spanned<f64> {
    unwritten(10.0)
}

/// `[plausibility]`: what an LVDT frame must satisfy to be used.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plausibility {
    /// Largest plausible |deflection|, m.
    pub max_abs_deflection_m: Spanned<f64>,
    /// Largest plausible change of deflection between consecutive frames, m.
    pub max_deflection_step_m: Spanned<f64>,
    /// Derive the rate from the deflection instead of reading
    /// `DeflectionRate` (default false).
    #[serde(default)]
    pub derive_rate: bool,
    /// Cut-off of the derived rate's low-pass, Hz (default 100; below the
    /// loop's Nyquist frequency).
    #[serde(default = "default_cutoff")]
    pub rate_filter_cutoff_hz: Spanned<f64>,
}

fn default_cutoff() -> Spanned<f64> {
    unwritten(100.0)
}

/// One `[[corner]]` entry.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CornerEntry {
    /// `FL`, `FR`, `RL` or `RR`.
    pub name: Spanned<String>,
    /// DBC name of the corner's LVDT message.
    pub lvdt_message: Spanned<String>,
    /// DBC name of the corner's damper command message.
    pub command_message: Spanned<String>,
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
    pub gain: Option<Spanned<PathBuf>>,
    /// The corner's own inline gain `[K1, K2]`, in place of the top-level
    /// one (read as written, as the top-level `inline_gain`).
    #[serde(default)]
    pub inline_gain: Option<Spanned<Vec<f64>>>,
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
    pub bitrate: Spanned<f64>,
    /// CAN FD data-phase bit rate, bit/s. Its presence means a CAN FD bus.
    #[serde(default)]
    pub data_bitrate: Option<Spanned<f64>>,
    /// Largest fraction of the bus the whole schedule may use (worst-case
    /// stuffing): 0.5 by default, the usual design margin for error frames,
    /// retransmissions and the other nodes.
    #[serde(default = "default_max_load")]
    pub max_load: Spanned<f64>,
}

impl BusTable {
    /// The bit rates, bit/s: nominal and, for CAN FD, the data phase's.
    pub fn bitrates(&self) -> (f64, Option<f64>) {
        (
            *self.bitrate.get_ref(),
            self.data_bitrate.as_ref().map(|d| *d.get_ref()),
        )
    }
}

fn default_max_load() -> Spanned<f64> {
    unwritten(0.5)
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
    /// `[secoc]`, resolved: the authenticated messages (their layouts in
    /// `settings` are cut to the authentic payload).
    pub secoc: Option<crate::files::secoc::SecocSettings>,
    /// The keys `[secoc]` names, read by [`LoadedConfig::load_for_service`]
    /// (the daemon and the emulator); `None` for the tools that read the
    /// configuration without keys.
    pub keys: Option<std::sync::Arc<crate::files::key::KeyRing>>,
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
        Self::load_with(path, BusBudget::Refuse)
    }

    /// As [`LoadedConfig::load`], but a schedule over the bus budget is
    /// returned, not refused: for `--check-config`, which prints the budget
    /// also when it refuses.
    pub fn load_without_bus_check(path: &Path) -> Result<Self, FileError> {
        Self::load_with(path, BusBudget::Report)
    }

    /// The file parsed, then each section validated in turn; the files it
    /// names are read as the section that needs them is checked.
    fn load_with(path: &Path, budget: BusBudget) -> Result<Self, FileError> {
        let text = crate::files::read_bounded_text(path, crate::files::MAX_CONFIG_FILE_BYTES)
            .map_err(|e| FileError::io(path, &e))?;
        let (file, at) = parse(path, &text)?;
        let base = path.parent().unwrap_or(Path::new("."));
        check_top_level(&file, &at)?;
        check_limits(&file.limits, &at)?;
        check_timing(&file.timing, &at)?;
        check_plausibility(&file.plausibility, &file.timing, &at)?;
        let vehicle = Vehicle::load(&resolve(base, &file.vehicle))?;
        check_limits_on_vehicle(&file.limits, &vehicle, &at)?;
        let td_s = *file.timing.period_ms.get_ref() / 1000.0;
        let (top_gain, mut warnings) = check_top_gain(&file, &vehicle, td_s, base, &at)?;
        let law = check_controller(&file, &vehicle, &at)?;
        let db = Database::load(&resolve(base, &file.dbc))?;
        let corners = check_corners(
            &file,
            &Resolved {
                db: &db,
                vehicle: &vehicle,
                td_s,
                top_gain: top_gain.as_ref(),
                law,
                base,
            },
            &at,
        )?;
        warnings.extend(corners.warnings);
        let mut status = check_status_message(&file, &db, &corners.corners, &at)?;
        let durations = check_durations(&file.timing, &at)?;
        let mut corner_configs = corners.corners;
        let secoc = match &file.secoc {
            None => None,
            Some(table) => {
                let contract = crate::files::secoc::Contract {
                    db: &db,
                    lvdt_ids: corner_configs.iter().map(|c| c.lvdt.id).collect(),
                    ecu_ids: corner_configs
                        .iter()
                        .map(|c| c.command.id)
                        .chain(status.map(|s| s.id))
                        .collect(),
                    period: durations.period,
                };
                let secoc = crate::files::secoc::check_secoc(table, path, base, &contract, &at)?;
                // The core's layouts describe the authentic payload.
                for c in corner_configs.iter_mut() {
                    if let Some(n) = secoc.authentic_bytes(c.lvdt.id) {
                        c.lvdt.dlc = n as u8;
                    }
                    if let Some(n) = secoc.authentic_bytes(c.command.id) {
                        c.command.dlc = n as u8;
                    }
                }
                if let Some(s) = status.as_mut() {
                    if let Some(n) = secoc.authentic_bytes(s.id) {
                        s.dlc = n as u8;
                    }
                }
                Some(secoc)
            }
        };
        // The same warning (a shared gain made for another Td, say) once.
        let mut seen = Vec::new();
        warnings.retain(|w: &String| {
            let first = !seen.contains(w);
            seen.push(w.clone());
            first
        });
        let settings = settings(&file, corner_configs, status, &durations);
        let bus = match &file.bus {
            None => None,
            Some(table) => {
                let (report, bus_warnings) = check_bus(table, &settings, &db, budget, &at)?;
                warnings.extend(bus_warnings);
                Some(report)
            }
        };
        Ok(LoadedConfig {
            database: db,
            path: path.to_path_buf(),
            stats_log_period: durations.stats_log_period,
            bus,
            file,
            settings,
            vehicle,
            gain: top_gain.map(|g| g.set),
            corner_gains: corners.gains,
            warnings,
            secoc,
            keys: None,
        })
    }

    /// As [`LoadedConfig::load`], and the keys `[secoc]` names read and
    /// checked: what the daemon (at start-up and on SIGHUP) and the
    /// emulator use. A missing or malformed key file, a missing key or a
    /// key that fails its `key_check` is a refusal like any other.
    pub fn load_for_service(path: &Path) -> Result<Self, FileError> {
        let mut config = Self::load(path)?;
        config.read_keys()?;
        Ok(config)
    }

    /// Reads the keys `[secoc]` names (nothing without `[secoc]`).
    pub fn read_keys(&mut self) -> Result<(), FileError> {
        if let Some(secoc) = &self.secoc {
            self.keys = Some(std::sync::Arc::new(secoc.load_keys()?));
        }
        Ok(())
    }
}

/// What the core runs with, from the checked sections.
fn settings(
    file: &EcuFile,
    corners: Vec<CornerConfig>,
    status: Option<StatusLayout>,
    durations: &Durations,
) -> EcuSettings {
    let (l, p) = (&file.limits, &file.plausibility);
    EcuSettings {
        corners,
        status,
        min_current_a: *l.min_current_a.get_ref(),
        max_current_a: *l.max_current_a.get_ref(),
        fail_safe_current_a: *l.fail_safe_current_a.get_ref(),
        period: durations.period,
        lvdt_timeout: durations.lvdt_timeout,
        recovery_frames: *file.timing.recovery_frames.get_ref(),
        status_period: durations.status_period,
        command_holdoff: durations.command_holdoff,
        max_abs_deflection_m: *p.max_abs_deflection_m.get_ref(),
        max_deflection_step_m: *p.max_deflection_step_m.get_ref(),
        rate_filter_cutoff_hz: *p.rate_filter_cutoff_hz.get_ref(),
    }
}

/// Whether [`LoadedConfig::load_with`] refuses a schedule over its `[bus]`
/// budget or only reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BusBudget {
    Refuse,
    Report,
}

/// Where a config's keys are written, for its errors: the line of a key's
/// value from the span the parser gave it, or, for a key left to its
/// default, the line of its table's header.
pub(crate) struct Locator<'a> {
    path: &'a Path,
    text: &'a str,
    tables: TableSpans,
}

/// The span of each table of the config that a defaulted key may be in.
#[derive(Debug, Default, Deserialize)]
struct TableSpans {
    #[serde(default, deserialize_with = "span_if_any")]
    limits: Option<std::ops::Range<usize>>,
    #[serde(default, deserialize_with = "span_if_any")]
    timing: Option<std::ops::Range<usize>>,
    #[serde(default, deserialize_with = "span_if_any")]
    plausibility: Option<std::ops::Range<usize>>,
    #[serde(default, deserialize_with = "span_if_any")]
    bus: Option<std::ops::Range<usize>>,
    #[serde(default, deserialize_with = "span_if_any")]
    secoc: Option<std::ops::Range<usize>>,
}

/// The span of a table, if it has one: a `[table]` or an inline table does,
/// a table written only as dotted keys (`limits.max_current_a = 1.8`) not.
fn span_if_any<'de, D: serde::Deserializer<'de>>(
    deserializer: D,
) -> Result<Option<std::ops::Range<usize>>, D::Error> {
    Ok(Spanned::<serde::de::IgnoredAny>::deserialize(deserializer)
        .ok()
        .map(|s| s.span()))
}

impl Locator<'_> {
    /// An error about `key` (`table.key`, or a top-level key) at `span`
    /// (none: no line); an empty span is a key not written.
    pub(crate) fn error(
        &self,
        key: &str,
        span: Option<std::ops::Range<usize>>,
        reason: impl Into<String>,
    ) -> FileError {
        let span = span.and_then(|s| {
            if s.is_empty() {
                let table = key.split_once('.').map(|(t, _)| t)?;
                self.table_span(table)
            } else {
                Some(s)
            }
        });
        let line = span.map(|s| line_of_offset(self.text, s.start));
        FileError::new(self.path, line, Some(key), reason)
    }

    /// An error about `key`, whose value is `value`.
    pub(crate) fn at<T>(
        &self,
        key: &str,
        value: &Spanned<T>,
        reason: impl Into<String>,
    ) -> FileError {
        self.error(key, Some(value.span()), reason)
    }

    /// The config's text.
    pub(crate) fn text(&self) -> &str {
        self.text
    }

    fn table_span(&self, table: &str) -> Option<std::ops::Range<usize>> {
        match table {
            "limits" => self.tables.limits.clone(),
            "timing" => self.tables.timing.clone(),
            "plausibility" => self.tables.plausibility.clone(),
            "bus" => self.tables.bus.clone(),
            "secoc" => self.tables.secoc.clone(),
            _ => None,
        }
    }

    /// `key`'s value within `[lo, hi]` and finite, or the error that says so.
    pub(crate) fn in_range(
        &self,
        key: &str,
        value: &Spanned<f64>,
        (lo, hi): (f64, f64),
        unit: &str,
    ) -> Result<(), FileError> {
        let v = *value.get_ref();
        if v.is_finite() && v >= lo && v <= hi {
            Ok(())
        } else {
            Err(self.at(
                key,
                value,
                format!("must be a finite number in [{lo}, {hi}] {unit}, got {v}"),
            ))
        }
    }
}

/// The whole file into [`EcuFile`]; TOML syntax, unknown keys and wrong
/// types are refused here with the parser's span.
fn parse<'a>(path: &'a Path, text: &'a str) -> Result<(EcuFile, Locator<'a>), FileError> {
    let file: EcuFile =
        toml::from_str(text).map_err(|e| match ControllerKind::unknown(e.message()) {
            Some(reason) => FileError::new(
                path,
                e.span().map(|s| line_of_offset(text, s.start)),
                Some("controller"),
                reason,
            ),
            None => FileError::from_toml(path, text, &e),
        })?;
    let tables = toml::from_str(text).unwrap_or_default();
    Ok((file, Locator { path, text, tables }))
}

/// `p` as given, or relative to the config's directory `base`.
pub(crate) fn resolve(base: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}

/// The top-level keys that need no other file: `interface`, `log_level`,
/// `passive_current_a` and the length of `inline_gain` (an array longer
/// than its type must not be cut silently).
fn check_top_level(file: &EcuFile, at: &Locator) -> Result<(), FileError> {
    if let Some(k) = file.inline_gain.as_ref().filter(|k| k.get_ref().len() != 2) {
        return Err(at.at(
            "inline_gain",
            k,
            "must have exactly two entries [K1 (N/m), K2 (N·s/m)]",
        ));
    }
    at.in_range(
        "passive_current_a",
        &file.passive_current_a,
        (0.0, MAX_CURRENT_A),
        "A",
    )?;
    validate_log_level(file.log_level.get_ref())
        .map_err(|reason| at.at("log_level", &file.log_level, reason))?;
    validate_interface_name(file.interface.get_ref())
        .map_err(|reason| at.at("interface", &file.interface, reason))
}

/// `[limits]`: every current in [0, MAX_CURRENT_A], min below max, the
/// fail-safe current between them, the setpoint resolution in range.
fn check_limits(l: &Limits, at: &Locator) -> Result<(), FileError> {
    for (key, v) in [
        ("limits.min_current_a", &l.min_current_a),
        ("limits.max_current_a", &l.max_current_a),
        ("limits.fail_safe_current_a", &l.fail_safe_current_a),
    ] {
        let current = *v.get_ref();
        if !current.is_finite() || !(0.0..=MAX_CURRENT_A).contains(&current) {
            return Err(at.at(
                key,
                v,
                format!("must be a finite current in [0, {MAX_CURRENT_A}] A, got {current}"),
            ));
        }
    }
    let (min, max, fail_safe) = (
        *l.min_current_a.get_ref(),
        *l.max_current_a.get_ref(),
        *l.fail_safe_current_a.get_ref(),
    );
    if min >= max {
        return Err(at.at(
            "limits.max_current_a",
            &l.max_current_a,
            "must be above min_current_a",
        ));
    }
    if fail_safe < min || fail_safe > max {
        return Err(at.at(
            "limits.fail_safe_current_a",
            &l.fail_safe_current_a,
            "must lie within [min_current_a, max_current_a]",
        ));
    }
    at.in_range(
        "limits.setpoint_resolution_a",
        &l.setpoint_resolution_a,
        (1e-6, MAX_SETPOINT_RESOLUTION_A),
        "A",
    )
}

/// `[limits]` against the vehicle file: no current above its damper's.
fn check_limits_on_vehicle(l: &Limits, vehicle: &Vehicle, at: &Locator) -> Result<(), FileError> {
    if *l.max_current_a.get_ref() > vehicle.damper.max_current_a {
        return Err(at.at(
            "limits.max_current_a",
            &l.max_current_a,
            format!(
                "exceeds the damper's max_current_a ({} A) in the vehicle file",
                vehicle.damper.max_current_a
            ),
        ));
    }
    Ok(())
}

/// `[timing]`: every number with the range the loop and the bus can keep:
/// finite, and bounded so every Duration built from it exists and every
/// deadline computed from it stays far from Instant's end.
fn check_timing(t: &Timing, at: &Locator) -> Result<(), FileError> {
    at.in_range(
        "timing.period_ms",
        &t.period_ms,
        (MIN_PERIOD_MS, MAX_PERIOD_MS),
        "ms",
    )?;
    for (key, value, max) in [
        (
            "timing.lvdt_timeout_periods",
            &t.lvdt_timeout_periods,
            MAX_TIMEOUT_PERIODS,
        ),
        (
            "timing.recovery_frames",
            &t.recovery_frames,
            MAX_RECOVERY_FRAMES,
        ),
    ] {
        let v = *value.get_ref();
        if !(1..=max).contains(&v) {
            return Err(at.at(key, value, format!("must be in [1, {max}], got {v}")));
        }
    }
    at.in_range(
        "timing.status_period_ms",
        &t.status_period_ms,
        (*t.period_ms.get_ref(), MAX_STATUS_PERIOD_MS),
        "ms (at least period_ms)",
    )?;
    at.in_range(
        "timing.stats_log_period_s",
        &t.stats_log_period_s,
        (MIN_STATS_PERIOD_S, MAX_STATS_PERIOD_S),
        "s",
    )
}

/// `[plausibility]`: the deflection bounds, and the rate filter, which
/// when it is used must lie below the Nyquist frequency of the loop
/// (unused, it only has to be a number).
fn check_plausibility(p: &Plausibility, t: &Timing, at: &Locator) -> Result<(), FileError> {
    at.in_range(
        "plausibility.max_abs_deflection_m",
        &p.max_abs_deflection_m,
        (1e-4, 1.0),
        "m",
    )?;
    at.in_range(
        "plausibility.max_deflection_step_m",
        &p.max_deflection_step_m,
        (1e-6, 1.0),
        "m",
    )?;
    let (range, unit) = if p.derive_rate {
        (
            (0.1, 500.0 / *t.period_ms.get_ref()),
            "Hz (below the loop's Nyquist frequency, with derive_rate)",
        )
    } else {
        ((0.1, 1e5), "Hz")
    };
    at.in_range(
        "plausibility.rate_filter_cutoff_hz",
        &p.rate_filter_cutoff_hz,
        range,
        unit,
    )
}

/// The periods of `[timing]` as durations (checked by [`check_timing`],
/// but for the command holdoff, checked here).
struct Durations {
    period: Duration,
    status_period: Duration,
    stats_log_period: Duration,
    command_holdoff: Duration,
    lvdt_timeout: Duration,
}

fn check_durations(t: &Timing, at: &Locator) -> Result<Durations, FileError> {
    let duration = |key: &str, value: &Spanned<f64>, seconds: f64| {
        Duration::try_from_secs_f64(seconds).map_err(|e| at.at(key, value, e.to_string()))
    };
    let period_ms = *t.period_ms.get_ref();
    let period = duration("timing.period_ms", &t.period_ms, period_ms / 1000.0)?;
    let status_period = duration(
        "timing.status_period_ms",
        &t.status_period_ms,
        *t.status_period_ms.get_ref() / 1000.0,
    )?;
    let stats_log_period = duration(
        "timing.stats_log_period_s",
        &t.stats_log_period_s,
        *t.stats_log_period_s.get_ref(),
    )?;
    at.in_range(
        "timing.command_holdoff_periods",
        &t.command_holdoff_periods,
        (0.0, 1.0),
        "periods (a longer wait would let the next period's data overtake the frame)",
    )?;
    let command_holdoff = duration(
        "timing.command_holdoff_periods",
        &t.command_holdoff_periods,
        period_ms * *t.command_holdoff_periods.get_ref() / 1000.0,
    )?;
    let lvdt_timeout = period
        .checked_mul(*t.lvdt_timeout_periods.get_ref())
        .ok_or_else(|| {
            at.at(
                "timing.lvdt_timeout_periods",
                &t.lvdt_timeout_periods,
                "timeout too long",
            )
        })?;
    Ok(Durations {
        period,
        status_period,
        stats_log_period,
        command_holdoff,
        lvdt_timeout,
    })
}

/// A gain set as resolved: the config key that gave it (`gain`,
/// `inline_gain`, `corner.gain`, `corner.inline_gain`), its file, and its
/// spectral radius per axle (front, rear) on the plant it runs on.
#[derive(Debug, Clone)]
struct ResolvedGain {
    set: GainSet,
    key: &'static str,
    file: Option<PathBuf>,
    radius: [f64; 2],
}

/// An inline gain `k` (two entries, checked) as made for `td_s`.
fn inline_gain(k: &[f64], td_s: f64) -> GainSet {
    GainSet::Shared(Box::new(GainFile {
        k: [k[0], k[1]],
        td_s,
        source: "inline".into(),
        certificate: None,
        design: None,
    }))
}

/// The top-level `gain` or `inline_gain`, checked against the plant it
/// runs on whatever its file claims (an unstable linear loop stops
/// start-up); none when every corner names its own. With its warnings.
fn check_top_gain(
    file: &EcuFile,
    vehicle: &Vehicle,
    td_s: f64,
    base: &Path,
    at: &Locator,
) -> Result<(Option<ResolvedGain>, Vec<String>), FileError> {
    let every_corner_has_its_own = !file.corner.is_empty()
        && file
            .corner
            .iter()
            .all(|c| c.gain.is_some() || c.inline_gain.is_some());
    let (set, key, gain_file, span) = match (&file.gain, &file.inline_gain) {
        (Some(g), None) => {
            let resolved = resolve(base, g.get_ref());
            (GainSet::load(&resolved)?, "gain", Some(resolved), g.span())
        }
        (None, Some(k)) if k.get_ref().iter().all(|v| v.is_finite() && v.abs() < 1e9) => (
            inline_gain(k.get_ref(), td_s),
            "inline_gain",
            None,
            k.span(),
        ),
        (None, Some(k)) => return Err(at.at("inline_gain", k, "gain entries must be finite")),
        (None, None) if every_corner_has_its_own => return Ok((None, Vec::new())),
        (gain, _) => {
            return Err(at.error(
                "gain",
                gain.as_ref().map(Spanned::span),
                "give exactly one of `gain` (a gain file) or `inline_gain`",
            ))
        }
    };
    // The axles it runs on: those of the corners without a gain of their
    // own (a name that is no corner is refused with the corners).
    let runs_on: Vec<Axle> = Axle::BOTH
        .into_iter()
        .filter(|&axle| {
            file.corner.is_empty()
                || file.corner.iter().any(|c| {
                    c.gain.is_none()
                        && c.inline_gain.is_none()
                        && crate::model::full_car::Corner::ALL
                            .into_iter()
                            .find(|k| k.name() == c.name.get_ref())
                            .is_some_and(|k| k.axle() == axle)
                })
        })
        .collect();
    let (radius, warnings) =
        check_gain_set(&set, vehicle, td_s, gain_file.as_deref(), None, &runs_on)
            .map_err(|e| at.error(key, Some(span), e))?;
    let gain = ResolvedGain {
        set,
        key,
        file: gain_file,
        radius,
    };
    Ok((Some(gain), warnings))
}

/// The control law of `controller`, but for each corner's gain.
#[derive(Debug, Clone, Copy)]
enum ControlLaw {
    /// K and the inverse model of this damper (its current range the limits').
    SemiActive(MrDamperParams),
    /// A fixed current, A.
    Passive(f64),
}

impl ControlLaw {
    fn with_gain(self, gain: &GainFile) -> Controller {
        match self {
            ControlLaw::SemiActive(damper) => Controller::SemiActive {
                gain: gain.gain(),
                damper: MrDamper::new(damper),
            },
            ControlLaw::Passive(current_a) => Controller::Passive { current_a },
        }
    }
}

/// `controller`: the vehicle's damper within the limits, or a passive
/// current within the limits.
fn check_controller(
    file: &EcuFile,
    vehicle: &Vehicle,
    at: &Locator,
) -> Result<ControlLaw, FileError> {
    let l = &file.limits;
    let (min, max) = (*l.min_current_a.get_ref(), *l.max_current_a.get_ref());
    match file.controller {
        ControllerKind::SemiActive => {
            let mut damper = vehicle.damper;
            damper.min_current_a = min;
            damper.max_current_a = max;
            Ok(ControlLaw::SemiActive(damper))
        }
        ControllerKind::Passive => {
            let current = *file.passive_current_a.get_ref();
            if current < min || current > max {
                return Err(at.at(
                    "passive_current_a",
                    &file.passive_current_a,
                    "must lie within the limits",
                ));
            }
            Ok(ControlLaw::Passive(current))
        }
    }
}

/// What the corners are resolved against.
struct Resolved<'a> {
    db: &'a Database,
    vehicle: &'a Vehicle,
    td_s: f64,
    top_gain: Option<&'a ResolvedGain>,
    law: ControlLaw,
    base: &'a Path,
}

/// The `[[corner]]` entries, resolved: the core's corners, the gain each
/// runs, and the warnings about those gains.
struct Corners {
    corners: Vec<CornerConfig>,
    gains: Vec<CornerGain>,
    warnings: Vec<String>,
}

/// `[[corner]]`: one to four distinct corners, each resolved against the
/// DBC with its gain ([`check_corner`]); then what concerns several
/// corners: no signal shared, every slot of a command message owned.
fn check_corners(file: &EcuFile, with: &Resolved, at: &Locator) -> Result<Corners, FileError> {
    if file.corner.is_empty() || file.corner.len() > MAX_CORNERS {
        return Err(at.error(
            "corner",
            None,
            format!(
                "need 1 to {MAX_CORNERS} [[corner]] entries, got {}",
                file.corner.len()
            ),
        ));
    }
    let mut out = Corners {
        corners: Vec::with_capacity(file.corner.len()),
        gains: Vec::with_capacity(file.corner.len()),
        warnings: Vec::new(),
    };
    // (message, signal, role, corner) of every command signal a corner owns.
    let mut owned_command_signals: Vec<(String, String, &str, &str)> = Vec::new();
    for entry in &file.corner {
        let Some(position) = CORNER_NAMES.iter().position(|n| n == entry.name.get_ref()) else {
            return Err(at.at(
                "corner.name",
                &entry.name,
                format!("`{}`: expected one of FL, FR, RL, RR", entry.name.get_ref()),
            ));
        };
        if out.corners.iter().any(|c| c.position == position) {
            return Err(at.at(
                "corner.name",
                &entry.name,
                format!("corner {} configured twice", entry.name.get_ref()),
            ));
        }
        let name = CORNER_NAMES[position];
        let messages = check_corner_messages(entry, name, file, with.db, &out.corners, at)?;
        for (role, signal) in [
            ("setpoint", &messages.setpoint_signal),
            ("mode", &messages.mode_signal),
        ] {
            owned_command_signals.push((
                entry.command_message.get_ref().clone(),
                signal.clone(),
                role,
                name,
            ));
        }
        let (gain, warnings) = check_corner_gain(entry, name, position, with, at)?;
        out.warnings.extend(warnings);
        out.corners.push(CornerConfig {
            name,
            position,
            lvdt: messages.lvdt,
            command: messages.command,
            controller: with.law.with_gain(&gain.gain),
        });
        out.gains.push(gain);
    }
    check_signals_not_shared(&out.corners, file, at)?;
    // Every signal of a command message the daemon sends is written by
    // a corner it controls: a slot left to the zeroed payload would be a
    // valid 0 A `passive` setpoint for a damper nobody controls, and its
    // driver would never fall back to its own safe current.
    check_command_slots_owned(with.db, &owned_command_signals).map_err(|(message, reason)| {
        let entry = file
            .corner
            .iter()
            .find(|c| *c.command_message.get_ref() == message);
        at.error(
            "corner.command_message",
            entry.map(|c| c.command_message.span()),
            reason,
        )
    })?;
    Ok(out)
}

/// One corner's LVDT and command messages, resolved against the DBC.
struct CornerMessages {
    lvdt: LvdtLayout,
    command: CommandLayout,
    /// The names of its setpoint and mode signals.
    setpoint_signal: String,
    mode_signal: String,
}

/// One corner's LVDT and command messages from the DBC: their layouts,
/// 11-bit ids, classic frames unless the bus is CAN FD, 4-bit counters, no
/// message both an LVDT and a command message (of this corner or one
/// `before` it), and a setpoint signal that carries the limits.
fn check_corner_messages(
    entry: &CornerEntry,
    name: &'static str,
    file: &EcuFile,
    db: &Database,
    before: &[CornerConfig],
    at: &Locator,
) -> Result<CornerMessages, FileError> {
    let (lvdt_key, command_key) = ("corner.lvdt_message", "corner.command_message");
    let (lvdt_message, command_message) = (
        entry.lvdt_message.get_ref(),
        entry.command_message.get_ref(),
    );
    let command_err = |reason: String| at.at(command_key, &entry.command_message, reason);
    let signal = |given: &Option<String>, message: &str, plain: &str| {
        given
            .clone()
            .unwrap_or_else(|| corner_signal_name(db, message, plain, name))
    };
    let deflection_signal = signal(&entry.deflection_signal, lvdt_message, "Deflection");
    let rate_signal = signal(
        &entry.deflection_rate_signal,
        lvdt_message,
        "DeflectionRate",
    );
    let setpoint_signal = signal(&entry.setpoint_signal, command_message, "CurrentSetpoint");
    let mode_signal = signal(&entry.mode_signal, command_message, "Mode");
    let lvdt = LvdtLayout::from_dbc(
        db,
        lvdt_message,
        &deflection_signal,
        (!file.plausibility.derive_rate).then_some(rate_signal.as_str()),
    )
    // The DBC's kind (a missing message or signal) is kept for callers.
    .map_err(|e| {
        at.at(lvdt_key, &entry.lvdt_message, e.to_string())
            .with_kind(e.kind)
    })?;
    let command = CommandLayout::from_dbc(db, command_message, &setpoint_signal, &mode_signal)
        .map_err(|e| command_err(e.to_string()).with_kind(e.kind))?;
    let messages = [
        (lvdt_key, &entry.lvdt_message, lvdt.counter),
        (command_key, &entry.command_message, command.counter),
    ];
    for (key, message, _) in messages {
        let Some(def) = db.message(message.get_ref()) else {
            continue;
        };
        if def.extended {
            return Err(at.at(key, message, format!("{} has an extended id: the bus contract uses 11-bit ids (its CRC covers an 11-bit id)", message.get_ref())));
        }
        if def.dlc > 8 && !file.uses_fd() {
            return Err(at.at(key, message, format!("{} is {} bytes, a CAN FD frame: set [bus] data_bitrate (which opens CAN FD sockets)", message.get_ref(), def.dlc)));
        }
    }
    // Corners may share a message (one counter and CRC for all), but
    // never a signal: checked once every corner is resolved.
    if before
        .iter()
        .any(|other| other.lvdt.id == command.id || other.command.id == lvdt.id)
    {
        return Err(command_err(
            "one message cannot be both an LVDT message and a command message".into(),
        ));
    }
    // The rolling counters are 4-bit on both sides (0..15, +1 per frame).
    for (key, message, counter) in messages {
        if counter.length != 4 || counter.signed {
            return Err(at.at(key, message, format!("{}.Counter must be a 4-bit unsigned signal (the contract's rolling counter), got {} bits", message.get_ref(), counter.length)));
        }
    }
    if lvdt.id == command.id {
        return Err(command_err(
            "the command message is the LVDT message".into(),
        ));
    }
    // Every current the daemon may send must come back from the frame as
    // itself within the setpoint resolution, and the largest never above
    // the limit: a setpoint signal too short, too coarse or offset cannot
    // carry the limits.
    check_setpoint_signal(&command, &file.limits)
        .map_err(|reason| command_err(format!("{command_message}.{setpoint_signal}: {reason}")))?;
    Ok(CornerMessages {
        lvdt,
        command,
        setpoint_signal,
        mode_signal,
    })
}

/// The gain `corner` runs: its own (`corner.gain` or `corner.inline_gain`,
/// at most one, checked on its plant), or the top-level one; a per-axle
/// set gives it its axle's.
fn check_corner_gain(
    entry: &CornerEntry,
    name: &'static str,
    position: usize,
    with: &Resolved,
    at: &Locator,
) -> Result<(CornerGain, Vec<String>), FileError> {
    let axle = crate::model::full_car::Corner::ALL[position].axle();
    let own = match (&entry.gain, &entry.inline_gain) {
        (Some(g), Some(_)) => {
            return Err(at.at(
                "corner.gain",
                g,
                format!("corner {name}: give at most one of `gain` (a gain file) or `inline_gain`"),
            ))
        }
        (Some(g), None) => {
            let resolved = resolve(with.base, g.get_ref());
            let set = GainSet::load(&resolved)?;
            Some((set, "corner.gain", Some(resolved), g.span()))
        }
        (None, Some(k)) => {
            if k.get_ref().len() != 2 {
                return Err(at.at(
                    "corner.inline_gain",
                    k,
                    "must have exactly two entries [K1 (N/m), K2 (N·s/m)]",
                ));
            }
            if !k.get_ref().iter().all(|v| v.is_finite() && v.abs() < 1e9) {
                return Err(at.at(
                    "corner.inline_gain",
                    k,
                    "gain entries must be finite numbers below 1e9 in magnitude",
                ));
            }
            let set = inline_gain(k.get_ref(), with.td_s);
            Some((set, "corner.inline_gain", None, k.span()))
        }
        (None, None) => None,
    };
    let (resolved, warnings) = match own {
        Some((set, key, file, span)) => {
            let (radius, warnings) = check_gain_set(
                &set,
                with.vehicle,
                with.td_s,
                file.as_deref(),
                Some(name),
                &[axle],
            )
            .map_err(|e| at.error(key, Some(span), e))?;
            let gain = ResolvedGain {
                set,
                key,
                file,
                radius,
            };
            (gain, warnings)
        }
        None => {
            let top = with
                .top_gain
                .expect("a corner without its own gain has the top-level one");
            (top.clone(), Vec::new())
        }
    };
    let gain = CornerGain {
        corner: name,
        axle,
        key: resolved.key,
        file: resolved.file,
        table: matches!(resolved.set, GainSet::PerAxle(_)).then_some(axle),
        spectral_radius: resolved.radius[axle as usize],
        gain: resolved.set.for_axle(axle).clone(),
    };
    Ok((gain, warnings))
}

/// Within a message every corner's signals are its own and none is the
/// counter or the CRC (the DBC already refuses overlapping signals, so the
/// same signal named twice is what is left); every mode signal carries
/// every mode.
fn check_signals_not_shared(
    corners: &[CornerConfig],
    file: &EcuFile,
    at: &Locator,
) -> Result<(), FileError> {
    let mut used: Vec<(u32, crate::core::codec::SignalCodec, &str)> = Vec::new();
    for (c, entry) in corners.iter().zip(&file.corner) {
        let (lvdt, command) = (&entry.lvdt_message, &entry.command_message);
        let roles = [
            (
                c.lvdt.id,
                Some(c.lvdt.deflection),
                lvdt,
                "corner.lvdt_message",
            ),
            (
                c.lvdt.id,
                c.lvdt.deflection_rate,
                lvdt,
                "corner.lvdt_message",
            ),
            (
                c.command.id,
                Some(c.command.current_setpoint),
                command,
                "corner.command_message",
            ),
            (
                c.command.id,
                Some(c.command.mode),
                command,
                "corner.command_message",
            ),
        ];
        for (id, codec, message, key) in roles {
            let Some(codec) = codec else { continue };
            let clash = used
                .iter()
                .find(|(i, u, _)| *i == id && *u == codec)
                .map(|(_, _, who)| *who);
            let reserved =
                [c.lvdt.counter, c.lvdt.crc, c.command.counter, c.command.crc].contains(&codec);
            if clash.is_some() || reserved {
                return Err(at.at(
                    key,
                    &entry.name,
                    format!(
                        "corner {} uses a signal of {} that {}: each corner of a shared message needs its own signals (deflection_signal, deflection_rate_signal, setpoint_signal, mode_signal)",
                        c.name,
                        message.get_ref(),
                        clash.map_or("is the message's Counter or CRC".to_string(), |who| format!("corner {who} uses too"))
                    ),
                ));
            }
            used.push((id, codec, c.name));
        }
        // Every mode value must come back from the frame as itself.
        for mode in [Mode::Passive, Mode::SemiActive, Mode::FailSafe] {
            let mut data = [0u8; crate::core::contract::MAX_PAYLOAD];
            c.command.mode.write_raw(mode as u64, &mut data);
            if c.command.mode.raw(&data) != mode as u64 || c.command.mode.signed {
                return Err(at.error(
                    "corner",
                    None,
                    format!("{}: the mode signal of corner {} cannot carry {:?} ({}): it needs 2 unsigned bits or more", command.get_ref(), c.name, mode, mode as u8),
                ));
            }
        }
    }
    Ok(())
}

/// `status_message`: an 11-bit message of the DBC with the status layout,
/// whose id no corner's message has.
fn check_status_message(
    file: &EcuFile,
    db: &Database,
    corners: &[CornerConfig],
    at: &Locator,
) -> Result<Option<StatusLayout>, FileError> {
    let Some(message) = &file.status_message else {
        return Ok(None);
    };
    let name = message.get_ref();
    let err = |reason: String| at.at("status_message", message, reason);
    if db.message(name).is_some_and(|m| m.extended) {
        return Err(err(format!(
            "{name} has an extended id: the daemon sends 11-bit ids only"
        )));
    }
    let status = StatusLayout::from_dbc(db, name).map_err(|e| err(e.to_string()))?;
    if corners
        .iter()
        .any(|c| c.lvdt.id == status.id || c.command.id == status.id)
    {
        return Err(err(format!("{name} shares its id with a corner's message")));
    }
    Ok(Some(status))
}

/// `[bus]`: the bit rates and the load limit in range, and the budget of
/// the schedule on it, refused over `max_load` when `budget` says so. With
/// the warning of a limit above the whole bus.
fn check_bus(
    table: &BusTable,
    settings: &EcuSettings,
    db: &Database,
    budget: BusBudget,
    at: &Locator,
) -> Result<(BusReport, Vec<String>), FileError> {
    let mut warnings = Vec::new();
    at.in_range(
        "bus.bitrate",
        &table.bitrate,
        (10_000.0, 1_000_000.0),
        "bit/s (the nominal rate: 10 k to 1 M)",
    )?;
    at.in_range(
        "bus.max_load",
        &table.max_load,
        (0.01, MAX_MAX_LOAD),
        "(a fraction of the bus; above 1 only to study an overloaded bus)",
    )?;
    if *table.max_load.get_ref() > 1.0 {
        warnings.push(format!(
            "[bus] max_load = {} lets a schedule start that needs more than the whole bus: frames will queue, setpoints come late, LVDT periods are missed (for studying overload on an emulated bus, never for a vehicle)",
            table.max_load.get_ref()
        ));
    }
    if let Some(d) = &table.data_bitrate {
        at.in_range(
            "bus.data_bitrate",
            d,
            (*table.bitrate.get_ref(), 8_000_000.0),
            "bit/s (CAN FD data phase: from bitrate to 8 M)",
        )?;
    }
    let report = bus_report(table, settings, db);
    if budget == BusBudget::Refuse && !report.fits() {
        return Err(at.at("bus.max_load", &table.max_load, report.refusal()));
    }
    Ok((report, warnings))
}

/// Checks every gain of `set` against the plant it runs on at `td_s`: a
/// shared gain against `vehicle` (its quarter car) and, when the vehicle
/// file has a `[full_car]` table, against the corner of each axle in
/// `runs_on` (a corner's own gain: its axle; the top-level one: the axles
/// of the corners without a gain of their own); each gain of a per-axle
/// set against that axle's corner of the full car
/// ([`Vehicle::axle_corner`]). Returns the spectral radius per axle
/// (front, rear) and the warnings, each saying whose gain it is unless it
/// is the top-level shared one; or the first error.
fn check_gain_set(
    set: &GainSet,
    vehicle: &Vehicle,
    td_s: f64,
    file: Option<&Path>,
    corner: Option<&str>,
    runs_on: &[Axle],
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
    // `text` as the gain of `axle` (None: the shared one) says it.
    let say = |axle: Option<Axle>, text: &str| {
        let label = whose(axle);
        if label.is_empty() {
            text.to_string()
        } else {
            format!("{label}: {text}")
        }
    };
    let mut radius = [0.0; 2];
    let mut warnings = Vec::new();
    for axle in Axle::BOTH {
        if matches!(set, GainSet::Shared(_)) && axle == Axle::Rear {
            radius[1] = radius[0];
            break;
        }
        let (gain, plant, table) = match set {
            GainSet::Shared(gain) => (&**gain, *vehicle, None),
            GainSet::PerAxle(gains) => {
                (gains.for_axle(axle), vehicle.axle_corner(axle), Some(axle))
            }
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
        if let Some(e) = check.errors.first() {
            let on = match set {
                GainSet::Shared(_) => String::new(),
                GainSet::PerAxle(_) => format!(
                    " (checked on the {} axle's corner of the full car)",
                    axle.name()
                ),
            };
            return Err(format!("{}{on}", say(table, e)));
        }
        warnings.extend(check.warnings.iter().map(|w| say(table, w)));
        radius[axle as usize] = check.spectral_radius;
    }
    // A shared gain is certified for the vehicle's quarter car but runs at
    // every corner: where the vehicle file describes the car (its
    // `[full_car]` table), it must also be stable on the corner of each
    // axle it runs on. Without the table the corner models would be the
    // default car's, not this vehicle's, so they are not judged.
    if let (GainSet::Shared(gain), Some(_)) = (set, vehicle.full_car) {
        for &axle in runs_on {
            let check = gain.check_against(&vehicle.axle_corner(axle), td_s);
            if let Some(e) = check.errors.first() {
                return Err(format!(
                    "{} (checked on the {} axle's corner of the vehicle file's [full_car], where the gain runs)",
                    say(None, e),
                    axle.name()
                ));
            }
        }
    }
    Ok((radius, warnings))
}

/// The setpoint signal of `command` carries `limits`: the minimum, the
/// maximum and the fail-safe current encode within the setpoint resolution,
/// and the maximum never above itself (rounding to the signal's steps is
/// monotonic, so no current within the limits encodes above the maximum).
pub fn check_setpoint_signal(command: &CommandLayout, limits: &Limits) -> Result<(), String> {
    let tolerance = *limits.setpoint_resolution_a.get_ref();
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
        (
            fits,
            command.decode(data.payload()).ok().map(|s| s.current_a),
        )
    };
    for (what, current) in [
        ("min_current_a", *limits.min_current_a.get_ref()),
        ("max_current_a", *limits.max_current_a.get_ref()),
        ("fail_safe_current_a", *limits.fail_safe_current_a.get_ref()),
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
    let (_, top) = encoded(*limits.max_current_a.get_ref());
    if top.is_some_and(|t| t > *limits.max_current_a.get_ref() + 1e-12) {
        return Err(format!(
            "max_current_a = {} A encodes as {} A, above the limit",
            *limits.max_current_a.get_ref(),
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

/// The worst-case budget of the schedule `settings` puts on the bus: each
/// corner's LVDT frame and setpoint per period, `ECU_STATUS` per status period.
fn bus_report(table: &BusTable, settings: &EcuSettings, db: &Database) -> BusReport {
    use crate::core::bus::{
        bus_budget, required_bitrates, schedule_at_period, shortest_control_period_s, BusBitrates,
        FrameSpec, MessageRate, ScheduledMessage,
    };
    let name_of = |id: u32| db.message_name(id);
    let mut names: Vec<(String, u32, u8, MessageRate)> = Vec::new();
    // The length on the wire is the DBC's: an authenticated message's
    // layout is cut to its authentic payload, its frame is not.
    let mut add = |id: u32, dlc: u8, rate: MessageRate| {
        let wire = db.message_by_id(id).map_or(dlc, |m| m.dlc);
        if !names.iter().any(|(_, i, _, _)| *i == id) {
            names.push((name_of(id), id, wire, rate));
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
    let (bitrate, data_bitrate) = table.bitrates();
    let max_load = *table.max_load.get_ref();
    let rates = BusBitrates::new(bitrate, data_bitrate);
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
    let ratio = data_bitrate.map_or(1.0, |d| d / bitrate);
    let needed = required_bitrates(&schedule, period_s, max_load, ratio).ok();
    BusReport {
        bitrate,
        data_bitrate,
        load,
        max_load,
        messages,
        shortest_period_ms: shortest_control_period_s(&schedule, rates, max_load)
            .ok()
            .map(|s| s * 1000.0),
        bitrate_needed: needed.map(|r| r.nominal_bitrate_bps),
        data_bitrate_needed: needed
            .filter(|_| data_bitrate.is_some())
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

    /// The shipped config `name` with its top-level `gain` set to `gain`.
    fn shipped_with_gain(name: &str, gain: &Path) -> (tempfile::TempDir, PathBuf) {
        shipped(name, |t| {
            t.replace(
                "gain = \"gain.toml\"",
                &format!("gain = \"{}\"", gain.display()),
            )
        })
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
            let (_d, path) = shipped_with_gain(name, &gains);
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
        let (_d, path) = shipped_with_gain("damper-ecu.toml", &gains);
        let err = LoadedConfig::load(&path).unwrap_err();
        assert_eq!(err.key.as_deref(), Some("gain"), "{err}");
        assert!(err.line.is_some(), "{err}");
        for word in ["[rear]", "unstable", "rear axle's corner"] {
            assert!(err.reason.contains(word), "{word}: {err}");
        }
    }

    #[test]
    fn a_shared_gain_unstable_on_an_axle_corner_of_the_vehicle_files_full_car_is_refused() {
        // The paper's K at 10 ms: stable on the paper's quarter car, unstable
        // on the front corner of Jazar's car. Judged only where the vehicle
        // file gives the car ([full_car]); at 1 ms it is stable there too.
        let dir = tempfile::tempdir().unwrap();
        let vehicle_text =
            std::fs::read_to_string(test_support::shipped_path("vehicle.toml")).unwrap();
        let with_car = dir.path().join("vehicle-full-car.toml");
        let table = toml::to_string(&crate::model::full_car::FullCarParams::jazar()).unwrap();
        std::fs::write(&with_car, format!("{vehicle_text}\n[full_car]\n{table}")).unwrap();
        let at = |period: &str, vehicle: Option<&Path>| {
            shipped("damper-ecu.toml", |t| {
                let t = t.replace("period_ms = 1.0", &format!("period_ms = {period}"));
                match vehicle {
                    Some(v) => t.replace(
                        "vehicle = \"vehicle.toml\"",
                        &format!("vehicle = \"{}\"", v.display()),
                    ),
                    None => t,
                }
            })
        };
        let (_d, path) = at("10.0", Some(&with_car));
        let err = LoadedConfig::load(&path).unwrap_err();
        assert_eq!(err.key.as_deref(), Some("gain"), "{err}");
        for word in ["unstable", "front axle's corner", "[full_car]"] {
            assert!(err.reason.contains(word), "{word}: {err}");
        }
        let (_d, path) = at("10.0", None);
        LoadedConfig::load(&path).expect("no [full_car]: the quarter car alone is judged");
        // The top-level gain is judged where it runs: with the front corners
        // on a gain of their own, on the rear corner only (unstable there
        // too at 10 ms, so still refused, now naming the rear).
        let (_d, path) = shipped("damper-ecu.toml", |t| {
            let t = t.replace("period_ms = 1.0", "period_ms = 10.0").replace(
                "vehicle = \"vehicle.toml\"",
                &format!("vehicle = \"{}\"", with_car.display()),
            );
            ["FL", "FR"].iter().fold(t, |t, c| {
                t.replace(
                    &format!("name = \"{c}\"\n"),
                    &format!("name = \"{c}\"\ninline_gain = [-200.0, 300.0]\n"),
                )
            })
        });
        let err = LoadedConfig::load(&path).unwrap_err();
        assert!(err.reason.contains("rear axle's corner"), "{err}");
        let (_d, path) = at("1.0", Some(&with_car));
        LoadedConfig::load(&path).expect("stable on both corners at 1 ms");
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
            crate::files::gain::GainSet::PerAxle(g) => *g,
            other => panic!("{other:?}"),
        };
        let swapped =
            crate::files::gain::GainSet::PerAxle(Box::new(crate::files::gain::AxleGains {
                front: shipped_gains.rear.clone(),
                rear: shipped_gains.front.clone(),
            }));
        let dir = tempfile::tempdir().unwrap();
        let gains = dir.path().join("swapped.toml");
        std::fs::write(&gains, swapped.to_toml()).unwrap();
        let (_d, path) = shipped_with_gain("damper-ecu.toml", &gains);
        let err = LoadedConfig::load(&path).unwrap_err();
        assert_eq!(err.key.as_deref(), Some("gain"), "{err}");
        for word in ["[front]", "designed for the rear axle's corner"] {
            assert!(err.reason.contains(word), "{word}: {err}");
        }
        // The shipped file as it is loads, each table on its own axle.
        let (_d, path) = shipped_with_gain(
            "damper-ecu.toml",
            &test_support::shipped_path("gain-axles.toml"),
        );
        LoadedConfig::load(&path).unwrap();
    }

    #[test]
    fn a_per_axle_gain_made_for_another_period_warns_once_per_axle() {
        let dir = tempfile::tempdir().unwrap();
        let gains = per_axle_gain(dir.path(), FRONT_K, REAR_K);
        let text = std::fs::read_to_string(&gains).unwrap();
        std::fs::write(&gains, text.replace("td_s = 0.001", "td_s = 0.002")).unwrap();
        let (_d, path) = shipped_with_gain("damper-ecu.toml", &gains);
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
    #[test]
    fn a_key_is_located_however_it_is_spelled() {
        // `[limits]` written as dotted keys at the top level.
        let dotted = |t: String| {
            t.replacen("[limits]\n", "", 1)
                .replacen("min_current_a =", "limits.min_current_a =", 1)
                .replacen("max_current_a =", "limits.max_current_a =", 1)
                .replacen("fail_safe_current_a =", "limits.fail_safe_current_a =", 1)
        };
        let (_d, path) = shipped("damper-ecu-per-corner.toml", dotted);
        LoadedConfig::load(&path).unwrap();
        // No spaces, a quoted key, a dotted key: each refusal names the
        // line where the value is written.
        for to in [
            "max_current_a=9",
            "\"max_current_a\" = 9",
            "limits.max_current_a = 9",
        ] {
            let (_d, path) = shipped("damper-ecu-per-corner.toml", |t| {
                let t = if to.starts_with("limits.") {
                    dotted(t)
                } else {
                    t
                };
                t.replacen("limits.max_current_a = 1.8", to, 1).replacen(
                    "max_current_a = 1.8",
                    to,
                    1,
                )
            });
            let text = std::fs::read_to_string(&path).unwrap();
            let err = LoadedConfig::load(&path).unwrap_err();
            assert_eq!(
                err.key.as_deref(),
                Some("limits.max_current_a"),
                "{to}: {err}"
            );
            let written = text.lines().position(|l| l == to).map(|i| i + 1);
            assert!(written.is_some(), "{to} not written: {text}");
            assert_eq!(err.line, written, "{to}: {err}");
        }
    }

    #[test]
    fn a_refused_default_is_located_at_its_tables_header() {
        // derive_rate at 10 ms: the default 100 Hz cut-off is above the
        // loop's 50 Hz Nyquist frequency.
        let (_d, path) = shipped("damper-ecu-per-corner.toml", |t| {
            t.replace("period_ms = 1.0", "period_ms = 10.0")
                .replace("derive_rate = false", "derive_rate = true")
                .replace("rate_filter_cutoff_hz = 100.0\n", "")
        });
        let err = LoadedConfig::load(&path).unwrap_err();
        assert_eq!(
            err.key.as_deref(),
            Some("plausibility.rate_filter_cutoff_hz"),
            "{err}"
        );
        assert_eq!(
            err.line,
            Some(line_after(&path, "[timing]", "[plausibility]")),
            "{err}"
        );
        // The bus budget refused at [bus] when max_load is its default.
        let (_d, path) = shipped("damper-ecu-per-corner.toml", |t| {
            t.replace("[limits]", "[bus]\nbitrate = 500_000\n\n[limits]")
        });
        let err = LoadedConfig::load(&path).unwrap_err();
        assert_eq!(err.key.as_deref(), Some("bus.max_load"), "{err}");
        assert_eq!(
            err.line,
            Some(line_after(&path, "log_level", "[bus]")),
            "{err}"
        );
    }

    #[test]
    fn an_unknown_controller_is_refused_at_its_key_with_the_names_it_may_be() {
        let (_d, path) = shipped("damper-ecu.toml", |t| {
            t.replace("controller = \"semi_active\"", "controller = \"activ`e\"")
        });
        let err = LoadedConfig::load(&path).unwrap_err();
        assert_eq!(err.key.as_deref(), Some("controller"), "{err}");
        assert_eq!(err.kind, crate::files::error::FileErrorKind::Invalid);
        assert_eq!(
            err.reason, "`activ`e`: expected \"semi_active\" or \"passive\"",
            "{err}"
        );
        assert!(err.line.is_some(), "{err}");
    }
}
