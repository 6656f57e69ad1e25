//! A CANopen device, sans-IO: its object dictionary behind an SDO server, its NMT slave with
//! heartbeat producer and consumers, its PDOs (mapped by 0x1600/0x1A00, sent on SYNC, applied
//! on reception) and its EMCY. Frames and node time in; frames and [`DeviceEvent`]s out. What
//! the device's objects mean (outputs, sensors) is its owner's business.

use crate::frame::{cob, CanopenMessage, NmtState, NodeId};
use crate::nmt::{ConsumerTimeout, HeartbeatConsumer, NmtSlave, Reset, SlaveState, Transition};
use crate::objects;
use crate::od::ObjectDictionary;
use crate::sdo::AbortCode;
use crate::server::{SdoServer, SdoTarget};
use protocol::CanFrame;

/// COB-ID bit 31: the PDO does not exist (is not valid).
pub const PDO_NOT_VALID: u32 = 0x8000_0000;
/// A PDO carries at most 8 bytes.
const PDO_MAX_BITS: u32 = 64;

/// Something the device's owner acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceEvent {
    /// An NMT command addressed to this device (its state may be unchanged).
    Nmt(Transition),
    /// RPDO `number` (1..=4) was received in operational and its mapped objects written.
    RpdoApplied { number: u8 },
    /// A watched heartbeat producer fell silent.
    ConsumerTimeout(ConsumerTimeout),
    /// An SDO client wrote `index:sub`.
    Written { index: u16, sub: u8 },
}

#[derive(Debug, Clone)]
pub struct Device {
    od: ObjectDictionary,
    nmt: NmtSlave,
    sdo: SdoServer,
    consumers: Vec<HeartbeatConsumer>,
    /// SYNCs since each TPDO last went out, for transmission types 2..=240.
    tpdo_syncs: [u8; 4],
}

/// The entries of a PDO mapping object: (index, sub, bits) of each mapped object.
fn mapping(od: &ObjectDictionary, map_index: u16) -> Vec<(u16, u8, u32)> {
    let count = od.number(map_index, 0).unwrap_or(0);
    (1..=count)
        .filter_map(|i| od.number(map_index, i as u8))
        .map(|e| {
            let e = e as u32;
            ((e >> 16) as u16, (e >> 8) as u8, e & 0xFF)
        })
        .collect()
}

/// Whether a mapping entry names a mappable object of exactly its length.
fn check_mapping_entry(od: &ObjectDictionary, entry: u32) -> Result<u32, AbortCode> {
    let (index, sub, bits) = ((entry >> 16) as u16, (entry >> 8) as u8, entry & 0xFF);
    let e = od.entry(index, sub).map_err(|_| AbortCode::NOT_MAPPABLE)?;
    let size = e.data_type.size().ok_or(AbortCode::NOT_MAPPABLE)?;
    if !e.pdo_mappable || bits as usize != 8 * size {
        return Err(AbortCode::NOT_MAPPABLE);
    }
    Ok(bits)
}

fn is_mapping(index: u16) -> bool {
    (0x1600..=0x17FF).contains(&index) || (0x1A00..=0x1BFF).contains(&index)
}

fn is_communication(index: u16) -> bool {
    (0x1400..=0x15FF).contains(&index) || (0x1800..=0x19FF).contains(&index)
}

fn cob_valid(cob_id: i64) -> bool {
    (cob_id as u32) & PDO_NOT_VALID == 0
}

/// The object dictionary as an SDO client may change it, with the PDO rules of CiA 301.
struct Target<'a> {
    od: &'a mut ObjectDictionary,
    state: SlaveState,
    written: Option<(u16, u8)>,
}

impl Target<'_> {
    /// The rules beyond access, length and limits.
    fn check_rules(&self, index: u16, sub: u8, bytes: &[u8]) -> Result<(), AbortCode> {
        let value = || {
            self.od
                .entry(index, sub)
                .ok()
                .and_then(|e| e.data_type.number(bytes))
        };
        if is_mapping(index) {
            // A mapping changes only in pre-operational, with its PDO not valid and (for an
            // entry) its count at 0.
            if self.state == SlaveState::Operational {
                return Err(AbortCode::DEVICE_STATE);
            }
            let cob_id = self.od.number(index - 0x200, 1).unwrap_or(0);
            if cob_valid(cob_id) {
                return Err(AbortCode::DEVICE_STATE);
            }
            let value = value().unwrap_or(0);
            if sub == 0 {
                let mut bits = 0;
                for i in 1..=value {
                    let entry = self.od.number(index, i as u8).unwrap_or(0) as u32;
                    bits += check_mapping_entry(self.od, entry)?;
                }
                if bits > PDO_MAX_BITS {
                    return Err(AbortCode::PDO_TOO_LONG);
                }
            } else {
                if self.od.number(index, 0) != Some(0) {
                    return Err(AbortCode::DEVICE_STATE);
                }
                if value != 0 {
                    check_mapping_entry(self.od, value as u32)?;
                }
            }
        } else if is_communication(index) && sub == 1 {
            // A valid PDO's COB-ID changes only through invalid.
            let current = self.od.number(index, 1).unwrap_or(0);
            let new = value().unwrap_or(0);
            if cob_valid(current) && cob_valid(new) && (current ^ new) & 0x1FFF_FFFF != 0 {
                return Err(AbortCode::VALUE_RANGE);
            }
        }
        Ok(())
    }
}

impl SdoTarget for Target<'_> {
    fn upload(&self, index: u16, sub: u8) -> Result<Vec<u8>, AbortCode> {
        self.od.read(index, sub).map(<[u8]>::to_vec)
    }

    fn may_download(&self, index: u16, sub: u8) -> Result<(), AbortCode> {
        self.od.check_writable(index, sub).map(|_| ())
    }

    fn download(&mut self, index: u16, sub: u8, bytes: &[u8]) -> Result<(), AbortCode> {
        self.od.check_write(index, sub, bytes)?;
        self.check_rules(index, sub, bytes)?;
        self.od.write(index, sub, bytes)?;
        self.written = Some((index, sub));
        Ok(())
    }

    fn size_of(&self, index: u16, sub: u8) -> Option<usize> {
        self.od.entry(index, sub).ok()?.data_type.size()
    }
}

impl Device {
    /// A device at power-on (initialising) with `od`: [`Self::boot`] ends that.
    pub fn new(node: NodeId, od: ObjectDictionary) -> Self {
        let mut d = Self {
            od,
            nmt: NmtSlave::new(node),
            sdo: SdoServer::new(),
            consumers: vec![],
            tpdo_syncs: [0; 4],
        };
        d.reload_consumers();
        d
    }

    pub fn node(&self) -> NodeId {
        self.nmt.node()
    }

    pub fn od(&self) -> &ObjectDictionary {
        &self.od
    }

    /// The device's own access to its objects (sampled inputs).
    pub fn od_mut(&mut self) -> &mut ObjectDictionary {
        &mut self.od
    }

    pub fn state(&self) -> SlaveState {
        self.nmt.state()
    }

    fn producer_ms(&self) -> u16 {
        self.od
            .number(objects::PRODUCER_HEARTBEAT_TIME, 0)
            .unwrap_or(0) as u16
    }

    fn reload_consumers(&mut self) {
        let index = objects::CONSUMER_HEARTBEAT_TIME;
        let count = self.od.number(index, 0).unwrap_or(0);
        self.consumers = (1..=count)
            .filter_map(|i| self.od.number(index, i as u8))
            .map(|e| HeartbeatConsumer::from_entry(e as u32))
            .collect();
    }

    /// End initialisation: pre-operational; the boot-up message goes out.
    pub fn boot(&mut self, now_ns: u64, out: &mut Vec<CanFrame>) {
        let producer = self.producer_ms();
        out.push(self.nmt.boot(now_ns, producer));
    }

    /// One received frame at node time `now_ns`.
    pub fn on_frame(
        &mut self,
        frame: &CanFrame,
        now_ns: u64,
        out: &mut Vec<CanFrame>,
        events: &mut Vec<DeviceEvent>,
    ) {
        if let Some(number) = self.rpdo_of(frame.id()) {
            if self.state() == SlaveState::Operational && self.apply_rpdo(number, frame.data()) {
                events.push(DeviceEvent::RpdoApplied { number });
            }
            return;
        }
        let Ok(message) = CanopenMessage::decode(frame) else {
            return;
        };
        match message {
            CanopenMessage::Nmt { command, node } if node.is_none_or(|n| n == self.node()) => {
                let t = self.nmt.on_command(command);
                if let Some(reset) = t.reset {
                    let range = match reset {
                        Reset::Communication => 0x1000..=0x1FFF,
                        Reset::Node => 0x0000..=0xFFFF,
                    };
                    self.od.restore_defaults(range);
                    self.sdo.reset();
                    self.tpdo_syncs = [0; 4];
                    self.reload_consumers();
                    self.boot(now_ns, out);
                }
                // Every command, a repeated one too: a master's second start may mean
                // something to the owner (outputs enabled again after a fault).
                events.push(DeviceEvent::Nmt(Transition {
                    to: self.state(),
                    ..t
                }));
            }
            CanopenMessage::SdoRequest { node, data } if node == self.node() => {
                if self.state() == SlaveState::Stopped {
                    return;
                }
                let mut target = Target {
                    od: &mut self.od,
                    state: self.nmt.state(),
                    written: None,
                };
                let response = self.sdo.on_request(&data, &mut target);
                let written = target.written;
                if let Some(data) = response {
                    out.push(
                        CanopenMessage::SdoResponse {
                            node: self.node(),
                            data,
                        }
                        .encode(),
                    );
                }
                if let Some((index, sub)) = written {
                    match index {
                        objects::PRODUCER_HEARTBEAT_TIME => {
                            let ms = self.producer_ms();
                            self.nmt.set_producer_time(now_ns, ms);
                        }
                        objects::CONSUMER_HEARTBEAT_TIME => self.reload_consumers(),
                        _ => {}
                    }
                    events.push(DeviceEvent::Written { index, sub });
                }
            }
            CanopenMessage::Heartbeat { node, .. } => {
                for c in &mut self.consumers {
                    c.on_heartbeat(node, now_ns);
                }
            }
            _ => {}
        }
    }

    /// Time has reached `now_ns`: heartbeats due, consumer timeouts.
    pub fn on_time(&mut self, now_ns: u64, out: &mut Vec<CanFrame>, events: &mut Vec<DeviceEvent>) {
        let producer = self.producer_ms();
        out.extend(self.nmt.heartbeat_due(now_ns, producer));
        for c in &mut self.consumers {
            if let Some(t) = c.poll(now_ns) {
                events.push(DeviceEvent::ConsumerTimeout(t));
            }
        }
    }

    /// The next node time at which [`Self::on_time`] has work.
    pub fn next_due_ns(&self) -> Option<u64> {
        let consumers = self
            .consumers
            .iter()
            .filter_map(HeartbeatConsumer::deadline_ns);
        // A consumer reports strictly after its deadline.
        let consumers = consumers.map(|d| d + 1);
        self.nmt
            .next_heartbeat_ns()
            .into_iter()
            .chain(consumers)
            .min()
    }

    /// The heartbeat of the present state, now (outside the producer's schedule).
    pub fn heartbeat(&self) -> Option<CanFrame> {
        (self.producer_ms() != 0).then(|| self.nmt.heartbeat())
    }

    /// The device's own state change (its error behaviour).
    pub fn enter(&mut self, state: SlaveState) -> Transition {
        self.nmt.enter(state)
    }

    /// The synchronous TPDOs due at this SYNC (only when operational), their mapped objects as
    /// they are now.
    pub fn on_sync(&mut self, out: &mut Vec<CanFrame>) {
        if self.state() != SlaveState::Operational {
            return;
        }
        for n in 0..4u16 {
            let comm = objects::TPDO_COMMUNICATION + n;
            let Some(cob_id) = self.od.number(comm, 1) else {
                continue;
            };
            let kind = self.od.number(comm, 2).unwrap_or(0xFF) as u8;
            if !cob_valid(cob_id) || kind > 240 {
                continue;
            }
            // Type 0 (acyclic synchronous) is sent every SYNC here, as type 1.
            let every = kind.max(1);
            let syncs = &mut self.tpdo_syncs[usize::from(n)];
            *syncs += 1;
            if *syncs < every {
                continue;
            }
            *syncs = 0;
            let mut data = Vec::with_capacity(8);
            for (index, sub, bits) in mapping(&self.od, objects::TPDO_MAPPING + n) {
                let value = self.od.read(index, sub).unwrap_or(&[]);
                data.extend_from_slice(&value[..(bits as usize / 8).min(value.len())]);
            }
            let id = (cob_id as u32 & 0x7FF) as u16;
            out.push(CanFrame::new(id, &data).expect("a mapping fits 8 bytes"));
        }
    }

    /// The RPDO (1..=4) received on COB-ID `id`, if one is valid there.
    fn rpdo_of(&self, id: u16) -> Option<u8> {
        (0..4u16).find_map(|n| {
            let cob_id = self.od.number(objects::RPDO_COMMUNICATION + n, 1)?;
            (cob_valid(cob_id) && (cob_id as u32 & 0x7FF) as u16 == id).then_some(n as u8 + 1)
        })
    }

    /// Write an RPDO's data to its mapped objects; false (nothing written) when the frame is
    /// shorter than the mapping.
    fn apply_rpdo(&mut self, number: u8, data: &[u8]) -> bool {
        let map = mapping(&self.od, objects::RPDO_MAPPING + u16::from(number) - 1);
        let needed: usize = map.iter().map(|(_, _, bits)| *bits as usize / 8).sum();
        if map.is_empty() || data.len() < needed {
            return false;
        }
        let mut at = 0;
        for (index, sub, bits) in map {
            let n = bits as usize / 8;
            // Checked when mapped: the object exists with this length.
            let _ = self.od.set(index, sub, &data[at..at + n]);
            at += n;
        }
        true
    }

    /// An EMCY of `error_code`, with `error_register` (0x1001) set; none in stopped, where
    /// CiA 301 allows no EMCY.
    pub fn emcy(&mut self, error_code: u16, error_register: u8) -> Option<CanFrame> {
        let _ = self.od.set(objects::ERROR_REGISTER, 0, &[error_register]);
        if matches!(self.state(), SlaveState::Stopped | SlaveState::Initialising) {
            return None;
        }
        Some(
            CanopenMessage::Emcy {
                node: self.node(),
                error_code,
                error_register,
                vendor: [0; 5],
            }
            .encode(),
        )
    }

    /// What this device's heartbeat says now.
    pub fn nmt_state(&self) -> NmtState {
        self.state().heartbeat()
    }
}

/// The COB-ID of TPDO `n` (1..=4) of `node` in the predefined connection set.
pub fn default_tpdo_cob_id(n: u8, node: NodeId) -> u32 {
    u32::from(cob::TPDO[usize::from(n - 1)] + u16::from(node.get()))
}

/// The COB-ID of RPDO `n` (1..=4) of `node` in the predefined connection set.
pub fn default_rpdo_cob_id(n: u8, node: NodeId) -> u32 {
    u32::from(cob::RPDO[usize::from(n - 1)] + u16::from(node.get()))
}
