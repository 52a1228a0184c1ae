//! `damper-lab budget`: bus load, certified gain and comfort per control
//! period, for one DBC, corner count and bus (`damper_ecu::offline::budget`).

use crate::decode::{load_dbc, PER_CORNER_DBC};
use crate::{load_vehicle, InvalidInput};
use std::path::PathBuf;

/// Most different periods one `budget` weighs.
const MAX_PERIODS: usize = 100;

#[derive(clap::Args)]
pub(crate) struct BudgetArgs {
    /// DBC of the layout (default: the per-corner dbc/damper.dbc, built in).
    #[arg(long)]
    dbc: Option<PathBuf>,
    /// Corners the schedule carries.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u8).range(1..=4))]
    corners: u8,
    /// Nominal (arbitration) bit rate, bit/s.
    #[arg(long, default_value_t = 500_000.0)]
    bitrate: f64,
    /// CAN FD data bit rate, bit/s (frames become FD with bit-rate switch).
    #[arg(long)]
    data_bitrate: Option<f64>,
    /// Design margin: the fraction of the bus the schedule may use.
    #[arg(long, default_value_t = 0.5)]
    max_load: f64,
    /// ECU_STATUS period, ms (counted when the DBC has ECU_STATUS).
    #[arg(long, default_value_t = 100.0)]
    status_period_ms: f64,
    /// Candidate control periods, ms, comma separated (the synthesis is
    /// tested from 0.5 to 10 ms); at most 100 different ones, each once.
    #[arg(long, value_delimiter = ',', default_values_t = [1.0, 2.0, 2.5, 4.0, 5.0, 10.0])]
    periods_ms: Vec<f64>,
    /// Every gain from the ε search (as `synth --search-eps`; slower), not
    /// only where ε = 200/200 gives none: gains compared at their best.
    #[arg(long)]
    search_eps: bool,
    /// Vehicle file (default: the paper's vehicle, built in).
    #[arg(long)]
    vehicle: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

#[cfg(feature = "synth")]
pub(crate) fn budget(args: BudgetArgs) -> anyhow::Result<()> {
    use damper_ecu::core::bus::BusBitrates;
    use damper_ecu::offline::budget::{budget, dbc_quantisation, schedule_from_dbc};
    use damper_ecu::offline::synth::TD_RANGE_S;

    use crate::bounds::{above, within};
    // The bit rates as the daemon's [bus] table takes them.
    within("--bitrate", args.bitrate, 10_000.0, 1_000_000.0)?;
    if let Some(d) = args.data_bitrate {
        within("--data-bitrate", d, args.bitrate, 8_000_000.0)?;
    }
    above("--status-period-ms", args.status_period_ms, 0.0, 60_000.0)?;
    above("--max-load", args.max_load, 0.0, 1.0)?;
    // Each period is a synthesis and a simulation (tens of ms, seconds with
    // --search-eps): a list is bounded, and a period given twice is one row.
    let mut seen = std::collections::HashSet::new();
    let periods_ms: Vec<f64> = args
        .periods_ms
        .iter()
        .copied()
        .filter(|p| seen.insert(p.to_bits()))
        .collect();
    if periods_ms.len() > MAX_PERIODS {
        return Err(InvalidInput(format!(
            "--periods-ms: {} different periods, at most {MAX_PERIODS} (each is a synthesis and a simulation)",
            periods_ms.len()
        ))
        .into());
    }
    for &p in &periods_ms {
        above("--periods-ms", p, 0.0, 1000.0)?;
        if p / 1e3 < TD_RANGE_S.0 || p / 1e3 > TD_RANGE_S.1 {
            return Err(InvalidInput(format!(
                "--periods-ms: {p} ms is outside the synthesis' tested range {}–{} ms",
                TD_RANGE_S.0 * 1e3,
                TD_RANGE_S.1 * 1e3
            ))
            .into());
        }
    }
    let vehicle = load_vehicle(args.vehicle.as_deref())?;
    let db = load_dbc(args.dbc.as_deref(), PER_CORNER_DBC)?;
    let status_s = args.status_period_ms / 1e3;
    let messages = schedule_from_dbc(&db, args.corners as usize, Some(status_s))
        .map_err(|e| InvalidInput(e.to_string()))?;
    let rates = BusBitrates::new(args.bitrate, args.data_bitrate);
    let periods: Vec<f64> = periods_ms.iter().map(|p| p / 1e3).collect();
    let b = budget(
        &vehicle,
        dbc_quantisation(&db),
        messages,
        rates,
        args.max_load,
        status_s,
        &periods,
        args.search_eps,
    )?;
    if args.json {
        let rows: Vec<serde_json::Value> = b
            .rows
            .iter()
            .map(|r| {
                serde_json::json!({
                    "period_ms": r.period_ms,
                    "load": r.load,
                    "fits": r.fits,
                    "gain": r.gain.as_ref().ok(),
                    "gain_error": r.gain.as_ref().err(),
                    "rms_accel_semi_active": r.rms_accel_semi_active,
                    "rms_accel_passive": r.rms_accel_passive,
                })
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({
                "dbc": db.path.display().to_string(),
                "corners": args.corners,
                "bitrate": b.bitrate,
                "data_bitrate": b.data_bitrate,
                "max_load": b.max_load,
                "messages": b.messages,
                "shortest_period_ms": b.shortest_period_ms,
                "rows": rows,
            })
        );
        return Ok(());
    }
    let bus = match b.data_bitrate {
        Some(d) => format!(
            "CAN FD {:.0} kbit/s / {:.0} kbit/s",
            b.bitrate / 1e3,
            d / 1e3
        ),
        None => format!("classic CAN {:.0} kbit/s", b.bitrate / 1e3),
    };
    println!(
        "damper-lab budget: {}, {} corner(s), {bus}, max load {:.0} %",
        db.path.display(),
        args.corners,
        b.max_load * 100.0
    );
    println!(
        "  messages: {}",
        b.messages
            .iter()
            .map(|m| m.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    );
    match b.shortest_period_ms {
        Some(p) => println!("  shortest period that fits: {p:.3} ms"),
        None => println!("  no period fits: the fixed-rate messages alone exceed the margin"),
    }
    println!(
        "  30 km/h bump (eq. 25), one period of CAN delay, DBC resolutions; RMS body acceleration:"
    );
    println!(
        "  | period [ms] | bus load [%] | fits | K = [K1, K2] | γ | RMS accel semi-active [m/s²] | passive 0 A [m/s²] |"
    );
    println!("  |---:|---:|:---:|---|---:|---:|---:|");
    for r in &b.rows {
        let (k, gamma) = match &r.gain {
            Ok(g) => (
                format!(
                    "[{:.1}, {:.1}]{}",
                    g.k[0],
                    g.k[1],
                    if g.eps_searched { " (ε searched)" } else { "" }
                ),
                format!("{:.2}", g.gamma),
            ),
            Err(e) => (format!("none: {e}"), "–".into()),
        };
        println!(
            "  | {:.1} | {:.1} | {} | {k} | {gamma} | {} | {:.4} |",
            r.period_ms,
            r.load * 100.0,
            if r.fits { "yes" } else { "no" },
            match (r.rms_accel_semi_active, r.fits) {
                (Some(a), _) => format!("{a:.4}"),
                (None, false) => "– (bus does not fit)".into(),
                (None, true) => "– (no gain)".into(),
            },
            r.rms_accel_passive
        );
    }
    Ok(())
}

#[cfg(not(feature = "synth"))]
pub(crate) fn budget(_: BudgetArgs) -> anyhow::Result<()> {
    anyhow::bail!(
        "built without the `synth` feature (Clarabel, BLAS): rebuild with default features"
    )
}
