//! Real-time scheduling and locked memory for the daemon.
//!
//! As a service, systemd starts the daemon under `SCHED_FIFO`
//! (`CPUSchedulingPolicy=fifo`, `CPUSchedulingPriority=`) with no limit on
//! locked memory (`LimitMEMLOCK=infinity`); the daemon itself locks its
//! pages once start-up has allocated (`mlockall(MCL_CURRENT | MCL_FUTURE)`),
//! so the control loop never waits for a page to come back from swap or
//! from a file. Run by hand without those grants it runs anyway, and says
//! once what it did not get ([`RealtimeReport::log`]).
//!
//! Memory is locked only where the lock cannot fail later: with the memlock
//! limit unlimited, or with `CAP_IPC_LOCK` (root). Under a finite limit
//! (a user's default `ulimit -l`, 8 MiB) `MCL_FUTURE` would turn that limit
//! into a cap on the whole process: the first allocation past it would fail
//! and abort the daemon. The daemon is smaller than 8 MiB at start, so the
//! lock would succeed and the failure come later: it is not taken.

use nix::sys::mman::{mlockall, MlockAllFlags};
use nix::sys::resource::{getrlimit, Resource, RLIM_INFINITY};
use std::fmt;

/// The policy a thread is scheduled with (`sched_getscheduler`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SchedPolicy {
    /// `SCHED_OTHER`: the default time-sharing scheduler.
    Other,
    /// `SCHED_FIFO`: real time, first in first out.
    Fifo,
    /// `SCHED_RR`: real time, round robin.
    RoundRobin,
    /// `SCHED_BATCH`.
    Batch,
    /// `SCHED_IDLE`.
    Idle,
    /// `SCHED_DEADLINE`.
    Deadline,
    /// A policy number this list does not know, or `sched_getscheduler`
    /// failed (-1).
    Unknown(i32),
}

impl SchedPolicy {
    /// From `sched_getscheduler`'s value, less its `SCHED_RESET_ON_FORK`
    /// flag (set by the unit's `CPUSchedulingResetOnFork=yes`).
    fn from_raw(policy: i32) -> Self {
        if policy < 0 {
            return SchedPolicy::Unknown(policy);
        }
        match policy & !libc::SCHED_RESET_ON_FORK {
            libc::SCHED_OTHER => SchedPolicy::Other,
            libc::SCHED_FIFO => SchedPolicy::Fifo,
            libc::SCHED_RR => SchedPolicy::RoundRobin,
            libc::SCHED_BATCH => SchedPolicy::Batch,
            libc::SCHED_IDLE => SchedPolicy::Idle,
            libc::SCHED_DEADLINE => SchedPolicy::Deadline,
            other => SchedPolicy::Unknown(other),
        }
    }

    /// A real-time policy: FIFO or round robin.
    pub fn is_real_time(self) -> bool {
        matches!(self, SchedPolicy::Fifo | SchedPolicy::RoundRobin)
    }
}

impl fmt::Display for SchedPolicy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SchedPolicy::Other => f.write_str("SCHED_OTHER"),
            SchedPolicy::Fifo => f.write_str("SCHED_FIFO"),
            SchedPolicy::RoundRobin => f.write_str("SCHED_RR"),
            SchedPolicy::Batch => f.write_str("SCHED_BATCH"),
            SchedPolicy::Idle => f.write_str("SCHED_IDLE"),
            SchedPolicy::Deadline => f.write_str("SCHED_DEADLINE"),
            SchedPolicy::Unknown(p) => write!(f, "policy {p}"),
        }
    }
}

/// Whether the memory got locked, and if not, why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MemoryLock {
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` succeeded: every page of the
    /// process, now and later, stays in RAM.
    Locked,
    /// Not attempted: the memlock limit (bytes) is finite and the process
    /// lacks `CAP_IPC_LOCK` (see the module's documentation).
    LimitFinite(u64),
    /// `mlockall` failed with this error.
    Failed(String),
}

/// What real-time treatment the daemon got: its scheduling and its memory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RealtimeReport {
    /// The calling thread's policy.
    pub policy: SchedPolicy,
    /// Its static priority: 1–99 under `SCHED_FIFO`/`SCHED_RR`, 0 otherwise.
    pub priority: i32,
    /// The memory lock.
    pub memory: MemoryLock,
}

impl RealtimeReport {
    /// What the daemon did not get, one phrase each, with how to get it;
    /// empty when it runs real-time with its memory locked.
    pub fn shortfalls(&self) -> Vec<String> {
        let mut out = Vec::new();
        if !self.policy.is_real_time() {
            out.push(format!(
                "scheduled {}, not SCHED_FIFO (the unit sets CPUSchedulingPolicy=fifo; by hand: chrt -f 40)",
                self.policy
            ));
        }
        match &self.memory {
            MemoryLock::Locked => {}
            MemoryLock::LimitFinite(bytes) => out.push(format!(
                "memory not locked: the memlock limit is {} KiB, and with every future page locked an allocation past a finite limit would fail (the unit sets LimitMEMLOCK=infinity; by hand: ulimit -l unlimited)",
                bytes / 1024
            )),
            MemoryLock::Failed(e) => out.push(format!(
                "memory not locked: mlockall: {e} (the unit sets LimitMEMLOCK=infinity; by hand: ulimit -l unlimited)"
            )),
        }
        out
    }

    /// Logs the report once: a warning naming what is missing (the daemon
    /// runs on regardless), or one line at info level when all was granted.
    pub fn log(&self) {
        let missing = self.shortfalls();
        if missing.is_empty() {
            let locked_kb = status_field_kb("VmLck").unwrap_or(0);
            tracing::info!(
                "real time: {} priority {}, memory locked (VmLck {locked_kb} kB)",
                self.policy,
                self.priority
            );
        } else {
            tracing::warn!("real time: running without it: {}", missing.join("; "));
        }
    }
}

/// Locks the process's memory where that is safe (see the module's
/// documentation) and reads the scheduling the calling thread runs with.
/// Call it once, after start-up has allocated and before the control loop;
/// it never fails: what was not granted is in the report.
pub fn lock_memory() -> RealtimeReport {
    let limit = getrlimit(Resource::RLIMIT_MEMLOCK)
        .map(|(soft, _hard)| soft)
        .unwrap_or(0);
    let unlimited = limit == RLIM_INFINITY;
    let memory = if unlimited || has_cap_ipc_lock() {
        match mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
            Ok(()) => MemoryLock::Locked,
            Err(e) => MemoryLock::Failed(e.desc().to_string()),
        }
    } else {
        MemoryLock::LimitFinite(limit)
    };
    let (policy, priority) = scheduling();
    RealtimeReport {
        policy,
        priority,
        memory,
    }
}

/// The calling thread's scheduling policy and static priority.
pub fn scheduling() -> (SchedPolicy, i32) {
    let (policy, priority) = raw_scheduling();
    (SchedPolicy::from_raw(policy), priority)
}

/// The calling thread to `SCHED_OTHER` (nice 0), whatever class it
/// inherited: for a helper thread whose work must wait for the control
/// loop, never the loop for it. Lowering one's own policy needs no
/// privilege; a failure leaves the thread as it was.
///
/// One of the crate's `unsafe` blocks, allowed here by name: a libc call
/// that nix does not wrap.
#[allow(unsafe_code)]
pub fn leave_real_time_on_this_thread() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pid 0 is the calling thread; `param` is a valid `sched_param`
    // for the duration of the call, which keeps no pointer.
    unsafe {
        libc::sched_setscheduler(0, libc::SCHED_OTHER, &param);
    }
}

/// `sched_getscheduler` and `sched_getparam` of the calling thread (pid 0).
///
/// One of the crate's `unsafe` blocks, allowed here by name: two libc calls
/// that nix does not wrap.
#[allow(unsafe_code)]
fn raw_scheduling() -> (i32, i32) {
    let mut param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pid 0 is the caller; `param` is a valid, writable
    // `sched_param` for the duration of the call. Neither call keeps a
    // pointer.
    let (policy, rc) = unsafe {
        (
            libc::sched_getscheduler(0),
            libc::sched_getparam(0, &mut param),
        )
    };
    let priority = if rc == 0 { param.sched_priority } else { 0 };
    (policy, priority)
}

/// `CAP_IPC_LOCK` in the effective set (`CapEff` in /proc/self/status): the
/// kernel then lets the process lock memory past its limit.
fn has_cap_ipc_lock() -> bool {
    const CAP_IPC_LOCK: u32 = 14;
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| cap_eff(&s))
        .is_some_and(|caps| caps & (1 << CAP_IPC_LOCK) != 0)
}

fn cap_eff(status: &str) -> Option<u64> {
    let hex = status.lines().find_map(|l| l.strip_prefix("CapEff:"))?;
    u64::from_str_radix(hex.trim(), 16).ok()
}

/// A `kB` field of /proc/self/status (`VmLck`, `VmRSS`).
fn status_field_kb(name: &str) -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let rest = status
        .lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(':'))?;
    rest.trim().trim_end_matches("kB").trim().parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_policy_read_is_the_one_the_kernel_reports() {
        // /proc/self/stat field 41 is the policy, 40 the real-time priority
        // (after the command name in parentheses: fields 3.. follow ')').
        let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
        let fields: Vec<&str> = stat[stat.rfind(')').unwrap() + 2..].split(' ').collect();
        let rt_priority: i32 = fields[40 - 3].parse().unwrap();
        let policy: i32 = fields[41 - 3].parse().unwrap();
        let (read, priority) = scheduling();
        assert_eq!(read, SchedPolicy::from_raw(policy));
        assert_eq!(priority, rt_priority);
        assert!(!matches!(read, SchedPolicy::Unknown(_)), "{read}");
    }

    #[test]
    fn reset_on_fork_is_a_flag_on_the_policy_not_another_policy() {
        let raw = libc::SCHED_FIFO | libc::SCHED_RESET_ON_FORK;
        assert_eq!(SchedPolicy::from_raw(raw), SchedPolicy::Fifo);
        assert_eq!(SchedPolicy::from_raw(libc::SCHED_OTHER), SchedPolicy::Other);
        assert_eq!(SchedPolicy::from_raw(-1), SchedPolicy::Unknown(-1));
    }

    #[test]
    fn a_daemon_without_real_time_says_what_it_lacks_and_how_to_get_it() {
        let report = RealtimeReport {
            policy: SchedPolicy::Other,
            priority: 0,
            memory: MemoryLock::LimitFinite(8 * 1024 * 1024),
        };
        let missing = report.shortfalls();
        assert_eq!(missing.len(), 2, "{missing:?}");
        assert!(
            missing[0].contains("SCHED_OTHER") && missing[0].contains("CPUSchedulingPolicy=fifo")
        );
        assert!(missing[1].contains("8192 KiB") && missing[1].contains("LimitMEMLOCK=infinity"));
        let failed = RealtimeReport {
            memory: MemoryLock::Failed("Operation not permitted".into()),
            policy: SchedPolicy::Fifo,
            priority: 40,
        };
        let missing = failed.shortfalls();
        assert_eq!(missing.len(), 1, "{missing:?}");
        assert!(missing[0].contains("mlockall: Operation not permitted"));
    }

    #[test]
    fn a_real_time_daemon_with_locked_memory_lacks_nothing() {
        for policy in [SchedPolicy::Fifo, SchedPolicy::RoundRobin] {
            let report = RealtimeReport {
                policy,
                priority: 40,
                memory: MemoryLock::Locked,
            };
            assert!(report.shortfalls().is_empty());
        }
    }

    #[test]
    fn the_effective_capabilities_are_read_from_proc() {
        let status = "Name:\tx\nCapInh:\t0000000000000000\nCapEff:\t0000000000004000\n";
        assert_eq!(cap_eff(status), Some(1 << 14));
        assert_eq!(cap_eff("Name:\tx\n"), None);
        assert!(status_field_kb("VmRSS").is_some_and(|kb| kb > 0));
    }
}
