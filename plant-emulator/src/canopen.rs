//! The emulator as a CANopen plant: a CiA 401 I/O module whose analogue outputs drive the
//! amplifiers and one CiA 406 encoder per servo, as a [`WireProfile`] of the DAQ state machine,
//! which keeps the physics, the faults, the watchdog and the truth log.
//!
//! How CANopen maps onto the DAQ's lifecycle:
//! - NMT start of the I/O module enables the outputs (the command watchdog then runs as in the
//!   native protocol; a start clears a watchdog trip as an enable does); a reset disables them;
//! - RPDO1 of the I/O module writes 0x6411 and is the command: the amplifiers see the output
//!   counts as volts ([`DeviceMap::counts_to_volts`], the outputs' quantisation);
//! - NMT stop, leaving operational, or the heartbeat consumer's (0x1016) timeout put the
//!   outputs to their error values (0x6443 mode 1: 0x6444, else the present value); the
//!   timeout also sends EMCY 0x8130 and takes the module to pre-operational (the default
//!   communication error behaviour of CiA 301);
//! - each SYNC samples the encoders into 0x6004 (i32 counts as UNSIGNED32, two's complement)
//!   and the encoders send their synchronous TPDOs; an injected encoder fault sends EMCY 0x7300
//!   once.
//!
//! Node time is the DAQ's: in lock-step it moves with SYNC, so before the first SYNC the
//! heartbeats go on the I/O loop's wall-clock keep-alive instead of their producer times.

use crate::config::{EmulatorConfig, EmulatorConfigError};
use crate::daq::DaqNode;
use crate::plant::ServoPlant;
use crate::profile::{DaqInput, Drive, FeedbackReport, StatusReport, WireProfile};
use canopen::device::{default_rpdo_cob_id, default_tpdo_cob_id, Device, DeviceEvent};
use canopen::eds::{write_eds, DeviceInfo};
use canopen::frame::cob;
use canopen::nmt::SlaveState;
use canopen::objects as obj;
use canopen::od::{Access, DataType, Entry, ObjectDictionary, ObjectKind};
use canopen::{DeviceMap, NodeId};
use protocol::messages::ControlRequest;
use protocol::CanFrame;
use std::collections::BTreeMap;

/// EMCY error code of a heartbeat consumer's timeout (CiA 301: life guard / heartbeat error).
pub const EMCY_HEARTBEAT: u16 = 0x8130;
/// EMCY error code of an encoder fault (CiA 301: sensor).
pub const EMCY_SENSOR: u16 = 0x7300;
/// Error register bits (0x1001): generic error, and communication error.
const ERROR_GENERIC: u8 = 0x01;
const ERROR_COMMUNICATION: u8 = 0x10;

/// CiA 406 device type: profile 0x0196, encoder type 4 (incremental rotary encoder) in the
/// high word, as the SRV02's quadrature encoder is.
pub const DEVICE_TYPE_ENCODER: u32 = 0x0004_0196;
/// Identity (0x1018) product codes of the emulated modules; vendor 0 (none registered).
pub const PRODUCT_IO_MODULE: u32 = 0x0401_0001;
pub const PRODUCT_ENCODER: u32 = 0x0406_0001;
pub const REVISION: u32 = 0x0001_0000;
const VENDOR_NAME: &str = "pantograph HIL harness";

pub const IO_MODULE_NAME: &str = "pantograph CiA 401 analogue output module (emulated)";
pub const ENCODER_NAME: &str = "pantograph CiA 406 rotary encoder (emulated)";

pub(crate) fn u8_entry(name: &str, access: Access, value: i64) -> Entry {
    Entry::number(name, DataType::Unsigned8, access, value)
}

pub(crate) fn u32_entry(name: &str, access: Access, value: i64) -> Entry {
    Entry::number(name, DataType::Unsigned32, access, value)
}

/// The communication objects every node has: 0x1000, 0x1001, 0x1008, 0x1017, 0x1018.
pub(crate) fn communication(
    od: &mut ObjectDictionary,
    node: u8,
    device_type: u32,
    name: &str,
    product: u32,
) {
    od.var(
        obj::DEVICE_TYPE,
        u32_entry("Device type", Access::Const, i64::from(device_type)),
    )
    .var(
        obj::ERROR_REGISTER,
        u8_entry("Error register", Access::ReadOnly, 0),
    )
    .var(
        obj::DEVICE_NAME,
        Entry::string("Manufacturer device name", Access::Const, name),
    )
    .var(
        obj::PRODUCER_HEARTBEAT_TIME,
        Entry::number(
            "Producer heartbeat time",
            DataType::Unsigned16,
            Access::ReadWrite,
            0,
        ),
    )
    .compound(
        obj::IDENTITY,
        "Identity object",
        ObjectKind::Record,
        false,
        [
            u32_entry("Vendor-ID", Access::ReadOnly, 0),
            u32_entry("Product code", Access::ReadOnly, i64::from(product)),
            u32_entry("Revision number", Access::ReadOnly, i64::from(REVISION)),
            u32_entry("Serial number", Access::ReadOnly, 0).plus_node(0, node),
        ],
    );
}

/// A PDO's communication (sub 1 COB-ID, sub 2 transmission type) and mapping (8 entries,
/// `mapped` first) objects.
pub(crate) fn pdo(
    od: &mut ObjectDictionary,
    (comm, map): (u16, u16),
    what: &str,
    cob_id: (u32, u8),
    transmission: u8,
    mapped: &[u32],
) {
    let (offset, node) = cob_id;
    od.compound(
        comm,
        &format!("{what} communication parameter"),
        ObjectKind::Record,
        false,
        [
            u32_entry("COB-ID", Access::ReadWrite, 0).plus_node(offset, node),
            u8_entry(
                "Transmission type",
                Access::ReadWrite,
                i64::from(transmission),
            ),
        ],
    );
    let entries = (0..8).map(|i| {
        let value = mapped.get(i).copied().unwrap_or(0);
        u32_entry(
            &format!("Mapped object {}", i + 1),
            Access::ReadWrite,
            i64::from(value),
        )
    });
    od.compound(
        map,
        &format!("{what} mapping parameter"),
        ObjectKind::Record,
        true,
        entries,
    );
    // Sub-index 0 counts the mapped objects, not the sub-indices.
    let count = mapped.len() as i64;
    let e = u8_entry("Number of mapped objects", Access::ReadWrite, count).limits(0, 8);
    od.replace_entry(map, 0, e);
}

/// How many 0x6411 sub-indices the I/O module has: enough for the map's outputs, at least 2.
fn output_count(map: &DeviceMap) -> u8 {
    map.io_module.outputs.into_iter().max().unwrap_or(2).max(2)
}

/// The CiA 401 I/O module's object dictionary.
pub fn io_module_od(map: &DeviceMap) -> ObjectDictionary {
    let node = map.io_module.node;
    let mut od = ObjectDictionary::new();
    communication(
        &mut od,
        node,
        obj::DEVICE_TYPE_IO_ANALOGUE_OUT,
        IO_MODULE_NAME,
        PRODUCT_IO_MODULE,
    );
    od.compound(
        obj::CONSUMER_HEARTBEAT_TIME,
        "Consumer heartbeat time",
        ObjectKind::Array,
        false,
        [u32_entry("Consumer heartbeat time 1", Access::ReadWrite, 0)],
    );
    let outputs = map.io_module.outputs;
    let entry16 = |sub: u8| obj::mapping_entry(obj::ANALOGUE_OUTPUT_16, sub, 16);
    pdo(
        &mut od,
        (obj::RPDO_COMMUNICATION, obj::RPDO_MAPPING),
        "RPDO1",
        (u32::from(cob::RPDO[0]), node),
        obj::TRANSMISSION_EVENT,
        &[entry16(outputs[0]), entry16(outputs[1])],
    );
    let n = output_count(map);
    let per_output = |what: &'static str, t: DataType, value: i64, limits: Option<(i64, i64)>| {
        (1..=n).map(move |i| {
            let e = Entry::number(&format!("{what} {i}"), t, Access::ReadWrite, value);
            match limits {
                Some((lo, hi)) => e.limits(lo, hi),
                None => e,
            }
        })
    };
    od.compound(
        obj::ANALOGUE_OUTPUT_16,
        "Write analogue output 16-bit",
        ObjectKind::Array,
        false,
        per_output("Analogue output", DataType::Integer16, 0, None).map(Entry::mappable),
    )
    .compound(
        obj::ANALOGUE_OUTPUT_ERROR_MODE,
        "Analogue output error mode",
        ObjectKind::Array,
        false,
        // 1: the error value on an error (0: keep the present value).
        per_output("Error mode output", DataType::Unsigned8, 1, Some((0, 1))),
    )
    .compound(
        obj::ANALOGUE_OUTPUT_ERROR_VALUE,
        "Analogue output error value integer",
        ObjectKind::Array,
        false,
        per_output("Error value output", DataType::Integer32, 0, None),
    );
    od
}

/// The CiA 406 encoder's object dictionary, for encoder `i` of the map.
pub fn encoder_od(map: &DeviceMap, i: usize) -> ObjectDictionary {
    let e = &map.encoders[i];
    let mut od = ObjectDictionary::new();
    communication(
        &mut od,
        e.node,
        DEVICE_TYPE_ENCODER,
        ENCODER_NAME,
        PRODUCT_ENCODER,
    );
    pdo(
        &mut od,
        (obj::TPDO_COMMUNICATION, obj::TPDO_MAPPING),
        "TPDO1",
        (u32::from(cob::TPDO[0]), e.node),
        obj::TRANSMISSION_EVERY_SYNC,
        &[obj::mapping_entry(obj::POSITION_VALUE, 0, 32)],
    );
    od.var(
        obj::MEASURING_UNITS_PER_REVOLUTION,
        u32_entry(
            "Measuring units per revolution",
            Access::ReadOnly,
            i64::from(e.units_per_revolution),
        ),
    )
    .var(
        obj::POSITION_VALUE,
        u32_entry("Position value", Access::ReadOnly, 0).mappable(),
    );
    od
}

pub(crate) fn info(
    file_name: &str,
    description: &str,
    product_name: &str,
    product: u32,
) -> DeviceInfo {
    DeviceInfo {
        file_name: file_name.into(),
        description: description.into(),
        vendor_name: VENDOR_NAME.into(),
        vendor_number: 0,
        product_name: product_name.into(),
        product_number: product,
        revision_number: REVISION,
        rx_pdos: 0,
        tx_pdos: 0,
    }
}

/// The EDS of the I/O module of `map` (committed as `canopen/eds/io-module.eds` for the
/// default map).
pub fn io_module_eds(map: &DeviceMap) -> String {
    let mut i = info(
        "io-module.eds",
        "CiA 401 I/O module with two analogue outputs driving the servo amplifiers, as the plant emulator implements it",
        IO_MODULE_NAME,
        PRODUCT_IO_MODULE,
    );
    i.rx_pdos = 1;
    write_eds(&i, &io_module_od(map))
}

/// The EDS of the encoders of `map` (committed as `canopen/eds/encoder.eds`).
pub fn encoder_eds(map: &DeviceMap) -> String {
    let mut i = info(
        "encoder.eds",
        "CiA 406 rotary encoder on one servo, as the plant emulator implements it",
        ENCODER_NAME,
        PRODUCT_ENCODER,
    );
    i.tx_pdos = 1;
    write_eds(&i, &encoder_od(map, 0))
}

/// The three nodes on the wire.
#[derive(Debug)]
pub struct CanopenWire {
    map: DeviceMap,
    io: Device,
    encoders: [Device; 2],
    sync_cycle: u16,
    replies: Vec<CanFrame>,
    events: Vec<DeviceEvent>,
    encoder_fault_reported: [bool; 2],
    rejected: BTreeMap<String, u64>,
    lost_by_id: BTreeMap<u16, u64>,
}

impl CanopenWire {
    /// The nodes of `map` (validated) at power-up: booted, their boot-up messages queued.
    pub fn new(map: &DeviceMap) -> Self {
        let node = |n: u8| NodeId::new(n).expect("a validated map");
        let mut p = Self {
            io: Device::new(node(map.io_module.node), io_module_od(map)),
            encoders: [0, 1].map(|i| Device::new(node(map.encoders[i].node), encoder_od(map, i))),
            map: map.clone(),
            sync_cycle: 0,
            replies: vec![],
            events: vec![],
            encoder_fault_reported: [false; 2],
            rejected: BTreeMap::new(),
            lost_by_id: BTreeMap::new(),
        };
        let mut replies = vec![];
        for d in p.devices_mut() {
            d.boot(0, &mut replies);
        }
        p.replies = replies;
        p
    }

    pub fn io_module(&self) -> &Device {
        &self.io
    }

    pub fn encoders(&self) -> &[Device; 2] {
        &self.encoders
    }

    fn devices_mut(&mut self) -> [&mut Device; 3] {
        let [a, b] = &mut self.encoders;
        [&mut self.io, a, b]
    }

    fn output_counts(&self, sub: u8, index: u16) -> i16 {
        let n = self.io.od().number(index, sub).unwrap_or(0);
        n.clamp(i64::from(i16::MIN), i64::from(i16::MAX)) as i16
    }

    /// The volts the amplifiers see from 0x6411.
    fn output_volts(&self) -> [f64; 2] {
        self.map.io_module.outputs.map(|sub| {
            self.map
                .counts_to_volts(self.output_counts(sub, obj::ANALOGUE_OUTPUT_16))
        })
    }

    /// The outputs' error values (0x6443/0x6444); `None`: keep the present value.
    fn error_volts(&self) -> [Option<f64>; 2] {
        self.map.io_module.outputs.map(|sub| {
            let mode = self.io.od().number(obj::ANALOGUE_OUTPUT_ERROR_MODE, sub);
            (mode != Some(0)).then(|| {
                self.map
                    .counts_to_volts(self.output_counts(sub, obj::ANALOGUE_OUTPUT_ERROR_VALUE))
            })
        })
    }

    /// The DAQ input of one of the I/O module's events.
    fn io_input(&self, event: DeviceEvent) -> Option<DaqInput> {
        let error = |kind, detail: &str| DaqInput::ErrorOutputs {
            kind,
            detail: format!("{detail}: outputs to their error values"),
            volts: self.error_volts(),
        };
        match event {
            DeviceEvent::RpdoApplied { .. } => Some(DaqInput::Command(Drive {
                enable: true,
                volts: self.output_volts(),
            })),
            DeviceEvent::Nmt(t) if t.reset.is_some() => Some(DaqInput::Control {
                request: ControlRequest::Disable,
                watchdog_ms: None,
            }),
            DeviceEvent::Nmt(t) => match (t.from, t.to) {
                (_, SlaveState::Operational) => Some(DaqInput::Control {
                    request: ControlRequest::Enable,
                    watchdog_ms: None,
                }),
                (_, SlaveState::Stopped) => Some(error("nmt_stopped", "NMT stop")),
                (SlaveState::Operational, _) => {
                    Some(error("nmt_pre_operational", "NMT enter pre-operational"))
                }
                _ => None,
            },
            DeviceEvent::ConsumerTimeout(_) | DeviceEvent::Written { .. } => None,
        }
    }
}

impl WireProfile for CanopenWire {
    fn receive(&mut self, frame: &CanFrame, now_ns: u64) -> Option<DaqInput> {
        if frame.id() == cob::SYNC && frame.len() <= 1 {
            self.sync_cycle = self.sync_cycle.wrapping_add(1);
            return Some(DaqInput::Sync {
                cycle: self.sync_cycle,
            });
        }
        let mut events = std::mem::take(&mut self.events);
        let mut input = None;
        self.io
            .on_frame(frame, now_ns, &mut self.replies, &mut events);
        for e in events.drain(..) {
            input = self.io_input(e).or(input);
        }
        for d in &mut self.encoders {
            d.on_frame(frame, now_ns, &mut self.replies, &mut events);
        }
        events.clear();
        self.events = events;
        input
    }

    fn heartbeat(&mut self, _status: &StatusReport) -> Option<CanFrame> {
        // Each node's heartbeat follows its own producer time (0x1017), in `on_time`.
        None
    }

    fn heartbeats_now(&mut self, _status: &StatusReport, out: &mut Vec<CanFrame>) {
        out.extend(self.io.heartbeat());
        out.extend(self.encoders.iter().filter_map(Device::heartbeat));
    }

    fn feedback(&mut self, report: &FeedbackReport, out: &mut Vec<CanFrame>) -> Option<DaqInput> {
        for (i, d) in self.encoders.iter_mut().enumerate() {
            let position = report.positions[i] as u32;
            let _ = d
                .od_mut()
                .set(obj::POSITION_VALUE, 0, &position.to_le_bytes());
            if report.encoder_fault[i] && !self.encoder_fault_reported[i] {
                self.encoder_fault_reported[i] = true;
                self.replies.extend(d.emcy(EMCY_SENSOR, ERROR_GENERIC));
            }
            d.on_sync(out);
        }
        self.io.on_sync(out);
        None
    }

    fn take_replies(&mut self, out: &mut Vec<CanFrame>) {
        out.append(&mut self.replies);
    }

    fn on_time(&mut self, now_ns: u64) -> Option<DaqInput> {
        let mut events = std::mem::take(&mut self.events);
        for d in &mut self.encoders {
            d.on_time(now_ns, &mut self.replies, &mut events);
        }
        events.clear();
        self.io.on_time(now_ns, &mut self.replies, &mut events);
        let mut input = None;
        for e in events.drain(..) {
            if let DeviceEvent::ConsumerTimeout(t) = e {
                let register = ERROR_GENERIC | ERROR_COMMUNICATION;
                self.replies.extend(self.io.emcy(EMCY_HEARTBEAT, register));
                if self.io.state() == SlaveState::Operational {
                    self.io.enter(SlaveState::PreOperational);
                }
                input = Some(DaqInput::ErrorOutputs {
                    kind: "heartbeat_consumer_timeout",
                    detail: format!(
                        "no heartbeat from node {} for {:.1} ms (consumer time {} ms): \
                         outputs to their error values",
                        t.node,
                        t.silent_ns as f64 / 1e6,
                        t.time_ms
                    ),
                    volts: self.error_volts(),
                });
            }
        }
        self.events = events;
        input
    }

    fn next_due_ns(&self) -> Option<u64> {
        let encoders = self.encoders.iter().filter_map(Device::next_due_ns);
        self.io.next_due_ns().into_iter().chain(encoders).min()
    }

    fn is_from_controller(&self, id: u16) -> bool {
        let nodes = [
            self.io.node(),
            self.encoders[0].node(),
            self.encoders[1].node(),
        ];
        from_master(id, self.map.master_node, &nodes, &[self.io.node()])
    }

    fn rejected(&self) -> &BTreeMap<String, u64> {
        &self.rejected
    }

    fn lost_by_id(&self) -> &BTreeMap<u16, u64> {
        &self.lost_by_id
    }
}

/// Whether a frame of `id` is one a CANopen master (node `master`) sends to the plant's
/// `nodes`: NMT, SYNC, its heartbeat, an SDO request to one of them, RPDO1 of a node in
/// `rpdo_nodes`. Its silence is what the emulator watches.
pub(crate) fn from_master(id: u16, master: u8, nodes: &[NodeId], rpdo_nodes: &[NodeId]) -> bool {
    let ours = |n: u16| nodes.iter().any(|d| u16::from(d.get()) == n);
    id == cob::NMT
        || id == cob::SYNC
        || id == cob::HEARTBEAT + u16::from(master)
        || (id & !0x7F == cob::SDO_RX && ours(id & 0x7F))
        || rpdo_nodes
            .iter()
            .any(|&n| u32::from(id) == default_rpdo_cob_id(1, n))
}

/// The emulator as the CANopen plant.
pub type CanopenNode = DaqNode<ServoPlant, CanopenWire>;

/// The emulator of `cfg` as the nodes of `map` (validated).
pub fn canopen_node(
    cfg: &EmulatorConfig,
    map: &DeviceMap,
) -> Result<CanopenNode, EmulatorConfigError> {
    cfg.validate()?;
    canopen_node_with(cfg, map, ServoPlant::new(cfg)?)
}

/// The emulator of `cfg` (validated) over `plant`, as the CANopen plant of `map`.
pub fn canopen_node_with<P: crate::plant::Plant>(
    cfg: &EmulatorConfig,
    map: &DeviceMap,
    plant: P,
) -> Result<DaqNode<P, CanopenWire>, EmulatorConfigError> {
    cfg.validate()?;
    Ok(DaqNode::of_config(cfg, plant, CanopenWire::new(map)))
}

/// The COB-ID TPDO1 of encoder `i` goes out on by default.
pub fn encoder_tpdo1(map: &DeviceMap, i: usize) -> u16 {
    let node = NodeId::new(map.encoders[i].node).expect("a validated map");
    default_tpdo_cob_id(1, node) as u16
}
