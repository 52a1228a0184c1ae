//! Deadlines on `CLOCK_MONOTONIC` with microsecond resolution.
//!
//! tokio's own timer rounds every deadline up to its 1 ms tick, so a loop
//! with a 1 ms period paced by it wakes every 1–2 ms. [`DeadlineTimer`]
//! sleeps until an absolute deadline instead: one `timerfd` per timer
//! (created once, re-armed with `TFD_TIMER_ABSTIME` for each wait), read
//! through tokio's `AsyncFd`, so the wake-up comes from the kernel's
//! high-resolution timer and the task still waits on the runtime's reactor.
//!
//! A periodic loop keeps its own schedule on [`Monotonic`]:
//! `next = last + period` (never `now + period`, which drifts by every
//! wake-up's lateness); a deadline already past when the loop gets there is
//! the caller's to count as an overrun.

use nix::sys::time::TimeSpec;
use nix::sys::timerfd::{ClockId, Expiration, TimerFd, TimerFlags, TimerSetTimeFlags};
use std::io;
use std::os::fd::{AsFd, AsRawFd, RawFd};
use std::time::Duration;
use tokio::io::unix::AsyncFd;

/// The monotonic clock (`CLOCK_MONOTONIC`): time since boot, never stepped
/// by NTP or `date -s` (only slewed), and the clock of [`DeadlineTimer`].
#[derive(Debug, Clone, Copy)]
pub struct Monotonic;

impl Monotonic {
    /// Now on `CLOCK_MONOTONIC`, as the time since boot. Read through the
    /// vDSO (no system call) where the clocksource allows it (TSC).
    pub fn now() -> Duration {
        // CLOCK_MONOTONIC cannot fail on Linux (a valid clock id and a
        // valid pointer); a zero would only make the next wait return early.
        nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC)
            .map(Duration::from)
            .unwrap_or(Duration::ZERO)
    }
}

/// Sleeps until absolute [`Monotonic`] deadlines, at the kernel's timer
/// resolution (microseconds) rather than tokio's 1 ms tick.
///
/// Needs a tokio runtime with I/O enabled (`enable_io` or `enable_all`).
#[derive(Debug)]
pub struct DeadlineTimer {
    fd: AsyncFd<Timer>,
    /// The deadline the timerfd is armed for and has not yet been read as
    /// expired: a wait for the same deadline (a `select!` loop that comes
    /// back to it after another branch won) does not re-arm it.
    armed: Option<Duration>,
}

/// The timerfd as tokio's `AsyncFd` takes it (nix's `TimerFd` offers `AsFd`
/// only).
#[derive(Debug)]
struct Timer(TimerFd);

impl AsRawFd for Timer {
    fn as_raw_fd(&self) -> RawFd {
        self.0.as_fd().as_raw_fd()
    }
}

impl DeadlineTimer {
    /// One timerfd on `CLOCK_MONOTONIC` (non-blocking, close-on-exec),
    /// registered with the current tokio runtime. Create it once and reuse
    /// it for every wait: a wait costs one `timerfd_settime` and one `read`
    /// (and no `timerfd_settime` when it is for the deadline already armed).
    ///
    /// Must be called inside a tokio runtime with I/O enabled.
    pub fn new() -> io::Result<Self> {
        let timer = TimerFd::new(
            ClockId::CLOCK_MONOTONIC,
            TimerFlags::TFD_NONBLOCK | TimerFlags::TFD_CLOEXEC,
        )
        .map_err(io::Error::from)?;
        Ok(DeadlineTimer {
            fd: register(Timer(timer))?,
            armed: None,
        })
    }

    /// Sleeps until `deadline` on the [`Monotonic`] clock; returns at once
    /// when it is already past.
    ///
    /// Never returns before the deadline. Cancel-safe: dropped unfinished
    /// (a `tokio::select!` branch that lost), it leaves nothing behind that
    /// matters — the next call re-arms the timer for its own deadline and a
    /// stale expiry left unread does not end that wait early.
    ///
    /// A failure of the timerfd (not expected on Linux) falls back to
    /// tokio's timer for this wait, so the caller still sleeps, at worst
    /// with tokio's 1 ms rounding.
    pub async fn sleep_until(&mut self, deadline: Duration) {
        if let Err(e) = self.wait(deadline).await {
            tracing::debug!("deadline timer: {e}; waiting on tokio's timer instead");
            let now = Monotonic::now();
            if deadline > now {
                tokio::time::sleep(deadline - now).await;
            }
        }
    }

    async fn wait(&mut self, deadline: Duration) -> io::Result<()> {
        if Monotonic::now() >= deadline {
            return Ok(());
        }
        if self.armed != Some(deadline) {
            // `deadline` is after now, so it is not zero (zero disarms).
            self.armed = None;
            self.fd
                .get_ref()
                .0
                .set(
                    Expiration::OneShot(TimeSpec::from_duration(deadline)),
                    TimerSetTimeFlags::TFD_TIMER_ABSTIME,
                )
                .map_err(io::Error::from)?;
            self.armed = Some(deadline);
        }
        loop {
            let mut guard = self.fd.readable().await?;
            let read = guard.try_io(|fd| {
                let mut expirations = [0u8; 8];
                nix::unistd::read(fd.get_ref().as_raw_fd(), &mut expirations)
                    .map(drop)
                    .map_err(io::Error::from)
            });
            match read {
                // An expiry: ours, or one left by a cancelled earlier wait
                // (then ours is still armed in the kernel: wait again).
                Ok(Ok(())) if Monotonic::now() >= deadline => {
                    self.armed = None;
                    return Ok(());
                }
                Ok(Ok(())) => continue,
                Ok(Err(e)) if e.kind() == io::ErrorKind::Interrupted => continue,
                Ok(Err(e)) => return Err(e),
                // Readiness was stale: tokio cleared it, wait for the next.
                Err(_would_block) => continue,
            }
        }
    }
}

/// Registers the timerfd with tokio's reactor.
///
/// One of the crate's `unsafe` blocks, allowed here by name: tokio's
/// registration is `unsafe` because it cannot check what `as_raw_fd` returns.
#[allow(unsafe_code)]
fn register(timer: Timer) -> io::Result<AsyncFd<Timer>> {
    // SAFETY: `Timer` owns its descriptor (an `OwnedFd` inside nix's
    // `TimerFd`), so it stays open, and `as_raw_fd` returns that same
    // descriptor, for as long as the `AsyncFd` holds the `Timer`.
    unsafe { AsyncFd::register(timer) }.map_err(io::Error::from)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn runtime() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
    }

    #[test]
    fn the_monotonic_clock_does_not_go_back() {
        let a = Monotonic::now();
        let b = Monotonic::now();
        assert!(a > Duration::ZERO);
        assert!(b >= a);
    }

    #[test]
    fn it_wakes_not_before_the_deadline() {
        runtime().block_on(async {
            let mut timer = DeadlineTimer::new().unwrap();
            // Deadlines off tokio's millisecond grid, several in a row on
            // the one timerfd.
            for step_us in [300u64, 1_250, 2_730, 50] {
                let deadline = Monotonic::now() + Duration::from_micros(step_us);
                timer.sleep_until(deadline).await;
                let woke = Monotonic::now();
                assert!(
                    woke >= deadline,
                    "woke {:?} before the deadline",
                    deadline - woke
                );
            }
        });
    }

    #[test]
    fn a_past_deadline_returns_at_once() {
        runtime().block_on(async {
            let mut timer = DeadlineTimer::new().unwrap();
            let past = Monotonic::now() - Duration::from_millis(5);
            // Ready on the first poll: no wait at all.
            let waited = ready_on_first_poll(timer.sleep_until(past)).await;
            assert!(waited, "a past deadline did not return on the first poll");
            let waited = ready_on_first_poll(timer.sleep_until(Duration::ZERO)).await;
            assert!(waited, "deadline zero did not return on the first poll");
        });
    }

    #[test]
    fn a_cancelled_wait_does_not_end_the_next_one_early() {
        runtime().block_on(async {
            let mut timer = DeadlineTimer::new().unwrap();
            // A wait armed, then dropped unfinished (a select! branch that
            // lost), whose expiry comes and is left unread...
            let first = Monotonic::now() + Duration::from_millis(20);
            assert!(!ready_on_first_poll(timer.sleep_until(first)).await);
            std::thread::sleep(Duration::from_millis(25));
            // ...does not end the next wait before its own deadline.
            let deadline = Monotonic::now() + Duration::from_millis(3);
            timer.sleep_until(deadline).await;
            assert!(Monotonic::now() >= deadline);
        });
    }

    #[test]
    fn a_wait_taken_up_again_after_other_branches_won_ends_at_its_deadline() {
        runtime().block_on(async {
            let mut timer = DeadlineTimer::new().unwrap();
            let deadline = Monotonic::now() + Duration::from_millis(5);
            let mut other_won = 0;
            loop {
                tokio::select! {
                    _ = timer.sleep_until(deadline) => break,
                    _ = tokio::task::yield_now() => other_won += 1,
                }
            }
            assert!(Monotonic::now() >= deadline);
            assert!(other_won > 0, "the other branch never won: nothing tested");
        });
    }

    /// Polls a future once (tokio's timeout polls the future before its
    /// zero delay): true when it was ready on that first poll.
    async fn ready_on_first_poll(fut: impl std::future::Future<Output = ()>) -> bool {
        tokio::time::timeout(Duration::ZERO, fut).await.is_ok()
    }
}
