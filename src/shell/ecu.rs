//! The daemon's shell: the run loop that moves frames and time into the
//! sans-I/O [`Ecu`] and its outputs back onto the bus, plus signals, reloads
//! and the systemd notify protocol.
//!
//! Time comes from a [`LoopClock`]: in the daemon the kernel's monotonic
//! clock with deadlines on a timerfd ([`KernelClock`]), so a 1 ms period is
//! kept to the microsecond rather than rounded up to tokio's 1 ms tick; in
//! the tests tokio's clock ([`TokioClock`]), which they can pause.

use crate::core::contract::Frame;
use crate::core::ecu::{BusAction, Ecu, Outgoing};
use crate::core::rx_clock::ReceiveClock;
use crate::core::secured_bus::{MessageCounters, SecuredBus};
use crate::files::config::LoadedConfig;
use crate::files::secoc::End;
use crate::shell::can::{BusOpener, CanIo, RxFrame};
use crate::shell::deadline::{DeadlineTimer, Monotonic};
use crate::shell::freshness::FreshnessKeeper;
use crate::shell::loader::ConfigLoader;
use std::future::Future;
use std::io::{self, Write};
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::{Duration, SystemTime};
use tokio::sync::mpsc;
use tracing::{debug, info, warn};

/// Back-off before reopening the interface: starts here, doubles per failed
/// attempt up to [`REOPEN_BACKOFF_MAX`].
pub const REOPEN_BACKOFF_MIN: Duration = Duration::from_millis(10);
/// Longest back-off: a downed interface is retried about once a second.
pub const REOPEN_BACKOFF_MAX: Duration = Duration::from_secs(1);
/// Consecutive events whose sends all failed before the interface is reopened.
pub const MAX_CONSECUTIVE_TX_FAILURES: u32 = 100;
/// Sends failing without a success for this long reopen the interface too,
/// whatever the send rate (a status-only daemon sends ten frames a second).
pub const TX_FAILING_REOPEN_AFTER: Duration = Duration::from_millis(500);
/// Two readings of the monotonic clock further apart than this around the
/// wall-clock reading (the thread was preempted between them) make no
/// offset sample, and the reading is taken again (up to
/// [`CLOCK_SAMPLE_TRIES`] times): the offset lies within the gap, well inside
/// the 1 ms step threshold, and the receive clock keeps its offset unless a
/// reading excludes it ([`ReceiveClock::sample_between`]).
const CLOCK_SAMPLE_MAX_GAP: Duration = Duration::from_micros(250);
/// Readings per offset sample, at most.
const CLOCK_SAMPLE_TRIES: usize = 4;
/// Frames received before a due deadline that are handled ahead of it, at
/// most: a flood delays the deadline's timers by this many frames' handling
/// (microseconds each), never more.
pub const MAX_FRAMES_AHEAD_OF_A_DEADLINE: usize = 8;
/// How far behind a queued frame's receive stamp the loop may be and still
/// run the timers due before it at that stamp, in control periods: a loop
/// further behind runs them now, so that catching up after a stall sends at
/// most this many timer-driven frames per message at once.
pub const MAX_CATCH_UP_PERIODS: u32 = 4;

/// What the binary's signal handlers tell the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlRequest {
    /// SIGTERM / SIGINT: fail-safe on every corner, then exit 0.
    Shutdown,
    /// SIGHUP: reload config and gain; refused (and logged) if invalid.
    Reload,
}

/// Why the daemon's loop stopped short of a clean shutdown.
#[derive(Debug, thiserror::Error)]
pub enum ShellError {
    /// The request channel closed without a shutdown request (the signal
    /// task died): the daemon cannot be stopped or reloaded any more, so it
    /// stops, with fail-safe sent.
    #[error("the signal handler task ended; stopping with fail-safe sent")]
    SignalsLost,
    /// The interface cannot be opened for a reason no wait can cure (an
    /// invalid name): a configuration error, not an interface that is
    /// late to come up.
    #[error("cannot open CAN interface `{interface}`: {source} (no retry can cure this)")]
    InterfaceUnusable {
        /// The configured interface.
        interface: String,
        /// What the kernel said.
        source: io::Error,
    },
    /// The loop's timer could not be created.
    #[error("cannot create the loop's timer: {0}")]
    Timer(io::Error),
    /// Authentication is configured but cannot start: the keys were not
    /// read, or the freshness state cannot be read or written (nothing is
    /// sent unauthenticated instead).
    #[error("authenticated messages: {0}")]
    Security(crate::files::error::FileError),
}

impl ShellError {
    /// Whether the configuration is at fault (the binary exits 2).
    pub fn is_configuration(&self) -> bool {
        matches!(
            self,
            ShellError::InterfaceUnusable { .. } | ShellError::Security(_)
        )
    }
}

/// Whether an open failed for a reason that no wait cures: an invalid
/// argument (a name the kernel refuses), as opposed to an interface that
/// does not exist yet (ENODEV: a USB adapter, a link up late at boot) or is down.
fn open_error_is_final(e: &io::Error) -> bool {
    e.kind() == io::ErrorKind::InvalidInput || e.raw_os_error() == Some(libc::EINVAL)
}

/// The loop's time: `now` on one clock, and a timer that sleeps until an
/// absolute deadline on it.
pub trait LoopClock: Copy {
    /// The timer of this clock.
    type Timer: LoopTimer;
    /// Now, on this clock.
    fn now(&self) -> Duration;
    /// A timer on this clock (created once per run).
    fn timer(&self) -> io::Result<Self::Timer>;
    /// Whether `now` is the kernel's `CLOCK_MONOTONIC`, the clock the
    /// receive stamps are mapped onto.
    fn is_monotonic(&self) -> bool;
    /// Where a reload reads the configuration: on a thread of its own for
    /// the kernel's clock; on tokio's blocking pool for tokio's clock, whose
    /// paused time waits for it there ([`ConfigLoader::on_tokio_blocking_pool`]).
    fn config_loader(&self) -> io::Result<ConfigLoader>;
}

/// Sleeps until absolute deadlines of its [`LoopClock`].
pub trait LoopTimer {
    /// Returns at `deadline` (at once if past); cancel-safe.
    fn sleep_until(&mut self, deadline: Duration) -> impl Future<Output = ()>;
}

/// The daemon's clock: `CLOCK_MONOTONIC`, deadlines on a timerfd.
#[derive(Debug, Clone, Copy, Default)]
pub struct KernelClock;

impl LoopClock for KernelClock {
    type Timer = DeadlineTimer;
    fn now(&self) -> Duration {
        Monotonic::now()
    }
    fn timer(&self) -> io::Result<DeadlineTimer> {
        DeadlineTimer::new()
    }
    fn is_monotonic(&self) -> bool {
        true
    }
    fn config_loader(&self) -> io::Result<ConfigLoader> {
        ConfigLoader::start()
    }
}

impl LoopTimer for DeadlineTimer {
    fn sleep_until(&mut self, deadline: Duration) -> impl Future<Output = ()> {
        DeadlineTimer::sleep_until(self, deadline)
    }
}

/// tokio's clock, from the instant the clock was made: paused and advanced
/// by the tests, so that they check the loop's timing exactly.
#[derive(Debug, Clone, Copy)]
pub struct TokioClock {
    epoch: tokio::time::Instant,
}

impl TokioClock {
    /// A clock reading zero now.
    pub fn new() -> Self {
        TokioClock {
            epoch: tokio::time::Instant::now(),
        }
    }
}

impl Default for TokioClock {
    fn default() -> Self {
        Self::new()
    }
}

impl LoopClock for TokioClock {
    type Timer = TokioClock;
    fn now(&self) -> Duration {
        tokio::time::Instant::now().duration_since(self.epoch)
    }
    fn timer(&self) -> io::Result<TokioClock> {
        Ok(*self)
    }
    fn is_monotonic(&self) -> bool {
        false
    }
    fn config_loader(&self) -> io::Result<ConfigLoader> {
        Ok(ConfigLoader::on_tokio_blocking_pool())
    }
}

impl LoopTimer for TokioClock {
    fn sleep_until(&mut self, deadline: Duration) -> impl Future<Output = ()> {
        tokio::time::sleep_until(self.epoch + deadline)
    }
}

fn systemd_notify(state: &[sd_notify::NotifyState]) {
    // Not under systemd (no NOTIFY_SOCKET): nothing to do.
    let _ = sd_notify::notify(false, state);
}

/// Summary of a daemon run, returned on shutdown (for tests and logs, and
/// written as JSON by `damper-ecu --counters-json FILE`).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RunSummary {
    /// Times the interface was reopened after a failure.
    pub reopened: u64,
    /// Times a reload moved the loop to a new socket (opened before the old
    /// one closed).
    pub switched: u64,
    /// Reloads applied.
    pub reloads: u64,
    /// Reloads refused (the running configuration stayed).
    pub refused_reloads: u64,
    /// Reload requests folded into a later reload (at most one reload per
    /// status period).
    pub coalesced_reloads: u64,
    /// Steps of the wall clock seen.
    pub clock_steps: u64,
    /// Deadlines whose timers ran at the loop's handling time rather than
    /// at the receive stamps of the frames waiting: the loop was more than
    /// [`MAX_CATCH_UP_PERIODS`] behind a waiting frame, or had taken
    /// [`MAX_FRAMES_AHEAD_OF_A_DEADLINE`] frames ahead of the deadline. Only
    /// these decisions follow from times a candump log does not hold: with
    /// none, `damper-lab replay` of the drive's log reproduces every live
    /// frame.
    pub timers_off_the_stamps: u64,
    /// Deadlines handled a period or more late (their cadence restarted).
    pub missed_deadlines: u64,
    /// Frames on ids no corner listens to (the kernel filter keeps this 0).
    pub unknown_frames: u64,
    /// Sends that failed.
    pub tx_errors: u64,
    /// The longest receive-to-send latency since start, in µs.
    pub max_latency_us: u64,
    /// Error frames per kind.
    pub bus_errors: crate::core::ecu::BusErrorCounts,
    /// Each corner's state and counters when the loop stopped.
    pub corners: Vec<CornerCounters>,
    /// Each authenticated message's counters (empty without `[secoc]`):
    /// frames verified per outcome, or frames authenticated.
    pub secoc: Vec<SecocCounters>,
    /// Periodic stores of the freshness state that failed (with `[secoc]`).
    pub freshness_store_failures: u64,
}

/// One authenticated message's counters, as [`RunSummary`] carries them.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SecocCounters {
    /// The DBC message.
    pub message: String,
    /// Its counters.
    #[serde(flatten)]
    pub counters: MessageCounters,
}

/// One corner's state and counters since start, as [`RunSummary`] carries them.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CornerCounters {
    /// The corner's name in the configuration.
    pub name: &'static str,
    /// Its state (`Startup`, `Ok`, `FailSafe`, `Recovering`).
    pub state: String,
    /// Its counters.
    #[serde(flatten)]
    pub stats: crate::core::ecu::CornerStats,
}

/// Fail-safe frames kept ready for a process that is about to die: the panic
/// hook ([`install_fail_safe_on_panic`]) sends them on a socket of its own,
/// so a panic on any thread still leaves every damper at its safe current.
struct FailSafeLast {
    interface: String,
    frames: Vec<Frame>,
}

static FAIL_SAFE_LAST: Mutex<Option<FailSafeLast>> = Mutex::new(None);

/// Rounds of fail-safe frames the panic hook sends.
const PANIC_FAIL_SAFE_ROUNDS: usize = 3;

fn arm_fail_safe(interface: &str, ecu: &Ecu, secured: &SecuredBus) {
    // Successive rounds from one copy of the core carry successive rolling
    // counters, so a driver that drops a frame repeating the last counter
    // it saw still takes at least two of the three. An authenticated
    // message is left out: a frame authenticated now would be a replay by
    // the time of a panic, and one left plain is refused by its driver;
    // its driver's own command timeout takes the damper to its safe current.
    let mut copy = ecu.clone();
    let frames = (0..PANIC_FAIL_SAFE_ROUNDS)
        .flat_map(|_| copy.fail_safe_all().frames().to_vec())
        .filter(|f| !secured.authenticates(f.id()))
        .collect();
    let mut slot = FAIL_SAFE_LAST.lock().unwrap_or_else(|p| p.into_inner());
    *slot = Some(FailSafeLast {
        interface: interface.to_string(),
        frames,
    });
}

/// Installs a panic hook that, after the default report, sends the armed
/// fail-safe frames (three rounds, on a fresh blocking socket) and aborts the
/// process: a non-zero end that systemd restarts, never a half-dead daemon
/// with one thread gone. Call once, before the runtime starts.
pub fn install_fail_safe_on_panic() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        default(info);
        let armed = match FAIL_SAFE_LAST.try_lock() {
            Ok(guard) => guard
                .as_ref()
                .map(|a| (a.interface.clone(), a.frames.clone())),
            Err(std::sync::TryLockError::Poisoned(p)) => p
                .into_inner()
                .as_ref()
                .map(|a| (a.interface.clone(), a.frames.clone())),
            Err(std::sync::TryLockError::WouldBlock) => None,
        };
        if let Some((interface, frames)) = armed {
            let sent = crate::shell::can::send_blocking(&interface, &frames, 1);
            let _ = writeln!(
                std::io::stderr(),
                "damper-ecu: panic: {sent} fail-safe frame(s) sent on {interface}; aborting"
            );
        }
        std::process::abort();
    }));
}

/// The clock's loader, or `None` (logged) if the system would not start
/// its thread.
fn start_loader(clock: &impl LoopClock) -> Option<ConfigLoader> {
    clock
        .config_loader()
        .map_err(
            |e| warn!(error = %e, "cannot start the config loader thread; reloads wait for it"),
        )
        .ok()
}

/// The daemon: the configuration, the core, and the shell's own state
/// (back-off, watchdog, stats cadence, reload pacing). One method per event;
/// the loop in [`Daemon::run`] only chooses which event comes next, time
/// first. All times are on the clock `C`.
pub struct Daemon<O: BusOpener, C: LoopClock = KernelClock> {
    config: LoadedConfig,
    opener: O,
    clock: C,
    ecu: Ecu,
    summary: RunSummary,
    backoff: Duration,
    watchdog_period: Option<Duration>,
    next_watchdog: Duration,
    next_stats_log: Duration,
    ready_sent: bool,
    consecutive_tx_failures: u32,
    tx_failing_since: Option<Duration>,
    /// The receive stamps of the open socket, mapped onto the loop's clock.
    rx_clock: ReceiveClock,
    /// When the latest reload was read, applied or not.
    last_reload_at: Option<Duration>,
    /// A reload was asked for within one status period of the last: it is
    /// applied when that period is over.
    reload_pending: bool,
    /// Reads and checks the new configuration on its own thread, started
    /// with the daemon: the loop keeps its timers and frames meanwhile and
    /// applies it, in one step, once it is complete. `None` only if the
    /// thread could not be started (tried again at the next reload).
    loader: Option<ConfigLoader>,
    /// The SecOC layer: LVDT frames verified before the core sees them,
    /// commands and status authenticated on their way out; plain without
    /// `[secoc]`.
    secured: SecuredBus,
    /// The freshness state on disk (with `[secoc]`).
    freshness: Option<FreshnessKeeper>,
    #[cfg(feature = "fault-injection")]
    panic_after_frames: Option<u64>,
}

/// How serving one socket ended.
enum Served<B> {
    Shutdown,
    Reopen,
    /// A reload needs another socket, already open: serve it at once.
    Switch(B),
    SignalsLost,
}

impl<O: BusOpener> Daemon<O, KernelClock> {
    /// A daemon for a validated configuration, on the kernel's clock.
    pub fn new(config: LoadedConfig, opener: O) -> Self {
        Daemon::with_clock(config, opener, KernelClock)
    }
}

impl<O: BusOpener, C: LoopClock> Daemon<O, C> {
    /// A daemon for a validated configuration on `clock`.
    pub fn with_clock(config: LoadedConfig, opener: O, clock: C) -> Self {
        let now = clock.now();
        let ecu = Ecu::new(config.settings.clone(), now);
        let mut watchdog_usec = 0u64;
        // systemd expects a ping within WATCHDOG_USEC: ping at half of it.
        let watchdog_period = sd_notify::watchdog_enabled(false, &mut watchdog_usec)
            .then(|| Duration::from_micros(watchdog_usec / 2))
            .filter(|p| !p.is_zero());
        // Until the layer is built (start_security), the hook leaves every
        // authenticated message out, as it does afterwards.
        let unkeyed = config
            .secoc
            .iter()
            .flat_map(|s| s.messages.iter())
            .fold(SecuredBus::plain(), |bus, m| bus.refuse(m.id));
        arm_fail_safe(config.file.interface.get_ref(), &ecu, &unkeyed);
        let loader = start_loader(&clock);
        Daemon {
            next_stats_log: now + config.stats_log_period,
            config,
            opener,
            clock,
            ecu,
            summary: RunSummary::default(),
            backoff: REOPEN_BACKOFF_MIN,
            watchdog_period,
            next_watchdog: now,
            ready_sent: false,
            consecutive_tx_failures: 0,
            tx_failing_since: None,
            rx_clock: ReceiveClock::new(now),
            last_reload_at: None,
            reload_pending: false,
            loader,
            secured: SecuredBus::plain(),
            freshness: None,
            #[cfg(feature = "fault-injection")]
            panic_after_frames: std::env::var("DAMPER_ECU_PANIC_AFTER_FRAMES")
                .ok()
                .and_then(|v| v.parse().ok()),
        }
    }

    fn now(&self) -> Duration {
        self.clock.now()
    }

    /// When a pending reload may be applied: one status period after the last.
    fn reload_due_at(&self) -> Option<Duration> {
        match (self.reload_pending, self.last_reload_at) {
            (true, Some(at)) => Some(at + self.config.settings.status_period),
            (true, None) => Some(self.now()),
            _ => None,
        }
    }

    /// The earliest of the core's deadline, the watchdog ping, the stats
    /// line and a pending reload.
    fn next_deadline(&self) -> Duration {
        let mut at = self.ecu.next_deadline();
        if self.watchdog_period.is_some() {
            at = at.min(self.next_watchdog);
        }
        if let Some(reload) = self.reload_due_at().filter(|_| !self.is_loading()) {
            at = at.min(reload);
        }
        if self.is_loading() {
            // Look for the loaded configuration at least once a period.
            at = at.min(self.now() + self.config.settings.period);
        }
        if let Some(freshness) = &self.freshness {
            at = at.min(freshness.next_store_at());
        }
        at.min(self.next_stats_log)
    }

    /// With `[secoc]`: the freshness state started (the trip raised and
    /// stored before anything is sent) and the layer built from the keys.
    fn start_security(&mut self) -> Result<(), ShellError> {
        let Some(secoc) = &self.config.secoc else {
            return Ok(());
        };
        let keys = self.config.keys.clone().ok_or_else(|| {
            ShellError::Security(crate::files::error::FileError::new(
                &self.config.path,
                None,
                Some("secoc"),
                "the keys were not read (load the configuration with LoadedConfig::load_for_service)",
            ))
        })?;
        let path = secoc.state_path().map_err(ShellError::Security)?;
        let (keeper, state) = FreshnessKeeper::start(&path, secoc.store_interval, self.now())
            .map_err(ShellError::Security)?;
        let mut keeper = keeper;
        self.secured = secoc.build(End::Ecu, &keys, &state);
        keeper
            .store_start(&self.secured)
            .map_err(ShellError::Security)?;
        info!(
            messages = secoc.messages.len(),
            trip = keeper.trip(),
            state = %path.display(),
            "authenticated messages: freshness state started"
        );
        self.freshness = Some(keeper);
        arm_fail_safe(
            self.config.file.interface.get_ref(),
            &self.ecu,
            &self.secured,
        );
        Ok(())
    }

    fn open_bus(&self) -> io::Result<O::Bus> {
        let rx_ids: Vec<u32> = self.ecu.rx_ids().collect();
        self.opener.open(
            self.config.file.interface.get_ref(),
            &rx_ids,
            self.config.uses_fd(),
        )
    }

    /// Runs until a [`ControlRequest::Shutdown`], with fail-safe sent on
    /// every corner at the end, whatever ended it.
    pub async fn run(
        mut self,
        mut requests: mpsc::Receiver<ControlRequest>,
    ) -> Result<RunSummary, ShellError> {
        let mut timer = self.clock.timer().map_err(ShellError::Timer)?;
        self.start_security()?;
        let mut next_bus: Option<O::Bus> = None;
        loop {
            let switched = next_bus.is_some();
            let bus = match next_bus.take() {
                Some(bus) => bus,
                None => match self.open_bus() {
                    Ok(bus) => bus,
                    Err(e) if open_error_is_final(&e) => {
                        return Err(ShellError::InterfaceUnusable {
                            interface: self.config.file.interface.get_ref().clone(),
                            source: e,
                        });
                    }
                    Err(e) => {
                        warn!(interface = %self.config.file.interface.get_ref(), error = %e, retry_ms = self.backoff.as_millis() as u64, "cannot open CAN interface");
                        // No socket: nothing can be sent, so a shutdown ends here.
                        match self.wait_to_reopen(&mut timer, &mut requests, true).await {
                            Some(Served::Shutdown) => return Ok(self.stopped()),
                            Some(Served::SignalsLost) => return Err(ShellError::SignalsLost),
                            Some(Served::Reopen | Served::Switch(_)) | None => {}
                        }
                        self.backoff = (self.backoff * 2).min(REOPEN_BACKOFF_MAX);
                        continue;
                    }
                },
            };
            if !self.ready_sent {
                // The schedule starts with the first socket, not when the
                // core was made: start-up is not a run of missed periods.
                let now = self.now();
                self.ecu.start_schedule(now);
            }
            self.on_bus_opened(switched);
            match self.serve(&bus, &mut timer, &mut requests).await {
                Served::Shutdown => {
                    self.shutdown(&bus).await;
                    return Ok(self.stopped());
                }
                Served::SignalsLost => {
                    self.shutdown(&bus).await;
                    return Err(ShellError::SignalsLost);
                }
                Served::Switch(new) => {
                    // The new socket is open: the old one closes with no
                    // wait, so no period goes without the loop's timers.
                    drop(bus);
                    next_bus = Some(new);
                    continue;
                }
                Served::Reopen => {}
            }
            drop(bus);
            // Requests wait for the next socket: a shutdown then still
            // sends fail-safe on it.
            self.wait_to_reopen(&mut timer, &mut requests, false).await;
        }
    }

    /// Waits one back-off before the next attempt to open the interface,
    /// pinging the watchdog meanwhile: a daemon waiting for its interface
    /// is alive, and a restart by systemd would not bring the interface
    /// back. With `answer_requests`, a request ends the wait (a reload is
    /// applied and the wait goes on).
    async fn wait_to_reopen(
        &mut self,
        timer: &mut C::Timer,
        requests: &mut mpsc::Receiver<ControlRequest>,
        answer_requests: bool,
    ) -> Option<Served<O::Bus>> {
        let until = self.now() + self.backoff;
        loop {
            self.ping_watchdog_if_due(self.now());
            if self.now() >= until {
                return None;
            }
            let wake = match self.watchdog_period {
                Some(_) => until.min(self.next_watchdog),
                None => until,
            };
            tokio::select! {
                request = requests.recv(), if answer_requests => match request {
                    Some(ControlRequest::Shutdown) => return Some(Served::Shutdown),
                    None => return Some(Served::SignalsLost),
                    // No socket to send fail-safe on for the command ids a
                    // reload may leave: it waits for the next socket.
                    Some(ControlRequest::Reload) => { self.reload_pending = true; }
                },
                _ = timer.sleep_until(wake) => {}
            }
        }
    }

    fn ping_watchdog_if_due(&mut self, now: Duration) {
        if let Some(period) = self.watchdog_period {
            if now >= self.next_watchdog {
                systemd_notify(&[sd_notify::NotifyState::Watchdog]);
                self.next_watchdog = now + period;
            }
        }
    }

    fn on_bus_opened(&mut self, switched: bool) {
        // The back-off is reset only once the new socket has carried a frame:
        // an interface that is down still opens, and would otherwise be
        // reopened every few milliseconds for as long as it stays down.
        if !self.ready_sent {
            info!(interface = %self.config.file.interface.get_ref(), corners = self.ecu.settings().corners.len(), gains = %self.config.gains_summary(), "damper-ecu running");
            systemd_notify(&[sd_notify::NotifyState::Ready]);
            self.ready_sent = true;
        } else if switched {
            self.summary.switched += 1;
            info!(interface = %self.config.file.interface.get_ref(), "moved to the socket of the new configuration");
        } else {
            self.summary.reopened += 1;
            info!(interface = %self.config.file.interface.get_ref(), "CAN interface reopened");
        }
        self.rx_clock.socket_opened(self.now());
        self.consecutive_tx_failures = 0;
        self.tx_failing_since = None;
    }

    /// Serves one socket. Time first: before each frame, whatever deadline
    /// is due is handled, so a flood of input can delay a timeout, a
    /// fail-safe repeat, a status frame or the watchdog by a few frames'
    /// handling at most, never starve them. Time is the kernel's: a frame
    /// already waiting in the socket that was received at or before the due
    /// deadline is handled before it (up to [`MAX_FRAMES_AHEAD_OF_A_DEADLINE`]
    /// of them), so a loop that got to the deadline late decides as one that
    /// was on time would have, from the receive stamps alone.
    async fn serve(
        &mut self,
        bus: &O::Bus,
        timer: &mut C::Timer,
        requests: &mut mpsc::Receiver<ControlRequest>,
    ) -> Served<O::Bus> {
        // A frame taken from the socket while a deadline was due, with its
        // handling and receive times: received after the deadline, it waits
        // for the deadline's timers.
        let mut ahead: Option<(RxFrame, (Duration, Duration))> = None;
        let mut taken_ahead = 0usize;
        loop {
            let deadline = self.next_deadline();
            if self.now() >= deadline {
                if ahead.is_none() && taken_ahead < MAX_FRAMES_AHEAD_OF_A_DEADLINE {
                    match try_recv(bus).await {
                        Some(Ok(frame)) => {
                            taken_ahead += 1;
                            let times = self.frame_times(&frame);
                            ahead = Some((frame, times));
                        }
                        Some(Err(e)) => {
                            warn!(error = %e, "CAN receive failed; reopening");
                            return Served::Reopen;
                        }
                        None => {}
                    }
                }
                match ahead.take() {
                    Some((frame, times)) if times.1 <= deadline => {
                        if let Some(served) = self.on_received(bus, &frame, times).await {
                            return served;
                        }
                        continue;
                    }
                    later => {
                        // The timers due up to the next frame's receive time,
                        // while the loop is less than MAX_CATCH_UP_PERIODS
                        // behind it. A frame older than that (a stall: the
                        // process stopped or descheduled) must not replay the
                        // stall in virtual time, one fail-safe repeat per
                        // period missed, all sent at once: the timers then run
                        // now and restart their cadence, as on any missed
                        // deadline.
                        let now = self.now();
                        let catch_up = self.config.settings.period * MAX_CATCH_UP_PERIODS;
                        let behind_a_frame = later.as_ref().is_some_and(|(_, (_, received_at))| {
                            now.saturating_sub(*received_at) >= catch_up
                        });
                        let at = match &later {
                            Some((_, (_, received_at))) if !behind_a_frame => {
                                (*received_at).min(now)
                            }
                            _ => now,
                        };
                        if behind_a_frame || taken_ahead >= MAX_FRAMES_AHEAD_OF_A_DEADLINE {
                            self.summary.timers_off_the_stamps += 1;
                        }
                        ahead = later;
                        taken_ahead = 0;
                        if let Some(served) = self.on_timer(bus, at).await {
                            return served;
                        }
                        continue;
                    }
                }
            }
            if let Some((frame, times)) = ahead.take() {
                if let Some(served) = self.on_received(bus, &frame, times).await {
                    return served;
                }
                continue;
            }
            let failing_too_long = self
                .tx_failing_since
                .is_some_and(|since| self.now().saturating_sub(since) >= TX_FAILING_REOPEN_AFTER);
            if self.consecutive_tx_failures > MAX_CONSECUTIVE_TX_FAILURES || failing_too_long {
                warn!("sends keep failing; reopening the interface");
                return Served::Reopen;
            }
            tokio::select! {
                biased;
                request = requests.recv() => match request {
                    Some(ControlRequest::Reload) => {
                        if let Some(served) = self.on_reload_request(bus).await {
                            return served;
                        }
                    }
                    Some(ControlRequest::Shutdown) => return Served::Shutdown,
                    None => return Served::SignalsLost,
                },
                _ = timer.sleep_until(deadline) => {}
                received = bus.recv() => match received {
                    Ok(frame) => {
                        let times = self.frame_times(&frame);
                        if let Some(served) = self.on_received(bus, &frame, times).await {
                            return served;
                        }
                    }
                    Err(e) => {
                        warn!(error = %e, "CAN receive failed; reopening");
                        return Served::Reopen;
                    }
                },
            }
        }
    }

    /// A received frame, data or error, handled at `times` (see
    /// [`Daemon::frame_times`]).
    async fn on_received(
        &mut self,
        bus: &O::Bus,
        frame: &RxFrame,
        times: (Duration, Duration),
    ) -> Option<Served<O::Bus>> {
        if frame.error {
            if self
                .ecu
                .on_error_frame(times.0, frame.id(), frame.payload())
                == BusAction::Reopen
            {
                info!("CAN controller restarted after bus-off; reopening");
                return Some(Served::Reopen);
            }
            return None;
        }
        self.on_frame(bus, frame, times).await;
        None
    }

    /// When a frame is handled and when it was received, on the loop's
    /// clock: the receive time from the kernel's stamp, mapped onto the
    /// monotonic clock, so a frame that waited in the socket through a stall
    /// is judged by when it arrived, whatever the wall clock did since.
    /// Error frames (and frames without a stamp) count as received now.
    fn frame_times(&mut self, frame: &RxFrame) -> (Duration, Duration) {
        match frame.rx_time {
            Some(stamp) if !frame.error && self.clock.is_monotonic() => {
                let now = self.sample_clocks();
                let at = self.rx_clock.map(unix_ns(stamp), now).unwrap_or(now);
                (now, at)
            }
            _ => {
                let now = self.now();
                (now, now)
            }
        }
    }

    /// Reads both clocks and feeds the offset between them to the receive
    /// clock; returns the monotonic reading (the loop's `now`).
    fn sample_clocks(&mut self) -> Duration {
        for _ in 0..CLOCK_SAMPLE_TRIES {
            let before = self.now();
            let wall = SystemTime::now();
            let after = self.now();
            let gap = after.saturating_sub(before);
            if gap <= CLOCK_SAMPLE_MAX_GAP {
                if let Some(step) = self.rx_clock.sample_between(unix_ns(wall), before, after) {
                    self.summary.clock_steps += 1;
                    warn!(
                        step_s = step.by_ns as f64 * 1e-9,
                        "the wall clock stepped: frames stamped before the step are judged on the clock before it"
                    );
                }
                return after;
            }
        }
        self.now()
    }

    async fn on_frame(&mut self, bus: &O::Bus, frame: &RxFrame, times: (Duration, Duration)) {
        #[cfg(feature = "fault-injection")]
        if let Some(n) = self.panic_after_frames.as_mut() {
            *n = n.saturating_sub(1);
            if *n == 0 {
                panic!("fault injection: DAMPER_ECU_PANIC_AFTER_FRAMES reached");
            }
        }
        self.backoff = REOPEN_BACKOFF_MIN;
        let (now, received_at) = times;
        // A frame that does not verify never reaches the core: for the
        // corner it is a frame that did not come (counted by reason).
        let payload = match self.secured.open(frame.id(), frame.payload()) {
            Ok(payload) => payload,
            Err(rejection) => {
                debug!(id = frame.id(), %rejection, "authenticated frame rejected");
                return;
            }
        };
        let out = self
            .ecu
            .on_frame_received(now, received_at, frame.id(), payload);
        if !out.is_empty() {
            let sent = send_frames(bus, &mut self.secured, out).await;
            self.count_sent(sent);
            let latency = self.now().saturating_sub(received_at);
            self.ecu
                .record_latency(latency.as_micros().min(u64::MAX as u128) as u64);
        }
    }

    /// The core's timers due at `at` (now, or the receive time of a frame
    /// waiting to be handled after them), the watchdog, the stats line and
    /// a pending reload.
    async fn on_timer(&mut self, bus: &O::Bus, at: Duration) -> Option<Served<O::Bus>> {
        let sent = send_frames(bus, &mut self.secured, self.ecu.on_timer(at)).await;
        let (frames, failures) = (sent.frames, self.count_sent(sent));
        if failures == 0 && frames > 0 {
            self.backoff = REOPEN_BACKOFF_MIN;
        }
        let now = self.now();
        self.ping_watchdog_if_due(now);
        if let Some(freshness) = self.freshness.as_mut() {
            freshness.store_if_due(&self.secured, now);
        }
        if now >= self.next_stats_log {
            log_stats(&mut self.ecu, &self.summary, &self.secured, &self.config);
            self.next_stats_log = now + self.config.stats_log_period;
        }
        if self.reload_due_at().is_some_and(|at| now >= at) && !self.is_loading() {
            self.start_loading();
        }
        self.apply_loaded_if_done(bus).await
    }

    /// Whether a new configuration is being read.
    fn is_loading(&self) -> bool {
        self.loader.as_ref().is_some_and(ConfigLoader::is_busy)
    }

    /// Starts reading the configuration again on the loader thread.
    fn start_loading(&mut self) {
        self.reload_pending = false;
        self.last_reload_at = Some(self.now());
        if self.loader.is_none() {
            self.loader = start_loader(&self.clock);
        }
        match self.loader.as_mut() {
            Some(loader) => loader.request(self.config.path.clone()),
            None => {
                self.summary.refused_reloads += 1;
                warn!("reload refused: no thread to read the configuration on; the running configuration stays");
            }
        }
    }

    /// Applies the configuration read on the loader thread, once it is
    /// complete; a new configuration that needs another socket gets it
    /// opened before the old one is left.
    async fn apply_loaded_if_done(&mut self, bus: &O::Bus) -> Option<Served<O::Bus>> {
        let loaded = match self.loader.as_mut()?.try_take().await? {
            Ok(result) => result,
            Err(e) => {
                self.summary.refused_reloads += 1;
                warn!(error = %e, "reload failed; the running configuration stays");
                return None;
            }
        };
        if !self.apply(loaded, bus).await {
            return None;
        }
        match self.open_bus() {
            Ok(new) => Some(Served::Switch(new)),
            Err(e) => {
                warn!(interface = %self.config.file.interface.get_ref(), error = %e, "cannot open the socket of the new configuration; reopening");
                Some(Served::Reopen)
            }
        }
    }

    /// SIGHUP: applied at once, or folded into one reload at the end of the
    /// status period that began with the last one, so that a storm of
    /// signals costs one reload per status period and never starves the
    /// status frame, the fail-safe repeats or the frames.
    async fn on_reload_request(&mut self, bus: &O::Bus) -> Option<Served<O::Bus>> {
        if self.reload_pending {
            self.summary.coalesced_reloads += 1;
            return None;
        }
        self.reload_pending = true;
        if !self.is_loading() && self.reload_due_at().is_some_and(|at| self.now() >= at) {
            self.start_loading();
        }
        self.apply_loaded_if_done(bus).await
    }

    /// Applies the configuration read again on the loading thread, if all
    /// of it is valid. Fail-safe goes on `bus` first on the command messages
    /// the new configuration leaves (all of them when it names another
    /// interface). Returns whether the new configuration needs another socket
    /// (another interface, CAN FD or not, or other LVDT ids for the kernel
    /// filter).
    async fn apply(
        &mut self,
        loaded: Result<LoadedConfig, crate::files::error::FileError>,
        bus: &O::Bus,
    ) -> bool {
        match loaded {
            Ok(new) => {
                let old_rx_ids: Vec<u32> = self.ecu.rx_ids().collect();
                for w in &new.warnings {
                    warn!("{w}");
                }
                let now = self.now();
                let new_socket = new.file.interface != self.config.file.interface
                    || new.uses_fd() != self.config.uses_fd();
                // Another interface: every command message leaves this one,
                // whatever its id; fail-safe on all of them, here, first.
                let secured = match self.secured_for(&new) {
                    Ok(secured) => secured,
                    Err(reason) => {
                        self.summary.refused_reloads += 1;
                        warn!(%reason, "reload refused; the running configuration stays");
                        return false;
                    }
                };
                if new.file.interface != self.config.file.interface {
                    let mut copy = self.ecu.clone();
                    let sent = send_frames(bus, &mut self.secured, copy.fail_safe_all()).await;
                    self.count_sent(sent);
                }
                // Fail-safe on the command messages left goes out under the
                // running keys; the new configuration's under its own.
                let sent = send_frames(
                    bus,
                    &mut self.secured,
                    self.ecu.reconfigure(new.settings.clone(), now),
                )
                .await;
                self.count_sent(sent);
                let mut secured = secured;
                secured.continue_from(&self.secured);
                self.secured = secured;
                let new_socket = new_socket || self.ecu.rx_ids().ne(old_rx_ids);
                if new.stats_log_period != self.config.stats_log_period {
                    self.next_stats_log = now + new.stats_log_period;
                }
                self.config = new;
                arm_fail_safe(
                    self.config.file.interface.get_ref(),
                    &self.ecu,
                    &self.secured,
                );
                self.summary.reloads += 1;
                info!(gains = %self.config.gains_summary(), "configuration reloaded");
                new_socket
            }
            Err(e) => {
                self.summary.refused_reloads += 1;
                warn!(error = %e, "reload refused; the running configuration stays");
                false
            }
        }
    }

    /// The SecOC layer of a reloaded configuration, built from its keys (a
    /// rotation among them); the caller makes it go on from the running
    /// layer's freshness values once the last frames under the running
    /// keys are sent. Turning authentication on or off, or moving its state file,
    /// takes a restart (the trip counter is started once per run): such a
    /// reload is refused.
    fn secured_for(&self, new: &LoadedConfig) -> Result<SecuredBus, String> {
        match (&self.config.secoc, &new.secoc) {
            (None, None) => Ok(SecuredBus::plain()),
            (Some(old), Some(secoc)) => {
                if old.state_file != secoc.state_file {
                    return Err("[secoc] state_file changed: restart the service to move the freshness state".into());
                }
                // The margin a restart after a crash skips follows from the
                // store interval: it changes with a restart only.
                if old.store_interval != secoc.store_interval
                    || old.crash_margin_frames != secoc.crash_margin_frames
                {
                    return Err("[secoc] store_interval_ms (or the period it is counted in) changed: restart the service to change the freshness state's cadence".into());
                }
                let (Some(keys), Some(keeper)) = (&new.keys, &self.freshness) else {
                    return Err("the keys of the new configuration were not read".into());
                };
                // A data id new to this run resumes from the state read at
                // start, as it would have then.
                Ok(secoc.build(End::Ecu, keys, &keeper.started()))
            }
            (None, Some(_)) => Err("the new configuration authenticates messages and the running one does not: restart the service to turn [secoc] on".into()),
            (Some(_), None) => Err("the new configuration authenticates no message and the running one does: restart the service to turn [secoc] off".into()),
        }
    }

    /// Counts what [`send_frames`] did: each failure in the core, and the
    /// run of failing sends (reopen after too many). Returns the failures.
    fn count_sent(&mut self, sent: Sent) -> usize {
        let failures = sent.failures;
        for _ in 0..failures {
            self.ecu.on_tx_error();
        }
        if sent.no_device {
            // The interface was deleted: this socket will never work
            // again, reopen now rather than after many failed sends.
            self.consecutive_tx_failures = MAX_CONSECUTIVE_TX_FAILURES + 1;
        }
        if sent.frames > 0 {
            if failures > 0 {
                self.consecutive_tx_failures += 1;
                let now = self.now();
                self.tx_failing_since.get_or_insert(now);
            } else {
                self.consecutive_tx_failures = 0;
                self.tx_failing_since = None;
            }
        }
        failures
    }

    async fn shutdown(&mut self, bus: &O::Bus) {
        systemd_notify(&[sd_notify::NotifyState::Stopping]);
        let sent = send_frames(bus, &mut self.secured, self.ecu.fail_safe_all()).await;
        self.count_sent(sent);
        info!(
            reopened = self.summary.reopened,
            reloads = self.summary.reloads,
            "fail-safe sent on every corner; stopping"
        );
        log_stats(&mut self.ecu, &self.summary, &self.secured, &self.config);
        if let Some(keeper) = self.freshness.take() {
            self.summary.freshness_store_failures = keeper.failed_stores();
            if let Err(e) = keeper.stop(&self.secured) {
                warn!(error = %e, "cannot store the freshness state at stop; the next start resumes a margin further on");
            }
        }
    }

    fn stopped(&self) -> RunSummary {
        systemd_notify(&[sd_notify::NotifyState::Stopping]);
        let stats = self.ecu.stats();
        RunSummary {
            missed_deadlines: stats.missed_deadlines,
            unknown_frames: stats.unknown_frames,
            tx_errors: stats.tx_errors,
            max_latency_us: stats.latency.max_us,
            bus_errors: stats.bus_errors,
            corners: self
                .ecu
                .corner_stats()
                .map(|(name, state, stats)| CornerCounters {
                    name,
                    state: format!("{state:?}"),
                    stats,
                })
                .collect(),
            secoc: secoc_counters(&self.secured, &self.config),
            ..self.summary.clone()
        }
    }
}

/// Each authenticated message's counters, with its DBC name.
fn secoc_counters(secured: &SecuredBus, config: &LoadedConfig) -> Vec<SecocCounters> {
    secured
        .counters()
        .into_iter()
        .map(|counters| SecocCounters {
            message: config.message_name(counters.id),
            counters,
        })
        .collect()
}

/// What sending one event's frames came to.
struct Sent {
    /// Frames there were to send.
    frames: usize,
    /// Sends that failed.
    failures: usize,
    /// A send failed because the interface is gone (`ENODEV`).
    no_device: bool,
}

/// Sends everything in `out` on `bus`, in order, each failure logged; the
/// caller counts them ([`Daemon::count_sent`]) once the core's frames are
/// no longer borrowed.
///
/// Each frame goes through `secured` first: authenticated if its message
/// is, and not sent at all if it cannot be (counted in `secured`).
async fn send_frames(
    bus: &impl crate::shell::can::CanIo,
    secured: &mut SecuredBus,
    out: Outgoing<'_>,
) -> Sent {
    let mut sent = Sent {
        frames: out.len(),
        failures: 0,
        no_device: false,
    };
    for frame in out.frames() {
        let Ok(frame) = secured.seal(frame) else {
            // Not a send: counted in `secured`, never as bus traffic.
            sent.frames -= 1;
            debug!(id = frame.id(), "frame not authenticated; not sent");
            continue;
        };
        let (id, data) = (frame.id(), frame.payload());
        if let Err(e) = bus.send(id, data).await {
            sent.failures += 1;
            debug!(error = %e, id, "send failed");
            sent.no_device |= e.raw_os_error() == Some(libc::ENODEV);
        }
    }
    sent
}

/// The next frame if one is already waiting in the socket, without waiting.
async fn try_recv(bus: &impl crate::shell::can::CanIo) -> Option<io::Result<RxFrame>> {
    tokio::select! {
        biased;
        received = bus.recv() => Some(received),
        _ = std::future::ready(()) => None,
    }
}

/// Nanoseconds since the Unix epoch (negative before it).
fn unix_ns(t: SystemTime) -> i128 {
    match t.duration_since(SystemTime::UNIX_EPOCH) {
        Ok(d) => d.as_nanos() as i128,
        Err(e) => -(e.duration().as_nanos() as i128),
    }
}

/// The daemon's event loop (see [`Daemon`]) on the kernel's clock. Returns
/// after a [`ControlRequest::Shutdown`] with fail-safe sent on every corner.
pub async fn run_ecu<O: BusOpener>(
    config: LoadedConfig,
    opener: O,
    requests: mpsc::Receiver<ControlRequest>,
) -> Result<RunSummary, ShellError> {
    Daemon::new(config, opener).run(requests).await
}

/// [`run_ecu`] on another clock (the tests' paused tokio clock).
pub async fn run_ecu_with_clock<O: BusOpener, C: LoopClock>(
    config: LoadedConfig,
    opener: O,
    requests: mpsc::Receiver<ControlRequest>,
    clock: C,
) -> Result<RunSummary, ShellError> {
    Daemon::with_clock(config, opener, clock)
        .run(requests)
        .await
}

fn log_stats(ecu: &mut Ecu, summary: &RunSummary, secured: &SecuredBus, config: &LoadedConfig) {
    for c in secoc_counters(secured, config) {
        let (r, s) = (
            c.counters.received.unwrap_or_default(),
            c.counters.sent.unwrap_or_default(),
        );
        info!(
            message = %c.message,
            data_id = c.counters.data_id,
            accepted = r.accepted,
            rejected_mac = r.mac,
            rejected_freshness = r.freshness,
            rejected_window = r.window,
            rejected_length = r.length,
            resynchronised = r.resynchronised,
            authenticated = s.authenticated,
            refused = s.refused,
            "authentication counters"
        );
    }
    for (name, state, s) in ecu.corner_stats() {
        info!(
            corner = name,
            state = ?state,
            ok = s.frames_ok,
            setpoints = s.setpoints_sent,
            fail_safe = s.fail_safe_sent,
            held = s.held_sent,
            crc = s.wrong_crc,
            repeated = s.repeated,
            sequence = s.wrong_sequence,
            lost = s.frames_lost,
            implausible = s.implausible,
            stale = s.stale,
            timeouts = s.timeouts,
            "corner counters"
        );
    }
    // The quantiles and maximum of this stats period, and the maximum since
    // start beside them: one outlier marks one period, not every line after.
    let window = ecu.take_latency_window();
    let stats = ecu.stats();
    info!(
        frames = window.count,
        p50_us = window.quantile_us(0.5),
        p99_us = window.quantile_us(0.99),
        max_us = window.max_us,
        max_since_start_us = stats.latency.max_us,
        missed_deadlines = stats.missed_deadlines,
        clock_steps = summary.clock_steps,
        timers_off_the_stamps = summary.timers_off_the_stamps,
        reloads = summary.reloads,
        reload_requests_coalesced = summary.coalesced_reloads,
        error_frames = stats.bus_errors.error_frames,
        bus_off = stats.bus_errors.bus_off,
        error_passive = stats.bus_errors.error_passive,
        error_warning = stats.bus_errors.error_warning,
        no_ack = stats.bus_errors.no_ack,
        restarted = stats.bus_errors.restarted,
        bus_state = ?ecu.bus_state(),
        tx_errors = stats.tx_errors,
        unknown_frames = stats.unknown_frames,
        "latency (kernel rx to send)"
    );
}

/// Installs SIGTERM, SIGINT and SIGHUP handlers that feed `run_ecu`. Call
/// it first thing in the runtime, before the configuration is read: from
/// then on a SIGHUP waits for the loop (where it reloads) and a SIGTERM
/// ends it cleanly, instead of the default action killing the process.
///
/// A reload asked for while the request queue is full is dropped (a reload
/// queued before it reads the file as it then is); a shutdown always gets
/// through.
pub fn forward_signals() -> io::Result<mpsc::Receiver<ControlRequest>> {
    use tokio::signal::unix::{signal, SignalKind};
    let (tx, rx) = mpsc::channel(8);
    let mut term = signal(SignalKind::terminate())?;
    let mut int = signal(SignalKind::interrupt())?;
    let mut hup = signal(SignalKind::hangup())?;
    tokio::spawn(async move {
        loop {
            let request = tokio::select! {
                _ = term.recv() => ControlRequest::Shutdown,
                _ = int.recv() => ControlRequest::Shutdown,
                _ = hup.recv() => ControlRequest::Reload,
            };
            let delivered = match request {
                ControlRequest::Reload => !matches!(
                    tx.try_send(request),
                    Err(mpsc::error::TrySendError::Closed(_))
                ),
                ControlRequest::Shutdown => tx.send(request).await.is_ok(),
            };
            if !delivered || request == ControlRequest::Shutdown {
                break;
            }
        }
    });
    Ok(rx)
}

/// Default config path of the daemon.
pub fn default_config_path() -> PathBuf {
    PathBuf::from("config/damper-ecu.toml")
}
