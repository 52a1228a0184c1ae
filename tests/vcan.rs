//! Tests on a real (virtual) CAN bus. They need the interface `vcan0` and are
//! marked ignored so that a plain `cargo test` on a machine without CAN does
//! not fail for that reason; `scripts/test` runs them inside
//! `scripts/vcan-run`, which provides vcan0 (directly or in a guest kernel).

mod common;

use common::shipped_config_text;
use damper_ecu::files::config::LoadedConfig;
use damper_ecu::offline::candump::parse_log;
use damper_ecu::offline::lab::paper_bump;
use damper_ecu::sim::{simulate, Quantisation, SimConfig};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const ECU: &str = env!("CARGO_BIN_EXE_damper-ecu");
const PLANT: &str = env!("CARGO_BIN_EXE_damper-plant");
const LAB: &str = env!("CARGO_BIN_EXE_damper-lab");

fn require_vcan() {
    let ok = Command::new("ip")
        .args(["link", "show", "vcan0"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "vcan0 is missing: run these tests through scripts/vcan-run (scripts/test does)"
    );
}

/// A config derived from the shipped per-corner one, with absolute paths,
/// edits and its first `corners` corners.
fn config(dir: &Path, edits: &[(&str, &str)], corners: usize) -> PathBuf {
    let text = shipped_config_text("damper-ecu-per-corner.toml", edits);
    // Keep the first `corners` [[corner]] tables.
    let parts: Vec<&str> = text.split("[[corner]]").collect();
    let mut out = parts[0].to_string();
    for p in parts.iter().skip(1).take(corners) {
        out.push_str("[[corner]]");
        out.push_str(p);
    }
    let path = dir.join("ecu.toml");
    std::fs::write(&path, out).unwrap();
    path
}

struct Daemon {
    child: Child,
    log: PathBuf,
}

impl Daemon {
    fn start(config: &Path, dir: &Path) -> Daemon {
        Daemon::start_with(config, dir, false)
    }

    /// As the unit runs it: `SCHED_FIFO` at the unit's priority (40), when
    /// the test may grant it (root, as in the guest), so that the test's
    /// own threads do not stand between the daemon and its deadlines.
    fn start_realtime(config: &Path, dir: &Path) -> Daemon {
        Daemon::start_with(config, dir, unsafe { libc::geteuid() } == 0)
    }

    fn start_with(config: &Path, dir: &Path, realtime: bool) -> Daemon {
        let log = dir.join("ecu.log");
        let mut command = if realtime {
            let mut chrt = Command::new("chrt");
            chrt.args(["-f", "40", ECU]);
            chrt
        } else {
            Command::new(ECU)
        };
        let child = command
            .args(["--config", config.to_str().unwrap()])
            .env("RUST_LOG", "info")
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        let started = Instant::now();
        while !std::fs::read_to_string(&log)
            .unwrap_or_default()
            .contains("damper-ecu running")
        {
            assert!(
                started.elapsed() < Duration::from_secs(60),
                "daemon did not start: {}",
                std::fs::read_to_string(&log).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        Daemon { child, log }
    }

    /// SIGTERM, then the exit status and the log.
    fn stop(mut self) -> (std::process::ExitStatus, String) {
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        // A daemon that does not stop within 30 s fails the test with its
        // log, instead of hanging the suite.
        let asked = Instant::now();
        let status = loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                break status;
            }
            if asked.elapsed() > Duration::from_secs(30) {
                let _ = self.child.kill();
                panic!(
                    "the daemon did not stop within 30 s of SIGTERM: {}",
                    std::fs::read_to_string(&self.log).unwrap_or_default()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        (status, std::fs::read_to_string(&self.log).unwrap())
    }
}

/// A failed test must not leave its daemon on the bus for the next one.
impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A child process killed when the test ends, whichever way it ends.
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

struct Dump {
    child: Child,
    path: PathBuf,
}

impl Drop for Dump {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn candump(dir: &Path, filter: &str) -> Dump {
    let path = dir.join(format!("dump-{}.log", filter.replace([':', ','], "_")));
    let child = Command::new("candump")
        .args(["-L", &format!("vcan0,{filter}")])
        .stdout(std::fs::File::create(&path).unwrap())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    Dump { child, path }
}

impl Dump {
    /// Frames as (timestamp s, id, bytes), read by the library's candump
    /// parser (the one `damper-lab decode` uses); a line it cannot read fails
    /// the test.
    fn finish(mut self) -> Vec<(f64, u32, Vec<u8>)> {
        std::thread::sleep(Duration::from_millis(300));
        self.child.kill().ok();
        self.child.wait().ok();
        let (frames, errors) = parse_log(&std::fs::read(&self.path).unwrap());
        // candump killed mid-line may leave a cut last line; nothing else.
        assert!(errors.len() <= 1, "unreadable candump lines: {errors:?}");
        frames
            .into_iter()
            .map(|f| (f.timestamp_s.unwrap_or(0.0), f.id, f.data))
            .collect()
    }
}

/// The number after the last `name=` in the daemon's log (the counters it
/// printed on stopping).
fn last_log_counter(log: &str, name: &str) -> u64 {
    log.rsplit(&format!("{name}="))
        .next()
        .filter(|_| log.contains(&format!("{name}=")))
        .and_then(|s| s.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no {name}= in the log: {log}"))
}

/// The number after `name=` in the daemon's log (the first such field).
fn log_counter(log: &str, name: &str) -> u64 {
    log.split(&format!("{name}="))
        .nth(1)
        .and_then(|s| s.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no {name}= in the log: {log}"))
}

fn cansend(frame: &str) {
    assert!(Command::new("cansend")
        .args(["vcan0", frame])
        .status()
        .unwrap()
        .success());
}

/// cansend string made by scripts/lvdt-frame.py (an independent encoder).
fn lvdt_frame(id: &str, deflection: f64, rate: f64, counter: u8) -> String {
    let out = Command::new("python3")
        .args([
            &format!("{ROOT}/scripts/lvdt-frame.py"),
            id,
            &deflection.to_string(),
            &rate.to_string(),
            &counter.to_string(),
        ])
        .output()
        .unwrap();
    String::from_utf8(out.stdout).unwrap().trim().to_string()
}

fn setpoint(bytes: &[u8]) -> (f64, u8) {
    (
        u16::from_le_bytes([bytes[0], bytes[1]]) as f64 * 0.001,
        bytes[2] & 0x3,
    )
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn cansend_lvdt_frame_gets_the_eq13_setpoint_then_fail_safe_on_silence_and_sigterm() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    // 10 ms period (30 ms timeout), as the other wall-clock tests: at the
    // shipped 1 ms an emulated guest can take longer than the 3 ms timeout to
    // handle the frame, which the daemon then rightly counts as stale.
    let cfg = config(dir.path(), &[("period_ms = 1.0", "period_ms = 10.0")], 1);
    let dump = candump(dir.path(), "120:7FF");
    let daemon = Daemon::start(&cfg, dir.path());
    std::thread::sleep(Duration::from_millis(200));
    let (deflection, rate) = (-0.01234, 0.5);
    cansend(&lvdt_frame("110", deflection, rate, 3));
    std::thread::sleep(Duration::from_millis(300));
    let (status, log) = daemon.stop();
    let frames = dump.finish();
    assert!(status.success(), "exit {status:?}: {log}");

    // eq. (12)-(13) by hand, on the values the DBC carries.
    let u = -2303.97 * deflection + 955.70 * rate;
    let v: f64 = rate + 6.05 * deflection;
    let expected = ((u / (4.67 * v).tanh() - 236.3) / 655.8).clamp(0.0, 1.8);
    let (index, semi) = frames
        .iter()
        .enumerate()
        .find(|(_, f)| setpoint(&f.2).1 == 1)
        .unwrap_or_else(|| panic!("no semi-active setpoint on the bus; the daemon's log: {log}"));
    let (current, _) = setpoint(&semi.2);
    assert!(
        (current - expected).abs() <= 0.0005 + 1e-9,
        "setpoint {current} A, eq. 13 gives {expected} A"
    );

    // Silence: fail-safe (mode 2, 0.5 A) follows, at the nominal period.
    let after: Vec<_> = frames[index + 1..].iter().collect();
    assert!(after.len() > 5, "fail-safe frames keep coming: {after:?}");
    assert!(
        after.iter().all(|f| setpoint(&f.2) == (0.5, 2)),
        "all fail-safe after silence"
    );
    let gap = after[0].0 - semi.0;
    // 30 ms timeout; the bound is loose because the test may run in an
    // emulated CPU. The exact timing is pinned by the core's unit tests.
    assert!(gap < 0.25, "fail-safe {gap} s after the last setpoint");
    // SIGTERM leaves fail-safe on the bus.
    assert_eq!(setpoint(&frames.last().unwrap().2), (0.5, 2));
    assert!(log.contains("fail-safe sent on every corner"));
}

fn lockstep_config(dir: &Path, controller: &str) -> PathBuf {
    lockstep_config_corners(dir, controller, 1)
}

fn lockstep_config_corners(dir: &Path, controller: &str, corners: usize) -> PathBuf {
    // Lockstep runs on emulated time, not wall time: a step may take longer
    // than 3 ms of wall clock, so the daemon's LVDT timeout is relaxed.
    config(
        dir,
        &[
            ("lvdt_timeout_periods = 3", "lvdt_timeout_periods = 5000"),
            (
                "controller = \"semi_active\"",
                &format!("controller = \"{controller}\""),
            ),
        ],
        corners,
    )
}

/// The JSON summary a tool printed on stdout, after checking it exited 0
/// (its stderr in the failure message).
fn json_summary(what: &str, out: std::process::Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn run_plant(cfg: &Path, extra: &[&str]) -> serde_json::Value {
    let out = Command::new(PLANT)
        .args([
            "--config",
            cfg.to_str().unwrap(),
            "--scenario",
            "bump",
            "--speed-kmh",
            "30",
            "--lockstep",
            "--json",
        ])
        .args(extra)
        .output()
        .unwrap();
    json_summary("damper-plant", out)
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn closed_loop_over_can_matches_offline_simulation_and_beats_passive() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    let cfg = lockstep_config(dir.path(), "semi_active");
    let daemon = Daemon::start(&cfg, dir.path());
    let semi = run_plant(&cfg, &["--duration", "5"]);
    let (status, log) = daemon.stop();
    assert!(status.success(), "{log}");
    assert_eq!(semi["bus"]["missing"], 0, "{semi}");

    // The same loop offline: Td, the DBC's quantisation, one-sample delay.
    let loaded = LoadedConfig::load(&cfg).unwrap();
    let sim_cfg = SimConfig {
        duration_s: 5.0,
        actuation_delay_steps: 1,
        quantisation: Quantisation::PER_CORNER_DBC,
        ..SimConfig::default()
    };
    let offline = simulate(
        &loaded.vehicle,
        &paper_bump(30.0),
        &loaded.settings.corners[0].controller,
        &sim_cfg,
    )
    .metrics(1000.0);
    for (key, offline_value) in [
        ("rms_accel", offline.rms_accel),
        ("rms_deflection", offline.rms_deflection),
        ("max_ndtl", offline.max_ndtl),
    ] {
        let can = semi["metrics"][key].as_f64().unwrap();
        let rel = (can - offline_value).abs() / offline_value;
        eprintln!(
            "closed loop {key}: over CAN {can:.6}, offline {offline_value:.6}, difference {:.4} %",
            rel * 100.0
        );
        assert!(
            rel < 0.01,
            "{key}: over CAN {can}, offline {offline_value} ({:.3} %)",
            rel * 100.0
        );
    }

    let dir2 = tempfile::tempdir().unwrap();
    let cfg = lockstep_config(dir2.path(), "passive");
    let daemon = Daemon::start(&cfg, dir2.path());
    let passive = run_plant(&cfg, &["--duration", "5"]);
    daemon.stop();
    let (s, p) = (
        semi["metrics"]["rms_accel"].as_f64().unwrap(),
        passive["metrics"]["rms_accel"].as_f64().unwrap(),
    );
    assert!(s < p, "semi-active {s} should beat passive {p} over CAN");
}

/// `damper-lab sim --full-car` on `road`, the loop as over CAN: one period
/// of delay, the DBC's quantisation, the shipped vehicle and gain.
fn lab_full_car(road: &[&str]) -> serde_json::Value {
    let out = Command::new(LAB)
        .args([
            "sim",
            "--full-car",
            "--delay-steps",
            "1",
            "--can-quantisation",
            "--vehicle",
            &format!("{ROOT}/config/vehicle.toml"),
            "--gain",
            &format!("{ROOT}/config/gain.toml"),
            "--json",
        ])
        .args(road)
        .output()
        .unwrap();
    json_summary("damper-lab", out)
}

/// The daemon with `controller` on four corners, `damper-plant --full-car`
/// on `road`, lockstep: the plant's summary.
fn full_car_over_can(controller: &str, road: &[&str]) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let cfg = lockstep_config_corners(dir.path(), controller, 4);
    let daemon = Daemon::start(&cfg, dir.path());
    let out = Command::new(PLANT)
        .args([
            "--config",
            cfg.to_str().unwrap(),
            "--full-car",
            "--lockstep",
            "--json",
        ])
        .args(road)
        .output()
        .unwrap();
    let (status, log) = daemon.stop();
    let summary = json_summary("damper-plant", out);
    assert!(status.success(), "{log}");
    summary
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn full_car_over_can_matches_the_offline_full_car() {
    require_vcan();
    const KEYS: [&str; 3] = ["rms_heave_accel", "rms_pitch_accel", "rms_roll_accel"];
    // (road, flags, the accelerations semi-active must lower against passive).
    let roads: [(&str, &[&str], &[&str]); 2] = [
        (
            "bump, left track, 30 km/h",
            &[
                "--scenario",
                "bump",
                "--speed-kmh",
                "30",
                "--side",
                "left",
                "--duration",
                "4",
            ],
            &["rms_pitch_accel", "rms_roll_accel"],
        ),
        (
            "ISO 8608 class B, 60 km/h",
            &[
                "--scenario",
                "iso8608",
                "--class",
                "B",
                "--speed-kmh",
                "60",
                "--duration",
                "4",
            ],
            &["rms_heave_accel", "rms_pitch_accel"],
        ),
    ];
    for (name, road, lowered) in roads {
        let offline = lab_full_car(road);
        let mut over_can = std::collections::BTreeMap::new();
        for controller in ["semi_active", "passive"] {
            let can = full_car_over_can(controller, road);
            let bus = &can["bus"];
            assert_eq!(can["full_car"], true, "{can}");
            assert_eq!(bus["missing"], 0, "{name} {controller}: {can}");
            assert_eq!(bus["frames_sent"], 4 * 4000, "{can}");
            assert_eq!(bus["driver_fallback_events"], 0, "{can}");
            eprintln!(
                "full car, {name}, {controller}: {} LVDT frames, {} setpoints ({} fail-safe), {} missing, {:.1} s wall",
                bus["frames_sent"], bus["setpoints_received"], bus["fail_safe_setpoints"], bus["missing"],
                can["wall_s"].as_f64().unwrap()
            );
            for key in KEYS {
                let c = can["metrics"][key].as_f64().unwrap();
                let o = offline["results"][controller][key].as_f64().unwrap();
                let rel = (c - o).abs() / o;
                eprintln!(
                    "full car, {name}, {controller}, {key}: over CAN {c:.6}, offline {o:.6}, difference {:.4} %",
                    rel * 100.0
                );
                assert!(
                    rel < 0.01,
                    "{name} {controller} {key}: over CAN {c}, offline {o} ({:.3} %)",
                    rel * 100.0
                );
            }
            over_can.insert(controller, can);
        }
        // Over CAN as offline: semi-active against passive, each
        // acceleration on the same side; and below it where the paper's
        // quarter-car K lowers it on this car (README, the full-car table).
        for key in KEYS {
            let value = |c: &str| over_can[c]["metrics"][key].as_f64().unwrap();
            let offline_value = |c: &str| offline["results"][c][key].as_f64().unwrap();
            let (semi, passive) = (value("semi_active"), value("passive"));
            assert_eq!(
                semi < passive,
                offline_value("semi_active") < offline_value("passive"),
                "{name} {key}: over CAN semi-active {semi}, passive {passive}; offline {offline}"
            );
            if lowered.contains(&key) {
                assert!(
                    semi < passive,
                    "{name} {key}: semi-active {semi} should be below passive {passive}"
                );
            }
        }
    }
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn corrupt_crc_frames_are_dropped_and_counted() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    let cfg = lockstep_config(dir.path(), "semi_active");
    let daemon = Daemon::start(&cfg, dir.path());
    let run = run_plant(
        &cfg,
        &[
            "--duration",
            "1",
            "--corrupt-crc-rate",
            "0.05",
            "--reply-timeout-ms",
            "30",
        ],
    );
    let (status, log) = daemon.stop();
    assert!(status.success());
    let corrupted = run["bus"]["frames_corrupted"].as_u64().unwrap();
    assert!(corrupted > 10, "{run}");
    let counters = log
        .lines()
        .find(|l| l.contains("corner counters") && l.contains("FL"))
        .expect("FL's counters in the log");
    let counted = log_counter(counters, "crc");
    assert_eq!(
        counted, corrupted,
        "every corrupted frame counted, none answered: {log}"
    );
    assert_eq!(run["bus"]["missing"], 0);
}

/// (timestamp, mode) of each DAMPER_CMD_FL frame and timestamps of LVDT_FL.
fn split_dump(frames: &[(f64, u32, Vec<u8>)]) -> (Vec<f64>, Vec<(f64, u8, f64)>) {
    let lvdt = frames
        .iter()
        .filter(|f| f.1 == 0x110)
        .map(|f| f.0)
        .collect();
    let cmd = frames
        .iter()
        .filter(|f| f.1 == 0x120)
        .map(|f| {
            let (current, mode) = setpoint(&f.2);
            (f.0, mode, current)
        })
        .collect();
    (lvdt, cmd)
}

/// What `damper-lab decode --csv --plot` made of a candump log: the CSV as
/// a header and rows, and the figure's path.
struct DecodedCsv {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
    png: PathBuf,
}

impl DecodedCsv {
    /// The index of the column `name`.
    fn col(&self, name: &str) -> usize {
        self.header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no {name} in {:?}", self.header))
    }
}

/// `damper-lab decode --csv --plot` of `dump` into `dir`, through `dbc`
/// (None: decode's built-in default, the shipped packed DBC).
fn decode_csv(dir: &Path, dump: &Path, dbc: Option<&str>) -> DecodedCsv {
    let csv = dir.join("decoded.csv");
    let png = dir.join("decoded.png");
    let mut command = Command::new(LAB);
    command.arg("decode");
    if let Some(dbc) = dbc {
        command.args(["--dbc", dbc]);
    }
    let out = command
        .args([
            "--csv",
            csv.to_str().unwrap(),
            "--plot",
            png.to_str().unwrap(),
        ])
        .arg(dump)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = std::fs::read_to_string(&csv).unwrap();
    let mut lines = table.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    DecodedCsv { header, rows, png }
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn plant_silence_gives_fail_safe_within_the_timeout_then_recovery_and_the_log_decodes() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    // 10 ms period (timeout 3 periods = 30 ms, recovery after 10 frames):
    // long enough that an emulated CPU keeps real time.
    let cfg = config(dir.path(), &[("period_ms = 1.0", "period_ms = 10.0")], 1);
    let dump = candump(dir.path(), "110:7FF,120:7FF");
    let daemon = Daemon::start(&cfg, dir.path());
    let out = Command::new(PLANT)
        .args([
            "--config",
            cfg.to_str().unwrap(),
            "--scenario",
            "bump",
            "--realtime",
        ])
        .args(["--duration", "2.5", "--silence", "0.8:1.4", "--json"])
        .output()
        .unwrap();
    let run = json_summary("damper-plant", out);
    std::thread::sleep(Duration::from_millis(200));
    let (status, log) = daemon.stop();
    let dump_path = dump.path.clone();
    let frames = dump.finish();
    assert!(status.success(), "{log}");
    let (lvdt, cmd) = split_dump(&frames);

    // The silence: the longest gap between LVDT frames, ≈ 0.6 s.
    let (gap_at, gap) = lvdt
        .windows(2)
        .enumerate()
        .map(|(i, w)| (i, w[1] - w[0]))
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap();
    let (last, resumed) = (lvdt[gap_at], lvdt[gap_at + 1]);
    assert!((gap - 0.6).abs() < 0.15, "silence of {gap} s in the dump");
    assert!(
        cmd.iter().any(|c| c.0 < last && c.1 == 1),
        "semi-active before the silence"
    );

    // Fail-safe (mode 2, 0.5 A) within the timeout of the last frame, then
    // at the nominal period for as long as the silence lasts.
    // (The first frame after `last` may be the answer to it.)
    let in_gap: Vec<_> = cmd
        .iter()
        .filter(|c| c.0 > last && c.0 < resumed)
        .skip_while(|c| c.1 == 1)
        .collect();
    let first = in_gap.first().expect("frames during the silence");
    assert_eq!((first.1, first.2), (2, 0.5), "{first:?}");
    assert!(
        first.0 - last < 0.030 + 0.15,
        "fail-safe {} s after the last LVDT frame",
        first.0 - last
    );
    assert!(
        in_gap.iter().all(|c| c.1 == 2 && c.2 == 0.5),
        "only fail-safe during the silence"
    );
    let expected = gap / 0.010;
    assert!(
        in_gap.len() as f64 > 0.6 * expected && (in_gap.len() as f64) < 1.2 * expected,
        "{} fail-safe frames in a {gap} s silence at a 10 ms period",
        in_gap.len()
    );
    eprintln!(
        "silence {gap:.3} s: first fail-safe {:.1} ms after the last frame, {} fail-safe frames (period would give {expected:.0})",
        (first.0 - last) * 1e3,
        in_gap.len()
    );
    // Recovery: semi-active again after the configured 10 valid frames.
    let back = cmd
        .iter()
        .find(|c| c.0 > resumed && c.1 == 1)
        .expect("semi-active after the silence");
    let frames_before_back = lvdt.iter().filter(|&&t| t >= resumed && t < back.0).count();
    assert!(
        (9..=12).contains(&frames_before_back),
        "recovered after {frames_before_back} LVDT frames (configured: 10)"
    );
    assert!(
        run["bus"]["fail_safe_setpoints"].as_u64().unwrap() > 10,
        "{run}"
    );
    // One timeout for the silence and one when the plant stops at the end
    // (an emulated CPU may add one for a late step).
    let timeouts = log_counter(&log, "timeouts");
    assert!((2..=3).contains(&timeouts), "{timeouts} timeouts: {log}");

    // The same candump log, decoded through the DBC by damper-lab decode.
    let out = Command::new(env!("CARGO_BIN_EXE_damper-lab"))
        .args(["decode", "--dbc", &format!("{ROOT}/dbc/damper.dbc")])
        .arg(&dump_path)
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    let lvdt_decoded = text.matches("LVDT_FL(").count();
    let cmd_decoded = text.matches("DAMPER_CMD_FL(").count();
    assert_eq!(lvdt_decoded, lvdt.len(), "every LVDT frame decoded");
    assert_eq!(cmd_decoded, cmd.len(), "every setpoint decoded");
    assert!(
        !text.contains("CRC WRONG") && !text.contains("unknown"),
        "{text}"
    );
    assert!(
        text.contains("Mode: fail_safe") || text.contains("Mode: fail-safe"),
        "{}",
        &text[..text.len().min(2000)]
    );
    assert!(
        text.contains("Deflection: ") && text.contains(" m,"),
        "{}",
        &text[..text.len().min(2000)]
    );
    // Logs you can look at: the same log as CSV columns and as a figure.
    let decoded = decode_csv(
        dir.path(),
        &dump_path,
        Some(&format!("{ROOT}/dbc/damper.dbc")),
    );
    let (header, rows, png) = (&decoded.header, &decoded.rows, &decoded.png);
    let (status_col, mode, deflection) = (
        decoded.col("status"),
        decoded.col("DAMPER_CMD_FL.Mode"),
        decoded.col("LVDT_FL.Deflection"),
    );
    assert_eq!(rows.len(), lvdt.len() + cmd.len(), "one CSV row per frame");
    assert!(rows
        .iter()
        .all(|r| r.len() == header.len() && r[status_col] == "ok"));
    assert_eq!(
        rows.iter().filter(|r| !r[deflection].is_empty()).count(),
        lvdt.len()
    );
    let fail_safe_rows = rows.iter().filter(|r| r[mode] == "2").count();
    assert!(
        fail_safe_rows >= in_gap.len(),
        "{fail_safe_rows} fail-safe rows"
    );
    let figure = std::fs::read(&png).unwrap();
    assert!(
        figure.starts_with(b"\x89PNG") && figure.len() > 20_000,
        "a PNG figure, {} bytes",
        figure.len()
    );
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn the_shipped_packed_layout_decodes_with_its_silence_and_crc_errors_marked() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    // The shipped packed config, four corners, at 10 ms as the other
    // wall-clock tests (an emulated guest keeps real time at 10 ms).
    let cfg = dir.path().join("damper-ecu.toml");
    std::fs::write(
        &cfg,
        shipped_config_text(
            "damper-ecu.toml",
            &[("period_ms = 1.0", "period_ms = 10.0")],
        ),
    )
    .unwrap();
    let dump = candump(dir.path(), "100:7FF,101:7FF,108:7FF");
    let daemon = Daemon::start(&cfg, dir.path());
    let out = Command::new(PLANT)
        .args([
            "--config",
            cfg.to_str().unwrap(),
            "--scenario",
            "bump",
            "--realtime",
            "--corners",
            "4",
        ])
        .args(["--duration", "2.5", "--silence", "0.8:1.4"])
        .args(["--corrupt-crc-rate", "0.05", "--json"])
        .output()
        .unwrap();
    let run = json_summary("damper-plant", out);
    std::thread::sleep(Duration::from_millis(200));
    let (status, log) = daemon.stop();
    let dump_path = dump.path.clone();
    drop(dump.finish());
    assert!(status.success(), "{log}");
    let corrupted = run["bus"]["frames_corrupted"].as_u64().unwrap();
    assert!(corrupted > 5, "{run}");

    // Without --dbc: the built-in default is the shipped packed DBC.
    let decoded = decode_csv(dir.path(), &dump_path, None);
    let (header, rows, png) = (&decoded.header, &decoded.rows, &decoded.png);
    let col = |name: &str| decoded.col(name);
    assert!(rows.iter().all(|r| r.len() == header.len()));
    let (t, message, status_col, gap) = (
        col("t_s"),
        col("message"),
        col("status"),
        col("counter_gap"),
    );
    let time = |r: &Vec<String>| r[t].parse::<f64>().unwrap();
    let of = |name: &'static str| rows.iter().filter(move |r| r[message] == name);

    // Every corrupted LVDT frame is a flagged row, with no counter verdict.
    let crc_rows: Vec<_> = rows
        .iter()
        .filter(|r| r[status_col] == "crc_error")
        .collect();
    assert_eq!(crc_rows.len() as u64, corrupted, "{run}");
    assert!(crc_rows
        .iter()
        .all(|r| r[message].starts_with("LVDT_") && r[gap].is_empty()));
    assert!(of("DAMPER_CMD").all(|r| r[status_col] == "ok"));

    for corner in ["FL", "FR", "RL", "RR"] {
        let lvdt_message = if corner.starts_with('F') {
            "LVDT_FRONT"
        } else {
            "LVDT_REAR"
        };
        let deflection = col(&format!("{lvdt_message}.Deflection_{corner}"));
        let rate = col(&format!("{lvdt_message}.DeflectionRate_{corner}"));
        let setpoint = col(&format!("DAMPER_CMD.CurrentSetpoint_{corner}"));
        let mode = col(&format!("DAMPER_CMD.Mode_{corner}"));
        let lvdt: Vec<_> = of(lvdt_message).filter(|r| r[status_col] == "ok").collect();
        assert!(
            lvdt.len() > 100
                && lvdt
                    .iter()
                    .all(|r| !r[deflection].is_empty() && !r[rate].is_empty()),
            "{corner}: {} LVDT rows",
            lvdt.len()
        );
        let commands: Vec<(f64, u8, f64)> = of("DAMPER_CMD")
            .map(|r| {
                (
                    time(r),
                    r[mode].parse().unwrap(),
                    r[setpoint].parse().unwrap(),
                )
            })
            .collect();
        assert!(commands.len() > 100, "{corner}");
        // The silence: the longest gap between this message's frames (good
        // or not), ≈ 0.6 s; no LVDT row inside it.
        let times: Vec<f64> = of(lvdt_message).map(time).collect();
        let (last, resumed) = times
            .windows(2)
            .map(|w| (w[0], w[1]))
            .max_by(|a, b| (a.1 - a.0).total_cmp(&(b.1 - b.0)))
            .unwrap();
        assert!(
            (resumed - last - 0.6).abs() < 0.15,
            "{corner}: silence of {} s",
            resumed - last
        );
        // Fail-safe on this corner's setpoint for the silence (the first
        // frames after `last` may still answer it).
        let in_gap: Vec<_> = commands
            .iter()
            .filter(|c| c.0 > last && c.0 < resumed)
            .skip_while(|c| c.1 == 1)
            .collect();
        assert!(in_gap.len() > 20, "{corner}: {in_gap:?}");
        assert!(
            in_gap.iter().all(|c| c.1 == 2 && c.2 == 0.5),
            "{corner}: only fail-safe during the silence: {in_gap:?}"
        );
        assert!(commands.iter().any(|c| c.0 < last && c.1 == 1), "{corner}");
        // Frames with a wrong CRC came, so the counter shows frames missing
        // at most once: after the silence (the plant's counter runs on
        // through it; 16 values cannot tell how far).
        let gaps: Vec<_> = lvdt
            .iter()
            .filter(|r| !matches!(r[gap].as_str(), "" | "0"))
            .map(|r| (time(r), r[gap].clone()))
            .collect();
        assert!(
            gaps.len() <= 1 && gaps.iter().all(|g| g.0 >= resumed),
            "{corner}: counter gaps {gaps:?}, silence {last}..{resumed} s"
        );
    }
    let figure = std::fs::read(&png).unwrap();
    assert!(
        figure.starts_with(b"\x89PNG") && figure.len() > 20_000,
        "a PNG figure, {} bytes",
        figure.len()
    );
}

fn ip_link(args: &[&str]) {
    let status = Command::new("ip").arg("link").args(args).status().unwrap();
    assert!(status.success(), "ip link {args:?}");
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn interface_down_and_up_is_survived_and_the_loop_answers_again() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    // 10 ms period: fail-safe frames at 100 Hz while the LVDT is absent keep
    // an emulated guest responsive.
    let cfg = config(dir.path(), &[("period_ms = 1.0", "period_ms = 10.0")], 1);
    let mut daemon = Daemon::start(&cfg, dir.path());
    std::thread::sleep(Duration::from_millis(300));
    ip_link(&["set", "vcan0", "down"]);
    std::thread::sleep(Duration::from_millis(700));
    ip_link(&["set", "vcan0", "up"]);
    // Back-off is at most 1 s; give the daemon time to reopen.
    let started = Instant::now();
    while !std::fs::read_to_string(&daemon.log)
        .unwrap()
        .contains("CAN interface reopened")
    {
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "no reopen: {}",
            std::fs::read_to_string(&daemon.log).unwrap()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        daemon.child.try_wait().unwrap().is_none(),
        "the process kept running"
    );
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
    let (status, log) = daemon.stop();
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
    let reopened = log_counter(&log, "reopened");
    // Reopened, and with back-off: not once per failed send.
    assert!(
        (1..=8).contains(&reopened),
        "reopened {reopened} times: {log}"
    );
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn a_flood_of_unrelated_ids_neither_reaches_the_daemon_nor_changes_the_loop() {
    require_vcan();
    let quiet_dir = tempfile::tempdir().unwrap();
    let cfg = lockstep_config(quiet_dir.path(), "semi_active");
    let daemon = Daemon::start(&cfg, quiet_dir.path());
    let quiet = run_plant(&cfg, &["--duration", "1"]);
    daemon.stop();

    let dir = tempfile::tempdir().unwrap();
    let cfg = lockstep_config(dir.path(), "semi_active");
    let daemon = Daemon::start(&cfg, dir.path());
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
    let (status, log) = daemon.stop();
    assert!(status.success(), "{log}");
    let loop_frames = flooded["bus"]["frames_sent"].as_u64().unwrap()
        + flooded["bus"]["setpoints_received"].as_u64().unwrap();
    let flood_frames = sent.saturating_sub(loop_frames);
    assert!(
        flood_frames > 5 * loop_frames,
        "the flood ran: {flood_frames} frames"
    );
    // The kernel filter kept every one of them away from the daemon.
    assert_eq!(log_counter(&log, "unknown_frames"), 0, "{log}");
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
    let ratio = flooded["wall_s"].as_f64().unwrap() / quiet["wall_s"].as_f64().unwrap();
    eprintln!(
        "flood: {flood_frames} unrelated frames, {missing} loop setpoints missing; loop wall time ×{ratio:.2} against a quiet bus"
    );
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn systemd_notify_protocol_ready_watchdog_and_stopping() {
    // systemd's side of Type=notify played by the test: a datagram socket in
    // NOTIFY_SOCKET, a watchdog interval in WATCHDOG_USEC.
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), &[], 1);
    // A socket file needs a local filesystem (the test tree may be on 9p in
    // the guest): /run, as systemd's own, else /dev/shm, else the temp dir.
    let (_socket_dir, socket_path, socket) = ["/run", "/dev/shm", "/tmp"]
        .iter()
        .find_map(|base| {
            let d = tempfile::tempdir_in(base).ok()?;
            let p = d.path().join("notify.sock");
            let s = std::os::unix::net::UnixDatagram::bind(&p).ok()?;
            Some((d, p, s))
        })
        .expect("a directory that can hold a unix socket");
    socket
        .set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let log = dir.path().join("ecu.log");
    // systemd sets WATCHDOG_PID to the service's pid: `exec` keeps the
    // shell's pid for the daemon.
    let mut child = Command::new("sh")
        .args(["-c", "WATCHDOG_PID=$$ exec \"$0\" --config \"$1\""])
        .arg(ECU)
        .arg(&cfg)
        .env("NOTIFY_SOCKET", &socket_path)
        .env("WATCHDOG_USEC", "400000")
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let mut buf = [0u8; 512];
    let mut receive = || {
        let n = socket.recv(&mut buf).expect("a notify message");
        (
            Instant::now(),
            String::from_utf8_lossy(&buf[..n]).to_string(),
        )
    };
    let (_, first) = receive();
    assert!(first.contains("READY=1"), "{first}");
    // WATCHDOG=1 at half the interval (200 ms) from the control loop.
    let mut pets = Vec::new();
    while pets.len() < 6 {
        let (t, msg) = receive();
        assert!(msg.contains("WATCHDOG=1"), "{msg}");
        pets.push(t);
    }
    let worst = pets.windows(2).map(|w| w[1] - w[0]).max().unwrap();
    assert!(
        worst < Duration::from_millis(400),
        "watchdog fed every {worst:?} (WatchdogSec/2 = 200 ms)"
    );
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let stopping = loop {
        let (_, msg) = receive();
        if !msg.contains("WATCHDOG=1") {
            break msg;
        }
    };
    assert!(stopping.contains("STOPPING=1"), "{stopping}");
    assert!(
        child.wait().unwrap().success(),
        "{}",
        std::fs::read_to_string(&log).unwrap()
    );
}

// ---- robustness on the bus (issue: nothing kills the daemon or leaves a
// damper without a safe current) ----

fn slow_config(dir: &Path) -> PathBuf {
    // 10 ms period, 30 ms timeout: wall-clock timing that the emulated guest keeps.
    config(dir, &[("period_ms = 1.0", "period_ms = 10.0")], 1)
}

fn signal(daemon: &Daemon, sig: i32) {
    unsafe { libc::kill(daemon.child.id() as i32, sig) };
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn frames_queued_through_a_sigstop_are_stale_and_never_answered() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    let cfg = slow_config(dir.path());
    let queued: Vec<String> = (1..=5).map(|c| lvdt_frame("110", 0.01, 0.2, c)).collect();
    let dump = candump(dir.path(), "120:7FF");
    let daemon = Daemon::start(&cfg, dir.path());
    std::thread::sleep(Duration::from_millis(200));
    cansend(&lvdt_frame("110", 0.01, 0.2, 0));
    std::thread::sleep(Duration::from_millis(200));
    signal(&daemon, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(100));
    // Five valid frames, in sequence, waiting in the socket for 1 s.
    for frame in &queued {
        cansend(frame);
    }
    std::thread::sleep(Duration::from_secs(1));
    signal(&daemon, libc::SIGCONT);
    std::thread::sleep(Duration::from_millis(500));
    let (status, log) = daemon.stop();
    let frames = dump.finish();
    assert!(status.success(), "exit {status:?}: {log}");
    let semi_active = frames.iter().filter(|f| setpoint(&f.2).1 == 1).count();
    assert_eq!(
        semi_active, 1,
        "only the fresh frame is answered: {frames:?}"
    );
    assert_eq!(last_log_counter(&log, "stale"), 5, "{log}");
    assert_eq!(setpoint(&frames.last().unwrap().2), (0.5, 2));
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn a_sigkilled_daemon_leaves_the_drivers_on_their_own_safe_current() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    let cfg = slow_config(dir.path());
    let daemon = Daemon::start(&cfg, dir.path());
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
    signal(&daemon, libc::SIGKILL);
    let mut daemon = daemon;
    daemon.child.wait().unwrap();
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
    let mut guard = KillOnDrop(
        Command::new(ECU)
            .args(["--config", cfg.to_str().unwrap()])
            .env("RUST_LOG", "info")
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let child = &mut guard.0;
    // Read until it runs, then close our end: every log line now hits EPIPE.
    let mut stderr = child.stderr.take().unwrap();
    let mut seen = Vec::new();
    let started = Instant::now();
    while !String::from_utf8_lossy(&seen).contains("damper-ecu running") {
        let mut buf = [0u8; 4096];
        let n = std::io::Read::read(&mut stderr, &mut buf).unwrap();
        assert!(
            n > 0,
            "the daemon ended before it ran: {}",
            String::from_utf8_lossy(&seen)
        );
        seen.extend_from_slice(&buf[..n]);
        assert!(started.elapsed() < Duration::from_secs(60));
    }
    drop(stderr);
    std::thread::sleep(Duration::from_millis(300));
    for frame in &frames_to_send {
        cansend(frame);
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    assert!(
        child.try_wait().unwrap().is_none(),
        "the daemon died with its log reader"
    );
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = child.wait().unwrap();
    let frames = dump.finish();
    assert!(status.success(), "exit {status:?}");
    let answers: Vec<_> = frames.iter().filter(|f| setpoint(&f.2).1 == 1).collect();
    assert_eq!(
        answers.len(),
        3,
        "all three answered: {answers:?} of {frames:?}"
    );
    assert_eq!(setpoint(&frames.last().unwrap().2), (0.5, 2));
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
    let log = dir.path().join("ecu.log");
    let mut guard = KillOnDrop(
        Command::new(&binary)
            .args(["--config", cfg.to_str().unwrap()])
            .env("DAMPER_ECU_PANIC_AFTER_FRAMES", "3")
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap(),
    );
    let child = &mut guard.0;
    std::thread::sleep(Duration::from_millis(1500));
    for frame in &to_send {
        cansend(frame);
        std::thread::sleep(Duration::from_millis(50));
    }
    let started = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "no exit after the panic"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let frames = dump.finish();
    let log = std::fs::read_to_string(&log).unwrap();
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

/// Frames recorded by a listener of the test's own: kernel receive
/// timestamps, an 8 MiB receive buffer and a kernel filter passing only
/// `ids` (candump drops frames when the machine is loaded).
/// A frame as [`listen`] got it: kernel stamp (wall clock, s), the
/// listener's monotonic instant when it read it, id, payload.
type Heard = (f64, Instant, u32, Vec<u8>);

struct Listener {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<Vec<Heard>>>,
}

fn listen(ids: &[u32]) -> Listener {
    use damper_ecu::shell::can::{CanIo, SocketCanBus};
    use std::os::fd::AsRawFd;
    use std::sync::atomic::Ordering;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let ids = ids.to_vec();
    let stopping = stop.clone();
    let thread = std::thread::spawn(move || {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        runtime.block_on(async move {
            let bus = SocketCanBus::open("vcan0", Some(&ids)).unwrap();
            let fd = match &bus {
                SocketCanBus::Classic(s) => s.as_raw_fd(),
                SocketCanBus::Fd(s) => s.as_raw_fd(),
            };
            let size: libc::c_int = 8 << 20;
            // SO_RCVBUFFORCE (root, as in the guest) lifts rmem_max's cap.
            for option in [libc::SO_RCVBUFFORCE, libc::SO_RCVBUF] {
                let rc = unsafe {
                    libc::setsockopt(
                        fd,
                        libc::SOL_SOCKET,
                        option,
                        &size as *const libc::c_int as *const libc::c_void,
                        std::mem::size_of::<libc::c_int>() as libc::socklen_t,
                    )
                };
                if rc == 0 {
                    break;
                }
            }
            ready_tx.send(()).unwrap();
            let mut frames = Vec::new();
            while !stopping.load(Ordering::Relaxed) {
                let next = tokio::time::timeout(Duration::from_millis(20), bus.recv()).await;
                if let Ok(Ok(frame)) = next {
                    let read_at = Instant::now();
                    // A stamp before the epoch only after a wall-clock step
                    // far back: kept, as a negative time.
                    let at = match frame
                        .rx_time
                        .expect("kernel timestamp")
                        .duration_since(std::time::UNIX_EPOCH)
                    {
                        Ok(d) => d.as_secs_f64(),
                        Err(e) => -e.duration().as_secs_f64(),
                    };
                    frames.push((at, read_at, frame.id(), frame.payload().to_vec()));
                }
            }
            frames
        })
    });
    ready_rx.recv().unwrap();
    Listener {
        stop,
        thread: Some(thread),
    }
}

impl Listener {
    /// Kernel stamp, id and payload of every frame heard.
    fn finish(self) -> Vec<(f64, u32, Vec<u8>)> {
        self.finish_heard()
            .into_iter()
            .map(|(at, _, id, data)| (at, id, data))
            .collect()
    }

    /// Every frame heard with the monotonic instant it was read at (for
    /// tests that step the wall clock).
    fn finish_heard(mut self) -> Vec<Heard> {
        std::thread::sleep(Duration::from_millis(200));
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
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
    use embedded_can::{Frame as _, StandardId};
    use socketcan::{CanFrame, Socket};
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
                let frame = lvdt.encode(0.01, 0.2, counter);
                let out = CanFrame::new(StandardId::new(lvdt.id as u16).unwrap(), frame.payload())
                    .unwrap();
                match socket.write_frame(&out) {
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
    let mut daemon = Daemon::start(&cfg, dir.path());
    let pid = daemon.child.id();
    std::thread::sleep(Duration::from_millis(500));
    // Reloads first: they start the thread that reads the files, whose
    // stack and malloc arena (locked with the rest of the memory) stay
    // resident from then on, so the memory measured below is the running
    // daemon's, reloads included. Each 150 ms apart: each one is read.
    for _ in 0..4 {
        signal(&daemon, libc::SIGHUP);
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
        signal(&daemon, libc::SIGHUP);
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
    signal(&daemon, libc::SIGHUP);
    std::thread::sleep(Duration::from_millis(500));
    std::fs::write(&cfg, &good).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let rss_end = rss_kib(pid);
    assert!(
        daemon.child.try_wait().unwrap().is_none(),
        "the daemon died under the flood: {}",
        std::fs::read_to_string(&daemon.log).unwrap()
    );
    // 4. SIGTERM while still flooded.
    let (status, log) = daemon.stop();
    stop_flood.store(true, std::sync::atomic::Ordering::Relaxed);
    let flooded_frames = flood.join().unwrap();
    let frames = listener.finish();
    assert!(status.success(), "exit {status:?}: {log}");

    let period = 0.010;
    let status_period = 0.100;
    let (quiet_fail_safe, quiet_gap) = cadence(&frames, silent.id, quiet.0, quiet.1);
    let (flood_fail_safe, flood_gap) =
        cadence(&frames, silent.id, loaded_window.0, loaded_window.1);
    let (quiet_status, quiet_status_gap) = cadence(&frames, status_id, quiet.0, quiet.1);
    let (flood_status, flood_status_gap) =
        cadence(&frames, status_id, loaded_window.0, loaded_window.1);
    let answered = frames
        .iter()
        .filter(|f| {
            f.1 == commands[0]
                && f.0 >= loaded_window.0
                && f.0 < loaded_window.1
                && setpoint(&f.2).1 == 1
        })
        .count();
    eprintln!(
        "flood: {flooded_frames} valid frames sent; silent corner {quiet_fail_safe} fail-safe frames in 2 s unloaded (worst gap {:.1} ms), {flood_fail_safe} flooded (worst gap {:.1} ms); ECU_STATUS {quiet_status} unloaded (worst gap {:.1} ms), {flood_status} flooded (worst gap {:.1} ms); FL answered {answered} times in the flooded 2 s; RSS {rss_start} -> {rss_after_storm} -> {rss_end} KiB",
        quiet_gap * 1e3,
        flood_gap * 1e3,
        quiet_status_gap * 1e3,
        flood_status_gap * 1e3
    );
    // Every fail-safe frame of the silent corner is fail-safe (0.5 A, mode 2).
    assert!(frames
        .iter()
        .filter(|f| f.1 == silent.id)
        .all(|f| setpoint(&f.2) == (0.5, 2)));
    // The flood ran and was served: the flooded corners were answered.
    assert!(
        flooded_frames > 10_000,
        "only {flooded_frames} frames flooded"
    );
    // Faster than the daemon can handle them, most flooded frames wait in
    // its socket past the LVDT timeout (stale) or are dropped by the kernel
    // (a counter jump): not answered, by design (0 to 208 answers in 2 s
    // seen in the guest). That the flood reached the loop shows in its
    // counters.
    let most = |name: &str| {
        log.split(&format!("{name}="))
            .skip(1)
            .filter_map(|s| {
                s.split(|c: char| !c.is_ascii_digit())
                    .next()?
                    .parse::<u64>()
                    .ok()
            })
            .max()
            .unwrap_or(0)
    };
    assert!(
        most("stale") + most("sequence") + most("lost") + most("ok") > 300,
        "the flood reached the loop: {log}"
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

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn a_deleted_interface_keeps_the_watchdog_fed_and_is_reopened_when_it_comes_back() {
    require_vcan();
    // An interface of its own, so deleting it leaves vcan0 to the others.
    let _ = Command::new("ip").args(["link", "del", "vcan7"]).status();
    ip_link(&["add", "dev", "vcan7", "type", "vcan"]);
    ip_link(&["set", "vcan7", "up"]);
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(
        dir.path(),
        &[
            ("period_ms = 1.0", "period_ms = 10.0"),
            ("interface = \"vcan0\"", "interface = \"vcan7\""),
        ],
        1,
    );
    let (_socket_dir, socket_path, socket) = ["/run", "/dev/shm", "/tmp"]
        .iter()
        .find_map(|base| {
            let d = tempfile::tempdir_in(base).ok()?;
            let p = d.path().join("notify.sock");
            let s = std::os::unix::net::UnixDatagram::bind(&p).ok()?;
            Some((d, p, s))
        })
        .expect("a directory that can hold a unix socket");
    socket
        .set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let log = dir.path().join("ecu.log");
    let mut guard = KillOnDrop(
        Command::new("sh")
            .args(["-c", "WATCHDOG_PID=$$ exec \"$0\" --config \"$1\""])
            .arg(ECU)
            .arg(&cfg)
            .env("NOTIFY_SOCKET", &socket_path)
            .env("WATCHDOG_USEC", "400000")
            .env("RUST_LOG", "info")
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap(),
    );
    let mut buf = [0u8; 512];
    let mut receive = || {
        let n = socket.recv(&mut buf).expect("a notify message");
        (
            Instant::now(),
            String::from_utf8_lossy(&buf[..n]).to_string(),
        )
    };
    let (_, first) = receive();
    assert!(first.contains("READY=1"), "{first}");
    receive();
    // The interface goes away: the socket is dropped and every open fails
    // until it is back, with the back-off growing to 1 s. Measured from the
    // first failed open for 2.5 s (back-offs of 320 ms to 1 s): while
    // `ip link del` itself runs, closing the socket can wait in the kernel
    // (1.1 and 2.6 s seen in the TCG guest), a stall of the deletion, not
    // of the loop, and left out here.
    ip_link(&["del", "vcan7"]);
    let deleted = Instant::now();
    let text = || std::fs::read_to_string(&log).unwrap();
    while !text().contains("cannot open CAN interface") {
        assert!(
            deleted.elapsed() < Duration::from_secs(20),
            "no failed open: {}",
            text()
        );
        receive();
    }
    let first_failure = Instant::now();
    let mut pets = vec![first_failure];
    while first_failure.elapsed() < Duration::from_millis(2500) {
        let (t, msg) = receive();
        assert!(msg.contains("WATCHDOG=1"), "{msg}");
        pets.push(t);
    }
    ip_link(&["add", "dev", "vcan7", "type", "vcan"]);
    ip_link(&["set", "vcan7", "up"]);
    let back = Instant::now();
    while !text().contains("CAN interface reopened") {
        assert!(
            back.elapsed() < Duration::from_secs(10),
            "not reopened: {}",
            text()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let reopen_s = back.elapsed().as_secs_f64();
    let child = &mut guard.0;
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = child.wait().unwrap();
    let _ = Command::new("ip").args(["link", "del", "vcan7"]).status();
    assert!(status.success(), "{}", text());
    assert!(
        text().contains("cannot open CAN interface"),
        "the interface really was gone: {}",
        text()
    );
    // systemd's watchdog (WatchdogSec, here 400 ms) would have killed a
    // daemon that stopped pinging while it waited for its interface.
    let worst = pets.windows(2).map(|w| w[1] - w[0]).max().unwrap();
    eprintln!(
        "interface deleted: {} watchdog pings in 2.5 s of failed opens, worst gap {worst:?}; reopened {reopen_s:.2} s after it came back",
        pets.len() - 1
    );
    // In the TCG guest the pings came up to 1.3 s apart here (every 0.2 s
    // on the host: `tests/shell.rs` checks the cadence there); only that
    // they go on is asserted in the guest.
    assert!(
        pets.len() >= 2,
        "watchdog fed every {worst:?} while the interface was gone"
    );
    // Back-off at most 1 s: not deaf for long once the interface is back.
    assert!(
        reopen_s < 2.5,
        "reopened {reopen_s} s after the interface came back"
    );
}

// ---- the modelled bus: layouts that fit and one that does not ----

/// A shipped config (`config/NAME`) with absolute paths, relaxed for
/// lockstep (emulated time is not wall time: the LVDT timeout and the
/// command hold-off are the daemon's wall-clock timers), and `edits`.
fn shipped_lockstep_config(dir: &Path, name: &str, edits: &[(&str, &str)]) -> PathBuf {
    let relaxed = [("lvdt_timeout_periods = 3", "lvdt_timeout_periods = 5000")];
    let edits: Vec<(&str, &str)> = relaxed.iter().chain(edits).copied().collect();
    let text = shipped_config_text(name, &edits);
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
    let daemon = Daemon::start(&cfg, dir.path());
    let dump = candump(dir.path(), "100:7FF,101:7FF,108:7FF");
    let can = run_plant(
        &cfg,
        &["--corners", "4", "--bitrate", "1000000", "--duration", "2"],
    );
    let (status, log) = daemon.stop();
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
    let check = Command::new(ECU)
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
    let daemon = Daemon::start(&cfg, dir.path());
    let can = run_plant(
        &cfg,
        &["--corners", "4", "--bitrate", "500000", "--duration", "1"],
    );
    let (status, log) = daemon.stop();
    assert!(status.success(), "{log}");
    let bus = &can["bus"];
    eprintln!("overloaded bus: {bus}");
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
    assert!(last_log_counter(&log, "lost") > 0, "{log}");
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
    let daemon = Daemon::start(&cfg, dir.path());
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
    let (status, log) = daemon.stop();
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

/// The shipped packed config (four corners, one DAMPER_CMD) with absolute
/// paths and `edits`, written to `dir`.
fn packed_config(dir: &Path, edits: &[(&str, &str)]) -> PathBuf {
    let path = dir.join("ecu.toml");
    std::fs::write(&path, shipped_config_text("damper-ecu.toml", edits)).unwrap();
    path
}

/// The times of frames `id` heard in `[from, to)` (kernel stamps, s).
fn times_of(frames: &[(f64, u32, Vec<u8>)], id: u32, from: f64, to: f64) -> Vec<f64> {
    frames
        .iter()
        .filter(|f| f.1 == id && f.0 >= from && f.0 < to)
        .map(|f| f.0)
        .collect()
}

fn median_interval(times: &[f64]) -> f64 {
    let mut gaps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    gaps.sort_by(f64::total_cmp);
    gaps[gaps.len() / 2]
}

/// With no LVDT frame at all, the fail-safe command goes at the period
/// (the deadline timer wakes at the period, not at tokio's 1 ms tick) and
/// ECU_STATUS at its own, measured from the kernel's receive stamps.
#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn fail_safe_and_status_keep_their_period_at_1_2_and_5_ms() {
    require_vcan();
    let mut report = Vec::new();
    for period_ms in [1.0, 2.0, 5.0] {
        let dir = tempfile::tempdir().unwrap();
        let period = format!("period_ms = {period_ms:.1}");
        let cfg = packed_config(dir.path(), &[("period_ms = 1.0", &period)]);
        let listener = listen(&[0x108, 0x130]);
        let daemon = Daemon::start_realtime(&cfg, dir.path());
        std::thread::sleep(Duration::from_secs(3));
        let (status, log) = daemon.stop();
        let frames = listener.finish();
        assert!(status.success(), "{status:?}: {log}");
        let first = frames
            .iter()
            .find(|f| f.1 == 0x108)
            .expect("fail-safe frames")
            .0;
        let (from, to) = (first + 0.5, first + 2.5);
        let commands = times_of(&frames, 0x108, from, to);
        let statuses = times_of(&frames, 0x130, from, to);
        let rate = commands.len() as f64 / (to - from);
        let expected = 1000.0 / period_ms;
        let p50 = median_interval(&commands);
        // On failure, what the intervals were and what the daemon counted.
        let mut histogram = std::collections::BTreeMap::new();
        for w in commands.windows(2) {
            *histogram
                .entry(((w[1] - w[0]) * 4e3).round() as i64)
                .or_insert(0) += 1;
        }
        let missed = last_log_counter(&log, "missed_deadlines");
        let diagnosis =
            format!("intervals in 0.25 ms steps {histogram:?}, missed_deadlines {missed}");
        // Every period of the run is either sent or counted missed: none
        // lost uncounted, none bunched (tokio's tick sent every other one).
        let all = times_of(&frames, 0x108, f64::MIN, f64::MAX);
        let periods = ((all[all.len() - 1] - all[0]) / (period_ms * 1e-3)).round() + 1.0;
        let accounted = (all.len() as u64 + missed) as f64;
        assert!(
            (accounted - periods).abs() <= 0.02 * periods,
            "{period_ms} ms: {} sent and {missed} missed in {periods} periods",
            all.len()
        );
        report.push(format!(
            "{period_ms} ms: {rate:.1} DAMPER_CMD/s, interval p50 {:.1} µs, {} ECU_STATUS in 2 s",
            p50 * 1e6,
            statuses.len()
        ));
        // The rate itself within 2 % holds on a quiet host; the emulated
        // guest's vCPUs stall for milliseconds when the host is loaded, and
        // those periods are counted missed (asserted below), not sent late
        // in a burst. At least 90 %: tokio's 1 ms tick sent half.
        assert!(
            rate >= 0.9 * expected && rate <= 1.02 * expected,
            "{period_ms} ms: {rate:.1} fail-safe frames per second, {expected} expected; {diagnosis}"
        );
        assert!(
            (p50 - period_ms * 1e-3).abs() <= 100e-6,
            "{period_ms} ms: interval p50 {:.1} µs; {diagnosis}",
            p50 * 1e6
        );
        assert!(
            (19..=21).contains(&statuses.len()),
            "{period_ms} ms: {} ECU_STATUS in 2 s",
            statuses.len()
        );
        assert!(
            frames
                .iter()
                .filter(|f| f.1 == 0x108)
                .all(|f| f.2[5] >> 4 == 0b1010),
            "every command fail-safe (modes FL..RR = 2)"
        );
    }
    eprintln!("{}", report.join("\n"));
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
    let daemon = Daemon::start_realtime(&cfg, dir.path());
    std::thread::sleep(Duration::from_millis(300));
    let started = wall_s();
    for _ in 0..1000 {
        signal(&daemon, libc::SIGHUP);
        std::thread::sleep(Duration::from_millis(2));
    }
    let ended = wall_s();
    std::thread::sleep(Duration::from_millis(300));
    let (status, log) = daemon.stop();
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
    let reloads = last_log_counter(&log, "reloads");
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
    let daemon = Daemon::start_realtime(&cfg, dir.path());
    let listener = listen(&[0x120, 0x121, 0x130]);
    std::thread::sleep(Duration::from_millis(100));
    // FR (0x111 -> 0x121) semi-active.
    {
        use embedded_can::{Frame as _, StandardId};
        use socketcan::{CanFrame, Socket};
        let socket = socketcan::CanSocket::open("vcan0").unwrap();
        for counter in 0..12u8 {
            let frame = fr.encode(0.01, 0.2, counter);
            let out =
                CanFrame::new(StandardId::new(fr.id as u16).unwrap(), frame.payload()).unwrap();
            socket.write_frame(&out).unwrap();
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    // One corner: FR and its command message leave.
    let next = dir.path().join("next");
    std::fs::create_dir(&next).unwrap();
    std::fs::rename(config(&next, &slow, 1), &cfg).unwrap();
    signal(&daemon, libc::SIGHUP);
    std::thread::sleep(Duration::from_millis(300));
    let (status, log) = daemon.stop();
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
    let daemon = Daemon::start(&cfg, dir.path());
    std::thread::sleep(Duration::from_millis(200));
    std::fs::write(&cfg, cut).unwrap();
    signal(&daemon, libc::SIGHUP);
    std::thread::sleep(Duration::from_millis(300));
    std::fs::write(
        &cfg,
        full.replace("fail_safe_current_a = 0.5", "fail_safe_current_a = 0.6"),
    )
    .unwrap();
    signal(&daemon, libc::SIGHUP);
    std::thread::sleep(Duration::from_millis(300));
    let (status, log) = daemon.stop();
    let frames = listener.finish();
    assert!(status.success(), "{status:?}: {log}");
    assert!(log.contains("reload refused"), "{log}");
    assert!(log.contains("no configured corner writes"), "{log}");
    let settings = LoadedConfig::load(&cfg).unwrap().settings;
    let command = settings.corners[2].command;
    for f in frames.iter().filter(|f| f.1 == 0x108) {
        for corner in &settings.corners {
            let (current, mode, _) = corner.command.decode(&f.2).expect("valid CRC");
            assert_eq!(mode, 2, "{} not fail-safe: {:?}", corner.name, f.2);
            assert!(
                (current - 0.5).abs() < 1e-9 || (current - 0.6).abs() < 1e-9,
                "{}: {current} A",
                corner.name
            );
        }
    }
    let last = &frames.iter().rfind(|f| f.1 == 0x108).unwrap().2;
    assert!(
        (command.decode(last).unwrap().0 - 0.6).abs() < 1e-9,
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
        Some(f) => command.decode(f.payload()).unwrap().0,
        // The packed command waits for the rear axle: read it off the hold-off.
        None => {
            let out = ecu.on_timer(Duration::from_millis(2));
            command.decode(out.frames()[0].payload()).unwrap().0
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
    let daemon = Daemon::start_realtime(&cfg, dir.path());
    let phase = std::sync::Arc::new(AtomicU8::new(0));
    let feeder = feed_axles(&config, [a, b], phase.clone());
    std::thread::sleep(Duration::from_millis(500));
    // Back an hour across a stop: the frames queued meanwhile are stale.
    signal(&daemon, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(500));
    set_wall_clock_by(-3600);
    std::thread::sleep(Duration::from_millis(500));
    phase.store(1, Ordering::Relaxed);
    // The last A frame is 20 ms old before the daemon can read it.
    std::thread::sleep(Duration::from_millis(20));
    let continued = Instant::now();
    signal(&daemon, libc::SIGCONT);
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
    let (status, log) = daemon.stop();
    let heard = listener.finish_heard();
    assert!(status.success(), "{status:?}: {log}");
    let fl = config.settings.corners[0].command;
    let semi_active = |from: Instant, to: Instant, current: f64| {
        heard
            .iter()
            .filter(|f| f.1 >= from && f.1 < to)
            .filter_map(|f| fl.decode(&f.3))
            .filter(|s| s.1 == 1 && (s.0 - current).abs() < 0.0015)
            .count()
    };
    let end = Instant::now();
    let stale_answered = semi_active(continued, end, current_a);
    let after_continue = semi_active(continued, stepped_forward, current_b);
    let after_forward = semi_active(stepped_forward, stepped_back, current_b);
    let after_back = semi_active(stepped_back, end, current_b);
    // The first fresh answer after SIGCONT: the backlog of the stop is read
    // first (each frame stale), then recovery_frames valid frames.
    let first_fresh = heard
        .iter()
        .filter(|f| f.1 >= continued)
        .find(|f| {
            fl.decode(&f.3)
                .is_some_and(|s| s.1 == 1 && (s.0 - current_b).abs() < 0.0015)
        })
        .map(|f| f.1.duration_since(continued));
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
                .filter(|f| fl.decode(&f.3).is_some_and(|s| s.1 == 1))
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
        "{} LVDT frames; after SIGCONT across a backward step: {stale_answered} answers to stale A frames, {after_continue} to fresh B frames (the first {first_fresh:?} after SIGCONT); running through a forward step {after_forward} (worst gap {gap_forward:?}, feeder's {feed_forward:?}), through a backward step {after_back} (worst gap {gap_back:?}, feeder's {feed_back:?})",
        sent.len()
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

/// The per-corner config with a per-axle gain file (the paper's K on the
/// front axle, `rear_k` on the rear, both made for 5 ms), written into
/// `dir`, at a 5 ms period (fewer fail-safe frames for an emulated guest
/// than 1 ms; the paper's K is unstable on the front axle's corner at
/// 10 ms) with a 0.5 s LVDT timeout (a guest may take a while to hand the
/// daemon a frame; the timeout keeps it from being stale).
fn per_axle_gain_config(dir: &Path, front_k: [f64; 2], rear_k: [f64; 2]) -> PathBuf {
    let gains = dir.join("axles.toml");
    std::fs::write(
        &gains,
        format!(
            "[front]\nk = [{}, {}]\ntd_s = 0.005\nsource = \"paper\"\n\n[rear]\nk = [{}, {}]\ntd_s = 0.005\nsource = \"synth\"\n",
            front_k[0], front_k[1], rear_k[0], rear_k[1]
        ),
    )
    .unwrap();
    let path = dir.join("per-axle.toml");
    std::fs::write(
        &path,
        shipped_config_text(
            "damper-ecu-per-corner.toml",
            &[
                (
                    &format!("gain = \"{ROOT}/config/gain.toml\""),
                    &format!("gain = \"{}\"", gains.display()),
                ),
                ("period_ms = 1.0", "period_ms = 5.0"),
                ("lvdt_timeout_periods = 3", "lvdt_timeout_periods = 100"),
            ],
        ),
    )
    .unwrap();
    path
}

/// eq. (12)-(13) by hand with `k`, clamped to the shipped limits.
fn eq13_current(k: [f64; 2], deflection: f64, rate: f64) -> f64 {
    let u = k[0] * deflection + k[1] * rate;
    let v: f64 = rate + 6.05 * deflection;
    ((u / (4.67 * v).tanh() - 236.3) / 655.8).clamp(0.0, 1.8)
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn per_axle_gains_on_vcan_give_each_corner_eq13_of_its_own_axles_k() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    let (front_k, rear_k) = ([-2303.97, 955.70], [-1800.0, 700.0]);
    let cfg = per_axle_gain_config(dir.path(), front_k, rear_k);
    let loaded = LoadedConfig::load(&cfg).unwrap();
    assert!(loaded.warnings.is_empty(), "{:?}", loaded.warnings);
    // The command frames (0x120-0x123), read back with the library's
    // candump parser.
    let dump_path = dir.path().join("per-axle-dump.log");
    let dump = KillOnDrop(
        Command::new("candump")
            .args(["-L", "vcan0,120:7FC"])
            .stdout(std::fs::File::create(&dump_path).unwrap())
            .spawn()
            .unwrap(),
    );
    std::thread::sleep(Duration::from_millis(300));
    let log_path = dir.path().join("per-axle-ecu.log");
    let mut daemon = KillOnDrop(
        Command::new(ECU)
            .args(["--config", cfg.to_str().unwrap()])
            .env("RUST_LOG", "info")
            .stderr(std::fs::File::create(&log_path).unwrap())
            .spawn()
            .unwrap(),
    );
    let started = Instant::now();
    while !std::fs::read_to_string(&log_path)
        .unwrap_or_default()
        .contains("damper-ecu running")
    {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "daemon did not start: {}",
            std::fs::read_to_string(&log_path).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(200));
    // One LVDT frame per corner, values on the DBC's grid (10 µm, 0.1 mm/s).
    let inputs = [(-0.01, 0.1), (-0.012, 0.1), (-0.01, 0.1), (-0.012, 0.1)];
    for (corner, (deflection, rate)) in loaded.settings.corners.iter().zip(inputs) {
        let frame = corner.lvdt.encode(deflection, rate, 5);
        let hex: String = frame.payload().iter().map(|b| format!("{b:02X}")).collect();
        cansend(&format!("{:03X}#{hex}", frame.id));
    }
    std::thread::sleep(Duration::from_millis(400));
    unsafe { libc::kill(daemon.0.id() as i32, libc::SIGTERM) };
    let asked = Instant::now();
    let status = loop {
        if let Some(status) = daemon.0.try_wait().unwrap() {
            break status;
        }
        assert!(
            asked.elapsed() < Duration::from_secs(30),
            "no exit on SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let log = std::fs::read_to_string(&log_path).unwrap();
    assert!(status.success(), "exit {status:?}: {log}");
    std::thread::sleep(Duration::from_millis(300));
    drop(dump);
    let (frames, _) = parse_log(&std::fs::read(&dump_path).unwrap());
    // The start-up line says which gain each corner runs.
    for part in [
        "FL K=[-2303.97, 955.7]",
        "[front]",
        "RR K=[-1800, 700]",
        "[rear]",
    ] {
        assert!(log.contains(part), "{part} not in the log: {log}");
    }
    for (corner, (deflection, rate)) in loaded.settings.corners.iter().zip(inputs) {
        let (own, other) = if corner.position < 2 {
            (front_k, rear_k)
        } else {
            (rear_k, front_k)
        };
        let semi: Vec<f64> = frames
            .iter()
            .filter(|f| f.id == corner.command.id)
            .filter_map(|f| corner.command.decode(&f.data))
            .filter(|(_, mode, _)| *mode == damper_ecu::core::contract::Mode::SemiActive as u8)
            .map(|(current, _, _)| current)
            .collect();
        assert_eq!(
            semi.len(),
            1,
            "{}: one semi-active setpoint: {semi:?}; {log}",
            corner.name
        );
        let (want, not) = (
            eq13_current(own, deflection, rate),
            eq13_current(other, deflection, rate),
        );
        // Within the DBC's setpoint resolution (1 mA: half a step).
        assert!(
            (semi[0] - want).abs() <= 0.0005 + 1e-9,
            "{}: {} A on the bus, eq. 13 of its axle's K gives {want} A",
            corner.name,
            semi[0]
        );
        assert!(
            (want - not).abs() > 0.05,
            "{}: the two K must be told apart",
            corner.name
        );
    }
}
