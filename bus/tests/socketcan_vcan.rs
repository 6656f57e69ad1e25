//! SocketCAN on real vcan: ignored by a plain `cargo test`; `run-tests.sh` runs them on an
//! interface of their own (inside the UML guest where the kernel has no CAN), named by
//! PANTOGRAPH_TEST_BUS=socketcan:IFACE. By hand:
//! `./vcan-setup.sh --uml -- env PANTOGRAPH_TEST_BUS=socketcan:vcan0 cargo test -p bus --test socketcan_vcan -- --include-ignored`.

mod common;

use bus::socketcan::SocketCanBus;
use bus::{BusError, BusEvent, CanBus};
use common::*;
use protocol::CanFrame;
use std::time::Duration;

fn open(iface: &str, ids: &[u16]) -> SocketCanBus {
    SocketCanBus::open(iface, ids).unwrap()
}

fn frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).unwrap()
}

fn poll(bus: &mut SocketCanBus) -> Option<CanFrame> {
    next_frame(bus, Duration::from_millis(100))
}

#[test]
#[ignore = "needs real vcan: run-tests.sh runs it on an interface of its own"]
fn two_processes_exchange_protocol_frames_over_vcan() {
    let Some(iface) = testkit::vcan_under_test() else {
        return;
    };
    let mut bus = open(&iface, &protocol::id::ALL);
    let mut child = spawn_responder(&format!("socketcan:{iface}"), 300);
    assert_eq!(exchange_with_responder(&mut bus, 300), 300);
    assert!(child.wait().unwrap().success());
}

#[test]
#[ignore = "needs real vcan: run-tests.sh runs it on an interface of its own"]
fn loopback_on_own_messages_off_by_default() {
    let Some(iface) = testkit::vcan_under_test() else {
        return;
    };
    let mut a = open(&iface, &[0x111]);
    let mut b = open(&iface, &[0x111]);
    a.send(&frame(0x111, &[1])).unwrap();
    assert_eq!(
        poll(&mut b),
        Some(frame(0x111, &[1])),
        "loopback: another socket sees it"
    );
    assert_eq!(poll(&mut a), None, "own messages are off by default");
    a.set_recv_own_msgs(true).unwrap();
    a.send(&frame(0x111, &[2])).unwrap();
    assert_eq!(
        poll(&mut a),
        Some(frame(0x111, &[2])),
        "own messages when asked for"
    );
    assert_eq!(poll(&mut b), Some(frame(0x111, &[2])));
    a.set_loopback(false).unwrap();
    a.send(&frame(0x111, &[3])).unwrap();
    assert_eq!(
        poll(&mut b),
        None,
        "with loopback off no local socket sees it"
    );
}

#[test]
#[ignore = "needs real vcan: run-tests.sh runs it on an interface of its own"]
fn filters_keep_foreign_ids_out() {
    let Some(iface) = testkit::vcan_under_test() else {
        return;
    };
    let mut a = open(&iface, &[]);
    let mut b = open(&iface, &[0x090, 0x190]);
    for id in [0x123, 0x090, 0x091, 0x7FF, 0x190] {
        a.send(&frame(id, &[0xAA])).unwrap();
    }
    assert_eq!(poll(&mut b).map(|f| f.id()), Some(0x090));
    assert_eq!(poll(&mut b).map(|f| f.id()), Some(0x190));
    assert_eq!(poll(&mut b), None);
}

#[test]
#[ignore = "needs real vcan: run-tests.sh runs it on an interface of its own"]
fn error_frames_arrive_as_typed_events() {
    let Some(iface) = testkit::vcan_under_test() else {
        return;
    };
    use socketcan::{CanErrorFrame, Socket};
    let mut b = open(&iface, &[0x0F0]);
    // vcan has no controller to raise errors: inject one the way a driver reports it
    // (CAN_ERR_FLAG | CAN_ERR_BUSOFF).
    let raw = socketcan::CanSocket::open(&iface).unwrap();
    let err = CanErrorFrame::new_error(0x040, &[0; 8]).unwrap();
    raw.write_frame(&socketcan::CanFrame::Error(err)).unwrap();
    match b.recv(Some(Duration::from_secs(1))).unwrap() {
        Some(BusEvent::Error(e)) => {
            assert_eq!(e.class & 0x040, 0x040, "bus-off class bit");
            assert_eq!(e.classes(), [bus::can_error::ErrorClass::BusOff]);
            assert!(!e.description.is_empty());
        }
        other => panic!("expected an error event, got {other:?}"),
    }
    // error.h's layout through a real socket: controller error-passive on TX (data[1] 0x20)
    // with the counters (TX 128, RX 5 in data[6], data[7]).
    let mut data = [0u8; 8];
    data[1] = 0x20;
    data[6] = 128;
    data[7] = 5;
    let injector = open(&iface, &[]);
    injector.send_error_frame(0x004 | 0x200, &data).unwrap();
    match b.recv(Some(Duration::from_secs(1))).unwrap() {
        Some(BusEvent::Error(e)) => {
            assert_eq!(e.data, data);
            assert_eq!(e.classes(), [bus::can_error::ErrorClass::ErrorPassive]);
            assert_eq!(bus::can_error::counters(e.class, &e.data), Some((128, 5)));
        }
        other => panic!("expected an error event, got {other:?}"),
    }
}

#[test]
#[ignore = "needs real vcan: run-tests.sh runs it on an interface of its own"]
fn kernel_timestamps_are_monotonic_and_bracketed() {
    let Some(iface) = testkit::vcan_under_test() else {
        return;
    };
    let mut a = open(&iface, &[]);
    let mut b = open(&iface, &[0x222]);
    assert!(b.kernel_timestamps());
    let before = bus::clock::wall_ns();
    let mut last = 0;
    for k in 0..500u16 {
        a.send(&frame(0x222, &k.to_le_bytes())).unwrap();
        let Some(BusEvent::Frame(f)) = b.recv(Some(Duration::from_secs(1))).unwrap() else {
            panic!("frame {k} missing");
        };
        assert!(f.timestamp_ns >= last, "timestamp went back at frame {k}");
        last = f.timestamp_ns;
    }
    let after = bus::clock::wall_ns();
    assert!(
        last >= before && last <= after,
        "timestamps outside the test's own span"
    );
}

#[test]
#[ignore = "needs real vcan: run-tests.sh runs it on an interface of its own"]
fn a_full_transmit_queue_is_retried_and_counted_never_silent() {
    if testkit::vcan_under_test().is_none() {
        return;
    }
    // A private interface behind a tiny token-bucket queue, so the queue really fills.
    let iface = "vcantxq";
    let sh = |cmd: &str| {
        let ok = std::process::Command::new("sh")
            .args(["-c", cmd])
            .status()
            .unwrap()
            .success();
        assert!(
            ok,
            "`{cmd}` failed (root and tc are needed: run in the UML guest)"
        );
    };
    let _ = std::process::Command::new("ip")
        .args(["link", "del", iface])
        .stderr(std::process::Stdio::null())
        .status();
    sh(&format!(
        "ip link add dev {iface} type vcan && ip link set {iface} up"
    ));
    sh(&format!(
        "tc qdisc add dev {iface} root tbf rate 64kbit burst 1600 limit 64"
    ));
    let mut a = SocketCanBus::open(iface, &[]).unwrap();
    const N: u64 = 400;
    let (mut ok, mut full) = (0u64, 0u64);
    for k in 0..N {
        match a.send(&frame(0x333, &k.to_le_bytes())) {
            Ok(()) => ok += 1,
            Err(BusError::TxQueueFull { attempts, .. }) => {
                assert_eq!(attempts, bus::socketcan::TX_ATTEMPTS);
                full += 1;
            }
            Err(e) => panic!("unexpected error {e}"),
        }
    }
    let stats = a.tx_stats();
    println!(
        "{N} frames into a 64 kbit/s queue: {ok} sent, {full} refused, {} retries",
        stats.retries
    );
    let _ = std::process::Command::new("ip")
        .args(["link", "del", iface])
        .stderr(std::process::Stdio::null())
        .status();
    assert!(
        stats.retries > 0,
        "the queue never filled: the test proves nothing"
    );
    assert_eq!(stats.sent, ok);
    assert_eq!(stats.dropped, full);
    assert_eq!(ok + full, N, "every frame either went out or was reported");
}
