//! Seven-degree-of-freedom full-vehicle plant: body heave, pitch and roll plus
//! four unsprung masses, with the paper's MR damper (eq. 1) at every corner,
//! two road tracks (left/right, the rear wheels following the front ones),
//! full-car metrics (comfort, road holding, energy) and a closed-loop runner
//! that applies the quarter-car [`Controller`] at each corner as the daemon
//! would (one control step of delay, like a CAN loop).
//!
//! # Coordinates and sign convention (ISO 8855: x forward, y left, z up)
//!
//! * heave `z` of the body's centre of gravity, m, positive up;
//! * pitch `θ`, rad, **positive nose-down** (right-handed about y pointing
//!   left, as ISO 8855 has it);
//! * roll `φ`, rad, **positive left side up / right side down** (right-handed
//!   about x pointing forward);
//! * wheel heights `zu[c]`, m, positive up, in the corner order
//!   [`Corner::FrontLeft`], `FrontRight`, `RearLeft`, `RearRight`.
//!
//! Small-angle kinematics: the body point above corner `c` is
//! `z_c = z + x_c·θ + y_c·φ` with `x_c = −a` at the front axle, `+b` at the
//! rear, and `y_c = +t/2` on the left, `−t/2` on the right. So
//! `z_FL = z − a·θ + (t_f/2)·φ`, `z_RR = z + b·θ − (t_r/2)·φ`.
//!
//! Positions are measured from the static equilibrium on a flat road (as the
//! quarter car's are), but gravity and the static spring and tyre loads are
//! written out, so that tyre lift-off is physical: the tyre force is
//! `max(0, T0 + kt·(zr − zu))`, it never pulls.
//!
//! The suspension deflection `zdef = z_c − zu` (extension positive) and its
//! rate are what the corner's LVDT measures. The damper force follows the
//! quarter car's convention (positive resists extension), so the upward force
//! of corner `c` on the body is `P_c − k·zdef − F_damper`, with `P_c` the
//! static sprung load of the corner.
//!
//! # Default parameters
//!
//! [`FullCarParams::jazar`]: R. N. Jazar, *Vehicle Dynamics: Theory and
//! Application*, 2nd ed., Springer, New York, 2014, chapter "Vehicle
//! Vibrations", the full-car vibrating-model example: sprung mass m = 840 kg,
//! Ix = 820 kg·m², Iy = 1100 kg·m², a1 = 1.4 m, a2 = 1.47 m, b1 = 0.7 m,
//! b2 = 0.75 m, kf = 10 kN/m, kr = 13 kN/m, ktf = ktr = 200 kN/m,
//! mf = 53 kg, mr = 76 kg (the values as a public MATLAB implementation
//! that cites the example reproduces them). Two simplifications: the centre of gravity is put on the
//! centre-line (track b1 + b2 = 1.45 m on both axles; the book's 25 mm lateral
//! offset would make a symmetric road roll the car) and the book's front
//! anti-roll bar (kR = 10 kN·m/rad) is left out. Its passive dampers are
//! replaced by the paper's MR damper. The static sprung load per corner is
//! 215 kg front and 205 kg rear, against the paper's quarter car's 243.2 kg
//! (Table 1), and the springs (10/13 kN/m) bracket its 10.68 kN/m, so the
//! quarter-car gain is used near the operating point it was designed for. The
//! tyre is the book's 200 kN/m, far stiffer than Table 1's 25.3 kN/m.
//!
//! Coil resistance: 5 Ω, the LORD RD-8040-1 MR damper product bulletin's
//! coil resistance at ambient temperature (it gives about 7 Ω at 71 °C); the
//! paper's damper is of that family. Treat the coil power as an estimate
//! proportional to this resistance.
//!
//! The two road tracks it drives on are [`crate::sim::road::RoadTracks`].

use crate::core::control::{Controller, DamperInput, Measurement};
use crate::model::damper::MrDamper;
use crate::model::full_car::{Corner, FullCarParams};
use crate::model::vehicle::{MrDamperParams, Vehicle, GRAVITY_MPS2};
use crate::sim::closed_loop::{quantise_measurement, quantise_output, Quantisation};
use crate::sim::metrics::{max_abs, rms, wk_weighted_rms};
use crate::sim::plant::CurrentLag;
use crate::sim::road::RoadSample;
/// The two-track roads live with the other roads; re-exported for the full car's users.
pub use crate::sim::road::{isotropic_coherence, x_bessel_k1, Pothole, RoadTracks, Side, Track};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

// ---------------------------------------------------------------------------
// Plant
// ---------------------------------------------------------------------------

/// The 14 states: body heave/pitch/roll and the four wheel heights, and
/// their rates. Zero is the static equilibrium on a flat road.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FullCarState {
    /// [heave m, pitch rad (nose-down +), roll rad (left up +)].
    pub body: [f64; 3],
    /// Rates of `body`: [m/s, rad/s, rad/s].
    pub body_rate: [f64; 3],
    /// Wheel heights, FL, FR, RL, RR, m.
    pub wheel: [f64; 4],
    /// Wheel vertical velocities, FL, FR, RL, RR, m/s.
    pub wheel_rate: [f64; 4],
}

impl FullCarState {
    fn axpy(&self, h: f64, d: &FullCarState) -> FullCarState {
        let mut out = *self;
        for i in 0..3 {
            out.body[i] += h * d.body[i];
            out.body_rate[i] += h * d.body_rate[i];
        }
        for i in 0..4 {
            out.wheel[i] += h * d.wheel[i];
            out.wheel_rate[i] += h * d.wheel_rate[i];
        }
        out
    }

    fn rk4_combine(&self, h: f64, k: [&FullCarState; 4]) -> FullCarState {
        let w = |a: f64, b: f64, c: f64, d: f64| h / 6.0 * (a + 2.0 * (b + c) + d);
        let mut out = *self;
        for i in 0..3 {
            out.body[i] += w(k[0].body[i], k[1].body[i], k[2].body[i], k[3].body[i]);
            out.body_rate[i] += w(
                k[0].body_rate[i],
                k[1].body_rate[i],
                k[2].body_rate[i],
                k[3].body_rate[i],
            );
        }
        for i in 0..4 {
            out.wheel[i] += w(k[0].wheel[i], k[1].wheel[i], k[2].wheel[i], k[3].wheel[i]);
            out.wheel_rate[i] += w(
                k[0].wheel_rate[i],
                k[1].wheel_rate[i],
                k[2].wheel_rate[i],
                k[3].wheel_rate[i],
            );
        }
        out
    }
}

/// One corner's outputs at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CornerOutputs {
    /// `z_c − zu`, m (extension +): what the LVDT reads.
    pub deflection_m: f64,
    /// Rate of `deflection_m`, m/s (extension +).
    pub deflection_rate_mps: f64,
    /// Absolute vertical velocity of the body above the corner (skyhook).
    pub body_velocity_mps: f64,
    /// Tyre force minus its static value, N (more load +); −T0 at lift-off.
    pub dynamic_tyre_load_n: f64,
    /// `(T0 − T)/T0`: the quarter car's sign (kt·(zu − zr)/T0 in contact,
    /// positive unloading); 1 when the tyre has lifted off.
    pub ndtl: f64,
    /// Damper force, N (positive resists extension).
    pub damper_force_n: f64,
}

/// Body accelerations and the four corners' outputs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FullCarOutputs {
    /// Heave acceleration of the CG, m/s², up +.
    pub heave_accel_mps2: f64,
    /// rad/s², nose-down +.
    pub pitch_accel_radps2: f64,
    /// rad/s², left up +.
    pub roll_accel_radps2: f64,
    /// Per corner, FL, FR, RL, RR.
    pub corners: [CornerOutputs; 4],
}

/// The full car with its four MR dampers (the same damper at each corner).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FullCar {
    /// Vehicle parameters.
    pub params: FullCarParams,
    /// The MR damper model used at every corner.
    pub damper: MrDamper,
    lever_x: [f64; 4],
    lever_y: [f64; 4],
    spring: [f64; 4],
    tyre: [f64; 4],
    unsprung: [f64; 4],
    sprung_load: [f64; 4],
    tyre_load: [f64; 4],
}

struct CornerForces {
    deflection: [f64; 4],
    rate: [f64; 4],
    body_velocity: [f64; 4],
    damper: [f64; 4],
    /// Upward force of the suspension on the body, N (P − k·zdef − F).
    support: [f64; 4],
    /// Tyre force on the wheel, N, ≥ 0.
    tyre: [f64; 4],
}

impl FullCar {
    /// A full car from its parameters and damper; derives the per-corner
    /// lever arms, stiffnesses, masses and static loads.
    pub fn new(params: FullCarParams, damper: MrDamperParams) -> Self {
        let mut car = FullCar {
            params,
            damper: MrDamper::new(damper),
            lever_x: [0.0; 4],
            lever_y: [0.0; 4],
            spring: [0.0; 4],
            tyre: [0.0; 4],
            unsprung: [0.0; 4],
            sprung_load: [0.0; 4],
            tyre_load: [0.0; 4],
        };
        for c in Corner::ALL {
            let i = c as usize;
            (car.lever_x[i], car.lever_y[i]) = params.lever_arms_m(c);
            car.spring[i] = params.spring_n_per_m(c);
            car.tyre[i] = params.tyre_stiffness_n_per_m(c);
            car.unsprung[i] = params.unsprung_mass_kg(c);
            car.sprung_load[i] = params.static_sprung_load_n(c);
            car.tyre_load[i] = params.static_tyre_load_n(c);
        }
        car
    }

    /// From a vehicle file: its `[full_car]` table (or the default set) and
    /// its damper.
    pub fn from_vehicle(vehicle: &Vehicle) -> Self {
        Self::new(FullCarParams::from_vehicle(vehicle), vehicle.damper)
    }

    /// Static tyre loads, FL, FR, RL, RR, N.
    pub fn static_tyre_loads_n(&self) -> [f64; 4] {
        self.tyre_load
    }

    /// At rest on the road under the corners: wheels on the road, the body
    /// placed on the plane that best fits the four contact heights (exact
    /// when they are coplanar), springs at their static length where it fits.
    pub fn state_at_rest_on(&self, road: &[RoadSample; 4]) -> FullCarState {
        let fit = |v: [f64; 4]| {
            let a = self.params.cg_to_front_axle_m;
            let front = 0.5 * (v[0] + v[1]);
            let rear = 0.5 * (v[2] + v[3]);
            let pitch = (rear - front) / self.params.wheelbase_m();
            let roll = 0.5
                * ((v[0] - v[1]) / self.params.front_track_m
                    + (v[2] - v[3]) / self.params.rear_track_m);
            [front + a * pitch, pitch, roll]
        };
        let z = road.map(|r| r.elevation_m);
        let zd = road.map(|r| r.rate_mps);
        FullCarState {
            body: fit(z),
            body_rate: fit(zd),
            wheel: z,
            wheel_rate: zd,
        }
    }

    /// Damper force of one corner, N, as `QuarterCar::damper_force_n` does it.
    #[inline]
    pub fn damper_force_n(&self, deflection_m: f64, rate_mps: f64, input: DamperInput) -> f64 {
        self.damper.force_for(deflection_m, rate_mps, input)
    }

    #[inline]
    fn forces(
        &self,
        s: &FullCarState,
        road: &[RoadSample; 4],
        input: &[DamperInput; 4],
    ) -> CornerForces {
        let mut f = CornerForces {
            deflection: [0.0; 4],
            rate: [0.0; 4],
            body_velocity: [0.0; 4],
            damper: [0.0; 4],
            support: [0.0; 4],
            tyre: [0.0; 4],
        };
        for i in 0..4 {
            let body_z = s.body[0] + self.lever_x[i] * s.body[1] + self.lever_y[i] * s.body[2];
            let body_v = s.body_rate[0]
                + self.lever_x[i] * s.body_rate[1]
                + self.lever_y[i] * s.body_rate[2];
            let deflection = body_z - s.wheel[i];
            let rate = body_v - s.wheel_rate[i];
            let damper = self.damper_force_n(deflection, rate, input[i]);
            f.deflection[i] = deflection;
            f.rate[i] = rate;
            f.body_velocity[i] = body_v;
            f.damper[i] = damper;
            f.support[i] = self.sprung_load[i] - self.spring[i] * deflection - damper;
            // Lift-off: the tyre pushes or does nothing, it never pulls.
            f.tyre[i] =
                (self.tyre_load[i] + self.tyre[i] * (road[i].elevation_m - s.wheel[i])).max(0.0);
        }
        f
    }

    #[inline]
    fn accelerations(&self, f: &CornerForces) -> ([f64; 3], [f64; 4]) {
        let p = &self.params;
        let mut heave = -p.sprung_mass_kg * GRAVITY_MPS2;
        let mut pitch = 0.0;
        let mut roll = 0.0;
        let mut wheel = [0.0; 4];
        for i in 0..4 {
            heave += f.support[i];
            pitch += self.lever_x[i] * f.support[i];
            roll += self.lever_y[i] * f.support[i];
            wheel[i] = (f.tyre[i] - f.support[i]) / self.unsprung[i] - GRAVITY_MPS2;
        }
        (
            [
                heave / p.sprung_mass_kg,
                pitch / p.pitch_inertia_kg_m2,
                roll / p.roll_inertia_kg_m2,
            ],
            wheel,
        )
    }

    #[inline]
    fn derivative(
        &self,
        s: &FullCarState,
        road: &[RoadSample; 4],
        input: &[DamperInput; 4],
    ) -> FullCarState {
        let f = self.forces(s, road, input);
        let (body_acc, wheel_acc) = self.accelerations(&f);
        FullCarState {
            body: s.body_rate,
            body_rate: body_acc,
            wheel: s.wheel_rate,
            wheel_rate: wheel_acc,
        }
    }

    /// One classical RK4 step of `dt_s` from `t_s`, damper inputs held.
    pub fn rk4_step(
        &self,
        s: &FullCarState,
        t_s: f64,
        dt_s: f64,
        tracks: &RoadTracks,
        input: &[DamperInput; 4],
    ) -> FullCarState {
        let half = 0.5 * dt_s;
        let r0 = tracks.corners(t_s);
        let rh = tracks.corners(t_s + half);
        let r1 = tracks.corners(t_s + dt_s);
        let k1 = self.derivative(s, &r0, input);
        let k2 = self.derivative(&s.axpy(half, &k1), &rh, input);
        let k3 = self.derivative(&s.axpy(half, &k2), &rh, input);
        let k4 = self.derivative(&s.axpy(dt_s, &k3), &r1, input);
        s.rk4_combine(dt_s, [&k1, &k2, &k3, &k4])
    }

    /// Advances one control period `td_s` in `substeps` RK4 steps.
    pub fn advance(
        &self,
        s: &FullCarState,
        t_s: f64,
        td_s: f64,
        substeps: usize,
        tracks: &RoadTracks,
        input: &[DamperInput; 4],
    ) -> FullCarState {
        let n = substeps.max(1);
        let h = td_s / n as f64;
        let mut out = *s;
        for j in 0..n {
            out = self.rk4_step(&out, t_s + j as f64 * h, h, tracks, input);
        }
        out
    }

    /// What the four LVDTs read (plus the body velocity above each corner,
    /// which only skyhook uses).
    pub fn measure(&self, s: &FullCarState) -> [Measurement; 4] {
        let mut out = [Measurement::default(); 4];
        for (i, m) in out.iter_mut().enumerate() {
            let body_v = s.body_rate[0]
                + self.lever_x[i] * s.body_rate[1]
                + self.lever_y[i] * s.body_rate[2];
            let body_z = s.body[0] + self.lever_x[i] * s.body[1] + self.lever_y[i] * s.body[2];
            *m = Measurement {
                deflection_m: body_z - s.wheel[i],
                deflection_rate_mps: body_v - s.wheel_rate[i],
                body_velocity_mps: Some(body_v),
            };
        }
        out
    }

    /// Body accelerations and per-corner outputs at state `s`, with the
    /// road under the corners and the damper inputs given.
    pub fn outputs(
        &self,
        s: &FullCarState,
        road: &[RoadSample; 4],
        input: &[DamperInput; 4],
    ) -> FullCarOutputs {
        let f = self.forces(s, road, input);
        let (body_acc, _) = self.accelerations(&f);
        let mut corners = [CornerOutputs::default(); 4];
        for (i, c) in corners.iter_mut().enumerate() {
            let dynamic = f.tyre[i] - self.tyre_load[i];
            *c = CornerOutputs {
                deflection_m: f.deflection[i],
                deflection_rate_mps: f.rate[i],
                body_velocity_mps: f.body_velocity[i],
                dynamic_tyre_load_n: dynamic,
                ndtl: -dynamic / self.tyre_load[i],
                damper_force_n: f.damper[i],
            };
        }
        FullCarOutputs {
            heave_accel_mps2: body_acc[0],
            pitch_accel_radps2: body_acc[1],
            roll_accel_radps2: body_acc[2],
            corners,
        }
    }

    /// Kinetic plus potential energy (gravity, springs with their static
    /// preload, tyres while in contact), J, zero at the static equilibrium
    /// on a flat road. Conserved without damping on a flat road.
    pub fn mechanical_energy_j(&self, s: &FullCarState, road: &[RoadSample; 4]) -> f64 {
        let p = &self.params;
        let mut e = 0.5 * p.sprung_mass_kg * s.body_rate[0].powi(2)
            + 0.5 * p.pitch_inertia_kg_m2 * s.body_rate[1].powi(2)
            + 0.5 * p.roll_inertia_kg_m2 * s.body_rate[2].powi(2)
            + p.sprung_mass_kg * GRAVITY_MPS2 * s.body[0];
        for i in 0..4 {
            let body_z = s.body[0] + self.lever_x[i] * s.body[1] + self.lever_y[i] * s.body[2];
            let d = body_z - s.wheel[i];
            let tyre = s.wheel[i] - road[i].elevation_m;
            e += 0.5 * self.unsprung[i] * s.wheel_rate[i].powi(2)
                + self.unsprung[i] * GRAVITY_MPS2 * s.wheel[i]
                - self.sprung_load[i] * d
                + 0.5 * self.spring[i] * d * d
                - self.tyre_load[i] * tyre
                + 0.5 * self.tyre[i] * tyre * tyre;
        }
        e
    }
}

// ---------------------------------------------------------------------------
// Metrics and closed loop
// ---------------------------------------------------------------------------

/// Metrics of a full-car run (serialisable for `damper-lab sim --full-car --json`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FullCarMetrics {
    /// RMS heave acceleration at the CG, m/s².
    pub rms_heave_accel: f64,
    /// ISO 2631-1 Wk-weighted RMS heave acceleration, m/s².
    pub wk_rms_heave_accel: f64,
    /// RMS pitch acceleration, rad/s².
    pub rms_pitch_accel: f64,
    /// RMS roll acceleration, rad/s².
    pub rms_roll_accel: f64,
    /// max |zdef| per corner (FL, FR, RL, RR), m.
    pub max_deflection: [f64; 4],
    /// max |NDTL| per corner (≥ 1 means the tyre left the road).
    pub max_ndtl: [f64; 4],
    /// Mean MR coil power Σ i²·R over the four corners, W.
    pub coil_power_w: f64,
    /// Active only: mean Σ |u·żdef| over the four actuators, W.
    pub actuator_power_abs_w: f64,
    /// Active only: mean Σ max(0, −u·żdef), the power the actuators must
    /// supply (u resists extension when positive, so −u·żdef > 0 is work
    /// done on the car), W.
    pub actuator_power_positive_w: f64,
}

/// Time series of a full-car run, one sample per control period.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FullCarTrace {
    /// Sample time, s.
    pub time_s: Vec<f64>,
    /// Heave acceleration of the CG, m/s², up +.
    pub heave_accel_mps2: Vec<f64>,
    /// Pitch acceleration, rad/s², nose-down +.
    pub pitch_accel_radps2: Vec<f64>,
    /// Roll acceleration, rad/s², left up +.
    pub roll_accel_radps2: Vec<f64>,
    /// Heave of the CG, m, up +.
    pub heave_m: Vec<f64>,
    /// Pitch, rad, nose-down +.
    pub pitch_rad: Vec<f64>,
    /// Roll, rad, left up +.
    pub roll_rad: Vec<f64>,
    /// Suspension deflection per corner, m (extension +).
    pub deflection_m: [Vec<f64>; 4],
    /// Normalised dynamic tyre load per corner (see [`CornerOutputs::ndtl`]).
    pub ndtl: [Vec<f64>; 4],
    /// Applied MR coil current per corner, A (0 for an active actuator).
    pub current_a: [Vec<f64>; 4],
    /// Controllable force of the actuator (active) or NaN, N.
    pub actuator_force_n: [Vec<f64>; 4],
    /// Suspension deflection rate per corner, m/s (extension +).
    pub deflection_rate_mps: [Vec<f64>; 4],
}

impl FullCarTrace {
    /// An empty trace with room for `n` samples in every series.
    pub fn with_capacity(n: usize) -> Self {
        let v = || Vec::with_capacity(n);
        FullCarTrace {
            time_s: v(),
            heave_accel_mps2: v(),
            pitch_accel_radps2: v(),
            roll_accel_radps2: v(),
            heave_m: v(),
            pitch_rad: v(),
            roll_rad: v(),
            deflection_m: [v(), v(), v(), v()],
            ndtl: [v(), v(), v(), v()],
            current_a: [v(), v(), v(), v()],
            actuator_force_n: [v(), v(), v(), v()],
            deflection_rate_mps: [v(), v(), v(), v()],
        }
    }

    /// Metrics of the trace, sampled at `sample_rate_hz` (for the Wk filter),
    /// with coil power from `coil_resistance_ohm`, Ω.
    pub fn metrics(&self, sample_rate_hz: f64, coil_resistance_ohm: f64) -> FullCarMetrics {
        let n = self.time_s.len().max(1) as f64;
        let mut coil = 0.0;
        let mut abs_power = 0.0;
        let mut positive = 0.0;
        for c in 0..4 {
            for k in 0..self.time_s.len() {
                coil += self.current_a[c][k].powi(2) * coil_resistance_ohm;
                let u = self.actuator_force_n[c][k];
                if u.is_finite() {
                    let p = u * self.deflection_rate_mps[c][k];
                    abs_power += p.abs();
                    positive += (-p).max(0.0);
                }
            }
        }
        FullCarMetrics {
            rms_heave_accel: rms(&self.heave_accel_mps2),
            wk_rms_heave_accel: wk_weighted_rms(&self.heave_accel_mps2, sample_rate_hz),
            rms_pitch_accel: rms(&self.pitch_accel_radps2),
            rms_roll_accel: rms(&self.roll_accel_radps2),
            max_deflection: std::array::from_fn(|c| max_abs(&self.deflection_m[c])),
            max_ndtl: std::array::from_fn(|c| max_abs(&self.ndtl[c])),
            coil_power_w: coil / n,
            actuator_power_abs_w: abs_power / n,
            actuator_power_positive_w: positive / n,
        }
    }

    /// CSV with a header, one row per sample: time, body accelerations and
    /// positions, then per corner (FL, FR, RL, RR) deflection, rate, NDTL and
    /// coil current.
    pub fn write_csv(&self, out: &mut impl std::io::Write) -> std::io::Result<()> {
        write!(
            out,
            "t_s,heave_accel_mps2,pitch_accel_radps2,roll_accel_radps2,heave_m,pitch_rad,roll_rad"
        )?;
        for c in ["fl", "fr", "rl", "rr"] {
            write!(
                out,
                ",deflection_{c}_m,deflection_rate_{c}_mps,ndtl_{c},current_{c}_a"
            )?;
        }
        writeln!(out)?;
        for k in 0..self.time_s.len() {
            write!(
                out,
                "{:.6},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e}",
                self.time_s[k],
                self.heave_accel_mps2[k],
                self.pitch_accel_radps2[k],
                self.roll_accel_radps2[k],
                self.heave_m[k],
                self.pitch_rad[k],
                self.roll_rad[k]
            )?;
            for c in 0..4 {
                write!(
                    out,
                    ",{:.6e},{:.6e},{:.6e},{:.6}",
                    self.deflection_m[c][k],
                    self.deflection_rate_mps[c][k],
                    self.ndtl[c][k],
                    self.current_a[c][k]
                )?;
            }
            writeln!(out)?;
        }
        Ok(())
    }

    /// Appends one sample: time (s), the state the sample was taken in, the
    /// outputs at that state and the damper inputs acting. The one recorder
    /// of a full-car step: [`FullCarStepper::step`] calls it for the offline
    /// loop and the plant emulator alike.
    pub fn push(
        &mut self,
        t_s: f64,
        state: &FullCarState,
        out: &FullCarOutputs,
        applied: &[DamperInput; 4],
    ) {
        self.time_s.push(t_s);
        self.heave_accel_mps2.push(out.heave_accel_mps2);
        self.pitch_accel_radps2.push(out.pitch_accel_radps2);
        self.roll_accel_radps2.push(out.roll_accel_radps2);
        self.heave_m.push(state.body[0]);
        self.pitch_rad.push(state.body[1]);
        self.roll_rad.push(state.body[2]);
        for (c, (o, input)) in out.corners.iter().zip(applied).enumerate() {
            self.deflection_m[c].push(o.deflection_m);
            self.deflection_rate_mps[c].push(o.deflection_rate_mps);
            self.ndtl[c].push(o.ndtl);
            let (current, force) = match *input {
                DamperInput::Current(i) => (i, f64::NAN),
                DamperInput::Force(u) => (0.0, u),
            };
            self.current_a[c].push(current);
            self.actuator_force_n[c].push(force);
        }
    }
}

/// The full car as a deterministic step machine, the counterpart of the
/// quarter car's [`crate::sim::Corner`]: the car, its state and time, the
/// coil lags and the trace it records. [`simulate_full_car`] and the plant
/// emulator (`sim::emulator`) both step this, so the emulated vehicle on the
/// bus and the offline loop integrate, record and score a run with the same
/// code: only where the four commands come from differs.
#[derive(Debug, Clone)]
pub struct FullCarStepper {
    /// The car.
    pub car: FullCar,
    /// Its state now.
    pub state: FullCarState,
    /// Control period Td, s.
    pub td_s: f64,
    /// RK4 sub-steps per period.
    pub substeps: usize,
    /// What the car did, one sample per step.
    pub trace: FullCarTrace,
    /// Periods stepped so far (time is `steps·Td`, not a running sum, so a
    /// long run does not drift off the road's sample grid).
    steps: u64,
    lags: Option<[CurrentLag; 4]>,
}

impl FullCarStepper {
    /// The car at rest on `tracks` at t = 0, stepped every `td_s` (s) in
    /// `substeps` RK4 steps, with a first-order coil lag of
    /// `current_time_constant_s` (s) per corner when given.
    pub fn new(
        car: FullCar,
        tracks: &RoadTracks,
        td_s: f64,
        substeps: usize,
        current_time_constant_s: Option<f64>,
    ) -> Self {
        FullCarStepper {
            state: car.state_at_rest_on(&tracks.corners(0.0)),
            car,
            td_s,
            substeps,
            trace: FullCarTrace::default(),
            steps: 0,
            lags: current_time_constant_s.map(|tau| [CurrentLag::new(tau); 4]),
        }
    }

    /// Simulated time now, s.
    pub fn time_s(&self) -> f64 {
        self.steps as f64 * self.td_s
    }

    /// What the four LVDTs read now, FL, FR, RL, RR.
    pub fn measure(&self) -> [Measurement; 4] {
        self.car.measure(&self.state)
    }

    /// One control period with the four `commanded` inputs held: each
    /// current through its coil lag (if any), the sample of this period
    /// recorded ([`FullCarTrace::push`]), then the car integrated.
    pub fn step(&mut self, tracks: &RoadTracks, commanded: &[DamperInput; 4]) {
        let t = self.time_s();
        let mut applied = *commanded;
        if let Some(lags) = self.lags.as_mut() {
            for (input, lag) in applied.iter_mut().zip(lags.iter_mut()) {
                if let DamperInput::Current(i) = *input {
                    *input = DamperInput::Current(lag.follow(i, self.td_s));
                }
            }
        }
        let out = self.car.outputs(&self.state, &tracks.corners(t), &applied);
        self.trace.push(t, &self.state, &out, &applied);
        self.state = self
            .car
            .advance(&self.state, t, self.td_s, self.substeps, tracks, &applied);
        self.steps += 1;
    }

    /// The metrics of the trace so far (Wk filter at 1/Td, coil power from
    /// the car's coil resistance).
    pub fn metrics(&self) -> FullCarMetrics {
        self.trace
            .metrics(1.0 / self.td_s, self.car.params.coil_resistance_ohm)
    }
}

/// What `damper-lab sim --full-car --json` (per suspension) and
/// `damper-plant --full-car --json` print: one struct, so the two tools
/// cannot drift apart in field names, and the worst corner beside the four.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FullCarSummary {
    /// RMS heave acceleration at the CG, m/s².
    pub rms_heave_accel: f64,
    /// ISO 2631-1 Wk-weighted RMS heave acceleration, m/s².
    pub wk_rms_heave_accel: f64,
    /// RMS pitch acceleration, rad/s².
    pub rms_pitch_accel: f64,
    /// RMS roll acceleration, rad/s².
    pub rms_roll_accel: f64,
    /// max |zdef| over the four corners, m.
    pub max_deflection: f64,
    /// max |NDTL| over the four corners.
    pub max_ndtl: f64,
    /// Mean MR coil power of the four dampers, W.
    pub coil_power_w: f64,
    /// Active only: mean Σ |u·żdef|, W.
    pub actuator_power_w: f64,
    /// Active only: mean power the actuators supply, W.
    pub actuator_power_positive_w: f64,
    /// Per corner, FL, FR, RL, RR.
    pub per_corner: FullCarCornerSummary,
}

/// The per-corner part of [`FullCarSummary`], FL, FR, RL, RR.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FullCarCornerSummary {
    /// max |zdef| per corner, m.
    pub max_deflection: [f64; 4],
    /// max |NDTL| per corner.
    pub max_ndtl: [f64; 4],
}

impl From<FullCarMetrics> for FullCarSummary {
    fn from(m: FullCarMetrics) -> Self {
        FullCarSummary {
            rms_heave_accel: m.rms_heave_accel,
            wk_rms_heave_accel: m.wk_rms_heave_accel,
            rms_pitch_accel: m.rms_pitch_accel,
            rms_roll_accel: m.rms_roll_accel,
            max_deflection: m.max_deflection.iter().cloned().fold(0.0, f64::max),
            max_ndtl: m.max_ndtl.iter().cloned().fold(0.0, f64::max),
            coil_power_w: m.coil_power_w,
            actuator_power_w: m.actuator_power_abs_w,
            actuator_power_positive_w: m.actuator_power_positive_w,
            per_corner: FullCarCornerSummary {
                max_deflection: m.max_deflection,
                max_ndtl: m.max_ndtl,
            },
        }
    }
}

/// Options of [`simulate_full_car`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FullCarSimOptions {
    /// RK4 sub-steps per control period.
    pub substeps: usize,
    /// Control periods between a measurement and the period its command acts
    /// in: 1 = a CAN loop (the default), 0 = at once.
    pub actuation_delay_steps: usize,
    /// Keep the time series in the result.
    pub keep_trace: bool,
    /// Quantisation of the LVDT signals and the setpoints (a DBC's
    /// resolution, as over CAN); none by default.
    pub quantisation: Quantisation,
    /// First-order coil current response, s (None: instantaneous).
    pub current_time_constant_s: Option<f64>,
}

impl Default for FullCarSimOptions {
    fn default() -> Self {
        FullCarSimOptions {
            substeps: 4,
            actuation_delay_steps: 1,
            keep_trace: false,
            quantisation: Quantisation::default(),
            current_time_constant_s: None,
        }
    }
}

/// Result of [`simulate_full_car`].
#[derive(Debug, Clone, PartialEq)]
pub struct FullCarResult {
    /// Metrics of the run.
    pub metrics: FullCarMetrics,
    /// Present when `keep_trace` was set.
    pub trace: Option<FullCarTrace>,
}

/// Runs the full car in closed loop: every control period each corner's
/// LVDT reading goes through its own controller (`controllers`, in
/// [`Corner::ALL`] order: FL, FR, RL, RR), of the same type the quarter car
/// and the daemon use (`Controller::SemiActive`: `u = K·y`, current by the inverse
/// model saturated to the damper's range; `Active`: ideal force `u`;
/// `Passive`: constant current), and the four commands act from the next
/// period (`actuation_delay_steps`, default 1, as over CAN).
pub fn simulate_full_car(
    params: &FullCarParams,
    damper: &MrDamperParams,
    tracks: &RoadTracks,
    controllers: &[Controller; 4],
    td_s: f64,
    duration_s: f64,
    options: &FullCarSimOptions,
) -> FullCarResult {
    let steps = (duration_s / td_s).round() as usize;
    let mut car = FullCarStepper::new(
        FullCar::new(*params, *damper),
        tracks,
        td_s,
        options.substeps,
        options.current_time_constant_s,
    );
    car.trace = FullCarTrace::with_capacity(steps);
    let q = &options.quantisation;
    let initial = controllers.map(|c| crate::sim::initial_input(&c));
    let mut pending: VecDeque<[DamperInput; 4]> =
        VecDeque::with_capacity(options.actuation_delay_steps + 1);
    for _ in 0..options.actuation_delay_steps {
        pending.push_back(initial);
    }
    for _ in 0..steps {
        let y = car.measure();
        let mut commands = initial;
        for (command, (controller, m)) in commands.iter_mut().zip(controllers.iter().zip(y)) {
            *command = quantise_output(controller.step(&quantise_measurement(m, q)), q);
        }
        pending.push_back(commands);
        let commanded = pending.pop_front().expect("queue holds delay + 1 entries");
        car.step(tracks, &commanded);
    }
    FullCarResult {
        metrics: car.metrics(),
        trace: options.keep_trace.then_some(car.trace),
    }
}

#[cfg(test)]
mod tests {
    /// The paper's bump (eq. 25) at 30 km/h, reached at t = 0.2 s.
    fn bump_30kmh() -> Bump {
        Bump {
            height_m: 0.06,
            length_m: 5.0,
            speed_mps: 30.0 / 3.6,
            start_time_s: 0.2,
        }
    }

    use super::*;
    use crate::core::control::OutputFeedbackGain;
    use crate::sim::road::{
        Bump, Iso8608, Iso8608Class, RoadProfile, SampledRoad, ISO8608_SPACING_M,
    };
    use std::path::Path;

    fn paper_damper() -> MrDamperParams {
        Vehicle::paper().damper
    }

    fn car() -> FullCar {
        FullCar::new(FullCarParams::jazar(), paper_damper())
    }

    fn semi_active() -> Controller {
        Controller::SemiActive {
            gain: OutputFeedbackGain::PAPER,
            damper: MrDamper::new(paper_damper()),
        }
    }

    #[test]
    fn parameters_are_valid_and_the_static_split_is_b_over_l() {
        let p = FullCarParams::jazar();
        p.validate().unwrap();
        let l = p.wheelbase_m();
        let front =
            p.static_sprung_load_n(Corner::FrontLeft) + p.static_sprung_load_n(Corner::FrontRight);
        let rear =
            p.static_sprung_load_n(Corner::RearLeft) + p.static_sprung_load_n(Corner::RearRight);
        let w = p.sprung_mass_kg * GRAVITY_MPS2;
        assert!((front / w - p.cg_to_rear_axle_m / l).abs() < 1e-15);
        assert!((rear / w - p.cg_to_front_axle_m / l).abs() < 1e-15);
        // Per-corner sprung mass near the paper's quarter car (243.2 kg).
        let corner_kg = p.static_sprung_load_n(Corner::FrontLeft) / GRAVITY_MPS2;
        assert!((200.0..250.0).contains(&corner_kg), "{corner_kg}");
    }

    #[test]
    fn at_rest_ndtl_and_accelerations_are_zero() {
        let car = car();
        let s = FullCarState::default();
        let road = RoadTracks::flat().corners(0.0);
        for input in [
            [DamperInput::Current(0.0); 4],
            [DamperInput::Current(1.8); 4],
            [DamperInput::Force(0.0); 4],
        ] {
            let out = car.outputs(&s, &road, &input);
            for c in out.corners {
                assert_eq!(c.ndtl, 0.0);
                assert_eq!(c.dynamic_tyre_load_n, 0.0);
                assert_eq!(c.deflection_m, 0.0);
            }
            assert!(
                out.heave_accel_mps2.abs() < 1e-12,
                "{}",
                out.heave_accel_mps2
            );
            assert!(out.pitch_accel_radps2.abs() < 1e-12);
            assert_eq!(out.roll_accel_radps2, 0.0);
        }
    }

    #[test]
    fn perturbed_car_settles_to_the_static_corner_loads() {
        let car = car();
        let p = car.params;
        let tracks = RoadTracks::flat();
        let mut s = FullCarState {
            body: [-0.03, 0.02, -0.015],
            body_rate: [0.2, -0.1, 0.3],
            wheel: [0.004, -0.002, 0.0, 0.003],
            wheel_rate: [0.0; 4],
        };
        let input = [DamperInput::Current(1.0); 4];
        let td = 1e-3;
        for k in 0..8000 {
            s = car.advance(&s, k as f64 * td, td, 4, &tracks, &input);
        }
        let out = car.outputs(&s, &tracks.corners(8.0), &input);
        let w = p.sprung_mass_kg * GRAVITY_MPS2;
        let l = p.wheelbase_m();
        let g = GRAVITY_MPS2;
        // Tyre loads written from the statics, independently of the model.
        let expected = [
            0.5 * w * p.cg_to_rear_axle_m / l + p.front_unsprung_mass_kg * g,
            0.5 * w * p.cg_to_rear_axle_m / l + p.front_unsprung_mass_kg * g,
            0.5 * w * p.cg_to_front_axle_m / l + p.rear_unsprung_mass_kg * g,
            0.5 * w * p.cg_to_front_axle_m / l + p.rear_unsprung_mass_kg * g,
        ];
        let loads: Vec<f64> = (0..4)
            .map(|i| car.static_tyre_loads_n()[i] + out.corners[i].dynamic_tyre_load_n)
            .collect();
        for i in 0..4 {
            assert!(
                (loads[i] - expected[i]).abs() < 1e-6 * expected[i],
                "corner {i}: {} vs {}",
                loads[i],
                expected[i]
            );
        }
        let front_axle = loads[0] + loads[1] - 2.0 * p.front_unsprung_mass_kg * g;
        assert!((front_axle / w - p.cg_to_rear_axle_m / l).abs() < 1e-8);
        assert!(out.heave_accel_mps2.abs() < 1e-6);
        assert!(s.body.iter().all(|x| x.abs() < 1e-8), "{:?}", s.body);
    }

    #[test]
    fn undamped_car_conserves_energy() {
        let mut damper = paper_damper();
        damper.a3_ns_per_m = 0.0; // with Force(0): no damper force at all
        let car = FullCar::new(FullCarParams::jazar(), damper);
        let tracks = RoadTracks::flat();
        let input = [DamperInput::Force(0.0); 4];
        let mut s = FullCarState {
            body: [0.01, 0.005, -0.004],
            body_rate: [0.1, 0.05, -0.08],
            wheel: [0.002, -0.001, 0.0015, 0.0],
            wheel_rate: [0.0, 0.05, 0.0, -0.03],
        };
        let road = tracks.corners(0.0);
        let e0 = car.mechanical_energy_j(&s, &road);
        let scale = e0.abs();
        assert!(scale > 0.1, "{e0}");
        let dt = 2.5e-4;
        let mut worst: f64 = 0.0;
        for k in 0..(4.0 / dt) as usize {
            s = car.rk4_step(&s, k as f64 * dt, dt, &tracks, &input);
            let out = car.outputs(&s, &road, &input);
            assert!(
                out.corners.iter().all(|c| c.ndtl < 0.5),
                "tyre stayed in contact"
            );
            worst = worst.max((car.mechanical_energy_j(&s, &road) - e0).abs());
        }
        assert!(worst < 1e-9 * scale, "energy drift {worst:e} J of {e0} J");
    }

    #[test]
    fn rear_track_is_the_front_delayed_by_wheelbase_over_speed() {
        let p = FullCarParams::jazar();
        let v = 60.0 / 3.6;
        let spec = Iso8608 {
            class: Iso8608Class::B,
            speed_mps: v,
            duration_s: 5.0,
            seed: 3,
        };
        let tracks = RoadTracks::iso8608(&spec, p.front_track_m, p.wheelbase_m()).unwrap();
        let delay = p.wheelbase_m() / v;
        assert_eq!(tracks.rear_delay_s, delay);
        for k in 0..5000 {
            let t = k as f64 * 1e-3;
            let now = tracks.corners(t);
            let earlier = tracks.corners(t - delay);
            assert_eq!(now[2], earlier[0]);
            assert_eq!(now[3], earlier[1]);
        }
        // A bump: the rear wheel reaches it (a+b)/V after the front.
        let bump = Bump {
            height_m: 0.06,
            length_m: 5.0,
            speed_mps: v,
            start_time_s: 0.1,
        };
        let tracks = RoadTracks::bump(bump, Side::Both, p.wheelbase_m());
        let eps = 1e-6;
        assert!(tracks.corners(0.1 + eps)[0].elevation_m > 0.0);
        assert_eq!(tracks.corners(0.1 + delay - eps)[2].elevation_m, 0.0);
        assert!(tracks.corners(0.1 + delay + eps)[2].elevation_m > 0.0);
    }

    #[test]
    fn coherence_is_x_k1_x() {
        // K1(1) = 0.6019072301972346 (Abramowitz & Stegun Table 9.8).
        assert!((x_bessel_k1(1.0) - 0.601_907_230_197_234_6).abs() < 1e-11);
        // K1(0.1) = 9.853844780870606; K1(5) = 0.004044613445452164.
        assert!((x_bessel_k1(0.1) - 0.985_384_478_087_060_6).abs() < 1e-11);
        assert!((x_bessel_k1(5.0) - 5.0 * 0.004_044_613_445_452_164).abs() < 1e-12);
        assert_eq!(x_bessel_k1(0.0), 1.0);
        let b = 1.45;
        assert!(isotropic_coherence(0.011, b) > 0.9);
        assert!(isotropic_coherence(2.0, b) < 1e-6);
    }

    #[test]
    fn two_tracks_left_is_the_single_track_road_and_right_is_partly_coherent() {
        let spec = Iso8608 {
            class: Iso8608Class::C,
            speed_mps: 20.0,
            duration_s: 10.0,
            seed: 11,
        };
        let single = spec.generate().unwrap();
        let tracks = RoadTracks::iso8608(&spec, 1.45, 2.87).unwrap();
        assert_eq!(tracks, RoadTracks::iso8608(&spec, 1.45, 2.87).unwrap());
        let (Track::Sampled(left), Track::Sampled(right)) = (&tracks.left, &tracks.right) else {
            panic!("sampled tracks");
        };
        // Same FFT length here (the band's low end sets it): same elevations
        // at the same distance.
        let n = 1000;
        let delay = tracks.rear_delay_s;
        for i in 0..n {
            let t = i as f64 * ISO8608_SPACING_M / spec.speed_mps;
            assert!(
                (left.sample(t - delay).elevation_m - single.sample(t).elevation_m).abs() < 1e-12
            );
        }
        // Left/right: strongly correlated in elevation (long waves), much less
        // in slope (short waves).
        let dt = ISO8608_SPACING_M / spec.speed_mps;
        let z = |r: &SampledRoad| -> Vec<f64> {
            (0..18_000)
                .map(|i| r.sample(i as f64 * dt).elevation_m)
                .collect()
        };
        let (zl, zr) = (z(left), z(right));
        let corr = |a: &[f64], b: &[f64]| {
            let ma = a.iter().sum::<f64>() / a.len() as f64;
            let mb = b.iter().sum::<f64>() / b.len() as f64;
            let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
            for (x, y) in a.iter().zip(b) {
                sab += (x - ma) * (y - mb);
                saa += (x - ma).powi(2);
                sbb += (y - mb).powi(2);
            }
            sab / (saa * sbb).sqrt()
        };
        let diff = |v: &[f64]| v.windows(2).map(|w| w[1] - w[0]).collect::<Vec<_>>();
        let c0 = corr(&zl, &zr);
        let c1 = corr(&diff(&zl), &diff(&zr));
        assert!(c0 > 0.5, "elevation correlation {c0}");
        assert!(c1 < 0.5 * c0, "slope correlation {c1} vs {c0}");
        // The right track has the class roughness too.
        let var = |v: &[f64]| {
            let m = v.iter().sum::<f64>() / v.len() as f64;
            v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64
        };
        let ratio = var(&zr) / var(&zl);
        assert!((0.3..3.0).contains(&ratio), "{ratio}");
    }

    #[test]
    fn symmetric_road_gives_exactly_zero_roll() {
        let p = FullCarParams::jazar();
        let bump = bump_30kmh();
        let tracks = RoadTracks::bump(bump, Side::Both, p.wheelbase_m());
        let options = FullCarSimOptions {
            keep_trace: true,
            ..Default::default()
        };
        for controller in [
            semi_active(),
            Controller::Passive { current_a: 0.5 },
            Controller::Active {
                gain: OutputFeedbackGain::PAPER,
            },
        ] {
            let r = simulate_full_car(
                &p,
                &paper_damper(),
                &tracks,
                &[controller; 4],
                1e-3,
                2.0,
                &options,
            );
            let trace = r.trace.unwrap();
            assert!(trace.roll_rad.iter().all(|&x| x == 0.0));
            assert!(trace.roll_accel_radps2.iter().all(|&x| x == 0.0));
            assert_eq!(r.metrics.rms_roll_accel, 0.0);
            assert!(r.metrics.rms_pitch_accel > 0.0);
            assert_eq!(r.metrics.max_deflection[0], r.metrics.max_deflection[1]);
        }
    }

    #[test]
    fn one_sided_bump_rolls_the_car_and_the_rear_pitches_it_the_other_way() {
        let p = FullCarParams::jazar();
        let v = 30.0 / 3.6;
        // A short bump so the front and rear passages do not overlap.
        let bump = Bump {
            height_m: 0.05,
            length_m: 1.0,
            speed_mps: v,
            start_time_s: 0.1,
        };
        let tracks = RoadTracks::bump(bump, Side::Left, p.wheelbase_m());
        let options = FullCarSimOptions {
            keep_trace: true,
            ..Default::default()
        };
        let r = simulate_full_car(
            &p,
            &paper_damper(),
            &tracks,
            &[semi_active(); 4],
            1e-3,
            2.0,
            &options,
        );
        let trace = r.trace.unwrap();
        let delay = tracks.rear_delay_s;
        let on_bump = bump.length_m / v;
        let window = |t0: f64, t1: f64, x: &[f64]| -> (f64, f64) {
            trace
                .time_s
                .iter()
                .zip(x)
                .filter(|(t, _)| **t >= t0 && **t <= t1)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (_, &v)| {
                    (lo.min(v), hi.max(v))
                })
        };
        // Left wheels lifted: left side up, roll positive.
        let (_, roll_hi) = window(0.1, 0.1 + delay, &trace.roll_rad);
        let (roll_lo, _) = window(0.1, 0.1 + delay, &trace.roll_rad);
        assert!(
            roll_hi > 1e-3 && roll_hi > -roll_lo,
            "roll {roll_lo} .. {roll_hi}"
        );
        assert!(r.metrics.rms_roll_accel > 0.1);
        // Front wheel on the bump: nose pushed up, pitch acceleration
        // negative (nose-down positive); rear wheel on it: the other way.
        let (front_lo, front_hi) = window(0.1, 0.1 + on_bump, &trace.pitch_accel_radps2);
        let (rear_lo, rear_hi) = window(
            0.1 + delay,
            0.1 + delay + on_bump,
            &trace.pitch_accel_radps2,
        );
        assert!(
            front_lo < 0.0 && -front_lo > front_hi,
            "front {front_lo} .. {front_hi}"
        );
        assert!(
            rear_hi > 0.0 && rear_hi > -rear_lo,
            "rear {rear_lo} .. {rear_hi}"
        );
        // The left corners deflect more than the right ones.
        assert!(r.metrics.max_deflection[0] > r.metrics.max_deflection[1]);
        assert!(r.metrics.max_deflection[2] > r.metrics.max_deflection[3]);
    }

    #[test]
    fn pothole_is_a_smooth_dip_under_one_track() {
        let p = Pothole {
            depth_m: 0.04,
            length_m: 0.8,
            speed_mps: 10.0,
            start_time_s: 1.0,
        };
        assert_eq!(p.sample(0.99), RoadSample::default());
        assert!((p.sample(1.04).elevation_m + 0.04).abs() < 1e-12);
        assert_eq!(p.sample(1.081), RoadSample::default());
        let tracks = RoadTracks::pothole(p, Side::Right, 2.87);
        let c = tracks.corners(1.04);
        assert_eq!(c[0].elevation_m, 0.0);
        assert!(c[1].elevation_m < 0.0);
    }

    #[test]
    fn energy_metrics_are_zero_where_they_should_be() {
        let p = FullCarParams::jazar();
        let bump = bump_30kmh();
        let tracks = RoadTracks::bump(bump, Side::Left, p.wheelbase_m());
        let o = FullCarSimOptions::default();
        let passive = simulate_full_car(
            &p,
            &paper_damper(),
            &tracks,
            &[Controller::Passive { current_a: 0.0 }; 4],
            1e-3,
            2.0,
            &o,
        );
        assert_eq!(passive.metrics.coil_power_w, 0.0);
        assert_eq!(passive.metrics.actuator_power_abs_w, 0.0);
        let one_amp = simulate_full_car(
            &p,
            &paper_damper(),
            &tracks,
            &[Controller::Passive { current_a: 1.0 }; 4],
            1e-3,
            2.0,
            &o,
        );
        assert!((one_amp.metrics.coil_power_w - 4.0 * p.coil_resistance_ohm).abs() < 1e-9);
        let active = simulate_full_car(
            &p,
            &paper_damper(),
            &tracks,
            &[Controller::Active {
                gain: OutputFeedbackGain::PAPER,
            }; 4],
            1e-3,
            2.0,
            &o,
        );
        assert_eq!(active.metrics.coil_power_w, 0.0);
        assert!(active.metrics.actuator_power_abs_w > 0.0);
        assert!(active.metrics.actuator_power_positive_w <= active.metrics.actuator_power_abs_w);
    }

    #[test]
    fn vehicle_file_full_car_table_is_optional_and_validated() {
        let base =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/vehicle.toml"))
                .unwrap();
        let v = Vehicle::parse(Path::new("v.toml"), &base).unwrap();
        assert_eq!(v.full_car, None);
        assert_eq!(FullCarParams::from_vehicle(&v), FullCarParams::jazar());
        let table = toml::to_string(&FullCarParams::jazar()).unwrap();
        let text = format!("{base}\n[full_car]\n{table}");
        let v2 = Vehicle::parse(Path::new("v.toml"), &text).unwrap();
        assert_eq!(v2.full_car, Some(FullCarParams::jazar()));
        // A full-car table does not change the fingerprint gains are checked by.
        assert_eq!(v2.fingerprint(), v.fingerprint());
        let bad = text.replace("roll_inertia_kg_m2 = 820.0", "roll_inertia_kg_m2 = -820.0");
        let err = Vehicle::parse(Path::new("v.toml"), &bad).unwrap_err();
        let line = bad
            .lines()
            .position(|l| l.starts_with("roll_inertia_kg_m2"))
            .unwrap()
            + 1;
        assert_eq!(err.line, Some(line), "{err}");
        assert_eq!(err.key.as_deref(), Some("full_car.roll_inertia_kg_m2"));
        assert!(err.to_string().contains("(0, 1e8]"), "{err}");
        let typo = text.replace("rear_track_m", "rear_trak_m");
        let err = Vehicle::parse(Path::new("v.toml"), &typo).unwrap_err();
        assert!(err.reason.contains("unknown field"), "{err}");
        assert!(err.line.is_some());
    }
}
