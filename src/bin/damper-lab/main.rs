//! damper-lab: the offline tools, one file per subcommand. `sim` compares the
//! suspensions on a road, `reproduce` checks the paper's Section 3.2, `synth`
//! and `analyze` make and check a gain, `rig` and `fit` identify a damper,
//! `decode` reads candump logs through the DBC, `replay` runs a recorded
//! log through the daemon's core, `budget` weighs bus load
//! against control period and comfort, `evaluate` scores controllers on the
//! full car over a matrix of roads against the damper at fixed currents.
//!
//! Every default file is built in (the paper's vehicle, damper and gain, the
//! DBCs: `decode` reads the shipped config's packed dbc/damper-packed.dbc,
//! `budget` weighs the per-corner dbc/damper.dbc), so the tools work from
//! any directory; a file given on the command line wins.
//!
//! Exit codes: 0 success; 2 invalid input (arguments, files); 1 other failure.
#![deny(unsafe_code)] // as the library: no unsafe outside its named blocks

mod analyze;
#[path = "../common/bounds.rs"]
mod bounds;
mod budget;
#[path = "../common/bus.rs"]
mod bus;
mod decode;
mod evaluate;
mod fit;
#[cfg(feature = "man")]
#[path = "../common/man.rs"]
mod man;
#[path = "../common/refusal.rs"]
mod refusal;
mod replay;
mod reproduce;
mod rig;
#[path = "../common/scenario.rs"]
mod scenario;
mod sim;
mod synth;

use anyhow::Context;
use clap::{Parser, Subcommand};
use damper_ecu::files::gain::GainFile;
use damper_ecu::model::vehicle::Vehicle;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    version,
    about = "Offline tools of damper-ecu: simulation, reproduction of the paper, synthesis, identification, candump decoding"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Passive, semi-active and active suspensions (and skyhook) on one road.
    ///
    /// A run holds its traces in memory and is at most 600 000 control
    /// periods long: 600 s at Td = 1 ms (the --layout config's period with
    /// --layout); a longer --duration, or a road CSV that spans more without
    /// one, is refused before the run starts.
    Sim(sim::SimArgs),
    /// The paper's Tables 3 and 4 and the reported figures, side by side.
    Reproduce {
        /// Vehicle file (default: the paper's vehicle, built in).
        #[arg(long)]
        vehicle: Option<PathBuf>,
        /// Gain file (default: the paper's K).
        #[arg(long)]
        gain: Option<PathBuf>,
        /// Where the figures go.
        #[arg(long, default_value = "out")]
        out_dir: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Theorem 1: solve LMI (14) for K = F·G⁻¹ and check the certificate.
    Synth(synth::SynthArgs),
    /// Closed-loop poles, damping ratios and H∞ norms of a gain, passive
    /// against closed loop, with a Bode magnitude plot.
    Analyze {
        /// Gain file (default: the paper's K).
        #[arg(long)]
        gain: Option<PathBuf>,
        /// Vehicle file (default: the paper's vehicle, built in).
        #[arg(long)]
        vehicle: Option<PathBuf>,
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
        model: rig::RigModel,
        /// Force sensor noise, standard deviation in N.
        #[arg(long, default_value_t = 0.0)]
        noise: f64,
        /// Displacement sensor noise, standard deviation in m.
        #[arg(long, default_value_t = 0.0)]
        displacement_noise: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Vehicle file (default: the paper's vehicle, built in).
        #[arg(long)]
        vehicle: Option<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Identify the damper: eq. (1), Bingham and bi-viscous fitted to rig data.
    Fit(fit::FitArgs),
    /// Decode a candump log (default or -L format) through the DBC (built-in
    /// default: the shipped packed dbc/damper-packed.dbc; --dbc for another,
    /// --config for a daemon config's, with the gain each corner runs).
    Decode(decode::DecodeArgs),
    /// Replay a recorded candump log's LVDT frames through the daemon's own
    /// core with the log's timestamps: the setpoints it would send per
    /// corner, compared with the command frames the log holds (exit 1 when
    /// a compared setpoint diverges, unless --gain).
    Replay(replay::ReplayArgs),
    /// Bus and control co-design: per candidate period, the worst-case bus
    /// load of a DBC's schedule, the gain Theorem 1 certifies at that period
    /// and the semi-active comfort on the 30 km/h bump.
    Budget(budget::BudgetArgs),
    /// The full-car scorecard: the paper's K, skyhook and any gain files on
    /// bumps, a pothole and ISO 8608 B and C roads, against the MR damper at
    /// fixed currents 0–1.8 A, with two verdicts per controller.
    ///
    /// Ratios are to the damper at 0 A. Verdict (a): never worse than the soft
    /// damper (rms heave, Wk heave, rms pitch and rms roll at most ×1.000 on
    /// every road). Verdict (b): beyond the fixed-setting front (on no road
    /// is a fixed current at least as good on both Wk heave and max stroke,
    /// on the ISO roads Wk heave and max NDTL). Td = 1 ms with one period of
    /// delay, as over CAN.
    Evaluate(evaluate::EvaluateArgs),
}

fn main() -> ExitCode {
    #[cfg(feature = "man")]
    if let Some(dir) = man::requested() {
        use clap::CommandFactory;
        let extra = man::exit_status(&[
            ("0", "Success."),
            ("1", "Any other failure."),
            ("2", "Invalid input: arguments or files."),
        ]);
        return match man::generate("damper-lab", Cli::command(), "1", &extra, &dir) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!(
                    "damper-lab: writing the man pages into {}: {e}",
                    dir.display()
                );
                ExitCode::from(1)
            }
        };
    }
    let cli: Cli = refusal::parse(serde_json::json!({}));
    let result = match cli.command {
        Command::Sim(args) => sim::sim(args),
        Command::Reproduce {
            vehicle,
            gain,
            out_dir,
            json,
        } => reproduce::run_reproduce(vehicle.as_deref(), gain.as_deref(), &out_dir, json),
        Command::Decode(args) => decode::decode(args),
        Command::Replay(args) => match replay::replay(args) {
            Ok(true) => Ok(()),
            Ok(false) => return ExitCode::from(1),
            Err(e) => Err(e),
        },
        Command::Budget(args) => budget::budget(args),
        Command::Evaluate(args) => evaluate::evaluate(args),
        Command::Synth(args) => synth::synth(args),
        Command::Rig {
            model,
            noise,
            displacement_noise,
            seed,
            vehicle,
            out,
        } => rig::rig(
            model,
            noise,
            displacement_noise,
            seed,
            vehicle.as_deref(),
            &out,
        ),
        Command::Fit(args) => fit::fit(args),
        Command::Analyze {
            gain,
            vehicle,
            td,
            plot,
            json,
        } => analyze::analyze(
            gain.as_deref(),
            vehicle.as_deref(),
            td,
            plot.as_deref(),
            json,
        ),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("damper-lab: {e:#}");
            let input = e.chain().any(|c| {
                c.is::<damper_ecu::files::error::FileError>()
                    || c.is::<damper_ecu::sim::road::RoadError>()
                    || c.is::<InvalidInput>()
                    || c.is::<bounds::OutOfRange>()
            });
            let code = if input { 2 } else { 1 };
            // With --json stdout is one document: the error, unless the
            // subcommand already printed its own account of the failure.
            if refusal::wants_json() && !JSON_PRINTED.load(std::sync::atomic::Ordering::Relaxed) {
                refusal::print_error(&format!("{e:#}"), code, serde_json::json!({}));
            }
            ExitCode::from(code)
        }
    }
}

pub(crate) fn load_gain(
    path: Option<&Path>,
    td: f64,
    vehicle: &Vehicle,
) -> anyhow::Result<GainFile> {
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

/// The vehicle file at `path`, or the paper's vehicle (Tables 1 and 2) when
/// none is given: `config/vehicle.toml` holds the same values and a test pins
/// that they agree.
pub(crate) fn load_vehicle(path: Option<&Path>) -> anyhow::Result<Vehicle> {
    Ok(match path {
        Some(p) => Vehicle::load(p)?,
        None => Vehicle::paper(),
    })
}

/// Set by a subcommand that printed its JSON document before failing, so
/// `main` does not print a second one.
pub(crate) static JSON_PRINTED: std::sync::atomic::AtomicBool =
    std::sync::atomic::AtomicBool::new(false);

/// An argument that is wrong before any work is done (exit status 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(crate) struct InvalidInput(String);

/// Writes `text` to `path` with [`damper_ecu::files::write_atomically`], so
/// a gain file is never seen half written (mode 0666 less the umask, as any
/// file the tool writes: a gain, a vehicle or a fit is read by others).
pub(crate) fn write_atomically(path: &Path, text: &str) -> anyhow::Result<()> {
    damper_ecu::files::write_atomically(path, text.as_bytes(), 0o666)
        .with_context(|| format!("writing {}", path.display()))
}
