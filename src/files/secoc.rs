//! The `[secoc]` section of the daemon's configuration: which messages are
//! authenticated, how (data id, truncated freshness and MAC lengths, key
//! name), where the keys and the freshness state are; and the layer
//! ([`SecuredBus`]) each end of the bus builds from it.
//!
//! ```toml
//! [secoc]
//! key_credential = "damper-ecu.key"          # or key_file = "/path/to/keys"
//! state_file = "/var/lib/damper-ecu/freshness"
//! store_interval_ms = 1000
//!
//! [[secoc.message]]
//! message = "LVDT_ALL"
//! data_id = 0x0100
//! freshness_bits = 24
//! mac_bits = 64
//! key = "lvdt"
//! key_check = "8b3e4f"                      # optional: AES(key, 0^128)[0..3]
//! ```
//!
//! A secured message's DBC length is its length on the wire; its signals
//! (counter and CRC among them) lie in the first bytes, the authentic
//! payload, and the truncated freshness value and MAC fill the rest. The
//! layouts the core runs with are cut to the authentic payload, so the
//! CRC covers what it always covered, inside the authentication (AUTOSAR's
//! E2E inside SecOC).
//!
//! Keys are never in this file: it names them, and the key file (a path, or
//! a systemd credential) holds them ([`crate::files::key`]).

use crate::core::secoc::{
    key_check_value, Acceptance, Authenticator, SecuredMessage, Verifier, KEY_CHECK_BYTES,
};
use crate::core::secured_bus::SecuredBus;
use crate::files::dbc::Database;
use crate::files::error::{FileError, FileErrorKind};
use crate::files::freshness::FreshnessState;
use crate::files::key::KeyRing;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::time::Duration;
use toml::Spanned;

/// `[secoc]` as written.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SecocTable {
    /// The key file, by path (relative to the config's directory).
    #[serde(default)]
    pub key_file: Option<Spanned<PathBuf>>,
    /// The key file as a systemd credential (`LoadCredential=NAME:...`):
    /// `$CREDENTIALS_DIRECTORY/NAME`.
    #[serde(default)]
    pub key_credential: Option<Spanned<String>>,
    /// The daemon's freshness state (its trip counter and the latest
    /// accepted values), relative to the config's directory; default
    /// `$STATE_DIRECTORY/freshness` (systemd's `StateDirectory=`).
    #[serde(default)]
    pub state_file: Option<Spanned<PathBuf>>,
    /// How often the latest accepted values are stored while running, ms.
    #[serde(default = "default_store_interval")]
    pub store_interval_ms: Spanned<f64>,
    /// `[[secoc.message]]`: one entry per secured message.
    #[serde(default)]
    pub message: Vec<SecuredEntry>,
}

fn default_store_interval() -> Spanned<f64> {
    crate::files::config::unwritten(1000.0)
}

/// One `[[secoc.message]]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SecuredEntry {
    /// The DBC message.
    pub message: Spanned<String>,
    /// The SecOC data id in the MAC input (0..=0xFFFF), unique per message.
    pub data_id: Spanned<i64>,
    /// Bits of the truncated freshness value on the wire (0..=64).
    pub freshness_bits: Spanned<u32>,
    /// Bits of the truncated MAC on the wire (8..=128, whole bytes).
    pub mac_bits: Spanned<u32>,
    /// The key's name in the key file.
    pub key: Spanned<String>,
    /// The key's check value, 6 hexadecimal digits: a key file holding
    /// another key under this name is refused at start-up.
    #[serde(default)]
    pub key_check: Option<Spanned<String>>,
}

/// Where the keys are read from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum KeySource {
    /// A file by path.
    File(PathBuf),
    /// A systemd credential of this name.
    Credential(String),
}

impl KeySource {
    /// The key file's path (a credential resolved in
    /// `$CREDENTIALS_DIRECTORY`).
    pub fn path(&self) -> Result<PathBuf, FileError> {
        match self {
            KeySource::File(path) => Ok(path.clone()),
            KeySource::Credential(name) => crate::files::key::credential_path(name),
        }
    }
}

/// Which end of the bus sends a secured message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SentBy {
    /// An LVDT message: the sensor nodes send it, the daemon verifies it.
    Lvdt,
    /// A command or status message: the daemon sends it, the drivers verify.
    Ecu,
}

/// One secured message, resolved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SecuredMessageSettings {
    /// The DBC name.
    pub name: String,
    /// CAN identifier.
    pub id: u32,
    /// Data id, lengths.
    pub profile: SecuredMessage,
    /// The key's name in the key file.
    pub key: String,
    /// The key's check value, if the config gives one.
    pub key_check: Option<[u8; KEY_CHECK_BYTES]>,
    /// Who sends it.
    pub sent_by: SentBy,
    /// The config line of its entry, for errors found once keys are read.
    pub line: Option<usize>,
}

/// `[secoc]`, resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct SecocSettings {
    /// The config file (named in errors about keys).
    pub config: PathBuf,
    /// The key file.
    pub keys: KeySource,
    /// The daemon's freshness state; `None`: `$STATE_DIRECTORY/freshness`.
    pub state_file: Option<PathBuf>,
    /// Period of the stores of the latest accepted values while running.
    pub store_interval: Duration,
    /// Frames a receiver skips after a restart that was not clean
    /// (two store intervals at the control period): frames accepted after
    /// the last store are never accepted again.
    pub crash_margin_frames: u64,
    /// The secured messages.
    pub messages: Vec<SecuredMessageSettings>,
}

/// Which end of the bus a [`SecuredBus`] is built for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    /// The daemon: verifies LVDT messages, authenticates what it sends.
    Ecu,
    /// The LVDT nodes and damper drivers (the emulator): authenticates LVDT
    /// messages, verifies commands and status.
    Vehicle,
}

/// What the checks of `[secoc]` need from the rest of the configuration.
pub(crate) struct Contract<'a> {
    pub db: &'a Database,
    /// The LVDT message ids of the corners.
    pub lvdt_ids: Vec<u32>,
    /// The command and status message ids.
    pub ecu_ids: Vec<u32>,
    /// The control period.
    pub period: Duration,
}

impl SecocSettings {
    /// The authentic length of message `id` if it is secured.
    pub fn authentic_bytes(&self, id: u32) -> Option<usize> {
        self.messages
            .iter()
            .find(|m| m.id == id)
            .map(|m| m.profile.authentic_bytes())
    }

    /// The freshness state's path: `state_file`, or `freshness` in the
    /// service's `$STATE_DIRECTORY`.
    pub fn state_path(&self) -> Result<PathBuf, FileError> {
        if let Some(path) = &self.state_file {
            return Ok(path.clone());
        }
        match std::env::var_os("STATE_DIRECTORY") {
            // systemd may list several directories, separated by ':'.
            Some(dirs) if !dirs.is_empty() => {
                let dirs = dirs.to_string_lossy().into_owned();
                let first = dirs.split(':').next().unwrap_or_default();
                Ok(Path::new(first).join("freshness"))
            }
            _ => Err(FileError::new(
                &self.config,
                None,
                Some("secoc.state_file"),
                "no state_file, and $STATE_DIRECTORY is not set (the service's StateDirectory=): give state_file",
            )
            .with_kind(FileErrorKind::Missing)),
        }
    }

    /// Reads the key file and checks that it holds every named key, each
    /// matching its `key_check`; the errors name the files, the line and
    /// the key's name, never key material.
    pub fn load_keys(&self) -> Result<KeyRing, FileError> {
        self.load_keys_from(&self.keys.path()?)
    }

    /// [`SecocSettings::load_keys`] from the key file at `path` (a tool's
    /// `--keys`, on a laptop rather than the gateway).
    pub fn load_keys_from(&self, path: &Path) -> Result<KeyRing, FileError> {
        let path = path.to_path_buf();
        let ring = KeyRing::load(&path)?;
        for m in &self.messages {
            let key = ring.require(&path, &m.key)?;
            if let Some(expected) = m.key_check {
                let got = key_check_value(key.bytes());
                if got != expected {
                    return Err(FileError::new(
                        &self.config,
                        m.line,
                        Some("secoc.message.key_check"),
                        format!(
                            "key `{}` in {} has check value {}, the config expects {}: the key file holds another key than the one provisioned for {}",
                            m.key,
                            path.display(),
                            hex(&got),
                            hex(&expected),
                            m.name
                        ),
                    )
                    .with_kind(FileErrorKind::Invalid));
                }
            }
        }
        Ok(ring)
    }

    /// The layer of `end`: a verifier for every message the other end
    /// sends, resuming from `state` (the latest accepted value stored, a
    /// margin further on after a crash), and an authenticator in `state`'s
    /// trip for every message this end sends. `keys` holds every key named
    /// (from [`SecocSettings::load_keys`]); a message whose key it lacks is
    /// never left unsecured: it gets a receiver that accepts nothing and a
    /// sender that sends nothing (a key that is all zeros would be a key).
    pub fn build(&self, end: End, keys: &KeyRing, state: &FreshnessState) -> SecuredBus {
        let mut bus = SecuredBus::plain();
        for m in &self.messages {
            let Some(key) = keys.get(&m.key) else {
                bus = bus.refuse(m.id);
                continue;
            };
            let sends = matches!(
                (end, m.sent_by),
                (End::Ecu, SentBy::Ecu) | (End::Vehicle, SentBy::Lvdt)
            );
            bus = if sends {
                bus.send(m.id, Authenticator::new(m.profile, key.bytes(), state.trip))
            } else {
                let latest = state.resume(m.profile.data_id(), self.crash_margin_frames);
                bus.receive(
                    m.id,
                    Verifier::new(
                        m.profile,
                        key.bytes(),
                        Acceptance::for_profile(&m.profile),
                        latest,
                    ),
                )
            };
        }
        bus
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn parse_key_check(text: &str) -> Option<[u8; KEY_CHECK_BYTES]> {
    if text.len() != 2 * KEY_CHECK_BYTES || !text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return None;
    }
    let mut out = [0u8; KEY_CHECK_BYTES];
    for (i, byte) in out.iter_mut().enumerate() {
        *byte = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(out)
}

/// `[secoc]`: the key source, the state file, the store interval, and each
/// secured message against the DBC and the bus contract.
pub(crate) fn check_secoc(
    table: &SecocTable,
    config: &Path,
    base: &Path,
    contract: &Contract,
    at: &crate::files::config::Locator,
) -> Result<SecocSettings, FileError> {
    let keys = match (&table.key_file, &table.key_credential) {
        (Some(file), None) => KeySource::File(crate::files::config::resolve(base, file.get_ref())),
        (None, Some(name)) => {
            let n = name.get_ref();
            if n.is_empty() || n.contains('/') || n == "." || n == ".." {
                return Err(at.at(
                    "secoc.key_credential",
                    name,
                    "a credential name is a file name, without `/`",
                ));
            }
            KeySource::Credential(n.clone())
        }
        (Some(file), Some(_)) => {
            return Err(at.at(
                "secoc.key_file",
                file,
                "give key_file or key_credential, not both",
            ))
        }
        (None, None) => {
            return Err(at.error(
                "secoc.key_file",
                None,
                "[secoc] needs key_file (a path) or key_credential (a systemd credential name)",
            ))
        }
    };
    at.in_range(
        "secoc.store_interval_ms",
        &table.store_interval_ms,
        (10.0, 60_000.0),
        "ms",
    )?;
    let store_interval = Duration::from_secs_f64(*table.store_interval_ms.get_ref() / 1000.0);
    if table.message.is_empty() {
        return Err(at.error(
            "secoc.message",
            None,
            "[secoc] secures no message: add [[secoc.message]] entries, or remove [secoc]",
        ));
    }
    let mut messages: Vec<SecuredMessageSettings> = Vec::with_capacity(table.message.len());
    for entry in &table.message {
        let name = entry.message.get_ref();
        let err =
            |key: &str, span: &Spanned<_>, reason: String| at.error(key, Some(span.span()), reason);
        let def = contract.db.message(name).ok_or_else(|| {
            err(
                "secoc.message.message",
                &entry.message,
                format!("{name} is not a message of the DBC"),
            )
            .with_kind(FileErrorKind::Missing)
        })?;
        let sent_by = if contract.lvdt_ids.contains(&def.id) {
            SentBy::Lvdt
        } else if contract.ecu_ids.contains(&def.id) {
            SentBy::Ecu
        } else {
            return Err(err(
                "secoc.message.message",
                &entry.message,
                format!("{name} is not an LVDT, command or status message of this configuration"),
            ));
        };
        if messages.iter().any(|m| m.id == def.id) {
            return Err(err(
                "secoc.message.message",
                &entry.message,
                format!("{name} is secured twice"),
            ));
        }
        let data_id = u16::try_from(*entry.data_id.get_ref()).map_err(|_| {
            at.at(
                "secoc.message.data_id",
                &entry.data_id,
                format!("{} is not a data id (0..=65535)", entry.data_id.get_ref()),
            )
        })?;
        if let Some(other) = messages.iter().find(|m| m.profile.data_id() == data_id) {
            return Err(at.at(
                "secoc.message.data_id",
                &entry.data_id,
                format!(
                    "data id {data_id:#06x} is {}'s too: each secured message needs its own (the MAC binds the payload to it)",
                    other.name
                ),
            ));
        }
        if *entry.freshness_bits.get_ref() > 64 {
            return Err(at.at(
                "secoc.message.freshness_bits",
                &entry.freshness_bits,
                format!(
                    "freshness_bits = {}: must be 0..=64",
                    entry.freshness_bits.get_ref()
                ),
            ));
        }
        if *entry.mac_bits.get_ref() > 128 {
            return Err(at.at(
                "secoc.message.mac_bits",
                &entry.mac_bits,
                format!(
                    "mac_bits = {}: must be a multiple of 8 in 8..=128",
                    entry.mac_bits.get_ref()
                ),
            ));
        }
        let trailer_bits = entry.freshness_bits.get_ref() + entry.mac_bits.get_ref();
        let trailer = trailer_bits.div_ceil(8) as usize;
        let wire = def.dlc as usize;
        if trailer >= wire {
            return Err(at.at(
                "secoc.message.mac_bits",
                &entry.mac_bits,
                format!(
                    "{name} is {wire} bytes: a {}-bit freshness value and a {}-bit MAC ({trailer} bytes) leave no room for its signals",
                    entry.freshness_bits.get_ref(),
                    entry.mac_bits.get_ref()
                ),
            ));
        }
        let authentic = wire - trailer;
        let profile = SecuredMessage::new(
            data_id,
            authentic,
            *entry.freshness_bits.get_ref(),
            *entry.mac_bits.get_ref(),
        )
        .map_err(|e| {
            let (key, span) = match e {
                crate::core::secoc::ProfileError::FreshnessBits(_) => {
                    ("secoc.message.freshness_bits", entry.freshness_bits.span())
                }
                _ => ("secoc.message.mac_bits", entry.mac_bits.span()),
            };
            at.error(key, Some(span), e.to_string())
        })?;
        if let Some(signal) = def
            .signals
            .iter()
            .find(|s| s.codec.last_byte() >= authentic)
        {
            return Err(err(
                "secoc.message.message",
                &entry.message,
                format!(
                    "{name}.{} reaches byte {}: secured, {name}'s {wire} bytes are {authentic} of signals and {trailer} of freshness value and MAC, so every signal must end by byte {}",
                    signal.name,
                    signal.codec.last_byte(),
                    authentic - 1
                ),
            ));
        }
        let key = entry.key.get_ref();
        if key.is_empty() || key.chars().any(|c| c.is_whitespace() || c == '#') {
            return Err(at.at(
                "secoc.message.key",
                &entry.key,
                format!("`{key}` is not a key name (no spaces, no `#`)"),
            ));
        }
        let key_check = match &entry.key_check {
            None => None,
            Some(text) => Some(parse_key_check(text.get_ref()).ok_or_else(|| {
                at.at(
                    "secoc.message.key_check",
                    text,
                    format!(
                        "`{}` is not a key check value (6 hexadecimal digits: the first 3 bytes of AES-128 of a zero block)",
                        text.get_ref()
                    ),
                )
            })?),
        };
        messages.push(SecuredMessageSettings {
            name: name.clone(),
            id: def.id,
            profile,
            key: key.clone(),
            key_check,
            sent_by,
            line: Some(crate::files::error::line_of_offset(
                at.text(),
                entry.message.span().start,
            )),
        });
    }
    let frames_per_store = (store_interval.as_secs_f64() / contract.period.as_secs_f64()).ceil();
    Ok(SecocSettings {
        config: config.to_path_buf(),
        keys,
        state_file: table
            .state_file
            .as_ref()
            .map(|p| crate::files::config::resolve(base, p.get_ref())),
        store_interval,
        crash_margin_frames: (2.0 * frames_per_store) as u64 + 1,
        messages,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bus_budget_counts_the_frames_on_the_wire_not_the_authentic_payloads() {
        use crate::files::config::test_support::load_shipped;
        let secured = load_shipped("damper-ecu-fd-secoc.toml");
        let plain = load_shipped("damper-ecu-fd.toml");
        // The core runs the 21-byte authentic payload of a 32-byte frame.
        assert_eq!(secured.settings.corners[0].lvdt.dlc, 21);
        let bits = |c: &crate::files::config::LoadedConfig, name: &str| {
            let bus = c.bus.as_ref().unwrap();
            bus.messages.iter().find(|m| m.name == name).unwrap().bits
        };
        // On the wire ECU_STATUS is 20 bytes, as the plain LVDT_ALL: the
        // same worst-case bits (its authentic 9 bytes would be a 12-byte
        // frame); DAMPER_CMD 24 bytes, more (its 13 would be 16, fewer).
        assert_eq!(bits(&secured, "ECU_STATUS"), bits(&plain, "LVDT_ALL"));
        assert!(bits(&secured, "DAMPER_CMD") > bits(&plain, "LVDT_ALL"));
        assert!(bits(&secured, "LVDT_ALL") > bits(&secured, "DAMPER_CMD"));
    }

    #[test]
    fn a_key_check_value_is_six_hex_digits() {
        assert_eq!(parse_key_check("8b3E4f"), Some([0x8b, 0x3e, 0x4f]));
        for bad in ["", "8b3e4", "8b3e4f0", "zz3e4f", "+b3e4f"] {
            assert_eq!(parse_key_check(bad), None, "{bad}");
        }
    }
}
