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

mod common;

use damper_ecu::files::gain::{AxleGains, GainSet};
use damper_ecu::model::full_car::Axle;
use damper_ecu::offline::decoded::FrameStatus;

/// The shipped per-axle gains (config/gain-axles.toml).
fn shipped_axle_gains() -> AxleGains {
    match GainSet::load(&Path::new(common::ROOT).join("config/gain-axles.toml")).unwrap() {
        GainSet::PerAxle(g) => *g,
        GainSet::Shared(_) => panic!("config/gain-axles.toml is not a per-axle file"),
    }
}

/// The shipped (packed) config with its `gain` the per-axle file `gains`,
/// written in `dir`.
fn per_axle_config(dir: &Path, gains: &Path) -> std::path::PathBuf {
    let text = common::shipped_config(
        "damper-ecu.toml",
        &[(
            &format!("gain = \"{}/config/gain.toml\"", common::ROOT),
            &format!("gain = \"{}\"", gains.display()),
        )],
    );
    common::write_config(dir, "ecu.toml", &text)
}

fn axle_of(corner: &str) -> Axle {
    if corner.starts_with('F') {
        Axle::Front
    } else {
        Axle::Rear
    }
}

/// `decode --config` with the shipped per-axle gains: the text listing
/// starts with the config, its DBC (the config's, not the built-in one) and
/// per corner the K it runs, the front gain at FL and FR and the rear one at
/// RL and RR, each with its file and table; then the frames follow.
#[test]
fn decode_with_a_config_lists_the_gain_each_corner_runs() {
    let dir = tempfile::tempdir().unwrap();
    let gains_path = Path::new(common::ROOT).join("config/gain-axles.toml");
    let config = per_axle_config(dir.path(), &gains_path);
    let log = dir.path().join("log");
    write_log(&log, 300, false);
    let out = common::run_within(
        LAB,
        [
            "decode",
            "--config",
            config.to_str().unwrap(),
            log.to_str().unwrap(),
        ],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(
        lines[0],
        format!(
            "config {}: controller semi_active, DBC {}/dbc/damper-packed.dbc",
            config.display(),
            common::ROOT
        )
    );
    let gains = shipped_axle_gains();
    assert_ne!(gains.front.k, gains.rear.k);
    for (i, corner) in ["FL", "FR", "RL", "RR"].iter().enumerate() {
        let axle = axle_of(corner);
        let k = gains.for_axle(axle).k;
        let line = lines[1 + i];
        assert!(
            line.starts_with(&format!(
                "  {corner}: K = [{}, {}] (synth) from ",
                k[0], k[1]
            )),
            "{corner}: {line}"
        );
        assert!(
            line.contains(&format!("gain-axles.toml [{}]", axle.name())),
            "{corner}: {line}"
        );
        assert!(
            line.contains(&format!(
                "the {} axle's corner of the full car",
                axle.name()
            )),
            "{corner}: {line}"
        );
    }
    // The frames follow the header, decoded through the config's DBC.
    assert!(lines[5].contains("LVDT_FRONT("), "{}", lines[5]);
    assert!(text.matches("DAMPER_CMD(").count() >= 90, "{text}");
}

/// `decode --config --json`: one JSON document on stdout, each corner's
/// gain as `--check-config --json` reports it (corner, K, file, table) and
/// the log's frames by verdict as the in-memory decoder counts them; the
/// header goes to stderr.
#[test]
fn decode_json_with_a_config_reports_each_corners_gain_and_the_verdicts() {
    let dir = tempfile::tempdir().unwrap();
    let gains_path = Path::new(common::ROOT).join("config/gain-axles.toml");
    let config = per_axle_config(dir.path(), &gains_path);
    let log = dir.path().join("log");
    write_log(&log, 20_000, true);
    let out = common::run_within(
        LAB,
        [
            "decode",
            "--json",
            "--config",
            config.to_str().unwrap(),
            log.to_str().unwrap(),
        ],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let doc = common::json(&out);
    assert_eq!(doc["config"], config.to_str().unwrap(), "{doc}");
    assert_eq!(
        doc["dbc"],
        format!("{}/dbc/damper-packed.dbc", common::ROOT),
        "{doc}"
    );
    assert_eq!(doc["controller"], "semi_active");
    let gains = shipped_axle_gains();
    let reported = doc["gains"].as_array().unwrap();
    assert_eq!(reported.len(), 4, "{doc}");
    for (g, corner) in reported.iter().zip(["FL", "FR", "RL", "RR"]) {
        let axle = axle_of(corner);
        assert_eq!(g["corner"], corner, "{g}");
        let k: Vec<f64> = g["k"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(k, gains.for_axle(axle).k, "{corner}");
        assert_eq!(g["file"], gains_path.to_str().unwrap(), "{g}");
        assert_eq!(g["table"], axle.name(), "{g}");
        assert_eq!(g["source"], "synth", "{g}");
    }
    // The verdicts are the in-memory decoder's.
    let bytes = std::fs::read(&log).unwrap();
    let (frames, errors) = damper_ecu::offline::candump::parse_log(&bytes);
    let decoded = damper_ecu::offline::decoded::decode_log(&packed_dbc(), &frames);
    assert_eq!(doc["frames"], frames.len(), "{doc}");
    assert_eq!(doc["lines_not_frames"], errors.len(), "{doc}");
    for status in [
        FrameStatus::Ok,
        FrameStatus::CrcError,
        FrameStatus::BadLength,
        FrameStatus::Unknown,
    ] {
        let n = decoded.rows.iter().filter(|r| r.status == status).count();
        assert!(n > 0, "{status:?}: the log holds every verdict");
        assert_eq!(doc["status"][status.name()], n, "{status:?}: {doc}");
    }
    assert_eq!(doc["missing_by_counters"], decoded.marked().1, "{doc}");
    assert!(decoded.marked().1 > 0);
    // The header, which the text listing starts with, is on stderr.
    assert!(
        stderr.contains(&format!(
            "FL: K = [{}, {}]",
            gains.front.k[0], gains.front.k[1]
        )),
        "{stderr}"
    );
}

/// A config the daemon would refuse is refused by decode too, exit 2 with
/// the loader's file, line and reason (here a per-axle file with its
/// tables swapped, on the config's `gain` line), also as the one JSON
/// document with --json; and --config with --dbc is refused.
#[test]
fn decode_refuses_a_bad_config_with_its_file_line_and_reason() {
    let dir = tempfile::tempdir().unwrap();
    let shipped = shipped_axle_gains();
    let swapped = GainSet::PerAxle(Box::new(AxleGains {
        front: shipped.rear.clone(),
        rear: shipped.front.clone(),
    }));
    let gains_path = dir.path().join("swapped.toml");
    std::fs::write(&gains_path, swapped.to_toml()).unwrap();
    let config = per_axle_config(dir.path(), &gains_path);
    let text = std::fs::read_to_string(&config).unwrap();
    let line = 1 + text.lines().position(|l| l.starts_with("gain = ")).unwrap();
    let log = dir.path().join("log");
    write_log(&log, 300, false);
    let (config_arg, log_arg) = (config.to_str().unwrap(), log.to_str().unwrap());
    let out = common::run_within(LAB, ["decode", "--config", config_arg, log_arg]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!("{}:{line}: gain: ", config.display())),
        "{stderr}"
    );
    assert!(
        stderr.contains("designed for the rear axle's corner"),
        "{stderr}"
    );
    assert!(out.stdout.is_empty(), "no listing for a refused config");

    let out = common::run_within(LAB, ["decode", "--json", "--config", config_arg, log_arg]);
    assert_eq!(out.status.code(), Some(2));
    let doc = common::json(&out);
    assert_eq!(doc["exit"], 2, "{doc}");
    assert!(
        doc["error"]
            .as_str()
            .unwrap()
            .contains(&format!("{}:{line}: gain: ", config.display())),
        "{doc}"
    );

    let out = common::run_within(
        LAB,
        [
            "decode",
            "--config",
            config_arg,
            "--dbc",
            "dbc/damper.dbc",
            log_arg,
        ],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("--config") && stderr.contains("--dbc"),
        "{stderr}"
    );
}
