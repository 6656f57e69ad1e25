//! The NMT master's start-up of the plant, sans-IO: reset communication, wait for every
//! node's boot-up, check and configure each node by SDO, then start them. Frames and the time
//! come in as values; the requests to send go out.
//!
//! What is configured, node by node (all in pre-operational, each PDO disabled while its
//! mapping is written, as CiA 301 asks):
//! - every node: 0x1000 read and checked against its profile, 0x1018 read (the identity, to
//!   log), its heartbeat producer time 0x1017;
//! - the I/O module: RPDO1 mapping both analogue outputs (0x6411, INTEGER16), transmission
//!   type 0xFF (applied on reception); error mode 0x6443 = 1 and error value 0x6444 = 0 per
//!   output, so that an error drives them to 0 V; the consumer heartbeat 0x1016 watching the
//!   master;
//! - each encoder: 0x6001 read and checked against the map; TPDO1 mapping the position value
//!   0x6004 (UNSIGNED32), transmission type 1 (every SYNC).
//!
//! Or, for a plant of CiA 402 drives ([`Configurator::for_drives`]), each drive: 0x1000
//! checked for profile 402, 0x6502 for cyclic synchronous torque, 0x608F against the map's
//! increments; the mode (0x6060 = 10, read back from 0x6061), max torque 0x6072, the quick
//! stop and abort connection options (0x605A, 0x6007, so that a lost master stops the motor);
//! RPDO1 mapping controlword and target torque (0xFF), TPDO1 mapping statusword and position
//! actual value (every SYNC); the consumer heartbeat 0x1016 watching the master.

use crate::client::{SdoClient, SdoDone, SdoError};
use crate::drives::DriveMap;
use crate::frame::{CanopenMessage, NmtCommand, NmtState, NodeId};
use crate::map::DeviceMap;
use crate::objects::*;
use crate::sdo::AbortCode;
use protocol::CanFrame;

/// What a node is in the plant, for messages and checks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    IoModule,
    /// Joint 1 or 2.
    Encoder(u8),
    /// The CiA 402 drive of joint 1 or 2.
    Drive(u8),
}

impl core::fmt::Display for Role {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Role::IoModule => write!(f, "the I/O module"),
            Role::Encoder(j) => write!(f, "the encoder of joint {j}"),
            Role::Drive(j) => write!(f, "the drive of joint {j}"),
        }
    }
}

/// Why the plant could not be configured: one line naming the node and the object.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConfigureError {
    #[error("node {node} ({role}) sent no boot-up within {waited_ms} ms of the NMT reset communication: is it on the bus, with this node-ID?")]
    NoBootUp {
        node: NodeId,
        role: Role,
        waited_ms: u64,
    },
    #[error("{0}")]
    Sdo(#[from] SdoError),
    #[error("node {node} ({role}), object 0x{index:04X} sub {sub}: {found}, expected {expected}")]
    Mismatch {
        node: NodeId,
        role: Role,
        index: u16,
        sub: u8,
        found: String,
        expected: String,
    },
}

/// A node's identity object 0x1018 (sub-indices a device lacks stay `None`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Identity {
    pub vendor: Option<u32>,
    pub product: Option<u32>,
    pub revision: Option<u32>,
    pub serial: Option<u32>,
}

impl core::fmt::Display for Identity {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let v = |x: Option<u32>| x.map_or("-".to_owned(), |x| format!("0x{x:08X}"));
        write!(
            f,
            "vendor {}, product {}, revision {}, serial {}",
            v(self.vendor),
            v(self.product),
            v(self.revision),
            v(self.serial)
        )
    }
}

/// What the start-up reached, for the caller to act on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Progress {
    /// Every node sent its boot-up: [`Configurator::configure`] may begin.
    AllBooted,
    /// A node's device type and identity, read.
    Identified {
        node: NodeId,
        role: Role,
        device_type: u32,
        identity: Identity,
    },
    /// Every node configured and the NMT start sent.
    Started,
}

/// What one step checks of a value read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Check {
    None,
    /// Device type of a CiA 401 module with analogue outputs.
    IoDeviceType,
    /// Device type of a CiA 406 encoder.
    EncoderDeviceType,
    /// Device type of a CiA 402 drive.
    DriveDeviceType,
    /// These bits all set.
    AllBits(u32),
    Equals(u32),
    /// Identity sub-index (1..=4); 2..=4 may be missing.
    Identity(u8),
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Step {
    Read { index: u16, sub: u8, check: Check },
    Write { index: u16, sub: u8, data: Vec<u8> },
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Stage {
    Idle,
    AwaitBootUp {
        until_ns: u64,
    },
    Booted,
    /// Step `step` of node `node` (an index into `nodes`) is under way.
    Configuring {
        node: usize,
        step: usize,
    },
    Started,
    Failed,
}

/// The start-up sequence of [`DeviceMap`]'s nodes.
#[derive(Debug, Clone)]
pub struct Configurator {
    nodes: Vec<(NodeId, Role)>,
    plans: Vec<Vec<Step>>,
    clients: Vec<SdoClient>,
    booted: Vec<bool>,
    boot_timeout_ns: u64,
    stage: Stage,
    device_type: u32,
    identity: Identity,
}

fn write_u8(index: u16, sub: u8, v: u8) -> Step {
    Step::Write {
        index,
        sub,
        data: vec![v],
    }
}

fn write_u16(index: u16, sub: u8, v: u16) -> Step {
    Step::Write {
        index,
        sub,
        data: v.to_le_bytes().to_vec(),
    }
}

fn write_u32(index: u16, sub: u8, v: u32) -> Step {
    Step::Write {
        index,
        sub,
        data: v.to_le_bytes().to_vec(),
    }
}

fn read(index: u16, sub: u8, check: Check) -> Step {
    Step::Read { index, sub, check }
}

/// Bit 31 of a PDO's COB-ID entry: the PDO is not valid (disabled).
const PDO_DISABLED: u32 = 0x8000_0000;

/// Disable PDO `comm`, set its transmission type, map `entries`, enable it on `cob_id`.
fn pdo(comm: u16, mapping: u16, cob_id: u16, transmission: u8, entries: &[u32]) -> Vec<Step> {
    let mut steps = vec![
        write_u32(comm, 1, PDO_DISABLED | u32::from(cob_id)),
        write_u8(comm, 2, transmission),
        write_u8(mapping, 0, 0),
    ];
    for (i, &e) in entries.iter().enumerate() {
        steps.push(write_u32(mapping, i as u8 + 1, e));
    }
    steps.push(write_u8(mapping, 0, entries.len() as u8));
    steps.push(write_u32(comm, 1, u32::from(cob_id)));
    steps
}

fn identify(device_type: Check) -> Vec<Step> {
    let mut steps = vec![read(DEVICE_TYPE, 0, device_type)];
    steps.extend((1..=4).map(|s| read(IDENTITY, s, Check::Identity(s))));
    steps
}

impl Configurator {
    /// The sequence for the drives of `map` (validated).
    pub fn for_drives(map: &DriveMap, sdo_timeout_ns: u64, boot_timeout_ns: u64) -> Self {
        let mut nodes = vec![];
        let mut plans = vec![];
        for (j, d) in map.drives.iter().enumerate() {
            let node = NodeId::new(d.node).expect("a validated map");
            let mut plan = identify(Check::DriveDeviceType);
            plan.extend([
                read(
                    SUPPORTED_DRIVE_MODES,
                    0,
                    Check::AllBits(SUPPORTS_CYCLIC_SYNCHRONOUS_TORQUE),
                ),
                read(
                    POSITION_ENCODER_RESOLUTION,
                    1,
                    Check::Equals(d.increments_per_revolution),
                ),
                write_u8(MODES_OF_OPERATION, 0, MODE_CYCLIC_SYNCHRONOUS_TORQUE as u8),
                read(
                    MODES_OF_OPERATION_DISPLAY,
                    0,
                    Check::Equals(MODE_CYCLIC_SYNCHRONOUS_TORQUE as u32),
                ),
                write_u16(MAX_TORQUE, 0, d.max_torque_per_mille),
                write_u16(QUICK_STOP_OPTION, 0, d.quick_stop_option as u16),
                write_u16(ABORT_CONNECTION_OPTION, 0, d.abort_connection_option as u16),
            ]);
            plan.extend(pdo(
                RPDO_COMMUNICATION,
                RPDO_MAPPING,
                crate::frame::cob::RPDO[0] + u16::from(node.get()),
                TRANSMISSION_EVENT,
                &[
                    mapping_entry(CONTROLWORD, 0, 16),
                    mapping_entry(TARGET_TORQUE, 0, 16),
                ],
            ));
            plan.extend(pdo(
                TPDO_COMMUNICATION,
                TPDO_MAPPING,
                crate::frame::cob::TPDO[0] + u16::from(node.get()),
                TRANSMISSION_EVERY_SYNC,
                &[
                    mapping_entry(STATUSWORD, 0, 16),
                    mapping_entry(POSITION_ACTUAL_VALUE, 0, 32),
                ],
            ));
            // TPDO2, velocity and torque actual value, where the map asks for it; otherwise
            // off, whatever the drive's default: the bus carries what the plan says.
            let tpdo2 = crate::frame::cob::TPDO[1] + u16::from(node.get());
            if d.velocity_in_tpdo {
                plan.extend(pdo(
                    TPDO_COMMUNICATION + 1,
                    TPDO_MAPPING + 1,
                    tpdo2,
                    TRANSMISSION_EVERY_SYNC,
                    &[
                        mapping_entry(VELOCITY_ACTUAL_VALUE, 0, 32),
                        mapping_entry(TORQUE_ACTUAL_VALUE, 0, 16),
                    ],
                ));
            } else {
                plan.push(write_u32(
                    TPDO_COMMUNICATION + 1,
                    1,
                    PDO_DISABLED | u32::from(tpdo2),
                ));
            }
            // The software position limit only where the map sets one: what [0, 0] means is
            // the drive maker's.
            if let Some([min, max]) = d.position_limit() {
                plan.push(write_u32(SOFTWARE_POSITION_LIMIT, 1, min as u32));
                plan.push(write_u32(SOFTWARE_POSITION_LIMIT, 2, max as u32));
            }
            plan.push(write_u32(
                CONSUMER_HEARTBEAT_TIME,
                1,
                (u32::from(map.master_node) << 16) | u32::from(d.master_timeout_ms),
            ));
            plan.push(write_u16(PRODUCER_HEARTBEAT_TIME, 0, d.heartbeat_ms));
            nodes.push((node, Role::Drive(j as u8 + 1)));
            plans.push(plan);
        }
        Self::with_plans(nodes, plans, sdo_timeout_ns, boot_timeout_ns)
    }

    fn with_plans(
        nodes: Vec<(NodeId, Role)>,
        plans: Vec<Vec<Step>>,
        sdo_timeout_ns: u64,
        boot_timeout_ns: u64,
    ) -> Self {
        Self {
            clients: nodes
                .iter()
                .map(|&(n, _)| SdoClient::new(n, sdo_timeout_ns))
                .collect(),
            booted: vec![false; nodes.len()],
            nodes,
            plans,
            boot_timeout_ns,
            stage: Stage::Idle,
            device_type: 0,
            identity: Identity::default(),
        }
    }

    /// The sequence for `map` (validated); SDO transfers time out after `sdo_timeout_ns`,
    /// the boot-ups after `boot_timeout_ns`.
    pub fn new(map: &DeviceMap, sdo_timeout_ns: u64, boot_timeout_ns: u64) -> Self {
        let io = map.io_node();
        let io_cfg = &map.io_module;
        let nodes = map.devices();
        let mut plans = vec![];
        let mut plan = identify(Check::IoDeviceType);
        let outputs = io_cfg.outputs;
        plan.extend(pdo(
            RPDO_COMMUNICATION,
            RPDO_MAPPING,
            crate::frame::cob::RPDO[0] + u16::from(io.get()),
            TRANSMISSION_EVENT,
            &outputs.map(|s| mapping_entry(ANALOGUE_OUTPUT_16, s, 16)),
        ));
        for s in outputs {
            // Error mode 1: on an error the output takes its error value, 0 counts (0 V).
            plan.push(write_u8(ANALOGUE_OUTPUT_ERROR_MODE, s, 1));
            plan.push(Step::Write {
                index: ANALOGUE_OUTPUT_ERROR_VALUE,
                sub: s,
                data: 0i32.to_le_bytes().to_vec(),
            });
        }
        plan.push(write_u32(
            CONSUMER_HEARTBEAT_TIME,
            1,
            (u32::from(map.master_node) << 16) | u32::from(io_cfg.master_timeout_ms),
        ));
        plan.push(write_u16(PRODUCER_HEARTBEAT_TIME, 0, io_cfg.heartbeat_ms));
        plans.push(plan);
        for (node, enc) in map.encoder_nodes().into_iter().zip(&map.encoders) {
            let mut plan = identify(Check::EncoderDeviceType);
            plan.push(read(
                MEASURING_UNITS_PER_REVOLUTION,
                0,
                Check::Equals(enc.units_per_revolution),
            ));
            plan.extend(pdo(
                TPDO_COMMUNICATION,
                TPDO_MAPPING,
                crate::frame::cob::TPDO[0] + u16::from(node.get()),
                TRANSMISSION_EVERY_SYNC,
                &[mapping_entry(POSITION_VALUE, 0, 32)],
            ));
            plan.push(write_u16(PRODUCER_HEARTBEAT_TIME, 0, enc.heartbeat_ms));
            plans.push(plan);
        }
        Self::with_plans(nodes, plans, sdo_timeout_ns, boot_timeout_ns)
    }

    /// The nodes and what each is, the I/O module first.
    pub fn nodes(&self) -> &[(NodeId, Role)] {
        &self.nodes
    }

    pub fn started(&self) -> bool {
        self.stage == Stage::Started
    }

    /// Reset communication of every node, then wait for the boot-ups.
    pub fn start(&mut self, now_ns: u64, out: &mut Vec<CanFrame>) {
        out.push(
            CanopenMessage::Nmt {
                command: NmtCommand::ResetCommunication,
                node: None,
            }
            .encode(),
        );
        self.booted.fill(false);
        self.stage = Stage::AwaitBootUp {
            until_ns: now_ns + self.boot_timeout_ns,
        };
    }

    /// Begin the SDO configuration (once every node booted).
    pub fn configure(&mut self, now_ns: u64, out: &mut Vec<CanFrame>) -> Option<Progress> {
        debug_assert_eq!(self.stage, Stage::Booted);
        self.begin(now_ns, 0, 0, out)
    }

    /// The time by which [`Configurator::poll`] has something to check.
    pub fn next_deadline_ns(&self) -> Option<u64> {
        match self.stage {
            Stage::AwaitBootUp { until_ns } => Some(until_ns),
            Stage::Configuring { node, .. } => self.clients[node].deadline_ns(),
            _ => None,
        }
    }

    /// The time is `now_ns`: boot-ups and SDO answers that did not come in time.
    pub fn poll(&mut self, now_ns: u64, out: &mut Vec<CanFrame>) -> Result<(), ConfigureError> {
        match self.stage {
            Stage::AwaitBootUp { until_ns } if now_ns >= until_ns => {
                let i = self.booted.iter().position(|b| !b).expect("not all booted");
                let (node, role) = self.nodes[i];
                self.stage = Stage::Failed;
                Err(ConfigureError::NoBootUp {
                    node,
                    role,
                    waited_ms: self.boot_timeout_ns / 1_000_000,
                })
            }
            Stage::Configuring { node, .. } => match self.clients[node].poll(now_ns, out) {
                Some(e) => {
                    self.stage = Stage::Failed;
                    Err(e.into())
                }
                None => Ok(()),
            },
            _ => Ok(()),
        }
    }

    /// A frame received at `now_ns`, decoded.
    pub fn on_message(
        &mut self,
        now_ns: u64,
        message: &CanopenMessage,
        out: &mut Vec<CanFrame>,
    ) -> Result<Option<Progress>, ConfigureError> {
        match (&self.stage, message) {
            (
                Stage::AwaitBootUp { .. },
                CanopenMessage::Heartbeat {
                    node,
                    state: NmtState::BootUp,
                },
            ) => {
                if let Some(i) = self.nodes.iter().position(|(n, _)| n == node) {
                    self.booted[i] = true;
                }
                if self.booted.iter().all(|&b| b) {
                    self.stage = Stage::Booted;
                    return Ok(Some(Progress::AllBooted));
                }
                Ok(None)
            }
            (
                &Stage::Configuring { node, step },
                CanopenMessage::SdoResponse { node: from, data },
            ) if *from == self.nodes[node].0 => {
                match self.clients[node].on_response(now_ns, data, out) {
                    None => Ok(None),
                    Some(Err(e)) if self.optional_missing(node, step, &e) => {
                        self.check(node, step, Err(()))?;
                        self.advance(now_ns, node, step, out)
                    }
                    Some(Err(e)) => self.fail(e.into()),
                    Some(Ok(done)) => {
                        if let SdoDone::Uploaded { data, .. } = done {
                            self.check(node, step, Ok(&data))?;
                        }
                        self.advance(now_ns, node, step, out)
                    }
                }
            }
            _ => Ok(None),
        }
    }

    fn fail<T>(&mut self, e: ConfigureError) -> Result<T, ConfigureError> {
        self.stage = Stage::Failed;
        Err(e)
    }

    /// A device may lack the optional sub-indices of its identity (2..=4).
    fn optional_missing(&self, node: usize, step: usize, e: &SdoError) -> bool {
        matches!(
            self.plans[node][step],
            Step::Read {
                check: Check::Identity(2..=4),
                ..
            }
        ) && matches!(e, SdoError::Aborted { code, .. }
            if [AbortCode::NO_SUBINDEX, AbortCode::NO_OBJECT].contains(code))
    }

    /// The value of read step `step` of node `node` against what it must be.
    fn check(
        &mut self,
        node: usize,
        step: usize,
        data: Result<&[u8], ()>,
    ) -> Result<(), ConfigureError> {
        let Step::Read { index, sub, check } = self.plans[node][step] else {
            return Ok(());
        };
        let (id, role) = self.nodes[node];
        // UNSIGNED8 to UNSIGNED32 (an INTEGER8 mode display among them), zero-extended.
        let value = data.ok().filter(|d| (1..=4).contains(&d.len())).map(|d| {
            let mut b = [0u8; 4];
            b[..d.len()].copy_from_slice(d);
            u32::from_le_bytes(b)
        });
        let mismatch = |found: String, expected: &str| ConfigureError::Mismatch {
            node: id,
            role,
            index,
            sub,
            found,
            expected: expected.into(),
        };
        let Some(v) = value else {
            if check == Check::None || matches!(check, Check::Identity(_)) && data.is_err() {
                return Ok(());
            }
            self.stage = Stage::Failed;
            return Err(mismatch(
                format!("{} bytes", data.map_or(0, <[u8]>::len)),
                "a number of 1 to 4 bytes",
            ));
        };
        let ok = match check {
            Check::None => true,
            Check::IoDeviceType => {
                self.device_type = v;
                v & 0xFFFF == u32::from(PROFILE_401) && v & IO_FUNCTION_ANALOGUE_OUTPUT != 0
            }
            Check::EncoderDeviceType => {
                self.device_type = v;
                v & 0xFFFF == u32::from(PROFILE_406)
            }
            Check::DriveDeviceType => {
                self.device_type = v;
                v & 0xFFFF == u32::from(PROFILE_402)
            }
            Check::AllBits(bits) => v & bits == bits,
            Check::Equals(x) => v == x,
            Check::Identity(s) => {
                let slot = match s {
                    1 => &mut self.identity.vendor,
                    2 => &mut self.identity.product,
                    3 => &mut self.identity.revision,
                    _ => &mut self.identity.serial,
                };
                *slot = Some(v);
                true
            }
        };
        if ok {
            return Ok(());
        }
        self.stage = Stage::Failed;
        Err(match check {
            Check::IoDeviceType => mismatch(
                format!("device type 0x{v:08X}"),
                "a CiA 401 module with analogue outputs (0x0191 in the low word, bit 0x00080000 set)",
            ),
            Check::EncoderDeviceType => mismatch(
                format!("device type 0x{v:08X}"),
                "a CiA 406 encoder (0x0196 in the low word)",
            ),
            Check::DriveDeviceType => mismatch(
                format!("device type 0x{v:08X}"),
                "a CiA 402 drive (0x0192 in the low word)",
            ),
            Check::AllBits(bits) => mismatch(
                format!("0x{v:08X}"),
                &format!("bits 0x{bits:08X} set (for the supported drive modes: cyclic synchronous torque)"),
            ),
            Check::Equals(x) => mismatch(v.to_string(), &x.to_string()),
            _ => unreachable!("always ok"),
        })
    }

    /// Step `step` of node `node` is done: the next one, the next node, or the NMT start.
    fn advance(
        &mut self,
        now_ns: u64,
        node: usize,
        step: usize,
        out: &mut Vec<CanFrame>,
    ) -> Result<Option<Progress>, ConfigureError> {
        let identified = matches!(
            self.plans[node][step],
            Step::Read {
                check: Check::Identity(4),
                ..
            }
        );
        let progress = identified.then(|| Progress::Identified {
            node: self.nodes[node].0,
            role: self.nodes[node].1,
            device_type: self.device_type,
            identity: std::mem::take(&mut self.identity),
        });
        let next = if step + 1 < self.plans[node].len() {
            self.begin(now_ns, node, step + 1, out)
        } else {
            self.begin(now_ns, node + 1, 0, out)
        };
        // Only one of the two can be something: identification is never a plan's last step.
        Ok(progress.or(next))
    }

    /// Send step `step` of node `node`, or start every node when none is left.
    fn begin(
        &mut self,
        now_ns: u64,
        node: usize,
        step: usize,
        out: &mut Vec<CanFrame>,
    ) -> Option<Progress> {
        if node == self.nodes.len() {
            for &(n, _) in &self.nodes {
                out.push(
                    CanopenMessage::Nmt {
                        command: NmtCommand::Start,
                        node: Some(n),
                    }
                    .encode(),
                );
            }
            self.stage = Stage::Started;
            return Some(Progress::Started);
        }
        let client = &mut self.clients[node];
        out.push(match &self.plans[node][step] {
            Step::Read { index, sub, .. } => client.upload(now_ns, *index, *sub),
            Step::Write { index, sub, data } => client.download(now_ns, *index, *sub, data),
        });
        self.stage = Stage::Configuring { node, step };
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sdo::{Direction, Initiate, SdoCommand};
    use std::collections::BTreeMap;

    const SDO_TIMEOUT: u64 = 100_000_000;
    const BOOT_TIMEOUT: u64 = 1_000_000_000;

    /// Expedited SDO servers over object dictionaries of u32 values, recording every write.
    struct Devices {
        od: BTreeMap<(u8, u16, u8), Vec<u8>>,
        writes: Vec<(u8, u16, u8, Vec<u8>)>,
        /// Abort writes to this object with this code.
        refuse: Option<((u8, u16, u8), AbortCode)>,
    }

    impl Devices {
        fn stock() -> Self {
            let mut od = BTreeMap::new();
            let mut put = |n: u8, i: u16, s: u8, v: u32| {
                od.insert((n, i, s), v.to_le_bytes().to_vec());
            };
            put(0x10, 0x1000, 0, 0x0008_0191);
            for n in [0x11, 0x12] {
                put(n, 0x1000, 0, 0x0002_0196);
                put(n, 0x6001, 0, 4096);
            }
            for n in [0x10, 0x11, 0x12] {
                for s in 1..=3 {
                    put(n, 0x1018, s, u32::from(n) * 0x100 + u32::from(s));
                }
                // No serial number (sub 4): optional.
            }
            Self {
                od,
                writes: vec![],
                refuse: None,
            }
        }

        /// The answer of the server addressed by `frame`.
        fn answer(&mut self, frame: &CanFrame) -> Option<CanopenMessage> {
            let CanopenMessage::SdoRequest { node, data } = CanopenMessage::decode(frame).ok()?
            else {
                return None;
            };
            let n = node.get();
            let reply = match SdoCommand::decode(Direction::ClientToServer, &data).unwrap() {
                SdoCommand::InitiateUpload { index, sub } => match self.od.get(&(n, index, sub)) {
                    Some(v) => SdoCommand::InitiateUploadResponse {
                        index,
                        sub,
                        initiate: Initiate::expedited(v).unwrap(),
                    },
                    None => SdoCommand::Abort {
                        index,
                        sub,
                        code: AbortCode::NO_SUBINDEX,
                    },
                },
                SdoCommand::InitiateDownload {
                    index,
                    sub,
                    initiate,
                } => match self.refuse {
                    Some((at, code)) if at == (n, index, sub) => {
                        SdoCommand::Abort { index, sub, code }
                    }
                    _ => {
                        let v = initiate.expedited_bytes().unwrap().to_vec();
                        self.writes.push((n, index, sub, v.clone()));
                        self.od.insert((n, index, sub), v);
                        SdoCommand::InitiateDownloadResponse { index, sub }
                    }
                },
                other => panic!("unexpected {other:?}"),
            };
            Some(CanopenMessage::SdoResponse {
                node,
                data: reply.encode(),
            })
        }
    }

    fn boot_up(n: u8) -> CanopenMessage {
        CanopenMessage::Heartbeat {
            node: NodeId::new(n).unwrap(),
            state: NmtState::BootUp,
        }
    }

    /// Start-up against `dev` to its end: the progress reports, the frames that were not SDO,
    /// and the error if any.
    fn run(dev: &mut Devices) -> (Vec<Progress>, Vec<CanFrame>, Option<ConfigureError>) {
        let mut c = Configurator::new(&DeviceMap::default(), SDO_TIMEOUT, BOOT_TIMEOUT);
        let mut out = vec![];
        c.start(0, &mut out);
        let mut progress = vec![];
        for n in [0x12, 0x10, 0x11] {
            progress.extend(c.on_message(1, &boot_up(n), &mut out).unwrap());
        }
        progress.extend(c.configure(2, &mut out));
        let mut other = vec![];
        while let Some(f) = (!out.is_empty()).then(|| out.remove(0)) {
            match dev.answer(&f) {
                Some(reply) => match c.on_message(3, &reply, &mut out) {
                    Ok(p) => progress.extend(p),
                    Err(e) => return (progress, other, Some(e)),
                },
                None => other.push(f),
            }
        }
        (progress, other, None)
    }

    #[test]
    fn the_plant_is_reset_checked_configured_and_started() {
        let mut dev = Devices::stock();
        let (progress, nmt, err) = run(&mut dev);
        assert_eq!(err, None);
        // NMT reset communication of all nodes (82 00), then a start (01 n) for each node.
        let nmt: Vec<(u16, Vec<u8>)> = nmt.iter().map(|f| (f.id(), f.data().to_vec())).collect();
        assert_eq!(
            nmt,
            [
                (0x000, vec![0x82, 0x00]),
                (0x000, vec![0x01, 0x10]),
                (0x000, vec![0x01, 0x11]),
                (0x000, vec![0x01, 0x12])
            ]
        );
        assert_eq!(progress[0], Progress::AllBooted);
        assert_eq!(progress.last(), Some(&Progress::Started));
        assert_eq!(
            progress[1],
            Progress::Identified {
                node: NodeId::new(0x10).unwrap(),
                role: Role::IoModule,
                device_type: 0x0008_0191,
                identity: Identity {
                    vendor: Some(0x1001),
                    product: Some(0x1002),
                    revision: Some(0x1003),
                    serial: None
                }
            }
        );
        let u32le = |v: u32| v.to_le_bytes().to_vec();
        // The plant: RPDO1 of 0x10 on 0x210 with 0x6411 sub 1 and 2 (16 bits each),
        // applied on reception (0xFF); error mode 1 and value 0; the master (node 1) watched
        // for 50 ms; heartbeats every 100 ms; TPDO1 of each encoder with 0x6004 (32 bits)
        // every SYNC (1).
        let mut expected = vec![
            (0x10, 0x1400, 1, u32le(0x8000_0210)),
            (0x10, 0x1400, 2, vec![0xFF]),
            (0x10, 0x1600, 0, vec![0]),
            (0x10, 0x1600, 1, u32le(0x6411_0110)),
            (0x10, 0x1600, 2, u32le(0x6411_0210)),
            (0x10, 0x1600, 0, vec![2]),
            (0x10, 0x1400, 1, u32le(0x0000_0210)),
            (0x10, 0x6443, 1, vec![1]),
            (0x10, 0x6444, 1, u32le(0)),
            (0x10, 0x6443, 2, vec![1]),
            (0x10, 0x6444, 2, u32le(0)),
            (0x10, 0x1016, 1, u32le(0x0001_0032)),
            (0x10, 0x1017, 0, vec![100, 0]),
        ];
        for n in [0x11u8, 0x12] {
            let tpdo = 0x180 + u32::from(n);
            expected.extend([
                (n, 0x1800, 1, u32le(0x8000_0000 | tpdo)),
                (n, 0x1800, 2, vec![1]),
                (n, 0x1A00, 0, vec![0]),
                (n, 0x1A00, 1, u32le(0x6004_0020)),
                (n, 0x1A00, 0, vec![1]),
                (n, 0x1800, 1, u32le(tpdo)),
                (n, 0x1017, 0, vec![100, 0]),
            ]);
        }
        assert_eq!(dev.writes, expected);
    }

    #[test]
    fn an_io_module_without_analogue_outputs_is_refused_naming_node_and_object() {
        let mut dev = Devices::stock();
        // CiA 401 with digital outputs only (bit 17), no analogue-output bit.
        dev.od
            .insert((0x10, 0x1000, 0), 0x0002_0191u32.to_le_bytes().to_vec());
        let (_, _, err) = run(&mut dev);
        let line = err.unwrap().to_string();
        assert!(
            line.starts_with(
                "node 0x10 (the I/O module), object 0x1000 sub 0: device type 0x00020191"
            ),
            "{line}"
        );
        assert!(dev.writes.is_empty(), "nothing written to a wrong device");
    }

    #[test]
    fn an_encoder_of_another_profile_is_refused() {
        let mut dev = Devices::stock();
        dev.od
            .insert((0x12, 0x1000, 0), 0x0000_0192u32.to_le_bytes().to_vec());
        let line = run(&mut dev).2.unwrap().to_string();
        assert!(
            line.starts_with("node 0x12 (the encoder of joint 2), object 0x1000 sub 0"),
            "{line}"
        );
    }

    #[test]
    fn an_abort_during_configuration_ends_it_with_node_object_and_code() {
        let mut dev = Devices::stock();
        dev.refuse = Some(((0x10, 0x6443, 2), AbortCode::VALUE_RANGE));
        let (progress, nmt, err) = run(&mut dev);
        assert_eq!(
            err.unwrap().to_string(),
            "node 0x10, object 0x6443 sub 2: the device aborted the SDO transfer with 0x06090030 (invalid value for parameter)"
        );
        assert!(!progress.contains(&Progress::Started));
        assert_eq!(nmt.len(), 1, "no NMT start after a failure");
    }

    #[test]
    fn a_missing_node_is_named_after_the_boot_up_timeout() {
        let mut c = Configurator::new(&DeviceMap::default(), SDO_TIMEOUT, BOOT_TIMEOUT);
        let mut out = vec![];
        c.start(0, &mut out);
        assert_eq!(c.on_message(1, &boot_up(0x10), &mut out), Ok(None));
        assert_eq!(c.on_message(1, &boot_up(0x12), &mut out), Ok(None));
        assert_eq!(c.next_deadline_ns(), Some(BOOT_TIMEOUT));
        assert_eq!(c.poll(BOOT_TIMEOUT - 1, &mut out), Ok(()));
        let line = c.poll(BOOT_TIMEOUT, &mut out).unwrap_err().to_string();
        assert!(
            line.starts_with("node 0x11 (the encoder of joint 1) sent no boot-up within 1000 ms"),
            "{line}"
        );
    }

    #[test]
    fn a_silent_device_times_out_its_sdo_transfer() {
        let mut c = Configurator::new(&DeviceMap::default(), SDO_TIMEOUT, BOOT_TIMEOUT);
        let mut out = vec![];
        c.start(0, &mut out);
        for n in [0x10, 0x11, 0x12] {
            c.on_message(0, &boot_up(n), &mut out).unwrap();
        }
        out.clear();
        c.configure(10, &mut out);
        let err = c.poll(10 + SDO_TIMEOUT, &mut out).unwrap_err();
        assert!(matches!(
            err,
            ConfigureError::Sdo(SdoError::AbortedByClient { index: 0x1000, code, .. }) if code == AbortCode::TIMEOUT
        ));
    }
}
