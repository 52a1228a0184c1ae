//! The plant emulator's shell: paces [`PlantOnBus`] on emulated time
//! (lockstep) or the wall clock, and moves its frames over a [`CanIo`] bus.
//! The bus model, ideal or with bit timing, is the core's: this shell only
//! sends the LVDT frames when the model delivers them and hands it the
//! daemon's frames as they arrive.

use crate::core::contract::Frame;
use crate::shell::can::CanIo;
use crate::sim::bus_link::PlantOnBus;
use std::io;
use std::time::Duration;
use tokio::time::Instant;

/// The resolution of tokio's timer: a wake-up due sooner than this is
/// waited for by yielding instead.
const TIMER_GRAIN: Duration = Duration::from_millis(1);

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
    /// Wall clock at Td; counts overruns and late setpoints.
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
    bus.send(frame.id, frame.payload()).await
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
            let start = Instant::now();
            let now_ns = || start.elapsed().as_nanos() as u64;
            let td_ns = td.as_nanos() as u64;
            let mut ticker = tokio::time::interval(td);
            ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
            ticker.tick().await;
            for k in 0..steps {
                link.begin_step(now_ns());
                loop {
                    let now = now_ns();
                    while let Some((frame, _)) = link.poll(now) {
                        send(bus, &frame).await?;
                    }
                    let wake = link
                        .bus
                        .next_event_ns()
                        .map(|ns| start + Duration::from_nanos(ns.max(now)));
                    tokio::select! {
                        biased;
                        _ = ticker.tick() => break,
                        r = bus.recv() => {
                            let frame = r?;
                            if !frame.error {
                                link.from_ecu(frame.frame, now_ns());
                            }
                        }
                        _ = async {
                            match wake {
                                // tokio's timer has a 1 ms grain: a delivery due
                                // sooner is waited for by yielding (a busy wait
                                // of the emulator, which is a test tool), so the
                                // model's 135 µs are not rounded up to a period.
                                Some(at) if at <= start + Duration::from_nanos(now) + TIMER_GRAIN => {
                                    tokio::task::yield_now().await
                                }
                                Some(at) => tokio::time::sleep_until(at - TIMER_GRAIN).await,
                                None => std::future::pending().await,
                            }
                        } => {}
                    }
                }
                // Deliver what finished by the end of the period, then step.
                while let Some((frame, _)) = link.poll(now_ns()) {
                    send(bus, &frame).await?;
                }
                for c in link.plant.corners.iter_mut() {
                    c.awaiting_reply = false;
                }
                if now_ns() > td_ns.saturating_mul(k as u64 + 2) {
                    link.plant.figures.overruns += 1;
                }
                link.end_step();
            }
        }
    }
    Ok(())
}
