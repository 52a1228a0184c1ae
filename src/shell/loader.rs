//! Reading the configuration again, off the control loop.
//!
//! A reload reads and checks the config, its DBC, vehicle and gain files:
//! milliseconds of parsing and a stability check, far more than a control
//! period. It runs on one thread started with the daemon, not on a thread
//! made per reload: creating a thread costs the caller a `clone`, a stack
//! mapping and (with every page locked, as the unit runs the daemon) the
//! faulting-in of that whole stack, all on the loop's thread between two
//! deadlines. The loader thread leaves the real-time class the daemon runs
//! in (`SCHED_FIFO` from the unit is inherited by every thread), so on a
//! single-core gateway the reading waits for the loop and never the loop
//! for the reading.

use crate::files::config::LoadedConfig;
use crate::files::error::FileError;
use std::path::PathBuf;
use std::sync::mpsc::{self, Receiver, Sender, TryRecvError};

/// What one reading gave: the checked configuration or why it was refused,
/// or `Err` with the message of a panic in the loader (a bug: the reload is
/// refused and the loader goes on).
pub type Loaded = Result<Result<LoadedConfig, FileError>, String>;

/// The loader thread's two ends. Dropping it ends the thread.
pub struct ConfigLoader {
    requests: Sender<PathBuf>,
    results: Receiver<Loaded>,
    busy: bool,
}

impl ConfigLoader {
    /// Starts the loader thread. It lowers itself to `SCHED_OTHER` at its
    /// start; a daemon not running real-time is unaffected.
    pub fn start() -> std::io::Result<Self> {
        let (requests, inbox) = mpsc::channel::<PathBuf>();
        let (outbox, results) = mpsc::channel::<Loaded>();
        std::thread::Builder::new()
            .name("config-loader".into())
            .spawn(move || {
                crate::shell::realtime::leave_real_time_on_this_thread();
                for path in inbox {
                    let loaded = std::panic::catch_unwind(|| LoadedConfig::load(&path))
                        .map_err(|panic| panic_message(panic.as_ref()));
                    if outbox.send(loaded).is_err() {
                        break;
                    }
                }
            })?;
        Ok(ConfigLoader {
            requests,
            results,
            busy: false,
        })
    }

    /// Whether a reading was asked for and its result not taken yet.
    pub fn is_busy(&self) -> bool {
        self.busy
    }

    /// Asks for `path` to be read. Never blocks.
    pub fn request(&mut self, path: PathBuf) {
        // A loader that has ended answers through `try_take` (disconnected).
        let _ = self.requests.send(path);
        self.busy = true;
    }

    /// The result of the reading asked for, once it is complete. Never
    /// blocks.
    pub fn try_take(&mut self) -> Option<Loaded> {
        if !self.busy {
            return None;
        }
        match self.results.try_recv() {
            Ok(loaded) => {
                self.busy = false;
                Some(loaded)
            }
            Err(TryRecvError::Empty) => None,
            Err(TryRecvError::Disconnected) => {
                self.busy = false;
                Some(Err("the config loader thread has ended".into()))
            }
        }
    }
}

fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "panic while reading the configuration".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reading_of_a_missing_file_comes_back_as_a_refusal_and_the_loader_goes_on() {
        let mut loader = ConfigLoader::start().unwrap();
        assert!(loader.try_take().is_none(), "nothing was asked");
        for _ in 0..2 {
            loader.request(PathBuf::from("/nonexistent/damper-ecu.toml"));
            assert!(loader.is_busy());
            let loaded = loop {
                if let Some(loaded) = loader.try_take() {
                    break loaded;
                }
                std::thread::sleep(std::time::Duration::from_millis(1));
            };
            assert!(
                matches!(loaded, Ok(Err(_))),
                "{:?}",
                loaded.map(|r| r.is_ok())
            );
            assert!(!loader.is_busy());
        }
    }

    #[test]
    fn the_loader_thread_leaves_the_policy_it_inherited() {
        // Started from a thread under SCHED_BATCH (which needs no privilege,
        // unlike SCHED_FIFO), the loader inherits it and must leave it.
        let mut loader = std::thread::spawn(|| {
            let param = libc::sched_param { sched_priority: 0 };
            #[allow(unsafe_code)]
            // SAFETY: pid 0 is the calling thread; `param` outlives the call.
            let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_BATCH, &param) };
            assert_eq!(rc, 0);
            ConfigLoader::start().unwrap()
        })
        .join()
        .unwrap();
        // One reading: the thread has run its start by the time it answers.
        loader.request(PathBuf::from("/nonexistent"));
        while loader.try_take().is_none() {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        let policies: Vec<i32> = std::fs::read_dir("/proc/self/task")
            .unwrap()
            .map(|task| task.unwrap().path())
            .filter(|task| {
                std::fs::read_to_string(task.join("comm"))
                    .is_ok_and(|c| c.trim() == "config-loader")
            })
            .map(|task| {
                let stat = std::fs::read_to_string(task.join("stat")).unwrap();
                // Field 41 of stat is the policy; field 3 follows comm's ")".
                let after = &stat[stat.rfind(')').unwrap() + 2..];
                after.split(' ').nth(38).unwrap().parse().unwrap()
            })
            .collect();
        assert!(!policies.is_empty(), "no config-loader thread");
        // Other tests' loaders may run too: all of them left the class.
        assert!(
            policies.iter().all(|&p| p == libc::SCHED_OTHER),
            "{policies:?}"
        );
    }
}
