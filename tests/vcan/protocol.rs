//! What the daemon answers on the bus: the setpoint of eq. (13) for a
//! frame, fail-safe on silence and on SIGTERM, recovery, the frames it
//! drops and counts, the cadence of its fail-safe and status frames, and
//! its logs decoded by `damper-lab decode`.

use crate::support::*;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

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
    let daemon = DaemonUnderTest::start(&cfg);
    std::thread::sleep(Duration::from_millis(200));
    let (deflection, rate) = (-0.01234, 0.5);
    cansend(&lvdt_frame("110", deflection, rate, 3));
    std::thread::sleep(Duration::from_millis(300));
    let stopped = daemon.stop();
    let (status, log) = (stopped.status, &stopped.log);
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

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn corrupt_crc_frames_are_dropped_and_counted() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    let cfg = lockstep_config(dir.path(), "semi_active");
    let daemon = DaemonUnderTest::start(&cfg);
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
    let stopped = daemon.stop();
    let (status, log) = (stopped.status, &stopped.log);
    assert!(status.success());
    let corrupted = run["bus"]["frames_corrupted"].as_u64().unwrap();
    assert!(corrupted > 10, "{run}");
    let counted = stopped.counters().corner("FL", "wrong_crc");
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
    let daemon = DaemonUnderTest::start(&cfg);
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
    let stopped = daemon.stop();
    let (status, log) = (stopped.status, &stopped.log);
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
    let timeouts = stopped.counters().corner("FL", "timeouts");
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
    let figure = std::fs::read(png).unwrap();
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
    let cfg = packed_config(dir.path(), &[("period_ms = 1.0", "period_ms = 10.0")]);
    let dump = candump(dir.path(), "100:7FF,101:7FF,108:7FF");
    let daemon = DaemonUnderTest::start(&cfg);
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
    let stopped = daemon.stop();
    let (status, log) = (stopped.status, &stopped.log);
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
    let figure = std::fs::read(png).unwrap();
    assert!(
        figure.starts_with(b"\x89PNG") && figure.len() > 20_000,
        "a PNG figure, {} bytes",
        figure.len()
    );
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
        let daemon = DaemonUnderTest::with_config(&cfg).realtime().start();
        std::thread::sleep(Duration::from_secs(3));
        let stopped = daemon.stop();
        let (status, log) = (stopped.status, &stopped.log);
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
        let missed = stopped.counters().get("missed_deadlines");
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
