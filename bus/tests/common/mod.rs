#![allow(dead_code)]

use bus::{BusEvent, CanBus};
use protocol::{encode, Message, Receiver, SkipPolicy, Sync};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
pub use testkit::{SpawnOwned, Spawned};

/// Start `hil-can respond` on `bus` as a separate process.
pub fn spawn_responder(bus: &str, count: u64) -> Spawned {
    Command::new(env!("CARGO_BIN_EXE_hil-can"))
        .args(["respond", "--bus", bus, "--count", &count.to_string()])
        .stdout(Stdio::null())
        .spawn_owned()
        .expect("start hil-can respond")
}

/// The next frame within `timeout`, skipping error events.
pub fn next_frame(bus: &mut dyn CanBus, timeout: Duration) -> Option<protocol::CanFrame> {
    let end = Instant::now() + timeout;
    loop {
        let left = end.saturating_duration_since(Instant::now());
        match bus.recv(Some(left)).unwrap() {
            Some(BusEvent::Frame(f)) => return Some(f.frame),
            Some(BusEvent::Error(_)) => continue,
            None => return None,
        }
    }
}

/// Lock-step exchange with a responder process: wait for its heartbeat, then `cycles` times
/// send SYNC(k) and expect FEEDBACK echoing k with counts (k, -k). Returns the cycles done.
pub fn exchange_with_responder(bus: &mut dyn CanBus, cycles: u16) -> u16 {
    let mut rx = Receiver::new(SkipPolicy::Reject);
    // The responder announces itself until it gets a SYNC.
    let hello = Instant::now();
    loop {
        assert!(
            hello.elapsed() < Duration::from_secs(10),
            "responder never announced itself"
        );
        if let Some(f) = next_frame(bus, Duration::from_millis(100)) {
            if let Ok(a) = rx.accept(&f) {
                if matches!(a.message, Message::Heartbeat(_)) {
                    break;
                }
            }
        }
    }
    for k in 0..cycles {
        bus.send(&encode(&Message::Sync(Sync { cycle: k }), k as u8))
            .unwrap();
        loop {
            let f = next_frame(bus, Duration::from_secs(5))
                .unwrap_or_else(|| panic!("no feedback for SYNC {k}"));
            match rx.accept(&f) {
                Ok(a) => match a.message {
                    Message::Feedback(fb) => {
                        assert_eq!(fb.sync_echo, k as u8, "echo of SYNC {k}");
                        assert_eq!(fb.counts, [k as i16, (k as i16).wrapping_neg()]);
                        break;
                    }
                    // Late hellos from before our first SYNC.
                    Message::Heartbeat(_) => continue,
                    other => panic!("unexpected {other:?}"),
                },
                Err(e) => panic!("cycle {k}: rejected {e}"),
            }
        }
    }
    cycles
}
