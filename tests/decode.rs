//! `damper-lab decode` as a user runs it in a terminal.

use std::io::Read;
use std::process::{Command, Stdio};

/// `candump -L vcan0 | damper-lab decode | head`: when the reader goes away,
/// decode stops quietly with exit 0, as cat or grep do, not with a panic.
#[test]
fn decode_into_a_closed_pipe_ends_quietly() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("big.log");
    let line = "(1700000000.000000) vcan0 130#0000000000000000\n";
    std::fs::write(&log, line.repeat(200_000)).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_damper-lab"))
        .args(["decode", log.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = child.stdout.take().unwrap();
    let mut first = [0u8; 64];
    stdout.read_exact(&mut first).unwrap();
    assert!(String::from_utf8_lossy(&first).contains("130"));
    drop(stdout);
    let mut stderr = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    let status = child.wait().unwrap();
    assert!(status.success(), "{status:?}: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}
