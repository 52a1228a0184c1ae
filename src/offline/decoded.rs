//! A candump log decoded through the DBC, for people to look at: every
//! frame as a row with every signal as a column (`damper-lab decode --csv`),
//! and per corner the LVDT deflection and rate and the current setpoint and
//! mode over time, with the frames the daemon would drop (wrong CRC or
//! length) marked (`damper-lab decode --plot`).

use crate::core::codec::frame_crc;
use crate::files::dbc::Database;
use crate::offline::candump::CandumpFrame;
use std::io::Write;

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
    /// One value per column of [`DecodedLog::columns`] (None: not in this frame).
    pub values: Vec<Option<f64>>,
}

/// Per corner, the series a plot shows.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CornerSeries {
    /// FL, FR, RL or RR (the message name's suffix).
    pub corner: String,
    /// (t s, deflection m, deflection rate m/s) of good LVDT frames.
    pub lvdt: Vec<(f64, f64, f64)>,
    /// Times of LVDT frames with a wrong CRC or length.
    pub lvdt_bad: Vec<f64>,
    /// (t s, current setpoint A, mode raw) of good command frames.
    pub command: Vec<(f64, f64, u8)>,
    /// Times of command frames with a wrong CRC or length.
    pub command_bad: Vec<f64>,
}

/// A decoded log.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodedLog {
    /// `MESSAGE.Signal` for every signal of every message seen in the log.
    pub columns: Vec<String>,
    /// One row per frame, in log order.
    pub rows: Vec<DecodedRow>,
    /// LVDT and command series per corner found.
    pub corners: Vec<CornerSeries>,
}

fn corner_of(message: &str) -> Option<&str> {
    let suffix = message.rsplit('_').next()?;
    ["FL", "FR", "RL", "RR"].contains(&suffix).then_some(suffix)
}

/// Decodes `frames` through `db`.
pub fn decode_log(db: &Database, frames: &[CandumpFrame]) -> DecodedLog {
    let t0 = frames.iter().find_map(|f| f.timestamp_s).unwrap_or(0.0);
    let mut columns: Vec<String> = Vec::new();
    let mut rows = Vec::with_capacity(frames.len());
    let mut corners: Vec<CornerSeries> = Vec::new();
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
        let value = |name: &str| m.signal(name).map(|s| s.codec.decode(&f.data));
        if let Some(corner) = corner_of(&m.name) {
            let series = match corners.iter().position(|c| c.corner == corner) {
                Some(i) => &mut corners[i],
                None => {
                    corners.push(CornerSeries {
                        corner: corner.to_string(),
                        ..Default::default()
                    });
                    corners.last_mut().expect("just pushed")
                }
            };
            let good = status == FrameStatus::Ok;
            if let Some(deflection) = value("Deflection") {
                if good {
                    series.lvdt.push((
                        t_s,
                        deflection,
                        value("DeflectionRate").unwrap_or(f64::NAN),
                    ));
                } else {
                    series.lvdt_bad.push(t_s);
                }
            } else if let Some(current) = value("CurrentSetpoint") {
                if good {
                    series
                        .command
                        .push((t_s, current, value("Mode").unwrap_or(0.0) as u8));
                } else {
                    series.command_bad.push(t_s);
                }
            }
        }
        rows.push(DecodedRow {
            t_s,
            id: f.id,
            message: m.name.clone(),
            status,
            values,
        });
    }
    corners.sort_by_key(|c| ["FL", "FR", "RL", "RR"].iter().position(|n| *n == c.corner));
    DecodedLog {
        columns,
        rows,
        corners,
    }
}

impl DecodedLog {
    /// Writes the rows as CSV: `t_s,id,message,status`, then one column per
    /// signal (empty where the frame does not carry it).
    pub fn write_csv(&self, out: &mut impl Write) -> std::io::Result<()> {
        write!(out, "t_s,id,message,status")?;
        for c in &self.columns {
            write!(out, ",{c}")?;
        }
        writeln!(out)?;
        for r in &self.rows {
            write!(
                out,
                "{:.6},{:03X},{},{}",
                r.t_s,
                r.id,
                r.message,
                r.status.name()
            )?;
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::contract::{CommandLayout, LvdtLayout, Mode};
    use std::path::Path;

    fn db() -> Database {
        Database::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/dbc/damper.dbc"
        )))
        .unwrap()
    }

    fn frame(t: f64, id: u32, data: &[u8]) -> CandumpFrame {
        CandumpFrame {
            timestamp_s: Some(100.0 + t),
            interface: "vcan0".into(),
            id,
            extended: false,
            fd: false,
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
        assert!(
            lines[0].starts_with("t_s,id,message,status,LVDT_FL.Deflection,LVDT_FL.DeflectionRate")
        );
        assert!(lines[3].contains("crc_error"));
        assert_eq!(lines[1].split(',').count(), lines[0].split(',').count());
    }
}
