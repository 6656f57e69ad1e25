//! Property tests of the codec: every message round-trips, and decoding arbitrary frames never
//! panics.

use proptest::prelude::*;
use protocol::messages::*;
use protocol::{decode, encode, CanFrame, Receiver, SkipPolicy};

fn node() -> impl Strategy<Value = NodeId> {
    prop_oneof![Just(NodeId::Controller), Just(NodeId::Daq)]
}

fn message() -> impl Strategy<Value = Message> {
    let estop = (any::<u8>(), 1u8..=7).prop_map(|(source, r)| {
        Message::EStop(EStop {
            source,
            reason: EStopReason::from_raw(r).unwrap(),
        })
    });
    let sync = any::<u16>().prop_map(|cycle| Message::Sync(Sync { cycle }));
    let command = (any::<bool>(), any::<[i16; 2]>())
        .prop_map(|(enable, millivolts)| Message::Command(Command { enable, millivolts }));
    let feedback =
        (any::<u8>(), any::<[i16; 2]>(), any::<[bool; 4]>()).prop_map(|(sync_echo, counts, b)| {
            Message::Feedback(Feedback {
                sync_echo,
                counts,
                status: FeedbackStatus {
                    at_stop: [b[0], b[1]],
                    saturating: b[2],
                    output_disabled: b[3],
                },
            })
        });
    let control = (0u8..=2, any::<u16>()).prop_map(|(r, watchdog_ms)| {
        Message::NodeControl(NodeControl {
            request: ControlRequest::from_raw(r).unwrap(),
            watchdog_ms,
        })
    });
    let heartbeat = (
        node(),
        0u8..=3,
        any::<[bool; 9]>(),
        any::<u8>(),
        any::<u8>(),
    )
        .prop_map(|(node, s, b, rejected_frames, protocol_version)| {
            Message::Heartbeat(Heartbeat {
                node,
                state: NodeState::from_raw(s).unwrap(),
                faults: FaultBits {
                    watchdog_tripped: b[0],
                    estop_latched: b[1],
                    saturating: b[2],
                    at_stop: [b[3], b[4]],
                    crc_errors_seen: b[5],
                    counter_errors_seen: b[6],
                    encoder_range: b[7],
                },
                rejected_frames,
                protocol_version,
            })
        });
    prop_oneof![estop, sync, command, feedback, control, heartbeat]
}

proptest! {
    #[test]
    fn every_message_round_trips(msg in message(), alive in 0u8..16) {
        let frame = encode(&msg, alive);
        prop_assert_eq!(frame.id(), msg.id());
        prop_assert_eq!(frame.len(), spec_of(msg.id()).unwrap().len);
        let decoded = decode(&frame).unwrap();
        prop_assert_eq!(decoded.message, msg);
        prop_assert_eq!(decoded.alive, alive);
    }

    #[test]
    fn any_single_bit_flip_is_caught(msg in message(), alive in 0u8..16, bit in 0usize..64) {
        let mut frame = encode(&msg, alive);
        let bit = bit % (frame.len() * 8);
        frame.data_mut()[bit / 8] ^= 1 << (bit % 8);
        // A CRC-8 detects every single-bit error.
        prop_assert!(decode(&frame).is_err());
    }

    #[test]
    fn decoding_arbitrary_frames_never_panics(
        id in 0u16..=0x7FF,
        payload in proptest::collection::vec(any::<u8>(), 0..=8),
    ) {
        let frame = CanFrame::new(id, &payload).unwrap();
        let _ = decode(&frame);
        let mut rx = Receiver::new(SkipPolicy::AcceptAndCount);
        let _ = rx.accept(&frame);
        let _ = rx.accept(&frame);
    }
}
