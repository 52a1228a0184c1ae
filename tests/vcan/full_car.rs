//! The closed loop over CAN (daemon and `damper-plant --lockstep`)
//! against the same loop offline: the quarter car and the full car.

use crate::support::*;
use damper_ecu::files::config::LoadedConfig;
use damper_ecu::offline::lab::paper_bump;
use damper_ecu::sim::{simulate, Quantisation, SimConfig};
use std::process::Command;

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn closed_loop_over_can_matches_offline_simulation_and_beats_passive() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    let cfg = lockstep_config(dir.path(), "semi_active");
    let daemon = DaemonUnderTest::start(&cfg);
    let semi = run_plant(&cfg, &["--duration", "5"]);
    let stopped = daemon.stop();
    let (status, log) = (stopped.status, &stopped.log);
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
    let daemon = DaemonUnderTest::start(&cfg);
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
    let daemon = DaemonUnderTest::start(&cfg);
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
    let stopped = daemon.stop();
    let (status, log) = (stopped.status, &stopped.log);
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
