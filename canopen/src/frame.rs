//! CiA 301 messages as values: what a frame is by its COB-ID, and back.
//!
//! COB-IDs of the predefined connection set: NMT 0x000, SYNC 0x080, EMCY 0x080 + node,
//! TPDO1..4 0x180/0x280/0x380/0x480 + node, RPDO1..4 0x200/0x300/0x400/0x500 + node,
//! SDO server-to-client 0x580 + node, client-to-server 0x600 + node, heartbeat 0x700 + node.

use protocol::CanFrame;
use serde::{Deserialize, Serialize};

/// A CANopen node-ID, 1..=127.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "u8", into = "u8")]
pub struct NodeId(u8);

impl NodeId {
    pub fn new(id: u8) -> Result<Self, FrameError> {
        if (1..=127).contains(&id) {
            Ok(Self(id))
        } else {
            Err(FrameError::BadNodeId(id))
        }
    }

    pub fn get(self) -> u8 {
        self.0
    }
}

impl TryFrom<u8> for NodeId {
    type Error = FrameError;
    fn try_from(id: u8) -> Result<Self, FrameError> {
        Self::new(id)
    }
}

impl From<NodeId> for u8 {
    fn from(n: NodeId) -> u8 {
        n.0
    }
}

impl core::fmt::Display for NodeId {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "0x{:02X}", self.0)
    }
}

/// Function codes (the COB-ID less the node-ID).
pub mod cob {
    pub const NMT: u16 = 0x000;
    pub const SYNC: u16 = 0x080;
    pub const EMCY: u16 = 0x080;
    /// TPDO n (1..=4) is `TPDO[n - 1] + node`.
    pub const TPDO: [u16; 4] = [0x180, 0x280, 0x380, 0x480];
    /// RPDO n (1..=4) is `RPDO[n - 1] + node`.
    pub const RPDO: [u16; 4] = [0x200, 0x300, 0x400, 0x500];
    pub const SDO_TX: u16 = 0x580;
    pub const SDO_RX: u16 = 0x600;
    pub const HEARTBEAT: u16 = 0x700;

    /// What a frame of COB-ID `id` is in the predefined connection set: `NMT`, `SYNC`,
    /// `EMCY`, `TPDO1`..`TPDO4`, `RPDO1`..`RPDO4`, `SDO_TX`, `SDO_RX`, `HEARTBEAT`; none for an ID
    /// the set does not use (node 0 of a function code, or beyond 0x77F).
    pub fn kind_of(id: u32) -> Option<&'static str> {
        const KINDS: [(u16, &str); 12] = [
            (EMCY, "EMCY"),
            (TPDO[0], "TPDO1"),
            (RPDO[0], "RPDO1"),
            (TPDO[1], "TPDO2"),
            (RPDO[1], "RPDO2"),
            (TPDO[2], "TPDO3"),
            (RPDO[2], "RPDO3"),
            (TPDO[3], "TPDO4"),
            (RPDO[3], "RPDO4"),
            (SDO_TX, "SDO_TX"),
            (SDO_RX, "SDO_RX"),
            (HEARTBEAT, "HEARTBEAT"),
        ];
        let id = u16::try_from(id).ok()?;
        match id {
            NMT => Some("NMT"),
            SYNC => Some("SYNC"),
            _ if id & 0x7F == 0 => None,
            _ => KINDS
                .iter()
                .find(|(base, _)| id & !0x7F == *base)
                .map(|(_, name)| *name),
        }
    }
}

/// What an EMCY error code means, for the codes of CiA 301 and CiA 402 a drive or an I/O
/// node of this plant sends (and a few every device may); none for the others.
pub fn error_code_meaning(code: u16) -> Option<&'static str> {
    Some(match code {
        0x0000 => "error reset or no error",
        0x1000 => "generic error",
        0x2310 => "continuous over current",
        0x3210 => "DC link over-voltage",
        0x4310 => "excess drive temperature",
        0x5000 => "device hardware",
        0x6000 => "device software",
        0x7305 => "incremental sensor 1 fault",
        0x8110 => "CAN overrun, objects lost",
        0x8120 => "CAN in error passive mode",
        0x8130 => "life guard or heartbeat error",
        0x8140 => "recovered from bus off",
        0x8250 => "RPDO timeout",
        0x8311 => "excess torque",
        0x8611 => "following error",
        0x8612 => "reference limit",
        0xFF00..=0xFFFF => "device specific",
        _ => return None,
    })
}

protocol::wire_enum! {
    /// An NMT command's specifier.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
    pub enum NmtCommand: u8 {
        Start = 0x01,
        Stop = 0x02,
        EnterPreOperational = 0x80,
        ResetNode = 0x81,
        ResetCommunication = 0x82,
    }
}

protocol::wire_enum! {
    /// A node's NMT state as its heartbeat reports it (`BootUp` is the boot-up message).
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
    pub enum NmtState: u8 {
        BootUp = 0x00,
        Stopped = 0x04,
        Operational = 0x05,
        PreOperational = 0x7F,
    }
}

impl NmtState {
    pub fn from_byte(b: u8) -> Option<Self> {
        // Bit 7 is the toggle bit of node guarding, not part of the state.
        Self::from_raw(b & 0x7F)
    }
}

/// One CANopen frame, decoded by its COB-ID. PDO and SDO payloads stay raw: their meaning is
/// the mapping's and the SDO layer's ([`crate::sdo`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CanopenMessage {
    /// `node` `None`: all nodes.
    Nmt {
        command: NmtCommand,
        node: Option<NodeId>,
    },
    /// With the optional SYNC counter (1..=240) of CiA 301's 0x1019.
    Sync {
        counter: Option<u8>,
    },
    Emcy {
        node: NodeId,
        /// 0x0000: error reset (no error).
        error_code: u16,
        error_register: u8,
        vendor: [u8; 5],
    },
    Heartbeat {
        node: NodeId,
        state: NmtState,
    },
    /// `number` 1..=4; `len` bytes of `data` are valid.
    Tpdo {
        node: NodeId,
        number: u8,
        data: [u8; 8],
        len: u8,
    },
    Rpdo {
        node: NodeId,
        number: u8,
        data: [u8; 8],
        len: u8,
    },
    /// Client to server (0x600 + node), the 8 bytes of [`crate::sdo::SdoCommand`].
    SdoRequest {
        node: NodeId,
        data: [u8; 8],
    },
    /// Server to client (0x580 + node).
    SdoResponse {
        node: NodeId,
        data: [u8; 8],
    },
}

/// A frame that is not a well-formed message of this subset.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("node-ID {0} is not a CANopen node-ID (1..=127)")]
    BadNodeId(u8),
    #[error("COB-ID 0x{0:03X} is not a message of the CANopen subset used here")]
    UnknownCobId(u16),
    #[error("COB-ID 0x{id:03X} carries {len} bytes; {expected} expected")]
    BadLength {
        id: u16,
        len: usize,
        expected: &'static str,
    },
    #[error("COB-ID 0x{id:03X}: byte 0x{byte:02X} is not a valid {what}")]
    BadByte {
        id: u16,
        byte: u8,
        what: &'static str,
    },
}

impl CanopenMessage {
    /// The COB-ID this message goes out on.
    pub fn cob_id(&self) -> u16 {
        let n = |node: &NodeId| u16::from(node.get());
        match self {
            Self::Nmt { .. } => cob::NMT,
            Self::Sync { .. } => cob::SYNC,
            Self::Emcy { node, .. } => cob::EMCY + n(node),
            Self::Heartbeat { node, .. } => cob::HEARTBEAT + n(node),
            Self::Tpdo { node, number, .. } => cob::TPDO[usize::from(number - 1)] + n(node),
            Self::Rpdo { node, number, .. } => cob::RPDO[usize::from(number - 1)] + n(node),
            Self::SdoRequest { node, .. } => cob::SDO_RX + n(node),
            Self::SdoResponse { node, .. } => cob::SDO_TX + n(node),
        }
    }

    pub fn encode(&self) -> CanFrame {
        let id = self.cob_id();
        let frame = |payload: &[u8]| CanFrame::new(id, payload).expect("COB-IDs are 11-bit");
        match *self {
            Self::Nmt { command, node } => frame(&[command as u8, node.map_or(0, NodeId::get)]),
            Self::Sync { counter: None } => frame(&[]),
            Self::Sync { counter: Some(c) } => frame(&[c]),
            Self::Emcy {
                error_code,
                error_register,
                vendor,
                ..
            } => {
                let mut d = [0u8; 8];
                d[..2].copy_from_slice(&error_code.to_le_bytes());
                d[2] = error_register;
                d[3..].copy_from_slice(&vendor);
                frame(&d)
            }
            Self::Heartbeat { state, .. } => frame(&[state as u8]),
            Self::Tpdo { data, len, .. } | Self::Rpdo { data, len, .. } => {
                frame(&data[..usize::from(len)])
            }
            Self::SdoRequest { data, .. } | Self::SdoResponse { data, .. } => frame(&data),
        }
    }

    pub fn decode(frame: &CanFrame) -> Result<Self, FrameError> {
        let id = frame.id();
        let data = frame.data();
        let len = data.len();
        let bad_len = |expected| FrameError::BadLength { id, len, expected };
        let node = || NodeId::new((id & 0x7F) as u8);
        let raw = || {
            let mut d = [0u8; 8];
            d[..len].copy_from_slice(data);
            d
        };
        if id == cob::NMT {
            if len != 2 {
                return Err(bad_len("2"));
            }
            let command = NmtCommand::from_raw(data[0]).ok_or(FrameError::BadByte {
                id,
                byte: data[0],
                what: "NMT command",
            })?;
            let node = match data[1] {
                0 => None,
                n => Some(NodeId::new(n)?),
            };
            return Ok(Self::Nmt { command, node });
        }
        if id == cob::SYNC {
            return match len {
                0 => Ok(Self::Sync { counter: None }),
                1 => Ok(Self::Sync {
                    counter: Some(data[0]),
                }),
                _ => Err(bad_len("0 or 1")),
            };
        }
        let function = id & !0x7F;
        let pdo_number = |table: &[u16; 4]| table.iter().position(|&f| f == function);
        if function == cob::EMCY {
            if len != 8 {
                return Err(bad_len("8"));
            }
            let mut vendor = [0u8; 5];
            vendor.copy_from_slice(&data[3..8]);
            return Ok(Self::Emcy {
                node: node()?,
                error_code: u16::from_le_bytes([data[0], data[1]]),
                error_register: data[2],
                vendor,
            });
        }
        if let Some(i) = pdo_number(&cob::TPDO) {
            return Ok(Self::Tpdo {
                node: node()?,
                number: i as u8 + 1,
                data: raw(),
                len: len as u8,
            });
        }
        if let Some(i) = pdo_number(&cob::RPDO) {
            return Ok(Self::Rpdo {
                node: node()?,
                number: i as u8 + 1,
                data: raw(),
                len: len as u8,
            });
        }
        match function {
            cob::SDO_TX | cob::SDO_RX => {
                if len != 8 {
                    return Err(bad_len("8"));
                }
                let (node, data) = (node()?, raw());
                Ok(if function == cob::SDO_TX {
                    Self::SdoResponse { node, data }
                } else {
                    Self::SdoRequest { node, data }
                })
            }
            cob::HEARTBEAT => {
                if len != 1 {
                    return Err(bad_len("1"));
                }
                let state = NmtState::from_byte(data[0]).ok_or(FrameError::BadByte {
                    id,
                    byte: data[0],
                    what: "NMT state",
                })?;
                Ok(Self::Heartbeat {
                    node: node()?,
                    state,
                })
            }
            _ => Err(FrameError::UnknownCobId(id)),
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn each_cob_id_is_named_by_its_function_code() {
        use super::cob::kind_of;
        for (id, kind) in [
            (0x000, Some("NMT")),
            (0x080, Some("SYNC")),
            (0x081, Some("EMCY")),
            (0x0FF, Some("EMCY")),
            (0x1A1, Some("TPDO1")),
            (0x221, Some("RPDO1")),
            (0x2A1, Some("TPDO2")),
            (0x4FF, Some("TPDO4")),
            (0x57F, Some("RPDO4")),
            (0x5A1, Some("SDO_TX")),
            (0x621, Some("SDO_RX")),
            (0x701, Some("HEARTBEAT")),
            (0x180, None),
            (0x700, None),
            (0x7FF, None),
            (0x1_0000, None),
        ] {
            assert_eq!(kind_of(id), kind, "0x{id:03X}");
        }
    }

    use super::*;

    fn node(n: u8) -> NodeId {
        NodeId::new(n).unwrap()
    }

    #[test]
    fn cob_ids_are_the_predefined_connection_set() {
        // CiA 301, table 41 (predefined connection set), for node 0x10.
        let n = node(0x10);
        let pdo = |number| CanopenMessage::Tpdo {
            node: n,
            number,
            data: [0; 8],
            len: 0,
        };
        assert_eq!(pdo(1).cob_id(), 0x190);
        assert_eq!(pdo(4).cob_id(), 0x490);
        let rpdo1 = CanopenMessage::Rpdo {
            node: n,
            number: 1,
            data: [0; 8],
            len: 4,
        };
        assert_eq!(rpdo1.cob_id(), 0x210);
        let hb = CanopenMessage::Heartbeat {
            node: n,
            state: NmtState::Operational,
        };
        assert_eq!(hb.encode(), CanFrame::new(0x710, &[0x05]).unwrap());
        let req = CanopenMessage::SdoRequest {
            node: n,
            data: [0; 8],
        };
        assert_eq!(req.cob_id(), 0x610);
        let nmt = CanopenMessage::Nmt {
            command: NmtCommand::ResetCommunication,
            node: None,
        };
        assert_eq!(nmt.encode(), CanFrame::new(0x000, &[0x82, 0x00]).unwrap());
    }

    #[test]
    fn every_message_decodes_to_itself() {
        let n = node(0x12);
        let messages = [
            CanopenMessage::Nmt {
                command: NmtCommand::Start,
                node: Some(n),
            },
            CanopenMessage::Sync { counter: None },
            CanopenMessage::Sync { counter: Some(7) },
            CanopenMessage::Emcy {
                node: n,
                error_code: 0x8130,
                error_register: 0x11,
                vendor: [1, 2, 3, 4, 5],
            },
            CanopenMessage::Heartbeat {
                node: n,
                state: NmtState::BootUp,
            },
            CanopenMessage::Tpdo {
                node: n,
                number: 1,
                data: [0xAA, 0xBB, 0xCC, 0xDD, 0, 0, 0, 0],
                len: 4,
            },
            CanopenMessage::Rpdo {
                node: n,
                number: 2,
                data: [1, 2, 3, 4, 5, 6, 7, 8],
                len: 8,
            },
            CanopenMessage::SdoRequest {
                node: n,
                data: [0x40, 0x00, 0x10, 0, 0, 0, 0, 0],
            },
            CanopenMessage::SdoResponse {
                node: n,
                data: [0x43, 0x00, 0x10, 0, 0x91, 0x01, 0x08, 0x00],
            },
        ];
        for m in messages {
            assert_eq!(CanopenMessage::decode(&m.encode()), Ok(m), "{m:?}");
        }
    }

    #[test]
    fn malformed_frames_are_refused_with_what_was_wrong() {
        let f = |id, d: &[u8]| CanopenMessage::decode(&CanFrame::new(id, d).unwrap());
        assert!(matches!(
            f(0x000, &[0x01]),
            Err(FrameError::BadLength { id: 0, len: 1, .. })
        ));
        assert_eq!(
            f(0x000, &[0x03, 0x10]),
            Err(FrameError::BadByte {
                id: 0,
                byte: 0x03,
                what: "NMT command"
            })
        );
        assert_eq!(f(0x000, &[0x01, 0x80]), Err(FrameError::BadNodeId(0x80)));
        assert!(matches!(
            f(0x590, &[0x60]),
            Err(FrameError::BadLength { .. })
        ));
        assert!(matches!(f(0x710, &[0x06]), Err(FrameError::BadByte { .. })));
        // COB-ID 0x100 is TIME, outside this subset; 0x180 would be a TPDO of node 0.
        assert_eq!(f(0x100, &[]), Err(FrameError::UnknownCobId(0x100)));
        assert_eq!(f(0x180, &[]), Err(FrameError::BadNodeId(0)));
    }
}
