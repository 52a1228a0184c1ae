//! The bus contract: what the daemon, the plant emulator, the probe and the
//! tools agree on about the frames on the bus. Value tables (`Mode`,
//! `CornerState`), fault bits, and the resolved layouts of the LVDT, command
//! and status messages with their encoders and decoders. The layouts are
//! resolved from a DBC once ([`crate::files::dbc`]); encoding and decoding
//! here run per frame and do not allocate.

use crate::core::codec::{frame_crc, SignalCodec};

/// At most four corners (FL, FR, RL, RR).
pub const MAX_CORNERS: usize = 4;

/// The `Mode` value table of `DAMPER_CMD_*`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// A fixed current from the `passive` controller.
    Passive = 0,
    /// A setpoint from the control law (any controller but `passive`).
    SemiActive = 1,
    /// The configured fail-safe current: the corner's data is missing or not
    /// yet trusted, or the daemon is stopping.
    FailSafe = 2,
}

/// The `State*` value table of `ECU_STATUS`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CornerState {
    /// No valid LVDT frame yet since start: fail-safe setpoints, and the
    /// first valid frame is trusted at once (there is no fault to recover from).
    Startup = 0,
    /// Valid LVDT data within the timeout: setpoints from the controller.
    Ok = 1,
    /// LVDT data timed out (or bus-off, or shutdown): fail-safe setpoints at
    /// the control period.
    FailSafe = 2,
    /// Valid frames again, but fewer in a row than `recovery_frames`: still
    /// fail-safe setpoints, until the data is trusted.
    Recovering = 3,
}

/// Fault bits of `ECU_STATUS.FaultBits`: each is set if its event happened
/// since the previous status frame.
pub mod fault {
    /// A corner's LVDT data timed out, or a stale frame was dropped.
    pub const TIMEOUT: u8 = 1 << 0;
    /// An LVDT frame was dropped for a wrong CRC.
    pub const CRC: u8 = 1 << 1;
    /// An LVDT frame was dropped for a repeated or out-of-sequence counter.
    pub const SEQUENCE: u8 = 1 << 2;
    /// An LVDT frame was dropped as implausible (range, step, not finite).
    pub const IMPLAUSIBLE: u8 = 1 << 3;
    /// The kernel reported a CAN error frame.
    pub const BUS_ERROR: u8 = 1 << 4;
    /// A send failed.
    pub const TX_ERROR: u8 = 1 << 5;
    /// An LVDT frame did not have its DBC message's length.
    pub const LENGTH: u8 = 1 << 6;
    /// The controller went bus-off (from a kernel error frame).
    pub const BUS_OFF: u8 = 1 << 7;
}

/// Largest payload of any frame the project handles (CAN FD).
pub const MAX_PAYLOAD: usize = 64;

/// One CAN frame as the cores see it: an id and a payload, classic (0–8
/// bytes) or CAN FD (up to 64). The one frame type of the project: the ECU's
/// outputs, the emulator's LVDT frames and what the shell received. Its
/// payload is never longer than [`MAX_PAYLOAD`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    /// Identifier (11-bit; the cores handle standard ids only).
    id: u32,
    /// Payload length in bytes, at most [`MAX_PAYLOAD`].
    len: u8,
    /// Payload, the first `len` bytes used, the rest zero.
    data: [u8; MAX_PAYLOAD],
}

/// A payload no CAN frame can carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "{len} bytes is not a CAN frame length: 0 to 8 (Classical CAN or CAN FD), or 12, 16, 20, 24, 32, 48 or 64 (CAN FD)"
)]
pub struct FrameLengthError {
    /// The payload's length in bytes.
    pub len: usize,
}

impl Default for Frame {
    fn default() -> Self {
        Frame {
            id: 0,
            len: 0,
            data: [0; MAX_PAYLOAD],
        }
    }
}

impl Frame {
    /// A frame with `payload`, if its length is one a CAN frame has: 0 to 8
    /// bytes, or CAN FD's 12, 16, 20, 24, 32, 48 or 64.
    pub fn new(id: u32, payload: &[u8]) -> Result<Self, FrameLengthError> {
        if !crate::core::bus::is_valid_payload_len(payload.len() as u64) {
            return Err(FrameLengthError { len: payload.len() });
        }
        let mut data = [0; MAX_PAYLOAD];
        data[..payload.len()].copy_from_slice(payload);
        Ok(Frame {
            id,
            len: payload.len() as u8,
            data,
        })
    }

    /// A frame of the first `len` bytes of `data` (at most all of them),
    /// for the encoders, whose lengths come from a checked layout; bytes
    /// past `len` are cleared.
    pub(crate) fn from_buffer(id: u32, mut data: [u8; MAX_PAYLOAD], len: u8) -> Self {
        let len = len.min(MAX_PAYLOAD as u8);
        data[len as usize..].fill(0);
        Frame { id, len, data }
    }

    /// The identifier.
    pub fn id(&self) -> u32 {
        self.id
    }

    /// The payload.
    pub fn payload(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }
}

/// A frame reads as its payload, so that tests and tools can slice it and
/// flip its bits like the bytes on the wire.
impl std::ops::Deref for Frame {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        self.payload()
    }
}

impl std::ops::DerefMut for Frame {
    fn deref_mut(&mut self) -> &mut [u8] {
        &mut self.data[..self.len as usize]
    }
}

/// One corner's view of its LVDT message, from the DBC: the message's id,
/// length, counter and CRC, and this corner's signals. Corners that share a
/// message (the packed and FD layouts) have views with the same id, counter
/// and CRC and their own signals; the ECU core groups them by id, so a frame
/// is checked once (one counter, one CRC) and a bad frame invalidates every
/// corner it carries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LvdtLayout {
    /// CAN identifier (11-bit).
    pub id: u32,
    /// Payload length in bytes; a frame of any other length is dropped.
    pub dlc: u8,
    /// This corner's deflection signal (`Deflection` or `Deflection_FL` …),
    /// m: zs − zu, positive in extension.
    pub deflection: SignalCodec,
    /// This corner's rate signal (`DeflectionRate`, `DeflectionRate_FL` …), m/s. `None`: the rate is derived from the deflection
    /// (see [`crate::core::ecu::RateEstimator`]).
    pub deflection_rate: Option<SignalCodec>,
    /// `Counter`: rolling counter, +1 per frame; only its low four bits are used.
    pub counter: SignalCodec,
    /// `CRC`: one whole byte, see [`crate::core::codec::frame_crc`].
    pub crc: SignalCodec,
}

/// One corner's view of its damper command message, from the DBC (see
/// [`LvdtLayout`] for corners sharing a message): one frame carries every
/// corner of the message, with one counter and one CRC.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandLayout {
    /// CAN identifier (11-bit).
    pub id: u32,
    /// Payload length in bytes.
    pub dlc: u8,
    /// This corner's setpoint signal (`CurrentSetpoint`, `CurrentSetpoint_FL` …), A.
    pub current_setpoint: SignalCodec,
    /// This corner's mode signal (`Mode`, `Mode_FL` …): the [`Mode`] value.
    pub mode: SignalCodec,
    /// `Counter`: rolling counter, +1 per frame of the message, 0..15.
    pub counter: SignalCodec,
    /// `CRC`: one whole byte, see [`crate::core::codec::frame_crc`].
    pub crc: SignalCodec,
}

/// ECU_STATUS layout from the DBC.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StatusLayout {
    /// CAN identifier.
    pub id: u32,
    /// Payload length in bytes.
    pub dlc: u8,
    /// `StateFL` … `StateRR` by corner position, raw [`CornerState`]
    /// (`Startup` is sent as `FailSafe`); a corner without a signal is not reported.
    pub states: [Option<SignalCodec>; MAX_CORNERS],
    /// `FaultBits`: the [`fault`] bits set since the previous status frame.
    pub fault_bits: SignalCodec,
    /// `DroppedCrc`: frames dropped for a wrong CRC since the previous status
    /// frame (saturates at 255).
    pub dropped_crc: SignalCodec,
    /// `DroppedSequence`: frames dropped for a repeated or out-of-sequence
    /// counter since the previous status frame (saturates at 255).
    pub dropped_sequence: SignalCodec,
    /// `DroppedImplausible`: frames dropped as implausible since the previous
    /// status frame (saturates at 255).
    pub dropped_implausible: SignalCodec,
    /// `WorstLatency`: worst receive-to-send latency since the previous
    /// status frame, µs (saturates at 65 535).
    pub worst_latency_us: SignalCodec,
    /// `BusState` (0 error-active, 1 warning, 2 passive, 3 bus-off), if the DBC has it.
    pub bus_state: Option<SignalCodec>,
    /// `Counter`: rolling counter of status frames, 0..15.
    pub counter: SignalCodec,
}

impl LvdtLayout {
    /// Writes this corner's signals (deflection, m; rate, m/s) into `data`,
    /// leaving every other bit alone: the corners that share one message
    /// each write their own, then [`Self::seal`] adds the counter and CRC.
    pub fn write_signals(&self, deflection_m: f64, deflection_rate_mps: f64, data: &mut [u8]) {
        self.deflection.encode(deflection_m, data);
        if let Some(rate) = &self.deflection_rate {
            rate.encode(deflection_rate_mps, data);
        }
    }

    /// Writes the message's counter (its low four bits) and then its CRC
    /// over the first `dlc` bytes: the last step of building a frame.
    pub fn seal(&self, counter: u8, data: &mut [u8]) {
        self.counter.write_raw(counter as u64 & 0xF, data);
        let crc = frame_crc(self.id, &data[..self.dlc as usize], self.crc.first_byte());
        self.crc.write_raw(crc as u64, data);
    }

    /// Encodes one LVDT frame carrying this corner alone (other corners of a
    /// shared message read as zero): for tests and single-corner tools.
    pub fn encode(&self, deflection_m: f64, deflection_rate_mps: f64, counter: u8) -> Frame {
        let mut data = [0u8; MAX_PAYLOAD];
        self.write_signals(deflection_m, deflection_rate_mps, &mut data);
        self.seal(counter, &mut data);
        Frame::from_buffer(self.id, data, self.dlc)
    }
}

impl CommandLayout {
    /// Writes this corner's setpoint (`current_a`, A, rounded to the
    /// signal's resolution and saturated to its range) and mode into `data`,
    /// leaving every other bit alone; returns whether the current fitted
    /// without saturating. [`Self::seal`] then adds the counter and CRC.
    pub fn write_signals(&self, current_a: f64, mode: Mode, data: &mut [u8]) -> bool {
        let fits = self.current_setpoint.encode(current_a, data);
        self.mode.write_raw(mode as u64, data);
        fits
    }

    /// Writes the message's counter (its low four bits) and then its CRC.
    pub fn seal(&self, counter: u8, data: &mut [u8]) {
        self.counter.write_raw(counter as u64 & 0xF, data);
        let crc = frame_crc(self.id, &data[..self.dlc as usize], self.crc.first_byte());
        self.crc.write_raw(crc as u64, data);
    }

    /// Encodes one command frame carrying this corner alone: `current_a`,
    /// `mode`, the low four bits of `counter`, and the CRC. Returns the
    /// frame and whether the current fitted without saturating.
    pub fn encode(&self, current_a: f64, mode: Mode, counter: u8) -> (Frame, bool) {
        let mut data = [0u8; MAX_PAYLOAD];
        let fits = self.write_signals(current_a, mode, &mut data);
        self.seal(counter, &mut data);
        (Frame::from_buffer(self.id, data, self.dlc), fits)
    }

    /// Decodes this corner's setpoint if the frame has the message's length
    /// or more, its CRC is right and its mode is one of the [`Mode`] table.
    pub fn decode(&self, data: &[u8]) -> Result<Setpoint, CommandDecodeError> {
        if data.len() < self.dlc as usize {
            return Err(CommandDecodeError::Short {
                len: data.len(),
                dlc: self.dlc,
            });
        }
        let data = &data[..self.dlc as usize];
        if frame_crc(self.id, data, self.crc.first_byte()) as u64 != self.crc.raw(data) {
            return Err(CommandDecodeError::WrongCrc);
        }
        let mode = match self.mode.raw(data) {
            0 => Mode::Passive,
            1 => Mode::SemiActive,
            2 => Mode::FailSafe,
            raw => return Err(CommandDecodeError::UnknownMode(raw)),
        };
        Ok(Setpoint {
            current_a: self.current_setpoint.decode(data),
            mode,
            counter: self.counter.raw(data) as u8,
        })
    }
}

/// One corner's setpoint as a command frame carries it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// The damper current, A.
    pub current_a: f64,
    /// What the current is: passive, from the control law, or fail-safe.
    pub mode: Mode,
    /// The message's rolling counter, 0..15.
    pub counter: u8,
}

/// Why a command frame does not decode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CommandDecodeError {
    /// Shorter than the DBC's length for the message.
    #[error("{len} bytes, shorter than the message's {dlc}")]
    Short {
        /// The frame's length, bytes.
        len: usize,
        /// The message's length in the DBC, bytes.
        dlc: u8,
    },
    /// The CRC byte does not match the frame.
    #[error("wrong CRC")]
    WrongCrc,
    /// The mode signal holds a value outside the `Mode` table.
    #[error("mode {0} is not passive (0), semi-active (1) or fail-safe (2)")]
    UnknownMode(u64),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_takes_every_can_length_and_refuses_the_others() {
        let bytes = [0xA5u8; MAX_PAYLOAD + 1];
        for len in 0..=MAX_PAYLOAD + 1 {
            let valid = len <= 8 || [12, 16, 20, 24, 32, 48, 64].contains(&len);
            match Frame::new(0x123, &bytes[..len]) {
                Ok(frame) => {
                    assert!(valid, "{len} bytes accepted");
                    assert_eq!(frame.id(), 0x123);
                    assert_eq!(frame.payload(), &bytes[..len]);
                    assert_eq!(frame.len(), len);
                }
                Err(e) => {
                    assert!(!valid, "{len} bytes refused");
                    assert_eq!(e, FrameLengthError { len });
                }
            }
        }
    }

    #[test]
    fn an_encoder_frame_is_cut_at_the_largest_payload() {
        let frame = Frame::from_buffer(0x10, [7; MAX_PAYLOAD], 200);
        assert_eq!(frame.len(), MAX_PAYLOAD);
        let frame = Frame::from_buffer(0x10, [7; MAX_PAYLOAD], 3);
        assert_eq!(frame.payload(), &[7, 7, 7]);
        assert_eq!(frame, Frame::new(0x10, &[7, 7, 7]).unwrap());
    }

    #[test]
    fn a_command_frame_decodes_as_its_setpoint_and_an_unknown_mode_as_an_error() {
        let settings = crate::files::config::test_support::load_shipped("damper-ecu.toml").settings;
        let command = settings.corners[0].command;
        for mode in [Mode::Passive, Mode::SemiActive, Mode::FailSafe] {
            let (frame, fits) = command.encode(0.75, mode, 5);
            assert!(fits);
            let setpoint = command.decode(frame.payload()).expect("decodes");
            assert_eq!(setpoint.mode, mode);
            assert_eq!(setpoint.counter, 5);
            assert!((setpoint.current_a - 0.75).abs() <= command.current_setpoint.resolution());
        }
        // Mode 3 with a right CRC: refused, never read as some mode.
        let mut data = [0u8; MAX_PAYLOAD];
        command.write_signals(0.75, Mode::SemiActive, &mut data);
        command.mode.write_raw(3, &mut data);
        command.seal(0, &mut data);
        assert_eq!(
            command.decode(&data[..command.dlc as usize]),
            Err(CommandDecodeError::UnknownMode(3))
        );
        let (mut frame, _) = command.encode(0.75, Mode::SemiActive, 0);
        assert_eq!(
            command.decode(&frame[..command.dlc as usize - 1]),
            Err(CommandDecodeError::Short {
                len: command.dlc as usize - 1,
                dlc: command.dlc
            })
        );
        frame[command.crc.first_byte()] ^= 1;
        assert_eq!(
            command.decode(frame.payload()),
            Err(CommandDecodeError::WrongCrc)
        );
    }
}
