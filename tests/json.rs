//! `--json` means one JSON document on stdout, on success and on refusal
//! alike, for every binary and subcommand that has the flag; the human
//! lines go to stderr.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

fn bin(name: &str) -> PathBuf {
    match name {
        "damper-ecu" => PathBuf::from(env!("CARGO_BIN_EXE_damper-ecu")),
        "damper-plant" => PathBuf::from(env!("CARGO_BIN_EXE_damper-plant")),
        "damper-lab" => PathBuf::from(env!("CARGO_BIN_EXE_damper-lab")),
        other => panic!("no binary {other}"),
    }
}

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn run(name: &str, args: &[&str]) -> Output {
    Command::new(bin(name))
        .args(args)
        .current_dir(repo())
        .stdin(Stdio::null())
        .output()
        .unwrap_or_else(|e| panic!("running {name}: {e}"))
}

/// Stdout is exactly one JSON document (serde_json refuses trailing text).
fn document(name: &str, args: &[&str], out: &Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(&stdout).unwrap_or_else(|e| {
        panic!(
            "{name} {args:?}: stdout is not one JSON document ({e}):\n{stdout}\nstderr:\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

/// Success: exit 0, one document, no "error" key with a value.
fn success(name: &str, args: &[&str]) -> serde_json::Value {
    let out = run(name, args);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{name} {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let doc = document(name, args, &out);
    assert!(
        doc.get("error").is_none_or(|e| e.is_null()),
        "{name} {args:?}: success with an error: {doc}"
    );
    doc
}

/// Refusal: exit `code`, one document whose "error" is a non-empty string,
/// and the reason on stderr as well.
fn refusal(name: &str, args: &[&str], code: i32) -> serde_json::Value {
    let out = run(name, args);
    assert_eq!(out.status.code(), Some(code), "{name} {args:?}");
    let doc = document(name, args, &out);
    let error = doc["error"].as_str().unwrap_or_default();
    assert!(!error.is_empty(), "{name} {args:?}: no error in {doc}");
    assert!(!out.stderr.is_empty(), "{name} {args:?}: nothing on stderr");
    doc
}

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().expect("temporary directory")
}

#[test]
fn daemon_check_config() {
    let doc = success(
        "damper-ecu",
        &[
            "--config",
            "config/damper-ecu.toml",
            "--check-config",
            "--json",
        ],
    );
    assert_eq!(doc["valid"], true);
    let doc = refusal(
        "damper-ecu",
        &[
            "--config",
            "/nonexistent/damper-ecu.toml",
            "--check-config",
            "--json",
        ],
        2,
    );
    assert_eq!(doc["valid"], false);
    // A refused command line: --json without --check-config.
    let doc = refusal("damper-ecu", &["--json"], 2);
    assert_eq!(doc["valid"], false);
    assert_eq!(doc["exit"], 2);
}

#[test]
fn plant_refusals() {
    // A run needs a CAN bus (the vcan tests); both refusals come before it.
    let doc = refusal(
        "damper-plant",
        &["--config", "/nonexistent/damper-ecu.toml", "--json"],
        2,
    );
    assert_eq!(doc["exit"], 2);
    assert!(
        doc["error"]
            .as_str()
            .unwrap()
            .contains("/nonexistent/damper-ecu.toml"),
        "{doc}"
    );
    let doc = refusal("damper-plant", &["--corners", "9", "--json"], 2);
    assert!(doc["error"].as_str().unwrap().contains("9"), "{doc}");
}

#[test]
fn lab_sim() {
    let doc = success("damper-lab", &["sim", "--duration", "0.5", "--json"]);
    assert!(
        doc["results"].is_array() || doc["results"].is_object(),
        "{doc}"
    );
    let doc = refusal("damper-lab", &["sim", "--duration", "-1", "--json"], 2);
    assert_eq!(doc["exit"], 2);
    refusal("damper-lab", &["sim", "--speed-kmh", "fast", "--json"], 2);
}

#[test]
fn lab_reproduce() {
    let dir = tmp();
    let out_dir = dir.path().join("out");
    success(
        "damper-lab",
        &[
            "reproduce",
            "--json",
            "--out-dir",
            out_dir.to_str().unwrap(),
        ],
    );
    refusal(
        "damper-lab",
        &[
            "reproduce",
            "--json",
            "--gain",
            "/nonexistent/gain.toml",
            "--out-dir",
            out_dir.to_str().unwrap(),
        ],
        2,
    );
}

#[test]
fn lab_synth() {
    let dir = tmp();
    let gain = dir.path().join("gain.toml");
    let doc = success(
        "damper-lab",
        &["synth", "--json", "--out", gain.to_str().unwrap()],
    );
    assert_eq!(doc["status"], "verified");
    refusal("damper-lab", &["synth", "--json", "--td", "soon"], 2);
    // A solver failure (exit 1): its own account, still one document.
    let doc = refusal("damper-lab", &["synth", "--json", "--td", "1"], 1);
    assert_eq!(doc["status"], "failed", "{doc}");
}

#[test]
fn lab_analyze() {
    success("damper-lab", &["analyze", "--json"]);
    refusal(
        "damper-lab",
        &["analyze", "--json", "--gain", "/nonexistent/gain.toml"],
        2,
    );
}

#[test]
fn lab_fit() {
    let dir = tmp();
    let data = dir.path().join("rig.csv");
    let out = run("damper-lab", &["rig", "--out", data.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    success(
        "damper-lab",
        &[
            "fit",
            "--data",
            data.to_str().unwrap(),
            "--model",
            "bingham",
            "--json",
        ],
    );
    refusal(
        "damper-lab",
        &["fit", "--data", "/nonexistent/rig.csv", "--json"],
        2,
    );
}

#[test]
fn lab_budget() {
    success("damper-lab", &["budget", "--json", "--periods-ms", "1"]);
    refusal("damper-lab", &["budget", "--json", "--periods-ms", "0"], 2);
}

#[test]
fn lab_decode() {
    // Standard input is empty: a log of no frames, through the config's DBC.
    let doc = success(
        "damper-lab",
        &["decode", "--json", "--config", "config/damper-ecu.toml"],
    );
    assert_eq!(doc["frames"], 0, "{doc}");
    assert_eq!(doc["gains"].as_array().map(Vec::len), Some(4), "{doc}");
    let doc = success("damper-lab", &["decode", "--json"]);
    assert!(doc["gains"].is_null(), "no config, no gains: {doc}");
    refusal(
        "damper-lab",
        &["decode", "--json", "/nonexistent/bus.log"],
        2,
    );
    refusal(
        "damper-lab",
        &["decode", "--json", "--config", "/nonexistent/ecu.toml"],
        2,
    );
}

/// The same documents through `python3 -m json.tool`, as a shell script
/// would read them.
#[test]
fn python_reads_them() {
    let python = Command::new("python3").arg("--version").output();
    if python.is_err() {
        eprintln!("python3 is absent: skipped (scripts/setup installs it)");
        return;
    }
    for (name, args) in [
        (
            "damper-ecu",
            &[
                "--config",
                "config/damper-ecu.toml",
                "--check-config",
                "--json",
            ][..],
        ),
        (
            "damper-ecu",
            &["--config", "/nonexistent.toml", "--check-config", "--json"][..],
        ),
        ("damper-lab", &["sim", "--duration", "0.5", "--json"][..]),
        ("damper-lab", &["sim", "--duration", "-1", "--json"][..]),
    ] {
        let out = run(name, args);
        let mut tool = Command::new("python3")
            .args(["-m", "json.tool"])
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("python3");
        use std::io::Write;
        tool.stdin.take().unwrap().write_all(&out.stdout).unwrap();
        let done = tool.wait_with_output().unwrap();
        assert!(
            done.status.success(),
            "{name} {args:?}: json.tool: {}",
            String::from_utf8_lossy(&done.stderr)
        );
    }
}
