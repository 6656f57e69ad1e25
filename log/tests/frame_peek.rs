//! `CanFrameRecord::peek` reads the same ID, direction and payload length as prost's full
//! decode, for every record and for any bytes prost accepts.

use hil_log::{CanFrameRecord, FrameHeader};
use proptest::prelude::*;
use prost::Message;

fn header_of(r: &CanFrameRecord) -> FrameHeader {
    FrameHeader {
        id: r.id,
        transmitted: r.transmitted,
        len: r.data.len(),
    }
}

proptest! {
    #[test]
    fn peek_agrees_with_the_full_decode(
        timestamp_ns in any::<u64>(),
        id in any::<u32>(),
        data in proptest::collection::vec(any::<u8>(), 0..70),
        transmitted in any::<bool>(),
    ) {
        let r = CanFrameRecord { timestamp_ns, id, data, transmitted };
        prop_assert_eq!(CanFrameRecord::peek(&r.encode_to_vec()), Some(header_of(&r)));
    }

    #[test]
    fn any_bytes_prost_accepts_peek_reads_alike_and_nothing_panics(
        bytes in proptest::collection::vec(any::<u8>(), 0..40),
    ) {
        let peeked = CanFrameRecord::peek(&bytes);
        if let Ok(r) = CanFrameRecord::decode(bytes.as_slice()) {
            prop_assert_eq!(peeked, Some(header_of(&r)));
        }
    }
}

#[test]
fn unknown_fields_are_skipped_and_the_last_occurrence_wins() {
    let first = CanFrameRecord {
        timestamp_ns: 1,
        id: 0x100,
        data: vec![1, 2, 3],
        transmitted: true,
    };
    let second = CanFrameRecord {
        timestamp_ns: 2,
        id: 0x180,
        data: vec![9; 7],
        transmitted: false,
    };
    // Field 9 as a varint, field 10 as fixed64, field 11 length-delimited, field 12 fixed32.
    let mut bytes = vec![9 << 3, 0x96, 0x01, (10 << 3) | 1];
    bytes.extend([0u8; 8]);
    bytes.extend([(11 << 3) | 2, 2, 0xaa, 0xbb, (12 << 3) | 5, 1, 2, 3, 4]);
    bytes.extend(first.encode_to_vec());
    bytes.extend(second.encode_to_vec());
    // prost merges the two: the second's ID and payload, and `transmitted` stays true because
    // proto3 does not encode a false bool.
    let merged = CanFrameRecord::decode(bytes.as_slice()).unwrap();
    assert_eq!(
        CanFrameRecord::peek(&bytes),
        Some(FrameHeader {
            id: 0x180,
            transmitted: true,
            len: 7
        })
    );
    assert_eq!(CanFrameRecord::peek(&bytes), Some(header_of(&merged)));
    assert_eq!(
        CanFrameRecord::peek(&[0x10]),
        None,
        "a key without its value"
    );
}

#[test]
fn groups_are_skipped_as_prost_skips_them() {
    // Field 7 as a group holding a varint field 1, then the ID.
    let bytes = [(7 << 3) | 3, 1 << 3, 5, (7 << 3) | 4, 2 << 3, 0x42];
    let r = CanFrameRecord::decode(bytes.as_slice()).unwrap();
    assert_eq!(r.id, 0x42);
    assert_eq!(CanFrameRecord::peek(&bytes), Some(header_of(&r)));
    // An end-group key with no group open is an error for prost and for peek.
    let stray = [(7 << 3) | 4, 2 << 3, 0x42];
    assert!(CanFrameRecord::decode(stray.as_slice()).is_err());
    assert_eq!(CanFrameRecord::peek(&stray), None);
}
