//! One run of the plant emulator as `damper-plant` runs it, as a library: the
//! emulator built from a configuration, a road and the fault and driver
//! options, and the report of the finished run (`Serialize` for `--json`,
//! `Display` for the text). The binary parses its flags, opens the socket,
//! paces the loop and prints; what a run is and what it found live here, so
//! a test or another tool builds the same emulator and reads the same report.

use crate::core::ecu::CornerConfig;
use crate::files::config::LoadedConfig;
use crate::sim::bus_link::BusLoad;
use crate::sim::emulator::{BusFigures, DriverFallback, EmulatorError, FaultPlan, PlantEmulator};
use crate::sim::full_car::{FullCar, FullCarSummary, RoadTracks, Side};
use crate::sim::metrics::Metrics;
use crate::sim::road::Road;
use crate::sim::scenario::Scenario;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt;

/// The road the emulated vehicle drives: one track for the quarter cars, two
/// (with the road's name and the side its obstacle lies on) for the full car.
pub enum PlantRoad {
    /// Every quarter car on this road.
    Quarter(Road),
    /// The full car on two tracks.
    FullCar {
        /// Left and right track.
        tracks: RoadTracks,
        /// The road's name (`bump`, `pothole`, `iso8608`, ...).
        name: &'static str,
        /// The track(s) the obstacle lies on.
        side: Side,
    },
}

/// How the emulated drivers, coils and LVDTs behave, beside the physics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantOptions {
    /// Integration substeps per control period.
    pub substeps: usize,
    /// First-order lag of the coil current, s; `None`: none.
    pub current_lag_s: Option<f64>,
    /// Faults injected into the LVDT frames.
    pub faults: FaultPlan,
    /// A driver without a setpoint for this long falls back, s; `None`: five
    /// control periods.
    pub command_timeout_s: Option<f64>,
    /// The current a driver falls back to, A; `None`: the config's
    /// fail-safe current.
    pub driver_fallback_current_a: Option<f64>,
}

/// The emulator for `corners` corners of `config` on `road`, and the corners
/// it answers for, in the emulator's order: the config's first `corners`,
/// or for the full car all four sorted by position (FL, FR, RL, RR), so that
/// the front-left physics answers on the front-left LVDT message whatever
/// order the `[[corner]]` tables come in.
pub fn build_plant<'a>(
    config: &'a LoadedConfig,
    road: PlantRoad,
    corners: usize,
    options: &PlantOptions,
) -> Result<(PlantEmulator, Vec<&'a CornerConfig>), EmulatorError> {
    let td_s = config.settings.period.as_secs_f64();
    let mut chosen: Vec<&CornerConfig> = config.settings.corners.iter().take(corners).collect();
    if matches!(road, PlantRoad::FullCar { .. }) {
        chosen.sort_by_key(|c| c.position);
    }
    let layouts: Vec<_> = chosen.iter().map(|c| (c.lvdt, c.command)).collect();
    let mut plant = match road {
        PlantRoad::Quarter(road) => PlantEmulator::new(
            &config.vehicle,
            road,
            &layouts,
            td_s,
            options.substeps,
            options.current_lag_s,
            options.faults,
        ),
        PlantRoad::FullCar { tracks, .. } => PlantEmulator::new_full_car(
            FullCar::from_vehicle(&config.vehicle),
            tracks,
            &layouts,
            td_s,
            options.substeps,
            options.current_lag_s,
            options.faults,
        )?,
    };
    plant.driver = Some(DriverFallback {
        command_timeout_s: options.command_timeout_s.unwrap_or(5.0 * td_s),
        fallback_current_a: options
            .driver_fallback_current_a
            .unwrap_or(config.settings.fail_safe_current_a),
    });
    Ok((plant, chosen))
}

/// The `bus` object of a run's report: the emulator's counters and, with a
/// bus model, its bit rates, measured load and per-message figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BusReport {
    /// What the emulator sent and received.
    #[serde(flatten)]
    pub figures: BusFigures,
    /// The modelled bus's figures; absent on the ideal bus.
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub load: Option<BusLoad>,
}

/// What the run measured on the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(untagged)]
pub enum RunMetrics {
    /// The first quarter car's (FL's) metrics.
    Quarter(Metrics),
    /// The full car's.
    FullCar(FullCarSummary),
}

/// One corner's figures in the report.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(untagged)]
pub enum CornerFigures {
    /// A quarter car's metrics.
    Quarter(Metrics),
    /// A full-car corner's stroke and tyre load.
    FullCar {
        /// max |zdef| at this corner, m.
        max_deflection: f64,
        /// max |NDTL| at this corner.
        max_ndtl: f64,
    },
}

/// The report of one finished run: `damper-plant --json` prints it as one
/// JSON object, the text run prints its `Display`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlantRunReport {
    /// The road kind (`bump`, `iso8608`, `csv`).
    pub scenario: crate::sim::scenario::ScenarioKind,
    /// Vehicle speed, km/h.
    pub speed_kmh: f64,
    /// Emulated time, s.
    pub duration_s: f64,
    /// Control period, s.
    pub td_s: f64,
    /// `lockstep` or `realtime`.
    pub pacing: &'static str,
    /// Corners emulated.
    pub corners: usize,
    /// Wall-clock time of the run, s.
    pub wall_s: f64,
    /// The vehicle's figures.
    pub metrics: RunMetrics,
    /// Per corner, by the config's name.
    pub per_corner: BTreeMap<String, CornerFigures>,
    /// The bus.
    pub bus: BusReport,
    /// `Some(true)` for the full car.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub full_car: Option<bool>,
    /// The full car's road name.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub road: Option<&'static str>,
    /// The side of the full car's obstacle (`left`, `right`, `both`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub side: Option<&'static str>,
    /// With `[secoc]`: each authenticated message's counters at the
    /// vehicle's end (LVDT frames authenticated; commands and status
    /// verified, by outcome).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub secoc: Vec<AuthenticatedMessage>,
}

/// One authenticated message's counters, by its DBC name.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AuthenticatedMessage {
    /// The DBC message.
    pub message: String,
    /// Its counters.
    #[serde(flatten)]
    pub counters: crate::core::secured_bus::MessageCounters,
}

impl AuthenticatedMessage {
    /// Every message `secured` authenticates or verifies, named from `config`.
    pub fn all(
        secured: &crate::core::secured_bus::SecuredBus,
        config: &LoadedConfig,
    ) -> Vec<AuthenticatedMessage> {
        secured
            .counters()
            .into_iter()
            .map(|counters| AuthenticatedMessage {
                message: config.message_name(counters.id),
                counters,
            })
            .collect()
    }
}

/// How the run was paced and what it took, for the report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunTiming {
    /// Emulated time, s.
    pub duration_s: f64,
    /// `lockstep` or `realtime`.
    pub pacing: &'static str,
    /// Wall-clock time of the run, s.
    pub wall_s: f64,
}

impl PlantRunReport {
    /// The report of `plant` after its run over `corners` (as
    /// [`build_plant`] returned them), with the modelled bus's figures.
    pub fn new(
        plant: &PlantEmulator,
        corners: &[&CornerConfig],
        scenario: &Scenario,
        road: Option<(&'static str, Side)>,
        timing: RunTiming,
        bus_load: Option<BusLoad>,
        td_s: f64,
    ) -> Self {
        let (metrics, per_corner) = match plant.full_car() {
            Some(car) => {
                let m = FullCarSummary::from(car.metrics());
                let per_corner = corners
                    .iter()
                    .enumerate()
                    .map(|(i, c)| {
                        let figures = CornerFigures::FullCar {
                            max_deflection: m.per_corner.max_deflection[i],
                            max_ndtl: m.per_corner.max_ndtl[i],
                        };
                        (c.name.to_string(), figures)
                    })
                    .collect();
                (RunMetrics::FullCar(m), per_corner)
            }
            None => {
                let traces = plant.quarter_car_traces().unwrap_or(&[]);
                let fs = 1.0 / td_s;
                let per_corner = traces
                    .iter()
                    .zip(corners)
                    .map(|(t, c)| (c.name.to_string(), CornerFigures::Quarter(t.metrics(fs))))
                    .collect();
                let first = traces.first().map(|t| t.metrics(fs)).unwrap_or_default();
                (RunMetrics::Quarter(first), per_corner)
            }
        };
        PlantRunReport {
            scenario: scenario.scenario,
            speed_kmh: scenario.speed_kmh(),
            duration_s: timing.duration_s,
            td_s,
            pacing: timing.pacing,
            corners: corners.len(),
            wall_s: timing.wall_s,
            metrics,
            per_corner,
            bus: BusReport {
                figures: plant.figures,
                load: bus_load,
            },
            full_car: road.map(|_| true),
            road: road.map(|(name, _)| name),
            side: road.map(|(_, side)| side.name()),
            secoc: Vec::new(),
        }
    }
}

/// The text run's report: what was driven, what the vehicle did, the bus,
/// and the drivers' fallbacks if any.
impl fmt::Display for PlantRunReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (duration, pacing, wall) = (self.duration_s, self.pacing, self.wall_s);
        match &self.metrics {
            RunMetrics::FullCar(m) => {
                let side = self.side.unwrap_or("both");
                writeln!(
                    f,
                    "damper-plant: full car, {} ({side} track{}), {:.0} km/h, {duration} s, {pacing} in {wall:.1} s wall",
                    self.road.unwrap_or("road"),
                    if side == "both" { "s" } else { "" },
                    self.speed_kmh,
                )?;
                writeln!(
                    f,
                    "  observed: rms heave {:.4} m/s² (Wk {:.4}), rms pitch {:.4} rad/s², rms roll {:.4} rad/s², max deflection {:.4} m, max |NDTL| {:.3}, coil {:.2} W",
                    m.rms_heave_accel, m.wk_rms_heave_accel, m.rms_pitch_accel, m.rms_roll_accel, m.max_deflection, m.max_ndtl, m.coil_power_w
                )?;
            }
            RunMetrics::Quarter(first) => {
                writeln!(
                    f,
                    "damper-plant: {} {:.0} km/h, {duration} s, {} corner(s), {pacing} in {wall:.1} s wall",
                    self.scenario.name(),
                    self.speed_kmh,
                    self.corners,
                )?;
                writeln!(f, "  observed (FL): rms accel {:.3} m/s², rms deflection {:.4} m, max deflection {:.4} m, max |NDTL| {:.3}", first.rms_accel, first.rms_deflection, first.max_deflection, first.max_ndtl)?;
            }
        }
        let b = &self.bus.figures;
        write!(
            f,
            "  bus: {} LVDT sent ({} dropped, {} bad CRC, {} frozen counter), {} setpoints ({} fail-safe, {} bad), {} late, {} missing, {} overruns",
            b.frames_sent, b.frames_dropped, b.frames_corrupted, b.frames_counter_frozen, b.setpoints_received, b.fail_safe_setpoints, b.bad_setpoints, b.late, b.missing, b.overruns
        )?;
        if let Some(load) = &self.bus.load {
            write!(f, "\n  {}", load.to_string().replace('\n', "\n  "))?;
        }
        for m in &self.secoc {
            match (m.counters.received, m.counters.sent) {
                (Some(r), _) => write!(
                    f,
                    "\n  {}: {} verified, rejected {} MAC, {} freshness, {} window, {} length; {} resynchronised",
                    m.message, r.accepted, r.mac, r.freshness, r.window, r.length, r.resynchronised
                )?,
                (None, Some(s)) => write!(
                    f,
                    "\n  {}: {} authenticated, {} refused",
                    m.message, s.authenticated, s.refused
                )?,
                (None, None) => {}
            }
        }
        if b.driver_fallback_events > 0 {
            write!(
                f,
                "\n  drivers: fell back to their own safe current {} time(s), {} step(s) in fallback, longest setpoint gap {:.3} s",
                b.driver_fallback_events, b.driver_fallback_steps, b.worst_setpoint_gap_s
            )?;
        }
        Ok(())
    }
}
