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

/// The fields of a [`CycleRecord`] that the metrics read, under the same tags: decoding a
/// logged record as this view skips the rest of it (a 10-minute log holds 600 000 records).
#[derive(Clone, PartialEq, Message)]
pub struct CycleMetricsView {
    #[prost(double, tag = "2")]
    pub t_s: f64,
    #[prost(double, repeated, tag = "7")]
    pub e: Vec<f64>,
    #[prost(double, repeated, tag = "9")]
    pub s: Vec<f64>,
    #[prost(double, repeated, tag = "12")]
    pub u: Vec<f64>,
    #[prost(bool, repeated, tag = "13")]
    pub saturated: Vec<bool>,
    #[prost(double, repeated, tag = "14")]
    pub xy_desired_m: Vec<f64>,
    #[prost(double, repeated, tag = "15")]
    pub xy_measured_m: Vec<f64>,
    #[prost(bool, tag = "16")]
    pub feedback_valid: bool,
    #[prost(uint64, tag = "18")]
    pub period_ns: u64,
    #[prost(uint64, tag = "19")]
    pub sync_to_feedback_ns: u64,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_metrics_view_reads_its_fields_of_a_full_record() {
        let pair = |a: f64| vec![a, -2.0 * a];
        let full = CycleRecord {
            cycle: 77,
            t_s: 0.077,
            theta_d: pair(1.0),
            theta_dot_d: pair(2.0),
            theta_hat: pair(3.0),
            omega_hat: pair(4.0),
            e: pair(5.0),
            e_dot: pair(6.0),
            s: pair(7.0),
            u_eq: pair(8.0),
            u_sw: pair(9.0),
            u: pair(10.0),
            saturated: vec![true, false],
            xy_desired_m: pair(11.0),
            xy_measured_m: pair(12.0),
            feedback_valid: true,
            counts: vec![-5, 6],
            period_ns: 1_000_123,
            sync_to_feedback_ns: 456,
            compute_ns: 789,
            sync_to_command_ns: 1011,
            deadline_missed: true,
        };
        let view = CycleMetricsView::decode(full.encode_to_vec().as_slice()).unwrap();
        let expected = CycleMetricsView {
            t_s: full.t_s,
            e: full.e.clone(),
            s: full.s.clone(),
            u: full.u.clone(),
            saturated: full.saturated.clone(),
            xy_desired_m: full.xy_desired_m.clone(),
            xy_measured_m: full.xy_measured_m.clone(),
            feedback_valid: full.feedback_valid,
            period_ns: full.period_ns,
            sync_to_feedback_ns: full.sync_to_feedback_ns,
            sync_to_command_ns: full.sync_to_command_ns,
            deadline_missed: full.deadline_missed,
        };
        assert_eq!(view, expected);
    }
}
