//! The plant emulator's shell: paces [`PlantOnBus`] on emulated time
//! (lockstep) or in real time, and moves its frames over a [`CanIo`] bus.
//! The bus model, ideal or with bit timing, is the core's: this shell only
//! sends the LVDT frames when the model delivers them and hands it the
//! daemon's frames as they arrive.

use crate::core::contract::Frame;
use crate::shell::can::CanIo;
use crate::shell::deadline::{DeadlineTimer, Monotonic};
use crate::sim::bus_link::PlantOnBus;
use std::io;
use std::time::Duration;
use tokio::time::Instant;

/// Whole periods of `td` from `start` to `now` (the index of the period
/// `now` falls in).
fn periods_since(start: Duration, now: Duration, td: Duration) -> u32 {
    let periods = now.saturating_sub(start).as_nanos() / td.as_nanos().max(1);
    u32::try_from(periods).unwrap_or(u32::MAX)
}

/// How the emulator paces itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// Emulated time: a step ends when the bus model has delivered its
    /// frames and the daemon has answered each (or `reply_timeout` passed):
    /// deterministic, as fast as the daemon answers.
    Lockstep {
        /// Longest wait for the daemon's answer before going on without it.
        reply_timeout: Duration,
    },
    /// Real time at Td: periods on absolute deadlines of the monotonic
    /// clock (start + k·Td, woken at the microsecond); counts overruns and
    /// late setpoints.
    Realtime,
}

/// Waits, up to `timeout`, until the daemon has answered every frame of the
/// step; every frame it sends meanwhile enters the bus at `at_ns` (emulated
/// time: it answers the frame delivered then).
async fn wait_for_ecu(
    bus: &impl CanIo,
    link: &mut PlantOnBus,
    at_ns: u64,
    timeout: Duration,
) -> io::Result<()> {
    let deadline = Instant::now() + timeout;
    while link.awaiting_ecu() {
        tokio::select! {
            // An answer already received wins over the timeout: woken late
            // (the emulator descheduled past the deadline), the step still
            // takes the answer that came in time, never counts it missing.
            biased;
            r = bus.recv() => {
                let frame = r?;
                if !frame.error {
                    link.from_ecu(frame.frame, at_ns);
                }
            }
            _ = tokio::time::sleep_until(deadline) => {
                link.stop_waiting();
                break;
            }
        }
    }
    Ok(())
}

/// Takes what the daemon has sent and is already queued, without waiting.
async fn drain_ecu(bus: &impl CanIo, link: &mut PlantOnBus, at_ns: u64) -> io::Result<()> {
    loop {
        tokio::select! {
            biased;
            r = bus.recv() => {
                let frame = r?;
                if !frame.error {
                    link.from_ecu(frame.frame, at_ns);
                }
            }
            _ = std::future::ready(()) => return Ok(()),
        }
    }
}

async fn send(bus: &impl CanIo, frame: &Frame) -> io::Result<()> {
    bus.send(frame.id(), frame.payload()).await
}

/// Runs the emulated vehicle for `steps` control periods on `bus`.
pub async fn run_plant(
    bus: &impl CanIo,
    link: &mut PlantOnBus,
    steps: usize,
    pacing: Pacing,
    td: Duration,
) -> io::Result<()> {
    match pacing {
        Pacing::Lockstep { reply_timeout } => {
            for _ in 0..steps {
                let t0 = link.step_start_ns();
                let t1 = link.step_end_ns();
                drain_ecu(bus, link, t0).await?;
                link.begin_step(t0);
                let mut last_at = t0;
                loop {
                    while let Some((frame, at_ns)) = link.poll(t1) {
                        send(bus, &frame).await?;
                        last_at = at_ns;
                        // With bit timing the answer competes for the bus
                        // from the delivery it answers: wait for it before
                        // the model decides the next arbitration. On the
                        // ideal bus nothing takes time, so the answers to
                        // every frame of the step are awaited together.
                        if !link.bus.is_ideal() {
                            wait_for_ecu(bus, link, at_ns, reply_timeout).await?;
                        }
                    }
                    if link.awaiting_ecu() {
                        wait_for_ecu(bus, link, last_at, reply_timeout).await?;
                        continue;
                    }
                    break;
                }
                link.end_step();
            }
        }
        Pacing::Realtime => {
            // Periods on the grid start + j·Td of the monotonic clock, woken
            // by a timerfd at the microsecond (tokio's timer would round
            // every wake-up up to its 1 ms tick). The bus model's deliveries
            // inside a period wake the same timer.
            let mut timer = DeadlineTimer::new()?;
            let start = Monotonic::now();
            let now_ns = || Monotonic::now().saturating_sub(start).as_nanos() as u64;
            // The period the next step runs in: [start + j·Td, start + (j+1)·Td).
            let mut j = 0u32;
            for _ in 0..steps {
                let period_end = start + td * (j + 1);
                link.begin_step(now_ns());
                loop {
                    let now = now_ns();
                    while let Some((frame, _)) = link.poll(now) {
                        send(bus, &frame).await?;
                    }
                    let wake = link.bus.next_event_ns().map_or(period_end, |ns| {
                        (start + Duration::from_nanos(ns)).min(period_end)
                    });
                    tokio::select! {
                        biased;
                        _ = timer.sleep_until(wake) => {
                            if Monotonic::now() >= period_end {
                                break;
                            }
                        }
                        r = bus.recv() => {
                            let frame = r?;
                            if !frame.error {
                                link.from_ecu(frame.frame, now_ns());
                            }
                        }
                    }
                }
                // Deliver what finished by the end of the period, then step.
                while let Some((frame, _)) = link.poll(now_ns()) {
                    send(bus, &frame).await?;
                }
                for c in link.plant.corners.iter_mut() {
                    c.awaiting_reply = false;
                }
                link.end_step();
                // The next period is [period_end, period_end + Td): next =
                // last + period, so lateness never accumulates. Past its end
                // already (a late wake-up or a slow step), the deadline is
                // missed: counted, and the schedule goes on from the period
                // now running instead of catching up in a burst.
                j += 1;
                let now = Monotonic::now();
                if now >= start + td * (j + 1) {
                    link.plant.figures.overruns += 1;
                    j = periods_since(start, now, td);
                }
            }
        }
    }
    Ok(())
}
