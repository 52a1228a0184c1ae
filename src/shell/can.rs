//! The CAN side of the shell: raw SocketCAN sockets through the `socketcan`
//! crate, behind a small trait so the run loops can be tested over channels.

use embedded_can::{Frame as _, Id};
use socketcan::id::FdFlags;
use socketcan::{CanAnyFrame, CanFdFrame, CanFilter, CanFrame, SocketOptions};
use std::future::Future;
use std::io;
use std::time::SystemTime;

use crate::core::contract::{Frame, FrameLengthError};

/// One received frame, copied out of the socket (no allocation), with what
/// the kernel said about it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RxFrame {
    /// The frame. For an error frame, `frame.id` holds the error class bits
    /// (the can_id without CAN_ERR_FLAG) and the payload the details.
    pub frame: Frame,
    /// An error frame the kernel reported (bus-off, error-passive, no ACK, ...).
    pub error: bool,
    /// Kernel receive timestamp (SO_TIMESTAMPNS), when available: the age of
    /// the frame is judged by it, not by when the loop got to it.
    pub rx_time: Option<SystemTime>,
}

impl RxFrame {
    /// A data frame received now (no kernel timestamp), if `payload` has
    /// the length of a CAN frame.
    pub fn data(id: u32, payload: &[u8]) -> Result<Self, FrameLengthError> {
        Ok(RxFrame {
            frame: Frame::new(id, payload)?,
            error: false,
            rx_time: None,
        })
    }

    /// The identifier.
    pub fn id(&self) -> u32 {
        self.frame.id()
    }

    /// The payload.
    pub fn payload(&self) -> &[u8] {
        self.frame.payload()
    }
}

/// A CAN bus the shell can use: SocketCAN in production, channels in tests.
pub trait CanIo {
    /// Waits for the next frame, data or error frame.
    fn recv(&self) -> impl Future<Output = io::Result<RxFrame>>;
    /// Sends one data frame with the 11-bit `id` and payload `data`.
    fn send(&self, id: u32, data: &[u8]) -> impl Future<Output = io::Result<()>>;
}

/// A raw socket on an interface, through the `socketcan` crate: Classical
/// CAN, or CAN FD (which also carries classic frames) when the bus contract
/// has messages longer than 8 bytes or the config a `data_bitrate`.
pub enum SocketCanBus {
    /// A `CAN_RAW` socket: classic frames only.
    Classic(socketcan::tokio::CanSocket),
    /// A `CAN_RAW` socket with `CAN_RAW_FD_FRAMES`: classic and FD frames.
    Fd(socketcan::tokio::CanFdSocket),
}

fn set_up(socket: &impl SocketOptions, rx_ids: Option<&[u32]>) -> io::Result<()> {
    if let Some(ids) = rx_ids {
        let filters: Vec<CanFilter> = ids
            .iter()
            .map(|&id| CanFilter::new(id, 0x7FF | libc::CAN_EFF_FLAG | libc::CAN_RTR_FLAG))
            .collect();
        if filters.is_empty() {
            socket.set_filter_drop_all()?;
        } else {
            socket.set_filters(&filters)?;
        }
    }
    socket.set_error_filter_accept_all()?;
    socket.set_recv_timestamp(true)?;
    Ok(())
}

impl SocketCanBus {
    /// Opens a Classical CAN socket on `iface`. With `rx_ids`, the kernel
    /// filter passes only those standard ids (and error frames), so
    /// unrelated traffic never wakes us.
    pub fn open(iface: &str, rx_ids: Option<&[u32]>) -> io::Result<Self> {
        let socket = socketcan::tokio::CanSocket::open(iface)?;
        set_up(&socket, rx_ids)?;
        Ok(SocketCanBus::Classic(socket))
    }

    /// Opens a CAN FD socket on `iface` (the interface's MTU must be 72,
    /// `ip link set IFACE mtu 72` on vcan), filtered as [`Self::open`].
    pub fn open_fd(iface: &str, rx_ids: Option<&[u32]>) -> io::Result<Self> {
        let socket = socketcan::tokio::CanFdSocket::open(iface)?;
        set_up(&socket, rx_ids)?;
        Ok(SocketCanBus::Fd(socket))
    }

    /// [`Self::open_fd`] if `fd`, else [`Self::open`].
    pub fn open_kind(iface: &str, rx_ids: Option<&[u32]>, fd: bool) -> io::Result<Self> {
        if fd {
            Self::open_fd(iface, rx_ids)
        } else {
            Self::open(iface, rx_ids)
        }
    }
}

/// The frame the socket returned, copied out; a payload of a length no CAN
/// frame has (which the kernel never returns) is an `InvalidData` error.
fn copy_frame(frame: &CanFrame, rx_time: Option<SystemTime>) -> io::Result<RxFrame> {
    let error = matches!(frame, CanFrame::Error(_));
    let id = if error {
        // The raw can_id of an error frame carries the error classes.
        socketcan::Frame::id_word(frame) & !libc::CAN_ERR_FLAG & libc::CAN_EFF_MASK
    } else {
        raw_id(frame.id())
    };
    Ok(RxFrame {
        frame: Frame::new(id, frame.data()).map_err(received_invalid)?,
        error,
        rx_time,
    })
}

fn received_invalid(e: FrameLengthError) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidData, e)
}

fn raw_id(id: Id) -> u32 {
    match id {
        Id::Standard(s) => s.as_raw() as u32,
        Id::Extended(e) => e.as_raw() | libc::CAN_EFF_FLAG,
    }
}

fn copy_any_frame(frame: CanAnyFrame, rx_time: Option<SystemTime>) -> io::Result<RxFrame> {
    match frame {
        CanAnyFrame::Normal(f) => copy_frame(&CanFrame::Data(f), rx_time),
        CanAnyFrame::Remote(f) => copy_frame(&CanFrame::Remote(f), rx_time),
        CanAnyFrame::Error(f) => copy_frame(&CanFrame::Error(f), rx_time),
        CanAnyFrame::Fd(f) => Ok(RxFrame {
            frame: Frame::new(raw_id(f.id()), f.data()).map_err(received_invalid)?,
            error: false,
            rx_time,
        }),
    }
}

fn invalid(what: &str) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, what.to_string())
}

impl CanIo for SocketCanBus {
    async fn recv(&self) -> io::Result<RxFrame> {
        match self {
            SocketCanBus::Classic(socket) => {
                let (frame, ts) = socket.read_frame_with_timestamp().await?;
                copy_frame(&frame, Some(ts))
            }
            SocketCanBus::Fd(socket) => {
                let (frame, ts) = socket.read_frame_with_timestamp().await?;
                copy_any_frame(frame, Some(ts))
            }
        }
    }

    /// Up to 8 bytes go as a classic frame, longer as a CAN FD frame with
    /// bit-rate switch (on an FD socket only), the bus model's rule
    /// ([`crate::core::bus::FrameSpec::for_payload`]).
    async fn send(&self, id: u32, data: &[u8]) -> io::Result<()> {
        let sid =
            embedded_can::StandardId::new(id as u16).ok_or_else(|| invalid("id is not 11-bit"))?;
        match self {
            SocketCanBus::Classic(socket) => {
                let frame = CanFrame::new(sid, data)
                    .ok_or_else(|| invalid("payload over 8 bytes on a Classical CAN socket"))?;
                socket.write_frame(frame).await
            }
            SocketCanBus::Fd(socket) => {
                if data.len() <= 8 {
                    let frame = CanFrame::new(sid, data).ok_or_else(|| invalid("bad payload"))?;
                    socket.write_frame(&frame).await
                } else {
                    let frame = CanFdFrame::with_flags(sid, data, FdFlags::BRS)
                        .ok_or_else(|| invalid("payload is not a CAN FD length"))?;
                    socket.write_frame(&frame).await
                }
            }
        }
    }
}

/// Opens buses (again) after failures.
pub trait BusOpener {
    /// The bus it opens.
    type Bus: CanIo;
    /// Opens `iface`, receiving only data frames on `rx_ids` (and error
    /// frames); a CAN FD socket if `fd`.
    fn open(&self, iface: &str, rx_ids: &[u32], fd: bool) -> io::Result<Self::Bus>;
}

/// The production [`BusOpener`]: opens a [`SocketCanBus`].
pub struct SocketCanOpener;

impl BusOpener for SocketCanOpener {
    type Bus = SocketCanBus;
    fn open(&self, iface: &str, rx_ids: &[u32], fd: bool) -> io::Result<SocketCanBus> {
        SocketCanBus::open_kind(iface, Some(rx_ids), fd)
    }
}

/// Sends `frames` `rounds` times on a fresh blocking socket on `interface`,
/// ignoring every error: for a process that is going down (the panic hook),
/// where the async runtime may be gone. Returns the frames sent.
pub fn send_blocking(interface: &str, frames: &[Frame], rounds: usize) -> usize {
    use socketcan::Socket;
    let fd = frames.iter().any(|f| f.len() > 8);
    let classic = if fd {
        None
    } else {
        socketcan::CanSocket::open(interface).ok()
    };
    let flexible = if fd {
        socketcan::CanFdSocket::open(interface).ok()
    } else {
        None
    };
    if classic.is_none() && flexible.is_none() {
        return 0;
    }
    let mut sent = 0;
    for _ in 0..rounds {
        for f in frames {
            let Some(id) = embedded_can::StandardId::new(f.id() as u16) else {
                continue;
            };
            let ok = match (&classic, &flexible) {
                (Some(socket), _) => CanFrame::new(id, f.payload())
                    .is_some_and(|frame| socket.write_frame(&frame).is_ok()),
                (None, Some(socket)) if f.len() > 8 => {
                    CanFdFrame::with_flags(id, f.payload(), FdFlags::BRS)
                        .is_some_and(|frame| socket.write_frame(&frame).is_ok())
                }
                (None, Some(socket)) => CanFrame::new(id, f.payload())
                    .is_some_and(|frame| socket.write_frame(&frame).is_ok()),
                (None, None) => false,
            };
            if ok {
                sent += 1;
            }
        }
    }
    sent
}
