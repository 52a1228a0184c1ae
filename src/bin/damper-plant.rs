//! damper-plant: the emulated vehicle on a CAN bus. Quarter car and MR damper
//! per corner (the physics of `damper-lab sim`), or with `--full-car` one
//! 7-DOF car whose four corners are the config's four (the physics of
//! `damper-lab sim --full-car`), publishing LVDT frames and applying the
//! daemon's current setpoints, with fault injection.
//!
//! Exit codes: 0 run complete; 2 invalid arguments or configuration; 1 bus failure.
#![deny(unsafe_code)] // as the library: no unsafe outside its named blocks

use anyhow::Context;
use clap::Parser;
use damper_ecu::core::secured_bus::SecuredBus;
use damper_ecu::files::config::LoadedConfig;
use damper_ecu::files::secoc::End;
use damper_ecu::shell::freshness::FreshnessKeeper;
use damper_ecu::sim::emulator::FaultPlan;
use damper_ecu::sim::plant_run::{
    build_plant, AuthenticatedMessage, PlantOptions, PlantRoad, PlantRunReport, RunTiming,
};
#[path = "common/bounds.rs"]
mod bounds;
#[path = "common/bus.rs"]
mod bus;
#[cfg(feature = "man")]
#[path = "common/man.rs"]
mod man;
#[path = "common/refusal.rs"]
mod refusal;
#[path = "common/scenario.rs"]
mod scenario;
use damper_ecu::model::full_car::FullCarParams;
use damper_ecu::shell::can::SocketCanBus;
use damper_ecu::shell::plant::{run_plant, Pacing};
use damper_ecu::sim::bus_link::{ModelledBus, PlantOnBus};
use damper_ecu::sim::emulator::EmulatorError;
use scenario::{FullCarArgs, ScenarioArgs};
use serde_json::json;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "Emulated vehicle (quarter cars or the full car) answering damper setpoints with LVDT frames"
)]
struct Args {
    /// The daemon's configuration: interface, DBC, vehicle and corner messages.
    #[arg(long, default_value = "config/damper-ecu.toml")]
    config: PathBuf,
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// --full-car, --side, --pothole: one 7-DOF car on two road tracks, its
    /// corners FL, FR, RL, RR the config's four (by name), instead of
    /// independent quarter cars on one road.
    #[command(flatten)]
    full_car: FullCarArgs,
    /// Number of corners to emulate (the first N of the config; default 1,
    /// and 4 with --full-car, which needs exactly 4).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=4))]
    corners: Option<u8>,
    /// Step when the setpoints for the last frames arrive (default).
    #[arg(long, conflicts_with = "realtime")]
    lockstep: bool,
    /// Step in real time at Td: absolute deadlines on the monotonic clock, a missed one counted as an overrun.
    #[arg(long)]
    realtime: bool,
    /// Lockstep: how long to wait for a setpoint before stepping anyway.
    #[arg(long, default_value_t = 200.0)]
    reply_timeout_ms: f64,
    /// First-order coil current response, ms (0: instantaneous).
    #[arg(long, default_value_t = 0.0)]
    current_lag_ms: f64,
    /// RK4 sub-steps per control period.
    #[arg(long, default_value_t = 4)]
    substeps: usize,
    /// Fault: probability of dropping an LVDT frame.
    #[arg(long, default_value_t = 0.0)]
    drop_rate: f64,
    /// Fault: no LVDT frames in START:END (s).
    #[arg(long, value_parser = parse_window)]
    silence: Option<(f64, f64)>,
    /// Fault: probability of a wrong CRC.
    #[arg(long, default_value_t = 0.0)]
    corrupt_crc_rate: f64,
    /// Fault: counter frozen in START:END (s).
    #[arg(long, value_parser = parse_window)]
    freeze_counter: Option<(f64, f64)>,
    /// Fault: Gaussian deflection noise, m (standard deviation).
    #[arg(long, default_value_t = 0.0)]
    noise_m: f64,
    /// Fault: extra deflection quantisation, m.
    #[arg(long)]
    quantise_m: Option<f64>,
    #[arg(long, default_value_t = 1)]
    fault_seed: u64,
    /// The damper drivers' own fallback: after this long without a valid
    /// setpoint (default: 5 control periods) each drives
    /// --driver-fallback-current-a, as a real driver does when the ECU dies.
    #[arg(long)]
    command_timeout_ms: Option<f64>,
    /// The drivers' own safe current, A (default: the config's fail-safe current).
    #[arg(long)]
    driver_fallback_current_a: Option<f64>,
    /// Model the bus at this nominal bit rate, bit/s: every frame, the
    /// plant's and the daemon's, is delivered when a real bus would deliver
    /// it (lowest id wins, worst-case length), in lockstep and in real time.
    /// Without it the bus is ideal (vcan's: no bit time).
    #[arg(long)]
    bitrate: Option<f64>,
    /// CAN FD data-phase bit rate, bit/s, with --bitrate (frames over 8
    /// bytes are sent with bit-rate switch); default: the config's `[bus]
    /// data_bitrate`, if any.
    #[arg(long, requires = "bitrate")]
    data_bitrate: Option<f64>,
    /// With a config that authenticates messages ([secoc]): the emulated
    /// vehicle's own freshness state (its trip counter, raised at every
    /// start, and the latest command accepted), created if missing. The
    /// keys are the config's key file.
    #[arg(long)]
    freshness_state: Option<PathBuf>,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// Write the observed trace as CSV (the first corner's; with --full-car
    /// the car's, all four corners).
    #[arg(long)]
    csv: Option<PathBuf>,
}

fn parse_window(text: &str) -> Result<(f64, f64), String> {
    let (a, b) = text
        .split_once(':')
        .ok_or("expected START:END in seconds")?;
    let (a, b): (f64, f64) = (
        a.parse().map_err(|_| "bad START")?,
        b.parse().map_err(|_| "bad END")?,
    );
    if !(b > a && a >= 0.0) {
        return Err("need 0 <= START < END".into());
    }
    Ok((a, b))
}

fn main() -> ExitCode {
    #[cfg(feature = "man")]
    if let Some(dir) = man::requested() {
        use clap::CommandFactory;
        let extra = man::exit_status(&[
            ("0", "The run is complete."),
            ("1", "A bus failure."),
            ("2", "Invalid arguments or configuration."),
        ]);
        return match man::generate("damper-plant", Args::command(), "1", &extra, &dir) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!(
                    "damper-plant: writing the man pages into {}: {e}",
                    dir.display()
                );
                ExitCode::from(1)
            }
        };
    }
    let args: Args = refusal::parse(json!({}));
    let config = match LoadedConfig::load_for_service(&args.config) {
        Ok(c) => c,
        Err(e) => {
            return refuse(2, format!("invalid configuration: {e}"));
        }
    };
    let scenario = args.scenario.scenario();
    let vehicle = if args.full_car.full_car {
        let params = FullCarParams::from_vehicle(&config.vehicle);
        scenario
            .build_full_car(&params, args.full_car.road())
            .map(|s| {
                let (tracks, name, side) = (s.tracks, s.road, args.full_car.road().side);
                (PlantRoad::FullCar { tracks, name, side }, s.duration_s)
            })
    } else {
        scenario
            .build()
            .map(|(road, duration)| (PlantRoad::Quarter(road), duration))
    };
    let (road, duration) = match vehicle {
        Ok(r) => r,
        Err(e) => {
            return refuse(2, format!("{e}"));
        }
    };
    if let Err(e) = check_options(&args, &config, duration) {
        return refuse(2, format!("{e}"));
    }
    let corners = args
        .corners
        .unwrap_or(if args.full_car.full_car { 4 } else { 1 }) as usize;
    if corners > config.settings.corners.len() {
        return refuse(
            2,
            format!(
                "--corners {corners} but the config has {}",
                config.settings.corners.len()
            ),
        );
    }
    if args.full_car.full_car && (corners != 4 || config.settings.corners.len() != 4) {
        return refuse(
            2,
            format!(
                "{} (the config has {}{})",
                EmulatorError::FullCarCorners(corners.min(config.settings.corners.len())),
                config.settings.corners.len(),
                if args.corners.is_some() {
                    format!(", --corners {corners}")
                } else {
                    String::new()
                }
            ),
        );
    }
    if config.secoc.is_some() {
        damper_ecu::shell::freshness::keep_keys_out_of_core_dumps();
    }
    let security = match start_security(&args, &config) {
        Ok(security) => security,
        Err(e) => return refuse(2, e),
    };
    match run(&args, &config, road, duration, corners, security) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => refuse(1, format!("{e:#}")),
    }
}

/// Every numeric option within the range the emulator can run with.
fn check_options(
    args: &Args,
    config: &LoadedConfig,
    duration: f64,
) -> Result<(), bounds::OutOfRange> {
    use bounds::*;
    within("--drop-rate", args.drop_rate, 0.0, 1.0)?;
    within("--corrupt-crc-rate", args.corrupt_crc_rate, 0.0, 1.0)?;
    within("--noise-m", args.noise_m, 0.0, 0.1)?;
    if let Some(q) = args.quantise_m {
        above("--quantise-m", q, 0.0, 0.1)?;
    }
    above("--reply-timeout-ms", args.reply_timeout_ms, 0.0, 60_000.0)?;
    within("--current-lag-ms", args.current_lag_ms, 0.0, 1000.0)?;
    count("--substeps", args.substeps as u64, 1, 64)?;
    window("--silence", args.silence, duration)?;
    window("--freeze-counter", args.freeze_counter, duration)?;
    bus::bitrates(args.bitrate, args.data_bitrate, config)?;
    if let Some(t) = args.command_timeout_ms {
        above("--command-timeout-ms", t, 0.0, 60_000.0)?;
    }
    if let Some(i) = args.driver_fallback_current_a {
        within(
            "--driver-fallback-current-a",
            i,
            0.0,
            config.vehicle.damper.max_current_a,
        )?;
    }
    Ok(())
}

/// The error on stderr and, with --json, as the JSON document on stdout.
fn refuse(code: u8, message: String) -> ExitCode {
    eprintln!("damper-plant: {message}");
    if refusal::wants_json() {
        refusal::print_error(&message, code, json!({}));
    }
    ExitCode::from(code)
}

/// The vehicle's end of the authentication, with `[secoc]`: its trip raised
/// and stored before its first LVDT frame (the keys were read with the
/// config).
fn start_security(
    args: &Args,
    config: &LoadedConfig,
) -> Result<Option<(FreshnessKeeper, SecuredBus)>, String> {
    let (Some(secoc), Some(keys)) = (&config.secoc, &config.keys) else {
        return Ok(None);
    };
    let path = args.freshness_state.as_ref().ok_or(
        "the config authenticates messages ([secoc]): give --freshness-state FILE, the emulated vehicle's own freshness state",
    )?;
    let (keeper, state) = FreshnessKeeper::start(path, secoc.store_interval, Duration::ZERO)
        .map_err(|e| e.to_string())?;
    Ok(Some((keeper, secoc.build(End::Vehicle, keys, &state))))
}

fn run(
    args: &Args,
    config: &LoadedConfig,
    road: PlantRoad,
    duration: f64,
    corners: usize,
    security: Option<(FreshnessKeeper, SecuredBus)>,
) -> anyhow::Result<()> {
    let td = config.settings.period;
    let full_car_road = match &road {
        PlantRoad::FullCar { name, side, .. } => Some((*name, *side)),
        PlantRoad::Quarter(_) => None,
    };
    let options = PlantOptions {
        substeps: args.substeps,
        current_lag_s: (args.current_lag_ms > 0.0).then_some(args.current_lag_ms / 1000.0),
        faults: FaultPlan {
            drop_rate: args.drop_rate,
            silence_s: args.silence,
            corrupt_crc_rate: args.corrupt_crc_rate,
            freeze_counter_s: args.freeze_counter,
            deflection_noise_m: args.noise_m,
            deflection_quantisation_m: args.quantise_m,
            seed: args.fault_seed,
        },
        command_timeout_s: args.command_timeout_ms.map(|ms| ms / 1000.0),
        driver_fallback_current_a: args.driver_fallback_current_a,
    };
    let (plant, chosen) = build_plant(config, road, corners, &options)?;
    let steps = (duration / td.as_secs_f64()).round() as usize;
    let rates = bus::bitrates(args.bitrate, args.data_bitrate, config)?;
    // Frames over 8 bytes exist only with the config's data_bitrate.
    let fd = config.uses_fd();
    let mut link = PlantOnBus::new(plant, ModelledBus::new(rates), td.as_nanos() as u64);
    let keeper = match security {
        Some((keeper, secured)) => {
            link = link.with_security(secured);
            Some(keeper)
        }
        None => None,
    };
    let pacing = if args.realtime {
        Pacing::Realtime
    } else {
        Pacing::Lockstep {
            reply_timeout: Duration::from_secs_f64(args.reply_timeout_ms / 1000.0),
        }
    };
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let started = std::time::Instant::now();
    runtime.block_on(async {
        // The daemon's frames: its setpoints, and its status, which takes
        // bus time on the modelled bus too.
        let mut cmd_ids: Vec<u32> = chosen.iter().map(|c| c.command.id).collect();
        cmd_ids.extend(config.settings.status.map(|s| s.id));
        cmd_ids.sort_unstable();
        cmd_ids.dedup();
        let bus = SocketCanBus::open_kind(config.file.interface.get_ref(), Some(&cmd_ids), fd)
            .with_context(|| format!("opening {}", config.file.interface.get_ref()))?;
        run_plant(&bus, &mut link, steps, pacing, td)
            .await
            .context("CAN bus")
    })?;
    let timing = RunTiming {
        duration_s: duration,
        pacing: if args.realtime {
            "realtime"
        } else {
            "lockstep"
        },
        wall_s: started.elapsed().as_secs_f64(),
    };
    let bus_load = link
        .bus
        .figures(link.step_start_ns(), |id| config.message_name(id));
    if let Some(keeper) = keeper {
        keeper
            .stop(link.secured())
            .context("storing the freshness state")?;
    }
    let secoc = AuthenticatedMessage::all(link.secured(), config);
    let plant = link.plant;
    let mut report = PlantRunReport::new(
        &plant,
        &chosen,
        &args.scenario.scenario(),
        full_car_road,
        timing,
        bus_load,
        td.as_secs_f64(),
    );
    report.secoc = secoc;
    if let Some(path) = &args.csv {
        let file =
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut out = std::io::BufWriter::new(file);
        match (plant.full_car(), plant.quarter_car_traces()) {
            (Some(car), _) => car.trace.write_csv(&mut out)?,
            (None, Some(traces)) => traces[0].write_csv(&mut out)?,
            (None, None) => {}
        }
    }
    if args.json {
        // Through a JSON value, whose keys are in order: the object is the
        // one this tool has always printed.
        println!("{}", serde_json::to_value(&report)?);
    } else {
        println!("{report}");
    }
    Ok(())
}
