//! The six panels of the paper's Figures 10 and 11: body acceleration, its
//! PSD, deflection, NDTL, damper force and current, one line per suspension;
//! the full car's heave, pitch and roll accelerations.
//! PNG or SVG by the file's extension. Both need a TrueType font, PNG to draw
//! its text and SVG to measure it (the SVG names the family `sans-serif`
//! and the viewer draws it): the first of DejaVu Sans / Liberation Sans
//! found (Debian: fonts-dejavu-core).

use crate::sim::full_car::FullCarTrace;
use crate::sim::metrics::welch_psd;
use crate::sim::Trace;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

const FONTS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

/// Registers the first font of [`FONTS`] found as `sans-serif`, once per
/// process; every later call gives the first call's outcome.
fn register_font() -> Result<(), String> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            let bytes = FONTS
                .iter()
                .find_map(|p| std::fs::read(p).ok())
                .ok_or_else(|| {
                    format!(
                        "no TrueType font found (looked for {}; Debian: apt-get install fonts-dejavu-core)",
                        FONTS.join(", ")
                    )
                })?;
            plotters::style::register_font(
                "sans-serif",
                FontStyle::Normal,
                Box::leak(bytes.into_boxed_slice()),
            )
            .map_err(|_| "font file is not a valid TrueType font".to_string())
        })
        .clone()
}

/// PNG or SVG by the file's extension, one drawing function for both
/// backends (both lay text out with the TrueType font registered first).
macro_rules! render {
    ($path:expr, $size:expr, |$root:ident| $draw:expr) => {{
        register_font()?;
        if $path.extension().is_some_and(|e| e == "svg") {
            let $root = SVGBackend::new($path, $size).into_drawing_area();
            $draw
        } else {
            let $root = BitMapBackend::new($path, $size).into_drawing_area();
            $draw
        }
    }};
}

/// The marks of frames missing by the counters in [`decoded_log`].
const GAP_COLOUR: RGBColor = RGBColor(230, 120, 0);

const COLOURS: [RGBColor; 4] = [
    RGBColor(120, 120, 120),
    RGBColor(200, 40, 40),
    RGBColor(30, 90, 200),
    RGBColor(40, 150, 60),
];

/// Draws the six panels for the named traces into `path` (.png or .svg).
pub fn six_panels(
    path: &Path,
    title: &str,
    traces: &[(&str, &Trace)],
    sample_rate_hz: f64,
) -> Result<(), String> {
    render!(path, (1400, 1050), |root| draw(
        &root,
        title,
        traces,
        sample_rate_hz
    ))
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    traces: &[(&str, &Trace)],
    fs: f64,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |err: DrawingAreaErrorKind<DB::ErrorType>| err.to_string();
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(title, ("sans-serif", 26)).map_err(e)?;
    let panels = root.split_evenly((3, 2));
    type Getter = fn(&Trace) -> &Vec<f64>;
    let series: [(&str, &str, Getter); 5] = [
        ("(a) Vertical acceleration", "m/s²", |t| &t.body_accel_mps2),
        ("(c) Suspension deflection", "m", |t| &t.deflection_m),
        ("(d) Normalised dynamic tyre load", "-", |t| &t.ndtl),
        ("(e) Damper force", "N", |t| &t.damper_force_n),
        ("(f) MR damper current", "A", |t| &t.current_a),
    ];
    let slots = [0usize, 2, 3, 4, 5];
    for ((name, unit, get), slot) in series.iter().zip(slots) {
        let lines: Vec<(&str, &[f64], &[f64])> = traces
            .iter()
            .map(|(label, tr)| (*label, tr.time_s.as_slice(), get(tr).as_slice()))
            .collect();
        time_series_panel(&panels[slot], name, unit, &lines).map_err(e)?;
    }
    // (b) PSD of acceleration, 0–20 Hz.
    let psds: Vec<(Vec<f64>, Vec<f64>)> = traces
        .iter()
        .map(|(_, tr)| welch_psd(&tr.body_accel_mps2, fs))
        .collect();
    let hi = psds
        .iter()
        .flat_map(|(f, p)| {
            f.iter()
                .zip(p)
                .filter(|(f, _)| **f <= 20.0)
                .map(|(_, p)| *p)
        })
        .fold(1e-12, f64::max);
    let mut chart = ChartBuilder::on(&panels[1])
        .caption("(b) Vertical acceleration PSD", ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..20.0, 0.0..hi * 1.05)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("f [Hz]")
        .y_desc("(m/s²)²/Hz")
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(e)?;
    for (i, ((label, _), (f, p))) in traces.iter().zip(&psds).enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        chart
            .draw_series(LineSeries::new(
                f.iter()
                    .zip(p)
                    .filter(|(f, _)| **f <= 20.0)
                    .map(|(f, p)| (*f, *p)),
                colour.stroke_width(2),
            ))
            .map_err(e)?
            .label(*label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], colour.stroke_width(2)));
    }
    legend(&mut chart).map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}

/// Heave, pitch and roll acceleration of full-car runs over time, one line
/// per named trace, one panel each: what `damper-lab sim --full-car --plot`
/// draws (.png or .svg).
pub fn full_car_accelerations(
    path: &Path,
    title: &str,
    traces: &[(&str, &FullCarTrace)],
) -> Result<(), String> {
    render!(path, (1200, 1050), |root| draw_full_car(
        &root, title, traces
    ))
}

fn draw_full_car<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    traces: &[(&str, &FullCarTrace)],
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |err: DrawingAreaErrorKind<DB::ErrorType>| err.to_string();
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(title, ("sans-serif", 26)).map_err(e)?;
    let panels = root.split_evenly((3, 1));
    type Getter = fn(&FullCarTrace) -> &Vec<f64>;
    let series: [(&str, &str, Getter); 3] = [
        ("Heave acceleration (CG, up +)", "m/s²", |t| {
            &t.heave_accel_mps2
        }),
        ("Pitch acceleration (nose-down +)", "rad/s²", |t| {
            &t.pitch_accel_radps2
        }),
        ("Roll acceleration (left up +)", "rad/s²", |t| {
            &t.roll_accel_radps2
        }),
    ];
    for ((name, unit, get), panel) in series.iter().zip(panels.iter()) {
        let lines: Vec<(&str, &[f64], &[f64])> = traces
            .iter()
            .map(|(label, tr)| (*label, tr.time_s.as_slice(), get(tr).as_slice()))
            .collect();
        time_series_panel(panel, name, unit, &lines).map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// One time-series panel: each `(label, time_s, values)` line in its colour,
/// the y range from the data with 5 % margin (a flat line, zero roll on a
/// symmetric road say, gets ±0.5 around it), the legend.
fn time_series_panel<DB: DrawingBackend>(
    panel: &DrawingArea<DB, plotters::coord::Shift>,
    name: &str,
    unit: &str,
    lines: &[(&str, &[f64], &[f64])],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut t_end: f64 = 0.0;
    for (_, time_s, values) in lines {
        for v in values.iter() {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
        t_end = t_end.max(time_s.last().copied().unwrap_or(0.0));
    }
    if hi <= lo {
        (lo, hi) = if lo.is_finite() {
            (lo - 0.5, lo + 0.5)
        } else {
            (-0.5, 0.5)
        };
    }
    let pad = 0.05 * (hi - lo);
    let mut chart = ChartBuilder::on(panel)
        .caption(name, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_end.max(1e-3), (lo - pad)..(hi + pad))?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc(unit)
        .label_style(("sans-serif", 12))
        .draw()?;
    for (i, (label, time_s, values)) in lines.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        chart
            .draw_series(LineSeries::new(
                time_s.iter().zip(values.iter()).map(|(t, v)| (*t, *v)),
                colour.stroke_width(2),
            ))?
            .label(*label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], colour.stroke_width(2)));
    }
    legend(&mut chart)
}

/// The legend box, the same on every panel.
fn legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<
        'a,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 12))
        .draw()
}

/// Magnitude from road velocity ω = żr to each performance output (body
/// acceleration, deflection/zmax, NDTL), one line per system, log-log:
/// what `damper-lab analyze --plot` draws.
pub fn bode_magnitudes(
    path: &Path,
    title: &str,
    frequencies_hz: &[f64],
    systems: &[(&str, Vec<[f64; 3]>)],
) -> Result<(), String> {
    render!(path, (1400, 500), |root| draw_bode(
        &root,
        title,
        frequencies_hz,
        systems
    ))
}

fn draw_bode<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    frequencies_hz: &[f64],
    systems: &[(&str, Vec<[f64; 3]>)],
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |err: DrawingAreaErrorKind<DB::ErrorType>| err.to_string();
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(title, ("sans-serif", 24)).map_err(e)?;
    let panels = root.split_evenly((1, 3));
    let names = [
        ("Body acceleration / road velocity", "(m/s²)/(m/s)"),
        ("Deflection/zmax / road velocity", "1/(m/s)"),
        ("NDTL / road velocity", "1/(m/s)"),
    ];
    let (f_lo, f_hi) = (
        frequencies_hz.first().copied().unwrap_or(0.1),
        frequencies_hz.last().copied().unwrap_or(100.0),
    );
    for (output, (name, unit)) in names.iter().enumerate() {
        let values = systems
            .iter()
            .flat_map(|(_, m)| m.iter().map(move |r| r[output]))
            .filter(|v| v.is_finite() && *v > 0.0);
        let (lo, hi) = values.fold((f64::INFINITY, 0.0f64), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
        let (lo, hi) = if hi > 0.0 {
            (lo * 0.8, hi * 1.25)
        } else {
            (1e-3, 1.0)
        };
        let mut chart = ChartBuilder::on(&panels[output])
            .caption(*name, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d((f_lo..f_hi).log_scale(), (lo..hi).log_scale())
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("f [Hz]")
            .y_desc(*unit)
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(e)?;
        for (i, (label, mags)) in systems.iter().enumerate() {
            let colour = COLOURS[i % COLOURS.len()];
            chart
                .draw_series(LineSeries::new(
                    frequencies_hz
                        .iter()
                        .zip(mags)
                        .filter(|(_, m)| m[output].is_finite() && m[output] > 0.0)
                        .map(|(f, m)| (*f, m[output])),
                    colour.stroke_width(2),
                ))
                .map_err(e)?
                .label(*label)
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 18, y)], colour.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 12))
            .draw()
            .map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Figures 5–7: force against displacement and against velocity for the
/// tests of one amplitude and frequency (every current), measured (black)
/// and fitted (colour by current), one row per model.
pub fn force_loops(
    path: &Path,
    samples: &[crate::offline::rig::RigSample],
    fits: &[(&str, &crate::offline::fit::ModelFit)],
    amplitude_m: f64,
    frequency_hz: f64,
) -> Result<(), String> {
    let rows = fits.len().max(1) as u32;
    let size = (1200, 380 * rows);
    render!(path, size, |root| draw_loops(
        &root,
        samples,
        fits,
        amplitude_m,
        frequency_hz
    ))
}

fn draw_loops<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    samples: &[crate::offline::rig::RigSample],
    fits: &[(&str, &crate::offline::fit::ModelFit)],
    amplitude_m: f64,
    frequency_hz: f64,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |err: DrawingAreaErrorKind<DB::ErrorType>| err.to_string();
    root.fill(&WHITE).map_err(e)?;
    let title = format!(
        "Damper force, {:.0} mm at {:.1} Hz, all currents: measured (black) and fitted",
        amplitude_m * 1000.0,
        frequency_hz
    );
    let root = root.titled(&title, ("sans-serif", 22)).map_err(e)?;
    let selected: Vec<(crate::offline::fit::TestSummary, std::ops::Range<usize>)> =
        crate::offline::fit::summarise_tests(samples)
            .into_iter()
            .filter(|(t, _)| {
                (t.amplitude_m - amplitude_m).abs() <= 0.1 * amplitude_m
                    && (t.frequency_hz - frequency_hz).abs() <= 0.1 * frequency_hz
            })
            .collect();
    if selected.is_empty() {
        return Err(format!(
            "no test of {:.0} mm at {frequency_hz} Hz in the data",
            amplitude_m * 1000.0
        ));
    }
    let panels = root.split_evenly((fits.len().max(1), 2));
    let (mut f_lo, mut f_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (_, r) in &selected {
        for s in &samples[r.clone()] {
            f_lo = f_lo.min(s.force_n);
            f_hi = f_hi.max(s.force_n);
        }
    }
    let pad = 0.08 * (f_hi - f_lo).max(1.0);
    let v_max = selected
        .iter()
        .flat_map(|(_, r)| samples[r.clone()].iter().map(|s| s.velocity_mps.abs()))
        .fold(1e-6, f64::max);
    let x_max = selected
        .iter()
        .map(|(t, _)| t.amplitude_m)
        .fold(1e-6, f64::max);
    for (row, (name, fit)) in fits.iter().enumerate() {
        for col in 0..2 {
            let (x_range, x_desc) = if col == 0 {
                (-x_max * 1.05..x_max * 1.05, "displacement [m]")
            } else {
                (-v_max * 1.05..v_max * 1.05, "velocity [m/s]")
            };
            let mut chart = ChartBuilder::on(&panels[row * 2 + col])
                .caption(
                    format!(
                        "{name}: force vs {}",
                        if col == 0 { "displacement" } else { "velocity" }
                    ),
                    ("sans-serif", 16),
                )
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(60)
                .build_cartesian_2d(x_range, (f_lo - pad)..(f_hi + pad))
                .map_err(e)?;
            chart
                .configure_mesh()
                .x_desc(x_desc)
                .y_desc("force [N]")
                .label_style(("sans-serif", 12))
                .draw()
                .map_err(e)?;
            for (i, (test, range)) in selected.iter().enumerate() {
                let xs = |s: &crate::offline::rig::RigSample| {
                    if col == 0 {
                        s.displacement_m
                    } else {
                        s.velocity_mps
                    }
                };
                let rows = &samples[range.clone()];
                chart
                    .draw_series(LineSeries::new(
                        rows.iter().map(|s| (xs(s), s.force_n)),
                        BLACK.stroke_width(1),
                    ))
                    .map_err(e)?;
                const BY_CURRENT: [RGBColor; 6] = [
                    RGBColor(200, 40, 40),
                    RGBColor(30, 90, 200),
                    RGBColor(40, 150, 60),
                    RGBColor(230, 140, 20),
                    RGBColor(150, 60, 180),
                    RGBColor(20, 170, 190),
                ];
                let colour = BY_CURRENT[i % BY_CURRENT.len()];
                chart
                    .draw_series(LineSeries::new(
                        rows.iter()
                            .zip(&fit.fitted_force_n[range.clone()])
                            .map(|(s, f)| (xs(s), *f)),
                        colour.stroke_width(2),
                    ))
                    .map_err(e)?
                    .label(format!("{:.2} A", test.current_a))
                    .legend(move |(x, y)| {
                        PathElement::new([(x, y), (x + 18, y)], colour.stroke_width(2))
                    });
            }
            legend(&mut chart).map_err(e)?;
        }
    }
    root.present().map_err(e)?;
    Ok(())
}

/// The width of [`decoded_log`]'s figure, px: a log's series need no more
/// points than this per panel ([`crate::offline::decoded::PlotSeries`]).
pub const DECODED_LOG_WIDTH_PX: u32 = 1500;

/// A decoded candump log, one row per corner: deflection, deflection rate,
/// and current setpoint (points coloured by mode: semi-active blue, passive
/// grey, fail-safe red), with frames the daemon drops (wrong CRC or length)
/// as red ticks along the bottom of the panel they belong to, and the frames
/// that never came (a jump of the message's counter) as orange crosses along
/// the top; the time axis runs from 0 to `t_end_s`
/// ([`crate::offline::decoded::time_end_s`] of the series when they are all
/// in memory).
pub fn decoded_log(
    path: &Path,
    title: &str,
    corners: &[crate::offline::decoded::CornerSeries],
    t_end_s: f64,
) -> Result<(), String> {
    if corners.is_empty() {
        return Err("no LVDT or command frames of a corner in the log".into());
    }
    let size = (DECODED_LOG_WIDTH_PX, 300 * corners.len() as u32 + 40);
    render!(path, size, |root| draw_decoded(
        &root, title, corners, t_end_s
    ))
}

fn draw_decoded<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    corners: &[crate::offline::decoded::CornerSeries],
    t_end_s: f64,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |err: DrawingAreaErrorKind<DB::ErrorType>| err.to_string();
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(title, ("sans-serif", 20)).map_err(e)?;
    let panels = root.split_evenly((corners.len(), 3));
    let t_end = t_end_s.max(1e-3);
    let range = |values: &mut dyn Iterator<Item = f64>| {
        let (lo, hi) = values
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            });
        if lo.is_finite() {
            let pad = 0.1 * (hi - lo).max(1e-6);
            (lo - pad)..(hi + pad)
        } else {
            -1.0..1.0
        }
    };
    for (row, c) in corners.iter().enumerate() {
        let panel_specs: [(&str, &str, std::ops::Range<f64>); 3] = [
            (
                "deflection",
                "deflection [mm]",
                range(&mut c.lvdt.iter().map(|p| p.1 * 1000.0)),
            ),
            (
                "deflection rate",
                "rate [m/s]",
                range(&mut c.lvdt.iter().map(|p| p.2)),
            ),
            (
                "current setpoint (blue semi-active, red fail-safe, grey passive)",
                "current [A]",
                {
                    let top = c.command.iter().map(|p| p.1).fold(1.9, f64::max);
                    -0.05..top + 0.1
                },
            ),
        ];
        for (col, (name, y_desc, y_range)) in panel_specs.into_iter().enumerate() {
            let (y_lo, y_top) = (y_range.start, y_range.end);
            let mut chart = ChartBuilder::on(&panels[row * 3 + col])
                .caption(format!("{}: {name}", c.corner), ("sans-serif", 15))
                .margin(8)
                .x_label_area_size(28)
                .y_label_area_size(55)
                .build_cartesian_2d(0.0..t_end, y_range)
                .map_err(e)?;
            chart
                .configure_mesh()
                .x_desc("t [s]")
                .y_desc(y_desc)
                .label_style(("sans-serif", 11))
                .draw()
                .map_err(e)?;
            match col {
                0 | 1 => {
                    // A silence is a gap, not a straight line across it.
                    let colour = if col == 0 { COLOURS[2] } else { COLOURS[3] };
                    let mut starts = vec![0];
                    starts.extend(c.lvdt_breaks.iter().copied());
                    starts.push(c.lvdt.len());
                    for run in starts.windows(2) {
                        let points = c.lvdt[run[0]..run[1]]
                            .iter()
                            .map(|p| (p.0, if col == 0 { p.1 * 1000.0 } else { p.2 }))
                            .filter(|p| p.1.is_finite());
                        chart
                            .draw_series(LineSeries::new(points, colour.stroke_width(1)))
                            .map_err(e)?;
                    }
                }
                _ => {
                    let colour = |mode: u8| match mode {
                        1 => COLOURS[2],
                        2 => COLOURS[1],
                        _ => COLOURS[0],
                    };
                    chart
                        .draw_series(c.command_ranges.iter().map(|&(t, lo, hi, mode)| {
                            PathElement::new([(t, lo), (t, hi)], colour(mode).stroke_width(4))
                        }))
                        .map_err(e)?;
                    chart
                        .draw_series(
                            c.command
                                .iter()
                                .map(|p| Circle::new((p.0, p.1), 2, colour(p.2).filled())),
                        )
                        .map_err(e)?;
                }
            }
            let (bad, gaps) = if col == 2 {
                (&c.command_bad, &c.command_gaps)
            } else {
                (&c.lvdt_bad, &c.lvdt_gaps)
            };
            chart
                .draw_series(
                    bad.iter()
                        .map(|&t| TriangleMarker::new((t, y_lo), 5, RED.filled())),
                )
                .map_err(e)?;
            // Frames that never came (a counter jump): a cross on the top
            // edge at the frame after them, apart from the red drops below.
            let y_hi = y_lo + 0.97 * (y_top - y_lo);
            chart
                .draw_series(
                    gaps.iter()
                        .map(|&(t, _)| Cross::new((t, y_hi), 5, GAP_COLOUR.stroke_width(2))),
                )
                .map_err(e)?;
        }
    }
    root.present().map_err(e)?;
    Ok(())
}

/// The scorecard's fronts (`damper-lab evaluate --plot`): one panel per
/// road, Wk-weighted heave against max stroke (bumps, potholes) or max NDTL
/// (ISO roads), the damper at fixed currents as a line of points from 0 A
/// to 1.8 A, and each scored controller as a marker of its own colour.
pub fn scorecard_fronts(
    path: &Path,
    title: &str,
    card: &crate::offline::evaluate::Scorecard,
) -> Result<(), String> {
    let cols = 3usize;
    let rows = card.roads.len().div_ceil(cols).max(1);
    let size = (1500, 40 + 380 * rows as u32);
    render!(path, size, |root| draw_fronts(
        &root, title, card, cols, rows
    ))
}

fn draw_fronts<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    card: &crate::offline::evaluate::Scorecard,
    cols: usize,
    rows: usize,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    use crate::offline::evaluate::SecondAxis;
    let e = |err: DrawingAreaErrorKind<DB::ErrorType>| err.to_string();
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(title, ("sans-serif", 24)).map_err(e)?;
    let panels = root.split_evenly((rows, cols));
    const MARKERS: [RGBColor; 6] = [
        RGBColor(200, 40, 40),
        RGBColor(30, 90, 200),
        RGBColor(40, 150, 60),
        RGBColor(150, 60, 180),
        RGBColor(230, 140, 20),
        RGBColor(20, 170, 190),
    ];
    for (r, (road, panel)) in card.roads.iter().zip(panels.iter()).enumerate() {
        let axis = road.second_axis;
        let front: Vec<(f64, f64, f64)> = card
            .fixed
            .iter()
            .map(|f| {
                let s = f.roads[r].score;
                (f.current_a, s.second(axis), s.wk_rms_heave_accel)
            })
            .collect();
        let points: Vec<(&str, f64, f64)> = card
            .candidates
            .iter()
            .map(|c| {
                let s = c.roads[r].score;
                (c.name.as_str(), s.second(axis), s.wk_rms_heave_accel)
            })
            .collect();
        let xs = front.iter().map(|p| p.1).chain(points.iter().map(|p| p.1));
        let ys = front.iter().map(|p| p.2).chain(points.iter().map(|p| p.2));
        let span = |v: Vec<f64>| {
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let pad = (0.08 * (hi - lo)).max(1e-6 * hi.abs().max(1e-9));
            (lo - pad)..(hi + pad)
        };
        let (x_desc, x_unit) = match axis {
            SecondAxis::MaxStroke => ("max stroke", "m"),
            SecondAxis::MaxNdtl => ("max NDTL", "-"),
        };
        let mut chart = ChartBuilder::on(panel)
            .caption(&road.name, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(32)
            .y_label_area_size(56)
            .build_cartesian_2d(span(xs.collect()), span(ys.collect()))
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc(format!("{x_desc} [{x_unit}]"))
            .y_desc("Wk heave [m/s²]")
            .light_line_style(WHITE)
            .label_style(("sans-serif", 11))
            .draw()
            .map_err(e)?;
        let grey = COLOURS[0];
        chart
            .draw_series(LineSeries::new(
                front.iter().map(|p| (p.1, p.2)),
                grey.stroke_width(1),
            ))
            .map_err(e)?
            .label("fixed current 0–1.8 A")
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], grey.stroke_width(2)));
        chart
            .draw_series(
                front
                    .iter()
                    .map(|p| Circle::new((p.1, p.2), 3, grey.filled())),
            )
            .map_err(e)?;
        // The ends and the middle of the front named by their current.
        for p in front.iter().filter(|p| [0.0, 0.5, 1.0, 1.8].contains(&p.0)) {
            chart
                .draw_series(std::iter::once(Text::new(
                    format!("{:.1} A", p.0),
                    (p.1, p.2),
                    ("sans-serif", 11).into_font(),
                )))
                .map_err(e)?;
        }
        for (i, (name, x, y)) in points.iter().enumerate() {
            let colour = MARKERS[i % MARKERS.len()];
            chart
                .draw_series(std::iter::once(TriangleMarker::new(
                    (*x, *y),
                    7,
                    colour.filled(),
                )))
                .map_err(e)?
                .label(*name)
                .legend(move |(x, y)| TriangleMarker::new((x + 9, y), 6, colour.filled()));
        }
        // One legend, on the first panel (the same series on every panel).
        if r > 0 {
            continue;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 11))
            .draw()
            .map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}
