//! `damper-lab replay`: logs made by running the core as the daemon's loop
//! does (timers due first, then the frame) over synthetic LVDT frames of the
//! shipped packed layout, with the command frames it sent, replayed through
//! the binary.

mod common;

use common::{json, run, ROOT};
use damper_ecu::core::contract::Mode;
use damper_ecu::core::ecu::{Ecu, EcuSettings};
use damper_ecu::files::config::LoadedConfig;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

const LAB: &str = env!("CARGO_BIN_EXE_damper-lab");
const T0_S: f64 = 1_700_000_000.0;

fn config_path() -> PathBuf {
    Path::new(ROOT).join("config/damper-ecu.toml")
}

fn settings() -> EcuSettings {
    LoadedConfig::load(&config_path()).unwrap().settings
}

/// What the synthetic drive holds besides clean frames.
#[derive(Default, Clone)]
struct Faults {
    /// Periods (1 ms) in which no LVDT frame comes.
    silence: Option<std::ops::Range<u64>>,
    /// Periods in which the first LVDT message's CRC is wrong.
    crc_bad: Vec<u64>,
}

fn line(out: &mut String, t: Duration, id: u32, data: &[u8]) {
    write!(out, "({:.6}) vcan0 {:03X}#", T0_S + t.as_secs_f64(), id).unwrap();
    for b in data {
        write!(out, "{b:02X}").unwrap();
    }
    out.push('\n');
}

/// A `candump -L` log of `periods` ms of LVDT frames (a 0.8 s sine per
/// corner) with the frames a core of `settings` sends, at the times it
/// sends them.
fn record(settings: &EcuSettings, periods: u64, faults: &Faults) -> String {
    let mut ids: Vec<u32> = settings.corners.iter().map(|c| c.lvdt.id).collect();
    ids.dedup();
    let mut ecu = Ecu::new(settings.clone(), Duration::ZERO);
    let mut out = String::new();
    for k in 0..periods {
        if faults.silence.as_ref().is_some_and(|s| s.contains(&k)) {
            continue;
        }
        let t = Duration::from_millis(k);
        for (m, &id) in ids.iter().enumerate() {
            let mut data = [0u8; 64];
            let mut dlc = 0;
            for (i, c) in settings.corners.iter().enumerate() {
                if c.lvdt.id != id {
                    continue;
                }
                let phase = 2.0 * std::f64::consts::PI * (k as f64 / 800.0) + i as f64;
                let d = 0.02 * phase.sin();
                let v = 0.02 * 2.0 * std::f64::consts::PI / 0.8 * phase.cos();
                c.lvdt.write_signals(d, v, &mut data);
                c.lvdt.seal(k as u8, &mut data);
                dlc = c.lvdt.dlc as usize;
                if m == 0 && faults.crc_bad.contains(&k) {
                    let crc = c.lvdt.crc.first_byte();
                    data[crc] ^= 0x5A;
                }
            }
            while ecu.next_deadline() <= t {
                let at = ecu.next_deadline();
                for (id, d) in ecu.on_timer(at).iter() {
                    line(&mut out, at, id, d);
                }
            }
            line(&mut out, t, id, &data[..dlc]);
            for (id, d) in ecu.on_frame_received(t, t, id, &data[..dlc]).iter() {
                line(&mut out, t, id, d);
            }
        }
    }
    out
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn replay(log: &Path, extra: &[&str]) -> std::process::Output {
    replay_with(log, &config_path(), extra)
}

/// `damper-lab replay LOG --config CONFIG --json` and `extra`.
fn replay_with(log: &Path, config: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "replay".to_string(),
        log.display().to_string(),
        "--config".into(),
        config.display().to_string(),
        "--json".into(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    run(LAB, args)
}

fn comparison(v: &serde_json::Value) -> &serde_json::Value {
    &v["comparison"]
}

#[test]
fn replay_of_the_cores_own_drive_agrees_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let log = write(
        dir.path(),
        "drive.log",
        &record(&settings(), 2000, &Faults::default()),
    );
    let out = replay(&log, &[]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = json(&out);
    let c = comparison(&v);
    assert_eq!(c["setpoints_diverged"], 0);
    assert_eq!(c["unmatched_recorded"], 0);
    assert_eq!(c["unmatched_replayed"], 0);
    assert!(c["frames_compared"].as_u64().unwrap() >= 1990, "{c}");
    assert_eq!(
        c["setpoints_matched"].as_u64().unwrap(),
        4 * c["frames_compared"].as_u64().unwrap()
    );
    for corner in 0..4 {
        assert_eq!(v["replayed"][corner], v["recorded"][corner]);
        assert!(c["max_abs_delta_ma"]
            .as_object()
            .unwrap()
            .values()
            .all(|d| d == 0.0));
    }
    assert!(v["replayed"][0]["semi_active"].as_u64().unwrap() >= 1990);
}

#[test]
fn another_gain_diverges_at_the_first_setpoint_it_changes() {
    let dir = tempfile::tempdir().unwrap();
    let base = settings();
    let log = write(
        dir.path(),
        "drive.log",
        &record(&base, 1000, &Faults::default()),
    );
    let gain = write(
        dir.path(),
        "gain.toml",
        "k = [-1800.0, 700.0]\ntd_s = 0.001\nsource = \"test\"\n",
    );
    // The command frames the other gain makes on the same drive, and the
    // first live one (every corner semi-active) that differs from the
    // recording by more than 1 mA.
    let mut other = base.clone();
    match other.corners[0].controller {
        damper_ecu::core::control::Controller::SemiActive { damper, .. } => {
            other.set_controller(damper_ecu::core::control::Controller::SemiActive {
                gain: damper_ecu::files::gain::GainFile::load(&gain)
                    .unwrap()
                    .gain(),
                damper,
            })
        }
        _ => panic!("the shipped config is semi-active"),
    }
    let live = |text: &str| -> Vec<(f64, Vec<(f64, Mode)>)> {
        let (frames, _) = damper_ecu::offline::candump::parse_log(text.as_bytes());
        let cmd = base.corners[0].command;
        frames
            .iter()
            .filter(|f| f.id == cmd.id)
            .map(|f| {
                let sp: Vec<(f64, Mode)> = base
                    .corners
                    .iter()
                    .map(|c| {
                        let setpoint = c.command.decode(&f.data).unwrap();
                        (setpoint.current_a, setpoint.mode)
                    })
                    .collect();
                (f.timestamp_s.unwrap() - T0_S, sp)
            })
            .filter(|(_, sp)| sp.iter().all(|&(_, m)| m != Mode::FailSafe))
            .collect()
    };
    let recorded = live(&std::fs::read_to_string(&log).unwrap());
    let replayed = live(&record(&other, 1000, &Faults::default()));
    let (t_expected, corner_expected, a_rec, a_rep) = recorded
        .iter()
        .zip(&replayed)
        .find_map(|((t, r), (_, p))| {
            (0..4)
                .find(|&i| (r[i].0 - p[i].0).abs() > 0.001 + 5e-7)
                .map(|i| (*t, i, r[i].0, p[i].0))
        })
        .expect("the other gain changes some setpoint");

    let out = replay(&log, &["--gain", gain.to_str().unwrap()]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = json(&out);
    let c = comparison(&v);
    assert!(c["setpoints_diverged"].as_u64().unwrap() > 0, "{c}");
    let d = &c["first_divergence"];
    assert!(
        (d["recorded"]["t_s"].as_f64().unwrap() - t_expected).abs() < 1e-6,
        "{d} vs {t_expected}"
    );
    assert_eq!(
        d["recorded"]["corner"],
        ["FL", "FR", "RL", "RR"][corner_expected]
    );
    assert!((d["recorded"]["current_a"].as_f64().unwrap() - a_rec).abs() < 1e-9);
    assert!((d["replayed"]["current_a"].as_f64().unwrap() - a_rep).abs() < 1e-9);
    assert_eq!(v["comparison_enforced"], false);

    // Without --gain, the same divergence is a failure: a config whose
    // gain differs from the one the log was recorded with.
    let cfg = common::shipped_config(
        "damper-ecu.toml",
        &[(
            &format!("gain = \"{ROOT}/config/gain.toml\""),
            &format!("gain = \"{}\"", gain.display()),
        )],
    );
    let cfg = write(dir.path(), "other.toml", &cfg);
    let out = replay_with(&log, &cfg, &[]);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(json(&out)["comparison"]["first_divergence"], *d);
}

#[test]
fn a_silence_is_replayed_with_its_fail_safe_frames() {
    let dir = tempfile::tempdir().unwrap();
    let faults = Faults {
        silence: Some(500..560),
        ..Faults::default()
    };
    let log = write(
        dir.path(),
        "silence.log",
        &record(&settings(), 1000, &faults),
    );
    let csv = dir.path().join("replayed.csv");
    let out = replay(&log, &["--csv", csv.to_str().unwrap()]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = json(&out);
    let c = comparison(&v);
    assert_eq!(c["setpoints_diverged"], 0);
    assert_eq!(c["unmatched_recorded"], 0);
    let episodes = c["fail_safe_episodes"].as_array().unwrap();
    assert!(
        episodes.iter().all(|e| e["recorded"] == e["replayed"]),
        "{c}"
    );
    // The timeout is 3 periods: from 503 ms the corners are at fail-safe
    // until recovery after the silence.
    let text = std::fs::read_to_string(&csv).unwrap();
    let fail_safe_in_silence: Vec<f64> = text
        .lines()
        .skip(1)
        .filter(|l| l.contains(",FL,") && l.ends_with(",fail_safe"))
        .map(|l| l.split(',').next().unwrap().parse::<f64>().unwrap())
        .filter(|t| (0.504..0.560).contains(t))
        .collect();
    assert!(
        fail_safe_in_silence.len() >= 50,
        "{} fail-safe rows of FL in the silence",
        fail_safe_in_silence.len()
    );
    assert!(v["replayed"][0]["fail_safe"].as_u64().unwrap() >= 50);
    assert_eq!(v["replayed"][0], v["recorded"][0]);
}

#[test]
fn frames_of_wrong_crc_are_dropped_as_the_daemon_drops_them() {
    let dir = tempfile::tempdir().unwrap();
    let faults = Faults {
        crc_bad: vec![100, 300, 301, 700],
        ..Faults::default()
    };
    let log = write(dir.path(), "crc.log", &record(&settings(), 1000, &faults));
    let out = replay(&log, &[]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = json(&out);
    // The first LVDT message carries FL and FR.
    assert_eq!(v["corner_stats"]["FL"]["wrong_crc"], 4);
    assert_eq!(v["corner_stats"]["FR"]["wrong_crc"], 4);
    assert_eq!(v["corner_stats"]["RL"]["wrong_crc"], 0);
    let c = comparison(&v);
    assert_eq!(c["setpoints_diverged"], 0);
    assert_eq!(c["unmatched_recorded"], 0);
    assert_eq!(c["unmatched_replayed"], 0);
    assert_eq!(v["replayed"], v["recorded"]);
}

#[test]
fn a_log_cut_mid_line_replays_to_the_cut() {
    let dir = tempfile::tempdir().unwrap();
    let text = record(&settings(), 1000, &Faults::default());
    // Cut in the middle of the LVDT frame of the 600th period.
    let at = text.find("(1700000000.600000) vcan0 100#").unwrap() + 34;
    let log = write(dir.path(), "cut.log", &text[..at]);
    let out = replay(&log, &[]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = json(&out);
    let c = comparison(&v);
    assert_eq!(c["setpoints_diverged"], 0);
    assert_eq!(c["unmatched_recorded"], 0);
    assert_eq!(c["unmatched_replayed"], 0);
    assert!(c["frames_compared"].as_u64().unwrap() >= 590, "{c}");
    assert!((v["span_s"].as_f64().unwrap() - 0.6).abs() < 1e-6, "{v}");
}

#[test]
fn a_bad_config_or_an_unreadable_log_is_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let log = write(
        dir.path(),
        "drive.log",
        &record(&settings(), 50, &Faults::default()),
    );
    let bad = write(
        dir.path(),
        "bad.toml",
        "interface = \"vcan0\"\n[timing]\nperiod_ms = -1\n",
    );
    let out = replay_with(&log, &bad, &[]);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let missing = dir.path().join("missing.log");
    let out = replay(&missing, &[]);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = replay(Path::new("/dev/zero"), &[]);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
