//! The daemon's event loop on an in-memory bus with tokio's paused clock: the
//! timeouts, fail-safe cadence and shutdown of the real shell code, exactly
//! in virtual time.

use damper_ecu::files::config::LoadedConfig;
use damper_ecu::shell::can::{BusOpener, CanIo, RxFrame};
use damper_ecu::shell::ecu::{run_ecu, ControlRequest};
use std::io;
use std::path::Path;
use std::sync::Mutex;
use std::time::Duration;
use tokio::sync::mpsc;
use tokio::time::Instant;

struct ChannelBus {
    rx: tokio::sync::Mutex<mpsc::UnboundedReceiver<RxFrame>>,
    sent: mpsc::UnboundedSender<(Instant, u32, Vec<u8>)>,
}

impl CanIo for ChannelBus {
    async fn recv(&self) -> io::Result<RxFrame> {
        self.rx
            .lock()
            .await
            .recv()
            .await
            .ok_or_else(|| io::Error::other("bus closed"))
    }
    async fn send(&self, id: u32, data: &[u8]) -> io::Result<()> {
        self.sent
            .send((Instant::now(), id, data.to_vec()))
            .map_err(|_| io::Error::other("closed"))
    }
}

struct OnceOpener(Mutex<Option<ChannelBus>>);

impl BusOpener for OnceOpener {
    type Bus = ChannelBus;
    fn open(&self, _: &str, _: &[u32], _: bool) -> io::Result<ChannelBus> {
        self.0
            .lock()
            .unwrap()
            .take()
            .ok_or_else(|| io::Error::other("no more buses"))
    }
}

fn frame(config: &LoadedConfig, deflection: f64, rate: f64, counter: u8) -> RxFrame {
    let lvdt = config.settings.corners[0].lvdt;
    RxFrame::data(lvdt.id, lvdt.encode(deflection, rate, counter).payload())
}

#[tokio::test(start_paused = true)]
async fn silence_gives_fail_safe_exactly_at_the_timeout_then_shutdown_is_fail_safe() {
    let mut config = LoadedConfig::load(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/damper-ecu-per-corner.toml"
    )))
    .unwrap();
    config.settings.corners.truncate(1);
    let command = config.settings.corners[0].command;
    let (frames_tx, frames_rx) = mpsc::unbounded_channel();
    let (sent_tx, mut sent_rx) = mpsc::unbounded_channel();
    let (requests_tx, requests_rx) = mpsc::channel(4);
    let opener = OnceOpener(Mutex::new(Some(ChannelBus {
        rx: tokio::sync::Mutex::new(frames_rx),
        sent: sent_tx,
    })));
    let daemon = tokio::spawn(run_ecu(config.clone(), opener, requests_rx));

    // Start-up: fail-safe at the nominal period before any LVDT data.
    tokio::time::sleep(Duration::from_millis(10)).await;
    let mut startup = Vec::new();
    while let Ok(f) = sent_rx.try_recv() {
        startup.push(f);
    }
    assert!(
        startup.len() >= 9,
        "{} fail-safe frames in 10 ms",
        startup.len()
    );
    assert!(startup
        .iter()
        .all(|(_, id, d)| *id == command.id && command.decode(d).unwrap().1 == 2));

    // Five valid frames, 1 ms apart: five semi-active setpoints at once.
    let mut last = Instant::now();
    for k in 0..5u8 {
        let sent_at = Instant::now();
        frames_tx.send(frame(&config, 0.01, 0.2, k)).unwrap();
        tokio::time::sleep(Duration::from_millis(1)).await;
        loop {
            let (at, _, data) = sent_rx.recv().await.unwrap();
            let mode = command.decode(&data).unwrap().1;
            if mode == 1 {
                // Answered at the instant it arrived.
                assert_eq!(at, sent_at, "semi-active setpoint delayed");
                last = at;
                break;
            }
            // Time first: a start-up fail-safe due at the same instant goes
            // out before the frame is handled; never once data is trusted.
            assert_eq!(
                (k, mode),
                (0, 2),
                "only start-up fail-safe before the first answer"
            );
        }
    }
    // Silence: the first fail-safe frame exactly one timeout after the last frame.
    let (at, _, data) = sent_rx.recv().await.unwrap();
    assert_eq!(
        command.decode(&data).unwrap(),
        (0.5, 2, command.decode(&data).unwrap().2)
    );
    let timeout = config.settings.lvdt_timeout;
    let after = at.duration_since(last);
    assert!(
        after <= timeout && after + Duration::from_millis(1) >= timeout,
        "fail-safe {after:?} after the last frame, timeout {timeout:?}"
    );
    // …then at the nominal period.
    let (next, _, _) = sent_rx.recv().await.unwrap();
    assert_eq!(next.duration_since(at), config.settings.period);

    // SIGTERM: fail-safe, then the loop ends cleanly.
    requests_tx.send(ControlRequest::Shutdown).await.unwrap();
    let summary = daemon.await.unwrap().unwrap();
    assert_eq!(summary.reopened, 0);
    let mut tail = Vec::new();
    while let Ok(f) = sent_rx.try_recv() {
        tail.push(f);
    }
    let (_, _, last_frame) = tail.last().expect("fail-safe on shutdown");
    assert_eq!(command.decode(last_frame).unwrap().1, 2);
}

#[tokio::test(start_paused = true)]
async fn a_bad_reload_is_refused_and_the_loop_keeps_running() {
    let dir = tempfile::tempdir().unwrap();
    let root = env!("CARGO_MANIFEST_DIR");
    let text = std::fs::read_to_string(format!("{root}/config/damper-ecu-per-corner.toml"))
        .unwrap()
        .replace(
            "dbc = \"../dbc/damper.dbc\"",
            &format!("dbc = \"{root}/dbc/damper.dbc\""),
        )
        .replace(
            "vehicle = \"vehicle.toml\"",
            &format!("vehicle = \"{root}/config/vehicle.toml\""),
        )
        .replace(
            "gain = \"gain.toml\"",
            &format!("gain = \"{root}/config/gain.toml\""),
        );
    let path = dir.path().join("ecu.toml");
    std::fs::write(&path, &text).unwrap();
    let config = LoadedConfig::load(&path).unwrap();
    let (_frames_tx, frames_rx) = mpsc::unbounded_channel();
    let (sent_tx, mut sent_rx) = mpsc::unbounded_channel();
    let (requests_tx, requests_rx) = mpsc::channel(4);
    let opener = OnceOpener(Mutex::new(Some(ChannelBus {
        rx: tokio::sync::Mutex::new(frames_rx),
        sent: sent_tx,
    })));
    let daemon = tokio::spawn(run_ecu(config, opener, requests_rx));
    tokio::time::sleep(Duration::from_millis(5)).await;
    std::fs::write(
        &path,
        text.replace("max_current_a = 1.8", "max_current_a = 9.0"),
    )
    .unwrap();
    requests_tx.send(ControlRequest::Reload).await.unwrap();
    tokio::time::sleep(Duration::from_millis(5)).await;
    std::fs::write(
        &path,
        text.replace("fail_safe_current_a = 0.5", "fail_safe_current_a = 0.7"),
    )
    .unwrap();
    requests_tx.send(ControlRequest::Reload).await.unwrap();
    tokio::time::sleep(Duration::from_millis(5)).await;
    while sent_rx.try_recv().is_ok() {}
    tokio::time::sleep(Duration::from_millis(2)).await;
    let (_, id, data) = sent_rx.recv().await.unwrap();
    assert_eq!(id, 0x120);
    assert_eq!(
        data[0..2],
        700u16.to_le_bytes(),
        "the good reload took effect: fail-safe now 0.7 A"
    );
    requests_tx.send(ControlRequest::Shutdown).await.unwrap();
    let summary = daemon.await.unwrap().unwrap();
    assert_eq!((summary.reloads, summary.refused_reloads), (1, 1));
}
