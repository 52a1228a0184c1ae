//! The imperative shell: SocketCAN sockets, the clock, signals and systemd.
//! Everything here moves bytes and time into the sans-I/O cores ([`Ecu`],
//! the plant emulator) and their outputs back onto the bus.

use crate::config::LoadedConfig;
use crate::ecu::{Ecu, Outgoing};
use crate::error::FileError;
use embedded_can::{Frame as _, Id};
use socketcan::{CanFilter, CanFrame, SocketOptions};
use std::future::Future;
use std::io;
use std::path::PathBuf;
use std::time::{Duration, SystemTime};
use tokio::sync::mpsc;
use tokio::time::Instant;
use tracing::{debug, info, warn};

/// One received frame, copied out of the socket (no allocation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RxFrame {
    pub id: u32,
    pub data: [u8; 8],
    pub len: u8,
    pub error: bool,
    /// Kernel receive timestamp (SO_TIMESTAMPNS), when available.
    pub rx_time: Option<SystemTime>,
}

impl RxFrame {
    pub fn payload(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }
}

/// A CAN bus the shell can use: SocketCAN in production, channels in tests.
pub trait CanIo {
    fn recv(&self) -> impl Future<Output = io::Result<RxFrame>>;
    fn send(&self, id: u32, data: &[u8]) -> impl Future<Output = io::Result<()>>;
}

/// A classic-CAN raw socket on an interface, through the `socketcan` crate.
pub struct SocketCanBus {
    socket: socketcan::tokio::CanSocket,
}

impl SocketCanBus {
    /// Opens `iface`. With `rx_ids`, the kernel filter passes only those
    /// standard ids (and error frames), so unrelated traffic never wakes us.
    pub fn open(iface: &str, rx_ids: Option<&[u32]>) -> io::Result<Self> {
        let socket = socketcan::tokio::CanSocket::open(iface)?;
        if let Some(ids) = rx_ids {
            let filters: Vec<CanFilter> = ids
                .iter()
                .map(|&id| CanFilter::new(id, 0x7FF | libc::CAN_EFF_FLAG | libc::CAN_RTR_FLAG))
                .collect();
            if filters.is_empty() {
                socket.set_filter_drop_all()?;
            } else {
                socket.set_filters(&filters)?;
            }
        }
        socket.set_error_filter_accept_all()?;
        socket.set_recv_timestamp(true)?;
        Ok(SocketCanBus { socket })
    }
}

fn copy_frame(frame: &CanFrame, rx_time: Option<SystemTime>) -> RxFrame {
    let mut data = [0u8; 8];
    let payload = frame.data();
    let len = payload.len().min(8);
    data[..len].copy_from_slice(&payload[..len]);
    let id = match frame.id() {
        Id::Standard(s) => s.as_raw() as u32,
        Id::Extended(e) => e.as_raw() | libc::CAN_EFF_FLAG,
    };
    RxFrame {
        id,
        data,
        len: len as u8,
        error: matches!(frame, CanFrame::Error(_)),
        rx_time,
    }
}

impl CanIo for SocketCanBus {
    async fn recv(&self) -> io::Result<RxFrame> {
        let (frame, ts) = self.socket.read_frame_with_timestamp().await?;
        Ok(copy_frame(&frame, Some(ts)))
    }

    async fn send(&self, id: u32, data: &[u8]) -> io::Result<()> {
        let sid = embedded_can::StandardId::new(id as u16)
            .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "id is not 11-bit"))?;
        let frame = CanFrame::new(sid, data)
            .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "payload over 8 bytes"))?;
        self.socket.write_frame(frame).await
    }
}

/// Sends everything in `out`; send failures are counted by the core.
pub async fn send_all(bus: &impl CanIo, ecu: &mut Ecu, out: &Outgoing) -> usize {
    let mut failures = 0;
    for (id, data) in out.iter() {
        if let Err(e) = bus.send(id, data).await {
            ecu.on_tx_error();
            failures += 1;
            debug!(error = %e, id, "send failed");
        }
    }
    failures
}

/// What the binary's signal handlers tell the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlRequest {
    /// SIGTERM / SIGINT: fail-safe on every corner, then exit 0.
    Shutdown,
    /// SIGHUP: reload config and gain; refused (and logged) if invalid.
    Reload,
}

#[derive(Debug, thiserror::Error)]
pub enum ShellError {
    #[error("{0}")]
    Config(#[from] FileError),
    #[error("{0}")]
    Io(#[from] io::Error),
}

/// Opens buses (again) after failures.
pub trait BusOpener {
    type Bus: CanIo;
    fn open(&self, iface: &str, rx_ids: &[u32]) -> io::Result<Self::Bus>;
}

pub struct SocketCanOpener;

impl BusOpener for SocketCanOpener {
    type Bus = SocketCanBus;
    fn open(&self, iface: &str, rx_ids: &[u32]) -> io::Result<SocketCanBus> {
        SocketCanBus::open(iface, Some(rx_ids))
    }
}

fn systemd_notify(state: &[sd_notify::NotifyState]) {
    // Not under systemd (no NOTIFY_SOCKET): nothing to do.
    let _ = sd_notify::notify(false, state);
}

/// Summary of a daemon run, returned on shutdown (for tests and logs).
#[derive(Debug, Clone, Default)]
pub struct RunSummary {
    pub reopened: u64,
    pub reloads: u64,
    pub refused_reloads: u64,
}

/// The daemon's event loop. Returns after a [`ControlRequest::Shutdown`]
/// with fail-safe sent on every corner.
pub async fn run_ecu<O: BusOpener>(
    mut config: LoadedConfig,
    opener: O,
    mut requests: mpsc::Receiver<ControlRequest>,
) -> Result<RunSummary, ShellError> {
    let epoch = Instant::now();
    let now = || Instant::now().duration_since(epoch);
    let mut ecu = Ecu::new(config.settings.clone(), now());
    let mut summary = RunSummary::default();
    let mut backoff = Duration::from_millis(10);
    let mut watchdog_usec = 0u64;
    let watchdog = sd_notify::watchdog_enabled(false, &mut watchdog_usec)
        .then(|| Duration::from_micros(watchdog_usec / 2));
    let mut next_watchdog = Instant::now();
    let mut next_stats_log = Instant::now() + config.stats_log_period;
    let mut ready_sent = false;
    loop {
        let rx_ids: Vec<u32> = ecu.rx_ids().collect();
        let bus = match opener.open(&config.file.interface, &rx_ids) {
            Ok(bus) => bus,
            Err(e) => {
                warn!(interface = %config.file.interface, error = %e, retry_ms = backoff.as_millis() as u64, "cannot open CAN interface");
                tokio::select! {
                    request = requests.recv() => if matches!(request, Some(ControlRequest::Shutdown) | None) {
                        systemd_notify(&[sd_notify::NotifyState::Stopping]);
                        return Ok(summary);
                    },
                    _ = tokio::time::sleep(backoff) => {}
                }
                backoff = (backoff * 2).min(Duration::from_secs(1));
                continue;
            }
        };
        // The back-off is reset only once the new socket has carried a frame:
        // an interface that is down still opens, and would otherwise be
        // reopened every few milliseconds for as long as it stays down.
        if !ready_sent {
            info!(interface = %config.file.interface, corners = ecu.settings().corners.len(), "damper-ecu running");
            systemd_notify(&[sd_notify::NotifyState::Ready]);
            ready_sent = true;
        } else {
            summary.reopened += 1;
            info!(interface = %config.file.interface, "CAN interface reopened");
        }
        let mut consecutive_tx_failures = 0u32;
        loop {
            let deadline = epoch + ecu.next_deadline();
            tokio::select! {
                biased;
                request = requests.recv() => match request {
                    Some(ControlRequest::Reload) => match LoadedConfig::load(&config.path) {
                        Ok(new) => {
                            let reopen = new.file.interface != config.file.interface
                                || new.settings.corners.iter().map(|c| c.lvdt.id).ne(ecu.rx_ids());
                            for w in &new.warnings {
                                warn!("{w}");
                            }
                            ecu.reconfigure(new.settings.clone(), now());
                            config = new;
                            summary.reloads += 1;
                            info!("configuration reloaded");
                            if reopen { break; }
                        }
                        Err(e) => {
                            summary.refused_reloads += 1;
                            warn!(error = %e, "reload refused; the running configuration stays");
                        }
                    },
                    Some(ControlRequest::Shutdown) | None => {
                        systemd_notify(&[sd_notify::NotifyState::Stopping]);
                        let out = ecu.fail_safe_all();
                        send_all(&bus, &mut ecu, &out).await;
                        info!(reopened = summary.reopened, reloads = summary.reloads, "fail-safe sent on every corner; stopping");
                        log_stats(&ecu);
                        return Ok(summary);
                    }
                },
                received = bus.recv() => match received {
                    Ok(frame) if frame.error => ecu.on_error_frame(),
                    Ok(frame) => {
                        backoff = Duration::from_millis(10);
                        let out = ecu.on_frame(now(), frame.id, frame.payload());
                        if !out.is_empty() {
                            let failures = send_all(&bus, &mut ecu, &out).await;
                            consecutive_tx_failures = if failures > 0 { consecutive_tx_failures + 1 } else { 0 };
                            if let Some(rx) = frame.rx_time {
                                if let Ok(latency) = SystemTime::now().duration_since(rx) {
                                    ecu.record_latency(latency.as_micros() as u64);
                                }
                            }
                        }
                    }
                    Err(e) => {
                        warn!(error = %e, "CAN receive failed; reopening");
                        break;
                    }
                },
                _ = tokio::time::sleep_until(deadline) => {
                    let out = ecu.on_timer(now());
                    let failures = send_all(&bus, &mut ecu, &out).await;
                    consecutive_tx_failures = if failures > 0 { consecutive_tx_failures + 1 } else { 0 };
                    if failures == 0 && !out.is_empty() {
                        backoff = Duration::from_millis(10);
                    }
                    if let Some(period) = watchdog {
                        if Instant::now() >= next_watchdog {
                            systemd_notify(&[sd_notify::NotifyState::Watchdog]);
                            next_watchdog = Instant::now() + period;
                        }
                    }
                    if Instant::now() >= next_stats_log {
                        log_stats(&ecu);
                        next_stats_log = Instant::now() + config.stats_log_period;
                    }
                }
            }
            if consecutive_tx_failures > 100 {
                warn!("sends keep failing; reopening the interface");
                break;
            }
        }
        drop(bus);
        tokio::time::sleep(backoff).await;
    }
}

fn log_stats(ecu: &Ecu) {
    for (name, state, s) in ecu.corner_stats() {
        info!(
            corner = name,
            state = ?state,
            ok = s.frames_ok,
            setpoints = s.setpoints_sent,
            fail_safe = s.fail_safe_sent,
            crc = s.wrong_crc,
            repeated = s.repeated,
            sequence = s.wrong_sequence,
            lost = s.frames_lost,
            implausible = s.implausible,
            timeouts = s.timeouts,
            "corner counters"
        );
    }
    info!(
        p50_us = ecu.latency.quantile_us(0.5),
        p99_us = ecu.latency.quantile_us(0.99),
        max_us = ecu.latency.max_us,
        error_frames = ecu.error_frames,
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

/// How the emulator paces itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// One step when the setpoints for the last frames have arrived (or
    /// `reply_timeout` passed): deterministic, as fast as the bus allows.
    Lockstep { reply_timeout: Duration },
    /// Wall clock at Td; counts overruns and late setpoints.
    Realtime,
}

/// Runs the emulated vehicle for `steps` control periods on `bus`.
pub async fn run_plant(
    bus: &impl CanIo,
    plant: &mut crate::emulator::PlantEmulator,
    steps: usize,
    pacing: Pacing,
    td: Duration,
) -> io::Result<()> {
    match pacing {
        Pacing::Lockstep { reply_timeout } => {
            for _ in 0..steps {
                for f in plant.publish() {
                    bus.send(f.id, &f.data[..f.dlc as usize]).await?;
                }
                let deadline = Instant::now() + reply_timeout;
                while !plant.all_replied() {
                    tokio::select! {
                        r = bus.recv() => { let frame = r?; if !frame.error { plant.on_frame(frame.id, frame.payload()); } }
                        _ = tokio::time::sleep_until(deadline) => break,
                    }
                }
                plant.advance();
            }
        }
        Pacing::Realtime => {
            let mut ticker = tokio::time::interval(td);
            ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
            let start = Instant::now();
            ticker.tick().await;
            for k in 0..steps {
                for f in plant.publish() {
                    bus.send(f.id, &f.data[..f.dlc as usize]).await?;
                }
                loop {
                    tokio::select! {
                        biased;
                        _ = ticker.tick() => break,
                        r = bus.recv() => { let frame = r?; if !frame.error { plant.on_frame(frame.id, frame.payload()); } }
                    }
                }
                let late: u64 = plant.corners.iter().filter(|c| c.awaiting_reply).count() as u64;
                plant.figures.late += late;
                for c in plant.corners.iter_mut() {
                    c.awaiting_reply = false;
                }
                if Instant::now() > start + td * (k as u32 + 2) {
                    plant.figures.overruns += 1;
                }
                plant.advance();
            }
        }
    }
    Ok(())
}
