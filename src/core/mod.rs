//! The vehicle's room: everything the daemon computes between a frame in and
//! a frame out. No I/O, no clock (time is an argument), no allocation on the
//! frame path. The daemon's shell ([`crate::shell`]), the plant emulator and
//! the offline simulator all call this one implementation.

pub mod bus;
pub mod can_error;
pub mod codec;
pub mod contract;
pub mod control;
pub mod ecu;
pub mod rx_clock;
pub mod secoc;
pub mod secured_bus;
