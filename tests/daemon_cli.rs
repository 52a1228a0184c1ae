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

/// The authenticated config with the key file `keys` (mode `mode`) and a
/// key check value for the LVDT key, written to `dir`.
fn secured(dir: &std::path::Path, keys: &str, mode: u32, lvdt_check: &str) -> String {
    use std::os::unix::fs::PermissionsExt;
    let key_file = dir.join("keys");
    std::fs::write(&key_file, keys).unwrap();
    std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(mode)).unwrap();
    let text = common::shipped_config(
        "damper-ecu-fd-secoc.toml",
        &[
            (
                "key_credential = \"damper-ecu.key\"",
                &format!(
                    "key_file = \"{}\"\nstate_file = \"{}\"",
                    key_file.display(),
                    dir.join("state").display()
                ),
            ),
            (
                "key = \"lvdt\"",
                &format!("key = \"lvdt\"\nkey_check = \"{lvdt_check}\""),
            ),
        ],
    );
    common::write_config(dir, "ecu.toml", &text)
        .display()
        .to_string()
}

/// A key file that does not hold the provisioned key, a key missing from
/// it, or one others can read: the daemon refuses to start (exit 2, before
/// it opens the bus) with the file and the reason, and never prints a key.
#[test]
fn a_wrong_missing_or_open_key_is_a_clear_refusal_at_start() {
    // c6a13b: the check value of 000102..0f (openssl, see src/core/secoc.rs).
    let right = "lvdt 000102030405060708090a0b0c0d0e0f\necu 101112131415161718191a1b1c1d1e1f\n";
    let wrong = "lvdt 0f0e0d0c0b0a09080706050403020100\necu 101112131415161718191a1b1c1d1e1f\n";
    let missing = "lvdt 000102030405060708090a0b0c0d0e0f\n";
    for (keys, mode, expect) in [
        (wrong, 0o600, "has check value"),
        (missing, 0o600, "no key of this name"),
        (right, 0o644, "too open"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let config = secured(dir.path(), keys, mode, "c6a13b");
        let mut command = Command::new(ECU);
        command.args(["--config", &config]);
        let out = common::output_within(command, Duration::from_secs(20));
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{expect}: {stderr}");
        assert!(stderr.contains(expect), "{expect}: {stderr}");
        assert!(stderr.contains("keys"), "names the file: {stderr}");
        for secret in ["000102030405", "0f0e0d0c0b0a", "101112131415"] {
            assert!(!stderr.contains(secret), "a key in the refusal: {stderr}");
        }
        // Nothing started: no freshness state was written.
        assert!(!dir.path().join("state").exists());
        // --check-config says the same, as JSON too.
        let out = check_config(&config, true);
        assert_eq!(out.status.code(), Some(2));
        let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert!(doc["error"].as_str().unwrap().contains(expect), "{doc}");
    }
    // The right key passes both, and --check-config lists what is secured.
    let dir = tempfile::tempdir().unwrap();
    let config = secured(dir.path(), right, 0o600, "c6a13b");
    let out = check_config(&config, true);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(doc["secoc"]["keys_checked"], true);
    let names: Vec<&str> = doc["secoc"]["messages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["message"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["LVDT_ALL", "DAMPER_CMD", "ECU_STATUS"]);
    assert!(!String::from_utf8_lossy(&out.stdout).contains("000102030405"));
}
