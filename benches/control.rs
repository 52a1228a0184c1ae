//! Benchmarks: one control step (K·y plus inverse model), one frame through
//! the daemon core (decode → checks → control → encode), and a whole 5 s bump
//! simulation at Td = 1 ms. Run: `cargo bench --bench control`.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use damper_ecu::core::control::{Controller, Measurement, OutputFeedbackGain};
use damper_ecu::core::ecu::Ecu;
use damper_ecu::files::config::LoadedConfig;
use damper_ecu::model::damper::MrDamper;
use damper_ecu::model::vehicle::Vehicle;
use damper_ecu::offline::lab::paper_bump;
use damper_ecu::sim::{simulate, SimConfig};
use std::path::Path;
use std::time::Duration;

fn benches(c: &mut Criterion) {
    let vehicle = Vehicle::paper();
    let controller = Controller::SemiActive {
        gain: OutputFeedbackGain::PAPER,
        damper: MrDamper::new(vehicle.damper),
    };
    let y = Measurement {
        deflection_m: -0.0123,
        deflection_rate_mps: 0.31,
        body_velocity_mps: None,
    };
    c.bench_function("control_step_semi_active", |b| {
        b.iter(|| black_box(&controller).step(black_box(&y)))
    });

    let config = LoadedConfig::load(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/damper-ecu-per-corner.toml"
    )))
    .unwrap();
    let mut settings = config.settings.clone();
    settings.lvdt_timeout = Duration::from_secs(3600);
    let layout = settings.corners[0].lvdt;
    let frames: Vec<damper_ecu::core::contract::Frame> = (0..16u8)
        .map(|k| layout.encode(-0.0123 + k as f64 * 1e-4, 0.31, k))
        .collect();
    let mut ecu = Ecu::new(settings, Duration::ZERO);
    let mut k = 0usize;
    c.bench_function("frame_decode_control_encode", |b| {
        b.iter(|| {
            k += 1;
            let out = ecu.on_frame(Duration::from_micros(k as u64), layout.id, &frames[k & 15]);
            black_box(out.frames());
        })
    });

    // The same with authentication, on the shipped authenticated CAN FD
    // layout: the daemon's end opens (verifies) the LVDT frame, the core
    // handles it, its command is authenticated. The sensor's sealing of the
    // next frame is the batch set-up, outside the measured time.
    {
        use criterion::BatchSize;
        use damper_ecu::files::freshness::FreshnessState;
        use damper_ecu::files::key::KeyRing;
        use damper_ecu::files::secoc::End;
        let config = LoadedConfig::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config/damper-ecu-fd-secoc.toml"
        )))
        .unwrap();
        let secoc = config.secoc.as_ref().unwrap();
        let keys = KeyRing::parse(
            Path::new("keys"),
            "lvdt 000102030405060708090a0b0c0d0e0f\necu 101112131415161718191a1b1c1d1e1f\n",
        )
        .unwrap();
        let state = FreshnessState {
            trip: 1,
            clean: true,
            latest: [(0x0100, damper_ecu::core::secoc::freshness(1, 0))]
                .into_iter()
                .collect(),
        };
        let mut daemon_end = secoc.build(End::Ecu, &keys, &state);
        let mut sensors = secoc.build(End::Vehicle, &keys, &state);
        let mut settings = config.settings.clone();
        settings.lvdt_timeout = Duration::from_secs(3600);
        let layout = settings.corners[0].lvdt;
        let plain: Vec<_> = (0..16u8)
            .map(|k| layout.encode(-0.0123 + k as f64 * 1e-4, 0.31, k))
            .collect();
        let mut ecu = Ecu::new(settings, Duration::ZERO);
        let (mut k, mut t) = (0usize, 0u64);
        c.bench_function("frame_path_authenticated_fd", |b| {
            b.iter_batched(
                || {
                    k += 1;
                    sensors.seal(&plain[k & 15]).unwrap()
                },
                |frame| {
                    t += 1;
                    let payload = daemon_end.open(frame.id(), frame.payload()).unwrap();
                    let out = ecu.on_frame(Duration::from_micros(t), frame.id(), payload);
                    for command in out.frames() {
                        black_box(daemon_end.seal(command).unwrap());
                    }
                },
                BatchSize::SmallInput,
            )
        });
    }

    let road = paper_bump(30.0);
    let cfg = SimConfig {
        duration_s: 5.0,
        ..SimConfig::default()
    };
    let mut group = c.benchmark_group("simulation");
    group.sample_size(20);
    group.bench_function("bump_5s_td_1ms_semi_active", |b| {
        b.iter(|| black_box(simulate(&vehicle, &road, &controller, &cfg)))
    });
    group.finish();
}

criterion_group!(control, benches);
criterion_main!(control);
