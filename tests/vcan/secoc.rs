//! Authenticated frames on the bus (`config/damper-ecu-fd-secoc.toml`):
//! the loop end to end with every frame checked by an implementation that
//! is not ours, frames made by it accepted, and an attacker on the bus who
//! has no key: forged LVDT frames, recorded frames replayed, spoofed
//! commands; and both ends restarted mid-run.

use crate::support::*;
use damper_ecu::core::contract::{Frame, Mode};
use damper_ecu::files::config::LoadedConfig;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const LVDT_KEY: &str = "000102030405060708090a0b0c0d0e0f";
const ECU_KEY: &str = "101112131415161718191a1b1c1d1e1f";
const LVDT_ALL: u32 = 0x100;
const DAMPER_CMD: u32 = 0x108;
const ECU_STATUS: u32 = 0x130;

fn fd_bus() {
    // CAN FD frames need an MTU of 72 (an earlier test may have re-created
    // the interface).
    ip_link(&["set", "vcan0", "down"]);
    ip_link(&["set", "vcan0", "mtu", "72"]);
    ip_link(&["set", "vcan0", "up"]);
}

/// The shipped authenticated config with the key file `dir/keys` (written,
/// mode 0600), the daemon's state in `dir/ecu.state`, and `edits`.
fn secured_config(dir: &Path, edits: &[(&str, &str)]) -> PathBuf {
    let keys = dir.join("keys");
    std::fs::write(&keys, format!("lvdt {LVDT_KEY}\necu {ECU_KEY}\n")).unwrap();
    std::fs::set_permissions(&keys, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
    let source = format!(
        "key_file = \"{}\"\nstate_file = \"{}\"",
        keys.display(),
        dir.join("ecu.state").display()
    );
    let mut all = vec![("key_credential = \"damper-ecu.key\"", source.as_str())];
    all.extend_from_slice(edits);
    write_config(
        dir,
        "ecu.toml",
        &shipped_config("damper-ecu-fd-secoc.toml", &all),
    )
}

/// The plant on `cfg` for `seconds` of emulated time in lockstep, with its
/// state in `dir/plant.state`.
fn plant_command(cfg: &Path, dir: &Path, seconds: &str, extra: &[&str]) -> Command {
    let mut command = Command::new(PLANT);
    command
        .args(["--config", cfg.to_str().unwrap()])
        .args(["--scenario", "bump", "--speed-kmh", "30", "--lockstep"])
        .args(["--corners", "4", "--duration", seconds, "--json"])
        .args([
            "--freshness-state",
            dir.join("plant.state").to_str().unwrap(),
        ])
        .args(extra);
    command
}

fn plant(cfg: &Path, dir: &Path, seconds: &str, extra: &[&str]) -> serde_json::Value {
    json_summary(
        "damper-plant",
        plant_command(cfg, dir, seconds, extra).output().unwrap(),
    )
}

/// Waits (up to 20 s) for the plant's freshness state in `dir`, which it
/// writes before its first frame.
fn wait_for_plant_state(dir: &Path) {
    let state = dir.join("plant.state");
    let started = Instant::now();
    while !state.exists() && started.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// One message's entry of a `secoc` counters list (the daemon's
/// `--counters-json`, or the plant's JSON).
fn message<'a>(list: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    list.as_array()
        .and_then(|l| l.iter().find(|m| m["message"] == name))
        .unwrap_or_else(|| panic!("no {name} in {list}"))
}

fn count(entry: &serde_json::Value, side: &str, what: &str) -> u64 {
    entry[side][what]
        .as_u64()
        .unwrap_or_else(|| panic!("no {side}.{what} in {entry}"))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

/// `scripts/secoc-peer.py` (Python's `cryptography`) on `lines`, for a
/// message of the shipped profile (24-bit freshness value, 64-bit MAC).
fn peer(key: &str, data_id: u16, authentic: usize, lines: &[String]) -> Vec<String> {
    let mut child = Command::new("python3")
        .args([
            &format!("{ROOT}/scripts/secoc-peer.py"),
            key,
            &data_id.to_string(),
            "24",
            "64",
            &authentic.to_string(),
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("python3 runs");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(lines.join("\n").as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "secoc-peer.py failed");
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(String::from)
        .collect()
}

/// The trip a freshness state file holds.
fn trip(state: &Path) -> u64 {
    damper_ecu::files::freshness::FreshnessState::load(state)
        .unwrap()
        .trip as u64
}

/// Frames of `id` in a candump log.
fn frames_of(dump: Dump, id: u32) -> Vec<Vec<u8>> {
    dump.finish()
        .into_iter()
        .filter(|f| f.1 == id)
        .map(|f| f.2)
        .collect()
}

/// Sends `frames` on vcan0, one per `gap`.
fn send_paced(frames: &[Frame], gap: Duration) {
    for f in frames {
        damper_ecu::shell::can::send_blocking("vcan0", std::slice::from_ref(f), 1);
        std::thread::sleep(gap);
    }
}

/// The full freshness value of a frame with truncated value `fv_low` (24
/// bits) in `trip`: what a peer that knows the trip reconstructs.
fn full_fv(trip: u64, secured: &[u8], authentic: usize) -> u64 {
    let low = u64::from_be_bytes([
        0,
        0,
        0,
        0,
        0,
        secured[authentic],
        secured[authentic + 1],
        secured[authentic + 2],
    ]);
    (trip << 40) | low
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn the_authenticated_loop_runs_and_every_frame_verifies_with_another_implementation() {
    require_vcan();
    fd_bus();
    let dir = tempfile::tempdir().unwrap();
    let cfg = secured_config(
        dir.path(),
        &[("lvdt_timeout_periods = 3", "lvdt_timeout_periods = 5000")],
    );
    let daemon = DaemonUnderTest::start(&cfg);
    let dump = candump(dir.path(), "100:7FF,108:7FF,130:7FF");
    let can = plant(&cfg, dir.path(), "1", &[]);
    std::thread::sleep(Duration::from_millis(250));
    let stopped = daemon.stop();
    stopped.assert_success();
    let log = dump.path.clone();
    let frames = dump.finish();
    let bus = &can["bus"];
    // The daemon starts with no state: it holds the plant's first frame
    // (trip 1) as a resynchronisation and accepts it from the second on,
    // so the first step goes unanswered and nothing after it.
    assert_eq!(bus["missing"].as_u64(), Some(4), "{bus}");
    assert!(bus["setpoints_received"].as_u64().unwrap() >= 4000, "{bus}");
    // The daemon verified every other LVDT frame and rejected none; the
    // drivers verified every command.
    let ours = &stopped.counters().0["secoc"];
    let lvdt = message(ours, "LVDT_ALL");
    assert_eq!(count(lvdt, "received", "window"), 1, "{ours}");
    assert_eq!(count(lvdt, "received", "accepted"), 999, "{ours}");
    assert_eq!(count(lvdt, "received", "mac"), 0, "{ours}");
    let theirs = &can["secoc"];
    let cmd = message(theirs, "DAMPER_CMD");
    assert!(count(cmd, "received", "accepted") >= 1000, "{theirs}");
    assert_eq!(count(cmd, "received", "mac"), 0, "{theirs}");
    assert_eq!(
        count(message(theirs, "LVDT_ALL"), "sent", "authenticated"),
        1000
    );
    // Python's CMAC recomputes the MAC of what both ends put on the bus.
    let (ecu_trip, plant_trip) = (
        trip(&dir.path().join("ecu.state")),
        trip(&dir.path().join("plant.state")),
    );
    for (id, data_id, authentic, key, trip) in [
        (LVDT_ALL, 0x0100, 21, LVDT_KEY, plant_trip),
        (DAMPER_CMD, 0x0108, 13, ECU_KEY, ecu_trip),
        (ECU_STATUS, 0x0130, 9, ECU_KEY, ecu_trip),
    ] {
        let lines: Vec<String> = frames
            .iter()
            .filter(|f| f.1 == id)
            .map(|f| format!("check {:x} {}", full_fv(trip, &f.2, authentic), hex(&f.2)))
            .collect();
        assert!(lines.len() >= 5, "{id:#x}: {} frames recorded", lines.len());
        let verdicts = peer(key, data_id, authentic, &lines);
        assert_eq!(verdicts.len(), lines.len());
        assert!(
            verdicts.iter().all(|v| v == "ok"),
            "{id:#x}: {:?}",
            verdicts.iter().find(|v| *v != "ok")
        );
    }
    // The recorded drive replays through the core with the same config:
    // the LVDT frames' authentic payloads, the recorded commands compared;
    // with the keys (`--keys`) every frame verified as its receiver did.
    let keys = dir.path().join("keys");
    let lab = |tool: &str, with_keys: bool| {
        let mut command = Command::new(LAB);
        command.args([
            tool,
            log.to_str().unwrap(),
            "--config",
            cfg.to_str().unwrap(),
            "--json",
        ]);
        if with_keys {
            command.args(["--keys", keys.to_str().unwrap()]);
        }
        let out = command.output().unwrap();
        serde_json::from_slice::<serde_json::Value>(&out.stdout)
            .unwrap_or_else(|e| panic!("{tool}: {e}: {}", String::from_utf8_lossy(&out.stderr)))
    };
    let replay = lab("replay", false);
    let c = &replay["comparison"];
    let compared = c["frames_compared"].as_u64().unwrap();
    let unmatched =
        c["unmatched_recorded"].as_u64().unwrap() + c["unmatched_replayed"].as_u64().unwrap();
    assert!(compared > 900, "{c}");
    assert_eq!(c["mode_differences"], 0, "{c}");
    assert_eq!(c["setpoints_diverged"], 0, "{c}");
    // The first frame of the plant's run, which the daemon held as the
    // start of a new trip, the replay holds too: every frame matches.
    assert!(unmatched * 100 <= compared, "{c}");
    // decode through the config judges each CRC over the authentic payload.
    let status = &lab("decode", false)["status"];
    assert_eq!(
        (status["crc_error"].as_u64(), status["bad_length"].as_u64()),
        (Some(0), Some(0)),
        "{status}"
    );
    assert!(status["ok"].as_u64().unwrap() >= 2000, "{status}");
    // With the keys, replay counts what the daemon counted. (Another key,
    // which makes the offline search run to its bound, is a unit test of
    // `offline::authenticity`: minutes of AES under the guest's emulated
    // CPU.)
    let verified = lab("replay", true);
    let ours = message(ours, "LVDT_ALL");
    let theirs = message(&verified["authentication"], "LVDT_ALL");
    assert_eq!(theirs["received"], ours["received"], "{verified}");
    assert_eq!(verified["comparison"]["setpoints_diverged"], 0);
    // decode --keys judges every authenticated frame: all pass but the
    // first of each message whose log starts at its sender's first frame
    // (FV' = 1: the start of a run), held as the live receiver holds it.
    // The plant starts after candump, so its first LVDT frame is always
    // one; the daemon's first ECU_STATUS, a status period after its
    // socket opened, is one when candump was up by then.
    let run_starts = [(LVDT_ALL, 21), (DAMPER_CMD, 13), (ECU_STATUS, 9)]
        .iter()
        .filter(|(id, authentic)| {
            frames
                .iter()
                .find(|f| f.1 == *id)
                .is_some_and(|f| full_fv(0, &f.2, *authentic) == 1)
        })
        .count();
    assert!(run_starts >= 1, "the plant's first LVDT frame is recorded");
    let status = &lab("decode", true)["status"];
    assert_eq!(status["held"], run_starts as u64, "{status}");
    assert_eq!(status["not_authentic"], 0, "{status}");
    assert_eq!(status["not_fresh"], 0, "{status}");
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn lvdt_frames_made_by_another_implementation_are_accepted_and_forged_ones_never_are() {
    require_vcan();
    fd_bus();
    let dir = tempfile::tempdir().unwrap();
    let cfg = secured_config(dir.path(), &[]);
    let layout = LoadedConfig::load(&cfg).unwrap().settings.corners[0].lvdt;
    assert_eq!(layout.dlc, 21, "the core's layout is the authentic payload");
    let listener = listen_fd(&[DAMPER_CMD]);
    let daemon = DaemonUnderTest::start(&cfg);
    // Frames of an independent implementation, in the trip after the
    // daemon's first start (a sensor node that started once): the first
    // is held as a resynchronisation, every later one is accepted.
    let lines: Vec<String> = (1..=40u64)
        .map(|n| {
            let authentic = layout.encode(0.01, 0.2, n as u8);
            format!("make {:x} {}", (1u64 << 40) | n, hex(authentic.payload()))
        })
        .collect();
    let made: Vec<Frame> = peer(LVDT_KEY, 0x0100, 21, &lines)
        .iter()
        .map(|h| Frame::new(LVDT_ALL, &unhex(h)).unwrap())
        .collect();
    assert_eq!(made.len(), 40);
    send_paced(&made, Duration::from_millis(1));
    std::thread::sleep(Duration::from_millis(50));
    // (a) An attacker without the key: frames with the right id, length,
    // CRC and counter, and a trailer of zeros. None reaches the controller.
    let forged: Vec<Frame> = (0..40u8)
        .map(|i| {
            let mut bytes = layout
                .encode(0.01, 0.2, i.wrapping_add(41))
                .payload()
                .to_vec();
            bytes.resize(32, 0);
            Frame::new(LVDT_ALL, &bytes).unwrap()
        })
        .collect();
    send_paced(&forged, Duration::from_millis(1));
    std::thread::sleep(Duration::from_millis(100));
    let stopped = daemon.stop();
    stopped.assert_success();
    let heard = listener.finish_heard();
    let counters = stopped.counters();
    let lvdt = message(&counters.0["secoc"], "LVDT_ALL");
    assert_eq!(count(lvdt, "received", "window"), 1, "{lvdt}");
    assert_eq!(count(lvdt, "received", "accepted"), 39, "{lvdt}");
    assert_eq!(count(lvdt, "received", "mac"), 40, "{lvdt}");
    // The controller saw the 39 accepted frames and no forged one: each
    // accepted frame was answered with a setpoint, and from the forgery on
    // only fail-safe went out.
    // (A frame the loaded guest handled more than the LVDT timeout after
    // its receive stamp counts stale, not ok: the core saw it all the same.)
    let (ok, stale) = (
        counters.corner("FL", "frames_ok"),
        counters.corner("FL", "stale"),
    );
    assert_eq!(ok + stale, 39, "{}", counters.0);
    // Each frame the core took as ok was answered with one semi-active
    // command, and nothing else was: no forged frame made a setpoint (a
    // count, which the listener's timing under load cannot blur).
    let command = LoadedConfig::load(&cfg).unwrap().settings.corners[0].command;
    let modes: Vec<Mode> = heard
        .iter()
        .filter(|h| h.2 == DAMPER_CMD)
        .map(|h| command.decode(&h.3).unwrap().mode)
        .collect();
    let semi_active = modes.iter().filter(|m| **m == Mode::SemiActive).count() as u64;
    let sent = counters.corner("FL", "setpoints_sent");
    assert_eq!(semi_active, sent, "{modes:?}\n{}", counters.0);
    // Every ok frame was answered with a setpoint, unless the paced sender
    // stalled past the LVDT timeout in a loaded guest: the frames of the
    // recovery after it are answered with fail-safe, never with more
    // setpoints. (One timeout is the end of the genuine frames; a second
    // is such a stall.)
    if counters.corner("FL", "timeouts") <= 1 {
        assert_eq!(sent, ok, "{}", counters.0);
    } else {
        assert!(sent < ok, "{}", counters.0);
    }
    // The forgery went on after the genuine frames stopped: fail-safe.
    assert_eq!(modes.last(), Some(&Mode::FailSafe), "{modes:?}");
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn recorded_frames_replayed_100_ms_and_10_s_later_are_rejected() {
    require_vcan();
    fd_bus();
    let dir = tempfile::tempdir().unwrap();
    let cfg = secured_config(dir.path(), &[]);
    let daemon = DaemonUnderTest::start(&cfg);
    let dump = candump(dir.path(), "100:7FF");
    let can = plant(&cfg, dir.path(), "0.5", &[]);
    let recorded = frames_of(dump, LVDT_ALL);
    assert!(recorded.len() >= 400, "{} recorded", recorded.len());
    let replay: Vec<Frame> = recorded
        .iter()
        .step_by(recorded.len() / 50)
        .take(50)
        .map(|b| Frame::new(LVDT_ALL, b).unwrap())
        .collect();
    let listener = listen_fd(&[DAMPER_CMD]);
    std::thread::sleep(Duration::from_millis(100));
    send_paced(&replay, Duration::from_millis(1));
    std::thread::sleep(Duration::from_secs(10));
    send_paced(&replay, Duration::from_millis(1));
    std::thread::sleep(Duration::from_millis(100));
    let stopped = daemon.stop();
    stopped.assert_success();
    let heard = listener.finish_heard();
    let counters = stopped.counters();
    let lvdt = message(&counters.0["secoc"], "LVDT_ALL");
    let sent = count(message(&can["secoc"], "LVDT_ALL"), "sent", "authenticated");
    // Every replayed frame is rejected as not fresh; only the plant's own
    // frames were accepted.
    assert_eq!(count(lvdt, "received", "freshness"), 100, "{lvdt}");
    assert!(count(lvdt, "received", "accepted") <= sent, "{lvdt}");
    // No replayed frame produced a setpoint: after the plant stopped, only
    // fail-safe went out.
    let config = LoadedConfig::load(&cfg).unwrap();
    let command = config.settings.corners[0].command;
    let semi_active = heard
        .iter()
        .filter(|h| h.2 == DAMPER_CMD)
        .filter(|h| command.decode(&h.3).unwrap().mode == Mode::SemiActive)
        .count();
    assert_eq!(semi_active, 0, "setpoints after the replays");
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn a_spoofed_damper_command_is_ignored_by_the_emulated_drivers() {
    require_vcan();
    fd_bus();
    let dir = tempfile::tempdir().unwrap();
    let cfg = secured_config(dir.path(), &[]);
    let command = LoadedConfig::load(&cfg).unwrap().settings.corners[0].command;
    // No daemon: every command on the bus is the attacker's, 1.5 A
    // semi-active with the right CRC and counter, no key.
    let spoofed: Vec<Frame> = (0..200u8)
        .map(|i| {
            let (f, _) = command.encode(1.5, Mode::SemiActive, i);
            let mut bytes = f.payload().to_vec();
            bytes.resize(24, 0);
            Frame::new(DAMPER_CMD, &bytes).unwrap()
        })
        .collect();
    let mut child = plant_command(&cfg, dir.path(), "1", &["--reply-timeout-ms", "1"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The plant writes its freshness state before its first frame: from
    // then on until it ends, the attacker sends.
    wait_for_plant_state(dir.path());
    let mut sent = 0;
    while child.try_wait().unwrap().is_none() {
        send_paced(
            &spoofed[sent % spoofed.len()..][..1],
            Duration::from_millis(1),
        );
        sent += 1;
    }
    assert!(sent > 10, "{sent} spoofed frames sent while the plant ran");
    let can = json_summary("damper-plant", child.wait_with_output().unwrap());
    let bus = &can["bus"];
    let cmd = message(&can["secoc"], "DAMPER_CMD");
    assert!(count(cmd, "received", "mac") > 0, "{can}");
    assert_eq!(count(cmd, "received", "accepted"), 0, "{cmd}");
    assert_eq!(bus["setpoints_received"].as_u64(), Some(0), "{bus}");
    // The drivers had no authenticated command: each fell back to its own
    // safe current.
    assert_eq!(bus["driver_fallback_events"].as_u64(), Some(4), "{bus}");
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn after_a_restart_of_either_end_authenticated_traffic_resumes() {
    require_vcan();
    fd_bus();
    let dir = tempfile::tempdir().unwrap();
    let cfg = secured_config(
        dir.path(),
        &[("lvdt_timeout_periods = 3", "lvdt_timeout_periods = 5000")],
    );
    // The daemon restarted mid-run: the plant keeps sending meanwhile.
    let first = DaemonUnderTest::start(&cfg);
    let running = plant_command(&cfg, dir.path(), "3", &[])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The plant stores its trip before its first frame: from then on it
    // sends. (Its start-up alone can take most of a second in a busy guest.)
    wait_for_plant_state(dir.path());
    std::thread::sleep(Duration::from_millis(800));
    let stopped = first.stop();
    stopped.assert_success();
    let before = count(
        message(&stopped.counters().0["secoc"], "LVDT_ALL"),
        "received",
        "accepted",
    );
    assert!(before > 0, "{}", stopped.counters().0);
    let second = DaemonUnderTest::start(&cfg);
    let can = json_summary("damper-plant", running.wait_with_output().unwrap());
    // The emulator restarted: a new run, in a new trip.
    let again = plant(&cfg, dir.path(), "0.5", &[]);
    let stopped = second.stop();
    stopped.assert_success();
    let lvdt = message(&stopped.counters().0["secoc"], "LVDT_ALL");
    let first_run = count(message(&can["secoc"], "LVDT_ALL"), "sent", "authenticated");
    let second_run = count(
        message(&again["secoc"], "LVDT_ALL"),
        "sent",
        "authenticated",
    );
    assert_eq!((first_run, second_run), (3000, 500));
    // The restarted daemon took the running plant's frames from its stored
    // state at once (a clean stop), and the restarted plant's after one
    // confirming frame; it rejected nothing as a replay.
    let accepted = count(lvdt, "received", "accepted");
    assert!(
        accepted + before + missed(&can) + 2 >= first_run + second_run,
        "{lvdt} ({before} before the restart)"
    );
    assert!(count(lvdt, "received", "window") <= 1, "{lvdt}");
    assert_eq!(count(lvdt, "received", "freshness"), 0, "{lvdt}");
    assert_eq!(count(lvdt, "received", "mac"), 0, "{lvdt}");
    // The drivers of the restarted plant followed the daemon's commands.
    let cmd = message(&again["secoc"], "DAMPER_CMD");
    assert!(count(cmd, "received", "accepted") >= 450, "{cmd}");
    assert_eq!(trip(&dir.path().join("plant.state")), 2);
    assert_eq!(trip(&dir.path().join("ecu.state")), 2);
}

/// LVDT frames of a lockstep run that no daemon heard (sent while it was
/// down): the steps that timed out waiting.
fn missed(can: &serde_json::Value) -> u64 {
    can["bus"]["missing"].as_u64().unwrap_or(0) / 4 + 1
}
