//! Bus load of the frame plan: bits per classic CAN frame with and without stuffing, and the
//! share of a bus a loop rate takes.

/// Bits of a classic data frame with an 11-bit ID and `len` data bytes, without stuffing:
/// SOF 1, ID 11, RTR 1, IDE 1, r0 1, DLC 4, data 8·len, CRC 15, CRC delimiter 1, ACK 2,
/// EOF 7, intermission 3 = 47 + 8·len.
pub fn frame_bits_unstuffed(len: usize) -> u32 {
    47 + 8 * len as u32
}

/// Worst case with stuffing: one stuff bit per 4 bits after the first over the 34 + 8·len
/// bits from SOF to the end of the CRC field (the standard bound).
pub fn frame_bits_worst_case(len: usize) -> u32 {
    let stuffable = 34 + 8 * len as u32;
    frame_bits_unstuffed(len) + (stuffable - 1) / 4
}

/// One line of the frame plan.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedFrame {
    pub name: &'static str,
    pub id: u16,
    pub len: usize,
    pub per_second: f64,
}

/// The loop's frames at `loop_hz`: SYNC, command and feedback once per cycle, and both nodes'
/// heartbeats at their nominal rate.
#[cfg(feature = "alloc")]
pub fn frame_plan(loop_hz: f64) -> alloc::vec::Vec<PlannedFrame> {
    use crate::messages::{id, layout, HEARTBEAT_PERIOD_NS};
    let heartbeat_hz = 1e9 / HEARTBEAT_PERIOD_NS as f64;
    alloc::vec![
        PlannedFrame {
            name: "SYNC",
            id: id::SYNC,
            len: layout::sync::LEN,
            per_second: loop_hz,
        },
        PlannedFrame {
            name: "COMMAND",
            id: id::COMMAND,
            len: layout::command::LEN,
            per_second: loop_hz,
        },
        PlannedFrame {
            name: "FEEDBACK",
            id: id::FEEDBACK,
            len: layout::feedback::LEN,
            per_second: loop_hz,
        },
        PlannedFrame {
            name: "HEARTBEAT_CONTROLLER",
            id: id::HEARTBEAT_CONTROLLER,
            len: layout::heartbeat::LEN,
            per_second: heartbeat_hz,
        },
        PlannedFrame {
            name: "HEARTBEAT_DAQ",
            id: id::HEARTBEAT_DAQ,
            len: layout::heartbeat::LEN,
            per_second: heartbeat_hz,
        },
    ]
}

/// Load of a plan on a bus of `bitrate` bit/s, as fractions (0..1): (without stuffing, worst case).
pub fn bus_load(plan: &[PlannedFrame], bitrate: f64) -> (f64, f64) {
    let bits = |f: fn(usize) -> u32| -> f64 {
        plan.iter()
            .map(|p| f64::from(f(p.len)) * p.per_second)
            .sum::<f64>()
    };
    (
        bits(frame_bits_unstuffed) / bitrate,
        bits(frame_bits_worst_case) / bitrate,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eight_byte_frame_bounds_from_the_design_notes() {
        // design.md: an 8-byte frame is 111 bits unstuffed and up to 135 with stuffing.
        assert_eq!(frame_bits_unstuffed(8), 111);
        assert_eq!(frame_bits_worst_case(8), 135);
        // And 4 such frames at 1 kHz load 1 Mbit/s to 44-54 %.
        let four = vec![PlannedFrame {
            name: "x",
            id: 1,
            len: 8,
            per_second: 4000.0,
        }];
        let (lo, hi) = bus_load(&four, 1e6);
        assert!((lo - 0.444).abs() < 1e-9 && (hi - 0.540).abs() < 1e-9);
    }

    #[test]
    fn plan_fits_one_kilohertz_at_one_megabit() {
        let (_, worst) = bus_load(&frame_plan(1000.0), 1e6);
        assert!(worst <= 0.35, "worst-case load {worst}");
    }
}
