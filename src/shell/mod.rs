//! The imperative shell: every socket, clock, signal and systemd call of the
//! project is in this folder, each run loop feeding a sans-I/O core.

pub mod can;
#[cfg(feature = "can")]
pub mod deadline;
#[cfg(feature = "daemon")]
pub mod ecu;
#[cfg(feature = "can")]
pub mod freshness;
#[cfg(feature = "daemon")]
pub mod loader;
#[cfg(feature = "plant")]
pub mod plant;
#[cfg(feature = "plant")]
pub mod probe;
#[cfg(feature = "can")]
pub mod realtime;
