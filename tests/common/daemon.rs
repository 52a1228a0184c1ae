//! [`DaemonUnderTest`]: `damper-ecu` run as systemd runs it. The harness
//! owns the notify socket (`NOTIFY_SOCKET`, a unix datagram socket it binds),
//! waits for `READY=1` on it, keeps the daemon's stderr in a file for the
//! failure messages, and reads the counters from the JSON document the
//! daemon writes on stopping (`--counters-json`). The daemon runs without
//! the capabilities to load kernel modules, as the unit runs it. Dropped,
//! the harness ends the daemon: SIGTERM, then SIGKILL after [`KILL_AFTER`].

use std::ffi::OsString;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStderr, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// `CAP_NET_ADMIN` and `CAP_SYS_MODULE` (linux/capability.h).
const CAP_NET_ADMIN: libc::c_ulong = 12;
const CAP_SYS_MODULE: libc::c_ulong = 16;

/// How long a dropped daemon has between SIGTERM and SIGKILL.
pub const KILL_AFTER: Duration = Duration::from_secs(5);
/// How long [`DaemonBuilder::start`] waits for `READY=1` (an emulated
/// guest starts slowly).
pub const READY_WITHIN: Duration = Duration::from_secs(60);
/// How long [`DaemonUnderTest::stop`] waits after SIGTERM.
pub const STOP_WITHIN: Duration = Duration::from_secs(30);

/// The daemon binary cargo built for this test.
pub fn ecu_binary() -> &'static str {
    env!("CARGO_BIN_EXE_damper-ecu")
}

/// How to start the daemon: [`DaemonUnderTest::with_config`], then
/// [`start`](DaemonBuilder::start) (running, `READY=1` received) or
/// [`spawn`](DaemonBuilder::spawn) (started, not waited for).
pub struct DaemonBuilder {
    binary: PathBuf,
    config: PathBuf,
    env: Vec<(OsString, OsString)>,
    watchdog: Option<Duration>,
    realtime: bool,
    piped_stderr: bool,
    systemd: bool,
}

impl DaemonBuilder {
    /// Another build of the daemon (the fault-injection one).
    pub fn binary(mut self, binary: impl AsRef<Path>) -> Self {
        self.binary = binary.as_ref().to_path_buf();
        self
    }

    /// An environment variable for the daemon.
    pub fn env(mut self, key: &str, value: &str) -> Self {
        self.env.push((key.into(), value.into()));
        self
    }

    /// systemd's watchdog: `WATCHDOG_USEC` and `WATCHDOG_PID` (the
    /// daemon's own pid, as systemd sets it), so the daemon pets it at half
    /// `interval` on the notify socket.
    pub fn watchdog(mut self, interval: Duration) -> Self {
        self.watchdog = Some(interval);
        self
    }

    /// As the unit runs it: `SCHED_FIFO` at the unit's priority (40), when
    /// the test may grant it (root, as in the guest), so that the test's
    /// own threads do not stand between the daemon and its deadlines.
    pub fn realtime(mut self) -> Self {
        self.realtime = unsafe { libc::geteuid() } == 0;
        self
    }

    /// stderr to a pipe the test takes ([`DaemonUnderTest::take_stderr`])
    /// instead of the log file.
    pub fn stderr_piped(mut self) -> Self {
        self.piped_stderr = true;
        self
    }

    /// Run by hand: no `NOTIFY_SOCKET` (nothing can be received, so only
    /// [`spawn`](DaemonBuilder::spawn)).
    pub fn without_systemd(mut self) -> Self {
        self.systemd = false;
        self
    }

    /// Starts the daemon and waits for its `READY=1` (it has opened the
    /// interface and its loop runs); fails the test, with the log, when
    /// the daemon ends first or is not ready within [`READY_WITHIN`].
    pub fn start(self) -> DaemonUnderTest {
        assert!(
            self.systemd,
            "without systemd there is no READY=1 to wait for"
        );
        let mut daemon = self.spawn();
        daemon.wait_ready();
        daemon
    }

    /// Starts the daemon without waiting for anything.
    pub fn spawn(self) -> DaemonUnderTest {
        let dir = local_tempdir();
        let socket_path = dir.path().join("notify.sock");
        let notify = UnixDatagram::bind(&socket_path).unwrap();
        let log = dir.path().join("ecu.log");
        let counters = dir.path().join("counters.json");
        let mut argv: Vec<OsString> = Vec::new();
        if self.realtime {
            argv.extend(["chrt", "-f", "40"].map(OsString::from));
        }
        argv.push(self.binary.clone().into());
        argv.extend([
            "--config".into(),
            self.config.clone().into(),
            "--counters-json".into(),
            counters.clone().into(),
        ]);
        let mut command = if self.watchdog.is_some() {
            // systemd sets WATCHDOG_PID to the service's pid: `exec` keeps
            // the shell's pid for the daemon (chrt execs too).
            let mut sh = Command::new("sh");
            sh.args(["-c", "WATCHDOG_PID=$$ exec \"$@\"", "sh"]);
            sh.args(&argv);
            sh
        } else {
            let mut c = Command::new(&argv[0]);
            c.args(&argv[1..]);
            c
        };
        if let Some(interval) = self.watchdog {
            command.env("WATCHDOG_USEC", interval.as_micros().to_string());
        }
        if self.systemd {
            command.env("NOTIFY_SOCKET", &socket_path);
        } else {
            command.env_remove("NOTIFY_SOCKET");
        }
        command.env("RUST_LOG", "info");
        for (key, value) in &self.env {
            command.env(key, value);
        }
        // As the unit runs it (`CapabilityBoundingSet=` empty): without the
        // capabilities to load modules. With them, the kernel runs modprobe
        // for the name of an interface that is missing on every open the
        // daemon tries (`dev_load` of SIOCGIFINDEX), which stalls its loop
        // for as long as modprobe takes (about 0.4 s twice in the emulated
        // guest). Dropped from the bounding set in the child, before exec.
        use std::os::unix::process::CommandExt;
        unsafe {
            command.pre_exec(|| {
                for cap in [CAP_NET_ADMIN, CAP_SYS_MODULE] {
                    if libc::prctl(libc::PR_CAPBSET_DROP, cap, 0, 0, 0) != 0 {
                        let e = std::io::Error::last_os_error();
                        // EINVAL: no such capability; EPERM: not ours to drop.
                        if !matches!(e.raw_os_error(), Some(libc::EINVAL | libc::EPERM)) {
                            return Err(e);
                        }
                    }
                }
                Ok(())
            });
        }
        command.stdin(Stdio::null());
        if self.piped_stderr {
            command.stderr(Stdio::piped());
        } else {
            command.stderr(std::fs::File::create(&log).unwrap());
        }
        let child = command
            .spawn()
            .unwrap_or_else(|e| panic!("cannot run {}: {e}", self.binary.display()));
        DaemonUnderTest {
            child: Some(child),
            notify,
            before_ready: Vec::new(),
            log,
            counters,
            _dir: dir,
        }
    }
}

/// A directory on a local filesystem: a unix socket needs one (the test
/// tree may be on 9p in the guest), and the log written there costs the
/// daemon no round trip to the host. /run as systemd's own, else
/// /dev/shm, else the temp dir.
fn local_tempdir() -> tempfile::TempDir {
    ["/run", "/dev/shm"]
        .iter()
        .find_map(|base| {
            let dir = tempfile::tempdir_in(base).ok()?;
            UnixDatagram::bind(dir.path().join("probe.sock")).ok()?;
            std::fs::remove_file(dir.path().join("probe.sock")).ok()?;
            Some(dir)
        })
        .unwrap_or_else(|| tempfile::tempdir().unwrap())
}

/// A running `damper-ecu`; see the module's documentation.
pub struct DaemonUnderTest {
    child: Option<Child>,
    notify: UnixDatagram,
    before_ready: Vec<String>,
    log: PathBuf,
    counters: PathBuf,
    _dir: tempfile::TempDir,
}

impl DaemonUnderTest {
    /// How to start the daemon on `config`.
    pub fn with_config(config: &Path) -> DaemonBuilder {
        DaemonBuilder {
            binary: ecu_binary().into(),
            config: config.to_path_buf(),
            env: Vec::new(),
            watchdog: None,
            realtime: false,
            piped_stderr: false,
            systemd: true,
        }
    }

    /// The daemon on `config`, running ([`DaemonBuilder::start`]).
    pub fn start(config: &Path) -> DaemonUnderTest {
        DaemonUnderTest::with_config(config).start()
    }

    fn child(&mut self) -> &mut Child {
        self.child.as_mut().expect("the daemon")
    }

    pub fn pid(&self) -> u32 {
        self.child.as_ref().expect("the daemon").id()
    }

    /// Sends `signal` to the daemon.
    pub fn signal(&self, signal: i32) {
        unsafe { libc::kill(self.pid() as i32, signal) };
    }

    /// What the daemon wrote on stderr so far (empty with a piped stderr).
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// The daemon's stderr, with [`DaemonBuilder::stderr_piped`].
    pub fn take_stderr(&mut self) -> ChildStderr {
        self.child().stderr.take().expect("stderr_piped")
    }

    /// Whether the daemon is still running.
    pub fn is_running(&mut self) -> bool {
        self.child().try_wait().unwrap().is_none()
    }

    /// Waits until the log contains `needle`; fails the test with the log
    /// after `timeout` or when the daemon ends.
    pub fn wait_for_log(&mut self, needle: &str, timeout: Duration) {
        let started = Instant::now();
        while !self.log().contains(needle) {
            assert!(
                self.is_running(),
                "the daemon ended before logging {needle:?}: {}",
                self.log()
            );
            assert!(
                started.elapsed() < timeout,
                "no {needle:?} in the log within {timeout:?}: {}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The next message on the notify socket and when it came; `None` when
    /// none came within `timeout`.
    pub fn recv_notify(&self, timeout: Duration) -> Option<(Instant, String)> {
        self.notify
            .set_read_timeout(Some(timeout.max(Duration::from_micros(1))))
            .unwrap();
        let mut buf = [0u8; 512];
        match self.notify.recv(&mut buf) {
            Ok(n) => Some((
                Instant::now(),
                String::from_utf8_lossy(&buf[..n]).to_string(),
            )),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                None
            }
            Err(e) => panic!("the notify socket: {e}"),
        }
    }

    /// The next message on the notify socket; fails the test, with the log,
    /// when none comes within 30 s.
    pub fn next_notify(&self) -> (Instant, String) {
        self.recv_notify(Duration::from_secs(30))
            .unwrap_or_else(|| panic!("no notify message in 30 s: {}", self.log()))
    }

    /// The notify messages that came before `READY=1`.
    pub fn before_ready(&self) -> &[String] {
        &self.before_ready
    }

    fn wait_ready(&mut self) {
        let started = Instant::now();
        loop {
            if let Some((_, message)) = self.recv_notify(Duration::from_millis(100)) {
                if message.lines().any(|l| l == "READY=1") {
                    return;
                }
                self.before_ready.push(message);
            }
            if let Some(status) = self.child().try_wait().unwrap() {
                panic!("the daemon ended before READY=1 ({status}): {}", self.log());
            }
            assert!(
                started.elapsed() < READY_WITHIN,
                "no READY=1 within {READY_WITHIN:?}: {}",
                self.log()
            );
        }
    }

    /// SIGTERM, then how the daemon ended; fails the test, with the log,
    /// when it is still running after [`STOP_WITHIN`].
    pub fn stop(self) -> Stopped {
        self.signal(libc::SIGTERM);
        self.wait(STOP_WITHIN)
    }

    /// Waits for the daemon to end by itself (a panic, a signal the test
    /// sent); fails the test, with the log, after `timeout`.
    pub fn wait(mut self, timeout: Duration) -> Stopped {
        let started = Instant::now();
        let status = loop {
            if let Some(status) = self.child().try_wait().unwrap() {
                break status;
            }
            if started.elapsed() > timeout {
                let _ = self.child().kill();
                let _ = self.child().wait();
                panic!("the daemon still ran {timeout:?} later: {}", self.log());
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        self.child = None;
        let log = self.log();
        let counters = std::fs::read(&self.counters)
            .ok()
            .map(|bytes| {
                serde_json::from_slice(&bytes).unwrap_or_else(|e| {
                    panic!(
                        "--counters-json is not JSON ({e}): {}",
                        String::from_utf8_lossy(&bytes)
                    )
                })
            })
            .map(Counters);
        Stopped {
            status,
            log,
            counters,
        }
    }
}

/// A failed test must not leave its daemon on the bus for the next one.
impl Drop for DaemonUnderTest {
    fn drop(&mut self) {
        let Some(child) = self.child.as_mut() else {
            return;
        };
        unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        let asked = Instant::now();
        while asked.elapsed() < KILL_AFTER {
            if child.try_wait().ok().flatten().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = child.kill();
        let _ = child.wait();
    }
}

/// How the daemon ended: its exit status, its log, and the counters it
/// wrote (when it stopped on SIGTERM).
pub struct Stopped {
    pub status: ExitStatus,
    pub log: String,
    pub counters: Option<Counters>,
}

impl Stopped {
    /// Fails the test, with the log, unless the daemon exited 0.
    pub fn assert_success(&self) {
        assert!(
            self.status.success(),
            "exit {:?}: {}",
            self.status,
            self.log
        );
    }

    /// The counters; fails the test, with the log, when there are none.
    pub fn counters(&self) -> &Counters {
        self.counters
            .as_ref()
            .unwrap_or_else(|| panic!("no counters ({:?}): {}", self.status, self.log))
    }
}

/// The document of `damper-ecu --counters-json`.
pub struct Counters(pub serde_json::Value);

impl Counters {
    /// A counter of the loop (`reopened`, `reloads`, `missed_deadlines`,
    /// `unknown_frames`, ...).
    pub fn get(&self, name: &str) -> u64 {
        self.0[name]
            .as_u64()
            .unwrap_or_else(|| panic!("no counter {name} in {}", self.0))
    }

    /// A counter of the corner `corner` (`frames_ok`, `stale`, `wrong_crc`,
    /// `timeouts`, ...).
    pub fn corner(&self, corner: &str, name: &str) -> u64 {
        let c = self.0["corners"]
            .as_array()
            .and_then(|cs| cs.iter().find(|c| c["name"] == corner))
            .unwrap_or_else(|| panic!("no corner {corner} in {}", self.0));
        c[name]
            .as_u64()
            .unwrap_or_else(|| panic!("no counter {name} of {corner} in {}", self.0))
    }

    /// The names of the corners, in the configuration's order.
    pub fn corners(&self) -> Vec<String> {
        self.0["corners"]
            .as_array()
            .map(|cs| {
                cs.iter()
                    .filter_map(|c| c["name"].as_str().map(String::from))
                    .collect()
            })
            .unwrap_or_default()
    }
}
