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

/// Where the readings run. Dropping the loader ends its thread.
pub struct ConfigLoader {
    reader: Reader,
    busy: bool,
}

enum Reader {
    /// The loader thread's two ends.
    Thread {
        requests: Sender<PathBuf>,
        results: Receiver<Loaded>,
    },
    /// One task on tokio's blocking pool per reading: for a loop on tokio's
    /// clock, which the tests pause. A paused clock waits for a blocking
    /// task (tokio holds its auto-advance while one runs), so a reading
    /// takes no virtual time, as it takes almost none of a period on a real
    /// machine; on an outside thread it would take an unknown span of
    /// virtual time.
    TokioBlocking {
        running: Option<tokio::task::JoinHandle<Result<LoadedConfig, FileError>>>,
    },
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
                    let loaded = std::panic::catch_unwind(|| LoadedConfig::load_for_service(&path))
                        .map_err(|panic| panic_message(panic.as_ref()));
                    if outbox.send(loaded).is_err() {
                        break;
                    }
                }
            })?;
        Ok(ConfigLoader {
            reader: Reader::Thread { requests, results },
            busy: false,
        })
    }

    /// A loader that reads on tokio's blocking pool, one task per reading
    /// (see [`Reader::TokioBlocking`]): for loops on tokio's clock.
    pub fn on_tokio_blocking_pool() -> Self {
        ConfigLoader {
            reader: Reader::TokioBlocking { running: None },
            busy: false,
        }
    }

    /// Whether a reading was asked for and its result not taken yet.
    pub fn is_busy(&self) -> bool {
        self.busy
    }

    /// Asks for `path` to be read. Never blocks.
    pub fn request(&mut self, path: PathBuf) {
        match &mut self.reader {
            // A loader that has ended answers through `try_take`
            // (disconnected).
            Reader::Thread { requests, .. } => {
                let _ = requests.send(path);
            }
            Reader::TokioBlocking { running } => {
                *running = Some(tokio::task::spawn_blocking(move || {
                    LoadedConfig::load_for_service(&path)
                }));
            }
        }
        self.busy = true;
    }

    /// The result of the reading asked for, once it is complete. Never
    /// waits for a reading still running.
    pub async fn try_take(&mut self) -> Option<Loaded> {
        if !self.busy {
            return None;
        }
        let loaded = match &mut self.reader {
            Reader::Thread { results, .. } => match results.try_recv() {
                Ok(loaded) => loaded,
                Err(TryRecvError::Empty) => return None,
                Err(TryRecvError::Disconnected) => Err("the config loader thread has ended".into()),
            },
            Reader::TokioBlocking { running } => {
                if !running.as_ref().is_some_and(|h| h.is_finished()) {
                    return None;
                }
                match running.take()?.await {
                    Ok(loaded) => Ok(loaded),
                    Err(e) => Err(e.to_string()),
                }
            }
        };
        self.busy = false;
        Some(loaded)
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

    fn take_blocking(loader: &mut ConfigLoader) -> Loaded {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        runtime.block_on(async {
            loop {
                if let Some(loaded) = loader.try_take().await {
                    break loaded;
                }
                tokio::time::sleep(std::time::Duration::from_millis(1)).await;
            }
        })
    }

    #[test]
    fn a_reading_of_a_missing_file_comes_back_as_a_refusal_and_the_loader_goes_on() {
        let mut loader = ConfigLoader::start().unwrap();
        assert!(!loader.is_busy(), "nothing was asked");
        for _ in 0..2 {
            loader.request(PathBuf::from("/nonexistent/damper-ecu.toml"));
            assert!(loader.is_busy());
            let loaded = take_blocking(&mut loader);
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
        let _refused = take_blocking(&mut loader);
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
