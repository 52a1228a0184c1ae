//! The daemon's event loop on an in-memory bus with tokio's paused clock: the
//! timeouts, fail-safe cadence and shutdown of the real shell code, exactly
//! in virtual time.

mod common;

use damper_ecu::core::contract::Mode;
use damper_ecu::files::config::LoadedConfig;
use damper_ecu::shell::can::{BusOpener, CanIo, RxFrame};
use damper_ecu::shell::ecu::{run_ecu, run_ecu_with_clock, ControlRequest, TokioClock};
use std::io;
use std::path::Path;
use std::sync::Mutex;
use std::time::Duration;
use tokio::sync::mpsc;
use tokio::time::Instant;

struct ChannelBus {
    rx: tokio::sync::Mutex<mpsc::UnboundedReceiver<RxFrame>>,
    sent: mpsc::UnboundedSender<(Instant, u32, Vec<u8>)>,
}

impl CanIo for ChannelBus {
    async fn recv(&self) -> io::Result<RxFrame> {
        self.rx
            .lock()
            .await
            .recv()
            .await
            .ok_or_else(|| io::Error::other("bus closed"))
    }
    async fn send(&self, id: u32, data: &[u8]) -> io::Result<()> {
        self.sent
            .send((Instant::now(), id, data.to_vec()))
            .map_err(|_| io::Error::other("closed"))
    }
}

struct OnceOpener(Mutex<Option<ChannelBus>>);

impl BusOpener for OnceOpener {
    type Bus = ChannelBus;
    fn open(&self, _: &str, _: &[u32], _: bool) -> io::Result<ChannelBus> {
        self.0
            .lock()
            .unwrap()
            .take()
            .ok_or_else(|| io::Error::other("no more buses"))
    }
}

fn frame(config: &LoadedConfig, deflection: f64, rate: f64, counter: u8) -> RxFrame {
    let lvdt = config.settings.corners[0].lvdt;
    RxFrame::data(lvdt.id, lvdt.encode(deflection, rate, counter).payload()).expect("a CAN length")
}

#[tokio::test(start_paused = true)]
async fn silence_gives_fail_safe_exactly_at_the_timeout_then_shutdown_is_fail_safe() {
    let mut config = LoadedConfig::load(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/damper-ecu-per-corner.toml"
    )))
    .unwrap();
    config.settings.corners.truncate(1);
    let command = config.settings.corners[0].command;
    let (frames_tx, frames_rx) = mpsc::unbounded_channel();
    let (sent_tx, mut sent_rx) = mpsc::unbounded_channel();
    let (requests_tx, requests_rx) = mpsc::channel(4);
    let opener = OnceOpener(Mutex::new(Some(ChannelBus {
        rx: tokio::sync::Mutex::new(frames_rx),
        sent: sent_tx,
    })));
    let daemon = tokio::spawn(run_ecu_with_clock(
        config.clone(),
        opener,
        requests_rx,
        TokioClock::new(),
    ));

    // Start-up: fail-safe at the nominal period before any LVDT data.
    tokio::time::sleep(Duration::from_millis(10)).await;
    let mut startup = Vec::new();
    while let Ok(f) = sent_rx.try_recv() {
        startup.push(f);
    }
    assert!(
        startup.len() >= 9,
        "{} fail-safe frames in 10 ms",
        startup.len()
    );
    assert!(startup
        .iter()
        .all(|(_, id, d)| *id == command.id && command.decode(d).unwrap().mode == Mode::FailSafe));

    // Five valid frames, 1 ms apart: five semi-active setpoints at once.
    let mut last = Instant::now();
    for k in 0..5u8 {
        let sent_at = Instant::now();
        frames_tx.send(frame(&config, 0.01, 0.2, k)).unwrap();
        tokio::time::sleep(Duration::from_millis(1)).await;
        loop {
            let (at, _, data) = sent_rx.recv().await.unwrap();
            let mode = command.decode(&data).unwrap().mode;
            if mode == Mode::SemiActive {
                // Answered at the instant it arrived.
                assert_eq!(at, sent_at, "semi-active setpoint delayed");
                last = at;
                break;
            }
            // Time first: a start-up fail-safe due at the same instant goes
            // out before the frame is handled; never once data is trusted.
            assert_eq!(
                (k, mode),
                (0, Mode::FailSafe),
                "only start-up fail-safe before the first answer"
            );
        }
    }
    // Silence: the first fail-safe frame exactly one timeout after the last frame.
    let (at, _, data) = sent_rx.recv().await.unwrap();
    let setpoint = command.decode(&data).unwrap();
    assert_eq!((setpoint.current_a, setpoint.mode), (0.5, Mode::FailSafe));
    let timeout = config.settings.lvdt_timeout;
    let after = at.duration_since(last);
    assert!(
        after <= timeout && after + Duration::from_millis(1) >= timeout,
        "fail-safe {after:?} after the last frame, timeout {timeout:?}"
    );
    // …then at the nominal period.
    let (next, _, _) = sent_rx.recv().await.unwrap();
    assert_eq!(next.duration_since(at), config.settings.period);

    // SIGTERM: fail-safe, then the loop ends cleanly.
    requests_tx.send(ControlRequest::Shutdown).await.unwrap();
    let summary = daemon.await.unwrap().unwrap();
    assert_eq!(summary.reopened, 0);
    let mut tail = Vec::new();
    while let Ok(f) = sent_rx.try_recv() {
        tail.push(f);
    }
    let (_, _, last_frame) = tail.last().expect("fail-safe on shutdown");
    assert_eq!(command.decode(last_frame).unwrap().mode, Mode::FailSafe);
}

/// The daemon's loop on tokio's (paused) clock over an in-memory bus: the
/// frames to feed it, what it sent, its requests, and the loop itself.
#[allow(clippy::type_complexity)]
fn spawn_on_channel_bus(
    config: LoadedConfig,
) -> (
    mpsc::UnboundedSender<RxFrame>,
    mpsc::UnboundedReceiver<(Instant, u32, Vec<u8>)>,
    mpsc::Sender<ControlRequest>,
    tokio::task::JoinHandle<
        Result<damper_ecu::shell::ecu::RunSummary, damper_ecu::shell::ecu::ShellError>,
    >,
) {
    let (frames_tx, frames_rx) = mpsc::unbounded_channel();
    let (sent_tx, sent_rx) = mpsc::unbounded_channel();
    let (requests_tx, requests_rx) = mpsc::channel(4);
    let opener = OnceOpener(Mutex::new(Some(ChannelBus {
        rx: tokio::sync::Mutex::new(frames_rx),
        sent: sent_tx,
    })));
    let daemon = tokio::spawn(run_ecu_with_clock(
        config,
        opener,
        requests_rx,
        TokioClock::new(),
    ));
    (frames_tx, sent_rx, requests_tx, daemon)
}

/// The per-corner shipped config with absolute paths, written to `dir`.
fn per_corner_config(dir: &Path) -> (std::path::PathBuf, String) {
    let text = common::shipped_config("damper-ecu-per-corner.toml", &[]);
    let path = dir.join("ecu.toml");
    std::fs::write(&path, &text).unwrap();
    (path, text)
}

#[tokio::test(start_paused = true)]
async fn a_bad_reload_is_refused_and_the_loop_keeps_running() {
    let dir = tempfile::tempdir().unwrap();
    let (path, text) = per_corner_config(dir.path());
    let config = LoadedConfig::load(&path).unwrap();
    let status_period = config.settings.status_period;
    let (_frames_tx, mut sent_rx, requests_tx, daemon) = spawn_on_channel_bus(config);
    tokio::time::sleep(Duration::from_millis(5)).await;
    std::fs::write(
        &path,
        text.replace("max_current_a = 1.8", "max_current_a = 9.0"),
    )
    .unwrap();
    requests_tx.send(ControlRequest::Reload).await.unwrap();
    tokio::time::sleep(Duration::from_millis(5)).await;
    std::fs::write(
        &path,
        text.replace("fail_safe_current_a = 0.5", "fail_safe_current_a = 0.7"),
    )
    .unwrap();
    let asked = Instant::now();
    requests_tx.send(ControlRequest::Reload).await.unwrap();
    // One reload per status period: the second waits for the end of the
    // period that the first (refused) one began, then takes effect.
    tokio::time::sleep(status_period + Duration::from_millis(5)).await;
    let mut switched_at = None;
    while let Ok((at, id, data)) = sent_rx.try_recv() {
        if id == 0x120 && data[0..2] == 700u16.to_le_bytes() && switched_at.is_none() {
            switched_at = Some(at);
        }
        if switched_at.is_none() && id == 0x120 {
            assert_eq!(
                data[0..2],
                500u16.to_le_bytes(),
                "fail-safe 0.5 A until the reload"
            );
        }
    }
    let switched_at = switched_at.expect("the good reload took effect: fail-safe now 0.7 A");
    let waited = switched_at.duration_since(asked);
    assert!(
        waited + Duration::from_millis(5) >= status_period && waited <= status_period,
        "applied {waited:?} after it was asked, within one status period ({status_period:?}) of the first"
    );
    requests_tx.send(ControlRequest::Shutdown).await.unwrap();
    let summary = daemon.await.unwrap().unwrap();
    assert_eq!((summary.reloads, summary.refused_reloads), (1, 1));
}

/// A storm of SIGHUPs, one per millisecond for a second with the file
/// unchanged: at most one reload per status period is read, and neither
/// the status frame nor the fail-safe repeats lose their cadence.
#[tokio::test(start_paused = true)]
async fn a_reload_storm_costs_one_reload_per_status_period_and_no_cadence() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = per_corner_config(dir.path());
    let config = LoadedConfig::load(&path).unwrap();
    let period = config.settings.period;
    let status_period = config.settings.status_period;
    let (_frames_tx, mut sent_rx, requests_tx, daemon) = spawn_on_channel_bus(config);
    let start = Instant::now();
    for _ in 0..1000 {
        requests_tx.send(ControlRequest::Reload).await.unwrap();
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    let end = Instant::now();
    requests_tx.send(ControlRequest::Shutdown).await.unwrap();
    let summary = daemon.await.unwrap().unwrap();
    let mut sent = Vec::new();
    while let Ok(f) = sent_rx.try_recv() {
        if f.0 >= start && f.0 < end {
            sent.push(f);
        }
    }
    let seconds = end.duration_since(start).as_secs_f64();
    let most = (seconds / status_period.as_secs_f64()).ceil() as u64 + 1;
    assert!(
        summary.reloads <= most && summary.reloads >= most - 2,
        "{} reloads in {seconds} s ({} coalesced)",
        summary.reloads,
        summary.coalesced_reloads
    );
    let (statuses, status_gap) = cadence(&sent, 0x130);
    assert!(
        status_gap <= status_period + status_period / 10,
        "worst ECU_STATUS gap {status_gap:?} under the storm ({statuses} frames)"
    );
    let (fail_safe, fail_safe_gap) = cadence(&sent, 0x120);
    assert_eq!(fail_safe_gap, period, "{fail_safe} fail-safe frames of FL");
}

/// A bus that always has a frame ready: valid LVDT frames of the `flooded`
/// corners, round robin, each returned at once after `spacing` of busy
/// work (a frame's handling cost). It never yields, so a loop that reads the
/// bus before its timers never gets to them on it. Real time: tokio's paused
/// clock cannot advance under a task that never yields.
struct FloodBus {
    frames: Vec<(u32, Vec<Vec<u8>>)>,
    next: std::sync::Arc<std::sync::atomic::AtomicUsize>,
    spacing: Duration,
    sent: mpsc::UnboundedSender<(Instant, u32, Vec<u8>)>,
}

impl CanIo for FloodBus {
    async fn recv(&self) -> io::Result<RxFrame> {
        if self.frames.is_empty() {
            std::future::pending::<()>().await;
        }
        let ready = std::time::Instant::now() + self.spacing;
        while std::time::Instant::now() < ready {
            std::hint::spin_loop();
        }
        let k = self.next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let (id, payloads) = &self.frames[k % self.frames.len()];
        let round = k / self.frames.len();
        RxFrame::data(*id, &payloads[round % payloads.len()]).map_err(io::Error::other)
    }
    async fn send(&self, id: u32, data: &[u8]) -> io::Result<()> {
        self.sent
            .send((Instant::now(), id, data.to_vec()))
            .map_err(|_| io::Error::other("closed"))
    }
}

struct FloodOpener(Mutex<Option<FloodBus>>);

impl BusOpener for FloodOpener {
    type Bus = FloodBus;
    fn open(&self, _: &str, _: &[u32], _: bool) -> io::Result<FloodBus> {
        self.0
            .lock()
            .unwrap()
            .take()
            .ok_or_else(|| io::Error::other("no more buses"))
    }
}

/// One second of the four-corner daemon with `flooded` corners fed a frame
/// every `spacing` (each corner's counter in sequence): what it sent, and
/// how many frames the bus delivered.
async fn one_second_with_flood(
    flooded: &[usize],
    spacing: Duration,
) -> (Vec<(Instant, u32, Vec<u8>)>, usize) {
    let config = LoadedConfig::load(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/damper-ecu-per-corner.toml"
    )))
    .unwrap();
    let frames = flooded
        .iter()
        .map(|&c| {
            let lvdt = config.settings.corners[c].lvdt;
            let payloads = (0..16u8)
                .map(|counter| lvdt.encode(0.01, 0.2, counter).payload().to_vec())
                .collect();
            (lvdt.id, payloads)
        })
        .collect();
    let (sent_tx, mut sent_rx) = mpsc::unbounded_channel();
    let (requests_tx, requests_rx) = mpsc::channel(4);
    let delivered = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let opener = FloodOpener(Mutex::new(Some(FloodBus {
        frames,
        next: delivered.clone(),
        spacing,
        sent: sent_tx,
    })));
    // The daemon on a thread of its own: the flood never yields it, so the
    // test's own timer runs beside it.
    let daemon = std::thread::spawn(move || {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
            .block_on(run_ecu(config, opener, requests_rx))
    });
    tokio::time::sleep(Duration::from_secs(1)).await;
    // What was sent before the frames delivered so far were counted.
    let sent_cut = Instant::now();
    let delivered = delivered.load(std::sync::atomic::Ordering::Relaxed);
    requests_tx.send(ControlRequest::Shutdown).await.unwrap();
    // A loop that starves its requests as well would never end: give up.
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while !daemon.is_finished() {
        assert!(
            std::time::Instant::now() < deadline,
            "the daemon does not answer a shutdown under the flood"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    daemon.join().unwrap().unwrap();
    let mut sent = Vec::new();
    while let Ok(f) = sent_rx.try_recv() {
        if f.0 < sent_cut {
            sent.push(f);
        }
    }
    (sent, delivered)
}

/// Frames of `id` and the longest gap between two of them.
fn cadence(sent: &[(Instant, u32, Vec<u8>)], id: u32) -> (usize, Duration) {
    let times: Vec<Instant> = sent.iter().filter(|f| f.1 == id).map(|f| f.0).collect();
    let gap = times
        .windows(2)
        .map(|w| w[1] - w[0])
        .max()
        .unwrap_or_default();
    (times.len(), gap)
}

#[tokio::test]
async fn a_flood_of_valid_frames_starves_neither_the_silent_corner_nor_the_status() {
    // The case: three corners flooded with valid frames (one always
    // waiting, 20 µs of work each), the fourth silent. Unloaded, its
    // fail-safe goes at the 1 ms period and ECU_STATUS every 100 ms. Wall
    // time on a shared machine: the bounds allow for being descheduled; a
    // loop that reads the bus first sends none of them under the flood.
    let spacing = Duration::from_micros(20);
    let (quiet, _) = one_second_with_flood(&[], spacing).await;
    let (flooded, delivered) = one_second_with_flood(&[0, 1, 2], spacing).await;
    let (silent, status, answered) = (0x123, 0x130, 0x120);
    let (quiet_fail_safe, _) = cadence(&quiet, silent);
    let (flood_fail_safe, flood_gap) = cadence(&flooded, silent);
    let (quiet_status, _) = cadence(&quiet, status);
    let (flood_status, _) = cadence(&flooded, status);
    eprintln!(
        "silent corner: {quiet_fail_safe} fail-safe frames in 1 s unloaded, {flood_fail_safe} flooded (worst gap {flood_gap:?}); ECU_STATUS {quiet_status} / {flood_status}; {delivered} frames delivered"
    );
    assert!(quiet_fail_safe >= 400, "{quiet_fail_safe} unloaded");
    assert!(
        flood_fail_safe as f64 >= 0.8 * quiet_fail_safe as f64,
        "flooded {flood_fail_safe} against {quiet_fail_safe} fail-safe frames unloaded"
    );
    assert!(
        flood_status + 2 >= quiet_status && flood_status >= 8,
        "ECU_STATUS {flood_status} flooded, {quiet_status} unloaded"
    );
    // The flood itself was served: frames kept coming and FL was answered
    // (each of its frames on a quiet machine; on a loaded one a thread
    // descheduled past the 3 ms LVDT timeout costs recovery_frames answers).
    assert!(delivered > 10_000, "{delivered} frames delivered in 1 s");
    let (answers, _) = cadence(&flooded, answered);
    assert!(
        2 * answers >= delivered / 3,
        "FL answered {answers} times of {} frames",
        delivered / 3
    );
}

/// The watchdog while the CAN interface cannot be opened (here: one that
/// does not exist): the daemon waits out its back-off (growing to 1 s) and
/// keeps pinging at half the watchdog interval, so systemd does not kill a
/// daemon that is alive and only waiting for its interface. The test plays
/// systemd's notify socket through `common::DaemonUnderTest`, as the vcan
/// tests do.
#[test]
fn the_watchdog_is_fed_while_the_interface_cannot_be_opened() {
    let dir = tempfile::tempdir().unwrap();
    let text = common::shipped_config(
        "damper-ecu-per-corner.toml",
        &[("interface = \"vcan0\"", "interface = \"nocan9\"")],
    );
    let cfg = dir.path().join("ecu.toml");
    std::fs::write(&cfg, text).unwrap();
    let daemon = common::DaemonUnderTest::with_config(&cfg)
        .watchdog(Duration::from_millis(400))
        .spawn();
    let mut pings = Vec::new();
    let start = std::time::Instant::now();
    // 3 s: the back-off has grown to its 1 s maximum by then.
    while start.elapsed() < Duration::from_secs(3) {
        let (at, message) = daemon.next_notify();
        assert!(message.contains("WATCHDOG=1"), "{message}");
        pings.push(at);
    }
    let stopped = daemon.stop();
    stopped.assert_success();
    assert!(
        stopped.log.matches("cannot open CAN interface").count() >= 5,
        "the open kept failing, with back-off: {}",
        stopped.log
    );
    let worst = pings.windows(2).map(|w| w[1] - w[0]).max().unwrap();
    assert!(
        pings.len() >= 10 && worst < Duration::from_millis(400),
        "{} pings in 3 s, worst gap {worst:?} (WATCHDOG_USEC 400 ms)",
        pings.len()
    );
}

/// An opener that fails every open with `error`.
struct FailingOpener(fn() -> io::Error);

impl BusOpener for FailingOpener {
    type Bus = ChannelBus;
    fn open(&self, _: &str, _: &[u32], _: bool) -> io::Result<ChannelBus> {
        Err((self.0)())
    }
}

/// An interface the kernel refuses as invalid (EINVAL) ends the daemon as a
/// configuration error, at once; one that does not exist yet (ENODEV) is
/// waited for, until a shutdown.
#[tokio::test(start_paused = true)]
async fn an_invalid_interface_is_a_configuration_error_a_missing_one_is_waited_for() {
    let config = LoadedConfig::load(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/damper-ecu-per-corner.toml"
    )))
    .unwrap();
    let (_requests_tx, requests_rx) = mpsc::channel(4);
    let invalid = FailingOpener(|| io::Error::from_raw_os_error(libc::EINVAL));
    let err = run_ecu_with_clock(config.clone(), invalid, requests_rx, TokioClock::new())
        .await
        .unwrap_err();
    assert!(err.is_configuration(), "{err}");
    let (requests_tx, requests_rx) = mpsc::channel(4);
    let missing = FailingOpener(|| io::Error::from_raw_os_error(libc::ENODEV));
    let daemon = tokio::spawn(run_ecu_with_clock(
        config,
        missing,
        requests_rx,
        TokioClock::new(),
    ));
    tokio::time::sleep(Duration::from_secs(5)).await;
    assert!(!daemon.is_finished(), "a missing interface is waited for");
    requests_tx.send(ControlRequest::Shutdown).await.unwrap();
    daemon.await.unwrap().unwrap();
}

/// Run by hand (no unit to grant real time), the daemon starts anyway and
/// says once, in one line, what it did not get: the scheduling it runs
/// with (this test's, inherited) and whether its memory is locked, which
/// /proc confirms.
#[test]
fn run_by_hand_the_daemon_says_once_what_real_time_it_lacks_and_runs_anyway() {
    let dir = tempfile::tempdir().unwrap();
    let text = common::shipped_config(
        "damper-ecu-per-corner.toml",
        &[("interface = \"vcan0\"", "interface = \"nocan9\"")],
    );
    let cfg = dir.path().join("ecu.toml");
    std::fs::write(&cfg, text).unwrap();
    let mut daemon = common::DaemonUnderTest::with_config(&cfg)
        .without_systemd()
        .spawn();
    // Running: it has tried the interface at least once.
    daemon.wait_for_log("cannot open CAN interface", Duration::from_secs(10));
    let status_text = std::fs::read_to_string(format!("/proc/{}/status", daemon.pid())).unwrap();
    let locked_kb: u64 = status_text
        .lines()
        .find_map(|l| l.strip_prefix("VmLck:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap();
    let stopped = daemon.stop();
    stopped.assert_success();
    let text = stopped.log;
    let lines: Vec<&str> = text.lines().filter(|l| l.contains("real time:")).collect();
    assert_eq!(lines.len(), 1, "one real-time line: {text}");
    let line = lines[0];
    let (policy, _) = damper_ecu::shell::realtime::scheduling();
    if policy.is_real_time() {
        assert!(!line.contains("not SCHED_FIFO"), "{line}");
    } else {
        assert!(line.contains("WARN"), "{line}");
        assert!(
            line.contains(&format!("scheduled {policy}, not SCHED_FIFO")),
            "{line}"
        );
    }
    if line.contains("memory not locked") {
        assert!(line.contains("WARN"), "{line}");
        assert_eq!(locked_kb, 0, "{line}");
    } else {
        assert!(
            locked_kb > 0,
            "the line says nothing of memory, VmLck is 0: {line}"
        );
    }
}

/// The shipped authenticated config with the key file `dir/keys` holding
/// `keys` (mode 0600) and the state in `dir`, written to `dir/ecu.toml`.
fn secured_config(dir: &Path, keys: &str) -> std::path::PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let key_file = dir.join("keys");
    std::fs::write(&key_file, keys).unwrap();
    std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o600)).unwrap();
    let source = format!(
        "key_file = \"{}\"\nstate_file = \"{}\"",
        key_file.display(),
        dir.join("ecu.state").display()
    );
    let text = common::shipped_config(
        "damper-ecu-fd-secoc.toml",
        &[("key_credential = \"damper-ecu.key\"", &source)],
    );
    common::write_config(dir, "ecu.toml", &text)
}

/// A reload rotates the keys: from then on an LVDT frame under the old key
/// is rejected and one under the new key accepted, and the commands go out
/// under the new key with their freshness values going on (none used twice).
#[tokio::test(start_paused = true)]
async fn a_reload_rotates_the_keys_and_the_freshness_values_go_on() {
    use damper_ecu::core::secured_bus::SecuredBus;
    use damper_ecu::files::freshness::FreshnessState;
    use damper_ecu::files::key::KeyRing;
    use damper_ecu::files::secoc::End;
    let old_keys = "lvdt 000102030405060708090a0b0c0d0e0f\necu 101112131415161718191a1b1c1d1e1f\n";
    let new_keys = "lvdt 202122232425262728292a2b2c2d2e2f\necu 303132333435363738393a3b3c3d3e3f\n";
    let dir = tempfile::tempdir().unwrap();
    let path = secured_config(dir.path(), old_keys);
    let config = LoadedConfig::load_for_service(&path).unwrap();
    let secoc = config.secoc.clone().unwrap();
    let lvdt = config.settings.corners[0].lvdt;
    let command = config.settings.corners[0].command;
    let status_period = config.settings.status_period;
    let ring = |text: &str| KeyRing::parse(Path::new("keys"), text).unwrap();
    // The vehicle's end: the sensor node and the drivers, in trip 1.
    let state = FreshnessState {
        trip: 1,
        ..FreshnessState::default()
    };
    let mut vehicle = secoc.build(End::Vehicle, &ring(old_keys), &state);
    let (frames_tx, mut sent_rx, requests_tx, daemon) = spawn_on_channel_bus(config);
    let send = |vehicle: &mut SecuredBus, k: u8| {
        let sealed = vehicle.seal(&lvdt.encode(0.01, 0.1, k)).unwrap();
        frames_tx
            .send(RxFrame::data(lvdt.id, sealed.payload()).unwrap())
            .unwrap();
    };
    // Semi-active commands the drivers of `vehicle` take.
    let semi_active = |vehicle: &mut SecuredBus, sent: &mut mpsc::UnboundedReceiver<_>| {
        let mut taken = 0;
        while let Ok((_, id, data)) = sent.try_recv() {
            let data: Vec<u8> = data;
            if id != command.id {
                continue;
            }
            if let Ok(payload) = vehicle.open(id, &data) {
                if command.decode(payload).unwrap().mode == Mode::SemiActive {
                    taken += 1;
                }
            }
        }
        taken
    };
    tokio::time::sleep(Duration::from_millis(5)).await;
    for k in 1..=4 {
        send(&mut vehicle, k);
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    // The first frame of the sensor's run is held; the next three answered.
    assert_eq!(semi_active(&mut vehicle, &mut sent_rx), 3);
    // Both ends get new keys; the sender's freshness goes on under them.
    let key_file = dir.path().join("keys");
    std::fs::write(dir.path().join("keys.new"), new_keys).unwrap();
    std::fs::set_permissions(
        dir.path().join("keys.new"),
        std::os::unix::fs::PermissionsExt::from_mode(0o600),
    )
    .unwrap();
    std::fs::rename(dir.path().join("keys.new"), &key_file).unwrap();
    requests_tx.send(ControlRequest::Reload).await.unwrap();
    tokio::time::sleep(status_period + Duration::from_millis(5)).await;
    let _ = semi_active(&mut vehicle, &mut sent_rx);
    let mut rotated = secoc.build(End::Vehicle, &ring(new_keys), &state);
    rotated.continue_from(&vehicle);
    // Under the old key: rejected, no setpoint.
    send(&mut vehicle, 5);
    tokio::time::sleep(Duration::from_millis(1)).await;
    assert_eq!(semi_active(&mut rotated, &mut sent_rx), 0);
    // Under the new key: accepted (the corner, silent through the reload,
    // recovers on its `recovery_frames` = 10th frame and is answered from then on),
    // and every command verifies under the new key only, after the values
    // the old key used.
    for k in 6..=17 {
        send(&mut rotated, k);
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    let mut copy = secoc.build(End::Vehicle, &ring(old_keys), &state);
    copy.continue_from(&vehicle);
    let mut sent_copy = Vec::new();
    while let Ok(sent) = sent_rx.try_recv() {
        sent_copy.push(sent);
    }
    let commands: Vec<&Vec<u8>> = sent_copy
        .iter()
        .filter(|(_, id, _)| *id == command.id)
        .map(|(_, _, data)| data)
        .collect();
    let under = |bus: &mut SecuredBus| {
        commands
            .iter()
            .filter_map(|data| bus.open(command.id, data).ok())
            .map(|p| command.decode(p).unwrap().mode)
            .collect::<Vec<Mode>>()
    };
    let modes = under(&mut rotated);
    assert!(modes.len() >= 12, "commands under the new key: {modes:?}");
    assert_eq!(
        modes.iter().filter(|m| **m == Mode::SemiActive).count(),
        3,
        "{modes:?}"
    );
    assert!(under(&mut copy).is_empty(), "a command under the old key");
    requests_tx.send(ControlRequest::Shutdown).await.unwrap();
    let summary = daemon.await.unwrap().unwrap();
    assert_eq!(summary.reloads, 1);
    let lvdt_counters = summary
        .secoc
        .iter()
        .find(|m| m.message == "LVDT_ALL")
        .unwrap()
        .counters
        .received
        .unwrap();
    assert_eq!(
        (
            lvdt_counters.accepted,
            lvdt_counters.window,
            lvdt_counters.mac
        ),
        (15, 1, 1)
    );
}
