//! Per-corner gains on the bus: each axle's corners answer with eq. 13 of
//! their own axle's K.

use crate::support::*;
use damper_ecu::files::config::LoadedConfig;
use damper_ecu::offline::candump::parse_log;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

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
        shipped_config(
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
    let mut dump = Command::new("candump")
        .args(["-L", "vcan0,120:7FC"])
        .stdout(std::fs::File::create(&dump_path).unwrap())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let daemon = DaemonUnderTest::start(&cfg);
    std::thread::sleep(Duration::from_millis(200));
    // One LVDT frame per corner, values on the DBC's grid (10 µm, 0.1 mm/s).
    let inputs = [(-0.01, 0.1), (-0.012, 0.1), (-0.01, 0.1), (-0.012, 0.1)];
    for (corner, (deflection, rate)) in loaded.settings.corners.iter().zip(inputs) {
        let frame = corner.lvdt.encode(deflection, rate, 5);
        let hex: String = frame.payload().iter().map(|b| format!("{b:02X}")).collect();
        cansend(&format!("{:03X}#{hex}", frame.id()));
    }
    std::thread::sleep(Duration::from_millis(400));
    let stopped = daemon.stop();
    stopped.assert_success();
    let log = stopped.log;
    std::thread::sleep(Duration::from_millis(300));
    let _ = dump.kill();
    let _ = dump.wait();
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
            .filter_map(|f| corner.command.decode(&f.data).ok())
            .filter(|s| s.mode == damper_ecu::core::contract::Mode::SemiActive)
            .map(|s| s.current_a)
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
