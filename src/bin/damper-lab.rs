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
    /// Decode a candump log (default or -L format) through the DBC.
    Decode {
        #[arg(long, default_value = "dbc/damper.dbc")]
        dbc: PathBuf,
        /// Log file; standard input if absent.
        file: Option<PathBuf>,
    },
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
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("damper-lab: {e:#}");
            let input = e.chain().any(|c| {
                c.is::<damper_ecu::error::FileError>() || c.is::<damper_ecu::road::RoadError>()
            });
            ExitCode::from(if input { 2 } else { 1 })
        }
    }
}

fn load_gain(path: Option<&Path>, td: f64) -> anyhow::Result<GainFile> {
    let gain = match path {
        Some(p) => GainFile::load(p)?,
        None => GainFile::paper(),
    };
    if (gain.td_s - td).abs() > 1e-12 {
        eprintln!(
            "damper-lab: warning: the gain was designed for Td = {} s, simulating Td = {td} s",
            gain.td_s
        );
    }
    Ok(gain)
}

fn sim(args: SimArgs) -> anyhow::Result<()> {
    if !(args.td > 0.0 && args.td <= 0.1) {
        bail!("--td must be in (0, 0.1] s");
    }
    let vehicle = Vehicle::load(&args.vehicle)?;
    let gain = load_gain(args.gain.as_deref(), args.td)?;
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
    let gain = load_gain(gain, 1e-3)?;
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
