//! The refusal corpus of issue #15, replayed: every input that ever got past
//! the checks (or crashed the daemon) is a file in `tests/corpus/`, a shipped
//! config (or the vehicle, gain or DBC file it names) with one change, and
//! `tests/corpus/manifest.toml` says what the refusal must say. Each one goes
//! through `damper-ecu --check-config` as a user would run it: exit 2 (never
//! 101, the panic status), and stderr in the `file:line: key: reason` form
//! pointing at the changed line. A new failing input is a new file and a
//! manifest entry, never a code-only fix.

mod common;

use common::run_within;
use std::path::Path;

const ECU: &str = env!("CARGO_BIN_EXE_damper-ecu");

fn corpus() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/corpus"))
}

fn manifest() -> toml::Table {
    let text = std::fs::read_to_string(corpus().join("manifest.toml")).unwrap();
    toml::from_str(&text).expect("the manifest is TOML")
}

fn field<'a>(case: &'a toml::Value, key: &str) -> &'a str {
    case.get(key)
        .and_then(|v| v.as_str())
        .unwrap_or_else(|| panic!("manifest entry without {key}: {case:?}"))
}

/// Every `[[refuse]]` entry: exit 2 and `file:line: key: ...reason...`.
#[test]
fn every_input_that_ever_failed_is_refused_with_its_file_line_key_and_reason() {
    let manifest = manifest();
    let cases = manifest["refuse"].as_array().expect("[[refuse]] entries");
    let mut failures = Vec::new();
    for case in cases {
        let config = corpus().join(field(case, "config"));
        let named = corpus().join(field(case, "file"));
        let line = case["line"].as_integer().expect("a line");
        let (key, reason) = (field(case, "key"), field(case, "reason"));
        let out = run_within(
            ECU,
            [Path::new("--check-config"), Path::new("--config"), &config],
        );
        let stderr = String::from_utf8_lossy(&out.stderr);
        let location = format!("{}:{line}: {key}: ", named.display());
        let reason_given = stderr
            .find(&location)
            .and_then(|at| stderr[at + location.len()..].lines().next())
            .is_some_and(|r| r.contains(reason));
        // Every case is run and every failure reported, not only the first.
        if out.status.code() != Some(2) {
            failures.push(format!(
                "{}: exit {:?}, not 2: {stderr}",
                field(case, "config"),
                out.status
            ));
        } else if !stderr.contains(&location) {
            failures.push(format!(
                "{}: stderr does not name `{location}`: {stderr}",
                field(case, "config")
            ));
        } else if !reason_given {
            failures.push(format!(
                "{}: reason without `{reason}`: {stderr}",
                field(case, "config")
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
    // The corpus cannot shrink silently: the inputs are all here.
    assert!(cases.len() >= 33, "only {} refusal cases", cases.len());
    eprintln!(
        "{} corpus inputs refused with file:line: key: reason",
        cases.len()
    );
}

/// Every `[[accept]]` entry: the edge cases that are valid stay valid.
#[test]
fn the_edge_cases_that_are_valid_are_accepted() {
    let manifest = manifest();
    let cases = manifest["accept"].as_array().expect("[[accept]] entries");
    for case in cases {
        let config = corpus().join(field(case, "config"));
        let out = run_within(
            ECU,
            [Path::new("--check-config"), Path::new("--config"), &config],
        );
        assert_eq!(
            out.status.code(),
            Some(0),
            "{} ({}): {}",
            field(case, "config"),
            field(case, "what"),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    assert!(cases.len() >= 4, "only {} accepted cases", cases.len());
}

/// Every file in the corpus directory is used by the manifest, so a case
/// cannot be added as a file and forgotten.
#[test]
fn every_corpus_file_is_in_the_manifest() {
    let manifest = std::fs::read_to_string(corpus().join("manifest.toml")).unwrap();
    let configs: String = std::fs::read_dir(corpus())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".toml") && n != "manifest.toml")
        .map(|n| std::fs::read_to_string(corpus().join(&n)).unwrap() + &n)
        .collect();
    for entry in std::fs::read_dir(corpus()).unwrap() {
        let name = entry.unwrap().file_name().to_string_lossy().into_owned();
        if name == "manifest.toml" {
            continue;
        }
        assert!(
            manifest.contains(&format!("\"{name}\"")) || configs.contains(&format!("\"{name}\"")),
            "{name} is in tests/corpus/ but neither the manifest nor a corpus config names it"
        );
    }
}

/// The library's errors carry their kind, so a caller (SIGHUP reload, a
/// tool) can act on what went wrong without parsing the message.
#[test]
fn file_errors_carry_their_kind() {
    use damper_ecu::files::config::LoadedConfig;
    use damper_ecu::files::error::FileErrorKind;
    let shipped = corpus().join("shipped-per-corner.toml");
    let text = std::fs::read_to_string(&shipped).unwrap();
    let dir = tempfile::tempdir().unwrap();
    // The corpus's relative paths made absolute, so edited copies load
    // from a temporary directory.
    let root = env!("CARGO_MANIFEST_DIR");
    let text = text.replace("\"../../", &format!("\"{root}/"));
    let load = |name: &str, edited: &str| {
        let path = dir.path().join(name);
        std::fs::write(&path, edited).unwrap();
        (LoadedConfig::load(&path).unwrap_err(), path)
    };
    let (err, path) = load(
        "syntax.toml",
        &text.replacen("period_ms = 1.0", "period_ms = = 1.0", 1),
    );
    assert_eq!(err.kind, FileErrorKind::Syntax, "{err}");
    assert_eq!(err.path, path);
    assert!(err.line.is_some(), "{err}");

    let (err, _) = load(
        "missing.toml",
        &text.replacen(
            "command_message = \"DAMPER_CMD_FL\"",
            "command_message = \"DAMPER_CMD_FL\"\nsetpoint_signal = \"NoSuchSignal\"",
            1,
        ),
    );
    assert_eq!(err.kind, FileErrorKind::Missing, "{err}");
    assert!(err.to_string().contains("NoSuchSignal"), "{err}");

    let (err, _) = load(
        "unreadable.toml",
        &text.replacen("vehicle = \"", "vehicle = \"/nonexistent/", 1),
    );
    assert_eq!(err.kind, FileErrorKind::Io, "{err}");
    assert!(err.path.starts_with("/nonexistent"), "{err}");

    let (err, _) = load(
        "invalid.toml",
        &text.replacen("period_ms = 1.0", "period_ms = nan", 1),
    );
    assert_eq!(err.kind, FileErrorKind::Invalid, "{err}");
    assert_eq!(err.key.as_deref(), Some("timing.period_ms"), "{err}");
}
