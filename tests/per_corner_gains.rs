//! Gains per axle and per corner, as a user runs them: `damper-ecu
//! --check-config` says which gain each corner runs, and `damper-lab sim
//! --full-car --layout` runs the daemon's core with the configuration's
//! gains behind the full car.

mod common;

use common::{json, run, run_ok, shipped_config, ROOT};
use std::path::{Path, PathBuf};

const LAB: &str = env!("CARGO_BIN_EXE_damper-lab");
const ECU: &str = env!("CARGO_BIN_EXE_damper-ecu");

const FRONT_K: [f64; 2] = [-2303.97, 955.7];
const REAR_K: [f64; 2] = [-1800.0, 700.0];

/// The per-corner config in `dir`, its `gain` the per-axle file (paper's K
/// front, another rear) when `per_axle`, else the shipped paper gain.
fn config(dir: &Path, per_axle: bool) -> PathBuf {
    let mut edits = Vec::new();
    let gain_line;
    if per_axle {
        let gains = dir.join("axles.toml");
        std::fs::write(
            &gains,
            format!(
                "[front]\nk = [{}, {}]\ntd_s = 0.001\nsource = \"paper\"\n\n[rear]\nk = [{}, {}]\ntd_s = 0.001\nsource = \"synth\"\n",
                FRONT_K[0], FRONT_K[1], REAR_K[0], REAR_K[1]
            ),
        )
        .unwrap();
        gain_line = format!("gain = \"{}\"", gains.display());
        edits.push((
            format!("gain = \"{ROOT}/config/gain.toml\""),
            gain_line.clone(),
        ));
    }
    let edits: Vec<(&str, &str)> = edits
        .iter()
        .map(|(a, b)| (a.as_str(), b.as_str()))
        .collect();
    let path = dir.join("ecu.toml");
    std::fs::write(&path, shipped_config("damper-ecu-per-corner.toml", &edits)).unwrap();
    path
}

const ROADS: [&[&str]; 2] = [
    &["--duration", "1.5"],
    &[
        "--scenario",
        "iso8608",
        "--duration",
        "1.5",
        "--side",
        "left",
    ],
];

#[test]
fn sim_full_car_layout_with_the_shared_paper_gain_is_the_offline_full_car_over_can() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), false);
    for road in ROADS {
        let mut layout = vec!["sim", "--full-car", "--json", "--layout"];
        layout.push(cfg.to_str().unwrap());
        layout.extend_from_slice(road);
        let mut offline = vec![
            "sim",
            "--full-car",
            "--json",
            "--vehicle",
            "config/vehicle.toml",
            "--delay-steps",
            "1",
            "--can-quantisation",
        ];
        offline.extend_from_slice(road);
        let (a, b) = (json(&run_ok(LAB, &layout)), json(&run_ok(LAB, &offline)));
        for name in ["passive", "semi_active"] {
            assert!(a["results"][name].is_object(), "{road:?} {name}: {a}");
            // The same figures to the printed digit: the daemon's core on
            // the DBC's frames is the offline loop with one period of delay
            // and the DBC's resolution.
            assert_eq!(a["results"][name], b["results"][name], "{road:?} {name}");
        }
        assert_ne!(a["results"]["passive"], a["results"]["semi_active"]);
        for (i, g) in a["gains"].as_array().unwrap().iter().enumerate() {
            assert_eq!(g["corner"], ["FL", "FR", "RL", "RR"][i]);
            assert_eq!(g["k"], serde_json::json!(FRONT_K));
            assert_eq!(g["table"], serde_json::Value::Null);
        }
    }
}

#[test]
fn sim_full_car_layout_runs_each_axle_on_its_own_gain() {
    let dir = tempfile::tempdir().unwrap();
    let shared = config(dir.path(), false);
    let shared_run = json(&run_ok(
        LAB,
        [
            "sim",
            "--full-car",
            "--json",
            "--duration",
            "1.5",
            "--layout",
        ]
        .iter()
        .map(Path::new)
        .chain([shared.as_path()]),
    ));
    let per_axle = config(dir.path(), true);
    let out = run_ok(
        LAB,
        [
            "sim",
            "--full-car",
            "--json",
            "--duration",
            "1.5",
            "--layout",
        ]
        .iter()
        .map(Path::new)
        .chain([per_axle.as_path()]),
    );
    let a = json(&out);
    let ks: Vec<&serde_json::Value> = a["gains"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| &g["k"])
        .collect();
    let (f, r) = (serde_json::json!(FRONT_K), serde_json::json!(REAR_K));
    assert_eq!(ks, [&f, &f, &r, &r]);
    let tables: Vec<&str> = a["gains"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| g["table"].as_str().unwrap())
        .collect();
    assert_eq!(tables, ["front", "front", "rear", "rear"]);
    // Passive is passive whatever the gains; the semi-active car is another.
    assert_eq!(a["results"]["passive"], shared_run["results"]["passive"]);
    assert_ne!(
        a["results"]["semi_active"]["per_corner"],
        shared_run["results"]["semi_active"]["per_corner"]
    );
    // Options of the offline comparison are refused as bad input.
    let refused = run(
        LAB,
        ["sim", "--full-car", "--can-quantisation", "--layout"]
            .iter()
            .map(Path::new)
            .chain([per_axle.as_path()]),
    );
    assert_eq!(refused.status.code(), Some(2));
}

#[test]
fn check_config_says_which_gain_each_corner_runs() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), true);
    let out = run_ok(
        ECU,
        [Path::new("--check-config"), Path::new("--config"), &cfg],
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains(": ok (4 corner(s) on vcan0, K per corner"),
        "{text}"
    );
    for (corner, k, table) in [
        ("FL", "[-2303.97, 955.7]", "[front]"),
        ("FR", "[-2303.97, 955.7]", "[front]"),
        ("RL", "[-1800, 700]", "[rear]"),
        ("RR", "[-1800, 700]", "[rear]"),
    ] {
        let line = text
            .lines()
            .find(|l| l.trim_start().starts_with(&format!("{corner}: K = {k}")))
            .unwrap_or_else(|| panic!("no line for {corner}: {text}"));
        assert!(
            line.contains("axles.toml") && line.contains(table),
            "{line}"
        );
        assert!(line.contains("axle's corner of the full car"), "{line}");
    }
    let out = run_ok(
        ECU,
        [
            Path::new("--check-config"),
            Path::new("--json"),
            Path::new("--config"),
            &cfg,
        ],
    );
    let doc = json(&out);
    assert_eq!(doc["valid"], true);
    let gains = doc["gains"].as_array().unwrap();
    assert_eq!(gains.len(), 4);
    assert_eq!(gains[2]["k"], serde_json::json!(REAR_K));
    assert_eq!(gains[2]["checked_on"], "rear axle corner");
    assert!(gains[2]["spectral_radius"].as_f64().unwrap() < 1.0);
    // The shipped config: one K, said as always.
    let out = run_ok(
        ECU,
        [
            "--check-config",
            "--config",
            "config/damper-ecu-per-corner.toml",
        ],
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("K = [-2303.97, 955.7], current"), "{text}");
}
