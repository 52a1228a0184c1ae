//! Theorem 1 end to end: the LMI solves across the sample times a user may
//! pick, the answer passes the independent checks, and the checks catch wrong
//! gains and corrupted solutions. The CLI writes only verified gains, and
//! what it writes is what the daemon and the simulator load.
#![cfg(feature = "synth")]

use damper_ecu::core::control::OutputFeedbackGain;
use damper_ecu::files::gain::GainFile;
use damper_ecu::files::vehicle::parse_vertices;
use damper_ecu::model::state_space::StateSpace;
use damper_ecu::model::vehicle::Vehicle;
use damper_ecu::offline::lmi::{closed_loop_figures, verify, Multipliers};
use damper_ecu::offline::synth::{discrete_models, synthesize, SynthError, SynthOptions};
mod common;
use common::{json, run, run_ok, ROOT};
use std::ffi::OsStr;
use std::path::Path;

const LAB: &str = env!("CARGO_BIN_EXE_damper-lab");
const ECU: &str = env!("CARGO_BIN_EXE_damper-ecu");

fn paper_synthesis() -> damper_ecu::offline::synth::Synthesis {
    synthesize(&[Vehicle::paper()], SynthOptions::default()).expect("paper problem solves")
}

#[test]
fn paper_problem_lands_near_the_papers_gain_and_its_certificate_holds() {
    let s = paper_synthesis();
    let v = &s.verification;
    assert!(v.passed(), "{:?}", v.failures);
    let k = v.gain.unwrap();
    let paper = OutputFeedbackGain::PAPER;
    // Measured: −2256.8 and 974.5, 2.0 % from the paper's each.
    let d1 = (k.deflection_n_per_m / paper.deflection_n_per_m - 1.0).abs();
    let d2 = (k.deflection_rate_ns_per_m / paper.deflection_rate_ns_per_m - 1.0).abs();
    assert!(d1 < 0.05 && d2 < 0.05, "K = {k:?}");
    assert!(v.q_min_eig > 0.0 && v.lmi_max_eig < 0.0 && v.spectral_radius < 1.0);
    assert!(v.hinf_norm <= v.gamma, "{} > {}", v.hinf_norm, v.gamma);
    // The paper's K has an H∞ norm of its own far above the reported 6.82:
    // no valid certificate for this z can give γ = 6.82 for that K.
    let sys = StateSpace::continuous(&Vehicle::paper()).euler(1e-3);
    let (radius, hinf) = closed_loop_figures(&sys, 1e-3, &paper);
    assert!(radius < 1.0);
    assert!(hinf > 6.82 * 2.0, "{hinf}");
}

#[test]
fn solves_from_half_a_millisecond_to_ten_milliseconds() {
    for td in [0.5e-3, 1e-3, 2e-3, 5e-3, 7.5e-3] {
        let s = synthesize(
            &[Vehicle::paper()],
            SynthOptions {
                td_s: td,
                eps: Multipliers::PAPER,
            },
        )
        .unwrap_or_else(|e| panic!("Td = {td}: {e}"));
        assert!(
            s.verification.passed(),
            "Td = {td}: {:?}",
            s.verification.failures
        );
    }
    // At 10 ms the paper's ε = 200/200 is at or beyond the edge of
    // feasibility; smaller multipliers solve (and --search-eps finds them).
    let eps = Multipliers {
        eps1: 20.0,
        eps2: 20.0,
    };
    let s = synthesize(&[Vehicle::paper()], SynthOptions { td_s: 10e-3, eps }).unwrap();
    assert!(s.verification.passed());
    match synthesize(
        &[Vehicle::paper()],
        SynthOptions {
            td_s: 10e-3,
            eps: Multipliers::PAPER,
        },
    ) {
        Ok(s) => assert!(s.verification.passed()),
        Err(e) => assert!(
            matches!(
                e,
                SynthError::Infeasible { .. } | SynthError::NotConverged { .. }
            ),
            "{e}"
        ),
    }
}

#[test]
fn corrupted_solutions_and_wrong_gains_are_caught() {
    let s = paper_synthesis();
    let models = discrete_models(&[Vehicle::paper()], 1e-3).unwrap();
    let eps = Multipliers::PAPER;
    let good = s.variables;
    assert!(verify(&models, 1e-3, &good, eps).passed());

    // A γ below what the loop achieves: the LMI and the H∞ check both fail.
    let mut claim = good;
    claim.gamma_sq = 6.82f64.powi(2);
    let v = verify(&models, 1e-3, &claim, eps);
    assert!(
        v.failures
            .iter()
            .any(|f| f.contains("not negative definite")),
        "{:?}",
        v.failures
    );
    assert!(
        v.failures.iter().any(|f| f.contains("H∞")),
        "{:?}",
        v.failures
    );

    // Q with a sign error.
    let mut flipped = good;
    flipped.q = -good.q;
    let v = verify(&models, 1e-3, &flipped, eps);
    assert!(
        v.failures
            .iter()
            .any(|f| f.contains("Q is not positive definite")),
        "{:?}",
        v.failures
    );

    // F corrupted so that K = F·G⁻¹ pushes the loop unstable: every check
    // that looks at K fails, whatever the solver said.
    let mut wrong_gain = good;
    wrong_gain.f = -good.f * 5.0;
    let v = verify(&models, 1e-3, &wrong_gain, eps);
    assert!(
        v.failures.iter().any(|f| f.contains("not stable")),
        "{:?}",
        v.failures
    );
    assert!(
        v.failures
            .iter()
            .any(|f| f.contains("not negative definite")),
        "{:?}",
        v.failures
    );

    // A one-percent error in one entry of Q (a bit flip in transit, a
    // hand-edited file) breaks the LMI even though K is unchanged.
    let mut nudged = good;
    nudged.q[(0, 3)] *= 1.5;
    nudged.q[(3, 0)] *= 1.5;
    let v = verify(&models, 1e-3, &nudged, eps);
    assert!(!v.passed(), "a corrupted Q passed");

    // Singular G: no K at all.
    let mut singular = good;
    singular.g = nalgebra::Matrix2::zeros();
    let v = verify(&models, 1e-3, &singular, eps);
    assert!(
        v.failures.iter().any(|f| f.contains("singular")),
        "{:?}",
        v.failures
    );
}

#[test]
fn one_gain_holds_at_every_vertex() {
    let base = Vehicle::paper();
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/vertices.toml"))
            .unwrap();
    let vertices = parse_vertices(&base, Path::new("vertices.toml"), &text).unwrap();
    assert!(vertices.len() >= 4);
    let mut vehicles = vec![base];
    vehicles.extend(vertices.iter().map(|v| v.vehicle));
    let s = synthesize(&vehicles, SynthOptions::default()).unwrap();
    assert!(s.verification.passed(), "{:?}", s.verification.failures);
    let k = s.verification.gain.unwrap();
    // Each vertex on its own: stable, and its H∞ norm under the common γ.
    for v in &vehicles {
        let sys = StateSpace::continuous(v).euler(1e-3);
        let (radius, hinf) = closed_loop_figures(&sys, 1e-3, &k);
        assert!(
            radius < 1.0 && hinf <= s.verification.gamma,
            "{v:?}: {radius} {hinf}"
        );
    }
    // The robust γ is no better than the nominal one: one Q for all costs.
    assert!(s.verification.gamma >= paper_synthesis().verification.gamma * 0.999);
}

#[test]
fn cli_writes_a_verified_gain_that_the_daemon_and_simulator_load() {
    let dir = tempfile::tempdir().unwrap();
    let gain_path = dir.path().join("gain.toml");
    let gain = gain_path.as_os_str();
    let synth = json(&run_ok(
        LAB,
        [
            OsStr::new("synth"),
            "--json".as_ref(),
            "--out".as_ref(),
            gain,
        ],
    ));
    assert_eq!(synth["status"], "verified");
    for key in [
        "gamma",
        "td_s",
        "eps1",
        "eps2",
        "spectral_radius",
        "hinf_norm",
        "lmi_max_eig",
        "solve_ms",
    ] {
        assert!(synth[key].is_number(), "{key} missing: {synth}");
    }
    let file = GainFile::load(&gain_path).unwrap();
    assert_eq!(file.source, "synth");
    assert_eq!(
        file.k,
        [
            synth["k"][0].as_f64().unwrap(),
            synth["k"][1].as_f64().unwrap()
        ]
    );
    let cert = file.certificate.as_ref().unwrap();
    assert!(cert.hinf_norm <= cert.gamma && cert.spectral_radius < 1.0);
    let design = file.design.as_ref().unwrap();
    assert_eq!(design.vehicle_fingerprint, Vehicle::paper().fingerprint());
    assert!(design.created_utc.starts_with("20"));

    // The daemon's config accepts it (the shipped config, its paths made
    // absolute, the gain swapped).
    let root = Path::new(ROOT);
    let config = std::fs::read_to_string(root.join("config/damper-ecu-per-corner.toml")).unwrap();
    let config_path = dir.path().join("damper-ecu.toml");
    std::fs::write(&config_path, rewrite_paths(&config, root, &gain_path)).unwrap();
    let out = run_ok(
        ECU,
        [
            OsStr::new("--check-config"),
            "--config".as_ref(),
            config_path.as_os_str(),
        ],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains(&format!("{}", file.k[0])), "{stdout}");

    // The simulator runs with it, and analyze re-checks the certificate
    // against the H∞ norm it recomputes.
    run_ok(
        LAB,
        [
            OsStr::new("sim"),
            "--scenario".as_ref(),
            "bump".as_ref(),
            "--json".as_ref(),
            "--gain".as_ref(),
            gain,
        ],
    );
    let analyzed = json(&run_ok(
        LAB,
        [
            OsStr::new("analyze"),
            "--json".as_ref(),
            "--gain".as_ref(),
            gain,
        ],
    ));
    assert_eq!(analyzed["certificate_holds"], true);

    // A file whose γ was edited below the loop's H∞ norm is refused.
    let forged = std::fs::read_to_string(&gain_path).unwrap().replacen(
        &format!("gamma = {}", cert.gamma),
        "gamma = 6.82",
        1,
    );
    assert!(forged.contains("gamma = 6.82"));
    let forged_path = dir.path().join("forged.toml");
    std::fs::write(&forged_path, forged).unwrap();
    let out = run(
        LAB,
        [
            OsStr::new("analyze"),
            "--gain".as_ref(),
            forged_path.as_os_str(),
        ],
    );
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stdout).contains("DOES NOT HOLD"));
}

/// The shipped config names its files relative to itself; point them at the
/// repository's and at the new gain.
fn rewrite_paths(config: &str, root: &Path, gain: &Path) -> String {
    config
        .lines()
        .map(|l| {
            let key = l.split('=').next().unwrap_or("").trim();
            match key {
                "gain" => format!("gain = \"{}\"", gain.display()),
                "dbc" | "vehicle" => {
                    let rel = l.split('"').nth(1).unwrap_or("");
                    let abs = root.join("config").join(rel);
                    format!("{key} = \"{}\"", abs.display())
                }
                _ => l.to_string(),
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn cli_refuses_bad_input_and_writes_nothing_when_no_gain_is_certified() {
    let dir = tempfile::tempdir().unwrap();
    let gain_path = dir.path().join("gain.toml");
    // Invalid vehicle: exit 2 with file, line and key, before any solving.
    let text = std::fs::read_to_string(Path::new(ROOT).join("config/vehicle.toml"))
        .unwrap()
        .replace("sprung_mass_kg = 243.2", "sprung_mass_kg = 0.0");
    let bad = dir.path().join("vehicle.toml");
    std::fs::write(&bad, text).unwrap();
    let out = run(
        LAB,
        [
            OsStr::new("synth"),
            "--vehicle".as_ref(),
            bad.as_os_str(),
            "--out".as_ref(),
            gain_path.as_os_str(),
        ],
    );
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("vehicle.toml:7") && stderr.contains("sprung_mass_kg"),
        "{stderr}"
    );
    assert!(!gain_path.exists());

    // A problem the solver cannot certify: exit 1, the reason, no file.
    let args = [
        "synth", "--td", "0.01", "--eps1", "1000", "--eps2", "1000", "--out",
    ];
    let out = run(
        LAB,
        args.iter().map(OsStr::new).chain([gain_path.as_os_str()]),
    );
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("no certified gain, nothing written"),
        "{stderr}"
    );
    assert!(!gain_path.exists());

    let out = run(LAB, ["synth", "--eps1", "-3"]);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
