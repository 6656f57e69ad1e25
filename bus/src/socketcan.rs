//! SocketCAN through the `socketcan` crate: vcan in tests, a real interface (can0) on a bench.
//!
//! - receive filters for the given IDs (the protocol's), so foreign traffic stays in the kernel;
//! - error frames enabled and surfaced as [`BusEvent::Error`];
//! - receive timestamps taken by the kernel, read atomically with the frame (recvmsg);
//! - a full transmit queue (ENOBUFS: the default queue holds only 10 frames) retried with a short
//!   back-off up to [`TX_ATTEMPTS`] times and counted; a frame that still cannot go out is an
//!   error, never a silent drop.

use crate::local::wait_readable;
use crate::{BusError, BusEvent, CanBus, ErrorEvent, RxFrame, TxStats};
use protocol::CanFrame;
use socketcan::{
    CanFilter, CanFrame as ScFrame, CanSocket, EmbeddedFrame, Socket, SocketOptions, StandardId,
};
use std::os::fd::AsRawFd;
use std::time::{Duration, UNIX_EPOCH};

/// Receive buffer asked for, bytes (the kernel doubles it for bookkeeping).
pub const RECEIVE_BUFFER: i32 = 4 << 20;

/// Attempts at one frame while the transmit queue is full.
pub const TX_ATTEMPTS: u32 = 100;
/// Back-off between those attempts: 100 x 50 us bounds the wait at about 5 ms.
pub const TX_BACKOFF: Duration = Duration::from_micros(50);

#[derive(Debug)]
pub struct SocketCanBus {
    socket: CanSocket,
    name: String,
    stats: TxStats,
}

/// Whether the kernel offers SocketCAN at all (socket(AF_CAN) works).
pub fn kernel_has_can() -> bool {
    // SAFETY: plain socket creation; the descriptor is closed right away.
    let fd = unsafe { libc::socket(libc::AF_CAN, libc::SOCK_RAW, libc::CAN_RAW) };
    if fd >= 0 {
        // SAFETY: fd is a descriptor we own.
        unsafe { libc::close(fd) };
        true
    } else {
        false
    }
}

/// An interface that is not there (no vcan module, or vcan0 not created) is the first thing a
/// new machine meets: say how to get one, or how to do without.
fn explain_missing(interface: &str, e: std::io::Error) -> std::io::Error {
    match e.raw_os_error() {
        Some(libc::ENODEV) | Some(libc::EAFNOSUPPORT) => std::io::Error::new(
            e.kind(),
            format!(
                "{e}: no CAN interface {interface} here; create it with `sudo ./vcan-setup.sh {interface}`, or run on real vcan in a User-Mode Linux guest with `hil run --uml` (`./vcan-setup.sh --uml -- CMD`)"
            ),
        ),
        _ => e,
    }
}

impl SocketCanBus {
    /// Open `interface`, receiving only `ids` (everything when empty) plus error frames.
    pub fn open(interface: &str, ids: &[u16]) -> Result<Self, BusError> {
        let name = interface.to_owned();
        let open_err = |source: std::io::Error| BusError::Open {
            bus: format!("socketcan:{name}"),
            source,
        };
        let socket =
            CanSocket::open(interface).map_err(|e| open_err(explain_missing(interface, e)))?;
        if !ids.is_empty() {
            let filters: Vec<CanFilter> = ids
                .iter()
                .map(|&id| {
                    CanFilter::new(
                        u32::from(id),
                        libc::CAN_SFF_MASK | libc::CAN_EFF_FLAG | libc::CAN_RTR_FLAG,
                    )
                })
                .collect();
            socket.set_filters(&filters).map_err(open_err)?;
        }
        socket.set_error_filter_accept_all().map_err(open_err)?;
        // A deep receive queue: SocketCAN drops silently when it overflows, and a burst (a
        // fast playback, a stalled reader) is a few thousand frames. Beyond net.core.rmem_max
        // only root may go (SO_RCVBUFFORCE); otherwise the kernel's cap applies.
        if socket
            .set_socket_option_int(libc::SOL_SOCKET, libc::SO_RCVBUFFORCE, RECEIVE_BUFFER)
            .is_err()
        {
            let _ = socket.set_socket_option_int(libc::SOL_SOCKET, libc::SO_RCVBUF, RECEIVE_BUFFER);
        }
        socket.set_recv_timestamp(true).map_err(open_err)?;
        Ok(Self {
            socket,
            name,
            stats: TxStats::default(),
        })
    }

    /// Whether this socket receives its own frames (SocketCAN's default: no).
    pub fn set_recv_own_msgs(&self, on: bool) -> std::io::Result<()> {
        self.socket.set_recv_own_msgs(on)
    }

    /// Whether other sockets on this host see this socket's frames (SocketCAN's default: yes).
    pub fn set_loopback(&self, on: bool) -> std::io::Result<()> {
        self.socket.set_loopback(on)
    }

    /// The kernel's send buffer for this socket, in bytes; a small one makes ENOBUFS come sooner.
    pub fn set_send_buffer(&self, bytes: i32) -> std::io::Result<()> {
        self.socket
            .set_socket_option_int(libc::SOL_SOCKET, libc::SO_SNDBUF, bytes)
    }

    /// Write an error frame (`CAN_ERR_FLAG` set) of these class bits and data, as a driver
    /// reports a controller's errors: on vcan it reaches every reader, so tests and
    /// `hil-can error` can raise the errors a real bus would.
    pub fn send_error_frame(&self, class_bits: u32, data: &[u8; 8]) -> Result<(), BusError> {
        let frame = socketcan::CanErrorFrame::new_error(class_bits, data)
            .map_err(|e| self.io(std::io::Error::new(std::io::ErrorKind::InvalidInput, e)))?;
        self.socket
            .write_frame(&ScFrame::Error(frame))
            .map_err(|e| self.io(e))
    }

    fn io(&self, source: std::io::Error) -> BusError {
        BusError::Io {
            bus: format!("socketcan:{}", self.name),
            source,
        }
    }
}

fn to_socketcan(frame: &CanFrame) -> ScFrame {
    let id = StandardId::new(frame.id()).expect("protocol frames carry 11-bit IDs");
    ScFrame::new(id, frame.data()).expect("at most 8 bytes")
}

impl CanBus for SocketCanBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let out = to_socketcan(frame);
        for attempt in 1..=TX_ATTEMPTS {
            match self.socket.write_frame(&out) {
                Ok(()) => {
                    self.stats.sent += 1;
                    return Ok(());
                }
                Err(e) if e.raw_os_error() == Some(libc::ENOBUFS) => {
                    if attempt == TX_ATTEMPTS {
                        break;
                    }
                    self.stats.retries += 1;
                    std::thread::sleep(TX_BACKOFF);
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(self.io(e)),
            }
        }
        self.stats.dropped += 1;
        Err(BusError::TxQueueFull {
            bus: format!("socketcan:{}", self.name),
            attempts: TX_ATTEMPTS,
        })
    }

    fn recv(&mut self, timeout: Option<Duration>) -> Result<Option<BusEvent>, BusError> {
        loop {
            if !wait_readable(self.socket.as_raw_fd(), timeout).map_err(|e| self.io(e))? {
                return Ok(None);
            }
            let (frame, at) = match self.socket.read_frame_with_timestamp() {
                Ok(x) => x,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => continue,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(self.io(e)),
            };
            let timestamp_ns = at
                .duration_since(UNIX_EPOCH)
                .map(|d| d.as_nanos() as u64)
                .unwrap_or(0);
            match frame {
                ScFrame::Data(d) => {
                    let socketcan::Id::Standard(id) = d.id() else {
                        // Extended IDs are not part of the protocol; the filters keep them
                        // out unless no filter was set.
                        continue;
                    };
                    let frame = CanFrame::new(id.as_raw(), d.data()).expect("classic frame");
                    return Ok(Some(BusEvent::Frame(RxFrame {
                        frame,
                        timestamp_ns,
                    })));
                }
                ScFrame::Remote(_) => continue,
                ScFrame::Error(e) => {
                    let class = e.error_bits();
                    let mut data = [0u8; 8];
                    let n = e.data().len().min(8);
                    data[..n].copy_from_slice(&e.data()[..n]);
                    let classes = crate::can_error::classes(class, &data);
                    let names: Vec<&str> = classes.iter().map(|c| c.name()).collect();
                    return Ok(Some(BusEvent::Error(ErrorEvent {
                        timestamp_ns,
                        class,
                        data,
                        description: format!("{} ({})", names.join(", "), e.into_error()),
                    })));
                }
            }
        }
    }

    fn name(&self) -> &str {
        &self.name
    }

    fn tx_stats(&self) -> TxStats {
        self.stats
    }

    fn kernel_timestamps(&self) -> bool {
        true
    }
}
