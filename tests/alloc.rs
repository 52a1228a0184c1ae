//! The daemon's per-frame path allocates nothing: a counting global
//! allocator watches `Ecu::on_frame` and `Ecu::on_timer` over every corner
//! state (startup, ok, bad CRC, wrong sequence, timeout into fail-safe,
//! recovery), after the core is built. Allocation on that path would mean
//! unbounded latency tails from the allocator and, on a gateway, memory that
//! can run out mid-drive.

use damper_ecu::core::contract::{Frame, MAX_PAYLOAD};
use damper_ecu::core::ecu::Ecu;
use damper_ecu::files::config::LoadedConfig;
use std::path::Path;
use std::time::Duration;

#[path = "common/counting_alloc.rs"]
mod counting_alloc;

#[global_allocator]
static GLOBAL: counting_alloc::Counting = counting_alloc::Counting;

/// One LVDT frame per message of the layout and counter value 0..15, every
/// corner of a shared message written into it (made before counting).
fn frames_per_message(config: &LoadedConfig) -> Vec<(u32, Vec<Frame>)> {
    let mut messages: Vec<(u32, Vec<usize>)> = Vec::new();
    for (i, c) in config.settings.corners.iter().enumerate() {
        match messages.iter_mut().find(|(id, _)| *id == c.lvdt.id) {
            Some((_, corners)) => corners.push(i),
            None => messages.push((c.lvdt.id, vec![i])),
        }
    }
    messages
        .into_iter()
        .map(|(id, corners)| {
            let frames = (0..16u8)
                .map(|k| {
                    let mut data = [0u8; MAX_PAYLOAD];
                    for &c in &corners {
                        let deflection = -0.01 + k as f64 * 1e-4 + c as f64 * 1e-3;
                        config.settings.corners[c]
                            .lvdt
                            .write_signals(deflection, 0.2, &mut data);
                    }
                    let layout = config.settings.corners[corners[0]].lvdt;
                    layout.seal(k, &mut data);
                    Frame::new(id, &data[..layout.dlc as usize]).expect("a CAN length")
                })
                .collect();
            (id, frames)
        })
        .collect()
}

#[test]
fn per_frame_and_timer_paths_do_not_allocate() {
    // One corner per message, two corners per axle message (the shared
    // command's gathering and hold-off), and CAN FD's one message for four.
    for name in [
        "damper-ecu-per-corner.toml",
        "damper-ecu.toml",
        "damper-ecu-fd.toml",
    ] {
        let config = LoadedConfig::load(
            &Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("config")
                .join(name),
        )
        .unwrap();
        per_frame_and_timer_paths_do_not_allocate_with(name, &config);
    }
}

fn per_frame_and_timer_paths_do_not_allocate_with(name: &str, config: &LoadedConfig) {
    let settings = config.settings.clone();
    let messages = frames_per_message(config);
    let mut bad_crc = messages[0].1[3];
    let crc_byte = settings.corners[0].lvdt.crc.first_byte();
    bad_crc[crc_byte] ^= 0xFF;
    let mut ecu = Ecu::new(settings, Duration::ZERO);
    let (sent, allocations) = counting_alloc::allocations_in(|| {
        let mut sent = 0usize;
        let mut t = Duration::ZERO;
        for round in 0..20_000u32 {
            t += Duration::from_millis(1);
            // The first message (and so corner FL) goes silent for 50 ms every
            // 5 s: timeout, fail-safe, recovery.
            let silent = round % 5000 > 4950;
            for (m, (id, frames)) in messages.iter().enumerate() {
                if m == 0 && silent {
                    continue;
                }
                let k = (round as usize + if round % 997 == 0 { 5 } else { 0 }) & 15;
                let data = if m == 0 && round % 1013 == 0 {
                    &bad_crc
                } else {
                    &frames[k]
                };
                sent += ecu.on_frame(t, *id, data).len();
            }
            if ecu.next_deadline() <= t {
                sent += ecu.on_timer(t).len();
            }
            ecu.record_latency(40 + (round % 300) as u64);
        }
        sent += ecu.fail_safe_all().len();
        sent
    });
    let stats: Vec<_> = ecu.corner_stats().collect();
    let command_messages = {
        let mut ids: Vec<u32> = config
            .settings
            .corners
            .iter()
            .map(|c| c.command.id)
            .collect();
        ids.dedup();
        ids.len()
    };
    assert!(sent > 18_000 * command_messages, "{name}: {sent}");
    let fl = stats[0].2;
    assert!(
        fl.timeouts >= 3 && fl.wrong_crc >= 10 && fl.fail_safe_sent > 0,
        "{name}: {fl:?}"
    );
    assert_eq!(
        allocations, 0,
        "{name}: {allocations} allocations on the per-frame path"
    );
}
