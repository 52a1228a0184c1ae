//! `damper-lab rig`: synthetic damper test-rig data.

use crate::load_vehicle;
use anyhow::Context;
use std::path::Path;

#[derive(Clone, Copy, clap::ValueEnum)]
pub(crate) enum RigModel {
    Proposed,
    BoucWen,
}

pub(crate) fn rig(
    model: RigModel,
    noise: f64,
    displacement_noise: f64,
    seed: u64,
    vehicle: Option<&Path>,
    out: &Path,
) -> anyhow::Result<()> {
    use damper_ecu::offline::rig::{
        generate, paper_test_matrix, write_csv, BoucWen, RigDamper, RigNoise,
    };
    // Standard deviations: of the force, N (the rig's forces are ~1e3 N),
    // and of the displacement, m (the strokes are ~1e-2 m).
    crate::bounds::within("--noise", noise, 0.0, 1e5)?;
    crate::bounds::within("--displacement-noise", displacement_noise, 0.0, 0.1)?;
    let damper = match model {
        RigModel::Proposed => RigDamper::Proposed(load_vehicle(vehicle)?.damper),
        RigModel::BoucWen => RigDamper::BoucWen(BoucWen::spencer_1997()),
    };
    let tests = paper_test_matrix();
    let data = generate(
        &damper,
        &tests,
        &RigNoise {
            force_n: noise,
            displacement_m: displacement_noise,
            seed,
        },
    );
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(out).with_context(|| format!("creating {}", out.display()))?,
    );
    write_csv(&data, &mut f)?;
    eprintln!(
        "damper-lab rig: {} tests, {} samples at 500 Hz -> {}",
        tests.len(),
        data.len(),
        out.display()
    );
    Ok(())
}
