//! Protobuf schemas of the log channels, each defined once, in `proto/pantograph.proto`.
//!
//! protox (a protobuf compiler in Rust: no protoc) and prost-build compile that file into the
//! Rust types below and [`FILE_DESCRIPTOR_SET`], the schema every channel stores, from the same
//! compilation, so readers that know only the descriptor (the `mcap` CLI, its Python library,
//! Foxglove) decode exactly what the types encode. Their output is kept in `src/generated/`, so
//! that a build compiles no protobuf compiler; `tests/generated.rs` holds it to what the
//! `.proto` files compile to now (and rewrites it, after an edit of them, with
//! `PANTOGRAPH_REGENERATE=1 cargo test -p hil-schema --test generated`).

use prost::Message;

/// The types generated from `proto/*.proto`, named as in protobuf.
pub mod pantograph {
    include!("generated/pantograph.rs");

    /// Partial views of logged messages (`proto/views.proto`): never logged themselves.
    pub mod views {
        include!("generated/pantograph.views.rs");
    }
}

/// The schema data of every channel: the `FileDescriptorSet` of `proto/pantograph.proto`.
pub const FILE_DESCRIPTOR_SET: &[u8] = include_bytes!("generated/pantograph.fds");

/// The descriptor set of `proto/views.proto`, to hold the views to the logged messages.
pub const VIEWS_DESCRIPTOR_SET: &[u8] = include_bytes!("generated/views.fds");

/// A message type that can be logged: a message of [`FILE_DESCRIPTOR_SET`].
pub trait LogSchema: Message + Default {
    /// Fully qualified protobuf name, e.g. `pantograph.CanFrame`: the MCAP schema name.
    const NAME: &'static str;
}

macro_rules! logged {
    ($($(#[$doc:meta])* $alias:ident = $message:ident;)*) => {$(
        $(#[$doc])*
        pub type $alias = pantograph::$message;
        impl LogSchema for pantograph::$message {
            const NAME: &'static str = concat!("pantograph.", stringify!($message));
        }
    )*};
}

logged! {
    /// A raw CAN frame as sent or received by one node (`pantograph.CanFrame`).
    CanFrameRecord = CanFrame;
    /// A CAN error frame (`pantograph.BusError`).
    BusErrorRecord = BusError;
    /// A safety or lifecycle event (`pantograph.Event`).
    EventRecord = Event;
    /// One control cycle of the controller (`pantograph.ControllerCycle`).
    CycleRecord = ControllerCycle;
    /// The plant emulator's truth at a SYNC (`pantograph.PlantTruth`).
    TruthRecord = PlantTruth;
}

/// The fields of a [`CycleRecord`] that the metrics read, under the same tags: decoding a logged
/// record as this view skips the rest of it.
pub type CycleMetricsView = pantograph::views::ControllerCycleMetrics;

/// What the bus figures need of a logged frame: its ID, direction and payload length.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameHeader {
    pub id: u32,
    pub transmitted: bool,
    pub len: usize,
}

impl CanFrameRecord {
    /// Read a record's ID, direction and payload length straight from its protobuf encoding,
    /// without building the record. A report counts millions of frames, and decoding each one
    /// with prost allocates its payload. `None` for bytes that are not a valid encoding.
    pub fn peek(mut buf: &[u8]) -> Option<FrameHeader> {
        let mut h = FrameHeader::default();
        while !buf.is_empty() {
            let key = varint(&mut buf)?;
            // Wire types: 0 varint, 1 fixed 64-bit, 2 length-delimited, 5 fixed 32-bit. As in
            // protobuf, the last occurrence of a field wins and unknown fields are skipped.
            match (key >> 3, key & 7) {
                (2, 0) => h.id = varint(&mut buf)? as u32,
                (4, 0) => h.transmitted = varint(&mut buf)? != 0,
                (3, 2) => {
                    let n = usize::try_from(varint(&mut buf)?).ok()?;
                    buf = buf.get(n..)?;
                    h.len = n;
                }
                (tag, wire) => skip_field(&mut buf, tag, wire, 0)?,
            }
        }
        Some(h)
    }
}

/// Skip the value of a field of wire type `wire` (groups included, as prost does).
fn skip_field(buf: &mut &[u8], tag: u64, wire: u64, depth: u32) -> Option<()> {
    match wire {
        0 => {
            varint(buf)?;
        }
        1 => *buf = buf.get(8..)?,
        2 => {
            let n = usize::try_from(varint(buf)?).ok()?;
            *buf = buf.get(n..)?;
        }
        5 => *buf = buf.get(4..)?,
        // A group runs to the end-group key of the same field.
        3 if depth < 100 => loop {
            let key = varint(buf)?;
            match (key >> 3, key & 7) {
                (t, 4) if t == tag => break,
                (t, w) => skip_field(buf, t, w, depth + 1)?,
            }
        },
        _ => return None,
    }
    Some(())
}

/// A protobuf varint (at most 10 bytes), advancing `buf` past it.
fn varint(buf: &mut &[u8]) -> Option<u64> {
    let mut value = 0u64;
    for (i, &b) in buf.iter().take(10).enumerate() {
        value |= u64::from(b & 0x7f) << (7 * i);
        if b < 0x80 {
            *buf = &buf[i + 1..];
            return Some(value);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost_types::{DescriptorProto, FileDescriptorSet};

    /// The message `full_name` (`package.Message`) of a descriptor set.
    fn message(set: &[u8], full_name: &str) -> Option<DescriptorProto> {
        let set = FileDescriptorSet::decode(set).expect("a descriptor set");
        set.file.into_iter().find_map(|f| {
            let prefix = format!("{}.", f.package());
            let name = full_name.strip_prefix(&prefix)?;
            f.message_type.into_iter().find(|m| m.name() == name)
        })
    }

    #[test]
    fn every_logged_type_names_a_message_of_the_stored_descriptor() {
        let names = [
            CanFrameRecord::NAME,
            BusErrorRecord::NAME,
            EventRecord::NAME,
            CycleRecord::NAME,
            TruthRecord::NAME,
        ];
        for name in names {
            assert!(
                message(FILE_DESCRIPTOR_SET, name).is_some(),
                "{name} is not in the descriptor set logs store"
            );
        }
        // The set stores one file, the logged one: the views are not in it.
        let set = FileDescriptorSet::decode(FILE_DESCRIPTOR_SET).unwrap();
        assert_eq!(set.file.len(), 1);
        assert_eq!(set.file[0].message_type.len(), names.len());
    }

    #[test]
    fn the_metrics_view_declares_fields_of_the_cycle_record_as_they_are() {
        let full = message(FILE_DESCRIPTOR_SET, CycleRecord::NAME).unwrap();
        let view = message(
            VIEWS_DESCRIPTOR_SET,
            "pantograph.views.ControllerCycleMetrics",
        )
        .unwrap();
        assert!(!view.field.is_empty());
        for v in &view.field {
            let f = full
                .field
                .iter()
                .find(|f| f.name() == v.name())
                .unwrap_or_else(|| panic!("{} is not a field of {}", v.name(), CycleRecord::NAME));
            assert_eq!(
                (v.number(), v.r#type(), v.label()),
                (f.number(), f.r#type(), f.label()),
                "field {}",
                v.name()
            );
        }
    }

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
            frames_sent: 12,
            frames_received: 13,
            feedback_missing: 14,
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
