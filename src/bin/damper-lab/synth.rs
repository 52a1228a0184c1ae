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
    /// One gain per axle, each designed and certified on its axle's corner of
    /// the full car (the vehicle file's [full_car] table, or Jazar's car),
    /// with the comfort-weighted z (Wk body acceleration, stroke, tyre load,
    /// force): writes a [front]/[rear] gain file.
    #[arg(long, conflicts_with_all = ["vertices", "search_eps"])]
    per_axle: bool,
    /// Weights of z for --per-axle, both axles: comfort (Wk), stroke,
    /// tyre load, force.
    #[arg(long, value_name = "C,S,T,F", value_delimiter = ',',
          default_values_t = [1.0, 0.0, 0.0, 0.0], requires = "per_axle")]
    weights: Vec<f64>,
    /// Choose the weights by the full car's ride (the LMI still gives every
    /// gain, with its certificate). The search runs over its own grid of
    /// weights (comfort 1, force 10…316, then stroke, tyre load and each
    /// axle's force in turn), so --weights and --rear-weights are refused
    /// beside it.
    #[arg(long, requires = "per_axle", conflicts_with_all = ["weights", "rear_weights"])]
    search_weights: bool,
    /// Run the full car with the per-axle gains on the tuning and held-out
    /// roads and print the ratios to 0 A passive.
    #[arg(long, requires = "per_axle")]
    ride: bool,
    /// Weights of the rear axle when they differ from --weights.
    #[arg(
        long,
        value_name = "C,S,T,F",
        value_delimiter = ',',
        requires = "per_axle"
    )]
    rear_weights: Option<Vec<f64>>,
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
    if args.per_axle {
        return per_axle(&args, &vehicle);
    }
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

/// The scorecard's run options, on every core the machine offers.
#[cfg(feature = "synth")]
fn bench_options() -> damper_ecu::offline::evaluate::Options {
    damper_ecu::offline::evaluate::Options {
        threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        ..Default::default()
    }
}

/// `--per-axle`: both axles' weighted syntheses, a [front]/[rear] file.
#[cfg(feature = "synth")]
fn per_axle(args: &SynthArgs, vehicle: &damper_ecu::model::vehicle::Vehicle) -> anyhow::Result<()> {
    use damper_ecu::files::gain::GainSet;
    use damper_ecu::model::full_car::Axle;
    use damper_ecu::offline::axles::{
        axle_gain_file, check_axle_gain, search_weights, synthesize_axles, AxleDesign,
    };
    use damper_ecu::offline::evaluate::{Matrix, DESIGN_SEEDS, HELD_OUT_SEEDS};
    use damper_ecu::offline::full_car_linear::full_car_figures;
    use damper_ecu::offline::lmi::Multipliers;
    use damper_ecu::offline::ride::{table, Bench};
    use damper_ecu::offline::synth::{SynthError, SynthOptions};
    use damper_ecu::offline::weighting::Weights;

    crate::bounds::above("--td", args.td, 0.0, 1.0)?;
    crate::bounds::above("--eps1", args.eps1, 0.0, 1e9)?;
    crate::bounds::above("--eps2", args.eps2, 0.0, 1e9)?;
    let weights = |w: &[f64], flag: &str| -> anyhow::Result<Weights> {
        if w.len() != 4 {
            return Err(InvalidInput(format!(
                "{flag}: give four weights, comfort,stroke,tyre_load,force (got {})",
                w.len()
            ))
            .into());
        }
        for &x in w {
            if !(x.is_finite() && (0.0..=1e6).contains(&x)) {
                return Err(InvalidInput(format!(
                    "{flag}: every weight must be in [0, 1e6], got {x}"
                ))
                .into());
            }
        }
        if w.iter().all(|&x| x == 0.0) {
            return Err(InvalidInput(format!("{flag}: at least one weight must be > 0")).into());
        }
        Ok(Weights {
            comfort: w[0],
            stroke: w[1],
            tyre_load: w[2],
            force: w[3],
        })
    };
    let front = weights(&args.weights, "--weights")?;
    let rear = match &args.rear_weights {
        Some(w) => weights(w, "--rear-weights")?,
        None => front,
    };
    let design = AxleDesign {
        front,
        rear,
        options: SynthOptions {
            td_s: args.td,
            eps: Multipliers {
                eps1: args.eps1,
                eps2: args.eps2,
            },
        },
    };
    let searched = if args.search_weights {
        let bench = Bench::new(vehicle, Matrix::Full, &DESIGN_SEEDS, bench_options())?;
        let started = std::time::Instant::now();
        let result = search_weights(vehicle, &bench, design.options, |t| {
            eprintln!(
                "damper-lab synth: weights front {:?} rear {:?}: {}",
                [t.front.comfort, t.front.stroke, t.front.tyre_load, t.front.force],
                [t.rear.comfort, t.rear.stroke, t.rear.tyre_load, t.rear.force],
                match &t.k {
                    Some(k) => format!(
                        "K front {:.1?} rear {:.1?}, worst ratio {:.4}, mean Wk {:.4}, dominated on {} roads, objective {:.4}",
                        k[0], k[1], t.worst_ratio, t.mean_wk_ratio, t.dominated_roads, t.objective
                    ),
                    None => "no certified gain".to_string(),
                }
            );
        });
        match result {
            Ok(r) => {
                eprintln!(
                    "damper-lab synth: weight search: {} candidates in {:.0} s",
                    r.trials.len(),
                    started.elapsed().as_secs_f64()
                );
                Some(r)
            }
            Err(e) => bail!("weight search found no certified gain, nothing written: {e}"),
        }
    } else {
        None
    };
    let design = searched.as_ref().map_or(design, |r| r.design);
    let syntheses = match searched
        .map(|r| Ok(r.syntheses))
        .unwrap_or_else(|| synthesize_axles(vehicle, &design))
    {
        Ok(s) => s,
        Err(e @ (SynthError::InvalidVehicle { .. } | SynthError::InvalidOption(_))) => {
            return Err(InvalidInput(e.to_string()).into())
        }
        Err(e) => {
            if args.json {
                println!(
                    "{}",
                    json!({"status": "failed", "error": e.to_string(), "per_axle": true})
                );
                crate::JSON_PRINTED.store(true, std::sync::atomic::Ordering::Relaxed);
            }
            bail!("no certified per-axle gain, nothing written: {e}");
        }
    };
    let gains = axle_gain_file(vehicle, &design, &syntheses);
    // The file as written must pass the check any reader can make.
    for axle in Axle::BOTH {
        let check = check_axle_gain(vehicle, axle, gains.for_axle(axle));
        if !check.passed() {
            bail!(
                "the {} gain fails its own check, nothing written: {}",
                axle.name(),
                check.failures.join("; ")
            );
        }
    }
    // Both axles' gains at once on the linear full car: a pair that is
    // stable on each corner but not on the car is not written.
    let full_car = full_car_figures(
        vehicle,
        [&design.front, &design.rear],
        design.options.td_s,
        syntheses.gain(Axle::Front),
        syntheses.gain(Axle::Rear),
    );
    if !full_car.stable() {
        if args.json {
            println!(
                "{}",
                json!({"status": "failed", "per_axle": true, "full_car": full_car,
                       "error": "the full car's linear closed loop is not stable"})
            );
            crate::JSON_PRINTED.store(true, std::sync::atomic::Ordering::Relaxed);
        }
        bail!(
            "the per-axle gains make the full car's linear closed loop unstable (spectral radius {:.9}), nothing written",
            full_car.spectral_radius
        );
    }
    if let Some(out) = &args.out {
        // The command that made the file, as its header: re-running it
        // makes the same gains (only the creation time differs).
        let command: Vec<String> = std::env::args()
            .skip(1)
            .map(|a| {
                if a.is_empty() || a.contains(|c: char| c.is_whitespace() || c == '"') {
                    format!("{a:?}")
                } else {
                    a
                }
            })
            .collect();
        let header = format!(
            "# Per-axle gains for the full car, one per axle, each designed and certified on\n\
             # its axle's corner model (Vehicle::axle_corner) with the Wk-weighted z.\n\
             # Made by:\n#   damper-lab {}\n\n",
            command.join(" ")
        );
        write_atomically(
            out,
            &(header + &GainSet::PerAxle(Box::new(gains.clone())).to_toml()),
        )?;
    }
    let per = |axle: Axle| {
        let s = syntheses.for_axle(axle);
        let v = &s.verification;
        json!({"k": syntheses.gain(axle).as_array(), "gamma": v.gamma,
               "spectral_radius": v.spectral_radius, "hinf_norm": v.hinf_norm,
               "hinf_frequency_hz": v.hinf_frequency_hz, "lmi_max_eig": v.lmi_max_eig,
               "q_min_eig": v.q_min_eig, "solver_status": s.solver_status,
               "solve_ms": s.solve_ms, "weights": design.weights(axle),
               "vehicle_fingerprint": vehicle.axle_corner(axle).fingerprint()})
    };
    let ride = if args.ride {
        let (front, rear) = (syntheses.gain(Axle::Front), syntheses.gain(Axle::Rear));
        let mut out = Vec::new();
        for seeds in [&DESIGN_SEEDS[..], &HELD_OUT_SEEDS[..]] {
            let bench = Bench::new(vehicle, Matrix::Full, seeds, bench_options())?;
            out.push(bench.score(vehicle, front, rear));
        }
        let held_out = out.pop().expect("two benches");
        Some((out.pop().expect("two benches"), held_out))
    } else {
        None
    };
    if args.json {
        println!(
            "{}",
            json!({"status": "verified", "per_axle": true, "td_s": args.td,
                   "eps1": args.eps1, "eps2": args.eps2,
                   "front": per(Axle::Front), "rear": per(Axle::Rear),
                   "full_car": full_car,
                   "ride": ride.as_ref().map(|(design_seeds, held_out)| json!({
                       "design_seeds": design_seeds, "held_out_seeds": held_out})),
                   "out": args.out.as_ref().map(|p| p.display().to_string())})
        );
        return Ok(());
    }
    println!(
        "Theorem 1, LMI (14), per axle, Wk-weighted z: Td = {} s, ε1 = {}, ε2 = {}",
        args.td, args.eps1, args.eps2
    );
    for axle in Axle::BOTH {
        let s = syntheses.for_axle(axle);
        let v = &s.verification;
        let k = syntheses.gain(axle);
        let w = design.weights(axle);
        let corner = vehicle.axle_corner(axle);
        println!(
            "{}: corner ms = {:.1} kg, mu = {:.1} kg, ks = {:.0} N/m, kt = {:.0} N/m (vehicle {})",
            axle.name(),
            corner.quarter_car.sprung_mass_kg,
            corner.quarter_car.unsprung_mass_kg,
            corner.quarter_car.spring_stiffness_n_per_m,
            corner.quarter_car.tyre_stiffness_n_per_m,
            corner.fingerprint()
        );
        println!(
            "  weights comfort {} stroke {} tyre load {} force {}",
            w.comfort, w.stroke, w.tyre_load, w.force
        );
        println!(
            "  K = [{:.2}, {:.2}]   γ = {:.4}",
            k.deflection_n_per_m, k.deflection_rate_ns_per_m, v.gamma
        );
        println!(
            "  checks: Q > 0 ({:.3e}), LMI < 0 ({:.3e}), spectral radius {:.6}, H∞ {:.4} at {:.2} Hz ≤ γ",
            v.q_min_eig, v.lmi_max_eig, v.spectral_radius, v.hinf_norm, v.hinf_frequency_hz
        );
        println!(
            "  solver: {} in {} iterations, {:.0} ms",
            s.solver_status, s.iterations, s.solve_ms
        );
    }
    println!(
        "full car, linear, both axles at once: spectral radius {:.6}, H∞ to the weighted z {:.4} at {:.2} Hz; to Wk heave {:.4} at {:.2} Hz (passive, 0 A: {:.4} at {:.2} Hz)",
        full_car.spectral_radius,
        full_car.hinf_norm,
        full_car.hinf_frequency_hz,
        full_car.wk_heave_hinf_norm,
        full_car.wk_heave_hinf_frequency_hz,
        full_car.passive_wk_heave_hinf_norm,
        full_car.passive_wk_heave_hinf_frequency_hz
    );
    if let Some((design_seeds, held_out)) = &ride {
        for (name, score) in [
            ("ISO seeds 1-5", design_seeds),
            ("held-out ISO seeds 6-8", held_out),
        ] {
            println!(
                "full car, scorecard roads, {name} (ratios to 0 A; one control period of delay): worst {:.4} ({} on {}; single seed {:.4}), mean Wk heave {:.4}, {} road(s) where a fixed current is as good on both axes",
                score.never_worse.worst_ratio,
                score.never_worse.worst_metric,
                score.never_worse.worst_road,
                score.never_worse.worst_single_ratio,
                score.mean_wk_ratio(),
                score.beyond_front.dominated_roads
            );
            print!("{}", table(score));
        }
    }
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
