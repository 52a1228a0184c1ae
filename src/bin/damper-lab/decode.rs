//! `damper-lab decode`: a candump log through the DBC, frame by frame, with
//! the CRC judged; lines that are not frames are reported with their number.
//! Any of the three shipped layouts (per corner, packed, CAN FD) decodes;
//! without `--dbc` the shipped daemon's (packed) one. With `--config` the
//! log is read through that daemon config's DBC, and the gain each of its
//! corners runs heads the output.

use damper_ecu::core::codec::frame_crc;
use damper_ecu::files::config::LoadedConfig;
use damper_ecu::files::dbc::Database;
use damper_ecu::offline::candump::{read_lines, CandumpError, LogLine};
use damper_ecu::offline::decoded::{
    CornerSample, CornerSink, CsvColumns, FrameStatus, LogDecoder, PlotSeries,
};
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

/// Largest log read from standard input, which is copied to a temporary
/// file first (a candump of one hour of four corners at 1 kHz in `-L`
/// format is about 1 GB). A log file is read where it is, at any size.
const MAX_STDIN_LOG_BYTES: u64 = 2 << 30;

#[derive(clap::Args)]
pub(crate) struct DecodeArgs {
    /// DBC file (default: dbc/damper-packed.dbc, the shipped config's
    /// packed layout, built in). `--dbc dbc/damper.dbc` for the per-corner
    /// layout, `--dbc dbc/damper-fd.dbc` for CAN FD.
    #[arg(long, conflicts_with = "config")]
    dbc: Option<PathBuf>,
    /// The daemon's config that ran on the bus: the log is read through its
    /// DBC, and each corner's gain (K, the file it comes from, the plant it
    /// was checked on) is listed before the frames (with --json, in the
    /// document's `gains`). A config the daemon would refuse is refused
    /// (exit 2) with its file, line and reason.
    #[arg(long, value_name = "CONFIG")]
    config: Option<PathBuf>,
    /// With a --config that authenticates messages: the key file, so that
    /// every frame of an authenticated message is verified as its receiver
    /// verifies it (status not_authentic, not_fresh or held when it does
    /// not pass).
    #[arg(long, requires = "config")]
    keys: Option<PathBuf>,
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
    /// One JSON document on stdout in place of the frame listing: the log,
    /// the DBC, the config and its corners' `gains` (with --config), frames
    /// by verdict (ok, crc_error, bad_length, unknown), frames missing by
    /// the counters and lines that are not frames. --csv and --plot are
    /// written as without it.
    #[arg(long)]
    json: bool,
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
/// a binary file), and refusing it at once keeps a wrong path from being
/// read to its end first.
const MAX_LOG_LINE_BYTES: usize = 64 << 10;

/// Lines that are not frames kept from the first pass to be printed; past
/// this many the log is read once more to print them, so memory stays
/// bounded by this whatever the log holds.
const ERRORS_KEPT: usize = 100_000;

/// The log, read as many times as `decode` needs: the file where it is, or
/// standard input copied to an unnamed temporary file first.
pub(crate) enum LogSource {
    File(PathBuf),
    Spooled(std::fs::File),
}

impl LogSource {
    pub(crate) fn open(file: Option<&Path>) -> anyhow::Result<Self> {
        match file {
            Some(p) => {
                // Opened here so that a missing file is refused before any work.
                std::fs::File::open(p).map_err(|e| {
                    crate::InvalidInput(format!("{}: cannot read: {e}", p.display()))
                })?;
                Ok(LogSource::File(p.to_path_buf()))
            }
            None => {
                let mut spool = tempfile::tempfile()
                    .map_err(|e| anyhow::anyhow!("a temporary file for standard input: {e}"))?;
                spool_bounded(std::io::stdin().lock(), &mut spool).map_err(|e| {
                    if e.kind() == std::io::ErrorKind::InvalidData {
                        anyhow::Error::from(crate::InvalidInput(format!(
                            "standard input: not a candump log: {e}"
                        )))
                    } else {
                        anyhow::anyhow!("standard input: {e}")
                    }
                })?;
                Ok(LogSource::Spooled(spool))
            }
        }
    }

    pub(crate) fn name(&self) -> String {
        match self {
            LogSource::File(p) => p.display().to_string(),
            LogSource::Spooled(_) => "standard input".into(),
        }
    }

    /// One pass over the log, line by line. An error of `each` (writing the
    /// output) is returned as it is; a log that is not one is an invalid input.
    pub(crate) fn read(
        &self,
        mut each: impl FnMut(usize, LogLine) -> std::io::Result<()>,
    ) -> anyhow::Result<()> {
        use std::io::{Seek, SeekFrom};
        let name = self.name();
        let reader: Box<dyn Read> = match self {
            LogSource::File(p) => Box::new(
                std::fs::File::open(p)
                    .map_err(|e| crate::InvalidInput(format!("{name}: cannot read: {e}")))?,
            ),
            LogSource::Spooled(f) => {
                let mut f = f.try_clone()?;
                f.seek(SeekFrom::Start(0))?;
                Box::new(f)
            }
        };
        let mut output_error = None;
        let read = read_lines(
            std::io::BufReader::with_capacity(256 << 10, reader),
            MAX_LOG_LINE_BYTES,
            |n, line| {
                each(n, line).map_err(|e| {
                    output_error = Some(e);
                    std::io::Error::other("output failed")
                })
            },
        );
        if let Some(e) = output_error {
            return Err(e.into());
        }
        read.map_err(|e| {
            if e.kind() == std::io::ErrorKind::InvalidData {
                crate::InvalidInput(format!("{name}: not a candump log: {e}")).into()
            } else {
                anyhow::anyhow!("{name}: {e}")
            }
        })
    }
}

/// Copies `input` to `out`, refusing more than [`MAX_STDIN_LOG_BYTES`] or a
/// line longer than [`MAX_LOG_LINE_BYTES`] as it goes.
fn spool_bounded(mut input: impl Read, out: &mut impl std::io::Write) -> std::io::Result<()> {
    let mut chunk = vec![0u8; 64 << 10];
    let (mut total, mut line_len, mut lines) = (0u64, 0usize, 1usize);
    loop {
        let n = match input.read(&mut chunk) {
            Ok(0) => return out.flush(),
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        let chunk = &chunk[..n];
        match chunk.iter().rposition(|&b| b == b'\n') {
            Some(last) => {
                lines += chunk.iter().filter(|&&b| b == b'\n').count();
                line_len = n - last - 1;
            }
            None => line_len += n,
        }
        if line_len > MAX_LOG_LINE_BYTES {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!(
                    "line {lines} is longer than {MAX_LOG_LINE_BYTES} bytes: not a file of this kind"
                ),
            ));
        }
        total += n as u64;
        if total > MAX_STDIN_LOG_BYTES {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("larger than {MAX_STDIN_LOG_BYTES} bytes: not a file of this kind (give the log as a file)"),
            ));
        }
        out.write_all(chunk)?;
    }
}

/// What the first pass over a log finds: enough to write the CSV header
/// and to scale the plot before the second pass decodes.
struct Scan {
    /// The first timestamp.
    t0_s: Option<f64>,
    frames: usize,
    /// The first [`ERRORS_KEPT`] lines that are not frames, and how many there are.
    errors: Vec<CandumpError>,
    errors_total: usize,
    columns: CsvColumns,
    /// The latest time of a corner's frame, at least 1 ms.
    t_end_s: f64,
    corner_frames: bool,
}

fn scan(source: &LogSource, decoder: &LogDecoder) -> anyhow::Result<Scan> {
    let mut scan = Scan {
        t0_s: None,
        frames: 0,
        errors: Vec::new(),
        errors_total: 0,
        columns: CsvColumns::default(),
        t_end_s: 1e-3,
        corner_frames: false,
    };
    source.read(|_, line| {
        match line {
            Ok(Some(f)) => {
                scan.frames += 1;
                if scan.t0_s.is_none() {
                    scan.t0_s = f.timestamp_s;
                }
                if let Some(m) = decoder.message_of(&f) {
                    scan.columns.add(m);
                }
                if decoder.corner_series_of(&f).next().is_some() {
                    scan.corner_frames = true;
                    let t_s = f.timestamp_s.map_or(0.0, |t| t - scan.t0_s.unwrap_or(0.0));
                    scan.t_end_s = scan.t_end_s.max(t_s);
                }
            }
            Ok(None) => {}
            Err(e) => {
                scan.errors_total += 1;
                if scan.errors.len() < ERRORS_KEPT {
                    scan.errors.push(e);
                }
            }
        }
        Ok(())
    })?;
    Ok(scan)
}

/// Every line of the log that is not a frame, in order, to `each`: from
/// the scan, or read again when there were more than it keeps.
fn each_error(
    source: &LogSource,
    scan: &Scan,
    mut each: impl FnMut(&CandumpError) -> std::io::Result<()>,
) -> anyhow::Result<()> {
    if scan.errors_total <= scan.errors.len() {
        for e in &scan.errors {
            each(e)?;
        }
        return Ok(());
    }
    source.read(|_, line| match line {
        Err(e) => each(&e),
        Ok(_) => Ok(()),
    })
}

/// A sink for the corners' samples when no plot is drawn.
struct NoPlot;

impl CornerSink for NoPlot {
    fn sample(&mut self, _: usize, _: CornerSample) {}
}

/// `decode` holds one line at a time (and, with `--plot`, the series
/// reduced to the figure's width): the log is read once to check it, find
/// its messages and its time span, and once more to decode it.
pub(crate) fn decode(args: DecodeArgs) -> anyhow::Result<()> {
    let config = match &args.config {
        Some(path) => Some(LoadedConfig::load(path)?),
        None => None,
    };
    for w in config.iter().flat_map(|c| &c.warnings) {
        eprintln!("damper-lab: warning: {w}");
    }
    let own_db;
    let db = match &config {
        Some(c) => &c.database,
        None => {
            own_db = load_dbc(args.dbc.as_deref(), PACKED_DBC)?;
            &own_db
        }
    };
    let header = config.as_ref().map(config_header).unwrap_or_default();
    let source = LogSource::open(args.file.as_deref())?;
    let mut decoder = LogDecoder::new(db);
    if let Some(secoc) = config.as_ref().and_then(|c| c.secoc.as_ref()) {
        // Freshness values and MACs after the signals: the CRCs cover the
        // authentic payloads, and with the keys every frame is verified.
        decoder = match recording_keys("decode", Some(secoc), args.keys.as_deref())? {
            Some(keys) => decoder.verified(secoc, &keys),
            None => decoder.authenticated(secoc),
        };
    } else {
        recording_keys("decode", None, args.keys.as_deref())?;
    }
    let scan = scan(&source, &decoder)?;
    let t0_s = scan.t0_s.unwrap_or(0.0);
    if args.csv.is_some() || args.plot.is_some() || args.json {
        // The listing is not printed: the header goes with the other notes.
        for line in &header {
            eprintln!("damper-lab: {line}");
        }
        let mut csv = match &args.csv {
            Some(path) => {
                let mut out = std::io::BufWriter::new(
                    std::fs::File::create(path)
                        .map_err(|e| anyhow::anyhow!("creating {}: {e}", path.display()))?,
                );
                scan.columns.write_header(&mut out)?;
                Some(out)
            }
            None => None,
        };
        let mut plot = args
            .plot
            .as_ref()
            .map(|_| PlotSeries::new(&decoder, PLOT_COLUMNS, scan.t_end_s));
        let (mut dropped, mut missing) = (0usize, 0u64);
        let mut by_status = [0u64; STATUSES.len()];
        source.read(|_, line| {
            let Ok(Some(f)) = line else {
                return Ok(());
            };
            let v = match &mut plot {
                Some(plot) => decoder.decode(&f, t0_s, plot),
                None => decoder.decode(&f, t0_s, &mut NoPlot),
            };
            by_status[STATUSES
                .iter()
                .position(|s| *s == v.status)
                .expect("every status")] += 1;
            if matches!(v.status, FrameStatus::CrcError | FrameStatus::BadLength) {
                dropped += 1;
            }
            missing += v.counter_gap.map_or(0, u64::from);
            match &mut csv {
                Some(out) => scan.columns.write_row(out, &f, &v),
                None => Ok(()),
            }
        })?;
        if let (Some(path), Some(mut out)) = (&args.csv, csv) {
            std::io::Write::flush(&mut out)?;
            eprintln!(
                "damper-lab: {} frames, {} signal columns -> {}",
                scan.frames,
                scan.columns.names.len(),
                path.display()
            );
            if !scan.corner_frames {
                eprintln!(
                    "damper-lab: no frame of a corner's message in the log: is {} its DBC?",
                    db.path.display()
                );
            }
        }
        if let (Some(path), Some(plot)) = (&args.plot, plot) {
            let title = format!(
                "candump log through the DBC: {} frames, {dropped} dropped (CRC/length, red), {missing} missing by the counters (orange)",
                scan.frames
            );
            plot_log(path, &title, &plot.finish(), scan.t_end_s)?;
            eprintln!("damper-lab: figure {}", path.display());
        }
        each_error(&source, &scan, |e| {
            eprintln!("damper-lab: {e}");
            Ok(())
        })?;
        if args.json {
            let doc = serde_json::json!({
                "log": source.name(),
                "dbc": db.path,
                "config": config.as_ref().map(|c| &c.path),
                "controller": config.as_ref().map(|c| c.file.controller.name()),
                "gains": config.as_ref().map(|c| {
                    c.corner_gains.iter().map(|g| g.report()).collect::<Vec<_>>()
                }),
                "frames": scan.frames,
                "status": STATUSES
                    .iter()
                    .zip(by_status)
                    .map(|(s, n)| (s.name().to_string(), serde_json::json!(n)))
                    .collect::<serde_json::Map<_, _>>(),
                "missing_by_counters": missing,
                "lines_not_frames": scan.errors_total,
                "csv": args.csv,
                "plot": args.plot,
            });
            use std::io::Write;
            let mut out = std::io::stdout().lock();
            match writeln!(out, "{doc:#}").and_then(|()| out.flush()) {
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => {}
                other => other?,
            }
        }
        return Ok(());
    }
    // Text to stdout, which is often a pager or `head`: a reader that goes
    // away ends the listing quietly (exit 0), as it does for cat or grep.
    match print_frames(&source, &scan, db, &header) {
        Err(e)
            if e.downcast_ref::<std::io::Error>()
                .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe) =>
        {
            return Ok(())
        }
        other => other?,
    }
    if scan.errors_total > 0 {
        eprintln!(
            "damper-lab: {} line(s) were not candump frames",
            scan.errors_total
        );
    }
    Ok(())
}

/// The verdicts, in the order the JSON document counts them.
/// The key file a tool's `--keys` names for a recording of the bus that
/// `secoc` describes, read and checked as the service's is; `None` without
/// `--keys` (said on stderr when the bus is authenticated: the MACs are
/// then not checked). `--keys` for a configuration without `[secoc]` is
/// bad input.
pub(crate) fn recording_keys(
    tool: &str,
    secoc: Option<&damper_ecu::files::secoc::SecocSettings>,
    keys: Option<&std::path::Path>,
) -> anyhow::Result<Option<damper_ecu::files::key::KeyRing>> {
    match (secoc, keys) {
        (Some(secoc), Some(path)) => Ok(Some(
            secoc
                .load_keys_from(path)
                .map_err(|e| crate::InvalidInput(e.to_string()))?,
        )),
        (Some(_), None) => {
            eprintln!("damper-lab: {tool}: the configuration authenticates messages; without --keys their MACs are not checked");
            Ok(None)
        }
        (None, Some(_)) => Err(crate::InvalidInput(
            "--keys: the configuration authenticates no message (no [secoc])".into(),
        )
        .into()),
        (None, None) => Ok(None),
    }
}

const STATUSES: [FrameStatus; 7] = [
    FrameStatus::Ok,
    FrameStatus::CrcError,
    FrameStatus::BadLength,
    FrameStatus::Unknown,
    FrameStatus::NotAuthentic,
    FrameStatus::NotFresh,
    FrameStatus::Held,
];

/// What `--config` puts before the frames: the config, its controller and
/// DBC, then each corner's gain as `--check-config` says it.
fn config_header(config: &LoadedConfig) -> Vec<String> {
    let mut lines = vec![format!(
        "config {}: controller {}, DBC {}",
        config.path.display(),
        config.file.controller.name(),
        config.database.path.display()
    )];
    lines.extend(
        config
            .corner_gains
            .iter()
            .map(|g| format!("  {}", g.describe())),
    );
    lines
}

/// The header, the lines that are not frames, then every frame, as text.
fn print_frames(
    source: &LogSource,
    scan: &Scan,
    db: &Database,
    header: &[String],
) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    for line in header {
        writeln!(out, "{line}")?;
    }
    each_error(source, scan, |e| writeln!(out, "({e})"))?;
    source.read(|_, line| match line {
        Ok(Some(f)) => print_frame(&mut out, db, &f),
        _ => Ok(()),
    })?;
    out.flush()?;
    Ok(())
}

/// One frame as text: its signals with units and value labels, and
/// `LENGTH WRONG` or `CRC WRONG` where the daemon would drop it.
fn print_frame(
    out: &mut impl std::io::Write,
    db: &Database,
    f: &damper_ecu::offline::candump::CandumpFrame,
) -> std::io::Result<()> {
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
        return writeln!(out, "{ts} {:X} ({what}, not in the bus contract)", f.id);
    }
    match db.decode_frame(f.id, &f.data) {
        Some((m, rows)) => {
            let mut note = "";
            if f.data.len() != m.dlc as usize {
                note = "  LENGTH WRONG";
            } else if let Some(s) = m.signal("CRC") {
                if frame_crc(f.id, &f.data, s.codec.first_byte()) as u64 != s.codec.raw(&f.data) {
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
            )
        }
        None => writeln!(out, "{ts} {:03X} (unknown to the DBC)", f.id),
    }
}

/// Pixel columns the plot's series are reduced to: the figure's width.
#[cfg(feature = "plot")]
const PLOT_COLUMNS: usize = damper_ecu::offline::plot::DECODED_LOG_WIDTH_PX as usize;
#[cfg(not(feature = "plot"))]
const PLOT_COLUMNS: usize = 1;

#[cfg(feature = "plot")]
fn plot_log(
    path: &Path,
    title: &str,
    corners: &[damper_ecu::offline::decoded::CornerSeries],
    t_end_s: f64,
) -> anyhow::Result<()> {
    damper_ecu::offline::plot::decoded_log(path, title, corners, t_end_s)
        .map_err(|e| anyhow::anyhow!(e))
}

#[cfg(not(feature = "plot"))]
fn plot_log(
    _: &Path,
    _: &str,
    _: &[damper_ecu::offline::decoded::CornerSeries],
    _: f64,
) -> anyhow::Result<()> {
    anyhow::bail!("this build has no plotting (cargo feature `plot`)")
}
