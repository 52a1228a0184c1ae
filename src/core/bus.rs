//! CAN bus timing model: how many bits a frame puts on the wire, how long
//! that takes and how much of the bus a periodic schedule uses. Which frame
//! wins arbitration on emulated time is [`crate::sim::arbiter`], built on
//! these figures.
//!
//! Why this exists: the control period of the daemon is bounded below by the
//! bus, not only by the CPU. Every control period the ECU reads sensor frames
//! and writes damper commands; if those frames (plus the slow status traffic)
//! do not fit in the period at the configured bit rate, the loop silently
//! runs on stale data. This module answers "does it fit, and by how much".
//!
//! Everything here is pure: no I/O, no clock (time is always an argument).
//!
//! # Bit counts
//!
//! Bit counts follow Linux `include/linux/can/length.h` exactly (the
//! `can_frame_bits()` macro family as rewritten by Vincent Mailhol in 2023),
//! so figures agree with what the kernel itself uses for byte queue limits
//! and bus-load statistics:
//!
//! * the header constants (`CAN_FRAME_HEADER_SFF_BITS` = 19, …) count every
//!   field before the data field; the CRC field constants include the CRC
//!   delimiter and, for CAN FD, the stuff count and the fixed stuff bits;
//! * worst-case dynamic bit stuffing is `n + (n - 1) / 4` over the stuffed
//!   region (`can_bitstuffing_len()`): one stuff bit after the first five
//!   equal bits, then one every four bits. For Classical CAN the stuffed
//!   region is header + data + CRC field; for CAN FD it is header + data
//!   only, because the FD CRC field uses fixed stuff bits, already counted
//!   in its constant;
//! * the footer (ACK slot, ACK delimiter, 7 EOF bits) is never stuffed;
//! * the 3-bit intermission is part of the count here, as in the kernel's
//!   `can_frame_bytes()`: it is what separates the start of one frame from
//!   the start of the next on a saturated bus, so it is bus time that no
//!   other frame can use. That is why the kernel's own figures for an
//!   11-bit, 8-byte classical frame are 111 bits (no stuffing) and 135 bits
//!   (worst case).
//!
//! # Time
//!
//! Budgets work in seconds (`f64`), because they are design-time
//! calculations. The arbiter ([`crate::sim::arbiter::BusArbiter`]) works in integer nanoseconds (`u64`),
//! because it is a discrete-event model that must be bit-for-bit
//! reproducible: integer time has no rounding drift and no ordering
//! surprises, and one nanosecond is far below one bit time at any CAN rate
//! (125 ns at 8 Mbit/s).

#![forbid(unsafe_code)]

use std::fmt;

// ---------------------------------------------------------------------------
// Kernel constants (include/linux/can/length.h)
// ---------------------------------------------------------------------------

/// Classical CAN, 11-bit id: SOF 1, base id 11, RTR 1, IDE 1, FDF (r0) 1,
/// DLC 4. Everything before the data field, without stuffing.
pub const CAN_FRAME_HEADER_SFF_BITS: u32 = 19;
/// Classical CAN, 29-bit id: SOF 1, base id 11, SRR 1, IDE 1, id
/// extension 18, RTR 1, FDF (r1) 1, r0 1, DLC 4.
pub const CAN_FRAME_HEADER_EFF_BITS: u32 = 39;
/// CAN FD, 11-bit id: SOF 1, base id 11, RRS 1, IDE 1, FDF 1, res 1, BRS 1,
/// ESI 1, DLC 4.
pub const CANFD_FRAME_HEADER_SFF_BITS: u32 = 22;
/// CAN FD, 29-bit id: SOF 1, base id 11, SRR 1, IDE 1, id extension 18,
/// RRS 1, FDF 1, res 1, BRS 1, ESI 1, DLC 4.
pub const CANFD_FRAME_HEADER_EFF_BITS: u32 = 41;
/// Classical CAN CRC field: CRC-15 and the CRC delimiter.
pub const CAN_FRAME_CRC_FIELD_BITS: u32 = 16;
/// CAN FD CRC field for 0..=16 data bytes: stuff count 4, CRC-17, CRC
/// delimiter 1, fixed stuff bits 6.
pub const CANFD_FRAME_CRC17_FIELD_BITS: u32 = 28;
/// CAN FD CRC field for 20..=64 data bytes: stuff count 4, CRC-21, CRC
/// delimiter 1, fixed stuff bits 7.
pub const CANFD_FRAME_CRC21_FIELD_BITS: u32 = 33;
/// ACK slot 1, ACK delimiter 1, end of frame 7: everything after the CRC
/// field. Never stuffed.
pub const CAN_FRAME_FOOTER_BITS: u32 = 9;
/// First part of the inter-frame space, the minimum gap between two frames.
pub const CAN_INTERMISSION_BITS: u32 = 3;
/// Largest Classical CAN payload.
pub const CAN_MAX_DLEN: u8 = 8;
/// Largest CAN FD payload.
pub const CANFD_MAX_DLEN: u8 = 64;

/// Not a kernel constant: the part of a CAN FD 11-bit header that is sent at
/// the nominal bit rate even with bit-rate switching, SOF through BRS
/// (SOF 1, base id 11, RRS 1, IDE 1, FDF 1, res 1, BRS 1). The remaining
/// 5 header bits (ESI, DLC) are in the data phase. See [`FrameSpec::phase_bits`].
pub const CANFD_ARBITRATION_SFF_BITS: u32 = 17;
/// As [`CANFD_ARBITRATION_SFF_BITS`] for a 29-bit id: SOF 1, base id 11,
/// SRR 1, IDE 1, id extension 18, RRS 1, FDF 1, res 1, BRS 1.
pub const CANFD_ARBITRATION_EFF_BITS: u32 = 36;

const BITS_PER_BYTE: u32 = 8;
const NS_PER_S: f64 = 1e9;

/// Largest 11-bit identifier.
pub const CAN_SFF_MASK: u32 = 0x0000_07FF;
/// Largest 29-bit identifier.
pub const CAN_EFF_MASK: u32 = 0x1FFF_FFFF;

/// Worst-case length of a bit stream of `destuffed_len` bits after dynamic
/// bit stuffing: `can_bitstuffing_len()`.
///
/// The worst case alternates four dominant and four recessive bits after a
/// first bit, so that a stuff bit (itself the fifth equal bit of the next
/// run) lands every four bits: `n + (n - 1) / 4`. Saturates instead of
/// overflowing; `0` stays `0`.
pub const fn can_bitstuffing_len(destuffed_len: u32) -> u32 {
    destuffed_len.saturating_add(destuffed_len.saturating_sub(1) / 4)
}

const fn stuffed(bitstuffing: bool, destuffed_len: u32) -> u32 {
    if bitstuffing {
        can_bitstuffing_len(destuffed_len)
    } else {
        destuffed_len
    }
}

/// Number of bits on the wire of a CAN frame: the kernel's
/// `can_frame_bits(is_fd, is_eff, bitstuffing, intermission, data_len)`.
///
/// Like the kernel macro it does no sanitising of `data_len` (pass the
/// payload length actually sent: at most 8 for Classical CAN, a valid FD
/// length for CAN FD, 0 for remote frames); unlike the macro it saturates
/// instead of overflowing on absurd lengths. With `bitstuffing` false the
/// count is the best case (no dynamic stuff bits); CAN FD's fixed stuff bits
/// are always included. With `intermission` true the 3 intermission bits are
/// added, giving the start-of-frame to start-of-frame distance on a busy bus.
pub const fn can_frame_bits(
    is_fd: bool,
    is_eff: bool,
    bitstuffing: bool,
    intermission: bool,
    data_len: u32,
) -> u32 {
    let data_bits = data_len.saturating_mul(BITS_PER_BYTE);
    let tail = CAN_FRAME_FOOTER_BITS
        + if intermission {
            CAN_INTERMISSION_BITS
        } else {
            0
        };
    if is_fd {
        let header = if is_eff {
            CANFD_FRAME_HEADER_EFF_BITS
        } else {
            CANFD_FRAME_HEADER_SFF_BITS
        };
        let crc_field = if data_len <= 16 {
            CANFD_FRAME_CRC17_FIELD_BITS
        } else {
            CANFD_FRAME_CRC21_FIELD_BITS
        };
        stuffed(bitstuffing, header.saturating_add(data_bits)).saturating_add(crc_field + tail)
    } else {
        let header = if is_eff {
            CAN_FRAME_HEADER_EFF_BITS
        } else {
            CAN_FRAME_HEADER_SFF_BITS
        };
        let region = header
            .saturating_add(data_bits)
            .saturating_add(CAN_FRAME_CRC_FIELD_BITS);
        stuffed(bitstuffing, region).saturating_add(tail)
    }
}

/// Bytes of a CAN frame including the intermission, rounded up: the kernel's
/// `can_frame_bytes()`, the unit of CAN byte queue limits.
pub const fn can_frame_bytes(is_fd: bool, is_eff: bool, bitstuffing: bool, data_len: u32) -> u32 {
    can_frame_bits(is_fd, is_eff, bitstuffing, true, data_len).div_ceil(BITS_PER_BYTE)
}

/// Largest Classical CAN frame in bytes (29-bit id, 8 bytes, no stuffing,
/// with intermission): the kernel's `CAN_FRAME_LEN_MAX`.
pub const CAN_FRAME_LEN_MAX: u32 = can_frame_bytes(false, true, false, CAN_MAX_DLEN as u32);
/// Largest CAN FD frame in bytes (29-bit id, 64 bytes, no dynamic stuffing,
/// with intermission): the kernel's `CANFD_FRAME_LEN_MAX`.
pub const CANFD_FRAME_LEN_MAX: u32 = can_frame_bytes(true, true, false, CANFD_MAX_DLEN as u32);

/// Classical CAN DLC to payload length: DLC 9..=15 still carry 8 bytes.
pub const fn can_cc_dlc2len(dlc: u8) -> u8 {
    if dlc > CAN_MAX_DLEN {
        CAN_MAX_DLEN
    } else {
        dlc
    }
}

/// CAN FD DLC (low 4 bits used) to payload length: 0..=8, 12, 16, 20, 24,
/// 32, 48, 64.
pub const fn can_fd_dlc2len(dlc: u8) -> u8 {
    const DLC2LEN: [u8; 16] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64];
    DLC2LEN[(dlc & 0x0F) as usize]
}

/// Smallest CAN FD DLC whose payload holds `len` bytes; lengths above 64
/// map to DLC 15, as the kernel's `can_fd_len2dlc()` does.
pub const fn can_fd_len2dlc(len: u8) -> u8 {
    match len {
        0..=8 => len,
        9..=12 => 9,
        13..=16 => 10,
        17..=20 => 11,
        21..=24 => 12,
        25..=32 => 13,
        33..=48 => 14,
        _ => 15,
    }
}

/// Whether `len` bytes is the payload of some CAN frame: 0 to 8 (Classical
/// CAN or CAN FD) or one of CAN FD's 12, 16, 20, 24, 32, 48, 64.
pub const fn is_valid_payload_len(len: u64) -> bool {
    len <= 64 && canfd_sanitize_len(len as u8) as u64 == len
}

/// Round a payload length up to the next valid CAN FD length (the padding
/// the controller actually sends): the kernel's `canfd_sanitize_len()`.
pub const fn canfd_sanitize_len(len: u8) -> u8 {
    can_fd_dlc2len(can_fd_len2dlc(len))
}

// ---------------------------------------------------------------------------
// Frames and their timing
// ---------------------------------------------------------------------------

/// Whether to count dynamic stuff bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stuffing {
    /// No dynamic stuff bits: the shortest the frame can be.
    None,
    /// Worst-case dynamic stuffing: the longest the frame can be, the right
    /// figure for budgets and for bus occupancy in the arbiter.
    WorstCase,
}

impl Stuffing {
    const fn is_on(self) -> bool {
        matches!(self, Stuffing::WorstCase)
    }
}

/// The shape of one data frame on the bus, as far as timing is concerned.
///
/// Plain public fields so that a schedule can be written as a literal or
/// filled from configuration; [`FrameSpec::validate`] says whether the
/// combination is legal. The timing methods never panic on an illegal spec:
/// they time the frame the controller would actually send (Classical payload
/// clamped to 8 bytes as `can_cc_dlc2len` does, FD payload rounded up to a
/// valid length and capped at 64, `brs` ignored without `fd`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameSpec {
    /// CAN identifier without flags.
    pub id: u32,
    /// 29-bit identifier (CAN_EFF_FLAG) rather than 11-bit.
    pub extended_id: bool,
    /// CAN FD frame rather than Classical CAN.
    pub fd: bool,
    /// CAN FD bit-rate switch: data phase at the data bit rate.
    pub brs: bool,
    /// Payload bytes as written by the application (FD lengths that are
    /// not valid DLC lengths are padded up on the wire).
    pub payload_len: u8,
}

/// What is wrong with a [`FrameSpec`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameSpecError {
    /// The id does not fit 11 (or 29) bits.
    IdOutOfRange {
        /// The identifier given.
        id: u32,
        /// Whether it was meant as a 29-bit identifier.
        extended_id: bool,
    },
    /// A Classical CAN frame carries at most 8 bytes.
    ClassicPayloadTooLong {
        /// The payload length given, bytes.
        payload_len: u8,
    },
    /// A CAN FD frame carries at most 64 bytes.
    FdPayloadTooLong {
        /// The payload length given, bytes.
        payload_len: u8,
    },
    /// Bit-rate switching exists only in CAN FD.
    BrsWithoutFd,
}

impl fmt::Display for FrameSpecError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            FrameSpecError::IdOutOfRange { id, extended_id } => write!(
                f,
                "CAN id {id:#x} does not fit {} bits",
                if extended_id { 29 } else { 11 }
            ),
            FrameSpecError::ClassicPayloadTooLong { payload_len } => {
                write!(f, "classical CAN payload of {payload_len} bytes (max 8)")
            }
            FrameSpecError::FdPayloadTooLong { payload_len } => {
                write!(f, "CAN FD payload of {payload_len} bytes (max 64)")
            }
            FrameSpecError::BrsWithoutFd => {
                write!(f, "bit-rate switch set on a classical CAN frame")
            }
        }
    }
}

impl std::error::Error for FrameSpecError {}

/// Bits of one frame split by the bit rate they are sent at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PhaseBits {
    /// Bits at the nominal (arbitration) bit rate.
    pub nominal_bits: u32,
    /// Bits at the data bit rate; zero unless CAN FD with BRS.
    pub data_bits: u32,
}

impl PhaseBits {
    /// All bits of the frame.
    pub const fn total(&self) -> u32 {
        self.nominal_bits.saturating_add(self.data_bits)
    }

    /// Seconds these bits occupy the bus. A phase with no bits costs
    /// nothing even if its bit rate is zero, so a classical frame can be
    /// timed with `data_bitrate_bps` left at zero.
    pub fn tx_time_s(&self, rates: BusBitrates) -> f64 {
        phase_time(self.nominal_bits, rates.nominal_bitrate_bps)
            + phase_time(self.data_bits, rates.data_bitrate_bps)
    }

    /// Nanoseconds these bits occupy the bus, rounded up to a whole
    /// nanosecond (exact when a bit time is a whole number of nanoseconds,
    /// as it is for every common CAN rate). Saturates at `u64::MAX` for a
    /// zero or invalid rate, NaN maps to 0.
    pub fn tx_time_ns(&self, rates: BusBitrates) -> u64 {
        let ns = phase_time(self.nominal_bits, rates.nominal_bitrate_bps / NS_PER_S)
            + phase_time(self.data_bits, rates.data_bitrate_bps / NS_PER_S);
        ceil_ns(ns)
    }
}

fn phase_time(bits: u32, bitrate: f64) -> f64 {
    if bits == 0 {
        0.0
    } else {
        f64::from(bits) / bitrate
    }
}

/// Round up to whole nanoseconds, but do not turn an exact value polluted by
/// one ulp of division error into the next nanosecond.
fn ceil_ns(ns: f64) -> u64 {
    let nearest = ns.round();
    let v = if (ns - nearest).abs() <= 1e-9 * nearest.abs().max(1.0) {
        nearest
    } else {
        ns.ceil()
    };
    // `as` saturates: inf -> u64::MAX, NaN -> 0, negative -> 0.
    v as u64
}

impl FrameSpec {
    /// An 11-bit Classical CAN data frame.
    pub const fn classic(id: u32, payload_len: u8) -> Self {
        FrameSpec {
            id,
            extended_id: false,
            fd: false,
            brs: false,
            payload_len,
        }
    }

    /// A 29-bit Classical CAN data frame.
    pub const fn classic_extended(id: u32, payload_len: u8) -> Self {
        FrameSpec {
            id,
            extended_id: true,
            fd: false,
            brs: false,
            payload_len,
        }
    }

    /// An 11-bit CAN FD frame, with or without bit-rate switch.
    pub const fn fd(id: u32, payload_len: u8, brs: bool) -> Self {
        FrameSpec {
            id,
            extended_id: false,
            fd: true,
            brs,
            payload_len,
        }
    }

    /// A 29-bit CAN FD frame, with or without bit-rate switch.
    pub const fn fd_extended(id: u32, payload_len: u8, brs: bool) -> Self {
        FrameSpec {
            id,
            extended_id: true,
            fd: true,
            brs,
            payload_len,
        }
    }

    /// How the project puts a standard-id payload of `payload_len` bytes on
    /// the bus: up to 8 bytes as a Classical CAN frame, longer as a CAN FD
    /// frame with bit-rate switch (what the shell's FD socket sends).
    pub const fn for_payload(id: u32, payload_len: u8) -> Self {
        if payload_len > 8 {
            Self::fd(id, payload_len, true)
        } else {
            Self::classic(id, payload_len)
        }
    }

    /// Whether this is a frame a controller can send.
    pub fn validate(&self) -> Result<(), FrameSpecError> {
        let id_mask = if self.extended_id {
            CAN_EFF_MASK
        } else {
            CAN_SFF_MASK
        };
        if self.id & !id_mask != 0 {
            return Err(FrameSpecError::IdOutOfRange {
                id: self.id,
                extended_id: self.extended_id,
            });
        }
        if self.fd {
            if self.payload_len > CANFD_MAX_DLEN {
                return Err(FrameSpecError::FdPayloadTooLong {
                    payload_len: self.payload_len,
                });
            }
        } else {
            if self.brs {
                return Err(FrameSpecError::BrsWithoutFd);
            }
            if self.payload_len > CAN_MAX_DLEN {
                return Err(FrameSpecError::ClassicPayloadTooLong {
                    payload_len: self.payload_len,
                });
            }
        }
        Ok(())
    }

    /// Payload bytes actually on the wire: FD lengths padded up to the next
    /// valid DLC length (e.g. 9 -> 12, 33 -> 48), classical clamped to 8.
    pub const fn wire_payload_len(&self) -> u8 {
        if self.fd {
            canfd_sanitize_len(self.payload_len)
        } else {
            can_cc_dlc2len(self.payload_len)
        }
    }

    /// Bits on the wire including the intermission, per the kernel's
    /// `can_frame_bits(fd, eff, stuffing, true, wire_len)`.
    pub const fn bits(&self, stuffing: Stuffing) -> u32 {
        can_frame_bits(
            self.fd,
            self.extended_id,
            stuffing.is_on(),
            true,
            self.wire_payload_len() as u32,
        )
    }

    /// Bits split by bit rate; the two parts always add up to
    /// [`FrameSpec::bits`].
    ///
    /// For Classical CAN and for CAN FD without BRS every bit is at the
    /// nominal rate. For CAN FD with BRS, ISO 11898-1 switches to the data
    /// bit rate at the sample point of the BRS bit and back at the sample
    /// point of the CRC delimiter. Sample points are a bit-timing setting
    /// this model does not know, so it counts whole bits and rounds towards
    /// the slower rate:
    ///
    /// * nominal: SOF through BRS ([`CANFD_ARBITRATION_SFF_BITS`] /
    ///   [`CANFD_ARBITRATION_EFF_BITS`], with their share of worst-case stuff
    ///   bits), the CRC delimiter, the footer and the intermission;
    /// * data: ESI, DLC, data, their stuff bits, and the CRC field without
    ///   its delimiter (stuff count, CRC, fixed stuff bits).
    ///
    /// Counting the BRS bit and the CRC delimiter fully at the nominal rate
    /// overestimates the frame by less than two nominal bit times, which is
    /// the safe side for a budget.
    ///
    /// Worst-case stuff bits are shared out as the worst-case pattern places
    /// them: the stuffed stream is header + data, of which the arbitration
    /// prefix of `a` bits holds `(a - 1) / 4` stuff bits; the rest fall in
    /// the data phase. That keeps the total identical to the kernel's.
    pub const fn phase_bits(&self, stuffing: Stuffing) -> PhaseBits {
        let total = self.bits(stuffing);
        if !(self.fd && self.brs) {
            return PhaseBits {
                nominal_bits: total,
                data_bits: 0,
            };
        }
        let prefix = if self.extended_id {
            CANFD_ARBITRATION_EFF_BITS
        } else {
            CANFD_ARBITRATION_SFF_BITS
        };
        let nominal_bits = stuffed(stuffing.is_on(), prefix)
            + 1 // CRC delimiter
            + CAN_FRAME_FOOTER_BITS
            + CAN_INTERMISSION_BITS;
        PhaseBits {
            nominal_bits,
            data_bits: total - nominal_bits,
        }
    }

    /// Seconds on the bus with the given stuffing, intermission included.
    pub fn tx_time_s(&self, rates: BusBitrates, stuffing: Stuffing) -> f64 {
        self.phase_bits(stuffing).tx_time_s(rates)
    }

    /// Worst-case seconds on the bus: the figure for budgets.
    pub fn worst_case_tx_time_s(&self, rates: BusBitrates) -> f64 {
        self.tx_time_s(rates, Stuffing::WorstCase)
    }

    /// Worst-case nanoseconds on the bus, rounded up: what to pass to
    /// [`crate::sim::arbiter::BusArbiter::enqueue`].
    pub fn worst_case_tx_time_ns(&self, rates: BusBitrates) -> u64 {
        self.phase_bits(Stuffing::WorstCase).tx_time_ns(rates)
    }
}

/// Bit rates of a bus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusBitrates {
    /// Nominal (arbitration) bit rate in bit/s.
    pub nominal_bitrate_bps: f64,
    /// CAN FD data-phase bit rate in bit/s, used only by frames with BRS.
    pub data_bitrate_bps: f64,
}

impl BusBitrates {
    /// A Classical CAN bus (or CAN FD without BRS): one rate.
    pub const fn classic(nominal_bitrate_bps: f64) -> Self {
        BusBitrates {
            nominal_bitrate_bps,
            data_bitrate_bps: nominal_bitrate_bps,
        }
    }

    /// A CAN FD bus with a faster data phase.
    pub const fn fd(nominal_bitrate_bps: f64, data_bitrate_bps: f64) -> Self {
        BusBitrates {
            nominal_bitrate_bps,
            data_bitrate_bps,
        }
    }

    /// [`Self::fd`] with a data bit rate, [`Self::classic`] without: how
    /// a config's `[bus]` table and the tools' `--bitrate`/`--data-bitrate`
    /// name a bus.
    pub const fn new(nominal_bitrate_bps: f64, data_bitrate_bps: Option<f64>) -> Self {
        match data_bitrate_bps {
            Some(data) => Self::fd(nominal_bitrate_bps, data),
            None => Self::classic(nominal_bitrate_bps),
        }
    }

    /// The data-phase bit rate if it differs from the nominal one (a CAN FD
    /// bus with bit-rate switch), else `None`.
    pub fn data_phase(&self) -> Option<f64> {
        (self.data_bitrate_bps != self.nominal_bitrate_bps).then_some(self.data_bitrate_bps)
    }

    fn validate(&self) -> Result<(), BudgetError> {
        if positive_finite(self.nominal_bitrate_bps) && positive_finite(self.data_bitrate_bps) {
            Ok(())
        } else {
            Err(BudgetError::InvalidBitrate)
        }
    }
}

fn positive_finite(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

// ---------------------------------------------------------------------------
// Bus budget
// ---------------------------------------------------------------------------

/// A message sent at a fixed rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeriodicMessage<'a> {
    /// Name for reports (DBC message name).
    pub name: &'a str,
    /// The frame's shape.
    pub frame: FrameSpec,
    /// Frames per second; 0 for a message that is configured but silent.
    pub frames_per_s: f64,
}

/// One line of a [`BusBudget`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MessageLoad<'a> {
    /// The message's name, from its [`PeriodicMessage`].
    pub name: &'a str,
    /// CAN identifier without flags.
    pub id: u32,
    /// Worst-case bits per frame, intermission included.
    pub worst_case_bits: u32,
    /// Worst-case bus time per frame.
    pub worst_case_tx_time_s: f64,
    /// Frames per second, as given.
    pub frames_per_s: f64,
    /// Bus seconds used per second: `frames_per_s * worst_case_tx_time_s`.
    pub load_fraction: f64,
}

/// Worst-case bus load of a periodic schedule.
#[derive(Debug, Clone, PartialEq)]
pub struct BusBudget<'a> {
    /// One entry per input message, in input order.
    pub messages: Vec<MessageLoad<'a>>,
    /// Sum of the messages' load fractions. Above 1 the bus cannot carry
    /// the schedule at all; CAN practice keeps it well below (often 0.5-0.7)
    /// to leave room for error frames and retransmissions.
    pub total_load_fraction: f64,
}

impl BusBudget<'_> {
    /// Whether the total load is within `max_load_fraction`.
    pub fn fits(&self, max_load_fraction: f64) -> bool {
        self.total_load_fraction <= max_load_fraction
    }
}

/// Why a budget could not be computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BudgetError {
    /// Message `message_index` has an illegal frame.
    InvalidFrame {
        /// Index of the message in the input.
        message_index: usize,
        /// What is wrong with its frame.
        error: FrameSpecError,
    },
    /// Message `message_index` has a negative, infinite or NaN rate, or a
    /// non-positive fixed period.
    InvalidRate {
        /// Index of the message in the input.
        message_index: usize,
    },
    /// A bit rate is zero, negative, infinite or NaN.
    InvalidBitrate,
    /// The control period is zero, negative, infinite or NaN.
    InvalidPeriod,
    /// The load limit is not in (0, 1].
    InvalidMaxLoad,
    /// The fixed-rate messages alone already use `fixed_load_fraction` of
    /// the bus, at least the allowed maximum: no control period fits.
    Infeasible {
        /// Bus seconds per second the fixed-rate messages use.
        fixed_load_fraction: f64,
    },
}

impl fmt::Display for BudgetError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            BudgetError::InvalidFrame {
                message_index,
                error,
            } => {
                write!(f, "message #{message_index}: {error}")
            }
            BudgetError::InvalidRate { message_index } => {
                write!(
                    f,
                    "message #{message_index}: rate must be finite and non-negative"
                )
            }
            BudgetError::InvalidBitrate => write!(f, "bit rates must be finite and positive"),
            BudgetError::InvalidPeriod => write!(f, "control period must be finite and positive"),
            BudgetError::InvalidMaxLoad => write!(f, "maximum load must be in (0, 1]"),
            BudgetError::Infeasible {
                fixed_load_fraction,
            } => write!(
                f,
                "fixed-rate messages alone load the bus to {:.1} %",
                fixed_load_fraction * 100.0
            ),
        }
    }
}

impl std::error::Error for BudgetError {}

/// Worst-case load of each message and of the whole schedule.
pub fn bus_budget<'a>(
    messages: &[PeriodicMessage<'a>],
    rates: BusBitrates,
) -> Result<BusBudget<'a>, BudgetError> {
    rates.validate()?;
    let mut lines = Vec::with_capacity(messages.len());
    let mut total = 0.0;
    for (message_index, m) in messages.iter().enumerate() {
        m.frame
            .validate()
            .map_err(|error| BudgetError::InvalidFrame {
                message_index,
                error,
            })?;
        if !(m.frames_per_s.is_finite() && m.frames_per_s >= 0.0) {
            return Err(BudgetError::InvalidRate { message_index });
        }
        let tx = m.frame.worst_case_tx_time_s(rates);
        let load = m.frames_per_s * tx;
        total += load;
        lines.push(MessageLoad {
            name: m.name,
            id: m.frame.id,
            worst_case_bits: m.frame.bits(Stuffing::WorstCase),
            worst_case_tx_time_s: tx,
            frames_per_s: m.frames_per_s,
            load_fraction: load,
        });
    }
    Ok(BusBudget {
        messages: lines,
        total_load_fraction: total,
    })
}

/// How often a message of a control schedule is sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MessageRate {
    /// `frames` frames every control period (sensor reads, damper
    /// commands): scales with the period.
    PerControlPeriod {
        /// Frames per control period.
        frames: u32,
    },
    /// One frame every `period_s` seconds whatever the control period (a
    /// status or heartbeat message every 100 ms, say).
    FixedPeriod {
        /// Seconds between frames.
        period_s: f64,
    },
}

/// A message of a schedule that scales with the control period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScheduledMessage<'a> {
    /// Name for reports (DBC message name).
    pub name: &'a str,
    /// The frame's shape.
    pub frame: FrameSpec,
    /// How often it is sent.
    pub rate: MessageRate,
}

impl<'a> ScheduledMessage<'a> {
    /// The message as a fixed-rate message at control period
    /// `control_period_s`.
    pub fn at_period(&self, control_period_s: f64) -> PeriodicMessage<'a> {
        let frames_per_s = match self.rate {
            MessageRate::PerControlPeriod { frames } => f64::from(frames) / control_period_s,
            MessageRate::FixedPeriod { period_s } => 1.0 / period_s,
        };
        PeriodicMessage {
            name: self.name,
            frame: self.frame,
            frames_per_s,
        }
    }
}

/// The schedule at control period `control_period_s`, as a list of
/// fixed-rate messages for [`bus_budget`].
pub fn schedule_at_period<'a>(
    schedule: &[ScheduledMessage<'a>],
    control_period_s: f64,
) -> Vec<PeriodicMessage<'a>> {
    schedule
        .iter()
        .map(|m| m.at_period(control_period_s))
        .collect()
}

/// A schedule's worst-case demand split into the part that scales with the
/// control period and the part that does not.
struct Demand {
    /// Worst-case bus seconds needed per control period.
    per_period_s: f64,
    /// Worst-case bus seconds per second of the fixed-rate messages.
    fixed_load_fraction: f64,
}

fn check_schedule(schedule: &[ScheduledMessage<'_>]) -> Result<(), BudgetError> {
    for (message_index, m) in schedule.iter().enumerate() {
        m.frame
            .validate()
            .map_err(|error| BudgetError::InvalidFrame {
                message_index,
                error,
            })?;
        if let MessageRate::FixedPeriod { period_s } = m.rate {
            if !positive_finite(period_s) {
                return Err(BudgetError::InvalidRate { message_index });
            }
        }
    }
    Ok(())
}

fn demand(schedule: &[ScheduledMessage<'_>], rates: BusBitrates) -> Result<Demand, BudgetError> {
    rates.validate()?;
    check_schedule(schedule)?;
    let mut d = Demand {
        per_period_s: 0.0,
        fixed_load_fraction: 0.0,
    };
    for m in schedule {
        let tx = m.frame.worst_case_tx_time_s(rates);
        match m.rate {
            MessageRate::PerControlPeriod { frames } => d.per_period_s += f64::from(frames) * tx,
            MessageRate::FixedPeriod { period_s } => d.fixed_load_fraction += tx / period_s,
        }
    }
    Ok(d)
}

fn check_max_load(max_load_fraction: f64) -> Result<(), BudgetError> {
    if max_load_fraction.is_finite() && max_load_fraction > 0.0 && max_load_fraction <= 1.0 {
        Ok(())
    } else {
        Err(BudgetError::InvalidMaxLoad)
    }
}

/// Worst-case load of a scaling schedule at control period
/// `control_period_s`.
pub fn schedule_load_fraction(
    schedule: &[ScheduledMessage<'_>],
    control_period_s: f64,
    rates: BusBitrates,
) -> Result<f64, BudgetError> {
    if !positive_finite(control_period_s) {
        return Err(BudgetError::InvalidPeriod);
    }
    let d = demand(schedule, rates)?;
    Ok(d.per_period_s / control_period_s + d.fixed_load_fraction)
}

/// Shortest control period at which the schedule's worst-case load is at
/// most `max_load_fraction` at these bit rates.
///
/// The load is `per_period_s / period + fixed_load`, so the answer is
/// `per_period_s / (max_load - fixed_load)`. Returns 0 when no message
/// scales with the period (any period fits), and
/// [`BudgetError::Infeasible`] when the fixed-rate messages alone reach the
/// limit.
pub fn shortest_control_period_s(
    schedule: &[ScheduledMessage<'_>],
    rates: BusBitrates,
    max_load_fraction: f64,
) -> Result<f64, BudgetError> {
    check_max_load(max_load_fraction)?;
    let d = demand(schedule, rates)?;
    let headroom = max_load_fraction - d.fixed_load_fraction;
    if headroom <= 0.0 {
        return Err(BudgetError::Infeasible {
            fixed_load_fraction: d.fixed_load_fraction,
        });
    }
    Ok(d.per_period_s / headroom)
}

/// Bit rates needed to carry the schedule at control period
/// `control_period_s` within `max_load_fraction`.
///
/// CAN FD buses keep the data rate a fixed multiple of the nominal rate
/// (clock prescalers), so the data rate is `data_to_nominal_ratio` times the
/// nominal rate (ignored by frames without BRS; pass 1.0 for Classical CAN).
/// Every bit time then scales with 1 / nominal rate, and the load is
/// `sum(frames_per_s * (nominal_bits + data_bits / ratio)) / nominal_rate`,
/// which gives the rate in closed form. The result is the exact minimum;
/// round it up to a rate the controller supports.
pub fn required_bitrates(
    schedule: &[ScheduledMessage<'_>],
    control_period_s: f64,
    max_load_fraction: f64,
    data_to_nominal_ratio: f64,
) -> Result<BusBitrates, BudgetError> {
    check_max_load(max_load_fraction)?;
    if !positive_finite(control_period_s) {
        return Err(BudgetError::InvalidPeriod);
    }
    if !positive_finite(data_to_nominal_ratio) {
        return Err(BudgetError::InvalidBitrate);
    }
    check_schedule(schedule)?;
    // Nominal-rate-equivalent bits per second.
    let mut bits_per_s = 0.0;
    for m in schedule {
        let p = m.frame.phase_bits(Stuffing::WorstCase);
        let bits = f64::from(p.nominal_bits) + f64::from(p.data_bits) / data_to_nominal_ratio;
        bits_per_s += bits * m.at_period(control_period_s).frames_per_s;
    }
    let nominal = bits_per_s / max_load_fraction;
    Ok(BusBitrates::fd(nominal, nominal * data_to_nominal_ratio))
}

// ---------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------

#[cfg(test)]
mod tests {
    use super::*;

    // Pinned figures, computed by hand from include/linux/can/length.h
    // (can_frame_bits with intermission = true, i.e. can_frame_bytes' bits):
    //
    // Classical, 11-bit, 8 bytes:
    //   stuffed region = header 19 + data 64 + CRC field 16 = 99
    //   no stuffing:  99 + footer 9 + intermission 3          = 111
    //   worst case:   99 + (99 - 1) / 4 = 99 + 24 = 123; + 12 = 135
    // Classical, 29-bit, 8 bytes:
    //   region = 39 + 64 + 16 = 119
    //   no stuffing:  119 + 12                                = 131
    //   worst case:   119 + 118 / 4 = 119 + 29 = 148; + 12    = 160
    // CAN FD, 11-bit, 64 bytes (CRC21 since len > 16):
    //   stuffed region = header 22 + data 512 = 534
    //   no stuffing:  534 + CRC21 field 33 + 9 + 3            = 579
    //   worst case:   534 + 533 / 4 = 534 + 133 = 667; + 45   = 712
    // CAN FD, 29-bit, 64 bytes:
    //   region = 41 + 512 = 553
    //   no stuffing:  553 + 45                                = 598
    //   worst case:   553 + 552 / 4 = 553 + 138 = 691; + 45   = 736
    // CAN FD, 11-bit, 16 bytes (last CRC17 length):
    //   region = 22 + 128 = 150; no stuffing 150 + 28 + 12    = 190
    //   worst case: 150 + 149 / 4 = 150 + 37 = 187; + 40      = 227
    #[test]
    fn kernel_figures_classic_sff_8_bytes() {
        assert_eq!(can_frame_bits(false, false, false, true, 8), 111);
        assert_eq!(can_frame_bits(false, false, true, true, 8), 135);
        assert_eq!(FrameSpec::classic(0x123, 8).bits(Stuffing::None), 111);
        assert_eq!(FrameSpec::classic(0x123, 8).bits(Stuffing::WorstCase), 135);
    }

    #[test]
    fn kernel_figures_classic_eff_8_bytes() {
        assert_eq!(can_frame_bits(false, true, false, true, 8), 131);
        assert_eq!(can_frame_bits(false, true, true, true, 8), 160);
    }

    #[test]
    fn kernel_figures_fd_64_bytes() {
        assert_eq!(can_frame_bits(true, false, false, true, 64), 579);
        assert_eq!(can_frame_bits(true, false, true, true, 64), 712);
        assert_eq!(can_frame_bits(true, true, false, true, 64), 598);
        assert_eq!(can_frame_bits(true, true, true, true, 64), 736);
    }

    #[test]
    fn fd_crc17_crc21_boundary() {
        assert_eq!(can_frame_bits(true, false, false, true, 16), 190);
        assert_eq!(can_frame_bits(true, false, true, true, 16), 227);
        // 20 bytes: CRC21. 22 + 160 = 182; 182 + 33 + 12 = 227.
        assert_eq!(can_frame_bits(true, false, false, true, 20), 227);
    }

    #[test]
    fn without_intermission_is_three_bits_less() {
        for len in 0..=8 {
            for eff in [false, true] {
                for st in [false, true] {
                    assert_eq!(
                        can_frame_bits(false, eff, st, true, len),
                        can_frame_bits(false, eff, st, false, len) + 3
                    );
                }
            }
        }
    }

    /// The pre-2023 header gave the 0-byte overheads as
    /// CAN_FRAME_OVERHEAD_SFF = DIV_ROUND_UP(47, 8), _EFF (67, 8),
    /// CANFD_FRAME_OVERHEAD_SFF (67, 8) and _EFF (86, 8), the FD ones
    /// "assuming CRC21". The new macros agree with those bit counts.
    #[test]
    fn agrees_with_old_header_overheads() {
        assert_eq!(can_frame_bits(false, false, false, true, 0), 47);
        assert_eq!(can_frame_bits(false, true, false, true, 0), 67);
        // FD with a CRC21 field: 0-byte header + CRC21 field + 12.
        assert_eq!(
            CANFD_FRAME_HEADER_SFF_BITS + CANFD_FRAME_CRC21_FIELD_BITS + 12,
            67
        );
        assert_eq!(
            CANFD_FRAME_HEADER_EFF_BITS + CANFD_FRAME_CRC21_FIELD_BITS + 12,
            86
        );
    }

    #[test]
    fn kernel_max_frame_lengths_in_bytes() {
        // ceil(131 / 8) and ceil(598 / 8).
        assert_eq!(CAN_FRAME_LEN_MAX, 17);
        assert_eq!(CANFD_FRAME_LEN_MAX, 75);
    }

    #[test]
    fn bitstuffing_len_edge_cases() {
        assert_eq!(can_bitstuffing_len(0), 0);
        assert_eq!(can_bitstuffing_len(1), 1);
        assert_eq!(can_bitstuffing_len(5), 6);
        assert_eq!(can_bitstuffing_len(u32::MAX), u32::MAX);
        assert_eq!(can_frame_bits(true, true, true, true, u32::MAX), u32::MAX);
    }

    #[test]
    fn fd_length_rounds_up_to_next_valid_dlc_length() {
        const VALID: [u8; 16] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64];
        for len in 0..=u8::MAX {
            let s = canfd_sanitize_len(len);
            let expect = VALID.iter().copied().find(|&v| v >= len).unwrap_or(64);
            assert_eq!(s, expect, "len {len}");
        }
        for dlc in 0..=u8::MAX {
            assert_eq!(can_fd_len2dlc(can_fd_dlc2len(dlc)), dlc & 0x0F);
        }
        assert_eq!(FrameSpec::fd(1, 9, false).wire_payload_len(), 12);
        assert_eq!(FrameSpec::fd(1, 33, false).wire_payload_len(), 48);
        assert_eq!(
            FrameSpec::fd(1, 9, true).bits(Stuffing::WorstCase),
            FrameSpec::fd(1, 12, true).bits(Stuffing::WorstCase)
        );
        // 17 bytes pad to 20 and take the CRC21 field.
        assert_eq!(FrameSpec::fd(1, 17, false).bits(Stuffing::None), 227);
    }

    #[test]
    fn validation() {
        assert_eq!(FrameSpec::classic(0x7FF, 8).validate(), Ok(()));
        assert!(matches!(
            FrameSpec::classic(0x800, 8).validate(),
            Err(FrameSpecError::IdOutOfRange { .. })
        ));
        assert_eq!(
            FrameSpec::classic_extended(0x1FFF_FFFF, 8).validate(),
            Ok(())
        );
        assert!(FrameSpec::classic_extended(0x2000_0000, 8)
            .validate()
            .is_err());
        assert_eq!(
            FrameSpec::classic(1, 9).validate(),
            Err(FrameSpecError::ClassicPayloadTooLong { payload_len: 9 })
        );
        assert_eq!(
            FrameSpec::fd(1, 65, true).validate(),
            Err(FrameSpecError::FdPayloadTooLong { payload_len: 65 })
        );
        let mut f = FrameSpec::classic(1, 8);
        f.brs = true;
        assert_eq!(f.validate(), Err(FrameSpecError::BrsWithoutFd));
        // Timing an illegal spec does not panic: it times what would be sent.
        assert_eq!(FrameSpec::classic(1, 200).bits(Stuffing::None), 111);
        assert_eq!(f.phase_bits(Stuffing::None).data_bits, 0);
    }

    #[test]
    fn phase_split_adds_up_and_matches_hand_count() {
        for fd in [false, true] {
            for brs in [false, true] {
                for eff in [false, true] {
                    for len in 0..=64u8 {
                        for st in [Stuffing::None, Stuffing::WorstCase] {
                            let f = FrameSpec {
                                id: 1,
                                extended_id: eff,
                                fd,
                                brs,
                                payload_len: len,
                            };
                            let p = f.phase_bits(st);
                            assert_eq!(p.total(), f.bits(st));
                            if !(fd && brs) {
                                assert_eq!(p.data_bits, 0);
                            } else {
                                assert!(p.data_bits > 0);
                            }
                        }
                    }
                }
            }
        }
        // FD 11-bit 64 bytes BRS, worst case: nominal = stuffed SOF..BRS
        // (17 + 16/4 = 21) + CRC delimiter 1 + footer 9 + intermission 3 = 34;
        // data = 712 - 34 = 678.
        let p = FrameSpec::fd(0x10, 64, true).phase_bits(Stuffing::WorstCase);
        assert_eq!(
            p,
            PhaseBits {
                nominal_bits: 34,
                data_bits: 678
            }
        );
        // Without stuffing: 17 + 1 + 9 + 3 = 30 nominal, 579 - 30 = 549 data.
        let p = FrameSpec::fd(0x10, 64, true).phase_bits(Stuffing::None);
        assert_eq!(
            p,
            PhaseBits {
                nominal_bits: 30,
                data_bits: 549
            }
        );
        // 29-bit: prefix 36 + 35/4 = 44; + 13 = 57 nominal; 736 - 57 = 679.
        let p = FrameSpec::fd_extended(0x10, 64, true).phase_bits(Stuffing::WorstCase);
        assert_eq!(
            p,
            PhaseBits {
                nominal_bits: 57,
                data_bits: 679
            }
        );
    }

    #[test]
    fn transmission_times() {
        let r = BusBitrates::classic(500_000.0);
        // 135 bits * 2 us.
        let f = FrameSpec::classic(0x100, 8);
        assert!((f.worst_case_tx_time_s(r) - 270e-6).abs() < 1e-15);
        assert_eq!(f.worst_case_tx_time_ns(r), 270_000);
        assert_eq!(f.phase_bits(Stuffing::None).tx_time_ns(r), 222_000);
        // FD with BRS at 500k / 2M: 34 * 2000 ns + 678 * 500 ns = 407 us.
        let r = BusBitrates::fd(500_000.0, 2_000_000.0);
        let f = FrameSpec::fd(0x100, 64, true);
        assert_eq!(f.worst_case_tx_time_ns(r), 407_000);
        assert!((f.worst_case_tx_time_s(r) - 407e-6).abs() < 1e-15);
        // Same frame without BRS: all 712 bits at 500k.
        let f = FrameSpec::fd(0x100, 64, false);
        assert_eq!(f.worst_case_tx_time_ns(r), 1_424_000);
        // A classical frame is not affected by the data rate, even zero.
        let f = FrameSpec::classic(0x100, 8);
        let r0 = BusBitrates::fd(500_000.0, 0.0);
        assert_eq!(f.worst_case_tx_time_ns(r0), 270_000);
        // 800 kbit/s: 1250 ns per bit, 135 bits = 168750 ns exactly.
        assert_eq!(
            f.worst_case_tx_time_ns(BusBitrates::classic(800_000.0)),
            168_750
        );
        // A non-integer bit time rounds up: 1/3 Mbit -> 3000 ns, 8 Mbit ->
        // 125 ns; 3 Mbit/s data phase: 678 / 3e6 s = 226000 ns.
        let r = BusBitrates::fd(1_000_000.0, 3_000_000.0);
        let ns = FrameSpec::fd(1, 64, true).worst_case_tx_time_ns(r);
        assert_eq!(ns, 34_000 + 226_000);
        // Invalid rates do not panic.
        assert_eq!(f.worst_case_tx_time_ns(BusBitrates::classic(0.0)), u64::MAX);
        assert_eq!(f.worst_case_tx_time_ns(BusBitrates::classic(f64::NAN)), 0);
    }

    fn sensor_schedule() -> Vec<ScheduledMessage<'static>> {
        vec![
            // Four wheel sensors and four damper commands per period.
            ScheduledMessage {
                name: "WheelSensors",
                frame: FrameSpec::classic(0x100, 8),
                rate: MessageRate::PerControlPeriod { frames: 4 },
            },
            ScheduledMessage {
                name: "DamperCommand",
                frame: FrameSpec::classic(0x080, 8),
                rate: MessageRate::PerControlPeriod { frames: 4 },
            },
            ScheduledMessage {
                name: "EcuStatus",
                frame: FrameSpec::classic(0x700, 8),
                rate: MessageRate::FixedPeriod { period_s: 0.1 },
            },
        ]
    }

    #[test]
    fn budget_sums_messages() {
        let r = BusBitrates::classic(500_000.0);
        let msgs = [
            PeriodicMessage {
                name: "a",
                frame: FrameSpec::classic(0x10, 8),
                frames_per_s: 1000.0,
            },
            PeriodicMessage {
                name: "b",
                frame: FrameSpec::classic(0x20, 0),
                frames_per_s: 100.0,
            },
        ];
        let b = bus_budget(&msgs, r).unwrap();
        assert_eq!(b.messages.len(), 2);
        assert_eq!(b.messages[0].worst_case_bits, 135);
        // 1000 * 270 us = 0.27.
        assert!((b.messages[0].load_fraction - 0.27).abs() < 1e-12);
        // 0 bytes: region 35, 35 + 34/4 = 43, + 12 = 55 bits = 110 us; x100.
        assert_eq!(b.messages[1].worst_case_bits, 55);
        assert!((b.messages[1].load_fraction - 0.011).abs() < 1e-12);
        assert!((b.total_load_fraction - 0.281).abs() < 1e-12);
        assert!(b.fits(0.3) && !b.fits(0.28));

        let bad = [PeriodicMessage {
            name: "x",
            frame: FrameSpec::classic(0x10, 9),
            frames_per_s: 1.0,
        }];
        assert!(matches!(
            bus_budget(&bad, r),
            Err(BudgetError::InvalidFrame {
                message_index: 0,
                ..
            })
        ));
        let bad = [PeriodicMessage {
            name: "x",
            frame: FrameSpec::classic(0x10, 8),
            frames_per_s: -1.0,
        }];
        assert_eq!(
            bus_budget(&bad, r),
            Err(BudgetError::InvalidRate { message_index: 0 })
        );
        assert_eq!(
            bus_budget(&[], BusBitrates::classic(0.0)),
            Err(BudgetError::InvalidBitrate)
        );
    }

    #[test]
    fn scaling_schedule_period_and_bitrate() {
        let s = sensor_schedule();
        let r = BusBitrates::classic(500_000.0);
        // 8 frames * 270 us = 2.16 ms per period; status 270 us / 0.1 s =
        // 0.0027. At 10 ms: 0.216 + 0.0027.
        let l = schedule_load_fraction(&s, 0.01, r).unwrap();
        assert!((l - 0.2187).abs() < 1e-12);
        // Agrees with the list form.
        let b = bus_budget(&schedule_at_period(&s, 0.01), r).unwrap();
        assert!((b.total_load_fraction - l).abs() < 1e-12);

        // Shortest period at 50 %: 2.16 ms / (0.5 - 0.0027).
        let p = shortest_control_period_s(&s, r, 0.5).unwrap();
        assert!((p - 2.16e-3 / 0.4973).abs() < 1e-15);
        assert!((schedule_load_fraction(&s, p, r).unwrap() - 0.5).abs() < 1e-12);
        assert!(schedule_load_fraction(&s, p * 0.99, r).unwrap() > 0.5);

        // Bit rate for a 2 ms period at 50 %: bits per second
        // (8 * 135 / 0.002 + 135 / 0.1) / 0.5 = (540000 + 1350) / 0.5.
        let br = required_bitrates(&s, 0.002, 0.5, 1.0).unwrap();
        assert!((br.nominal_bitrate_bps - 1_082_700.0).abs() < 1e-6);
        assert!((schedule_load_fraction(&s, 0.002, br).unwrap() - 0.5).abs() < 1e-12);

        // Fixed traffic alone over the limit.
        let heavy = [ScheduledMessage {
            name: "Flood",
            frame: FrameSpec::classic(0x1, 8),
            rate: MessageRate::FixedPeriod { period_s: 270e-6 },
        }];
        assert!(matches!(
            shortest_control_period_s(&heavy, r, 0.9),
            Err(BudgetError::Infeasible { .. })
        ));
        // No per-period traffic: any period fits.
        assert_eq!(shortest_control_period_s(&s[2..], r, 0.5), Ok(0.0));
        assert_eq!(
            shortest_control_period_s(&s, r, 1.5),
            Err(BudgetError::InvalidMaxLoad)
        );
        assert_eq!(
            schedule_load_fraction(&s, 0.0, r),
            Err(BudgetError::InvalidPeriod)
        );
    }

    #[test]
    fn required_bitrates_with_brs() {
        let s = [ScheduledMessage {
            name: "Fd",
            frame: FrameSpec::fd(0x10, 64, true),
            rate: MessageRate::PerControlPeriod { frames: 2 },
        }];
        let br = required_bitrates(&s, 0.001, 0.5, 4.0).unwrap();
        assert!((br.data_bitrate_bps / br.nominal_bitrate_bps - 4.0).abs() < 1e-12);
        // (34 + 678 / 4) * 2000 / 0.5 = 203.5 * 4000.
        assert!((br.nominal_bitrate_bps - 814_000.0).abs() < 1e-6);
        assert!((schedule_load_fraction(&s, 0.001, br).unwrap() - 0.5).abs() < 1e-12);
    }
}
