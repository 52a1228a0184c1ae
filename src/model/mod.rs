//! The physics and the linear models: what the paper says about the vehicle
//! and the damper, and the state-space models the synthesis and the checks
//! use. Pure functions of parameters; no I/O, no files (see [`crate::files`]).

/// Standard gravity used for static loads and the normalised dynamic tyre load.
pub const GRAVITY_MPS2: f64 = 9.81;

pub mod analysis;
pub mod damper;
pub mod full_car;
pub mod gain;
pub mod state_space;
pub mod vehicle;
