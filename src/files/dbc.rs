//! CAN codec driven by a DBC file: signals are found by name at start-up and
//! encoded/decoded through their layout (start bit, length, Intel/Motorola
//! byte order, sign, factor, offset), so a vehicle whose DBC uses other ids or
//! layouts needs a config change, not a code change. Parsing is `can-dbc`'s;
//! the bit arithmetic is here because the per-frame path must not allocate.

use crate::core::codec::SignalCodec;
use crate::core::contract::{CommandLayout, LvdtLayout, StatusLayout};
use crate::files::error::{line_of_offset, FileError, FileErrorKind};
use std::collections::HashMap;
use std::path::Path;

/// One signal of a DBC message.
#[derive(Debug, Clone, PartialEq)]
pub struct SignalDef {
    /// Signal name (`SG_`).
    pub name: String,
    /// Unit as written in the DBC (may be empty).
    pub unit: String,
    /// Its layout.
    pub codec: SignalCodec,
    /// Minimum physical value as written in the DBC (not enforced).
    pub min: f64,
    /// Maximum physical value as written in the DBC (not enforced).
    pub max: f64,
    /// Value table (VAL_), raw value → label.
    pub values: Vec<(i64, String)>,
}

/// One message of a DBC.
#[derive(Debug, Clone, PartialEq)]
pub struct MessageDef {
    /// Message name (`BO_`).
    pub name: String,
    /// 11-bit (or 29-bit) identifier without flags.
    pub id: u32,
    /// A 29-bit identifier.
    pub extended: bool,
    /// Payload length in bytes, at most 8.
    pub dlc: u8,
    /// Its signals, in file order.
    pub signals: Vec<SignalDef>,
}

impl MessageDef {
    /// The signal called `name`.
    pub fn signal(&self, name: &str) -> Option<&SignalDef> {
        self.signals.iter().find(|s| s.name == name)
    }
}

/// One decoded signal: name, physical value, unit, and the value table's
/// label for the raw value if it has one.
pub type DecodedSignal = (String, f64, String, Option<String>);

/// A loaded DBC.
#[derive(Debug, Clone, PartialEq)]
pub struct Database {
    /// The file it was read from, named in errors.
    pub path: std::path::PathBuf,
    /// Every message, in file order.
    pub messages: Vec<MessageDef>,
    by_id: HashMap<u32, usize>,
}

/// The DBC text being read and its path: each check of [`Database::parse`]
/// reports at the line of the statement it judges.
struct Source<'a> {
    path: &'a Path,
    text: &'a str,
}

impl Source<'_> {
    fn error(
        &self,
        line: Option<usize>,
        key: Option<&str>,
        reason: impl Into<String>,
    ) -> FileError {
        FileError::new(self.path, line, key, reason)
    }

    fn line_at(&self, offset: usize) -> usize {
        line_of_offset(self.text, offset)
    }

    /// can-dbc's parse of the text. can-dbc reads the sections in one fixed
    /// order; a DBC may write them in any (cantools reads a `CM_` after the
    /// `VAL_` lines, and tools append what they add): the statements are
    /// put in can-dbc's order first, and a syntax error is reported at its
    /// line in the file.
    fn syntax(&self) -> Result<can_dbc::DBC, FileError> {
        let sorted = SectionOrder::of(self.text);
        match can_dbc::DBC::try_from(sorted.text.as_str()) {
            Ok(dbc) => Ok(dbc),
            Err(can_dbc::Error::Incomplete(_, rest)) => {
                let offset = sorted.original_offset(sorted.text.len() - rest.len());
                let snippet: String = rest.lines().next().unwrap_or("").chars().take(60).collect();
                Err(self
                    .error(
                        Some(self.line_at(offset)),
                        None,
                        format!("DBC syntax error at `{snippet}`"),
                    )
                    .with_kind(FileErrorKind::Syntax))
            }
            Err(e) => Err(self.error(None, None, format!("DBC parse error: {e:?}"))),
        }
    }

    /// One `BO_` message: its id and length checked, its signals read.
    fn message(&self, dbc: &can_dbc::DBC, m: &can_dbc::Message) -> Result<MessageDef, FileError> {
        let text = self.text;
        let (id, extended) = match m.message_id() {
            can_dbc::MessageId::Standard(id) => (*id as u32, false),
            can_dbc::MessageId::Extended(id) => (*id, true),
        };
        // The message's own `BO_` line; its signals are searched for
        // from there, since every message may have a `Counter` or `CRC`.
        let message_at = text
            .find(&format!(
                "BO_ {} {}",
                m.message_id().raw(),
                m.message_name()
            ))
            .or_else(|| text.find(&format!("BO_ {} ", m.message_id().raw())));
        let id_line = message_at.map(|o| self.line_at(o));
        let message_at = message_at.unwrap_or(0);
        if (!extended && id > 0x7FF) || (extended && id > 0x1FFF_FFFF) {
            return Err(self.error(
                id_line,
                Some(m.message_name()),
                format!(
                    "id {id:#X} does not fit a {} identifier",
                    if extended {
                        "29-bit extended"
                    } else {
                        "11-bit standard"
                    }
                ),
            ));
        }
        let dlc = *m.message_size() as u8;
        if !crate::core::bus::is_valid_payload_len(*m.message_size()) {
            return Err(self.error(
                id_line,
                Some(m.message_name()),
                format!(
                    "{} bytes is not a CAN frame length: 0 to 8 (Classical CAN or CAN FD), or 12, 16, 20, 24, 32, 48 or 64 (CAN FD)",
                    m.message_size()
                ),
            ));
        }
        let mut signals: Vec<SignalDef> = Vec::new();
        let mut occupied = [0u64; 8];
        // Signals are searched for in file order, each after the one
        // before, so a name written twice is found at its second line.
        let mut signal_at = message_at;
        for s in m.signals() {
            let found = text[signal_at..]
                .find(&format!("SG_ {} ", s.name()))
                .map(|o| signal_at + o);
            if let Some(o) = found {
                signal_at = o + 1;
            }
            let at = SignalAt {
                line: found.map(|o| self.line_at(o)),
                key: format!("{}.{}", m.message_name(), s.name()),
            };
            let signal = self.signal(dbc, m, s, &signals, &mut occupied, &at)?;
            signals.push(signal);
        }
        Ok(MessageDef {
            name: m.message_name().clone(),
            id,
            extended,
            dlc,
            signals,
        })
    }

    /// One `SG_` signal of `m`: unique, inside the frame, on bits no
    /// earlier signal (`before`, whose bits are `occupied`) has, with a
    /// usable factor and offset.
    fn signal(
        &self,
        dbc: &can_dbc::DBC,
        m: &can_dbc::Message,
        s: &can_dbc::Signal,
        before: &[SignalDef],
        occupied: &mut [u64; 8],
        at: &SignalAt,
    ) -> Result<SignalDef, FileError> {
        let dlc = *m.message_size() as u8;
        let refuse = |reason: String| self.error(at.line, Some(&at.key), reason);
        if before.iter().any(|o| o.name == *s.name()) {
            // Lookups by name would take the first and ignore this one.
            return Err(refuse(format!(
                "a second signal named {} in message {}: signal names must be unique within a message",
                s.name(),
                m.message_name()
            )));
        }
        if s.signal_size == 0 || s.signal_size > 64 || s.start_bit >= 8 * dlc as u64 {
            return Err(refuse(format!(
                "start bit {} and length {} do not fit a {dlc}-byte frame (length 1..64)",
                s.start_bit, s.signal_size
            )));
        }
        if !(s.factor.is_finite() && s.factor != 0.0 && s.offset.is_finite()) {
            return Err(refuse(
                "factor must be finite and non-zero, offset finite".into(),
            ));
        }
        let codec = SignalCodec {
            start_bit: s.start_bit as u16,
            length: s.signal_size as u8,
            big_endian: matches!(s.byte_order(), can_dbc::ByteOrder::BigEndian),
            signed: matches!(s.value_type(), can_dbc::ValueType::Signed),
            factor: s.factor,
            offset: s.offset,
        };
        // Every bit the signal occupies, walked the way the codec walks
        // it: a Motorola signal that runs off the frame, or a bit another
        // signal already has, is refused.
        let Some(bits) = codec.bit_positions(dlc as usize) else {
            return Err(refuse(format!("signal runs outside the {dlc}-byte frame")));
        };
        let mut mine = [0u64; 8];
        for bit in bits {
            mine[bit / 64] |= 1 << (bit % 64);
        }
        if mine.iter().zip(occupied.iter()).any(|(a, b)| a & b != 0) {
            let other = before
                .iter()
                .find(|o| {
                    o.codec
                        .bit_positions(dlc as usize)
                        .is_some_and(|ob| ob.into_iter().any(|b| mine[b / 64] >> (b % 64) & 1 == 1))
                })
                .map_or("another signal".to_string(), |o| {
                    format!("signal {}", o.name)
                });
            return Err(refuse(format!(
                "overlaps {other}: two signals on the same bits"
            )));
        }
        for (o, b) in occupied.iter_mut().zip(mine) {
            *o |= b;
        }
        let values = dbc
            .value_descriptions_for_signal(*m.message_id(), s.name())
            .map(|v| v.iter().map(|d| (*d.a() as i64, d.b().clone())).collect())
            .unwrap_or_default();
        Ok(SignalDef {
            name: s.name().clone(),
            unit: s.unit().clone(),
            codec,
            min: s.min,
            max: s.max,
            values,
        })
    }

    /// The index by id; two messages on one id (or one name) make "which
    /// one" ambiguous.
    fn unique_ids_and_names(
        &self,
        messages: &[MessageDef],
    ) -> Result<HashMap<u32, usize>, FileError> {
        let mut by_id = HashMap::new();
        for (i, m) in messages.iter().enumerate() {
            let key = m.id | if m.extended { 0x8000_0000 } else { 0 };
            if by_id.insert(key, i).is_some() || messages[..i].iter().any(|o| o.name == m.name) {
                return Err(self.error(
                    self.text
                        .find(&format!(" {}:", m.name))
                        .map(|o| self.line_at(o)),
                    Some(&m.name),
                    "two messages with this id or name",
                ));
            }
        }
        Ok(by_id)
    }
}

/// Where a signal is written: its `SG_` line and its `MESSAGE.SIGNAL` key.
struct SignalAt {
    line: Option<usize>,
    key: String,
}

impl Database {
    /// Reads the DBC at `path` (size-bounded, UTF-8) and checks it as
    /// [`Database::parse`] does.
    pub fn load(path: &Path) -> Result<Self, FileError> {
        let bytes = crate::files::read_bounded(path, crate::files::MAX_DBC_FILE_BYTES)
            .map_err(|e| FileError::io(path, &e))?;
        let text = String::from_utf8(bytes).map_err(|e| {
            let offset = e.utf8_error().valid_up_to();
            let text = String::from_utf8_lossy(e.as_bytes()).to_string();
            FileError::new(
                path,
                Some(line_of_offset(&text, offset)),
                None,
                "not valid UTF-8",
            )
        })?;
        Self::parse(path, &text)
    }

    /// Parses and checks a DBC as strictly as cantools' strict mode: ids
    /// within their format, start bits and lengths as written (never cut to
    /// fit a type) and inside the frame, no two signals of a message on the
    /// same bit or with the same name, finite non-zero factors. Sections may
    /// come in any order, as in cantools. A DBC that passes here cannot make
    /// the daemon write one signal over another, nor read another signal
    /// than the one it names.
    pub fn parse(path: &Path, text: &str) -> Result<Self, FileError> {
        // can-dbc wants a final newline; cantools does not, nor do we.
        let owned;
        let text = if text.ends_with('\n') {
            text
        } else {
            owned = format!("{text}\n");
            &owned
        };
        let source = Source { path, text };
        let dbc = source.syntax()?;
        let messages = dbc
            .messages()
            .iter()
            .map(|m| source.message(&dbc, m))
            .collect::<Result<Vec<_>, _>>()?;
        let by_id = source.unique_ids_and_names(&messages)?;
        Ok(Database {
            path: path.to_path_buf(),
            messages,
            by_id,
        })
    }

    /// The first message called `name`.
    pub fn message(&self, name: &str) -> Option<&MessageDef> {
        self.messages.iter().find(|m| m.name == name)
    }

    /// The message with identifier `id` (standard and extended not told
    /// apart; the last in the file if several share it).
    pub fn message_by_id(&self, id: u32) -> Option<&MessageDef> {
        self.by_id.get(&id).map(|&i| &self.messages[i])
    }

    /// The name of message `id`, or the id in hex if the DBC has none.
    pub fn message_name(&self, id: u32) -> String {
        self.message_by_id(id)
            .map_or(format!("{id:#X}"), |m| m.name.clone())
    }

    /// Looks up `message.signal`, with an error that names the DBC when absent.
    pub fn require(
        &self,
        message: &str,
        signal: &str,
    ) -> Result<(&MessageDef, &SignalDef), FileError> {
        let m = self.message(message).ok_or_else(|| {
            FileError::new(&self.path, None, Some(message), "message not in the DBC")
                .with_kind(FileErrorKind::Missing)
        })?;
        let s = m.signal(signal).ok_or_else(|| {
            FileError::new(
                &self.path,
                None,
                Some(&format!("{message}.{signal}")),
                "signal not in the DBC",
            )
            .with_kind(FileErrorKind::Missing)
        })?;
        Ok((m, s))
    }

    /// Decodes one frame into (signal, value, unit, label) rows, for tools.
    pub fn decode_frame(&self, id: u32, data: &[u8]) -> Option<(&MessageDef, Vec<DecodedSignal>)> {
        let m = self.message_by_id(id)?;
        let rows = m
            .signals
            .iter()
            .map(|s| {
                let value = s.codec.decode(data);
                let label = s
                    .values
                    .iter()
                    .find(|(raw, _)| *raw as f64 == s.codec.raw(data) as f64)
                    .map(|(_, l)| l.clone());
                (s.name.clone(), value, s.unit.clone(), label)
            })
            .collect();
        Some((m, rows))
    }
}

/// The top-level statements of a DBC (`BO_` with its `SG_` lines, `CM_`,
/// `VAL_`, ...) put in the order in which can-dbc reads the sections,
/// keeping their order within a section, with the way back to offsets in
/// the text as written.
struct SectionOrder {
    /// The reordered text.
    text: String,
    /// (offset in `text`, offset in the original) of each moved piece, in
    /// the order of `text`.
    pieces: Vec<(usize, usize)>,
}

/// The rank of a statement's keyword in can-dbc's section order, `None` for
/// a word that begins no statement (a `SG_` line belongs to its `BO_`, an
/// unknown keyword stays with the statement before it).
fn section_rank(keyword: &str, rest: &str) -> Option<u8> {
    Some(match keyword {
        "VERSION" => 0,
        "NS_" => 1,
        "BS_" => 2,
        "BU_" => 3,
        "VAL_TABLE_" => 4,
        "BO_" => 5,
        "BO_TX_BU_" => 6,
        "EV_" => 7,
        "ENVVAR_DATA_" => 8,
        // `SGTYPE_ name : ...` defines a type; `SGTYPE_ id signal type;`
        // refers a signal to one.
        "SGTYPE_" if rest.trim_start().starts_with(|c: char| c.is_ascii_digit()) => 15,
        "SGTYPE_" => 9,
        "CM_" => 10,
        "BA_DEF_" => 11,
        "BA_DEF_DEF_" => 12,
        "BA_" => 13,
        "VAL_" => 14,
        "SIG_GROUP_" => 16,
        "SIG_VALTYPE_" => 17,
        "SG_MUL_VAL_" => 18,
        _ => return None,
    })
}

impl SectionOrder {
    fn of(text: &str) -> Self {
        // (rank, start, end) of each statement, a statement running from
        // its first line to the next statement's; text before the first
        // statement stays first.
        let mut statements: Vec<(u8, usize, usize)> = Vec::new();
        let mut in_string = false;
        let mut in_new_symbols = false;
        let mut line_start = 0;
        for line in text.split_inclusive('\n') {
            let start = line_start;
            line_start += line.len();
            let quotes_before = in_string;
            in_string ^= line.bytes().filter(|&b| b == b'"').count() % 2 == 1;
            if quotes_before {
                continue; // inside a string that began on an earlier line
            }
            let trimmed = line.trim();
            let keyword_len = trimmed
                .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .unwrap_or(trimmed.len());
            let (keyword, rest) = trimmed.split_at(keyword_len);
            // `NS_ :` is followed by one symbol per line, keywords among them.
            if in_new_symbols && (trimmed.is_empty() || rest.is_empty()) {
                continue;
            }
            in_new_symbols = false;
            let Some(rank) = section_rank(keyword, rest) else {
                continue;
            };
            in_new_symbols = rank == 1;
            if let Some(last) = statements.last_mut() {
                last.2 = start;
            }
            statements.push((rank, start, text.len()));
        }
        let first = statements.first().map_or(text.len(), |s| s.1);
        statements.sort_by_key(|s| s.0); // stable: file order within a section
        let mut sorted = String::with_capacity(text.len());
        let mut pieces = vec![(0, 0)];
        sorted.push_str(&text[..first]);
        for (_, start, end) in statements {
            pieces.push((sorted.len(), start));
            sorted.push_str(&text[start..end]);
        }
        SectionOrder {
            text: sorted,
            pieces,
        }
    }

    /// The offset in the text as written of `offset` in the reordered text.
    fn original_offset(&self, offset: usize) -> usize {
        let i = self
            .pieces
            .partition_point(|p| p.0 <= offset)
            .saturating_sub(1);
        let (sorted_start, original_start) = self.pieces[i];
        original_start + (offset - sorted_start)
    }
}

// Layouts of the bus contract, resolved from the DBC by the names the
// config gives. Here rather than in `core::contract` because resolving reads
// a parsed file and reports file errors; the core only sees the result.

fn crc_byte(crc: &SignalCodec, message: &str, db: &Database) -> Result<usize, FileError> {
    if crc.length != 8
        || crc.big_endian && crc.start_bit % 8 != 7
        || !crc.big_endian && crc.start_bit % 8 != 0
    {
        return Err(FileError::new(
            &db.path,
            None,
            Some(&format!("{message}.CRC")),
            "the CRC signal must be one whole byte",
        ));
    }
    Ok(crc.first_byte())
}

/// The name of `corner`'s `signal` in `message`: the plain name (`Deflection`)
/// when the message has it, one corner per message; else the name with the
/// corner's suffix (`Deflection_FL`), the convention of the shared layouts.
pub fn corner_signal_name(db: &Database, message: &str, signal: &str, corner: &str) -> String {
    match db.message(message) {
        Some(m) if m.signal(signal).is_none() => format!("{signal}_{corner}"),
        _ => signal.to_string(),
    }
}

impl LvdtLayout {
    /// One corner's view of LVDT message `message`: its deflection signal
    /// `deflection`, its rate signal `deflection_rate` (`None`: the rate is
    /// derived, none is read), and the message's `Counter` and `CRC` (one
    /// whole byte).
    pub fn from_dbc(
        db: &Database,
        message: &str,
        deflection: &str,
        deflection_rate: Option<&str>,
    ) -> Result<Self, FileError> {
        let (m, deflection) = db.require(message, deflection)?;
        let deflection_rate = match deflection_rate {
            None => None,
            Some(name) => Some(db.require(message, name)?.1.codec),
        };
        let crc = db.require(message, "CRC")?.1.codec;
        crc_byte(&crc, message, db)?;
        Ok(LvdtLayout {
            id: m.id,
            dlc: m.dlc,
            deflection: deflection.codec,
            deflection_rate,
            counter: db.require(message, "Counter")?.1.codec,
            crc,
        })
    }
}

impl CommandLayout {
    /// One corner's view of command message `message`: its setpoint signal
    /// `current_setpoint`, its mode signal `mode`, and the message's
    /// `Counter` and `CRC` (one whole byte).
    pub fn from_dbc(
        db: &Database,
        message: &str,
        current_setpoint: &str,
        mode: &str,
    ) -> Result<Self, FileError> {
        let (m, current) = db.require(message, current_setpoint)?;
        let crc = db.require(message, "CRC")?.1.codec;
        crc_byte(&crc, message, db)?;
        Ok(CommandLayout {
            id: m.id,
            dlc: m.dlc,
            current_setpoint: current.codec,
            mode: db.require(message, mode)?.1.codec,
            counter: db.require(message, "Counter")?.1.codec,
            crc,
        })
    }
}

impl StatusLayout {
    /// The layout of status message `message`: signals `FaultBits`,
    /// `DroppedCrc`, `DroppedSequence`, `DroppedImplausible`, `WorstLatency`
    /// and `Counter`, and, where present, `StateFL` … `StateRR` and `BusState`.
    pub fn from_dbc(db: &Database, message: &str) -> Result<Self, FileError> {
        let (m, _) = db.require(message, "FaultBits")?;
        let sig = |name: &str| db.require(message, name).map(|(_, s)| s.codec);
        let corner = |name: &str| m.signal(name).map(|s| s.codec);
        Ok(StatusLayout {
            id: m.id,
            dlc: m.dlc,
            states: [
                corner("StateFL"),
                corner("StateFR"),
                corner("StateRL"),
                corner("StateRR"),
            ],
            fault_bits: sig("FaultBits")?,
            dropped_crc: sig("DroppedCrc")?,
            dropped_sequence: sig("DroppedSequence")?,
            dropped_implausible: sig("DroppedImplausible")?,
            worst_latency_us: sig("WorstLatency")?,
            bus_state: corner("BusState"),
            counter: sig("Counter")?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::codec::{frame_crc, CRC8};

    fn shipped() -> Database {
        Database::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/dbc/damper.dbc"
        )))
        .unwrap()
    }

    /// Parses a cansend payload "0011223344556677".
    fn hex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    #[test]
    fn crc8_sae_j1850_check_value() {
        // The catalogue check value of CRC-8/SAE-J1850 over "123456789".
        assert_eq!(CRC8.checksum(b"123456789"), 0x4B);
    }

    #[test]
    fn decodes_a_frame_written_by_hand_from_the_dbc() {
        // cansend vcan0 110#2EFB881303000000 — written from the DBC by hand:
        // Deflection raw −1234 = 0xFB2E (LE: 2E FB) → −0.01234 m;
        // DeflectionRate raw 5000 = 0x1388 (LE: 88 13) → 0.5 m/s; Counter 3.
        // (The same bytes as Python cantools encodes for these values.)
        let db = shipped();
        let m = db.message("LVDT_FL").unwrap();
        assert_eq!(m.id, 0x110);
        let data = hex("2EFB881303000000");
        assert!((m.signal("Deflection").unwrap().codec.decode(&data) - -0.01234).abs() < 1e-12);
        assert!((m.signal("DeflectionRate").unwrap().codec.decode(&data) - 0.5).abs() < 1e-12);
        assert_eq!(m.signal("Counter").unwrap().codec.decode(&data), 3.0);
    }

    #[test]
    fn encodes_setpoint_as_written_by_hand() {
        // 1.234 A → raw 1234 = 0x04D2 (LE: D2 04); Mode semi_active = 1 at
        // bits 16-17; Counter 5 at bits 20-23 → byte 2 = 0x51.
        let db = shipped();
        let m = db.message("DAMPER_CMD_FL").unwrap();
        let mut data = [0u8; 8];
        assert!(m
            .signal("CurrentSetpoint")
            .unwrap()
            .codec
            .encode(1.234, &mut data));
        m.signal("Mode").unwrap().codec.encode(1.0, &mut data);
        m.signal("Counter").unwrap().codec.encode(5.0, &mut data);
        assert_eq!(&data[..3], &[0xD2, 0x04, 0x51]);
        let crc = frame_crc(0x120, &data, 7);
        // CRC by hand: CRC-8/SAE-J1850 over 20 01 D2 04 51 00 00 00 00.
        assert_eq!(
            crc,
            CRC8.checksum(&[0x20, 0x01, 0xD2, 0x04, 0x51, 0, 0, 0, 0])
        );
    }

    #[test]
    fn motorola_signed_scaled_signal_with_offset() {
        // A big-endian (Motorola) 12-bit signed signal starting at bit 7
        // (MSB of byte 0), factor 0.5, offset 10: raw −3 = 0xFFD in 12 bits:
        // byte0 = 0xFF, byte1 high nibble = 0xD → bytes FF D0. Value −1.5+10 = 8.5.
        let text = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: A\n\nBO_ 100 M: 8 A\n SG_ S : 7|12@0- (0.5,10) [-1000|1000] \"x\" A\n SG_ U : 23|16@0+ (1,0) [0|65535] \"\" A\n\n";
        let db = Database::parse(Path::new("t.dbc"), text).unwrap();
        let m = db.message("M").unwrap();
        let s = m.signal("S").unwrap().codec;
        let data = hex("FFD0123400000000");
        assert_eq!(s.decode(&data), 8.5);
        // U: 16-bit Motorola from bit 23 (MSB of byte 2): bytes 12 34 → 0x1234.
        assert_eq!(m.signal("U").unwrap().codec.decode(&data), 0x1234 as f64);
        let mut out = [0u8; 8];
        s.encode(8.5, &mut out);
        m.signal("U").unwrap().codec.encode(0x1234 as f64, &mut out);
        assert_eq!(&out[..4], &data[..4]);
    }

    #[test]
    fn encode_saturates_instead_of_wrapping() {
        let db = shipped();
        let c = db
            .message("DAMPER_CMD_FL")
            .unwrap()
            .signal("CurrentSetpoint")
            .unwrap()
            .codec;
        let mut data = [0u8; 8];
        assert!(!c.encode(-1.0, &mut data));
        assert_eq!(c.decode(&data), 0.0);
        assert!(!c.encode(1e9, &mut data));
        assert_eq!(c.decode(&data), 65.535);
        assert!(!c.encode(f64::NAN, &mut data));
        assert_eq!(c.decode(&data), 0.0);
    }

    #[test]
    fn malformed_dbc_names_file_and_line() {
        let text = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: A\n\nBO_ 100 M: 8 A\n SG_ S : 7|12@0- (0.5,10) [-1000|1000] \"x\" A\n\nBO_ oops\n";
        let err = Database::parse(Path::new("bad.dbc"), text).unwrap_err();
        assert_eq!(err.line, Some(12), "{err}");
        assert!(err.to_string().starts_with("bad.dbc:12:"), "{err}");
    }

    #[test]
    fn signal_outside_frame_is_rejected() {
        let text = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: A\n\nBO_ 100 M: 2 A\n SG_ S : 8|16@1+ (1,0) [0|1] \"\" A\n\n";
        let err = Database::parse(Path::new("b.dbc"), text).unwrap_err();
        assert_eq!(err.line, Some(10));
    }

    #[test]
    fn a_signal_name_twice_in_a_message_is_refused_at_its_second_line() {
        // Two `Counter` signals on different bits: no overlap, but a lookup
        // by name would read the first and never the second.
        let text = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: A\n\nBO_ 100 M: 8 A\n SG_ Counter : 0|4@1+ (1,0) [0|15] \"\" A\n SG_ Other : 8|8@1+ (1,0) [0|255] \"\" A\n SG_ Counter : 32|4@1+ (1,0) [0|15] \"\" A\n\nBO_ 101 N: 8 A\n SG_ Counter : 0|4@1+ (1,0) [0|15] \"\" A\n\n";
        let err = Database::parse(Path::new("dup.dbc"), text).unwrap_err();
        assert_eq!(err.line, Some(12), "{err}");
        assert_eq!(err.key.as_deref(), Some("M.Counter"), "{err}");
        assert!(
            err.to_string().contains("a second signal named Counter"),
            "{err}"
        );
        // The same name in two messages is the convention, not a conflict.
        let once = text.replace(" SG_ Counter : 32|4@1+ (1,0) [0|15] \"\" A\n", "");
        let db = Database::parse(Path::new("ok.dbc"), &once).unwrap();
        assert_eq!(
            db.message("N")
                .unwrap()
                .signal("Counter")
                .unwrap()
                .codec
                .start_bit,
            0
        );
    }

    #[test]
    fn sections_in_any_order_read_as_in_can_dbc_order() {
        // The shipped DBC with its network comment moved after the VAL_
        // lines, a message comment before the messages and a VAL_ line
        // before them too: cantools reads all three.
        let shipped_text =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/dbc/damper.dbc"))
                .unwrap();
        let network = shipped_text
            .lines()
            .find(|l| l.starts_with("CM_ \""))
            .unwrap()
            .to_string();
        let val = shipped_text
            .lines()
            .find(|l| l.starts_with("VAL_ 304 BusState"))
            .unwrap()
            .to_string();
        let moved = shipped_text
            .replace(&format!("{network}\n"), "")
            .replace(&format!("{val}\n"), "")
            .replace(
                "BU_: LVDT ECU\n",
                "BU_: LVDT ECU\n\nCM_ BO_ 304 \"The status,\nover two lines.\";\n",
            )
            .replace("BO_ 272 LVDT_FL", &format!("{val}\n\nBO_ 272 LVDT_FL"))
            + &format!("{network}\n");
        let db = Database::parse(Path::new("moved.dbc"), &moved).unwrap();
        let shipped = shipped();
        assert_eq!(db.messages.len(), shipped.messages.len());
        for (a, b) in db.messages.iter().zip(&shipped.messages) {
            assert_eq!(a, b, "{}", a.name);
        }
        // A syntax error is still reported at its line in the file as
        // written, wherever its section was moved.
        let broken = moved.replace("VAL_ 304 StateFL 0", "VAL_ 304 StateFL zero");
        let err = Database::parse(Path::new("broken.dbc"), &broken).unwrap_err();
        let expected = broken
            .lines()
            .position(|l| l.starts_with("VAL_ 304 StateFL"))
            .unwrap()
            + 1;
        assert_eq!(err.line, Some(expected), "{err}");
        assert_eq!(err.kind, FileErrorKind::Syntax, "{err}");
    }
}
