//! The daemon's shell: the run loop that moves frames and time into the
//! sans-I/O [`Ecu`] and its outputs back onto the bus, plus signals, reloads
//! and the systemd notify protocol.

use crate::core::contract::Frame;
use crate::core::ecu::{BusAction, Ecu, Outgoing};
use crate::files::config::LoadedConfig;
use crate::shell::can::{BusOpener, CanIo, RxFrame};
use std::io::{self, Write};
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::{Duration, SystemTime};
use tokio::sync::mpsc;
use tokio::time::Instant;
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
}

fn systemd_notify(state: &[sd_notify::NotifyState]) {
    // Not under systemd (no NOTIFY_SOCKET): nothing to do.
    let _ = sd_notify::notify(false, state);
}

/// Summary of a daemon run, returned on shutdown (for tests and logs).
#[derive(Debug, Clone, Default)]
pub struct RunSummary {
    /// Times the interface was reopened after a failure.
    pub reopened: u64,
    /// Reloads applied.
    pub reloads: u64,
    /// Reloads refused (the running configuration stayed).
    pub refused_reloads: u64,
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

fn arm_fail_safe(interface: &str, ecu: &Ecu) {
    // Successive rounds from one copy of the core carry successive rolling
    // counters, so a driver that drops a frame repeating the last counter
    // it saw still takes at least two of the three.
    let mut copy = ecu.clone();
    let frames = (0..PANIC_FAIL_SAFE_ROUNDS)
        .flat_map(|_| copy.fail_safe_all().frames().to_vec())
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

/// The daemon: the configuration, the core, and the shell's own state
/// (back-off, watchdog, stats cadence). One method per event; the loop in
/// [`Daemon::run`] only chooses which event comes next, time first.
pub struct Daemon<O: BusOpener> {
    config: LoadedConfig,
    opener: O,
    ecu: Ecu,
    epoch: Instant,
    summary: RunSummary,
    backoff: Duration,
    watchdog_period: Option<Duration>,
    next_watchdog: Instant,
    next_stats_log: Instant,
    ready_sent: bool,
    consecutive_tx_failures: u32,
    tx_failing_since: Option<Instant>,
    #[cfg(feature = "fault-injection")]
    panic_after_frames: Option<u64>,
}

/// How serving one socket ended.
enum Served {
    Shutdown,
    Reopen,
    SignalsLost,
}

impl<O: BusOpener> Daemon<O> {
    /// A daemon for a validated configuration.
    pub fn new(config: LoadedConfig, opener: O) -> Self {
        let epoch = Instant::now();
        let ecu = Ecu::new(config.settings.clone(), Duration::ZERO);
        let mut watchdog_usec = 0u64;
        // systemd expects a ping within WATCHDOG_USEC: ping at half of it.
        let watchdog_period = sd_notify::watchdog_enabled(false, &mut watchdog_usec)
            .then(|| Duration::from_micros(watchdog_usec / 2));
        arm_fail_safe(&config.file.interface, &ecu);
        Daemon {
            next_stats_log: epoch + config.stats_log_period,
            config,
            opener,
            ecu,
            epoch,
            summary: RunSummary::default(),
            backoff: REOPEN_BACKOFF_MIN,
            watchdog_period,
            next_watchdog: epoch,
            ready_sent: false,
            consecutive_tx_failures: 0,
            tx_failing_since: None,
            #[cfg(feature = "fault-injection")]
            panic_after_frames: std::env::var("DAMPER_ECU_PANIC_AFTER_FRAMES")
                .ok()
                .and_then(|v| v.parse().ok()),
        }
    }

    fn now(&self) -> Duration {
        Instant::now().duration_since(self.epoch)
    }

    /// The earliest of the core's deadline, the watchdog ping and the stats line.
    fn next_deadline(&self) -> Instant {
        let mut at = self.epoch + self.ecu.next_deadline();
        if self.watchdog_period.is_some() {
            at = at.min(self.next_watchdog);
        }
        at.min(self.next_stats_log)
    }

    /// Runs until a [`ControlRequest::Shutdown`], with fail-safe sent on
    /// every corner at the end, whatever ended it.
    pub async fn run(
        mut self,
        mut requests: mpsc::Receiver<ControlRequest>,
    ) -> Result<RunSummary, ShellError> {
        loop {
            let rx_ids: Vec<u32> = self.ecu.rx_ids().collect();
            let bus = match self.opener.open(
                &self.config.file.interface,
                &rx_ids,
                self.config.uses_fd(),
            ) {
                Ok(bus) => bus,
                Err(e) => {
                    warn!(interface = %self.config.file.interface, error = %e, retry_ms = self.backoff.as_millis() as u64, "cannot open CAN interface");
                    // No socket: nothing can be sent, so a shutdown ends here.
                    match self.wait_to_reopen(&mut requests, true).await {
                        Some(Served::Shutdown) => return Ok(self.stopped()),
                        Some(Served::SignalsLost) => return Err(ShellError::SignalsLost),
                        Some(Served::Reopen) | None => {}
                    }
                    self.backoff = (self.backoff * 2).min(REOPEN_BACKOFF_MAX);
                    continue;
                }
            };
            self.on_bus_opened();
            match self.serve(&bus, &mut requests).await {
                Served::Shutdown => {
                    self.shutdown(&bus).await;
                    return Ok(self.stopped());
                }
                Served::SignalsLost => {
                    self.shutdown(&bus).await;
                    return Err(ShellError::SignalsLost);
                }
                Served::Reopen => {}
            }
            drop(bus);
            // Requests wait for the next socket: a shutdown then still
            // sends fail-safe on it.
            self.wait_to_reopen(&mut requests, false).await;
        }
    }

    /// Waits one back-off before the next attempt to open the interface,
    /// pinging the watchdog meanwhile: a daemon waiting for its interface
    /// is alive, and a restart by systemd would not bring the interface
    /// back. With `answer_requests`, a request ends the wait (a reload is
    /// applied and the wait goes on).
    async fn wait_to_reopen(
        &mut self,
        requests: &mut mpsc::Receiver<ControlRequest>,
        answer_requests: bool,
    ) -> Option<Served> {
        let until = Instant::now() + self.backoff;
        loop {
            self.ping_watchdog_if_due(Instant::now());
            if Instant::now() >= until {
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
                    Some(ControlRequest::Reload) => { self.reload(); }
                },
                _ = tokio::time::sleep_until(wake) => {}
            }
        }
    }

    fn ping_watchdog_if_due(&mut self, now: Instant) {
        if let Some(period) = self.watchdog_period {
            if now >= self.next_watchdog {
                systemd_notify(&[sd_notify::NotifyState::Watchdog]);
                self.next_watchdog = now + period;
            }
        }
    }

    fn on_bus_opened(&mut self) {
        // The back-off is reset only once the new socket has carried a frame:
        // an interface that is down still opens, and would otherwise be
        // reopened every few milliseconds for as long as it stays down.
        if !self.ready_sent {
            info!(interface = %self.config.file.interface, corners = self.ecu.settings().corners.len(), "damper-ecu running");
            systemd_notify(&[sd_notify::NotifyState::Ready]);
            self.ready_sent = true;
        } else {
            self.summary.reopened += 1;
            info!(interface = %self.config.file.interface, "CAN interface reopened");
        }
        self.consecutive_tx_failures = 0;
        self.tx_failing_since = None;
    }

    /// Serves one socket. Time first: before each frame, whatever deadline
    /// is due is handled, so a flood of input can delay a timeout, a
    /// fail-safe repeat, a status frame or the watchdog by one frame's
    /// handling at most, never starve them.
    async fn serve(
        &mut self,
        bus: &O::Bus,
        requests: &mut mpsc::Receiver<ControlRequest>,
    ) -> Served {
        loop {
            if Instant::now() >= self.next_deadline() {
                self.on_timer(bus).await;
            }
            let failing_too_long = self
                .tx_failing_since
                .is_some_and(|since| since.elapsed() >= TX_FAILING_REOPEN_AFTER);
            if self.consecutive_tx_failures > MAX_CONSECUTIVE_TX_FAILURES || failing_too_long {
                warn!("sends keep failing; reopening the interface");
                return Served::Reopen;
            }
            let deadline = self.next_deadline();
            tokio::select! {
                biased;
                request = requests.recv() => match request {
                    Some(ControlRequest::Reload) => {
                        if self.reload() {
                            return Served::Reopen;
                        }
                    }
                    Some(ControlRequest::Shutdown) => return Served::Shutdown,
                    None => return Served::SignalsLost,
                },
                _ = tokio::time::sleep_until(deadline) => self.on_timer(bus).await,
                received = bus.recv() => match received {
                    Ok(frame) if frame.error => {
                        let now = self.now();
                        if self.ecu.on_error_frame(now, frame.id(), frame.payload()) == BusAction::Reopen {
                            info!("CAN controller restarted after bus-off; reopening");
                            return Served::Reopen;
                        }
                    }
                    Ok(frame) => self.on_frame(bus, &frame).await,
                    Err(e) => {
                        warn!(error = %e, "CAN receive failed; reopening");
                        return Served::Reopen;
                    }
                },
            }
        }
    }

    async fn on_frame(&mut self, bus: &O::Bus, frame: &RxFrame) {
        #[cfg(feature = "fault-injection")]
        if let Some(n) = self.panic_after_frames.as_mut() {
            *n = n.saturating_sub(1);
            if *n == 0 {
                panic!("fault injection: DAMPER_ECU_PANIC_AFTER_FRAMES reached");
            }
        }
        self.backoff = REOPEN_BACKOFF_MIN;
        let now = self.now();
        // The frame's age from the kernel's receive timestamp: a frame that
        // waited in the socket through a stall is judged by when it arrived.
        let age = frame
            .rx_time
            .and_then(|rx| SystemTime::now().duration_since(rx).ok())
            .unwrap_or(Duration::ZERO);
        let out =
            self.ecu
                .on_frame_received(now, now.saturating_sub(age), frame.id(), frame.payload());
        if !out.is_empty() {
            self.send(bus, &out).await;
            if let Some(rx) = frame.rx_time {
                if let Ok(latency) = SystemTime::now().duration_since(rx) {
                    self.ecu
                        .record_latency(latency.as_micros().min(u64::MAX as u128) as u64);
                }
            }
        }
    }

    async fn on_timer(&mut self, bus: &O::Bus) {
        let out = self.ecu.on_timer(self.now());
        let failures = self.send(bus, &out).await;
        if failures == 0 && !out.is_empty() {
            self.backoff = REOPEN_BACKOFF_MIN;
        }
        let now = Instant::now();
        self.ping_watchdog_if_due(now);
        if now >= self.next_stats_log {
            log_stats(&self.ecu);
            self.next_stats_log = now + self.config.stats_log_period;
        }
    }

    /// Sends everything in `out`; failures are counted by the core.
    async fn send(&mut self, bus: &O::Bus, out: &Outgoing) -> usize {
        let mut failures = 0;
        for (id, data) in out.iter() {
            if let Err(e) = bus.send(id, data).await {
                self.ecu.on_tx_error();
                failures += 1;
                debug!(error = %e, id, "send failed");
                if e.raw_os_error() == Some(libc::ENODEV) {
                    // The interface was deleted: this socket will never work
                    // again, reopen now rather than after many failed sends.
                    self.consecutive_tx_failures = MAX_CONSECUTIVE_TX_FAILURES + 1;
                }
            }
        }
        if !out.is_empty() {
            if failures > 0 {
                self.consecutive_tx_failures += 1;
                self.tx_failing_since.get_or_insert_with(Instant::now);
            } else {
                self.consecutive_tx_failures = 0;
                self.tx_failing_since = None;
            }
        }
        failures
    }

    /// SIGHUP: the whole configuration is read and validated again; applied
    /// only if all of it is valid. Returns whether the socket must be reopened
    /// (another interface or other LVDT ids for the kernel filter).
    fn reload(&mut self) -> bool {
        match LoadedConfig::load(&self.config.path) {
            Ok(new) => {
                let old_rx_ids: Vec<u32> = self.ecu.rx_ids().collect();
                for w in &new.warnings {
                    warn!("{w}");
                }
                let now = self.now();
                let reopen = new.file.interface != self.config.file.interface
                    || new.uses_fd() != self.config.uses_fd();
                self.ecu.reconfigure(new.settings.clone(), now);
                let reopen = reopen || self.ecu.rx_ids().ne(old_rx_ids);
                self.next_stats_log = Instant::now() + new.stats_log_period;
                self.config = new;
                arm_fail_safe(&self.config.file.interface, &self.ecu);
                self.summary.reloads += 1;
                info!("configuration reloaded");
                reopen
            }
            Err(e) => {
                self.summary.refused_reloads += 1;
                warn!(error = %e, "reload refused; the running configuration stays");
                false
            }
        }
    }

    async fn shutdown(&mut self, bus: &O::Bus) {
        systemd_notify(&[sd_notify::NotifyState::Stopping]);
        let out = self.ecu.fail_safe_all();
        self.send(bus, &out).await;
        info!(
            reopened = self.summary.reopened,
            reloads = self.summary.reloads,
            "fail-safe sent on every corner; stopping"
        );
        log_stats(&self.ecu);
    }

    fn stopped(&self) -> RunSummary {
        systemd_notify(&[sd_notify::NotifyState::Stopping]);
        self.summary.clone()
    }
}

/// The daemon's event loop (see [`Daemon`]). Returns after a
/// [`ControlRequest::Shutdown`] with fail-safe sent on every corner.
pub async fn run_ecu<O: BusOpener>(
    config: LoadedConfig,
    opener: O,
    requests: mpsc::Receiver<ControlRequest>,
) -> Result<RunSummary, ShellError> {
    Daemon::new(config, opener).run(requests).await
}

fn log_stats(ecu: &Ecu) {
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
    info!(
        p50_us = ecu.latency.quantile_us(0.5),
        p99_us = ecu.latency.quantile_us(0.99),
        max_us = ecu.latency.max_us,
        error_frames = ecu.bus_errors.error_frames,
        bus_off = ecu.bus_errors.bus_off,
        error_passive = ecu.bus_errors.error_passive,
        error_warning = ecu.bus_errors.error_warning,
        no_ack = ecu.bus_errors.no_ack,
        restarted = ecu.bus_errors.restarted,
        bus_state = ?ecu.bus_state(),
        tx_errors = ecu.tx_errors,
        unknown_frames = ecu.unknown_frames,
        "latency (kernel rx to send)"
    );
}

/// Installs SIGTERM, SIGINT and SIGHUP handlers that feed `run_ecu`.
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
            if tx.send(request).await.is_err() || request == ControlRequest::Shutdown {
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
