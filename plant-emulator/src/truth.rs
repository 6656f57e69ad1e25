//! The emulator's truth, logged beside the bus traffic.

use bus::log::schema::{field, Kind};
use bus::log::LogSchema;
use prost::Message;
use prost_types::FieldDescriptorProto;

/// Topic of the truth samples.
pub const TRUTH_TOPIC: &str = "/plant/truth";

/// The plant's state at a SYNC (or at a safety event), per axis arrays of two.
#[derive(Clone, PartialEq, Message)]
pub struct TruthRecord {
    /// Node time, s (simulated time in lock-step).
    #[prost(double, tag = "1")]
    pub time_s: f64,
    /// The SYNC cycle (extended past 16 bits); 0 before the first SYNC.
    #[prost(uint64, tag = "2")]
    pub cycle: u64,
    /// True joint angles, absolute (power-up pose included), rad.
    #[prost(double, repeated, tag = "3")]
    pub theta_rad: Vec<f64>,
    #[prost(double, repeated, tag = "4")]
    pub omega_rad_s: Vec<f64>,
    /// Voltage commanded by the last accepted COMMAND (0 when disabled), V.
    #[prost(double, repeated, tag = "5")]
    pub command_v: Vec<f64>,
    /// After the amplifier (gain, saturation), V.
    #[prost(double, repeated, tag = "6")]
    pub applied_v: Vec<f64>,
    /// What drove the shafts after the disturbance and friction, V.
    #[prost(double, repeated, tag = "7")]
    pub effective_v: Vec<f64>,
    #[prost(double, repeated, tag = "8")]
    pub disturbance_v: Vec<f64>,
    #[prost(sint32, repeated, tag = "9")]
    pub counts: Vec<i32>,
    #[prost(bool, tag = "10")]
    pub output_enabled: bool,
    #[prost(bool, tag = "11")]
    pub watchdog_tripped: bool,
    #[prost(bool, tag = "12")]
    pub estop_latched: bool,
    #[prost(bool, repeated, tag = "13")]
    pub at_stop: Vec<bool>,
    #[prost(bool, tag = "14")]
    pub saturated: bool,
    /// Frames rejected so far, all reasons.
    #[prost(uint64, tag = "15")]
    pub rejected_frames: u64,
    /// Node time of the last accepted command, s.
    #[prost(double, tag = "16")]
    pub last_command_s: f64,
}

impl LogSchema for TruthRecord {
    const NAME: &'static str = "pantograph.PlantTruth";
    fn fields() -> Vec<FieldDescriptorProto> {
        let mut sint = field("counts", 9, Kind::I32, true);
        sint.r#type = Some(prost_types::field_descriptor_proto::Type::Sint32 as i32);
        vec![
            field("time_s", 1, Kind::Double, false),
            field("cycle", 2, Kind::U64, false),
            field("theta_rad", 3, Kind::Double, true),
            field("omega_rad_s", 4, Kind::Double, true),
            field("command_v", 5, Kind::Double, true),
            field("applied_v", 6, Kind::Double, true),
            field("effective_v", 7, Kind::Double, true),
            field("disturbance_v", 8, Kind::Double, true),
            sint,
            field("output_enabled", 10, Kind::Bool, false),
            field("watchdog_tripped", 11, Kind::Bool, false),
            field("estop_latched", 12, Kind::Bool, false),
            field("at_stop", 13, Kind::Bool, true),
            field("saturated", 14, Kind::Bool, false),
            field("rejected_frames", 15, Kind::U64, false),
            field("last_command_s", 16, Kind::Double, false),
        ]
    }
}
