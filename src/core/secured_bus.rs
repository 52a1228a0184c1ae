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
}

impl SecuredBus {
    /// A layer that secures nothing: every frame passes as it is.
    pub fn plain() -> Self {
        SecuredBus::default()
    }

    /// Whether no message is secured.
    pub fn is_plain(&self) -> bool {
        self.received.is_empty() && self.sent.is_empty()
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

    /// Whether frames of `id` are authenticated here.
    pub fn authenticates(&self, id: u32) -> bool {
        self.sent.iter().any(|s| s.id == id)
    }

    /// A received frame: its authentic payload if `id` is secured and the
    /// frame verifies, the frame as it is if `id` is not secured, or why it
    /// was rejected (counted per reason).
    pub fn open<'a>(&mut self, id: u32, data: &'a [u8]) -> Result<&'a [u8], Rejection> {
        match self.received.iter_mut().find(|r| r.id == id) {
            Some(r) => r.verifier.verify(data),
            None => Ok(data),
        }
    }

    /// A frame to send: authenticated if its id is secured (its payload is
    /// the message's authentic payload), else as it is. A frame that cannot
    /// be authenticated is never sent unauthenticated: it is refused
    /// (counted).
    pub fn seal(&mut self, frame: &Frame) -> Result<Frame, AuthenticateError> {
        let Some(s) = self.sent.iter_mut().find(|s| s.id == frame.id()) else {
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

    /// Takes over the state of the messages `old` secured too (a reload):
    /// receivers keep their latest accepted value and counters, senders
    /// their freshness value and counters; keys and profiles are this
    /// layer's own.
    pub fn continue_from(&mut self, old: &SecuredBus) {
        for new in self.received.iter_mut() {
            if let Some(o) = old.received.iter().find(|o| o.id == new.id) {
                new.verifier.continue_from(&o.verifier);
            }
        }
        for new in self.sent.iter_mut() {
            if let Some(o) = old.sent.iter().find(|o| o.id == new.id) {
                new.authenticator.continue_from(&o.authenticator);
                if o.authenticator.profile().data_id() == new.authenticator.profile().data_id() {
                    new.counters = o.counters;
                }
            }
        }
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
}
