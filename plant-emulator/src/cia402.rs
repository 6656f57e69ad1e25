//! The emulator as two CiA 402 servo drives in cyclic synchronous torque mode, as a
//! [`WireProfile`] of the DAQ state machine, which keeps the physics, the faults, the watchdog
//! and the truth log.
//!
//! How CiA 402 maps onto the DAQ's lifecycle:
//! - each drive walks the power state machine of [`canopen::cia402::Drive`] from its
//!   controlword (0x6040, by RPDO1 or SDO); the statusword (0x6041) follows at once;
//! - the outputs are enabled while both drives are in operation enabled with cyclic
//!   synchronous torque (0x6061 = 10) displayed, and disabled when either leaves it on command
//!   (shutdown, disable operation, disable voltage);
//! - the target torque (0x6071, per mille of rated torque, limited by 0x6072) is the command:
//!   the servo model sees it as volts through [`canopen::drives::ServoDrive::volts_of`]. A
//!   received RPDO applies at once (transmission type 0xFF); the one that completes the
//!   enabling starts the outputs at 0 V, as an enable does, and the next one drives them;
//! - a quick stop is 0 torque at once (no ramp: the servo coasts against its friction), then,
//!   with quick stop options 1 to 4, switch on disabled;
//! - the master's heartbeat lost (0x1016) acts per 0x6007: 1 fault (EMCY 0x8130, the fault
//!   bit until a fault reset), 2 disable voltage, 3 quick stop; NMT stop or leaving
//!   operational while enabled does the same. Each puts the outputs to 0 V and the DAQ in
//!   `Fault` until the next enable;
//! - each SYNC samples the encoders into 0x6064 (increments, 0x608F) and the velocity actual
//!   value 0x606C (increments per second, from the last two samples), and the drives send
//!   TPDO1: statusword and position actual value; TPDO2 (velocity and torque actual value)
//!   where the master enables it;
//! - a position actual value outside the software position limit (0x607D) while enabled
//!   faults the drive (EMCY 0x8612, reference limit), as does torque beyond rated held longer
//!   than the map's `overload_ms` (EMCY 0x8311, excess torque): outputs to 0 V at once.
//!
//! - the drive's current loop is a first-order lag between the torque command and the servo
//!   ([`CurrentLoop`], `current_loop_hz` in the map), and its max torque, not the ±10 V
//!   amplifier, is the servo's saturation.

use crate::canopen::{communication, from_master, info, pdo, u32_entry, EMCY_HEARTBEAT};
use crate::config::{EmulatorConfig, EmulatorConfigError};
use crate::current_loop::CurrentLoop;
use crate::daq::DaqNode;
use crate::plant::ServoPlant;
use crate::profile::{DaqInput, Drive as Outputs, FeedbackReport, StatusReport, WireProfile};
use canopen::cia402::{controlword, Drive, PowerState};
use canopen::device::{Device, DeviceEvent};
use canopen::drives::{DriveMap, ServoDrive};
use canopen::eds::write_eds;
use canopen::frame::cob;
use canopen::nmt::SlaveState;
use canopen::objects as obj;
use canopen::od::{Access, DataType, Entry, ObjectDictionary, ObjectKind};
use canopen::NodeId;
use protocol::messages::ControlRequest;
use protocol::CanFrame;
use std::collections::BTreeMap;

/// CiA 402 device type: profile 0x0192, servo drive (type 2) in the high word.
pub const DEVICE_TYPE_SERVO_DRIVE: u32 = 0x0002_0192;
pub const PRODUCT_DRIVE: u32 = 0x0402_0001;
pub const DRIVE_NAME: &str = "pantograph CiA 402 servo drive (emulated)";
/// Error code (0x603F) and EMCY of a lost master heartbeat.
const ERROR_HEARTBEAT: u16 = EMCY_HEARTBEAT;
/// Error register bits (0x1001): generic, communication.
const ERROR_GENERIC: u8 = 0x01;
const ERROR_COMMUNICATION: u8 = 0x10;
/// Error code and EMCY of a cyclic command that did not come (CiA 301: RPDO timeout).
const ERROR_RPDO_TIMEOUT: u16 = 0x8250;
/// Error code and EMCY of a position beyond the software position limit (CiA 402: reference
/// limit).
const ERROR_POSITION_LIMIT: u16 = 0x8612;
/// Error code and EMCY of torque beyond rated for too long (CiA 402: excess torque).
const ERROR_EXCESS_TORQUE: u16 = 0x8311;
/// Rated torque, per mille of itself.
const RATED_PER_MILLE: i64 = 1000;
/// Abort connection option codes (0x6007).
const ABORT_FAULT: i16 = 1;
const ABORT_DISABLE_VOLTAGE: i16 = 2;

fn number(name: &str, t: DataType, access: Access, value: i64) -> Entry {
    Entry::number(name, t, access, value)
}

/// Drive `i`'s object dictionary.
pub fn drive_od(map: &DriveMap, i: usize) -> ObjectDictionary {
    let d = &map.drives[i];
    let node = d.node;
    let mut od = ObjectDictionary::new();
    communication(
        &mut od,
        node,
        DEVICE_TYPE_SERVO_DRIVE,
        DRIVE_NAME,
        PRODUCT_DRIVE,
    );
    od.compound(
        obj::CONSUMER_HEARTBEAT_TIME,
        "Consumer heartbeat time",
        ObjectKind::Array,
        false,
        [u32_entry("Consumer heartbeat time 1", Access::ReadWrite, 0)],
    );
    let entry = |index, bits| obj::mapping_entry(index, 0, bits);
    pdo(
        &mut od,
        (obj::RPDO_COMMUNICATION, obj::RPDO_MAPPING),
        "RPDO1",
        (u32::from(cob::RPDO[0]), node),
        obj::TRANSMISSION_EVENT,
        &[entry(obj::CONTROLWORD, 16), entry(obj::TARGET_TORQUE, 16)],
    );
    pdo(
        &mut od,
        (obj::TPDO_COMMUNICATION, obj::TPDO_MAPPING),
        "TPDO1",
        (u32::from(cob::TPDO[0]), node),
        obj::TRANSMISSION_EVERY_SYNC,
        &[
            entry(obj::STATUSWORD, 16),
            entry(obj::POSITION_ACTUAL_VALUE, 32),
        ],
    );
    // Not valid (bit 31) until a master enables it: without it, the bus carries what it did.
    pdo(
        &mut od,
        (obj::TPDO_COMMUNICATION + 1, obj::TPDO_MAPPING + 1),
        "TPDO2",
        (
            canopen::device::PDO_NOT_VALID | u32::from(cob::TPDO[1]),
            node,
        ),
        obj::TRANSMISSION_EVERY_SYNC,
        &[
            entry(obj::VELOCITY_ACTUAL_VALUE, 32),
            entry(obj::TORQUE_ACTUAL_VALUE, 16),
        ],
    );
    use Access::{ReadOnly, ReadWrite};
    use DataType::*;
    od.var(
        obj::ABORT_CONNECTION_OPTION,
        number(
            "Abort connection option code",
            Integer16,
            ReadWrite,
            i64::from(d.abort_connection_option),
        )
        .limits(1, 3),
    )
    .var(
        obj::ERROR_CODE,
        number("Error code", Unsigned16, ReadOnly, 0),
    )
    .var(
        obj::CONTROLWORD,
        number("Controlword", Unsigned16, ReadWrite, 0).mappable(),
    )
    .var(
        obj::STATUSWORD,
        number("Statusword", Unsigned16, ReadOnly, 0).mappable(),
    )
    .var(
        obj::QUICK_STOP_OPTION,
        number(
            "Quick stop option code",
            Integer16,
            ReadWrite,
            i64::from(d.quick_stop_option),
        )
        .limits(0, 8),
    )
    // The one mode this drive has, or none.
    .var(
        obj::MODES_OF_OPERATION,
        number("Modes of operation", Integer8, ReadWrite, 0)
            .limits(0, i64::from(obj::MODE_CYCLIC_SYNCHRONOUS_TORQUE))
            .mappable(),
    )
    .var(
        obj::MODES_OF_OPERATION_DISPLAY,
        number("Modes of operation display", Integer8, ReadOnly, 0).mappable(),
    )
    .var(
        obj::POSITION_ACTUAL_VALUE,
        number("Position actual value", Integer32, ReadOnly, 0).mappable(),
    )
    .var(
        obj::VELOCITY_ACTUAL_VALUE,
        number("Velocity actual value", Integer32, ReadOnly, 0).mappable(),
    )
    .compound(
        obj::SOFTWARE_POSITION_LIMIT,
        "Software position limit",
        ObjectKind::Array,
        false,
        [
            number(
                "Min position limit",
                Integer32,
                ReadWrite,
                i64::from(d.position_limit_increments[0]),
            ),
            number(
                "Max position limit",
                Integer32,
                ReadWrite,
                i64::from(d.position_limit_increments[1]),
            ),
        ],
    )
    .var(
        obj::TARGET_TORQUE,
        number("Target torque", Integer16, ReadWrite, 0).mappable(),
    )
    .var(
        obj::MAX_TORQUE,
        number(
            "Max torque",
            Unsigned16,
            ReadWrite,
            i64::from(d.max_torque_per_mille),
        ),
    )
    .var(
        obj::MOTOR_RATED_TORQUE,
        number(
            "Motor rated torque",
            Unsigned32,
            ReadOnly,
            i64::from(d.rated_torque_mnm),
        ),
    )
    .var(
        obj::TORQUE_ACTUAL_VALUE,
        number("Torque actual value", Integer16, ReadOnly, 0).mappable(),
    )
    .compound(
        obj::POSITION_ENCODER_RESOLUTION,
        "Position encoder resolution",
        ObjectKind::Array,
        false,
        [
            u32_entry(
                "Encoder increments",
                ReadOnly,
                i64::from(d.increments_per_revolution),
            ),
            u32_entry("Motor revolutions", ReadOnly, 1),
        ],
    )
    .var(
        obj::SUPPORTED_DRIVE_MODES,
        u32_entry(
            "Supported drive modes",
            Access::Const,
            i64::from(obj::SUPPORTS_CYCLIC_SYNCHRONOUS_TORQUE),
        ),
    );
    od
}

/// The EDS of the drives of `map` (committed as `canopen/eds/drive.eds` for the default map).
pub fn drive_eds(map: &DriveMap) -> String {
    let mut i = info(
        "drive.eds",
        "CiA 402 servo drive in cyclic synchronous torque mode on one servo, as the plant emulator implements it",
        DRIVE_NAME,
        PRODUCT_DRIVE,
    );
    i.rx_pdos = 1;
    i.tx_pdos = 2;
    write_eds(&i, &drive_od(map, 0))
}

/// One drive: its CANopen device, its power state machine and what it was last told.
#[derive(Debug)]
struct Axis {
    device: Device,
    power: Drive,
    config: ServoDrive,
    /// Its consumer of the master's heartbeat timed out, and no heartbeat came since: the
    /// drive takes no controlword toward operation enabled until the master is back.
    master_lost: bool,
    /// A torque command (RPDO or SDO) came since the last SYNC.
    fresh: bool,
    /// The last sample: node time, ns, and position, increments (for the velocity).
    last_sample: Option<(u64, i32)>,
    /// Since when the torque has been beyond rated, node time, ns.
    overloaded_since_ns: Option<u64>,
}

impl Axis {
    fn od_number(&self, index: u16) -> i64 {
        self.device.od().number(index, 0).unwrap_or(0)
    }

    /// The statusword, mode display and error code into the dictionary, as the state is now.
    fn publish(&mut self) {
        let word = self.power.statusword();
        let od = self.device.od_mut();
        let _ = od.set(obj::STATUSWORD, 0, &word.to_le_bytes());
    }

    fn torque(&self) -> i16 {
        self.od_number(obj::TARGET_TORQUE) as i16
    }

    /// The model's volts of the target torque, within the drive's max torque (0x6072).
    fn volts(&self) -> f64 {
        let limit = self
            .od_number(obj::MAX_TORQUE)
            .clamp(0, i64::from(u16::MAX)) as u16;
        ServoDrive {
            max_torque_per_mille: limit,
            ..self.config.clone()
        }
        .volts_of(self.torque())
    }

    /// The mode display after a write of 0x6060: the mode when this drive has it (none, or
    /// cyclic synchronous torque), else none (an unsupported mode drives nothing).
    fn follow_mode(&mut self) {
        let mode = self.od_number(obj::MODES_OF_OPERATION) as i8;
        let shown = if mode == obj::MODE_CYCLIC_SYNCHRONOUS_TORQUE {
            mode
        } else {
            0
        };
        let _ = self
            .device
            .od_mut()
            .set(obj::MODES_OF_OPERATION_DISPLAY, 0, &shown.to_le_bytes());
    }

    /// A controlword, as written now in 0x6040: the transition it commands, unless it leads
    /// toward operation enabled while the master is lost.
    fn apply_controlword(&mut self, replies: &mut Vec<CanFrame>) {
        let word = self.od_number(obj::CONTROLWORD) as u16;
        let option = self.od_number(obj::QUICK_STOP_OPTION) as i16;
        self.power
            .set_quick_stop_option(canopen::cia402::QuickStopOption(option));
        let before = self.power.state();
        let mut trial = self.power.clone();
        let after = trial.on_controlword(word);
        let enabling = matches!(
            after,
            PowerState::ReadyToSwitchOn | PowerState::SwitchedOn | PowerState::OperationEnabled
        ) && after != before;
        if self.master_lost && enabling {
            // The word is taken (a fault reset's edge is judged against it) without its move.
            self.power.hold(word);
        } else {
            self.power = trial;
        }
        if self.power.state() == PowerState::QuickStopActive {
            // 0 torque at once: the stop is immediate.
            self.power.stopped();
        }
        if self.power.state() == PowerState::SwitchOnDisabled && before == PowerState::Fault {
            // A fault reset clears the error code and register, and says so (EMCY 0x0000).
            let od = self.device.od_mut();
            let _ = od.set(obj::ERROR_CODE, 0, &0u16.to_le_bytes());
            let _ = od.set(obj::ERROR_REGISTER, 0, &[0]);
            replies.extend(self.device.emcy(0, 0));
        }
        self.publish();
    }

    fn in_torque_mode(&self) -> bool {
        self.od_number(obj::MODES_OF_OPERATION_DISPLAY)
            == i64::from(obj::MODE_CYCLIC_SYNCHRONOUS_TORQUE)
    }

    /// A fault: the fault reaction (0 torque at once), the error code and register set, the
    /// EMCY sent; fault until a fault reset.
    fn raise(&mut self, code: u16, register: u8, replies: &mut Vec<CanFrame>) {
        // An overload is timed while driving: a fault ends it.
        self.overloaded_since_ns = None;
        self.power.fault();
        self.power.fault_reaction_done();
        let od = self.device.od_mut();
        let _ = od.set(obj::ERROR_CODE, 0, &code.to_le_bytes());
        let _ = od.set(obj::ERROR_REGISTER, 0, &[register]);
        replies.extend(self.device.emcy(code, register));
        self.publish();
    }

    /// The applied torque, per mille: the target within max torque.
    fn applied_torque(&self) -> i64 {
        let limit = self.od_number(obj::MAX_TORQUE);
        i64::from(self.torque()).clamp(-limit, limit)
    }

    /// A torque command has come at `now_ns`: whether torque beyond rated has now been held
    /// longer than the motor's overload time.
    fn overloaded(&mut self, now_ns: u64) -> bool {
        if self.applied_torque().abs() <= RATED_PER_MILLE
            || self.config.overload_ms == 0
            || !self.power.state().drives_the_motor()
        {
            self.overloaded_since_ns = None;
            return false;
        }
        let since = *self.overloaded_since_ns.get_or_insert(now_ns);
        now_ns - since > u64::from(self.config.overload_ms) * 1_000_000
    }

    /// The software position limit (0x607D), when set (min below max).
    fn position_limit(&self) -> Option<[i64; 2]> {
        let od = self.device.od();
        let (min, max) = (
            od.number(obj::SOFTWARE_POSITION_LIMIT, 1).unwrap_or(0),
            od.number(obj::SOFTWARE_POSITION_LIMIT, 2).unwrap_or(0),
        );
        (min < max).then_some([min, max])
    }

    /// React to a lost master or a lost operational state, per 0x6007; whether the drive was
    /// driving the motor.
    fn abort_connection(&mut self, replies: &mut Vec<CanFrame>) -> bool {
        let driving = self.power.state().drives_the_motor();
        match self.od_number(obj::ABORT_CONNECTION_OPTION) as i16 {
            ABORT_FAULT => {
                self.raise(
                    ERROR_HEARTBEAT,
                    ERROR_GENERIC | ERROR_COMMUNICATION,
                    replies,
                );
            }
            ABORT_DISABLE_VOLTAGE => {
                self.power.on_controlword(controlword::DISABLE_VOLTAGE);
            }
            _ => {
                self.power.on_controlword(controlword::QUICK_STOP_CMD);
                // 0 torque at once, then disabled whatever the quick stop option: without its
                // master the drive must not be enabled again by a controlword alone.
                self.power.stopped();
                self.power.on_controlword(controlword::DISABLE_VOLTAGE);
            }
        }
        self.publish();
        driving
    }
}

/// The two drives on the wire.
#[derive(Debug)]
pub struct Cia402Wire {
    map: DriveMap,
    axes: [Axis; 2],
    /// Both drives enabled in torque mode, as last told to the DAQ.
    enabled: bool,
    sync_cycle: u16,
    replies: Vec<CanFrame>,
    events: Vec<DeviceEvent>,
    rejected: BTreeMap<String, u64>,
    lost_by_id: BTreeMap<u16, u64>,
}

impl Cia402Wire {
    /// The drives of `map` (validated) at power-up: booted, initialised (switch on disabled),
    /// their boot-up messages queued.
    pub fn new(map: &DriveMap) -> Self {
        let axes = [0, 1].map(|i| {
            let node = NodeId::new(map.drives[i].node).expect("a validated map");
            let mut power = Drive::new(map.drives[i].quick_stop());
            power.initialised();
            let mut a = Axis {
                device: Device::new(node, drive_od(map, i)),
                power,
                config: map.drives[i].clone(),
                master_lost: false,
                fresh: false,
                last_sample: None,
                overloaded_since_ns: None,
            };
            a.publish();
            a
        });
        let mut p = Self {
            map: map.clone(),
            axes,
            enabled: false,
            sync_cycle: 0,
            replies: vec![],
            events: vec![],
            rejected: BTreeMap::new(),
            lost_by_id: BTreeMap::new(),
        };
        let mut replies = vec![];
        for a in &mut p.axes {
            a.device.boot(0, &mut replies);
        }
        p.replies = replies;
        p
    }

    /// Each drive's power state, joint 1 first.
    pub fn states(&self) -> [PowerState; 2] {
        [0, 1].map(|i| self.axes[i].power.state())
    }

    pub fn devices(&self) -> [&Device; 2] {
        [&self.axes[0].device, &self.axes[1].device]
    }

    /// What the drives' latest events mean to the DAQ: enable, disable, an error stop or a
    /// new command.
    fn daq_input(
        &mut self,
        commanded: bool,
        error: Option<(&'static str, String)>,
    ) -> Option<DaqInput> {
        let now = self.axes.iter().all(|a| {
            a.power.state() == PowerState::OperationEnabled
                && a.in_torque_mode()
                && a.device.state() == SlaveState::Operational
        });
        let was = std::mem::replace(&mut self.enabled, now);
        if let Some((kind, detail)) = error {
            if was {
                return Some(DaqInput::ErrorOutputs {
                    kind,
                    detail: format!("{detail}: outputs to 0 V"),
                    volts: [Some(0.0); 2],
                });
            }
        }
        match (was, now) {
            (false, true) => Some(DaqInput::Control {
                request: ControlRequest::Enable,
                watchdog_ms: None,
            }),
            (true, false) => Some(DaqInput::Control {
                request: ControlRequest::Disable,
                watchdog_ms: None,
            }),
            // One command a SYNC, once both drives have theirs (the DAQ takes one a SYNC).
            (true, true) if commanded && self.axes.iter().all(|a| a.fresh) => {
                for a in &mut self.axes {
                    a.fresh = false;
                }
                Some(DaqInput::Command(Outputs {
                    enable: true,
                    volts: [self.axes[0].volts(), self.axes[1].volts()],
                }))
            }
            _ => None,
        }
    }

    fn describe(&self, i: usize) -> String {
        format!(
            "drive 0x{:02X} ({})",
            self.map.drives[i].node,
            self.axes[i].power.state()
        )
    }
}

impl WireProfile for Cia402Wire {
    fn receive(&mut self, frame: &CanFrame, now_ns: u64) -> Option<DaqInput> {
        if frame.id() == cob::SYNC && frame.len() <= 1 {
            self.sync_cycle = self.sync_cycle.wrapping_add(1);
            for a in &mut self.axes {
                a.fresh = false;
            }
            return Some(DaqInput::Sync {
                cycle: self.sync_cycle,
            });
        }
        if frame.id() == cob::HEARTBEAT + u16::from(self.map.master_node) {
            // The master is back: its drives may be enabled again.
            for a in &mut self.axes {
                a.master_lost = false;
            }
        }
        let mut events = std::mem::take(&mut self.events);
        let mut commanded = false;
        let mut error = None;
        for i in 0..2 {
            let a = &mut self.axes[i];
            a.device
                .on_frame(frame, now_ns, &mut self.replies, &mut events);
            for e in events.drain(..) {
                match e {
                    // A PDO may carry any mapped object: each is taken as if written.
                    DeviceEvent::RpdoApplied { .. } => {
                        a.follow_mode();
                        a.apply_controlword(&mut self.replies);
                        a.fresh = true;
                        commanded = true;
                    }
                    DeviceEvent::Written { index, .. } => match index {
                        obj::TARGET_TORQUE => {
                            a.fresh = true;
                            commanded = true;
                        }
                        obj::MODES_OF_OPERATION => a.follow_mode(),
                        obj::CONTROLWORD => a.apply_controlword(&mut self.replies),
                        _ => {}
                    },
                    DeviceEvent::Nmt(t) => {
                        if t.reset.is_some() {
                            // The application's objects are back at their defaults: so is
                            // the power state machine.
                            a.power = Drive::new(a.config.quick_stop());
                            a.power.initialised();
                            a.publish();
                        } else if (t.to == SlaveState::Stopped
                            || (t.from == SlaveState::Operational
                                && t.to != SlaveState::Operational))
                            && a.abort_connection(&mut self.replies)
                        {
                            // Stopped, or no longer operational, while driving the motor.
                            error = Some(("nmt_left_operational", String::new()));
                        }
                    }
                    DeviceEvent::ConsumerTimeout(_) => {}
                }
            }
            if let Some((kind, detail)) = &mut error {
                if detail.is_empty() {
                    *detail = format!("{} left NMT operational ({kind})", self.describe(i));
                }
            }
        }
        self.events = events;
        if !self.enabled {
            // Not driving: no overload is being timed.
            for a in &mut self.axes {
                a.overloaded_since_ns = None;
            }
        }
        if commanded && self.enabled {
            for i in 0..2 {
                if self.axes[i].overloaded(now_ns) {
                    let a = &mut self.axes[i];
                    let torque = a.applied_torque();
                    a.raise(ERROR_EXCESS_TORQUE, ERROR_GENERIC, &mut self.replies);
                    error.get_or_insert((
                        "drive_fault",
                        format!(
                            "drive 0x{:02X}: torque {torque} ‰ of rated for over {} ms (EMCY 0x{ERROR_EXCESS_TORQUE:04X}, excess torque), {}",
                            self.map.drives[i].node,
                            self.map.drives[i].overload_ms,
                            self.axes[i].power.state()
                        ),
                    ));
                }
            }
        }
        self.daq_input(commanded, error)
    }

    fn heartbeat(&mut self, _status: &StatusReport) -> Option<CanFrame> {
        // Each drive's heartbeat follows its own producer time (0x1017), in `on_time`.
        None
    }

    fn heartbeats_now(&mut self, _status: &StatusReport, out: &mut Vec<CanFrame>) {
        out.extend(self.axes.iter().filter_map(|a| a.device.heartbeat()));
    }

    fn feedback(&mut self, report: &FeedbackReport, out: &mut Vec<CanFrame>) -> Option<DaqInput> {
        if self.enabled && report.tripped {
            // The DAQ's command watchdog (no RPDO in time) or an e-stop took the outputs off:
            // the drives say so, each with its fault bit and EMCY 0x8250 (RPDO timeout), as a
            // drive that stops on a lost cyclic command does.
            self.enabled = false;
            for a in &mut self.axes {
                a.raise(
                    ERROR_RPDO_TIMEOUT,
                    ERROR_GENERIC | ERROR_COMMUNICATION,
                    &mut self.replies,
                );
            }
        }
        // A drive beyond its software position limit faults before it reports: its EMCY goes
        // first, then its TPDO with the fault bit.
        let mut error = None;
        for i in 0..2 {
            let a = &mut self.axes[i];
            let position = i64::from(report.positions[i]);
            let Some([min, max]) = a.position_limit() else {
                continue;
            };
            if a.power.state().drives_the_motor() && !(min..=max).contains(&position) {
                a.raise(ERROR_POSITION_LIMIT, ERROR_GENERIC, out);
                error.get_or_insert((
                    "drive_fault",
                    format!(
                        "drive 0x{:02X}: position {position} increments outside its software limit [{min}, {max}] (EMCY 0x{ERROR_POSITION_LIMIT:04X}, reference limit), {}",
                        self.map.drives[i].node,
                        a.power.state()
                    ),
                ));
            }
        }
        let enabled = self.enabled && error.is_none();
        for (i, a) in self.axes.iter_mut().enumerate() {
            let torque = if enabled {
                a.applied_torque() as i16
            } else {
                0
            };
            // Bit 11: the target torque is beyond max torque (0x6072), and limited.
            a.power.internal_limit =
                enabled && i64::from(a.torque()).abs() > a.od_number(obj::MAX_TORQUE);
            let position = report.positions[i];
            let velocity = match a.last_sample {
                Some((t, p)) if report.time_ns > t => {
                    let per_s =
                        f64::from(position.wrapping_sub(p)) * 1e9 / (report.time_ns - t) as f64;
                    per_s.round() as i32
                }
                _ => 0,
            };
            a.last_sample = Some((report.time_ns, position));
            let od = a.device.od_mut();
            let _ = od.set(obj::POSITION_ACTUAL_VALUE, 0, &position.to_le_bytes());
            let _ = od.set(obj::VELOCITY_ACTUAL_VALUE, 0, &velocity.to_le_bytes());
            let _ = od.set(obj::TORQUE_ACTUAL_VALUE, 0, &torque.to_le_bytes());
            a.publish();
            a.device.on_sync(out);
        }
        self.daq_input(false, error)
    }

    fn take_replies(&mut self, out: &mut Vec<CanFrame>) {
        out.append(&mut self.replies);
    }

    fn on_time(&mut self, now_ns: u64) -> Option<DaqInput> {
        let mut events = std::mem::take(&mut self.events);
        let mut error = None;
        for i in 0..2 {
            self.axes[i]
                .device
                .on_time(now_ns, &mut self.replies, &mut events);
            for e in events.drain(..) {
                if let DeviceEvent::ConsumerTimeout(t) = e {
                    self.axes[i].master_lost = true;
                    let was_driving = self.axes[i].abort_connection(&mut self.replies);
                    if was_driving || error.is_none() {
                        error = Some((
                            "heartbeat_consumer_timeout",
                            format!(
                                "no heartbeat from node {} for {:.1} ms (consumer time {} ms): {} \
                                 by its abort connection option",
                                t.node,
                                t.silent_ns as f64 / 1e6,
                                t.time_ms,
                                self.describe(i)
                            ),
                        ));
                    }
                }
            }
        }
        self.events = events;
        self.daq_input(false, error)
    }

    fn next_due_ns(&self) -> Option<u64> {
        self.axes
            .iter()
            .filter_map(|a| a.device.next_due_ns())
            .min()
    }

    fn is_from_controller(&self, id: u16) -> bool {
        let nodes = self.axes.each_ref().map(|a| a.device.node());
        from_master(id, self.map.master_node, &nodes, &nodes)
    }

    fn rejected(&self) -> &BTreeMap<String, u64> {
        &self.rejected
    }

    fn lost_by_id(&self) -> &BTreeMap<u16, u64> {
        &self.lost_by_id
    }
}

/// The emulator as the drives: the servos behind the drives' current loops.
pub type Cia402Node = DaqNode<CurrentLoop<ServoPlant>, Cia402Wire>;

/// The emulator of `cfg` as the drives of `map` (validated). A drive limits the motor's
/// torque to its max torque (0x6072), so that, not the ±10 V amplifier of the voltage model,
/// is the servo's saturation: the model's volts of max torque.
pub fn cia402_node(
    cfg: &EmulatorConfig,
    map: &DriveMap,
) -> Result<Cia402Node, EmulatorConfigError> {
    let cfg = drive_config(cfg, map)?;
    cia402_node_with(&cfg, map, ServoPlant::new(&cfg)?)
}

/// `cfg` (validated) with the drives' max torque as the servos' saturation.
pub fn drive_config(
    cfg: &EmulatorConfig,
    map: &DriveMap,
) -> Result<EmulatorConfig, EmulatorConfigError> {
    cfg.validate()?;
    let mut cfg = cfg.clone();
    let max_volts =
        |d: &ServoDrive| f64::from(d.max_torque_per_mille) / 1000.0 * d.volts_at_rated_torque;
    cfg.axis1.saturation_v = Some(max_volts(&map.drives[0]));
    cfg.axis2.saturation_v = Some(max_volts(&map.drives[1]));
    Ok(cfg)
}

/// The emulator of `cfg` (a [`drive_config`]) over `plant`, behind the drives' current loops.
pub fn cia402_node_with<P: crate::plant::Plant>(
    cfg: &EmulatorConfig,
    map: &DriveMap,
    plant: P,
) -> Result<DaqNode<CurrentLoop<P>, Cia402Wire>, EmulatorConfigError> {
    let plant = CurrentLoop::new(
        plant,
        [map.drives[0].current_loop_hz, map.drives[1].current_loop_hz],
    );
    Ok(DaqNode::of_config(cfg, plant, Cia402Wire::new(map)))
}
