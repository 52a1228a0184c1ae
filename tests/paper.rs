//! The paper's Section 3.2 results, pinned: Table 3 and the 30 km/h bump within
//! 3 % (passive, semi-active) and 8 % (active); semi-active better than passive
//! on both roads; deflection below zmax and |NDTL| below 1.

use damper_ecu::core::control::OutputFeedbackGain;
use damper_ecu::model::vehicle::Vehicle;
use damper_ecu::offline::lab::{compare, paper_bump, paper_class_a, reproduce, suspensions};
use damper_ecu::sim::SimConfig;

#[test]
fn table3_and_30kmh_bump_within_tolerance() {
    let (rows, _) = reproduce(
        &Vehicle::paper(),
        OutputFeedbackGain::PAPER,
        &SimConfig::default(),
    );
    let bump: Vec<_> = rows
        .iter()
        .filter(|r| r.case.starts_with("bump") && r.quantity == "rms_accel")
        .collect();
    assert_eq!(bump.len(), 12);
    for r in bump {
        let tolerance = if r.suspension == "active" { 8.0 } else { 3.0 };
        assert!(
            r.diff_percent().abs() < tolerance,
            "{} {}: paper {} measured {} ({:+.1} %)",
            r.case,
            r.suspension,
            r.paper,
            r.measured,
            r.diff_percent()
        );
    }
}

#[test]
fn semi_active_beats_passive_within_the_safety_limits_on_both_roads() {
    let vehicle = Vehicle::paper();
    let controllers = suspensions(&vehicle, OutputFeedbackGain::PAPER, None);
    for (road, duration) in [
        (paper_bump(30.0), 5.0),
        (paper_class_a(80.0, 1, 10.0), 10.0),
    ] {
        let runs = compare(
            &vehicle,
            &road,
            &controllers,
            &SimConfig {
                duration_s: duration,
                ..SimConfig::default()
            },
        );
        let (passive, semi) = (runs[0].metrics, runs[1].metrics);
        assert!(
            semi.rms_accel < passive.rms_accel,
            "{semi:?} vs {passive:?}"
        );
        assert!(semi.wk_rms_accel < passive.wk_rms_accel);
        assert!(semi.max_deflection < vehicle.quarter_car.max_deflection_m);
        assert!(semi.max_ndtl < 1.0);
        // The semi-active current never leaves the damper's range.
        assert!(runs[1]
            .trace
            .current_a
            .iter()
            .all(|i| (0.0..=1.8).contains(i)));
    }
}

/// `damper-lab` in a directory that has none of the repository's files:
/// the paper's vehicle, damper and gain are built in, and give what the
/// shipped files give when named from the repository.
#[test]
fn damper_lab_runs_from_anywhere_on_its_built_in_defaults() {
    let lab = env!("CARGO_BIN_EXE_damper-lab");
    let elsewhere = tempfile::tempdir().unwrap();
    let root = env!("CARGO_MANIFEST_DIR");
    let run = |dir: &std::path::Path, args: &[&str]| {
        let out = std::process::Command::new(lab)
            .args(args)
            .current_dir(dir)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "damper-lab {args:?} in {}: {}",
            dir.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let files = [
        "--vehicle",
        "config/vehicle.toml",
        "--gain",
        "config/gain.toml",
    ];
    for command in [&["sim", "--json"][..], &["analyze", "--json"][..]] {
        let built_in = run(elsewhere.path(), command);
        let mut named = command.to_vec();
        named.extend_from_slice(&files);
        let shipped = run(std::path::Path::new(root), &named);
        assert_eq!(built_in, shipped, "damper-lab {command:?}");
    }
    // A file named on the command line still wins over the built-in one.
    let gain = elsewhere.path().join("gain.toml");
    std::fs::write(
        &gain,
        "k = [-1500.0, 900.0]\ntd_s = 0.001\nsource = \"test\"\n",
    )
    .unwrap();
    let other = run(
        elsewhere.path(),
        &["sim", "--json", "--gain", gain.to_str().unwrap()],
    );
    assert_ne!(other, run(elsewhere.path(), &["sim", "--json"]));
}
