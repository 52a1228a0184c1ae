//! Authenticated frames allocate nothing per frame: a counting global
//! allocator (as in tests/alloc.rs) watches `Authenticator::authenticate`
//! and `Verifier::verify` over every outcome (accepted, replay, forged,
//! wrong length, ahead of the window, resynchronisation after a sender
//! restart), after the keys are set up.

use damper_ecu::core::secoc::{
    freshness, Acceptance, Authenticator, Rejection, SecuredMessage, Verifier,
};

#[path = "common/counting_alloc.rs"]
mod counting_alloc;

#[global_allocator]
static GLOBAL: counting_alloc::Counting = counting_alloc::Counting;

const KEY: [u8; 16] = *b"alloc test key!!";

fn classify(result: Result<&[u8], Rejection>) -> usize {
    match result {
        Ok(_) => 0,
        Err(Rejection::Freshness) => 1,
        Err(Rejection::Mac) => 2,
        Err(Rejection::Length { .. }) => 3,
        Err(Rejection::Window) => 4,
    }
}

#[test]
fn authenticate_and_verify_do_not_allocate() {
    for profile in [
        SecuredMessage::profile_1(0x0101, 4).unwrap(),
        SecuredMessage::new(0x0300, 24, 64, 128).unwrap(),
        SecuredMessage::new(0x0202, 3, 4, 32).unwrap(),
    ] {
        let acceptance = Acceptance::for_profile(&profile);
        let mut sender = Authenticator::new(profile, &KEY, 1);
        let mut restarted = Authenticator::new(profile, &KEY, 2);
        let mut receiver = Verifier::new(profile, &KEY, acceptance, freshness(1, 0));
        let data = [0x5au8; 24];
        let data = &data[..profile.authentic_bytes()];
        let mut frame = [0u8; 64];
        let mut replay = [0u8; 64];
        let n = profile.secured_bytes();
        let mut outcomes = [0u32; 5];
        let ((), allocations) = counting_alloc::allocations_in(|| {
            for round in 0..3000u32 {
                sender.authenticate(data, &mut frame).unwrap();
                let slot = if round % 100 == 7 {
                    classify(receiver.verify(&replay[..n]))
                } else if round % 100 == 13 {
                    let mut forged = frame;
                    forged[0] ^= 0x01;
                    classify(receiver.verify(&forged[..n]))
                } else if round % 100 == 17 {
                    classify(receiver.verify(&frame[..n - 1]))
                } else if round >= 2000 {
                    // The sender restarted: the new trip is found and followed.
                    restarted.authenticate(data, &mut frame).unwrap();
                    classify(receiver.verify(&frame[..n]))
                } else {
                    replay = frame;
                    classify(receiver.verify(&frame[..n]))
                };
                outcomes[slot] += 1;
            }
        });
        assert_eq!(allocations, 0, "{profile:?}: {allocations} allocations");
        assert!(outcomes.iter().all(|&n| n > 0), "{profile:?}: {outcomes:?}");
        assert_eq!(receiver.latest() >> 40, 2, "{profile:?}");
    }
}

/// The daemon's whole authenticated frame path on the shipped authenticated
/// CAN FD layout: a secured LVDT frame opened by the daemon's end of the
/// SecOC layer, handled by the core, its command authenticated on the way
/// out; a forged frame dropped; the timer path (fail-safe and status frames
/// authenticated) while the frames stop. No allocation once set up.
#[test]
fn the_authenticated_frame_path_of_the_daemon_does_not_allocate() {
    use damper_ecu::core::ecu::Ecu;
    use damper_ecu::files::config::LoadedConfig;
    use damper_ecu::files::freshness::FreshnessState;
    use damper_ecu::files::key::KeyRing;
    use damper_ecu::files::secoc::End;
    use std::time::Duration;
    let config = LoadedConfig::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/damper-ecu-fd-secoc.toml"
    )))
    .unwrap();
    let secoc = config.secoc.as_ref().unwrap();
    let keys = KeyRing::parse(
        std::path::Path::new("keys"),
        "lvdt 000102030405060708090a0b0c0d0e0f\necu 101112131415161718191a1b1c1d1e1f\n",
    )
    .unwrap();
    let state = FreshnessState {
        trip: 1,
        clean: true,
        latest: [(0x0100, freshness(1, 0))].into_iter().collect(),
    };
    let mut daemon_end = secoc.build(End::Ecu, &keys, &state);
    let mut sensors = secoc.build(End::Vehicle, &keys, &state);
    let layout = config.settings.corners[0].lvdt;
    let plain: Vec<_> = (0..16u8)
        .map(|k| layout.encode(-0.01 + f64::from(k) * 1e-4, 0.3, k))
        .collect();
    let mut ecu = Ecu::new(config.settings.clone(), Duration::ZERO);
    let (sent, allocations) = counting_alloc::allocations_in(|| {
        let mut sent = 0usize;
        let mut t = Duration::ZERO;
        for round in 0..3000usize {
            t += Duration::from_millis(1);
            let silent = round % 1000 > 950;
            if !silent {
                let secured = sensors.seal(&plain[round & 15]).unwrap();
                let mut forged = secured;
                forged[30] ^= 1;
                for frame in [secured, forged] {
                    if let Ok(payload) = daemon_end.open(frame.id(), frame.payload()) {
                        for out in ecu.on_frame(t, frame.id(), payload).frames() {
                            sent += usize::from(daemon_end.seal(out).is_ok());
                        }
                    }
                }
            }
            if ecu.next_deadline() <= t {
                for out in ecu.on_timer(t).frames() {
                    sent += usize::from(daemon_end.seal(out).is_ok());
                }
            }
        }
        sent
    });
    let lvdt = daemon_end.counters()[0].received.unwrap();
    assert!(lvdt.accepted > 2800 && lvdt.mac > 2800, "{lvdt:?}");
    assert!(sent > 2800, "{sent} frames authenticated");
    assert_eq!(
        allocations, 0,
        "allocations on the authenticated frame path"
    );
}
