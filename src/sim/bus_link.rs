//! The emulated vehicle behind a modelled CAN bus: [`PlantEmulator`] and
//! [`BusArbiter`] together, sans-I/O. Every frame, the plant's LVDT frames
//! and the ECU's setpoints alike, is delivered when a real bus would deliver
//! it: one at a time, the lowest id winning arbitration among those
//! waiting, each holding the bus for its worst-case length (stuffing
//! included, after the kernel's `linux/can/length.h`).
//!
//! One implementation for the three users: `damper-plant` in lockstep
//! (emulated time; the daemon answers over vcan) and in real time (the wall
//! clock), and `damper-lab sim --layout` ([`run_with_ecu_core`]), which runs
//! the daemon's own core in-process on the same bus. The caller owns time: it says when a step
//! starts, when the ECU sent a frame, and up to when to deliver.
//!
//! Model, as for [`BusArbiter`]: no error frames or retransmissions. Each
//! sender keeps one transmit mailbox per message: a frame whose predecessor
//! of the same id is still waiting replaces it (counted as `overwritten`),
//! so an overloaded bus shows as LVDT periods missed and setpoints that come
//! late or never, not as an unbounded queue. The ECU's frames are ready
//! when it sent them; in lockstep that is the delivery time of the frame it
//! answers (its computing time is taken as zero on emulated time).
//!
//! Without a bit rate the bus is ideal (vcan): every frame takes no time.

use crate::core::bus::{BusBitrates, FrameSpec};
use crate::core::contract::Frame;
use crate::sim::arbiter::{ArbitrationId, BusArbiter};
use crate::sim::emulator::PlantEmulator;
use serde::Serialize;

/// Who put a frame on the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sender {
    /// The emulated vehicle (its LVDT frames).
    Plant,
    /// The ECU (setpoints, status).
    Ecu,
}

/// Figures of one message on the modelled bus.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MessageFigures {
    /// DBC name (or the id in hex when the DBC does not name it).
    pub name: String,
    /// 11-bit identifier.
    pub id: u32,
    /// Frames delivered.
    pub frames: u64,
    /// Worst time a frame waited for the bus (ready to start of frame), µs.
    pub worst_queueing_us: f64,
    /// Mean of that wait, µs.
    pub mean_queueing_us: f64,
    /// Frames replaced in their sender's mailbox by a newer one before they
    /// got the bus: periods this message missed.
    pub overwritten: u64,
}

/// Figures of the modelled bus over a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BusLoad {
    /// Nominal bit rate, bit/s.
    pub bitrate: f64,
    /// CAN FD data bit rate, bit/s, if any.
    pub data_bitrate: Option<f64>,
    /// Measured fraction of bus time used over the run.
    pub load: f64,
    /// Per message, in id order.
    pub messages: Vec<MessageFigures>,
}

/// The figures as the tools print them: the load, then one line per message.
impl std::fmt::Display for BusLoad {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "modelled bus at {} bit/s", self.bitrate)?;
        if let Some(d) = self.data_bitrate {
            write!(f, " / {d} bit/s")?;
        }
        write!(f, ": measured load {:.1} %", 100.0 * self.load)?;
        for m in &self.messages {
            write!(
                f,
                "\n  {:<16} {:>7} frames, queueing worst {:>9.1} µs mean {:>8.1} µs, {} overwritten",
                m.name, m.frames, m.worst_queueing_us, m.mean_queueing_us, m.overwritten
            )?;
        }
        Ok(())
    }
}

/// A bus with bit timing: the arbiter, the rates and the per-id counters.
#[derive(Debug, Clone)]
pub struct ModelledBus {
    arbiter: BusArbiter<(Sender, Frame)>,
    rates: Option<BusBitrates>,
}

impl ModelledBus {
    /// A bus at `rates`; `None` is the ideal bus (no bit time, vcan).
    pub fn new(rates: Option<BusBitrates>) -> Self {
        ModelledBus {
            arbiter: BusArbiter::with_capacity(64, 16),
            rates,
        }
    }

    /// Whether frames take no time (no bit rate given).
    pub fn is_ideal(&self) -> bool {
        self.rates.is_none()
    }

    /// Worst-case bus time of `frame`, ns (0 on the ideal bus).
    pub fn tx_time_ns(&self, frame: &Frame) -> u64 {
        match self.rates {
            None => 0,
            Some(rates) => {
                FrameSpec::for_payload(frame.id(), frame.len() as u8).worst_case_tx_time_ns(rates)
            }
        }
    }

    /// `sender` wants `frame` on the bus from `ready_ns`. A frame with an id
    /// that is not an 11-bit id is ignored (the shells never send one).
    pub fn offer(&mut self, sender: Sender, frame: Frame, ready_ns: u64) {
        let Some(id) = ArbitrationId::standard(frame.id()) else {
            return;
        };
        let tx = self.tx_time_ns(&frame);
        self.arbiter
            .enqueue_replacing(id, tx, ready_ns, (sender, frame));
    }

    /// The next frame the bus delivers at or before `until_ns`, with the
    /// time its last bit is on the bus. The model is advanced one event at
    /// a time, never further than that delivery: a frame the caller offers
    /// in answer, ready at the delivery time, still competes in the next
    /// arbitration (the arbiter decides nothing before the time it is asked
    /// about).
    pub fn next_delivery(&mut self, until_ns: u64) -> Option<(Sender, Frame, u64)> {
        loop {
            let event = self.arbiter.next_event_ns()?;
            if event > until_ns {
                return None;
            }
            // A frame on the bus is delivered at its end; an arbitration
            // due at `event` is decided by asking just past it.
            let t = match self.arbiter.in_flight_end_ns() {
                Some(end) => end,
                None => event.saturating_add(1).min(until_ns),
            };
            if let Some(d) = self.arbiter.next_delivery_until(t) {
                return Some((d.tag.0, d.tag.1, d.delivered_at_ns));
            }
            if t >= until_ns
                && self
                    .arbiter
                    .in_flight_end_ns()
                    .is_none_or(|end| end > until_ns)
            {
                return None;
            }
        }
    }

    /// When something next happens on the bus (see [`BusArbiter::next_event_ns`]).
    pub fn next_event_ns(&self) -> Option<u64> {
        self.arbiter.next_event_ns()
    }

    /// The figures over `[0, t_ns]`, naming messages with `name_of`; `None`
    /// on the ideal bus.
    pub fn figures(&self, t_ns: u64, name_of: impl Fn(u32) -> String) -> Option<BusLoad> {
        let rates = self.rates?;
        let mut messages: Vec<MessageFigures> = self
            .arbiter
            .stats()
            .iter()
            .map(|s| MessageFigures {
                name: name_of(s.id.id()),
                id: s.id.id(),
                frames: s.delivered,
                worst_queueing_us: s.worst_queueing_delay_ns as f64 / 1000.0,
                mean_queueing_us: if s.delivered == 0 {
                    0.0
                } else {
                    s.total_queueing_delay_ns as f64 / s.delivered as f64 / 1000.0
                },
                overwritten: s.replaced,
            })
            .collect();
        messages.sort_by_key(|m| m.id);
        Some(BusLoad {
            bitrate: rates.nominal_bitrate_bps,
            data_bitrate: rates.data_phase(),
            load: self.arbiter.measured_load_fraction(t_ns),
            messages,
        })
    }
}

/// The emulated vehicle on a modelled bus. Per step: [`Self::begin_step`]
/// (the LVDT frames become ready), then [`Self::poll`] until it returns
/// `None`, handing each frame it returns to the ECU and each frame the ECU
/// sends to [`Self::from_ecu`]; then [`Self::end_step`].
pub struct PlantOnBus {
    /// The emulated vehicle.
    pub plant: PlantEmulator,
    /// The bus between it and the ECU.
    pub bus: ModelledBus,
    td_ns: u64,
    step: u64,
    /// On the ideal bus: this step's plant frames not yet handed out, in
    /// order (no arbitration to model, so no arbiter on the way).
    ideal_pending: std::collections::VecDeque<(Frame, u64)>,
    /// The vehicle's end of the SecOC layer: LVDT frames authenticated as
    /// they are published, the daemon's commands (and status) verified
    /// before the drivers take them. Plain unless [`Self::with_security`].
    secured: crate::core::secured_bus::SecuredBus,
}

impl PlantOnBus {
    /// `plant` stepped every `td_ns` (ns) behind `bus`.
    pub fn new(plant: PlantEmulator, bus: ModelledBus, td_ns: u64) -> Self {
        PlantOnBus {
            plant,
            bus,
            td_ns,
            step: 0,
            ideal_pending: std::collections::VecDeque::with_capacity(
                crate::core::contract::MAX_CORNERS,
            ),
            secured: crate::core::secured_bus::SecuredBus::plain(),
        }
    }

    /// The vehicle authenticates and verifies through `secured`
    /// ([`crate::files::secoc::End::Vehicle`]): a command that does not
    /// verify never reaches a driver, which falls back to its own safe
    /// current once the authenticated commands stop.
    pub fn with_security(mut self, secured: crate::core::secured_bus::SecuredBus) -> Self {
        self.secured = secured;
        self
    }

    /// The SecOC layer (its counters, its latest accepted values).
    pub fn secured(&self) -> &crate::core::secured_bus::SecuredBus {
        &self.secured
    }

    /// A frame from the daemon reaches the drivers: verified first if its
    /// message is authenticated (a rejected one is counted and dropped).
    fn deliver_to_drivers(&mut self, frame: &Frame) {
        if let Ok(payload) = self.secured.open(frame.id(), frame.payload()) {
            self.plant.on_frame(frame.id(), payload);
        }
    }

    /// Start of the current step on emulated time, ns.
    pub fn step_start_ns(&self) -> u64 {
        self.step.saturating_mul(self.td_ns)
    }

    /// End of the current step on emulated time, ns.
    pub fn step_end_ns(&self) -> u64 {
        self.step_start_ns().saturating_add(self.td_ns)
    }

    /// The plant samples its LVDTs: this step's frames are ready at `now_ns`
    /// (the step start in lockstep, the wall clock in real time).
    pub fn begin_step(&mut self, now_ns: u64) {
        for frame in self.plant.publish() {
            // A frame that cannot be authenticated is not sent (counted).
            let Ok(frame) = self.secured.seal(&frame) else {
                continue;
            };
            if self.bus.is_ideal() {
                self.ideal_pending.push_back((frame, now_ns));
            } else {
                self.bus.offer(Sender::Plant, frame, now_ns);
            }
        }
    }

    /// The ECU sent `frame` at `now_ns`: it waits for the bus from then (on
    /// the ideal bus it is delivered at once).
    pub fn from_ecu(&mut self, frame: Frame, now_ns: u64) {
        if self.bus.is_ideal() {
            // Delivered at once: verified once, here.
            match self.secured.open(frame.id(), frame.payload()) {
                Ok(payload) if self.plant.is_command_id(frame.id()) => {
                    self.plant.on_sent_by_ecu(frame.id(), payload);
                    self.plant.on_frame(frame.id(), payload);
                }
                _ => {}
            }
            return;
        }
        if self.plant.is_command_id(frame.id()) {
            // Lockstep's bookkeeping only (which corners were answered);
            // the drivers take the frame when the bus delivers it, verified
            // then. The authentic payload leads the secured one.
            self.plant.on_sent_by_ecu(frame.id(), frame.payload());
        }
        self.bus.offer(Sender::Ecu, frame, now_ns);
    }

    /// Delivers what the bus has finished by `until_ns`: setpoints go to the
    /// damper drivers (acting from the next step); the next plant frame is
    /// returned, with its delivery time, for the ECU.
    pub fn poll(&mut self, until_ns: u64) -> Option<(Frame, u64)> {
        if self.bus.is_ideal() {
            let (frame, at_ns) = self.ideal_pending.pop_front()?;
            self.plant.on_delivered_to_ecu(frame.id());
            return Some((frame, at_ns));
        }
        while let Some((sender, frame, at_ns)) = self.bus.next_delivery(until_ns) {
            match sender {
                Sender::Ecu => self.deliver_to_drivers(&frame),
                Sender::Plant => {
                    self.plant.on_delivered_to_ecu(frame.id());
                    return Some((frame, at_ns));
                }
            }
        }
        None
    }

    /// Whether the ECU still owes a setpoint for a frame of this step (what
    /// lockstep waits for).
    pub fn awaiting_ecu(&self) -> bool {
        !self.plant.all_replied()
    }

    /// Gives up waiting for the ECU this step (lockstep's reply timeout).
    pub fn stop_waiting(&mut self) {
        for c in self.plant.corners.iter_mut() {
            if c.awaiting_reply {
                self.plant.figures.missing += 1;
                c.awaiting_reply = false;
            }
        }
    }

    /// Ends the step: the plant integrates one period with the setpoints
    /// delivered so far (a setpoint still on its way is late).
    pub fn end_step(&mut self) {
        self.plant.advance();
        self.step += 1;
    }
}

/// The ECU's first `corners` corners as quarter cars of `vehicle` on
/// `road`, stepped at the ECU's period in `substeps` RK4 steps (coil lag
/// `current_lag_s`), behind `bus`, their drivers falling back to the
/// fail-safe current after five periods without a setpoint (`damper-plant`'s
/// default): what `damper-lab sim --layout` and the tests run.
pub fn quarter_cars_on_bus(
    vehicle: &crate::model::vehicle::Vehicle,
    settings: &crate::core::ecu::EcuSettings,
    road: crate::sim::road::Road,
    corners: usize,
    substeps: usize,
    current_lag_s: Option<f64>,
    bus: ModelledBus,
) -> PlantOnBus {
    use crate::sim::emulator::{DriverFallback, FaultPlan};
    let td_s = settings.period.as_secs_f64();
    let layouts: Vec<_> = settings
        .corners
        .iter()
        .take(corners)
        .map(|c| (c.lvdt, c.command))
        .collect();
    let mut plant = PlantEmulator::new(
        vehicle,
        road,
        &layouts,
        td_s,
        substeps,
        current_lag_s,
        FaultPlan::default(),
    );
    plant.driver = Some(DriverFallback {
        command_timeout_s: 5.0 * td_s,
        fallback_current_a: settings.fail_safe_current_a,
    });
    PlantOnBus::new(plant, bus, settings.period.as_nanos() as u64)
}

/// The emulator's full car at rest on `tracks`, its corners FL, FR, RL, RR
/// on the messages of the `settings` corners of those names (whatever order
/// the config lists them in), stepped every period in `substeps` RK4 steps
/// (coil lag `current_lag_s`), behind `bus`, the drivers falling back as
/// [`quarter_cars_on_bus`]'s do: what `damper-lab sim --full-car --layout`
/// runs and `damper-plant --full-car` runs over vcan.
pub fn full_car_on_bus(
    vehicle: &crate::model::vehicle::Vehicle,
    settings: &crate::core::ecu::EcuSettings,
    tracks: crate::sim::full_car::RoadTracks,
    substeps: usize,
    current_lag_s: Option<f64>,
    bus: ModelledBus,
) -> Result<PlantOnBus, crate::sim::emulator::EmulatorError> {
    use crate::sim::emulator::{DriverFallback, FaultPlan};
    let td_s = settings.period.as_secs_f64();
    let mut corners: Vec<_> = settings.corners.iter().collect();
    corners.sort_by_key(|c| c.position);
    let layouts: Vec<_> = corners.iter().map(|c| (c.lvdt, c.command)).collect();
    let mut plant = PlantEmulator::new_full_car(
        crate::sim::full_car::FullCar::from_vehicle(vehicle),
        tracks,
        &layouts,
        td_s,
        substeps,
        current_lag_s,
        FaultPlan::default(),
    )?;
    plant.driver = Some(DriverFallback {
        command_timeout_s: 5.0 * td_s,
        fallback_current_a: settings.fail_safe_current_a,
    });
    Ok(PlantOnBus::new(
        plant,
        bus,
        settings.period.as_nanos() as u64,
    ))
}

/// Runs `steps` lockstep periods of `link` against the daemon's own core
/// in-process, configured with `settings`: each delivered frame handled at
/// its delivery time, and the core's timers (fail-safe repeats, the
/// hold-off of a shared command message, status) at their deadlines within
/// the step, as the daemon's run loop serves them. What `damper-lab sim
/// --layout` runs, and what `damper-plant` over vcan must agree with.
pub fn run_with_ecu_core(
    link: &mut PlantOnBus,
    settings: crate::core::ecu::EcuSettings,
    steps: u64,
) {
    let mut plain = crate::core::secured_bus::SecuredBus::plain();
    run_with_secured_ecu_core(link, settings, &mut plain, steps);
}

/// [`run_with_ecu_core`] with the daemon's end of the SecOC layer between
/// the bus and the core, as the daemon's shell puts it: a frame that does
/// not verify never reaches the core, and each frame the core sends is
/// authenticated (or not sent) on its way out.
pub fn run_with_secured_ecu_core(
    link: &mut PlantOnBus,
    settings: crate::core::ecu::EcuSettings,
    secured: &mut crate::core::secured_bus::SecuredBus,
    steps: u64,
) {
    use crate::core::ecu::Ecu;
    use std::time::Duration;
    let mut ecu = Ecu::new(settings, Duration::ZERO);
    let ns = |d: Duration| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
    for _ in 0..steps {
        let t0 = link.step_start_ns();
        let t1 = link.step_end_ns();
        link.begin_step(t0);
        let mut now = t0;
        loop {
            // Deliver up to the step's end or the core's next deadline,
            // whichever comes first; then serve the deadline.
            let deadline = ns(ecu.next_deadline()).max(now);
            let until = deadline.min(t1);
            while let Some((frame, at_ns)) = link.poll(until) {
                let Ok(payload) = secured.open(frame.id(), frame.payload()) else {
                    continue;
                };
                let out = ecu.on_frame(Duration::from_nanos(at_ns), frame.id(), payload);
                for answer in out.frames() {
                    if let Ok(sealed) = secured.seal(answer) {
                        link.from_ecu(sealed, at_ns);
                    }
                }
            }
            now = until;
            if deadline >= t1 {
                break;
            }
            for frame in ecu.on_timer(Duration::from_nanos(deadline)).frames() {
                if let Ok(sealed) = secured.seal(frame) {
                    link.from_ecu(sealed, deadline);
                }
            }
            // The timer always moves every deadline it served past `now`;
            // should one not move, the rest of the step is left to the next.
            if ns(ecu.next_deadline()) <= deadline {
                debug_assert!(false, "a deadline at {deadline} ns did not move");
                break;
            }
        }
        link.end_step();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::files::config::LoadedConfig;
    use crate::sim::road::{Bump, Road};

    fn config(name: &str) -> LoadedConfig {
        LoadedConfig::load_without_bus_check(&crate::files::config::test_support::shipped_path(
            name,
        ))
        .unwrap()
    }

    /// Four quarter cars over the 30 km/h bump behind `config`'s messages,
    /// on a bus at `rates`, the daemon's core answering in-process, for
    /// `duration_s`.
    fn run(config: &LoadedConfig, rates: Option<BusBitrates>, duration_s: f64) -> PlantOnBus {
        let mut link = bump_cars(config, rates);
        run_with_ecu_core(
            &mut link,
            config.settings.clone(),
            steps(config, duration_s),
        );
        link
    }

    /// Every corner of `config` as a quarter car over the 30 km/h bump,
    /// behind a bus at `rates`.
    fn bump_cars(config: &LoadedConfig, rates: Option<BusBitrates>) -> PlantOnBus {
        let road = Road::Bump(Bump {
            height_m: 0.06,
            length_m: 5.0,
            speed_mps: 30.0 / 3.6,
            start_time_s: 0.0,
        });
        quarter_cars_on_bus(
            &config.vehicle,
            &config.settings,
            road,
            config.settings.corners.len(),
            4,
            None,
            ModelledBus::new(rates),
        )
    }

    /// Control periods of `config` in `duration_s`.
    fn steps(config: &LoadedConfig, duration_s: f64) -> u64 {
        (duration_s / config.settings.period.as_secs_f64()).round() as u64
    }

    /// [`run`] with both ends authenticating through `config`'s `[secoc]`,
    /// the vehicle's keys `vehicle_keys` and the daemon's `ecu_keys`, both
    /// ends in trip 1 and each receiver where the other's sender starts.
    fn run_secured(
        config: &LoadedConfig,
        ecu_keys: &str,
        vehicle_keys: &str,
        duration_s: f64,
    ) -> (PlantOnBus, crate::core::secured_bus::SecuredBus) {
        use crate::files::freshness::FreshnessState;
        use crate::files::key::KeyRing;
        use crate::files::secoc::End;
        let secoc = config.secoc.as_ref().expect("[secoc]");
        let state = FreshnessState {
            trip: 1,
            clean: true,
            latest: secoc
                .messages
                .iter()
                .map(|m| (m.profile.data_id(), crate::core::secoc::freshness(1, 0)))
                .collect(),
        };
        let ring = |text: &str| KeyRing::parse(std::path::Path::new("keys"), text).unwrap();
        let mut ecu_end = secoc.build(End::Ecu, &ring(ecu_keys), &state);
        let mut link = bump_cars(config, None).with_security(secoc.build(
            End::Vehicle,
            &ring(vehicle_keys),
            &state,
        ));
        let steps = steps(config, duration_s);
        run_with_secured_ecu_core(&mut link, config.settings.clone(), &mut ecu_end, steps);
        (link, ecu_end)
    }

    const KEYS: &str =
        "lvdt 000102030405060708090a0b0c0d0e0f\necu 101112131415161718191a1b1c1d1e1f\n";

    #[test]
    fn authenticated_fd_frames_drive_the_cars_as_the_plain_fd_layout_does() {
        // The secured DBC is the plain one with a trailer: the same signals,
        // the same controller, so the same cars to the bit.
        let plain = run(&config("damper-ecu-fd.toml"), None, 1.0);
        let (secured, ecu_end) = run_secured(&config("damper-ecu-fd-secoc.toml"), KEYS, KEYS, 1.0);
        let (a, b) = (
            plain.plant.quarter_car_traces().unwrap(),
            secured.plant.quarter_car_traces().unwrap(),
        );
        for (a, b) in a.iter().zip(b) {
            assert_eq!(a.metrics(1000.0), b.metrics(1000.0));
        }
        assert_eq!(plain.plant.figures, secured.plant.figures);
        // Every LVDT frame verified at the daemon, every command at the
        // drivers; nothing rejected either way.
        let lvdt = &ecu_end.counters()[0];
        assert_eq!(lvdt.received.unwrap().accepted, 1000);
        assert_eq!(ecu_end.rejected(), 0);
        assert_eq!(secured.secured().rejected(), 0);
        let commands = secured.secured().counters();
        let cmd = commands.iter().find(|m| m.id == 0x108).unwrap();
        assert_eq!(
            cmd.received.unwrap().accepted,
            plain.plant.figures.setpoints_received / 4
        );
    }

    #[test]
    fn lvdt_frames_under_another_key_never_reach_the_controller() {
        // The vehicle's LVDT key is not the daemon's: every LVDT frame is
        // rejected, the core sees silence and commands fail-safe only.
        let wrong = "lvdt ffffffffffffffffffffffffffffffff\necu 101112131415161718191a1b1c1d1e1f\n";
        let (link, ecu_end) = run_secured(&config("damper-ecu-fd-secoc.toml"), KEYS, wrong, 0.5);
        let lvdt = ecu_end.counters()[0].received.unwrap();
        assert_eq!((lvdt.accepted, lvdt.mac), (0, 500));
        let f = link.plant.figures;
        assert!(f.setpoints_received > 0);
        assert_eq!(f.setpoints_received, f.fail_safe_setpoints, "{f:?}");
    }

    #[test]
    fn commands_under_another_key_are_ignored_and_the_drivers_fall_back() {
        let wrong = "lvdt 000102030405060708090a0b0c0d0e0f\necu eeeeeeeeeeeeeeeeeeeeeeeeeeeeeeee\n";
        let (link, ecu_end) = run_secured(&config("damper-ecu-fd-secoc.toml"), KEYS, wrong, 0.5);
        assert_eq!(ecu_end.rejected(), 0);
        let f = link.plant.figures;
        assert_eq!(f.setpoints_received, 0, "{f:?}");
        assert_eq!(f.driver_fallback_events, 4, "{f:?}");
        let cmd = link.secured().counters();
        let cmd = cmd
            .iter()
            .find(|m| m.id == 0x108)
            .unwrap()
            .received
            .unwrap();
        assert_eq!(cmd.accepted, 0);
        assert!(cmd.mac >= 500, "{cmd:?}");
    }

    fn message(load: &BusLoad, id: u32) -> &MessageFigures {
        load.messages.iter().find(|m| m.id == id).unwrap()
    }

    #[test]
    fn the_packed_layout_on_1_mbit_answers_every_step_in_time() {
        let config = config("damper-ecu.toml");
        let link = run(&config, Some(BusBitrates::classic(1e6)), 1.0);
        let f = link.plant.figures;
        assert_eq!(
            (f.late, f.missing, f.driver_fallback_events),
            (0, 0, 0),
            "{f:?}"
        );
        assert_eq!(f.frames_sent, 2 * 1000);
        let load = link
            .bus
            .figures(link.step_start_ns(), |id| format!("{id:#x}"))
            .unwrap();
        // Per period: LVDT_FRONT at 0, LVDT_REAR waits for it (135 µs), the
        // command is ready when LVDT_REAR has been delivered (270 µs) and
        // finds the bus free; ECU_STATUS every 100 ms. 3 x 135 bits per ms.
        assert_eq!(message(&load, 0x100).worst_queueing_us, 0.0);
        assert_eq!(message(&load, 0x101).worst_queueing_us, 135.0);
        assert_eq!(message(&load, 0x108).frames, 1000);
        assert!((load.load - 0.40635).abs() < 2e-3, "{}", load.load);
        // Only the start-up fail-safe frame, still waiting behind the LVDT
        // frames when the first setpoint replaces it.
        let overwritten: u64 = load.messages.iter().map(|m| m.overwritten).sum();
        assert!(overwritten <= 1, "{load:?}");
    }

    #[test]
    fn on_the_ideal_bus_the_packed_and_per_corner_layouts_drive_the_same_cars() {
        // Same vehicle, same controller, one sample of delay either way;
        // the layouts differ only in the signals' resolution.
        let packed = run(&config("damper-ecu.toml"), None, 2.0);
        let per_corner = run(&config("damper-ecu-per-corner.toml"), None, 2.0);
        let fs = 1000.0;
        let a = packed.plant.quarter_car_traces().unwrap()[0].metrics(fs);
        let b = per_corner.plant.quarter_car_traces().unwrap()[0].metrics(fs);
        assert!(
            (a.rms_accel / b.rms_accel - 1.0).abs() < 0.01,
            "{} vs {}",
            a.rms_accel,
            b.rms_accel
        );
        assert_eq!(packed.plant.figures.late, 0);
    }

    #[test]
    fn the_per_corner_layout_on_500_kbit_overloads_the_bus_and_it_shows() {
        // 8 frames of 135 bits per 1 ms need 2.16 ms at 500 kbit/s: the
        // LVDT frames (lower ids) take the bus, setpoints never get it.
        let link = run(
            &config("damper-ecu-per-corner.toml"),
            Some(BusBitrates::classic(500e3)),
            0.5,
        );
        let f = link.plant.figures;
        let load = link
            .bus
            .figures(link.step_start_ns(), |id| format!("{id:#x}"))
            .unwrap();
        assert!(load.load > 0.99, "{}", load.load);
        assert!(f.late > 1000, "{f:?}");
        assert!(f.driver_fallback_events >= 4, "{f:?}");
        let overwritten: u64 = load.messages.iter().map(|m| m.overwritten).sum();
        assert!(overwritten > 100, "{load:?}");
        // The rear-right LVDT frame, last in priority, misses periods.
        assert!(message(&load, 0x113).frames < 500, "{load:?}");
    }
}
