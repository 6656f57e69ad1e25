//! The CiA 402 plant: the controller as NMT master and SYNC producer of two servo drives in
//! cyclic synchronous torque mode, as a [`Plant`] of the CANopen master.
//!
//! - start-up: the master's ([`canopen::configure::Configurator::for_drives`]): each drive
//!   checked (profile 402, the torque mode supported, the encoder resolution), set to cyclic
//!   synchronous torque, its stop options, PDOs and heartbeats written, then the NMT start;
//! - then the power state machine, walked from each drive's statusword: every period a SYNC
//!   and each drive's RPDO1 with the next controlword toward operation enabled
//!   ([`canopen::cia402::next_controlword`]) and 0 torque; the cycles begin only once both
//!   report operation enabled, within 1 s, else the run is refused naming the drive and its
//!   state;
//! - each cycle: SYNC, both TPDO1s (statusword and position actual value), RPDO1 of each drive
//!   with enable operation and the torque, per mille of rated torque for the law's volts
//!   ([`canopen::drives::ServoDrive::per_mille_of`]);
//! - a drive whose statusword leaves operation enabled, or shows its fault bit, stops the run;
//! - stop: quick stop, then disable voltage (an e-stop or a fault); finish: 0 torque, shutdown,
//!   disable voltage; then (the master's) NMT stop of both.

use crate::canopen::{CanopenMaster, Plant, TpdoIn, BOOT_TIMEOUT_NS, SDO_TIMEOUT_NS};
use canopen::cia402::{controlword, next_controlword, statusword, PowerState};
use canopen::configure::{Configurator, Role};
use canopen::drives::DriveMap;
use canopen::frame::cob;
use canopen::{CanopenMessage, NodeId};
use protocol::CanFrame;

/// The metadata record of the controller's log that holds the drive map (TOML).
pub const DRIVE_MAP_METADATA: &str = "cia402-drive-map";

/// Two CiA 402 drives of a [`DriveMap`].
#[derive(Debug, Clone)]
pub struct DrivePlant {
    map: DriveMap,
    nodes: [NodeId; 2],
    /// Each drive's last statusword.
    statuswords: [Option<u16>; 2],
    /// The controlword each drive was sent last.
    sent: [u16; 2],
    /// Both reported operation enabled: the torque is the law's.
    ready: bool,
}

/// The drives of `map` (validated), run at a period of `period_ns`.
pub type Cia402Profile = CanopenMaster<DrivePlant>;

impl CanopenMaster<DrivePlant> {
    pub fn new(map: DriveMap, period_ns: u64) -> Self {
        let nodes = [0, 1].map(|i| NodeId::new(map.drives[i].node).expect("a validated map"));
        Self::of(
            DrivePlant {
                map,
                nodes,
                statuswords: [None; 2],
                sent: [controlword::DISABLE_VOLTAGE; 2],
                ready: false,
            },
            period_ns,
        )
    }

    pub fn drive_map(&self) -> &DriveMap {
        &self.plant().map
    }
}

impl DrivePlant {
    fn rpdo(&mut self, j: usize, word: u16, torque: i16, out: &mut Vec<CanFrame>) {
        let mut data = [0u8; 8];
        data[..2].copy_from_slice(&word.to_le_bytes());
        data[2..4].copy_from_slice(&torque.to_le_bytes());
        self.sent[j] = word;
        out.push(
            CanopenMessage::Rpdo {
                node: self.nodes[j],
                number: 1,
                data,
                len: 4,
            }
            .encode(),
        );
    }

    fn state(&self, j: usize) -> Option<PowerState> {
        self.statuswords[j].and_then(PowerState::of_statusword)
    }

    fn describe(&self, j: usize) -> String {
        let node = self.nodes[j];
        match self.statuswords[j] {
            None => format!("drive {node} (joint {}) sent no statusword", j + 1),
            Some(w) => match PowerState::of_statusword(w) {
                Some(s) => format!(
                    "drive {node} (joint {}) is in {s} (statusword 0x{w:04X})",
                    j + 1
                ),
                None => format!(
                    "drive {node} (joint {}) sent statusword 0x{w:04X}, no CiA 402 state",
                    j + 1
                ),
            },
        }
    }
}

impl Plant for DrivePlant {
    fn name(&self) -> &'static str {
        "cia402"
    }

    fn metadata(&self) -> (&'static str, String) {
        (
            DRIVE_MAP_METADATA,
            toml::to_string(&self.map).expect("the map serialises"),
        )
    }

    fn configurator(&self) -> Configurator {
        Configurator::for_drives(&self.map, SDO_TIMEOUT_NS, BOOT_TIMEOUT_NS)
    }

    fn master(&self) -> NodeId {
        NodeId::new(self.map.master_node).expect("a validated map")
    }

    fn master_heartbeat_ms(&self) -> u16 {
        self.map.master_heartbeat_ms
    }

    fn heartbeat_ms(&self, role: Role) -> u16 {
        match role {
            Role::Drive(j) => self.map.drives[usize::from(j) - 1].heartbeat_ms,
            other => unreachable!("a drive plant has no {other}"),
        }
    }

    fn receive_ids(&self) -> Vec<u16> {
        let mut ids: Vec<u16> = self
            .nodes
            .iter()
            .flat_map(|n| {
                let n = u16::from(n.get());
                [
                    cob::EMCY + n,
                    cob::SDO_TX + n,
                    cob::HEARTBEAT + n,
                    cob::TPDO[0] + n,
                ]
            })
            .collect();
        ids.sort_unstable();
        ids
    }

    fn quantise(&self, volts: [f64; 2]) -> [f64; 2] {
        [0, 1].map(|j| {
            let d = &self.map.drives[j];
            d.volts_of(d.per_mille_of(volts[j]))
        })
    }

    fn drive(&mut self, volts: Option<[f64; 2]>, out: &mut Vec<CanFrame>) {
        for j in 0..2 {
            // Torque only once both drives are enabled; before, the walk's word at 0.
            let (word, torque) = match volts.filter(|_| self.ready) {
                Some(v) => (
                    controlword::ENABLE_OPERATION_CMD,
                    self.map.drives[j].per_mille_of(v[j]),
                ),
                None => (self.sent[j], 0),
            };
            self.rpdo(j, word, torque, out);
        }
    }

    fn stop(&mut self, emergency: bool, out: &mut Vec<CanFrame>) {
        let words: &[u16] = if emergency {
            &[controlword::QUICK_STOP_CMD, controlword::DISABLE_VOLTAGE]
        } else {
            &[controlword::SHUTDOWN, controlword::DISABLE_VOLTAGE]
        };
        for &w in words {
            for j in 0..2 {
                self.rpdo(j, w, 0, out);
            }
        }
        self.ready = false;
    }

    fn tpdo(&mut self, node: NodeId, data: &[u8]) -> TpdoIn {
        let Some(j) = self.nodes.iter().position(|&n| n == node) else {
            return TpdoIn::NotOurs;
        };
        let (Some(word), Some(counts)) = (
            data.get(..2).map(|b| u16::from_le_bytes([b[0], b[1]])),
            data.get(2..).and_then(canopen::pdo::position),
        ) else {
            return TpdoIn::Malformed;
        };
        self.statuswords[j] = Some(word);
        if self.ready
            && (word & statusword::FAULT != 0
                || PowerState::of_statusword(word) != Some(PowerState::OperationEnabled))
        {
            return TpdoIn::Fault {
                joint: j,
                counts,
                reason: format!("{}: no longer operation enabled", self.describe(j)),
            };
        }
        if !self.ready && (0..2).all(|i| self.state(i) == Some(PowerState::OperationEnabled)) {
            self.ready = true;
        }
        TpdoIn::Position { joint: j, counts }
    }

    fn ready(&self) -> bool {
        self.ready
    }

    fn prepare(&mut self, out: &mut Vec<CanFrame>) {
        out.push(CanopenMessage::Sync { counter: None }.encode());
        for j in 0..2 {
            let word = self
                .state(j)
                .and_then(|s| next_controlword(s, self.sent[j]))
                .unwrap_or(self.sent[j]);
            self.rpdo(j, word, 0, out);
        }
    }

    fn not_ready(&self) -> String {
        let j = (0..2)
            .find(|&j| self.state(j) != Some(PowerState::OperationEnabled))
            .unwrap_or(0);
        format!(
            "{}: not operation enabled 1 s after the NMT start; the controller walked it \
             with CiA 402's controlwords",
            self.describe(j)
        )
    }

    fn is_command(&self, frame: &CanFrame) -> bool {
        matches!(CanopenMessage::decode(frame), Ok(CanopenMessage::Rpdo { node, number: 1, .. }) if self.nodes.contains(&node))
    }
}
