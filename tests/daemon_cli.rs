//! The daemon binary as a user and systemd drive it, on the host (no CAN
//! needed): `--check-config` as a script reads it, and signals that come
//! while the daemon is still starting.

mod common;

use std::process::{Command, Stdio};
use std::time::Duration;

const ECU: &str = env!("CARGO_BIN_EXE_damper-ecu");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn check_config(config: &str, json: bool) -> std::process::Output {
    let mut command = Command::new(ECU);
    command.args(["--check-config", "--config", config]);
    if json {
        command.arg("--json");
    }
    common::output_within(command, Duration::from_secs(20))
}

/// `--json` is one JSON document on stdout, for a valid config, a refused
/// one and one with warnings; the human lines are on stderr.
#[test]
fn check_config_json_is_one_document_with_its_warnings() {
    let valid = format!("{ROOT}/config/damper-ecu.toml");
    let out = check_config(&valid, true);
    assert_eq!(out.status.code(), Some(0));
    let doc: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("stdout is one JSON document");
    assert_eq!(doc["valid"], true);
    assert_eq!(doc["warnings"], serde_json::json!([]));
    assert!(String::from_utf8_lossy(&out.stderr).contains(": ok ("));
    // No [bus] table: the warning is in the document.
    let no_bus = format!("{ROOT}/config/damper-ecu-per-corner.toml");
    let out = check_config(&no_bus, true);
    assert_eq!(out.status.code(), Some(0));
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let warnings = doc["warnings"].as_array().unwrap();
    assert!(
        warnings
            .iter()
            .any(|w| w.as_str().unwrap().contains("no [bus] table")),
        "{doc}"
    );
    // Refused: one document too, exit 2.
    let refused = format!("{ROOT}/tests/corpus/packed-front-axle-only.toml");
    let out = check_config(&refused, true);
    assert_eq!(out.status.code(), Some(2));
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(doc["valid"], false);
    assert!(doc["error"]
        .as_str()
        .unwrap()
        .contains("CurrentSetpoint_RL"));
    // python's parser agrees that it is one document.
    let out = check_config(&valid, true);
    let mut python = Command::new("python3")
        .args(["-m", "json.tool"])
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    use std::io::Write;
    python.stdin.take().unwrap().write_all(&out.stdout).unwrap();
    assert!(python.wait().unwrap().success());
}

/// An answer that cannot be written is not a success.
#[test]
fn check_config_fails_when_its_answer_cannot_be_written() {
    let valid = format!("{ROOT}/config/damper-ecu.toml");
    for json in [false, true] {
        let full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap();
        let mut command = Command::new(ECU);
        command.args(["--check-config", "--config", &valid]);
        if json {
            command.arg("--json");
        }
        let out = command
            .stdout(Stdio::from(full))
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
            .wait_with_output()
            .unwrap();
        assert_eq!(out.status.code(), Some(1), "json {json}: {out:?}");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains("cannot write the answer"),
            "{out:?}"
        );
    }
}

/// SIGHUP while the daemon is still reading its configuration does not
/// kill it (the handlers are installed first); SIGTERM then ends it
/// cleanly. The configuration comes through a FIFO, so the daemon is held
/// in its read until the test writes it. On this host the interface cannot
/// be opened, so the daemon then waits for it (and the kept reload for the
/// first socket): what matters is the signals.
#[test]
fn signals_during_start_up_are_handled_not_fatal() {
    let dir = tempfile::tempdir().unwrap();
    let text = common::shipped_config(
        "damper-ecu.toml",
        &[("interface = \"vcan0\"", "interface = \"nocan7\"")],
    );
    let fifo = dir.path().join("ecu.toml");
    let name = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    assert_eq!(unsafe { libc::mkfifo(name.as_ptr(), 0o600) }, 0);
    let mut daemon = common::DaemonUnderTest::with_config(&fifo).spawn();
    // The daemon is past main and blocked reading the config.
    std::thread::sleep(Duration::from_millis(500));
    daemon.signal(libc::SIGHUP);
    std::thread::sleep(Duration::from_millis(200));
    assert!(
        daemon.is_running(),
        "the daemon died of a SIGHUP during start-up"
    );
    std::fs::write(&fifo, &text).unwrap();
    // Configured and running: the SIGHUP was kept, not fatal (with no
    // interface to open here, the reload waits for the first socket).
    std::thread::sleep(Duration::from_millis(500));
    assert!(daemon.is_running(), "the daemon ended: {}", daemon.log());
    let stopped = daemon.stop();
    stopped.assert_success();
    assert!(
        stopped.log.contains("cannot open CAN interface"),
        "the loop ran: {}",
        stopped.log
    );
    // The kept reload waited for a socket that never came.
    assert_eq!(stopped.counters().get("reloads"), 0, "{}", stopped.log);
}
