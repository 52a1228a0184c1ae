//! damper-ecu: a semi-active MR-damper suspension controller, from the paper
//! (Viadero-Monasterio, Meléndez-Useros, Jiménez-Salas, López Boada, "Robust
//! Static Output Feedback Control of a Semi-Active Vehicle Suspension Based on
//! Magnetorheological Dampers", Appl. Sci. 2024, 14, 10336) to a SocketCAN
//! daemon, with a plant emulator and the offline tools an engineer uses to
//! make and check a gain. The equations the code implements are written out,
//! with their signs, in `docs/equations.md`.
//!
//! # Layout
//!
//! One crate, folders by role, dependencies pointing one way
//! (`model` ← `core` ← `files` ← `shell`; `sim` and `offline` beside them,
//! never below):
//!
//! | folder | room | what | cargo feature |
//! |---|---|---|---|
//! | [`model`] | both | the physics: vehicle parameters (Table 1), the MR damper (eq. 1, inverse eq. 13, Bingham, bi-viscous), the state space (eq. 7, 9–11) and its analysis (poles, spectral radius, H∞) | always |
//! | [`core`] | vehicle | the bus contract (value tables, message layouts, corners sharing a message), the bus model (frame lengths after `linux/can/length.h`, budgets, arbitration), the signal codec and CRC, the control step (eq. 12–13) and the daemon's state machine [`core::ecu::Ecu`]: no I/O, no clock, no allocation on the frame path | always |
//! | [`files`] | vehicle | config (with the `[bus]` budget), DBC (classic and CAN FD lengths), vehicle and gain files, validated with file:line:key errors | always |
//! | [`shell`] | vehicle / bench | tokio, SocketCAN, signals, systemd: the run loops of the daemon, the emulator and the probe | `daemon`, `plant` |
//! | `sim` | laptop | the quarter-car plant (eq. 2) and the 7-DOF full car, roads (bump eq. 25, ISO 8608, two tracks), the closed loop, metrics, the emulator's core (quarter cars or the full car) and the modelled bus between it and the ECU (`bus_link`) | `sim` |
//! | `offline` | laptop | LMI (14) and Theorem 1 synthesis, bus and control co-design, damper identification, the paper's tables, plots, candump logs | `lab`, `synth`, `plot` |
//!
//! The binaries in `src/bin` are thin: argument parsing, logging set-up and
//! exit codes around library calls. `damper-ecu` (feature `daemon`) links only
//! `model`, `core`, `files` and `shell`; `scripts/check-daemon-build` (run by
//! `scripts/test`) checks its dependency
//! tree.
//!
//! # The run loop
//!
//! The daemon's core is fed frames and the time and returns the frames to
//! send, after quinn-proto and str0m: it owns no socket and reads no clock, so
//! a test drives it exactly as the shell does.
//!
//! ```
//! use damper_ecu::files::config::LoadedConfig;
//! use damper_ecu::core::contract::Mode;
//! use damper_ecu::core::ecu::Ecu;
//! use std::path::Path;
//! use std::time::Duration;
//!
//! let config = LoadedConfig::load(Path::new(concat!(
//!     env!("CARGO_MANIFEST_DIR"),
//!     "/config/damper-ecu-per-corner.toml"
//! )))?;
//! let (lvdt, command) = (config.settings.corners[0].lvdt, config.settings.corners[0].command);
//! let mut ecu = Ecu::new(config.settings.clone(), Duration::ZERO);
//! // What the ECU sent to corner 0 in `out`: (current A, mode).
//! let setpoint = |out: &damper_ecu::core::ecu::Outgoing| {
//!     out.iter()
//!         .find(|(id, _)| *id == command.id)
//!         .and_then(|(_, data)| command.decode(data).ok())
//!         .map(|setpoint| (setpoint.current_a, setpoint.mode))
//! };
//!
//! // A valid LVDT frame (deflection −12.3 mm, rate 0.5 m/s, counter 0)
//! // received at t = 1 ms is answered at once with a semi-active setpoint
//! // within the configured limits.
//! let frame = lvdt.encode(-0.0123, 0.5, 0);
//! let out = ecu.on_frame(Duration::from_millis(1), frame.id(), frame.payload());
//! let (current_a, mode) = setpoint(&out).expect("an answer");
//! assert_eq!(mode, Mode::SemiActive);
//! assert!((0.0..=1.8).contains(&current_a));
//!
//! // Time passes with nothing received: the shell sleeps until
//! // `next_deadline`; past the LVDT timeout the timer sends the fail-safe
//! // current (0.5 A).
//! let deadline = ecu.next_deadline();
//! let out = ecu.on_timer(deadline + Duration::from_millis(10));
//! assert_eq!(setpoint(&out), Some((0.5, Mode::FailSafe)));
//! # Ok::<(), damper_ecu::files::error::FileError>(())
//! ```
// `unsafe` only in small functions that allow it by name, each with its
// reason: OpenBLAS's thread count (offline::synth), the timerfd's
// registration with tokio (shell::deadline), the scheduling policy read
// (shell::realtime).
#![deny(unsafe_code)]
#![warn(missing_docs)]
#![warn(unreachable_pub)]
// `if !(x > 0.0)` is how this crate rejects NaN together with out-of-range
// values (every comparison with NaN is false); `partial_cmp` would hide that.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
// Corner arrays (FL, FR, RL, RR) and stencils are indexed in parallel; an
// index reads better there than a zip of four iterators.
#![allow(clippy::needless_range_loop)]

pub mod core;
pub mod files;
pub mod model;
#[cfg(feature = "lab")]
pub mod offline;
#[cfg(feature = "can")]
pub mod shell;
#[cfg(feature = "sim")]
pub mod sim;
