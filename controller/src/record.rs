//! The controller's internals, logged every cycle beside the bus traffic.

use bus::log::schema::{field, Kind};
use bus::log::LogSchema;
use prost::Message;
use prost_types::FieldDescriptorProto;

pub const RECORD_TOPIC: &str = "/controller/cycle";

/// One control cycle. Per-joint arrays hold joint 1 (servo at A) then joint 2 (servo at B).
#[derive(Clone, PartialEq, Message)]
pub struct CycleRecord {
    #[prost(uint64, tag = "1")]
    pub cycle: u64,
    /// Nominal time of the cycle, k·T, s.
    #[prost(double, tag = "2")]
    pub t_s: f64,
    #[prost(double, repeated, tag = "3")]
    pub theta_d: Vec<f64>,
    #[prost(double, repeated, tag = "4")]
    pub theta_dot_d: Vec<f64>,
    #[prost(double, repeated, tag = "5")]
    pub theta_hat: Vec<f64>,
    #[prost(double, repeated, tag = "6")]
    pub omega_hat: Vec<f64>,
    #[prost(double, repeated, tag = "7")]
    pub e: Vec<f64>,
    #[prost(double, repeated, tag = "8")]
    pub e_dot: Vec<f64>,
    #[prost(double, repeated, tag = "9")]
    pub s: Vec<f64>,
    #[prost(double, repeated, tag = "10")]
    pub u_eq: Vec<f64>,
    #[prost(double, repeated, tag = "11")]
    pub u_sw: Vec<f64>,
    /// The command as sent (after the limit and the wire's 1 mV quantisation), V.
    #[prost(double, repeated, tag = "12")]
    pub u: Vec<f64>,
    #[prost(bool, repeated, tag = "13")]
    pub saturated: Vec<bool>,
    /// Desired and measured (FK of θ̂) end-effector position, m.
    #[prost(double, repeated, tag = "14")]
    pub xy_desired_m: Vec<f64>,
    #[prost(double, repeated, tag = "15")]
    pub xy_measured_m: Vec<f64>,
    #[prost(bool, tag = "16")]
    pub feedback_valid: bool,
    #[prost(sint32, repeated, tag = "17")]
    pub counts: Vec<i32>,
    /// Time since the previous SYNC, ns.
    #[prost(uint64, tag = "18")]
    pub period_ns: u64,
    #[prost(uint64, tag = "19")]
    pub sync_to_feedback_ns: u64,
    #[prost(uint64, tag = "20")]
    pub compute_ns: u64,
    #[prost(uint64, tag = "21")]
    pub sync_to_command_ns: u64,
    #[prost(bool, tag = "22")]
    pub deadline_missed: bool,
}

impl LogSchema for CycleRecord {
    const NAME: &'static str = "pantograph.ControllerCycle";
    fn fields() -> Vec<FieldDescriptorProto> {
        let mut counts = field("counts", 17, Kind::I32, true);
        counts.r#type = Some(prost_types::field_descriptor_proto::Type::Sint32 as i32);
        let d = |n: &str, t: i32| field(n, t, Kind::Double, true);
        vec![
            field("cycle", 1, Kind::U64, false),
            field("t_s", 2, Kind::Double, false),
            d("theta_d", 3),
            d("theta_dot_d", 4),
            d("theta_hat", 5),
            d("omega_hat", 6),
            d("e", 7),
            d("e_dot", 8),
            d("s", 9),
            d("u_eq", 10),
            d("u_sw", 11),
            d("u", 12),
            field("saturated", 13, Kind::Bool, true),
            d("xy_desired_m", 14),
            d("xy_measured_m", 15),
            field("feedback_valid", 16, Kind::Bool, false),
            counts,
            field("period_ns", 18, Kind::U64, false),
            field("sync_to_feedback_ns", 19, Kind::U64, false),
            field("compute_ns", 20, Kind::U64, false),
            field("sync_to_command_ns", 21, Kind::U64, false),
            field("deadline_missed", 22, Kind::Bool, false),
        ]
    }
}
