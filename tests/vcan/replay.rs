//! Replay of drives recorded on vcan: `damper-lab replay` fed the candump
//! log of the daemon's own bus, compared with what the daemon sent and
//! counted.

use crate::common::Counters;
use crate::support::*;
use damper_ecu::offline::candump::parse_log;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// A directory on tmpfs for candump's output where there is one (/dev/shm):
/// in the emulated guest the host's filesystem is 9p, and candump writing
/// to it falls so far behind that its socket overflows and frames are
/// missing from the log.
fn replay_dump_dir() -> tempfile::TempDir {
    match tempfile::tempdir_in("/dev/shm") {
        Ok(dir) => dir,
        Err(_) => tempfile::tempdir().unwrap(),
    }
}

/// Records the whole bus with `candump -L` while the daemon runs on `cfg`
/// and `damper-plant` drives it with `plant_args` (four corners), from
/// before the daemon starts until after it stopped on SIGTERM. Returns the
/// log and how the daemon ended (its counters).
fn replay_record(dir: &Path, cfg: &Path, plant_args: &[&str]) -> (PathBuf, Stopped) {
    let dump_dir = replay_dump_dir();
    let dump_path = dump_dir.path().join("bus.log");
    let mut dump = Command::new("candump")
        .args(["-L", "vcan0"])
        .stdout(std::fs::File::create(&dump_path).unwrap())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let daemon = DaemonUnderTest::start(cfg);
    let out = Command::new(PLANT)
        .args([
            "--config",
            cfg.to_str().unwrap(),
            "--corners",
            "4",
            "--json",
        ])
        .args(plant_args)
        .output()
        .unwrap();
    let plant = json_summary("damper-plant", out);
    std::thread::sleep(Duration::from_millis(100));
    let stopped = daemon.stop();
    stopped.assert_success();
    std::thread::sleep(Duration::from_millis(300));
    let _ = dump.kill();
    let _ = dump.wait();
    let kept = dir.join("bus.log");
    std::fs::copy(&dump_path, &kept).unwrap();
    // Every LVDT frame the plant sent is in the log: a log missing frames
    // would make any comparison meaningless.
    let (frames, _) = parse_log(&std::fs::read(&kept).unwrap());
    let lvdt = frames
        .iter()
        .filter(|f| f.id == 0x100 || f.id == 0x101)
        .count() as u64;
    let sent = plant["bus"]["frames_sent"].as_u64().unwrap();
    assert_eq!(lvdt, sent, "LVDT frames in the log against sent: {plant}");
    (kept, stopped)
}

/// `damper-lab replay LOG --config CFG --json` and `extra`: its JSON and
/// exit status.
fn replay_json(log: &Path, cfg: &Path, extra: &[&str]) -> (serde_json::Value, i32) {
    let out = Command::new(LAB)
        .args([
            "replay",
            log.to_str().unwrap(),
            "--config",
            cfg.to_str().unwrap(),
            "--json",
        ])
        .args(extra)
        .output()
        .unwrap();
    let code = out.status.code().unwrap_or(-1);
    let json = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "damper-lab replay: {e}: {}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (json, code)
}

/// The figures every replay test prints (the operations guide quotes them).
fn replay_figures(what: &str, r: &serde_json::Value) {
    let c = &r["comparison"];
    eprintln!(
        "{what}: {} frames, {} LVDT; recorded {} command frames, {} live compared, {} setpoints matched, {} diverged, unmatched {} recorded / {} replayed; fail-safe episodes {}; first divergence {}",
        r["frames"], r["lvdt_frames"], c["recorded_frames"], c["frames_compared"],
        c["setpoints_matched"], c["setpoints_diverged"], c["unmatched_recorded"],
        c["unmatched_replayed"], c["fail_safe_episodes"], c["first_divergence"]
    );
}

/// What replay promises on a recorded drive (docs/operations.md): every
/// live command frame found one for one, but for the few whose hold-off
/// split only the daemon's handling times decide (at most 1 % of them in
/// the emulated guest; none in every run on a quiet host). The daemon's
/// `timers_off_the_stamps` and `stale` are printed beside the figures: the
/// decisions the log cannot hold.
fn replay_assert_agrees(what: &str, r: &serde_json::Value, daemon: &Counters) {
    let c = &r["comparison"];
    let compared = c["frames_compared"].as_u64().unwrap();
    let unmatched =
        c["unmatched_recorded"].as_u64().unwrap() + c["unmatched_replayed"].as_u64().unwrap();
    let stale: u64 = daemon
        .corners()
        .iter()
        .map(|corner| daemon.corner(corner, "stale"))
        .sum();
    eprintln!(
        "{what}: the daemon ran {} deadline(s) off the stamps, missed {}, {stale} frame(s) stale",
        daemon.get("timers_off_the_stamps"),
        daemon.get("missed_deadlines")
    );
    assert!(compared > 100, "{what}: {c}");
    assert!(
        unmatched * 100 <= compared.max(100),
        "{what}: {unmatched} unmatched live frames of {compared}: {c}"
    );
    assert_eq!(c["mode_differences"], 0, "{what}: {c}");
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn a_lockstep_recording_of_the_packed_layout_replays_its_live_frames_and_another_gain_diverges() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    // The shipped packed layout; lockstep runs on emulated time, so the
    // LVDT timeout is relaxed as in the other lockstep tests (the hold-off
    // stays the shipped 0.5 ms of wall clock: the test of replay's timing).
    let cfg = packed_config(
        dir.path(),
        &[("lvdt_timeout_periods = 3", "lvdt_timeout_periods = 5000")],
    );
    let (log, daemon) = replay_record(
        dir.path(),
        &cfg,
        &[
            "--scenario",
            "bump",
            "--speed-kmh",
            "30",
            "--lockstep",
            "--duration",
            "1.5",
        ],
    );
    let (same, code) = replay_json(&log, &cfg, &[]);
    replay_figures("same config", &same);
    // The daemon split as many frames as the replay did (held setpoints).
    let held = daemon.counters().corner("RR", "held_sent");
    eprintln!(
        "daemon held={held}, replay {}",
        same["corner_stats"]["RR"]["held_sent"]
    );
    replay_assert_agrees("same config", &same, daemon.counters());
    assert!(code <= 1, "{same}");
    let replay_held = same["corner_stats"]["RR"]["held_sent"].as_u64().unwrap();
    // As many hold-off splits on both sides, to the frames whose split
    // only the daemon's handling times decide.
    let compared = same["comparison"]["frames_compared"].as_u64().unwrap();
    assert!(
        held > 0 && held.abs_diff(replay_held) * 100 <= compared,
        "held: daemon {held}, replay {replay_held}, of {compared} frames"
    );

    // Another gain: the comparison reports what it changes, exit 0.
    let gain = dir.path().join("other-gain.toml");
    std::fs::write(
        &gain,
        "k = [-1151.985, 477.85]\ntd_s = 0.001\nsource = \"half the paper gain\"\n",
    )
    .unwrap();
    let (other, code) = replay_json(&log, &cfg, &["--gain", gain.to_str().unwrap()]);
    replay_figures("half the gain", &other);
    assert_eq!(code, 0);
    let c = &other["comparison"];
    assert!(c["setpoints_diverged"].as_u64().unwrap() > 100, "{c}");
    // The first divergence is a recorded frame of the log: the first live
    // DAMPER_CMD whose setpoint for that corner the other gain changes.
    let first = &c["first_divergence"];
    let t = first["recorded"]["t_s"].as_f64().unwrap();
    let corner = ["FL", "FR", "RL", "RR"]
        .iter()
        .position(|n| first["recorded"]["corner"] == *n)
        .unwrap();
    let recorded_a = first["recorded"]["current_a"].as_f64().unwrap();
    let replayed_a = first["replayed"]["current_a"].as_f64().unwrap();
    assert!((recorded_a - replayed_a).abs() > 0.001, "{first}");
    let (frames, _) = parse_log(&std::fs::read(&log).unwrap());
    let t0 = frames[0].timestamp_s.unwrap();
    let at: Vec<_> = frames
        .iter()
        .filter(|f| f.id == 0x108)
        .filter(|f| (f.timestamp_s.unwrap() - t0 - t).abs() < 1e-6)
        .collect();
    assert_eq!(at.len(), 1, "one DAMPER_CMD at {t} s: {first}");
    let bits = u64::from_le_bytes(at[0].data[..8].try_into().unwrap());
    let current_a = ((bits >> (11 * corner)) & 0x7FF) as f64 * 0.001;
    assert!(
        (current_a - recorded_a).abs() < 1e-9,
        "{first}: frame says {current_a} A"
    );
    // Every live frame compared before it matched within 1 mA: the setpoints
    // matched before it are whole frames.
    let before = c["setpoints_matched"].as_u64().unwrap();
    assert!(before > 0, "{c}");
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn a_recording_with_crc_errors_a_silence_and_a_cut_last_line_replays_as_the_daemon_ran() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    // The shipped packed layout at 10 ms in real time (an emulated guest
    // keeps real time at 10 ms): the LVDT timeout (30 ms) and the hold-off
    // (5 ms) are the shipped ones, in periods.
    let cfg = packed_config(dir.path(), &[("period_ms = 1.0", "period_ms = 10.0")]);
    let (log, daemon) = replay_record(
        dir.path(),
        &cfg,
        &[
            "--scenario",
            "bump",
            "--realtime",
            "--duration",
            "2.5",
            "--silence",
            "0.8:1.4",
            "--corrupt-crc-rate",
            "0.05",
        ],
    );
    let (full, _) = replay_json(&log, &cfg, &[]);
    replay_figures("CRC errors and a silence", &full);
    replay_assert_agrees("CRC errors and a silence", &full, daemon.counters());
    // The core dropped and timed out what the daemon did.
    for (i, corner) in ["FL", "FR", "RL", "RR"].iter().enumerate() {
        let stats = &full["corner_stats"][*corner];
        let counters = daemon.counters();
        let line = &counters.0;
        let daemon = |field: &str| counters.corner(corner, field);
        let replay = |field: &str| stats[field].as_u64().unwrap();
        // A frame the daemon handled an LVDT timeout after it arrived was
        // stale there; the log holds no handling times, so replay took it
        // as valid (and saw no timeout where it would have ended one).
        let stale = daemon("stale");
        assert_eq!(replay("wrong_crc"), daemon("wrong_crc"), "{corner}: {line}");
        assert_eq!(
            replay("frames_ok"),
            daemon("frames_ok") + stale,
            "{corner}: {line}"
        );
        assert!(
            (daemon("timeouts")..=daemon("timeouts") + stale).contains(&replay("timeouts")),
            "{corner}: replay {stats}, daemon {line}"
        );
        assert!(
            stats["timeouts"].as_u64().unwrap() >= 1,
            "{corner} {i}: {stats}"
        );
    }
    assert!(full["corner_stats"]["FL"]["wrong_crc"].as_u64().unwrap() > 3);
    // Fail-safe episodes: start-up, the silence, and the daemon's own
    // shutdown frame (recorded only: no log holds the SIGTERM). The
    // silence's fail-safe frames are timer-driven: their count matches to
    // a frame of the timer's phase.
    let episodes = full["comparison"]["fail_safe_episodes"].as_array().unwrap();
    assert!(episodes.len() >= 3, "{episodes:?}");
    let silence = &episodes[1];
    let (rec, rep) = (
        silence["recorded"].as_i64().unwrap(),
        silence["replayed"].as_i64().unwrap(),
    );
    assert!(rec > 40 && (rec - rep).abs() <= 2, "{silence}");

    // The log cut in the middle of an LVDT_FRONT line after the silence:
    // one line that is not a frame, and the rest agrees.
    let text = std::fs::read_to_string(&log).unwrap();
    let start = text.find(") vcan0 100#").unwrap();
    let from = text[start..].find('\n').unwrap() + start;
    let cut_at = text[..text.len() * 3 / 4].rfind(" vcan0 100#").unwrap() + 12;
    assert!(cut_at > from);
    let cut = dir.path().join("cut.log");
    std::fs::write(&cut, &text.as_bytes()[..cut_at]).unwrap();
    let (part, _) = replay_json(&cut, &cfg, &[]);
    replay_figures("cut mid-line", &part);
    assert_eq!(part["lines_not_frames"], 1, "{part}");
    replay_assert_agrees("cut mid-line", &part, daemon.counters());
    assert!(part["lvdt_frames"].as_u64().unwrap() < full["lvdt_frames"].as_u64().unwrap());
}
