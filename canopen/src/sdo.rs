//! The SDO command layer of CiA 301 (7.2.4.3): the 8 bytes of one SDO frame, both directions,
//! for expedited and segmented transfers (block transfers are not used here), and the abort
//! codes. The transfer state machines (a client's sequence of requests, a server's object
//! dictionary) sit above this layer.

/// An SDO abort code (CiA 301, table 22). Kept as the raw value, so an unknown code from a
/// device survives to the error message; the constants name the ones this project uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct AbortCode(pub u32);

impl AbortCode {
    pub const TOGGLE_BIT: Self = Self(0x0503_0000);
    pub const TIMEOUT: Self = Self(0x0504_0000);
    pub const BAD_COMMAND: Self = Self(0x0504_0001);
    pub const OUT_OF_MEMORY: Self = Self(0x0504_0005);
    pub const UNSUPPORTED_ACCESS: Self = Self(0x0601_0000);
    pub const WRITE_ONLY: Self = Self(0x0601_0001);
    pub const READ_ONLY: Self = Self(0x0601_0002);
    pub const NO_OBJECT: Self = Self(0x0602_0000);
    pub const NOT_MAPPABLE: Self = Self(0x0604_0041);
    pub const PDO_TOO_LONG: Self = Self(0x0604_0042);
    pub const LENGTH_MISMATCH: Self = Self(0x0607_0010);
    pub const LENGTH_TOO_HIGH: Self = Self(0x0607_0012);
    pub const LENGTH_TOO_LOW: Self = Self(0x0607_0013);
    pub const NO_SUBINDEX: Self = Self(0x0609_0011);
    pub const VALUE_RANGE: Self = Self(0x0609_0030);
    pub const VALUE_TOO_HIGH: Self = Self(0x0609_0031);
    pub const VALUE_TOO_LOW: Self = Self(0x0609_0032);
    pub const GENERAL: Self = Self(0x0800_0000);
    pub const DEVICE_STATE: Self = Self(0x0800_0022);

    /// CiA 301's description, for error lines.
    pub fn description(self) -> &'static str {
        match self {
            Self::TOGGLE_BIT => "toggle bit not alternated",
            Self::TIMEOUT => "SDO protocol timed out",
            Self::BAD_COMMAND => "client/server command specifier not valid or unknown",
            Self::UNSUPPORTED_ACCESS => "unsupported access to an object",
            Self::WRITE_ONLY => "attempt to read a write only object",
            Self::READ_ONLY => "attempt to write a read only object",
            Self::NO_OBJECT => "object does not exist in the object dictionary",
            Self::NOT_MAPPABLE => "object cannot be mapped to the PDO",
            Self::PDO_TOO_LONG => {
                "the number and length of the objects to be mapped would exceed PDO length"
            }
            Self::LENGTH_MISMATCH => {
                "data type does not match, length of service parameter does not match"
            }
            Self::LENGTH_TOO_HIGH => {
                "data type does not match, length of service parameter too high"
            }
            Self::LENGTH_TOO_LOW => "data type does not match, length of service parameter too low",
            Self::NO_SUBINDEX => "sub-index does not exist",
            Self::VALUE_RANGE => "invalid value for parameter",
            Self::VALUE_TOO_HIGH => "value of parameter written too high",
            Self::VALUE_TOO_LOW => "value of parameter written too low",
            Self::GENERAL => "general error",
            Self::DEVICE_STATE => {
                "data cannot be transferred or stored because of the present device state"
            }
            _ => "unknown abort code",
        }
    }
}

/// The most bytes a segmented transfer may move, either way: a peer that sends segments
/// without end (or indicates a larger size) is aborted with [`AbortCode::OUT_OF_MEMORY`]
/// before it can fill the memory. CiA 301 allows up to 4 GiB; the largest object of this
/// plant's devices is a name string of a few dozen bytes.
pub const MAX_SEGMENTED_BYTES: usize = 64 * 1024;

impl core::fmt::Display for AbortCode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "0x{:08X} ({})", self.0, self.description())
    }
}

/// What an initiate frame carries: the data itself (expedited, up to 4 bytes) or the size of
/// the segments to follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Initiate {
    /// `len` (1..=4) bytes of `data` are valid; `size_indicated` false: the sender did not
    /// say how many (then all 4 count).
    Expedited {
        data: [u8; 4],
        len: u8,
        size_indicated: bool,
    },
    /// A segmented transfer follows, of `size` bytes if indicated.
    Segmented { size: Option<u32> },
}

impl Initiate {
    /// The expedited form of `bytes` (at most 4), with the size indicated.
    pub fn expedited(bytes: &[u8]) -> Option<Self> {
        if bytes.is_empty() || bytes.len() > 4 {
            return None;
        }
        let mut data = [0u8; 4];
        data[..bytes.len()].copy_from_slice(bytes);
        Some(Self::Expedited {
            data,
            len: bytes.len() as u8,
            size_indicated: true,
        })
    }

    /// The bytes an expedited transfer carries (`None` for a segmented one).
    pub fn expedited_bytes(&self) -> Option<&[u8]> {
        match self {
            Self::Expedited { data, len, .. } => Some(&data[..usize::from(*len)]),
            Self::Segmented { .. } => None,
        }
    }

    fn bits_and_payload(&self) -> (u8, [u8; 4]) {
        match *self {
            Self::Expedited {
                data,
                len,
                size_indicated: true,
            } => (((4 - len) << 2) | 0b11, data),
            Self::Expedited { data, .. } => (0b10, data),
            Self::Segmented { size: Some(s) } => (0b01, s.to_le_bytes()),
            Self::Segmented { size: None } => (0b00, [0; 4]),
        }
    }

    fn from_bits(bits: u8, payload: [u8; 4]) -> Self {
        let (n, e, s) = ((bits >> 2) & 0b11, bits & 0b10 != 0, bits & 0b01 != 0);
        match (e, s) {
            (true, true) => Self::Expedited {
                data: payload,
                len: 4 - n,
                size_indicated: true,
            },
            (true, false) => Self::Expedited {
                data: payload,
                len: 4,
                size_indicated: false,
            },
            (false, true) => Self::Segmented {
                size: Some(u32::from_le_bytes(payload)),
            },
            (false, false) => Self::Segmented { size: None },
        }
    }
}

/// One segment's payload: `len` (0..=7) bytes of `data`; `last`: the transfer ends with it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Segment {
    pub toggle: bool,
    pub data: [u8; 7],
    pub len: u8,
    pub last: bool,
}

impl Segment {
    /// The segment holding `bytes` (at most 7).
    pub fn new(toggle: bool, bytes: &[u8], last: bool) -> Option<Self> {
        if bytes.len() > 7 {
            return None;
        }
        let mut data = [0u8; 7];
        data[..bytes.len()].copy_from_slice(bytes);
        Some(Self {
            toggle,
            data,
            len: bytes.len() as u8,
            last,
        })
    }

    pub fn bytes(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }

    fn encode(&self, specifier: u8) -> [u8; 8] {
        let mut d = [0u8; 8];
        d[0] = (specifier << 5)
            | (u8::from(self.toggle) << 4)
            | ((7 - self.len) << 1)
            | u8::from(self.last);
        d[1..].copy_from_slice(&self.data);
        d
    }

    fn decode(d: &[u8; 8]) -> Self {
        let mut data = [0u8; 7];
        data.copy_from_slice(&d[1..]);
        Self {
            toggle: d[0] & 0x10 != 0,
            data,
            len: 7 - ((d[0] >> 1) & 0b111),
            last: d[0] & 0x01 != 0,
        }
    }
}

/// One SDO frame's 8 bytes, in either direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SdoCommand {
    // Client to server.
    /// Write `index:sub` (ccs 1).
    InitiateDownload {
        index: u16,
        sub: u8,
        initiate: Initiate,
    },
    /// ccs 0.
    DownloadSegment(Segment),
    /// Read `index:sub` (ccs 2).
    InitiateUpload { index: u16, sub: u8 },
    /// Ask for the next segment (ccs 3).
    UploadSegmentRequest { toggle: bool },
    // Server to client.
    /// The value of `index:sub` or the size of the segments to follow (scs 2).
    InitiateUploadResponse {
        index: u16,
        sub: u8,
        initiate: Initiate,
    },
    /// scs 0.
    UploadSegment(Segment),
    /// scs 3.
    InitiateDownloadResponse { index: u16, sub: u8 },
    /// scs 1.
    DownloadSegmentResponse { toggle: bool },
    /// Either direction (cs 4).
    Abort {
        index: u16,
        sub: u8,
        code: AbortCode,
    },
}

/// Which way an SDO frame goes; the command specifier's meaning depends on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    ClientToServer,
    ServerToClient,
}

/// The first byte does not name a command of this subset (e.g. a block transfer).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("SDO command byte 0x{0:02X} is not one of the expedited or segmented transfer")]
pub struct UnknownCommand(pub u8);

fn multiplexer(index: u16, sub: u8, d: &mut [u8; 8]) {
    d[1..3].copy_from_slice(&index.to_le_bytes());
    d[3] = sub;
}

impl SdoCommand {
    pub fn encode(&self) -> [u8; 8] {
        let mut d = [0u8; 8];
        match *self {
            Self::InitiateDownload {
                index,
                sub,
                initiate,
            }
            | Self::InitiateUploadResponse {
                index,
                sub,
                initiate,
            } => {
                let specifier = if matches!(self, Self::InitiateDownload { .. }) {
                    1
                } else {
                    2
                };
                let (bits, payload) = initiate.bits_and_payload();
                d[0] = (specifier << 5) | bits;
                multiplexer(index, sub, &mut d);
                d[4..].copy_from_slice(&payload);
            }
            Self::DownloadSegment(s) => d = s.encode(0),
            Self::UploadSegment(s) => d = s.encode(0),
            Self::InitiateUpload { index, sub } => {
                d[0] = 2 << 5;
                multiplexer(index, sub, &mut d);
            }
            Self::InitiateDownloadResponse { index, sub } => {
                d[0] = 3 << 5;
                multiplexer(index, sub, &mut d);
            }
            Self::UploadSegmentRequest { toggle } => d[0] = (3 << 5) | (u8::from(toggle) << 4),
            Self::DownloadSegmentResponse { toggle } => d[0] = (1 << 5) | (u8::from(toggle) << 4),
            Self::Abort { index, sub, code } => {
                d[0] = 4 << 5;
                multiplexer(index, sub, &mut d);
                d[4..].copy_from_slice(&code.0.to_le_bytes());
            }
        }
        d
    }

    pub fn decode(direction: Direction, d: &[u8; 8]) -> Result<Self, UnknownCommand> {
        let index = u16::from_le_bytes([d[1], d[2]]);
        let sub = d[3];
        let payload = [d[4], d[5], d[6], d[7]];
        let toggle = d[0] & 0x10 != 0;
        Ok(match (direction, d[0] >> 5) {
            (_, 4) => Self::Abort {
                index,
                sub,
                code: AbortCode(u32::from_le_bytes(payload)),
            },
            (Direction::ClientToServer, 0) => Self::DownloadSegment(Segment::decode(d)),
            (Direction::ClientToServer, 1) => Self::InitiateDownload {
                index,
                sub,
                initiate: Initiate::from_bits(d[0] & 0x0F, payload),
            },
            (Direction::ClientToServer, 2) => Self::InitiateUpload { index, sub },
            (Direction::ClientToServer, 3) => Self::UploadSegmentRequest { toggle },
            (Direction::ServerToClient, 0) => Self::UploadSegment(Segment::decode(d)),
            (Direction::ServerToClient, 1) => Self::DownloadSegmentResponse { toggle },
            (Direction::ServerToClient, 2) => Self::InitiateUploadResponse {
                index,
                sub,
                initiate: Initiate::from_bits(d[0] & 0x0F, payload),
            },
            (Direction::ServerToClient, 3) => Self::InitiateDownloadResponse { index, sub },
            _ => return Err(UnknownCommand(d[0])),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expedited_frames_are_cia_301s_bytes() {
        // Read 0x1000:00; the answer 0x00080191 as 4 bytes, size indicated: 0x43.
        let read = SdoCommand::InitiateUpload {
            index: 0x1000,
            sub: 0,
        };
        assert_eq!(read.encode(), [0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]);
        let answer = SdoCommand::InitiateUploadResponse {
            index: 0x1000,
            sub: 0,
            initiate: Initiate::expedited(&0x0008_0191u32.to_le_bytes()).unwrap(),
        };
        assert_eq!(
            answer.encode(),
            [0x43, 0x00, 0x10, 0x00, 0x91, 0x01, 0x08, 0x00]
        );
        // Write 2 bytes to 0x1017:00 (100 ms): 0x2B; its confirmation 0x60.
        let write = SdoCommand::InitiateDownload {
            index: 0x1017,
            sub: 0,
            initiate: Initiate::expedited(&100u16.to_le_bytes()).unwrap(),
        };
        assert_eq!(write.encode(), [0x2B, 0x17, 0x10, 0x00, 100, 0, 0, 0]);
        let done = SdoCommand::InitiateDownloadResponse {
            index: 0x1017,
            sub: 0,
        };
        assert_eq!(done.encode(), [0x60, 0x17, 0x10, 0x00, 0, 0, 0, 0]);
        // One byte: 0x2F; an abort for a missing object: 0x80, code little-endian.
        let one = Initiate::expedited(&[1]).unwrap();
        assert_eq!(
            SdoCommand::InitiateDownload {
                index: 0x1800,
                sub: 2,
                initiate: one
            }
            .encode()[0],
            0x2F
        );
        let abort = SdoCommand::Abort {
            index: 0x2000,
            sub: 0,
            code: AbortCode::NO_OBJECT,
        };
        assert_eq!(
            abort.encode(),
            [0x80, 0x00, 0x20, 0x00, 0x00, 0x00, 0x02, 0x06]
        );
    }

    #[test]
    fn segmented_frames_are_cia_301s_bytes() {
        // An upload of 10 bytes: initiate response with the size (0x41), then segments
        // 0x00 (toggle 0, 7 bytes, more) and 0x19 (toggle 1, 3 bytes: n = 4, last).
        let init = SdoCommand::InitiateUploadResponse {
            index: 0x1008,
            sub: 0,
            initiate: Initiate::Segmented { size: Some(10) },
        };
        assert_eq!(init.encode(), [0x41, 0x08, 0x10, 0x00, 10, 0, 0, 0]);
        let first = SdoCommand::UploadSegment(Segment::new(false, b"pantogr", false).unwrap());
        assert_eq!(first.encode()[0], 0x00);
        let last = SdoCommand::UploadSegment(Segment::new(true, b"aph", true).unwrap());
        assert_eq!(last.encode(), [0x19, b'a', b'p', b'h', 0, 0, 0, 0]);
        assert_eq!(
            SdoCommand::UploadSegmentRequest { toggle: true }.encode()[0],
            0x70
        );
        assert_eq!(
            SdoCommand::DownloadSegmentResponse { toggle: true }.encode()[0],
            0x30
        );
    }

    #[test]
    fn every_command_decodes_to_itself_in_its_direction() {
        use Direction::*;
        let seg = Segment::new(true, b"abc", true).unwrap();
        let cases = [
            (
                ClientToServer,
                SdoCommand::InitiateDownload {
                    index: 0x6411,
                    sub: 1,
                    initiate: Initiate::expedited(&[0x34, 0x12]).unwrap(),
                },
            ),
            (
                ClientToServer,
                SdoCommand::InitiateDownload {
                    index: 0x1008,
                    sub: 0,
                    initiate: Initiate::Segmented { size: None },
                },
            ),
            (ClientToServer, SdoCommand::DownloadSegment(seg)),
            (
                ClientToServer,
                SdoCommand::InitiateUpload {
                    index: 0x1018,
                    sub: 4,
                },
            ),
            (
                ClientToServer,
                SdoCommand::UploadSegmentRequest { toggle: false },
            ),
            (
                ServerToClient,
                SdoCommand::InitiateUploadResponse {
                    index: 0x6004,
                    sub: 0,
                    initiate: Initiate::Expedited {
                        data: [1, 2, 3, 4],
                        len: 4,
                        size_indicated: false,
                    },
                },
            ),
            (ServerToClient, SdoCommand::UploadSegment(seg)),
            (
                ServerToClient,
                SdoCommand::InitiateDownloadResponse {
                    index: 0x1400,
                    sub: 1,
                },
            ),
            (
                ServerToClient,
                SdoCommand::DownloadSegmentResponse { toggle: true },
            ),
            (
                ServerToClient,
                SdoCommand::Abort {
                    index: 0x6411,
                    sub: 3,
                    code: AbortCode::NO_SUBINDEX,
                },
            ),
        ];
        for (direction, c) in cases {
            assert_eq!(SdoCommand::decode(direction, &c.encode()), Ok(c), "{c:?}");
        }
        // ccs 5 and 6 are block transfers, outside this subset.
        assert_eq!(
            SdoCommand::decode(ClientToServer, &[0xC0, 0, 0, 0, 0, 0, 0, 0]),
            Err(UnknownCommand(0xC0))
        );
    }
}
