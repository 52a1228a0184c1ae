//! Tests on a real (virtual) CAN bus. They need the interface `vcan0` and are
//! marked ignored so that a plain `cargo test` on a machine without CAN does
//! not fail for that reason; `scripts/test` runs them inside
//! `scripts/vcan-run`, which provides vcan0 (directly or in a guest kernel).
//!
//! One test binary (`vcan`), one module per theme:
//! - `protocol`: what the daemon answers on the bus, fail-safe on silence,
//!   the counters of dropped frames, its cadence, and the logs decoded;
//! - `full_car`: the closed loop over CAN against the offline simulation;
//! - `gains`: a gain per axle, each corner answering with its own;
//! - `bus`: the modelled bus (layouts that fit, one that does not, CAN FD)
//!   and foreign traffic on it;
//! - `robustness`: signals, stalls, crashes, floods, reloads, a lost
//!   interface and steps of the wall clock;
//! - `notify`: the systemd notify protocol and its watchdog;
//! - `replay`: `damper-lab replay` of the daemon's own bus, recorded with candump;
//! - `secoc`: authenticated frames, checked by another implementation, and
//!   an attacker on the bus without the key.
//!
//! Every daemon runs in `common::DaemonUnderTest`; helpers of several
//! modules are in `support`.

#[path = "../common/mod.rs"]
mod common;

mod bus;
mod full_car;
mod gains;
mod notify;
mod protocol;
mod replay;
mod robustness;
mod secoc;
mod support;
