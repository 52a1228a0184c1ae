//! `damper-lab decode`: a candump log through the DBC, frame by frame, with
//! the CRC judged; lines that are not frames are reported with their number.
//! Any of the three shipped layouts (per corner, packed, CAN FD) decodes;
//! without `--dbc` the shipped daemon's (packed) one.

use damper_ecu::core::codec::frame_crc;
use damper_ecu::files::dbc::Database;
use damper_ecu::offline::candump::parse_log;
use std::io::Read;
use std::path::{Path, PathBuf};

/// The DBC of the shipped config (config/damper-ecu.toml), built in so that
/// `decode` reads the shipped daemon's bus from any directory without `--dbc`.
pub(crate) const PACKED_DBC: (&str, &str) = (
    "<built-in dbc/damper-packed.dbc>",
    include_str!("../../../dbc/damper-packed.dbc"),
);

/// The per-corner DBC, built in: `budget`'s default (its README figures are
/// of this layout).
pub(crate) const PER_CORNER_DBC: (&str, &str) = (
    "<built-in dbc/damper.dbc>",
    include_str!("../../../dbc/damper.dbc"),
);

/// Largest log read (a candump of one hour of four corners at 1 kHz in `-L`
/// format is about 1 GB; anything bigger is not a log).
const MAX_LOG_BYTES: u64 = 2 << 30;

#[derive(clap::Args)]
pub(crate) struct DecodeArgs {
    /// DBC file (default: dbc/damper-packed.dbc, the shipped config's
    /// packed layout, built in). `--dbc dbc/damper.dbc` for the per-corner
    /// layout, `--dbc dbc/damper-fd.dbc` for CAN FD.
    #[arg(long)]
    dbc: Option<PathBuf>,
    /// Log file; standard input if absent.
    file: Option<PathBuf>,
    /// Write the decoded signals as CSV columns (one row per frame) here:
    /// t_s, id, message, status (ok, crc_error, bad_length, unknown),
    /// counter_gap (frames of the message missing before this one, by its
    /// counter), then MESSAGE.Signal for every signal.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Draw per corner deflection, rate and current setpoint (by mode) over
    /// time, with frames of wrong CRC or length (red) and frames missing by
    /// the counters (orange) marked (.png or .svg).
    #[arg(long)]
    plot: Option<PathBuf>,
}

/// The DBC at `path`, or the built-in `(name, text)`.
pub(crate) fn load_dbc(path: Option<&Path>, builtin: (&str, &str)) -> anyhow::Result<Database> {
    Ok(match path {
        Some(p) => Database::load(p)?,
        None => Database::parse(Path::new(builtin.0), builtin.1)?,
    })
}

/// Longest line read: a candump line is under 200 bytes (a 64-byte CAN FD
/// payload is 128 hex digits), so a line this long is not a log (`/dev/zero`,
/// a binary file), and refusing it at once keeps a wrong path from filling
/// memory up to [`MAX_LOG_BYTES`] first.
const MAX_LOG_LINE_BYTES: usize = 64 << 10;

/// Reads the whole log, bounded in size and in line length.
pub(crate) fn read_log(file: Option<&Path>) -> anyhow::Result<Vec<u8>> {
    let name = file.map_or("standard input".to_string(), |p| p.display().to_string());
    let reader: Box<dyn Read> = match file {
        Some(p) => Box::new(
            std::fs::File::open(p)
                .map_err(|e| crate::InvalidInput(format!("{name}: cannot read: {e}")))?,
        ),
        None => Box::new(std::io::stdin().lock()),
    };
    damper_ecu::files::read_bounded_lines_from(reader, MAX_LOG_BYTES, MAX_LOG_LINE_BYTES)
        .map_err(|e| crate::InvalidInput(format!("{name}: not a candump log: {e}")).into())
}

pub(crate) fn decode(args: DecodeArgs) -> anyhow::Result<()> {
    let db = load_dbc(args.dbc.as_deref(), PACKED_DBC)?;
    let bytes = read_log(args.file.as_deref())?;
    let (frames, errors) = parse_log(&bytes);
    if args.csv.is_some() || args.plot.is_some() {
        let log = damper_ecu::offline::decoded::decode_log(&db, &frames);
        if let Some(path) = &args.csv {
            let mut out = std::io::BufWriter::new(
                std::fs::File::create(path)
                    .map_err(|e| anyhow::anyhow!("creating {}: {e}", path.display()))?,
            );
            log.write_csv(&mut out)?;
            std::io::Write::flush(&mut out)?;
            eprintln!(
                "damper-lab: {} frames, {} signal columns -> {}",
                log.rows.len(),
                log.columns.len(),
                path.display()
            );
            if log.corners.is_empty() {
                eprintln!(
                    "damper-lab: no frame of a corner's message in the log: is {} its DBC?",
                    db.path.display()
                );
            }
        }
        if let Some(path) = &args.plot {
            plot_log(path, &log)?;
            eprintln!("damper-lab: figure {}", path.display());
        }
        for e in &errors {
            eprintln!("damper-lab: {e}");
        }
        return Ok(());
    }
    // Text to stdout, which is often a pager or `head`: a reader that goes
    // away ends the listing quietly (exit 0), as it does for cat or grep.
    match print_frames(&db, &frames, &errors) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => return Ok(()),
        other => other?,
    }
    if !errors.is_empty() {
        eprintln!(
            "damper-lab: {} line(s) were not candump frames",
            errors.len()
        );
    }
    Ok(())
}

fn print_frames(
    db: &damper_ecu::files::dbc::Database,
    frames: &[damper_ecu::offline::candump::CandumpFrame],
    errors: &[impl std::fmt::Display],
) -> std::io::Result<()> {
    use std::io::Write;
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    for e in errors {
        writeln!(out, "({e})")?;
    }
    for f in frames {
        let ts = f
            .timestamp_s
            .map(|t| format!("({t:.6})"))
            .unwrap_or_default();
        if f.error || f.remote || f.extended {
            let what = if f.error {
                "error frame"
            } else if f.remote {
                "remote frame"
            } else {
                "extended id"
            };
            writeln!(out, "{ts} {:X} ({what}, not in the bus contract)", f.id)?;
            continue;
        }
        match db.decode_frame(f.id, &f.data) {
            Some((m, rows)) => {
                let mut note = "";
                if f.data.len() != m.dlc as usize {
                    note = "  LENGTH WRONG";
                } else if let Some(s) = m.signal("CRC") {
                    if frame_crc(f.id, &f.data, s.codec.first_byte()) as u64 != s.codec.raw(&f.data)
                    {
                        note = "  CRC WRONG";
                    }
                }
                let fields: Vec<String> = rows
                    .iter()
                    .map(|(name, v, unit, label)| match label {
                        Some(l) => format!("{name}: {l}"),
                        None if unit.is_empty() => format!("{name}: {v}"),
                        None => format!("{name}: {v} {unit}"),
                    })
                    .collect();
                writeln!(
                    out,
                    "{ts} {:03X} {}(\n    {}\n){note}",
                    f.id,
                    m.name,
                    fields.join(",\n    ")
                )?;
            }
            None => writeln!(out, "{ts} {:03X} (unknown to the DBC)", f.id)?,
        }
    }
    out.flush()
}

#[cfg(feature = "plot")]
fn plot_log(path: &Path, log: &damper_ecu::offline::decoded::DecodedLog) -> anyhow::Result<()> {
    let (dropped, missing) = log.marked();
    let title = format!(
        "candump log through the DBC: {} frames, {dropped} dropped (CRC/length, red), {missing} missing by the counters (orange)",
        log.rows.len()
    );
    damper_ecu::offline::plot::decoded_log(path, &title, &log.corners)
        .map_err(|e| anyhow::anyhow!(e))
}

#[cfg(not(feature = "plot"))]
fn plot_log(_: &Path, _: &damper_ecu::offline::decoded::DecodedLog) -> anyhow::Result<()> {
    anyhow::bail!("this build has no plotting (cargo feature `plot`)")
}
