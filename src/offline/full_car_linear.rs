//! The linear seven-degree-of-freedom car with its four dampers, weighted as
//! the per-axle designs are, and the figures of a pair of per-axle gains
//! running on it at once. The per-axle synthesis
//! ([`crate::offline::axles`]) certifies each axle's gain on its own corner
//! model; this is the independent look at the car the gains will run on:
//! the body's heave, pitch and roll shared by the four corners, the heave
//! felt at the centre of gravity, and both axles' gains acting together.
//! `damper-lab synth --per-axle` refuses to write gains whose full-car
//! closed loop is not stable, and reports its H∞ norm beside the passive
//! car's.
//!
//! # The plant
//!
//! States, in this order (18 mechanical and road, then the Wk filter's 6):
//!
//! ```text
//! 0..3    body heave z (m), pitch θ (rad, nose-down +), roll φ (rad, left up +)
//! 3..7    wheel heights zu (m), FL FR RL RR
//! 7..10   body rates
//! 10..14  wheel rates
//! 14..18  road heights zr under each wheel (m)
//! 18..24  the ISO 2631-1 Wk filter on the heave acceleration
//! ```
//!
//! Coordinates and signs are those of [`crate::sim::full_car`], linearised
//! about the static equilibrium: each corner's suspension force on the body
//! is −(k + kmr)·zdef − cmr·żdef − u, the damper's linear a3 part
//! (kmr = a3·V0/X0, cmr = a3, as in eq. 7) plus the controllable force u,
//! positive resisting extension; the tyre pushes kt·(zr − zu).
//!
//! **Road inputs.** The four disturbances are road velocities, as the
//! quarter car's ω of eq. (7) is: under ISO 8608 the road's velocity, not its
//! height, is white at a constant speed. Each enters a road-height state
//! through a leaky integrator, żr = −α·zr + w, α = 2π·[`ROAD_LEAK_HZ`]: a
//! pure integrator would leave the car's warp (the road twisting it, which
//! no damper changes) as an undamped mode. The four inputs are independent:
//! the H∞ figure bounds the response to any four road inputs of a given
//! energy, so it covers a road whose rear input is the front one delayed by
//! the wheelbase, without using that relation.
//!
//! **Performance output** z, the entries of [`Weights`] per corner:
//!
//! ```text
//! w_c · Wk(z̈)                          heave acceleration at the centre of gravity, as felt
//! w_s · zdef_c / zmax      (4 corners)  suspension stroke
//! w_t · kt·(zu − zr)/T_c   (4 corners)  dynamic tyre load over the static one
//! w_f · u_c/T_c            (4 corners)  the force asked of each damper beyond a3·v
//! ```
//!
//! Each corner's entries take its axle's weights; w_c is the mean of the two
//! axles' comfort weights (the designs the tools make give both the same).
//! An entry weighted 0 is left out. Pitch and roll are not weighted: the
//! vehicle file gives no seat position.

use crate::model::analysis::{hinf_norm_dyn, spectral_radius_dyn};
use crate::model::full_car::{Axle, Corner, FullCarParams};
use crate::model::gain::OutputFeedbackGain;
use crate::model::vehicle::Vehicle;
use crate::offline::lmi::Plant;
use crate::offline::weighting::{wk_filter, Weights};
use nalgebra::DMatrix;

/// Corner frequency of the road model's leak, Hz: road heights are the
/// integral of the road velocity above it (see the module documentation).
pub const ROAD_LEAK_HZ: f64 = 0.1;

const BODY: usize = 0;
const WHEEL: usize = 3;
const BODY_RATE: usize = 7;
const WHEEL_RATE: usize = 10;
const ROAD: usize = 14;
/// Mechanical and road states; the Wk filter's follow.
const MECHANICAL: usize = 18;

/// Number of performance outputs with every weight > 0: Wk heave, then
/// stroke, tyre load and force per corner (an entry weighted 0 is left out).
pub const PERFORMANCE_OUTPUTS: usize = 13;

/// The continuous weighted plant of `vehicle`'s full car (its `[full_car]`
/// table, or Jazar's car) with its damper's linear part at every corner:
/// 24 states, 4 damper forces, 4 road velocities, the 8 LVDT measurements
/// y = [zdef, żdef] per corner (FL, FR, RL, RR) and the 13 outputs of the
/// module documentation, each corner weighted with its axle's weights.
/// Discretise with [`Plant::euler`].
pub fn full_car_weighted_plant(vehicle: &Vehicle, front: &Weights, rear: &Weights) -> Plant {
    let car = FullCarParams::from_vehicle(vehicle);
    let damper = &vehicle.damper;
    let kmr = damper.a3_ns_per_m * damper.v0_over_x0_per_s;
    let cmr = damper.a3_ns_per_m;
    let wk = wk_filter();
    let filter_states = wk.a.nrows();
    let n = MECHANICAL + filter_states;
    let inertia = [
        car.sprung_mass_kg,
        car.pitch_inertia_kg_m2,
        car.roll_inertia_kg_m2,
    ];
    let leak = std::f64::consts::TAU * ROAD_LEAK_HZ;

    let mut a = DMatrix::zeros(n, n);
    let mut b = DMatrix::zeros(n, 4);
    let mut b_road = DMatrix::zeros(n, 4);
    for j in 0..3 {
        a[(BODY + j, BODY_RATE + j)] = 1.0;
    }
    // Each corner's deflection as a row over the states, and the upward
    // force of its suspension on the body (without u, which enters with −1).
    let mut deflection = DMatrix::zeros(4, n);
    let mut deflection_rate = DMatrix::zeros(4, n);
    for corner in Corner::ALL {
        let i = corner as usize;
        let (x, y) = car.lever_arms_m(corner);
        let lever = [1.0, x, y];
        for j in 0..3 {
            deflection[(i, BODY + j)] = lever[j];
            deflection_rate[(i, BODY_RATE + j)] = lever[j];
        }
        deflection[(i, WHEEL + i)] = -1.0;
        deflection_rate[(i, WHEEL_RATE + i)] = -1.0;
        let stiffness = car.spring_n_per_m(corner) + kmr;
        let support = deflection.row(i) * -stiffness - deflection_rate.row(i) * cmr;
        for j in 0..3 {
            let mut row = a.row_mut(BODY_RATE + j);
            row += &support * (lever[j] / inertia[j]);
            b[(BODY_RATE + j, i)] -= lever[j] / inertia[j];
        }
        let mu = car.unsprung_mass_kg(corner);
        let kt = car.tyre_stiffness_n_per_m(corner);
        let mut row = a.row_mut(WHEEL_RATE + i);
        row -= &support / mu;
        b[(WHEEL_RATE + i, i)] += 1.0 / mu;
        a[(WHEEL_RATE + i, WHEEL + i)] -= kt / mu;
        a[(WHEEL_RATE + i, ROAD + i)] += kt / mu;
        a[(WHEEL + i, WHEEL_RATE + i)] = 1.0;
        a[(ROAD + i, ROAD + i)] = -leak;
        b_road[(ROAD + i, i)] = 1.0;
    }
    // Heave acceleration z̈ = Cacc·x + Dacc·u drives the Wk filter.
    let c_acc = a.row(BODY_RATE).into_owned();
    let d_acc = b.row(BODY_RATE).into_owned();
    // (The filter's columns of c_acc are still zero here.)
    let filter = MECHANICAL;
    a.rows_mut(filter, filter_states)
        .copy_from(&(&wk.b * &c_acc));
    a.view_mut((filter, filter), (filter_states, filter_states))
        .copy_from(&wk.a);
    b.view_mut((filter, 0), (filter_states, 4))
        .copy_from(&(&wk.b * &d_acc));

    let mut c_y = DMatrix::zeros(8, n);
    for i in 0..4 {
        c_y.row_mut(2 * i).copy_from(&deflection.row(i));
        c_y.row_mut(2 * i + 1).copy_from(&deflection_rate.row(i));
    }
    let mut c_z = DMatrix::zeros(PERFORMANCE_OUTPUTS, n);
    let mut d_z = DMatrix::zeros(PERFORMANCE_OUTPUTS, 4);
    // Wk(z̈) = Cw·ξ + Dw·z̈.
    let comfort_weight = 0.5 * (front.comfort + rear.comfort);
    let mut comfort = c_acc * (wk.d * comfort_weight);
    for c in 0..filter_states {
        comfort[(0, filter + c)] += wk.c[(0, c)] * comfort_weight;
    }
    c_z.row_mut(0).copy_from(&comfort);
    d_z.row_mut(0).copy_from(&(d_acc * (wk.d * comfort_weight)));
    let zmax = vehicle.quarter_car.max_deflection_m;
    for corner in Corner::ALL {
        let i = corner as usize;
        let static_load = car.static_tyre_load_n(corner);
        let kt = car.tyre_stiffness_n_per_m(corner);
        let weights = match corner.axle() {
            Axle::Front => front,
            Axle::Rear => rear,
        };
        c_z.row_mut(1 + i)
            .copy_from(&(deflection.row(i) * (weights.stroke / zmax)));
        c_z[(5 + i, WHEEL + i)] = weights.tyre_load * kt / static_load;
        c_z[(5 + i, ROAD + i)] = -weights.tyre_load * kt / static_load;
        d_z[(9 + i, i)] = weights.force / static_load;
    }
    // An output weighted 0 is left out (it adds nothing to any norm), so
    // z holds the weighted entries only.
    let keep: Vec<usize> = (0..PERFORMANCE_OUTPUTS)
        .filter(|&r| {
            c_z.row(r)
                .iter()
                .chain(d_z.row(r).iter())
                .any(|x| *x != 0.0)
        })
        .collect();
    Plant {
        a,
        b,
        b_road,
        c_y,
        c_z: c_z.select_rows(keep.iter()),
        d_z: d_z.select_rows(keep.iter()),
    }
}

/// The discrete weighted full-car plant at `td_s` (Euler, as eqs. 9–11).
pub fn full_car_plant(vehicle: &Vehicle, front: &Weights, rear: &Weights, td_s: f64) -> Plant {
    full_car_weighted_plant(vehicle, front, rear).euler(td_s)
}

/// The 4×8 decentralised gain that runs `front` at FL and FR and `rear` at
/// RL and RR, each on its own corner's [zdef, żdef] (y of
/// [`full_car_weighted_plant`]).
pub fn decentralised_gain(front: OutputFeedbackGain, rear: OutputFeedbackGain) -> DMatrix<f64> {
    let mut k = DMatrix::zeros(4, 8);
    for corner in Corner::ALL {
        let i = corner as usize;
        let gain = match corner.axle() {
            Axle::Front => front,
            Axle::Rear => rear,
        };
        k[(i, 2 * i)] = gain.deflection_n_per_m;
        k[(i, 2 * i + 1)] = gain.deflection_rate_ns_per_m;
    }
    k
}

/// A pair of per-axle gains on the weighted full car at once, and the ride
/// figure that compares with the passive car (u = 0, the dampers at their
/// a3 part): the H∞ norm from the four road velocities to Wk(z̈) alone.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FullCarFigures {
    /// Spectral radius of the closed loop (must be < 1).
    pub spectral_radius: f64,
    /// H∞ norm from the four road velocities to the weighted z; infinite
    /// when unstable.
    pub hinf_norm: f64,
    /// Where that peak is, Hz.
    pub hinf_frequency_hz: f64,
    /// H∞ norm to the Wk-weighted heave acceleration alone, (m/s²)/(m/s).
    pub wk_heave_hinf_norm: f64,
    /// Where that peak is, Hz.
    pub wk_heave_hinf_frequency_hz: f64,
    /// The passive car's H∞ norm to the Wk-weighted heave acceleration.
    pub passive_wk_heave_hinf_norm: f64,
    /// Where the passive car's peak is, Hz.
    pub passive_wk_heave_hinf_frequency_hz: f64,
}

impl FullCarFigures {
    /// Whether the full car's closed loop is stable.
    pub fn stable(&self) -> bool {
        self.spectral_radius < 1.0
    }
}

/// The figures of `front` and `rear` on `vehicle`'s weighted full car at
/// `td_s` (Euler, as eqs. 9–11), each corner's z weighted with its axle's
/// weights.
pub fn full_car_figures(
    vehicle: &Vehicle,
    weights: [&Weights; 2],
    td_s: f64,
    front: OutputFeedbackGain,
    rear: OutputFeedbackGain,
) -> FullCarFigures {
    let k = decentralised_gain(front, rear);
    let plant = full_car_plant(vehicle, weights[0], weights[1], td_s);
    let closed = plant.closed_loop(&k);
    let peak = hinf_norm_dyn(&closed, td_s);
    let comfort_only = Weights {
        comfort: 1.0,
        stroke: 0.0,
        tyre_load: 0.0,
        force: 0.0,
    };
    let ride = full_car_plant(vehicle, &comfort_only, &comfort_only, td_s);
    let ride_peak = hinf_norm_dyn(&ride.closed_loop(&k), td_s);
    let passive_peak = hinf_norm_dyn(&ride.closed_loop(&DMatrix::zeros(4, 8)), td_s);
    FullCarFigures {
        spectral_radius: spectral_radius_dyn(&closed.a),
        hinf_norm: peak.norm,
        hinf_frequency_hz: peak.frequency_hz,
        wk_heave_hinf_norm: ride_peak.norm,
        wk_heave_hinf_frequency_hz: ride_peak.frequency_hz,
        passive_wk_heave_hinf_norm: passive_peak.norm,
        passive_wk_heave_hinf_frequency_hz: passive_peak.frequency_hz,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_linear_plant_is_the_simulated_full_car_at_small_motions() {
        // Small displacements and rates of every body and wheel coordinate:
        // the linear plant's body accelerations, deflections and tyre loads
        // equal the simulated car's with u = 0 (the damper's a3 part only).
        use crate::core::control::DamperInput;
        use crate::sim::full_car::{FullCar, FullCarState};
        use crate::sim::road::RoadSample;
        let vehicle = Vehicle::paper();
        let weights = Weights {
            comfort: 1.0,
            stroke: 1.0,
            tyre_load: 1.0,
            force: 1.0,
        };
        let plant = full_car_weighted_plant(&vehicle, &weights, &weights);
        let car = FullCar::from_vehicle(&vehicle);
        let elevations = [2e-3, -1e-3, 4e-4, 1.5e-3];
        let road = elevations.map(|elevation_m| RoadSample {
            elevation_m,
            rate_mps: 0.0,
        });
        let state = FullCarState {
            body: [1e-3, -2e-4, 3e-4],
            body_rate: [2e-2, 1e-2, -3e-2],
            wheel: [-1e-3, 2e-3, 5e-4, -7e-4],
            wheel_rate: [4e-2, -1e-2, 2e-2, 3e-2],
        };
        let mut x = DMatrix::zeros(plant.states(), 1);
        for j in 0..3 {
            x[(BODY + j, 0)] = state.body[j];
            x[(BODY_RATE + j, 0)] = state.body_rate[j];
        }
        for i in 0..4 {
            x[(WHEEL + i, 0)] = state.wheel[i];
            x[(WHEEL_RATE + i, 0)] = state.wheel_rate[i];
            x[(ROAD + i, 0)] = elevations[i];
        }
        let close = |linear: f64, simulated: f64, what: &str| {
            assert!(
                (linear - simulated).abs() <= 1e-9 * simulated.abs().max(1e-3),
                "{what}: linear {linear}, simulated {simulated}"
            );
        };
        let derivative = &plant.a * &x;
        let out = car.outputs(&state, &road, &[DamperInput::Force(0.0); 4]);
        close(derivative[(BODY_RATE, 0)], out.heave_accel_mps2, "heave");
        close(
            derivative[(BODY_RATE + 1, 0)],
            out.pitch_accel_radps2,
            "pitch",
        );
        close(
            derivative[(BODY_RATE + 2, 0)],
            out.roll_accel_radps2,
            "roll",
        );
        let y = &plant.c_y * &x;
        let z = &plant.c_z * &x;
        for corner in Corner::ALL {
            let i = corner as usize;
            let sim = out.corners[i];
            close(y[(2 * i, 0)], sim.deflection_m, "deflection");
            close(y[(2 * i + 1, 0)], sim.deflection_rate_mps, "rate");
            close(z[(5 + i, 0)], sim.ndtl, "tyre load");
            close(
                z[(1 + i, 0)],
                sim.deflection_m / vehicle.quarter_car.max_deflection_m,
                "stroke",
            );
            // The wheel's acceleration, from the simulated forces:
            // (tyre − support)/mu − g with the static loads cancelling,
            // (ΔFtyre + k·zdef + Fdamper)/mu.
            let params = &car.params;
            let wheel_accel = (sim.dynamic_tyre_load_n
                + params.spring_n_per_m(corner) * sim.deflection_m
                + sim.damper_force_n)
                / params.unsprung_mass_kg(corner);
            close(derivative[(WHEEL_RATE + i, 0)], wheel_accel, "wheel");
        }
        // A road velocity w under each wheel raises its road state only.
        for i in 0..4 {
            for r in 0..plant.states() {
                let expected = if r == ROAD + i { 1.0 } else { 0.0 };
                assert_eq!(plant.b_road[(r, i)], expected, "road {i} into state {r}");
            }
            assert!(
                (plant.a[(ROAD + i, ROAD + i)] + std::f64::consts::TAU * ROAD_LEAK_HZ).abs()
                    < 1e-15
            );
        }
        // A damper force u at FL pushes the body down and the wheel up.
        let mut u = DMatrix::zeros(4, 1);
        u[(0, 0)] = 100.0;
        let pushed = &plant.b * &u;
        assert!(pushed[(BODY_RATE, 0)] < 0.0 && pushed[(WHEEL_RATE, 0)] > 0.0);
        let forced = car.outputs(
            &FullCarState::default(),
            &road,
            &[
                DamperInput::Force(100.0),
                DamperInput::Force(0.0),
                DamperInput::Force(0.0),
                DamperInput::Force(0.0),
            ],
        );
        close(pushed[(BODY_RATE, 0)], forced.heave_accel_mps2, "u heave");
        close(
            pushed[(BODY_RATE + 1, 0)],
            forced.pitch_accel_radps2,
            "u pitch",
        );
        close(
            pushed[(BODY_RATE + 2, 0)],
            forced.roll_accel_radps2,
            "u roll",
        );
    }

    /// C·(sI − A)⁻¹·B[:, input] + D[:, input] of output `row` at s, by
    /// the weighting filter's own evaluation ([`crate::offline::weighting::Siso::at`]).
    fn transfer(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        c: &DMatrix<f64>,
        d: &DMatrix<f64>,
        row: usize,
        input: usize,
        s: nalgebra::Complex<f64>,
    ) -> nalgebra::Complex<f64> {
        crate::offline::weighting::Siso {
            a: a.clone(),
            b: b.columns(input, 1).into_owned(),
            c: c.rows(row, 1).into_owned(),
            d: d[(row, input)],
        }
        .at(s)
    }

    #[test]
    fn the_comfort_output_is_wk_of_the_heave_acceleration_from_road_and_damper() {
        // From a damper force and from a road input, the comfort entry's
        // transfer is |Wk| times the heave acceleration's, at every frequency.
        let vehicle = Vehicle::paper();
        let weights = Weights {
            comfort: 2.0,
            stroke: 0.0,
            tyre_load: 0.0,
            force: 0.0,
        };
        let plant = full_car_weighted_plant(&vehicle, &weights, &weights);
        assert_eq!(plant.c_z.nrows(), 1, "only the comfort entry is weighted");
        let accel_c = plant.a.rows(BODY_RATE, 1).into_owned();
        let accel_d = plant.b.rows(BODY_RATE, 1).into_owned();
        let no_d = DMatrix::zeros(1, 4);
        let wk = wk_filter();
        for hz in [0.5, 1.0, 4.0, 8.0, 12.0] {
            let s = nalgebra::Complex::new(0.0, std::f64::consts::TAU * hz);
            for (b, d_accel, d_z, what) in [
                (&plant.b, &accel_d, &plant.d_z, "damper force"),
                (&plant.b_road, &no_d, &no_d, "road"),
            ] {
                for input in [0, 3] {
                    let comfort = transfer(&plant.a, b, &plant.c_z, d_z, 0, input, s);
                    let accel = transfer(&plant.a, b, &accel_c, d_accel, 0, input, s);
                    let expected = accel * wk.at(s) * 2.0;
                    assert!(
                        (comfort - expected).norm() <= 1e-9 * expected.norm(),
                        "{what} {input} at {hz} Hz: {comfort} against {expected}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_shipped_axle_gains_are_stable_on_the_full_car_and_a_bad_gain_is_caught() {
        let vehicle = Vehicle::paper();
        let set = crate::files::gain::GainSet::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config/gain-axles.toml"
        )))
        .unwrap();
        let (front, rear) = (set.for_axle(Axle::Front), set.for_axle(Axle::Rear));
        let weights =
            |f: &crate::files::gain::GainFile| f.design.as_ref().unwrap().weights.unwrap();
        let (wf, wr) = (weights(front), weights(rear));
        let figures = full_car_figures(&vehicle, [&wf, &wr], front.td_s, front.gain(), rear.gain());
        eprintln!("{figures:?}");
        assert!(figures.stable(), "{figures:?}");
        assert!(figures.hinf_norm.is_finite() && figures.hinf_norm > 0.0);
        // No gain is the passive car, to the bit.
        let zero = OutputFeedbackGain {
            deflection_n_per_m: 0.0,
            deflection_rate_ns_per_m: 0.0,
        };
        let passive = full_car_figures(&vehicle, [&wf, &wr], front.td_s, zero, zero);
        assert_eq!(
            passive.wk_heave_hinf_norm,
            passive.passive_wk_heave_hinf_norm
        );
        assert_eq!(
            passive.wk_heave_hinf_norm,
            figures.passive_wk_heave_hinf_norm
        );
        // A rear gain that cancels the damper's a3 and the spring (a pushing
        // damper) leaves the body and rear wheels without damping or support:
        // caught as unstable on the full car.
        let pushing = OutputFeedbackGain {
            deflection_n_per_m: -3.0 * 13_000.0,
            deflection_rate_ns_per_m: -3.0 * vehicle.damper.a3_ns_per_m,
        };
        let bad = full_car_figures(&vehicle, [&wf, &wr], front.td_s, front.gain(), pushing);
        assert!(!bad.stable(), "{bad:?}");
        assert!(bad.hinf_norm.is_infinite() && bad.wk_heave_hinf_norm.is_infinite());
    }
}
