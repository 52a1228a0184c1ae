//! Controllers: one type used by the offline simulator, the plant emulator's
//! reference runs and the daemon. The control step is a pure function of the
//! measurement: no clock, no I/O, no hidden state, so the same inputs give the
//! same setpoint everywhere.

use crate::model::damper::MrDamper;

/// What drives the damper: defined with the damper model, used here.
pub use crate::model::damper::DamperInput;

/// K of eq. (12): defined with the models that the synthesis and the
/// analysis check it against, used here.
pub use crate::model::gain::OutputFeedbackGain;

/// What the LVDT gives (plus, for skyhook only, a body velocity the ECU does
/// not have: see [`Controller::Skyhook`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurement {
    /// Suspension deflection zs − zu, m, positive in extension.
    pub deflection_m: f64,
    /// Deflection rate d(zs − zu)/dt, m/s.
    pub deflection_rate_mps: f64,
    /// Absolute sprung-mass velocity, only available in simulation.
    pub body_velocity_mps: Option<f64>,
}

/// One control step's result: what drives the damper, and the force that was
/// asked for (for plots and logs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// What drives the damper.
    pub input: DamperInput,
    /// The force asked for, N; NaN for the passive controller, which asks for none.
    pub desired_force_n: f64,
}

impl ControlOutput {
    /// The coil current this output commands (0 for an active force).
    pub fn current_a(&self) -> f64 {
        match self.input {
            DamperInput::Current(i) => i,
            DamperInput::Force(_) => 0.0,
        }
    }
}

/// The suspensions compared in the paper, plus skyhook as an industry reference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Controller {
    /// The same MR damper at a fixed current (default 0 A).
    Passive {
        /// The fixed coil current, A.
        current_a: f64,
    },
    /// The paper's controller: `u = K·y` (eq. 12), current by the inverse
    /// model (eq. 13), saturated to the damper's range.
    SemiActive {
        /// K of eq. (12).
        gain: OutputFeedbackGain,
        /// The damper whose inverse model (eq. 13) turns the force into a
        /// current; its current limits are the saturation.
        damper: MrDamper,
    },
    /// An ideal actuator producing `u = K·y` on top of the linear `a3·v` part.
    Active {
        /// K of eq. (12).
        gain: OutputFeedbackGain,
    },
    /// Semi-active skyhook (Karnopp 1974): desired force `c_sky·żs` where the
    /// damper can give it (żs·v > 0), otherwise the minimum current. It needs
    /// the *absolute* body velocity, which this ECU does not measure (it has
    /// only an LVDT); it is here for comparison in simulation only. Without a
    /// body velocity it commands the minimum current.
    Skyhook {
        /// Sky-hook damping c_sky, N·s/m.
        sky_damping_ns_per_m: f64,
        /// The damper whose inverse model turns the force into a current.
        damper: MrDamper,
    },
}

impl Controller {
    /// The control step. Pure: the same measurement gives the same output.
    #[inline]
    pub fn step(&self, y: &Measurement) -> ControlOutput {
        match *self {
            Controller::Passive { current_a } => ControlOutput {
                input: DamperInput::Current(current_a),
                desired_force_n: f64::NAN,
            },
            Controller::SemiActive { gain, damper } => {
                let desired = gain.desired_force_n(y.deflection_m, y.deflection_rate_mps);
                let current =
                    damper.current_for_force(desired, y.deflection_m, y.deflection_rate_mps);
                ControlOutput {
                    input: DamperInput::Current(current),
                    desired_force_n: desired,
                }
            }
            Controller::Active { gain } => {
                let desired = gain.desired_force_n(y.deflection_m, y.deflection_rate_mps);
                ControlOutput {
                    input: DamperInput::Force(desired),
                    desired_force_n: desired,
                }
            }
            Controller::Skyhook {
                sky_damping_ns_per_m,
                damper,
            } => {
                let desired = y
                    .body_velocity_mps
                    .map_or(0.0, |v| sky_damping_ns_per_m * v);
                let current =
                    damper.current_for_force(desired, y.deflection_m, y.deflection_rate_mps);
                ControlOutput {
                    input: DamperInput::Current(current),
                    desired_force_n: desired,
                }
            }
        }
    }

    /// The controller's name in files and reports: `passive`, `semi_active`,
    /// `active` or `skyhook`.
    pub fn name(&self) -> &'static str {
        match self {
            Controller::Passive { .. } => "passive",
            Controller::SemiActive { .. } => "semi_active",
            Controller::Active { .. } => "active",
            Controller::Skyhook { .. } => "skyhook",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::vehicle::Vehicle;

    #[test]
    fn semi_active_step_is_k_then_inverse_model() {
        let damper = MrDamper::new(Vehicle::paper().damper);
        let c = Controller::SemiActive {
            gain: OutputFeedbackGain::PAPER,
            damper,
        };
        let y = Measurement {
            deflection_m: -0.01,
            deflection_rate_mps: 0.3,
            body_velocity_mps: None,
        };
        let out = c.step(&y);
        let u = -2303.97 * -0.01 + 955.70 * 0.3;
        assert!((out.desired_force_n - u).abs() < 1e-9);
        let v: f64 = 0.3 + 6.05 * -0.01;
        let expected = ((u / (4.67 * v).tanh()) - 236.3) / 655.8;
        assert!((out.current_a() - expected.clamp(0.0, 1.8)).abs() < 1e-12);
        assert_eq!(c.step(&y), out, "pure: same input, same output");
    }

    #[test]
    fn skyhook_without_body_velocity_is_minimum_current() {
        let damper = MrDamper::new(Vehicle::paper().damper);
        let c = Controller::Skyhook {
            sky_damping_ns_per_m: 2000.0,
            damper,
        };
        let y = Measurement {
            deflection_m: 0.0,
            deflection_rate_mps: 0.3,
            body_velocity_mps: None,
        };
        assert_eq!(c.step(&y).current_a(), 0.0);
        let y = Measurement {
            body_velocity_mps: Some(0.2),
            ..y
        };
        assert!(c.step(&y).current_a() > 0.0);
    }
}
