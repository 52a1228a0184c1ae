//! Property and fuzz tests of what the daemon takes in: frames and files.
//!
//! Frames: 10 000 proptest cases of 1 000 frames each through the ECU core,
//! 10⁷ frames in all (counted and asserted): valid frames with random
//! counters and values at the extremes, random ids on and near the LVDT ids
//! with every length 0–64, and error frames with random classes; now and
//! then a gap of several LVDT timeouts, and 1 frame in 20 received up to
//! 10 ms before it is handled (the stale path). What must hold after every
//! frame: no panic, every frame out decodes with its CRC, no current outside
//! `[limits]`, no NaN, no semi-active answer to a stale frame, and the
//! counters (per corner, unknown ids, error frames, commands) add up to what
//! went in and came out.
//!
//! Files: every numeric key of the three shipped configs (per-corner,
//! packed, CAN FD) and of the vehicle and gain files, and every element of
//! every numeric array, set to NaN, ±inf and a string (each must be refused:
//! exit 2 at its file and line) and to 0, −1, 1e300, 1e-300 and 2³² (valid
//! for some keys: accepted or refused, never a panic or a hang); random byte
//! mutations of all of them and of the three DBCs: the loader returns a
//! value or an error, never panics.
//!
//! proptest keeps every failing input it ever finds in
//! `tests/fuzz.regressions` and replays it first on every run; inputs found
//! by hand are in the refusal corpus, `tests/corpus/` (`tests/corpus.rs`).

mod common;

use damper_ecu::core::contract::{Mode, Setpoint};
use damper_ecu::core::ecu::{Ecu, EcuSettings};
use damper_ecu::files::config::LoadedConfig;
use proptest::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

fn shipped_settings() -> EcuSettings {
    LoadedConfig::load(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/damper-ecu-per-corner.toml"
    )))
    .unwrap()
    .settings
}

/// One frame in: the frame and how time moved before it.
#[derive(Debug, Clone)]
struct Event {
    frame: Frame,
    /// Extra time before this frame (besides the case's step): now and then
    /// a gap of several LVDT timeouts, so corners time out and recover.
    gap_us: u64,
    /// Received this much before it is handled (`None`: at once). Some are
    /// older than the LVDT timeout: the stale path of `on_frame_received`.
    age_us: Option<u64>,
}

/// What one event puts on the core's input.
#[derive(Debug, Clone)]
enum Frame {
    /// A valid LVDT frame of corner `corner % n` with this counter step and values.
    Valid {
        corner: u8,
        counter_step: u8,
        deflection_m: f64,
        rate_mps: f64,
    },
    /// Any payload on an id on or near an LVDT id (or anywhere).
    Raw { id: u32, payload: Vec<u8> },
    /// An error frame with random class bits and data.
    Error { class: u32, data: [u8; 8] },
}

fn extreme() -> impl Strategy<Value = f64> {
    prop_oneof![
        -0.4f64..0.4,
        Just(0.0),
        Just(0.15),
        Just(-0.15),
        Just(0.32767),
        Just(-0.32768),
        Just(3.2767),
        Just(-3.2768),
        Just(f64::MAX),
        Just(f64::MIN),
    ]
}

fn frame() -> impl Strategy<Value = Frame> {
    prop_oneof![
        6 => (any::<u8>(), prop_oneof![Just(1u8), Just(1), Just(1), 0u8..16], extreme(), extreme())
            .prop_map(|(corner, counter_step, deflection_m, rate_mps)| Frame::Valid { corner, counter_step, deflection_m, rate_mps }),
        2 => (prop_oneof![0x10Eu32..0x126, 0u32..0x800, any::<u32>()], prop::collection::vec(any::<u8>(), 0..=64))
            .prop_map(|(id, payload)| Frame::Raw { id, payload }),
        1 => (any::<u32>(), any::<[u8; 8]>()).prop_map(|(class, data)| Frame::Error { class, data }),
    ]
}

fn event() -> impl Strategy<Value = Event> {
    // Gap and age from one random word (cheaper to generate than two more
    // strategies per frame, which matters at 10⁷ frames): 1 frame in 21
    // after a gap of up to 20 ms; 1 in 20 received up to 10 ms before it is
    // handled (the shipped LVDT timeout is 3 ms).
    (frame(), any::<u32>()).prop_map(|(frame, r)| Event {
        frame,
        gap_us: if r % 21 == 0 {
            u64::from(r >> 8) % 20_000
        } else {
            0
        },
        age_us: ((r >> 5) % 20 == 0).then_some(u64::from(r >> 12) % 10_000),
    })
}

/// Checks every frame the core sent; returns the number of command frames
/// and of those that were semi-active.
fn check_out(settings: &EcuSettings, out: &damper_ecu::core::ecu::Outgoing) -> (u64, u64) {
    let (mut commands, mut semi_active) = (0, 0);
    for (id, data) in out.iter() {
        if let Some(c) = settings.corners.iter().find(|c| c.command.id == id) {
            // A mode outside the `Mode` table does not decode.
            let Setpoint {
                current_a: current,
                mode,
                ..
            } = c
                .command
                .decode(data)
                .expect("every command frame has a valid CRC and mode");
            assert!(current.is_finite(), "NaN on the bus");
            assert!(
                current >= settings.min_current_a - 1e-9
                    && current <= settings.max_current_a + 1e-9,
                "current {current} A outside [{}, {}]",
                settings.min_current_a,
                settings.max_current_a
            );
            commands += 1;
            semi_active += u64::from(mode == Mode::SemiActive);
        } else {
            let status = settings.status.expect("only commands and status go out");
            assert_eq!(id, status.id, "unexpected id {id:#X} sent");
        }
    }
    (commands, semi_active)
}

/// Frames per case and cases per run: 10⁷ frames (data and error) in all.
const FRAMES_PER_CASE: usize = 1_000;
const FRAME_CASES: u32 = 10_000;

/// What the frame fuzz put in, summed over every case it ran.
#[derive(Default)]
struct FrameTally {
    data_frames: AtomicU64,
    error_frames: AtomicU64,
    stale_frames: AtomicU64,
}

/// 10⁷ random frames through the ECU core, each case a fresh core; the
/// total is counted and asserted, so a smaller run cannot pass for this one.
#[test]
fn ten_million_frames_never_leave_the_limits() {
    let started = std::time::Instant::now();
    let settings = shipped_settings();
    let config = ProptestConfig {
        cases: FRAME_CASES,
        source_file: Some(file!()),
        failure_persistence: Some(Box::new(
            proptest::test_runner::FileFailurePersistence::WithSource("regressions"),
        )),
        ..ProptestConfig::default()
    };
    let tally = FrameTally::default();
    let mut runner = proptest::test_runner::TestRunner::new(config);
    let strategy = (prop::collection::vec(event(), FRAMES_PER_CASE), 1u64..2000);
    let result = runner.run(&strategy, |(events, dt_us)| {
        frame_case(&settings, &events, dt_us, &tally)
    });
    if let Err(e) = result {
        panic!("{e}");
    }
    let data = tally.data_frames.load(Ordering::Relaxed);
    let errors = tally.error_frames.load(Ordering::Relaxed);
    let stale = tally.stale_frames.load(Ordering::Relaxed);
    assert!(
        data + errors >= 10_000_000,
        "only {} frames went through the core",
        data + errors
    );
    assert!(stale >= 100_000, "only {stale} frames were stale");
    eprintln!(
        "{} frames through the core ({data} data, {errors} error, {stale} of the data older than the LVDT timeout) in {:.1} s",
        data + errors,
        started.elapsed().as_secs_f64()
    );
}

fn frame_case(
    settings: &EcuSettings,
    events: &[Event],
    dt_us: u64,
    tally: &FrameTally,
) -> Result<(), TestCaseError> {
    let n = settings.corners.len();
    let mut ecu = Ecu::new(settings.clone(), Duration::ZERO);
    let mut counters = [0u8; 4];
    let mut now = Duration::ZERO;
    let (mut corner_frames, mut unknown, mut commands, mut error_frames) = (0u64, 0u64, 0u64, 0u64);
    let (mut data_frames, mut stale_frames) = (0u64, 0u64);
    for e in events {
        now += Duration::from_micros(dt_us + e.gap_us);
        // Received `age` before now; at least one LVDT timeout old is stale.
        let age = Duration::from_micros(e.age_us.unwrap_or(0)).min(now);
        let received_at = now - age;
        let stale = age >= settings.lvdt_timeout;
        let (sent, semi_active) = match &e.frame {
            Frame::Valid {
                corner,
                counter_step,
                deflection_m,
                rate_mps,
            } => {
                let k = *corner as usize % n;
                counters[k] = counters[k].wrapping_add(*counter_step) & 0xF;
                let lvdt = settings.corners[k].lvdt;
                corner_frames += 1;
                data_frames += 1;
                let data = lvdt.encode(*deflection_m, *rate_mps, counters[k]);
                check_out(
                    settings,
                    &ecu.on_frame_received(now, received_at, lvdt.id, data.payload()),
                )
            }
            Frame::Raw { id, payload } => {
                if settings.corners.iter().any(|c| c.lvdt.id == *id) {
                    corner_frames += 1;
                } else {
                    unknown += 1;
                }
                data_frames += 1;
                check_out(
                    settings,
                    &ecu.on_frame_received(now, received_at, *id, payload),
                )
            }
            Frame::Error { class, data } => {
                error_frames += 1;
                // No interface to reopen here: what the core does on the
                // restart after bus-off is all this checks.
                let _ = ecu.on_error_frame(now, *class, data);
                (0, 0)
            }
        };
        commands += sent;
        if stale && !matches!(e.frame, Frame::Error { .. }) {
            stale_frames += 1;
            prop_assert_eq!(semi_active, 0, "a stale frame answered semi-actively");
        }
        let (sent, _) = check_out(settings, &ecu.on_timer(now));
        commands += sent;
    }
    commands += check_out(settings, &ecu.fail_safe_all()).0;
    // The counters add up to what went in and what came out.
    let mut checked = 0;
    let mut sent = 0;
    for (_, _, s) in ecu.corner_stats() {
        checked += s.frames_ok
            + s.repeated
            + s.wrong_sequence
            + s.wrong_crc
            + s.bad_length
            + s.implausible
            + s.stale;
        sent += s.setpoints_sent + s.fail_safe_sent;
    }
    prop_assert_eq!(checked, corner_frames);
    prop_assert_eq!(ecu.stats().unknown_frames, unknown);
    prop_assert_eq!(sent, commands);
    prop_assert_eq!(ecu.error_frames(), error_frames);
    prop_assert_eq!(data_frames + error_frames, events.len() as u64);
    tally.data_frames.fetch_add(data_frames, Ordering::Relaxed);
    tally
        .error_frames
        .fetch_add(error_frames, Ordering::Relaxed);
    tally
        .stale_frames
        .fetch_add(stale_frames, Ordering::Relaxed);
    Ok(())
}

// ---- files ----

/// The shipped files copied into a scratch tree: the three daemon configs
/// and the vehicle and gain files they name.
const FILES: [&str; 5] = [
    "damper-ecu-per-corner.toml",
    "damper-ecu.toml",
    "damper-ecu-fd.toml",
    "vehicle.toml",
    "gain.toml",
];
/// The daemon configs, each loaded with its own edits: per-corner (no
/// `[bus]`), packed (`[bus] bitrate`, `max_load`, `command_holdoff_periods`)
/// and CAN FD (`data_bitrate`).
const CONFIGS: [&str; 3] = [
    "damper-ecu-per-corner.toml",
    "damper-ecu.toml",
    "damper-ecu-fd.toml",
];
const DBCS: [&str; 3] = ["damper.dbc", "damper-packed.dbc", "damper-fd.dbc"];
/// Never a number any key can take: each must be refused, for every key.
const REFUSED_VALUES: [&str; 4] = ["nan", "inf", "-inf", "\"x\""];
/// Valid for some keys (0 A, a zero hold-off), refused by others; never a
/// panic or a hang.
const EDGE_VALUES: [&str; 5] = ["0", "-1", "1e300", "1e-300", "4294967296"];

/// A copy of config/ and dbc/ in a temporary directory, with the config's
/// relative paths still right.
fn scratch() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    std::fs::create_dir(dir.path().join("config")).unwrap();
    std::fs::create_dir(dir.path().join("dbc")).unwrap();
    for f in FILES {
        std::fs::copy(
            root.join("config").join(f),
            dir.path().join("config").join(f),
        )
        .unwrap();
    }
    for f in DBCS {
        std::fs::copy(root.join("dbc").join(f), dir.path().join("dbc").join(f)).unwrap();
    }
    let config = dir.path().join("config/damper-ecu-per-corner.toml");
    (dir, config)
}

/// Every `key = <number>` line (numbers and arrays of numbers) of a TOML text.
fn numeric_lines(text: &str) -> Vec<usize> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| {
            let l = l.trim();
            !l.starts_with('#')
                && l.split_once('=').is_some_and(|(_, v)| {
                    let v = v.trim().trim_start_matches('[').trim_start_matches('-');
                    v.starts_with(|c: char| c.is_ascii_digit())
                })
        })
        .map(|(i, _)| i)
        .collect()
}

/// The number of elements of `key = [a, b, ...]` on this line, or `None`
/// for a scalar.
fn array_len(line: &str) -> Option<usize> {
    let value = line.split_once('=')?.1.trim();
    let inner = value.strip_prefix('[')?.split(']').next()?;
    Some(inner.split(',').filter(|e| !e.trim().is_empty()).count())
}

/// `text` with the value on line `index` replaced by `value`; for an array,
/// `element` picks the element replaced (so a NaN gets past TOML's type
/// check into `K`), `None` the whole array.
fn with_value(text: &str, index: usize, element: Option<usize>, value: &str) -> String {
    text.lines()
        .enumerate()
        .map(|(i, l)| {
            if i != index {
                return l.to_string();
            }
            let (key, rest) = l.split_once('=').unwrap();
            match element {
                None => format!("{key}= {value}"),
                Some(e) => {
                    let inner = rest.trim().trim_start_matches('[');
                    let inner = inner.split(']').next().unwrap();
                    let mut items: Vec<String> =
                        inner.split(',').map(|s| s.trim().to_string()).collect();
                    items[e] = value.to_string();
                    format!("{key}= [{}]", items.join(", "))
                }
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// One bad value in one file: which config loads it, which file and line
/// is edited, and whether it must be refused.
struct BadValue {
    config: &'static str,
    file: &'static str,
    line: usize,
    element: Option<usize>,
    value: &'static str,
    must_refuse: bool,
}

/// Every numeric key (and every element of every numeric array) of the
/// three configs, and of the vehicle and gain files through the per-corner
/// config, set to every bad value.
fn bad_values(dir: &Path) -> Vec<BadValue> {
    let mut out = Vec::new();
    let edits = CONFIGS.iter().map(|c| (*c, *c)).chain([
        ("damper-ecu-per-corner.toml", "vehicle.toml"),
        ("damper-ecu-per-corner.toml", "gain.toml"),
    ]);
    for (config, file) in edits {
        let text = std::fs::read_to_string(dir.join("config").join(file)).unwrap();
        for line in numeric_lines(&text) {
            let l = text.lines().nth(line).unwrap();
            let elements: Vec<Option<usize>> = std::iter::once(None)
                .chain((0..array_len(l).unwrap_or(0)).map(Some))
                .collect();
            for element in elements {
                for (values, must_refuse) in
                    [(&REFUSED_VALUES[..], true), (&EDGE_VALUES[..], false)]
                {
                    for value in values {
                        out.push(BadValue {
                            config,
                            file,
                            line,
                            element,
                            value,
                            must_refuse,
                        });
                    }
                }
            }
        }
    }
    out
}

/// Loads under catch_unwind: Ok(true) valid, Ok(false) refused, Err panicked.
fn load_survives(config: &Path) -> Result<bool, String> {
    std::panic::catch_unwind(|| LoadedConfig::load(config).is_ok()).map_err(|p| {
        p.downcast_ref::<String>()
            .cloned()
            .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_default()
    })
}

#[test]
fn every_numeric_key_set_to_nan_inf_or_a_string_is_refused_and_nothing_panics() {
    let (dir, _) = scratch();
    let cases = bad_values(dir.path());
    let (mut refused, mut edge) = (0, 0);
    for case in &cases {
        let path = dir.path().join("config").join(case.file);
        let original = std::fs::read_to_string(&path).unwrap();
        std::fs::write(
            &path,
            with_value(&original, case.line, case.element, case.value),
        )
        .unwrap();
        let outcome = load_survives(&dir.path().join("config").join(case.config));
        std::fs::write(&path, &original).unwrap();
        let at = format!(
            "{}:{} [{:?}] = {}",
            case.file,
            case.line + 1,
            case.element,
            case.value
        );
        match outcome {
            Err(panic) => panic!("{at} panicked: {panic}"),
            Ok(true) if case.must_refuse => panic!("{at} was accepted"),
            Ok(_) if case.must_refuse => refused += 1,
            Ok(_) => edge += 1,
        }
    }
    // 3 configs, vehicle and gain: 60 numeric keys and array elements, 9
    // values each.
    assert!(cases.len() >= 540, "only {} cases", cases.len());
    eprintln!(
        "{} bad values loaded: {refused} NaN/inf/string refused, {edge} edge values without a panic",
        cases.len()
    );
}

#[test]
fn bad_values_through_the_binary_exit_2_never_101_never_a_hang() {
    let (dir, _) = scratch();
    let cases = bad_values(dir.path());
    let mut refused = 0;
    for case in &cases {
        let path = dir.path().join("config").join(case.file);
        let original = std::fs::read_to_string(&path).unwrap();
        std::fs::write(
            &path,
            with_value(&original, case.line, case.element, case.value),
        )
        .unwrap();
        let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_damper-ecu"));
        command
            .args(["--check-config", "--config"])
            .arg(dir.path().join("config").join(case.config));
        let out = common::output_within(command, common::REFUSAL_TIMEOUT);
        std::fs::write(&path, &original).unwrap();
        let code = out.status.code();
        let stderr = String::from_utf8_lossy(&out.stderr);
        let at = format!(
            "{}:{} [{:?}] = {}",
            case.file,
            case.line + 1,
            case.element,
            case.value
        );
        if case.must_refuse {
            assert_eq!(code, Some(2), "{at}: exit {code:?}: {stderr}");
            // The refusal points at the edited file and line.
            let location = format!("{}:{}: ", path.display(), case.line + 1);
            assert!(
                stderr.contains(&location),
                "{at}: not at {location}: {stderr}"
            );
            refused += 1;
        } else {
            assert!(
                matches!(code, Some(0) | Some(2)),
                "{at}: exit {code:?}: {stderr}"
            );
        }
    }
    assert!(refused >= 240, "only {refused} refusals");
    eprintln!(
        "{} bad values through damper-ecu --check-config: {refused} refused (exit 2) at their line, the rest exit 0 or 2",
        cases.len()
    );
}

#[test]
fn byte_mutations_of_every_shipped_file_never_panic_the_loader() {
    let (dir, per_corner) = scratch();
    let config = |name: &str| dir.path().join("config").join(name);
    // Each file with the config that reads it.
    let targets: Vec<(PathBuf, PathBuf)> = CONFIGS
        .iter()
        .map(|c| (config(c), config(c)))
        .chain([
            (config("vehicle.toml"), per_corner.clone()),
            (config("gain.toml"), per_corner.clone()),
        ])
        .chain(
            DBCS.iter()
                .zip(CONFIGS)
                .map(|(d, c)| (dir.path().join("dbc").join(d), config(c))),
        )
        .collect();
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut cases = 0;
    for (path, config) in &targets {
        let original = std::fs::read(path).unwrap();
        for _ in 0..400 {
            let mut bytes = original.clone();
            for _ in 0..(1 + next() % 4) {
                let at = (next() as usize) % bytes.len().max(1);
                match next() % 3 {
                    0 => bytes[at] = next() as u8,
                    1 => bytes.insert(at, b"0123456789.-e=[]\"\n#x"[(next() % 20) as usize]),
                    _ => {
                        bytes.remove(at);
                    }
                }
            }
            std::fs::write(path, &bytes).unwrap();
            let outcome = load_survives(config);
            assert!(
                outcome.is_ok(),
                "{} mutated panicked: {outcome:?}",
                path.display()
            );
            cases += 1;
        }
        std::fs::write(path, &original).unwrap();
    }
    assert_eq!(cases, 400 * 8);
    eprintln!("{cases} mutated files loaded without a panic");
}

/// `/dev/zero` in place of every file a config names, and as the config:
/// each refused at its size bound at once (an unbounded read would take the
/// machine's memory first), with the file named and the kind `Io`.
#[test]
fn an_endless_file_is_refused_with_its_size_not_read_into_memory() {
    use damper_ecu::files::error::FileErrorKind;
    let (_dir, config) = scratch();
    let text = std::fs::read_to_string(&config).unwrap();
    for (from, to) in [
        ("vehicle = \"vehicle.toml\"", "vehicle = \"/dev/zero\""),
        ("gain = \"gain.toml\"", "gain = \"/dev/zero\""),
        ("dbc = \"../dbc/damper.dbc\"", "dbc = \"/dev/zero\""),
    ] {
        let edited = text.replace(from, to);
        assert_ne!(edited, text, "{from} not in the config");
        std::fs::write(&config, edited).unwrap();
        let started = std::time::Instant::now();
        let err = LoadedConfig::load(&config).unwrap_err();
        assert!(err.to_string().contains("larger than"), "{to}: {err}");
        assert_eq!(err.kind, FileErrorKind::Io, "{to}: {err}");
        assert_eq!(err.path, Path::new("/dev/zero"), "{to}: {err}");
        assert!(started.elapsed() < Duration::from_secs(5), "{to}: slow");
    }
    let err = LoadedConfig::load(Path::new("/dev/zero")).unwrap_err();
    assert!(err.to_string().contains("larger than"), "{err}");
    assert_eq!(err.kind, FileErrorKind::Io);
}

#[test]
fn the_dbc_checks_refuse_overlaps_truncation_and_bad_ids_as_cantools_strict_does() {
    use damper_ecu::files::dbc::Database;
    let shipped =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/dbc/damper.dbc")).unwrap();
    let p = Path::new("t.dbc");
    assert!(Database::parse(p, &shipped).is_ok());
    assert!(
        Database::parse(p, shipped.trim_end()).is_ok(),
        "no final newline is fine"
    );
    let refuse = |from: &str, to: &str, why: &str| {
        let text = shipped.replacen(from, to, 1);
        assert_ne!(text, shipped, "{from} not found");
        let err = Database::parse(p, &text).expect_err(why).to_string();
        assert!(err.contains(why), "{err}");
    };
    // A setpoint over the CRC byte.
    refuse(
        " SG_ CurrentSetpoint : 0|16@1+",
        " SG_ CurrentSetpoint : 48|16@1+",
        "overlaps",
    );
    // A 64-bit setpoint.
    refuse(
        " SG_ CurrentSetpoint : 0|16@1+",
        " SG_ CurrentSetpoint : 0|64@1+",
        "overlaps",
    );
    // A start bit that u16 would truncate into the frame.
    refuse(
        " SG_ Deflection : 0|16@1-",
        " SG_ Deflection : 65536|16@1-",
        "do not fit",
    );
    // A length of 65 that u8 would cut.
    refuse(
        " SG_ Counter : 32|4@1+",
        " SG_ Counter : 32|257@1+",
        "do not fit",
    );
    // A standard id beyond 11 bits.
    refuse("BO_ 288 DAMPER_CMD_FL", "BO_ 2048 DAMPER_CMD_FL", "11-bit");
    // A Motorola signal running off the frame.
    refuse(
        " SG_ Counter : 32|4@1+",
        " SG_ Counter : 60|12@0+",
        "outside",
    );
}

// ---- layouts whose corners share messages ----

fn layout_settings(name: &str) -> EcuSettings {
    LoadedConfig::load(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config")
            .join(name),
    )
    .unwrap()
    .settings
}

/// One input event on a shared layout.
#[derive(Debug, Clone)]
enum SharedEvent {
    /// A valid frame of LVDT message `message % n`, each corner it carries
    /// with its own values.
    Valid {
        message: u8,
        counter_step: u8,
        values: [(f64, f64); 4],
    },
    /// Any payload on or near the layout's ids (or anywhere).
    Raw { id: u32, payload: Vec<u8> },
    /// Time passes and the timer runs.
    Tick,
}

fn shared_event() -> impl Strategy<Value = SharedEvent> {
    prop_oneof![
        6 => (any::<u8>(), prop_oneof![Just(1u8), Just(1), 0u8..16], prop::array::uniform4((extreme(), extreme())))
            .prop_map(|(message, counter_step, values)| SharedEvent::Valid { message, counter_step, values }),
        2 => (prop_oneof![0xFEu32..0x10A, 0u32..0x800], prop::collection::vec(any::<u8>(), 0..=64))
            .prop_map(|(id, payload)| SharedEvent::Raw { id, payload }),
        1 => Just(SharedEvent::Tick),
    ]
}

/// Every corner of every command frame sent: a valid CRC, a finite current
/// within the limits, a known mode. Returns the (frame, corner) pairs.
fn check_shared_out(settings: &EcuSettings, out: &damper_ecu::core::ecu::Outgoing) -> u64 {
    let mut pairs = 0;
    for (id, data) in out.iter() {
        let carried: Vec<_> = settings
            .corners
            .iter()
            .filter(|c| c.command.id == id)
            .collect();
        if carried.is_empty() {
            assert_eq!(
                Some(id),
                settings.status.map(|s| s.id),
                "unexpected id {id:#X} sent"
            );
            continue;
        }
        for c in carried {
            // A mode outside the `Mode` table does not decode.
            let current = c
                .command
                .decode(data)
                .expect("a valid CRC and mode")
                .current_a;
            assert!(current.is_finite(), "NaN on the bus");
            assert!(
                current >= settings.min_current_a - 1e-9
                    && current <= settings.max_current_a + 1e-9,
                "{}: current {current} A outside the limits",
                c.name
            );
            pairs += 1;
        }
    }
    pairs
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 1_000,
        failure_persistence: Some(Box::new(proptest::test_runner::FileFailurePersistence::WithSource("regressions"))),
        .. ProptestConfig::default()
    })]

    #[test]
    fn shared_layouts_never_leave_the_limits(events in prop::collection::vec(shared_event(), 500), dt_us in 1u64..2000, fd in any::<bool>()) {
        let settings = layout_settings(if fd { "damper-ecu-fd.toml" } else { "damper-ecu.toml" });
        let mut messages: Vec<(u32, Vec<usize>)> = Vec::new();
        for (i, c) in settings.corners.iter().enumerate() {
            match messages.iter_mut().find(|(id, _)| *id == c.lvdt.id) {
                Some((_, v)) => v.push(i),
                None => messages.push((c.lvdt.id, vec![i])),
            }
        }
        let mut ecu = Ecu::new(settings.clone(), Duration::ZERO);
        let mut counters = [0u8; 4];
        let mut now = Duration::ZERO;
        let mut pairs = 0u64;
        for e in &events {
            now += Duration::from_micros(dt_us);
            let out = match e {
                SharedEvent::Valid { message, counter_step, values } => {
                    let m = *message as usize % messages.len();
                    counters[m] = counters[m].wrapping_add(*counter_step) & 0xF;
                    let (id, corners) = &messages[m];
                    let mut data = [0u8; damper_ecu::core::contract::MAX_PAYLOAD];
                    for (slot, &c) in corners.iter().enumerate() {
                        settings.corners[c].lvdt.write_signals(values[slot].0, values[slot].1, &mut data);
                    }
                    let layout = settings.corners[corners[0]].lvdt;
                    layout.seal(counters[m], &mut data);
                    ecu.on_frame(now, *id, &data[..layout.dlc as usize])
                }
                SharedEvent::Raw { id, payload } => ecu.on_frame(now, *id, payload),
                SharedEvent::Tick => ecu.on_timer(now),
            };
            pairs += check_shared_out(&settings, &out);
            let out = ecu.on_timer(now);
            pairs += check_shared_out(&settings, &out);
        }
        pairs += check_shared_out(&settings, &ecu.fail_safe_all());
        // Each corner's sent counters add up to the corners in the frames.
        let sent: u64 = ecu.corner_stats().map(|(_, _, s)| s.setpoints_sent + s.fail_safe_sent + s.held_sent).sum();
        prop_assert_eq!(sent, pairs);
    }
}
