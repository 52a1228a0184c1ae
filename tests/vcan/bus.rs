//! The modelled bus: the packed layout at 1 Mbit/s and CAN FD against
//! `damper-lab sim` on the same model, the per-corner layout overloading
//! 500 kbit/s, and a flood of ids the daemon does not use.

use crate::support::*;
use damper_ecu::offline::candump::parse_log;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn a_flood_of_unrelated_ids_neither_reaches_the_daemon_nor_changes_the_loop() {
    require_vcan();
    let quiet_dir = tempfile::tempdir().unwrap();
    let cfg = lockstep_config(quiet_dir.path(), "semi_active");
    let daemon = DaemonUnderTest::start(&cfg);
    let quiet = run_plant(&cfg, &["--duration", "1"]);
    daemon.stop();

    let dir = tempfile::tempdir().unwrap();
    let cfg = lockstep_config(dir.path(), "semi_active");
    let daemon = DaemonUnderTest::start(&cfg);
    // cangen at full rate (no gap, ignore ENOBUFS) on ids the DBC does not use;
    // counted from the interface statistics (a candump of it would itself
    // load the machine).
    let tx_packets = || {
        std::fs::read_to_string("/sys/class/net/vcan0/statistics/tx_packets")
            .unwrap()
            .trim()
            .parse::<u64>()
            .unwrap()
    };
    let before = tx_packets();
    let mut flood = Command::new("cangen")
        .args(["vcan0", "-I", "7A0", "-L", "8", "-D", "r", "-g", "0", "-i"])
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let flooded = run_plant(&cfg, &["--duration", "1"]);
    flood.kill().ok();
    flood.wait().ok();
    let sent = tx_packets() - before;
    let stopped = daemon.stop();
    let (status, log) = (stopped.status, &stopped.log);
    assert!(status.success(), "{log}");
    let loop_frames = flooded["bus"]["frames_sent"].as_u64().unwrap()
        + flooded["bus"]["setpoints_received"].as_u64().unwrap();
    let flood_frames = sent.saturating_sub(loop_frames);
    assert!(
        flood_frames > 5 * loop_frames,
        "the flood ran: {flood_frames} frames"
    );
    // The kernel filter kept every one of them away from the daemon.
    assert_eq!(stopped.counters().get("unknown_frames"), 0, "{log}");
    // vcan has no arbitration: at full rate the kernel's receive backlog
    // can drop a loop frame (a real bus would let 0x110 win over 0x7A0).
    // What the daemon received it answered at once: nothing late, at most
    // a handful missing, and the loop's result unchanged.
    assert_eq!(flooded["bus"]["late"], 0, "{flooded}");
    let missing = flooded["bus"]["missing"].as_u64().unwrap();
    assert!(missing <= 10, "{missing} setpoints missing: {flooded}");
    for key in ["rms_accel", "rms_deflection", "max_ndtl"] {
        let (f, q) = (
            flooded["metrics"][key].as_f64().unwrap(),
            quiet["metrics"][key].as_f64().unwrap(),
        );
        assert!((f - q).abs() <= 1e-3 * q, "{key}: flooded {f}, quiet {q}");
    }
    eprintln!("flood: {flood_frames} unrelated frames, {missing} loop setpoints missing");
}

/// A shipped config (`config/NAME`) with absolute paths, relaxed for
/// lockstep (emulated time is not wall time: the LVDT timeout and the
/// command hold-off are the daemon's wall-clock timers), and `edits`.
fn shipped_lockstep_config(dir: &Path, name: &str, edits: &[(&str, &str)]) -> PathBuf {
    let relaxed = [("lvdt_timeout_periods = 3", "lvdt_timeout_periods = 5000")];
    let edits: Vec<(&str, &str)> = relaxed.iter().chain(edits).copied().collect();
    let text = shipped_config(name, &edits);
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// `damper-lab sim --layout CFG` on the 30 km/h bump with `extra`.
fn lab_layout(cfg: &Path, extra: &[&str]) -> serde_json::Value {
    let out = Command::new(LAB)
        .args([
            "sim",
            "--layout",
            cfg.to_str().unwrap(),
            "--scenario",
            "bump",
            "--speed-kmh",
            "30",
            "--json",
        ])
        .args(extra)
        .output()
        .unwrap();
    json_summary("damper-lab sim --layout", out)
}

fn assert_within_1_percent(what: &str, can: &serde_json::Value, offline: &serde_json::Value) {
    for corner in ["FL", "FR", "RL", "RR"] {
        for key in ["rms_accel", "rms_deflection", "max_ndtl"] {
            let a = can["per_corner"][corner][key].as_f64().unwrap();
            let b = offline["per_corner"][corner][key].as_f64().unwrap();
            let rel = (a - b).abs() / b;
            eprintln!(
                "{what} {corner} {key}: over CAN {a:.6}, damper-lab sim {b:.6}, difference {:.4} %",
                rel * 100.0
            );
            assert!(
                rel < 0.01,
                "{what} {corner} {key}: over CAN {a}, offline {b}"
            );
        }
    }
}

fn message<'a>(bus: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    bus["messages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == name)
        .unwrap_or_else(|| panic!("{name} not in {bus}"))
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn packed_layout_on_a_modelled_1_mbit_bus_matches_damper_lab_sim_on_the_same_model() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    let cfg = shipped_lockstep_config(
        dir.path(),
        "damper-ecu.toml",
        &[(
            "command_holdoff_periods = 0.5",
            "command_holdoff_periods = 1.0",
        )],
    );
    let daemon = DaemonUnderTest::start(&cfg);
    let dump = candump(dir.path(), "100:7FF,101:7FF,108:7FF");
    let can = run_plant(
        &cfg,
        &["--corners", "4", "--bitrate", "1000000", "--duration", "2"],
    );
    let stopped = daemon.stop();
    let (status, log) = (stopped.status, &stopped.log);
    assert!(status.success(), "{log}");
    let bus = &can["bus"];
    assert_eq!(
        (bus["late"].as_u64(), bus["missing"].as_u64()),
        (Some(0), Some(0)),
        "{bus}"
    );
    // Three frames of 135 bits per ms and the status: about 41 % of the bus.
    let load = bus["load"].as_f64().unwrap();
    assert!((0.40..0.42).contains(&load), "{bus}");
    assert_eq!(
        message(bus, "LVDT_FRONT")["worst_queueing_us"],
        0.0,
        "{bus}"
    );
    assert_eq!(
        message(bus, "LVDT_REAR")["worst_queueing_us"],
        135.0,
        "{bus}"
    );
    // One command frame per period answers both axles.
    // (Between the first and the last LVDT frame: the daemon's fail-safe
    // repeats before the plant starts are not answers.)
    let (frames, _) = parse_log(&std::fs::read(&dump.path).unwrap());
    let lvdt_times: Vec<f64> = frames
        .iter()
        .filter(|f| f.id == 0x100)
        .filter_map(|f| f.timestamp_s)
        .collect();
    let (first, last) = (lvdt_times[0], lvdt_times[lvdt_times.len() - 1]);
    let commands = frames
        .iter()
        .filter(|f| {
            f.id == 0x108
                && f.timestamp_s
                    .is_some_and(|t| t >= first && t <= last + 0.01)
        })
        .count();
    let lvdt = lvdt_times.len();
    // In the emulated guest the daemon sometimes handles LVDT_REAR more than
    // the hold-off (1 ms of wall clock) after LVDT_FRONT: the front's
    // setpoints then go alone first.
    eprintln!("{lvdt} LVDT_FRONT, {commands} DAMPER_CMD between the first and last LVDT frame");
    // Measured 2 004-2 011 on one machine, 2 255-2 328 on another (slower
    // emulated CPU); a send rule that did not wait for the axles would give
    // 4 000.
    assert!(
        lvdt == 2000 && (1999..3000).contains(&commands),
        "{lvdt} LVDT_FRONT, {commands} DAMPER_CMD"
    );
    let offline = lab_layout(&cfg, &["--bitrate", "1000000", "--duration", "2"]);
    assert_within_1_percent("packed @ 1 Mbit/s", &can, &offline);
    assert_eq!(offline["bus"]["late"], 0);
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn per_corner_layout_on_a_modelled_500_kbit_bus_shows_the_overload() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    // max_load raised so that the daemon starts with 216 % of the bus.
    let cfg = shipped_lockstep_config(
        dir.path(),
        "damper-ecu-per-corner.toml",
        &[(
            "[limits]",
            "[bus]\nbitrate = 500_000\nmax_load = 3.0\n\n[limits]",
        )],
    );
    let check = Command::new(crate::common::ecu_binary())
        .args([
            "--config",
            cfg.to_str().unwrap(),
            "--check-config",
            "--json",
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&check.stdout);
    let report: serde_json::Value = serde_json::from_str(stdout.lines().next().unwrap()).unwrap();
    assert!(
        (report["bus"]["load"].as_f64().unwrap() - 2.1627).abs() < 1e-3,
        "{report}"
    );
    let daemon = DaemonUnderTest::start(&cfg);
    let can = run_plant(
        &cfg,
        &["--corners", "4", "--bitrate", "500000", "--duration", "1"],
    );
    let stopped = daemon.stop();
    let (status, log) = (stopped.status, &stopped.log);
    assert!(status.success(), "{log}");
    let bus = &can["bus"];
    // The bus is saturated; the LVDT frames (lower ids) take it, the
    // setpoints never get through: late, and the drivers fall back.
    assert!(bus["load"].as_f64().unwrap() > 0.99, "{bus}");
    assert!(bus["late"].as_u64().unwrap() >= 3000, "{bus}");
    assert!(
        bus["driver_fallback_events"].as_u64().unwrap() >= 4,
        "{bus}"
    );
    assert!(
        message(bus, "DAMPER_CMD_FL")["overwritten"]
            .as_u64()
            .unwrap()
            > 900,
        "{bus}"
    );
    // The rear-right LVDT frame, last in priority, misses periods, and the
    // daemon sees the gaps in its counter.
    assert!(
        message(bus, "LVDT_RR")["overwritten"].as_u64().unwrap() > 100,
        "{bus}"
    );
    assert!(stopped.counters().corner("RR", "frames_lost") > 0, "{log}");
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn fd_layout_runs_end_to_end_through_fd_sockets() {
    require_vcan();
    // CAN FD frames need an MTU of 72 (scripts/vcan-run sets it; an earlier
    // test may have re-created the interface).
    ip_link(&["set", "vcan0", "down"]);
    ip_link(&["set", "vcan0", "mtu", "72"]);
    ip_link(&["set", "vcan0", "up"]);
    let dir = tempfile::tempdir().unwrap();
    let cfg = shipped_lockstep_config(dir.path(), "damper-ecu-fd.toml", &[]);
    let daemon = DaemonUnderTest::start(&cfg);
    let dump = candump(dir.path(), "100:7FF,108:7FF");
    let can = run_plant(
        &cfg,
        &[
            "--corners",
            "4",
            "--bitrate",
            "500000",
            "--data-bitrate",
            "2000000",
            "--duration",
            "1",
        ],
    );
    let stopped = daemon.stop();
    let (status, log) = (stopped.status, &stopped.log);
    assert!(status.success(), "{log}");
    let bus = &can["bus"];
    assert_eq!(
        (bus["late"].as_u64(), bus["missing"].as_u64()),
        (Some(0), Some(0)),
        "{bus}"
    );
    assert!(
        bus["setpoints_received"].as_u64().unwrap() >= 4 * 1000,
        "{bus}"
    );
    let load = bus["load"].as_f64().unwrap();
    assert!((0.32..0.35).contains(&load), "{bus}");
    // On the wire: CAN FD frames (candump's `##`), 20 and 12 bytes.
    let text = std::fs::read_to_string(&dump.path).unwrap();
    let (frames, _) = parse_log(text.as_bytes());
    let fd = |id: u32| frames.iter().filter(move |f| f.id == id && f.fd);
    let lvdt = fd(0x100).count();
    let commands = fd(0x108).count();
    assert!(
        lvdt == 1000 && commands >= 1000,
        "{lvdt} LVDT_ALL and {commands} DAMPER_CMD FD frames in\n{}",
        &text[..text.len().min(2000)]
    );
    let sample = fd(0x100).next().unwrap();
    assert_eq!(sample.data.len(), 20, "{sample:?}");
    assert!(sample.brs, "BRS flag: {sample:?}");
    let offline = lab_layout(
        &cfg,
        &[
            "--bitrate",
            "500000",
            "--data-bitrate",
            "2000000",
            "--duration",
            "1",
        ],
    );
    assert_within_1_percent("FD @ 500 k / 2 M", &can, &offline);
}
