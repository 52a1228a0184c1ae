//! The plant emulator's core: quarter cars (the same [`Corner`] code as the
//! offline simulator) or one full car (the same [`FullCarStepper`] as
//! `damper-lab sim --full-car`) answering damper setpoints with LVDT frames,
//! with fault injection. Sans-I/O: the shell moves its frames and decides
//! when to step.

use crate::core::contract::{CommandLayout, Frame, LvdtLayout, Mode, MAX_PAYLOAD};
use crate::core::control::{DamperInput, Measurement};
use crate::model::vehicle::Vehicle;
use crate::sim::full_car::{FullCar, FullCarStepper, RoadTracks};
use crate::sim::road::{Road, RoadProfile};
use crate::sim::{Corner, Trace};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// Faults injected into the LVDT frames.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FaultPlan {
    /// Probability that a frame is not sent.
    pub drop_rate: f64,
    /// No frames at all in [start, end) s.
    pub silence_s: Option<(f64, f64)>,
    /// Probability that a frame is sent with a wrong CRC.
    pub corrupt_crc_rate: f64,
    /// The counter stays frozen in [start, end) s.
    pub freeze_counter_s: Option<(f64, f64)>,
    /// Gaussian noise added to the deflection, m (standard deviation).
    pub deflection_noise_m: f64,
    /// Extra quantisation of the deflection before encoding, m.
    pub deflection_quantisation_m: Option<f64>,
    /// Seed of the fault stream (drops, corrupted CRCs, noise): the same seed
    /// gives the same faults.
    pub seed: u64,
}

/// Bus figures of an emulator run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct BusFigures {
    /// LVDT frames sent, corrupted ones included.
    pub frames_sent: u64,
    /// LVDT frames not sent (random drops and silence windows).
    pub frames_dropped: u64,
    /// Frames sent with a wrong CRC.
    pub frames_corrupted: u64,
    /// Publications with a frozen counter (counted whether sent or dropped).
    pub frames_counter_frozen: u64,
    /// Setpoint frames that decoded, in any mode.
    pub setpoints_received: u64,
    /// Of those, setpoints in fail-safe mode.
    pub fail_safe_setpoints: u64,
    /// Frames on a setpoint identifier that did not decode.
    pub bad_setpoints: u64,
    /// Setpoints that had not arrived when the step needed them.
    pub late: u64,
    /// Steps that went on without any reply for a frame that was sent.
    pub missing: u64,
    /// Real-time steps that finished more than one period behind schedule:
    /// the next period's deadline was already past (counted by the shell's
    /// real-time pacing, which skips the missed periods rather than running
    /// them in a burst).
    pub overruns: u64,
    /// Steps in which a damper driver had no setpoint for longer than its
    /// command timeout and drove its own fallback current.
    pub driver_fallback_steps: u64,
    /// Times a driver entered its fallback.
    pub driver_fallback_events: u64,
    /// Longest time a driver went without a setpoint before falling back,
    /// s of emulated time (the command timeout, rounded up to a step).
    pub worst_setpoint_gap_s: f64,
}

/// What a real MR damper current driver does when setpoints stop (a killed
/// daemon, a crashed gateway, a cut bus): after `command_timeout_s` without a
/// valid setpoint it drives its own safe current, whatever the ECU last said.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriverFallback {
    /// Time without a valid setpoint before the driver falls back, s.
    pub command_timeout_s: f64,
    /// The driver's own safe current, A.
    pub fallback_current_a: f64,
}

/// One emulated corner's side of the bus: its frame layouts and counter, the
/// setpoint its driver obeys and the driver's fallback. The physics it
/// belongs to is the emulator's [`EmulatedPlant`] (its own quarter car, or
/// one corner of the full car).
#[derive(Debug, Clone)]
pub struct EmulatedCorner {
    /// Layout of the LVDT frame this corner publishes.
    pub lvdt: LvdtLayout,
    /// Layout of the current-setpoint frame it obeys.
    pub command: CommandLayout,
    /// Latest setpoint received (acts from the next step).
    latest_setpoint_a: f64,
    /// The setpoint acting during the current step.
    acting_setpoint_a: f64,
    /// Whether the ECU owes this corner a setpoint: its LVDT frame of this
    /// step went out intact, it and every other intact frame its command
    /// message answers have been delivered, and no answer has come yet
    /// (what lockstep waits for).
    pub awaiting_reply: bool,
    /// This step's LVDT frame went out intact.
    sent_intact: bool,
    /// This step's LVDT frame has been delivered to the ECU.
    delivered: bool,
    /// Whether this step's LVDT frame went out intact and no semi-active
    /// setpoint has reached the driver since: one still due at the end of
    /// the step is late.
    pub answer_due: bool,
    /// Emulated time of the last valid setpoint (start counts as one).
    last_setpoint_at_s: f64,
    /// The driver is in its own fallback.
    pub in_driver_fallback: bool,
}

impl EmulatedCorner {
    fn new(lvdt: LvdtLayout, command: CommandLayout) -> Self {
        EmulatedCorner {
            lvdt,
            command,
            latest_setpoint_a: 0.0,
            acting_setpoint_a: 0.0,
            awaiting_reply: false,
            sent_intact: false,
            delivered: false,
            answer_due: false,
            last_setpoint_at_s: 0.0,
            in_driver_fallback: false,
        }
    }
}

/// One LVDT message the emulator sends: the corners whose signals it
/// carries and its one rolling counter.
#[derive(Debug, Clone)]
struct EmulatedMessage {
    corners: Vec<usize>,
    counter: u8,
}

/// The vehicle behind the emulator's corners. An enum, not a trait object:
/// two kinds of car, both the offline simulator's own step machines, so the
/// bus logic of [`PlantEmulator`] (faults, drivers, figures) is written once
/// and the physics never twice.
#[derive(Debug, Clone)]
pub enum EmulatedPlant {
    /// Independent quarter cars on one road, one per corner (the same
    /// [`Corner`] code as `damper-lab sim`), each with its trace.
    QuarterCars {
        /// One quarter car per corner, in corner order.
        cars: Vec<Corner>,
        /// What each did, one sample per step.
        traces: Vec<Trace>,
        /// The road every corner drives.
        road: Road,
    },
    /// One 7-DOF full car on two road tracks, its four corners FL, FR, RL,
    /// RR (the same [`FullCarStepper`] as `damper-lab sim --full-car`).
    FullCar {
        /// The car, its state and its trace.
        car: Box<FullCarStepper>,
        /// The left and right road tracks.
        tracks: Box<RoadTracks>,
    },
}

impl EmulatedPlant {
    fn time_s(&self) -> f64 {
        match self {
            EmulatedPlant::QuarterCars { cars, .. } => cars.first().map_or(0.0, |c| c.time_s),
            EmulatedPlant::FullCar { car, .. } => car.time_s(),
        }
    }

    /// What each corner's LVDT reads now.
    fn measure(&self) -> Vec<Measurement> {
        match self {
            EmulatedPlant::QuarterCars { cars, .. } => cars.iter().map(Corner::measure).collect(),
            EmulatedPlant::FullCar { car, .. } => car.measure().to_vec(),
        }
    }

    /// One period with the coil currents `currents_a` (one per corner)
    /// commanded: recorded, then integrated.
    fn step(&mut self, currents_a: &[f64]) {
        match self {
            EmulatedPlant::QuarterCars { cars, traces, road } => {
                for ((car, trace), &current_a) in cars.iter_mut().zip(traces).zip(currents_a) {
                    let applied = car.actuate(DamperInput::Current(current_a));
                    let out = car.outputs(road, applied);
                    trace.push(
                        car.time_s,
                        RoadProfile::sample(road, car.time_s).elevation_m,
                        &out,
                        applied,
                    );
                    car.advance(road, applied);
                }
            }
            EmulatedPlant::FullCar { car, tracks } => {
                let commanded = std::array::from_fn(|i| DamperInput::Current(currents_a[i]));
                car.step(tracks, &commanded);
            }
        }
    }
}

/// Why an emulator could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EmulatorError {
    /// The full car has four corners, and every one needs its messages.
    #[error("the full car needs exactly 4 corners (FL, FR, RL, RR), got {0}")]
    FullCarCorners(usize),
}

/// The emulated vehicle: the corners' bus side, the car behind them, the
/// fault plan, the drivers' fallback and the bus figures. The shell sends
/// what [`Self::publish`] returns, hands received frames to [`Self::on_frame`]
/// and then calls [`Self::advance`].
pub struct PlantEmulator {
    /// The corners, in the order of the layouts given to the constructor.
    pub corners: Vec<EmulatedCorner>,
    /// The LVDT messages, each with the corners it carries (several in the
    /// packed and FD layouts) and its rolling counter.
    lvdt_messages: Vec<EmulatedMessage>,
    /// The car the corners belong to: quarter cars or the full car.
    pub plant: EmulatedPlant,
    /// Faults injected into the LVDT frames.
    pub faults: FaultPlan,
    /// Counters of the run.
    pub figures: BusFigures,
    /// The damper drivers' behaviour when setpoints stop.
    pub driver: Option<DriverFallback>,
    rng: ChaCha8Rng,
    initial_current_a: f64,
    /// Per-step scratch: the current each corner's driver drives.
    currents_a: Vec<f64>,
}

impl PlantEmulator {
    /// One quarter car per `(LVDT, command)` layout pair, each at rest on
    /// `road`, stepped every `td_s` (s) in `substeps` RK4 steps, with an
    /// optional coil lag `current_lag_s` (s); every corner starts at 0 A.
    pub fn new(
        vehicle: &Vehicle,
        road: Road,
        layouts: &[(LvdtLayout, CommandLayout)],
        td_s: f64,
        substeps: usize,
        current_lag_s: Option<f64>,
        faults: FaultPlan,
    ) -> Self {
        let cars = layouts
            .iter()
            .map(|_| Corner::new(vehicle, &road, td_s, substeps, current_lag_s))
            .collect();
        let plant = EmulatedPlant::QuarterCars {
            cars,
            traces: vec![Trace::default(); layouts.len()],
            road,
        };
        Self::with_plant(plant, layouts, faults)
    }

    /// The full car `car` at rest on `tracks`, its corners FL, FR, RL, RR on
    /// the four `layouts` in that order, stepped every `td_s` (s) in
    /// `substeps` RK4 steps, with an optional coil lag `current_lag_s` (s);
    /// every corner starts at 0 A. The bus side (faults, drivers, figures,
    /// lockstep or real time) is the quarter cars'; the physics, trace and
    /// metrics are those of [`crate::sim::full_car::simulate_full_car`].
    pub fn new_full_car(
        car: FullCar,
        tracks: RoadTracks,
        layouts: &[(LvdtLayout, CommandLayout)],
        td_s: f64,
        substeps: usize,
        current_lag_s: Option<f64>,
        faults: FaultPlan,
    ) -> Result<Self, EmulatorError> {
        if layouts.len() != 4 {
            return Err(EmulatorError::FullCarCorners(layouts.len()));
        }
        let plant = EmulatedPlant::FullCar {
            car: Box::new(FullCarStepper::new(
                car,
                &tracks,
                td_s,
                substeps,
                current_lag_s,
            )),
            tracks: Box::new(tracks),
        };
        Ok(Self::with_plant(plant, layouts, faults))
    }

    fn with_plant(
        plant: EmulatedPlant,
        layouts: &[(LvdtLayout, CommandLayout)],
        faults: FaultPlan,
    ) -> Self {
        let mut lvdt_messages: Vec<(u32, EmulatedMessage)> = Vec::new();
        for (index, (lvdt, _)) in layouts.iter().enumerate() {
            match lvdt_messages.iter_mut().find(|(id, _)| *id == lvdt.id) {
                Some((_, m)) => m.corners.push(index),
                None => lvdt_messages.push((
                    lvdt.id,
                    EmulatedMessage {
                        corners: vec![index],
                        counter: 0,
                    },
                )),
            }
        }
        PlantEmulator {
            corners: layouts
                .iter()
                .map(|(lvdt, command)| EmulatedCorner::new(*lvdt, *command))
                .collect(),
            lvdt_messages: lvdt_messages.into_iter().map(|(_, m)| m).collect(),
            plant,
            faults,
            figures: BusFigures::default(),
            driver: None,
            rng: ChaCha8Rng::seed_from_u64(faults.seed),
            initial_current_a: 0.0,
            currents_a: vec![0.0; layouts.len()],
        }
    }

    /// Simulated time now, s (all corners move together).
    pub fn time_s(&self) -> f64 {
        self.plant.time_s()
    }

    /// The quarter cars' traces, one per corner (None for the full car).
    pub fn quarter_car_traces(&self) -> Option<&[Trace]> {
        match &self.plant {
            EmulatedPlant::QuarterCars { traces, .. } => Some(traces),
            EmulatedPlant::FullCar { .. } => None,
        }
    }

    /// The full car's trace and metrics (None for quarter cars).
    pub fn full_car(&self) -> Option<&FullCarStepper> {
        match &self.plant {
            EmulatedPlant::FullCar { car, .. } => Some(car),
            EmulatedPlant::QuarterCars { .. } => None,
        }
    }

    fn in_window(window: Option<(f64, f64)>, t: f64) -> bool {
        window.is_some_and(|(a, b)| t >= a && t < b)
    }

    /// The LVDT frames of this step (after faults): one per LVDT message
    /// that sends, each carrying every corner of its message. A drop or a
    /// corrupted CRC hits the whole frame, so every corner in it.
    pub fn publish(&mut self) -> Vec<Frame> {
        let t = self.time_s();
        let measured = self.plant.measure();
        let mut out = Vec::with_capacity(self.lvdt_messages.len());
        for c in self.corners.iter_mut() {
            c.awaiting_reply = false;
            c.answer_due = false;
            c.sent_intact = false;
            c.delivered = false;
        }
        for message in self.lvdt_messages.iter_mut() {
            let mut data = [0u8; MAX_PAYLOAD];
            for &index in &message.corners {
                let y = &measured[index];
                let mut deflection = y.deflection_m;
                if self.faults.deflection_noise_m > 0.0 {
                    // Box–Muller from the seeded stream.
                    let (u1, u2): (f64, f64) = (self.rng.gen::<f64>().max(1e-300), self.rng.gen());
                    deflection += self.faults.deflection_noise_m
                        * (-2.0 * u1.ln()).sqrt()
                        * (std::f64::consts::TAU * u2).cos();
                }
                deflection =
                    crate::sim::quantise(deflection, self.faults.deflection_quantisation_m);
                self.corners[index].lvdt.write_signals(
                    deflection,
                    y.deflection_rate_mps,
                    &mut data,
                );
            }
            let frozen = Self::in_window(self.faults.freeze_counter_s, t);
            if !frozen {
                message.counter = (message.counter + 1) & 0xF;
            } else {
                self.figures.frames_counter_frozen += 1;
            }
            if Self::in_window(self.faults.silence_s, t)
                || (self.faults.drop_rate > 0.0 && self.rng.gen::<f64>() < self.faults.drop_rate)
            {
                self.figures.frames_dropped += 1;
                continue;
            }
            let layout = self.corners[message.corners[0]].lvdt;
            layout.seal(message.counter, &mut data);
            let corrupt = self.faults.corrupt_crc_rate > 0.0
                && self.rng.gen::<f64>() < self.faults.corrupt_crc_rate;
            if corrupt {
                data[layout.crc.first_byte()] ^= 0xA5;
                self.figures.frames_corrupted += 1;
            }
            for &index in &message.corners {
                let intact = !corrupt && !frozen;
                self.corners[index].sent_intact = intact;
                self.corners[index].answer_due = intact;
            }
            self.figures.frames_sent += 1;
            out.push(Frame::from_buffer(layout.id, data, layout.dlc));
        }
        out
    }

    /// LVDT frame `id` has been delivered to the ECU: a command message
    /// is owed once every intact frame it answers has been. (The ECU sends a
    /// command message that carries several corners once it has fresh data
    /// for all of them: the contract's send rule.)
    pub fn on_delivered_to_ecu(&mut self, id: u32) {
        let mut commands = [u32::MAX; crate::core::contract::MAX_CORNERS];
        for (i, c) in self
            .corners
            .iter_mut()
            .filter(|c| c.lvdt.id == id)
            .enumerate()
        {
            c.delivered = true;
            if i < commands.len() {
                commands[i] = c.command.id;
            }
        }
        for command in commands.into_iter().filter(|&c| c != u32::MAX) {
            let complete = self
                .corners
                .iter()
                .filter(|c| c.command.id == command && c.sent_intact)
                .all(|c| c.delivered);
            if complete {
                for c in self
                    .corners
                    .iter_mut()
                    .filter(|c| c.command.id == command && c.sent_intact && c.answer_due)
                {
                    c.awaiting_reply = true;
                }
            }
        }
    }

    /// Whether `id` is a command message some corner obeys.
    pub fn is_command_id(&self, id: u32) -> bool {
        self.corners.iter().any(|c| c.command.id == id)
    }

    /// The ECU sent frame `id` with `data` (before the bus has delivered
    /// it): each corner it carries with a setpoint that is not fail-safe is
    /// answered, as far as lockstep's waiting goes (fail-safe repeats come
    /// from the ECU's timer and answer no frame).
    pub fn on_sent_by_ecu(&mut self, id: u32, data: &[u8]) {
        for c in self.corners.iter_mut().filter(|c| c.command.id == id) {
            if c.command
                .decode(data)
                .is_ok_and(|s| s.mode != Mode::FailSafe)
            {
                c.awaiting_reply = false;
            }
        }
    }

    /// A frame delivered to the damper drivers: every corner the command
    /// message carries takes its setpoint (acting from the next step).
    /// Returns how many corners got a semi-active (or passive) setpoint.
    pub fn on_frame(&mut self, id: u32, data: &[u8]) -> usize {
        let now = self.time_s();
        let mut answered = 0;
        let mut decoded_any = false;
        for c in self.corners.iter_mut().filter(|c| c.command.id == id) {
            let Ok(crate::core::contract::Setpoint {
                current_a, mode, ..
            }) = c.command.decode(data)
            else {
                continue;
            };
            decoded_any = true;
            self.figures.setpoints_received += 1;
            c.latest_setpoint_a = current_a;
            c.last_setpoint_at_s = now;
            c.in_driver_fallback = false;
            if mode == Mode::FailSafe {
                self.figures.fail_safe_setpoints += 1;
                continue;
            }
            c.awaiting_reply = false;
            if c.answer_due {
                c.answer_due = false;
                answered += 1;
            }
        }
        if !decoded_any && self.is_command_id(id) {
            self.figures.bad_setpoints += 1;
        }
        answered
    }

    /// Whether every corner that sent an intact frame this step has its reply.
    pub fn all_replied(&self) -> bool {
        self.corners.iter().all(|c| !c.awaiting_reply)
    }

    /// Integrates one control period: the setpoint received for the previous
    /// frame acts now (a CAN loop's one-sample delay), the newest one from the
    /// next step.
    pub fn advance(&mut self) {
        let now = self.time_s();
        for (c, current_a) in self.corners.iter_mut().zip(self.currents_a.iter_mut()) {
            if c.awaiting_reply {
                self.figures.missing += 1;
                c.awaiting_reply = false;
            }
            if c.answer_due {
                self.figures.late += 1;
                c.answer_due = false;
            }
            *current_a = c.acting_setpoint_a;
            if let Some(driver) = self.driver {
                let gap = now - c.last_setpoint_at_s;
                if gap > driver.command_timeout_s {
                    if !c.in_driver_fallback {
                        c.in_driver_fallback = true;
                        self.figures.driver_fallback_events += 1;
                        self.figures.worst_setpoint_gap_s =
                            self.figures.worst_setpoint_gap_s.max(gap);
                    }
                    self.figures.driver_fallback_steps += 1;
                    *current_a = driver.fallback_current_a;
                }
            }
            c.acting_setpoint_a = c.latest_setpoint_a;
        }
        self.plant.step(&self.currents_a);
    }

    /// The coil current every corner obeys before its first setpoint arrives, A.
    pub fn initial_current_a(&self) -> f64 {
        self.initial_current_a
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::control::Controller;
    use crate::files::config::LoadedConfig;
    use crate::model::full_car::FullCarParams;
    use crate::sim::bus_link::{run_with_ecu_core, ModelledBus, PlantOnBus};
    use crate::sim::full_car::{simulate_full_car, FullCarSimOptions, Side};
    use crate::sim::road::{Bump, Iso8608, Iso8608Class};
    use crate::sim::Quantisation;

    fn shipped_config() -> LoadedConfig {
        crate::files::config::test_support::load_shipped("damper-ecu-per-corner.toml")
    }

    fn layouts(config: &LoadedConfig) -> Vec<(LvdtLayout, CommandLayout)> {
        config
            .settings
            .corners
            .iter()
            .map(|c| (c.lvdt, c.command))
            .collect()
    }

    /// The full car in the emulator, its frames carried to the daemon's
    /// core and back in-process (what the shell does over vcan, lockstep),
    /// for `duration_s`: the emulator's metrics.
    fn over_the_ecu_core(
        config: &LoadedConfig,
        controller: Controller,
        tracks: &RoadTracks,
        duration_s: f64,
    ) -> PlantEmulator {
        let mut settings = config.settings.clone();
        settings.set_controller(controller);
        let td = settings.period;
        let plant = PlantEmulator::new_full_car(
            FullCar::from_vehicle(&config.vehicle),
            tracks.clone(),
            &layouts(config),
            td.as_secs_f64(),
            4,
            None,
            FaultPlan::default(),
        )
        .unwrap();
        let steps = (duration_s / td.as_secs_f64()).round() as u64;
        let mut link = PlantOnBus::new(plant, ModelledBus::new(None), td.as_nanos() as u64);
        run_with_ecu_core(&mut link, settings, steps);
        assert_eq!(
            link.plant.figures.late, 0,
            "a corner was not answered in its step"
        );
        link.plant
    }

    /// The DBC's resolution (dbc/damper.dbc: 10 µm, 0.1 mm/s, 1 mA).
    const DBC: Quantisation = Quantisation::PER_CORNER_DBC;

    #[test]
    fn full_car_through_the_ecu_core_is_the_offline_full_car_to_the_bit() {
        let config = shipped_config();
        let params = FullCarParams::from_vehicle(&config.vehicle);
        let v = 30.0 / 3.6;
        let bump = Bump {
            height_m: 0.06,
            length_m: 5.0,
            speed_mps: v,
            start_time_s: 0.0,
        };
        let iso = Iso8608 {
            class: Iso8608Class::B,
            speed_mps: 60.0 / 3.6,
            duration_s: 1.5,
            seed: 1,
        };
        let roads = [
            RoadTracks::bump(bump, Side::Left, params.wheelbase_m()),
            RoadTracks::iso8608(&iso, params.front_track_m, params.wheelbase_m()).unwrap(),
        ];
        for tracks in &roads {
            for controller in [
                config.settings.corners[0].controller,
                Controller::Passive { current_a: 0.0 },
            ] {
                let duration = 1.5;
                let plant = over_the_ecu_core(&config, controller, tracks, duration);
                let emulated = plant.full_car().unwrap();
                let offline = simulate_full_car(
                    &params,
                    &config.vehicle.damper,
                    tracks,
                    &[controller; 4],
                    1e-3,
                    duration,
                    &FullCarSimOptions {
                        quantisation: DBC,
                        keep_trace: true,
                        ..Default::default()
                    },
                );
                // Same physics, same recorder, same metrics code, the
                // DBC's rounding on both sides, one sample of delay: equal.
                assert_eq!(emulated.metrics(), offline.metrics, "{}", controller.name());
                // Sample by sample too (actuator_force_n is NaN for an MR
                // damper, so the traces are compared series by series).
                let (a, b) = (&emulated.trace, offline.trace.as_ref().unwrap());
                assert_eq!(a.heave_accel_mps2, b.heave_accel_mps2);
                assert_eq!(a.pitch_accel_radps2, b.pitch_accel_radps2);
                assert_eq!(a.roll_accel_radps2, b.roll_accel_radps2);
                assert_eq!(a.deflection_m, b.deflection_m);
                assert_eq!(a.current_a, b.current_a);
                assert_eq!(plant.figures.missing, 0);
                assert_eq!(plant.figures.frames_sent, 4 * 1500);
                assert_eq!(plant.figures.setpoints_received, 4 * 1500);
                // The one-sided bump rolls the car; the semi-active run
                // drives current.
                assert!(emulated.metrics().rms_roll_accel > 0.0);
            }
        }
    }

    #[test]
    fn per_axle_gains_through_the_ecu_core_give_each_axle_eq_13_of_its_own_k() {
        use crate::files::config::bus_budget::{per_axle_gain, shipped};
        use crate::model::damper::MrDamper;
        use crate::model::gain::OutputFeedbackGain;
        use crate::sim::bus_link::full_car_on_bus;
        use crate::sim::closed_loop::quantise_measurement;
        let (front_k, rear_k) = ([-2303.97, 955.7], [-1800.0, 700.0]);
        let dir = tempfile::tempdir().unwrap();
        let gains = per_axle_gain(dir.path(), front_k, rear_k);
        let (_d, path) = shipped("damper-ecu-per-corner.toml", |t| {
            t.replace(
                "gain = \"gain.toml\"",
                &format!("gain = \"{}\"", gains.display()),
            )
        });
        let config = LoadedConfig::load(&path).unwrap();
        let params = FullCarParams::from_vehicle(&config.vehicle);
        let iso = Iso8608 {
            class: Iso8608Class::B,
            speed_mps: 60.0 / 3.6,
            duration_s: 1.0,
            seed: 3,
        };
        let tracks = RoadTracks::iso8608(&iso, params.front_track_m, params.wheelbase_m()).unwrap();
        let mut link = full_car_on_bus(
            &config.vehicle,
            &config.settings,
            tracks.clone(),
            4,
            None,
            ModelledBus::new(None),
        )
        .unwrap();
        run_with_ecu_core(&mut link, config.settings.clone(), 1000);
        assert_eq!(
            (link.plant.figures.late, link.plant.figures.missing),
            (0, 0)
        );
        let trace = &link.plant.full_car().unwrap().trace;
        // Each corner's current is eq. 13 of its axle's K (from the gain
        // file, not from the config) on what its LVDT read a period
        // before, within the setpoint signal's resolution (1 mA).
        let s = &config.settings;
        let mut damper = config.vehicle.damper;
        damper.min_current_a = s.min_current_a;
        damper.max_current_a = s.max_current_a;
        let law = |k: [f64; 2]| Controller::SemiActive {
            gain: OutputFeedbackGain {
                deflection_n_per_m: k[0],
                deflection_rate_ns_per_m: k[1],
            },
            damper: MrDamper::new(damper),
        };
        let mut differ = [0usize; 4];
        for c in 0..4 {
            let (own, other) = if c < 2 {
                (front_k, rear_k)
            } else {
                (rear_k, front_k)
            };
            for k in 0..999 {
                let y = quantise_measurement(
                    Measurement {
                        deflection_m: trace.deflection_m[c][k],
                        deflection_rate_mps: trace.deflection_rate_mps[c][k],
                        body_velocity_mps: None,
                    },
                    &DBC,
                );
                let eq13 = |k: [f64; 2]| {
                    law(k)
                        .step(&y)
                        .current_a()
                        .clamp(s.min_current_a, s.max_current_a)
                };
                let sent = trace.current_a[c][k + 1];
                assert!(
                    (sent - eq13(own)).abs() <= 0.0005 + 1e-9,
                    "corner {c}, step {k}: {sent} A, eq. 13 of its K {} A",
                    eq13(own)
                );
                if (eq13(own) - eq13(other)).abs() > 0.002 {
                    differ[c] += 1;
                }
            }
        }
        // The other axle's K would have commanded something else, often.
        assert!(differ.iter().all(|&n| n > 50), "{differ:?}");
        // And the run is the offline full car with the same two laws.
        let offline = simulate_full_car(
            &params,
            &config.vehicle.damper,
            &tracks,
            &std::array::from_fn(|i| *s.controller_at(i).unwrap()),
            1e-3,
            1.0,
            &FullCarSimOptions {
                quantisation: DBC,
                keep_trace: true,
                ..Default::default()
            },
        );
        assert_eq!(trace.current_a, offline.trace.unwrap().current_a);
    }

    #[test]
    fn full_car_needs_exactly_four_corners() {
        let config = shipped_config();
        let three = &layouts(&config)[..3];
        let err = PlantEmulator::new_full_car(
            FullCar::from_vehicle(&config.vehicle),
            RoadTracks::flat(),
            three,
            1e-3,
            4,
            None,
            FaultPlan::default(),
        )
        .err()
        .expect("three corners refused");
        assert_eq!(err, EmulatorError::FullCarCorners(3));
        assert!(err.to_string().contains("exactly 4 corners"), "{err}");
    }

    #[test]
    fn full_car_drivers_fall_back_per_corner_when_setpoints_stop() {
        let config = shipped_config();
        let mut plant = PlantEmulator::new_full_car(
            FullCar::from_vehicle(&config.vehicle),
            RoadTracks::flat(),
            &layouts(&config),
            1e-3,
            4,
            None,
            FaultPlan::default(),
        )
        .unwrap();
        plant.driver = Some(DriverFallback {
            command_timeout_s: 5e-3,
            fallback_current_a: 0.5,
        });
        // Nobody answers: every corner's driver falls back once, after 5 ms.
        for _ in 0..20 {
            assert_eq!(plant.publish().len(), 4);
            plant.advance();
        }
        let f = plant.figures;
        assert_eq!(f.driver_fallback_events, 4);
        assert_eq!(f.late, 4 * 20);
        let trace = &plant.full_car().unwrap().trace;
        for c in 0..4 {
            assert_eq!(trace.current_a[c][5], 0.0);
            assert_eq!(trace.current_a[c][6], 0.5);
            assert_eq!(trace.current_a[c][19], 0.5);
        }
    }
}
