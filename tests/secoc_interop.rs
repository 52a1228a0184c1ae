//! An independent check of the authenticated frames: Python's
//! `cryptography` package (OpenSSL's AES-CMAC) recomputes the MAC of frames
//! our `Authenticator` secured, and secures frames that our `Verifier` must
//! accept, for AUTOSAR profile 1 on a classic frame, a CAN FD profile with
//! a 64-bit freshness value and a full MAC, and a 4-bit freshness value
//! that puts the MAC off byte boundaries. Skipped, with a message, only when
//! python3 or its `cryptography` package is missing.

use damper_ecu::core::secoc::{
    freshness, Acceptance, Authenticator, Rejection, SecuredMessage, Verifier, MAX_SECURED_BYTES,
};
use std::io::Write;
use std::process::{Command, Stdio};

const KEY: [u8; 16] = [
    0x2b, 0x7e, 0x15, 0x16, 0x28, 0xae, 0xd2, 0xa6, 0xab, 0xf7, 0x15, 0x88, 0x09, 0xcf, 0x4f, 0x3c,
];

/// The wire format written once more, from the documentation, in Python
/// (`scripts/secoc-peer.py`, which the vcan tests use too).
const PEER: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/secoc-peer.py");

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

/// Runs the peer on `input` lines; `None` when python3 or cryptography is
/// missing.
fn peer(profile: &SecuredMessage, input: &str) -> Option<Vec<String>> {
    let probe = Command::new("python3")
        .args(["-c", "import cryptography.hazmat.primitives.cmac"])
        .output();
    match probe {
        Ok(out) if out.status.success() => {}
        _ => {
            eprintln!(
                "SKIPPED: secoc_interop needs python3 with the `cryptography` package \
                 (apt-get install python3-cryptography)"
            );
            return None;
        }
    }
    let mut child = Command::new("python3")
        .args([PEER, &hex(&KEY)])
        .args([
            profile.data_id().to_string(),
            profile.freshness_bits().to_string(),
            profile.mac_bits().to_string(),
            profile.authentic_bytes().to_string(),
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("python3 runs");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "the Python peer failed");
    Some(
        String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(str::to_string)
            .collect(),
    )
}

fn profiles() -> [SecuredMessage; 3] {
    [
        SecuredMessage::profile_1(0x0101, 4).unwrap(),
        SecuredMessage::new(0x0300, 24, 64, 128).unwrap(),
        SecuredMessage::new(0x0202, 3, 4, 32).unwrap(),
    ]
}

fn data(profile: &SecuredMessage, k: u32) -> Vec<u8> {
    (0..profile.authentic_bytes())
        .map(|i| (k as usize * 31 + i * 7) as u8)
        .collect()
}

#[test]
fn frames_we_secure_verify_with_python_cryptography() {
    for profile in profiles() {
        let mut sender = Authenticator::new(profile, &KEY, 3);
        let mut input = String::new();
        // Across a wrap of the 8-bit and the 4-bit truncated counter.
        for k in 0..300u32 {
            let mut out = [0u8; MAX_SECURED_BYTES];
            let n = sender.authenticate(&data(&profile, k), &mut out).unwrap();
            input += &format!("check {:x} {}\n", sender.freshness(), hex(&out[..n]));
        }
        let Some(lines) = peer(&profile, &input) else {
            return;
        };
        assert_eq!(lines.len(), 300);
        for (k, line) in lines.iter().enumerate() {
            assert_eq!(line, "ok", "{profile:?}: frame {k}");
        }
    }
}

#[test]
fn frames_python_cryptography_secures_are_accepted_once() {
    for profile in profiles() {
        let mut input = String::new();
        for counter in 1..=300u64 {
            let k = counter as u32;
            input += &format!(
                "make {:x} {}\n",
                freshness(3, counter),
                hex(&data(&profile, k))
            );
        }
        let Some(lines) = peer(&profile, &input) else {
            return;
        };
        let frames: Vec<Vec<u8>> = lines.iter().map(|l| unhex(l)).collect();
        let mut receiver = Verifier::new(
            profile,
            &KEY,
            Acceptance::for_profile(&profile),
            freshness(3, 0),
        );
        for (k, frame) in frames.iter().enumerate() {
            let expected = data(&profile, k as u32 + 1);
            assert_eq!(
                receiver.verify(frame),
                Ok(&expected[..]),
                "{profile:?}: frame {k}"
            );
        }
        assert_eq!(receiver.latest(), freshness(3, 300));
        assert_eq!(receiver.verify(&frames[299]), Err(Rejection::Freshness));
        let mut flipped = frames[10].clone();
        flipped[0] ^= 1;
        assert!(receiver.verify(&flipped).is_err());
        assert_eq!(receiver.counters().accepted, 300);
    }
}
