//! Helpers of several vcan modules: configs derived from the shipped ones,
//! frames sent with can-utils, candump and a listener of the test's own,
//! and the plant's JSON summary. The daemon itself runs in
//! `common::DaemonUnderTest`.

pub use crate::common::{keep_corners, shipped_config, write_config, DaemonUnderTest, Stopped};
use damper_ecu::offline::candump::parse_log;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub const ROOT: &str = env!("CARGO_MANIFEST_DIR");
pub const PLANT: &str = env!("CARGO_BIN_EXE_damper-plant");
pub const LAB: &str = env!("CARGO_BIN_EXE_damper-lab");

pub fn require_vcan() {
    let ok = Command::new("ip")
        .args(["link", "show", "vcan0"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "vcan0 is missing: run these tests through scripts/vcan-run (scripts/test does)"
    );
}

/// A config derived from the shipped per-corner one, with absolute paths,
/// edits and its first `corners` corners, written to `dir/ecu.toml`.
pub fn config(dir: &Path, edits: &[(&str, &str)], corners: usize) -> PathBuf {
    let text = shipped_config("damper-ecu-per-corner.toml", edits);
    write_config(dir, "ecu.toml", &keep_corners(&text, corners))
}

/// A candump of vcan0 into a file, killed when dropped.
pub struct Dump {
    child: Child,
    pub path: PathBuf,
}

impl Drop for Dump {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub fn candump(dir: &Path, filter: &str) -> Dump {
    let path = dir.join(format!("dump-{}.log", filter.replace([':', ','], "_")));
    let child = Command::new("candump")
        .args(["-L", &format!("vcan0,{filter}")])
        .stdout(std::fs::File::create(&path).unwrap())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    Dump { child, path }
}

impl Dump {
    /// Frames as (timestamp s, id, bytes), read by the library's candump
    /// parser (the one `damper-lab decode` uses); a line it cannot read fails
    /// the test.
    pub fn finish(mut self) -> Vec<(f64, u32, Vec<u8>)> {
        std::thread::sleep(Duration::from_millis(300));
        self.child.kill().ok();
        self.child.wait().ok();
        let (frames, errors) = parse_log(&std::fs::read(&self.path).unwrap());
        // candump killed mid-line may leave a cut last line; nothing else.
        assert!(errors.len() <= 1, "unreadable candump lines: {errors:?}");
        frames
            .into_iter()
            .map(|f| (f.timestamp_s.unwrap_or(0.0), f.id, f.data))
            .collect()
    }
}

pub fn cansend(frame: &str) {
    assert!(Command::new("cansend")
        .args(["vcan0", frame])
        .status()
        .unwrap()
        .success());
}

/// cansend string made by scripts/lvdt-frame.py (an independent encoder).
pub fn lvdt_frame(id: &str, deflection: f64, rate: f64, counter: u8) -> String {
    let out = Command::new("python3")
        .args([
            &format!("{ROOT}/scripts/lvdt-frame.py"),
            id,
            &deflection.to_string(),
            &rate.to_string(),
            &counter.to_string(),
        ])
        .output()
        .unwrap();
    String::from_utf8(out.stdout).unwrap().trim().to_string()
}

pub fn setpoint(bytes: &[u8]) -> (f64, u8) {
    (
        u16::from_le_bytes([bytes[0], bytes[1]]) as f64 * 0.001,
        bytes[2] & 0x3,
    )
}

pub fn lockstep_config(dir: &Path, controller: &str) -> PathBuf {
    lockstep_config_corners(dir, controller, 1)
}

pub fn lockstep_config_corners(dir: &Path, controller: &str, corners: usize) -> PathBuf {
    // Lockstep runs on emulated time, not wall time: a step may take longer
    // than 3 ms of wall clock, so the daemon's LVDT timeout is relaxed.
    config(
        dir,
        &[
            ("lvdt_timeout_periods = 3", "lvdt_timeout_periods = 5000"),
            (
                "controller = \"semi_active\"",
                &format!("controller = \"{controller}\""),
            ),
        ],
        corners,
    )
}

/// The JSON summary a tool printed on stdout, after checking it exited 0
/// (its stderr in the failure message).
pub fn json_summary(what: &str, out: std::process::Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

pub fn run_plant(cfg: &Path, extra: &[&str]) -> serde_json::Value {
    let out = Command::new(PLANT)
        .args([
            "--config",
            cfg.to_str().unwrap(),
            "--scenario",
            "bump",
            "--speed-kmh",
            "30",
            "--lockstep",
            "--json",
        ])
        .args(extra)
        .output()
        .unwrap();
    json_summary("damper-plant", out)
}

pub fn ip_link(args: &[&str]) {
    let status = Command::new("ip").arg("link").args(args).status().unwrap();
    assert!(status.success(), "ip link {args:?}");
}

/// Frames recorded by a listener of the test's own: kernel receive
/// timestamps, an 8 MiB receive buffer and a kernel filter passing only
/// `ids` (candump drops frames when the machine is loaded).
/// A frame as [`listen`] got it: kernel stamp (wall clock, s), the
/// listener's monotonic instant when it read it, id, payload.
pub type Heard = (f64, Instant, u32, Vec<u8>);

pub struct Listener {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<Vec<Heard>>>,
}

pub fn listen(ids: &[u32]) -> Listener {
    listen_on(ids, false)
}

/// [`listen`] on a CAN FD socket (classic and FD frames).
pub fn listen_fd(ids: &[u32]) -> Listener {
    listen_on(ids, true)
}

fn listen_on(ids: &[u32], fd: bool) -> Listener {
    use damper_ecu::shell::can::{CanIo, SocketCanBus};
    use std::os::fd::AsRawFd;
    use std::sync::atomic::Ordering;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let ids = ids.to_vec();
    let stopping = stop.clone();
    let thread = std::thread::spawn(move || {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        runtime.block_on(async move {
            let bus = SocketCanBus::open_kind("vcan0", Some(&ids), fd).unwrap();
            let fd = match &bus {
                SocketCanBus::Classic(s) => s.as_raw_fd(),
                SocketCanBus::Fd(s) => s.as_raw_fd(),
            };
            let size: libc::c_int = 8 << 20;
            // SO_RCVBUFFORCE (root, as in the guest) lifts rmem_max's cap.
            for option in [libc::SO_RCVBUFFORCE, libc::SO_RCVBUF] {
                let rc = unsafe {
                    libc::setsockopt(
                        fd,
                        libc::SOL_SOCKET,
                        option,
                        &size as *const libc::c_int as *const libc::c_void,
                        std::mem::size_of::<libc::c_int>() as libc::socklen_t,
                    )
                };
                if rc == 0 {
                    break;
                }
            }
            ready_tx.send(()).unwrap();
            let mut frames = Vec::new();
            while !stopping.load(Ordering::Relaxed) {
                let next = tokio::time::timeout(Duration::from_millis(20), bus.recv()).await;
                if let Ok(Ok(frame)) = next {
                    let read_at = Instant::now();
                    // A stamp before the epoch only after a wall-clock step
                    // far back: kept, as a negative time.
                    let at = match frame
                        .rx_time
                        .expect("kernel timestamp")
                        .duration_since(std::time::UNIX_EPOCH)
                    {
                        Ok(d) => d.as_secs_f64(),
                        Err(e) => -e.duration().as_secs_f64(),
                    };
                    frames.push((at, read_at, frame.id(), frame.payload().to_vec()));
                }
            }
            frames
        })
    });
    ready_rx.recv().unwrap();
    Listener {
        stop,
        thread: Some(thread),
    }
}

impl Listener {
    /// Kernel stamp, id and payload of every frame heard.
    pub fn finish(self) -> Vec<(f64, u32, Vec<u8>)> {
        self.finish_heard()
            .into_iter()
            .map(|(at, _, id, data)| (at, id, data))
            .collect()
    }

    /// Every frame heard with the monotonic instant it was read at (for
    /// tests that step the wall clock).
    pub fn finish_heard(mut self) -> Vec<Heard> {
        std::thread::sleep(Duration::from_millis(200));
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

/// The shipped packed config (four corners, one DAMPER_CMD) with absolute
/// paths and `edits`, written to `dir`.
pub fn packed_config(dir: &Path, edits: &[(&str, &str)]) -> PathBuf {
    write_config(dir, "ecu.toml", &shipped_config("damper-ecu.toml", edits))
}

/// The times of frames `id` heard in `[from, to)` (kernel stamps, s).
pub fn times_of(frames: &[(f64, u32, Vec<u8>)], id: u32, from: f64, to: f64) -> Vec<f64> {
    frames
        .iter()
        .filter(|f| f.1 == id && f.0 >= from && f.0 < to)
        .map(|f| f.0)
        .collect()
}

/// `lvdt`'s frame with `deflection`, `rate` and `counter` (the library's
/// encoder), as a socketcan frame for a test that writes on vcan0 itself.
pub fn lvdt_can_frame(
    lvdt: &damper_ecu::core::contract::LvdtLayout,
    deflection: f64,
    rate: f64,
    counter: u8,
) -> socketcan::CanFrame {
    use embedded_can::{Frame as _, StandardId};
    let frame = lvdt.encode(deflection, rate, counter);
    socketcan::CanFrame::new(StandardId::new(lvdt.id as u16).unwrap(), frame.payload()).unwrap()
}
