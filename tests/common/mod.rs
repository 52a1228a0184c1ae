//! Helpers shared by the integration tests that drive the binaries.
#![allow(dead_code)]

mod daemon;
#[allow(unused_imports)]
pub use daemon::*;

use std::ffi::OsStr;
use std::path::Path;
use std::process::{Command, Output};

pub const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Runs a binary from the repository root with `args`.
pub fn run<I, S>(bin: &str, args: I) -> Output
where
    I: IntoIterator<Item = S>,
    S: AsRef<OsStr>,
{
    Command::new(bin)
        .args(args)
        .current_dir(Path::new(ROOT))
        .output()
        .unwrap_or_else(|e| panic!("cannot run {bin}: {e}"))
}

/// Like [`run`], and the command must succeed (its stderr is the message).
pub fn run_ok<I, S>(bin: &str, args: I) -> Output
where
    I: IntoIterator<Item = S>,
    S: AsRef<OsStr>,
{
    let out = run(bin, args);
    assert!(
        out.status.success(),
        "{bin} failed ({:?}): {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// stdout as JSON.
pub fn json(out: &Output) -> serde_json::Value {
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&out.stdout)))
}

/// How long any one run of a binary on a bad input may take: every refusal
/// is a check before any work, so ten seconds is a hang, not a slow machine.
pub const REFUSAL_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);

/// Runs `command` with stdout and stderr captured; kills it and fails the
/// test when it is still running after `timeout` (a hang is a failure, not
/// a test that never ends).
pub fn output_within(mut command: Command, timeout: std::time::Duration) -> Output {
    use std::io::Read;
    use std::process::Stdio;
    let what = format!("{command:?}");
    let mut child = command
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot run {what}: {e}"));
    // Drained on threads, so a chatty child cannot block on a full pipe.
    let drain = |mut pipe: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut bytes = Vec::new();
            let _ = pipe.read_to_end(&mut bytes);
            bytes
        })
    };
    let stdout = drain(Box::new(child.stdout.take().unwrap()));
    let stderr = drain(Box::new(child.stderr.take().unwrap()));
    let started = std::time::Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if started.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what} still running after {timeout:?}: killed");
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    };
    Output {
        status,
        stdout: stdout.join().unwrap(),
        stderr: stderr.join().unwrap(),
    }
}

/// [`output_within`] of `bin args...` from the repository root, with
/// [`REFUSAL_TIMEOUT`].
pub fn run_within<I, S>(bin: &str, args: I) -> Output
where
    I: IntoIterator<Item = S>,
    S: AsRef<OsStr>,
{
    let mut command = Command::new(bin);
    command.args(args).current_dir(Path::new(ROOT));
    output_within(command, REFUSAL_TIMEOUT)
}

/// The text of a shipped config (`config/NAME`) with absolute paths to the
/// DBC, vehicle and gain files, and `edits` applied (each must apply), so
/// that it can be written anywhere. Every test that builds a config from a
/// shipped one starts here.
pub fn shipped_config(name: &str, edits: &[(&str, &str)]) -> String {
    let mut text = std::fs::read_to_string(Path::new(ROOT).join("config").join(name)).unwrap();
    text = text
        .replace("dbc = \"../dbc/", &format!("dbc = \"{ROOT}/dbc/"))
        .replace(
            "vehicle = \"vehicle.toml\"",
            &format!("vehicle = \"{ROOT}/config/vehicle.toml\""),
        )
        .replace(
            "gain = \"gain.toml\"",
            &format!("gain = \"{ROOT}/config/gain.toml\""),
        );
    for (from, to) in edits {
        assert!(text.contains(from), "{from} not in config/{name}");
        text = text.replace(from, to);
    }
    text
}

/// `text` (a config) with only its first `corners` `[[corner]]` tables.
pub fn keep_corners(text: &str, corners: usize) -> String {
    let parts: Vec<&str> = text.split("[[corner]]").collect();
    let mut out = parts[0].to_string();
    for p in parts.iter().skip(1).take(corners) {
        out.push_str("[[corner]]");
        out.push_str(p);
    }
    out
}

/// Writes `text` to `dir/name` and returns the path.
pub fn write_config(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}
