//! Benchmarks of authenticated frames (AUTOSAR profile 1: 8-bit truncated
//! freshness value, 24-bit AES-128-CMAC, on classic 8-byte frames): verify
//! one LVDT frame and authenticate one command frame, the authentication's
//! share of the daemon's frame path. Run: `cargo bench --bench secoc`.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use damper_ecu::core::secoc::{freshness, Acceptance, Authenticator, SecuredMessage, Verifier};

const KEY: [u8; 16] = *b"bench key 16 by.";
/// Frames recorded before timing, verified in order (the receiver restarts
/// from trip 1 when they run out: once per 65536 iterations).
const FRAMES: usize = 1 << 16;

fn benches(c: &mut Criterion) {
    let lvdt = SecuredMessage::profile_1(0x0101, 4).unwrap();
    let command = SecuredMessage::profile_1(0x0200, 4).unwrap();
    let mut lvdt_sender = Authenticator::new(lvdt, &KEY, 1);
    let frames: Vec<[u8; 8]> = (0..FRAMES as u32)
        .map(|k| {
            let mut out = [0u8; 8];
            lvdt_sender
                .authenticate(&k.to_le_bytes(), &mut out)
                .unwrap();
            out
        })
        .collect();
    let acceptance = Acceptance::for_profile(&lvdt);
    let mut receiver = Verifier::new(lvdt, &KEY, acceptance, freshness(1, 0));
    let mut sender = Authenticator::new(command, &KEY, 1);
    let mut k = 0usize;
    let mut out = [0u8; 8];

    let mut next_frame = |receiver: &mut Verifier| {
        if k == FRAMES {
            k = 0;
            *receiver = Verifier::new(lvdt, &KEY, acceptance, freshness(1, 0));
        }
        k += 1;
        &frames[k - 1]
    };

    c.bench_function("secoc_verify_and_authenticate", |b| {
        b.iter(|| {
            let frame = next_frame(&mut receiver);
            let data = receiver.verify(black_box(frame)).unwrap();
            let command_data = [data[0], data[1], 0x10, 0x01];
            let n = sender.authenticate(&command_data, &mut out).unwrap();
            black_box(&out[..n]);
        })
    });
    c.bench_function("secoc_verify_lvdt", |b| {
        b.iter(|| {
            let frame = next_frame(&mut receiver);
            black_box(receiver.verify(black_box(frame)).unwrap());
        })
    });
    c.bench_function("secoc_authenticate_command", |b| {
        b.iter(|| {
            let n = sender
                .authenticate(black_box(&[1, 2, 0x10, 0x01]), &mut out)
                .unwrap();
            black_box(&out[..n]);
        })
    });
    // A forged frame: the window, the replay check and 4 search candidates.
    let forged = [0x11u8, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77, 0x88];
    let mut target = Verifier::new(lvdt, &KEY, acceptance, freshness(1, 1000));
    c.bench_function("secoc_reject_forged_lvdt", |b| {
        b.iter(|| black_box(target.verify(black_box(&forged)).is_err()))
    });
}

criterion_group!(secoc, benches);
criterion_main!(secoc);
