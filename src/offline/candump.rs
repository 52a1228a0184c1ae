//! candump logs: the one parser of the project, used by `damper-lab decode`
//! and by the vcan tests, so what the tests read is what users see.
//!
//! Both of can-utils' formats are read: the log format of `candump -L`
//! (`(1700000000.123456) vcan0 110#0011223344556677`, CAN FD as
//! `110##1<data>`, remote frames as `110#R`) and the default screen format
//! (`vcan0  110   [8]  00 11 22 33 44 55 66 77`). A line that is not a frame
//! is an error with its reason, never a silent skip: a log that decodes
//! "fine" while half of it was unreadable would hide the fault you look for.

use std::fmt;

/// Classic CAN carries at most 8 bytes, CAN FD at most 64.
pub const CLASSIC_MAX_LEN: usize = 8;
/// Largest CAN FD payload.
pub const FD_MAX_LEN: usize = 64;
/// Valid CAN FD payload lengths (the DLC table of ISO 11898-1).
pub const FD_LENGTHS: [usize; 16] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64];

/// One frame of a candump log.
#[derive(Debug, Clone, PartialEq)]
pub struct CandumpFrame {
    /// Seconds since the epoch (log format) or `None` (screen format without `-t`).
    pub timestamp_s: Option<f64>,
    /// The interface name as logged.
    pub interface: String,
    /// The identifier without flag bits.
    pub id: u32,
    /// 29-bit identifier (eight hex digits in the log).
    pub extended: bool,
    /// CAN FD frame (`##` in the log format).
    pub fd: bool,
    /// CAN FD bit-rate switch: the data phase went at the data bit rate
    /// (flag bit 0 after `##`; false for classic frames and the screen
    /// format, which does not print it).
    pub brs: bool,
    /// CAN FD error state indicator: the sender was error-passive (flag bit
    /// 1 after `##`).
    pub esi: bool,
    /// Remote transmission request (`#R`).
    pub remote: bool,
    /// Error frame (candump logs them with the CAN_ERR_FLAG id `20000xxx`).
    pub error: bool,
    /// The payload.
    pub data: Vec<u8>,
}

/// Why a line is not a frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CandumpErrorKind {
    /// The line is not valid UTF-8 (binary garbage in the log).
    NotUtf8,
    /// The line does not have the shape of either format.
    Malformed(&'static str),
    /// A hex field that is not hex.
    BadHex,
    /// More bytes than the frame type carries (8 classic, 64 FD), or an FD
    /// length that is not one of the DLC table's.
    BadLength(usize),
    /// An identifier beyond 11 bits written as standard, or beyond 29 bits.
    BadId,
}

/// A line that could not be read, with its 1-based line number.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CandumpError {
    /// 1-based line number in the log.
    pub line: usize,
    /// What is wrong with it.
    pub kind: CandumpErrorKind,
}

impl fmt::Display for CandumpErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CandumpErrorKind::NotUtf8 => write!(f, "not UTF-8 text"),
            CandumpErrorKind::Malformed(why) => write!(f, "not a candump frame: {why}"),
            CandumpErrorKind::BadHex => write!(f, "not hexadecimal"),
            CandumpErrorKind::BadLength(n) => write!(f, "{n} data bytes: not a valid CAN length"),
            CandumpErrorKind::BadId => write!(f, "identifier out of range for its format"),
        }
    }
}

impl fmt::Display for CandumpError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "line {}: {}", self.line, self.kind)
    }
}

impl std::error::Error for CandumpError {}

fn hex_bytes(text: &str) -> Result<Vec<u8>, CandumpErrorKind> {
    if text.len() % 2 != 0 {
        return Err(CandumpErrorKind::Malformed("odd number of hex digits"));
    }
    (0..text.len())
        .step_by(2)
        .map(|i| {
            text.get(i..i + 2)
                .and_then(|b| u8::from_str_radix(b, 16).ok())
                .ok_or(CandumpErrorKind::BadHex)
        })
        .collect()
}

/// The flags nibble after `##` (linux/can.h: CANFD_BRS, CANFD_ESI).
const FD_FLAG_BRS: u8 = 0x01;
const FD_FLAG_ESI: u8 = 0x02;

/// candump's CAN_ERR_FLAG in the printed id.
const ERR_FLAG: u32 = 0x2000_0000;

fn parse_id(text: &str) -> Result<(u32, bool, bool), CandumpErrorKind> {
    if text.is_empty() || text.len() > 8 {
        return Err(CandumpErrorKind::BadId);
    }
    let raw = u32::from_str_radix(text, 16).map_err(|_| CandumpErrorKind::BadHex)?;
    // candump prints 3 digits for standard and 8 for extended ids.
    let extended = text.len() > 3;
    if extended {
        let error = raw & ERR_FLAG != 0;
        let id = raw & 0x1FFF_FFFF;
        Ok((id, true, error))
    } else if raw > 0x7FF {
        Err(CandumpErrorKind::BadId)
    } else {
        Ok((raw, false, false))
    }
}

fn check_len(len: usize, fd: bool) -> Result<(), CandumpErrorKind> {
    let ok = if fd {
        FD_LENGTHS.contains(&len)
    } else {
        len <= CLASSIC_MAX_LEN
    };
    if ok {
        Ok(())
    } else {
        Err(CandumpErrorKind::BadLength(len))
    }
}

/// Parses one line (`line_no` 1-based, for the error). `Ok(None)` for a blank line.
pub fn parse_line(line_no: usize, line: &str) -> Result<Option<CandumpFrame>, CandumpError> {
    let err = |kind| CandumpError {
        line: line_no,
        kind,
    };
    let line = line.trim();
    if line.is_empty() {
        return Ok(None);
    }
    let mut parts = line.split_whitespace().peekable();
    let timestamp_s = match parts.peek() {
        Some(first) if first.starts_with('(') => {
            let ts = parts.next().unwrap_or_default();
            let inner = ts.trim_start_matches('(').trim_end_matches(')');
            Some(
                inner
                    .parse::<f64>()
                    .ok()
                    .filter(|t| t.is_finite())
                    .ok_or(err(CandumpErrorKind::Malformed(
                        "timestamp is not a number",
                    )))?,
            )
        }
        _ => None,
    };
    let interface = parts
        .next()
        .ok_or(err(CandumpErrorKind::Malformed("no interface")))?
        .to_string();
    let frame = parts
        .next()
        .ok_or(err(CandumpErrorKind::Malformed("no frame")))?;
    if let Some((id_text, rest)) = frame.split_once('#') {
        // Log format.
        let (id, extended, error) = parse_id(id_text).map_err(err)?;
        let (fd, fd_flags, remote, data) = if let Some(fd_rest) = rest.strip_prefix('#') {
            // `##<flags nibble><data>`
            let flags = fd_rest.get(..1).ok_or(err(CandumpErrorKind::Malformed(
                "CAN FD frame without flags",
            )))?;
            let flags = u8::from_str_radix(flags, 16).map_err(|_| err(CandumpErrorKind::BadHex))?;
            (true, flags, false, hex_bytes(&fd_rest[1..]).map_err(err)?)
        } else if rest.starts_with('R') || rest.starts_with('r') {
            (false, 0, true, Vec::new())
        } else {
            (false, 0, false, hex_bytes(rest).map_err(err)?)
        };
        check_len(data.len(), fd).map_err(err)?;
        if parts.next().is_some() && !fd {
            // `candump -L` prints nothing after the frame.
            return Err(err(CandumpErrorKind::Malformed("text after the frame")));
        }
        return Ok(Some(CandumpFrame {
            timestamp_s,
            interface,
            id,
            extended,
            fd,
            brs: fd_flags & FD_FLAG_BRS != 0,
            esi: fd_flags & FD_FLAG_ESI != 0,
            remote,
            error,
            data,
        }));
    }
    // Screen format: `iface ID [n] B0 B1 ...` (FD: `[nn]` with two digits).
    let (id, extended, error) = parse_id(frame).map_err(err)?;
    let len_field = parts
        .next()
        .ok_or(err(CandumpErrorKind::Malformed("no [length]")))?;
    if !(len_field.starts_with('[') && len_field.ends_with(']')) {
        return Err(err(CandumpErrorKind::Malformed("no [length]")));
    }
    let fd = len_field.len() == 4;
    let len: usize = len_field[1..len_field.len() - 1]
        .parse()
        .map_err(|_| err(CandumpErrorKind::Malformed("length is not a number")))?;
    check_len(len, fd).map_err(err)?;
    let rest: Vec<&str> = parts.collect();
    let remote = rest
        .first()
        .is_some_and(|r| r.eq_ignore_ascii_case("remote"));
    let data = if remote {
        Vec::new()
    } else {
        if rest.len() != len {
            return Err(err(CandumpErrorKind::Malformed(
                "byte count differs from [length]",
            )));
        }
        rest.iter()
            .map(|b| {
                if b.len() == 2 {
                    u8::from_str_radix(b, 16).map_err(|_| CandumpErrorKind::BadHex)
                } else {
                    Err(CandumpErrorKind::BadHex)
                }
            })
            .collect::<Result<Vec<u8>, _>>()
            .map_err(err)?
    };
    Ok(Some(CandumpFrame {
        timestamp_s,
        interface,
        id,
        extended,
        fd,
        brs: false,
        esi: false,
        remote,
        error,
        data,
    }))
}

/// One line of a log as [`parse_line`] reads it: a frame, a blank line
/// (`Ok(None)`) or the reason it is not a frame.
pub type LogLine = Result<Option<CandumpFrame>, CandumpError>;

/// Reads a log from `reader` line by line, calling `each` with every line's
/// 1-based number and what it is, in order, holding one line at a time.
/// Bytes that are not UTF-8 make that one line an error. A line longer than
/// `max_line` bytes ends the reading with an `InvalidData` error naming it
/// (a file that is not a log: `/dev/zero`, a binary); an error of `each`
/// ends it too.
pub fn read_lines(
    mut reader: impl std::io::BufRead,
    max_line: usize,
    mut each: impl FnMut(usize, LogLine) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let mut buf = Vec::new();
    let mut line_no = 0;
    loop {
        buf.clear();
        let limit = (max_line as u64).saturating_add(2);
        let n = std::io::BufRead::read_until(
            &mut std::io::Read::take(&mut reader, limit),
            b'\n',
            &mut buf,
        )?;
        if n == 0 && line_no > 0 {
            return Ok(());
        }
        line_no += 1;
        let ended = buf.last() == Some(&b'\n');
        if ended {
            buf.pop();
        }
        if buf.len() > max_line {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("line {line_no} is longer than {max_line} bytes: not a file of this kind"),
            ));
        }
        let line = match std::str::from_utf8(&buf) {
            Err(_) => Err(CandumpError {
                line: line_no,
                kind: CandumpErrorKind::NotUtf8,
            }),
            Ok(text) => parse_line(line_no, text),
        };
        each(line_no, line)?;
        if !ended {
            return Ok(());
        }
    }
}

/// Reads a whole log: frames in order, and the lines that were not frames.
/// Bytes that are not UTF-8 make that one line an error, not the whole log.
pub fn parse_log(bytes: &[u8]) -> (Vec<CandumpFrame>, Vec<CandumpError>) {
    let mut frames = Vec::new();
    let mut errors = Vec::new();
    read_lines(bytes, usize::MAX, |_, line| {
        match line {
            Ok(Some(frame)) => frames.push(frame),
            Ok(None) => {}
            Err(e) => errors.push(e),
        }
        Ok(())
    })
    .expect("a slice reads without an I/O error, and no line is too long");
    (frames, errors)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_log_format() {
        let f = parse_line(1, "(1700000000.500000) vcan0 110#2EFB881303000018")
            .unwrap()
            .unwrap();
        assert_eq!(f.timestamp_s, Some(1_700_000_000.5));
        assert_eq!(f.interface, "vcan0");
        assert_eq!(
            (f.id, f.extended, f.fd, f.remote),
            (0x110, false, false, false)
        );
        assert_eq!(f.data, [0x2E, 0xFB, 0x88, 0x13, 0x03, 0x00, 0x00, 0x18]);
    }

    #[test]
    fn reads_the_screen_format() {
        let f = parse_line(1, "  vcan0  120   [4]  01 02 0A FF")
            .unwrap()
            .unwrap();
        assert_eq!(f.timestamp_s, None);
        assert_eq!(f.id, 0x120);
        assert_eq!(f.data, [1, 2, 10, 255]);
    }

    #[test]
    fn reads_fd_extended_remote_and_error_frames() {
        let fd = parse_line(1, "(1.0) can0 111##1000102030405060708090A0B")
            .unwrap()
            .unwrap();
        assert!(fd.fd && fd.brs && !fd.esi);
        assert_eq!(fd.data.len(), 12);
        let slow = parse_line(1, "(1.0) can0 111##2000102030405060708090A0B")
            .unwrap()
            .unwrap();
        assert!(slow.fd && !slow.brs && slow.esi);
        let ext = parse_line(1, "(1.0) can0 18DAF110#00").unwrap().unwrap();
        assert!(ext.extended && !ext.error);
        assert_eq!(ext.id, 0x18DA_F110);
        let rtr = parse_line(1, "(1.0) can0 110#R").unwrap().unwrap();
        assert!(rtr.remote && rtr.data.is_empty());
        let error = parse_line(1, "(1.0) can0 20000040#0000000000000000")
            .unwrap()
            .unwrap();
        assert!(error.error);
        assert_eq!(error.id, 0x40);
    }

    #[test]
    fn refuses_what_is_not_a_frame_with_the_reason() {
        let kind = |l| parse_line(7, l).unwrap_err().kind;
        assert_eq!(
            kind("(1.0) vcan0 110#001122334455667788"),
            CandumpErrorKind::BadLength(9)
        );
        assert_eq!(
            kind("(1.0) vcan0 110##1001122334455667788"),
            CandumpErrorKind::BadLength(9)
        );
        assert_eq!(kind("(1.0) vcan0 110#0G"), CandumpErrorKind::BadHex);
        assert_eq!(kind("(1.0) vcan0 800#00"), CandumpErrorKind::BadId);
        assert!(matches!(
            kind("(x) vcan0 110#00"),
            CandumpErrorKind::Malformed(_)
        ));
        assert!(matches!(kind("hello"), CandumpErrorKind::Malformed(_)));
        assert!(matches!(
            kind("vcan0 110 [2] 00"),
            CandumpErrorKind::Malformed(_)
        ));
        assert_eq!(parse_line(7, "x").unwrap_err().line, 7);
    }

    #[test]
    fn a_non_utf8_line_is_one_error_and_the_rest_is_read() {
        let mut log = b"(1.0) vcan0 110#00\n".to_vec();
        log.extend_from_slice(b"\xff\xfe garbage\n");
        log.extend_from_slice(b"(2.0) vcan0 120#01\n");
        let (frames, errors) = parse_log(&log);
        assert_eq!(frames.len(), 2);
        assert_eq!(
            errors,
            [CandumpError {
                line: 2,
                kind: CandumpErrorKind::NotUtf8
            }]
        );
    }

    #[test]
    fn never_panics_on_garbage() {
        let mut state = 0x1234_5678u64;
        for _ in 0..20_000 {
            let mut line = Vec::new();
            for _ in 0..(state % 40) {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                line.push(b"(0123456789.#RrABCDEFabcdef vcan[] \xff"[(state >> 33) as usize % 36]);
            }
            let _ = parse_log(&line);
        }
    }
}
