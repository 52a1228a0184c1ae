//! Keeps the freshness state of authenticated frames on disk while a
//! process runs ([`crate::files::freshness`]): the trip counter raised and
//! stored before the first frame, the latest accepted values stored every
//! `store_interval` while running (not clean) and once at a clean stop.
//!
//! A store is a write, an `fsync`, a rename and a directory `fsync`:
//! milliseconds on a gateway's flash, more on a loaded one. The running
//! stores go to a writer thread of their own (below real-time priority), so
//! the control loop hands over a snapshot and goes on; the last store, at a
//! clean stop, is made on the caller's thread once the writer is done.

use crate::core::secured_bus::SecuredBus;
use crate::files::error::FileError;
use crate::files::freshness::FreshnessState;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::Duration;
use tracing::warn;

/// Keeps the process out of core dumps (`PR_SET_DUMPABLE` 0): the keys of
/// the authenticated messages are in its memory while it runs, and a dump
/// would write them to disk (they are wiped from memory when dropped, not
/// before). Also keeps other processes of the same user from reading its
/// memory through `/proc` or `ptrace`. Returns whether it took effect.
pub fn keep_keys_out_of_core_dumps() -> bool {
    match nix::sys::prctl::set_dumpable(false) {
        Ok(()) => true,
        Err(e) => {
            warn!(error = %e, "cannot keep the process out of core dumps (PR_SET_DUMPABLE)");
            false
        }
    }
}

/// The writer thread: snapshots in, stored one after the other.
struct Writer {
    snapshots: SyncSender<FreshnessState>,
    thread: JoinHandle<()>,
}

/// The freshness state of one process and its writer thread.
///
/// A store that fails is logged and counted (`failed_stores`); the next
/// one tries again. While stores fail, a restart after a crash resumes
/// from the last value stored, so frames accepted since may be accepted
/// again: the log says so, and the figure is in the run's counters.
pub struct FreshnessKeeper {
    path: PathBuf,
    trip: u32,
    interval: Duration,
    next_store_at: Duration,
    writer: Option<Writer>,
    /// Stores that failed, counted by the writer.
    failed: std::sync::Arc<std::sync::atomic::AtomicU64>,
    /// The state read at start (what receivers of a data id resume from).
    started: FreshnessState,
    /// Snapshots not handed over because the writer was still storing the
    /// previous one (the next one carries newer values anyway).
    pub skipped: u64,
}

impl FreshnessKeeper {
    /// Starts a run at `now`: the stored state read, the trip counter
    /// raised and stored (flushed) before anything is sent. Returns the
    /// keeper and the state read (what the receivers resume from).
    pub fn start(
        path: &Path,
        interval: Duration,
        now: Duration,
    ) -> Result<(Self, FreshnessState), FileError> {
        let state = FreshnessState::start(path)?;
        let (tx, rx) = sync_channel::<FreshnessState>(1);
        let target = path.to_path_buf();
        let failed = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let failures = failed.clone();
        let writer = std::thread::Builder::new()
            .name("freshness-store".into())
            .spawn(move || {
                crate::shell::realtime::leave_real_time_on_this_thread();
                while let Ok(snapshot) = rx.recv() {
                    if let Err(e) = snapshot.store(&target) {
                        failures.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        warn!(error = %e, "cannot store the freshness state: until a store succeeds, a restart after a crash resumes from the last value stored");
                    }
                }
            })
            .ok()
            .map(|thread| Writer {
                snapshots: tx,
                thread,
            });
        if writer.is_none() {
            warn!("cannot start the freshness store thread; the state is stored at start and at a clean stop only");
        }
        Ok((
            FreshnessKeeper {
                path: path.to_path_buf(),
                trip: state.trip,
                interval,
                next_store_at: now + interval,
                writer,
                failed,
                started: state.clone(),
                skipped: 0,
            },
            state,
        ))
    }

    /// The trip counter of this run.
    pub fn trip(&self) -> u32 {
        self.trip
    }

    /// The state read at start, with this run's trip: what a layer built
    /// later in the run (a reload) starts its receivers from.
    pub fn started(&self) -> FreshnessState {
        FreshnessState {
            trip: self.trip,
            ..self.started.clone()
        }
    }

    /// When the next running store is due.
    pub fn next_store_at(&self) -> Duration {
        self.next_store_at
    }

    fn snapshot(&self, secured: &SecuredBus, clean: bool) -> FreshnessState {
        FreshnessState {
            trip: self.trip,
            clean,
            latest: secured.latest_accepted().collect(),
        }
    }

    /// Before the first frame: the values the receivers start from (after
    /// a crash, the margin further on) stored, flushed, on this thread. A
    /// second crash before the first running store then resumes a margin
    /// beyond them, never from the older value again.
    pub fn store_start(&mut self, secured: &SecuredBus) -> Result<(), FileError> {
        self.snapshot(secured, false).store(&self.path)
    }

    /// Stores that failed so far.
    pub fn failed_stores(&self) -> u64 {
        self.failed.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Hands the writer a snapshot if a store is due at `now`.
    pub fn store_if_due(&mut self, secured: &SecuredBus, now: Duration) {
        if now < self.next_store_at {
            return;
        }
        self.next_store_at = now + self.interval;
        let snapshot = self.snapshot(secured, false);
        if let Some(writer) = &self.writer {
            match writer.snapshots.try_send(snapshot) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) => self.skipped += 1,
                Err(TrySendError::Disconnected(_)) => {
                    warn!("the freshness store thread ended; the state is stored at a clean stop only");
                    self.writer = None;
                }
            }
        }
    }

    /// A clean stop: waits for the writer, then stores the latest values
    /// as clean on this thread.
    pub fn stop(mut self, secured: &SecuredBus) -> Result<(), FileError> {
        if let Some(writer) = self.writer.take() {
            drop(writer.snapshots);
            let _ = writer.thread.join();
        }
        self.snapshot(secured, true).store(&self.path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::contract::Frame;
    use crate::core::secoc::{freshness, Acceptance, Authenticator, SecuredMessage, Verifier};

    #[test]
    fn a_run_raises_the_trip_stores_while_running_and_cleanly_at_stop() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("freshness");
        let (keeper, state) =
            FreshnessKeeper::start(&path, Duration::from_millis(10), Duration::ZERO).unwrap();
        assert_eq!(keeper.trip(), 1);
        assert!(state.latest.is_empty());
        let profile = SecuredMessage::new(0x21, 4, 8, 24).unwrap();
        let key = [3u8; 16];
        let mut sender = SecuredBus::plain().send(0x110, Authenticator::new(profile, &key, 5));
        let mut receiver = SecuredBus::plain().receive(
            0x110,
            Verifier::new(
                profile,
                &key,
                Acceptance::for_profile(&profile),
                freshness(5, 0),
            ),
        );
        let frame = Frame::new(0x110, &[1, 2, 3, 4]).unwrap();
        for _ in 0..3 {
            let sealed = sender.seal(&frame).unwrap();
            receiver.open(0x110, &sealed).unwrap();
        }
        let mut keeper = keeper;
        keeper.store_if_due(&receiver, Duration::from_millis(5));
        keeper.store_if_due(&receiver, Duration::from_millis(10));
        assert_eq!(keeper.failed_stores(), 0);
        keeper.stop(&receiver).unwrap();
        let stored = FreshnessState::load(&path).unwrap();
        assert_eq!(stored.trip, 1);
        assert!(stored.clean);
        assert_eq!(stored.latest.get(&0x21), Some(&freshness(5, 3)));
        // The next run is trip 2 and resumes from the stored value.
        let (next, state) =
            FreshnessKeeper::start(&path, Duration::from_secs(1), Duration::ZERO).unwrap();
        assert_eq!(next.trip(), 2);
        assert_eq!(state.resume(0x21, 100), freshness(5, 3));
    }

    #[test]
    fn the_process_can_be_kept_out_of_core_dumps() {
        // In a child process: the attribute is the whole process's.
        if std::env::var_os("DAMPER_ECU_DUMPABLE_CHILD").is_some() {
            assert!(keep_keys_out_of_core_dumps());
            assert!(!nix::sys::prctl::get_dumpable().unwrap());
            return;
        }
        let status = std::process::Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "shell::freshness::tests::the_process_can_be_kept_out_of_core_dumps",
            ])
            .env("DAMPER_ECU_DUMPABLE_CHILD", "1")
            .status()
            .unwrap();
        assert!(status.success());
    }
}
