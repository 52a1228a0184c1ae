//! `damper-lab synth`: Theorem 1, LMI (14), and the certificate check.

use crate::{load_vehicle, write_atomically, InvalidInput};
use anyhow::bail;
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args)]
pub(crate) struct SynthArgs {
    /// Vehicle file (default: the paper's vehicle, Tables 1 and 2, built in).
    #[arg(long)]
    vehicle: Option<PathBuf>,
    /// Sample time Td, s (tested from 0.5 ms to 10 ms).
    #[arg(long, default_value_t = 0.001)]
    td: f64,
    #[arg(long, default_value_t = 200.0)]
    eps1: f64,
    #[arg(long, default_value_t = 200.0)]
    eps2: f64,
    /// Search ε1, ε2 for a smaller γ (grid over 0.1…1e4, then pattern search).
    #[arg(long, conflicts_with_all = ["eps1", "eps2"])]
    search_eps: bool,
    /// Further vehicle parameter sets (`[[vertex]]` tables overriding --vehicle):
    /// one K and one Q for all of them and the nominal vehicle.
    #[arg(long)]
    vertices: Option<PathBuf>,
    /// Write the verified gain here (nothing is written unless every check passes).
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

#[cfg(feature = "synth")]
pub(crate) fn synth(args: SynthArgs) -> anyhow::Result<()> {
    use damper_ecu::files::vehicle::load_vertices;
    use damper_ecu::model::state_space::StateSpace;
    use damper_ecu::offline::lmi::Multipliers;
    use damper_ecu::offline::synth::{
        search_multipliers, synthesize, SynthError, SynthOptions, TD_RANGE_S,
    };

    let vehicle = load_vehicle(args.vehicle.as_deref())?;
    let vertices = match &args.vertices {
        Some(p) => load_vertices(&vehicle, p)?,
        None => Vec::new(),
    };
    // Beyond the tested range only a warning (below); outside (0, 1] s, or
    // multipliers outside the search's grid by far, an invalid argument.
    crate::bounds::above("--td", args.td, 0.0, 1.0)?;
    crate::bounds::above("--eps1", args.eps1, 0.0, 1e9)?;
    crate::bounds::above("--eps2", args.eps2, 0.0, 1e9)?;
    if args.td < TD_RANGE_S.0 || args.td > TD_RANGE_S.1 {
        eprintln!(
            "damper-lab synth: warning: Td = {} s is outside the tested range {}–{} s",
            args.td, TD_RANGE_S.0, TD_RANGE_S.1
        );
    }
    let mut vehicles = vec![vehicle];
    vehicles.extend(vertices.iter().map(|v| v.vehicle));
    let result = if args.search_eps {
        search_multipliers(&vehicles, args.td).map(|s| {
            eprintln!(
                "damper-lab synth: ε search: {} solves, {} verified; best ε1 = {:.4}, ε2 = {:.4}",
                s.tried, s.verified, s.eps.eps1, s.eps.eps2
            );
            (s.best, s.eps)
        })
    } else {
        let eps = Multipliers {
            eps1: args.eps1,
            eps2: args.eps2,
        };
        synthesize(&vehicles, SynthOptions { td_s: args.td, eps }).map(|s| (s, eps))
    };
    let (synthesis, eps) = match result {
        Ok(r) => r,
        Err(e @ (SynthError::InvalidVehicle { .. } | SynthError::InvalidOption(_))) => {
            return Err(InvalidInput(e.to_string()).into())
        }
        Err(e) => {
            if args.json {
                let verification = match &e {
                    SynthError::CheckFailed { verification } => Some(verification.as_ref()),
                    _ => None,
                };
                println!(
                    "{}",
                    json!({"status": "failed", "error": e.to_string(), "td_s": args.td,
                           "eps1": args.eps1, "eps2": args.eps2, "verification": verification})
                );
                crate::JSON_PRINTED.store(true, std::sync::atomic::Ordering::Relaxed);
            }
            bail!("no certified gain, nothing written: {e}");
        }
    };
    let v = &synthesis.verification;
    let k = v.gain.expect("verified");
    let models: Vec<StateSpace> = vehicles
        .iter()
        .map(|veh| StateSpace::continuous(veh).euler(args.td))
        .collect();
    let file = synthesis.gain_file(args.td, eps, &vehicles[0], &vertices, &models);
    if let Some(out) = &args.out {
        write_atomically(out, &file.to_toml())?;
    }
    if args.json {
        println!(
            "{}",
            json!({"status": "verified", "gamma": v.gamma, "k": k.as_array(), "td_s": args.td,
                   "eps1": eps.eps1, "eps2": eps.eps2, "spectral_radius": v.spectral_radius,
                   "hinf_norm": v.hinf_norm, "hinf_frequency_hz": v.hinf_frequency_hz,
                   "lmi_max_eig": v.lmi_max_eig, "q_min_eig": v.q_min_eig,
                   "solver_status": synthesis.solver_status, "solve_ms": synthesis.solve_ms,
                   "vertices": vehicles.len(),
                   "out": args.out.as_ref().map(|p| p.display().to_string())})
        );
        return Ok(());
    }
    let paper = damper_ecu::core::control::OutputFeedbackGain::PAPER;
    let (paper_radius, paper_hinf) =
        damper_ecu::offline::lmi::closed_loop_figures(&models[0], args.td, &paper);
    println!(
        "Theorem 1, LMI (14): Td = {} s, ε1 = {}, ε2 = {}, {} vehicle model(s)",
        args.td,
        eps.eps1,
        eps.eps2,
        vehicles.len()
    );
    println!(
        "K = [{:.2}, {:.2}]   (paper [{:.2}, {:.2}]; {:+.1} %, {:+.1} %)",
        k.deflection_n_per_m,
        k.deflection_rate_ns_per_m,
        paper.deflection_n_per_m,
        paper.deflection_rate_ns_per_m,
        100.0 * (k.deflection_n_per_m / paper.deflection_n_per_m - 1.0),
        100.0 * (k.deflection_rate_ns_per_m / paper.deflection_rate_ns_per_m - 1.0)
    );
    println!("γ = {:.4}   (paper reports 6.82)", v.gamma);
    println!("checks (independent of the solver):");
    println!(
        "  Q > 0                      smallest eigenvalue {:.3e}",
        v.q_min_eig
    );
    println!(
        "  LMI (14) < 0               largest eigenvalue {:.3e} (equilibrated)",
        v.lmi_max_eig
    );
    println!("  spectral radius < 1        {:.6}", v.spectral_radius);
    println!(
        "  H∞ norm ω→z ≤ γ            {:.4} at {:.2} Hz",
        v.hinf_norm, v.hinf_frequency_hz
    );
    println!("paper's K on this model: spectral radius {paper_radius:.6}, H∞ norm {paper_hinf:.4}");
    println!(
        "solver: {} in {} iterations, {:.1} ms",
        synthesis.solver_status, synthesis.iterations, synthesis.solve_ms
    );
    match &args.out {
        Some(out) => println!("wrote {}", out.display()),
        None => println!("(no --out: nothing written)"),
    }
    Ok(())
}

#[cfg(not(feature = "synth"))]
pub(crate) fn synth(_: SynthArgs) -> anyhow::Result<()> {
    bail!("built without the `synth` feature (Clarabel, BLAS): rebuild with default features")
}
