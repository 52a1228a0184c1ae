//! Bus and control co-design (`damper-lab budget`): for candidate control
//! periods, the worst-case bus load of a DBC's schedule, whether it fits the
//! design margin, the gain Theorem 1 gives at that period (solved and checked
//! as `synth` does), and what that loop does on the paper's 30 km/h bump.
//!
//! The question it answers is the one a chassis engineer has when the bus is
//! fixed: *how fast can this bus let me control, and what does the slower
//! period cost in comfort?* A period the bus cannot carry is never worth a
//! better gain, and a faster period is worth nothing if the comfort it buys
//! is marginal; the table puts both on one line.
//!
//! The loop is simulated with the one-period actuation delay of a CAN loop
//! (measure, send, compute, send, act from the next period) and the DBC's
//! signal resolutions. Within a schedule that fits, every frame of a period
//! is delivered within that period (the bus is busy at most `max_load` of
//! it), so one period of delay covers the bus; a schedule that does not fit
//! has no bounded delay at all, and its row says so instead of a comfort
//! figure that no car would see.

use crate::core::bus::{
    schedule_load_fraction, shortest_control_period_s, BudgetError, BusBitrates, FrameSpec,
    MessageRate, ScheduledMessage,
};
use crate::core::control::{Controller, OutputFeedbackGain};
use crate::files::dbc::{Database, MessageDef};
use crate::model::damper::MrDamper;
use crate::model::vehicle::Vehicle;
use crate::offline::lab::paper_bump;
use crate::offline::lmi::Multipliers;
use crate::offline::synth::{search_multipliers, synthesize, SynthOptions};
use crate::sim::metrics::Metrics;
use crate::sim::{simulate, Quantisation, SimConfig};
use serde::Serialize;

/// One message of the schedule a DBC implies, owned (names from the DBC).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BudgetMessage {
    /// DBC message name.
    pub name: String,
    /// Identifier.
    pub id: u32,
    /// Payload bytes.
    pub dlc: u8,
    /// Corners whose data it carries (0 for the status message).
    pub corners: usize,
    /// Sent once per control period (false: the status message, at its own
    /// fixed period).
    pub per_period: bool,
}

/// Why no schedule could be made from a DBC.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScheduleError {
    /// The DBC carries fewer corners than asked for.
    #[error("{path}: {kind} messages carry {found} corner(s), {wanted} asked for")]
    TooFewCorners {
        /// The DBC.
        path: String,
        /// "LVDT" or "command".
        kind: &'static str,
        /// Corners found.
        found: usize,
        /// Corners asked for.
        wanted: usize,
    },
    /// Frames or rates the bus model refuses.
    #[error("bus model: {0}")]
    Bus(#[from] BudgetError),
}

/// Corners a message carries: one per signal that is a deflection (LVDT
/// messages) or a current setpoint (command messages), whatever suffix a
/// packed layout gives them (`Deflection`, `DeflectionFL`, ...).
fn corners_in(m: &MessageDef, prefix: &str) -> usize {
    m.signals
        .iter()
        .filter(|s| s.name.starts_with(prefix) && !s.name.starts_with("DeflectionRate"))
        .count()
}

/// The schedule of `corners` corners over the messages of `db`: LVDT
/// messages (with `Deflection*` signals) and command messages (with
/// `CurrentSetpoint*`) in identifier order until they carry `corners`
/// corners, each sent once per control period, plus `ECU_STATUS` every
/// `status_period_s` when the DBC has it and a period is given.
pub fn schedule_from_dbc(
    db: &Database,
    corners: usize,
    status_period_s: Option<f64>,
) -> Result<Vec<BudgetMessage>, ScheduleError> {
    let mut by_id: Vec<&MessageDef> = db.messages.iter().collect();
    by_id.sort_by_key(|m| m.id);
    let mut out = Vec::new();
    for (kind, prefix) in [("LVDT", "Deflection"), ("command", "CurrentSetpoint")] {
        let mut carried = 0;
        for m in &by_id {
            if carried >= corners {
                break;
            }
            let n = corners_in(m, prefix);
            if n == 0 {
                continue;
            }
            carried += n;
            out.push(BudgetMessage {
                name: m.name.clone(),
                id: m.id,
                dlc: m.dlc,
                corners: n,
                per_period: true,
            });
        }
        if carried < corners {
            return Err(ScheduleError::TooFewCorners {
                path: db.path.display().to_string(),
                kind,
                found: carried,
                wanted: corners,
            });
        }
    }
    if let (Some(_), Some(m)) = (status_period_s, db.message("ECU_STATUS")) {
        out.push(BudgetMessage {
            name: m.name.clone(),
            id: m.id,
            dlc: m.dlc,
            corners: 0,
            per_period: false,
        });
    }
    Ok(out)
}

/// The bus model's view of a schedule: frames of up to 8 bytes classic,
/// longer ones CAN FD with bit-rate switch (the shells' rule).
fn scheduled<'a>(messages: &'a [BudgetMessage], status_period_s: f64) -> Vec<ScheduledMessage<'a>> {
    messages
        .iter()
        .map(|m| ScheduledMessage {
            name: &m.name,
            // As the shells send them and --check-config counts them: up
            // to 8 bytes classic, longer CAN FD with bit-rate switch.
            frame: FrameSpec::for_payload(m.id, m.dlc),
            rate: if m.per_period {
                MessageRate::PerControlPeriod { frames: 1 }
            } else {
                MessageRate::FixedPeriod {
                    period_s: status_period_s,
                }
            },
        })
        .collect()
}

/// The gain Theorem 1 gives at one period, with its certificate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BudgetGain {
    /// K = F·G⁻¹: [deflection, deflection rate].
    pub k: [f64; 2],
    /// The certified H∞ bound γ (√γ² of the solution).
    pub gamma: f64,
    /// The multipliers it was solved with.
    pub eps1: f64,
    /// The multipliers it was solved with.
    pub eps2: f64,
    /// Whether ε had to be searched (the paper's 200/200 gave no answer).
    pub eps_searched: bool,
}

/// One candidate period.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BudgetRow {
    /// Control period, ms.
    pub period_ms: f64,
    /// Worst-case bus load of the schedule at this period (fraction).
    pub load: f64,
    /// Whether the load is within `max_load`.
    pub fits: bool,
    /// The synthesised and checked gain, or why there is none.
    pub gain: Result<BudgetGain, String>,
    /// RMS body acceleration of the semi-active loop on the 30 km/h bump,
    /// m/s² (None where the bus does not fit or no gain was found).
    pub rms_accel_semi_active: Option<f64>,
    /// The same road with the damper passive at 0 A at this period, m/s².
    pub rms_accel_passive: f64,
}

/// The budget: the schedule, the shortest period that fits, one row per
/// candidate period.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Budget {
    /// The messages counted.
    pub messages: Vec<BudgetMessage>,
    /// Nominal bit rate, bit/s.
    pub bitrate: f64,
    /// Data bit rate (CAN FD), bit/s.
    pub data_bitrate: Option<f64>,
    /// The design margin.
    pub max_load: f64,
    /// Shortest period that fits, ms.
    pub shortest_period_ms: Option<f64>,
    /// The candidates.
    pub rows: Vec<BudgetRow>,
}

/// The resolutions a DBC's signals give the loop: of its first deflection,
/// deflection-rate and current-setpoint signals (by id), whatever corner
/// suffix they carry.
pub fn dbc_quantisation(db: &Database) -> Quantisation {
    let mut by_id: Vec<&MessageDef> = db.messages.iter().collect();
    by_id.sort_by_key(|m| m.id);
    let factor = |wanted: &dyn Fn(&str) -> bool| {
        by_id
            .iter()
            .flat_map(|m| m.signals.iter())
            .find(|s| wanted(&s.name))
            .map(|s| s.codec.factor)
    };
    Quantisation {
        deflection_m: factor(&|n| n.starts_with("Deflection") && !n.starts_with("DeflectionRate")),
        deflection_rate_mps: factor(&|n| n.starts_with("DeflectionRate")),
        current_a: factor(&|n| n.starts_with("CurrentSetpoint")),
    }
}

/// Comfort of one loop at period `td_s` on the paper's 30 km/h bump, with a
/// CAN loop's one-period delay and the layout's resolutions.
fn bump_metrics(
    vehicle: &Vehicle,
    controller: &Controller,
    td_s: f64,
    quantisation: Quantisation,
) -> Metrics {
    let cfg = SimConfig {
        td_s,
        duration_s: 5.0,
        actuation_delay_steps: 1,
        quantisation,
        ..SimConfig::default()
    };
    let trace = simulate(vehicle, &paper_bump(30.0), controller, &cfg);
    trace.metrics(1.0 / td_s)
}

/// The gain at `td_s`: with the paper's ε = 200/200, or where that gives
/// none (or `search_eps`), with the ε search of `synth --search-eps`.
fn gain_at(vehicle: &Vehicle, td_s: f64, search_eps: bool) -> Result<BudgetGain, String> {
    let of = |s: &crate::offline::synth::Synthesis, eps: Multipliers, searched: bool| {
        // A verified synthesis has an invertible G (the check requires it).
        let k = s.variables.gain().ok_or("the verified G is singular")?;
        Ok(BudgetGain {
            k: [k.deflection_n_per_m, k.deflection_rate_ns_per_m],
            gamma: s.variables.gamma_sq.sqrt(),
            eps1: eps.eps1,
            eps2: eps.eps2,
            eps_searched: searched,
        })
    };
    let search = || match search_multipliers(std::slice::from_ref(vehicle), td_s) {
        Ok(found) => of(&found.best, found.eps, true),
        Err(e) => Err(format!("ε search: {e}")),
    };
    if search_eps {
        return search();
    }
    let eps = Multipliers::PAPER;
    match synthesize(std::slice::from_ref(vehicle), SynthOptions { td_s, eps }) {
        Ok(s) => of(&s, eps, false),
        Err(first) => search().map_err(|e| format!("ε = 200/200: {first}; {e}")),
    }
}

/// The co-design table for `messages` on a bus at `rates`, at each of
/// `periods_s`, for `vehicle` (`search_eps`: every gain from the ε search).
#[allow(clippy::too_many_arguments)]
pub fn budget(
    vehicle: &Vehicle,
    quantisation: Quantisation,
    messages: Vec<BudgetMessage>,
    rates: BusBitrates,
    max_load: f64,
    status_period_s: f64,
    periods_s: &[f64],
    search_eps: bool,
) -> Result<Budget, ScheduleError> {
    let schedule = scheduled(&messages, status_period_s);
    let shortest = shortest_control_period_s(&schedule, rates, max_load)
        .ok()
        .map(|s| s * 1e3);
    let mut rows = Vec::with_capacity(periods_s.len());
    for &td in periods_s {
        let load = schedule_load_fraction(&schedule, td, rates)?;
        let fits = load <= max_load;
        let gain = gain_at(vehicle, td, search_eps);
        let passive = bump_metrics(
            vehicle,
            &Controller::Passive { current_a: 0.0 },
            td,
            quantisation,
        );
        let semi = match (&gain, fits) {
            (Ok(g), true) => Some(
                bump_metrics(
                    vehicle,
                    &Controller::SemiActive {
                        gain: OutputFeedbackGain {
                            deflection_n_per_m: g.k[0],
                            deflection_rate_ns_per_m: g.k[1],
                        },
                        damper: MrDamper::new(vehicle.damper),
                    },
                    td,
                    quantisation,
                )
                .rms_accel,
            ),
            _ => None,
        };
        rows.push(BudgetRow {
            period_ms: td * 1e3,
            load,
            fits,
            gain,
            rms_accel_semi_active: semi,
            rms_accel_passive: passive.rms_accel,
        });
    }
    Ok(Budget {
        messages,
        bitrate: rates.nominal_bitrate_bps,
        data_bitrate: rates.data_phase(),
        max_load,
        shortest_period_ms: shortest,
        rows,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn shipped_dbc() -> Database {
        Database::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("dbc/damper.dbc")).unwrap()
    }

    #[test]
    fn the_simulated_resolutions_are_the_shipped_dbc_s() {
        let db = shipped_dbc();
        let factor =
            |m: &str, s: &str| Some(db.message(m).unwrap().signal(s).unwrap().codec.factor);
        let q = Quantisation::PER_CORNER_DBC;
        assert_eq!(q.deflection_m, factor("LVDT_FL", "Deflection"));
        assert_eq!(q.deflection_rate_mps, factor("LVDT_FL", "DeflectionRate"));
        assert_eq!(q.current_a, factor("DAMPER_CMD_FL", "CurrentSetpoint"));
    }

    #[test]
    fn the_per_corner_dbc_gives_one_lvdt_and_one_command_per_corner_and_the_status() {
        let s = schedule_from_dbc(&shipped_dbc(), 4, Some(0.1)).unwrap();
        let names: Vec<&str> = s.iter().map(|m| m.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "LVDT_FL",
                "LVDT_FR",
                "LVDT_RL",
                "LVDT_RR",
                "DAMPER_CMD_FL",
                "DAMPER_CMD_FR",
                "DAMPER_CMD_RL",
                "DAMPER_CMD_RR",
                "ECU_STATUS"
            ]
        );
        let two = schedule_from_dbc(&shipped_dbc(), 2, None).unwrap();
        assert_eq!(two.len(), 4);
        assert!(matches!(
            schedule_from_dbc(&shipped_dbc(), 5, None),
            Err(ScheduleError::TooFewCorners { found: 4, .. })
        ));
    }

    #[test]
    fn four_corners_at_1_ms_is_the_issue_figure_and_2_5_ms_fits_1_mbit() {
        // 8 frames of 135 worst-case bits per ms plus a 100 ms status frame:
        // 1080.0 + 1.35 bits/ms, 108.14 % of 1 Mbit/s (the figure of
        // --check-config).
        let vehicle = Vehicle::paper();
        let messages = schedule_from_dbc(&shipped_dbc(), 4, Some(0.1)).unwrap();
        let b = budget(
            &vehicle,
            dbc_quantisation(&shipped_dbc()),
            messages,
            BusBitrates::classic(1e6),
            0.5,
            0.1,
            &[1e-3, 2.5e-3],
            false,
        )
        .unwrap();
        assert!(
            (b.rows[0].load - 1.08135).abs() < 1e-9,
            "{}",
            b.rows[0].load
        );
        assert!(!b.rows[0].fits);
        assert_eq!(b.rows[0].rms_accel_semi_active, None);
        assert!(b.rows[1].fits, "{}", b.rows[1].load);
        // Shortest: 1.080 ms of bus per period / (0.5 − 0.00135).
        let shortest = b.shortest_period_ms.unwrap();
        assert!(
            (shortest - 1.08 / (0.5 - 0.00135)).abs() < 1e-9,
            "{shortest}"
        );
        // Where it fits there is a certified gain and the loop beats passive.
        let g = b.rows[1].gain.as_ref().unwrap();
        assert!(g.gamma.is_finite() && g.gamma > 0.0);
        let semi = b.rows[1].rms_accel_semi_active.unwrap();
        assert!(semi < b.rows[1].rms_accel_passive, "{semi}");
    }
}
