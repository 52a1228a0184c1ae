//! Property and fuzz tests of what the daemon takes in: frames and files.
//!
//! Frames: 10 000 proptest cases of 1 000 events each (10⁷ frames and timer
//! ticks per run) through the ECU core: random ids on and near the LVDT ids,
//! every length 0–64, error frames, valid frames with random counters and
//! values at the extremes. What must hold after every event: no panic, every
//! frame out decodes with its CRC, no current outside `[limits]`, no NaN, and
//! the counters add up to what went in.
//!
//! Files: every numeric key of the shipped config, vehicle and gain files set
//! to NaN, ±inf, 0, −1, huge, tiny and a string, and random byte mutations of
//! them and of the DBC: the loader returns a value or an error, never panics;
//! and `damper-ecu --check-config` exits 0 or 2, never 101.
//!
//! proptest keeps every failing input it ever finds in
//! `tests/fuzz.regressions` and replays it first on every run.

use damper_ecu::core::contract::Mode;
use damper_ecu::core::ecu::{Ecu, EcuSettings};
use damper_ecu::files::config::LoadedConfig;
use proptest::prelude::*;
use std::path::{Path, PathBuf};
use std::time::Duration;

fn shipped_settings() -> EcuSettings {
    LoadedConfig::load(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/damper-ecu-per-corner.toml"
    )))
    .unwrap()
    .settings
}

/// One input event.
#[derive(Debug, Clone)]
enum Event {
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
    /// Time passes and the timer runs.
    Tick,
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

fn event() -> impl Strategy<Value = Event> {
    prop_oneof![
        6 => (any::<u8>(), prop_oneof![Just(1u8), Just(1), Just(1), 0u8..16], extreme(), extreme())
            .prop_map(|(corner, counter_step, deflection_m, rate_mps)| Event::Valid { corner, counter_step, deflection_m, rate_mps }),
        2 => (prop_oneof![0x10Eu32..0x126, 0u32..0x800, any::<u32>()], prop::collection::vec(any::<u8>(), 0..=64))
            .prop_map(|(id, payload)| Event::Raw { id, payload }),
        1 => (any::<u32>(), any::<[u8; 8]>()).prop_map(|(class, data)| Event::Error { class, data }),
        1 => Just(Event::Tick),
    ]
}

/// Checks every frame the core sent; returns the number of command frames.
fn check_out(settings: &EcuSettings, out: &damper_ecu::core::ecu::Outgoing) -> u64 {
    let mut commands = 0;
    for (id, data) in out.iter() {
        if let Some(c) = settings.corners.iter().find(|c| c.command.id == id) {
            let (current, mode, _) = c
                .command
                .decode(data)
                .expect("every command frame has a valid CRC");
            assert!(current.is_finite(), "NaN on the bus");
            assert!(
                current >= settings.min_current_a - 1e-9
                    && current <= settings.max_current_a + 1e-9,
                "current {current} A outside [{}, {}]",
                settings.min_current_a,
                settings.max_current_a
            );
            assert!(mode <= Mode::FailSafe as u8);
            commands += 1;
        } else {
            let status = settings.status.expect("only commands and status go out");
            assert_eq!(id, status.id, "unexpected id {id:#X} sent");
        }
    }
    commands
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 10_000,
        failure_persistence: Some(Box::new(proptest::test_runner::FileFailurePersistence::WithSource("regressions"))),
        .. ProptestConfig::default()
    })]

    #[test]
    fn ten_million_frames_never_leave_the_limits(events in prop::collection::vec(event(), 1000), dt_us in 1u64..2000) {
        let settings = shipped_settings();
        let n = settings.corners.len();
        let mut ecu = Ecu::new(settings.clone(), Duration::ZERO);
        let mut counters = [0u8; 4];
        let mut now = Duration::ZERO;
        let (mut corner_frames, mut unknown, mut commands) = (0u64, 0u64, 0u64);
        for e in &events {
            now += Duration::from_micros(dt_us);
            let out = match e {
                Event::Valid { corner, counter_step, deflection_m, rate_mps } => {
                    let k = *corner as usize % n;
                    counters[k] = counters[k].wrapping_add(*counter_step) & 0xF;
                    let lvdt = settings.corners[k].lvdt;
                    corner_frames += 1;
                    let data = lvdt.encode(*deflection_m, *rate_mps, counters[k]);
                    ecu.on_frame(now, lvdt.id, data.payload())
                }
                Event::Raw { id, payload } => {
                    if settings.corners.iter().any(|c| c.lvdt.id == *id) {
                        corner_frames += 1;
                    } else {
                        unknown += 1;
                    }
                    ecu.on_frame(now, *id, payload)
                }
                Event::Error { class, data } => {
                    ecu.on_error_frame(now, *class, data);
                    damper_ecu::core::ecu::Outgoing::default()
                }
                Event::Tick => ecu.on_timer(now),
            };
            commands += check_out(&settings, &out);
            let out = ecu.on_timer(now);
            commands += check_out(&settings, &out);
        }
        let out = ecu.fail_safe_all();
        commands += check_out(&settings, &out);
        // The counters add up to what went in and what came out.
        let mut checked = 0;
        let mut sent = 0;
        for (_, _, s) in ecu.corner_stats() {
            checked += s.frames_ok + s.repeated + s.wrong_sequence + s.wrong_crc + s.bad_length + s.implausible + s.stale;
            sent += s.setpoints_sent + s.fail_safe_sent;
        }
        prop_assert_eq!(checked, corner_frames);
        prop_assert_eq!(ecu.unknown_frames, unknown);
        prop_assert_eq!(sent, commands);
    }
}

// ---- files ----

const FILES: [&str; 3] = ["damper-ecu-per-corner.toml", "vehicle.toml", "gain.toml"];
const BAD_VALUES: [&str; 9] = [
    "nan",
    "inf",
    "-inf",
    "0",
    "-1",
    "1e300",
    "1e-300",
    "\"x\"",
    "4294967296",
];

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
    std::fs::copy(
        root.join("dbc/damper.dbc"),
        dir.path().join("dbc/damper.dbc"),
    )
    .unwrap();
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

fn with_line(text: &str, index: usize, value: &str) -> String {
    text.lines()
        .enumerate()
        .map(|(i, l)| {
            if i == index {
                let key = l.split_once('=').unwrap().0;
                format!("{key}= {value}")
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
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
fn every_numeric_key_set_to_every_bad_value_is_refused_or_accepted_never_a_panic() {
    let (dir, config) = scratch();
    let mut cases = 0;
    for file in FILES {
        let path = dir.path().join("config").join(file);
        let original = std::fs::read_to_string(&path).unwrap();
        for line in numeric_lines(&original) {
            for value in BAD_VALUES {
                std::fs::write(&path, with_line(&original, line, value)).unwrap();
                let outcome = load_survives(&config);
                assert!(
                    outcome.is_ok(),
                    "{file}:{}: = {value} panicked: {outcome:?}",
                    line + 1
                );
                cases += 1;
            }
        }
        std::fs::write(&path, &original).unwrap();
    }
    assert!(cases > 200, "only {cases} cases");
    eprintln!("{cases} bad values loaded without a panic");
}

#[test]
fn bad_values_through_the_binary_exit_2_never_101() {
    let (dir, config) = scratch();
    let path = dir.path().join("config/damper-ecu-per-corner.toml");
    let original = std::fs::read_to_string(&path).unwrap();
    let mut cases = 0;
    for line in numeric_lines(&original) {
        for value in BAD_VALUES {
            std::fs::write(&path, with_line(&original, line, value)).unwrap();
            let status = std::process::Command::new(env!("CARGO_BIN_EXE_damper-ecu"))
                .args(["--check-config", "--config"])
                .arg(&config)
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::null())
                .status()
                .unwrap();
            let code = status.code();
            assert!(
                matches!(code, Some(0) | Some(2)),
                "line {}: = {value}: exit {code:?}",
                line + 1
            );
            cases += 1;
        }
    }
    eprintln!("{cases} bad config values through damper-ecu --check-config: exit 0 or 2");
}

#[test]
fn byte_mutations_of_every_shipped_file_never_panic_the_loader() {
    let (dir, config) = scratch();
    let targets: Vec<PathBuf> = FILES
        .iter()
        .map(|f| dir.path().join("config").join(f))
        .chain([dir.path().join("dbc/damper.dbc")])
        .collect();
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut cases = 0;
    for path in &targets {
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
            let outcome = load_survives(&config);
            assert!(
                outcome.is_ok(),
                "{} mutated panicked: {outcome:?}",
                path.display()
            );
            cases += 1;
        }
        std::fs::write(path, &original).unwrap();
    }
    eprintln!("{cases} mutated files loaded without a panic");
}

#[test]
fn an_endless_file_is_refused_with_its_size_not_read_into_memory() {
    let (dir, _) = scratch();
    let config = dir.path().join("config/damper-ecu-per-corner.toml");
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(
        &config,
        text.replace("vehicle = \"vehicle.toml\"", "vehicle = \"/dev/zero\""),
    )
    .unwrap();
    let err = LoadedConfig::load(&config).unwrap_err();
    assert!(err.to_string().contains("larger than"), "{err}");
    let err = LoadedConfig::load(Path::new("/dev/zero")).unwrap_err();
    assert!(err.to_string().contains("larger than"), "{err}");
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
            let (current, mode, _) = c.command.decode(data).expect("a valid CRC");
            assert!(current.is_finite(), "NaN on the bus");
            assert!(
                current >= settings.min_current_a - 1e-9
                    && current <= settings.max_current_a + 1e-9,
                "{}: current {current} A outside the limits",
                c.name
            );
            assert!(mode <= Mode::FailSafe as u8);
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
