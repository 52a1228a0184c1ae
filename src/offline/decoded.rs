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
    /// Authenticated message, checked with its key: the MAC does not
    /// verify (a forgery, a corrupted frame, another key).
    NotAuthentic,
    /// Authenticated message, checked with its key: authentic but not
    /// fresh (a replay of an earlier frame).
    NotFresh,
    /// Authenticated message, checked with its key: authentic, ahead of
    /// the receiver's window, held until the next frame confirms it (the
    /// first frame of a sender's run).
    Held,
}

impl FrameStatus {
    /// The word in the CSV.
    pub fn name(self) -> &'static str {
        match self {
            FrameStatus::Ok => "ok",
            FrameStatus::CrcError => "crc_error",
            FrameStatus::BadLength => "bad_length",
            FrameStatus::Unknown => "unknown",
            FrameStatus::NotAuthentic => "not_authentic",
            FrameStatus::NotFresh => "not_fresh",
            FrameStatus::Held => "held",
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
    /// Indices into `lvdt` where the line starts anew: the frame there came
    /// after a silence of more than [`SILENCE_STEPS`] times the median
    /// spacing of the corner's LVDT frames, which a plot shows as a gap,
    /// not as a straight line across it.
    pub lvdt_breaks: Vec<usize>,
    /// (t s, current setpoint A, mode raw) of good command frames.
    pub command: Vec<(f64, f64, u8)>,
    /// In series reduced to a plot's width ([`PlotSeries`]): (t s, lowest
    /// and highest setpoint A, mode raw) of the command frames of one mode
    /// within one pixel column, which a plot draws as a bar between the
    /// two, as the points of every frame there would cover it.
    pub command_ranges: Vec<(f64, f64, f64, u8)>,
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

/// What a frame gives one corner's series (times in s from the log's start).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CornerSample {
    /// A good LVDT frame: deflection m, rate m/s (NaN: the message has none).
    Lvdt(f64, f64, f64),
    /// A good command frame: current setpoint A, mode raw.
    Command(f64, f64, u8),
    /// An LVDT frame with a wrong CRC or length.
    LvdtBad(f64),
    /// A command frame with a wrong CRC or length.
    CommandBad(f64),
    /// A good LVDT frame after this many frames missing by the counter.
    LvdtGap(f64, u32),
    /// A good command frame after this many frames missing by the counter.
    CommandGap(f64, u32),
}

/// Where [`LogDecoder::decode`] puts the corners' samples: every one kept
/// ([`FullSeries`]) or reduced to what a plot of a given width shows
/// ([`PlotSeries`]).
pub trait CornerSink {
    /// `sample` of the corner at index `series` of [`LogDecoder::corners`].
    fn sample(&mut self, series: usize, sample: CornerSample);
}

/// The verdict on one frame.
#[derive(Debug, Clone, Copy)]
pub struct Verdict<'a> {
    /// Seconds from the first frame of the log (0 without timestamps).
    pub t_s: f64,
    /// Its message in the DBC (`None`: unknown id, error, remote or extended frame).
    pub message: Option<&'a MessageDef>,
    /// Verdict.
    pub status: FrameStatus,
    /// As [`DecodedRow::counter_gap`].
    pub counter_gap: Option<u32>,
}

/// Decodes a log one frame at a time, holding only the DBC's layouts and
/// each message's last counter: what `decode_log` does for a whole log in
/// memory, for a log of any length streamed through it.
pub struct LogDecoder<'a> {
    db: &'a Database,
    sources: Vec<CornerSignals>,
    views: HashMap<u32, Vec<CornerView<'a>>>,
    gaps: CounterGaps,
    /// Authenticated messages: id, bytes of the authentic payload (the CRC
    /// covers those; a freshness value and a MAC follow).
    authentic: Vec<(u32, usize)>,
    /// With the keys: every authenticated message verified.
    verifier: Option<crate::offline::authenticity::RecordingVerifier>,
}

impl<'a> LogDecoder<'a> {
    /// As [`LogDecoder::authenticated`], and with the keys every frame of
    /// an authenticated message verified as its receiver verifies it
    /// ([`crate::offline::authenticity`]): `not_authentic`, `not_fresh` or
    /// `held` when it does not pass.
    pub fn verified(
        self,
        secoc: &crate::files::secoc::SecocSettings,
        keys: &crate::files::key::KeyRing,
    ) -> Self {
        let mut decoder = self.authenticated(secoc);
        decoder.verifier = Some(crate::offline::authenticity::RecordingVerifier::new(
            secoc,
            keys,
            |_| true,
        ));
        decoder
    }

    /// Each verified message's counters (empty without keys).
    pub fn verification(&self) -> Vec<crate::offline::authenticity::VerifiedMessage> {
        self.verifier
            .as_ref()
            .map(|v| v.counters())
            .unwrap_or_default()
    }

    /// The messages `secoc` authenticates carry a freshness value and a MAC
    /// after their signals: the CRC is judged over the authentic payload
    /// alone (the MAC is not checked: no keys).
    pub fn authenticated(mut self, secoc: &crate::files::secoc::SecocSettings) -> Self {
        self.authentic = secoc
            .messages
            .iter()
            .map(|m| (m.id, m.profile.authentic_bytes()))
            .collect();
        self
    }

    /// A decoder of frames through `db`, its corners found by [`corner_signals`].
    pub fn new(db: &'a Database) -> Self {
        let sources = corner_signals(db);
        let views = corner_views(db, &sources);
        LogDecoder {
            db,
            sources,
            views,
            gaps: CounterGaps::default(),
            authentic: Vec::new(),
            verifier: None,
        }
    }

    /// The corners of the DBC, in the order of the sinks' `series` index.
    pub fn corners(&self) -> &[CornerSignals] {
        &self.sources
    }

    /// The DBC message of frame `f` (`None` for an unknown id and for
    /// error, remote and extended frames).
    pub fn message_of(&self, f: &CandumpFrame) -> Option<&'a MessageDef> {
        (!f.error && !f.remote && !f.extended)
            .then(|| self.db.message_by_id(f.id))
            .flatten()
    }

    /// The corner series (indices into [`LogDecoder::corners`]) that frame
    /// `f` feeds, good or bad.
    pub fn corner_series_of(&self, f: &CandumpFrame) -> impl Iterator<Item = usize> + '_ {
        self.message_of(f)
            .and_then(|m| self.views.get(&m.id))
            .into_iter()
            .flatten()
            .map(|v| v.series)
    }

    /// Judges frame `f` (its time taken from `t0_s`, the log's first
    /// timestamp), advances the message's counter and gives `sink` the
    /// corners' samples.
    pub fn decode(
        &mut self,
        f: &CandumpFrame,
        t0_s: f64,
        sink: &mut impl CornerSink,
    ) -> Verdict<'a> {
        let t_s = f.timestamp_s.map_or(0.0, |t| t - t0_s);
        let Some(m) = self.message_of(f) else {
            return Verdict {
                t_s,
                message: None,
                status: FrameStatus::Unknown,
                counter_gap: None,
            };
        };
        let covered = match self.authentic.iter().find(|a| a.0 == f.id) {
            Some(&(_, n)) => &f.data[..n.min(f.data.len())],
            None => &f.data[..],
        };
        let authenticity = match self.verifier.as_mut() {
            Some(v) if v.verifies(f.id) => Some(v.open(f.id, &f.data).map(|_| ())),
            _ => None,
        };
        let status = if f.data.len() != m.dlc as usize {
            FrameStatus::BadLength
        } else if let Some(Err(rejection)) = authenticity {
            match rejection {
                crate::core::secoc::Rejection::Freshness => FrameStatus::NotFresh,
                crate::core::secoc::Rejection::Window => FrameStatus::Held,
                crate::core::secoc::Rejection::Length { .. } => FrameStatus::BadLength,
                crate::core::secoc::Rejection::Mac => FrameStatus::NotAuthentic,
            }
        } else if m.signal("CRC").is_some_and(|s| {
            frame_crc(f.id, covered, s.codec.first_byte()) as u64 != s.codec.raw(&f.data)
        }) {
            FrameStatus::CrcError
        } else {
            FrameStatus::Ok
        };
        let good = status == FrameStatus::Ok;
        let counter_gap = match m.signal("Counter") {
            Some(c) if good => self.gaps.good(f.id, c.codec.raw(&f.data), c.codec.length),
            Some(_) => {
                self.gaps.bad(f.id);
                None
            }
            None => None,
        };
        for view in self.views.get(&m.id).into_iter().flatten() {
            let sample = |lvdt: CornerSample, command: CornerSample| {
                if view.lvdt {
                    lvdt
                } else {
                    command
                }
            };
            if !good {
                sink.sample(
                    view.series,
                    sample(CornerSample::LvdtBad(t_s), CornerSample::CommandBad(t_s)),
                );
                continue;
            }
            if let Some(missing) = counter_gap.filter(|&n| n > 0) {
                sink.sample(
                    view.series,
                    sample(
                        CornerSample::LvdtGap(t_s, missing),
                        CornerSample::CommandGap(t_s, missing),
                    ),
                );
            }
            let main = view.main.codec.decode(&f.data);
            let second = view.second.map(|s| s.codec.decode(&f.data));
            sink.sample(
                view.series,
                sample(
                    CornerSample::Lvdt(t_s, main, second.unwrap_or(f64::NAN)),
                    CornerSample::Command(t_s, main, second.unwrap_or(0.0) as u8),
                ),
            );
        }
        Verdict {
            t_s,
            message: Some(m),
            status,
            counter_gap,
        }
    }
}

/// Every sample of every corner, in memory.
pub struct FullSeries {
    series: Vec<CornerSeries>,
    seen: Vec<bool>,
}

impl FullSeries {
    /// Empty series for `decoder`'s corners.
    pub fn new(decoder: &LogDecoder) -> Self {
        FullSeries {
            series: decoder
                .corners()
                .iter()
                .map(|s| CornerSeries {
                    corner: s.corner.to_string(),
                    ..Default::default()
                })
                .collect(),
            seen: vec![false; decoder.corners().len()],
        }
    }

    /// The series of the corners that had a frame, FL to RR.
    pub fn finish(self) -> Vec<CornerSeries> {
        self.series
            .into_iter()
            .zip(self.seen)
            .filter_map(|(mut s, seen)| {
                let mut steps: Vec<f64> = s.lvdt.windows(2).map(|w| w[1].0 - w[0].0).collect();
                steps.sort_by(f64::total_cmp);
                let limit =
                    SILENCE_STEPS * steps.get(steps.len() / 2).copied().unwrap_or(f64::INFINITY);
                s.lvdt_breaks = (1..s.lvdt.len())
                    .filter(|&i| s.lvdt[i].0 - s.lvdt[i - 1].0 > limit)
                    .collect();
                seen.then_some(s)
            })
            .collect()
    }
}

/// A silence longer than this many median frame spacings breaks a
/// corner's LVDT line ([`CornerSeries::lvdt_breaks`]).
pub const SILENCE_STEPS: f64 = 3.0;

/// Spacings of frames, counted in buckets an eighth of an octave wide from
/// 1 µs up (bucket 0: no time between them): their median within 9 %, in
/// fixed memory.
#[derive(Debug, Clone)]
struct StepHistogram {
    counts: Vec<u64>,
}

impl StepHistogram {
    const BUCKETS: usize = 8 * 40 + 1;

    fn new() -> Self {
        StepHistogram {
            counts: vec![0; Self::BUCKETS],
        }
    }

    fn bucket(step_s: f64) -> usize {
        if step_s > 0.0 {
            let octaves = (step_s / 1e-6).log2();
            ((8.0 * octaves).floor().max(0.0) as usize + 1).min(Self::BUCKETS - 1)
        } else {
            0
        }
    }

    fn add(&mut self, step_s: f64) {
        self.counts[Self::bucket(step_s)] += 1;
    }

    /// The median spacing (the middle of its bucket), `None` for no spacing.
    fn median_s(&self) -> Option<f64> {
        let total: u64 = self.counts.iter().sum();
        let mut below = 0;
        for (i, &n) in self.counts.iter().enumerate() {
            below += n;
            if n > 0 && 2 * below > total {
                return Some(if i == 0 {
                    0.0
                } else {
                    1e-6 * 2f64.powf((i as f64 - 0.5) / 8.0)
                });
            }
        }
        None
    }
}

impl CornerSink for FullSeries {
    fn sample(&mut self, series: usize, sample: CornerSample) {
        self.seen[series] = true;
        let c = &mut self.series[series];
        match sample {
            CornerSample::Lvdt(t, d, r) => c.lvdt.push((t, d, r)),
            CornerSample::Command(t, i, m) => c.command.push((t, i, m)),
            CornerSample::LvdtBad(t) => c.lvdt_bad.push(t),
            CornerSample::CommandBad(t) => c.command_bad.push(t),
            CornerSample::LvdtGap(t, n) => c.lvdt_gaps.push((t, n)),
            CornerSample::CommandGap(t, n) => c.command_gaps.push((t, n)),
        }
    }
}

/// A kept LVDT sample, with its place in the log.
type LvdtPick = Option<(u64, (f64, f64, f64))>;
/// A kept command sample, with its place in the log.
type CommandPick = Option<(u64, (f64, f64, u8))>;

/// One pixel column of one corner in [`PlotSeries`]: the frames that show
/// there, each with its place in the log (to keep them in log order).
#[derive(Debug, Clone, Default)]
struct PlotColumn {
    /// First and last LVDT frame, and the lowest and highest deflection and
    /// rate: the line through them covers what every frame of the column
    /// would draw.
    lvdt: [LvdtPick; 6],
    /// Per mode (0-3), the lowest and highest setpoint.
    command: [[CommandPick; 2]; 4],
    lvdt_bad: Option<f64>,
    command_bad: Option<f64>,
    lvdt_gap: Option<(f64, u32)>,
    command_gap: Option<(f64, u32)>,
    /// The time from the LVDT frame before to the column's first.
    lvdt_silence_s: Option<f64>,
}

/// The corners' samples reduced to what a plot `columns` pixels wide over
/// `0..t_end_s` shows: per pixel column and series, the first, last,
/// lowest and highest point (setpoints per mode), and the first mark of a
/// dropped frame and of a counter gap. Memory is fixed by the width, not
/// by the log's length; a log with fewer frames than columns keeps every
/// one.
pub struct PlotSeries {
    columns: usize,
    t_end_s: f64,
    corners: Vec<String>,
    bins: Vec<Vec<PlotColumn>>,
    seen: Vec<bool>,
    order: u64,
    /// Per corner, the last LVDT frame's time and the spacings of them all.
    last_lvdt_s: Vec<Option<f64>>,
    steps: Vec<StepHistogram>,
}

impl PlotSeries {
    /// Empty series for `decoder`'s corners, `columns` (at least 1) over
    /// `0..t_end_s`.
    pub fn new(decoder: &LogDecoder, columns: usize, t_end_s: f64) -> Self {
        let columns = columns.max(1);
        PlotSeries {
            columns,
            t_end_s,
            corners: decoder
                .corners()
                .iter()
                .map(|c| c.corner.to_string())
                .collect(),
            bins: vec![vec![PlotColumn::default(); columns]; decoder.corners().len()],
            seen: vec![false; decoder.corners().len()],
            order: 0,
            last_lvdt_s: vec![None; decoder.corners().len()],
            steps: vec![StepHistogram::new(); decoder.corners().len()],
        }
    }

    fn column(&self, t_s: f64) -> usize {
        let x = t_s / self.t_end_s * self.columns as f64;
        if x.is_finite() && x > 0.0 {
            (x as usize).min(self.columns - 1)
        } else {
            0
        }
    }

    /// The series of the corners that had a frame, FL to RR, in log order;
    /// a line breaks where a silence of more than [`SILENCE_STEPS`] median
    /// spacings ends at a column's first frame (a shorter one, or one within
    /// a column, is narrower than a pixel column there).
    pub fn finish(self) -> Vec<CornerSeries> {
        let mut out = Vec::new();
        for (((corner, bins), seen), steps) in self
            .corners
            .into_iter()
            .zip(self.bins)
            .zip(self.seen)
            .zip(self.steps)
        {
            if !seen {
                continue;
            }
            let limit = SILENCE_STEPS * steps.median_s().unwrap_or(f64::INFINITY);
            let mut c = CornerSeries {
                corner,
                ..Default::default()
            };
            for bin in bins {
                if bin.lvdt_silence_s.is_some_and(|s| s > limit) && !c.lvdt.is_empty() {
                    c.lvdt_breaks.push(c.lvdt.len());
                }
                let mut lvdt: Vec<(u64, (f64, f64, f64))> =
                    bin.lvdt.iter().flatten().copied().collect();
                lvdt.sort_by_key(|p| p.0);
                lvdt.dedup_by_key(|p| p.0);
                c.lvdt.extend(lvdt.into_iter().map(|p| p.1));
                let mut command: Vec<(u64, (f64, f64, u8))> =
                    bin.command.iter().flatten().flatten().copied().collect();
                for [lo, hi] in &bin.command {
                    if let (Some((_, lo)), Some((_, hi))) = (lo, hi) {
                        if hi.1 > lo.1 {
                            c.command_ranges.push((lo.0.min(hi.0), lo.1, hi.1, lo.2));
                        }
                    }
                }
                command.sort_by_key(|p| p.0);
                command.dedup_by_key(|p| p.0);
                c.command.extend(command.into_iter().map(|p| p.1));
                c.lvdt_bad.extend(bin.lvdt_bad);
                c.command_bad.extend(bin.command_bad);
                c.lvdt_gaps.extend(bin.lvdt_gap);
                c.command_gaps.extend(bin.command_gap);
            }
            out.push(c);
        }
        out
    }
}

/// Keeps `point` in `slot` if `better` says it beats the one there.
fn keep<T: Copy>(
    slot: &mut Option<(u64, T)>,
    order: u64,
    point: T,
    better: impl Fn(&T, &T) -> bool,
) {
    if slot.as_ref().is_none_or(|(_, old)| better(&point, old)) {
        *slot = Some((order, point));
    }
}

impl CornerSink for PlotSeries {
    fn sample(&mut self, series: usize, sample: CornerSample) {
        self.seen[series] = true;
        self.order += 1;
        let order = self.order;
        let t = match sample {
            CornerSample::Lvdt(t, ..)
            | CornerSample::Command(t, ..)
            | CornerSample::LvdtBad(t)
            | CornerSample::CommandBad(t)
            | CornerSample::LvdtGap(t, _)
            | CornerSample::CommandGap(t, _) => t,
        };
        let column = self.column(t);
        let bin = &mut self.bins[series][column];
        match sample {
            CornerSample::Lvdt(t, d, r) => {
                let p = (t, d, r);
                if let Some(last) = self.last_lvdt_s[series].replace(t) {
                    self.steps[series].add(t - last);
                    if bin.lvdt[0].is_none() {
                        bin.lvdt_silence_s = Some(t - last);
                    }
                }
                let [first, last, d_lo, d_hi, r_lo, r_hi] = &mut bin.lvdt;
                keep(first, order, p, |_, _| false);
                keep(last, order, p, |_, _| true);
                keep(d_lo, order, p, |a, b| a.1 < b.1);
                keep(d_hi, order, p, |a, b| a.1 > b.1);
                keep(r_lo, order, p, |a, b| a.2 < b.2);
                keep(r_hi, order, p, |a, b| a.2 > b.2);
            }
            CornerSample::Command(t, i, m) => {
                let p = (t, i, m);
                let [lo, hi] = &mut bin.command[usize::from(m.min(3))];
                keep(lo, order, p, |a, b| a.1 < b.1);
                keep(hi, order, p, |a, b| a.1 > b.1);
            }
            CornerSample::LvdtBad(t) => {
                bin.lvdt_bad.get_or_insert(t);
            }
            CornerSample::CommandBad(t) => {
                bin.command_bad.get_or_insert(t);
            }
            CornerSample::LvdtGap(t, n) => {
                bin.lvdt_gap.get_or_insert((t, n));
            }
            CornerSample::CommandGap(t, n) => {
                bin.command_gap.get_or_insert((t, n));
            }
        }
    }
}

/// The CSV columns of a log: `MESSAGE.Signal` for every signal of every
/// message seen, messages in the order of their first frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CsvColumns {
    /// The column names.
    pub names: Vec<String>,
    /// Per message id, its first column.
    start: HashMap<u32, usize>,
}

impl CsvColumns {
    /// Adds message `m`'s columns if they are not there yet; its first column.
    pub fn add(&mut self, m: &MessageDef) -> usize {
        if let Some(&start) = self.start.get(&m.id) {
            return start;
        }
        let start = self.names.len();
        self.names
            .extend(m.signals.iter().map(|s| format!("{}.{}", m.name, s.name)));
        self.start.insert(m.id, start);
        start
    }

    /// The header line.
    pub fn write_header(&self, out: &mut impl Write) -> std::io::Result<()> {
        write!(out, "t_s,id,message,status,counter_gap")?;
        for c in &self.names {
            write!(out, ",{c}")?;
        }
        writeln!(out)
    }

    /// The row of frame `f` (judged `v`): its message's signals in their
    /// columns (which [`CsvColumns::add`] must have been given), the others
    /// empty.
    pub fn write_row(
        &self,
        out: &mut impl Write,
        f: &CandumpFrame,
        v: &Verdict,
    ) -> std::io::Result<()> {
        let (message, values) = match v.message {
            Some(m) => (m.name.as_str(), Some((self.start[&m.id], m))),
            None => ("", None),
        };
        let mut cells = (0..self.names.len()).map(|i| {
            values.and_then(|(start, m)| {
                let s = m.signals.get(i.checked_sub(start)?)?;
                Some(s.codec.decode(&f.data))
            })
        });
        write_csv_row(
            out,
            v.t_s,
            f.id,
            message,
            v.status,
            v.counter_gap,
            &mut cells,
        )
    }
}

/// One CSV row: `t_s,id,message,status,counter_gap`, then the cells
/// (empty where `None`).
fn write_csv_row(
    out: &mut impl Write,
    t_s: f64,
    id: u32,
    message: &str,
    status: FrameStatus,
    counter_gap: Option<u32>,
    cells: &mut dyn Iterator<Item = Option<f64>>,
) -> std::io::Result<()> {
    write!(out, "{t_s:.6},{id:03X},{message},{},", status.name())?;
    if let Some(n) = counter_gap {
        write!(out, "{n}")?;
    }
    for cell in cells {
        match cell {
            Some(v) => write!(out, ",{v}")?,
            None => write!(out, ",")?,
        }
    }
    writeln!(out)
}

/// Decodes `frames` through `db`, all in memory (see [`LogDecoder`] for a
/// log of any length).
pub fn decode_log(db: &Database, frames: &[CandumpFrame]) -> DecodedLog {
    let t0 = frames.iter().find_map(|f| f.timestamp_s).unwrap_or(0.0);
    let mut decoder = LogDecoder::new(db);
    let mut series = FullSeries::new(&decoder);
    let mut columns = CsvColumns::default();
    let mut rows = Vec::with_capacity(frames.len());
    for f in frames {
        let v = decoder.decode(f, t0, &mut series);
        let mut values = Vec::new();
        if let Some(m) = v.message {
            let start = columns.add(m);
            values = vec![None; columns.names.len()];
            for (i, s) in m.signals.iter().enumerate() {
                values[start + i] = Some(s.codec.decode(&f.data));
            }
        }
        rows.push(DecodedRow {
            t_s: v.t_s,
            id: f.id,
            message: v.message.map(|m| m.name.clone()).unwrap_or_default(),
            status: v.status,
            counter_gap: v.counter_gap,
            values,
        });
    }
    DecodedLog {
        columns: columns.names,
        rows,
        corners: series.finish(),
    }
}

/// The end of the time axis of a plot of `corners`: the latest time of any
/// of their frames, good or dropped (at least 1 ms).
pub fn time_end_s(corners: &[CornerSeries]) -> f64 {
    corners
        .iter()
        .flat_map(|c| {
            c.lvdt
                .iter()
                .map(|p| p.0)
                .chain(c.command.iter().map(|p| p.0))
                .chain(c.lvdt_bad.iter().copied())
                .chain(c.command_bad.iter().copied())
        })
        .fold(1e-3, f64::max)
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
            let mut cells = (0..self.columns.len()).map(|i| r.values.get(i).copied().flatten());
            write_csv_row(
                out,
                r.t_s,
                r.id,
                &r.message,
                r.status,
                r.counter_gap,
                &mut cells,
            )?;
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

    /// `n` LVDT_FL frames of dbc/damper.dbc 1 ms apart (a 1 s sine of
    /// deflection), frames `silent` left out, frames `bad` with a wrong CRC.
    fn lvdt_log(
        db: &Database,
        n: usize,
        silent: std::ops::Range<usize>,
        bad: &[usize],
    ) -> Vec<CandumpFrame> {
        let lvdt =
            LvdtLayout::from_dbc(db, "LVDT_FL", "Deflection", Some("DeflectionRate")).unwrap();
        (0..n)
            .filter(|i| !silent.contains(i))
            .map(|i| {
                let phase = std::f64::consts::TAU * i as f64 / 1000.0;
                let mut data = lvdt.encode(0.02 * phase.sin(), 0.1 * phase.cos(), (i % 16) as u8);
                if bad.contains(&i) {
                    data[7] ^= 0x5A;
                }
                frame(0.001 * i as f64, lvdt.id, &data)
            })
            .collect()
    }

    fn through(db: &Database, frames: &[CandumpFrame], sink: &mut impl CornerSink) {
        let mut decoder = LogDecoder::new(db);
        for f in frames {
            decoder.decode(f, 100.0, sink);
        }
    }

    #[test]
    fn a_plot_keeps_a_few_points_per_pixel_column_with_the_extremes_and_the_marks() {
        let db = db();
        // 20 000 frames over 20 s into 100 columns of 0.2 s; a silence from
        // 12 s to 14.005 s (5 frames missing by the 4-bit counter); three dropped frames in one column, one in another.
        let frames = lvdt_log(&db, 20_000, 12_000..14_005, &[5_000, 5_010, 5_020, 17_000]);
        let decoder = LogDecoder::new(&db);
        let mut plot = PlotSeries::new(&decoder, 100, 20.0);
        through(&db, &frames, &mut plot);
        let mut full = FullSeries::new(&decoder);
        through(&db, &frames, &mut full);
        let (plot, full) = (plot.finish(), full.finish());
        assert_eq!((plot.len(), full.len()), (1, 1));
        let (p, f) = (&plot[0], &full[0]);
        assert!(f.lvdt.len() > 17_000);
        assert!(p.lvdt.len() <= 6 * 100, "{} points", p.lvdt.len());
        let extreme = |points: &[(f64, f64, f64)], get: fn(&(f64, f64, f64)) -> f64| {
            points
                .iter()
                .map(get)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                    (lo.min(v), hi.max(v))
                })
        };
        assert_eq!(extreme(&p.lvdt, |q| q.1), extreme(&f.lvdt, |q| q.1));
        assert_eq!(extreme(&p.lvdt, |q| q.2), extreme(&f.lvdt, |q| q.2));
        // In log order, first and last frames kept.
        assert!(p.lvdt.windows(2).all(|w| w[0].0 <= w[1].0));
        assert_eq!(p.lvdt.first(), f.lvdt.first());
        assert_eq!(p.lvdt.last(), f.lvdt.last());
        // One mark per column that has dropped frames.
        assert_eq!(f.lvdt_bad.len(), 4);
        assert_eq!(p.lvdt_bad, [5.0, 17.0]);
        // The silence breaks the line once, in both.
        assert_eq!(f.lvdt_breaks.len(), 1);
        assert!((f.lvdt[f.lvdt_breaks[0]].0 - 14.005).abs() < 1e-9);
        assert_eq!(p.lvdt_breaks.len(), 1);
        assert!((p.lvdt[p.lvdt_breaks[0]].0 - 14.005).abs() < 1e-9);
        // The counter gap of the silence: marked in both.
        assert_eq!(f.lvdt_gaps.len(), 1);
        assert!((f.lvdt_gaps[0].0 - 14.005).abs() < 1e-9 && f.lvdt_gaps[0].1 == 5);
        assert_eq!(p.lvdt_gaps, f.lvdt_gaps);
    }

    #[test]
    fn a_plot_of_a_log_shorter_than_its_width_keeps_every_point() {
        let db = db();
        let frames = lvdt_log(&db, 300, 100..150, &[20]);
        let decoder = LogDecoder::new(&db);
        let mut plot = PlotSeries::new(
            &decoder,
            1500,
            time_end_s(&decode_log(&db, &frames).corners),
        );
        through(&db, &frames, &mut plot);
        let plot = plot.finish();
        let full = decode_log(&db, &frames).corners;
        assert_eq!(plot[0].lvdt, full[0].lvdt);
        assert_eq!(plot[0].lvdt_bad, full[0].lvdt_bad);
        assert_eq!(plot[0].lvdt_gaps, full[0].lvdt_gaps);
        assert_eq!(plot[0].lvdt_breaks, full[0].lvdt_breaks);
        assert_eq!(full[0].lvdt_breaks.len(), 1);
    }

    #[test]
    fn setpoints_in_a_pixel_column_are_kept_as_their_range_per_mode() {
        let db = db();
        let cmd = CommandLayout::from_dbc(&db, "DAMPER_CMD_FL", "CurrentSetpoint", "Mode").unwrap();
        let frames: Vec<CandumpFrame> = (0..1000)
            .map(|i| {
                let mode = if i % 2 == 0 {
                    Mode::SemiActive
                } else {
                    Mode::FailSafe
                };
                let current = if mode == Mode::FailSafe {
                    0.5
                } else {
                    0.001 * (i % 100) as f64
                };
                frame(
                    0.001 * i as f64,
                    cmd.id,
                    &cmd.encode(current, mode, (i % 16) as u8).0,
                )
            })
            .collect();
        let decoder = LogDecoder::new(&db);
        let mut plot = PlotSeries::new(&decoder, 10, 1.0);
        through(&db, &frames, &mut plot);
        let c = &plot.finish()[0];
        // Per column: the semi-active lowest and highest, the fail-safe one.
        assert!(c.command.len() <= 10 * 3, "{}", c.command.len());
        assert_eq!(c.command_ranges.len(), 10);
        for &(_, lo, hi, mode) in &c.command_ranges {
            assert_eq!(mode, 1);
            assert!(lo <= 0.0025 && hi >= 0.0965, "{lo} {hi}");
        }
        assert!(c
            .command
            .iter()
            .any(|p| p.2 == 2 && (p.1 - 0.5).abs() < 1e-9));
    }
}
