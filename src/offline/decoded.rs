//! A candump log decoded through the DBC, for people to look at: every
//! frame as a row with every signal as a column (`damper-lab decode --csv`),
//! and per corner the LVDT deflection and rate and the current setpoint and
//! mode over time, with the frames the daemon would drop (wrong CRC or
//! length) and the frames that never came (a jump of the message's rolling
//! counter) marked (`damper-lab decode --plot`).
//!
//! Corners are found in the DBC by the naming rule the config uses
//! ([`corner_signal_name`]), so the three shipped layouts decode alike: one
//! message per corner (`LVDT_FL.Deflection`), two corners per axle message
//! (`LVDT_FRONT.Deflection_FL`) and CAN FD (`LVDT_ALL.Deflection_FL`).

use crate::core::codec::frame_crc;
use crate::files::dbc::{corner_signal_name, Database, MessageDef, SignalDef};
use crate::offline::candump::CandumpFrame;
use std::collections::HashMap;
use std::io::Write;

/// The corners of the bus contract, in plot order.
pub const CORNERS: [&str; 4] = ["FL", "FR", "RL", "RR"];

/// What the DBC and the contract make of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameStatus {
    /// Known message, right length, CRC right (or no CRC signal).
    Ok,
    /// The CRC byte does not match: the daemon drops it.
    CrcError,
    /// Not the DBC's length for this message.
    BadLength,
    /// An id the DBC does not know, or an error/remote/extended frame.
    Unknown,
}

impl FrameStatus {
    /// The word in the CSV.
    pub fn name(self) -> &'static str {
        match self {
            FrameStatus::Ok => "ok",
            FrameStatus::CrcError => "crc_error",
            FrameStatus::BadLength => "bad_length",
            FrameStatus::Unknown => "unknown",
        }
    }
}

/// One decoded frame.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodedRow {
    /// Seconds from the first frame of the log (0 without timestamps).
    pub t_s: f64,
    /// Identifier.
    pub id: u32,
    /// DBC message name, or empty.
    pub message: String,
    /// Verdict.
    pub status: FrameStatus,
    /// Frames of this message missing before this one, by its rolling
    /// counter ([`CounterGaps`]); `None` where the counter cannot tell (no
    /// `Counter` signal, the message's first good frame, a frame with a
    /// wrong CRC or length).
    pub counter_gap: Option<u32>,
    /// One value per column of [`DecodedLog::columns`] (None: not in this frame).
    pub values: Vec<Option<f64>>,
}

/// Per corner, the series a plot shows.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CornerSeries {
    /// FL, FR, RL or RR.
    pub corner: String,
    /// (t s, deflection m, deflection rate m/s) of good LVDT frames.
    pub lvdt: Vec<(f64, f64, f64)>,
    /// Times of LVDT frames with a wrong CRC or length.
    pub lvdt_bad: Vec<f64>,
    /// (t s, frames missing) at each LVDT frame that follows a counter gap.
    pub lvdt_gaps: Vec<(f64, u32)>,
    /// (t s, current setpoint A, mode raw) of good command frames.
    pub command: Vec<(f64, f64, u8)>,
    /// Times of command frames with a wrong CRC or length.
    pub command_bad: Vec<f64>,
    /// (t s, frames missing) at each command frame that follows a counter gap.
    pub command_gaps: Vec<(f64, u32)>,
}

/// A decoded log.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodedLog {
    /// `MESSAGE.Signal` for every signal of every message seen in the log.
    pub columns: Vec<String>,
    /// One row per frame, in log order.
    pub rows: Vec<DecodedRow>,
    /// LVDT and command series per corner found in the log, FL to RR.
    pub corners: Vec<CornerSeries>,
}

/// Where one corner's series come from in a DBC: the message and signal
/// names, as `damper-ecu`'s config would resolve them by default.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CornerSignals {
    /// FL, FR, RL or RR.
    pub corner: &'static str,
    /// (message, deflection signal, rate signal if the message has one).
    pub lvdt: Option<(String, String, Option<String>)>,
    /// (message, setpoint signal, mode signal if the message has one).
    pub command: Option<(String, String, Option<String>)>,
}

/// `corner`'s `signal` in `m`, if `m` carries it. The name is the config's
/// rule ([`corner_signal_name`]): a plain name (`Deflection`) is one corner
/// per message, so it is `corner`'s only when the message is named for it
/// (`LVDT_FL`); a suffixed one (`Deflection_FL`) names its corner itself.
fn corner_signal<'a>(
    db: &Database,
    m: &'a MessageDef,
    signal: &str,
    corner: &str,
) -> Option<&'a SignalDef> {
    let name = corner_signal_name(db, &m.name, signal, corner);
    let named_for_corner = m.name.rsplit('_').next() == Some(corner);
    m.signal(&name)
        .filter(|_| name != signal || named_for_corner)
}

/// The corners `db` carries, FL to RR, each with the first message that
/// carries its deflection and the first that carries its setpoint.
/// Corners with neither are left out.
pub fn corner_signals(db: &Database) -> Vec<CornerSignals> {
    let find = |corner: &str, main: &str, second: &str| {
        db.messages.iter().find_map(|m| {
            let s = corner_signal(db, m, main, corner)?;
            let other = corner_signal(db, m, second, corner).map(|o| o.name.clone());
            Some((m.name.clone(), s.name.clone(), other))
        })
    };
    CORNERS
        .iter()
        .map(|&corner| CornerSignals {
            corner,
            lvdt: find(corner, "Deflection", "DeflectionRate"),
            command: find(corner, "CurrentSetpoint", "Mode"),
        })
        .filter(|c| c.lvdt.is_some() || c.command.is_some())
        .collect()
}

/// Frames lost, told by each message's rolling counter (its `Counter`
/// signal in the DBC, +1 per frame sent, modulo the signal's range): the
/// frames the log lacks, which neither a CRC nor a length check can show.
/// A counter tells a jump modulo its range only (16 for the shipped 4-bit
/// counters); a longer silence shows as a gap in time.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CounterGaps {
    /// Per identifier: the last good frame's counter, and the frames with a
    /// wrong CRC or length seen since (on the bus, so not missing).
    last: HashMap<u32, (u64, u32)>,
}

impl CounterGaps {
    /// A good frame of `id` with counter `counter` (raw, `bits` wide): the
    /// frames missing before it, `None` for the message's first. A repeated
    /// counter (a frozen counter, a frame sent twice) is no frame lost.
    pub fn good(&mut self, id: u32, counter: u64, bits: u8) -> Option<u32> {
        let mask = if bits >= 64 {
            u64::MAX
        } else {
            (1u64 << bits) - 1
        };
        let gap = self.last.get(&id).map(|&(last, bad)| {
            let advance = counter.wrapping_sub(last) & mask;
            let missing = u32::try_from(advance.saturating_sub(1)).unwrap_or(u32::MAX);
            missing.saturating_sub(bad)
        });
        self.last.insert(id, (counter & mask, 0));
        gap
    }

    /// A frame of `id` with a wrong CRC or length: its counter is not to be
    /// trusted, but it came, so it is not counted missing at the next good one.
    pub fn bad(&mut self, id: u32) {
        if let Some(entry) = self.last.get_mut(&id) {
            entry.1 = entry.1.saturating_add(1);
        }
    }
}

/// One corner's view of one message, resolved to the signals' layouts.
struct CornerView<'a> {
    /// Index into the series being built.
    series: usize,
    /// Deflection or setpoint.
    main: &'a SignalDef,
    /// Rate or mode.
    second: Option<&'a SignalDef>,
    /// An LVDT message (else a command one).
    lvdt: bool,
}

/// Per identifier, the corners it carries.
fn corner_views<'a>(
    db: &'a Database,
    sources: &[CornerSignals],
) -> HashMap<u32, Vec<CornerView<'a>>> {
    let mut views: HashMap<u32, Vec<CornerView<'a>>> = HashMap::new();
    for (series, source) in sources.iter().enumerate() {
        for (lvdt, found) in [(true, &source.lvdt), (false, &source.command)] {
            let Some((message, main, second)) = found else {
                continue;
            };
            let Some(m) = db.message(message) else {
                continue;
            };
            let Some(main) = m.signal(main) else {
                continue;
            };
            views.entry(m.id).or_default().push(CornerView {
                series,
                main,
                second: second.as_deref().and_then(|s| m.signal(s)),
                lvdt,
            });
        }
    }
    views
}

/// Decodes `frames` through `db`.
pub fn decode_log(db: &Database, frames: &[CandumpFrame]) -> DecodedLog {
    let t0 = frames.iter().find_map(|f| f.timestamp_s).unwrap_or(0.0);
    let sources = corner_signals(db);
    let views = corner_views(db, &sources);
    let mut series: Vec<CornerSeries> = sources
        .iter()
        .map(|s| CornerSeries {
            corner: s.corner.to_string(),
            ..Default::default()
        })
        .collect();
    let mut seen = vec![false; series.len()];
    let mut gaps = CounterGaps::default();
    let mut columns: Vec<String> = Vec::new();
    let mut rows = Vec::with_capacity(frames.len());
    for f in frames {
        let t_s = f.timestamp_s.map_or(0.0, |t| t - t0);
        let message = (!f.error && !f.remote && !f.extended)
            .then(|| db.message_by_id(f.id))
            .flatten();
        let Some(m) = message else {
            rows.push(DecodedRow {
                t_s,
                id: f.id,
                message: String::new(),
                status: FrameStatus::Unknown,
                counter_gap: None,
                values: Vec::new(),
            });
            continue;
        };
        let status = if f.data.len() != m.dlc as usize {
            FrameStatus::BadLength
        } else if m.signal("CRC").is_some_and(|s| {
            frame_crc(f.id, &f.data, s.codec.first_byte()) as u64 != s.codec.raw(&f.data)
        }) {
            FrameStatus::CrcError
        } else {
            FrameStatus::Ok
        };
        let good = status == FrameStatus::Ok;
        let counter_gap = match m.signal("Counter") {
            Some(c) if good => gaps.good(f.id, c.codec.raw(&f.data), c.codec.length),
            Some(_) => {
                gaps.bad(f.id);
                None
            }
            None => None,
        };
        let mut values = vec![None; columns.len()];
        for s in &m.signals {
            let column = format!("{}.{}", m.name, s.name);
            let index = match columns.iter().position(|c| *c == column) {
                Some(i) => i,
                None => {
                    columns.push(column);
                    values.push(None);
                    columns.len() - 1
                }
            };
            values[index] = Some(s.codec.decode(&f.data));
        }
        for view in views.get(&m.id).into_iter().flatten() {
            seen[view.series] = true;
            let c = &mut series[view.series];
            let main = view.main.codec.decode(&f.data);
            let second = view.second.map(|s| s.codec.decode(&f.data));
            let (bad, gap_marks) = if view.lvdt {
                (&mut c.lvdt_bad, &mut c.lvdt_gaps)
            } else {
                (&mut c.command_bad, &mut c.command_gaps)
            };
            if !good {
                bad.push(t_s);
                continue;
            }
            if let Some(missing) = counter_gap.filter(|&n| n > 0) {
                gap_marks.push((t_s, missing));
            }
            if view.lvdt {
                c.lvdt.push((t_s, main, second.unwrap_or(f64::NAN)));
            } else {
                c.command.push((t_s, main, second.unwrap_or(0.0) as u8));
            }
        }
        rows.push(DecodedRow {
            t_s,
            id: f.id,
            message: m.name.clone(),
            status,
            counter_gap,
            values,
        });
    }
    let corners = series
        .into_iter()
        .zip(seen)
        .filter_map(|(s, seen)| seen.then_some(s))
        .collect();
    DecodedLog {
        columns,
        rows,
        corners,
    }
}

impl DecodedLog {
    /// Writes the rows as CSV: `t_s,id,message,status,counter_gap`, then one
    /// column per signal (empty where the frame does not carry it).
    /// `status` is `ok`, `crc_error`, `bad_length` or `unknown`;
    /// `counter_gap` the frames of this message missing before this one
    /// (empty where the counter cannot tell, see [`DecodedRow::counter_gap`]).
    pub fn write_csv(&self, out: &mut impl Write) -> std::io::Result<()> {
        write!(out, "t_s,id,message,status,counter_gap")?;
        for c in &self.columns {
            write!(out, ",{c}")?;
        }
        writeln!(out)?;
        for r in &self.rows {
            write!(
                out,
                "{:.6},{:03X},{},{},",
                r.t_s,
                r.id,
                r.message,
                r.status.name()
            )?;
            if let Some(n) = r.counter_gap {
                write!(out, "{n}")?;
            }
            for i in 0..self.columns.len() {
                match r.values.get(i).copied().flatten() {
                    Some(v) => write!(out, ",{v}")?,
                    None => write!(out, ",")?,
                }
            }
            writeln!(out)?;
        }
        Ok(())
    }

    /// Frames with a wrong CRC or length, and frames missing by the
    /// counters, over the whole log: the figures of the plot's title.
    pub fn marked(&self) -> (usize, u64) {
        let dropped = self
            .rows
            .iter()
            .filter(|r| matches!(r.status, FrameStatus::CrcError | FrameStatus::BadLength))
            .count();
        let missing = self
            .rows
            .iter()
            .filter_map(|r| r.counter_gap)
            .map(u64::from)
            .sum();
        (dropped, missing)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::contract::{CommandLayout, LvdtLayout, Mode};
    use std::path::Path;

    fn load(name: &str) -> Database {
        Database::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("dbc").join(name)).unwrap()
    }

    fn db() -> Database {
        load("damper.dbc")
    }

    fn frame(t: f64, id: u32, data: &[u8]) -> CandumpFrame {
        CandumpFrame {
            timestamp_s: Some(100.0 + t),
            interface: "vcan0".into(),
            id,
            extended: false,
            fd: data.len() > 8,
            brs: data.len() > 8,
            esi: false,
            remote: false,
            error: false,
            data: data.to_vec(),
        }
    }

    #[test]
    fn rows_columns_corners_and_bad_frames() {
        let db = db();
        let lvdt =
            LvdtLayout::from_dbc(&db, "LVDT_FL", "Deflection", Some("DeflectionRate")).unwrap();
        let cmd = CommandLayout::from_dbc(&db, "DAMPER_CMD_FL", "CurrentSetpoint", "Mode").unwrap();
        let good = lvdt.encode(0.012, -0.3, 1);
        let mut bad = lvdt.encode(0.012, -0.3, 2);
        bad[7] ^= 0xFF;
        let (setpoint, _) = cmd.encode(0.75, Mode::SemiActive, 1);
        let (fail_safe, _) = cmd.encode(0.5, Mode::FailSafe, 2);
        let frames = [
            frame(0.0, lvdt.id, &good),
            frame(0.001, cmd.id, &setpoint),
            frame(0.002, lvdt.id, &bad),
            frame(0.003, cmd.id, &fail_safe),
            frame(0.004, 0x7A0, &[1, 2]),
            frame(0.005, lvdt.id, &good[..4]),
        ];
        let log = decode_log(&db, &frames);
        assert_eq!(log.rows.len(), 6);
        let statuses: Vec<_> = log.rows.iter().map(|r| r.status).collect();
        use FrameStatus::*;
        assert_eq!(statuses, [Ok, Ok, CrcError, Ok, Unknown, BadLength]);
        assert_eq!(log.corners.len(), 1);
        let fl = &log.corners[0];
        assert_eq!(fl.corner, "FL");
        assert_eq!(fl.lvdt.len(), 1);
        assert!((fl.lvdt[0].1 - 0.012).abs() < 1e-9 && (fl.lvdt[0].2 + 0.3).abs() < 1e-9);
        assert_eq!(fl.lvdt_bad.len(), 2);
        let commands: Vec<(f64, u8)> = fl.command.iter().map(|&(_, i, m)| (i, m)).collect();
        assert_eq!(commands, [(0.75, 1), (0.5, 2)]);
        assert!((fl.command[1].0 - 0.003).abs() < 1e-9);
        let mut csv = Vec::new();
        log.write_csv(&mut csv).unwrap();
        let csv = String::from_utf8(csv).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 7);
        assert!(lines[0].starts_with(
            "t_s,id,message,status,counter_gap,LVDT_FL.Deflection,LVDT_FL.DeflectionRate"
        ));
        assert!(lines[3].contains("crc_error"));
        // The second command frame follows the first: no gap; first frames
        // and bad ones cannot tell.
        let gaps: Vec<_> = log.rows.iter().map(|r| r.counter_gap).collect();
        assert_eq!(gaps, [None, None, None, Some(0), None, None]);
        assert_eq!(lines[4].split(',').nth(4), Some("0"));
        assert_eq!(lines[1].split(',').nth(4), Some(""));
        assert_eq!(lines[1].split(',').count(), lines[0].split(',').count());
    }

    fn names(m: &str, a: &str, b: &str) -> Option<(String, String, Option<String>)> {
        Some((m.to_string(), a.to_string(), Some(b.to_string())))
    }

    #[test]
    fn corners_are_found_in_all_three_shipped_layouts() {
        let per_corner = corner_signals(&load("damper.dbc"));
        assert_eq!(per_corner.len(), 4);
        for (c, s) in CORNERS.iter().zip(&per_corner) {
            assert_eq!(s.corner, *c);
            assert_eq!(
                s.lvdt,
                names(&format!("LVDT_{c}"), "Deflection", "DeflectionRate")
            );
            assert_eq!(
                s.command,
                names(&format!("DAMPER_CMD_{c}"), "CurrentSetpoint", "Mode")
            );
        }
        for (file, front, rear) in [
            ("damper-packed.dbc", "LVDT_FRONT", "LVDT_REAR"),
            ("damper-fd.dbc", "LVDT_ALL", "LVDT_ALL"),
        ] {
            let found = corner_signals(&load(file));
            assert_eq!(found.len(), 4, "{file}");
            for (c, s) in CORNERS.iter().zip(&found) {
                let lvdt = if c.starts_with('F') { front } else { rear };
                assert_eq!(s.corner, *c);
                assert_eq!(
                    s.lvdt,
                    names(
                        lvdt,
                        &format!("Deflection_{c}"),
                        &format!("DeflectionRate_{c}")
                    ),
                    "{file}"
                );
                assert_eq!(
                    s.command,
                    names(
                        "DAMPER_CMD",
                        &format!("CurrentSetpoint_{c}"),
                        &format!("Mode_{c}")
                    ),
                    "{file}"
                );
            }
        }
    }

    /// One LVDT frame of `message` carrying `corners` (deflection 0.01·(i+1),
    /// rate -0.1·(i+1) for corner i), and one command frame carrying all four.
    fn shared_frames(db: &Database, message: &str, corners: &[&str], counter: u8) -> Vec<u8> {
        let layouts: Vec<LvdtLayout> = corners
            .iter()
            .map(|c| {
                LvdtLayout::from_dbc(
                    db,
                    message,
                    &format!("Deflection_{c}"),
                    Some(&format!("DeflectionRate_{c}")),
                )
                .unwrap()
            })
            .collect();
        let mut data = vec![0u8; layouts[0].dlc as usize];
        for (layout, c) in layouts.iter().zip(corners) {
            let i = CORNERS.iter().position(|n| n == c).unwrap() as f64 + 1.0;
            layout.write_signals(0.01 * i, -0.1 * i, &mut data);
        }
        layouts[0].seal(counter, &mut data);
        data
    }

    fn command_frame(db: &Database, mode: Mode, counter: u8) -> (u32, Vec<u8>) {
        let layouts: Vec<CommandLayout> = CORNERS
            .iter()
            .map(|c| {
                CommandLayout::from_dbc(
                    db,
                    "DAMPER_CMD",
                    &format!("CurrentSetpoint_{c}"),
                    &format!("Mode_{c}"),
                )
                .unwrap()
            })
            .collect();
        let mut data = vec![0u8; layouts[0].dlc as usize];
        for (i, layout) in layouts.iter().enumerate() {
            assert!(layout.write_signals(0.1 * (i as f64 + 1.0), mode, &mut data));
        }
        layouts[0].seal(counter, &mut data);
        (layouts[0].id, data)
    }

    #[test]
    fn packed_and_fd_logs_give_every_corner_its_series() {
        for file in ["damper-packed.dbc", "damper-fd.dbc"] {
            let db = load(file);
            let mut frames = Vec::new();
            if file == "damper-fd.dbc" {
                let id = db.message("LVDT_ALL").unwrap().id;
                frames.push(frame(0.0, id, &shared_frames(&db, "LVDT_ALL", &CORNERS, 1)));
            } else {
                let front = db.message("LVDT_FRONT").unwrap().id;
                let rear = db.message("LVDT_REAR").unwrap().id;
                frames.push(frame(
                    0.0,
                    front,
                    &shared_frames(&db, "LVDT_FRONT", &["FL", "FR"], 1),
                ));
                frames.push(frame(
                    0.0002,
                    rear,
                    &shared_frames(&db, "LVDT_REAR", &["RL", "RR"], 1),
                ));
            }
            let (id, cmd) = command_frame(&db, Mode::SemiActive, 1);
            frames.push(frame(0.0005, id, &cmd));
            let (_, fail_safe) = command_frame(&db, Mode::FailSafe, 2);
            let mut corrupt = fail_safe.clone();
            let crc = db.message("DAMPER_CMD").unwrap().signal("CRC").unwrap();
            corrupt[crc.codec.first_byte()] ^= 0xA5;
            frames.push(frame(0.0015, id, &corrupt));
            let log = decode_log(&db, &frames);
            assert!(
                log.rows
                    .iter()
                    .take(log.rows.len() - 1)
                    .all(|r| r.status == FrameStatus::Ok),
                "{file}: {:?}",
                log.rows
            );
            assert_eq!(log.corners.len(), 4, "{file}");
            for (i, c) in log.corners.iter().enumerate() {
                let k = i as f64 + 1.0;
                assert_eq!(c.corner, CORNERS[i]);
                assert_eq!(c.lvdt.len(), 1, "{file} {}", c.corner);
                let (_, deflection, rate) = c.lvdt[0];
                assert!((deflection - 0.01 * k).abs() < 3e-5, "{file}: {deflection}");
                assert!((rate + 0.1 * k).abs() < 1e-3, "{file}: {rate}");
                assert_eq!(c.command.len(), 1, "{file}");
                assert!((c.command[0].1 - 0.1 * k).abs() < 1e-9);
                assert_eq!(c.command[0].2, 1);
                // The corrupted command frame is marked on every corner it carries.
                assert_eq!(c.command_bad.len(), 1, "{file}");
                assert!((c.command_bad[0] - 0.0015).abs() < 1e-9, "{file}");
            }
            assert_eq!(log.marked(), (1, 0));
        }
    }

    #[test]
    fn counter_jumps_are_frames_missing_and_bad_frames_are_not() {
        let mut gaps = CounterGaps::default();
        assert_eq!(gaps.good(0x100, 14, 4), None, "the first frame cannot tell");
        assert_eq!(gaps.good(0x100, 15, 4), Some(0));
        assert_eq!(gaps.good(0x100, 0, 4), Some(0), "15 wraps to 0");
        assert_eq!(gaps.good(0x100, 3, 4), Some(2), "1 and 2 missing");
        assert_eq!(gaps.good(0x100, 3, 4), Some(0), "a repeat is no loss");
        // Another message has its own counter.
        assert_eq!(gaps.good(0x108, 9, 4), None);
        assert_eq!(gaps.good(0x108, 10, 4), Some(0));
        // A frame with a wrong CRC came: not missing.
        gaps.bad(0x100);
        assert_eq!(gaps.good(0x100, 5, 4), Some(0));
        gaps.bad(0x100);
        assert_eq!(gaps.good(0x100, 9, 4), Some(2));
        // Wide counters and garbage do not overflow.
        assert_eq!(gaps.good(0x200, u64::MAX, 64), None);
        assert_eq!(gaps.good(0x200, 1, 64), Some(1));
        assert_eq!(gaps.good(0x200, 0, 64), Some(u32::MAX));
    }

    #[test]
    fn a_counter_gap_in_a_log_is_marked_on_the_corners_and_in_the_csv() {
        let db = load("damper-packed.dbc");
        let front = db.message("LVDT_FRONT").unwrap().id;
        let frames: Vec<CandumpFrame> = [1u8, 2, 6, 7]
            .iter()
            .map(|&n| {
                frame(
                    0.001 * n as f64,
                    front,
                    &shared_frames(&db, "LVDT_FRONT", &["FL", "FR"], n),
                )
            })
            .chain(std::iter::once(frame(0.0075, front, &[0; 8])))
            .collect();
        let log = decode_log(&db, &frames);
        let gaps: Vec<_> = log.rows.iter().map(|r| r.counter_gap).collect();
        assert_eq!(gaps, [None, Some(0), Some(3), Some(0), None]);
        assert_eq!(log.rows[4].status, FrameStatus::CrcError);
        assert_eq!(log.corners.len(), 2);
        for c in &log.corners {
            assert_eq!(c.lvdt_gaps.len(), 1);
            assert!((c.lvdt_gaps[0].0 - 0.005).abs() < 1e-9 && c.lvdt_gaps[0].1 == 3);
            assert_eq!(c.lvdt_bad.len(), 1);
        }
        assert_eq!(log.marked(), (1, 3));
        let mut csv = Vec::new();
        log.write_csv(&mut csv).unwrap();
        let csv = String::from_utf8(csv).unwrap();
        let third: Vec<&str> = csv.lines().nth(3).unwrap().split(',').collect();
        assert_eq!((third[3], third[4]), ("ok", "3"));
        let last: Vec<&str> = csv.lines().nth(5).unwrap().split(',').collect();
        assert_eq!((last[3], last[4]), ("crc_error", ""));
    }
}
