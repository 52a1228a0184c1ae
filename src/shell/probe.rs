//! Bus latency probe and raw echo, for `scripts/bench-latency`: how long an
//! LVDT frame takes to come back as a setpoint through the daemon, against
//! the same round trip through a minimal echo (read a frame, write a frame;
//! no decode, no control) on the same bus and async stack. The difference is
//! what the daemon adds; the echo is the floor the machine and kernel set.
//!
//! This is a measuring tool, not part of the product: it lives in the shell
//! layer (sockets, clocks) and uses the core only to encode valid frames.

use crate::core::contract::{CommandLayout, Frame, LvdtLayout};
use crate::shell::can::{CanIo, SocketCanBus};
use std::io;
use std::time::{Duration, Instant};

/// Answers every frame on `rx_ids[i]` with one frame on `tx_ids[i]` carrying
/// the same bytes, until `count` frames were answered (or forever).
pub async fn echo(
    iface: &str,
    rx_ids: &[u32],
    tx_ids: &[u32],
    count: Option<u64>,
) -> io::Result<u64> {
    let bus = SocketCanBus::open(iface, Some(rx_ids))?;
    let mut answered = 0;
    while count.is_none_or(|c| answered < c) {
        let frame = bus.recv().await?;
        if frame.error {
            continue;
        }
        if let Some(i) = rx_ids.iter().position(|&id| id == frame.id()) {
            bus.send(tx_ids[i], frame.payload()).await?;
            answered += 1;
        }
    }
    Ok(answered)
}

/// Round-trip figures, µs.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LatencyFigures {
    /// Round trips timed (frames answered).
    pub frames: usize,
    /// Frames with no answer within the timeout.
    pub lost: usize,
    /// Median round trip, µs (nearest rank; NaN without samples).
    pub p50_us: f64,
    /// 99th-percentile round trip, µs (nearest rank; NaN without samples).
    pub p99_us: f64,
    /// Longest round trip, µs (NaN without samples).
    pub max_us: f64,
    /// Mean round trip, µs (0 without samples).
    pub mean_us: f64,
}

impl LatencyFigures {
    /// The figures of round-trip samples, µs, and the count of lost frames.
    pub fn of(mut samples_us: Vec<f64>, lost: usize) -> Self {
        samples_us.sort_by(f64::total_cmp);
        let q = |p: f64| {
            if samples_us.is_empty() {
                f64::NAN
            } else {
                samples_us[((samples_us.len() - 1) as f64 * p).round() as usize]
            }
        };
        LatencyFigures {
            frames: samples_us.len(),
            lost,
            p50_us: q(0.5),
            p99_us: q(0.99),
            max_us: samples_us.last().copied().unwrap_or(f64::NAN),
            mean_us: samples_us.iter().sum::<f64>() / samples_us.len().max(1) as f64,
        }
    }
}

/// A plausible LVDT signal for frame k: a slow sine well inside every
/// plausibility bound (±10 mm, steps of µm).
fn signal(k: usize) -> (f64, f64) {
    let phase = k as f64 * 0.002;
    (0.01 * phase.sin(), 0.02 * phase.cos())
}

/// What counts as the answer to a probe frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Answer {
    /// The echo: the same bytes back on the command id.
    Echo,
    /// The kernel's CAN gateway (`cangw`, see [`gateway_rule`]): the same
    /// bytes with [`GATEWAY_XOR`] applied, on the command id.
    Gateway,
    /// The daemon (or any peer implementing the contract): a setpoint that
    /// is not fail-safe (fail-safe frames come from the daemon's timer, not
    /// in answer to a frame).
    Setpoint,
}

/// The data modification of the kernel-gateway rule: byte 6 of the LVDT
/// frame (unused by the contract's layout) is inverted, so the kernel
/// rewrites the payload as well as the identifier, as a gateway that
/// translates frames must; the CRC byte is left alone.
pub const GATEWAY_XOR: [u8; 8] = [0, 0, 0, 0, 0, 0, 0xFF, 0];

/// The `cangw` arguments of a kernel-gateway rule answering `lvdt` frames on
/// `command`'s identifier with [`GATEWAY_XOR`] applied, on one interface:
/// `-i` routes back to the incoming interface, `-e` echoes the routed frame
/// to local sockets (needed on vcan, where the probe listens), `-l 1` stops
/// a rule from routing its own output.
pub fn gateway_rule(iface: &str, lvdt: &LvdtLayout, command: &CommandLayout) -> Vec<String> {
    let xor: String = GATEWAY_XOR.iter().map(|b| format!("{b:02X}")).collect();
    [
        "-A",
        "-s",
        iface,
        "-d",
        iface,
        "-i",
        "-e",
        "-l",
        "1",
        "-f",
        &format!("{:X}:7FF", lvdt.id),
        "-m",
        &format!("XOR:D:0.0.{xor}"),
        "-m",
        &format!("SET:I:{:X}.0.0000000000000000", command.id),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

/// Reads whatever is already queued on the socket, without waiting: frames
/// that arrived after an answer timed out, or timer frames, must not be
/// taken for the next answer.
async fn drain(bus: &SocketCanBus) {
    // `timeout` polls the read once before looking at the (elapsed) deadline.
    while let Ok(Ok(_)) = tokio::time::timeout(Duration::ZERO, bus.recv()).await {}
}

fn is_answer(answer: Answer, command: &CommandLayout, sent: &[u8], got: &[u8]) -> bool {
    match answer {
        Answer::Echo => got == sent,
        Answer::Gateway => {
            got.len() == sent.len()
                && got
                    .iter()
                    .zip(sent)
                    .zip(GATEWAY_XOR)
                    .all(|((g, s), x)| *g == s ^ x)
        }
        Answer::Setpoint => command
            .decode(got)
            .is_ok_and(|s| s.mode != crate::core::contract::Mode::FailSafe),
    }
}

/// Sends `frames` LVDT frames one at a time on `lvdt`, each after the
/// previous one's answer on `command` arrived, and times each round trip
/// (send call to answer received, the probe's monotonic clock). The socket
/// is drained before each send, and only a frame that is an answer (see
/// [`Answer`]) stops the clock; none within `timeout` counts as lost.
pub async fn latency(
    iface: &str,
    lvdt: &LvdtLayout,
    command: &CommandLayout,
    answer: Answer,
    frames: usize,
    timeout: Duration,
) -> io::Result<LatencyFigures> {
    let bus = SocketCanBus::open(iface, Some(&[command.id]))?;
    let mut samples = Vec::with_capacity(frames);
    let mut lost = 0;
    for k in 0..frames {
        let (deflection, rate) = signal(k);
        let data = lvdt.encode(deflection, rate, (k % 16) as u8);
        let data = data.payload();
        drain(&bus).await;
        let sent = Instant::now();
        bus.send(lvdt.id, data).await?;
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            match tokio::time::timeout_at(deadline, bus.recv()).await {
                Ok(Ok(frame)) if is_answer(answer, command, data, frame.payload()) => {
                    samples.push(sent.elapsed().as_secs_f64() * 1e6);
                    break;
                }
                Ok(Ok(_)) => continue,
                Ok(Err(e)) => return Err(e),
                Err(_) => {
                    lost += 1;
                    break;
                }
            }
        }
    }
    Ok(LatencyFigures::of(samples, lost))
}

/// Sustained rate: rounds of one LVDT frame per corner, each round sent when
/// every answer of the previous one arrived, for `duration`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RateFigures {
    /// Corners probed: LVDT frames per round.
    pub corners: usize,
    /// Rounds answered in full within the timeout.
    pub rounds: u64,
    /// Rounds with at least one answer missing at the timeout.
    pub lost_rounds: u64,
    /// Wall time of the run, s.
    pub seconds: f64,
    /// Rounds answered in full per second.
    pub rounds_per_s: f64,
    /// LVDT frames per second in rounds answered in full (rounds × corners).
    pub frames_per_s: f64,
}

/// Runs the sustained-rate probe on `iface` for `duration`: each round sends
/// one LVDT frame per corner and waits up to `timeout` for every corner's
/// [`Answer`] before the next. See [`RateFigures`].
pub async fn rate(
    iface: &str,
    corners: &[(LvdtLayout, CommandLayout)],
    answer: Answer,
    duration: Duration,
    timeout: Duration,
) -> io::Result<RateFigures> {
    let cmd_ids: Vec<u32> = corners.iter().map(|(_, c)| c.id).collect();
    let bus = SocketCanBus::open(iface, Some(&cmd_ids))?;
    let started = Instant::now();
    let (mut rounds, mut lost_rounds) = (0u64, 0u64);
    let mut k = 0usize;
    while started.elapsed() < duration {
        let (deflection, rate) = signal(k);
        drain(&bus).await;
        let mut sent = Vec::with_capacity(corners.len());
        for (lvdt, _) in corners {
            let data = lvdt.encode(deflection, rate, (k % 16) as u8);
            bus.send(lvdt.id, data.payload()).await?;
            sent.push(data);
        }
        let mut pending = corners.len();
        let mut answered = vec![false; corners.len()];
        let deadline = tokio::time::Instant::now() + timeout;
        while pending > 0 {
            match tokio::time::timeout_at(deadline, bus.recv()).await {
                Ok(Ok(frame)) => {
                    let Some(i) = corners.iter().position(|(_, c)| c.id == frame.id()) else {
                        continue;
                    };
                    let (lvdt, command) = &corners[i];
                    if !answered[i]
                        && is_answer(
                            answer,
                            command,
                            &sent[i][..lvdt.dlc as usize],
                            frame.payload(),
                        )
                    {
                        answered[i] = true;
                        pending -= 1;
                    }
                }
                Ok(Err(e)) => return Err(e),
                Err(_) => break,
            }
        }
        if pending == 0 {
            rounds += 1;
        } else {
            lost_rounds += 1;
        }
        k += 1;
    }
    let seconds = started.elapsed().as_secs_f64();
    Ok(RateFigures {
        corners: corners.len(),
        rounds,
        lost_rounds,
        seconds,
        rounds_per_s: rounds as f64 / seconds,
        frames_per_s: rounds as f64 * corners.len() as f64 / seconds,
    })
}

/// Figures of the paced probe ([`paced`]): frames at a fixed rate, the way
/// LVDTs send them, whatever the answers do.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PacedFigures {
    /// Corners probed: LVDT frames per period.
    pub corners: usize,
    /// Frames per second per corner.
    pub rate_hz: f64,
    /// Wall time of the run, s.
    pub seconds: f64,
    /// LVDT frames sent.
    pub frames_sent: u64,
    /// Frames answered within the timeout (latency figures over these).
    pub answered: u64,
    /// Frames with no answer within the timeout.
    pub lost: u64,
    /// Answers that came later than one period after their frame: the
    /// setpoint would have missed the damper's next control period.
    pub later_than_one_period: u64,
    /// Periods the probe itself sent late by more than one period (its own
    /// scheduling, not the responder's: the run is not valid where this is
    /// large).
    pub probe_overruns: u64,
    /// Frame sent to answer received, µs.
    pub latency: LatencyFigures,
}

/// The LVDT signal of the paced probe for frame k: no deflection and a rate
/// stepping through 32 values from 0.30 to 0.61 m/s, so that for any
/// semi-active gain that pushes against extension the 32 setpoints differ
/// (by about 12 mA with the paper's gain and damper), and an answer names
/// the frame it answers among the last 32.
fn paced_signal(k: u64) -> (f64, f64) {
    (0.0, 0.30 + 0.01 * (k % 32) as f64)
}

/// Setpoint answers differ from the expected current by at most the DBC's
/// rounding (1 mA) and a float's error.
const SETPOINT_MATCH_A: f64 = 0.0015;

/// Sends one LVDT frame per corner every `period` for `duration`, without
/// waiting for answers (the LVDTs' schedule, not the responder's), and times
/// each answer from the send of its frame. Echo and gateway answers are
/// matched to their frame by content; setpoints by their current: the probe
/// computes the current each corner's controller in `settings` commands for each frame
/// (clamped to the limits, as the daemon does), and an answer is the oldest
/// outstanding frame of its corner with that current. An answer to a later
/// frame makes the earlier unanswered ones lost (every responder here
/// answers in order); so does no answer within `timeout`. Fail-safe frames
/// (the daemon's timer, its recovery) are never answers.
pub async fn paced(
    iface: &str,
    settings: &crate::core::ecu::EcuSettings,
    corners: usize,
    answer: Answer,
    period: Duration,
    duration: Duration,
    timeout: Duration,
) -> io::Result<PacedFigures> {
    use crate::core::control::Measurement;
    use std::collections::VecDeque;
    let layouts: Vec<(LvdtLayout, CommandLayout)> = settings.corners[..corners]
        .iter()
        .map(|c| (c.lvdt, c.command))
        .collect();
    // Each corner's own law (its own gain with a per-axle config).
    let expected_current = |corner: usize, k: u64| {
        let (deflection_m, deflection_rate_mps) = paced_signal(k);
        let out = settings.corners[corner].controller.step(&Measurement {
            deflection_m,
            deflection_rate_mps,
            body_velocity_mps: None,
        });
        out.current_a()
            .clamp(settings.min_current_a, settings.max_current_a)
    };
    let cmd_ids: Vec<u32> = layouts.iter().map(|(_, c)| c.id).collect();
    let bus = SocketCanBus::open(iface, Some(&cmd_ids))?;
    drain(&bus).await;
    let periods = (duration.as_secs_f64() / period.as_secs_f64()).round() as u64;
    // Per corner: frames sent and not yet answered (send instant, bytes,
    // the current a setpoint answer carries).
    let mut outstanding: Vec<VecDeque<(Instant, Frame, f64)>> =
        vec![VecDeque::with_capacity(64); layouts.len()];
    let mut samples = Vec::with_capacity((periods as usize) * layouts.len());
    let (mut sent, mut lost, mut late, mut overruns) = (0u64, 0u64, 0u64, 0u64);
    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let started = Instant::now();
    let mut k = 0u64;
    let mut sending = true;
    loop {
        tokio::select! {
            biased;
            tick = ticker.tick(), if sending => {
                if k >= periods {
                    sending = false;
                    continue;
                }
                if tokio::time::Instant::now().saturating_duration_since(tick) > period {
                    overruns += 1;
                }
                let (deflection, rate) = paced_signal(k);
                for (i, (lvdt, _)) in layouts.iter().enumerate() {
                    let current = expected_current(i, k);
                    let data = lvdt.encode(deflection, rate, (k % 16) as u8);
                    let at = Instant::now();
                    bus.send(lvdt.id, data.payload()).await?;
                    outstanding[i].push_back((at, data, current));
                    sent += 1;
                }
                k += 1;
            }
            received = tokio::time::timeout(Duration::from_millis(1), bus.recv()) => {
                let now = Instant::now();
                if let Ok(frame) = received {
                    let frame = frame?;
                    if let Some(i) = layouts.iter().position(|(_, c)| c.id == frame.id()) {
                        let (lvdt, command) = &layouts[i];
                        let n = lvdt.dlc as usize;
                        let hit = match answer {
                            Answer::Setpoint => match command.decode(frame.payload()) {
                                Ok(got) if got.mode != crate::core::contract::Mode::FailSafe => {
                                    outstanding[i].iter().position(|(_, _, want)| (got.current_a - want).abs() <= SETPOINT_MATCH_A)
                                }
                                _ => None,
                            },
                            _ => outstanding[i]
                                .iter()
                                .position(|(_, d, _)| is_answer(answer, command, &d[..n], frame.payload())),
                        };
                        if let Some(j) = hit {
                            for _ in 0..j {
                                outstanding[i].pop_front();
                                lost += 1;
                            }
                            if let Some((at, _, _)) = outstanding[i].pop_front() {
                                let rtt = now.duration_since(at);
                                if rtt > period {
                                    late += 1;
                                }
                                samples.push(rtt.as_secs_f64() * 1e6);
                            }
                        }
                    }
                }
                for q in outstanding.iter_mut() {
                    while q.front().is_some_and(|(at, _, _)| now.duration_since(*at) > timeout) {
                        q.pop_front();
                        lost += 1;
                    }
                }
                if !sending && outstanding.iter().all(|q| q.is_empty()) {
                    break;
                }
            }
        }
    }
    let seconds = started.elapsed().as_secs_f64();
    let answered = samples.len() as u64;
    Ok(PacedFigures {
        corners: layouts.len(),
        rate_hz: 1.0 / period.as_secs_f64(),
        seconds,
        frames_sent: sent,
        answered,
        lost,
        later_than_one_period: late,
        probe_overruns: overruns,
        latency: LatencyFigures::of(samples, lost as usize),
    })
}

/// Mean cost of one LVDT frame through the daemon's core (decode, checks,
/// control, inverse model, encode: [`crate::core::ecu::Ecu::on_frame`]), ns,
/// over `frames` frames of a slowly varying signal on the first corner, with
/// no I/O: the part of the daemon's frame cost that is its own, set against
/// the same work in `benches/python_peer.py --time-frame-path` by
/// `scripts/bench-latency` on the host.
pub fn frame_path_ns(settings: &crate::core::ecu::EcuSettings, frames: usize) -> f64 {
    let mut settings = settings.clone();
    settings.lvdt_timeout = Duration::from_secs(3600 * 24);
    let layout = settings.corners[0].lvdt;
    let inputs: Vec<Frame> = (0..16usize)
        .map(|k| {
            let (deflection, rate) = signal(k * 97);
            layout.encode(deflection, rate, k as u8)
        })
        .collect();
    let mut ecu = crate::core::ecu::Ecu::new(settings, Duration::ZERO);
    let mut sent = 0usize;
    let started = Instant::now();
    for k in 0..frames {
        let out = ecu.on_frame(
            Duration::from_micros(k as u64 * 1000),
            layout.id,
            &inputs[k & 15],
        );
        sent += std::hint::black_box(out).iter().count();
    }
    let ns = started.elapsed().as_secs_f64() * 1e9 / frames.max(1) as f64;
    assert!(sent > 0, "the core answered no frame");
    ns
}

#[cfg(test)]
mod tests {
    use super::*;

    fn corner() -> (LvdtLayout, CommandLayout) {
        let config = crate::files::config::test_support::load_shipped("damper-ecu-per-corner.toml");
        let c = &config.settings.corners[0];
        (c.lvdt, c.command)
    }

    #[test]
    fn the_gateway_answer_is_the_frame_with_the_xor_applied_and_nothing_else() {
        let (lvdt, command) = corner();
        let sent = lvdt.encode(0.01, -0.2, 5);
        let mut routed = sent;
        for (b, x) in routed.iter_mut().zip(GATEWAY_XOR) {
            *b ^= x;
        }
        assert!(is_answer(Answer::Gateway, &command, &sent, &routed));
        assert!(!is_answer(Answer::Gateway, &command, &sent, &sent));
        assert!(is_answer(Answer::Echo, &command, &sent, &sent));
        let mut other = routed;
        other[0] ^= 1;
        assert!(!is_answer(Answer::Gateway, &command, &sent, &other));
    }

    #[test]
    fn the_paced_signal_gives_32_distinct_setpoints_with_the_shipped_gain() {
        let config = crate::files::config::test_support::load_shipped("damper-ecu-per-corner.toml");
        let s = &config.settings;
        let mut currents: Vec<f64> = (0..32)
            .map(|k| {
                let (d, r) = paced_signal(k);
                s.corners[0]
                    .controller
                    .step(&crate::core::control::Measurement {
                        deflection_m: d,
                        deflection_rate_mps: r,
                        body_velocity_mps: None,
                    })
                    .current_a()
                    .clamp(s.min_current_a, s.max_current_a)
            })
            .collect();
        currents.sort_by(f64::total_cmp);
        for w in currents.windows(2) {
            assert!(w[1] - w[0] > 2.0 * SETPOINT_MATCH_A, "{currents:?}");
        }
    }

    #[test]
    fn the_gateway_rule_names_both_ids_and_the_xor() {
        let (lvdt, command) = corner();
        let rule = gateway_rule("vcan0", &lvdt, &command).join(" ");
        assert_eq!(
            rule,
            format!(
                "-A -s vcan0 -d vcan0 -i -e -l 1 -f {:X}:7FF -m XOR:D:0.0.000000000000FF00 -m SET:I:{:X}.0.0000000000000000",
                lvdt.id, command.id
            )
        );
    }
}
