//! CAN arbitration on emulated time: which frame wins when several are
//! waiting, and when each is delivered. It serves the emulated bus
//! ([`crate::sim::bus_link`]) only; the daemon never arbitrates, so this
//! lives in the simulation room. Frame lengths and bit times come from the
//! bus contract's timing model ([`crate::core::bus`]).
//!
//! Pure and deterministic: integer nanoseconds, no clock, no I/O, and no
//! allocation per frame once the queues have reached their working size.

use crate::core::bus::{FrameSpec, CAN_EFF_MASK, CAN_SFF_MASK};

// ---------------------------------------------------------------------------
// Arbitration
// ---------------------------------------------------------------------------

/// A CAN identifier ordered by bus priority: `a < b` means `a` wins
/// arbitration against `b`.
///
/// Arbitration compares the bits after SOF one by one, dominant (0) wins.
/// The first 11 are the base id, so lower base id wins. With equal base ids
/// the next bit is RTR of an 11-bit data frame (dominant) against SRR of a
/// 29-bit frame (recessive): the standard frame wins. Between 29-bit frames
/// the 18-bit extension decides, so they order by the whole 29-bit id.
///
/// Simplifications: only data frames (a remote frame loses to a data frame
/// with the same id; not modelled), and a Classical and an FD frame with the
/// same id are not distinguished (the RRS bit of FD is always dominant like
/// RTR of a data frame, so they would collide; two senders of one id is a
/// network design error anyway).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ArbitrationId {
    /// base id (11 bits) << 19 | IDE << 18 | id extension (18 bits).
    key: u32,
}

impl ArbitrationId {
    /// An 11-bit id; `None` if it does not fit.
    pub const fn standard(id: u32) -> Option<Self> {
        if id > CAN_SFF_MASK {
            None
        } else {
            Some(ArbitrationId { key: id << 19 })
        }
    }

    /// A 29-bit id; `None` if it does not fit.
    pub const fn extended(id: u32) -> Option<Self> {
        if id > CAN_EFF_MASK {
            None
        } else {
            Some(ArbitrationId {
                key: ((id >> 18) << 19) | (1 << 18) | (id & 0x3_FFFF),
            })
        }
    }

    /// Either kind.
    pub const fn new(id: u32, extended: bool) -> Option<Self> {
        if extended {
            Self::extended(id)
        } else {
            Self::standard(id)
        }
    }

    /// The id of a frame spec; `None` if it does not fit.
    pub const fn of(frame: &FrameSpec) -> Option<Self> {
        Self::new(frame.id, frame.extended_id)
    }

    /// Whether this is a 29-bit id.
    pub const fn is_extended(&self) -> bool {
        self.key & (1 << 18) != 0
    }

    /// The identifier without flags.
    pub const fn id(&self) -> u32 {
        if self.is_extended() {
            ((self.key >> 19) << 18) | (self.key & 0x3_FFFF)
        } else {
            self.key >> 19
        }
    }
}

/// A frame that has been on the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Delivery<T> {
    /// What the caller passed to [`BusArbiter::enqueue`].
    pub tag: T,
    /// Its identifier, the arbitration priority.
    pub id: ArbitrationId,
    /// When the sender wanted to send it.
    pub ready_ns: u64,
    /// When it won arbitration (start of frame).
    pub start_ns: u64,
    /// End of its bus occupancy, see [`BusArbiter`].
    pub delivered_at_ns: u64,
}

impl<T> Delivery<T> {
    /// Time spent waiting for the bus: `delivered_at - ready - tx_time`.
    pub fn queueing_delay_ns(&self) -> u64 {
        self.start_ns.saturating_sub(self.ready_ns)
    }
}

/// Per-identifier statistics of a [`BusArbiter`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageStats {
    /// The identifier these figures are for.
    pub id: ArbitrationId,
    /// Frames delivered.
    pub delivered: u64,
    /// Largest `delivered_at - ready - tx_time` seen.
    pub worst_queueing_delay_ns: u64,
    /// Sum of queueing delays, for the mean.
    pub total_queueing_delay_ns: u64,
    /// Frames replaced while still waiting by a newer one of the same id
    /// ([`BusArbiter::enqueue_replacing`]): periods the message missed.
    pub replaced: u64,
}

#[derive(Debug, Clone)]
struct Queued<T> {
    id: ArbitrationId,
    tx_time_ns: u64,
    ready_ns: u64,
    /// `max(ready, horizon at enqueue)`: a frame cannot win an arbitration
    /// the model has already decided.
    eligible_ns: u64,
    /// Enqueue order, the tie-break between equal ids.
    seq: u64,
    tag: T,
}

#[derive(Debug, Clone)]
struct InFlight<T> {
    frame: Queued<T>,
    start_ns: u64,
}

impl<T> InFlight<T> {
    fn end_ns(&self) -> u64 {
        self.start_ns.saturating_add(self.frame.tx_time_ns)
    }
}

/// Deterministic discrete-event model of CAN arbitration, in integer
/// nanoseconds.
///
/// Model: all nodes together behave as one ideal priority queue. Whenever
/// the bus is free, the lowest [`ArbitrationId`] among the frames whose ready
/// time has come starts; if none is ready the bus idles until the next ready
/// time. A frame holds the bus for the transmission time given at
/// [`enqueue`](Self::enqueue) (normally [`FrameSpec::worst_case_tx_time_ns`],
/// which includes the intermission, so back-to-back frames are spaced
/// exactly as on a saturated bus). A frame that becomes ready while the bus
/// is busy waits for the end of the current frame; there is no preemption.
/// Equal ids (a design error on a real bus) go in enqueue order.
///
/// Not modelled, deliberately: error frames and retransmissions,
/// controllers whose transmit buffers cause priority inversion, the
/// intermission-time "ready during IFS" subtleties, and receive-side
/// acceptance one bit before the end of EOF (`delivered_at` is the end of
/// the occupancy, i.e. 4 bit times late at worst, the safe side).
///
/// Lockstep use: enqueue what the ECU and the plant produce at time `t`,
/// then call [`next_delivery_until`](Self::next_delivery_until) (or
/// [`deliver_until`](Self::deliver_until)) with the next step time to
/// collect everything delivered by then. Calls may use any step size; the
/// outcome does not depend on it, provided frames are enqueued with ready
/// times at or after the last time passed (a frame enqueued "in the past"
/// is treated as ready at that last time for arbitration, but its delay is
/// still measured from its own ready time). An arbitration is only decided
/// once its start time is strictly before the time asked for, so a frame
/// enqueued later with ready time exactly `t` still competes at `t`.
#[derive(Debug, Clone)]
pub struct BusArbiter<T> {
    pending: Vec<Queued<T>>,
    in_flight: Option<InFlight<T>>,
    bus_free_at_ns: u64,
    horizon_ns: u64,
    busy_ns: u64,
    next_seq: u64,
    stats: Vec<MessageStats>,
}

impl<T> Default for BusArbiter<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T> BusArbiter<T> {
    /// An idle bus at time 0.
    pub fn new() -> Self {
        Self::with_capacity(0, 0)
    }

    /// An idle bus with room for `queued_frames` waiting frames and
    /// `messages` distinct ids, so that a run within those sizes never
    /// allocates.
    pub fn with_capacity(queued_frames: usize, messages: usize) -> Self {
        BusArbiter {
            pending: Vec::with_capacity(queued_frames),
            in_flight: None,
            bus_free_at_ns: 0,
            horizon_ns: 0,
            busy_ns: 0,
            next_seq: 0,
            stats: Vec::with_capacity(messages),
        }
    }

    /// Queue a frame that its sender wants on the bus from `ready_ns`, for
    /// `tx_time_ns` of bus time. `tag` comes back in the [`Delivery`].
    pub fn enqueue(&mut self, id: ArbitrationId, tx_time_ns: u64, ready_ns: u64, tag: T) {
        let seq = self.next_seq;
        self.next_seq = self.next_seq.wrapping_add(1);
        self.pending.push(Queued {
            id,
            tx_time_ns,
            ready_ns,
            eligible_ns: ready_ns.max(self.horizon_ns),
            seq,
            tag,
        });
    }

    /// As [`Self::enqueue`], but a frame of the same `id` still waiting (not
    /// on the bus) is replaced by this one, as a CAN controller's transmit
    /// mailbox for a periodic message is: the stale value is worth nothing
    /// once a newer one exists. Returns whether a frame was replaced.
    pub fn enqueue_replacing(
        &mut self,
        id: ArbitrationId,
        tx_time_ns: u64,
        ready_ns: u64,
        tag: T,
    ) -> bool {
        let replaced = match self.pending.iter().position(|q| q.id == id) {
            Some(i) => {
                self.pending.swap_remove(i);
                self.stats_entry(id).replaced += 1;
                true
            }
            None => false,
        };
        self.enqueue(id, tx_time_ns, ready_ns, tag);
        replaced
    }

    /// The earliest time something happens on the bus: the end of the frame
    /// on it, or the start of the next arbitration; `None` when idle with
    /// nothing queued. A caller paced by a clock sleeps until then and asks
    /// for deliveries up to it.
    pub fn next_event_ns(&self) -> Option<u64> {
        if let Some(f) = &self.in_flight {
            return Some(f.end_ns());
        }
        let earliest = self.pending.iter().map(|q| q.eligible_ns).min()?;
        let start = earliest.max(self.bus_free_at_ns);
        // The frame that starts then ends one transmission later at the
        // earliest; waking at its start is early, never late.
        Some(start)
    }

    /// The next frame delivered at or before `t_ns`, if any, in delivery
    /// order. Call repeatedly until `None` to collect everything up to
    /// `t_ns`.
    pub fn next_delivery_until(&mut self, t_ns: u64) -> Option<Delivery<T>> {
        self.horizon_ns = self.horizon_ns.max(t_ns);
        if self.in_flight.is_none() {
            self.start_next(t_ns);
        }
        match &self.in_flight {
            Some(f) if f.end_ns() <= t_ns => {}
            _ => return None,
        }
        let f = self.in_flight.take()?;
        let end = f.end_ns();
        self.bus_free_at_ns = end;
        self.busy_ns = self.busy_ns.saturating_add(f.frame.tx_time_ns);
        let delay = f.start_ns.saturating_sub(f.frame.ready_ns);
        self.record(f.frame.id, delay);
        Some(Delivery {
            tag: f.frame.tag,
            id: f.frame.id,
            ready_ns: f.frame.ready_ns,
            start_ns: f.start_ns,
            delivered_at_ns: end,
        })
    }

    /// Hand every frame delivered at or before `t_ns` to `on_delivery`, in
    /// delivery order; returns how many.
    pub fn deliver_until(&mut self, t_ns: u64, mut on_delivery: impl FnMut(Delivery<T>)) -> usize {
        let mut n = 0;
        while let Some(d) = self.next_delivery_until(t_ns) {
            on_delivery(d);
            n += 1;
        }
        n
    }

    /// Decide the next arbitration if it happens strictly before `t_ns`.
    fn start_next(&mut self, t_ns: u64) {
        let Some(earliest) = self.pending.iter().map(|q| q.eligible_ns).min() else {
            return;
        };
        let start = earliest.max(self.bus_free_at_ns);
        if start >= t_ns {
            return;
        }
        let mut best: Option<usize> = None;
        for (i, q) in self.pending.iter().enumerate() {
            if q.eligible_ns > start {
                continue;
            }
            best = match best {
                Some(b) if (self.pending[b].id, self.pending[b].seq) <= (q.id, q.seq) => Some(b),
                _ => Some(i),
            };
        }
        if let Some(i) = best {
            let frame = self.pending.swap_remove(i);
            self.in_flight = Some(InFlight {
                frame,
                start_ns: start,
            });
        }
    }

    /// The statistics of `id`, created on its first event.
    fn stats_entry(&mut self, id: ArbitrationId) -> &mut MessageStats {
        match self.stats.iter().position(|s| s.id == id) {
            Some(i) => &mut self.stats[i],
            None => {
                self.stats.push(MessageStats {
                    id,
                    delivered: 0,
                    worst_queueing_delay_ns: 0,
                    total_queueing_delay_ns: 0,
                    replaced: 0,
                });
                let last = self.stats.len() - 1;
                &mut self.stats[last]
            }
        }
    }

    fn record(&mut self, id: ArbitrationId, delay_ns: u64) {
        let s = self.stats_entry(id);
        s.delivered += 1;
        s.worst_queueing_delay_ns = s.worst_queueing_delay_ns.max(delay_ns);
        s.total_queueing_delay_ns = s.total_queueing_delay_ns.saturating_add(delay_ns);
    }

    /// End of the frame on the bus, if one is.
    pub fn in_flight_end_ns(&self) -> Option<u64> {
        self.in_flight.as_ref().map(InFlight::end_ns)
    }

    /// Frames not yet delivered: waiting, plus the one on the bus.
    pub fn queue_len(&self) -> usize {
        self.pending.len() + usize::from(self.in_flight.is_some())
    }

    /// Frames of `id` not yet delivered.
    pub fn queue_len_of(&self, id: ArbitrationId) -> usize {
        self.pending.iter().filter(|q| q.id == id).count()
            + usize::from(self.in_flight.as_ref().is_some_and(|f| f.frame.id == id))
    }

    /// Bus time of all delivered frames.
    pub fn busy_ns(&self) -> u64 {
        self.busy_ns
    }

    /// Bus time used in `[0, t_ns]`: delivered frames plus the part of the
    /// frame on the bus that lies before `t_ns`. Exact for `t_ns` at or
    /// after the last time passed to the delivery functions.
    pub fn busy_ns_until(&self, t_ns: u64) -> u64 {
        let partial = match &self.in_flight {
            Some(f) if f.start_ns < t_ns => t_ns.min(f.end_ns()) - f.start_ns,
            _ => 0,
        };
        self.busy_ns.saturating_add(partial)
    }

    /// Measured load over `[0, t_ns]`: busy time / elapsed time (0 for
    /// `t_ns` = 0). Compare with [`BusBudget::total_load_fraction`].
    pub fn measured_load_fraction(&self, t_ns: u64) -> f64 {
        if t_ns == 0 {
            0.0
        } else {
            self.busy_ns_until(t_ns) as f64 / t_ns as f64
        }
    }

    /// Statistics per id, in order of first delivery or replacement.
    pub fn stats(&self) -> &[MessageStats] {
        &self.stats
    }

    /// Statistics of one id, if it has delivered anything.
    pub fn stats_of(&self, id: ArbitrationId) -> Option<&MessageStats> {
        self.stats.iter().find(|s| s.id == id)
    }

    /// Largest queueing delay of any delivered frame.
    pub fn worst_queueing_delay_ns(&self) -> u64 {
        self.stats
            .iter()
            .map(|s| s.worst_queueing_delay_ns)
            .max()
            .unwrap_or(0)
    }

    /// End of the last delivered frame's occupancy.
    pub fn bus_free_at_ns(&self) -> u64 {
        self.bus_free_at_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::bus::*;

    // ----- arbiter -----

    fn sid(id: u32) -> ArbitrationId {
        ArbitrationId::standard(id).unwrap()
    }

    fn drain<T: Copy>(a: &mut BusArbiter<T>, t: u64) -> Vec<Delivery<T>> {
        let mut v = Vec::new();
        a.deliver_until(t, |d| v.push(d));
        v
    }

    #[test]
    fn arbitration_id_priority() {
        assert!(sid(0x100) < sid(0x101));
        let e = ArbitrationId::extended(0x100 << 18).unwrap();
        // Same base id: the standard frame wins (RTR dominant vs SRR recessive).
        assert!(sid(0x100) < e);
        // A lower base id wins even against a smaller-looking extension.
        assert!(ArbitrationId::extended(0x0FF << 18 | 0x3_FFFF).unwrap() < sid(0x100));
        // Extended ids order numerically.
        assert!(ArbitrationId::extended(5).unwrap() < ArbitrationId::extended(6).unwrap());
        assert!(sid(0x7FF) > ArbitrationId::extended(0x1FF7_FFFF).unwrap());
        for id in [0u32, 1, 0x3_FFFF, 0x4_0000, 0x1FFF_FFFF] {
            let x = ArbitrationId::extended(id).unwrap();
            assert_eq!((x.id(), x.is_extended()), (id, true));
        }
        assert_eq!(sid(0x7FF).id(), 0x7FF);
        assert!(ArbitrationId::standard(0x800).is_none());
        assert!(ArbitrationId::extended(0x2000_0000).is_none());
        assert_eq!(
            ArbitrationId::of(&FrameSpec::classic(0x123, 8)),
            Some(sid(0x123))
        );
    }

    #[test]
    fn simultaneous_frames_lower_id_first() {
        let mut a = BusArbiter::new();
        a.enqueue(sid(0x200), 100, 0, "high-id");
        a.enqueue(sid(0x100), 100, 0, "low-id");
        a.enqueue(
            ArbitrationId::extended(0x100 << 18).unwrap(),
            100,
            0,
            "ext-same-base",
        );
        let d = drain(&mut a, 1_000);
        let tags: Vec<_> = d.iter().map(|d| d.tag).collect();
        assert_eq!(tags, ["low-id", "ext-same-base", "high-id"]);
        assert_eq!(d[0].delivered_at_ns, 100);
        assert_eq!(d[1].delivered_at_ns, 200);
        assert_eq!(d[2].delivered_at_ns, 300);
        assert_eq!(d[2].queueing_delay_ns(), 200);
        assert_eq!(a.busy_ns(), 300);
        assert_eq!(a.queue_len(), 0);
    }

    #[test]
    fn frame_ready_while_bus_busy_waits() {
        let mut a = BusArbiter::new();
        a.enqueue(sid(0x300), 100, 0, 'A');
        // Higher priority, but the bus is taken at 50: no preemption.
        a.enqueue(sid(0x001), 40, 50, 'B');
        // Bus idle between 140 and 500.
        a.enqueue(sid(0x002), 10, 500, 'C');
        let d = drain(&mut a, 1_000);
        assert_eq!(d.len(), 3);
        assert_eq!(
            (d[0].tag, d[0].start_ns, d[0].delivered_at_ns),
            ('A', 0, 100)
        );
        assert_eq!(
            (d[1].tag, d[1].start_ns, d[1].delivered_at_ns),
            ('B', 100, 140)
        );
        assert_eq!(d[1].queueing_delay_ns(), 50);
        assert_eq!(
            (d[2].tag, d[2].start_ns, d[2].queueing_delay_ns()),
            ('C', 500, 0)
        );
        assert_eq!(a.stats_of(sid(0x001)).unwrap().worst_queueing_delay_ns, 50);
        assert_eq!(a.worst_queueing_delay_ns(), 50);
        assert_eq!(a.busy_ns(), 150);
        assert!((a.measured_load_fraction(1_000) - 0.15).abs() < 1e-12);
    }

    #[test]
    fn lockstep_collects_up_to_t_and_frames_at_t_still_compete() {
        let mut a = BusArbiter::new();
        a.enqueue(sid(0x300), 100, 0, 1);
        assert!(a.next_delivery_until(99).is_none());
        assert_eq!(a.queue_len(), 1);
        // Partial occupancy is counted in the measured load.
        assert_eq!(a.busy_ns_until(50), 50);
        let d = a.next_delivery_until(100).unwrap();
        assert_eq!((d.tag, d.delivered_at_ns), (1, 100));
        // A frame ready at 200 and asked at exactly 200: arbitration at 200 is
        // not decided yet, so a higher-priority frame enqueued afterwards
        // with ready time 200 wins it.
        a.enqueue(sid(0x300), 100, 200, 2);
        assert!(a.next_delivery_until(200).is_none());
        a.enqueue(sid(0x001), 100, 200, 3);
        let d = drain(&mut a, 10_000);
        assert_eq!(d.iter().map(|d| d.tag).collect::<Vec<_>>(), [3, 2]);
        // A frame enqueued in the past competes from the horizon on but its
        // delay counts from its own ready time.
        a.enqueue(sid(0x005), 10, 5_000, 4);
        let d = drain(&mut a, 20_000);
        assert_eq!((d[0].start_ns, d[0].queueing_delay_ns()), (10_000, 5_000));
    }

    /// Frames released periodically, `(id, tx_ns, period_ns, offset_ns)`.
    fn run_periodic(
        a: &mut BusArbiter<usize>,
        msgs: &[(ArbitrationId, u64, u64, u64)],
        end_ns: u64,
        step_ns: u64,
        mut on_step: impl FnMut(u64, &BusArbiter<usize>),
    ) -> Vec<Delivery<usize>> {
        let mut out = Vec::new();
        let mut next: Vec<u64> = msgs.iter().map(|m| m.3).collect();
        let mut t = 0;
        while t < end_ns {
            for (i, m) in msgs.iter().enumerate() {
                while next[i] <= t {
                    a.enqueue(m.0, m.1, next[i], i);
                    next[i] += m.2;
                }
            }
            on_step(t, a);
            t += step_ns;
            a.deliver_until(t, |d| out.push(d));
        }
        out
    }

    #[test]
    fn overloaded_bus_grows_queues_monotonically() {
        // Three messages of 270 us every 675 us: load 1.2.
        let msgs = [
            (sid(0x10), 270_000, 675_000, 0),
            (sid(0x20), 270_000, 675_000, 0),
            (sid(0x30), 270_000, 675_000, 0),
        ];
        let mut a = BusArbiter::new();
        let mut samples = Vec::new();
        run_periodic(&mut a, &msgs, 675_000 * 200, 675_000, |_, a| {
            samples.push((a.queue_len(), a.queue_len_of(sid(0x30))))
        });
        for w in samples.windows(2) {
            assert!(w[1].0 >= w[0].0, "queue shrank: {samples:?}");
            assert!(w[1].1 >= w[0].1);
        }
        // 810 us of work per 675 us period: 135 us = half a frame of backlog
        // more every period, ~100 frames after 200 periods, all of the
        // lowest-priority message except the two just released.
        let (total, low) = *samples.last().unwrap();
        assert!((95..=105).contains(&total), "{total}");
        assert_eq!(total, low + 2);
        assert!(a.stats_of(sid(0x10)).unwrap().worst_queueing_delay_ns <= 270_000);
        assert!(a.stats_of(sid(0x30)).unwrap().worst_queueing_delay_ns > 20 * 675_000);
        assert!(a.measured_load_fraction(675_000 * 200) > 0.999);
    }

    #[test]
    fn measured_load_matches_budget_for_periodic_schedule() {
        let rates = BusBitrates::fd(500_000.0, 2_000_000.0);
        let specs = [
            ("DamperCommand", FrameSpec::classic(0x080, 8), 0.002),
            ("WheelSensors", FrameSpec::classic(0x100, 8), 0.001),
            ("BodyImu", FrameSpec::fd(0x180, 48, true), 0.002),
            (
                "Diagnostic",
                FrameSpec::classic_extended(0x18DA_F110, 8),
                0.01,
            ),
            ("EcuStatus", FrameSpec::classic(0x700, 4), 0.1),
        ];
        let periodic: Vec<_> = specs
            .iter()
            .map(|&(name, frame, period_s)| PeriodicMessage {
                name,
                frame,
                frames_per_s: 1.0 / period_s,
            })
            .collect();
        let budget = bus_budget(&periodic, rates).unwrap();
        assert!(budget.total_load_fraction > 0.4 && budget.total_load_fraction < 0.9);

        let msgs: Vec<_> = specs
            .iter()
            .enumerate()
            .map(|(i, &(_, frame, period_s))| {
                (
                    ArbitrationId::of(&frame).unwrap(),
                    frame.worst_case_tx_time_ns(rates),
                    (period_s * 1e9).round() as u64,
                    (i as u64) * 37_000, // staggered phases
                )
            })
            .collect();
        let end = 2_000_000_000;
        let mut a = BusArbiter::with_capacity(64, 8);
        let d = run_periodic(&mut a, &msgs, end, 250_000, |_, _| {});
        let measured = a.measured_load_fraction(end);
        let rel = (measured - budget.total_load_fraction).abs() / budget.total_load_fraction;
        assert!(
            rel < 0.01,
            "measured {measured} vs budget {}",
            budget.total_load_fraction
        );
        // Under 100 % load every message gets through and queues stay short.
        assert!(a.queue_len() <= msgs.len());
        assert_eq!(a.stats().len(), msgs.len());
        assert!(d.windows(2).all(|w| w[0].delivered_at_ns <= w[1].start_ns));
    }

    #[test]
    fn outcome_does_not_depend_on_step_size() {
        let msgs = [
            (sid(0x10), 111_000, 500_000, 0),
            (sid(0x20), 135_000, 300_000, 7_000),
            (
                ArbitrationId::extended(0x10 << 18).unwrap(),
                160_000,
                700_000,
                3_000,
            ),
        ];
        let runs: Vec<Vec<Delivery<usize>>> = [1_000u64, 100_000, 100_000_000]
            .iter()
            .map(|&step| {
                let mut a = BusArbiter::new();
                // Enqueue everything up front with future ready times, then
                // collect with different step sizes.
                let mut all = Vec::new();
                for (i, m) in msgs.iter().enumerate() {
                    let mut r = m.3;
                    while r < 50_000_000 {
                        a.enqueue(m.0, m.1, r, i);
                        r += m.2;
                    }
                }
                let mut t = 0;
                while t < 100_000_000 {
                    t += step;
                    a.deliver_until(t, |d| all.push(d));
                }
                all
            })
            .collect();
        assert!(!runs[0].is_empty());
        assert_eq!(runs[0], runs[1]);
        assert_eq!(runs[0], runs[2]);
    }

    /// Small deterministic PRNG (xorshift64*) for the no-panic sweeps.
    fn rng(state: &mut u64) -> u64 {
        *state ^= *state >> 12;
        *state ^= *state << 25;
        *state ^= *state >> 27;
        state.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    #[test]
    fn random_specs_and_times_never_panic() {
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut a = BusArbiter::new();
        for _ in 0..20_000 {
            let x = rng(&mut s);
            let f = FrameSpec {
                id: x as u32,
                extended_id: x & 1 << 40 != 0,
                fd: x & 1 << 41 != 0,
                brs: x & 1 << 42 != 0,
                payload_len: (x >> 48) as u8,
            };
            let _ = f.validate();
            let rates = BusBitrates::fd(
                f64::from_bits(rng(&mut s)),
                (rng(&mut s) % 10_000_000) as f64,
            );
            let _ = f.worst_case_tx_time_s(rates);
            let _ = f.worst_case_tx_time_ns(rates);
            let p = f.phase_bits(Stuffing::WorstCase);
            assert_eq!(p.total(), f.bits(Stuffing::WorstCase));
            if let Some(id) = ArbitrationId::new(f.id & CAN_EFF_MASK, true) {
                a.enqueue(id, rng(&mut s) >> (rng(&mut s) % 64), rng(&mut s), ());
            }
            let _ = a.next_delivery_until(rng(&mut s));
        }
        let _ = a.measured_load_fraction(u64::MAX);
        let _ = a.busy_ns_until(0);
    }
}
