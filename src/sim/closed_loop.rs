//! The closed loop, offline: plant, sensor, controller, actuator, stepped at
//! the control period Td. The plant emulator runs the same [`Corner`] code, so
//! what `damper-lab sim` predicts is what the emulated vehicle does.

use crate::core::control::DamperInput;
use crate::core::control::{ControlOutput, Controller, Measurement};
use crate::model::vehicle::Vehicle;
use crate::sim::metrics::Metrics;
use crate::sim::plant::{CurrentLag, PlantOutputs, PlantState, QuarterCar};
use crate::sim::road::RoadProfile;
use std::collections::VecDeque;

/// Quantisation of the LVDT signals and the current setpoint (as a DBC's
/// resolution imposes on a CAN loop). `None` keeps full precision.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Quantisation {
    /// Resolution of the LVDT deflection, m.
    pub deflection_m: Option<f64>,
    /// Resolution of the LVDT deflection rate, m/s.
    pub deflection_rate_mps: Option<f64>,
    /// Resolution of the current setpoint, A.
    pub current_a: Option<f64>,
}

impl Quantisation {
    /// The resolutions of the shipped per-corner layout, `dbc/damper.dbc`:
    /// deflection 10 µm, rate 0.1 mm/s, current 1 mA (a test pins them
    /// against the file). What a loop over that bus sees.
    pub const PER_CORNER_DBC: Quantisation = Quantisation {
        deflection_m: Some(1e-5),
        deflection_rate_mps: Some(1e-4),
        current_a: Some(1e-3),
    };
}

/// Rounds to the nearest multiple of `step` (what a DBC encoder does).
#[inline]
pub fn quantise(value: f64, step: Option<f64>) -> f64 {
    match step {
        Some(q) if q > 0.0 => (value / q).round() * q,
        _ => value,
    }
}

/// How a closed-loop run is stepped. The default is the paper's simulation:
/// Td = 1 ms, 5 s, no delay, no quantisation, instantaneous coil current.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    /// Control period Td, s.
    pub td_s: f64,
    /// RK4 sub-steps per Td.
    pub substeps: usize,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Control periods between a measurement and the period its command acts
    /// in: 0 = the command acts at once (the paper's simulation), 1 = the
    /// command acts from the next period (a CAN loop).
    pub actuation_delay_steps: usize,
    /// Quantisation of the LVDT signals and the current setpoint.
    pub quantisation: Quantisation,
    /// First-order coil current response, s (None: instantaneous).
    pub current_time_constant_s: Option<f64>,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            td_s: 1e-3,
            substeps: 4,
            duration_s: 5.0,
            actuation_delay_steps: 0,
            quantisation: Quantisation::default(),
            current_time_constant_s: None,
        }
    }
}

/// Time series of a run, one sample per control period.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trace {
    /// Time of each sample, s.
    pub time_s: Vec<f64>,
    /// Road elevation zr, m.
    pub road_m: Vec<f64>,
    /// Body acceleration z̈s, m/s².
    pub body_accel_mps2: Vec<f64>,
    /// Suspension deflection zs − zu, m.
    pub deflection_m: Vec<f64>,
    /// Deflection rate żs − żu, m/s.
    pub deflection_rate_mps: Vec<f64>,
    /// Normalised dynamic tyre load (dimensionless).
    pub ndtl: Vec<f64>,
    /// Total damper force, N.
    pub damper_force_n: Vec<f64>,
    /// Coil current acting, A (0 for an active force).
    pub current_a: Vec<f64>,
}

impl Trace {
    /// An empty trace with room for `n` samples in every series.
    pub(crate) fn with_capacity(n: usize) -> Self {
        Trace {
            time_s: Vec::with_capacity(n),
            road_m: Vec::with_capacity(n),
            body_accel_mps2: Vec::with_capacity(n),
            deflection_m: Vec::with_capacity(n),
            deflection_rate_mps: Vec::with_capacity(n),
            ndtl: Vec::with_capacity(n),
            damper_force_n: Vec::with_capacity(n),
            current_a: Vec::with_capacity(n),
        }
    }

    /// Appends one sample: time (s), road elevation (m), the plant outputs and
    /// the damper input acting.
    pub(crate) fn push(&mut self, t_s: f64, road_m: f64, out: &PlantOutputs, input: DamperInput) {
        self.time_s.push(t_s);
        self.road_m.push(road_m);
        self.body_accel_mps2.push(out.body_acceleration_mps2);
        self.deflection_m.push(out.deflection_m);
        self.deflection_rate_mps.push(out.deflection_rate_mps);
        self.ndtl.push(out.ndtl);
        self.damper_force_n.push(out.damper_force_n);
        self.current_a.push(match input {
            DamperInput::Current(i) => i,
            DamperInput::Force(_) => 0.0,
        });
    }

    /// The [`Metrics`] of the trace, sampled at `sample_rate_hz` (1/Td).
    pub fn metrics(&self, sample_rate_hz: f64) -> Metrics {
        Metrics::compute(
            &self.body_accel_mps2,
            &self.deflection_m,
            &self.ndtl,
            sample_rate_hz,
        )
    }

    /// CSV with a header, one row per sample.
    pub fn write_csv(&self, out: &mut impl std::io::Write) -> std::io::Result<()> {
        writeln!(out, "t_s,road_m,body_accel_mps2,deflection_m,deflection_rate_mps,ndtl,damper_force_n,current_a")?;
        for i in 0..self.time_s.len() {
            writeln!(
                out,
                "{:.6},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6}",
                self.time_s[i],
                self.road_m[i],
                self.body_accel_mps2[i],
                self.deflection_m[i],
                self.deflection_rate_mps[i],
                self.ndtl[i],
                self.damper_force_n[i],
                self.current_a[i]
            )?;
        }
        Ok(())
    }
}

/// One corner of the vehicle as a deterministic step machine: the quarter
/// car, its coil-current lag, and the time. `measure` gives what the LVDT
/// reads now; `advance` integrates one control period with a damper input.
#[derive(Debug, Clone, PartialEq)]
pub struct Corner {
    /// The quarter car.
    pub car: QuarterCar,
    /// Its state now.
    pub state: PlantState,
    /// Time now, s.
    pub time_s: f64,
    /// Control period Td, s.
    pub td_s: f64,
    /// RK4 sub-steps per period.
    pub substeps: usize,
    lag: Option<CurrentLag>,
}

impl Corner {
    /// A corner at rest on `road` at t = 0, stepped every `td_s` (s) in
    /// `substeps` RK4 steps, with a first-order coil lag of
    /// `current_time_constant_s` (s) when given.
    pub(crate) fn new(
        vehicle: &Vehicle,
        road: &impl RoadProfile,
        td_s: f64,
        substeps: usize,
        current_time_constant_s: Option<f64>,
    ) -> Self {
        Corner {
            car: QuarterCar::new(vehicle),
            state: PlantState::at_rest_on(road.sample(0.0)),
            time_s: 0.0,
            td_s,
            substeps,
            lag: current_time_constant_s.map(CurrentLag::new),
        }
    }

    /// What an ideal LVDT reads now (plus the body velocity, for skyhook).
    pub(crate) fn measure(&self) -> Measurement {
        Measurement {
            deflection_m: self.state.deflection_m(),
            deflection_rate_mps: self.state.deflection_rate_mps(),
            body_velocity_mps: Some(self.state.sprung_velocity_mps - 0.0),
        }
    }

    /// The input that will actually act on the damper for a commanded one
    /// (after the coil lag, if any). Call once per period.
    pub(crate) fn actuate(&mut self, commanded: DamperInput) -> DamperInput {
        match (commanded, self.lag.as_mut()) {
            (DamperInput::Current(i), Some(lag)) => DamperInput::Current(lag.follow(i, self.td_s)),
            (other, _) => other,
        }
    }

    /// Outputs now, with `applied` acting on the damper.
    pub(crate) fn outputs(&self, road: &impl RoadProfile, applied: DamperInput) -> PlantOutputs {
        self.car
            .outputs(&self.state, road.sample(self.time_s), applied)
    }

    /// Integrates one control period with `applied` held.
    pub(crate) fn advance(&mut self, road: &impl RoadProfile, applied: DamperInput) {
        self.state = self.car.advance(
            &self.state,
            self.time_s,
            self.td_s,
            self.substeps,
            road,
            applied,
        );
        self.time_s += self.td_s;
    }
}

/// Applies the LVDT quantisation to a measurement.
pub fn quantise_measurement(y: Measurement, q: &Quantisation) -> Measurement {
    Measurement {
        deflection_m: quantise(y.deflection_m, q.deflection_m),
        deflection_rate_mps: quantise(y.deflection_rate_mps, q.deflection_rate_mps),
        body_velocity_mps: y.body_velocity_mps,
    }
}

/// Applies the setpoint quantisation to a control output.
pub fn quantise_output(out: ControlOutput, q: &Quantisation) -> DamperInput {
    match out.input {
        DamperInput::Current(i) => DamperInput::Current(quantise(i, q.current_a)),
        other => other,
    }
}

/// The input in force before any command has arrived: the damper at the
/// passive current (0 A) or no active force.
pub fn initial_input(controller: &Controller) -> DamperInput {
    match controller {
        Controller::Active { .. } => DamperInput::Force(0.0),
        Controller::Passive { current_a } => DamperInput::Current(*current_a),
        _ => DamperInput::Current(0.0),
    }
}

/// Runs the closed loop for `cfg.duration_s` and returns the trace.
pub fn simulate(
    vehicle: &Vehicle,
    road: &impl RoadProfile,
    controller: &Controller,
    cfg: &SimConfig,
) -> Trace {
    let steps = (cfg.duration_s / cfg.td_s).round() as usize;
    let mut corner = Corner::new(
        vehicle,
        road,
        cfg.td_s,
        cfg.substeps,
        cfg.current_time_constant_s,
    );
    let mut trace = Trace::with_capacity(steps);
    let mut pending: VecDeque<DamperInput> = VecDeque::with_capacity(cfg.actuation_delay_steps + 1);
    for _ in 0..cfg.actuation_delay_steps {
        pending.push_back(initial_input(controller));
    }
    for _ in 0..steps {
        let y = quantise_measurement(corner.measure(), &cfg.quantisation);
        pending.push_back(quantise_output(controller.step(&y), &cfg.quantisation));
        let commanded = pending.pop_front().expect("queue holds delay + 1 entries");
        let applied = corner.actuate(commanded);
        let out = corner.outputs(road, applied);
        trace.push(
            corner.time_s,
            road.sample(corner.time_s).elevation_m,
            &out,
            applied,
        );
        corner.advance(road, applied);
    }
    trace
}
