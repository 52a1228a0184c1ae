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
use damper_ecu::files::config::LoadedConfig;
use damper_ecu::sim::emulator::{DriverFallback, FaultPlan, PlantEmulator};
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
use damper_ecu::core::ecu::CornerConfig;
use damper_ecu::model::full_car::FullCarParams;
use damper_ecu::shell::can::SocketCanBus;
use damper_ecu::shell::plant::{run_plant, Pacing};
use damper_ecu::sim::bus_link::{ModelledBus, PlantOnBus};
use damper_ecu::sim::emulator::EmulatorError;
use damper_ecu::sim::full_car::{FullCar, FullCarSummary, RoadTracks};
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
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// Write the observed trace as CSV (the first corner's; with --full-car
    /// the car's, all four corners).
    #[arg(long)]
    csv: Option<PathBuf>,
}

/// The road the emulated vehicle drives: one track for the quarter cars, two
/// (and the road's name) for the full car.
enum Road {
    Quarter(damper_ecu::sim::road::Road),
    FullCar(RoadTracks, &'static str),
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
    let config = match LoadedConfig::load(&args.config) {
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
            .map(|s| (Road::FullCar(s.tracks, s.road), s.duration_s))
    } else {
        scenario
            .build()
            .map(|(road, duration)| (Road::Quarter(road), duration))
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
    match run(&args, &config, road, duration, corners) {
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

fn run(
    args: &Args,
    config: &LoadedConfig,
    road: Road,
    duration: f64,
    corners: usize,
) -> anyhow::Result<()> {
    let td = config.settings.period;
    // The full car's corners are FL, FR, RL, RR by the config's names (its
    // `position`), whatever order the [[corner]] tables come in, so that the
    // front-left physics answers on LVDT_FL; quarter cars are the first N.
    let mut cfgs: Vec<&CornerConfig> = config.settings.corners.iter().take(corners).collect();
    if matches!(road, Road::FullCar(..)) {
        cfgs.sort_by_key(|c| c.position);
    }
    let layouts: Vec<_> = cfgs.iter().map(|c| (c.lvdt, c.command)).collect();
    let faults = FaultPlan {
        drop_rate: args.drop_rate,
        silence_s: args.silence,
        corrupt_crc_rate: args.corrupt_crc_rate,
        freeze_counter_s: args.freeze_counter,
        deflection_noise_m: args.noise_m,
        deflection_quantisation_m: args.quantise_m,
        seed: args.fault_seed,
    };
    let lag = (args.current_lag_ms > 0.0).then_some(args.current_lag_ms / 1000.0);
    let road_name = match &road {
        Road::Quarter(_) => args.scenario.scenario().scenario.name(),
        Road::FullCar(_, name) => name,
    };
    let mut plant = match road {
        Road::Quarter(road) => PlantEmulator::new(
            &config.vehicle,
            road,
            &layouts,
            td.as_secs_f64(),
            args.substeps,
            lag,
            faults,
        ),
        Road::FullCar(tracks, _) => PlantEmulator::new_full_car(
            FullCar::from_vehicle(&config.vehicle),
            tracks,
            &layouts,
            td.as_secs_f64(),
            args.substeps,
            lag,
            faults,
        )?,
    };
    plant.driver = Some(DriverFallback {
        command_timeout_s: args
            .command_timeout_ms
            .map_or(5.0 * td.as_secs_f64(), |ms| ms / 1000.0),
        fallback_current_a: args
            .driver_fallback_current_a
            .unwrap_or(config.settings.fail_safe_current_a),
    });
    let steps = (duration / td.as_secs_f64()).round() as usize;
    let rates = bus::bitrates(args.bitrate, args.data_bitrate, config)?;
    // Frames over 8 bytes exist only with the config's data_bitrate.
    let fd = config.uses_fd();
    let mut link = PlantOnBus::new(plant, ModelledBus::new(rates), td.as_nanos() as u64);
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
        let mut cmd_ids: Vec<u32> = layouts.iter().map(|(_, c)| c.id).collect();
        cmd_ids.extend(config.settings.status.map(|s| s.id));
        cmd_ids.sort_unstable();
        cmd_ids.dedup();
        let bus = SocketCanBus::open_kind(config.file.interface.get_ref(), Some(&cmd_ids), fd)
            .with_context(|| format!("opening {}", config.file.interface.get_ref()))?;
        run_plant(&bus, &mut link, steps, pacing, td)
            .await
            .context("CAN bus")
    })?;
    let wall_s = started.elapsed().as_secs_f64();
    let bus_load = link
        .bus
        .figures(link.step_start_ns(), |id| config.message_name(id));
    let plant = link.plant;
    let pacing_name = if args.realtime {
        "realtime"
    } else {
        "lockstep"
    };
    let fs = 1.0 / td.as_secs_f64();
    let b = &plant.figures;
    let bus_line = format!(
        "  bus: {} LVDT sent ({} dropped, {} bad CRC, {} frozen counter), {} setpoints ({} fail-safe, {} bad), {} late, {} missing, {} overruns",
        b.frames_sent, b.frames_dropped, b.frames_corrupted, b.frames_counter_frozen, b.setpoints_received, b.fail_safe_setpoints, b.bad_setpoints, b.late, b.missing, b.overruns
    );
    let bus_line = match &bus_load {
        None => bus_line,
        Some(load) => format!("{bus_line}\n  {}", load.to_string().replace('\n', "\n  ")),
    };
    let drivers_line = (b.driver_fallback_events > 0).then(|| format!(
        "  drivers: fell back to their own safe current {} time(s), {} step(s) in fallback, longest setpoint gap {:.3} s",
        b.driver_fallback_events, b.driver_fallback_steps, b.worst_setpoint_gap_s
    ));
    let create = |path: &PathBuf| -> anyhow::Result<std::io::BufWriter<std::fs::File>> {
        Ok(std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
        ))
    };
    let scenario = args.scenario.scenario();
    // The fields every run reports; the full car adds its road's.
    let summary_of = |metrics: serde_json::Value,
                      per_corner: serde_json::Map<String, serde_json::Value>| {
        json!({
            "scenario": scenario.scenario,
            "speed_kmh": scenario.speed_kmh(),
            "duration_s": duration,
            "td_s": td.as_secs_f64(),
            "pacing": pacing_name,
            "corners": cfgs.len(),
            "wall_s": wall_s,
            "metrics": metrics,
            "per_corner": per_corner,
            "bus": bus::bus_json(&plant.figures, bus_load.as_ref()),
        })
    };
    let summary = if let Some(car) = plant.full_car() {
        let m = FullCarSummary::from(car.metrics());
        if let Some(path) = &args.csv {
            car.trace.write_csv(&mut create(path)?)?;
        }
        let per_corner: serde_json::Map<String, serde_json::Value> = cfgs
            .iter()
            .enumerate()
            .map(|(i, cfg)| {
                (
                    cfg.name.to_string(),
                    json!({
                        "max_deflection": m.per_corner.max_deflection[i],
                        "max_ndtl": m.per_corner.max_ndtl[i],
                    }),
                )
            })
            .collect();
        if !args.json {
            println!(
                "damper-plant: full car, {road_name} ({} track{}), {:.0} km/h, {duration} s, {pacing_name} in {wall_s:.1} s wall",
                args.full_car.road().side.name(),
                if args.full_car.road().side == damper_ecu::sim::full_car::Side::Both { "s" } else { "" },
                scenario.speed_kmh(),
            );
            println!(
                "  observed: rms heave {:.4} m/s² (Wk {:.4}), rms pitch {:.4} rad/s², rms roll {:.4} rad/s², max deflection {:.4} m, max |NDTL| {:.3}, coil {:.2} W",
                m.rms_heave_accel, m.wk_rms_heave_accel, m.rms_pitch_accel, m.rms_roll_accel, m.max_deflection, m.max_ndtl, m.coil_power_w
            );
        }
        let mut summary = summary_of(json!(m), per_corner);
        summary["full_car"] = json!(true);
        summary["road"] = json!(road_name);
        summary["side"] = json!(args.full_car.road().side.name());
        summary
    } else {
        let traces = plant.quarter_car_traces().expect("quarter cars");
        let per_corner: serde_json::Map<String, serde_json::Value> = traces
            .iter()
            .zip(&cfgs)
            .map(|(t, cfg)| {
                (
                    cfg.name.to_string(),
                    serde_json::to_value(t.metrics(fs)).expect("metrics serialise"),
                )
            })
            .collect();
        let first = traces[0].metrics(fs);
        if let Some(path) = &args.csv {
            traces[0].write_csv(&mut create(path)?)?;
        }
        if !args.json {
            println!(
                "damper-plant: {} {:.0} km/h, {duration} s, {} corner(s), {pacing_name} in {wall_s:.1} s wall",
                scenario.scenario.name(),
                scenario.speed_kmh(),
                cfgs.len(),
            );
            println!("  observed (FL): rms accel {:.3} m/s², rms deflection {:.4} m, max deflection {:.4} m, max |NDTL| {:.3}", first.rms_accel, first.rms_deflection, first.max_deflection, first.max_ndtl);
        }
        summary_of(json!(first), per_corner)
    };
    if args.json {
        println!("{summary}");
    } else {
        println!("{bus_line}");
        if let Some(line) = drivers_line {
            println!("{line}");
        }
    }
    Ok(())
}
