#![allow(dead_code)] // Shared by damper-lab and damper-plant.
//! The modelled bus as both tools take it on the command line and report
//! it: `--bitrate`/`--data-bitrate` checked and turned into bit rates, and
//! the JSON `bus` object.

use crate::bounds::{within, OutOfRange};
use damper_ecu::core::bus::BusBitrates;
use damper_ecu::files::config::LoadedConfig;
use damper_ecu::sim::bus_link::BusLoad;
use damper_ecu::sim::emulator::BusFigures;
use serde_json::json;

/// `--bitrate` (10 k to 1 M) and `--data-bitrate` (from the bit rate to
/// 8 M) as bit rates; `None` without `--bitrate`: the ideal bus. Without
/// `--data-bitrate` a CAN FD configuration's own `[bus] data_bitrate`
/// applies, so its FD frames are not timed at the nominal rate.
pub fn bitrates(
    bitrate: Option<f64>,
    data_bitrate: Option<f64>,
    config: &LoadedConfig,
) -> Result<Option<BusBitrates>, OutOfRange> {
    let Some(nominal) = bitrate else {
        return Ok(None);
    };
    let data_bitrate =
        data_bitrate.or_else(|| config.file.bus.as_ref().and_then(|b| b.bitrates().1));
    within("--bitrate", nominal, 10_000.0, 1_000_000.0)?;
    if let Some(d) = data_bitrate {
        within("--data-bitrate", d, nominal, 8_000_000.0)?;
    }
    Ok(Some(BusBitrates::new(nominal, data_bitrate)))
}

/// The JSON `bus` object: the emulator's counters and, with a bus model,
/// `bitrate`, `data_bitrate`, the measured `load` and per message
/// `messages` (`worst_queueing_us`, ...).
pub fn bus_json(figures: &BusFigures, load: Option<&BusLoad>) -> serde_json::Value {
    let mut bus = serde_json::to_value(figures).expect("figures serialise");
    if let Some(load) = load {
        bus["bitrate"] = json!(load.bitrate);
        bus["data_bitrate"] = json!(load.data_bitrate);
        bus["load"] = json!(load.load);
        bus["messages"] = json!(load.messages);
    }
    bus
}
