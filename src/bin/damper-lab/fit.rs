//! `damper-lab fit`: identification of eq. (1), Bingham and bi-viscous.

use crate::{load_vehicle, write_atomically, InvalidInput};
use serde_json::json;
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, PartialEq, clap::ValueEnum)]
pub(crate) enum FitModel {
    Proposed,
    Bingham,
    Biviscous,
    All,
}

#[derive(clap::Args)]
pub(crate) struct FitArgs {
    /// Rig CSV: t, test, displacement, `[velocity,]` current, force (SI).
    #[arg(long)]
    data: PathBuf,
    #[arg(long, value_enum, default_value = "all")]
    model: FitModel,
    /// Write a vehicle file: --vehicle's quarter car with the fitted damper.
    #[arg(long)]
    out: Option<PathBuf>,
    /// The vehicle file whose quarter car --out keeps (default: the paper's, built in).
    #[arg(long)]
    vehicle: Option<PathBuf>,
    /// Force against displacement and velocity, measured and fitted (Figures 5–7).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// The test shown in the plot: amplitude (mm) and frequency (Hz), all currents.
    #[arg(long, default_value = "20")]
    plot_amplitude_mm: f64,
    #[arg(long, default_value = "6")]
    plot_frequency_hz: f64,
    #[arg(long)]
    json: bool,
}

pub(crate) fn fit(args: FitArgs) -> anyhow::Result<()> {
    use damper_ecu::offline::fit::{fit as fit_models, Model, ModelFit};
    // The plotted test, checked before the data is read: a stroke up to 1 m
    // and a frequency up to 1 kHz (the rig's are 5-30 mm, 0.5-6 Hz).
    crate::bounds::above("--plot-amplitude-mm", args.plot_amplitude_mm, 0.0, 1000.0)?;
    crate::bounds::above("--plot-frequency-hz", args.plot_frequency_hz, 0.0, 1000.0)?;
    let text = damper_ecu::files::read_bounded_lines(
        &args.data,
        damper_ecu::files::MAX_DATA_FILE_BYTES,
        damper_ecu::files::MAX_DATA_LINE_BYTES,
    )
    .map_err(|e| damper_ecu::files::error::FileError::io(&args.data, &e))?;
    let samples = damper_ecu::offline::rig::read_csv(&args.data, &text)?;
    let models: Vec<Model> = match args.model {
        FitModel::Proposed => vec![Model::Proposed],
        FitModel::Bingham => vec![Model::Bingham],
        FitModel::Biviscous => vec![Model::BiViscous],
        FitModel::All => vec![Model::Proposed, Model::Bingham, Model::BiViscous],
    };
    if args.out.is_some() && !models.contains(&Model::Proposed) {
        return Err(InvalidInput(
            "--out writes eq. (1)'s parameters: fit the proposed model (--model proposed or all)"
                .into(),
        )
        .into());
    }
    let started = std::time::Instant::now();
    let result = fit_models(&samples, &models)?;
    let fit_ms = started.elapsed().as_secs_f64() * 1e3;
    let fits: Vec<(&str, &ModelFit)> = [
        result.proposed.as_ref().map(|(_, f)| ("proposed", f)),
        result.bingham.as_ref().map(|(_, f)| ("bingham", f)),
        result.biviscous.as_ref().map(|(_, f)| ("biviscous", f)),
    ]
    .into_iter()
    .flatten()
    .collect();
    // The paper's worst case: 20 mm, 6 Hz, 1.8 A (or the nearest test).
    let reference = |f: &ModelFit| {
        f.per_test
            .iter()
            .min_by(|a, b| {
                let d = |t: &damper_ecu::offline::fit::TestSummary| {
                    (t.amplitude_m - 0.02).abs() * 100.0
                        + (t.frequency_hz - 6.0).abs() / 6.0
                        + (t.current_a - 1.8).abs() / 1.8
                };
                d(&a.0).total_cmp(&d(&b.0))
            })
            .cloned()
    };
    if let Some(out) = &args.out {
        let (params, _) = result.proposed.as_ref().expect("proposed fitted");
        let mut vehicle = load_vehicle(args.vehicle.as_deref())?;
        vehicle.damper = *params;
        vehicle
            .validate()
            .map_err(|(s, k, r)| anyhow::anyhow!("the fitted damper is not usable: {s}.{k} {r}"))?;
        let body = toml::to_string(&vehicle)?;
        let header = format!(
            "# Vehicle file: quarter car from {}, damper fitted by `damper-lab fit` to\n# {} ({} samples; eq. (1), R² = {:.5}, max error {:.1} N).\n\n",
            args.vehicle.as_deref().map_or("the built-in paper vehicle".into(), |p| p.display().to_string()),
            args.data.display(),
            samples.len(),
            result.proposed.as_ref().unwrap().1.overall.r2,
            result.proposed.as_ref().unwrap().1.overall.max_error_n
        );
        write_atomically(out, &(header + &body))?;
    }
    if let Some(path) = &args.plot {
        fit_plot(
            path,
            &samples,
            &fits,
            args.plot_amplitude_mm / 1000.0,
            args.plot_frequency_hz,
        )?;
    }
    if args.json {
        let models: serde_json::Map<String, serde_json::Value> = fits
            .iter()
            .map(|(name, f)| {
                let params: serde_json::Map<String, serde_json::Value> =
                    f.params.iter().map(|(k, v)| (k.to_string(), json!(v))).collect();
                let per_test: Vec<serde_json::Value> = f
                    .per_test
                    .iter()
                    .map(|(t, s)| json!({"test": t.test, "amplitude_m": t.amplitude_m, "frequency_hz": t.frequency_hz, "current_a": t.current_a, "r2": s.r2, "rmse_n": s.rmse_n, "max_error_n": s.max_error_n}))
                    .collect();
                let reference = reference(f).map(|(t, s)| json!({"amplitude_m": t.amplitude_m, "frequency_hz": t.frequency_hz, "current_a": t.current_a, "max_error_n": s.max_error_n}));
                (
                    name.to_string(),
                    json!({"params": params, "r2": f.overall.r2, "rmse_n": f.overall.rmse_n,
                           "max_error_n": f.overall.max_error_n, "reference_test": reference,
                           "per_test": per_test}),
                )
            })
            .collect();
        println!(
            "{}",
            json!({"models": models, "samples": samples.len(), "fit_ms": fit_ms})
        );
        return Ok(());
    }
    println!(
        "{} samples, {} tests from {} (fit {:.0} ms)",
        samples.len(),
        damper_ecu::offline::rig::group_by_test(&samples).len(),
        args.data.display(),
        fit_ms
    );
    println!(
        "{:<10} {:>9} {:>9} {:>13} {:>22}",
        "model", "R²", "RMSE [N]", "max err [N]", "20 mm 6 Hz 1.8 A max"
    );
    for (name, f) in &fits {
        let r = reference(f).map(|(_, s)| s.max_error_n).unwrap_or(f64::NAN);
        println!(
            "{:<10} {:>9.5} {:>9.2} {:>13.1} {:>22.1}",
            name, f.overall.r2, f.overall.rmse_n, f.overall.max_error_n, r
        );
    }
    for (name, f) in &fits {
        let params: Vec<String> = f
            .params
            .iter()
            .map(|(k, v)| format!("{k} = {v:.6}"))
            .collect();
        println!("{name}: {}", params.join(", "));
    }
    println!("paper (its rig): R² = 0.995, max error < 100 N proposed; at 20 mm 6 Hz 1.8 A Bingham 1670 N, bi-viscous 250 N");
    if let Some(out) = &args.out {
        println!("wrote {}", out.display());
    }
    if let Some(p) = &args.plot {
        println!("figure: {}", p.display());
    }
    Ok(())
}

#[cfg(feature = "plot")]
pub(crate) fn fit_plot(
    path: &Path,
    samples: &[damper_ecu::offline::rig::RigSample],
    fits: &[(&str, &damper_ecu::offline::fit::ModelFit)],
    amplitude_m: f64,
    frequency_hz: f64,
) -> anyhow::Result<()> {
    damper_ecu::offline::plot::force_loops(path, samples, fits, amplitude_m, frequency_hz)
        .map_err(|e| anyhow::anyhow!("plot {}: {e}", path.display()))
}

#[cfg(not(feature = "plot"))]
pub(crate) fn fit_plot(
    _: &Path,
    _: &[damper_ecu::offline::rig::RigSample],
    _: &[(&str, &damper_ecu::offline::fit::ModelFit)],
    _: f64,
    _: f64,
) -> anyhow::Result<()> {
    bail!("built without the `plot` feature")
}
