//! The receiving rules (`protocol::Receiver`) over a sequence of arbitrary frames, checked
//! plainly or against "is this frame current", with sequence resets between them: every
//! frame is counted once, accepted or rejected by reason; what is accepted is what `decode`
//! makes of it; a decoding error is `decode`'s own; a replayed frame leaves the loss counts
//! as they were. (The receiver keeps no clock: there are no times to feed it.)
#![no_main]

use libfuzzer_sys::fuzz_target;
use pantograph_fuzz::Bytes;
use protocol::messages::{decode, id, Message};
use protocol::{Receiver, RxError, SkipPolicy};

fuzz_target!(|data: &[u8]| {
    let mut bytes = Bytes::new(data);
    let policy = match bytes.u8() {
        Some(b) if b & 1 == 1 => SkipPolicy::Reject,
        _ => SkipPolicy::AcceptAndCount,
    };
    let mut rx = Receiver::new(policy);
    let mut offered = 0u64;
    while let Some(op) = bytes.u8() {
        if op % 8 == 7 {
            match bytes.u16() {
                Some(i) if i & 0x8000 == 0 => rx.reset_sequence(i & 0x7FF),
                _ => rx.reset_sequences(),
            }
            continue;
        }
        let Some(frame) = bytes.frame() else { break };
        let lost_before = rx.stats().lost_total();
        let result = if op % 2 == 0 {
            rx.accept(&frame)
        } else {
            // Current: a SYNC or feedback whose cycle has the parity of the op's top bit.
            let parity = op >> 7;
            rx.accept_where(&frame, |m: &Message| match m {
                Message::Sync(s) => (s.cycle & 1) as u8 == parity,
                Message::Feedback(f) => f.sync_echo & 1 == parity,
                _ => true,
            })
        };
        offered += 1;
        let stats = rx.stats();
        assert_eq!(stats.accepted + stats.rejected_total(), offered);
        match (result, decode(&frame)) {
            (Ok(a), Ok(d)) => {
                assert_eq!((a.message, a.alive), (d.message, d.alive));
                assert!(a.lost_before < 16, "a 4-bit counter tells at most 15 lost");
            }
            (Err(RxError::Decode(e)), Err(d)) => assert_eq!(e, d),
            (Err(RxError::Decode(e)), Ok(_)) => panic!("{frame} decodes, yet refused: {e}"),
            (Err(RxError::Counter(e)), Ok(_)) => {
                assert_ne!(
                    frame.id(),
                    id::ESTOP,
                    "an e-stop refused for its counter: {e}"
                )
            }
            (Err(RxError::NotCurrent { reason, .. }), Ok(_)) => {
                if reason == "replayed" {
                    assert_eq!(
                        stats.lost_total(),
                        lost_before,
                        "a replay counted as a loss"
                    );
                }
            }
            (r, Err(d)) => panic!("{frame} does not decode ({d}), yet {r:?}"),
        }
    }
});
