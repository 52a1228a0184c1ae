//! `damper-lab decode`: a candump log through the DBC, frame by frame, with
//! the CRC judged; lines that are not frames are reported with their number.

use damper_ecu::core::codec::frame_crc;
use damper_ecu::files::dbc::Database;
use damper_ecu::offline::candump::parse_log;
use std::io::Read;
use std::path::{Path, PathBuf};

/// The shipped DBC, built in so `decode` works from any directory.
pub(crate) const BUILTIN_DBC: &str = include_str!("../../../dbc/damper.dbc");

/// Largest log read (a candump of one hour of four corners at 1 kHz in `-L`
/// format is about 1 GB; anything bigger is not a log).
const MAX_LOG_BYTES: u64 = 2 << 30;

#[derive(clap::Args)]
pub(crate) struct DecodeArgs {
    /// DBC file (default: the shipped dbc/damper.dbc, built in).
    #[arg(long)]
    dbc: Option<PathBuf>,
    /// Log file; standard input if absent.
    file: Option<PathBuf>,
    /// Write the decoded signals as CSV columns (one row per frame) here.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Draw per corner deflection, rate and current setpoint (by mode) over
    /// time, with dropped frames marked (.png or .svg).
    #[arg(long)]
    plot: Option<PathBuf>,
}

/// The DBC at `path`, or the built-in one.
pub(crate) fn load_dbc(path: Option<&Path>) -> anyhow::Result<Database> {
    Ok(match path {
        Some(p) => Database::load(p)?,
        None => Database::parse(Path::new("<built-in dbc/damper.dbc>"), BUILTIN_DBC)?,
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
    let db = load_dbc(args.dbc.as_deref())?;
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
    for e in &errors {
        println!("({e})");
    }
    for f in &frames {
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
            println!("{ts} {:X} ({what}, not in the bus contract)", f.id);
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
                println!(
                    "{ts} {:03X} {}(\n    {}\n){note}",
                    f.id,
                    m.name,
                    fields.join(",\n    ")
                );
            }
            None => println!("{ts} {:03X} (unknown to the DBC)", f.id),
        }
    }
    if !errors.is_empty() {
        eprintln!(
            "damper-lab: {} line(s) were not candump frames",
            errors.len()
        );
    }
    Ok(())
}

#[cfg(feature = "plot")]
fn plot_log(path: &Path, log: &damper_ecu::offline::decoded::DecodedLog) -> anyhow::Result<()> {
    let dropped: usize = log
        .corners
        .iter()
        .map(|c| c.lvdt_bad.len() + c.command_bad.len())
        .sum();
    let title = format!(
        "candump log through the DBC: {} frames, {dropped} dropped (CRC/length, red marks)",
        log.rows.len()
    );
    damper_ecu::offline::plot::decoded_log(path, &title, &log.corners)
        .map_err(|e| anyhow::anyhow!(e))
}

#[cfg(not(feature = "plot"))]
fn plot_log(_: &Path, _: &damper_ecu::offline::decoded::DecodedLog) -> anyhow::Result<()> {
    anyhow::bail!("this build has no plotting (cargo feature `plot`)")
}
