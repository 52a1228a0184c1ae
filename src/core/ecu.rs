//! The daemon's core: a sans-I/O state machine (after quinn-proto and str0m).
//! It is fed frames and the time, and returns the frames to send; it owns no
//! socket and reads no clock, so every behaviour (counters, CRC, timeouts,
//! fail-safe, recovery, status) is tested deterministically, and the tokio
//! shell (`shell::ecu`) only moves bytes.
//!
//! The per-frame path ([`Ecu::on_frame`]) does not allocate: layouts are
//! resolved from the DBC at start-up and outputs go into a fixed array.

use crate::core::codec::frame_crc;
use crate::core::contract::{
    fault, CommandLayout, CornerState, Frame, LvdtLayout, Mode, StatusLayout, MAX_CORNERS,
    MAX_PAYLOAD,
};
use crate::core::control::{Controller, Measurement};
use std::time::Duration;

/// What the counter and CRC checks make of one LVDT frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameCheck {
    /// Valid: the counter is one past the last frame's (or this is the first).
    Ok,
    /// The same counter as the last frame: dropped.
    Repeated,
    /// One to three frames missing: accepted.
    LostSome(u8),
    /// A jump of four or more: dropped, and the next frame is judged from it.
    WrongSequence,
    /// The CRC byte does not match the frame.
    WrongCrc,
    /// Not the DBC's length for this message.
    BadLength,
    /// Outside the plausibility limits (range, step, not finite).
    Implausible,
    /// Valid, but as old as the LVDT timeout or older when handled (judged by the
    /// kernel's receive timestamp): the suspension has moved on since, so it
    /// is counted and never turned into a setpoint.
    Stale,
}

/// Per-corner counters since start.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct CornerStats {
    /// Valid frames, including those after a small gap ([`FrameCheck::LostSome`]).
    pub frames_ok: u64,
    /// Frames dropped for repeating the last counter.
    pub repeated: u64,
    /// Valid frames that came after a gap of one to three frames.
    pub lost_some_events: u64,
    /// Frames missing in those gaps, summed.
    pub frames_lost: u64,
    /// Frames dropped for a counter jump too large to be a gap.
    pub wrong_sequence: u64,
    /// Frames dropped for a wrong CRC.
    pub wrong_crc: u64,
    /// Frames dropped for a length other than the DBC's.
    pub bad_length: u64,
    /// Frames dropped as implausible (range, step, not finite).
    pub implausible: u64,
    /// Valid frames older than the LVDT timeout when handled (after a stall).
    pub stale: u64,
    /// Times the corner left `Ok` for fail-safe (LVDT timeout or bus-off).
    pub timeouts: u64,
    /// Times the corner returned to `Ok` after `recovery_frames` valid frames
    /// (the first valid frame after start-up is not a recovery).
    pub recoveries: u64,
    /// Command frames sent with a controller setpoint.
    pub setpoints_sent: u64,
    /// Command frames sent at the fail-safe current.
    pub fail_safe_sent: u64,
    /// Shared command frames that repeated this corner's last setpoint
    /// because its fresh data was not there in time (the hold-off ran out).
    pub held_sent: u64,
    /// Controller setpoints outside `[min_current_a, max_current_a]` (clamped
    /// before sending).
    pub saturated: u64,
}

impl CornerStats {
    /// Counts one checked LVDT frame. The one place a check result becomes a
    /// counter, so a new kind of check cannot be forgotten here.
    pub fn record(&mut self, check: FrameCheck) {
        match check {
            FrameCheck::Ok => self.frames_ok += 1,
            FrameCheck::LostSome(n) => {
                self.frames_ok += 1;
                self.lost_some_events += 1;
                self.frames_lost += n as u64;
            }
            FrameCheck::Repeated => self.repeated += 1,
            FrameCheck::WrongSequence => self.wrong_sequence += 1,
            FrameCheck::WrongCrc => self.wrong_crc += 1,
            FrameCheck::BadLength => self.bad_length += 1,
            FrameCheck::Implausible => self.implausible += 1,
            FrameCheck::Stale => self.stale += 1,
        }
    }
}

/// Receive-to-send latency histogram: power-of-two microsecond buckets.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct LatencyHistogram {
    /// Bucket 0 counts 0 µs, bucket i ≥ 1 counts 2^(i−1) to 2^i − 1 µs; the
    /// last bucket also takes everything longer.
    pub buckets: [u64; 24],
    /// Samples recorded.
    pub count: u64,
    /// Largest sample, µs.
    pub max_us: u64,
}

impl LatencyHistogram {
    /// Records one sample, µs.
    pub fn record(&mut self, us: u64) {
        let bucket = (64 - us.leading_zeros()) as usize;
        self.buckets[bucket.min(self.buckets.len() - 1)] += 1;
        self.count += 1;
        self.max_us = self.max_us.max(us);
    }

    /// Upper edge (µs) of the bucket holding quantile `q`, never above the
    /// largest sample: a quantile is a bound on what was seen, and the
    /// bucket's edge alone would report more than the maximum.
    pub fn quantile_us(&self, q: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let target = (q * self.count as f64).ceil() as u64;
        let mut seen = 0;
        for (i, n) in self.buckets.iter().enumerate() {
            seen += n;
            if seen >= target.max(1) {
                // The last bucket also holds everything longer: its bound
                // is the maximum itself.
                if i == self.buckets.len() - 1 {
                    return self.max_us;
                }
                let edge = if i == 0 { 0 } else { (1u64 << i) - 1 };
                return edge.min(self.max_us);
            }
        }
        self.max_us
    }
}

/// Derives the deflection rate from successive deflections when the LVDT
/// sends none: a backward difference through a first-order low-pass
/// (`cutoff_hz`, default 100 Hz), which delays the rate by about
/// 1/(2π·fc) + Td/2 (≈ 2.1 ms at 100 Hz and 1 kHz).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateEstimator {
    /// Low-pass factor per update, T/(RC + T) with RC = 1/(2π·fc) and T the
    /// nominal period (fixed, whatever the actual spacing of frames).
    pub alpha: f64,
    last: Option<f64>,
    rate: f64,
}

impl RateEstimator {
    /// An estimator with cut-off `cutoff_hz`, Hz, for updates every
    /// `period_s` seconds (the nominal control period).
    pub fn new(cutoff_hz: f64, period_s: f64) -> Self {
        let rc = 1.0 / (std::f64::consts::TAU * cutoff_hz);
        RateEstimator {
            alpha: period_s / (rc + period_s),
            last: None,
            rate: 0.0,
        }
    }

    /// Takes a deflection, m, received `dt_s` seconds after the previous one
    /// and returns the filtered rate, m/s. The first update after a reset
    /// returns 0 (no difference yet); a `dt_s` ≤ 0 keeps the previous rate.
    pub fn update(&mut self, deflection_m: f64, dt_s: f64) -> f64 {
        if let Some(last) = self.last {
            if dt_s > 0.0 {
                let raw = (deflection_m - last) / dt_s;
                self.rate += self.alpha * (raw - self.rate);
            }
        }
        self.last = Some(deflection_m);
        self.rate
    }

    /// Forgets the history: the next update starts again from rate 0.
    pub fn reset(&mut self) {
        self.last = None;
        self.rate = 0.0;
    }

    /// This estimator's filter with the history of `other` (a reload that
    /// keeps a corner keeps what its rate has seen, never the old filter).
    pub fn with_history_of(self, other: &RateEstimator) -> Self {
        RateEstimator {
            alpha: self.alpha,
            last: other.last,
            rate: other.rate,
        }
    }
}

/// One corner's resolved configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CornerConfig {
    /// `FL`, `FR`, `RL` or `RR`.
    pub name: &'static str,
    /// Index into ECU_STATUS.State* (0 = FL … 3 = RR).
    pub position: usize,
    /// The corner's LVDT message.
    pub lvdt: LvdtLayout,
    /// The corner's damper command message.
    pub command: CommandLayout,
    /// The control law run on each valid frame of this corner while it is
    /// trusted (its own gain: one per axle or per corner, or the shared one).
    pub controller: Controller,
}

/// Everything the core needs, resolved and validated at start-up.
#[derive(Debug, Clone, PartialEq)]
pub struct EcuSettings {
    /// One to four corners, each position at most once.
    pub corners: Vec<CornerConfig>,
    /// The `ECU_STATUS` layout; `None`: no status frame is sent.
    pub status: Option<StatusLayout>,
    /// Lowest current ever commanded, A.
    pub min_current_a: f64,
    /// Highest current ever commanded, A.
    pub max_current_a: f64,
    /// Current commanded while a corner is not `Ok`, on shutdown, and in
    /// place of a non-finite setpoint, A.
    pub fail_safe_current_a: f64,
    /// Nominal control period (fail-safe frames are sent at this period).
    pub period: Duration,
    /// No valid LVDT frame for this long: the corner goes to fail-safe. A
    /// frame older than this when handled is stale.
    pub lvdt_timeout: Duration,
    /// Valid frames in a row needed to leave fail-safe.
    pub recovery_frames: u32,
    /// Period of the status frame.
    pub status_period: Duration,
    /// Longest wait, from the receive time of the data of the first fresh
    /// setpoint for a command message that carries several corners, for the
    /// fresh data of the others (their
    /// LVDT frames come in other messages): then the message goes with the
    /// last setpoint of the corners still missing. One-corner messages never wait.
    pub command_holdoff: Duration,
    /// Largest plausible |deflection|, m (half a signal step of tolerance).
    pub max_abs_deflection_m: f64,
    /// Largest plausible change of deflection between consecutive valid
    /// frames, m; checked only while the corner is `Ok`.
    pub max_deflection_step_m: f64,
    /// Rate derivation filter cut-off, used when the LVDT sends no rate.
    pub rate_filter_cutoff_hz: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct CornerRuntime {
    state: CornerState,
    /// When the last valid frame was received (kernel timestamp on the core's clock).
    last_valid_at: Option<Duration>,
    last_deflection_m: Option<f64>,
    valid_in_row: u32,
    next_fail_safe_at: Duration,
    /// A setpoint computed from fresh data and not yet sent.
    fresh: Option<(f64, Mode)>,
    /// The last setpoint sent for this corner, repeated when its command
    /// message goes out for another corner before this one has fresh data.
    held: (f64, Mode),
    rate: RateEstimator,
    stats: CornerStats,
}

impl CornerRuntime {
    /// The corner stops trusting its data at `now` (an LVDT timeout, or
    /// bus-off): a corner in `Ok` goes to `FailSafe` and counts a timeout,
    /// one still in `Startup` stays there (it has nothing to recover from),
    /// and either way it forgets its history and starts its fail-safe
    /// repeats at `now`; recovery needs `recovery_frames` valid frames.
    fn enter_fail_safe(&mut self, now: Duration) {
        if self.state == CornerState::Ok {
            self.stats.timeouts += 1;
        }
        if self.state != CornerState::Startup {
            self.state = CornerState::FailSafe;
        }
        self.valid_in_row = 0;
        self.last_deflection_m = None;
        self.rate.reset();
        self.next_fail_safe_at = now;
    }
}

/// One corner: its resolved layout, its running state and the messages it
/// is carried in, side by side so that a corner can never be configured
/// without state or the reverse.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Corner {
    config: CornerConfig,
    runtime: CornerRuntime,
    /// Index of its command message in [`Ecu::command_messages`].
    command_message: usize,
}

/// The corners one message carries (indices into the corners), a fixed
/// array so that handling a frame never allocates.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Carried {
    corners: [usize; MAX_CORNERS],
    len: usize,
}

impl Carried {
    fn push(&mut self, corner: usize) {
        if self.len < MAX_CORNERS {
            self.corners[self.len] = corner;
            self.len += 1;
        }
    }

    fn iter(&self) -> impl Iterator<Item = usize> + '_ {
        self.corners[..self.len].iter().copied()
    }
}

/// An LVDT message: one counter and one CRC for every corner it carries.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LvdtMessage {
    id: u32,
    carried: Carried,
    last_counter: Option<u8>,
}

/// A command message: one frame, one counter and one CRC for every corner
/// it carries.
#[derive(Debug, Clone, Copy, PartialEq)]
struct CommandMessage {
    id: u32,
    carried: Carried,
    tx_counter: u8,
    /// When the data of the first fresh setpoint of the frame being
    /// gathered was received (the kernel's stamp on the core's clock).
    gathering_since: Option<Duration>,
}

/// The frames one event produces, at most nine (a gathered command message
/// flushed and a fresh one per corner, and a status frame): a fixed array
/// the core owns and reuses, so handling a frame never allocates nor copies
/// its frames out.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct OutBuffer {
    frames: [Frame; 2 * MAX_CORNERS + 1],
    len: usize,
}

impl OutBuffer {
    fn push(&mut self, frame: Frame) {
        if self.len < self.frames.len() {
            self.frames[self.len] = frame;
            self.len += 1;
        }
    }
}

/// The frames one event of the core produces, in the order they are to be
/// sent: a view of the core's own buffer, valid until the core's next event.
#[must_use = "the core's frames (setpoints, fail-safe, status) must be sent"]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outgoing<'a> {
    frames: &'a [Frame],
}

impl<'a> Outgoing<'a> {
    /// The frames, in the order they are to be sent.
    pub fn frames(&self) -> &'a [Frame] {
        self.frames
    }

    /// `(id, payload)` of each frame.
    pub fn iter(&self) -> impl Iterator<Item = (u32, &'a [u8])> {
        self.frames.iter().map(|f| (f.id(), f.payload()))
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// No frame to send.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

/// Counters since the previous status frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct StatusWindow {
    faults: u8,
    dropped_crc: u64,
    dropped_sequence: u64,
    dropped_implausible: u64,
    worst_latency_us: u64,
}

impl StatusWindow {
    /// Counts one LVDT frame dropped by `check` (for the whole frame, or
    /// for one corner's data) into the status window: the one place a check
    /// becomes a fault bit and a dropped-frame count. Returns `false` for a
    /// check that keeps the frame.
    fn record_drop(&mut self, check: FrameCheck) -> bool {
        let bit = match check {
            FrameCheck::Ok | FrameCheck::LostSome(_) => return false,
            FrameCheck::Repeated | FrameCheck::WrongSequence => {
                self.dropped_sequence += 1;
                fault::SEQUENCE
            }
            FrameCheck::WrongCrc => {
                self.dropped_crc += 1;
                fault::CRC
            }
            FrameCheck::BadLength => fault::LENGTH,
            FrameCheck::Implausible => {
                self.dropped_implausible += 1;
                fault::IMPLAUSIBLE
            }
            FrameCheck::Stale => fault::TIMEOUT,
        };
        self.faults |= bit;
        true
    }
}

/// Error frames the kernel reported, per kind, since start.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct BusErrorCounts {
    /// Error frames received, whatever they said.
    pub error_frames: u64,
    /// The controller went bus-off.
    pub bus_off: u64,
    /// The controller became error-passive (receive or transmit).
    pub error_passive: u64,
    /// The controller reached the error-warning level.
    pub error_warning: u64,
    /// A frame we sent was not acknowledged (nobody else on the bus).
    pub no_ack: u64,
    /// The controller was restarted after bus-off.
    pub restarted: u64,
    /// Back to error-active.
    pub back_to_active: u64,
    /// Protocol violations, transceiver faults, overflows, lost arbitration, other.
    pub other: u64,
}

/// What the bus controller's state is, as error frames have told it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub enum BusState {
    /// No error frame says otherwise.
    #[default]
    ErrorActive = 0,
    /// Error counters above 96.
    ErrorWarning = 1,
    /// Error counters above 127: the controller only sends passive error flags.
    ErrorPassive = 2,
    /// Error counter above 255: the controller has left the bus.
    BusOff = 3,
}

/// What the shell should do after an error frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusAction {
    /// Nothing beyond counting.
    None,
    /// The controller has recovered from bus-off: reopen the interface so the
    /// socket starts clean, and send fail-safe until data is trusted again.
    Reopen,
}

impl EcuSettings {
    /// Every corner runs `controller` (a study of another law, or a replay
    /// with another gain).
    pub fn set_controller(&mut self, controller: Controller) {
        for corner in self.corners.iter_mut() {
            corner.controller = controller;
        }
    }

    /// The control law of the corner at `position` (0 = FL … 3 = RR), if
    /// it is configured.
    pub fn controller_at(&self, position: usize) -> Option<&Controller> {
        self.corners
            .iter()
            .find(|c| c.position == position)
            .map(|c| &c.controller)
    }
}

/// The daemon's state machine.
#[derive(Debug, Clone)]
pub struct Ecu {
    settings: EcuSettings,
    /// When the core started: a corner still without its first frame one
    /// LVDT timeout later is taken as dead and holds no shared frame up.
    started_at: Duration,
    corners: Vec<Corner>,
    lvdt_messages: Vec<LvdtMessage>,
    command_messages: Vec<CommandMessage>,
    next_status_at: Duration,
    status_counter: u8,
    window: StatusWindow,
    bus_state: BusState,
    /// The receive-to-send latency since the last
    /// [`Ecu::take_latency_window`]: one outlier (a stall, a clock step)
    /// marks one stats period, not the process's life.
    latency_window: LatencyHistogram,
    stats: EcuStats,
    /// The frames of the event being handled, returned as [`Outgoing`].
    out: OutBuffer,
}

/// The core's counters since start, beside each corner's
/// ([`Ecu::corner_stats`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct EcuStats {
    /// Receive-to-send latency of handled frames.
    pub latency: LatencyHistogram,
    /// Periods skipped because their deadline (a fail-safe repeat of a
    /// command message, a status frame) was handled a period or more late:
    /// the cadence restarts from then, nothing is sent in a burst to catch up.
    pub missed_deadlines: u64,
    /// Error frames per kind.
    pub bus_errors: BusErrorCounts,
    /// Sends that failed.
    pub tx_errors: u64,
    /// Frames on ids no corner listens to (the kernel filter should make this 0).
    pub unknown_frames: u64,
}

impl Ecu {
    /// A new core at time `now`. Every corner starts in
    /// [`CornerState::Startup`] (fail-safe setpoints, reported as fail-safe):
    /// nothing is known about the suspension until valid LVDT frames arrive.
    /// Corners whose layouts name the same message id share that message.
    pub fn new(settings: EcuSettings, now: Duration) -> Self {
        let period_s = settings.period.as_secs_f64();
        let mut lvdt_messages: Vec<LvdtMessage> = Vec::with_capacity(MAX_CORNERS);
        let mut command_messages: Vec<CommandMessage> = Vec::with_capacity(MAX_CORNERS);
        let mut corners = Vec::with_capacity(settings.corners.len());
        for (index, &config) in settings.corners.iter().enumerate() {
            let lvdt_message = match lvdt_messages.iter().position(|m| m.id == config.lvdt.id) {
                Some(i) => i,
                None => {
                    lvdt_messages.push(LvdtMessage {
                        id: config.lvdt.id,
                        carried: Carried::default(),
                        last_counter: None,
                    });
                    lvdt_messages.len() - 1
                }
            };
            lvdt_messages[lvdt_message].carried.push(index);
            let command_message = match command_messages
                .iter()
                .position(|m| m.id == config.command.id)
            {
                Some(i) => i,
                None => {
                    command_messages.push(CommandMessage {
                        id: config.command.id,
                        carried: Carried::default(),
                        tx_counter: 0,
                        gathering_since: None,
                    });
                    command_messages.len() - 1
                }
            };
            command_messages[command_message].carried.push(index);
            corners.push(Corner {
                config,
                runtime: CornerRuntime {
                    state: CornerState::Startup,
                    last_valid_at: None,
                    last_deflection_m: None,
                    valid_in_row: 0,
                    next_fail_safe_at: now,
                    fresh: None,
                    held: (settings.fail_safe_current_a, Mode::FailSafe),
                    rate: RateEstimator::new(settings.rate_filter_cutoff_hz, period_s),
                    stats: CornerStats::default(),
                },
                command_message,
            });
        }
        Ecu {
            started_at: now,
            next_status_at: now.saturating_add(settings.status_period),
            settings,
            corners,
            lvdt_messages,
            command_messages,
            status_counter: 0,
            window: StatusWindow::default(),
            bus_state: BusState::ErrorActive,
            latency_window: LatencyHistogram::default(),
            stats: EcuStats::default(),
            out: OutBuffer::default(),
        }
    }

    /// The core's counters since start.
    pub fn stats(&self) -> EcuStats {
        self.stats
    }

    /// The settings the core runs with.
    pub fn settings(&self) -> &EcuSettings {
        &self.settings
    }

    /// The bus state error frames have reported.
    pub fn bus_state(&self) -> BusState {
        self.bus_state
    }

    /// Starts the periodic schedule at `now`: every corner's fail-safe
    /// frame is due at once and the status one period later, as if the
    /// core had been made now. The shell calls it when its first socket
    /// opens: what start-up takes before that (threads, key and state
    /// files, the socket itself) is not a period the bus missed, and
    /// `missed_deadlines` counts only periods a running loop let pass.
    /// Before the first [`Ecu::on_timer`] only; later, the schedule runs on.
    pub fn start_schedule(&mut self, now: Duration) {
        for corner in &mut self.corners {
            corner.runtime.next_fail_safe_at = now;
        }
        self.next_status_at = now.saturating_add(self.settings.status_period);
    }

    /// Replaces the settings (SIGHUP reload) keeping counters, the state of
    /// corners that still exist and the counters of messages that still
    /// exist: an already-validated config cannot fail here.
    ///
    /// Where the timing is unchanged the running deadlines stay (the status
    /// frame and each corner's fail-safe repeat keep their cadence, however
    /// often the daemon is reloaded). Returns the frames to send on the bus
    /// the old settings used, before the new ones take over: fail-safe, once,
    /// on every command message the new settings no longer send, so that no
    /// damper driver is left with a semi-active setpoint as the last word.
    #[must_use = "the fail-safe frames on the command messages left behind must be sent"]
    pub fn reconfigure(&mut self, settings: EcuSettings, now: Duration) -> Outgoing<'_> {
        let mut leaving = self.clone();
        leaving.out.len = 0;
        for index in 0..leaving.command_messages.len() {
            let id = leaving.command_messages[index].id;
            if settings.corners.iter().all(|c| c.command.id != id) {
                for c in leaving.command_messages[index].carried.iter() {
                    leaving.corners[c].runtime.state = CornerState::FailSafe;
                }
                leaving.send_command(index, None);
            }
        }
        let period_kept = settings.period == self.settings.period;
        let status_kept = settings.status_period == self.settings.status_period
            && settings.status.map(|s| s.id) == self.settings.status.map(|s| s.id);
        let mut fresh = Ecu::new(settings, now);
        fresh.started_at = self.started_at;
        for new in fresh.corners.iter_mut() {
            if let Some(old) = self
                .corners
                .iter()
                .find(|c| c.config.position == new.config.position)
            {
                // A setpoint of another control law (another gain, or
                // another kind of controller) is not repeated as this
                // one's: the corner is held at fail-safe until fresh.
                let controller_changed = new.config.controller != old.config.controller;
                let (new, old) = (&mut new.runtime, &old.runtime);
                new.stats = old.stats;
                new.state = old.state;
                new.last_valid_at = old.last_valid_at;
                new.last_deflection_m = old.last_deflection_m;
                new.valid_in_row = old.valid_in_row;
                new.rate = new.rate.with_history_of(&old.rate);
                if period_kept {
                    new.next_fail_safe_at = old.next_fail_safe_at;
                }
                if !controller_changed {
                    new.held = old.held;
                }
            }
        }
        for new in fresh.lvdt_messages.iter_mut() {
            if let Some(old) = self.lvdt_messages.iter().find(|m| m.id == new.id) {
                new.last_counter = old.last_counter;
            }
        }
        for new in fresh.command_messages.iter_mut() {
            if let Some(old) = self.command_messages.iter().find(|m| m.id == new.id) {
                new.tx_counter = old.tx_counter;
            }
        }
        if status_kept {
            fresh.next_status_at = self.next_status_at;
            fresh.status_counter = self.status_counter;
            fresh.window = self.window;
        }
        fresh.latency_window = self.latency_window;
        fresh.stats = self.stats;
        fresh.bus_state = self.bus_state;
        fresh.out = leaving.out;
        *self = fresh;
        self.outgoing()
    }

    /// The frames of the event just handled.
    fn outgoing(&self) -> Outgoing<'_> {
        Outgoing {
            frames: &self.out.frames[..self.out.len],
        }
    }

    /// The ids the kernel filter should let through: each LVDT message once.
    pub fn rx_ids(&self) -> impl Iterator<Item = u32> + '_ {
        self.lvdt_messages.iter().map(|m| m.id)
    }

    /// Name, state and counters of each configured corner.
    pub fn corner_stats(
        &self,
    ) -> impl Iterator<Item = (&'static str, CornerState, CornerStats)> + '_ {
        self.corners
            .iter()
            .map(|c| (c.config.name, c.runtime.state, c.runtime.stats))
    }

    /// The total number of error frames received.
    pub fn error_frames(&self) -> u64 {
        self.stats.bus_errors.error_frames
    }

    /// A CAN error frame (`can_id` with CAN_ERR_FLAG, its 8 data bytes) was
    /// received. Counted per kind; bus-off puts every corner in fail-safe (the
    /// controller is off the bus: the drivers fall back on their own, and
    /// nothing we computed before is trusted after), and the restart after
    /// bus-off asks the shell to reopen the interface.
    #[must_use = "a restart after bus-off asks for the interface to be reopened"]
    pub fn on_error_frame(&mut self, now: Duration, can_id: u32, data: &[u8]) -> BusAction {
        use crate::core::can_error::{decode_error_frame, CanErrorKind as K};
        self.stats.bus_errors.error_frames += 1;
        self.window.faults |= fault::BUS_ERROR;
        let Some(decoded) = decode_error_frame(can_id | crate::core::can_error::CAN_ERR_FLAG, data)
        else {
            self.stats.bus_errors.other += 1;
            return BusAction::None;
        };
        let was_bus_off = self.bus_state == BusState::BusOff;
        for kind in decoded.kinds.iter() {
            match kind {
                K::BusOff => self.stats.bus_errors.bus_off += 1,
                K::ErrorPassiveRx | K::ErrorPassiveTx => self.stats.bus_errors.error_passive += 1,
                K::ErrorWarningRx | K::ErrorWarningTx => self.stats.bus_errors.error_warning += 1,
                K::NoAck => self.stats.bus_errors.no_ack += 1,
                K::Restarted => self.stats.bus_errors.restarted += 1,
                K::BackToErrorActive => self.stats.bus_errors.back_to_active += 1,
                _ => self.stats.bus_errors.other += 1,
            }
        }
        if decoded.counts_as_bus_off() {
            self.bus_state = BusState::BusOff;
            self.window.faults |= fault::BUS_OFF;
            for corner in self.corners.iter_mut() {
                corner.runtime.enter_fail_safe(now);
                corner.runtime.fresh = None;
            }
            for m in self.command_messages.iter_mut() {
                m.gathering_since = None;
            }
            return BusAction::None;
        }
        if decoded.is_recovery() {
            self.bus_state = BusState::ErrorActive;
            return if was_bus_off {
                BusAction::Reopen
            } else {
                BusAction::None
            };
        }
        if decoded.kinds.is_error_passive() {
            self.bus_state = self.bus_state.max_with(BusState::ErrorPassive);
        } else if decoded.kinds.is_error_warning() {
            self.bus_state = self.bus_state.max_with(BusState::ErrorWarning);
        }
        BusAction::None
    }

    /// A send failed (interface down, buffer full).
    pub fn on_tx_error(&mut self) {
        self.stats.tx_errors += 1;
        self.window.faults |= fault::TX_ERROR;
    }

    /// Receive-to-send latency of one handled frame, µs.
    pub fn record_latency(&mut self, us: u64) {
        self.stats.latency.record(us);
        self.latency_window.record(us);
        self.window.worst_latency_us = self.window.worst_latency_us.max(us);
    }

    /// The latency histogram since the previous call, which starts a new
    /// one (the stats log reports each period's own figures).
    pub fn take_latency_window(&mut self) -> LatencyHistogram {
        std::mem::take(&mut self.latency_window)
    }

    /// The earliest time at which [`Ecu::on_timer`] has something to do.
    pub fn next_deadline(&self) -> Duration {
        let mut deadline = self.next_status_at;
        for c in &self.corners {
            let rt = &c.runtime;
            let due = match (rt.state, rt.last_valid_at) {
                (CornerState::Ok, Some(at)) => at.saturating_add(self.settings.lvdt_timeout),
                _ => rt.next_fail_safe_at,
            };
            deadline = deadline.min(due);
        }
        for m in &self.command_messages {
            if let Some(since) = m.gathering_since {
                deadline = deadline.min(since.saturating_add(self.settings.command_holdoff));
            }
        }
        deadline
    }

    /// Sends command message `index` once, for every corner it carries: a
    /// corner in `Ok` with its fresh setpoint (or, if it has none yet, the
    /// one it was last sent), any other corner the fail-safe current; the
    /// corners it carried at fail-safe have their next repeat at
    /// `next_fail_safe` (unchanged with `None`), so the corners of one
    /// message share one cadence and the message goes once per period, not
    /// once per corner.
    fn send_command(&mut self, index: usize, next_fail_safe: Option<Duration>) {
        let settings = &self.settings;
        let message = &mut self.command_messages[index];
        let mut data = [0u8; MAX_PAYLOAD];
        let mut layout = None;
        for corner_index in message.carried.iter() {
            let corner = &mut self.corners[corner_index];
            let rt = &mut corner.runtime;
            let (current_a, mode) = if rt.state == CornerState::Ok {
                match rt.fresh.take() {
                    Some(fresh) => {
                        rt.stats.setpoints_sent += 1;
                        fresh
                    }
                    None => {
                        rt.stats.held_sent += 1;
                        rt.held
                    }
                }
            } else {
                rt.fresh = None;
                rt.stats.fail_safe_sent += 1;
                if let Some(next) = next_fail_safe {
                    rt.next_fail_safe_at = next;
                }
                (settings.fail_safe_current_a, Mode::FailSafe)
            };
            // The last line of defence: whatever the controller or the config
            // produced, the bus only ever sees a current inside the limits.
            let safe = if current_a.is_finite() {
                current_a.clamp(settings.min_current_a, settings.max_current_a)
            } else {
                settings.fail_safe_current_a
            };
            corner.config.command.write_signals(safe, mode, &mut data);
            rt.held = (safe, mode);
            layout = Some(corner.config.command);
        }
        let Some(layout) = layout else {
            return;
        };
        layout.seal(message.tx_counter, &mut data);
        message.tx_counter = (message.tx_counter + 1) & 0xF;
        message.gathering_since = None;
        self.out
            .push(Frame::from_buffer(layout.id, data, layout.dlc));
    }

    /// Whether every corner of command message `index` that is `Ok`, or
    /// still waiting for its first frame, has a fresh setpoint, and one at
    /// least does: the frame is complete. (A corner in fail-safe or
    /// recovering holds nobody up: it gets the fail-safe current.)
    fn command_complete(&self, index: usize, now: Duration) -> bool {
        let startup_over = now >= self.started_at.saturating_add(self.settings.lvdt_timeout);
        let mut any_fresh = false;
        for c in self.command_messages[index].carried.iter() {
            let rt = &self.corners[c].runtime;
            any_fresh |= rt.fresh.is_some();
            let waited_for = match rt.state {
                CornerState::Ok => true,
                CornerState::Startup => !startup_over,
                CornerState::FailSafe | CornerState::Recovering => false,
            };
            if waited_for && rt.fresh.is_none() {
                return false;
            }
        }
        any_fresh
    }

    /// Handles one frame received and handled at `now`; see
    /// [`Ecu::on_frame_received`].
    #[must_use = "the command frames to send"]
    pub fn on_frame(&mut self, now: Duration, id: u32, data: &[u8]) -> Outgoing<'_> {
        self.on_frame_received(now, now, id, data)
    }

    /// Handles one frame that the kernel received at `received_at` and that
    /// is handled at `now` (both on the core's clock); returns what to send
    /// at once. A frame older than the LVDT timeout is stale: counted, and
    /// never turned into a setpoint, since the suspension has moved on.
    ///
    /// The frame's length, CRC, counter and age are checked once for the
    /// message, and a frame that fails them is dropped for every corner it
    /// carries; plausibility is checked per corner (a CRC-correct frame with
    /// one implausible deflection is a sensor fault of that corner). A
    /// command message is sent as soon as every `Ok` corner it carries has
    /// fresh data, so one setpoint frame answers each period even when its
    /// corners' data comes in several LVDT messages; if some never comes,
    /// [`EcuSettings::command_holdoff`] after the first the timer sends it.
    #[must_use = "the command frames to send"]
    pub fn on_frame_received(
        &mut self,
        now: Duration,
        received_at: Duration,
        id: u32,
        data: &[u8],
    ) -> Outgoing<'_> {
        self.out.len = 0;
        let Some(message_index) = self.lvdt_messages.iter().position(|m| m.id == id) else {
            self.stats.unknown_frames += 1;
            return self.outgoing();
        };
        let received_at = received_at.min(now);
        let stale = now.saturating_sub(received_at) >= self.settings.lvdt_timeout;
        let check = self.check_message(message_index, data, stale);
        let carried = self.lvdt_messages[message_index].carried;
        if self.window.record_drop(check) {
            for c in carried.iter() {
                self.corners[c].runtime.stats.record(check);
            }
            return self.outgoing();
        }
        // A corner with a setpoint still unsent (its message is being
        // gathered and this is its next frame): the gathered frame goes
        // first, so no fresh setpoint is ever dropped unsent.
        let mut flush = [false; MAX_CORNERS];
        for c in carried.iter() {
            let corner = &self.corners[c];
            if corner.runtime.fresh.is_some() {
                flush[corner.command_message] = true;
            }
        }
        for (index, _) in flush.iter().enumerate().filter(|(_, f)| **f) {
            self.send_command(index, Some(now.saturating_add(self.settings.period)));
        }
        let mut touched = [false; MAX_CORNERS];
        for corner_index in carried.iter() {
            if self.on_corner_data(corner_index, received_at, data, check) {
                touched[self.corners[corner_index].command_message] = true;
            }
        }
        for (index, _) in touched.iter().enumerate().filter(|(_, t)| **t) {
            if self.command_complete(index, now) {
                self.send_command(index, Some(now.saturating_add(self.settings.period)));
            } else {
                // The hold-off runs from when the first data arrived, not
                // from when the loop got to it: a frame handled late does
                // not add its lateness to the wait, and the decision depends
                // on the receive stamps alone (which a candump log holds).
                let message = &mut self.command_messages[index];
                message.gathering_since.get_or_insert(received_at);
            }
        }
        self.outgoing()
    }

    /// One corner's data in a frame that passed the message checks:
    /// plausibility, the corner's state machine and, if the corner is `Ok`,
    /// the control law. Returns whether a fresh setpoint was computed.
    fn on_corner_data(
        &mut self,
        corner_index: usize,
        received_at: Duration,
        data: &[u8],
        check: FrameCheck,
    ) -> bool {
        let settings = &self.settings;
        let corner = &mut self.corners[corner_index];
        let layout = corner.config.lvdt;
        let rt = &mut corner.runtime;
        let deflection = layout.deflection.decode(data);
        let sent_rate = layout.deflection_rate.map_or(0.0, |c| c.decode(data));
        let step_ok = rt
            .last_deflection_m
            .is_none_or(|last| (deflection - last).abs() <= settings.max_deflection_step_m)
            || rt.state != CornerState::Ok;
        if !deflection.is_finite()
            || !sent_rate.is_finite()
            // Half a step of tolerance: a limit written in metres must accept
            // the frame value that encodes it (15000 × 1e-5 ≠ 0.15 exactly).
            || deflection.abs() > settings.max_abs_deflection_m + 0.5 * layout.deflection.resolution()
            || !step_ok
        {
            rt.stats.record(FrameCheck::Implausible);
            self.window.record_drop(FrameCheck::Implausible);
            return false;
        }
        rt.stats.record(check);
        let period_s = settings.period.as_secs_f64();
        let rate = match &layout.deflection_rate {
            Some(_) => sent_rate,
            None => {
                let dt = rt
                    .last_valid_at
                    .map_or(period_s, |t| received_at.saturating_sub(t).as_secs_f64());
                rt.rate.update(deflection, dt)
            }
        };
        rt.last_valid_at = Some(received_at);
        rt.last_deflection_m = Some(deflection);
        match rt.state {
            CornerState::Ok => {}
            CornerState::Startup => rt.state = CornerState::Ok,
            CornerState::FailSafe | CornerState::Recovering => {
                rt.valid_in_row += 1;
                if rt.valid_in_row >= settings.recovery_frames {
                    rt.state = CornerState::Ok;
                    rt.stats.recoveries += 1;
                } else {
                    rt.state = CornerState::Recovering;
                }
            }
        }
        if rt.state != CornerState::Ok {
            // Recovering: data is valid again but not yet trusted; the
            // fail-safe setpoint keeps coming at the nominal period.
            return false;
        }
        let y = Measurement {
            deflection_m: deflection,
            deflection_rate_mps: rate,
            body_velocity_mps: None,
        };
        let control = corner.config.controller.step(&y);
        let mode = match corner.config.controller {
            Controller::Passive { .. } => Mode::Passive,
            _ => Mode::SemiActive,
        };
        let current = control.current_a();
        if current < settings.min_current_a || current > settings.max_current_a {
            rt.stats.saturated += 1;
        }
        rt.fresh = Some((current, mode));
        true
    }

    /// The checks of a whole LVDT frame: length, CRC, counter, age.
    fn check_message(&mut self, message_index: usize, data: &[u8], stale: bool) -> FrameCheck {
        let message = &mut self.lvdt_messages[message_index];
        let layout = self.corners[message.carried.corners[0]].config.lvdt;
        if data.len() != layout.dlc as usize {
            return FrameCheck::BadLength;
        }
        if frame_crc(layout.id, data, layout.crc.first_byte()) as u64 != layout.crc.raw(data) {
            return FrameCheck::WrongCrc;
        }
        let counter = layout.counter.raw(data) as u8 & 0xF;
        let verdict = match message.last_counter {
            None => FrameCheck::Ok,
            Some(last) => match counter.wrapping_sub(last) & 0xF {
                0 => FrameCheck::Repeated,
                1 => FrameCheck::Ok,
                n @ 2..=4 => FrameCheck::LostSome(n - 1),
                _ => FrameCheck::WrongSequence,
            },
        };
        if verdict != FrameCheck::Repeated {
            message.last_counter = Some(counter);
        }
        if !matches!(verdict, FrameCheck::Ok | FrameCheck::LostSome(_)) {
            return verdict;
        }
        if stale {
            // The counter is followed (the sequence stays in step), nothing else.
            return FrameCheck::Stale;
        }
        verdict
    }

    /// Timeouts, fail-safe repeats, command messages whose hold-off has run
    /// out and the status frame, at time `now`.
    #[must_use = "the frames to send: fail-safe repeats, held-off commands and the status frame"]
    pub fn on_timer(&mut self, now: Duration) -> Outgoing<'_> {
        self.out.len = 0;
        let timeout = self.settings.lvdt_timeout;
        let period = self.settings.period;
        let mut due = [false; MAX_CORNERS];
        // Per command message, the cadence of its fail-safe repeats: the
        // latest next repeat of its corners that were due.
        let mut cadence: [Option<Duration>; MAX_CORNERS] = [None; MAX_CORNERS];
        let mut skipped_periods = [0u64; MAX_CORNERS];
        for corner in self.corners.iter_mut() {
            let rt = &mut corner.runtime;
            if rt.state == CornerState::Ok
                && rt
                    .last_valid_at
                    .is_some_and(|t| now >= t.saturating_add(timeout))
            {
                rt.enter_fail_safe(now);
                self.window.faults |= fault::TIMEOUT;
            }
            if rt.state != CornerState::Ok && now >= rt.next_fail_safe_at {
                // Keep a steady cadence (the next repeat is the last plus the
                // period, never now plus the period); a repeat handled a
                // whole period late restarts from now and is counted,
                // rather than sent again at once to catch up.
                let next = rt.next_fail_safe_at.saturating_add(period);
                rt.next_fail_safe_at = if next <= now {
                    // The repeats between are skipped: counted once per
                    // message (its corners share the frame).
                    let skipped = periods_between(rt.next_fail_safe_at, now, period);
                    let late = &mut skipped_periods[corner.command_message];
                    *late = (*late).max(skipped);
                    now.saturating_add(period)
                } else {
                    next
                };
                // A recovering corner whose data stopped again is back to plain fail-safe.
                if rt.state == CornerState::Recovering
                    && rt
                        .last_valid_at
                        .is_some_and(|t| now >= t.saturating_add(timeout))
                {
                    rt.state = CornerState::FailSafe;
                    rt.valid_in_row = 0;
                }
                due[corner.command_message] = true;
                let c = &mut cadence[corner.command_message];
                *c = Some(c.map_or(rt.next_fail_safe_at, |t| t.max(rt.next_fail_safe_at)));
            }
        }
        self.stats.missed_deadlines += skipped_periods.iter().sum::<u64>();
        let holdoff = self.settings.command_holdoff;
        for (index, message) in self.command_messages.iter().enumerate() {
            // A frame is being gathered: it goes when complete or when the
            // hold-off runs out, carrying the fail-safe current of the
            // corners that are due one, so a fail-safe repeat never sends
            // the gathered setpoints half-complete.
            if let Some(since) = message.gathering_since {
                due[index] = now >= since.saturating_add(holdoff);
            }
        }
        for index in 0..self.command_messages.len() {
            if due[index] {
                let next = cadence[index].unwrap_or(now.saturating_add(period));
                self.send_command(index, Some(next));
            }
        }
        if now >= self.next_status_at {
            self.next_status_at = self
                .next_status_at
                .saturating_add(self.settings.status_period);
            if self.next_status_at <= now {
                self.stats.missed_deadlines += periods_between(
                    self.next_status_at
                        .saturating_sub(self.settings.status_period),
                    now,
                    self.settings.status_period,
                );
                self.next_status_at = now.saturating_add(self.settings.status_period);
            }
            if let Some(frame) = self.status_frame() {
                self.out.push(frame);
            }
        }
        self.outgoing()
    }

    fn status_frame(&mut self) -> Option<Frame> {
        let layout = self.settings.status?;
        let mut data = [0u8; MAX_PAYLOAD];
        for c in &self.corners {
            if let Some(codec) = layout.states[c.config.position] {
                // Startup is reported as fail-safe: that is what the bus sees.
                let state = if c.runtime.state == CornerState::Startup {
                    CornerState::FailSafe
                } else {
                    c.runtime.state
                };
                codec.write_raw(state as u64, &mut data);
            }
        }
        let w = std::mem::take(&mut self.window);
        layout.fault_bits.write_raw(w.faults as u64, &mut data);
        layout
            .dropped_crc
            .encode(w.dropped_crc.min(255) as f64, &mut data);
        layout
            .dropped_sequence
            .encode(w.dropped_sequence.min(255) as f64, &mut data);
        layout
            .dropped_implausible
            .encode(w.dropped_implausible.min(255) as f64, &mut data);
        layout
            .worst_latency_us
            .encode(w.worst_latency_us.min(65_535) as f64, &mut data);
        if let Some(bus_state) = layout.bus_state {
            bus_state.write_raw(self.bus_state as u64, &mut data);
        }
        layout
            .counter
            .write_raw(self.status_counter as u64, &mut data);
        self.status_counter = (self.status_counter + 1) & 0xF;
        Some(Frame::from_buffer(layout.id, data, layout.dlc))
    }

    /// Fail-safe on every corner at once (shutdown, or a fault of the
    /// process): each command message once, every corner at fail-safe.
    #[must_use = "the fail-safe frames must be sent"]
    pub fn fail_safe_all(&mut self) -> Outgoing<'_> {
        self.out.len = 0;
        for corner in self.corners.iter_mut() {
            corner.runtime.state = CornerState::FailSafe;
        }
        for index in 0..self.command_messages.len() {
            self.send_command(index, None);
        }
        self.outgoing()
    }
}

/// Whole periods from the deadline `due` (handled at `now`) that were
/// skipped: the deadlines after `due` up to `now`.
fn periods_between(due: Duration, now: Duration, period: Duration) -> u64 {
    let period = period.as_nanos().max(1);
    (now.saturating_sub(due).as_nanos() / period) as u64
}

impl BusState {
    fn max_with(self, other: BusState) -> BusState {
        if (other as u8) > (self as u8) {
            other
        } else {
            self
        }
    }
}

/// The core's settings from a shipped configuration (`config/NAME`), for
/// the tests of every module below.
#[cfg(test)]
fn shipped_settings(name: &str) -> EcuSettings {
    crate::files::config::test_support::load_shipped(name).settings
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    fn settings() -> EcuSettings {
        super::shipped_settings("damper-ecu-per-corner.toml")
    }

    fn one_corner() -> EcuSettings {
        let mut s = settings();
        s.corners.truncate(1);
        s
    }

    fn lvdt(s: &EcuSettings, deflection: f64, rate: f64, counter: u8) -> Vec<u8> {
        let layout = s.corners[0].lvdt;
        layout.encode(deflection, rate, counter).payload().to_vec()
    }

    fn commands(s: &EcuSettings, out: &Outgoing) -> Vec<(f64, Mode)> {
        let layout = s.corners[0].command;
        out.iter()
            .filter(|(id, _)| *id == layout.id)
            .map(|(_, d)| {
                let setpoint = layout.decode(d).expect("valid CRC");
                (setpoint.current_a, setpoint.mode)
            })
            .collect()
    }

    #[test]
    fn a_reload_keeps_the_status_and_fail_safe_cadence() {
        let s = settings();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        let mut statuses = Vec::new();
        let mut fail_safe_at = Vec::new();
        let status_id = s.status.unwrap().id;
        let fl = s.corners[0].command.id;
        // Every 1 ms for 350 ms, with a reload of the same settings every
        // 7.5 ms, each half-way between two repeats.
        for step in 0..=700u64 {
            let now = Duration::from_micros(500 * step);
            if step % 15 == 7 {
                let left = ecu.reconfigure(s.clone(), now);
                assert!(left.is_empty(), "no command message was left");
            }
            for (id, _) in ecu.on_timer(now).iter() {
                if id == status_id {
                    statuses.push(now);
                }
                if id == fl {
                    fail_safe_at.push(now);
                }
            }
        }
        assert_eq!(
            statuses,
            [100, 200, 300].map(Duration::from_millis).to_vec(),
            "ECU_STATUS at its period, whatever the reloads"
        );
        let gaps: Vec<Duration> = fail_safe_at.windows(2).map(|w| w[1] - w[0]).collect();
        assert!(gaps.iter().all(|g| *g == MS), "fail-safe gaps {gaps:?}");
        assert_eq!(ecu.stats().missed_deadlines, 0);
    }

    #[test]
    fn a_reload_with_another_rate_cutoff_filters_with_the_new_one() {
        let mut s = one_corner();
        let old = RateEstimator::new(s.rate_filter_cutoff_hz, s.period.as_secs_f64());
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        s.rate_filter_cutoff_hz = 10.0;
        let _ = ecu.reconfigure(s.clone(), MS);
        let new = RateEstimator::new(10.0, s.period.as_secs_f64());
        assert_ne!(old.alpha, new.alpha);
        assert_eq!(ecu.corners[0].runtime.rate.alpha, new.alpha);
    }

    #[test]
    fn a_reload_that_leaves_a_command_message_sends_fail_safe_on_it_first() {
        let s = settings();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        // RR semi-active: its last frame on the bus is a semi-active setpoint.
        let rr = s.corners[3];
        for k in 0..3u8 {
            let frame = rr.lvdt.encode(0.01, 0.3, k);
            let out = ecu.on_frame(MS * (k as u32 + 1), rr.lvdt.id, frame.payload());
            assert_eq!(
                rr.command.decode(out.frames()[0].payload()).unwrap().mode,
                Mode::SemiActive
            );
        }
        let mut fewer = s.clone();
        fewer.corners.truncate(3);
        let left = ecu.reconfigure(fewer, MS * 4);
        let frames: Vec<_> = left.iter().collect();
        assert_eq!(frames.len(), 1, "one frame on the command id left behind");
        assert_eq!(frames[0].0, rr.command.id);
        let setpoint = rr.command.decode(frames[0].1).expect("valid CRC");
        assert_eq!(
            (setpoint.current_a, setpoint.mode),
            (s.fail_safe_current_a, Mode::FailSafe)
        );
        assert!(ecu.rx_ids().all(|id| id != rr.lvdt.id));
    }

    #[test]
    fn a_deadline_handled_a_period_late_is_counted_not_sent_twice() {
        let s = one_corner();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        assert_eq!(commands(&s, &ecu.on_timer(Duration::ZERO)).len(), 1);
        // A stall: the repeat due at 1 ms handled at 5.5 ms goes once, the
        // cadence restarts from then, and the four skipped (2, 3, 4 and 5
        // ms) are counted.
        let late = Duration::from_micros(5_500);
        assert_eq!(commands(&s, &ecu.on_timer(late)).len(), 1);
        assert_eq!(ecu.stats().missed_deadlines, 4);
        assert_eq!(ecu.next_deadline(), late + MS);
    }

    #[test]
    fn start_up_before_the_first_socket_is_not_counted_as_missed_periods() {
        // The core made at 0, the socket open 70 ms later (threads, files,
        // the open itself): the first timer pass sends once and counts
        // nothing missed; without the schedule's start it counts 70.
        let s = one_corner();
        let opened = MS * 70;
        let mut started = Ecu::new(s.clone(), Duration::ZERO);
        started.start_schedule(opened);
        assert_eq!(started.next_deadline(), opened);
        assert_eq!(commands(&s, &started.on_timer(opened)).len(), 1);
        assert_eq!(started.stats().missed_deadlines, 0);
        assert_eq!(started.next_deadline(), opened + MS);
        let mut unstarted = Ecu::new(s.clone(), Duration::ZERO);
        assert_eq!(commands(&s, &unstarted.on_timer(opened)).len(), 1);
        assert_eq!(unstarted.stats().missed_deadlines, 70);
    }

    #[test]
    fn latency_quantiles_never_exceed_the_largest_sample() {
        let mut h = LatencyHistogram::default();
        for us in [40_000u64, 50_000, 63_953] {
            h.record(us);
        }
        assert_eq!(h.max_us, 63_953);
        assert!(h.quantile_us(0.5) <= h.max_us && h.quantile_us(0.99) <= h.max_us);
        assert_eq!(h.quantile_us(0.99), 63_953);
        // The window starts again; the all-time figures stay.
        let mut ecu = Ecu::new(one_corner(), Duration::ZERO);
        ecu.record_latency(3_598_902_991);
        ecu.record_latency(120);
        assert_eq!(ecu.take_latency_window().count, 2);
        ecu.record_latency(150);
        let window = ecu.take_latency_window();
        assert_eq!((window.count, window.max_us), (1, 150));
        assert_eq!(ecu.stats().latency.max_us, 3_598_902_991);
    }

    #[test]
    fn valid_frame_gives_eq13_setpoint_at_once() {
        let s = one_corner();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        let out = ecu.on_frame(MS, 0x110, &lvdt(&s, -0.01234, 0.5, 3));
        let cmds = commands(&s, &out);
        // eq. 12/13 by hand on the decoded values:
        let u = -2303.97 * -0.01234 + 955.70 * 0.5;
        let v: f64 = 0.5 + 6.05 * -0.01234;
        let i = ((u / (4.67 * v).tanh() - 236.3) / 655.8).clamp(0.0, 1.8);
        assert_eq!(cmds.len(), 1);
        assert!(
            (cmds[0].0 - i).abs() <= 0.0005 + 1e-9,
            "{} vs {i}",
            cmds[0].0
        );
        assert_eq!(cmds[0].1, Mode::SemiActive);
    }

    #[test]
    fn counter_and_crc_state_machine() {
        let s = one_corner();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        let mut t = Duration::ZERO;
        let mut step = |ecu: &mut Ecu, counter: u8, data: Option<Vec<u8>>| {
            t += MS;
            let frame = data.unwrap_or_else(|| lvdt(&s, 0.01, 0.1, counter));
            ecu.on_frame(t, 0x110, &frame).len()
        };
        assert_eq!(step(&mut ecu, 0, None), 1);
        assert_eq!(step(&mut ecu, 1, None), 1);
        assert_eq!(step(&mut ecu, 1, None), 0, "repeated counter dropped");
        assert_eq!(step(&mut ecu, 3, None), 1, "one lost frame: accepted");
        assert_eq!(step(&mut ecu, 10, None), 0, "jump: wrong sequence, dropped");
        assert_eq!(step(&mut ecu, 11, None), 1, "resynchronised");
        let mut bad = lvdt(&s, 0.01, 0.1, 12);
        bad[7] ^= 0xFF;
        assert_eq!(step(&mut ecu, 12, Some(bad)), 0, "wrong CRC dropped");
        assert_eq!(step(&mut ecu, 12, None), 1);
        assert_eq!(
            step(&mut ecu, 13, Some(vec![0u8; 8])),
            0,
            "all-zero frame fails its CRC"
        );
        let st = ecu.corner_stats().next().unwrap().2;
        assert_eq!(
            (st.repeated, st.wrong_sequence, st.wrong_crc, st.frames_lost),
            (1, 1, 2, 1)
        );
        assert_eq!(st.frames_ok, 5);
        // Wrapping 15 -> 0 is in sequence.
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        // the first frame's answer is not what is checked here.
        let _ = ecu.on_frame(MS, 0x110, &lvdt(&s, 0.0, 0.0, 15));
        assert_eq!(ecu.on_frame(2 * MS, 0x110, &lvdt(&s, 0.0, 0.0, 0)).len(), 1);
    }

    #[test]
    fn implausible_and_short_frames_are_dropped() {
        let s = one_corner();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        assert_eq!(
            ecu.on_frame(MS, 0x110, &lvdt(&s, 0.2, 0.0, 0)).len(),
            0,
            "beyond max_abs_deflection"
        );
        assert_eq!(
            ecu.on_frame(2 * MS, 0x110, &lvdt(&s, 0.01, 0.0, 1)).len(),
            1
        );
        assert_eq!(
            ecu.on_frame(3 * MS, 0x110, &lvdt(&s, 0.05, 0.0, 2)).len(),
            0,
            "4 cm in 1 ms: implausible step"
        );
        assert_eq!(
            ecu.on_frame(4 * MS, 0x110, &lvdt(&s, 0.01, 0.0, 3)[..6])
                .len(),
            0,
            "short frame"
        );
        let st = ecu.corner_stats().next().unwrap().2;
        assert_eq!((st.implausible, st.bad_length), (2, 1));
    }

    #[test]
    fn silence_gives_fail_safe_within_timeout_then_recovery() {
        let s = one_corner();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        let mut counter = 0u8;
        let mut t = Duration::ZERO;
        for _ in 0..5 {
            t += MS;
            assert_eq!(
                commands(&s, &ecu.on_frame(t, 0x110, &lvdt(&s, 0.01, 0.2, counter)))[0].1,
                Mode::SemiActive
            );
            counter = (counter + 1) & 15;
        }
        let last_frame = t;
        // Silence: the core's deadline is the timeout; at it, fail-safe.
        assert_eq!(ecu.next_deadline(), last_frame + s.lvdt_timeout);
        let out = ecu.on_timer(last_frame + s.lvdt_timeout);
        let cmds = commands(&s, &out);
        assert_eq!(cmds, vec![(0.5, Mode::FailSafe)]);
        // Then at the nominal period.
        assert_eq!(ecu.next_deadline(), last_frame + s.lvdt_timeout + s.period);
        assert!(ecu
            .on_timer(last_frame + s.lvdt_timeout + MS / 2)
            .is_empty());
        assert_eq!(
            commands(&s, &ecu.on_timer(last_frame + s.lvdt_timeout + s.period)).len(),
            1
        );
        // Valid frames again: recovery after `recovery_frames`, fail-safe until then.
        t = last_frame + s.lvdt_timeout + s.period;
        for n in 1..=s.recovery_frames {
            t += MS;
            let answered = commands(&s, &ecu.on_frame(t, 0x110, &lvdt(&s, 0.01, 0.2, counter)));
            counter = (counter + 1) & 15;
            let fail_safe_timer = commands(&s, &ecu.on_timer(t));
            if n < s.recovery_frames {
                assert!(answered.is_empty(), "frame {n}: not trusted yet");
                assert_eq!(fail_safe_timer[0].1, Mode::FailSafe);
            } else {
                assert_eq!(answered[0].1, Mode::SemiActive, "recovered");
            }
        }
        assert_eq!(ecu.corner_stats().next().unwrap().2.recoveries, 1);
    }

    #[test]
    fn never_commands_outside_limits_whatever_comes_in() {
        let s = one_corner();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        let layout = s.corners[0].command;
        let mut counter = 0u8;
        let mut t = Duration::ZERO;
        // Deterministic pseudo-random payloads with valid CRC and counters:
        // every decoded setpoint stays within [min, max].
        let mut x: u64 = 0x9E3779B97F4A7C15;
        for _ in 0..20_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let defl = ((x & 0xFFFF) as i16) as f64 * 1e-5;
            let rate = (((x >> 16) & 0xFFFF) as i16) as f64 * 1e-4;
            t += MS;
            let out = ecu.on_frame(t, 0x110, &lvdt(&s, defl, rate, counter));
            counter = (counter + 1) & 15;
            for (_, d) in out.iter() {
                let i = layout.decode(d).unwrap().current_a;
                assert!(i >= s.min_current_a && i <= s.max_current_a, "{i}");
            }
        }
    }

    #[test]
    fn status_frame_reports_states_and_drops() {
        let s = settings();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        // only the status frame is checked.
        let _ = ecu.on_frame(MS, 0x110, &lvdt(&s, 0.0, 0.0, 0));
        let mut bad = lvdt(&s, 0.0, 0.0, 1);
        bad[0] ^= 1;
        // dropped: nothing to send.
        let _ = ecu.on_frame(2 * MS, 0x110, &bad);
        let out = ecu.on_timer(s.status_period);
        let status = s.status.unwrap();
        let (_, data) = out
            .iter()
            .find(|(id, _)| *id == status.id)
            .expect("status sent");
        assert_eq!(status.fault_bits.raw(data) as u8 & fault::CRC, fault::CRC);
        assert_eq!(status.dropped_crc.decode(data), 1.0);
        // FL timed out by then (fail-safe = 2); the others never had data.
        assert_eq!(status.states[0].unwrap().raw(data), 2);
        assert_eq!(status.states[1].unwrap().raw(data), 2);
    }

    #[test]
    fn derived_rate_follows_a_ramp() {
        let mut est = RateEstimator::new(100.0, 1e-3);
        let mut rate = 0.0;
        for k in 0..200 {
            rate = est.update(0.3 * k as f64 * 1e-3, 1e-3);
        }
        assert!((rate - 0.3).abs() < 1e-6, "{rate}");
    }
}

#[cfg(test)]
mod robustness {
    use super::*;
    use crate::core::can_error::{CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_RESTARTED};

    const MS: Duration = Duration::from_millis(1);

    fn settings() -> EcuSettings {
        super::shipped_settings("damper-ecu-per-corner.toml")
    }

    fn modes(s: &EcuSettings, out: &Outgoing) -> Vec<Mode> {
        out.iter()
            .filter_map(|(id, d)| {
                s.corners
                    .iter()
                    .find(|c| c.command.id == id)
                    .and_then(|c| c.command.decode(d).ok())
            })
            .map(|setpoint| setpoint.mode)
            .collect()
    }

    #[test]
    fn a_frame_older_than_the_timeout_is_counted_stale_and_never_answered() {
        let s = settings();
        let lvdt = s.corners[0].lvdt;
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        // Received at 1 ms, handled 1 s later (a stalled process).
        let out = ecu.on_frame_received(
            Duration::from_secs(1) + MS,
            MS,
            lvdt.id,
            lvdt.encode(0.01, 0.1, 0).payload(),
        );
        assert!(out.is_empty(), "a stale frame must not produce a setpoint");
        let (_, _, stats) = ecu.corner_stats().next().unwrap();
        assert_eq!(
            (stats.stale, stats.frames_ok, stats.setpoints_sent),
            (1, 0, 0)
        );
        // A fresh frame right after is answered (the counter stayed in step).
        let t = Duration::from_secs(1) + 2 * MS;
        let out = ecu.on_frame_received(t, t, lvdt.id, lvdt.encode(0.01, 0.1, 1).payload());
        assert_eq!(modes(&s, &out), [Mode::SemiActive]);
        // As old as the timeout is stale (the timer would have timed the
        // corner out at that instant); just younger is fresh.
        let t2 = t + MS;
        let out = ecu.on_frame_received(
            t2 + s.lvdt_timeout,
            t2,
            lvdt.id,
            lvdt.encode(0.01, 0.1, 2).payload(),
        );
        assert!(out.is_empty());
        let t3 = t2 + MS;
        let out = ecu.on_frame_received(
            t3 + s.lvdt_timeout - Duration::from_micros(1),
            t3,
            lvdt.id,
            lvdt.encode(0.01, 0.1, 3).payload(),
        );
        assert_eq!(out.len(), 1);
    }

    #[test]
    fn bus_off_puts_every_corner_in_fail_safe_and_restart_asks_for_a_reopen() {
        let s = settings();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        for (k, c) in s.corners.iter().enumerate() {
            // only the counters are checked.
            let _ = ecu.on_frame(
                MS * (k as u32 + 1),
                c.lvdt.id,
                c.lvdt.encode(0.0, 0.0, 0).payload(),
            );
        }
        assert!(ecu.corner_stats().all(|(_, st, _)| st == CornerState::Ok));
        assert_eq!(
            ecu.on_error_frame(10 * MS, CAN_ERR_BUSOFF, &[0; 8]),
            BusAction::None
        );
        assert_eq!(ecu.bus_state(), BusState::BusOff);
        assert!(ecu
            .corner_stats()
            .all(|(_, st, _)| st == CornerState::FailSafe));
        let out = ecu.on_timer(10 * MS);
        assert_eq!(modes(&s, &out), vec![Mode::FailSafe; s.corners.len()]);
        assert_eq!(ecu.stats().bus_errors.bus_off, 1);
        assert_eq!(
            ecu.on_error_frame(20 * MS, CAN_ERR_RESTARTED, &[0; 8]),
            BusAction::Reopen
        );
        assert_eq!(ecu.bus_state(), BusState::ErrorActive);
        assert_eq!(ecu.stats().bus_errors.restarted, 1);
        // Data must be trusted again the slow way: recovery_frames in a row.
        let c = s.corners[0];
        let out = ecu.on_frame(21 * MS, c.lvdt.id, c.lvdt.encode(0.0, 0.0, 1).payload());
        assert!(out.is_empty());
    }

    #[test]
    fn error_passive_and_warning_are_counted_and_reported_in_the_status() {
        let s = settings();
        let status = s.status.unwrap();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        // CAN_ERR_CRTL with data[1] = CAN_ERR_CRTL_RX_PASSIVE (0x10).
        assert_eq!(
            ecu.on_error_frame(MS, CAN_ERR_CRTL, &[0, 0x10, 0, 0, 0, 0, 0, 0]),
            BusAction::None
        );
        assert_eq!(ecu.stats().bus_errors.error_passive, 1);
        assert_eq!(ecu.bus_state(), BusState::ErrorPassive);
        let out = ecu.on_timer(s.status_period);
        let (_, data) = out.iter().find(|(id, _)| *id == status.id).unwrap();
        assert_eq!(
            status.bus_state.unwrap().raw(data),
            BusState::ErrorPassive as u64
        );
        assert_ne!(status.fault_bits.raw(data) & fault::BUS_ERROR as u64, 0);
    }

    #[test]
    fn a_deflection_exactly_at_the_limit_is_plausible() {
        let s = settings();
        let lvdt = s.corners[0].lvdt;
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        let out = ecu.on_frame(
            MS,
            lvdt.id,
            lvdt.encode(s.max_abs_deflection_m, 0.0, 0).payload(),
        );
        assert_eq!(out.len(), 1, "0.15 m on a 0.15 m limit must pass");
        let out = ecu.on_frame(
            2 * MS,
            lvdt.id,
            lvdt.encode(s.max_abs_deflection_m + 0.0001, 0.0, 1)
                .payload(),
        );
        assert!(out.is_empty());
    }
}

#[cfg(test)]
mod shared_messages {
    //! The packed layout: two corners per LVDT message, four per command.
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    fn packed() -> EcuSettings {
        super::shipped_settings("damper-ecu.toml")
    }

    /// One axle's frame: corners `a` and `b` of the settings (0/1 front, 2/3 rear).
    fn axle(s: &EcuSettings, a: usize, b: usize, deflection: [f64; 2], counter: u8) -> Frame {
        let mut data = [0u8; MAX_PAYLOAD];
        s.corners[a]
            .lvdt
            .write_signals(deflection[0], 0.1, &mut data);
        s.corners[b]
            .lvdt
            .write_signals(deflection[1], -0.1, &mut data);
        let layout = s.corners[a].lvdt;
        layout.seal(counter, &mut data);
        Frame::from_buffer(layout.id, data, layout.dlc)
    }

    /// `periods` periods of both axle frames (counters 0, 1, ...) at 1, 2, ...
    /// ms: how many frames the core sent on each rear frame.
    fn both_axles(ecu: &mut Ecu, s: &EcuSettings, periods: u8) -> Vec<usize> {
        (0..periods)
            .map(|k| {
                let t = MS * (k as u32 + 1);
                let front = axle(s, 0, 1, [0.01, -0.01], k);
                let rear = axle(s, 2, 3, [0.02, -0.02], k);
                // the front frame waits for the rear: the command goes on the rear's.
                let _ = ecu.on_frame(t, front.id(), front.payload());
                ecu.on_frame(t, rear.id(), rear.payload()).len()
            })
            .collect()
    }

    fn decoded(s: &EcuSettings, frame: &Frame) -> Vec<(f64, Mode)> {
        s.corners
            .iter()
            .map(|c| {
                let setpoint = c.command.decode(frame.payload()).expect("valid CRC");
                (setpoint.current_a, setpoint.mode)
            })
            .collect()
    }

    #[test]
    fn one_command_frame_answers_both_axle_frames_with_four_setpoints() {
        let s = packed();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        let front = axle(&s, 0, 1, [0.01, -0.01], 0);
        let rear = axle(&s, 2, 3, [0.02, -0.02], 0);
        assert!(
            ecu.on_frame(MS, front.id(), front.payload()).is_empty(),
            "waits for the rear axle"
        );
        let out = ecu.on_frame(MS, rear.id(), rear.payload());
        assert_eq!(out.len(), 1);
        let cmd = out.frames()[0];
        assert_eq!(cmd.id(), s.corners[0].command.id);
        let setpoints = decoded(&s, &cmd);
        assert!(
            setpoints.iter().all(|&(_, m)| m == Mode::SemiActive),
            "{setpoints:?}"
        );
        // Each corner's own setpoint: the same law on its own data.
        for (c, d, r) in [
            (0, 0.01, 0.1),
            (1, -0.01, -0.1),
            (2, 0.02, 0.1),
            (3, -0.02, -0.1),
        ] {
            let want = s.corners[c]
                .controller
                .step(&Measurement {
                    deflection_m: d,
                    deflection_rate_mps: r,
                    body_velocity_mps: None,
                })
                .current_a()
                .clamp(s.min_current_a, s.max_current_a);
            assert!(
                (setpoints[c].0 - want).abs() <= 0.0005 + 1e-9,
                "corner {c}: {} vs {want}",
                setpoints[c].0
            );
        }
        let stats: Vec<CornerStats> = ecu.corner_stats().map(|(_, _, st)| st).collect();
        assert!(stats
            .iter()
            .all(|st| st.setpoints_sent == 1 && st.frames_ok == 1));
    }

    #[test]
    fn a_bad_crc_invalidates_both_corners_of_the_frame() {
        let s = packed();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        let mut front = axle(&s, 0, 1, [0.01, -0.01], 0);
        front[7] ^= 0x5A;
        assert!(ecu.on_frame(MS, front.id(), front.payload()).is_empty());
        let stats: Vec<(&str, CornerStats)> =
            ecu.corner_stats().map(|(n, _, st)| (n, st)).collect();
        assert_eq!(stats[0].1.wrong_crc, 1);
        assert_eq!(stats[1].1.wrong_crc, 1);
        assert_eq!(stats[2].1.wrong_crc, 0);
    }

    #[test]
    fn the_holdoff_runs_from_the_receive_time_of_the_first_axle_not_its_handling() {
        let s = packed();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        assert_eq!(both_axles(&mut ecu, &s, 3), [1, 1, 1]);
        // The front frame of the fourth period is handled 0.4 ms after it
        // arrived: the hold-off ends 0.5 ms after its arrival all the same.
        let received = MS * 4;
        let handled = received + Duration::from_micros(400);
        let front = axle(&s, 0, 1, [0.011, -0.011], 3);
        assert!(ecu
            .on_frame_received(handled, received, front.id(), front.payload())
            .is_empty());
        assert_eq!(ecu.next_deadline(), received + s.command_holdoff);
        // The rear frame that arrived inside the hold-off completes it.
        let rear = axle(&s, 2, 3, [0.021, -0.021], 3);
        let out = ecu.on_frame_received(
            handled + Duration::from_micros(10),
            received + Duration::from_micros(450),
            rear.id(),
            rear.payload(),
        );
        assert_eq!(out.len(), 1);
        let stats: Vec<CornerStats> = ecu.corner_stats().map(|(_, _, st)| st).collect();
        assert!(stats.iter().all(|st| st.held_sent == 0), "{stats:?}");
    }

    #[test]
    fn a_lost_axle_frame_delays_the_command_by_the_holdoff_only() {
        let s = packed();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        assert_eq!(both_axles(&mut ecu, &s, 3), [1, 1, 1]);
        // The rear frame of the fourth period is lost.
        let t = MS * 4;
        let front = axle(&s, 0, 1, [0.011, -0.011], 3);
        assert!(ecu.on_frame(t, front.id(), front.payload()).is_empty());
        let due = t + s.command_holdoff;
        assert_eq!(ecu.next_deadline(), due);
        assert!(ecu.on_timer(due - Duration::from_micros(1)).is_empty());
        let out = ecu.on_timer(due);
        assert_eq!(out.len(), 1);
        let setpoints = decoded(&s, &out.frames()[0]);
        // Fresh front setpoints, the rear's held: all still semi-active.
        assert!(setpoints.iter().all(|&(_, m)| m == Mode::SemiActive));
        let stats: Vec<CornerStats> = ecu.corner_stats().map(|(_, _, st)| st).collect();
        assert_eq!(stats[0].setpoints_sent, 4);
        assert_eq!(stats[2].setpoints_sent, 3);
    }

    #[test]
    fn a_reload_that_changes_the_rear_gain_holds_only_the_rear_setpoints_back() {
        let s = packed();
        // The rear axle's corners get another K; the front's stays.
        let mut other = s.clone();
        for c in other.corners.iter_mut().filter(|c| c.position >= 2) {
            if let Controller::SemiActive { damper, .. } = c.controller {
                c.controller = Controller::SemiActive {
                    gain: crate::core::control::OutputFeedbackGain {
                        deflection_n_per_m: -1800.0,
                        deflection_rate_ns_per_m: 700.0,
                    },
                    damper,
                };
            }
        }
        let run = |new: &EcuSettings| {
            let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
            assert_eq!(both_axles(&mut ecu, &s, 3), [1, 1, 1]);
            let held_rear = decoded(&s, &{
                // The setpoints the rear corners were last sent.
                let front = axle(&s, 0, 1, [0.01, -0.01], 3);
                let rear = axle(&s, 2, 3, [0.02, -0.02], 3);
                // the front frame waits for the rear: the command goes on the rear's.
                let _ = ecu.on_frame(MS * 4, front.id(), front.payload());
                ecu.on_frame(MS * 4, rear.id(), rear.payload()).frames()[0]
            });
            assert!(ecu.reconfigure(new.clone(), MS * 4).is_empty());
            // Only the front axle's frame of the next period comes: the
            // hold-off sends the frame with the rear corners' held setpoint.
            let t = MS * 5;
            let front = axle(new, 0, 1, [0.011, -0.011], 4);
            assert!(ecu.on_frame(t, front.id(), front.payload()).is_empty());
            let out = ecu.on_timer(t + new.command_holdoff);
            assert_eq!(out.len(), 1);
            (held_rear, decoded(new, &out.frames()[0]))
        };
        // The same gains: the rear's last setpoints are repeated.
        let (held, same) = run(&s);
        assert_eq!(&same[2..], &held[2..]);
        assert!(same.iter().all(|&(_, m)| m == Mode::SemiActive));
        // The rear gain changed: the rear corners' setpoints of the old law
        // are not repeated as the new one's (fail-safe until fresh data);
        // the front corners, whose gain is the same, are not touched.
        let (_, changed) = run(&other);
        assert_eq!(&changed[..2], &same[..2]);
        for c in 2..4 {
            assert_eq!(changed[c], (s.fail_safe_current_a, Mode::FailSafe));
        }
        // And fresh rear data runs the rear's new K, the front's its own.
        let mut ecu = Ecu::new(other.clone(), Duration::ZERO);
        let front = axle(&other, 0, 1, [0.01, -0.01], 0);
        // (-0.01 m at 0.1 m/s: about 0.6 A with the paper's K, inside the limits.)
        let rear = axle(&other, 2, 3, [-0.01, -0.02], 0);
        // the front frame waits for the rear: the command goes on the rear's.
        let _ = ecu.on_frame(MS, front.id(), front.payload());
        let setpoints = decoded(
            &other,
            &ecu.on_frame(MS, rear.id(), rear.payload()).frames()[0],
        );
        for (c, d, r) in [(0, 0.01, 0.1), (2, -0.01, 0.1)] {
            let want = |settings: &EcuSettings| {
                settings.corners[c]
                    .controller
                    .step(&Measurement {
                        deflection_m: d,
                        deflection_rate_mps: r,
                        body_velocity_mps: None,
                    })
                    .current_a()
                    .clamp(s.min_current_a, s.max_current_a)
            };
            assert!((setpoints[c].0 - want(&other)).abs() <= 0.0005 + 1e-9);
            if c == 2 {
                assert!((want(&other) - want(&s)).abs() > 0.01, "the rear K differs");
            }
        }
    }

    #[test]
    fn a_silent_axle_gets_fail_safe_in_the_shared_frame_and_holds_nobody_up() {
        let s = packed();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        both_axles(&mut ecu, &s, 3);
        // The rear axle goes silent: after the timeout its corners are in
        // fail-safe, and the front's frames are answered at once again.
        for k in 3..12u8 {
            let t = MS * (k as u32 + 1);
            // the timer moves the rear corners on; the front's answers are checked.
            let _ = ecu.on_timer(t);
            let front = axle(&s, 0, 1, [0.01, -0.01], k);
            let out = ecu.on_frame(t, front.id(), front.payload());
            if k >= 8 {
                assert_eq!(out.len(), 1, "period {k}");
                let setpoints = decoded(&s, &out.frames()[0]);
                assert_eq!(setpoints[0].1, Mode::SemiActive);
                assert_eq!(setpoints[2], (s.fail_safe_current_a, Mode::FailSafe));
                assert_eq!(setpoints[3], (s.fail_safe_current_a, Mode::FailSafe));
            }
        }
        let states: Vec<CornerState> = ecu.corner_stats().map(|(_, st, _)| st).collect();
        assert_eq!(
            states,
            [
                CornerState::Ok,
                CornerState::Ok,
                CornerState::FailSafe,
                CornerState::FailSafe
            ]
        );
    }

    #[test]
    fn an_axle_dead_from_boot_holds_the_other_up_one_timeout_at_most() {
        let s = packed();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        // Only the front axle ever sends. Until the LVDT timeout the frame
        // waits for the rear's first data (the hold-off sends it); after,
        // the rear is taken as dead and each front frame is answered at once.
        let mut answered_at_once = Vec::new();
        for k in 0..8u8 {
            let t = MS * (k as u32 + 1);
            let front = axle(&s, 0, 1, [0.01, -0.01], k);
            answered_at_once.push(ecu.on_frame(t, front.id(), front.payload()).len());
            // the hold-off's frame is not what is checked here.
            let _ = ecu.on_timer(t + s.command_holdoff);
        }
        let timeout_periods = (s.lvdt_timeout.as_nanos() / s.period.as_nanos()) as usize;
        assert!(
            answered_at_once[..timeout_periods - 1]
                .iter()
                .all(|&n| n == 0),
            "{answered_at_once:?}"
        );
        assert!(
            answered_at_once[timeout_periods..].iter().all(|&n| n == 1),
            "{answered_at_once:?}"
        );
    }

    #[test]
    fn a_fresh_setpoint_is_never_overwritten_unsent() {
        let s = packed();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        both_axles(&mut ecu, &s, 2);
        // Two front frames in a row (the rear's is late): the first one's
        // setpoints go out before the second's replace them.
        let t = MS * 3;
        let first = axle(&s, 0, 1, [0.01, -0.01], 2);
        assert!(ecu.on_frame(t, first.id(), first.payload()).is_empty());
        let second = axle(&s, 0, 1, [0.012, -0.012], 3);
        let out = ecu.on_frame(
            t + Duration::from_micros(100),
            second.id(),
            second.payload(),
        );
        assert_eq!(out.len(), 1, "the gathered frame is flushed");
        let stats: Vec<CornerStats> = ecu.corner_stats().map(|(_, _, st)| st).collect();
        assert_eq!(stats[0].setpoints_sent, 3);
    }

    #[test]
    fn a_shared_frame_in_fail_safe_goes_once_per_period_whatever_its_corners_cadences() {
        let s = packed();
        let mut ecu = Ecu::new(s.clone(), Duration::ZERO);
        // The front axle sends for a while from 0.1 ms past each period and
        // stops; the rear never does: two fail-safe cadences in one message.
        let offset = Duration::from_micros(100);
        for k in 0..3u8 {
            let t = MS * (k as u32 + 1) + offset;
            let front = axle(&s, 0, 1, [0.01, -0.01], k);
            // the start-up frames are not what is checked here.
            let _ = ecu.on_frame(t, front.id(), front.payload());
            let _ = ecu.on_timer(t + s.command_holdoff);
        }
        let mut sends = Vec::new();
        let mut t = MS * 4;
        while t < MS * 40 {
            t += Duration::from_micros(100);
            let out = ecu.on_timer(t);
            if out.iter().any(|(id, _)| id == s.corners[0].command.id) {
                sends.push(t);
            }
        }
        let states: Vec<CornerState> = ecu.corner_stats().map(|(_, st, _)| st).collect();
        assert_eq!(states[0], CornerState::FailSafe);
        // From 10 ms on (the front's timeout long past), one frame a period.
        let late: Vec<_> = sends.iter().filter(|t| **t >= MS * 10).collect();
        for pair in late.windows(2) {
            assert!(*pair[1] - *pair[0] >= s.period, "{sends:?}");
        }
        assert!(
            late.len() >= 29 && late.len() <= 31,
            "{} sends in 30 periods: {sends:?}",
            late.len()
        );
    }
}
