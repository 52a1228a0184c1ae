//! Quarter-car plant, eq. (2), nonlinear, integrated with fixed-step RK4.
//!
//! Positions are absolute and measured from the static equilibrium, so gravity
//! does not appear (the springs are linear). The damper is eq. (1).

use crate::core::control::DamperInput;
use crate::model::damper::MrDamper;
use crate::model::vehicle::{QuarterCarParams, Vehicle};
use crate::sim::road::{RoadProfile, RoadSample};

/// The four states, absolute positions/velocities of sprung and unsprung mass.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantState {
    /// zs: sprung-mass position from static equilibrium, m.
    pub sprung_position_m: f64,
    /// zu: unsprung-mass position from static equilibrium, m.
    pub unsprung_position_m: f64,
    /// żs: sprung-mass velocity, m/s.
    pub sprung_velocity_mps: f64,
    /// żu: unsprung-mass velocity, m/s.
    pub unsprung_velocity_mps: f64,
}

impl PlantState {
    /// At rest on the road, springs at their static length.
    pub(crate) fn at_rest_on(road: RoadSample) -> Self {
        PlantState {
            sprung_position_m: road.elevation_m,
            unsprung_position_m: road.elevation_m,
            sprung_velocity_mps: road.rate_mps,
            unsprung_velocity_mps: road.rate_mps,
        }
    }

    /// Suspension deflection zdef = zs − zu, m (positive in extension).
    pub(crate) fn deflection_m(&self) -> f64 {
        self.sprung_position_m - self.unsprung_position_m
    }

    /// Deflection rate żdef = żs − żu, m/s.
    pub(crate) fn deflection_rate_mps(&self) -> f64 {
        self.sprung_velocity_mps - self.unsprung_velocity_mps
    }

    fn axpy(&self, h: f64, d: &PlantState) -> PlantState {
        PlantState {
            sprung_position_m: self.sprung_position_m + h * d.sprung_position_m,
            unsprung_position_m: self.unsprung_position_m + h * d.unsprung_position_m,
            sprung_velocity_mps: self.sprung_velocity_mps + h * d.sprung_velocity_mps,
            unsprung_velocity_mps: self.unsprung_velocity_mps + h * d.unsprung_velocity_mps,
        }
    }
}

/// What the performance outputs of Section 2.2 read at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct PlantOutputs {
    /// z̈s = −(ks·zdef + Fmd)/ms, m/s².
    pub body_acceleration_mps2: f64,
    /// Suspension deflection zs − zu, m.
    pub deflection_m: f64,
    /// Deflection rate żs − żu, m/s.
    pub deflection_rate_mps: f64,
    /// Normalised dynamic tyre load kt·(zu − zr)/((ms + mu)·g).
    pub ndtl: f64,
    /// Fmd: the total damper force acting, N.
    pub damper_force_n: f64,
}

/// The quarter car with its MR damper.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuarterCar {
    /// Table 1 parameters.
    pub params: QuarterCarParams,
    /// The MR damper of eq. (1).
    pub damper: MrDamper,
    static_tyre_load_n: f64,
}

impl QuarterCar {
    /// The quarter car of a vehicle (its Table 1 and Table 2 parameters).
    pub(crate) fn new(vehicle: &Vehicle) -> Self {
        QuarterCar {
            params: vehicle.quarter_car,
            damper: MrDamper::new(vehicle.damper),
            static_tyre_load_n: vehicle.static_tyre_load_n(),
        }
    }

    /// Total damper force Fmd, N: eq. (1) at the given current, or, for an
    /// active force, that force plus the linear `a3·v` part.
    #[inline]
    pub(crate) fn damper_force_n(&self, state: &PlantState, input: DamperInput) -> f64 {
        self.damper
            .force_for(state.deflection_m(), state.deflection_rate_mps(), input)
    }

    /// Right-hand side of eq. (2).
    #[inline]
    fn derivative(&self, state: &PlantState, road: RoadSample, input: DamperInput) -> PlantState {
        let p = &self.params;
        let f_damper = self.damper_force_n(state, input);
        let f_spring = p.spring_stiffness_n_per_m * state.deflection_m();
        let f_tyre = p.tyre_stiffness_n_per_m * (state.unsprung_position_m - road.elevation_m)
            + p.tyre_damping_ns_per_m * (state.unsprung_velocity_mps - road.rate_mps);
        PlantState {
            sprung_position_m: state.sprung_velocity_mps,
            unsprung_position_m: state.unsprung_velocity_mps,
            sprung_velocity_mps: -(f_spring + f_damper) / p.sprung_mass_kg,
            unsprung_velocity_mps: (f_spring + f_damper - f_tyre) / p.unsprung_mass_kg,
        }
    }

    /// One classical RK4 step of `dt_s` from `t_s`, with the damper input held.
    #[inline]
    pub(crate) fn rk4_step(
        &self,
        state: &PlantState,
        t_s: f64,
        dt_s: f64,
        road: &impl RoadProfile,
        input: DamperInput,
    ) -> PlantState {
        let half = 0.5 * dt_s;
        let r0 = road.sample(t_s);
        let rh = road.sample(t_s + half);
        let r1 = road.sample(t_s + dt_s);
        let k1 = self.derivative(state, r0, input);
        let k2 = self.derivative(&state.axpy(half, &k1), rh, input);
        let k3 = self.derivative(&state.axpy(half, &k2), rh, input);
        let k4 = self.derivative(&state.axpy(dt_s, &k3), r1, input);
        PlantState {
            sprung_position_m: state.sprung_position_m
                + dt_s / 6.0
                    * (k1.sprung_position_m
                        + 2.0 * (k2.sprung_position_m + k3.sprung_position_m)
                        + k4.sprung_position_m),
            unsprung_position_m: state.unsprung_position_m
                + dt_s / 6.0
                    * (k1.unsprung_position_m
                        + 2.0 * (k2.unsprung_position_m + k3.unsprung_position_m)
                        + k4.unsprung_position_m),
            sprung_velocity_mps: state.sprung_velocity_mps
                + dt_s / 6.0
                    * (k1.sprung_velocity_mps
                        + 2.0 * (k2.sprung_velocity_mps + k3.sprung_velocity_mps)
                        + k4.sprung_velocity_mps),
            unsprung_velocity_mps: state.unsprung_velocity_mps
                + dt_s / 6.0
                    * (k1.unsprung_velocity_mps
                        + 2.0 * (k2.unsprung_velocity_mps + k3.unsprung_velocity_mps)
                        + k4.unsprung_velocity_mps),
        }
    }

    /// Advances one control period `td_s` in `substeps` RK4 steps.
    #[inline]
    pub(crate) fn advance(
        &self,
        state: &PlantState,
        t_s: f64,
        td_s: f64,
        substeps: usize,
        road: &impl RoadProfile,
        input: DamperInput,
    ) -> PlantState {
        let n = substeps.max(1);
        let h = td_s / n as f64;
        let mut s = *state;
        for j in 0..n {
            s = self.rk4_step(&s, t_s + j as f64 * h, h, road, input);
        }
        s
    }

    /// The performance outputs at this state, road sample and damper input.
    pub(crate) fn outputs(
        &self,
        state: &PlantState,
        road: RoadSample,
        input: DamperInput,
    ) -> PlantOutputs {
        let p = &self.params;
        let f_damper = self.damper_force_n(state, input);
        PlantOutputs {
            body_acceleration_mps2: -(p.spring_stiffness_n_per_m * state.deflection_m() + f_damper)
                / p.sprung_mass_kg,
            deflection_m: state.deflection_m(),
            deflection_rate_mps: state.deflection_rate_mps(),
            ndtl: p.tyre_stiffness_n_per_m * (state.unsprung_position_m - road.elevation_m)
                / self.static_tyre_load_n,
            damper_force_n: f_damper,
        }
    }
}

/// First-order response of the coil current to its setpoint (MR dampers take
/// 10–20 ms). Exact discretisation of `τ·di/dt = i_cmd − i` over one period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct CurrentLag {
    /// τ, s; zero or negative: the current follows its setpoint at once.
    pub time_constant_s: f64,
    /// The coil current now, A.
    pub current_a: f64,
}

impl CurrentLag {
    /// A lag with time constant τ (s), starting at 0 A.
    pub(crate) fn new(time_constant_s: f64) -> Self {
        CurrentLag {
            time_constant_s,
            current_a: 0.0,
        }
    }

    /// The current effective during the next `dt_s`, given the setpoint now.
    pub(crate) fn follow(&mut self, setpoint_a: f64, dt_s: f64) -> f64 {
        if self.time_constant_s <= 0.0 {
            self.current_a = setpoint_a;
        } else {
            let alpha = 1.0 - (-dt_s / self.time_constant_s).exp();
            self.current_a += alpha * (setpoint_a - self.current_a);
        }
        self.current_a
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::road::Bump;

    fn end_state(car: &QuarterCar, road: &Bump, dt: f64, t_end: f64) -> PlantState {
        let mut s = PlantState::default();
        let n = (t_end / dt).round() as usize;
        for k in 0..n {
            s = car.rk4_step(&s, k as f64 * dt, dt, road, DamperInput::Current(0.9));
        }
        s
    }

    #[test]
    fn rk4_converges_at_fourth_order() {
        let car = QuarterCar::new(&Vehicle::paper());
        // A smooth road (the bump, C¹), integrated to a time after the bump.
        let road = Bump {
            height_m: 0.06,
            length_m: 5.0,
            speed_mps: 30.0 / 3.6,
            start_time_s: 0.0,
        };
        let t_end = 0.6;
        let reference = end_state(&car, &road, 1e-5, t_end);
        let err = |dt| {
            let s = end_state(&car, &road, dt, t_end);
            (s.sprung_position_m - reference.sprung_position_m).abs()
                + (s.unsprung_position_m - reference.unsprung_position_m).abs()
        };
        let e1 = err(4e-3);
        let e2 = err(2e-3);
        let order = (e1 / e2).log2();
        assert!(
            order > 3.5 && order < 4.6,
            "observed order {order} (e1={e1:e}, e2={e2:e})"
        );
    }

    #[test]
    fn at_rest_stays_at_rest_on_flat_road() {
        let car = QuarterCar::new(&Vehicle::paper());
        let road = Bump {
            height_m: 0.0,
            length_m: 5.0,
            speed_mps: 1.0,
            start_time_s: 0.0,
        };
        let s = car.advance(
            &PlantState::default(),
            0.0,
            0.001,
            4,
            &road,
            DamperInput::Current(1.0),
        );
        assert_eq!(s, PlantState::default());
    }

    #[test]
    fn current_lag_reaches_63_percent_after_one_time_constant() {
        let mut lag = CurrentLag::new(0.015);
        let mut i = 0.0;
        for _ in 0..15 {
            i = lag.follow(1.0, 0.001);
        }
        assert!((i - (1.0 - (-1.0f64).exp())).abs() < 1e-9);
    }
}
