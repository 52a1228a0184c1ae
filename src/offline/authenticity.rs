//! Authenticated frames of a recording, verified with the keys as the
//! receiving end verified them live: for `damper-lab replay --keys` (the
//! LVDT frames the daemon verified) and `damper-lab decode --keys` (every
//! secured message). A recording starts with no receiver state, so each
//! message's receiver is placed by its first authentic frame, found by a
//! bounded search over the sender's trips ([`MacKey::locate`]); from there
//! the core's own [`Verifier`] judges every frame, with the window, the
//! replay rule and the resynchronisation the daemon runs.

use crate::core::secoc::{
    counter_of, freshness, trip_of, Acceptance, MacKey, Rejection, SecuredMessage, Verifier,
    VerifyCounters,
};
use crate::files::key::{Key128, KeyRing};
use crate::files::secoc::SecocSettings;

/// MAC checks of one search for where a recording's sender stood: trips up
/// to 2^20 (about 1.3 s of AES-CMAC; microseconds for a sender in an early
/// trip).
const LOCATE_CHECKS: u64 = 1 << 22;
/// Searches per message before the search waits: after as many failures
/// (forged or corrupted frames first), one more at the 256th, 512th,
/// 1024th ... frame not placed, so a log of forgeries costs a search per
/// doubling of its length, not one per frame.
const LOCATE_SEARCHES: u32 = 2;
/// Frames not placed before the first search after [`LOCATE_SEARCHES`].
const LOCATE_RETRY_FRAMES: u64 = 256;

/// One secured message of a recording.
struct Tracked {
    id: u32,
    profile: SecuredMessage,
    key: Key128,
    mac: MacKey,
    /// Set up from the first authentic frame (where its sender stood).
    verifier: Option<Verifier>,
    /// Frames rejected before the first authentic one was found.
    unplaced: VerifyCounters,
    /// Searches left for the first authentic frame (each is bounded).
    searches_left: u32,
}

/// One secured message's verification of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct VerifiedMessage {
    /// CAN identifier.
    pub id: u32,
    /// Frames by outcome, as the receiving end's counters.
    pub counters: VerifyCounters,
}

/// The verifiers of a recording's secured messages.
pub struct RecordingVerifier {
    tracked: Vec<Tracked>,
}

impl RecordingVerifier {
    /// A verifier of the messages of `secoc` that `keep` selects, with the
    /// keys of `keys` (a message whose key is not there is not verified).
    pub fn new(secoc: &SecocSettings, keys: &KeyRing, keep: impl Fn(u32) -> bool) -> Self {
        let tracked = secoc
            .messages
            .iter()
            .filter(|m| keep(m.id))
            .filter_map(|m| {
                let key = keys.get(&m.key)?.clone();
                Some(Tracked {
                    id: m.id,
                    profile: m.profile,
                    mac: MacKey::new(m.profile, key.bytes()),
                    key,
                    verifier: None,
                    unplaced: VerifyCounters::default(),
                    searches_left: LOCATE_SEARCHES,
                })
            })
            .collect();
        RecordingVerifier { tracked }
    }

    /// Whether frames of `id` are verified.
    pub fn verifies(&self, id: u32) -> bool {
        self.tracked.iter().any(|t| t.id == id)
    }

    /// The authentic payload of `data` if `id` is verified and the frame
    /// passes; why not otherwise; `data` itself for an id not verified.
    /// A message's first authentic frame places its receiver: held, as the
    /// live receiver holds it, when it starts a sender's run (message
    /// counter 1), accepted otherwise.
    pub fn open<'d>(&mut self, id: u32, data: &'d [u8]) -> Result<&'d [u8], Rejection> {
        let Some(t) = self.tracked.iter_mut().find(|t| t.id == id) else {
            return Ok(data);
        };
        if t.verifier.is_none() {
            let secured = t.profile.secured_bytes();
            if data.len() != secured {
                t.unplaced.length += 1;
                return Err(Rejection::Length {
                    expected: secured,
                    got: data.len(),
                });
            }
            let unplaced = t.unplaced.mac + t.unplaced.length;
            let retry = unplaced >= LOCATE_RETRY_FRAMES && unplaced.is_power_of_two();
            let located = if t.searches_left > 0 || retry {
                t.searches_left = t.searches_left.saturating_sub(1);
                t.mac.locate(data, LOCATE_CHECKS)
            } else {
                None
            };
            let Some(fv) = located else {
                t.unplaced.mac += 1;
                return Err(Rejection::Mac);
            };
            let latest = if counter_of(fv) == 1 {
                freshness(trip_of(fv).saturating_sub(1), 0)
            } else {
                fv - 1
            };
            t.verifier = Some(Verifier::new(
                t.profile,
                t.key.bytes(),
                Acceptance::for_profile(&t.profile),
                latest,
            ));
        }
        match t.verifier.as_mut() {
            Some(verifier) => verifier.verify(data),
            None => Err(Rejection::Mac),
        }
    }

    /// Each verified message's counters.
    pub fn counters(&self) -> Vec<VerifiedMessage> {
        self.tracked
            .iter()
            .map(|t| {
                let mut counters = t
                    .verifier
                    .as_ref()
                    .map(|v| v.counters())
                    .unwrap_or_default();
                counters.mac += t.unplaced.mac;
                counters.length += t.unplaced.length;
                VerifiedMessage { id: t.id, counters }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::contract::Frame;
    use crate::files::freshness::FreshnessState;
    use crate::files::secoc::End;

    fn shipped() -> SecocSettings {
        crate::files::config::test_support::load_shipped("damper-ecu-fd-secoc.toml")
            .secoc
            .unwrap()
    }

    fn keys(lvdt: &str) -> KeyRing {
        KeyRing::parse(
            std::path::Path::new("keys"),
            &format!("lvdt {lvdt}\necu 101112131415161718191a1b1c1d1e1f\n"),
        )
        .unwrap()
    }

    /// A sensor in trip `trip`, `skip` frames into it, and its next frames.
    fn recording(trip: u32, skip: usize, n: usize) -> Vec<Frame> {
        let secoc = shipped();
        let state = FreshnessState {
            trip,
            ..FreshnessState::default()
        };
        let mut sensor = secoc.build(
            End::Vehicle,
            &keys("000102030405060708090a0b0c0d0e0f"),
            &state,
        );
        // The core's frame: the 21 bytes of the authentic payload.
        let lvdt = crate::files::config::test_support::load_shipped("damper-ecu-fd-secoc.toml")
            .settings
            .corners[0]
            .lvdt;
        let plain = lvdt.encode(0.01, 0.2, 1);
        let frames: Vec<Frame> = (0..skip + n)
            .map(|_| sensor.seal(&plain).unwrap())
            .collect();
        frames[skip..].to_vec()
    }

    #[test]
    fn a_recording_mid_run_is_placed_by_its_first_frame_and_replays_are_caught() {
        let log = recording(7, 500, 20);
        let mut v = RecordingVerifier::new(
            &shipped(),
            &keys("000102030405060708090a0b0c0d0e0f"),
            |id| id == 0x100,
        );
        for f in &log {
            assert_eq!(v.open(0x100, f).unwrap(), &f[..21]);
        }
        // A frame of the recording sent again, and a flipped bit.
        assert_eq!(v.open(0x100, &log[3]), Err(Rejection::Freshness));
        let mut forged = log[19];
        forged[22] ^= 1;
        assert_eq!(v.open(0x100, &forged), Err(Rejection::Mac));
        let c = v.counters()[0].counters;
        assert_eq!((c.accepted, c.freshness, c.mac), (20, 1, 1));
        // Other ids pass unchanged.
        assert_eq!(v.open(0x108, &[1, 2, 3]).unwrap(), &[1, 2, 3]);
    }

    #[test]
    fn a_run_from_its_start_is_held_first_and_another_key_places_nothing() {
        let log = recording(3, 0, 5);
        let mut v = RecordingVerifier::new(
            &shipped(),
            &keys("000102030405060708090a0b0c0d0e0f"),
            |id| id == 0x100,
        );
        assert_eq!(v.open(0x100, &log[0]), Err(Rejection::Window));
        for f in &log[1..] {
            assert!(v.open(0x100, f).is_ok());
        }
        let mut wrong = RecordingVerifier::new(
            &shipped(),
            &keys("ffffffffffffffffffffffffffffffff"),
            |id| id == 0x100,
        );
        for f in &log {
            assert_eq!(wrong.open(0x100, f), Err(Rejection::Mac));
        }
        assert_eq!(wrong.counters()[0].counters.mac, 5);
    }
}
