//! systemd's side of `Type=notify`, played by `common::DaemonUnderTest`:
//! `READY=1` once the interface is open, `WATCHDOG=1` at half of
//! `WATCHDOG_USEC` (also while the interface is gone), `STOPPING=1` on
//! SIGTERM.

use crate::support::*;
use std::process::Command;
use std::time::{Duration, Instant};

/// The watchdog interval the tests give the daemon (systemd's WatchdogSec):
/// it pets at half of it.
const WATCHDOG_SEC: Duration = Duration::from_millis(400);

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn systemd_notify_protocol_ready_watchdog_and_stopping() {
    require_vcan();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), &[], 1);
    let daemon = DaemonUnderTest::with_config(&cfg)
        .watchdog(WATCHDOG_SEC)
        .start();
    // READY=1 is the first message.
    assert!(
        daemon.before_ready().is_empty(),
        "before READY=1: {:?}",
        daemon.before_ready()
    );
    // WATCHDOG=1 at half the interval (200 ms) from the control loop.
    let mut pets = Vec::new();
    while pets.len() < 6 {
        let (t, msg) = daemon.next_notify();
        assert!(msg.contains("WATCHDOG=1"), "{msg}");
        pets.push(t);
    }
    let worst = pets.windows(2).map(|w| w[1] - w[0]).max().unwrap();
    assert!(
        worst < WATCHDOG_SEC,
        "watchdog fed every {worst:?} (WatchdogSec/2 = {:?})",
        WATCHDOG_SEC / 2
    );
    daemon.signal(libc::SIGTERM);
    let stopping = loop {
        let (_, msg) = daemon.next_notify();
        if !msg.contains("WATCHDOG=1") {
            break msg;
        }
    };
    assert!(stopping.contains("STOPPING=1"), "{stopping}");
    daemon.wait(Duration::from_secs(30)).assert_success();
}

#[test]
#[ignore = "needs vcan0: run through scripts/vcan-run (scripts/test does)"]
fn a_deleted_interface_keeps_the_watchdog_fed_and_is_reopened_when_it_comes_back() {
    require_vcan();
    // An interface of its own, so deleting it leaves vcan0 to the others.
    let _ = Command::new("ip").args(["link", "del", "vcan7"]).status();
    ip_link(&["add", "dev", "vcan7", "type", "vcan"]);
    ip_link(&["set", "vcan7", "up"]);
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(
        dir.path(),
        &[
            ("period_ms = 1.0", "period_ms = 10.0"),
            ("interface = \"vcan0\"", "interface = \"vcan7\""),
        ],
        1,
    );
    let mut daemon = DaemonUnderTest::with_config(&cfg)
        .watchdog(WATCHDOG_SEC)
        .start();
    daemon.next_notify();
    // The interface goes away: the socket is dropped and every open fails
    // until it is back, with the back-off growing to 1 s. Measured from the
    // first failed open for 2.5 s (back-offs of 320 ms to 1 s): while
    // `ip link del` itself runs, closing the socket can wait in the kernel
    // (1.1 and 2.6 s seen in the TCG guest), a stall of the deletion, not
    // of the loop, and left out here.
    ip_link(&["del", "vcan7"]);
    let deleted = Instant::now();
    while !daemon.log().contains("cannot open CAN interface") {
        assert!(
            deleted.elapsed() < Duration::from_secs(20),
            "no failed open: {}",
            daemon.log()
        );
        daemon.next_notify();
    }
    let first_failure = Instant::now();
    let mut pets = Vec::new();
    while first_failure.elapsed() < Duration::from_millis(2500) {
        let (t, msg) = daemon.next_notify();
        assert!(msg.contains("WATCHDOG=1"), "{msg}");
        pets.push(t);
    }
    ip_link(&["add", "dev", "vcan7", "type", "vcan"]);
    ip_link(&["set", "vcan7", "up"]);
    let back = Instant::now();
    daemon.wait_for_log("CAN interface reopened", Duration::from_secs(10));
    let reopen_s = back.elapsed().as_secs_f64();
    let stopped = daemon.stop();
    let _ = Command::new("ip").args(["link", "del", "vcan7"]).status();
    stopped.assert_success();
    assert!(
        stopped.log.contains("cannot open CAN interface"),
        "the interface really was gone: {}",
        stopped.log
    );
    assert!(stopped.counters().get("reopened") >= 1, "{}", stopped.log);
    // systemd's watchdog (WatchdogSec, here 400 ms) would have killed a
    // daemon that stopped petting it while it waited for its interface:
    // the pets go on at WatchdogSec/2, no gap reaching WatchdogSec.
    let worst = pets
        .windows(2)
        .map(|w| w[1] - w[0])
        .max()
        .unwrap_or(Duration::MAX);
    eprintln!(
        "interface deleted: {} watchdog pets in 2.5 s of failed opens, worst gap {worst:?}; reopened {reopen_s:.2} s after it came back",
        pets.len()
    );
    let expected =
        (Duration::from_millis(2500).as_secs_f64() / (WATCHDOG_SEC / 2).as_secs_f64()) as usize;
    assert!(
        worst < WATCHDOG_SEC && pets.len() + 1 >= expected,
        "{} pets in 2.5 s ({expected} at WatchdogSec/2), worst gap {worst:?} (WatchdogSec {WATCHDOG_SEC:?}) while the interface was gone; gaps {:?}: {}",
        pets.len(),
        pets.windows(2).map(|w| w[1] - w[0]).collect::<Vec<_>>(),
        stopped.log
    );
    // Back-off at most 1 s: not deaf for long once the interface is back.
    assert!(
        reopen_s < 2.5,
        "reopened {reopen_s} s after the interface came back"
    );
}
