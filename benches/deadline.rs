//! How late a periodic loop wakes: `DeadlineTimer` (a timerfd on absolute
//! CLOCK_MONOTONIC deadlines) against tokio's `interval`, both at a 1 ms
//! period on a current-thread runtime, as the daemon and the emulator run.
//! Prints, per timer, the wake-up lateness (p50, p99, max), the mean period
//! and the number of periods in one second.
//!
//!   cargo bench --bench deadline [-- PERIODS]     (default 2000)
//!
//! Figures, not assertions: they depend on the machine and its load.

use damper_ecu::shell::deadline::{DeadlineTimer, Monotonic};
use std::time::Duration;

const PERIOD: Duration = Duration::from_millis(1);

fn quantile(sorted: &[Duration], q: f64) -> Duration {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn report(name: &str, mut late: Vec<Duration>, wakes: &[Duration]) {
    let periods_in_first_second = wakes
        .iter()
        .filter(|&&w| w < wakes[0] + Duration::from_secs(1))
        .count();
    let mean_period = (wakes[wakes.len() - 1] - wakes[0]) / (wakes.len() as u32 - 1);
    late.sort();
    println!(
        "{name:<32} late p50 {:>6} µs  p99 {:>6} µs  max {:>6} µs  mean period {:>7.1} µs  {periods_in_first_second} wake-ups in the first second",
        quantile(&late, 0.5).as_micros(),
        quantile(&late, 0.99).as_micros(),
        late[late.len() - 1].as_micros(),
        mean_period.as_secs_f64() * 1e6,
    );
}

fn main() {
    let periods: u32 = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(2000);
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let clock = std::fs::read_to_string(
            "/sys/devices/system/clocksource/clocksource0/current_clocksource",
        )
        .unwrap_or_default();
        println!(
            "{periods} periods of {PERIOD:?}, clocksource {}",
            clock.trim()
        );

        let mut timer = DeadlineTimer::new().unwrap();
        let start = Monotonic::now() + PERIOD;
        let (mut late, mut wakes) = (Vec::new(), Vec::new());
        for k in 0..periods {
            let deadline = start + PERIOD * k;
            timer.sleep_until(deadline).await;
            let now = Monotonic::now();
            late.push(now.saturating_sub(deadline));
            wakes.push(now);
        }
        report("DeadlineTimer (timerfd)", late, &wakes);

        let mut ticker = tokio::time::interval(PERIOD);
        ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        ticker.tick().await;
        let (mut late, mut wakes) = (Vec::new(), Vec::new());
        for _ in 0..periods {
            let due = ticker.tick().await;
            let now = tokio::time::Instant::now();
            late.push(now.saturating_duration_since(due));
            wakes.push(Monotonic::now());
        }
        report("tokio::time::interval (Skip)", late, &wakes);
    });
}
