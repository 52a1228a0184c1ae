//! Nothing kills the daemon or leaves a damper without a safe current:
//! a lost interface, SIGSTOP, SIGKILL, a closed stderr, a panic, a flood
//! of valid frames, storms of SIGHUPs, reloads that drop a corner or are
//! cut short, and steps of the wall clock.

use crate::support::*;
use damper_ecu::core::contract::Mode;
use damper_ecu::files::config::LoadedConfig;
use damper_ecu::offline::candump::parse_log;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn interface_down_and_up_is_survived_and_the_loop_answers_again() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    // 10 ms period: fail-safe frames at 100 Hz while the LVDT is absent keep
    // an emulated guest responsive.
    let cfg = config(dir.path(), &[("period_ms = 1.0", "period_ms = 10.0")], 1);
    let mut daemon = DaemonUnderTest::start(&cfg);
    std::thread::sleep(Duration::from_millis(300));
    ip_link(&["set", "vcan0", "down"]);
    std::thread::sleep(Duration::from_millis(700));
    ip_link(&["set", "vcan0", "up"]);
    // Back-off is at most 1 s; give the daemon time to reopen.
    daemon.wait_for_log("CAN interface reopened", Duration::from_secs(20));
    assert!(daemon.is_running(), "the process kept running");
    // An LVDT keeps sending: frames every 100 ms until the daemon answers
    // one (it may still be between sockets when the first arrive).
    let dump = candump(dir.path(), "120:7FF");
    let mut answered = false;
    for counter in 0..100u8 {
        cansend(&lvdt_frame("110", 0.01, -0.3, counter % 16));
        std::thread::sleep(Duration::from_millis(100));
        // candump may be writing the last line: the frames before it count.
        let (seen, _) = parse_log(&std::fs::read(&dump.path).unwrap());
        let semi_active = |f: &damper_ecu::offline::candump::CandumpFrame| {
            f.data.get(2).is_some_and(|b| b & 0x3 == 1)
        };
        if seen.iter().any(semi_active) {
            answered = true;
            break;
        }
    }
    let stopped = daemon.stop();
    let (status, log) = (stopped.status, &stopped.log);
    let frames = dump.finish();
    assert!(
        answered,
        "no semi-active answer after the interface came back: {log}"
    );
    assert!(status.success(), "{log}");
    let u: f64 = -2303.97 * 0.01 + 955.70 * -0.3;
    let v: f64 = -0.3 + 6.05 * 0.01;
    let expected = ((u / (4.67 * v).tanh() - 236.3) / 655.8).clamp(0.0, 1.8);
    let semi = frames
        .iter()
        .map(|f| setpoint(&f.2))
        .find(|s| s.1 == 1)
        .expect("a semi-active answer after the interface came back");
    assert!(
        (semi.0 - expected).abs() <= 0.0005 + 1e-9,
        "{semi:?} vs {expected}"
    );
    let reopened = stopped.counters().get("reopened");
    // Reopened, and with back-off: not once per failed send.
    assert!(
        (1..=8).contains(&reopened),
        "reopened {reopened} times: {log}"
    );
}

fn slow_config(dir: &Path) -> PathBuf {
    // 10 ms period, 30 ms timeout: wall-clock timing that the emulated guest keeps.
    config(dir, &[("period_ms = 1.0", "period_ms = 10.0")], 1)
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn frames_queued_through_a_sigstop_are_stale_and_never_answered() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    let cfg = slow_config(dir.path());
    let queued: Vec<String> = (1..=5).map(|c| lvdt_frame("110", 0.01, 0.2, c)).collect();
    let dump = candump(dir.path(), "120:7FF");
    let daemon = DaemonUnderTest::start(&cfg);
    std::thread::sleep(Duration::from_millis(200));
    cansend(&lvdt_frame("110", 0.01, 0.2, 0));
    std::thread::sleep(Duration::from_millis(200));
    daemon.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(100));
    // Five valid frames, in sequence, waiting in the socket for 1 s.
    for frame in &queued {
        cansend(frame);
    }
    std::thread::sleep(Duration::from_secs(1));
    daemon.signal(libc::SIGCONT);
    std::thread::sleep(Duration::from_millis(500));
    let stopped = daemon.stop();
    let (status, log) = (stopped.status, &stopped.log);
    let frames = dump.finish();
    assert!(status.success(), "exit {status:?}: {log}");
    let semi_active = frames.iter().filter(|f| setpoint(&f.2).1 == 1).count();
    assert_eq!(
        semi_active, 1,
        "only the fresh frame is answered: {frames:?}"
    );
    assert_eq!(stopped.counters().corner("FL", "stale"), 5, "{log}");
    assert_eq!(setpoint(&frames.last().unwrap().2), (0.5, 2));
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn catching_up_after_a_stall_sends_no_burst_of_fail_safe_frames() {
    // Frames keep arriving while the daemon is stopped (SIGSTOP): when it
    // runs again, their receive stamps must not make it replay the stall's
    // fail-safe repeats in virtual time and send them all at once (about one
    // per 10 ms period of the 0.6 s stall); it sends what is due now and
    // restarts the cadence, at most MAX_CATCH_UP_PERIODS frames early.
    use socketcan::Socket;
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    let cfg = slow_config(dir.path());
    let lvdt = LoadedConfig::load(&cfg).unwrap().settings.corners[0].lvdt;
    let dump = candump(dir.path(), "120:7FF");
    let daemon = DaemonUnderTest::start(&cfg);
    std::thread::sleep(Duration::from_millis(300));
    daemon.signal(libc::SIGSTOP);
    let socket = socketcan::CanSocket::open("vcan0").unwrap();
    let stalled = Instant::now();
    let mut counter = 0u8;
    while stalled.elapsed() < Duration::from_millis(600) {
        let _ = socket.write_frame(&lvdt_can_frame(&lvdt, 0.01, 0.2, counter));
        counter = (counter + 1) % 16;
        std::thread::sleep(Duration::from_millis(2));
    }
    daemon.signal(libc::SIGCONT);
    std::thread::sleep(Duration::from_millis(400));
    let stopped = daemon.stop();
    stopped.assert_success();
    let frames = dump.finish();
    let times: Vec<f64> = frames
        .iter()
        .filter(|f| f.1 == 0x120)
        .map(|f| f.0)
        .collect();
    // The stall is the longest gap between two command frames; count the
    // fail-safe frames that went out in the 20 ms after it ended (the last
    // frames before SIGCONT are fresh: after recovery_frames of them their
    // semi-active answers are due, and are not a catch-up).
    let fail_safe: Vec<f64> = frames
        .iter()
        .filter(|f| f.1 == 0x120 && setpoint(&f.2).1 == 2)
        .map(|f| f.0)
        .collect();
    let (end, gap) = times
        .windows(2)
        .map(|w| (w[1], w[1] - w[0]))
        .fold((0.0, 0.0), |best, x| if x.1 > best.1 { x } else { best });
    assert!(gap > 0.4, "no stall seen: longest gap {gap} s");
    let burst = fail_safe
        .iter()
        .filter(|&&t| t >= end && t < end + 0.02)
        .count();
    assert!(
        burst <= 2 + damper_ecu::shell::ecu::MAX_CATCH_UP_PERIODS as usize,
        "{burst} fail-safe frames within 20 ms of the end of a {gap:.3} s stall: {fail_safe:?}"
    );
    assert!(
        stopped.counters().corner("FL", "stale") > 0,
        "{}",
        stopped.log
    );
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn a_sigkilled_daemon_leaves_the_drivers_on_their_own_safe_current() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    let cfg = slow_config(dir.path());
    let daemon = DaemonUnderTest::start(&cfg);
    let plant = Command::new(PLANT)
        .args([
            "--config",
            cfg.to_str().unwrap(),
            "--scenario",
            "bump",
            "--duration",
            "3",
            "--realtime",
            "--json",
            "--command-timeout-ms",
            "200",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    daemon.signal(libc::SIGKILL);
    let killed = daemon.wait(Duration::from_secs(10));
    assert_eq!(
        std::os::unix::process::ExitStatusExt::signal(&killed.status),
        Some(libc::SIGKILL),
        "{}",
        killed.log
    );
    let json = json_summary("damper-plant", plant.wait_with_output().unwrap());
    let bus = &json["bus"];
    // 200 ms (20 periods) without a setpoint: the emulated guest stalls for
    // tens of ms at times, so the test uses more than the 5-period default.
    assert_eq!(bus["driver_fallback_events"], 1, "{bus}");
    // From the kill (1.5 s) to the end (3 s), less the timeout: about 130 steps.
    assert!(bus["driver_fallback_steps"].as_u64().unwrap() > 80, "{bus}");
    let gap = bus["worst_setpoint_gap_s"].as_f64().unwrap();
    assert!(
        gap > 0.2 && gap <= 0.2 + 0.011,
        "fallback after {gap} s without a setpoint"
    );
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn a_closed_stderr_does_not_kill_the_daemon() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    // A 1 s timeout: the frames below come from cansend processes, which an
    // emulated guest starts slowly; the test is about the log, not timing.
    let cfg = config(
        dir.path(),
        &[
            ("period_ms = 1.0", "period_ms = 10.0"),
            ("lvdt_timeout_periods = 3", "lvdt_timeout_periods = 100"),
            // Counter lines every 0.1 s: the log keeps writing into the closed pipe.
            ("stats_log_period_s = 10.0", "stats_log_period_s = 0.1"),
        ],
        1,
    );
    let frames_to_send: Vec<String> = (0..3).map(|c| lvdt_frame("110", 0.01, 0.2, c)).collect();
    let dump = candump(dir.path(), "120:7FF");
    let mut daemon = DaemonUnderTest::with_config(&cfg).stderr_piped().start();
    // Running: close our end of its stderr, unread. Every log line from
    // now on hits EPIPE.
    drop(daemon.take_stderr());
    std::thread::sleep(Duration::from_millis(300));
    for frame in &frames_to_send {
        cansend(frame);
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    assert!(daemon.is_running(), "the daemon died with its log reader");
    let stopped = daemon.stop();
    let status = stopped.status;
    let frames = dump.finish();
    assert!(status.success(), "exit {status:?}");
    let answers: Vec<_> = frames.iter().filter(|f| setpoint(&f.2).1 == 1).collect();
    assert_eq!(
        answers.len(),
        3,
        "all three answered: {answers:?} of {frames:?}"
    );
    assert_eq!(setpoint(&frames.last().unwrap().2), (0.5, 2));
    assert_eq!(stopped.counters().corner("FL", "setpoints_sent"), 3);
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn a_panic_leaves_fail_safe_on_every_corner_and_a_non_zero_exit() {
    require_vcan();
    // scripts/test builds this variant with --features fault-injection.
    let binary = std::env::var("DAMPER_ECU_FAULT_INJECTION_BIN")
        .unwrap_or_else(|_| format!("{ROOT}/target/release/damper-ecu-fault-injection"));
    assert!(
        Path::new(&binary).exists(),
        "{binary} missing: scripts/test builds it"
    );
    let dir = tempfile::tempdir().unwrap();
    // A 1 s LVDT timeout: both corners are still semi-active (no timer
    // fail-safe) when the third frame panics the daemon, so only the panic
    // hook can put fail-safe on the bus after their answers.
    let cfg = config(
        dir.path(),
        &[
            ("period_ms = 1.0", "period_ms = 10.0"),
            ("lvdt_timeout_periods = 3", "lvdt_timeout_periods = 100"),
        ],
        2,
    );
    let to_send = [
        lvdt_frame("110", 0.01, 0.2, 0),
        lvdt_frame("111", 0.01, 0.2, 0),
        lvdt_frame("110", 0.01, 0.2, 1),
    ];
    let dump = candump(dir.path(), "120:7FE");
    let daemon = DaemonUnderTest::with_config(&cfg)
        .binary(&binary)
        .env("DAMPER_ECU_PANIC_AFTER_FRAMES", "3")
        .start();
    for frame in &to_send {
        cansend(frame);
        std::thread::sleep(Duration::from_millis(50));
    }
    let ended = daemon.wait(Duration::from_secs(30));
    let (status, log) = (ended.status, ended.log);
    let frames = dump.finish();

    assert!(!status.success(), "a panic must not exit 0: {log}");
    let hook_sent: u64 = log
        .split("damper-ecu: panic: ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no panic hook line: {log}"));
    assert!(hook_sent >= 2, "the hook sent {hook_sent} frames: {log}");
    // Each corner: answered semi-actively, then fail-safe from the hook,
    // and nothing else after it.
    for id in [0x120, 0x121] {
        let ours: Vec<_> = frames.iter().filter(|f| f.1 == id).collect();
        let last_semi = ours
            .iter()
            .rposition(|f| setpoint(&f.2).1 == 1)
            .unwrap_or_else(|| panic!("corner {id:#X} never answered: {frames:?}"));
        let after = &ours[last_semi + 1..];
        assert!(
            !after.is_empty() && after.iter().all(|f| setpoint(&f.2) == (0.5, 2)),
            "corner {id:#X}: fail-safe after its last answer: {frames:?}"
        );
    }
}

/// Valid LVDT frames for `corners` (indices into the config), round robin
/// as fast as vcan takes them, until the returned flag is set; returns the
/// number sent.
fn flood_valid_frames(
    config: &LoadedConfig,
    corners: &[usize],
) -> (
    std::sync::Arc<std::sync::atomic::AtomicBool>,
    std::thread::JoinHandle<u64>,
) {
    use socketcan::Socket;
    use std::sync::atomic::Ordering;
    let layouts: Vec<_> = corners
        .iter()
        .map(|&c| config.settings.corners[c].lvdt)
        .collect();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stopping = stop.clone();
    let thread = std::thread::spawn(move || {
        let socket = socketcan::CanSocket::open("vcan0").unwrap();
        let mut sent = 0u64;
        let mut counter = 0u8;
        while !stopping.load(Ordering::Relaxed) {
            for lvdt in &layouts {
                match socket.write_frame(&lvdt_can_frame(lvdt, 0.01, 0.2, counter)) {
                    Ok(()) => sent += 1,
                    // ENOBUFS: the queue is full; that is the flood.
                    Err(_) => std::thread::yield_now(),
                }
            }
            counter = (counter + 1) % 16;
        }
        sent
    });
    (stop, thread)
}

fn rss_kib(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap()
}

/// Frames of `id` in `[from, to)` and the longest gap between them.
fn cadence(frames: &[(f64, u32, Vec<u8>)], id: u32, from: f64, to: f64) -> (usize, f64) {
    let times: Vec<f64> = frames
        .iter()
        .filter(|f| f.1 == id && f.0 >= from && f.0 < to)
        .map(|f| f.0)
        .collect();
    let gap = times.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    (times.len(), gap)
}

fn wall_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn under_a_flood_a_silent_corner_keeps_its_fail_safe_period_and_status_keeps_its_period() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    // 10 ms period (a cadence the emulated guest keeps unloaded); counters
    // in the log every 0.5 s so a stalled stats timer would show too.
    let edits = [
        ("period_ms = 1.0", "period_ms = 10.0"),
        ("stats_log_period_s = 10.0", "stats_log_period_s = 0.5"),
    ];
    let cfg = config(dir.path(), &edits, 4);
    let loaded = LoadedConfig::load(&cfg).unwrap();
    let silent = loaded.settings.corners[3].command;
    let status_id = loaded.settings.status.expect("ECU_STATUS").id;
    let commands: Vec<u32> = loaded
        .settings
        .corners
        .iter()
        .map(|c| c.command.id)
        .collect();
    let mut ids = commands.clone();
    ids.push(status_id);
    let listener = listen(&ids);
    let mut daemon = DaemonUnderTest::start(&cfg);
    let pid = daemon.pid();
    std::thread::sleep(Duration::from_millis(500));
    // Reloads first: they start the thread that reads the files, whose
    // stack and malloc arena (locked with the rest of the memory) stay
    // resident from then on, so the memory measured below is the running
    // daemon's, reloads included. Each 150 ms apart: each one is read.
    for _ in 0..4 {
        daemon.signal(libc::SIGHUP);
        std::thread::sleep(Duration::from_millis(150));
    }
    std::thread::sleep(Duration::from_millis(150));

    // 1. Unloaded: 2 s of the silent corner's fail-safe and of ECU_STATUS.
    let quiet = (wall_s(), wall_s() + 2.0);
    std::thread::sleep(Duration::from_secs(2));
    // 2. Three corners flooded with valid frames for 2 s.
    let (stop_flood, flood) = flood_valid_frames(&loaded, &[0, 1, 2]);
    std::thread::sleep(Duration::from_millis(300));
    let rss_start = rss_kib(pid);
    let loaded_window = (wall_s(), wall_s() + 2.0);
    std::thread::sleep(Duration::from_secs(2));
    // 3. Still flooded: a SIGHUP storm, then a reload with a bad value (refused).
    for _ in 0..20 {
        daemon.signal(libc::SIGHUP);
        std::thread::sleep(Duration::from_millis(25));
    }
    std::thread::sleep(Duration::from_millis(200));
    let rss_after_storm = rss_kib(pid);
    let good = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(
        &cfg,
        good.replace("status_period_ms = 100.0", "status_period_ms = 1e300"),
    )
    .unwrap();
    daemon.signal(libc::SIGHUP);
    std::thread::sleep(Duration::from_millis(500));
    std::fs::write(&cfg, &good).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let rss_end = rss_kib(pid);
    assert!(
        daemon.is_running(),
        "the daemon died under the flood: {}",
        daemon.log()
    );
    // 4. SIGTERM while still flooded.
    let stopped = daemon.stop();
    let (status, log) = (stopped.status, &stopped.log);
    stop_flood.store(true, std::sync::atomic::Ordering::Relaxed);
    let flooded_frames = flood.join().unwrap();
    let frames = listener.finish();
    assert!(status.success(), "exit {status:?}: {log}");

    let period = 0.010;
    let status_period = 0.100;
    let (quiet_fail_safe, _) = cadence(&frames, silent.id, quiet.0, quiet.1);
    let (flood_fail_safe, flood_gap) =
        cadence(&frames, silent.id, loaded_window.0, loaded_window.1);
    let (quiet_status, _) = cadence(&frames, status_id, quiet.0, quiet.1);
    let (flood_status, flood_status_gap) =
        cadence(&frames, status_id, loaded_window.0, loaded_window.1);
    let counters = stopped.counters();
    eprintln!(
        "flood: {flooded_frames} valid frames sent; silent corner {quiet_fail_safe} fail-safe frames in 2 s unloaded, {flood_fail_safe} flooded (worst gap {:.1} ms); ECU_STATUS {quiet_status} unloaded, {flood_status} flooded (worst gap {:.1} ms); RSS {rss_start} -> {rss_after_storm} -> {rss_end} KiB",
        flood_gap * 1e3,
        flood_status_gap * 1e3
    );
    // Every fail-safe frame of the silent corner is fail-safe (0.5 A, mode 2).
    assert!(frames
        .iter()
        .filter(|f| f.1 == silent.id)
        .all(|f| setpoint(&f.2) == (0.5, 2)));
    // The flood ran.
    assert!(
        flooded_frames > 10_000,
        "only {flooded_frames} frames flooded"
    );
    // The flood, as designed: faster than the daemon can handle them, most
    // flooded frames wait in its socket past the LVDT timeout (stale) or
    // are dropped by the kernel (a counter jump), and are counted, not
    // answered (0 to 208 answers in 2 s seen in the guest). A frame read
    // fresh and in sequence is answered at once, with the controller's
    // setpoint for its reading; every answer is on the bus and counted;
    // no frame is counted twice.
    let flood_reading = {
        let mut ecu = damper_ecu::core::ecu::Ecu::new(loaded.settings.clone(), Duration::ZERO);
        let lvdt = loaded.settings.corners[0].lvdt;
        let ms = Duration::from_millis(1);
        let out = ecu.on_frame_received(ms, ms, lvdt.id, lvdt.encode(0.01, 0.2, 0).payload());
        loaded.settings.corners[0]
            .command
            .decode(out.frames()[0].payload())
            .expect("an answer")
            .current_a
    };
    let mut read = 0;
    let most = |name: &str| {
        counters
            .corners()
            .iter()
            .map(|c| counters.corner(c, name))
            .max()
            .unwrap_or(0)
    };
    for (corner, config) in loaded.settings.corners.iter().enumerate().take(3) {
        let name = config.name;
        let answers: Vec<(f64, u8)> = frames
            .iter()
            .filter(|f| f.1 == config.command.id)
            .map(|f| setpoint(&f.2))
            .filter(|s| s.1 == 1)
            .collect();
        let sent = counters.corner(name, "setpoints_sent");
        assert_eq!(
            answers.len() as u64,
            sent,
            "{name}: answers on the bus against its setpoints_sent: {}",
            counters.0
        );
        assert!(
            sent <= counters.corner(name, "frames_ok"),
            "{name}: only fresh frames in sequence are answered: {}",
            counters.0
        );
        assert!(
            answers
                .iter()
                .all(|s| (s.0 - flood_reading).abs() < 0.0015),
            "corner {corner} ({name}): answers {answers:?}, the flooded reading gives {flood_reading} A"
        );
        read += ["frames_ok", "stale", "wrong_sequence", "repeated"]
            .iter()
            .map(|k| counters.corner(name, k))
            .sum::<u64>()
            + counters.corner(name, "frames_lost");
    }
    assert!(
        read <= flooded_frames,
        "{read} flooded frames read or seen lost, {flooded_frames} sent: {}",
        counters.0
    );
    // That the flood reached the loop shows in its counters.
    assert!(
        most("stale") + most("wrong_sequence") + most("frames_lost") + most("frames_ok") > 300,
        "the flood reached the loop: {}",
        counters.0
    );
    // Time first: the silent corner keeps its period and ECU_STATUS its own,
    // against the same run unloaded (before the fix: a few fail-safe frames
    // a second, status gaps of seconds).
    assert!(
        quiet_fail_safe >= 150,
        "unloaded: {quiet_fail_safe} fail-safe frames in 2 s"
    );
    assert!(
        flood_fail_safe as f64 >= 0.8 * quiet_fail_safe as f64,
        "flooded {flood_fail_safe} against {quiet_fail_safe} fail-safe frames unloaded"
    );
    assert!(
        flood_gap <= 5.0 * period,
        "a {:.1} ms gap in the silent corner's fail-safe under the flood",
        flood_gap * 1e3
    );
    assert!(
        flood_status as f64 >= 0.8 * quiet_status as f64 && flood_status_gap <= 2.0 * status_period,
        "ECU_STATUS {flood_status} flooded (gap {flood_status_gap} s) against {quiet_status} unloaded"
    );
    // The stats timer ran under the flood too (a line every 0.5 s).
    assert!(
        log.matches("corner counters").count() >= 4 * 6,
        "counter lines: {log}"
    );
    // SIGHUPs: the storm reloaded, the bad value was refused by name.
    assert!(log.contains("configuration reloaded"), "{log}");
    assert!(
        log.contains("reload refused") && log.contains("status_period_ms"),
        "{log}"
    );
    // Memory flat through the flood, the storm and the bad reload.
    assert!(
        rss_after_storm <= rss_start + 1024 && rss_end <= rss_start + 1024,
        "RSS grew from {rss_start} to {rss_after_storm}, then {rss_end} KiB"
    );
    // SIGTERM during the flood: the last frame of every corner is fail-safe.
    for id in &commands {
        let last = frames
            .iter()
            .rev()
            .find(|f| f.1 == *id)
            .expect("frames of every corner");
        assert_eq!(setpoint(&last.2), (0.5, 2), "corner {id:#X} last frame");
    }
}

/// A thousand SIGHUPs with the file unchanged: one reload per status period
/// is read, ECU_STATUS and the fail-safe commands keep their cadence.
#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn a_storm_of_sighups_costs_one_reload_per_status_period_and_no_cadence() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    let cfg = packed_config(dir.path(), &[("period_ms = 1.0", "period_ms = 10.0")]);
    let listener = listen(&[0x108, 0x130]);
    let daemon = DaemonUnderTest::with_config(&cfg).realtime().start();
    std::thread::sleep(Duration::from_millis(300));
    let started = wall_s();
    for _ in 0..1000 {
        daemon.signal(libc::SIGHUP);
        std::thread::sleep(Duration::from_millis(2));
    }
    let ended = wall_s();
    std::thread::sleep(Duration::from_millis(300));
    let stopped = daemon.stop();
    let (status, log) = (stopped.status, &stopped.log);
    let frames = listener.finish();
    assert!(status.success(), "{status:?}: {log}");
    let seconds = ended - started;
    let statuses = times_of(&frames, 0x130, started, ended);
    let commands = times_of(&frames, 0x108, started, ended);
    let worst_status_gap = statuses.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    let expected_status = seconds / 0.1;
    eprintln!(
        "{seconds:.2} s of SIGHUPs: {} ECU_STATUS (worst gap {:.1} ms), {} DAMPER_CMD",
        statuses.len(),
        worst_status_gap * 1e3,
        commands.len()
    );
    assert!(
        (statuses.len() as f64 - expected_status).abs() <= 0.1 * expected_status + 1.0,
        "{} ECU_STATUS in {seconds:.2} s",
        statuses.len()
    );
    assert!(
        worst_status_gap < 0.2,
        "worst ECU_STATUS gap {worst_status_gap} s"
    );
    let expected_commands = seconds / 0.01;
    assert!(
        commands.len() as f64 >= 0.9 * expected_commands,
        "{} DAMPER_CMD in {seconds:.2} s",
        commands.len()
    );
    let reloads = stopped.counters().get("reloads");
    assert!(
        reloads as f64 <= seconds / 0.1 + 3.0 && reloads >= 5,
        "{reloads} reloads read in {seconds:.2} s: {log}"
    );
}

/// A reload that drops a corner whose command message goes with it: the
/// last frame on that id is fail-safe, never the semi-active setpoint it
/// last carried; the new socket comes with no reopen back-off.
#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn a_reload_that_drops_a_corner_leaves_fail_safe_as_its_last_command() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    let slow = [("period_ms = 1.0", "period_ms = 10.0")];
    let cfg = config(dir.path(), &slow, 2);
    let fr = LoadedConfig::load(&cfg).unwrap().settings.corners[1].lvdt;
    let daemon = DaemonUnderTest::with_config(&cfg).realtime().start();
    let listener = listen(&[0x120, 0x121, 0x130]);
    std::thread::sleep(Duration::from_millis(100));
    // FR (0x111 -> 0x121) semi-active.
    {
        use socketcan::Socket;
        let socket = socketcan::CanSocket::open("vcan0").unwrap();
        for counter in 0..12u8 {
            socket
                .write_frame(&lvdt_can_frame(&fr, 0.01, 0.2, counter))
                .unwrap();
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    // One corner: FR and its command message leave.
    let next = dir.path().join("next");
    std::fs::create_dir(&next).unwrap();
    std::fs::rename(config(&next, &slow, 1), &cfg).unwrap();
    daemon.signal(libc::SIGHUP);
    std::thread::sleep(Duration::from_millis(300));
    let stopped = daemon.stop();
    let (status, log) = (stopped.status, &stopped.log);
    let frames = listener.finish();
    assert!(status.success(), "{status:?}: {log}");
    let fr: Vec<(f64, u8)> = frames
        .iter()
        .filter(|f| f.1 == 0x121)
        .map(|f| setpoint(&f.2))
        .collect();
    assert!(fr.iter().any(|s| s.1 == 1), "FR was semi-active: {fr:?}");
    assert_eq!(fr.last(), Some(&(0.5, 2)), "FR's last command: {fr:?}");
    assert!(
        log.contains("moved to the socket of the new configuration"),
        "{log}"
    );
    assert!(!log.contains("CAN interface reopened"), "{log}");
    // FL went on at its period through the switch.
    let fl = times_of(&frames, 0x120, f64::MIN, f64::MAX);
    let worst = fl.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    assert!(worst < 0.03, "worst FL gap {worst} s");
}

/// A config replaced in place, not by rename: the daemon reads the file cut
/// before its rear corners. Refused (the rear slots of DAMPER_CMD would
/// have no owner): no command ever carries a rear corner at a valid 0 A
/// passive, and the complete file is applied on the next reload.
#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn a_reload_of_a_file_cut_before_its_rear_corners_is_refused() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    let cfg = packed_config(dir.path(), &[("period_ms = 1.0", "period_ms = 10.0")]);
    let full = std::fs::read_to_string(&cfg).unwrap();
    let cut = &full[..full.find("[[corner]]\nname = \"RL\"").unwrap()];
    let listener = listen(&[0x108]);
    let daemon = DaemonUnderTest::start(&cfg);
    std::thread::sleep(Duration::from_millis(200));
    std::fs::write(&cfg, cut).unwrap();
    daemon.signal(libc::SIGHUP);
    std::thread::sleep(Duration::from_millis(300));
    std::fs::write(
        &cfg,
        full.replace("fail_safe_current_a = 0.5", "fail_safe_current_a = 0.6"),
    )
    .unwrap();
    daemon.signal(libc::SIGHUP);
    std::thread::sleep(Duration::from_millis(300));
    let stopped = daemon.stop();
    let (status, log) = (stopped.status, &stopped.log);
    let frames = listener.finish();
    assert!(status.success(), "{status:?}: {log}");
    assert!(log.contains("reload refused"), "{log}");
    assert!(log.contains("no configured corner writes"), "{log}");
    let settings = LoadedConfig::load(&cfg).unwrap().settings;
    let command = settings.corners[2].command;
    for f in frames.iter().filter(|f| f.1 == 0x108) {
        for corner in &settings.corners {
            let setpoint = corner.command.decode(&f.2).expect("valid CRC");
            let current = setpoint.current_a;
            assert_eq!(
                setpoint.mode,
                Mode::FailSafe,
                "{} not fail-safe: {:?}",
                corner.name,
                f.2
            );
            assert!(
                (current - 0.5).abs() < 1e-9 || (current - 0.6).abs() < 1e-9,
                "{}: {current} A",
                corner.name
            );
        }
    }
    let last = &frames.iter().rfind(|f| f.1 == 0x108).unwrap().2;
    assert!(
        (command.decode(last).unwrap().current_a - 0.6).abs() < 1e-9,
        "the complete file applied"
    );
}

/// Both LVDT messages of the packed layout at 1 kHz from a thread of the
/// test, with the values of `phase` (0: A, 1: B, 2: stop).
fn feed_axles(
    config: &LoadedConfig,
    values: [(f64, f64); 2],
    phase: std::sync::Arc<std::sync::atomic::AtomicU8>,
) -> std::thread::JoinHandle<Vec<Instant>> {
    use embedded_can::{Frame as _, StandardId};
    use socketcan::{CanFrame, Socket};
    use std::sync::atomic::Ordering;
    let front = config.settings.corners[0].lvdt;
    let rear = config.settings.corners[2].lvdt;
    let (fr, rr) = (
        config.settings.corners[1].lvdt,
        config.settings.corners[3].lvdt,
    );
    std::thread::spawn(move || {
        let socket = socketcan::CanSocket::open("vcan0").unwrap();
        let mut counter = 0u8;
        let mut sent = Vec::with_capacity(1 << 16);
        let start = Instant::now();
        let mut next = start;
        loop {
            let p = phase.load(Ordering::Relaxed);
            if p == 2 {
                return sent;
            }
            let (deflection, rate) = values[p as usize];
            for (a, b) in [(front, fr), (rear, rr)] {
                let mut data = [0u8; 8];
                a.write_signals(deflection, rate, &mut data);
                b.write_signals(deflection, rate, &mut data);
                a.seal(counter, &mut data);
                let frame =
                    CanFrame::new(StandardId::new(a.id as u16).unwrap(), &data[..8]).unwrap();
                if socket.write_frame(&frame).is_ok() {
                    sent.push(Instant::now());
                }
            }
            counter = (counter + 1) & 0xF;
            next += Duration::from_millis(1);
            let now = Instant::now();
            if next > now {
                std::thread::sleep(next - now);
            }
        }
    })
}

/// The current the shipped controller commands for one LVDT reading.
fn commanded(config: &LoadedConfig, deflection: f64, rate: f64) -> f64 {
    let mut ecu = damper_ecu::core::ecu::Ecu::new(config.settings.clone(), Duration::ZERO);
    let lvdt = config.settings.corners[0].lvdt;
    let mut data = [0u8; 8];
    lvdt.write_signals(deflection, rate, &mut data);
    config.settings.corners[1]
        .lvdt
        .write_signals(deflection, rate, &mut data);
    lvdt.seal(0, &mut data);
    let out = ecu.on_frame_received(
        Duration::from_millis(1),
        Duration::from_millis(1),
        lvdt.id,
        &data,
    );
    let command = config.settings.corners[0].command;
    let frame = out.frames().first().copied();
    match frame {
        Some(f) => command.decode(f.payload()).unwrap().current_a,
        // The packed command waits for the rear axle: read it off the hold-off.
        None => {
            let out = ecu.on_timer(Duration::from_millis(2));
            command.decode(out.frames()[0].payload()).unwrap().current_a
        }
    }
}

/// Steps the wall clock by `seconds`, as `date -s` does, without a fork (a
/// fork of this multi-threaded process would stall the feeder meanwhile).
fn set_wall_clock_by(seconds: i64) {
    let mut now = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    assert_eq!(
        unsafe { libc::clock_gettime(libc::CLOCK_REALTIME, &mut now) },
        0
    );
    now.tv_sec += seconds as libc::time_t;
    assert_eq!(
        unsafe { libc::clock_settime(libc::CLOCK_REALTIME, &now) },
        0,
        "clock_settime: {}",
        std::io::Error::last_os_error()
    );
}

/// Steps of the wall clock while four corners are fed at 1 kHz: an hour
/// back across a 1 s SIGSTOP, then an hour forward. No frame older than the
/// LVDT timeout by the sender's clock is ever answered, and fresh frames
/// are answered again within a timeout (plus recovery) of the step.
#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn wall_clock_steps_neither_freshen_stale_frames_nor_stale_fresh_ones() {
    use std::sync::atomic::{AtomicU8, Ordering};
    require_vcan();
    // It sets the machine's clock: inside scripts/vcan-run's guest (whose
    // clock is its own), or where the caller says so.
    if std::env::var_os("VCAN_RUN_GUEST").is_none()
        && std::env::var_os("DAMPER_ECU_TEST_MAY_STEP_CLOCK").is_none()
    {
        panic!("this test steps the wall clock: run it in scripts/vcan-run's guest, or set DAMPER_ECU_TEST_MAY_STEP_CLOCK=1");
    }
    let dir = tempfile::tempdir().unwrap();
    let cfg = packed_config(dir.path(), &[]);
    let config = LoadedConfig::load(&cfg).unwrap();
    let a = (0.01, 0.2);
    let b = (-0.01, -0.3);
    let (current_a, current_b) = (commanded(&config, a.0, a.1), commanded(&config, b.0, b.1));
    assert!(
        (current_a - current_b).abs() > 0.01,
        "{current_a} vs {current_b}"
    );
    let listener = listen(&[0x108]);
    let daemon = DaemonUnderTest::with_config(&cfg).realtime().start();
    let phase = std::sync::Arc::new(AtomicU8::new(0));
    let feeder = feed_axles(&config, [a, b], phase.clone());
    std::thread::sleep(Duration::from_millis(500));
    // Back an hour across a stop: the frames queued meanwhile are stale.
    daemon.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(500));
    set_wall_clock_by(-3600);
    std::thread::sleep(Duration::from_millis(500));
    phase.store(1, Ordering::Relaxed);
    // The last A frame is 20 ms old before the daemon can read it.
    std::thread::sleep(Duration::from_millis(20));
    let continued = Instant::now();
    daemon.signal(libc::SIGCONT);
    std::thread::sleep(Duration::from_millis(500));
    // Forward an hour, running: fresh frames stay fresh; then back, running.
    let stepped_forward = Instant::now();
    set_wall_clock_by(3600);
    std::thread::sleep(Duration::from_millis(500));
    let stepped_back = Instant::now();
    set_wall_clock_by(-3600);
    std::thread::sleep(Duration::from_millis(500));
    set_wall_clock_by(3600);
    phase.store(2, Ordering::Relaxed);
    let sent = feeder.join().unwrap();
    let stopped = daemon.stop();
    let (status, log) = (stopped.status, &stopped.log);
    let heard = listener.finish_heard();
    assert!(status.success(), "{status:?}: {log}");
    let fl = config.settings.corners[0].command;
    let semi_active = |from: Instant, to: Instant, current: f64| {
        heard
            .iter()
            .filter(|f| f.1 >= from && f.1 < to)
            .filter_map(|f| fl.decode(&f.3).ok())
            .filter(|s| s.mode == Mode::SemiActive && (s.current_a - current).abs() < 0.0015)
            .count()
    };
    let end = Instant::now();
    let stale_answered = semi_active(continued, end, current_a);
    let after_continue = semi_active(continued, stepped_forward, current_b);
    let after_forward = semi_active(stepped_forward, stepped_back, current_b);
    let after_back = semi_active(stepped_back, end, current_b);
    // Running through a step, answers go on: the longest gap between two
    // fresh answers within 0.5 s of each running step, against the longest
    // gap in what the feeder sent (the guest may stall the feeder too).
    let worst = |times: Vec<Instant>| {
        times
            .windows(2)
            .map(|w| w[1] - w[0])
            .max()
            .unwrap_or(Duration::MAX)
    };
    let answers_gap = |from: Instant, to: Instant| {
        worst(
            heard
                .iter()
                .filter(|f| f.1 >= from && f.1 < to)
                .filter(|f| fl.decode(&f.3).is_ok_and(|s| s.mode == Mode::SemiActive))
                .map(|f| f.1)
                .collect(),
        )
    };
    let feed_gap = |from: Instant, to: Instant| {
        worst(
            sent.iter()
                .copied()
                .filter(|t| *t >= from && *t < to)
                .collect(),
        )
    };
    let gap_forward = answers_gap(stepped_forward, stepped_back);
    let gap_back = answers_gap(stepped_back, end);
    let (feed_forward, feed_back) = (
        feed_gap(stepped_forward, stepped_back),
        feed_gap(stepped_back, end),
    );
    eprintln!(
        "after SIGCONT across a backward step: {stale_answered} answers to stale A frames, {after_continue} to fresh B frames; running through a forward step {after_forward} (worst gap {gap_forward:?}, feeder's {feed_forward:?}), through a backward step {after_back} (worst gap {gap_back:?}, feeder's {feed_back:?})"
    );
    assert_eq!(
        stale_answered, 0,
        "stale frames answered after the backward step"
    );
    assert!(
        after_continue >= 20,
        "{after_continue} fresh frames answered in the 0.5 s after SIGCONT"
    );
    assert!(
        after_forward >= 200,
        "{after_forward} fresh frames answered in the 0.5 s after the forward step"
    );
    assert!(
        after_back >= 200,
        "{after_back} fresh frames answered in the 0.5 s after the running backward step"
    );
    // Fresh frames judged stale after a step would cost a timeout and
    // recovery_frames answers; beyond what a stall of the feeder itself
    // explains (its own gap, the 3 ms timeout, 10 recovery frames), no gap.
    for (what, gap, feed) in [
        ("forward", gap_forward, feed_forward),
        ("backward", gap_back, feed_back),
    ] {
        assert!(
            gap < feed + Duration::from_millis(20),
            "{what} step: a {gap:?} gap in the answers, {feed:?} in the feed"
        );
    }
    assert!(log.contains("the wall clock stepped"), "{log}");
}
