//! The user-space bus: CAN broadcast between processes of one machine, for kernels without CAN
//! (this project's CI machines, WSL2, many containers).
//!
//! Design: every endpoint binds a Unix datagram socket in one directory per bus
//! (`$PANTOGRAPH_BUS_DIR`, else `$XDG_RUNTIME_DIR/pantograph-can`, else
//! `/tmp/pantograph-can-<uid>`, then `/<bus name>/`). Sending a frame is one `sendto` per other
//! socket file in that directory. Why this and not UDP multicast:
//! - it is machine-local by construction: nothing can leave the host, and it needs no network
//!   configuration (this machine's loopback has no multicast flag);
//! - it is lossless: a receiver whose queue is full makes the sender wait (bounded, then
//!   counted), where UDP silently drops (python-can's udp_multicast loses 5-30 % of a burst);
//! - a dead node's socket refuses the next datagram, so its file is removed at once; a node
//!   that rejoins binds a new file and the others see it on their next send.
//!
//! Each datagram is 16 bytes, Linux's `struct can_frame`: `can_id` (u32, little-endian, the
//! 11-bit ID), `len` (u8), 3 padding bytes, 8 data bytes.

use crate::clock::wall_ns;
use crate::{BusError, BusEvent, CanBus, RxFrame, TxStats};
use protocol::CanFrame;
use socket2::{Domain, SockAddr, Socket, Type};
use std::collections::HashSet;
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

/// The bus name used by `local` without a name.
pub const DEFAULT_BUS: &str = "pantograph";

/// How long a send waits for a peer whose receive queue is full before it counts a drop.
pub const PEER_WAIT: Duration = Duration::from_millis(20);

const DATAGRAM_LEN: usize = 16;

/// The directory holding the sockets of bus `name`.
pub fn bus_dir(name: &str) -> PathBuf {
    let base = std::env::var_os("PANTOGRAPH_BUS_DIR")
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("XDG_RUNTIME_DIR").map(|d| PathBuf::from(d).join("pantograph-can"))
        })
        .unwrap_or_else(|| {
            // SAFETY: getuid has no preconditions and cannot fail.
            let uid = unsafe { libc::getuid() };
            PathBuf::from(format!("/tmp/pantograph-can-{uid}"))
        });
    base.join(name)
}

#[derive(Debug)]
struct Peer {
    path: PathBuf,
    addr: SockAddr,
    /// Set after a send timed out: later sends to it do not wait until one goes through.
    stalled: bool,
}

/// One endpoint of a user-space bus.
#[derive(Debug)]
pub struct LocalBus {
    socket: Socket,
    dir: PathBuf,
    own_path: PathBuf,
    name: String,
    peers: Vec<Peer>,
    dir_mtime: Option<SystemTime>,
    stats: TxStats,
}

fn io_err(bus: &str, source: std::io::Error) -> BusError {
    BusError::Io {
        bus: bus.to_owned(),
        source,
    }
}

impl LocalBus {
    /// Join bus `name`, creating it if it does not exist yet.
    pub fn join(name: &str) -> Result<Self, BusError> {
        Self::join_dir(&bus_dir(name), name)
    }

    /// Join the bus whose sockets live in `dir`.
    pub fn join_dir(dir: &Path, name: &str) -> Result<Self, BusError> {
        let label = format!("local:{name}");
        let open_err = |source| BusError::Open {
            bus: label.clone(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(open_err)?;
        let socket = Socket::new(Domain::UNIX, Type::DGRAM, None).map_err(open_err)?;
        let own_path = dir.join(format!(
            "{}-{}.sock",
            std::process::id(),
            crate::clock::monotonic_ns()
        ));
        socket
            .bind(&SockAddr::unix(&own_path).map_err(open_err)?)
            .map_err(open_err)?;
        // Deep receive buffer for bursts; the kernel caps it at net.core.rmem_max.
        socket.set_recv_buffer_size(4 << 20).map_err(open_err)?;
        socket
            .set_write_timeout(Some(PEER_WAIT))
            .map_err(open_err)?;
        let mut bus = Self {
            socket,
            dir: dir.to_owned(),
            own_path,
            name: label,
            peers: Vec::new(),
            dir_mtime: None,
            stats: TxStats::default(),
        };
        bus.refresh_peers(true)?;
        Ok(bus)
    }

    /// How long a send waits for a full peer before it counts a drop (default [`PEER_WAIT`]).
    /// A reader that a loaded machine leaves unscheduled for longer loses frames.
    pub fn set_peer_wait(&mut self, wait: Duration) -> Result<(), BusError> {
        self.socket
            .set_write_timeout(Some(wait))
            .map_err(|e| io_err(&self.name, e))
    }

    /// Number of other endpoints this one currently sends to.
    pub fn peer_count(&mut self) -> usize {
        let _ = self.refresh_peers(false);
        self.peers.len()
    }

    fn refresh_peers(&mut self, force: bool) -> Result<(), BusError> {
        let mtime = std::fs::metadata(&self.dir)
            .and_then(|m| m.modified())
            .map_err(|e| io_err(&self.name, e))?;
        if !force && self.dir_mtime == Some(mtime) {
            return Ok(());
        }
        self.dir_mtime = Some(mtime);
        let mut found = HashSet::new();
        for entry in std::fs::read_dir(&self.dir).map_err(|e| io_err(&self.name, e))? {
            let path = entry.map_err(|e| io_err(&self.name, e))?.path();
            if path != self.own_path && path.extension().is_some_and(|e| e == "sock") {
                found.insert(path);
            }
        }
        self.peers.retain(|p| found.remove(&p.path));
        for path in found {
            if let Ok(addr) = SockAddr::unix(&path) {
                self.peers.push(Peer {
                    path,
                    addr,
                    stalled: false,
                });
            }
        }
        // A stable order keeps delivery order the same from run to run.
        self.peers.sort_by(|a, b| a.path.cmp(&b.path));
        Ok(())
    }
}

fn to_datagram(frame: &CanFrame) -> [u8; DATAGRAM_LEN] {
    let mut d = [0u8; DATAGRAM_LEN];
    d[..4].copy_from_slice(&u32::from(frame.id()).to_le_bytes());
    d[4] = frame.len() as u8;
    d[8..8 + frame.len()].copy_from_slice(frame.data());
    d
}

fn from_datagram(d: &[u8]) -> Option<CanFrame> {
    if d.len() != DATAGRAM_LEN {
        return None;
    }
    let id = u32::from_le_bytes(d[..4].try_into().ok()?);
    let len = usize::from(d[4]);
    if id > u32::from(protocol::frame::MAX_STANDARD_ID) || len > 8 {
        return None;
    }
    CanFrame::new(id as u16, &d[8..8 + len])
}

impl CanBus for LocalBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.refresh_peers(false)?;
        let datagram = to_datagram(frame);
        let mut gone = false;
        for peer in &mut self.peers {
            let flags = if peer.stalled { libc::MSG_DONTWAIT } else { 0 };
            match self.socket.send_to_with_flags(&datagram, &peer.addr, flags) {
                Ok(_) => peer.stalled = false,
                Err(e) => match e.raw_os_error() {
                    // Nobody bound there any more: the node died or left.
                    Some(libc::ECONNREFUSED) | Some(libc::ENOENT) => {
                        let _ = std::fs::remove_file(&peer.path);
                        peer.stalled = true;
                        gone = true;
                        tracing::info!(peer = %peer.path.display(), "peer left the bus");
                        peer.path = PathBuf::new();
                    }
                    Some(libc::EAGAIN) => {
                        self.stats.retries += 1;
                        self.stats.dropped += 1;
                        if !peer.stalled {
                            tracing::warn!(
                                peer = %peer.path.display(),
                                "peer is not reading: frames to it are dropped and counted"
                            );
                        }
                        peer.stalled = true;
                    }
                    _ => return Err(io_err(&self.name, e)),
                },
            }
        }
        if gone {
            self.peers.retain(|p| !p.path.as_os_str().is_empty());
        }
        self.stats.sent += 1;
        Ok(())
    }

    fn recv(&mut self, timeout: Option<Duration>) -> Result<Option<BusEvent>, BusError> {
        loop {
            if !wait_readable(self.socket.as_raw_fd(), timeout)
                .map_err(|e| io_err(&self.name, e))?
            {
                return Ok(None);
            }
            let mut buf = [std::mem::MaybeUninit::<u8>::uninit(); 64];
            match self.socket.recv_with_flags(&mut buf, libc::MSG_DONTWAIT) {
                Ok(n) => {
                    // SAFETY: recv initialised the first n bytes.
                    let bytes: Vec<u8> = buf[..n]
                        .iter()
                        .map(|b| unsafe { b.assume_init() })
                        .collect();
                    let timestamp_ns = wall_ns();
                    match from_datagram(&bytes) {
                        Some(frame) => {
                            return Ok(Some(BusEvent::Frame(RxFrame {
                                frame,
                                timestamp_ns,
                            })))
                        }
                        None => {
                            tracing::warn!(
                                len = n,
                                "malformed datagram on the user-space bus ignored"
                            );
                            continue;
                        }
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => continue,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(io_err(&self.name, e)),
            }
        }
    }

    fn name(&self) -> &str {
        &self.name
    }

    fn tx_stats(&self) -> TxStats {
        self.stats
    }
}

impl Drop for LocalBus {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.own_path);
    }
}

/// Wait until `fd` is readable or `timeout` passes (ppoll: nanosecond timeouts, unlike poll's
/// milliseconds). Returns whether it is readable.
pub(crate) fn wait_readable(fd: i32, timeout: Option<Duration>) -> std::io::Result<bool> {
    let mut pfd = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = timeout.map(|t| libc::timespec {
        tv_sec: t.as_secs() as libc::time_t,
        tv_nsec: t.subsec_nanos() as libc::c_long,
    });
    let ts_ptr = ts
        .as_ref()
        .map_or(std::ptr::null(), |t| t as *const libc::timespec);
    loop {
        // SAFETY: one valid pollfd, a valid or null timespec, no signal mask change.
        let rc = unsafe { libc::ppoll(&mut pfd, 1, ts_ptr, std::ptr::null()) };
        if rc >= 0 {
            return Ok(rc > 0);
        }
        let err = std::io::Error::last_os_error();
        if err.kind() != std::io::ErrorKind::Interrupted {
            return Err(err);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn datagram_is_struct_can_frame() {
        let f = CanFrame::new(0x180, &[1, 2, 3]).unwrap();
        let d = to_datagram(&f);
        assert_eq!(d, [0x80, 0x01, 0, 0, 3, 0, 0, 0, 1, 2, 3, 0, 0, 0, 0, 0]);
        assert_eq!(from_datagram(&d), Some(f));
        assert_eq!(from_datagram(&d[..15]), None);
        let mut bad = d;
        bad[4] = 9;
        assert_eq!(from_datagram(&bad), None);
    }
}
