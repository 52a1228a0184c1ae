//! damper-lab: the offline tools. `sim` compares the suspensions on a road,
//! `reproduce` checks the paper's Section 3.2, `decode` reads candump logs
//! through the DBC.
//!
//! Exit codes: 0 success; 2 invalid input (arguments, files); 1 other failure.

use anyhow::{bail, Context};
use clap::{Parser, Subcommand};
use damper_ecu::dbc::Database;
use damper_ecu::gain::GainFile;
use damper_ecu::lab::{compare, reproduce, suspensions};
use damper_ecu::scenario::ScenarioArgs;
use damper_ecu::sim::{Quantisation, SimConfig};
use damper_ecu::vehicle::Vehicle;
use serde_json::json;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    version,
    about = "Offline tools of damper-ecu: simulation, reproduction of the paper, candump decoding"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Passive, semi-active and active suspensions (and skyhook) on one road.
    Sim(SimArgs),
    /// The paper's Tables 3 and 4 and the reported figures, side by side.
    Reproduce {
        #[arg(long, default_value = "config/vehicle.toml")]
        vehicle: PathBuf,
        #[arg(long)]
        gain: Option<PathBuf>,
        /// Where the figures go.
        #[arg(long, default_value = "out")]
        out_dir: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Theorem 1: solve LMI (14) for K = F·G⁻¹ and check the certificate.
    Synth(SynthArgs),
    /// Closed-loop poles, damping ratios and H∞ norms of a gain, passive
    /// against closed loop, with a Bode magnitude plot.
    Analyze {
        /// Gain file (default: the paper's K).
        #[arg(long)]
        gain: Option<PathBuf>,
        #[arg(long, default_value = "config/vehicle.toml")]
        vehicle: PathBuf,
        /// Control period, s (default: the gain file's td_s).
        #[arg(long)]
        td: Option<f64>,
        /// Magnitude plot, road velocity to each output (.png or .svg).
        #[arg(long)]
        plot: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Synthetic damper test-rig data for the paper's test matrix.
    Rig {
        /// Which damper makes the data: eq. (1) with the vehicle file's
        /// parameters, or Spencer et al.'s (1997) Bouc–Wen damper.
        #[arg(long, value_enum, default_value = "proposed")]
        model: RigModel,
        /// Force sensor noise, standard deviation in N.
        #[arg(long, default_value_t = 0.0)]
        noise: f64,
        /// Displacement sensor noise, standard deviation in m.
        #[arg(long, default_value_t = 0.0)]
        displacement_noise: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value = "config/vehicle.toml")]
        vehicle: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// Identify the damper: eq. (1), Bingham and bi-viscous fitted to rig data.
    Fit(FitArgs),
    /// Decode a candump log (default or -L format) through the DBC.
    Decode {
        #[arg(long, default_value = "dbc/damper.dbc")]
        dbc: PathBuf,
        /// Log file; standard input if absent.
        file: Option<PathBuf>,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum RigModel {
    Proposed,
    BoucWen,
}

#[derive(Clone, Copy, PartialEq, clap::ValueEnum)]
enum FitModel {
    Proposed,
    Bingham,
    Biviscous,
    All,
}

#[derive(clap::Args)]
struct FitArgs {
    /// Rig CSV: t, test, displacement, [velocity,] current, force (SI).
    #[arg(long)]
    data: PathBuf,
    #[arg(long, value_enum, default_value = "all")]
    model: FitModel,
    /// Write a vehicle file: --vehicle's quarter car with the fitted damper.
    #[arg(long)]
    out: Option<PathBuf>,
    /// The vehicle file whose quarter car --out keeps.
    #[arg(long, default_value = "config/vehicle.toml")]
    vehicle: PathBuf,
    /// Force against displacement and velocity, measured and fitted (Figures 5–7).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// The test shown in the plot: amplitude (mm) and frequency (Hz), all currents.
    #[arg(long, default_value = "20")]
    plot_amplitude_mm: f64,
    #[arg(long, default_value = "6")]
    plot_frequency_hz: f64,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct SynthArgs {
    #[arg(long, default_value = "config/vehicle.toml")]
    vehicle: PathBuf,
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
    /// Further vehicle parameter sets ([[vertex]] tables overriding --vehicle):
    /// one K and one Q for all of them and the nominal vehicle.
    #[arg(long)]
    vertices: Option<PathBuf>,
    /// Write the verified gain here (nothing is written unless every check passes).
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct SimArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Control period Td, s.
    #[arg(long, default_value_t = 0.001)]
    td: f64,
    #[arg(long, default_value_t = 4)]
    substeps: usize,
    /// Gain file (default: the paper's K).
    #[arg(long)]
    gain: Option<PathBuf>,
    #[arg(long, default_value = "config/vehicle.toml")]
    vehicle: PathBuf,
    /// Add semi-active skyhook with this sky damping, N·s/m.
    #[arg(long)]
    skyhook: Option<f64>,
    /// Control periods between measurement and actuation (1 = a CAN loop).
    #[arg(long, default_value_t = 0)]
    delay_steps: usize,
    /// Quantise LVDT and setpoint as dbc/damper.dbc does (10 µm, 0.1 mm/s, 1 mA).
    #[arg(long)]
    can_quantisation: bool,
    /// First-order coil current response, ms.
    #[arg(long)]
    current_lag_ms: Option<f64>,
    #[arg(long)]
    json: bool,
    /// Write all traces as CSV (one file per suspension: OUT with a suffix).
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Six panels of Figures 10/11 (.png or .svg).
    #[arg(long)]
    plot: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Sim(args) => sim(args),
        Command::Reproduce {
            vehicle,
            gain,
            out_dir,
            json,
        } => run_reproduce(&vehicle, gain.as_deref(), &out_dir, json),
        Command::Decode { dbc, file } => decode(&dbc, file.as_deref()),
        Command::Synth(args) => synth(args),
        Command::Rig {
            model,
            noise,
            displacement_noise,
            seed,
            vehicle,
            out,
        } => rig(model, noise, displacement_noise, seed, &vehicle, &out),
        Command::Fit(args) => fit(args),
        Command::Analyze {
            gain,
            vehicle,
            td,
            plot,
            json,
        } => analyze(gain.as_deref(), &vehicle, td, plot.as_deref(), json),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("damper-lab: {e:#}");
            let input = e.chain().any(|c| {
                c.is::<damper_ecu::error::FileError>()
                    || c.is::<damper_ecu::road::RoadError>()
                    || c.is::<InvalidInput>()
            });
            ExitCode::from(if input { 2 } else { 1 })
        }
    }
}

fn load_gain(path: Option<&Path>, td: f64, vehicle: &Vehicle) -> anyhow::Result<GainFile> {
    let gain = match path {
        Some(p) => GainFile::load(p)?,
        None => GainFile::paper(),
    };
    let check = gain.check_against(vehicle, td);
    for w in check.warnings.iter().chain(&check.errors) {
        eprintln!("damper-lab: warning: {w}");
    }
    Ok(gain)
}

fn sim(args: SimArgs) -> anyhow::Result<()> {
    if !(args.td > 0.0 && args.td <= 0.1) {
        bail!("--td must be in (0, 0.1] s");
    }
    let vehicle = Vehicle::load(&args.vehicle)?;
    let gain = load_gain(args.gain.as_deref(), args.td, &vehicle)?;
    let (road, duration) = args.scenario.build()?;
    let cfg = SimConfig {
        td_s: args.td,
        substeps: args.substeps,
        duration_s: duration,
        actuation_delay_steps: args.delay_steps,
        quantisation: if args.can_quantisation {
            Quantisation {
                deflection_m: Some(1e-5),
                deflection_rate_mps: Some(1e-4),
                current_a: Some(1e-3),
            }
        } else {
            Quantisation::default()
        },
        current_time_constant_s: args.current_lag_ms.map(|ms| ms / 1000.0),
    };
    let runs = compare(
        &vehicle,
        &road,
        &suspensions(&vehicle, gain.gain(), args.skyhook),
        &cfg,
    );
    if let Some(out) = &args.csv {
        for run in &runs {
            let path = out.with_file_name(format!(
                "{}-{}.csv",
                out.file_stem().unwrap_or_default().to_string_lossy(),
                run.name
            ));
            let mut f = std::io::BufWriter::new(
                std::fs::File::create(&path)
                    .with_context(|| format!("creating {}", path.display()))?,
            );
            run.trace.write_csv(&mut f)?;
        }
    }
    if let Some(path) = &args.plot {
        plot(
            path,
            &format!(
                "{:?} {} km/h",
                args.scenario.scenario,
                args.scenario.speed_kmh()
            ),
            &runs,
            1.0 / args.td,
        )?;
    }
    if args.json {
        let results: serde_json::Map<String, serde_json::Value> = runs
            .iter()
            .map(|r| {
                (
                    r.name.to_string(),
                    serde_json::to_value(r.metrics).expect("metrics"),
                )
            })
            .collect();
        println!(
            "{}",
            json!({"scenario": args.scenario.scenario, "speed_kmh": args.scenario.speed_kmh(), "duration_s": duration, "td_s": args.td, "results": results})
        );
    } else {
        println!(
            "{:?} at {} km/h, {duration} s, Td = {} s, K = [{}, {}] ({})",
            args.scenario.scenario,
            args.scenario.speed_kmh(),
            args.td,
            gain.k[0],
            gain.k[1],
            gain.source
        );
        println!(
            "{:<12} {:>10} {:>10} {:>10} {:>9} {:>12} {:>10}",
            "suspension", "rms_accel", "rms_defl", "max_defl", "max_ndtl", "peak_psd", "wk_rms"
        );
        for r in &runs {
            let m = r.metrics;
            println!(
                "{:<12} {:>10.4} {:>10.5} {:>10.5} {:>9.4} {:>12.4} {:>10.4}",
                r.name,
                m.rms_accel,
                m.rms_deflection,
                m.max_deflection,
                m.max_ndtl,
                m.peak_psd_accel,
                m.wk_rms_accel
            );
        }
        println!(
            "units: m/s², m, m, -, (m/s²)²/Hz, m/s²; zmax = {} m",
            vehicle.quarter_car.max_deflection_m
        );
    }
    Ok(())
}

#[cfg(feature = "plot")]
fn plot(path: &Path, title: &str, runs: &[damper_ecu::lab::Run], fs: f64) -> anyhow::Result<()> {
    let traces: Vec<(&str, &damper_ecu::sim::Trace)> =
        runs.iter().map(|r| (r.name, &r.trace)).collect();
    damper_ecu::plot::six_panels(path, title, &traces, fs)
        .map_err(|e| anyhow::anyhow!("plot {}: {e}", path.display()))
}

#[cfg(not(feature = "plot"))]
fn plot(_: &Path, _: &str, _: &[damper_ecu::lab::Run], _: f64) -> anyhow::Result<()> {
    bail!("built without the `plot` feature")
}

fn run_reproduce(
    vehicle: &Path,
    gain: Option<&Path>,
    out_dir: &Path,
    json: bool,
) -> anyhow::Result<()> {
    let vehicle = Vehicle::load(vehicle)?;
    let gain = load_gain(gain, 1e-3, &vehicle)?;
    let (rows, figures) = reproduce(&vehicle, gain.gain(), &SimConfig::default());
    std::fs::create_dir_all(out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    let mut written = Vec::new();
    for (name, runs) in &figures {
        let path = out_dir.join(format!("{}.png", name.replace(' ', "-").replace("/", "")));
        if let Err(e) = plot(&path, name, runs, 1000.0) {
            eprintln!("damper-lab: {e:#}");
        } else {
            written.push(path);
        }
    }
    if json {
        println!("{}", serde_json::to_string(&rows)?);
        return Ok(());
    }
    println!("| case | quantity | suspension | paper | measured | diff % |");
    println!("|---|---|---|---:|---:|---:|");
    for r in &rows {
        println!(
            "| {} | {} | {} | {} | {:.4} | {:+.1} |",
            r.case,
            r.quantity,
            r.suspension,
            r.paper,
            r.measured,
            r.diff_percent()
        );
    }
    for (name, runs) in &figures {
        let semi = runs[1].metrics;
        let passive = runs[0].metrics;
        println!(
            "{name}: semi-active vs passive rms accel {:.3} vs {:.3} m/s²; max deflection {:.4} m (zmax {}), max |NDTL| {:.3}",
            semi.rms_accel, passive.rms_accel, semi.max_deflection, vehicle.quarter_car.max_deflection_m, semi.max_ndtl
        );
    }
    for p in written {
        println!("figure: {}", p.display());
    }
    Ok(())
}

/// Parses one candump line: `(ts) iface ID#DATA` (-L) or `iface ID [n] B0 B1 ...`.
pub fn parse_candump_line(line: &str) -> Option<(String, u32, Vec<u8>)> {
    let line = line.trim();
    if line.is_empty() {
        return None;
    }
    let mut parts = line.split_whitespace().peekable();
    let ts = if parts.peek()?.starts_with('(') {
        parts.next().map(str::to_string)
    } else {
        None
    };
    let _iface = parts.next()?;
    let next = parts.next()?;
    if let Some((id, data)) = next.split_once('#') {
        let id = u32::from_str_radix(id, 16).ok()?;
        let data = data.trim_start_matches('#');
        if data.len() % 2 != 0 {
            return None;
        }
        let bytes: Option<Vec<u8>> = (0..data.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&data[i..i + 2], 16).ok())
            .collect();
        return Some((ts.unwrap_or_default(), id, bytes?));
    }
    let id = u32::from_str_radix(next, 16).ok()?;
    let dlc = parts
        .next()?
        .trim_matches(|c| c == '[' || c == ']')
        .parse::<usize>()
        .ok()?;
    let bytes: Option<Vec<u8>> = parts
        .take(dlc)
        .map(|b| u8::from_str_radix(b, 16).ok())
        .collect();
    Some((ts.unwrap_or_default(), id, bytes?))
}

fn decode(dbc: &Path, file: Option<&Path>) -> anyhow::Result<()> {
    let db = Database::load(dbc)?;
    let reader: Box<dyn BufRead> = match file {
        Some(p) => Box::new(std::io::BufReader::new(
            std::fs::File::open(p).with_context(|| format!("opening {}", p.display()))?,
        )),
        None => Box::new(std::io::stdin().lock()),
    };
    for line in reader.lines() {
        let line = line?;
        let Some((ts, id, data)) = parse_candump_line(&line) else {
            println!("{line}  (not a candump frame)");
            continue;
        };
        match db.decode_frame(id, &data) {
            Some((m, rows)) => {
                let crc_note = m.signal("CRC").map(|s| {
                    let ok = damper_ecu::dbc::frame_crc(id, &data, s.codec.first_byte()) as u64
                        == s.codec.raw(&data);
                    if ok {
                        ""
                    } else {
                        "  CRC WRONG"
                    }
                });
                let fields: Vec<String> = rows
                    .iter()
                    .map(|(name, v, unit, label)| match label {
                        Some(l) => format!("{name}: {l}"),
                        None if unit.is_empty() => format!("{name}: {v}"),
                        None => format!("{name}: {v} {unit}"),
                    })
                    .collect();
                println!(
                    "{ts} {:03X} {}(\n    {}\n){}",
                    id,
                    m.name,
                    fields.join(",\n    "),
                    crc_note.unwrap_or("")
                );
            }
            None => println!("{ts} {id:03X} (unknown to {})", dbc.display()),
        }
    }
    Ok(())
}

/// An argument that is wrong before any work is done (exit status 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct InvalidInput(String);

#[cfg(feature = "synth")]
fn synth(args: SynthArgs) -> anyhow::Result<()> {
    use damper_ecu::lmi::Multipliers;
    use damper_ecu::model::StateSpace;
    use damper_ecu::synth::{search_multipliers, synthesize, SynthError, SynthOptions, TD_RANGE_S};
    use damper_ecu::vehicle::load_vertices;

    let vehicle = Vehicle::load(&args.vehicle)?;
    let vertices = match &args.vertices {
        Some(p) => load_vertices(&vehicle, p)?,
        None => Vec::new(),
    };
    if !(args.td > 0.0 && args.td.is_finite()) {
        return Err(InvalidInput(format!("--td must be a time > 0 s, got {}", args.td)).into());
    }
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
    let paper = damper_ecu::control::OutputFeedbackGain::PAPER;
    let (paper_radius, paper_hinf) =
        damper_ecu::lmi::closed_loop_figures(&models[0], args.td, &paper);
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
fn synth(_: SynthArgs) -> anyhow::Result<()> {
    bail!("built without the `synth` feature (Clarabel, BLAS): rebuild with default features")
}

/// Writes `text` to `path` through a temporary file and a rename, so a gain
/// file is never seen half written.
fn write_atomically(path: &Path, text: &str) -> anyhow::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let tmp = dir.join(format!(
        ".{}.tmp{}",
        path.file_name().unwrap_or_default().to_string_lossy(),
        std::process::id()
    ));
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}

fn analyze(
    gain: Option<&Path>,
    vehicle: &Path,
    td: Option<f64>,
    plot_path: Option<&Path>,
    json: bool,
) -> anyhow::Result<()> {
    use damper_ecu::analysis::{analyze_gain, log_frequencies, magnitude_response};
    let vehicle = Vehicle::load(vehicle)?;
    let gain = match gain {
        Some(p) => GainFile::load(p)?,
        None => GainFile::paper(),
    };
    let td = td.unwrap_or(gain.td_s);
    if !(td > 0.0 && td.is_finite()) {
        return Err(InvalidInput(format!("--td must be a time > 0 s, got {td}")).into());
    }
    let check = gain.check_against(&vehicle, td);
    for w in &check.warnings {
        eprintln!("damper-lab analyze: warning: {w}");
    }
    let report = analyze_gain(&vehicle, &gain.gain(), td);
    let certificate = gain.certificate.as_ref().map(|c| {
        let holds = report.closed_loop.hinf.norm
            <= c.gamma * (1.0 + damper_ecu::lmi::HINF_TOLERANCE)
            && report.closed_loop.spectral_radius < 1.0;
        (c.gamma, holds)
    });
    if let Some(path) = plot_path {
        let freqs = log_frequencies(0.1, 100.0_f64.min(0.45 / td), 600);
        let sys = damper_ecu::model::StateSpace::continuous(&vehicle).euler(td);
        let passive = magnitude_response(&sys.open_loop(), td, &freqs);
        let closed = magnitude_response(&sys.closed_loop(&gain.gain()), td, &freqs);
        let label = format!("closed loop K = [{:.0}, {:.0}]", gain.k[0], gain.k[1]);
        bode(
            path,
            &freqs,
            &[("passive (0 A, linear)", passive), (&label, closed)],
        )?;
    }
    if json {
        println!(
            "{}",
            json!({"report": report, "source": gain.source,
                   "certificate_gamma": certificate.map(|c| c.0),
                   "certificate_holds": certificate.map(|c| c.1),
                   "errors": check.errors, "warnings": check.warnings})
        );
    } else {
        println!(
            "K = [{}, {}] ({}), Td = {td} s",
            gain.k[0], gain.k[1], gain.source
        );
        for (name, l) in [
            ("passive", &report.passive),
            ("closed loop", &report.closed_loop),
        ] {
            println!("{name}: spectral radius {:.6}", l.spectral_radius);
            println!("  {:>24} {:>10} {:>10}", "pole z", "f_n [Hz]", "ζ");
            for p in &l.poles {
                println!(
                    "  {:>24} {:>10.3} {:>10.3}",
                    format!("{:.6}{:+.6}j", p.re, p.im),
                    p.natural_frequency_hz,
                    p.damping_ratio
                );
            }
            let o = &l.hinf_per_output;
            println!(
                "  H∞ ω→z {:.4} at {:.2} Hz; to body accel {:.3}, deflection/zmax {:.3}, NDTL {:.3}",
                l.hinf.norm, l.hinf.frequency_hz, o[0].norm, o[1].norm, o[2].norm
            );
        }
        match certificate {
            Some((gamma, true)) => println!(
                "certificate: γ = {gamma:.4} holds (H∞ recomputed {:.4})",
                report.closed_loop.hinf.norm
            ),
            Some((gamma, false)) => println!(
                "certificate: γ = {gamma:.4} DOES NOT HOLD (H∞ recomputed {:.4})",
                report.closed_loop.hinf.norm
            ),
            None => println!("certificate: none in the file"),
        }
        if let Some(p) = plot_path {
            println!("figure: {}", p.display());
        }
    }
    if let Some(e) = check.errors.first() {
        bail!("{e}");
    }
    if let Some((_, false)) = certificate {
        bail!("the gain file's certificate does not hold for this vehicle and Td");
    }
    Ok(())
}

#[cfg(feature = "plot")]
fn bode(path: &Path, freqs: &[f64], systems: &[(&str, Vec<[f64; 3]>)]) -> anyhow::Result<()> {
    damper_ecu::plot::bode_magnitudes(path, "Magnitude from road velocity", freqs, systems)
        .map_err(|e| anyhow::anyhow!("plot {}: {e}", path.display()))
}

#[cfg(not(feature = "plot"))]
fn bode(_: &Path, _: &[f64], _: &[(&str, Vec<[f64; 3]>)]) -> anyhow::Result<()> {
    bail!("built without the `plot` feature")
}

fn rig(
    model: RigModel,
    noise: f64,
    displacement_noise: f64,
    seed: u64,
    vehicle: &Path,
    out: &Path,
) -> anyhow::Result<()> {
    use damper_ecu::rig::{generate, paper_test_matrix, write_csv, BoucWen, RigDamper, RigNoise};
    for (name, v) in [
        ("--noise", noise),
        ("--displacement-noise", displacement_noise),
    ] {
        if !(v >= 0.0 && v.is_finite()) {
            return Err(
                InvalidInput(format!("{name} must be a standard deviation >= 0, got {v}")).into(),
            );
        }
    }
    let damper = match model {
        RigModel::Proposed => RigDamper::Proposed(Vehicle::load(vehicle)?.damper),
        RigModel::BoucWen => RigDamper::BoucWen(BoucWen::spencer_1997()),
    };
    let tests = paper_test_matrix();
    let data = generate(
        &damper,
        &tests,
        &RigNoise {
            force_n: noise,
            displacement_m: displacement_noise,
            seed,
        },
    );
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(out).with_context(|| format!("creating {}", out.display()))?,
    );
    write_csv(&data, &mut f)?;
    eprintln!(
        "damper-lab rig: {} tests, {} samples at 500 Hz -> {}",
        tests.len(),
        data.len(),
        out.display()
    );
    Ok(())
}

fn fit(args: FitArgs) -> anyhow::Result<()> {
    use damper_ecu::fit::{fit as fit_models, Model, ModelFit};
    let text = std::fs::read_to_string(&args.data)
        .map_err(|e| damper_ecu::error::FileError::io(&args.data, &e))?;
    let samples = damper_ecu::rig::read_csv(&args.data, &text)?;
    let models: Vec<Model> = match args.model {
        FitModel::Proposed => vec![Model::Proposed],
        FitModel::Bingham => vec![Model::Bingham],
        FitModel::Biviscous => vec![Model::BiViscous],
        FitModel::All => vec![Model::Proposed, Model::Bingham, Model::BiViscous],
    };
    if args.out.is_some() && !models.contains(&Model::Proposed) {
        return Err(InvalidInput(
            "--out writes eq. (1)'s parameters: fit the proposed model (--model proposed or all)"
                .into(),
        )
        .into());
    }
    let started = std::time::Instant::now();
    let result = fit_models(&samples, &models)?;
    let fit_ms = started.elapsed().as_secs_f64() * 1e3;
    let fits: Vec<(&str, &ModelFit)> = [
        result.proposed.as_ref().map(|(_, f)| ("proposed", f)),
        result.bingham.as_ref().map(|(_, f)| ("bingham", f)),
        result.biviscous.as_ref().map(|(_, f)| ("biviscous", f)),
    ]
    .into_iter()
    .flatten()
    .collect();
    // The paper's worst case: 20 mm, 6 Hz, 1.8 A (or the nearest test).
    let reference = |f: &ModelFit| {
        f.per_test
            .iter()
            .min_by(|a, b| {
                let d = |t: &damper_ecu::fit::TestSummary| {
                    (t.amplitude_m - 0.02).abs() * 100.0
                        + (t.frequency_hz - 6.0).abs() / 6.0
                        + (t.current_a - 1.8).abs() / 1.8
                };
                d(&a.0).total_cmp(&d(&b.0))
            })
            .cloned()
    };
    if let Some(out) = &args.out {
        let (params, _) = result.proposed.as_ref().expect("proposed fitted");
        let mut vehicle = Vehicle::load(&args.vehicle)?;
        vehicle.damper = *params;
        vehicle
            .validate()
            .map_err(|(s, k, r)| anyhow::anyhow!("the fitted damper is not usable: {s}.{k} {r}"))?;
        let body = toml::to_string(&vehicle)?;
        let header = format!(
            "# Vehicle file: quarter car from {}, damper fitted by `damper-lab fit` to\n# {} ({} samples; eq. (1), R² = {:.5}, max error {:.1} N).\n\n",
            args.vehicle.display(),
            args.data.display(),
            samples.len(),
            result.proposed.as_ref().unwrap().1.overall.r2,
            result.proposed.as_ref().unwrap().1.overall.max_error_n
        );
        write_atomically(out, &(header + &body))?;
    }
    if let Some(path) = &args.plot {
        fit_plot(
            path,
            &samples,
            &fits,
            args.plot_amplitude_mm / 1000.0,
            args.plot_frequency_hz,
        )?;
    }
    if args.json {
        let models: serde_json::Map<String, serde_json::Value> = fits
            .iter()
            .map(|(name, f)| {
                let params: serde_json::Map<String, serde_json::Value> =
                    f.params.iter().map(|(k, v)| (k.to_string(), json!(v))).collect();
                let per_test: Vec<serde_json::Value> = f
                    .per_test
                    .iter()
                    .map(|(t, s)| json!({"test": t.test, "amplitude_m": t.amplitude_m, "frequency_hz": t.frequency_hz, "current_a": t.current_a, "r2": s.r2, "rmse_n": s.rmse_n, "max_error_n": s.max_error_n}))
                    .collect();
                let reference = reference(f).map(|(t, s)| json!({"amplitude_m": t.amplitude_m, "frequency_hz": t.frequency_hz, "current_a": t.current_a, "max_error_n": s.max_error_n}));
                (
                    name.to_string(),
                    json!({"params": params, "r2": f.overall.r2, "rmse_n": f.overall.rmse_n,
                           "max_error_n": f.overall.max_error_n, "reference_test": reference,
                           "per_test": per_test}),
                )
            })
            .collect();
        println!(
            "{}",
            json!({"models": models, "samples": samples.len(), "fit_ms": fit_ms})
        );
        return Ok(());
    }
    println!(
        "{} samples, {} tests from {} (fit {:.0} ms)",
        samples.len(),
        damper_ecu::rig::group_by_test(&samples).len(),
        args.data.display(),
        fit_ms
    );
    println!(
        "{:<10} {:>9} {:>9} {:>13} {:>22}",
        "model", "R²", "RMSE [N]", "max err [N]", "20 mm 6 Hz 1.8 A max"
    );
    for (name, f) in &fits {
        let r = reference(f).map(|(_, s)| s.max_error_n).unwrap_or(f64::NAN);
        println!(
            "{:<10} {:>9.5} {:>9.2} {:>13.1} {:>22.1}",
            name, f.overall.r2, f.overall.rmse_n, f.overall.max_error_n, r
        );
    }
    for (name, f) in &fits {
        let params: Vec<String> = f
            .params
            .iter()
            .map(|(k, v)| format!("{k} = {v:.6}"))
            .collect();
        println!("{name}: {}", params.join(", "));
    }
    println!("paper (its rig): R² = 0.995, max error < 100 N proposed; at 20 mm 6 Hz 1.8 A Bingham 1670 N, bi-viscous 250 N");
    if let Some(out) = &args.out {
        println!("wrote {}", out.display());
    }
    if let Some(p) = &args.plot {
        println!("figure: {}", p.display());
    }
    Ok(())
}

#[cfg(feature = "plot")]
fn fit_plot(
    path: &Path,
    samples: &[damper_ecu::rig::RigSample],
    fits: &[(&str, &damper_ecu::fit::ModelFit)],
    amplitude_m: f64,
    frequency_hz: f64,
) -> anyhow::Result<()> {
    damper_ecu::plot::force_loops(path, samples, fits, amplitude_m, frequency_hz)
        .map_err(|e| anyhow::anyhow!("plot {}: {e}", path.display()))
}

#[cfg(not(feature = "plot"))]
fn fit_plot(
    _: &Path,
    _: &[damper_ecu::rig::RigSample],
    _: &[(&str, &damper_ecu::fit::ModelFit)],
    _: f64,
    _: f64,
) -> anyhow::Result<()> {
    bail!("built without the `plot` feature")
}
