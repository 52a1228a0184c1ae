//! The man pages and completions generated from the clap definitions
//! (`--generate-man DIR`, feature `man`): every page renders with `man -l`
//! and has the sections a user looks for.

use std::path::{Path, PathBuf};
use std::process::Command;

fn generate(bin: &str, dir: &Path) {
    let out = Command::new(bin)
        .arg("--generate-man")
        .arg(dir)
        .output()
        .expect("running the binary");
    assert!(
        out.status.success(),
        "{bin}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn man_available() -> bool {
    Command::new("man")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
}

/// The page as `man -l` renders it (plain text: stdout is not a terminal).
fn render(page: &Path) -> String {
    let out = Command::new("man")
        .arg("-l")
        .arg(page)
        .env("MANWIDTH", "100")
        .env("MAN_KEEP_FORMATTING", "")
        .output()
        .expect("man");
    assert!(
        out.status.success(),
        "man -l {}: {}",
        page.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn has_section(text: &str, section: &str) -> bool {
    text.lines().any(|l| l.trim_end() == section)
}

struct Tool {
    bin: &'static str,
    name: &'static str,
    section: &'static str,
    subcommands: &'static [&'static str],
}

const TOOLS: &[Tool] = &[
    Tool {
        bin: env!("CARGO_BIN_EXE_damper-ecu"),
        name: "damper-ecu",
        section: "8",
        subcommands: &[],
    },
    Tool {
        bin: env!("CARGO_BIN_EXE_damper-plant"),
        name: "damper-plant",
        section: "1",
        subcommands: &[],
    },
    Tool {
        bin: env!("CARGO_BIN_EXE_damper-probe"),
        name: "damper-probe",
        section: "1",
        subcommands: &[
            "echo",
            "gateway-rule",
            "latency",
            "rate",
            "paced",
            "frame-path",
        ],
    },
    Tool {
        bin: env!("CARGO_BIN_EXE_damper-lab"),
        name: "damper-lab",
        section: "1",
        subcommands: &[
            "sim",
            "reproduce",
            "synth",
            "analyze",
            "rig",
            "fit",
            "decode",
            "budget",
            "evaluate",
        ],
    },
];

#[test]
fn every_page_and_completion_is_written() {
    let dir = tempfile::tempdir().unwrap();
    for t in TOOLS {
        generate(t.bin, dir.path());
        let mut files: Vec<PathBuf> = vec![
            dir.path().join(format!("{}.{}", t.name, t.section)),
            dir.path().join(format!("{}.bash", t.name)),
            dir.path().join(format!("_{}", t.name)),
            dir.path().join(format!("{}.fish", t.name)),
        ];
        files.extend(
            t.subcommands
                .iter()
                .map(|s| dir.path().join(format!("{}-{s}.{}", t.name, t.section))),
        );
        for f in &files {
            let len = std::fs::metadata(f).map(|m| m.len()).unwrap_or(0);
            assert!(len > 0, "{}: missing or empty", f.display());
        }
        let bash = Command::new("bash")
            .arg("-n")
            .arg(dir.path().join(format!("{}.bash", t.name)))
            .output()
            .expect("bash");
        assert!(
            bash.status.success(),
            "{}: {}",
            t.name,
            String::from_utf8_lossy(&bash.stderr)
        );
        let bash_text =
            std::fs::read_to_string(dir.path().join(format!("{}.bash", t.name))).unwrap();
        assert!(
            bash_text.contains(&format!("complete -F _{}", t.name.replace('-', "__")))
                || bash_text.contains(t.name),
            "{}: the bash completion does not name the binary",
            t.name
        );
    }
}

#[test]
fn pages_render_with_their_sections() {
    if !man_available() {
        eprintln!("man is absent: skipped (scripts/setup installs man-db)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    for t in TOOLS {
        generate(t.bin, dir.path());
        let page = dir.path().join(format!("{}.{}", t.name, t.section));
        let text = render(&page);
        for s in ["NAME", "SYNOPSIS", "DESCRIPTION", "OPTIONS", "EXIT STATUS"] {
            assert!(
                has_section(&text, s),
                "{}({}): no {s} section:\n{text}",
                t.name,
                t.section
            );
        }
        assert!(
            text.lines()
                .next()
                .unwrap_or_default()
                .contains(&format!("{}({})", t.name, t.section)),
            "{}: header:\n{text}",
            t.name
        );
        for sub in t.subcommands {
            let page = dir.path().join(format!("{}-{sub}.{}", t.name, t.section));
            let text = render(&page);
            for s in ["NAME", "SYNOPSIS", "OPTIONS", "EXIT STATUS"] {
                assert!(
                    has_section(&text, s),
                    "{}-{sub}: no {s} section:\n{text}",
                    t.name
                );
            }
            // Justified text: compare with the spaces collapsed.
            let flat = text.split_whitespace().collect::<Vec<_>>().join(" ");
            assert!(
                flat.contains(&format!("SYNOPSIS {} {sub}", t.name)),
                "{}-{sub}: synopsis:\n{text}",
                t.name
            );
        }
    }
    let text = render(&dir.path().join("damper-ecu.8"));
    for s in ["SIGNALS", "FILES"] {
        assert!(
            has_section(&text, s),
            "damper-ecu(8): no {s} section:\n{text}"
        );
    }
    for needle in [
        "SIGHUP",
        "SIGTERM, SIGINT",
        "/etc/damper-ecu/damper-ecu.toml",
        "/etc/damper-ecu/gain.toml",
        "--check-config",
    ] {
        assert!(text.contains(needle), "damper-ecu(8): no {needle}:\n{text}");
    }
    // The three exit codes with their meanings.
    let exit = text.split("EXIT STATUS").nth(1).unwrap_or_default();
    for (code, word) in [
        ("0", "SIGTERM"),
        ("1", "failure"),
        ("2", "Invalid configuration"),
    ] {
        assert!(
            exit.lines().any(|l| l.trim_start().starts_with(code))
                && exit
                    .split_whitespace()
                    .collect::<Vec<_>>()
                    .join(" ")
                    .contains(word),
            "damper-ecu(8): exit status {code}:\n{exit}"
        );
    }
}
