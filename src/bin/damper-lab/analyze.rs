//! `damper-lab analyze`: poles, damping, H∞ and Bode of a gain.

use crate::load_vehicle;
use anyhow::bail;
use damper_ecu::files::gain::GainFile;
use serde_json::json;
use std::path::Path;

pub(crate) fn analyze(
    gain: Option<&Path>,
    vehicle: Option<&Path>,
    td: Option<f64>,
    plot_path: Option<&Path>,
    json: bool,
) -> anyhow::Result<()> {
    use damper_ecu::model::analysis::{analyze_gain, log_frequencies, magnitude_response};
    let vehicle = load_vehicle(vehicle)?;
    let gain = match gain {
        Some(p) => GainFile::load(p)?,
        None => GainFile::paper(),
    };
    let td = td.unwrap_or(gain.td_s);
    // Td (given or the gain file's) bounded as every option: (0, 1] s.
    crate::bounds::above("--td", td, 0.0, 1.0)?;
    let check = gain.check_against(&vehicle, td);
    for w in &check.warnings {
        eprintln!("damper-lab analyze: warning: {w}");
    }
    let report = analyze_gain(&vehicle, &gain.gain(), td);
    let certificate = gain.certificate.as_ref().map(|c| {
        let holds = report.closed_loop.hinf.norm
            <= c.gamma * (1.0 + damper_ecu::offline::lmi::HINF_TOLERANCE)
            && report.closed_loop.spectral_radius < 1.0;
        (c.gamma, holds)
    });
    if let Some(path) = plot_path {
        let freqs = log_frequencies(0.1, 100.0_f64.min(0.45 / td), 600);
        let sys = damper_ecu::model::state_space::StateSpace::continuous(&vehicle).euler(td);
        let passive = magnitude_response(&sys.open_loop(), td, &freqs);
        let closed = magnitude_response(&sys.closed_loop(&gain.gain()), td, &freqs);
        let label = format!("closed loop K = [{:.0}, {:.0}]", gain.k[0], gain.k[1]);
        bode(
            path,
            &freqs,
            &[("passive (0 A, linear)", passive), (&label, closed)],
        )?;
    }
    if json {
        println!(
            "{}",
            json!({"report": report, "source": gain.source,
                   "certificate_gamma": certificate.map(|c| c.0),
                   "certificate_holds": certificate.map(|c| c.1),
                   "errors": check.errors, "warnings": check.warnings})
        );
    } else {
        println!(
            "K = [{}, {}] ({}), Td = {td} s",
            gain.k[0], gain.k[1], gain.source
        );
        for (name, l) in [
            ("passive", &report.passive),
            ("closed loop", &report.closed_loop),
        ] {
            println!("{name}: spectral radius {:.6}", l.spectral_radius);
            println!("  {:>24} {:>10} {:>10}", "pole z", "f_n [Hz]", "ζ");
            for p in &l.poles {
                println!(
                    "  {:>24} {:>10.3} {:>10.3}",
                    format!("{:.6}{:+.6}j", p.re, p.im),
                    p.natural_frequency_hz,
                    p.damping_ratio
                );
            }
            let o = &l.hinf_per_output;
            println!(
                "  H∞ ω→z {:.4} at {:.2} Hz; to body accel {:.3}, deflection/zmax {:.3}, NDTL {:.3}",
                l.hinf.norm, l.hinf.frequency_hz, o[0].norm, o[1].norm, o[2].norm
            );
        }
        match certificate {
            Some((gamma, true)) => println!(
                "certificate: γ = {gamma:.4} holds (H∞ recomputed {:.4})",
                report.closed_loop.hinf.norm
            ),
            Some((gamma, false)) => println!(
                "certificate: γ = {gamma:.4} DOES NOT HOLD (H∞ recomputed {:.4})",
                report.closed_loop.hinf.norm
            ),
            None => println!("certificate: none in the file"),
        }
        if let Some(p) = plot_path {
            println!("figure: {}", p.display());
        }
    }
    if let Some(e) = check.errors.first() {
        bail!("{e}");
    }
    if let Some((_, false)) = certificate {
        bail!("the gain file's certificate does not hold for this vehicle and Td");
    }
    Ok(())
}

#[cfg(feature = "plot")]
pub(crate) fn bode(
    path: &Path,
    freqs: &[f64],
    systems: &[(&str, Vec<[f64; 3]>)],
) -> anyhow::Result<()> {
    damper_ecu::offline::plot::bode_magnitudes(path, "Magnitude from road velocity", freqs, systems)
        .map_err(|e| anyhow::anyhow!("plot {}: {e}", path.display()))
}

#[cfg(not(feature = "plot"))]
pub(crate) fn bode(_: &Path, _: &[f64], _: &[(&str, Vec<[f64; 3]>)]) -> anyhow::Result<()> {
    bail!("built without the `plot` feature")
}
