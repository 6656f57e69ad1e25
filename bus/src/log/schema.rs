//! Protobuf schemas of the log channels. The Rust structs are prost messages; their descriptors
//! are built here by hand (no protoc needed) and a test decodes them with the official Python
//! MCAP reader, which only knows the descriptor, so the two are held equal.

use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

/// A message type that can be logged: its full protobuf name and its descriptor.
pub trait LogSchema: Message + Default {
    /// Fully qualified protobuf name, e.g. `pantograph.CanFrame`.
    const NAME: &'static str;
    /// The message's fields, in protobuf terms.
    fn fields() -> Vec<FieldDescriptorProto>;

    /// The schema data MCAP stores: a `FileDescriptorSet` holding this one message.
    fn file_descriptor_set() -> Vec<u8> {
        let (package, name) = Self::NAME.rsplit_once('.').expect("qualified name");
        let file = FileDescriptorProto {
            name: Some(format!("{}.proto", Self::NAME.replace('.', "/"))),
            package: Some(package.to_owned()),
            message_type: vec![DescriptorProto {
                name: Some(name.to_owned()),
                field: Self::fields(),
                ..Default::default()
            }],
            syntax: Some("proto3".to_owned()),
            ..Default::default()
        };
        FileDescriptorSet { file: vec![file] }.encode_to_vec()
    }
}

/// Scalar kinds used by the schemas.
#[derive(Debug, Clone, Copy)]
pub enum Kind {
    U64,
    U32,
    I32,
    I64,
    Bool,
    Double,
    String,
    Bytes,
}

/// One field: `repeated` for per-axis arrays (packed, as proto3 does by default).
pub fn field(name: &str, number: i32, kind: Kind, repeated: bool) -> FieldDescriptorProto {
    let ty = match kind {
        Kind::U64 => Type::Uint64,
        Kind::U32 => Type::Uint32,
        Kind::I32 => Type::Int32,
        Kind::I64 => Type::Int64,
        Kind::Bool => Type::Bool,
        Kind::Double => Type::Double,
        Kind::String => Type::String,
        Kind::Bytes => Type::Bytes,
    };
    FieldDescriptorProto {
        name: Some(name.to_owned()),
        number: Some(number),
        label: Some(if repeated {
            Label::Repeated
        } else {
            Label::Optional
        } as i32),
        r#type: Some(ty as i32),
        json_name: Some(name.to_owned()),
        ..Default::default()
    }
}

/// A raw CAN frame as sent or received by one node.
#[derive(Clone, PartialEq, Message)]
pub struct CanFrameRecord {
    /// Wall-clock time of the send, or the receive timestamp, ns since the epoch.
    #[prost(uint64, tag = "1")]
    pub timestamp_ns: u64,
    #[prost(uint32, tag = "2")]
    pub id: u32,
    #[prost(bytes = "vec", tag = "3")]
    pub data: Vec<u8>,
    /// True for a frame this node sent, false for one it received.
    #[prost(bool, tag = "4")]
    pub transmitted: bool,
}

impl LogSchema for CanFrameRecord {
    const NAME: &'static str = "pantograph.CanFrame";
    fn fields() -> Vec<FieldDescriptorProto> {
        vec![
            field("timestamp_ns", 1, Kind::U64, false),
            field("id", 2, Kind::U32, false),
            field("data", 3, Kind::Bytes, false),
            field("transmitted", 4, Kind::Bool, false),
        ]
    }
}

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

/// A CAN error frame.
#[derive(Clone, PartialEq, Message)]
pub struct BusErrorRecord {
    #[prost(uint64, tag = "1")]
    pub timestamp_ns: u64,
    #[prost(uint32, tag = "2")]
    pub class: u32,
    #[prost(string, tag = "3")]
    pub description: String,
}

impl LogSchema for BusErrorRecord {
    const NAME: &'static str = "pantograph.BusError";
    fn fields() -> Vec<FieldDescriptorProto> {
        vec![
            field("timestamp_ns", 1, Kind::U64, false),
            field("class", 2, Kind::U32, false),
            field("description", 3, Kind::String, false),
        ]
    }
}

/// A safety or lifecycle event: watchdog trip, e-stop, fault, start, stop.
#[derive(Clone, PartialEq, Message)]
pub struct EventRecord {
    #[prost(uint64, tag = "1")]
    pub timestamp_ns: u64,
    /// Simulated or loop time of the event, seconds since the run started.
    #[prost(double, tag = "2")]
    pub time_s: f64,
    /// Short machine-readable name, e.g. `watchdog_tripped`.
    #[prost(string, tag = "3")]
    pub kind: String,
    #[prost(string, tag = "4")]
    pub detail: String,
}

impl LogSchema for EventRecord {
    const NAME: &'static str = "pantograph.Event";
    fn fields() -> Vec<FieldDescriptorProto> {
        vec![
            field("timestamp_ns", 1, Kind::U64, false),
            field("time_s", 2, Kind::Double, false),
            field("kind", 3, Kind::String, false),
            field("detail", 4, Kind::String, false),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn descriptor_names_the_message() {
        let set =
            FileDescriptorSet::decode(CanFrameRecord::file_descriptor_set().as_slice()).unwrap();
        assert_eq!(set.file[0].package.as_deref(), Some("pantograph"));
        assert_eq!(
            set.file[0].message_type[0].name.as_deref(),
            Some("CanFrame")
        );
        assert_eq!(set.file[0].message_type[0].field.len(), 4);
    }
}
