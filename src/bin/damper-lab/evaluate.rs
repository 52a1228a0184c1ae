//! `damper-lab evaluate`: the full-car scorecard (`offline::evaluate`).

use crate::load_vehicle;
use anyhow::Context;
use damper_ecu::files::gain::{GainCheck, GainSet};
use damper_ecu::model::full_car::{Axle, FullCarParams};
use damper_ecu::offline::evaluate::{
    evaluate as score, road_matrix, Candidate, CandidateScore, Matrix, Options, Ratios, RoadScore,
    Score, Scorecard, SecondAxis, DESIGN_SEEDS, HELD_OUT_SEEDS, SKYHOOK_SKY_DAMPING_NS_PER_M,
};
use serde_json::json;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub(crate) struct EvaluateArgs {
    /// Vehicle file (default: the paper's vehicle, built in); its
    /// `[full_car]` table is the car (default Jazar 2014).
    #[arg(long)]
    vehicle: Option<PathBuf>,
    /// A gain file to score (shared, or per axle with `[front]` and
    /// `[rear]`); repeat for several. The paper's K and skyhook are always
    /// scored.
    #[arg(long, value_name = "FILE")]
    gain: Vec<PathBuf>,
    /// A few roads (bump and pothole on the left track at 30 km/h, ISO 8608
    /// class B at 60 km/h on seed 1) instead of the full matrix.
    #[arg(long)]
    quick: bool,
    /// ISO 8608 roads on the held-out seeds 6–8 instead of 1–5.
    #[arg(long)]
    held_out: bool,
    /// Sky damping of the skyhook anchor, N·s/m: one value for every
    /// corner, or FRONT,REAR per axle (e.g. 535,836).
    #[arg(long, value_name = "C|FRONT,REAR", value_delimiter = ',',
          num_args = 1, action = clap::ArgAction::Set,
          default_values_t = [SKYHOOK_SKY_DAMPING_NS_PER_M])]
    skyhook: Vec<f64>,
    /// Threads the roads are spread over (the figures do not depend on it).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Print the scorecard as one JSON document.
    #[arg(long)]
    json: bool,
    /// Write every controller's figures per road (and per seed) as CSV.
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,
    /// Wk heave against max stroke (bumps, pothole) or max NDTL (ISO roads),
    /// one panel per road, the fixed-current front and each controller
    /// (.png or .svg).
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
}

/// The gain files as candidates, named by their file stem, each gain checked
/// against the corner it runs on (a per-axle gain against its axle's corner
/// of the full car); what the check finds is printed as a warning.
fn gain_candidates(
    paths: &[PathBuf],
    vehicle: &damper_ecu::model::vehicle::Vehicle,
    td_s: f64,
) -> anyhow::Result<Vec<Candidate>> {
    let warn = |path: &Path, what: &str, check: GainCheck| {
        for w in check.warnings.iter().chain(&check.errors) {
            eprintln!(
                "damper-lab evaluate: warning: {}{what}: {w}",
                path.display()
            );
        }
    };
    let mut out: Vec<Candidate> = Vec::new();
    for path in paths {
        let set = GainSet::load(path)?;
        match &set {
            GainSet::Shared(g) => warn(path, "", g.check_against(vehicle, td_s)),
            GainSet::PerAxle(g) => {
                for axle in Axle::BOTH {
                    let check = g
                        .for_axle(axle)
                        .check_against(&vehicle.axle_corner(axle), td_s);
                    warn(path, &format!(" [{}]", axle.name()), check);
                }
            }
        }
        let stem = path
            .file_stem()
            .unwrap_or(path.as_os_str())
            .to_string_lossy()
            .into_owned();
        let mut name = stem.clone();
        let mut n = 2;
        while out.iter().any(|c| c.name == name) {
            name = format!("{stem} ({n})");
            n += 1;
        }
        out.push(Candidate::gain_set(&name, &set, &vehicle.damper));
    }
    Ok(out)
}

pub(crate) fn evaluate(args: EvaluateArgs) -> anyhow::Result<()> {
    use crate::bounds::*;
    let [sky_front, sky_rear] = match args.skyhook[..] {
        [c] => [c, c],
        [front, rear] => [front, rear],
        _ => {
            return Err(crate::InvalidInput(format!(
                "--skyhook: give one sky damping or FRONT,REAR (got {} values)",
                args.skyhook.len()
            ))
            .into())
        }
    };
    within("--skyhook", sky_front, 0.0, 1e6)?;
    within("--skyhook", sky_rear, 0.0, 1e6)?;
    count("--threads", args.threads as u64, 1, 64)?;
    let vehicle = load_vehicle(args.vehicle.as_deref())?;
    let params = FullCarParams::from_vehicle(&vehicle);
    let options = Options {
        threads: args.threads,
        ..Options::default()
    };
    let mut candidates = vec![
        Candidate::paper_k(&vehicle.damper),
        Candidate::skyhook_per_axle(sky_front, sky_rear, &vehicle.damper),
    ];
    candidates.extend(gain_candidates(&args.gain, &vehicle, options.td_s)?);
    let matrix = if args.quick {
        Matrix::Quick
    } else {
        Matrix::Full
    };
    let seeds: &[u64] = if args.held_out {
        &HELD_OUT_SEEDS
    } else {
        &DESIGN_SEEDS
    };
    let roads = road_matrix(&params, matrix, seeds)?;
    let card = score(&params, &vehicle.damper, &roads, &candidates, &options)?;
    if let Some(path) = &args.csv {
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
        );
        write_csv(&card, &mut f)
            .and_then(|()| f.flush())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let used_seeds = if args.quick { &seeds[..1] } else { seeds };
    if let Some(path) = &args.plot {
        plot(
            path,
            &format!(
                "Full car: Wk heave against max stroke / max NDTL, fixed currents and controllers (ISO: {})",
                seed_words(used_seeds)
            ),
            &card,
        )?;
    }
    if args.json {
        let mut doc = serde_json::to_value(&card).expect("scorecard serialises");
        if let Some(obj) = doc.as_object_mut() {
            obj.insert("matrix".into(), json!(matrix));
            obj.insert("seeds".into(), json!(used_seeds));
            obj.insert(
                "vehicle".into(),
                json!(args
                    .vehicle
                    .as_ref()
                    .map_or("paper".to_string(), |p| p.display().to_string())),
            );
            obj.insert("skyhook_ns_per_m".into(), json!(sky_front));
            obj.insert("skyhook_rear_ns_per_m".into(), json!(sky_rear));
        }
        println!("{doc}");
        return Ok(());
    }
    print_text(&card, used_seeds);
    Ok(())
}

/// `seed 1` or `seeds 1, 2, 3`.
fn seed_words(seeds: &[u64]) -> String {
    let list = seeds
        .iter()
        .map(u64::to_string)
        .collect::<Vec<_>>()
        .join(", ");
    if seeds.len() == 1 {
        format!("seed {list}")
    } else {
        format!("seeds {list}")
    }
}

fn cell(value: f64, ratio: Option<f64>) -> String {
    match ratio {
        None => format!("{value:.4}"),
        Some(r) if r.is_finite() => format!("{value:.4} ×{r:.3}"),
        Some(_) => format!("{value:.4} ×inf"),
    }
}

fn print_text(card: &Scorecard, seeds: &[u64]) {
    println!(
        "full-car scorecard: {} roads, Td = {} ms, {} period of delay (as over CAN), {} RK4 sub-steps; ISO 8608 figures are means over {}",
        card.roads.len(),
        card.td_s * 1000.0,
        card.actuation_delay_steps,
        card.substeps,
        seed_words(seeds)
    );
    println!("×: ratio to the damper at 0 A on the same road; the fixed currents 0–1.8 A are in --json and --csv");
    println!(
        "{:<22} {:<22} {:>14} {:>14} {:>14} {:>14} {:>14} {:>14} {:>7}",
        "road",
        "controller",
        "rms heave",
        "Wk heave",
        "rms pitch",
        "rms roll",
        "max stroke",
        "max NDTL",
        "coil W"
    );
    let reference = card.fixed_at(0.0).expect("0 A is the reference");
    for (r, road) in card.roads.iter().enumerate() {
        let row = |name: &str, s: &Score, ratios: Option<&Ratios>, first: bool| {
            println!(
                "{:<22} {:<22} {:>14} {:>14} {:>14} {:>14} {:>14} {:>14} {:>7.2}",
                if first { road.name.as_str() } else { "" },
                name,
                cell(s.rms_heave_accel, ratios.map(|x| x.rms_heave_accel)),
                cell(s.wk_rms_heave_accel, ratios.map(|x| x.wk_rms_heave_accel)),
                cell(s.rms_pitch_accel, ratios.map(|x| x.rms_pitch_accel)),
                cell(s.rms_roll_accel, ratios.map(|x| x.rms_roll_accel)),
                cell(s.max_stroke_m, ratios.map(|x| x.max_stroke_m)),
                cell(s.max_ndtl, ratios.map(|x| x.max_ndtl)),
                s.coil_power_w
            );
        };
        row("passive 0 A", &reference.roads[r].score, None, true);
        for c in &card.candidates {
            let RoadScore { score, ratios, .. } = &c.roads[r];
            row(&c.name, score, Some(ratios), false);
        }
    }
    println!("(m/s², rad/s², m, -, W: coil i²·R of the four dampers, mean over the run)");
    println!();
    for c in &card.candidates {
        print_verdicts(c, card.roads.len());
    }
}

fn print_verdicts(c: &CandidateScore, roads: usize) {
    let yes = |b: bool| if b { "yes" } else { "no" };
    let a = &c.never_worse;
    println!("{}", c.name);
    println!(
        "  (a) never worse than the soft damper (heave, Wk heave, pitch, roll ≤ ×1.000 on every road): {} — worst ×{:.3} ({}, {}); worst single run ×{:.3} ({}, {}{})",
        yes(a.holds),
        a.worst_ratio,
        a.worst_metric,
        a.worst_road,
        a.worst_single_ratio,
        a.worst_single_metric,
        a.worst_single_road,
        a.worst_single_seed.map_or(String::new(), |s| format!(", seed {s}"))
    );
    let b = &c.beyond_front;
    println!(
        "  (b) beyond the fixed-setting front (no fixed current as good on Wk heave and max stroke / max NDTL): {} — dominated on {} of {roads} roads",
        yes(b.holds),
        b.dominated_roads
    );
    for check in b.roads.iter().filter(|c| c.dominating_a.is_some()) {
        let axis = match check.second_axis {
            SecondAxis::MaxStroke => "stroke",
            SecondAxis::MaxNdtl => "NDTL",
        };
        println!(
            "      {:<22} by {:.1} A (Wk heave and {axis}; {} current(s) dominate: {})",
            check.road,
            check.dominating_a.unwrap_or_default(),
            check.dominated_by_a.len(),
            check
                .dominated_by_a
                .iter()
                .map(|i| format!("{i:.1}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
}

/// One row per controller and road (ISO: the seed mean, `seed` = `mean`,
/// then one row per seed).
fn write_csv(card: &Scorecard, out: &mut impl Write) -> std::io::Result<()> {
    writeln!(
        out,
        "controller,current_a,road,seed,rms_heave_accel,wk_rms_heave_accel,rms_pitch_accel,rms_roll_accel,max_stroke_m,max_ndtl,coil_power_w,ratio_rms_heave_accel,ratio_wk_rms_heave_accel,ratio_rms_pitch_accel,ratio_rms_roll_accel,ratio_max_stroke_m,ratio_max_ndtl"
    )?;
    let rows = card
        .fixed
        .iter()
        .map(|f| {
            (
                format!("passive {:.1} A", f.current_a),
                Some(f.current_a),
                &f.roads,
            )
        })
        .chain(
            card.candidates
                .iter()
                .map(|c| (c.name.clone(), None, &c.roads)),
        );
    let quote = |s: &str| {
        if s.contains([',', '"']) {
            format!("\"{}\"", s.replace('"', "\"\""))
        } else {
            s.to_string()
        }
    };
    for (name, current, roads) in rows {
        for (road, info) in roads.iter().zip(&card.roads) {
            let mut lines = vec![(
                if info.seeds.is_empty() {
                    String::new()
                } else {
                    "mean".to_string()
                },
                road.score,
                road.ratios,
            )];
            if !info.seeds.is_empty() {
                lines.extend(road.per_seed.iter().map(|s| {
                    (
                        s.seed.map_or(String::new(), |x| x.to_string()),
                        s.score,
                        s.ratios,
                    )
                }));
            }
            for (seed, s, r) in lines {
                writeln!(
                    out,
                    "{},{},{},{seed},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6}",
                    quote(&name),
                    current.map_or(String::new(), |i| format!("{i:.1}")),
                    quote(&road.road),
                    s.rms_heave_accel,
                    s.wk_rms_heave_accel,
                    s.rms_pitch_accel,
                    s.rms_roll_accel,
                    s.max_stroke_m,
                    s.max_ndtl,
                    s.coil_power_w,
                    r.rms_heave_accel,
                    r.wk_rms_heave_accel,
                    r.rms_pitch_accel,
                    r.rms_roll_accel,
                    r.max_stroke_m,
                    r.max_ndtl
                )?;
            }
        }
    }
    Ok(())
}

#[cfg(feature = "plot")]
fn plot(path: &Path, title: &str, card: &Scorecard) -> anyhow::Result<()> {
    damper_ecu::offline::plot::scorecard_fronts(path, title, card)
        .map_err(|e| anyhow::anyhow!("plot {}: {e}", path.display()))
}

#[cfg(not(feature = "plot"))]
fn plot(_: &Path, _: &str, _: &Scorecard) -> anyhow::Result<()> {
    anyhow::bail!("built without the `plot` feature")
}
