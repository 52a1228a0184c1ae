//! Receive times on the core's clock from the kernel's wall-clock stamps.
//!
//! The kernel stamps each received CAN frame with the realtime clock
//! (`SO_TIMESTAMPNS`); the core judges a frame's age on a monotonic clock. A
//! gateway without a battery-backed clock steps its realtime clock when NTP
//! or GNSS time arrives, and a frame stamped before such a step, read after
//! it, would look hours old or hours in the future if its stamp were taken at
//! face value: a stale frame made fresh by a backward step is exactly the
//! fault the staleness check exists to catch.
//!
//! [`ReceiveClock`] keeps the offset between the two clocks, sampled by the
//! shell with every frame it handles ([`ReceiveClock::sample`]), and maps a stamp onto the
//! monotonic clock ([`ReceiveClock::map`]) with the offset that was in force
//! when the frame arrived. Which one that was follows from two facts: the
//! frames of one socket arrive in order (each no earlier than the one before),
//! and a frame stamped before a step arrived no later than the pass that first
//! saw the step, one stamped after it no earlier than the pass before. A
//! stamp that fits neither offset (two steps between passes) is taken as the
//! oldest time it can have: a frame of unknown age is never made fresh.
//!
//! No clock is read here: the shell passes its readings in.

use std::time::Duration;

/// An offset change above this between two samples is a step of the
/// realtime clock, not the slew of NTP (at most 0.5 ms per second) or the
/// jitter of two clock reads.
pub const STEP_THRESHOLD: Duration = Duration::from_millis(1);

/// Tolerance of the window checks: the offset is sampled from two clocks
/// read one after the other, not at one instant, and a stamp may land a
/// little past `now` or before the frame before it. Up to the step
/// threshold a stamp is clamped into its window; only beyond it does it fit
/// no offset.
const READ_TOLERANCE_NS: i128 = STEP_THRESHOLD.as_nanos() as i128;

/// A step of the realtime clock, as seen by [`ReceiveClock::sample`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockStep {
    /// How far the realtime clock moved against the monotonic one, ns
    /// (negative: set back).
    pub by_ns: i128,
    /// The monotonic time of the first sample that saw it.
    pub seen_at: Duration,
}

/// Maps kernel realtime receive stamps onto the monotonic clock across
/// steps of the realtime clock (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReceiveClock {
    /// realtime − monotonic at the latest sample, ns.
    offset_ns: Option<i128>,
    /// The offset before the latest step, the monotonic time of the last
    /// sample that had it, and of the first that did not.
    before_step: Option<(i128, Duration, Duration)>,
    /// The monotonic receive time of the latest frame mapped: the next
    /// frame of the same socket arrived no earlier.
    last_received: Duration,
    /// The monotonic time of the latest sample.
    last_sample: Duration,
    /// Steps seen.
    steps: u64,
    /// Stamps that fitted no offset (taken as the oldest they can be).
    unplaced: u64,
}

impl ReceiveClock {
    /// A clock for a socket opened at `opened_at` (monotonic): no frame
    /// of it arrived earlier.
    pub fn new(opened_at: Duration) -> Self {
        ReceiveClock {
            last_received: opened_at,
            last_sample: opened_at,
            ..ReceiveClock::default()
        }
    }

    /// A new socket opened at `opened_at`: the offsets stay, the ordering
    /// starts again.
    pub fn socket_opened(&mut self, opened_at: Duration) {
        self.last_received = opened_at;
    }

    /// One reading of both clocks, taken together: `realtime_ns` since the
    /// Unix epoch, `monotonic` since boot. Returns the step, if the offset
    /// moved by more than [`STEP_THRESHOLD`] since the previous sample.
    pub fn sample(&mut self, realtime_ns: i128, monotonic: Duration) -> Option<ClockStep> {
        self.sample_between(realtime_ns, monotonic, monotonic)
    }

    /// One reading of the realtime clock, `realtime_ns`, taken between two
    /// readings of the monotonic clock, `before` and `after`: the offset
    /// lies between `realtime − after` and `realtime − before`. The kept
    /// offset moves only as far as the reading demands (to the nearer end
    /// of that interval), not to its middle: two frames' receive times then
    /// differ by exactly what their stamps differ by, rather than by that
    /// plus the jitter of two clock reads (up to half their gap, which in an
    /// emulated guest is a large part of a 0.5 ms hold-off), and a slew is
    /// still followed as the intervals move. Returns the step, if the
    /// interval lies more than [`STEP_THRESHOLD`] from the kept offset.
    pub fn sample_between(
        &mut self,
        realtime_ns: i128,
        before: Duration,
        after: Duration,
    ) -> Option<ClockStep> {
        let lowest = realtime_ns - after.as_nanos() as i128;
        let highest = realtime_ns - before.as_nanos() as i128;
        let middle = lowest + (highest - lowest) / 2;
        let monotonic = before + after.saturating_sub(before) / 2;
        let previous_sample = self.last_sample;
        self.last_sample = monotonic;
        let threshold = STEP_THRESHOLD.as_nanos() as i128;
        let (step, offset) = match self.offset_ns {
            Some(old) if old < lowest - threshold || old > highest + threshold => {
                self.before_step = Some((old, previous_sample, monotonic));
                self.steps += 1;
                let step = ClockStep {
                    by_ns: middle - old,
                    seen_at: monotonic,
                };
                (Some(step), middle)
            }
            // Below the threshold the offset follows the slew, so that it
            // never drifts away from the kernel's stamps.
            Some(old) => (None, old.clamp(lowest, highest)),
            None => (None, middle),
        };
        self.offset_ns = Some(offset);
        step
    }

    /// The monotonic receive time of a frame stamped `stamp_ns` (realtime,
    /// since the Unix epoch), handled at `now` (monotonic). Never later than
    /// `now` nor earlier than the frame before it; `None` before the first
    /// [`ReceiveClock::sample`].
    pub fn map(&mut self, stamp_ns: i128, now: Duration) -> Option<Duration> {
        let offset = self.offset_ns?;
        let now_ns = now.as_nanos() as i128;
        let floor_ns = self.last_received.as_nanos() as i128;
        let fits = |at: i128, earliest: i128, latest: i128| {
            at >= earliest - READ_TOLERANCE_NS && at <= latest + READ_TOLERANCE_NS
        };
        let current = stamp_ns - offset;
        let mut chosen = None;
        match self.before_step {
            None => {
                if fits(current, floor_ns, now_ns) {
                    chosen = Some(current);
                }
            }
            Some((old, last_before, first_after)) => {
                let last_before = last_before.as_nanos() as i128;
                let first_after = first_after.as_nanos() as i128;
                // Stamped after the step: arrived after the last sample
                // that had the old offset.
                if fits(current, floor_ns.max(last_before), now_ns) {
                    chosen = Some(current);
                }
                // Stamped before it: arrived before the first sample that
                // saw the new one. Of two that fit (a step shorter than the
                // window), the older: an age is never underestimated.
                let earlier = stamp_ns - old;
                if fits(earlier, floor_ns, first_after.min(now_ns)) {
                    chosen = Some(chosen.map_or(earlier, |c: i128| c.min(earlier)));
                }
            }
        }
        let at_ns = match chosen {
            Some(at) => at.clamp(floor_ns, now_ns.max(floor_ns)),
            None => {
                self.unplaced += 1;
                floor_ns
            }
        };
        let at = Duration::from_nanos(at_ns.max(0) as u64);
        self.last_received = at;
        Some(at)
    }

    /// Steps of the realtime clock seen so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Stamps that fitted no offset and were taken as the oldest they could be.
    pub fn unplaced(&self) -> u64 {
        self.unplaced
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HOUR_NS: i128 = 3_600_000_000_000;
    /// A wall clock that reads this at monotonic zero.
    const WALL_AT_BOOT_NS: i128 = 1_800_000_000_000_000_000;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    fn wall(mono: Duration, step_ns: i128) -> i128 {
        WALL_AT_BOOT_NS + mono.as_nanos() as i128 + step_ns
    }

    #[test]
    fn without_a_step_a_stamp_maps_to_its_monotonic_time() {
        let mut clock = ReceiveClock::new(ms(0));
        clock.sample(wall(ms(10), 0), ms(10));
        assert_eq!(clock.map(wall(ms(7), 0), ms(10)), Some(ms(7)));
        assert_eq!(clock.map(wall(ms(9), 0), ms(10)), Some(ms(9)));
        assert_eq!(clock.steps(), 0);
    }

    #[test]
    fn frames_queued_across_a_backward_step_keep_their_true_age() {
        // Frames every ms; the reader stalls from 100 to 1100 ms; the wall
        // clock is set back an hour at 600 ms.
        let mut clock = ReceiveClock::new(ms(0));
        clock.sample(wall(ms(100), 0), ms(100));
        let step = clock.sample(wall(ms(1100), -HOUR_NS), ms(1100));
        assert_eq!(step.map(|s| s.by_ns), Some(-HOUR_NS));
        for t in 101..=1100u64 {
            let stamp = if t < 600 {
                wall(ms(t), 0)
            } else {
                wall(ms(t), -HOUR_NS)
            };
            assert_eq!(clock.map(stamp, ms(1100)), Some(ms(t)), "frame of {t} ms");
        }
        assert_eq!(clock.unplaced(), 0);
    }

    #[test]
    fn frames_queued_across_a_forward_step_keep_their_true_age() {
        let mut clock = ReceiveClock::new(ms(0));
        clock.sample(wall(ms(100), 0), ms(100));
        clock.sample(wall(ms(1100), HOUR_NS), ms(1100));
        for t in 101..=1100u64 {
            let stamp = if t < 600 {
                wall(ms(t), 0)
            } else {
                wall(ms(t), HOUR_NS)
            };
            assert_eq!(clock.map(stamp, ms(1100)), Some(ms(t)), "frame of {t} ms");
        }
        // And afterwards, fresh frames are fresh.
        clock.sample(wall(ms(1200), HOUR_NS), ms(1200));
        assert_eq!(clock.map(wall(ms(1199), HOUR_NS), ms(1200)), Some(ms(1199)));
    }

    #[test]
    fn a_small_step_never_makes_a_frame_younger_than_it_is() {
        // Set back 5 ms between samples at 100 and 101 ms: for a few frames
        // both offsets fit, and the older reading wins.
        let mut clock = ReceiveClock::new(ms(0));
        clock.sample(wall(ms(100), 0), ms(100));
        clock.sample(wall(ms(101), -5_000_000), ms(101));
        let at = clock.map(wall(ms(101), -5_000_000), ms(101)).unwrap();
        assert!(at <= ms(101));
        // Well after the step the new offset alone fits again.
        clock.sample(wall(ms(200), -5_000_000), ms(200));
        assert_eq!(clock.map(wall(ms(199), -5_000_000), ms(200)), Some(ms(199)));
    }

    #[test]
    fn slew_below_the_threshold_is_followed_not_taken_as_a_step() {
        let mut clock = ReceiveClock::new(ms(0));
        for i in 0..1000u64 {
            // 500 ppm: 0.5 µs per ms.
            let slew = (i as i128) * 500;
            assert_eq!(clock.sample(wall(ms(i), slew), ms(i)), None);
        }
        assert_eq!(clock.map(wall(ms(998), 999 * 500), ms(999)), Some(ms(998)));
        assert_eq!(clock.steps(), 0);
    }

    #[test]
    fn a_stamp_that_fits_no_offset_is_taken_as_old_as_it_can_be() {
        let mut clock = ReceiveClock::new(ms(50));
        clock.sample(wall(ms(100), 0), ms(100));
        // A stamp a day in the future: no offset puts it before now.
        let at = clock.map(wall(ms(100), 24 * HOUR_NS), ms(100));
        assert_eq!(at, Some(ms(50)));
        assert_eq!(clock.unplaced(), 1);
    }

    #[test]
    fn jittery_clock_reads_move_the_receive_times_by_their_first_error_at_most() {
        // A constant offset read through intervals of up to 250 µs, each
        // midpoint off by up to 125 µs. Taking each midpoint would move a
        // frame's receive time against its stamp by up to 250 µs from one
        // frame to the next; the kept offset moves only towards the truth,
        // by at most the first reading's error in all.
        let offset: i128 = 1_700_000_000_000_000_000;
        let mut clock = ReceiveClock::new(ms(0));
        let mut at = ms(10);
        let mut error_ns = Vec::new();
        let mut lcg: u64 = 12345;
        for _ in 0..200 {
            lcg = lcg
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let width_us = (lcg >> 33) % 251;
            let early_us = (lcg >> 13) % (width_us + 1);
            let wall = offset + at.as_nanos() as i128;
            let (before, after) = (
                at - Duration::from_micros(early_us),
                at + Duration::from_micros(width_us - early_us),
            );
            assert_eq!(clock.sample_between(wall, before, after), None);
            let sent = at - Duration::from_micros(300);
            let stamp = offset + sent.as_nanos() as i128;
            let received = clock.map(stamp, after).unwrap();
            error_ns.push(received.as_nanos() as i128 - sent.as_nanos() as i128);
            at += Duration::from_micros(400 + (lcg >> 50) % 600);
        }
        let first = error_ns[0].abs();
        assert!(first <= 125_000, "{first} ns");
        let travel: i128 = error_ns.windows(2).map(|w| (w[1] - w[0]).abs()).sum();
        assert!(
            travel <= first,
            "moved {travel} ns in all, first error {first} ns"
        );
        assert!(error_ns.iter().all(|e| e.abs() <= first), "{error_ns:?}");
    }

    #[test]
    fn a_step_read_through_an_interval_is_still_a_step() {
        let offset: i128 = 1_700_000_000_000_000_000;
        let mut clock = ReceiveClock::new(ms(0));
        let wide = Duration::from_micros(200);
        assert_eq!(
            clock.sample_between(offset + 10_000_000, ms(10) - wide, ms(10)),
            None
        );
        // Set forward by 5 ms.
        let step = clock
            .sample_between(offset + 5_000_000 + 20_000_000, ms(20) - wide, ms(20))
            .expect("a 5 ms step");
        assert!((step.by_ns - 5_000_000).abs() <= 200_000, "{step:?}");
        assert_eq!(clock.steps(), 1);
    }

    #[test]
    fn receive_times_never_go_backwards_nor_past_now() {
        let mut clock = ReceiveClock::new(ms(0));
        clock.sample(wall(ms(10), 0), ms(10));
        assert_eq!(clock.map(wall(ms(8), 0), ms(10)), Some(ms(8)));
        // An earlier stamp than the frame before (read jitter): held at it.
        assert_eq!(clock.map(wall(ms(8), -50_000), ms(10)), Some(ms(8)));
        assert_eq!(clock.map(wall(ms(10), 50_000), ms(10)), Some(ms(10)));
    }
}
