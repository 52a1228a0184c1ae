//! `damper-lab replay`: a recorded candump log's LVDT frames through the
//! daemon's own core (`core::ecu::Ecu`) with the log's timestamps; the
//! setpoints it would have sent, per corner, and their comparison with the
//! command frames the log holds.

use crate::decode::LogSource;
use damper_ecu::core::control::Controller;
use damper_ecu::files::config::LoadedConfig;
use damper_ecu::files::gain::GainFile;
use damper_ecu::offline::replay::{mode_name, Comparison, Replay, ReplayReport, Setpoint};
use std::io::Write;
use std::path::PathBuf;

#[derive(clap::Args)]
pub(crate) struct ReplayArgs {
    /// The candump log (`candump -L` or the default format with `-t a`
    /// timestamps); standard input if `-`.
    log: PathBuf,
    /// The daemon's config (its layouts, timing, limits and controller).
    #[arg(long)]
    config: PathBuf,
    /// Replay with the gain of this file instead of the config's (the
    /// config's semi-active controller with this K): the comparison is then
    /// a report, and the exit status 0.
    #[arg(long)]
    gain: Option<PathBuf>,
    /// One row per corner of every replayed command frame: t_s, corner,
    /// current_a, mode (t_s from the log's first frame).
    #[arg(long)]
    csv: Option<PathBuf>,
    /// With a config that authenticates messages: the key file (as the
    /// daemon's), so that each LVDT frame is verified as the daemon verifies
    /// it; without it the frames are taken as authentic.
    #[arg(long)]
    keys: Option<PathBuf>,
    /// Largest |recorded − replayed| current of a compared setpoint, mA.
    #[arg(long, default_value_t = 1.0)]
    tolerance_ma: f64,
    /// One JSON document on stdout.
    #[arg(long)]
    json: bool,
}

pub(crate) fn replay(args: ReplayArgs) -> anyhow::Result<bool> {
    if !(args.tolerance_ma.is_finite() && args.tolerance_ma >= 0.0) {
        return Err(crate::InvalidInput(format!(
            "--tolerance-ma {}: must be a finite number ≥ 0",
            args.tolerance_ma
        ))
        .into());
    }
    let config = LoadedConfig::load(&args.config)?;
    for w in &config.warnings {
        eprintln!("damper-lab: warning: {w}");
    }
    let mut settings = config.settings.clone();
    if let Some(path) = &args.gain {
        let gain = GainFile::load(path)?;
        let check = gain.check_against(&config.vehicle, settings.period.as_secs_f64());
        if let Some(e) = check.errors.first() {
            return Err(crate::InvalidInput(format!("{}: {e}", path.display())).into());
        }
        for w in &check.warnings {
            eprintln!("damper-lab: warning: {}: {w}", path.display());
        }
        // --gain replaces the gain of every corner.
        match settings.corners.first().map(|c| c.controller) {
            Some(Controller::SemiActive { damper, .. }) => {
                settings.set_controller(Controller::SemiActive {
                    gain: gain.gain(),
                    damper,
                })
            }
            _ => {
                return Err(crate::InvalidInput(format!(
                    "--gain: {} runs the `{}` controller, which has no gain",
                    config.path.display(),
                    config.file.controller
                ))
                .into())
            }
        }
    }
    let names: Vec<&str> = settings.corners.iter().map(|c| c.name).collect();
    let stdin = args.log.as_os_str() == "-";
    let source = LogSource::open(if stdin { None } else { Some(&args.log) })?;
    let mut csv = match &args.csv {
        Some(path) => {
            let mut out = std::io::BufWriter::new(
                std::fs::File::create(path)
                    .map_err(|e| anyhow::anyhow!("creating {}: {e}", path.display()))?,
            );
            writeln!(out, "t_s,corner,current_a,mode")?;
            Some(out)
        }
        None => None,
    };
    let mut replay = Replay::new(settings, args.tolerance_ma / 1000.0);
    let keys =
        crate::decode::recording_keys("replay", config.secoc.as_ref(), args.keys.as_deref())?;
    if let Some(secoc) = &config.secoc {
        // The recording's LVDT frames carry a freshness value and a MAC:
        // the core takes their authentic payload, verified with the keys.
        replay = match &keys {
            Some(keys) => replay.verified(secoc, keys),
            None => replay.authenticated(secoc),
        };
    }
    let (mut bad_lines, mut untimed, mut first_bad) = (0u64, 0u64, None);
    let mut write_error: Option<std::io::Error> = None;
    {
        let mut row = |s: &Setpoint| {
            if let Some(out) = &mut csv {
                if write_error.is_none() {
                    if let Err(e) = writeln!(
                        out,
                        "{:.6},{},{:.3},{}",
                        s.t.as_secs_f64(),
                        names[s.corner],
                        s.current_a,
                        mode_name(s.mode)
                    ) {
                        write_error = Some(e);
                    }
                }
            }
        };
        source.read(|_, line| {
            match line {
                Ok(Some(f)) => match f.timestamp_s {
                    Some(t) => replay.frame(t, f.error, f.id, &f.data, &mut row),
                    None => untimed += 1,
                },
                Ok(None) => {}
                Err(e) => {
                    bad_lines += 1;
                    first_bad.get_or_insert(e);
                }
            }
            Ok(())
        })?;
        let verification: Vec<serde_json::Value> = replay
            .verification()
            .iter()
            .map(|v| {
                serde_json::json!({
                    "message": config.message_name(v.id),
                    "received": v.counters,
                })
            })
            .collect();
        for v in &verification {
            let r = &v["received"];
            eprintln!(
                "damper-lab: replay: {}: {} accepted, rejected {} MAC, {} freshness, {} window, {} length",
                v["message"].as_str().unwrap_or("?"),
                r["accepted"], r["mac"], r["freshness"], r["window"], r["length"]
            );
        }
        let report = replay.finish(&mut row);
        if let Some(e) = write_error {
            anyhow::bail!("writing {}: {e}", args.csv.as_ref().unwrap().display());
        }
        if let Some(mut out) = csv.take() {
            out.flush()?;
        }
        if untimed > 0 && report.frames == 0 {
            return Err(crate::InvalidInput(format!(
                "{}: no timestamps (record with `candump -L`, or `candump -t a`)",
                source.name()
            ))
            .into());
        }
        if let Some(e) = &first_bad {
            eprintln!(
                "damper-lab: {}: {bad_lines} line(s) not candump frames, the first: {e}",
                source.name()
            );
        }
        if untimed > 0 {
            eprintln!("damper-lab: {untimed} frame(s) without a timestamp skipped");
        }
        let enforce = args.gain.is_none();
        let fails = enforce && report.comparison.as_ref().is_some_and(|c| !c.agrees());
        if args.json {
            quiet_pipe(print_json(
                &report,
                &names,
                bad_lines,
                args.tolerance_ma,
                (enforce, fails),
                &verification,
            ))?;
        } else {
            quiet_pipe(print_text(&report, &names, args.tolerance_ma))?;
            if fails {
                eprintln!(
                    "damper-lab: the replay diverges from the recording (beyond {} mA or in mode)",
                    args.tolerance_ma
                );
            }
        }
        Ok(!fails)
    }
}

/// A reader of stdout that goes away (`head`, a pager) ends the output
/// quietly, as it does for cat.
fn quiet_pipe(r: std::io::Result<()>) -> std::io::Result<()> {
    match r {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => other,
    }
}

fn opt(x: Option<f64>) -> String {
    x.map_or("-".into(), |v| format!("{v:.3}"))
}

fn print_text(report: &ReplayReport, names: &[&str], tolerance_ma: f64) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "{} frames over {:.3} s, {} LVDT frames replayed, {} command frames sent",
        report.frames,
        report.span.as_secs_f64(),
        report.lvdt_frames,
        report.replayed_frames
    )?;
    writeln!(
        out,
        "corner  semi_active  passive  fail_safe  min_a  max_a   dropped (crc/len/seq/stale)"
    )?;
    for (c, s) in report.replayed.iter().enumerate() {
        let st = &report.corner_stats[c];
        writeln!(
            out,
            "{:<6}  {:>11}  {:>7}  {:>9}  {:>5}  {:>5}   {}/{}/{}/{}",
            names[c],
            s.semi_active,
            s.passive,
            s.fail_safe,
            opt(s.min_current_a),
            opt(s.max_current_a),
            st.wrong_crc,
            st.bad_length,
            st.wrong_sequence,
            st.stale
        )?;
    }
    match &report.comparison {
        None => writeln!(
            out,
            "no recorded command frames in the log: nothing compared"
        )?,
        Some(c) => print_comparison(&mut out, c, names, tolerance_ma)?,
    }
    Ok(())
}

fn print_comparison(
    out: &mut impl Write,
    c: &Comparison,
    names: &[&str],
    tolerance_ma: f64,
) -> std::io::Result<()> {
    writeln!(
        out,
        "recorded: {} command frames ({} unreadable); {} live frames compared: {} setpoints matched, {} diverged (tolerance {tolerance_ma} mA), {} mode differences; unmatched live frames: {} recorded, {} replayed",
        c.recorded_frames,
        c.recorded_unreadable,
        c.frames_compared,
        c.setpoints_matched,
        c.setpoints_diverged,
        c.mode_differences,
        c.unmatched_recorded,
        c.unmatched_replayed
    )?;
    let deltas: Vec<String> = c
        .max_abs_delta_a
        .iter()
        .enumerate()
        .map(|(i, d)| format!("{} {:.3} mA", names[i], d * 1000.0))
        .collect();
    writeln!(out, "max |Δcurrent|: {}", deltas.join(", "))?;
    match &c.first_divergence {
        None => writeln!(out, "first divergence: none")?,
        Some(d) => writeln!(
            out,
            "first divergence: t {:.6} s, corner {}: recorded {:.3} A {}, replayed {:.3} A {} (t {:.6} s)",
            d.recorded.t.as_secs_f64(),
            names[d.recorded.corner],
            d.recorded.current_a,
            mode_name(d.recorded.mode),
            d.replayed.current_a,
            mode_name(d.replayed.mode),
            d.replayed.t.as_secs_f64()
        )?,
    }
    let (rec, rep): (u64, u64) = c
        .episodes
        .iter()
        .fold((0, 0), |(a, b), e| (a + e.recorded, b + e.replayed));
    writeln!(
        out,
        "fail-safe episodes: {} (frames with a fail-safe corner: {rec} recorded, {rep} replayed; not compared one for one)",
        c.episodes.len()
    )?;
    Ok(())
}

fn print_json(
    report: &ReplayReport,
    names: &[&str],
    bad_lines: u64,
    tolerance_ma: f64,
    (enforced, fails): (bool, bool),
    verification: &[serde_json::Value],
) -> std::io::Result<()> {
    use serde_json::json;
    let summary = |v: &[damper_ecu::offline::replay::CornerSummary]| -> Vec<serde_json::Value> {
        v.iter()
            .enumerate()
            .map(|(i, s)| {
                json!({
                    "corner": names[i],
                    "semi_active": s.semi_active,
                    "passive": s.passive,
                    "fail_safe": s.fail_safe,
                    "min_current_a": s.min_current_a,
                    "max_current_a": s.max_current_a,
                })
            })
            .collect()
    };
    let point = |s: &Setpoint| {
        json!({
            "t_s": s.t.as_secs_f64(),
            "corner": names[s.corner],
            "current_a": s.current_a,
            "mode": mode_name(s.mode),
        })
    };
    let comparison = report.comparison.as_ref().map(|c| {
        json!({
            "recorded_frames": c.recorded_frames,
            "recorded_unreadable": c.recorded_unreadable,
            "frames_compared": c.frames_compared,
            "setpoints_matched": c.setpoints_matched,
            "setpoints_diverged": c.setpoints_diverged,
            "mode_differences": c.mode_differences,
            "unmatched_recorded": c.unmatched_recorded,
            "unmatched_replayed": c.unmatched_replayed,
            "max_abs_delta_ma": c.max_abs_delta_a.iter().enumerate()
                .map(|(i, d)| (names[i].to_string(), json!(d * 1000.0)))
                .collect::<serde_json::Map<_, _>>(),
            "first_divergence": c.first_divergence.as_ref().map(|d| json!({
                "recorded": point(&d.recorded),
                "replayed": point(&d.replayed),
            })),
            "fail_safe_episodes": c.episodes.iter()
                .map(|e| json!({"recorded": e.recorded, "replayed": e.replayed}))
                .collect::<Vec<_>>(),
            "agrees": c.agrees(),
        })
    });
    let mut doc = json!({
        "frames": report.frames,
        "lines_not_frames": bad_lines,
        "lvdt_frames": report.lvdt_frames,
        "span_s": report.span.as_secs_f64(),
        "time_went_back": report.time_went_back,
        "replayed_frames": report.replayed_frames,
        "replayed": summary(&report.replayed),
        "recorded": summary(&report.recorded),
        "corner_stats": report.corner_stats.iter().enumerate()
            .map(|(i, s)| (names[i].to_string(), json!(s)))
            .collect::<serde_json::Map<_, _>>(),
        "tolerance_ma": tolerance_ma,
        "comparison_enforced": enforced,
        "comparison": comparison,
        "diverges": fails,
    });
    // With --keys: each authenticated LVDT message's frames by outcome.
    if !verification.is_empty() {
        doc["authentication"] = json!(verification);
    }
    let mut out = std::io::stdout().lock();
    serde_json::to_writer_pretty(&mut out, &doc)?;
    writeln!(out)
}
