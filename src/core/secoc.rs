//! Authenticated frames in the style of AUTOSAR SecOC (SWS SecOC, PRS 969):
//! a truncated AES-128-CMAC over a data id, the payload and a freshness
//! value, with the truncated freshness value on the wire. No I/O, no clock,
//! no allocation: [`Authenticator::authenticate`] and [`Verifier::verify`]
//! run per frame on caller-owned buffers.
//!
//! # Wire format
//!
//! A secured payload is the authentic payload followed by the authenticator:
//!
//! ```text
//! secured = authentic (N bytes) || FV' (freshness_bits) || MAC' (mac_bits) || 0-padding to a byte
//! ```
//!
//! `FV'` is the `freshness_bits` least significant bits of the full 64-bit
//! freshness value, `MAC'` the `mac_bits` most significant bits of the
//! 128-bit CMAC (RFC 4493); both are written most significant bit first,
//! starting at bit 7 of byte N. `freshness_bits` is any of 0..=64;
//! `mac_bits` is a whole number of bytes, 8..=128. Padding bits must be zero.
//! AUTOSAR profile 1 is `freshness_bits = 8`, `mac_bits = 24`: 4 bytes.
//!
//! # MAC input
//!
//! ```text
//! CMAC(key, data_id (16-bit big-endian) || authentic payload || FV (64-bit big-endian))
//! ```
//!
//! the SecOC `DataToAuthenticator` with a 64-bit freshness value.
//!
//! # Freshness value
//!
//! `FV = trip (upper 24 bits) || message counter (lower 40 bits)`. A sender
//! starts each run with the trip counter one above the one it persisted last
//! ([`next_trip`], stored before its first frame) and the message counter at
//! 0; each frame increments the counter (2^40 frames: 34 years at 1 ms).
//!
//! A receiver keeps the latest accepted FV per message. It reconstructs the
//! full FV from `FV'` by the SecOC rule: the upper bits of the latest
//! accepted value, with `FV'` as the lower bits if `FV'` is greater than the
//! latest's lower bits, else the upper part plus one. It accepts a frame whose
//! FV is strictly greater than the latest and at most
//! [`Acceptance::window_frames`] ahead, and whose MAC verifies.
//!
//! Resynchronisation (a sender restart with a new trip, a receiver restart
//! from its stored state, or a loss of more frames than the window, as in a
//! bus-off): a frame that fails the window is tried against further
//! candidates ahead — the same trip `j · 2^freshness_bits` frames further on,
//! and the first frames of the next [`Acceptance::trip_lookahead`] trips —
//! at most [`Acceptance::search_per_frame`] MAC checks per frame, continuing
//! through the candidates on the next frames. A frame authentic under such a
//! candidate is not accepted ([`Rejection::Window`]) but held; the next frame
//! that verifies within the window of it is accepted, and the receiver
//! follows the new position. Two consecutive authentic frames are needed to
//! move, so one lucky forgery cannot steer the receiver away from the sender.
//! No FV at or below the latest accepted one is ever accepted, so a replay of
//! an accepted frame is rejected at any time.

use aes::Aes128;
use cmac::digest::generic_array::GenericArray;
use cmac::{Cmac, Mac};
use std::fmt;

/// Bytes of an AES-128 key.
pub const KEY_BYTES: usize = 16;
/// Bits of the trip counter at the top of the freshness value.
pub const TRIP_BITS: u32 = 24;
/// Bits of the message counter at the bottom of the freshness value.
pub const COUNTER_BITS: u32 = 40;
/// Largest trip counter.
pub const MAX_TRIP: u32 = (1 << TRIP_BITS) - 1;
/// Largest message counter.
pub const MAX_COUNTER: u64 = (1 << COUNTER_BITS) - 1;
/// Largest secured payload (a CAN FD frame).
pub const MAX_SECURED_BYTES: usize = 64;
/// Bits of an untruncated AES-CMAC.
pub const FULL_MAC_BITS: u32 = 128;

/// Bytes of a key check value ([`key_check_value`]).
pub const KEY_CHECK_BYTES: usize = 3;

/// The key check value of `key`: the first three bytes of AES-128 of a
/// zero block, the check value key ceremonies and HSMs print. It tells
/// whether a key file holds the key both ends were given, without saying
/// anything useful about the key (24 bits of one block's cipher text).
pub fn key_check_value(key: &[u8; KEY_BYTES]) -> [u8; KEY_CHECK_BYTES] {
    use aes::cipher::{BlockEncrypt, KeyInit};
    let cipher = Aes128::new(GenericArray::from_slice(key));
    let mut block = GenericArray::from([0u8; 16]);
    cipher.encrypt_block(&mut block);
    [block[0], block[1], block[2]]
}

/// The full freshness value of a trip and message counter.
pub fn freshness(trip: u32, counter: u64) -> u64 {
    (u64::from(trip & MAX_TRIP) << COUNTER_BITS) | (counter & MAX_COUNTER)
}

/// The trip counter of a full freshness value.
pub fn trip_of(freshness: u64) -> u32 {
    (freshness >> COUNTER_BITS) as u32
}

/// The message counter of a full freshness value.
pub fn counter_of(freshness: u64) -> u64 {
    freshness & MAX_COUNTER
}

/// The trip of a sender's new run after `previous` (the one persisted last;
/// 0 when none was). The caller stores it before the first frame.
pub fn next_trip(previous: u32) -> Result<u32, FreshnessExhausted> {
    if previous >= MAX_TRIP {
        Err(FreshnessExhausted)
    } else {
        Ok(previous + 1)
    }
}

/// The latest-accepted value a receiver starts from after a restart:
/// `stored` itself after a clean stop (the shell stored the latest value
/// then), or `crash_margin_frames` further on after a crash, so that frames
/// accepted after the last periodic store cannot be replayed. The margin is
/// at least the frames of one store interval (e.g. 1 s at 1 ms: 1000).
pub fn resume_floor(stored: u64, clean: bool, crash_margin_frames: u64) -> u64 {
    if clean {
        stored
    } else {
        let counter = counter_of(stored)
            .saturating_add(crash_margin_frames)
            .min(MAX_COUNTER);
        freshness(trip_of(stored), counter)
    }
}

/// The trip or message counter has reached its largest value: a new key
/// (which starts the freshness values afresh) is needed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("freshness counter exhausted: provision a new key and reset the freshness state")]
pub struct FreshnessExhausted;

/// A secured message's profile cannot be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ProfileError {
    /// `freshness_bits` above 64.
    #[error("freshness_bits = {0}: must be 0..=64")]
    FreshnessBits(u32),
    /// `mac_bits` not a whole number of bytes in 8..=128.
    #[error("mac_bits = {0}: must be a multiple of 8 in 8..=128")]
    MacBits(u32),
    /// The secured payload does not fit a CAN FD frame.
    #[error("secured payload of {0} bytes: more than {MAX_SECURED_BYTES}")]
    TooLong(usize),
}

/// How a message is secured: its data id, the length of its authentic
/// payload and the bits of truncated freshness value and MAC after it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SecuredMessage {
    data_id: u16,
    authentic_bytes: u8,
    freshness_bits: u8,
    mac_bits: u8,
}

impl SecuredMessage {
    /// A profile, validated (see the module documentation for the ranges).
    pub fn new(
        data_id: u16,
        authentic_bytes: usize,
        freshness_bits: u32,
        mac_bits: u32,
    ) -> Result<Self, ProfileError> {
        if freshness_bits > 64 {
            return Err(ProfileError::FreshnessBits(freshness_bits));
        }
        if mac_bits == 0 || mac_bits > FULL_MAC_BITS || mac_bits % 8 != 0 {
            return Err(ProfileError::MacBits(mac_bits));
        }
        let secured = authentic_bytes + (freshness_bits + mac_bits).div_ceil(8) as usize;
        if secured > MAX_SECURED_BYTES {
            return Err(ProfileError::TooLong(secured));
        }
        Ok(SecuredMessage {
            data_id,
            authentic_bytes: authentic_bytes as u8,
            freshness_bits: freshness_bits as u8,
            mac_bits: mac_bits as u8,
        })
    }

    /// AUTOSAR profile 1: 8-bit truncated freshness value, 24-bit MAC.
    pub fn profile_1(data_id: u16, authentic_bytes: usize) -> Result<Self, ProfileError> {
        Self::new(data_id, authentic_bytes, 8, 24)
    }

    /// The data id (the SecOC `DataID`) in the MAC input.
    pub fn data_id(&self) -> u16 {
        self.data_id
    }

    /// Bytes of the authentic payload.
    pub fn authentic_bytes(&self) -> usize {
        self.authentic_bytes as usize
    }

    /// Bits of the truncated freshness value on the wire.
    pub fn freshness_bits(&self) -> u32 {
        self.freshness_bits as u32
    }

    /// Bits of the truncated MAC on the wire.
    pub fn mac_bits(&self) -> u32 {
        self.mac_bits as u32
    }

    /// Bytes of the authenticator (truncated FV, truncated MAC, padding).
    pub fn authenticator_bytes(&self) -> usize {
        (self.freshness_bits() + self.mac_bits()).div_ceil(8) as usize
    }

    /// Bytes of the secured payload.
    pub fn secured_bytes(&self) -> usize {
        self.authentic_bytes() + self.authenticator_bytes()
    }

    /// The truncated freshness value a secured payload carries (`None` for
    /// a payload not of the secured length): what a tool without the key
    /// can read of a frame's freshness.
    pub fn truncated_freshness(&self, secured: &[u8]) -> Option<u64> {
        (secured.len() == self.secured_bytes())
            .then(|| get_bits(secured, self.fv_bit(), self.freshness_bits()))
    }

    fn mac_bytes(&self) -> usize {
        self.mac_bits as usize / 8
    }

    fn fv_bit(&self) -> usize {
        self.authentic_bytes() * 8
    }

    fn mac_bit(&self) -> usize {
        self.fv_bit() + self.freshness_bits as usize
    }

    fn truncate(&self, fv: u64) -> u64 {
        match self.freshness_bits {
            64 => fv,
            b => fv & ((1u64 << b) - 1),
        }
    }
}

/// Writes the `n` (≤ 64) low bits of `value` at bit `bit` of `buf`, most
/// significant first (bit 0 is bit 7 of byte 0).
fn put_bits(buf: &mut [u8], bit: usize, value: u64, n: u32) {
    if bit % 8 == 0 && n % 8 == 0 {
        let bytes = value.to_be_bytes();
        let k = n as usize / 8;
        buf[bit / 8..bit / 8 + k].copy_from_slice(&bytes[8 - k..]);
        return;
    }
    for i in 0..n as usize {
        let one = (value >> (n as usize - 1 - i)) & 1 == 1;
        let pos = bit + i;
        let mask = 0x80u8 >> (pos % 8);
        if one {
            buf[pos / 8] |= mask;
        } else {
            buf[pos / 8] &= !mask;
        }
    }
}

/// The `n` (≤ 64) bits at bit `bit` of `buf`, most significant first.
fn get_bits(buf: &[u8], bit: usize, n: u32) -> u64 {
    if bit % 8 == 0 && n % 8 == 0 {
        let mut bytes = [0u8; 8];
        let k = n as usize / 8;
        bytes[8 - k..].copy_from_slice(&buf[bit / 8..bit / 8 + k]);
        return u64::from_be_bytes(bytes);
    }
    let mut value = 0u64;
    for i in 0..n as usize {
        let pos = bit + i;
        value = (value << 1) | u64::from((buf[pos / 8] >> (7 - pos % 8)) & 1);
    }
    value
}

/// A CMAC keyed once; cloned per frame (a copy of the key schedule, no
/// allocation), wiped on drop (the crates' `zeroize` features).
#[derive(Clone)]
struct Keyed(Cmac<Aes128>);

impl Keyed {
    fn new(key: &[u8; KEY_BYTES]) -> Self {
        Keyed(<Cmac<Aes128> as Mac>::new(GenericArray::from_slice(key)))
    }

    fn start(&self, data_id: u16, authentic: &[u8], fv: u64) -> Cmac<Aes128> {
        let mut mac = self.0.clone();
        mac.update(&data_id.to_be_bytes());
        mac.update(authentic);
        mac.update(&fv.to_be_bytes());
        mac
    }

    /// Whether `tag` is the truncated MAC under `fv` (constant-time compare).
    fn verifies(&self, data_id: u16, authentic: &[u8], fv: u64, tag: &[u8]) -> bool {
        self.start(data_id, authentic, fv)
            .verify_truncated_left(tag)
            .is_ok()
    }
}

/// A sender's side of one secured message: its keyed MAC and its freshness
/// counter.
pub struct Authenticator {
    profile: SecuredMessage,
    keyed: Keyed,
    freshness: u64,
}

/// A frame that [`Authenticator::authenticate`] cannot secure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum AuthenticateError {
    /// The authentic payload does not have the profile's length.
    #[error("authentic payload of {got} bytes: the message has {expected}")]
    Length {
        /// Bytes of the profile's authentic payload.
        expected: usize,
        /// Bytes given.
        got: usize,
    },
    /// The output buffer is shorter than the secured payload.
    #[error("output of {got} bytes: the secured payload has {needed}")]
    Output {
        /// Bytes of the secured payload.
        needed: usize,
        /// Bytes of the output buffer.
        got: usize,
    },
    /// The message counter is exhausted.
    #[error(transparent)]
    Exhausted(#[from] FreshnessExhausted),
    /// The message is secured but this end has no key for it.
    #[error("no key for this message")]
    NoKey,
}

impl Authenticator {
    /// A sender of `profile` in run `trip` (from [`next_trip`]); its first
    /// frame carries message counter 1.
    pub fn new(profile: SecuredMessage, key: &[u8; KEY_BYTES], trip: u32) -> Self {
        Authenticator {
            profile,
            keyed: Keyed::new(key),
            freshness: freshness(trip, 0),
        }
    }

    /// The profile.
    pub fn profile(&self) -> &SecuredMessage {
        &self.profile
    }

    /// The full freshness value of the latest frame (message counter 0
    /// before the first).
    pub fn freshness(&self) -> u64 {
        self.freshness
    }

    /// Goes on from `old`'s freshness value when it sends the same data id
    /// further on (a reload rebuilds the senders, a key rotation among
    /// them): a freshness value is never used twice, whatever the key.
    pub fn continue_from(&mut self, old: &Authenticator) {
        if old.profile.data_id == self.profile.data_id {
            self.raise_freshness(old.freshness);
        }
    }

    /// Goes on from at least `used`: the next frame carries a higher value.
    pub fn raise_freshness(&mut self, used: u64) {
        self.freshness = self.freshness.max(used);
    }

    /// Increments the freshness value and writes the secured payload of
    /// `authentic` to the start of `out`; returns its length.
    pub fn authenticate(
        &mut self,
        authentic: &[u8],
        out: &mut [u8],
    ) -> Result<usize, AuthenticateError> {
        let p = self.profile;
        if authentic.len() != p.authentic_bytes() {
            return Err(AuthenticateError::Length {
                expected: p.authentic_bytes(),
                got: authentic.len(),
            });
        }
        let secured = p.secured_bytes();
        if out.len() < secured {
            return Err(AuthenticateError::Output {
                needed: secured,
                got: out.len(),
            });
        }
        if counter_of(self.freshness) >= MAX_COUNTER {
            return Err(FreshnessExhausted.into());
        }
        let fv = self.freshness + 1;
        let tag = self
            .keyed
            .start(p.data_id, authentic, fv)
            .finalize()
            .into_bytes();
        out[..authentic.len()].copy_from_slice(authentic);
        out[authentic.len()..secured].fill(0);
        put_bits(out, p.fv_bit(), p.truncate(fv), p.freshness_bits());
        for (i, &byte) in tag[..p.mac_bytes()].iter().enumerate() {
            put_bits(out, p.mac_bit() + 8 * i, u64::from(byte), 8);
        }
        self.freshness = fv;
        Ok(secured)
    }
}

impl fmt::Debug for Authenticator {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Authenticator")
            .field("profile", &self.profile)
            .field("freshness", &self.freshness)
            .field("key", &"<redacted>")
            .finish()
    }
}

/// One message's MAC under its key, checked at a freshness value the caller
/// names: for the tools that read a recording offline, which start with no
/// receiver state and must first find where the sender stood.
pub struct MacKey {
    profile: SecuredMessage,
    keyed: Keyed,
}

impl MacKey {
    /// `profile`'s MAC under `key`.
    pub fn new(profile: SecuredMessage, key: &[u8; KEY_BYTES]) -> Self {
        MacKey {
            profile,
            keyed: Keyed::new(key),
        }
    }

    /// Whether `secured` (a whole secured payload) is authentic under the
    /// full freshness value `fv`, whose low bits its truncated value must be.
    pub fn verifies_at(&self, secured: &[u8], fv: u64) -> bool {
        let p = self.profile;
        let Some(received) = p.truncated_freshness(secured) else {
            return false;
        };
        if p.truncate(fv) != received {
            return false;
        }
        let used = p.mac_bit() + p.mac_bits() as usize;
        let padding = (secured.len() * 8 - used) as u32;
        if padding > 0 && get_bits(secured, used, padding) != 0 {
            return false;
        }
        let mut tag = [0u8; 16];
        for (i, byte) in tag[..p.mac_bytes()].iter_mut().enumerate() {
            *byte = get_bits(secured, p.mac_bit() + 8 * i, 8) as u8;
        }
        self.keyed.verifies(
            p.data_id,
            &secured[..p.authentic_bytes()],
            fv,
            &tag[..p.mac_bytes()],
        )
    }

    /// The full freshness value of `secured` if it is authentic, searched
    /// with at most `max_checks` MAC checks: every trip from 0 up, each for
    /// the first four truncated-counter periods of the trip (with a 24-bit
    /// truncated value: the first 18 h of a sender's run at 1 ms; with 40 or
    /// more bits the whole trip, with 64 the value itself). `None` for a
    /// frame that is not authentic under any value tried.
    pub fn locate(&self, secured: &[u8], max_checks: u64) -> Option<u64> {
        let bits = self.profile.freshness_bits();
        let received = self.profile.truncated_freshness(secured)?;
        if bits == 64 {
            return self.verifies_at(secured, received).then_some(received);
        }
        let periods: u64 = if bits >= COUNTER_BITS { 1 } else { 4 };
        let mut checks = 0u64;
        for trip in 0..=MAX_TRIP {
            for j in 0..periods {
                let counter = if bits >= COUNTER_BITS {
                    received & MAX_COUNTER
                } else {
                    received + (j << bits)
                };
                if counter > MAX_COUNTER {
                    break;
                }
                if checks >= max_checks {
                    return None;
                }
                checks += 1;
                let fv = freshness(trip, counter);
                if self.verifies_at(secured, fv) {
                    return Some(fv);
                }
            }
        }
        None
    }
}

/// What a receiver accepts (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Acceptance {
    /// A frame is accepted at most this many frames ahead of the latest
    /// accepted one (frames lost in a row, plus one). At most
    /// `2^freshness_bits`.
    pub window_frames: u64,
    /// Trips after the latest accepted one searched for a
    /// resynchronisation (their first `2^freshness_bits · search_span`
    /// frames): a sender restarted up to this many times unseen.
    pub trip_lookahead: u32,
    /// Candidates per trip, `2^freshness_bits` frames apart, searched ahead
    /// of the window for a resynchronisation.
    pub search_span: u32,
    /// MAC checks of the search per frame (the bound of the CPU a flood of
    /// forged frames costs, beside the two checks of window and replay).
    pub search_per_frame: u32,
}

impl Acceptance {
    /// The defaults for a profile: a window of half the truncated counter's
    /// range (128 frames for 8 bits; 1 frame for 0 bits; 2^16 from 17 bits
    /// on), the next 2 trips, 32 candidates per trip, 4 checks per frame.
    pub fn for_profile(profile: &SecuredMessage) -> Self {
        let window_frames = match profile.freshness_bits() {
            0 => 1,
            b if b >= 17 => 1 << 16,
            b => 1 << (b - 1),
        };
        Acceptance {
            window_frames,
            trip_lookahead: 2,
            search_span: 32,
            search_per_frame: 4,
        }
    }

    /// Frames ahead of the latest accepted one, in the same trip, that the
    /// search finds (`2^freshness_bits · search_span`, within the trip).
    pub fn search_frames(&self, profile: &SecuredMessage) -> u64 {
        match profile.freshness_bits() {
            b if b >= COUNTER_BITS => MAX_COUNTER,
            b => (1u64 << b).saturating_mul(u64::from(self.search_span)),
        }
    }
}

/// Why a secured frame was not accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Rejection {
    /// Not the profile's secured length.
    #[error("secured payload of {got} bytes: the message has {expected}")]
    Length {
        /// Bytes of the profile's secured payload.
        expected: usize,
        /// Bytes received.
        got: usize,
    },
    /// The MAC does not verify under any freshness value tried (a forgery,
    /// a corrupted frame, a wrong key, or a replay from further back than
    /// the truncated counter's range), or padding bits are set.
    #[error("MAC does not verify")]
    Mac,
    /// Authentic, with a freshness value at or below the latest accepted
    /// one: a replay or an old frame.
    #[error("freshness value not above the latest accepted one (replay)")]
    Freshness,
    /// Authentic, but ahead of the acceptance window: held as the candidate
    /// of a resynchronisation, accepted only if the next frame confirms it.
    #[error("freshness value ahead of the acceptance window")]
    Window,
}

/// Frames verified, by outcome.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct VerifyCounters {
    /// Accepted.
    pub accepted: u64,
    /// Rejected for [`Rejection::Length`].
    pub length: u64,
    /// Rejected for [`Rejection::Mac`].
    pub mac: u64,
    /// Rejected for [`Rejection::Freshness`].
    pub freshness: u64,
    /// Rejected for [`Rejection::Window`].
    pub window: u64,

    /// Accepted frames that confirmed a resynchronisation.
    pub resynchronised: u64,
}

/// A receiver's side of one secured message: its keyed MAC, the latest
/// accepted freshness value and the state of a resynchronisation.
pub struct Verifier {
    profile: SecuredMessage,
    keyed: Keyed,
    acceptance: Acceptance,
    latest: u64,
    held: Option<u64>,
    cursor: u32,
    counters: VerifyCounters,
}

impl Verifier {
    /// A receiver of `profile` whose latest accepted freshness value is
    /// `latest` (0 on the very first start; [`resume_floor`] of the stored
    /// value on a restart).
    pub fn new(
        profile: SecuredMessage,
        key: &[u8; KEY_BYTES],
        acceptance: Acceptance,
        latest: u64,
    ) -> Self {
        Verifier {
            profile,
            keyed: Keyed::new(key),
            acceptance,
            latest,
            held: None,
            cursor: 0,
            counters: VerifyCounters::default(),
        }
    }

    /// The profile.
    pub fn profile(&self) -> &SecuredMessage {
        &self.profile
    }

    /// The latest accepted full freshness value (what the shell stores).
    pub fn latest(&self) -> u64 {
        self.latest
    }

    /// Frames verified so far, by outcome.
    pub fn counters(&self) -> VerifyCounters {
        self.counters
    }

    /// Goes on from `old` when it receives the same data id (a reload
    /// rebuilds the receivers, a key rotation among them): the latest
    /// accepted value never goes back, and the counters carry on.
    pub fn continue_from(&mut self, old: &Verifier) {
        if old.profile.data_id == self.profile.data_id {
            self.raise_latest(old.latest);
            self.counters = old.counters;
        }
    }

    /// Accepts nothing at or below `accepted` from now on.
    pub fn raise_latest(&mut self, accepted: u64) {
        self.latest = self.latest.max(accepted);
    }

    /// Verifies one secured payload; on success returns its authentic part
    /// and moves the latest accepted freshness value to the frame's.
    pub fn verify<'a>(&mut self, secured: &'a [u8]) -> Result<&'a [u8], Rejection> {
        let result = self.check_frame(secured);
        let c = &mut self.counters;
        match result {
            Ok(_) => c.accepted += 1,
            Err(Rejection::Length { .. }) => c.length += 1,
            Err(Rejection::Mac) => c.mac += 1,
            Err(Rejection::Freshness) => c.freshness += 1,
            Err(Rejection::Window) => c.window += 1,
        }
        result.map(|n| &secured[..n])
    }

    fn check_frame(&mut self, secured: &[u8]) -> Result<usize, Rejection> {
        let p = self.profile;
        if secured.len() != p.secured_bytes() {
            return Err(Rejection::Length {
                expected: p.secured_bytes(),
                got: secured.len(),
            });
        }
        let authentic = &secured[..p.authentic_bytes()];
        let received = get_bits(secured, p.fv_bit(), p.freshness_bits());
        let mut tag = [0u8; 16];
        for (i, byte) in tag[..p.mac_bytes()].iter_mut().enumerate() {
            *byte = get_bits(secured, p.mac_bit() + 8 * i, 8) as u8;
        }
        let used = p.mac_bit() + p.mac_bits() as usize;
        let padding = (secured.len() * 8 - used) as u32;
        if padding > 0 && get_bits(secured, used, padding) != 0 {
            return Err(Rejection::Mac);
        }
        let tag = &tag[..p.mac_bytes()];
        let window = self.acceptance.window_frames;

        // Within the window of the latest accepted value.
        let forward = reconstruct(self.latest, received, p.freshness_bits());
        if let Some(fv) = forward.filter(|&fv| fv > self.latest && fv - self.latest <= window) {
            if self.keyed.verifies(p.data_id, authentic, fv, tag) {
                return Ok(self.accept(fv, false));
            }
        }
        // Within the window of a held resynchronisation candidate.
        if let Some(held) = self.held {
            let next = reconstruct(held, received, p.freshness_bits());
            if let Some(fv) = next.filter(|&fv| fv > held && fv - held <= window) {
                if self.keyed.verifies(p.data_id, authentic, fv, tag) {
                    return Ok(self.accept(fv, true));
                }
            }
        }
        // At or below the latest: a replay or an old frame.
        if let Some(fv) = behind(self.latest, received, p.freshness_bits()) {
            if self.keyed.verifies(p.data_id, authentic, fv, tag) {
                return Err(Rejection::Freshness);
            }
        }
        // Ahead of the window: a bounded search, continued on later frames.
        let positions = self.positions();
        for _ in 0..self.acceptance.search_per_frame.min(positions) {
            let position = self.cursor;
            self.cursor = (position + 1) % positions;
            if let Some(fv) = self.candidate(received, position) {
                if self.keyed.verifies(p.data_id, authentic, fv, tag) {
                    self.held = Some(fv);
                    return Err(Rejection::Window);
                }
            }
        }
        Err(Rejection::Mac)
    }

    fn accept(&mut self, fv: u64, resynchronised: bool) -> usize {
        self.latest = fv;
        self.held = None;
        self.cursor = 0;
        if resynchronised {
            self.counters.resynchronised += 1;
        }
        self.profile.authentic_bytes()
    }

    /// Search candidates per trip: one when the truncated value covers the
    /// whole message counter.
    fn span(&self) -> u32 {
        if self.profile.freshness_bits() >= COUNTER_BITS {
            1
        } else {
            self.acceptance.search_span.max(1)
        }
    }

    fn positions(&self) -> u32 {
        self.span()
            .saturating_mul(self.acceptance.trip_lookahead.saturating_add(1))
    }

    /// Candidate `position` of the search: trip `latest + position % trips`,
    /// `position / trips` truncated-counter periods on (nearest first, the
    /// trips interleaved, so a sender's restart is found on its first frame).
    fn candidate(&self, received: u64, position: u32) -> Option<u64> {
        let bits = self.profile.freshness_bits();
        let trips = self.acceptance.trip_lookahead.saturating_add(1);
        let (k, j) = (position % trips, position / trips);
        let trip = trip_of(self.latest).checked_add(k)?;
        if trip > MAX_TRIP {
            return None;
        }
        let base = if k == 0 {
            self.latest
        } else {
            freshness(trip, 0)
        };
        let first = reconstruct(base, received, bits)?;
        let fv = if j == 0 {
            first
        } else if bits < 64 {
            first.checked_add(u64::from(j).checked_mul(1u64 << bits)?)?
        } else {
            return None;
        };
        let in_window = fv > self.latest && fv - self.latest <= self.acceptance.window_frames;
        (trip_of(fv) == trip && fv > self.latest && !in_window).then_some(fv)
    }
}

impl fmt::Debug for Verifier {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Verifier")
            .field("profile", &self.profile)
            .field("acceptance", &self.acceptance)
            .field("latest", &self.latest)
            .field("held", &self.held)
            .field("counters", &self.counters)
            .field("key", &"<redacted>")
            .finish()
    }
}

/// The SecOC reconstruction: the full value above `base` whose low `bits`
/// are `received` (the upper part of `base`, incremented when `received` is
/// not above `base`'s lower part). `None` past the largest value.
fn reconstruct(base: u64, received: u64, bits: u32) -> Option<u64> {
    if bits >= 64 {
        return Some(received);
    }
    let period = 1u64 << bits;
    let upper = base & !(period - 1);
    if received > base & (period - 1) {
        Some(upper | received)
    } else {
        upper.checked_add(period).map(|u| u | received)
    }
}

/// The largest value at or below `latest` whose low `bits` are `received`.
fn behind(latest: u64, received: u64, bits: u32) -> Option<u64> {
    if bits >= 64 {
        return (received <= latest).then_some(received);
    }
    let period = 1u64 << bits;
    let same = (latest & !(period - 1)) | received;
    if same <= latest {
        Some(same)
    } else {
        same.checked_sub(period)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    const RFC_KEY: &str = "2b7e151628aed2a6abf7158809cf4f3c";

    /// RFC 4493 section 4: AES-CMAC of the empty message and of 16, 40 and
    /// 64 bytes.
    #[test]
    fn an_offline_reader_finds_where_the_sender_stood_and_nothing_for_a_forgery() {
        let profile = SecuredMessage::new(0x0100, 21, 24, 64).unwrap();
        let key = [9u8; KEY_BYTES];
        let mut sender = Authenticator::new(profile, &key, 37);
        let mut out = [0u8; MAX_SECURED_BYTES];
        let data = [0x11u8; 21];
        for _ in 0..1000 {
            sender.authenticate(&data, &mut out).unwrap();
        }
        let n = sender.authenticate(&data, &mut out).unwrap();
        let mac = MacKey::new(profile, &key);
        assert_eq!(mac.locate(&out[..n], 1 << 20), Some(freshness(37, 1001)));
        assert!(mac.verifies_at(&out[..n], freshness(37, 1001)));
        assert!(!mac.verifies_at(&out[..n], freshness(36, 1001)));
        // A bound below the sender's trip finds nothing; so does a forgery.
        assert_eq!(mac.locate(&out[..n], 100), None);
        let mut forged = out;
        forged[25] ^= 1;
        assert_eq!(mac.locate(&forged[..n], 1 << 12), None);
        assert_eq!(
            MacKey::new(profile, &[8; KEY_BYTES]).locate(&out[..n], 1 << 12),
            None
        );
    }

    #[test]
    fn the_key_check_value_is_openssls_aes_of_a_zero_block() {
        // `head -c16 /dev/zero | openssl enc -aes-128-ecb -nopad -K
        // 000102030405060708090a0b0c0d0e0f | xxd -p -l3` prints c6a13b.
        let key: [u8; KEY_BYTES] = core::array::from_fn(|i| i as u8);
        assert_eq!(key_check_value(&key), [0xc6, 0xa1, 0x3b]);
    }

    #[test]
    fn rfc_4493_test_vectors() {
        let key: [u8; 16] = hex(RFC_KEY).try_into().unwrap();
        let message = hex(concat!(
            "6bc1bee22e409f96e93d7e117393172a",
            "ae2d8a571e03ac9c9eb76fac45af8e51",
            "30c81c46a35ce411e5fbc1191a0a52ef",
            "f69f2445df4f9b17ad2b417be66c3710"
        ));
        for (len, expected) in [
            (0, "bb1d6929e95937287fa37d129b756746"),
            (16, "070a16b46b4d4144f79bdd9dd04a287c"),
            (40, "dfa66747de9ae63030ca32611497c827"),
            (64, "51f0bebf7e3b9d92fc49741779363cfe"),
        ] {
            let mut mac = Keyed::new(&key).0;
            mac.update(&message[..len]);
            assert_eq!(
                mac.clone().finalize().into_bytes().as_slice(),
                hex(expected).as_slice(),
                "Mlen = {len}"
            );
            assert!(mac.verify_slice(&hex(expected)).is_ok());
        }
    }

    const KEY: [u8; 16] = *b"damper-ecu test!";

    fn pair(profile: SecuredMessage, trip: u32) -> (Authenticator, Verifier) {
        let acceptance = Acceptance::for_profile(&profile);
        (
            Authenticator::new(profile, &KEY, trip),
            Verifier::new(profile, &KEY, acceptance, freshness(trip, 0)),
        )
    }

    fn send(a: &mut Authenticator, data: &[u8]) -> Vec<u8> {
        let mut out = [0u8; MAX_SECURED_BYTES];
        let n = a.authenticate(data, &mut out).unwrap();
        out[..n].to_vec()
    }

    #[test]
    fn profile_1_on_a_classic_frame_and_the_mac_input() {
        let p = SecuredMessage::profile_1(0x0101, 4).unwrap();
        assert_eq!(p.secured_bytes(), 8);
        let mut a = Authenticator::new(p, &KEY, 3);
        let frame = send(&mut a, &[1, 2, 3, 4]);
        let fv = freshness(3, 1);
        assert_eq!(a.freshness(), fv);
        assert_eq!(&frame[..4], &[1, 2, 3, 4]);
        assert_eq!(frame[4], 1, "the FV's low byte");
        // MAC' = the first 3 bytes of CMAC(data id BE || payload || FV BE).
        let mut input = vec![0x01, 0x01, 1, 2, 3, 4];
        input.extend_from_slice(&fv.to_be_bytes());
        let mut mac = Keyed::new(&KEY).0;
        mac.update(&input);
        assert_eq!(&frame[5..8], &mac.finalize().into_bytes()[..3]);
    }

    #[test]
    fn profiles_out_of_range_are_refused() {
        assert_eq!(
            SecuredMessage::new(1, 4, 65, 24),
            Err(ProfileError::FreshnessBits(65))
        );
        assert_eq!(
            SecuredMessage::new(1, 4, 8, 20),
            Err(ProfileError::MacBits(20))
        );
        assert_eq!(
            SecuredMessage::new(1, 4, 8, 0),
            Err(ProfileError::MacBits(0))
        );
        assert_eq!(
            SecuredMessage::new(1, 4, 8, 136),
            Err(ProfileError::MacBits(136))
        );
        assert_eq!(
            SecuredMessage::new(1, 60, 8, 64),
            Err(ProfileError::TooLong(69))
        );
        // CAN FD: full-resolution data, 64-bit FV and 128-bit MAC in 64 bytes.
        assert_eq!(
            SecuredMessage::new(1, 40, 64, 128).unwrap().secured_bytes(),
            64
        );
    }

    #[test]
    fn round_trip_in_every_profile_shape() {
        for (fv_bits, mac_bits) in [(8, 24), (0, 32), (4, 28 + 4), (12, 64), (64, 128), (40, 8)] {
            let p = SecuredMessage::new(0x0200, 6, fv_bits, mac_bits).unwrap();
            let (mut a, mut v) = pair(p, 1);
            for k in 0..600u32 {
                let data = [k as u8, (k >> 8) as u8, 7, 7, 7, 7];
                let frame = send(&mut a, &data);
                assert_eq!(frame.len(), p.secured_bytes());
                assert_eq!(
                    v.verify(&frame),
                    Ok(&data[..]),
                    "{fv_bits}/{mac_bits} frame {k}"
                );
            }
            assert_eq!(v.latest(), freshness(1, 600));
            assert_eq!(v.counters().accepted, 600);
        }
    }

    #[test]
    fn a_replay_and_an_old_frame_are_rejected_as_freshness() {
        let p = SecuredMessage::profile_1(0x0101, 4).unwrap();
        let (mut a, mut v) = pair(p, 1);
        let frames: Vec<_> = (0..10u8).map(|k| send(&mut a, &[k; 4])).collect();
        for f in &frames {
            v.verify(f).unwrap();
        }
        assert_eq!(v.verify(&frames[9]), Err(Rejection::Freshness), "same FV");
        assert_eq!(v.verify(&frames[2]), Err(Rejection::Freshness), "old FV");
        assert_eq!(v.counters().freshness, 2);
        assert_eq!(v.latest(), freshness(1, 10));
        // 1000 frames later (1 s at 1 ms), a replay is still not accepted.
        for k in 0..1000u32 {
            v.verify(&send(&mut a, &k.to_le_bytes())).unwrap();
        }
        for f in &frames {
            assert!(v.verify(f).is_err());
        }
        assert_eq!(v.counters().accepted, 1010);
    }

    #[test]
    fn the_truncated_counter_wraps_and_lost_frames_within_the_window_are_fine() {
        let p = SecuredMessage::profile_1(0x0101, 4).unwrap();
        let (mut a, mut v) = pair(p, 1);
        for k in 0..250u32 {
            v.verify(&send(&mut a, &k.to_le_bytes())).unwrap();
        }
        // Frames 251..=299 lost: the next crosses the 8-bit wrap.
        for _ in 0..49 {
            send(&mut a, &[0; 4]);
        }
        let frame = send(&mut a, &[9; 4]);
        assert_eq!(frame[4], (300 % 256) as u8);
        assert_eq!(v.verify(&frame), Ok(&[9u8; 4][..]));
        assert_eq!(v.latest(), freshness(1, 300));
    }

    #[test]
    fn a_frame_too_far_ahead_is_held_and_needs_a_confirming_frame() {
        let p = SecuredMessage::profile_1(0x0101, 4).unwrap();
        let (mut a, mut v) = pair(p, 1);
        v.verify(&send(&mut a, &[1; 4])).unwrap();
        // 200 frames lost: more than the 128-frame window.
        for _ in 0..200 {
            send(&mut a, &[0; 4]);
        }
        assert_eq!(v.verify(&send(&mut a, &[2; 4])), Err(Rejection::Window));
        assert_eq!(v.latest(), freshness(1, 1), "not accepted");
        assert_eq!(v.verify(&send(&mut a, &[3; 4])), Ok(&[3u8; 4][..]));
        assert_eq!(v.latest(), freshness(1, 203));
        let c = v.counters();
        assert_eq!((c.window, c.resynchronised, c.accepted), (1, 1, 2));
    }

    #[test]
    fn a_lone_authentic_frame_far_ahead_is_never_accepted() {
        let p = SecuredMessage::profile_1(0x0101, 4).unwrap();
        let (mut a, mut v) = pair(p, 1);
        v.verify(&send(&mut a, &[1; 4])).unwrap();
        for _ in 0..300 {
            send(&mut a, &[0; 4]);
        }
        let ahead = send(&mut a, &[2; 4]);
        for _ in 0..5 {
            assert!(v.verify(&ahead).is_err());
        }
        assert_eq!(v.latest(), freshness(1, 1));
        assert_eq!(v.counters().accepted, 1);
    }

    #[test]
    fn a_flipped_bit_anywhere_is_rejected_and_counted() {
        let p = SecuredMessage::profile_1(0x0101, 4).unwrap();
        let (mut a, mut v) = pair(p, 1);
        v.verify(&send(&mut a, &[5; 4])).unwrap();
        let good = send(&mut a, &[6; 4]);
        for bit in 0..64 {
            let mut bad = good.clone();
            bad[bit / 8] ^= 0x80 >> (bit % 8);
            assert!(v.verify(&bad).is_err(), "bit {bit}");
        }
        let c = v.counters();
        // Payload and MAC bits: MAC. FV bits: the MAC under the flipped FV
        // fails too (no other candidate verifies).
        assert_eq!(c.mac, 64, "{c:?}");
        assert_eq!(c.accepted, 1);
        assert_eq!(v.verify(&good), Ok(&[6u8; 4][..]), "the frame itself");
        assert_eq!(
            v.verify(&good[..7]),
            Err(Rejection::Length {
                expected: 8,
                got: 7
            })
        );
        assert_eq!(v.counters().length, 1);
    }

    #[test]
    fn a_wrong_key_or_data_id_is_a_mac_failure() {
        let p = SecuredMessage::profile_1(0x0101, 4).unwrap();
        let mut a = Authenticator::new(p, b"another key 16 b", 1);
        let mut v = Verifier::new(p, &KEY, Acceptance::for_profile(&p), 0);
        assert_eq!(v.verify(&send(&mut a, &[1; 4])), Err(Rejection::Mac));
        let other = SecuredMessage::profile_1(0x0102, 4).unwrap();
        let mut a = Authenticator::new(other, &KEY, 1);
        assert_eq!(v.verify(&send(&mut a, &[1; 4])), Err(Rejection::Mac));
    }

    #[test]
    fn padding_bits_must_be_zero() {
        let p = SecuredMessage::new(0x0101, 4, 4, 24).unwrap();
        assert_eq!(p.secured_bytes(), 8);
        let (mut a, mut v) = pair(p, 1);
        let mut frame = send(&mut a, &[1; 4]);
        frame[7] |= 0x01;
        assert_eq!(v.verify(&frame), Err(Rejection::Mac));
        frame[7] &= !0x0F;
        assert_eq!(v.verify(&frame), Ok(&[1u8; 4][..]));
    }

    #[test]
    fn a_restarted_sender_is_followed_and_the_old_trip_stays_rejected() {
        let p = SecuredMessage::profile_1(0x0101, 4).unwrap();
        let (mut a, mut v) = pair(p, 1);
        let old: Vec<_> = (0..500u32)
            .map(|k| send(&mut a, &k.to_le_bytes()))
            .collect();
        for f in &old {
            v.verify(f).unwrap();
        }
        // The sender restarts: trip 2, counter from 1.
        let mut a = Authenticator::new(p, &KEY, next_trip(1).unwrap());
        assert_eq!(v.verify(&send(&mut a, &[1; 4])), Err(Rejection::Window));
        assert_eq!(v.verify(&send(&mut a, &[2; 4])), Ok(&[2u8; 4][..]));
        assert_eq!(v.latest(), freshness(2, 2));
        for f in &old {
            assert!(v.verify(f).is_err(), "a frame of the old trip");
        }
        for k in 0..10u8 {
            assert!(v.verify(&send(&mut a, &[k; 4])).is_ok());
        }
        assert_eq!(v.counters().resynchronised, 1);
    }

    #[test]
    fn a_receiver_without_state_follows_a_sender_on_its_second_frame() {
        let p = SecuredMessage::profile_1(0x0101, 4).unwrap();
        let mut a = Authenticator::new(p, &KEY, next_trip(0).unwrap());
        let mut v = Verifier::new(p, &KEY, Acceptance::for_profile(&p), 0);
        assert_eq!(v.verify(&send(&mut a, &[1; 4])), Err(Rejection::Window));
        assert_eq!(v.verify(&send(&mut a, &[2; 4])), Ok(&[2u8; 4][..]));
        assert_eq!(v.latest(), freshness(1, 2));
    }

    #[test]
    fn a_restarted_receiver_resumes_from_its_stored_state_without_replays() {
        let p = SecuredMessage::profile_1(0x0101, 4).unwrap();
        let (mut a, mut v) = pair(p, 1);
        let recorded: Vec<_> = (0..300u32)
            .map(|k| send(&mut a, &k.to_le_bytes()))
            .collect();
        for f in &recorded {
            v.verify(f).unwrap();
        }
        let stored = v.latest();
        drop(v);
        // The receiver is down for 2 s at 1 ms: the sender goes on.
        for _ in 0..2000 {
            send(&mut a, &[0; 4]);
        }
        let mut v = Verifier::new(
            p,
            &KEY,
            Acceptance::for_profile(&p),
            resume_floor(stored, true, 0),
        );
        for f in &recorded {
            assert!(v.verify(f).is_err(), "a replay after the restart");
        }
        let mut frames_to_resume = 0;
        loop {
            frames_to_resume += 1;
            let frame = send(&mut a, &[7; 4]);
            if v.verify(&frame).is_ok() {
                break;
            }
            assert!(frames_to_resume < 100, "no resynchronisation");
        }
        // Within the search: (2 + 1) trips · 32 candidates / 4 per frame, +1.
        assert!(frames_to_resume <= 25, "{frames_to_resume}");
        for f in &recorded {
            assert!(v.verify(f).is_err());
        }
        assert_eq!(v.counters().accepted, 1);
    }

    #[test]
    fn after_a_crash_the_floor_covers_frames_accepted_since_the_last_store() {
        let p = SecuredMessage::profile_1(0x0101, 4).unwrap();
        let (mut a, mut v) = pair(p, 1);
        for k in 0..100u32 {
            v.verify(&send(&mut a, &k.to_le_bytes())).unwrap();
        }
        let stored = v.latest();
        // Accepted after the store, then a crash.
        let unstored: Vec<_> = (0..50u32).map(|k| send(&mut a, &k.to_le_bytes())).collect();
        for f in &unstored {
            v.verify(f).unwrap();
        }
        let floor = resume_floor(stored, false, 1000);
        assert_eq!(floor, freshness(1, 1100));
        let mut v = Verifier::new(p, &KEY, Acceptance::for_profile(&p), floor);
        for f in &unstored {
            assert!(v.verify(f).is_err());
        }
        assert_eq!(v.counters().accepted, 0);
        // The live sender is followed once it is past the floor.
        for _ in 0..1000 {
            send(&mut a, &[0; 4]);
        }
        let mut accepted = false;
        for _ in 0..30 {
            accepted |= v.verify(&send(&mut a, &[1; 4])).is_ok();
        }
        assert!(accepted);
    }

    #[test]
    fn a_restart_of_both_ends_resynchronises_on_the_new_trip() {
        let p = SecuredMessage::profile_1(0x0101, 4).unwrap();
        let (mut a, mut v) = pair(p, 4);
        for k in 0..50u32 {
            v.verify(&send(&mut a, &k.to_le_bytes())).unwrap();
        }
        let stored = v.latest();
        // Both restart; the sender has sent 1500 frames of trip 5 when the
        // receiver comes back.
        let mut a = Authenticator::new(p, &KEY, 5);
        for _ in 0..1500 {
            send(&mut a, &[0; 4]);
        }
        let mut v = Verifier::new(p, &KEY, Acceptance::for_profile(&p), stored);
        let resumed = (0..30).position(|_| v.verify(&send(&mut a, &[1; 4])).is_ok());
        assert!(resumed.is_some_and(|n| n <= 25), "{resumed:?}");
        assert_eq!(trip_of(v.latest()), 5);
    }

    #[test]
    fn forged_frames_cost_a_bounded_number_of_checks_and_move_nothing() {
        let p = SecuredMessage::profile_1(0x0101, 4).unwrap();
        let (mut a, mut v) = pair(p, 1);
        v.verify(&send(&mut a, &[1; 4])).unwrap();
        for k in 0..5000u32 {
            let mut forged = [0u8; 8];
            forged[..4].copy_from_slice(&k.to_le_bytes());
            forged[4] = (k % 256) as u8;
            forged[5..].copy_from_slice(&(k.wrapping_mul(2654435761)).to_be_bytes()[..3]);
            let _ = v.verify(&forged);
        }
        assert_eq!(v.latest(), freshness(1, 1));
        assert_eq!(v.counters().accepted, 1);
        assert!(v.counters().mac >= 4990, "{:?}", v.counters());
        assert_eq!(v.verify(&send(&mut a, &[2; 4])), Ok(&[2u8; 4][..]));
    }

    #[test]
    fn the_sender_refuses_wrong_lengths_and_an_exhausted_counter() {
        let p = SecuredMessage::profile_1(0x0101, 4).unwrap();
        let mut a = Authenticator::new(p, &KEY, 1);
        let mut out = [0u8; 8];
        assert!(matches!(
            a.authenticate(&[0; 3], &mut out),
            Err(AuthenticateError::Length { .. })
        ));
        assert!(matches!(
            a.authenticate(&[0; 4], &mut out[..7]),
            Err(AuthenticateError::Output { .. })
        ));
        a.freshness = freshness(1, MAX_COUNTER);
        assert_eq!(
            a.authenticate(&[0; 4], &mut out),
            Err(AuthenticateError::Exhausted(FreshnessExhausted))
        );
        assert_eq!(next_trip(MAX_TRIP), Err(FreshnessExhausted));
        assert_eq!(next_trip(0), Ok(1));
    }

    #[test]
    fn debug_output_names_no_key() {
        let p = SecuredMessage::profile_1(0x0101, 4).unwrap();
        let (a, v) = pair(p, 1);
        for text in [format!("{a:?}"), format!("{v:?}")] {
            assert!(text.contains("<redacted>"), "{text}");
            assert!(!text.contains("damper"), "{text}");
            assert!(!text.contains("100, 97"), "{text}");
        }
    }

    #[test]
    fn reconstruction_follows_the_secoc_rule() {
        // Latest 0x1_23: received 0x24 > 0x23 keeps the upper part; 0x23 and
        // below increment it.
        assert_eq!(reconstruct(0x123, 0x24, 8), Some(0x124));
        assert_eq!(reconstruct(0x123, 0x23, 8), Some(0x223));
        assert_eq!(reconstruct(0x123, 0x05, 8), Some(0x205));
        assert_eq!(reconstruct(0x123, 0, 0), Some(0x124));
        assert_eq!(reconstruct(0x123, 0x77, 64), Some(0x77));
        assert_eq!(behind(0x123, 0x23, 8), Some(0x123));
        assert_eq!(behind(0x123, 0x24, 8), Some(0x024));
        assert_eq!(behind(0x12, 0x24, 8), None);
        assert_eq!(reconstruct(u64::MAX, 0x05, 8), None);
    }
}
