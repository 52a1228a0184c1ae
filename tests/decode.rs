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

use damper_ecu::core::contract::{CommandLayout, LvdtLayout, Mode};
use damper_ecu::files::dbc::Database;
use std::io::Write;
use std::path::Path;

const LAB: &str = env!("CARGO_BIN_EXE_damper-lab");

fn packed_dbc() -> Database {
    Database::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("dbc/damper-packed.dbc")).unwrap()
}

/// A `candump -L` log of the packed layout, `lines` long: per millisecond
/// LVDT_FRONT, LVDT_REAR and DAMPER_CMD with valid CRCs and counters, one
/// frame in 997 with a wrong CRC, one period in 5 003 lost, and, with
/// `noise`, lines that are not frames, unknown ids and wrong lengths.
fn write_log(path: &Path, lines: usize, noise: bool) {
    let db = packed_dbc();
    let lvdt = |m: &str, c: &str| {
        LvdtLayout::from_dbc(
            &db,
            m,
            &format!("Deflection_{c}"),
            Some(&format!("DeflectionRate_{c}")),
        )
        .unwrap()
    };
    let axles = [
        (lvdt("LVDT_FRONT", "FL"), lvdt("LVDT_FRONT", "FR")),
        (lvdt("LVDT_REAR", "RL"), lvdt("LVDT_REAR", "RR")),
    ];
    let commands: Vec<CommandLayout> = ["FL", "FR", "RL", "RR"]
        .iter()
        .map(|c| {
            CommandLayout::from_dbc(
                &db,
                "DAMPER_CMD",
                &format!("CurrentSetpoint_{c}"),
                &format!("Mode_{c}"),
            )
            .unwrap()
        })
        .collect();
    let mut out = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let (mut written, mut period, mut frame_no) = (0, 0u64, 0u64);
    let hex = |d: &[u8]| d.iter().map(|b| format!("{b:02X}")).collect::<String>();
    while written < lines {
        let t = 1_700_000_000.0 + period as f64 * 1e-3;
        let phase = period as f64 * std::f64::consts::TAU / 1600.0;
        let counter = (period % 16) as u8;
        let mut frames: Vec<(u32, Vec<u8>)> = Vec::new();
        if period % 5003 != 5002 {
            for (left, right) in &axles {
                let mut data = vec![0u8; 8];
                left.write_signals(0.03 * phase.sin(), 0.1 * phase.cos(), &mut data);
                right.write_signals(-0.03 * phase.sin(), -0.1 * phase.cos(), &mut data);
                left.seal(counter, &mut data);
                frames.push((left.id, data));
            }
            let mut data = vec![0u8; 8];
            for (i, c) in commands.iter().enumerate() {
                let mode = if period % 700 < 50 {
                    Mode::FailSafe
                } else {
                    Mode::SemiActive
                };
                c.write_signals(0.9 + 0.8 * (phase + i as f64).sin(), mode, &mut data);
            }
            commands[0].seal(counter, &mut data);
            frames.push((commands[0].id, data));
        }
        for (id, mut data) in frames {
            frame_no += 1;
            if frame_no % 997 == 0 {
                data[7] ^= 0x5A;
            }
            writeln!(out, "({t:.6}) vcan0 {id:03X}#{}", hex(&data)).unwrap();
            written += 1;
        }
        if noise && period % 101 == 7 {
            writeln!(out, "not a frame {period}").unwrap();
            writeln!(out, "({t:.6}) vcan0 7A0#0102").unwrap();
            writeln!(out, "({t:.6}) vcan0 100#0102").unwrap();
            writeln!(out, "({t:.6}) vcan0 18DAF110#00").unwrap();
            writeln!(out).unwrap();
            written += 5;
        }
        period += 1;
    }
    out.flush().unwrap();
}

/// Runs `damper-lab args...` to its end: exit status and its peak resident
/// memory (kB), as the kernel counts it for that one child (wait4).
#[allow(clippy::zombie_processes)] // reaped by wait4, not by Child::wait
fn peak_rss_kb(args: &[&str]) -> (std::process::ExitStatus, i64) {
    use std::os::unix::process::ExitStatusExt;
    let child = Command::new(LAB)
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut status = 0;
    // SAFETY: wait4 on our own child's pid with valid pointers to locals;
    // the child is reaped here and its `Child` handle is not waited on again.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let pid = unsafe { libc::wait4(child.id() as libc::pid_t, &mut status, 0, &mut usage) };
    assert_eq!(pid, child.id() as libc::pid_t);
    (std::process::ExitStatus::from_raw(status), usage.ru_maxrss)
}

/// `decode` holds a line at a time (and with --plot the series reduced to
/// the figure's width): ten times the log is not more memory. The log
/// held in memory, as decode once did, is ~180 bytes a frame: 80 MB more
/// here.
#[test]
fn decode_memory_does_not_grow_with_the_log() {
    let dir = tempfile::tempdir().unwrap();
    let (small, big) = (dir.path().join("small.log"), dir.path().join("big.log"));
    write_log(&small, 50_000, false);
    write_log(&big, 500_000, false);
    let csv = dir.path().join("out.csv");
    let png = dir.path().join("out.png");
    for mode in [
        vec![],
        vec!["--csv", csv.to_str().unwrap()],
        vec!["--plot", png.to_str().unwrap()],
    ] {
        let peak = |log: &Path| {
            let mut args = vec!["decode"];
            args.extend(&mode);
            args.push(log.to_str().unwrap());
            let (status, kb) = peak_rss_kb(&args);
            assert!(status.success(), "{args:?}: {status:?}");
            kb
        };
        let (small_kb, big_kb) = (peak(&small), peak(&big));
        eprintln!("decode {mode:?}: peak RSS {small_kb} kB for 5e4 lines, {big_kb} kB for 5e5");
        assert!(
            big_kb < small_kb + small_kb / 4 + 2048,
            "{mode:?}: {small_kb} kB for 50 000 lines, {big_kb} kB for 500 000"
        );
    }
}

/// The CSV that decode streams is the one the in-memory decoder writes,
/// byte for byte, on a log with every kind of line; and from standard input
/// the same again.
#[test]
fn the_streamed_csv_is_the_in_memory_one() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("mixed.log");
    write_log(&log, 20_000, true);
    let bytes = std::fs::read(&log).unwrap();
    let (frames, errors) = damper_ecu::offline::candump::parse_log(&bytes);
    assert!(errors.len() > 30, "{}", errors.len());
    let mut expected = Vec::new();
    damper_ecu::offline::decoded::decode_log(&packed_dbc(), &frames)
        .write_csv(&mut expected)
        .unwrap();
    let csv = dir.path().join("out.csv");
    let out = Command::new(LAB)
        .args(["decode", "--dbc", "dbc/damper-packed.dbc", "--csv"])
        .arg(&csv)
        .arg(&log)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(std::fs::read(&csv).unwrap() == expected, "the CSV differs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        stderr.matches("not a candump frame").count(),
        errors.len(),
        "{stderr}"
    );
    let piped = Command::new(LAB)
        .args(["decode", "--csv"])
        .arg(&csv)
        .stdin(std::fs::File::open(&log).unwrap())
        .output()
        .unwrap();
    assert!(piped.status.success());
    assert!(
        std::fs::read(&csv).unwrap() == expected,
        "the CSV of standard input differs"
    );
}

/// Well-formed XML as far as an SVG needs: every element closed in order,
/// one `<svg>` root.
fn assert_well_formed_svg(text: &str) {
    assert!(
        text.trim_start().starts_with("<svg"),
        "{}",
        &text[..text.len().min(200)]
    );
    let mut open: Vec<&str> = Vec::new();
    let mut rest = text;
    while let Some(at) = rest.find('<') {
        let end = rest[at..].find('>').expect("an unclosed tag") + at;
        let tag = &rest[at + 1..end];
        rest = &rest[end + 1..];
        if tag.starts_with('?') || tag.starts_with('!') {
            continue;
        }
        if let Some(name) = tag.strip_prefix('/') {
            assert_eq!(
                open.pop(),
                Some(name.trim()),
                "</{name}> closes another element"
            );
        } else if !tag.ends_with('/') {
            open.push(tag.split_whitespace().next().unwrap_or(""));
        }
        if open.is_empty() {
            assert!(rest.trim().is_empty(), "text after the root element");
        }
    }
    assert!(open.is_empty(), "unclosed: {open:?}");
}

/// `--plot x.svg` writes an SVG with its text (titles, axes) in it, for
/// decode and for sim.
#[test]
fn plots_as_svg_are_written_with_their_text() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("log");
    write_log(&log, 3_000, false);
    let decoded = dir.path().join("decoded.svg");
    let simulated = dir.path().join("sim.svg");
    for (args, title) in [
        (
            vec![
                "decode",
                "--plot",
                decoded.to_str().unwrap(),
                log.to_str().unwrap(),
            ],
            "candump log through the DBC",
        ),
        (
            vec!["sim", "--plot", simulated.to_str().unwrap()],
            "Vertical acceleration",
        ),
    ] {
        let out = Command::new(LAB).args(&args).output().unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let svg = std::fs::read_to_string(args[2]).unwrap();
        assert_well_formed_svg(&svg);
        assert!(svg.contains("<text"), "{args:?}: no text");
        assert!(svg.contains(title), "{args:?}: no `{title}`");
        assert!(svg.contains("t [s]"), "{args:?}: no axis label");
    }
}
