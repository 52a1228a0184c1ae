//! Per-axle synthesis with the comfort-weighted z: each axle's gain is
//! certified on its own corner model; the certificate's γ holds against an
//! H∞ computed without the weighted plant's matrices; the shipped
//! config/gain-axles.toml is what its documented command makes, is made
//! for the corners of config/vehicle.toml and rides the full car no worse
//! than the soft damper on the scorecard's quick roads.
#![cfg(feature = "synth")]

use damper_ecu::files::gain::{GainFile, GainSet};
use damper_ecu::model::analysis::response;
use damper_ecu::model::full_car::{Axle, FullCarParams};
use damper_ecu::model::gain::OutputFeedbackGain;
use damper_ecu::model::state_space::StateSpace;
use damper_ecu::model::vehicle::Vehicle;
use damper_ecu::offline::axles::{axle_gain_file, check_axle_gain, synthesize_axles, AxleDesign};
use damper_ecu::offline::evaluate::{
    evaluate, road_matrix, Candidate, Matrix, Options, DESIGN_SEEDS,
};
use damper_ecu::offline::lmi::{verify_plants, Multipliers, HINF_TOLERANCE};
use damper_ecu::offline::synth::SynthOptions;
use damper_ecu::offline::weighting::{wk_design_sections, Weights};
use nalgebra::Complex;
use std::path::Path;

mod common;
use common::{run_within, ROOT};

fn weights(force: f64) -> Weights {
    Weights {
        comfort: 1.0,
        stroke: 0.0,
        tyre_load: 0.0,
        force,
    }
}

fn shipped_vehicle() -> Vehicle {
    Vehicle::load(&Path::new(ROOT).join("config/vehicle.toml")).unwrap()
}

fn shipped_gains() -> damper_ecu::files::gain::AxleGains {
    match GainSet::load(&Path::new(ROOT).join("config/gain-axles.toml")).unwrap() {
        GainSet::PerAxle(g) => *g,
        GainSet::Shared(_) => panic!("config/gain-axles.toml is not a per-axle file"),
    }
}

/// The H∞ norm of the weighted closed loop of one axle computed from the
/// 4-state quarter-car closed loop (`analysis::response`) and the Wk
/// sections' own transfer functions: the Euler model's transfer function
/// at z = e^{jθ} is the continuous one at s = (z − 1)/Td, for the filter as
/// for the car, and żdef = (z − 1)/Td · zdef in the Euler model. Nothing of
/// the augmented plant's matrices is used.
fn independent_hinf(corner: &Vehicle, w: &Weights, k: OutputFeedbackGain, td: f64) -> f64 {
    let sys = StateSpace::continuous(corner).euler(td);
    let cl = sys.closed_loop(&k);
    let load = corner.static_tyre_load_n();
    let zmax = corner.quarter_car.max_deflection_m;
    let sections = wk_design_sections();
    let gain_at = |theta: f64| {
        let z = Complex::from_polar(1.0, theta);
        let s = (z - 1.0) / td;
        let wk = sections
            .iter()
            .fold(Complex::new(1.0, 0.0), |acc, sec| acc * sec.at(s));
        let [acc, defl_over_zmax, ndtl] = response(&cl, theta).expect("stable loop");
        let zdef = defl_over_zmax * zmax;
        let u = zdef * k.deflection_n_per_m + zdef * s * k.deflection_rate_ns_per_m;
        ((acc * wk * w.comfort).norm_sqr()
            + (defl_over_zmax * w.stroke).norm_sqr()
            + (ndtl * w.tyre_load).norm_sqr()
            + (u * (w.force / load)).norm_sqr())
        .sqrt()
    };
    // Dense logarithmic sweep, then a fine local one around the best point.
    let n = 20_000;
    let (lo, hi) = (1e-6f64.ln(), std::f64::consts::PI.ln());
    let mut best = (0.0, 0.0);
    for i in 0..n {
        let theta = (lo + (hi - lo) * i as f64 / (n - 1) as f64).exp();
        let g = gain_at(theta);
        if g > best.1 {
            best = (theta, g);
        }
    }
    let step = (hi - lo) / (n - 1) as f64;
    for i in -1000..=1000 {
        let theta = (best.0.ln() + step * i as f64 / 1000.0).exp();
        best.1 = best.1.max(gain_at(theta));
    }
    best.1
}

#[test]
fn each_axle_gain_is_certified_on_its_own_corner_model() {
    let vehicle = Vehicle::paper();
    let design = AxleDesign {
        front: weights(50.0),
        rear: weights(70.0),
        options: SynthOptions::default(),
    };
    let s = synthesize_axles(&vehicle, &design).unwrap();
    let file = axle_gain_file(&vehicle, &design, &s);
    for axle in Axle::BOTH {
        let syn = s.for_axle(axle);
        assert!(syn.verification.passed(), "{:?}", syn.verification.failures);
        // The LMI re-checked from the solution on the axle's own plant.
        let plant =
            damper_ecu::offline::axles::axle_plant(&vehicle, axle, &design.weights(axle), 1e-3);
        assert!(verify_plants(&[plant], 1e-3, &syn.variables, design.options.eps).passed());
        // The file's gain, certificate and design re-check on the corner.
        let gain = file.for_axle(axle);
        let check = check_axle_gain(&vehicle, axle, gain);
        assert!(check.passed(), "{:?}", check.failures);
        let d = gain.design.as_ref().unwrap();
        assert_eq!(d.axle, Some(axle));
        assert_eq!(d.weights, Some(design.weights(axle)));
        assert_eq!(d.vehicle, vehicle.axle_corner(axle));
        assert_eq!(
            d.vehicle_fingerprint,
            vehicle.axle_corner(axle).fingerprint()
        );
        // A γ below the loop's H∞ norm is caught.
        let mut forged = gain.clone();
        forged.certificate.as_mut().unwrap().gamma = check.hinf_norm * 0.99;
        let c = check_axle_gain(&vehicle, axle, &forged);
        assert!(
            c.failures.iter().any(|f| f.contains("H∞")),
            "{:?}",
            c.failures
        );
    }
    // The two corners differ, so the gains differ and each is checked on
    // its own model: the front gain filed under the rear is refused.
    assert_ne!(file.front.k, file.rear.k);
    let c = check_axle_gain(&vehicle, Axle::Rear, &file.front);
    assert!(!c.passed());
    assert!(
        c.failures
            .iter()
            .any(|f| f.contains("designed for vehicle")),
        "{:?}",
        c.failures
    );
}

#[test]
fn the_wk_weighted_certificate_holds_against_an_independent_hinf() {
    let vehicle = Vehicle::paper();
    for w in [
        weights(0.0),
        weights(50.0),
        Weights {
            comfort: 1.0,
            stroke: 0.1,
            tyre_load: 0.1,
            force: 20.0,
        },
    ] {
        let design = AxleDesign {
            front: w,
            rear: w,
            options: SynthOptions::default(),
        };
        let s = synthesize_axles(&vehicle, &design).unwrap();
        for axle in Axle::BOTH {
            let v = &s.for_axle(axle).verification;
            let corner = vehicle.axle_corner(axle);
            let h = independent_hinf(&corner, &w, s.gain(axle), 1e-3);
            assert!(
                h <= v.gamma * (1.0 + HINF_TOLERANCE),
                "{axle:?} {w:?}: H∞ {h} > γ {}",
                v.gamma
            );
            // And the two H∞ computations agree.
            assert!(
                (h / v.hinf_norm - 1.0).abs() < 1e-3,
                "{axle:?} {w:?}: {h} vs {}",
                v.hinf_norm
            );
        }
    }
}

/// The command in the shipped file's header, without `damper-lab`.
fn documented_command(text: &str) -> Vec<String> {
    let line = text
        .lines()
        .find_map(|l| l.strip_prefix("#   damper-lab "))
        .expect("the header names the command");
    line.split_whitespace().map(String::from).collect()
}

#[test]
fn the_shipped_per_axle_gain_is_what_its_command_makes_for_the_shipped_vehicle() {
    let text = std::fs::read_to_string(Path::new(ROOT).join("config/gain-axles.toml")).unwrap();
    let command = documented_command(&text);
    assert_eq!(&command[..2], ["synth", "--per-axle"], "{command:?}");
    assert!(
        command.iter().any(|a| a == "config/vehicle.toml"),
        "{command:?}"
    );
    let vehicle = shipped_vehicle();
    let gains = shipped_gains();
    let mut design = AxleDesign {
        front: weights(1.0),
        rear: weights(1.0),
        options: SynthOptions::default(),
    };
    for axle in Axle::BOTH {
        let gain: &GainFile = gains.for_axle(axle);
        let check = check_axle_gain(&vehicle, axle, gain);
        assert!(check.passed(), "{:?}", check.failures);
        let d = gain.design.as_ref().unwrap();
        assert_eq!(
            d.vehicle_fingerprint,
            vehicle.axle_corner(axle).fingerprint()
        );
        let w = d.weights.unwrap();
        match axle {
            Axle::Front => design.front = w,
            Axle::Rear => design.rear = w,
        }
        design.options = SynthOptions {
            td_s: gain.td_s,
            eps: Multipliers {
                eps1: d.eps1,
                eps2: d.eps2,
            },
        };
    }
    // The recorded design made again gives the shipped gains.
    let again = synthesize_axles(&vehicle, &design).unwrap();
    for axle in Axle::BOTH {
        let k = again.gain(axle).as_array();
        let shipped = gains.for_axle(axle).k;
        for i in 0..2 {
            assert!(
                (k[i] - shipped[i]).abs() <= 1e-4 * shipped[i].abs().max(1.0),
                "{axle:?}: made {k:?}, shipped {shipped:?}"
            );
        }
    }
}

#[test]
fn the_shipped_per_axle_gain_rides_no_worse_than_the_soft_damper_on_the_quick_roads() {
    let vehicle = shipped_vehicle();
    let params = FullCarParams::from_vehicle(&vehicle);
    let roads = road_matrix(&params, Matrix::Quick, &DESIGN_SEEDS).unwrap();
    let gains = GainSet::PerAxle(Box::new(shipped_gains()));
    let card = evaluate(
        &params,
        &vehicle.damper,
        &roads,
        &[Candidate::gain_set("axles", &gains, &vehicle.damper)],
        &Options {
            threads: 2,
            ..Options::default()
        },
    )
    .unwrap();
    let c = card.candidate("axles").unwrap();
    assert!(c.never_worse.holds, "{:?}", c.never_worse);
    assert!(c.beyond_front.holds, "{:?}", c.beyond_front);
}

/// `synth --search-weights` chooses the weights itself, from its own grid:
/// weights given beside it would be silently dropped, so the combination
/// is refused before any work (exit 2, both flags named, nothing written),
/// also with --json (the refusal as the one JSON document on stdout). A
/// search that started would take minutes: `run_within` fails it at 10 s.
#[test]
fn synth_refuses_given_weights_beside_the_weight_search() {
    let dir = tempfile::tempdir().unwrap();
    let out_file = dir.path().join("axles.toml");
    let out_path = out_file.to_str().unwrap();
    for (flag, json) in [
        ("--weights", false),
        ("--rear-weights", false),
        ("--weights", true),
    ] {
        let mut args = vec![
            "synth",
            "--per-axle",
            "--vehicle",
            "config/vehicle.toml",
            "--search-weights",
            flag,
            "1,0,0,56",
            "--out",
            out_path,
        ];
        if json {
            args.push("--json");
        }
        let out = run_within(env!("CARGO_BIN_EXE_damper-lab"), &args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{flag}: {stderr}");
        assert!(
            stderr.contains("--search-weights") && stderr.contains(flag),
            "{flag}: the refusal names both flags: {stderr}"
        );
        if json {
            let doc = common::json(&out);
            assert_eq!(doc["exit"], 2, "{doc}");
            let error = doc["error"].as_str().unwrap();
            assert!(
                error.contains("--search-weights") && error.contains(flag),
                "{doc}"
            );
        } else {
            assert!(
                out.stdout.is_empty(),
                "{}",
                String::from_utf8_lossy(&out.stdout)
            );
        }
        assert!(!out_file.exists(), "{flag}: nothing is written");
    }
}

#[test]
fn synth_checks_both_axles_gains_at_once_on_the_linear_full_car() {
    // The shipped design made again: stable on the full car with both
    // axles' gains running, and the Wk heave peak below the passive car's.
    let out = run_within(
        env!("CARGO_BIN_EXE_damper-lab"),
        [
            "synth",
            "--per-axle",
            "--vehicle",
            "config/vehicle.toml",
            "--weights",
            "1,0,0,56.2341325190349",
            "--json",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let doc = common::json(&out);
    let car = &doc["full_car"];
    let number = |key: &str| car[key].as_f64().unwrap_or_else(|| panic!("{key}: {doc}"));
    assert!(number("spectral_radius") < 1.0, "{doc}");
    assert!(number("hinf_norm").is_finite(), "{doc}");
    assert!(
        number("wk_heave_hinf_norm") < number("passive_wk_heave_hinf_norm"),
        "{doc}"
    );
    // The wheel hop is where both peaks are (8–10 Hz on Jazar's car).
    for key in [
        "wk_heave_hinf_frequency_hz",
        "passive_wk_heave_hinf_frequency_hz",
    ] {
        assert!((7.0..11.0).contains(&number(key)), "{key}: {doc}");
    }
}
