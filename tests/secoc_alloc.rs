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
