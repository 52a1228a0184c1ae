//! damper-ecu: a semi-active MR-damper suspension controller, from the paper
//! (Viadero-Monasterio et al., "Robust Static Output Feedback Control of a
//! Semi-Active Vehicle Suspension Based on Magnetorheological Dampers",
//! Appl. Sci. 2024, 14, 10336) to a SocketCAN daemon.
//!
//! The library is a functional core: physics ([`damper`], [`plant`],
//! [`road`]), control ([`control`]), offline simulation ([`sim`]),
//! metrics, synthesis, the CAN codec ([`dbc`]) and the sans-I/O daemon and
//! emulator state machines ([`ecu`], [`emulator`]). Sockets, signals and
//! clocks live only in [`shell`] and the binaries.

pub mod analysis;
pub mod config;
pub mod control;
pub mod damper;
pub mod dbc;
pub mod ecu;
pub mod emulator;
pub mod error;
pub mod fit;
pub mod gain;
pub mod lab;
pub mod lmi;
pub mod metrics;
pub mod model;
pub mod plant;
#[cfg(feature = "plot")]
pub mod plot;
pub mod probe;
pub mod rig;
pub mod road;
pub mod scenario;
pub mod shell;
pub mod sim;
#[cfg(feature = "synth")]
pub mod synth;
pub mod vehicle;
