//! The laptop's simulation room: the quarter-car plant (eq. 2), the 7-DOF
//! full car, roads, the closed loop, metrics and the plant emulator's sans-I/O
//! core. Deterministic:
//! seeded roads, fixed-step integration, time as an argument.

pub mod arbiter;
pub mod bus_link;
pub mod closed_loop;
pub mod emulator;
pub mod full_car;
pub mod metrics;
pub mod plant;
pub mod plant_run;
pub mod road;
pub mod scenario;

pub use closed_loop::{
    initial_input, quantise, quantise_measurement, quantise_output, simulate, Corner, Quantisation,
    SimConfig, Trace,
};
