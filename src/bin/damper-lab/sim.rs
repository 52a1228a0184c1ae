//! `damper-lab sim`: the suspensions compared on one road.

use crate::scenario::{FullCarArgs, ScenarioArgs};
use crate::{load_gain, load_vehicle};
use anyhow::Context;
use damper_ecu::offline::lab::{compare, suspensions};
use damper_ecu::sim::{Quantisation, SimConfig};
use serde_json::json;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub(crate) struct SimArgs {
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
    /// Vehicle file (default: the paper's vehicle, Tables 1 and 2, built in).
    #[arg(long)]
    vehicle: Option<PathBuf>,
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
    /// Six panels of Figures 10/11 (.png or .svg); with --full-car, heave,
    /// pitch and roll acceleration, passive against semi-active.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// --full-car, --side, --pothole: the 7-DOF full car on two tracks.
    #[command(flatten)]
    full_car: FullCarArgs,
    /// Run the daemon's configuration FILE (its DBC layout, corners, gain,
    /// limits and timing) in-process behind quarter cars, as `damper-plant`
    /// runs it over vcan: the same emulator, the same ECU core, and with
    /// --bitrate the same bus model, so the two can be compared. Reports
    /// the configured controller; the other options of the comparison
    /// (--gain, --skyhook, --delay-steps, --can-quantisation) do not apply.
    /// With --full-car: the full car behind the four corners, each running
    /// its configured gain (shared, per axle or its own), and the same car
    /// with every corner at the config's passive_current_a (default 0 A),
    /// reported as `semi_active` and `passive`.
    #[arg(long, value_name = "FILE")]
    layout: Option<PathBuf>,
    /// With --layout: corners to emulate (the first N of the config; default all).
    #[arg(long, requires = "layout", value_parser = clap::value_parser!(u8).range(1..=4))]
    corners: Option<u8>,
    /// With --layout: model the bus at this nominal bit rate, bit/s (every
    /// frame delivered when a real bus would: lowest id first, worst-case
    /// length). Without it the bus is ideal.
    #[arg(long, requires = "layout")]
    bitrate: Option<f64>,
    /// With --bitrate: the CAN FD data-phase bit rate, bit/s.
    #[arg(long, requires = "bitrate")]
    data_bitrate: Option<f64>,
}

/// The resolution of dbc/damper.dbc (10 µm, 0.1 mm/s, 1 mA) with
/// --can-quantisation, none without.
fn quantisation(can: bool) -> Quantisation {
    if can {
        Quantisation::PER_CORNER_DBC
    } else {
        Quantisation::default()
    }
}

/// Longest run, in control periods: `sim` holds every trace in memory (the
/// metrics' spectra are of the whole run, the CSV and the plot are of every
/// sample), about 250 to 450 bytes per period (three suspensions, four
/// corners with --layout, the full car with --plot), so at most a few
/// hundred MB. 600 s at the usual 1 ms; shorter at a shorter period.
pub(crate) const MAX_SIM_PERIODS: f64 = 600_000.0;

/// Refuses (exit 2) a run of `duration_s` at period `td_s` longer than
/// [`MAX_SIM_PERIODS`], naming what set the duration: `--duration`, or the
/// road CSV's span when no duration is given.
fn bounded_run(
    scenario: &crate::scenario::ScenarioArgs,
    duration_s: f64,
    road_span_s: Option<f64>,
    td_s: f64,
) -> anyhow::Result<()> {
    let periods = (duration_s / td_s).round();
    // NaN and negative durations are the scenario's to refuse.
    if periods.is_nan() || periods <= MAX_SIM_PERIODS {
        return Ok(());
    }
    let longest = MAX_SIM_PERIODS * td_s;
    let what = match (scenario.duration, road_span_s, &scenario.road_csv) {
        (None, Some(span), Some(csv)) => format!(
            "--road-csv {}: the road spans {span} s and no --duration is given",
            csv.display()
        ),
        _ => format!("--duration {duration_s}: {periods} control periods at Td = {td_s} s"),
    };
    Err(crate::InvalidInput(format!(
        "{what}; sim runs at most {MAX_SIM_PERIODS} control periods, {longest} s at Td = {td_s} s \
         (it holds the whole run in memory): give --duration {longest} or less"
    ))
    .into())
}

/// The span of `road` when it is a sampled one (ISO 8608 or a CSV).
fn road_span_s(road: &damper_ecu::sim::road::Road) -> Option<f64> {
    match road {
        damper_ecu::sim::road::Road::Sampled(r) => Some(r.duration_s()),
        damper_ecu::sim::road::Road::Bump(_) => None,
    }
}

pub(crate) fn sim(args: SimArgs) -> anyhow::Result<()> {
    use crate::bounds::*;
    above("--td", args.td, 1e-4 - 1e-12, 0.1)?;
    count("--substeps", args.substeps as u64, 1, 64)?;
    count("--delay-steps", args.delay_steps as u64, 0, 1000)?;
    if let Some(lag) = args.current_lag_ms {
        within("--current-lag-ms", lag, 0.0, 1000.0)?;
    }
    if let Some(c) = args.skyhook {
        within("--skyhook", c, 0.0, 1e6)?;
    }
    if let Some(layout) = &args.layout {
        if args.full_car.full_car {
            return sim_full_car_layout(&args, layout);
        }
        return sim_layout(&args, layout);
    }
    // Before the road is built: an ISO 8608 road is generated for the
    // whole duration.
    if let Some(d) = args.scenario.duration {
        bounded_run(&args.scenario, d, None, args.td)?;
    }
    if args.full_car.full_car {
        return sim_full_car(&args);
    }
    let vehicle = load_vehicle(args.vehicle.as_deref())?;
    let gain = load_gain(args.gain.as_deref(), args.td, &vehicle)?;
    let scenario = args.scenario.scenario();
    let (road, duration) = scenario.build()?;
    bounded_run(&args.scenario, duration, road_span_s(&road), args.td)?;
    let cfg = SimConfig {
        td_s: args.td,
        substeps: args.substeps,
        duration_s: duration,
        actuation_delay_steps: args.delay_steps,
        quantisation: quantisation(args.can_quantisation),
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
            &format!("{:?} {} km/h", scenario.scenario, scenario.speed_kmh()),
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
            json!({"scenario": scenario.scenario, "speed_kmh": scenario.speed_kmh(), "duration_s": duration, "td_s": args.td, "results": results})
        );
    } else {
        println!(
            "{:?} at {} km/h, {duration} s, Td = {} s, K = [{}, {}] ({})",
            scenario.scenario,
            scenario.speed_kmh(),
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
pub(crate) fn plot(
    path: &Path,
    title: &str,
    runs: &[damper_ecu::offline::lab::Run],
    fs: f64,
) -> anyhow::Result<()> {
    let traces: Vec<(&str, &damper_ecu::sim::Trace)> =
        runs.iter().map(|r| (r.name, &r.trace)).collect();
    damper_ecu::offline::plot::six_panels(path, title, &traces, fs)
        .map_err(|e| anyhow::anyhow!("plot {}: {e}", path.display()))
}

#[cfg(feature = "plot")]
fn plot_full_car(
    path: &Path,
    title: &str,
    traces: &[(&str, &damper_ecu::sim::full_car::FullCarTrace)],
) -> anyhow::Result<()> {
    damper_ecu::offline::plot::full_car_accelerations(path, title, traces)
        .map_err(|e| anyhow::anyhow!("plot {}: {e}", path.display()))
}

#[cfg(not(feature = "plot"))]
fn plot_full_car(
    _: &Path,
    _: &str,
    _: &[(&str, &damper_ecu::sim::full_car::FullCarTrace)],
) -> anyhow::Result<()> {
    anyhow::bail!("built without the `plot` feature")
}

#[cfg(not(feature = "plot"))]
pub(crate) fn plot(
    _: &Path,
    _: &str,
    _: &[damper_ecu::offline::lab::Run],
    _: f64,
) -> anyhow::Result<()> {
    bail!("built without the `plot` feature")
}

/// `damper-lab sim --full-car`: the three suspensions on the full car.
fn sim_full_car(args: &SimArgs) -> anyhow::Result<()> {
    use damper_ecu::model::full_car::FullCarParams;
    use damper_ecu::sim::full_car::{simulate_full_car, FullCarSimOptions, FullCarSummary, Side};
    let vehicle = load_vehicle(args.vehicle.as_deref())?;
    let gain = load_gain(args.gain.as_deref(), args.td, &vehicle)?;
    let params = FullCarParams::from_vehicle(&vehicle);
    let scenario = args.scenario.scenario();
    let road = args.full_car.road();
    let side = road.side;
    let built = scenario.build_full_car(&params, road)?;
    let (tracks, duration, road_name) = (&built.tracks, built.duration_s, built.road);
    bounded_run(&args.scenario, duration, None, args.td)?;
    let options = FullCarSimOptions {
        substeps: args.substeps,
        actuation_delay_steps: args.delay_steps.max(1),
        keep_trace: args.plot.is_some(),
        quantisation: quantisation(args.can_quantisation),
        current_time_constant_s: args.current_lag_ms.map(|ms| ms / 1000.0),
    };
    let mut traces = Vec::new();
    let mut results = serde_json::Map::new();
    let mut rows = Vec::new();
    for controller in suspensions(&vehicle, gain.gain(), None) {
        let r = simulate_full_car(
            &params,
            &vehicle.damper,
            tracks,
            &[controller; 4],
            args.td,
            duration,
            &options,
        );
        let m = r.metrics;
        let summary = FullCarSummary::from(m);
        results.insert(
            controller.name().to_string(),
            serde_json::to_value(summary).expect("summary serialises"),
        );
        rows.push((
            controller.name(),
            m,
            summary.max_deflection,
            summary.max_ndtl,
        ));
        if let Some(trace) = r.trace {
            traces.push((controller.name(), trace));
        }
    }
    if let Some(path) = &args.plot {
        // Passive against semi-active: the pair the CAN loop compares.
        let shown: Vec<_> = traces
            .iter()
            .filter(|(name, _)| *name != "active")
            .map(|(name, t)| (*name, t))
            .collect();
        plot_full_car(
            path,
            &format!(
                "full car, {road_name} ({} track{}), {:.0} km/h",
                side.name(),
                if side == Side::Both { "s" } else { "" },
                scenario.speed_kmh()
            ),
            &shown,
        )?;
    }
    if args.json {
        println!(
            "{}",
            json!({"full_car": true, "road": road_name, "side": side.name(),
                   "speed_kmh": scenario.speed_kmh(), "duration_s": duration, "td_s": args.td, "results": results})
        );
        return Ok(());
    }
    println!(
        "full car (7 DOF), {road_name} ({:?} track{}), {:.0} km/h, {duration} s, Td = {} s, quarter-car K at each corner",
        side,
        if side == Side::Both { "s" } else { "" },
        scenario.speed_kmh(),
        args.td
    );
    print_full_car_table(&rows, true);
    println!("(m/s², rad/s², m; powers are means over the run: coil i²·R of the four dampers, actuator |F·v| and its supplied part)");
    Ok(())
}

/// `damper-lab sim --layout`: the daemon's configuration in-process behind
/// quarter cars on the scenario's road, over the ideal or the modelled bus.
fn sim_layout(args: &SimArgs, layout: &Path) -> anyhow::Result<()> {
    use damper_ecu::files::config::LoadedConfig;
    use damper_ecu::sim::bus_link::{quarter_cars_on_bus, run_with_ecu_core, ModelledBus};
    if args.gain.is_some()
        || args.skyhook.is_some()
        || args.delay_steps != 0
        || args.can_quantisation
    {
        anyhow::bail!("--layout runs the configuration's own controller: --gain, --skyhook, --delay-steps and --can-quantisation do not apply");
    }
    // An overloaded schedule is what one may want to study here: the bus
    // budget is reported, not enforced.
    let config = LoadedConfig::load_without_bus_check(layout)?;
    let rates = crate::bus::bitrates(args.bitrate, args.data_bitrate, &config)?;
    let td = config.settings.period;
    let corners = args
        .corners
        .map_or(config.settings.corners.len(), usize::from);
    if corners > config.settings.corners.len() {
        anyhow::bail!(
            "--corners {corners} but {} has {}",
            layout.display(),
            config.settings.corners.len()
        );
    }
    let td_s = td.as_secs_f64();
    if let Some(d) = args.scenario.duration {
        bounded_run(&args.scenario, d, None, td_s)?;
    }
    let scenario = args.scenario.scenario();
    let (road, duration) = scenario.build()?;
    bounded_run(&args.scenario, duration, road_span_s(&road), td_s)?;
    let mut link = quarter_cars_on_bus(
        &config.vehicle,
        &config.settings,
        road,
        corners,
        args.substeps,
        args.current_lag_ms
            .filter(|ms| *ms > 0.0)
            .map(|ms| ms / 1000.0),
        ModelledBus::new(rates),
    );
    let steps = (duration / td.as_secs_f64()).round() as u64;
    // The core serves the emulated corners only: a corner configured but
    // not emulated would hold a shared command message up.
    let mut settings = config.settings.clone();
    settings.corners.truncate(corners);
    run_with_ecu_core(&mut link, settings, steps);
    let bus_load = link
        .bus
        .figures(link.step_start_ns(), |id| config.message_name(id));
    let fs = 1.0 / td.as_secs_f64();
    let traces = link.plant.quarter_car_traces().expect("quarter cars");
    let first = traces[0].metrics(fs);
    let per_corner: serde_json::Map<String, serde_json::Value> = traces
        .iter()
        .zip(&config.settings.corners)
        .map(|(t, c)| {
            (
                c.name.to_string(),
                serde_json::to_value(t.metrics(fs)).expect("metrics"),
            )
        })
        .collect();
    if let Some(out) = &args.csv {
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(out).with_context(|| format!("creating {}", out.display()))?,
        );
        traces[0].write_csv(&mut f)?;
    }
    let figures = link.plant.figures;
    if args.json {
        let bus = crate::bus::bus_json(&figures, bus_load.as_ref());
        println!(
            "{}",
            json!({
                "scenario": scenario.scenario,
                "speed_kmh": scenario.speed_kmh(),
                "duration_s": duration,
                "td_s": td.as_secs_f64(),
                "layout": layout,
                "controller": config.file.controller,
                "corners": corners,
                "metrics": first,
                "per_corner": per_corner,
                "bus": bus,
            })
        );
    } else {
        println!(
            "{:?} at {} km/h, {duration} s, {} ({} corner(s), {}), Td = {} s, in-process ECU core",
            scenario.scenario,
            scenario.speed_kmh(),
            layout.display(),
            corners,
            config.file.controller,
            td.as_secs_f64()
        );
        println!(
            "  FL: rms accel {:.4} m/s², rms deflection {:.5} m, max deflection {:.5} m, max |NDTL| {:.4}",
            first.rms_accel, first.rms_deflection, first.max_deflection, first.max_ndtl
        );
        println!(
            "  setpoints {} ({} fail-safe), {} late, driver fallbacks {}",
            figures.setpoints_received,
            figures.fail_safe_setpoints,
            figures.late,
            figures.driver_fallback_events
        );
        match &bus_load {
            None => println!("  bus: ideal (no --bitrate)"),
            Some(load) => println!("  {}", load.to_string().replace('\n', "\n  ")),
        }
    }
    Ok(())
}

/// `damper-lab sim --full-car --layout`: the daemon's core in-process
/// behind the full car, every corner running the gain its configuration
/// gives it, against the same car with every corner passive at the config's
/// `passive_current_a`; the `results` of `sim --full-car`.
fn sim_full_car_layout(args: &SimArgs, layout: &Path) -> anyhow::Result<()> {
    use damper_ecu::core::control::Controller;
    use damper_ecu::files::config::LoadedConfig;
    use damper_ecu::model::full_car::FullCarParams;
    use damper_ecu::sim::bus_link::{full_car_on_bus, run_with_ecu_core, ModelledBus};
    use damper_ecu::sim::full_car::{FullCarSummary, Side};
    if args.gain.is_some()
        || args.skyhook.is_some()
        || args.delay_steps != 0
        || args.can_quantisation
        || args.corners.is_some()
    {
        return Err(crate::InvalidInput("--full-car --layout runs the configuration's own gains on its four corners, one period of delay and its DBC's resolution: --gain, --skyhook, --delay-steps, --can-quantisation and --corners do not apply".into()).into());
    }
    let config = LoadedConfig::load_without_bus_check(layout)?;
    for w in &config.warnings {
        eprintln!("damper-lab: warning: {w}");
    }
    if config.settings.corners.len() != 4 {
        return Err(crate::InvalidInput(format!(
            "{}: {}",
            layout.display(),
            damper_ecu::sim::emulator::EmulatorError::FullCarCorners(config.settings.corners.len())
        ))
        .into());
    }
    if config.file.controller != damper_ecu::files::config::ControllerKind::SemiActive {
        return Err(crate::InvalidInput(format!(
            "{}: controller = \"{}\": --full-car --layout compares the configured semi-active gains against passive",
            layout.display(),
            config.file.controller
        ))
        .into());
    }
    let rates = crate::bus::bitrates(args.bitrate, args.data_bitrate, &config)?;
    let td = config.settings.period;
    let td_s = td.as_secs_f64();
    if let Some(d) = args.scenario.duration {
        bounded_run(&args.scenario, d, None, td_s)?;
    }
    let params = FullCarParams::from_vehicle(&config.vehicle);
    let scenario = args.scenario.scenario();
    let road = args.full_car.road();
    let side = road.side;
    let built = scenario.build_full_car(&params, road)?;
    let (duration, road_name) = (built.duration_s, built.road);
    bounded_run(&args.scenario, duration, None, td_s)?;
    let steps = (duration / td_s).round() as u64;
    let lag = args
        .current_lag_ms
        .filter(|ms| *ms > 0.0)
        .map(|ms| ms / 1000.0);
    let mut passive = config.settings.clone();
    passive.set_controller(Controller::Passive {
        current_a: *config.file.passive_current_a.get_ref(),
    });
    let mut results = serde_json::Map::new();
    let mut rows = Vec::new();
    let mut traces = Vec::new();
    let mut bus = serde_json::Map::new();
    for (name, settings) in [
        ("passive", passive),
        ("semi_active", config.settings.clone()),
    ] {
        let mut link = full_car_on_bus(
            &config.vehicle,
            &settings,
            built.tracks.clone(),
            args.substeps,
            lag,
            ModelledBus::new(rates),
        )?;
        run_with_ecu_core(&mut link, settings, steps);
        let bus_load = link
            .bus
            .figures(link.step_start_ns(), |id| config.message_name(id));
        bus.insert(
            name.to_string(),
            crate::bus::bus_json(&link.plant.figures, bus_load.as_ref()),
        );
        let car = link.plant.full_car().expect("the full car");
        let m = car.metrics();
        let summary = FullCarSummary::from(m);
        results.insert(
            name.to_string(),
            serde_json::to_value(summary).expect("summary serialises"),
        );
        rows.push((name, m, summary.max_deflection, summary.max_ndtl));
        if args.plot.is_some() {
            traces.push((name, car.trace.clone()));
        }
    }
    if let Some(path) = &args.plot {
        let shown: Vec<_> = traces.iter().map(|(n, t)| (*n, t)).collect();
        plot_full_car(
            path,
            &format!(
                "full car, {road_name} ({} track{}), {:.0} km/h, {}",
                side.name(),
                if side == Side::Both { "s" } else { "" },
                scenario.speed_kmh(),
                layout.display()
            ),
            &shown,
        )?;
    }
    let gains: Vec<_> = config.corner_gains.iter().map(|g| g.report()).collect();
    if args.json {
        println!(
            "{}",
            json!({"full_car": true, "road": road_name, "side": side.name(),
                   "speed_kmh": scenario.speed_kmh(), "duration_s": duration, "td_s": td_s,
                   "layout": layout, "gains": gains, "results": results, "bus": bus})
        );
        return Ok(());
    }
    println!(
        "full car (7 DOF), {road_name} ({:?} track{}), {:.0} km/h, {duration} s, Td = {td_s} s, {} in-process ECU core",
        side,
        if side == Side::Both { "s" } else { "" },
        scenario.speed_kmh(),
        layout.display()
    );
    for g in &config.corner_gains {
        println!("  {}", g.describe());
    }
    print_full_car_table(&rows, false);
    println!(
        "(m/s², rad/s², m; passive: every corner at passive_current_a = {} A)",
        config.file.passive_current_a.get_ref()
    );
    Ok(())
}

/// The full-car table of `sim --full-car` and `sim --full-car --layout`: a
/// row per suspension (its name, metrics, max deflection and max NDTL),
/// with the actuator's powers when `actuator` (the offline run has an
/// active suspension; the daemon's core has none).
fn print_full_car_table(
    rows: &[(&str, damper_ecu::sim::full_car::FullCarMetrics, f64, f64)],
    actuator: bool,
) {
    let mut header = format!(
        "{:<12} {:>9} {:>9} {:>10} {:>10} {:>9} {:>8} {:>9}",
        "suspension",
        "rms heave",
        "Wk heave",
        "rms pitch",
        "rms roll",
        "max zdef",
        "max NDTL",
        "coil W"
    );
    if actuator {
        header.push_str(&format!(" {:>10} {:>10}", "|F·v| W", "F·v>0 W"));
    }
    println!("{header}");
    for (name, m, zdef, ndtl) in rows {
        let mut row = format!(
            "{:<12} {:>9.4} {:>9.4} {:>10.4} {:>10.4} {:>9.4} {:>8.3} {:>9.2}",
            name,
            m.rms_heave_accel,
            m.wk_rms_heave_accel,
            m.rms_pitch_accel,
            m.rms_roll_accel,
            zdef,
            ndtl,
            m.coil_power_w
        );
        if actuator {
            row.push_str(&format!(
                " {:>10.2} {:>10.2}",
                m.actuator_power_abs_w, m.actuator_power_positive_w
            ));
        }
        println!("{row}");
    }
}
