//! Replay of a recorded drive through the daemon's own core: the LVDT
//! frames of a log go into [`Ecu`] with the log's timestamps, in the order
//! the daemon's loop would have handled them (the timers due at or before a
//! frame's time first, then the frame), and the command frames it sends
//! come out. Command frames found in the log (the ids of the config's
//! command messages) are the recorded ones; [`Replay::finish`] compares
//! them with the replayed ones.
//!
//! The comparison matches, per command message, the frames whose corners
//! all carry a live setpoint (semi-active or passive) one for one, in
//! order. Frames with a fail-safe corner are timer-driven, so how many a
//! recording holds depends on its daemon's timer phase: they are counted
//! per fail-safe episode (a run of such frames) and reported, not compared.
//!
//! No I/O and no clock: frames and times are inputs.

use crate::core::contract::Mode;
use crate::core::ecu::{CornerConfig, Ecu, EcuSettings};
use std::time::Duration;

/// Live frames of one side kept waiting for their counterpart; beyond this
/// many (a log whose command frames the replay never makes) the oldest is
/// counted unmatched and dropped, so memory stays bounded on any log.
const MAX_PENDING: usize = 100_000;

/// One corner's setpoint in a command frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Time since the log's first frame.
    pub t: Duration,
    /// Index of the corner in the config.
    pub corner: usize,
    /// Coil current, A, as the frame carries it.
    pub current_a: f64,
    /// The mode the frame carries.
    pub mode: Mode,
}

/// The name of a mode, as the replay's output writes it.
pub fn mode_name(mode: Mode) -> &'static str {
    match mode {
        Mode::Passive => "passive",
        Mode::SemiActive => "semi_active",
        Mode::FailSafe => "fail_safe",
    }
}

/// Per corner: the setpoints replayed (or recorded), by mode.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CornerSummary {
    /// Setpoints by mode: passive, semi-active, fail-safe.
    pub passive: u64,
    /// See [`CornerSummary::passive`].
    pub semi_active: u64,
    /// See [`CornerSummary::passive`].
    pub fail_safe: u64,
    /// Smallest and largest current, A (`None` without any setpoint).
    pub min_current_a: Option<f64>,
    /// See [`CornerSummary::min_current_a`].
    pub max_current_a: Option<f64>,
}

impl CornerSummary {
    fn add(&mut self, current_a: f64, mode: Mode) {
        match mode {
            Mode::Passive => self.passive += 1,
            Mode::SemiActive => self.semi_active += 1,
            Mode::FailSafe => self.fail_safe += 1,
        }
        self.min_current_a = Some(self.min_current_a.map_or(current_a, |m| m.min(current_a)));
        self.max_current_a = Some(self.max_current_a.map_or(current_a, |m| m.max(current_a)));
    }
}

/// The first compared setpoint that differs beyond the tolerance or in mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Divergence {
    /// The recorded setpoint.
    pub recorded: Setpoint,
    /// The replayed one it was matched with.
    pub replayed: Setpoint,
}

/// One fail-safe episode of a command message: frames with a fail-safe
/// corner between two live frames, recorded and replayed.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EpisodeCounts {
    /// Frames in the recording.
    pub recorded: u64,
    /// Frames in the replay.
    pub replayed: u64,
}

/// What the comparison of recorded and replayed command frames finds.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Comparison {
    /// Recorded command frames read (CRC right).
    pub recorded_frames: u64,
    /// Recorded command frames with a wrong CRC or length, or a mode outside
    /// the `Mode` table (not compared).
    pub recorded_unreadable: u64,
    /// Live frames compared one for one, over all command messages.
    pub frames_compared: u64,
    /// Compared setpoints within the tolerance and of the same mode.
    pub setpoints_matched: u64,
    /// Compared setpoints beyond the tolerance or of another mode.
    pub setpoints_diverged: u64,
    /// Setpoints that differ in mode.
    pub mode_differences: u64,
    /// Live frames of one side without a counterpart on the other (a
    /// recording that is longer or shorter than the replay).
    pub unmatched_recorded: u64,
    /// See [`Comparison::unmatched_recorded`].
    pub unmatched_replayed: u64,
    /// Per corner, the largest |recorded − replayed| current of a compared setpoint, A.
    pub max_abs_delta_a: Vec<f64>,
    /// The first divergence, in the order of the recording.
    pub first_divergence: Option<Divergence>,
    /// Fail-safe episodes, per command message in order, then by message.
    pub episodes: Vec<EpisodeCounts>,
}

/// The figures of a replay.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayReport {
    /// Frames of the log read.
    pub frames: u64,
    /// LVDT frames fed to the core.
    pub lvdt_frames: u64,
    /// Frames whose timestamp went back in time (handled at the latest time
    /// seen, as a monotonic clock would).
    pub time_went_back: u64,
    /// Times the core's next deadline did not move on after its timer ran
    /// (the timers were left until the next frame).
    pub stuck_timers: u64,
    /// Time from the first frame to the last.
    pub span: Duration,
    /// Command frames the core sent.
    pub replayed_frames: u64,
    /// Per corner, the replayed setpoints.
    pub replayed: Vec<CornerSummary>,
    /// Per corner, the recorded setpoints.
    pub recorded: Vec<CornerSummary>,
    /// The comparison, when the log held command frames.
    pub comparison: Option<Comparison>,
    /// The core's per-corner counters at the end (frames dropped and why).
    pub corner_stats: Vec<crate::core::ecu::CornerStats>,
}

/// A command frame of one side, reduced to what is compared.
#[derive(Debug, Clone, Copy)]
struct CommandFrame {
    t: Duration,
    /// (current, mode) per corner of the message, in the order of `carried`.
    setpoints: [(f64, Mode); crate::core::contract::MAX_CORNERS],
    live: bool,
}

/// One command message's frames waiting for their counterpart.
#[derive(Debug, Default)]
struct MessageQueue {
    id: u32,
    carried: Vec<usize>,
    recorded: std::collections::VecDeque<CommandFrame>,
    replayed: std::collections::VecDeque<CommandFrame>,
    /// The episode being counted (fail-safe frames since the last live frame).
    episode_recorded: u64,
    episode_replayed: u64,
}

/// A replay in progress: feed it the log's frames in order with
/// [`Replay::frame`], then [`Replay::finish`].
pub struct Replay {
    ecu: Option<Ecu>,
    settings: Option<EcuSettings>,
    corners: Vec<CornerConfig>,
    t0_us: Option<i64>,
    now: Duration,
    tolerance_a: f64,
    rx_ids: Vec<u32>,
    queues: Vec<MessageQueue>,
    report: ReplayReport,
    comparison: Comparison,
    saw_recorded: bool,
    /// Authenticated LVDT messages, by id, with the truncated freshness
    /// value of the message's previous frame.
    authenticated: Vec<(u32, crate::core::secoc::SecuredMessage, Option<u64>)>,
    /// With the keys: each authenticated LVDT message verified as the
    /// daemon verifies it.
    verified: Option<crate::offline::authenticity::RecordingVerifier>,
}

impl Replay {
    /// A replay with the core's `settings`; compared setpoints that differ
    /// by more than `tolerance_a` diverge.
    pub fn new(settings: EcuSettings, tolerance_a: f64) -> Self {
        let corners = settings.corners.clone();
        let n = corners.len();
        let mut queues: Vec<MessageQueue> = Vec::new();
        for (i, c) in corners.iter().enumerate() {
            match queues.iter_mut().find(|q| q.id == c.command.id) {
                Some(q) => q.carried.push(i),
                None => queues.push(MessageQueue {
                    id: c.command.id,
                    carried: vec![i],
                    ..MessageQueue::default()
                }),
            }
        }
        let mut rx_ids: Vec<u32> = corners.iter().map(|c| c.lvdt.id).collect();
        rx_ids.sort_unstable();
        rx_ids.dedup();
        Replay {
            ecu: None,
            settings: Some(settings),
            corners,
            t0_us: None,
            now: Duration::ZERO,
            tolerance_a,
            rx_ids,
            queues,
            report: ReplayReport {
                frames: 0,
                lvdt_frames: 0,
                time_went_back: 0,
                stuck_timers: 0,
                span: Duration::ZERO,
                replayed_frames: 0,
                replayed: vec![CornerSummary::default(); n],
                recorded: vec![CornerSummary::default(); n],
                comparison: None,
                corner_stats: Vec::new(),
            },
            comparison: Comparison {
                max_abs_delta_a: vec![0.0; n],
                ..Comparison::default()
            },
            saw_recorded: false,
            authenticated: Vec::new(),
            verified: None,
        }
    }

    /// As [`Replay::authenticated`], with the keys: each LVDT frame is
    /// verified as the daemon verifies it, and one that fails never
    /// reaches the core ([`crate::offline::authenticity`]).
    pub fn verified(
        mut self,
        secoc: &crate::files::secoc::SecocSettings,
        keys: &crate::files::key::KeyRing,
    ) -> Self {
        self = self.authenticated(secoc);
        let rx_ids = self.rx_ids.clone();
        self.verified = Some(crate::offline::authenticity::RecordingVerifier::new(
            secoc,
            keys,
            |id| rx_ids.contains(&id),
        ));
        self
    }

    /// Each verified message's counters (empty without keys).
    pub fn verification(&self) -> Vec<crate::offline::authenticity::VerifiedMessage> {
        self.verified
            .as_ref()
            .map(|v| v.counters())
            .unwrap_or_default()
    }

    /// The LVDT messages of `secoc` are authenticated on the recorded bus:
    /// a frame of a message's secured length reaches the core as its
    /// authentic payload, one of any other length never does (the daemon's
    /// verifier drops it). Without the keys the MAC is not checked: the
    /// replay takes the recording as authentic, but for the first frame of
    /// each sender's run (truncated freshness value 1, its message counter's
    /// first value), which the daemon holds as the start of a new trip and
    /// answers from the second frame on.
    pub fn authenticated(mut self, secoc: &crate::files::secoc::SecocSettings) -> Self {
        self.authenticated = secoc
            .messages
            .iter()
            .filter(|m| self.rx_ids.contains(&m.id))
            .map(|m| (m.id, m.profile, None))
            .collect();
        self
    }

    /// The log's next frame, at `timestamp_s` (seconds, any epoch), with
    /// `error` set for an error frame. Every replayed setpoint goes to
    /// `each` as it is sent.
    pub fn frame(
        &mut self,
        timestamp_s: f64,
        error: bool,
        id: u32,
        data: &[u8],
        each: &mut impl FnMut(&Setpoint),
    ) {
        // Microseconds since the first frame: candump's resolution, and
        // free of the rounding of an epoch time in seconds.
        let us = (timestamp_s * 1e6).round() as i64;
        let t0 = *self.t0_us.get_or_insert(us);
        let t = Duration::from_micros(us.saturating_sub(t0).max(0) as u64);
        if t < self.now {
            self.report.time_went_back += 1;
        } else {
            self.now = t;
        }
        let now = self.now;
        self.report.frames += 1;
        if self.ecu.is_none() {
            let settings = self
                .settings
                .take()
                .expect("settings until the core starts");
            self.ecu = Some(Ecu::new(settings, now));
        }
        self.timers_until(now, each);
        if error {
            let ecu = self.ecu.as_mut().expect("started");
            // A recording has no interface to reopen: the restart after
            // bus-off is the core's state alone.
            let _ = ecu.on_error_frame(now, id, data);
            return;
        }
        if self.rx_ids.contains(&id) {
            self.report.lvdt_frames += 1;
            let data = match self.authenticated.iter_mut().find(|a| a.0 == id) {
                None => data,
                Some(_) if self.verified.is_some() => {
                    match self.verified.as_mut().map(|v| v.open(id, data)) {
                        Some(Ok(payload)) => payload,
                        _ => return,
                    }
                }
                Some((_, profile, previous)) => match profile.truncated_freshness(data) {
                    Some(fv) => {
                        // A sender's run starts at message counter 1: a 1
                        // that does not follow a 0 (the truncated counter's
                        // wrap) is a start, which the daemon holds.
                        let start = profile.freshness_bits() > 0
                            && fv == 1
                            && previous.is_none_or(|p| p != 0);
                        *previous = Some(fv);
                        if start {
                            return;
                        }
                        &data[..profile.authentic_bytes()]
                    }
                    None => return,
                },
            };
            // The core is set aside while its frames are compared (they
            // borrow it).
            let mut ecu = self.ecu.take().expect("started");
            for (id, d) in ecu.on_frame_received(now, now, id, data).iter() {
                self.replayed(now, id, d, each);
            }
            self.ecu = Some(ecu);
            return;
        }
        if let Some(q) = self.queues.iter().position(|q| q.id == id) {
            self.recorded(q, now, data);
        }
    }

    /// Runs the core's timers due at or before `until`.
    fn timers_until(&mut self, until: Duration, each: &mut impl FnMut(&Setpoint)) {
        loop {
            let Some(mut ecu) = self.ecu.take() else {
                return;
            };
            let deadline = ecu.next_deadline();
            if deadline > until {
                self.ecu = Some(ecu);
                return;
            }
            for (id, d) in ecu.on_timer(deadline).iter() {
                self.replayed(deadline, id, d, each);
            }
            let stuck = ecu.next_deadline() <= deadline;
            self.ecu = Some(ecu);
            if stuck {
                // A timer that does not move on would hold the replay here
                // for ever; the daemon's loop would spin on it as well.
                self.report.stuck_timers += 1;
                return;
            }
        }
    }

    fn decode(&self, q: usize, t: Duration, data: &[u8]) -> Option<CommandFrame> {
        let mut frame = CommandFrame {
            t,
            setpoints: [(0.0, Mode::FailSafe); crate::core::contract::MAX_CORNERS],
            live: true,
        };
        for (k, &c) in self.queues[q].carried.iter().enumerate() {
            let setpoint = self.corners[c].command.decode(data).ok()?;
            frame.setpoints[k] = (setpoint.current_a, setpoint.mode);
            frame.live &= setpoint.mode != Mode::FailSafe;
        }
        Some(frame)
    }

    fn replayed(&mut self, t: Duration, id: u32, data: &[u8], each: &mut impl FnMut(&Setpoint)) {
        let Some(q) = self.queues.iter().position(|q| q.id == id) else {
            return;
        };
        let Some(frame) = self.decode(q, t, data) else {
            return;
        };
        self.report.replayed_frames += 1;
        for (k, &c) in self.queues[q].carried.iter().enumerate() {
            let (current_a, mode) = frame.setpoints[k];
            self.report.replayed[c].add(current_a, mode);
            each(&Setpoint {
                t,
                corner: c,
                current_a,
                mode,
            });
        }
        let queue = &mut self.queues[q];
        if frame.live {
            if queue.replayed.len() >= MAX_PENDING {
                queue.replayed.pop_front();
                self.comparison.unmatched_replayed += 1;
            }
            queue.replayed.push_back(frame);
        } else {
            queue.episode_replayed += 1;
        }
        self.drain(q);
    }

    fn recorded(&mut self, q: usize, t: Duration, data: &[u8]) {
        self.saw_recorded = true;
        let Some(frame) = self.decode(q, t, data) else {
            self.comparison.recorded_unreadable += 1;
            return;
        };
        self.comparison.recorded_frames += 1;
        for (k, &c) in self.queues[q].carried.iter().enumerate() {
            let (current_a, mode) = frame.setpoints[k];
            self.report.recorded[c].add(current_a, mode);
        }
        let queue = &mut self.queues[q];
        if frame.live {
            if queue.recorded.len() >= MAX_PENDING {
                queue.recorded.pop_front();
                self.comparison.unmatched_recorded += 1;
            }
            queue.recorded.push_back(frame);
        } else {
            queue.episode_recorded += 1;
        }
        self.drain(q);
    }

    /// Compares the live frames that have their counterpart; a live frame
    /// on either side closes the fail-safe episode counted before it.
    fn drain(&mut self, q: usize) {
        loop {
            let queue = &mut self.queues[q];
            let (Some(rec), Some(rep)) = (queue.recorded.front(), queue.replayed.front()) else {
                return;
            };
            let (rec, rep) = (*rec, *rep);
            queue.recorded.pop_front();
            queue.replayed.pop_front();
            if queue.episode_recorded > 0 || queue.episode_replayed > 0 {
                self.comparison.episodes.push(EpisodeCounts {
                    recorded: queue.episode_recorded,
                    replayed: queue.episode_replayed,
                });
                queue.episode_recorded = 0;
                queue.episode_replayed = 0;
            }
            let carried = queue.carried.clone();
            self.comparison.frames_compared += 1;
            for (k, &c) in carried.iter().enumerate() {
                let (a_rec, m_rec) = rec.setpoints[k];
                let (a_rep, m_rep) = rep.setpoints[k];
                let delta = (a_rec - a_rep).abs();
                let max = &mut self.comparison.max_abs_delta_a[c];
                *max = max.max(delta);
                // Half a microampere of slack for the decimal rounding of
                // the signal's scale.
                let diverged = delta > self.tolerance_a + 5e-7 || m_rec != m_rep;
                if m_rec != m_rep {
                    self.comparison.mode_differences += 1;
                }
                if diverged {
                    self.comparison.setpoints_diverged += 1;
                    if self.comparison.first_divergence.is_none() {
                        self.comparison.first_divergence = Some(Divergence {
                            recorded: Setpoint {
                                t: rec.t,
                                corner: c,
                                current_a: a_rec,
                                mode: m_rec,
                            },
                            replayed: Setpoint {
                                t: rep.t,
                                corner: c,
                                current_a: a_rep,
                                mode: m_rep,
                            },
                        });
                    }
                } else {
                    self.comparison.setpoints_matched += 1;
                }
            }
        }
    }

    /// Runs the timers up to the last frame's time and returns the figures.
    pub fn finish(mut self, each: &mut impl FnMut(&Setpoint)) -> ReplayReport {
        let now = self.now;
        self.timers_until(now, each);
        for q in &mut self.queues {
            self.comparison.unmatched_recorded += q.recorded.len() as u64;
            self.comparison.unmatched_replayed += q.replayed.len() as u64;
            if q.episode_recorded > 0 || q.episode_replayed > 0 {
                self.comparison.episodes.push(EpisodeCounts {
                    recorded: q.episode_recorded,
                    replayed: q.episode_replayed,
                });
            }
        }
        self.report.span = now;
        if let Some(ecu) = &self.ecu {
            self.report.corner_stats = ecu.corner_stats().map(|(_, _, s)| s).collect();
        }
        if self.saw_recorded {
            self.report.comparison = Some(self.comparison);
        }
        self.report
    }
}

impl Comparison {
    /// Whether the replay agrees with the recording: no compared setpoint
    /// diverged and every live frame found its counterpart.
    pub fn agrees(&self) -> bool {
        self.setpoints_diverged == 0 && self.unmatched_recorded == 0 && self.unmatched_replayed == 0
    }
}
