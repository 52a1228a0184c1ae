//! `damper-lab evaluate`: the fixed-current rows are what the daemon's core
//! does with `controller = "passive"`, the paper's K rows are the figures of
//! docs/full-car.md, and the verdicts and the JSON document hold what a
//! script reads from them.

use damper_ecu::core::control::Controller;
use damper_ecu::files::config::LoadedConfig;
use damper_ecu::model::full_car::FullCarParams;
use damper_ecu::offline::evaluate::{
    evaluate, road_matrix, Candidate, Matrix, Options, Score, DESIGN_SEEDS,
};
use damper_ecu::sim::bus_link::{full_car_on_bus, run_with_ecu_core, ModelledBus};
use damper_ecu::sim::full_car::{FullCarSummary, RoadTracks};
use std::path::Path;
use std::process::Command;

fn shipped_config() -> LoadedConfig {
    LoadedConfig::load(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/damper-ecu-per-corner.toml"
    )))
    .unwrap()
}

/// The full car behind the daemon's core in-process (the emulator's frames
/// to `core::ecu::Ecu` and back over the ideal bus, lockstep), with the
/// config's controller replaced by `controller`: the emulated car's figures.
fn over_the_ecu_core(
    config: &LoadedConfig,
    controller: Controller,
    tracks: &RoadTracks,
    duration_s: f64,
) -> Score {
    let mut settings = config.settings.clone();
    settings.set_controller(controller);
    let td = settings.period;
    let mut link = full_car_on_bus(
        &config.vehicle,
        &settings,
        tracks.clone(),
        4,
        None,
        ModelledBus::new(None),
    )
    .unwrap();
    let steps = (duration_s / td.as_secs_f64()).round() as u64;
    run_with_ecu_core(&mut link, settings, steps);
    assert_eq!(link.plant.figures.late, 0);
    assert_eq!(link.plant.figures.missing, 0);
    link.plant.full_car().unwrap().metrics().into()
}

/// The figures as the scorecard prints them (4 decimals; coil power 2).
fn printed(s: &Score) -> [String; 7] {
    [
        format!("{:.4}", s.rms_heave_accel),
        format!("{:.4}", s.wk_rms_heave_accel),
        format!("{:.4}", s.rms_pitch_accel),
        format!("{:.4}", s.rms_roll_accel),
        format!("{:.4}", s.max_stroke_m),
        format!("{:.4}", s.max_ndtl),
        format!("{:.2}", s.coil_power_w),
    ]
}

#[test]
fn fixed_current_rows_are_the_daemon_core_with_a_passive_controller() {
    let config = shipped_config();
    let params = FullCarParams::from_vehicle(&config.vehicle);
    let roads = road_matrix(&params, Matrix::Quick, &DESIGN_SEEDS).unwrap();
    let road = roads
        .iter()
        .find(|r| r.name == "bump left 30 km/h")
        .unwrap();
    let currents = [0.0, 0.7];
    let card = evaluate(
        &params,
        &config.vehicle.damper,
        std::slice::from_ref(road),
        &[],
        &Options {
            fixed_currents_a: currents.to_vec(),
            ..Options::default()
        },
    )
    .unwrap();
    let real = &road.realisations[0];
    for current_a in currents {
        let over_can = over_the_ecu_core(
            &config,
            Controller::Passive { current_a },
            &real.tracks,
            real.duration_s,
        );
        let row = card.fixed_at(current_a).unwrap().roads[0].score;
        assert_eq!(
            printed(&row),
            printed(&over_can),
            "{current_a} A: scorecard {row:?}, daemon core {over_can:?}"
        );
        // Not a flat run: the bump moves the car, and the current is on.
        assert!(row.max_stroke_m > 0.01);
        assert_eq!(row.coil_power_w > 0.0, current_a > 0.0);
    }
    // 0 A: the daemon's start-up current is the setting, so the two are one
    // run to the bit.
    let zero = over_the_ecu_core(
        &config,
        Controller::Passive { current_a: 0.0 },
        &real.tracks,
        real.duration_s,
    );
    assert_eq!(card.fixed_at(0.0).unwrap().roads[0].score, zero);
}

#[test]
fn paper_k_rows_are_the_figures_of_docs_full_car() {
    let params = FullCarParams::jazar();
    let damper = damper_ecu::model::vehicle::Vehicle::paper().damper;
    let roads = road_matrix(&params, Matrix::Quick, &DESIGN_SEEDS).unwrap();
    let card = evaluate(
        &params,
        &damper,
        &roads,
        &[Candidate::paper_k(&damper)],
        &Options {
            fixed_currents_a: vec![0.0],
            ..Options::default()
        },
    )
    .unwrap();
    // docs/full-car.md, "Offline": rms heave, Wk heave, rms pitch, rms roll,
    // max zdef, max NDTL, coil W (NDTL printed there to 3 decimals).
    let table: [(&str, [f64; 7], [f64; 7]); 3] = [
        (
            "bump left 30 km/h",
            [0.2238, 0.1244, 0.4216, 0.2680, 0.0293, 0.218, 0.0],
            [0.2339, 0.1373, 0.3764, 0.2500, 0.0291, 0.218, 5.88],
        ),
        (
            "pothole left 30 km/h",
            [0.5757, 0.5590, 0.6705, 0.4154, 0.0960, 3.660, 0.0],
            [0.6570, 0.6666, 0.7425, 0.4687, 0.0662, 3.398, 6.84],
        ),
        (
            "ISO B 60 km/h",
            [0.4691, 0.4058, 0.5160, 0.2893, 0.0205, 0.616, 0.0],
            [0.4612, 0.4173, 0.5215, 0.2927, 0.0186, 0.589, 2.03],
        ),
    ];
    let fields = |s: &Score| {
        [
            s.rms_heave_accel,
            s.wk_rms_heave_accel,
            s.rms_pitch_accel,
            s.rms_roll_accel,
            s.max_stroke_m,
            s.max_ndtl,
            s.coil_power_w,
        ]
    };
    let digits = [4, 4, 4, 4, 4, 3, 2];
    let k = card.candidate("paper K").unwrap();
    for (r, (name, passive, semi)) in table.iter().enumerate() {
        assert_eq!(card.roads[r].name, *name);
        for (row, doc) in [
            (&card.fixed_at(0.0).unwrap().roads[r].score, passive),
            (&k.roads[r].score, semi),
        ] {
            for ((got, want), d) in fields(row).iter().zip(doc.iter()).zip(digits) {
                assert_eq!(
                    format!("{got:.d$}"),
                    format!("{want:.d$}"),
                    "{name}: {row:?}"
                );
            }
        }
    }
    // Ratios are the figures over 0 A's: pitch on the one-sided bump
    // 0.3764/0.4216, as the doc's "−10.7 %".
    let ratio = k.roads[0].ratios.rms_pitch_accel;
    assert_eq!(format!("{:.3}", ratio), "0.893");
    // The doc's pothole: the stroke falls by a third, the accelerations rise:
    // not never-worse, and the worst comfort ratio is the pothole's Wk heave.
    assert!(!k.never_worse.holds);
    assert_eq!(k.never_worse.worst_road, "pothole left 30 km/h");
    assert_eq!(k.never_worse.worst_metric, "wk_rms_heave_accel");
    assert_eq!(format!("{:.3}", k.never_worse.worst_ratio), "1.192");
}

#[test]
fn per_axle_gains_run_on_their_axles() {
    let dir = tempfile::tempdir().unwrap();
    let paper = "k = [-2303.97, 955.70]\ntd_s = 0.001\nsource = \"paper\"\n";
    let zero = "k = [0.0, 0.0]\ntd_s = 0.001\nsource = \"paper\"\n";
    let both = dir.path().join("both.toml");
    std::fs::write(&both, format!("[front]\n{paper}\n[rear]\n{paper}")).unwrap();
    let front_only = dir.path().join("front.toml");
    std::fs::write(&front_only, format!("[front]\n{paper}\n[rear]\n{zero}")).unwrap();
    let params = FullCarParams::jazar();
    let damper = damper_ecu::model::vehicle::Vehicle::paper().damper;
    let load = |p: &Path| damper_ecu::files::gain::GainSet::load(p).unwrap();
    let roads = road_matrix(&params, Matrix::Quick, &DESIGN_SEEDS).unwrap();
    let card = evaluate(
        &params,
        &damper,
        &roads[..1],
        &[
            Candidate::paper_k(&damper),
            Candidate::gain_set("both", &load(&both), &damper),
            Candidate::gain_set("front", &load(&front_only), &damper),
        ],
        &Options {
            fixed_currents_a: vec![0.0],
            ..Options::default()
        },
    )
    .unwrap();
    let score = |n: &str| card.candidate(n).unwrap().roads[0].score;
    assert_eq!(score("both"), score("paper K"));
    assert_ne!(score("front"), score("paper K"));
    // The rear dampers stay at 0 A: less coil power than K on all four.
    assert!(score("front").coil_power_w < score("paper K").coil_power_w);
    assert!(score("front").coil_power_w > 0.0);
}

fn lab(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_damper-lab"))
        .arg("evaluate")
        .args(args)
        .output()
        .expect("running damper-lab")
}

#[test]
fn json_is_one_document_with_the_scorecard_and_a_soft_controller_is_ratio_one() {
    let dir = tempfile::tempdir().unwrap();
    // K = 0: the desired force is 0, the inverse model asks the minimum
    // current, 0 A, every period: the soft damper itself.
    let zero = dir.path().join("zero.toml");
    std::fs::write(&zero, "k = [0.0, 0.0]\ntd_s = 0.001\nsource = \"paper\"\n").unwrap();
    let csv = dir.path().join("card.csv");
    let out = lab(&[
        "--quick",
        "--json",
        "--gain",
        zero.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.trim_end().lines().count(), 1, "one document:\n{text}");
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(doc["matrix"], "quick");
    assert_eq!(doc["td_s"], 0.001);
    assert_eq!(doc["actuation_delay_steps"], 1);
    assert_eq!(doc["roads"].as_array().unwrap().len(), 3);
    // The axis beside Wk heave, by the name of its field in `score`.
    assert_eq!(doc["roads"][0]["second_axis"], "max_stroke_m");
    assert_eq!(doc["roads"][2]["second_axis"], "max_ndtl");
    assert_eq!(doc["roads"][2]["seeds"], serde_json::json!([1]));
    assert_eq!(doc["fixed"].as_array().unwrap().len(), 19);
    assert_eq!(doc["fixed"][18]["current_a"], 1.8);
    let names: Vec<&str> = doc["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["paper K", "skyhook 2000 N·s/m", "zero"]);
    let soft = &doc["candidates"][2];
    for road in soft["roads"].as_array().unwrap() {
        for f in [
            "rms_heave_accel",
            "wk_rms_heave_accel",
            "rms_pitch_accel",
            "rms_roll_accel",
        ] {
            assert_eq!(road["ratios"][f], 1.0, "{}", road["road"]);
        }
        assert!(road["score"]["max_stroke_m"].as_f64().unwrap() > 0.0);
    }
    assert_eq!(soft["never_worse"]["holds"], true);
    assert_eq!(soft["never_worse"]["worst_ratio"], 1.0);
    assert_eq!(soft["beyond_front"]["holds"], false);
    for check in soft["beyond_front"]["roads"].as_array().unwrap() {
        assert_eq!(check["dominating_a"], 0.0, "{check}");
    }
    // The paper's K is scored with its verdicts.
    let k = &doc["candidates"][0];
    assert_eq!(k["never_worse"]["holds"], false);
    assert!(k["beyond_front"]["roads"].as_array().unwrap().len() == 3);
    // The CSV: a header and, per controller (19 currents + 3), two obstacle
    // rows and the ISO road's mean and seed rows.
    let csv = std::fs::read_to_string(&csv).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert!(lines[0].starts_with("controller,current_a,road,seed,"));
    assert_eq!(lines.len(), 1 + 22 * 4);
    assert!(lines
        .iter()
        .any(|l| l.starts_with("passive 1.8 A,1.8,bump left 30 km/h,,")));
}

#[test]
fn text_names_the_verdicts_and_bad_input_is_exit_2() {
    let out = lab(&["--quick"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for needle in [
        "pothole left 30 km/h",
        "paper K",
        "(a) never worse than the soft damper",
        "(b) beyond the fixed-setting front",
    ] {
        assert!(text.contains(needle), "{needle}:\n{text}");
    }
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "k = [1.0]\ntd_s = 0.001\nsource = \"paper\"\n").unwrap();
    for args in [
        vec!["--quick", "--json", "--gain", bad.to_str().unwrap()],
        vec!["--quick", "--json", "--gain", "/nonexistent/gain.toml"],
        vec!["--quick", "--json", "--skyhook", "nan"],
        vec!["--quick", "--json", "--skyhook", "535,836,900"],
        vec!["--quick", "--json", "--skyhook", "535,-1"],
        vec!["--quick", "--json", "--threads", "0"],
    ] {
        let out = lab(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let doc: serde_json::Value =
            serde_json::from_slice(&out.stdout).expect("the refusal as JSON");
        assert_eq!(doc["exit"], 2, "{args:?}");
        assert!(doc["error"].as_str().is_some_and(|e| !e.is_empty()));
    }
}

#[test]
fn skyhook_takes_a_sky_damping_per_axle() {
    // The anchor with the front and rear sky damping of the full-car design
    // issue: one row, each axle's corners with their own c_sky, and it
    // differs from the same value on all four.
    let run = |sky: &str| {
        let out = lab(&["--quick", "--json", "--skyhook", sky]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let per_axle = run("535,836");
    assert_eq!(per_axle["skyhook_ns_per_m"], 535.0);
    assert_eq!(per_axle["skyhook_rear_ns_per_m"], 836.0);
    let row = &per_axle["candidates"][1];
    assert_eq!(row["name"], "skyhook 535/836 N·s/m");
    let front_only = run("535");
    assert_eq!(front_only["candidates"][1]["name"], "skyhook 535 N·s/m");
    assert_eq!(front_only["skyhook_rear_ns_per_m"], 535.0);
    let wk = |doc: &serde_json::Value| {
        doc["candidates"][1]["roads"][0]["score"]["wk_rms_heave_accel"]
            .as_f64()
            .unwrap()
    };
    assert_ne!(wk(&per_axle), wk(&front_only), "the rear corners run 836");
    let same = run("535,535");
    assert_eq!(same["candidates"][1]["name"], "skyhook 535 N·s/m");
    assert_eq!(wk(&same), wk(&front_only));
}

#[test]
fn summary_and_score_agree_on_the_worst_corner() {
    // The scorecard's stroke and NDTL are FullCarSummary's worst corner.
    let params = FullCarParams::jazar();
    let damper = damper_ecu::model::vehicle::Vehicle::paper().damper;
    let roads = road_matrix(&params, Matrix::Quick, &[1]).unwrap();
    let real = &roads[0].realisations[0];
    let r = damper_ecu::sim::full_car::simulate_full_car(
        &params,
        &damper,
        &real.tracks,
        &[Controller::Passive { current_a: 0.3 }; 4],
        1e-3,
        real.duration_s,
        &Options::default().sim,
    );
    let summary = FullCarSummary::from(r.metrics);
    let score = Score::from(r.metrics);
    assert_eq!(score.max_stroke_m, summary.max_deflection);
    assert_eq!(score.max_ndtl, summary.max_ndtl);
    assert!(r.metrics.max_deflection[0] > r.metrics.max_deflection[1]);
}
