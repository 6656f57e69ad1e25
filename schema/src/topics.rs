//! The topics of the logs, the same in every log so that one Foxglove layout fits every run.
//!
//! | topic | schema | what |
//! | --- | --- | --- |
//! | `/can` | `pantograph.CanFrame` | every frame the node sent or received: `timestamp_ns` (send time, or the receive timestamp), `id`, `data`, `transmitted` (sent by this node) |
//! | `/can/errors` | `pantograph.BusError` | CAN error frames: `class` (linux/can/error.h bits), `classes` (decoded), `data` (the eight bytes) |
//! | `/controller/cycle` | `pantograph.ControllerCycle` | one per control cycle: reference `theta_d`, `theta_dot_d`; estimates `theta_hat`, `omega_hat`; errors `e`, `e_dot`; surfaces `s`; `u_eq`, `u_sw`, `u` as sent (V); `saturated`; `xy_desired_m`, `xy_measured_m`; `counts`, `feedback_valid`; the cycle's timing; the frame counters `frames_sent`, `frames_received`, `feedback_missing` |
//! | `/plant/truth` | `pantograph.PlantTruth` | the emulator's truth at each SYNC: true `theta_rad`, `omega_rad_s`; `command_v`, `applied_v`, `effective_v`, `disturbance_v`; `counts`; enable, watchdog and e-stop state; `rejected_frames` |
//! | `/events` | `pantograph.Event` | starts, stops and their reasons, faults, rejections: `kind`, `detail`, `time_s` |
//!
//! Per-joint fields are arrays, joint 1 first. The bus interface a CAN channel recorded is in
//! its channel metadata, under [`INTERFACE_KEY`]. Logs written before the topics were fixed
//! named the CAN channels after the interface, `/can/<iface>` and `/can/<iface>/errors`;
//! [`Topic::of`] recognises both, so every tool reads old logs as well as new ones.

use crate::schema::{
    BusErrorRecord, CanFrameRecord, CycleRecord, EventRecord, LogSchema, TruthRecord,
};

/// Topic of the raw CAN frames, `pantograph.CanFrame`.
pub const FRAMES_TOPIC: &str = "/can";

/// Topic of the CAN error frames, `pantograph.BusError`.
pub const ERRORS_TOPIC: &str = "/can/errors";

/// Topic of safety and lifecycle events (watchdog, e-stop, faults, start and stop).
pub const EVENTS_TOPIC: &str = "/events";

/// Topic of the controller's internals, a `pantograph.ControllerCycle` per control cycle.
pub const CYCLE_TOPIC: &str = "/controller/cycle";

/// Topic of the plant emulator's truth, `pantograph.PlantTruth`.
pub const TRUTH_TOPIC: &str = "/plant/truth";

/// Every topic of the logs and its schema (the MCAP schema name). The controller's log has
/// `/can`, `/can/errors`, `/controller/cycle` and `/events`; the emulator's `/can`,
/// `/can/errors`, `/plant/truth` and `/events`.
pub const TOPIC_SCHEMAS: [(&str, &str); 5] = [
    (FRAMES_TOPIC, <CanFrameRecord as LogSchema>::NAME),
    (ERRORS_TOPIC, <BusErrorRecord as LogSchema>::NAME),
    (CYCLE_TOPIC, <CycleRecord as LogSchema>::NAME),
    (TRUTH_TOPIC, <TruthRecord as LogSchema>::NAME),
    (EVENTS_TOPIC, <EventRecord as LogSchema>::NAME),
];

/// Channel metadata key of a CAN channel: the bus interface it recorded (`vcan0`, ...).
pub const INTERFACE_KEY: &str = "interface";

/// What a topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    Frames,
    BusErrors,
    Cycle,
    Truth,
    Events,
    Other,
}

impl Topic {
    /// The kind of `topic`, in this format or the older one (`/can/<iface>`,
    /// `/can/<iface>/errors`). `/can/errors` is this format's errors topic, never the frames of
    /// an interface called `errors`.
    pub fn of(topic: &str) -> Self {
        match topic {
            FRAMES_TOPIC => Self::Frames,
            ERRORS_TOPIC => Self::BusErrors,
            CYCLE_TOPIC => Self::Cycle,
            TRUTH_TOPIC => Self::Truth,
            EVENTS_TOPIC => Self::Events,
            _ => match legacy_can_topic(topic) {
                Some((_, false)) => Self::Frames,
                Some((_, true)) => Self::BusErrors,
                None => Self::Other,
            },
        }
    }
}

/// An older CAN topic's interface and whether it is the errors topic.
fn legacy_can_topic(topic: &str) -> Option<(&str, bool)> {
    if topic == ERRORS_TOPIC {
        return None;
    }
    let rest = topic.strip_prefix("/can/")?;
    let (iface, errors) = match rest.strip_suffix("/errors") {
        Some(iface) => (iface, true),
        None => (rest, false),
    };
    (!iface.is_empty() && !iface.contains('/')).then_some((iface, errors))
}

/// The interface an older CAN topic was named after (`/can/vcan0/errors` → `vcan0`).
pub fn legacy_interface(topic: &str) -> Option<&str> {
    legacy_can_topic(topic).map(|(iface, _)| iface)
}

/// The metadata of a CAN channel that recorded interface `iface`.
pub fn can_channel_metadata(iface: &str) -> std::collections::BTreeMap<String, String> {
    [(INTERFACE_KEY.to_owned(), iface.to_owned())].into()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_formats_of_the_can_topics_are_recognised() {
        for (topic, kind, iface) in [
            ("/can", Topic::Frames, None),
            ("/can/errors", Topic::BusErrors, None),
            ("/can/vcan0", Topic::Frames, Some("vcan0")),
            (
                "/can/local-golden-6470-1",
                Topic::Frames,
                Some("local-golden-6470-1"),
            ),
            ("/can/vcan0/errors", Topic::BusErrors, Some("vcan0")),
            ("/controller/cycle", Topic::Cycle, None),
            ("/plant/truth", Topic::Truth, None),
            ("/events", Topic::Events, None),
            ("/can/", Topic::Other, None),
            ("/can//errors", Topic::Other, None),
            ("/can/a/b", Topic::Other, None),
            ("/cannot", Topic::Other, None),
        ] {
            assert_eq!(Topic::of(topic), kind, "{topic}");
            assert_eq!(legacy_interface(topic), iface, "{topic}");
        }
    }
}
