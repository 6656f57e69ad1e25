//! The object-dictionary indices this project uses (CiA 301, 401, 402, 406) and the device types
//! it expects.

// CiA 301 communication profile.
pub const DEVICE_TYPE: u16 = 0x1000;
pub const ERROR_REGISTER: u16 = 0x1001;
pub const DEVICE_NAME: u16 = 0x1008;
pub const CONSUMER_HEARTBEAT_TIME: u16 = 0x1016;
pub const PRODUCER_HEARTBEAT_TIME: u16 = 0x1017;
pub const IDENTITY: u16 = 0x1018;
/// RPDO n's communication parameter is `RPDO_COMMUNICATION + n - 1`.
pub const RPDO_COMMUNICATION: u16 = 0x1400;
pub const RPDO_MAPPING: u16 = 0x1600;
pub const TPDO_COMMUNICATION: u16 = 0x1800;
pub const TPDO_MAPPING: u16 = 0x1A00;

// CiA 401 generic I/O.
pub const ANALOGUE_OUTPUT_16: u16 = 0x6411;
pub const ANALOGUE_OUTPUT_ERROR_MODE: u16 = 0x6443;
pub const ANALOGUE_OUTPUT_ERROR_VALUE: u16 = 0x6444;

// CiA 402 drives.
pub const ABORT_CONNECTION_OPTION: u16 = 0x6007;
pub const ERROR_CODE: u16 = 0x603F;
pub const CONTROLWORD: u16 = 0x6040;
pub const STATUSWORD: u16 = 0x6041;
pub const QUICK_STOP_OPTION: u16 = 0x605A;
pub const MODES_OF_OPERATION: u16 = 0x6060;
pub const MODES_OF_OPERATION_DISPLAY: u16 = 0x6061;
pub const POSITION_ACTUAL_VALUE: u16 = 0x6064;
pub const VELOCITY_ACTUAL_VALUE: u16 = 0x606C;
pub const TARGET_TORQUE: u16 = 0x6071;
pub const MAX_TORQUE: u16 = 0x6072;
pub const MOTOR_RATED_TORQUE: u16 = 0x6076;
pub const TORQUE_ACTUAL_VALUE: u16 = 0x6077;
pub const SOFTWARE_POSITION_LIMIT: u16 = 0x607D;
pub const POSITION_ENCODER_RESOLUTION: u16 = 0x608F;
pub const SUPPORTED_DRIVE_MODES: u16 = 0x6502;
/// The low word of a CiA 402 drive's type.
pub const PROFILE_402: u16 = 0x0192;
/// Modes of operation 0x6060: cyclic synchronous torque.
pub const MODE_CYCLIC_SYNCHRONOUS_TORQUE: i8 = 10;
/// Its bit in the supported drive modes 0x6502.
pub const SUPPORTS_CYCLIC_SYNCHRONOUS_TORQUE: u32 = 1 << 9;

// CiA 406 encoders.
pub const MEASURING_UNITS_PER_REVOLUTION: u16 = 0x6001;
pub const POSITION_VALUE: u16 = 0x6004;

/// Device type 0x1000 of a CiA 401 module with analogue outputs: profile 401 (0x0191) in the
/// low word, the I/O functionality in bits 16..23, its analogue-output bit set.
pub const DEVICE_TYPE_IO_ANALOGUE_OUT: u32 = 0x0008_0191;
/// The low word of a CiA 406 device's type.
pub const PROFILE_406: u16 = 0x0196;
/// The low word of a CiA 401 device's type.
pub const PROFILE_401: u16 = 0x0191;
/// The analogue-output bit of CiA 401's I/O functionality (bits 16..23 of 0x1000).
pub const IO_FUNCTION_ANALOGUE_OUTPUT: u32 = 0x0008_0000;

/// Transmission type 1: a PDO every SYNC (synchronous, cyclic).
pub const TRANSMISSION_EVERY_SYNC: u8 = 1;
/// Transmission type 0xFF: event-driven (an RPDO applied on reception).
pub const TRANSMISSION_EVENT: u8 = 0xFF;

/// A PDO mapping entry: `index:sub`, `bits` long, as 0x1600/0x1A00 store it.
pub fn mapping_entry(index: u16, sub: u8, bits: u8) -> u32 {
    (u32::from(index) << 16) | (u32::from(sub) << 8) | u32::from(bits)
}
