//! The SecOC layer between the bus and a core: what AUTOSAR puts between
//! the PDU router and the CAN interface. A received frame on a secured id is
//! verified and handed on as its authentic payload, or dropped and counted;
//! a frame sent on a secured id is authenticated on its way out. Frames on
//! other ids pass unchanged, so one layer serves a bus where some messages
//! are secured and some are not.
//!
//! The daemon's core ([`crate::core::ecu::Ecu`]) and the emulator's drivers
//! never see a secured payload: their layouts describe the authentic
//! payload (the DBC message's signals, counter and CRC, in its first bytes),
//! and this layer adds or checks the freshness value and MAC after it. A
//! frame that fails is, for the core, a frame that never came: the corner's
//! timeout and fail-safe apply as for silence.
//!
//! No I/O, no clock, no allocation per frame.

use crate::core::contract::{Frame, MAX_PAYLOAD};
use crate::core::secoc::{AuthenticateError, Authenticator, Rejection, Verifier, VerifyCounters};

/// A secured message this layer receives.
#[derive(Debug)]
struct Received {
    id: u32,
    verifier: Verifier,
}

/// A secured message this layer sends.
#[derive(Debug)]
struct Sent {
    id: u32,
    authenticator: Authenticator,
    counters: SendCounters,
}

/// Frames a sender authenticated, and the ones it could not.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct SendCounters {
    /// Frames authenticated and handed on.
    pub authenticated: u64,
    /// Frames dropped: not the message's authentic length, or the freshness
    /// counter exhausted (a new key is needed).
    pub refused: u64,
}

/// One secured message's counters, for the logs and the run summary.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct MessageCounters {
    /// CAN identifier.
    pub id: u32,
    /// The SecOC data id.
    pub data_id: u16,
    /// The latest freshness value: accepted (received) or used (sent).
    pub freshness: u64,
    /// Received frames by outcome (`None` for a message this side sends).
    pub received: Option<VerifyCounters>,
    /// Sent frames (`None` for a message this side receives).
    pub sent: Option<SendCounters>,
}

/// The secured messages of one end of the bus: those it verifies and those
/// it authenticates. [`SecuredBus::plain`] secures nothing.
#[derive(Debug, Default)]
pub struct SecuredBus {
    received: Vec<Received>,
    sent: Vec<Sent>,
    /// Secured ids this end has no key for: nothing is accepted on them and
    /// nothing sent (never passed plain).
    refused: Vec<u32>,
    /// The highest freshness value seen per data id over the process's run,
    /// also of messages a reload removed: a data id that comes back goes
    /// on from it, so no value is used or accepted twice.
    high_water: Vec<(u16, u64)>,
}

impl SecuredBus {
    /// A layer that secures nothing: every frame passes as it is.
    pub fn plain() -> Self {
        SecuredBus::default()
    }

    /// Whether no message is secured.
    pub fn is_plain(&self) -> bool {
        self.received.is_empty() && self.sent.is_empty() && self.refused.is_empty()
    }

    /// Frames of `id` are neither accepted nor sent: a secured message
    /// whose key is missing.
    pub fn refuse(mut self, id: u32) -> Self {
        self.received.retain(|r| r.id != id);
        self.sent.retain(|s| s.id != id);
        if !self.refused.contains(&id) {
            self.refused.push(id);
        }
        self
    }

    /// Verifies frames of `id` with `verifier`.
    pub fn receive(mut self, id: u32, verifier: Verifier) -> Self {
        self.received.retain(|r| r.id != id);
        self.received.push(Received { id, verifier });
        self
    }

    /// Authenticates frames of `id` with `authenticator`.
    pub fn send(mut self, id: u32, authenticator: Authenticator) -> Self {
        self.sent.retain(|s| s.id != id);
        self.sent.push(Sent {
            id,
            authenticator,
            counters: SendCounters::default(),
        });
        self
    }

    /// Whether frames of `id` are verified here.
    pub fn verifies(&self, id: u32) -> bool {
        self.received.iter().any(|r| r.id == id)
    }

    /// Whether frames of `id` are authenticated here (or refused: a
    /// secured id without its key).
    pub fn authenticates(&self, id: u32) -> bool {
        self.sent.iter().any(|s| s.id == id) || self.refused.contains(&id)
    }

    /// A received frame: its authentic payload if `id` is secured and the
    /// frame verifies, the frame as it is if `id` is not secured, or why it
    /// was rejected (counted per reason).
    pub fn open<'a>(&mut self, id: u32, data: &'a [u8]) -> Result<&'a [u8], Rejection> {
        match self.received.iter_mut().find(|r| r.id == id) {
            Some(r) => r.verifier.verify(data),
            None if self.refused.contains(&id) => Err(Rejection::Mac),
            None => Ok(data),
        }
    }

    /// A frame to send: authenticated if its id is secured (its payload is
    /// the message's authentic payload), else as it is. A frame that cannot
    /// be authenticated is never sent unauthenticated: it is refused
    /// (counted).
    pub fn seal(&mut self, frame: &Frame) -> Result<Frame, AuthenticateError> {
        let Some(s) = self.sent.iter_mut().find(|s| s.id == frame.id()) else {
            if self.refused.contains(&frame.id()) {
                return Err(AuthenticateError::NoKey);
            }
            return Ok(*frame);
        };
        let mut out = [0u8; MAX_PAYLOAD];
        match s.authenticator.authenticate(frame.payload(), &mut out) {
            Ok(len) => {
                s.counters.authenticated += 1;
                Ok(Frame::from_buffer(frame.id(), out, len as u8))
            }
            Err(e) => {
                s.counters.refused += 1;
                Err(e)
            }
        }
    }

    /// Takes over the state of the data ids `old` secured too (a reload),
    /// whatever CAN id they are on now: receivers keep their latest
    /// accepted value and counters, senders their freshness value and
    /// counters; keys and profiles are this layer's own. A data id `old`
    /// had at any time in the run (a reload may have removed it) goes on
    /// from its highest value.
    pub fn continue_from(&mut self, old: &SecuredBus) {
        let mut high_water = old.high_water.clone();
        let mut raise =
            |data_id: u16, value: u64| match high_water.iter_mut().find(|h| h.0 == data_id) {
                Some(h) => h.1 = h.1.max(value),
                None => high_water.push((data_id, value)),
            };
        for o in &old.received {
            raise(o.verifier.profile().data_id(), o.verifier.latest());
        }
        for o in &old.sent {
            raise(
                o.authenticator.profile().data_id(),
                o.authenticator.freshness(),
            );
        }
        for new in self.received.iter_mut() {
            let data_id = new.verifier.profile().data_id();
            match old
                .received
                .iter()
                .find(|o| o.verifier.profile().data_id() == data_id)
            {
                Some(o) => new.verifier.continue_from(&o.verifier),
                None => {
                    if let Some(&(_, value)) = high_water.iter().find(|h| h.0 == data_id) {
                        new.verifier.raise_latest(value);
                    }
                }
            }
        }
        for new in self.sent.iter_mut() {
            let data_id = new.authenticator.profile().data_id();
            if let Some(o) = old
                .sent
                .iter()
                .find(|o| o.authenticator.profile().data_id() == data_id)
            {
                new.counters = o.counters;
            }
            if let Some(&(_, value)) = high_water.iter().find(|h| h.0 == data_id) {
                new.authenticator.raise_freshness(value);
            }
        }
        self.high_water = high_water;
    }

    /// The latest accepted freshness value of every received data id: what
    /// the freshness state stores.
    pub fn latest_accepted(&self) -> impl Iterator<Item = (u16, u64)> + '_ {
        self.received
            .iter()
            .map(|r| (r.verifier.profile().data_id(), r.verifier.latest()))
    }

    /// Every secured message's counters, received ones first.
    pub fn counters(&self) -> Vec<MessageCounters> {
        let received = self.received.iter().map(|r| MessageCounters {
            id: r.id,
            data_id: r.verifier.profile().data_id(),
            freshness: r.verifier.latest(),
            received: Some(r.verifier.counters()),
            sent: None,
        });
        let sent = self.sent.iter().map(|s| MessageCounters {
            id: s.id,
            data_id: s.authenticator.profile().data_id(),
            freshness: s.authenticator.freshness(),
            received: None,
            sent: Some(s.counters),
        });
        received.chain(sent).collect()
    }

    /// Frames rejected so far on every received message, by reason summed.
    pub fn rejected(&self) -> u64 {
        self.received
            .iter()
            .map(|r| {
                let c = r.verifier.counters();
                c.length + c.mac + c.freshness + c.window
            })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::secoc::{Acceptance, SecuredMessage};

    const KEY: [u8; 16] = [7; 16];

    fn pair(data_id: u16) -> (SecuredBus, SecuredBus) {
        let profile = SecuredMessage::new(data_id, 4, 8, 24).unwrap();
        let sender = SecuredBus::plain().send(0x110, Authenticator::new(profile, &KEY, 1));
        let receiver = SecuredBus::plain().receive(
            0x110,
            // Where a receiver stands once it has followed the sender's trip.
            Verifier::new(
                profile,
                &KEY,
                Acceptance::for_profile(&profile),
                crate::core::secoc::freshness(1, 0),
            ),
        );
        (sender, receiver)
    }

    #[test]
    fn a_sealed_frame_opens_as_its_authentic_payload_and_plain_ids_pass() {
        let (mut sender, mut receiver) = pair(0x42);
        let frame = Frame::new(0x110, &[1, 2, 3, 4]).unwrap();
        let sealed = sender.seal(&frame).unwrap();
        assert_eq!(sealed.len(), 8);
        assert_eq!(&sealed[..4], &[1, 2, 3, 4]);
        assert_eq!(receiver.open(0x110, &sealed).unwrap(), &[1, 2, 3, 4]);
        // Not secured: unchanged both ways.
        let other = Frame::new(0x200, &[9; 8]).unwrap();
        assert_eq!(sender.seal(&other).unwrap(), other);
        assert_eq!(receiver.open(0x200, &other).unwrap(), &other[..]);
        // A replay of the sealed frame, and the frame as it was before
        // sealing (correct CRC and counter but no MAC), are refused.
        assert_eq!(receiver.open(0x110, &sealed), Err(Rejection::Freshness));
        assert!(receiver.open(0x110, &frame).is_err());
        assert_eq!(receiver.rejected(), 2);
        let c = receiver.counters();
        assert_eq!(c[0].received.unwrap().accepted, 1);
        assert_eq!(c[0].received.unwrap().freshness, 1);
        assert_eq!(sender.counters()[0].sent.unwrap().authenticated, 1);
    }

    #[test]
    fn a_frame_of_the_wrong_length_is_refused_not_sent_plain() {
        let (mut sender, _) = pair(0x42);
        let long = Frame::new(0x110, &[1, 2, 3, 4, 5]).unwrap();
        assert!(matches!(
            sender.seal(&long),
            Err(AuthenticateError::Length {
                expected: 4,
                got: 5
            })
        ));
        assert_eq!(sender.counters()[0].sent.unwrap().refused, 1);
    }

    #[test]
    fn a_reload_carries_the_freshness_on_so_no_value_is_used_twice() {
        let (mut sender, mut receiver) = pair(0x42);
        let frame = Frame::new(0x110, &[1, 2, 3, 4]).unwrap();
        let first = sender.seal(&frame).unwrap();
        receiver.open(0x110, &first).unwrap();
        // Rebuilt as a reload does (same trip, new key objects): the sender
        // goes on from its value, the receiver refuses the old frame still.
        let (mut sender2, mut receiver2) = pair(0x42);
        sender2.continue_from(&sender);
        receiver2.continue_from(&receiver);
        assert_eq!(receiver2.open(0x110, &first), Err(Rejection::Freshness));
        let second = sender2.seal(&frame).unwrap();
        assert_ne!(first, second);
        assert!(receiver2.open(0x110, &second).is_ok());
        assert_eq!(
            receiver2.latest_accepted().collect::<Vec<_>>(),
            vec![(0x42, crate::core::secoc::freshness(1, 2))]
        );
        // Another data id starts afresh.
        let (mut other, _) = pair(0x43);
        other.continue_from(&sender);
        assert_eq!(
            other.counters()[0].freshness,
            crate::core::secoc::freshness(1, 0)
        );
    }

    #[test]
    fn a_secured_id_without_its_key_passes_nothing_either_way() {
        let mut bus = SecuredBus::plain().refuse(0x110);
        assert!(!bus.is_plain());
        assert!(bus.authenticates(0x110));
        let frame = Frame::new(0x110, &[1, 2, 3, 4]).unwrap();
        assert_eq!(bus.seal(&frame), Err(AuthenticateError::NoKey));
        assert_eq!(bus.open(0x110, &frame), Err(Rejection::Mac));
        assert_eq!(
            bus.seal(&Frame::new(0x200, &[1]).unwrap()).unwrap().id(),
            0x200
        );
    }

    #[test]
    fn a_data_id_a_reload_moves_or_removes_and_brings_back_goes_on_from_its_highest_value() {
        let profile = SecuredMessage::new(0x42, 4, 8, 24).unwrap();
        let frame = |id| Frame::new(id, &[1, 2, 3, 4]).unwrap();
        let mut first = SecuredBus::plain().send(0x110, Authenticator::new(profile, &KEY, 1));
        for _ in 0..5 {
            first.seal(&frame(0x110)).unwrap();
        }
        // Reload 1: the data id moves to another CAN id.
        let mut moved = SecuredBus::plain().send(0x111, Authenticator::new(profile, &KEY, 1));
        moved.continue_from(&first);
        assert_eq!(
            moved.counters()[0].freshness,
            crate::core::secoc::freshness(1, 5)
        );
        moved.seal(&frame(0x111)).unwrap();
        // Reload 2: gone; reload 3: back. It goes on from 6, not from 0.
        let mut gone = SecuredBus::plain();
        gone.continue_from(&moved);
        let mut back = SecuredBus::plain().send(0x110, Authenticator::new(profile, &KEY, 1));
        back.continue_from(&gone);
        assert_eq!(
            back.counters()[0].freshness,
            crate::core::secoc::freshness(1, 6)
        );
        // A receiver of a data id that comes back refuses what it had
        // accepted before.
        let mut receiver = SecuredBus::plain().receive(
            0x110,
            Verifier::new(
                profile,
                &KEY,
                Acceptance::for_profile(&profile),
                crate::core::secoc::freshness(1, 0),
            ),
        );
        let (mut sender, _) = pair(0x42);
        let sealed = sender.seal(&frame(0x110)).unwrap();
        receiver.open(0x110, &sealed).unwrap();
        let mut none = SecuredBus::plain();
        none.continue_from(&receiver);
        let mut again = SecuredBus::plain().receive(
            0x110,
            Verifier::new(
                profile,
                &KEY,
                Acceptance::for_profile(&profile),
                crate::core::secoc::freshness(1, 0),
            ),
        );
        again.continue_from(&none);
        assert_eq!(again.open(0x110, &sealed), Err(Rejection::Freshness));
    }
}
