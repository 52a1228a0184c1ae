//! Every numeric option of the offline tools and the plant emulator out of
//! range, NaN or infinite: refused as an invalid argument (exit 2) with the
//! option named, before any work (and so before any socket is opened: no
//! test here needs a CAN interface), and never a hang. Also `/dev/zero`
//! where a tool reads a log or rig data: refused at once, not read into
//! memory.

mod common;

use common::run_within;

const LAB: &str = env!("CARGO_BIN_EXE_damper-lab");
const PLANT: &str = env!("CARGO_BIN_EXE_damper-plant");

/// `bin args...` must exit 2 and name `option` on stderr.
fn refused(bin: &str, args: &[&str], option: &str) {
    let out = run_within(bin, args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{args:?}: exit {:?}, not 2: {stderr}",
        out.status
    );
    assert!(
        stderr.contains(option),
        "{args:?}: {option} not named: {stderr}"
    );
}

#[test]
fn damper_lab_sim_refuses_every_out_of_range_option() {
    let cases: &[(&[&str], &str)] = &[
        (&["--duration", "1e9"], "duration"),
        (&["--duration", "1e20"], "duration"),
        (&["--duration", "nan"], "duration"),
        (&["--duration=-1"], "duration"),
        (&["--td", "1e-12"], "--td"),
        (&["--speed-kmh", "1e9"], "speed"),
        (&["--speed-kmh", "inf"], "speed"),
        (&["--delay-steps", "18446744073709551615"], "--delay-steps"),
        (&["--substeps", "4000000000"], "--substeps"),
        (&["--current-lag-ms", "nan"], "--current-lag-ms"),
        (&["--skyhook", "nan"], "--skyhook"),
    ];
    for (extra, option) in cases {
        let mut args = vec!["sim"];
        args.extend_from_slice(extra);
        refused(LAB, &args, option);
    }
    eprintln!("{} damper-lab sim options refused", cases.len());
}

#[test]
fn damper_plant_refuses_every_out_of_range_option_before_opening_the_bus() {
    let cases: &[(&[&str], &str)] = &[
        (&["--drop-rate", "2"], "--drop-rate"),
        (&["--drop-rate", "nan"], "--drop-rate"),
        (&["--corrupt-crc-rate", "5"], "--corrupt-crc-rate"),
        (&["--noise-m", "nan"], "--noise-m"),
        (&["--noise-m", "inf"], "--noise-m"),
        (&["--quantise-m", "0"], "--quantise-m"),
        (&["--speed-kmh", "1e9"], "speed"),
        (&["--current-lag-ms=-1"], "--current-lag-ms"),
        (&["--reply-timeout-ms", "inf"], "--reply-timeout-ms"),
        (&["--substeps", "0"], "--substeps"),
    ];
    for (extra, option) in cases {
        // The shipped config names vcan0, which this host does not have: a
        // refusal after opening it would be exit 1, not 2.
        let mut args = vec!["--config", "config/damper-ecu-per-corner.toml"];
        args.extend_from_slice(extra);
        refused(PLANT, &args, option);
    }
    eprintln!("{} damper-plant options refused", cases.len());
}

#[test]
fn the_other_damper_lab_subcommands_refuse_out_of_range_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("rig.csv");
    let csv = csv.to_str().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["analyze", "--td", "nan"], "--td"),
        (&["analyze", "--td", "0"], "--td"),
        (&["analyze", "--td", "1e300"], "--td"),
        (&["synth", "--td", "inf"], "--td"),
        (&["synth", "--td=-1"], "--td"),
        (&["synth", "--eps1", "nan"], "--eps1"),
        (&["synth", "--eps2", "1e300"], "--eps2"),
        (&["rig", "--out", csv, "--noise", "nan"], "--noise"),
        (&["rig", "--out", csv, "--noise", "1e300"], "--noise"),
        (
            &["rig", "--out", csv, "--displacement-noise", "inf"],
            "--displacement-noise",
        ),
        (&["budget", "--bitrate", "nan"], "--bitrate"),
        (&["budget", "--bitrate", "1e300"], "--bitrate"),
        (&["budget", "--data-bitrate", "inf"], "--data-bitrate"),
        (&["budget", "--max-load", "2"], "--max-load"),
        (
            &["budget", "--status-period-ms", "nan"],
            "--status-period-ms",
        ),
        (&["budget", "--periods-ms", "1,nan"], "--periods-ms"),
        (
            &["fit", "--data", "/dev/null", "--plot-amplitude-mm", "nan"],
            "--plot-amplitude-mm",
        ),
        (
            &["fit", "--data", "/dev/null", "--plot-frequency-hz=-1"],
            "--plot-frequency-hz",
        ),
    ];
    for (args, option) in cases {
        refused(LAB, args, option);
    }
    // None of the refused rig runs wrote its output.
    assert!(!dir.path().join("rig.csv").exists());
    eprintln!(
        "{} damper-lab analyze/synth/rig/budget/fit options refused",
        cases.len()
    );
}

/// `/dev/zero` as the log or the rig data: a line longer than any real one
/// is found after 64 KiB, exit 2 at once (not after gigabytes in memory).
#[test]
fn endless_logs_and_rig_data_are_refused_at_once() {
    for args in [
        &["decode", "/dev/zero"][..],
        &["fit", "--data", "/dev/zero"],
        &["decode", "--dbc", "/dev/zero", "/dev/null"],
        &["analyze", "--gain", "/dev/zero"],
        &["analyze", "--vehicle", "/dev/zero"],
    ] {
        let started = std::time::Instant::now();
        refused(LAB, args, "/dev/zero");
        assert!(
            started.elapsed() < std::time::Duration::from_secs(5),
            "{args:?}: {:?}",
            started.elapsed()
        );
    }
}

/// `sim` holds a whole run in memory: a run longer than 600 000 control
/// periods (600 s at 1 ms) is refused before any work, whether the duration
/// is given, set by a short period, or the span of a road CSV; a shorter
/// run of the same road runs.
#[test]
fn sim_runs_are_bounded_in_control_periods() {
    let dir = tempfile::tempdir().unwrap();
    let road = dir.path().join("road.csv");
    let rows: String = (0..=10)
        .map(|i| format!("{},0.0\n", i as f64 * 1e8))
        .collect();
    std::fs::write(&road, format!("t,zr\n{rows}")).unwrap();
    let road = road.to_str().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["sim", "--duration", "3600"], "--duration 3600"),
        (&["sim", "--duration", "601"], "--duration 601"),
        (
            &["sim", "--td", "0.0001", "--duration", "61"],
            "--duration 61",
        ),
        (
            &["sim", "--full-car", "--duration", "3600"],
            "--duration 3600",
        ),
        (
            &[
                "sim",
                "--layout",
                "config/damper-ecu.toml",
                "--duration",
                "3600",
            ],
            "--duration 3600",
        ),
        (
            &["sim", "--scenario", "csv", "--road-csv", road],
            "spans 1000000000 s",
        ),
        (
            &[
                "sim",
                "--layout",
                "config/damper-ecu.toml",
                "--scenario",
                "csv",
                "--road-csv",
                road,
            ],
            "spans 1000000000 s",
        ),
    ];
    for (args, named) in cases {
        let started = std::time::Instant::now();
        refused(LAB, args, named);
        let out = run_within(LAB, *args);
        assert!(
            String::from_utf8_lossy(&out.stderr).contains("at most 600000 control periods"),
            "{args:?}"
        );
        assert!(
            started.elapsed() < std::time::Duration::from_secs(5),
            "{args:?}"
        );
    }
    // The same road runs for a duration within the bound (its first 0.2 s).
    let out = run_within(
        LAB,
        [
            "sim",
            "--scenario",
            "csv",
            "--road-csv",
            road,
            "--duration",
            "0.2",
            "--json",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `budget --periods-ms` weighs each period once and at most 100 of them
/// (each is a synthesis and a simulation: 2 000 took 80 s).
#[test]
fn budget_weighs_each_period_once_and_at_most_100() {
    let many: Vec<String> = (0..2000)
        .map(|i| format!("{}", 0.5 + i as f64 * 0.001))
        .collect();
    let started = std::time::Instant::now();
    refused(
        LAB,
        &["budget", "--periods-ms", &many.join(",")],
        "--periods-ms",
    );
    assert!(started.elapsed() < std::time::Duration::from_secs(5));
    let out = run_within(LAB, ["budget", "--periods-ms", &many[..101].join(",")]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("101 different periods, at most 100"));
    let twice = vec!["2.5"; 1000].join(",") + ",1,2.5";
    let out = run_within(LAB, ["budget", "--json", "--periods-ms", &twice]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let periods: Vec<f64> = json["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["period_ms"].as_f64().unwrap())
        .collect();
    assert_eq!(periods, [2.5, 1.0]);
}
