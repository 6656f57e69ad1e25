//! The user-space bus: broadcast semantics, peers dying and rejoining, lossless bursts, and two
//! processes exchanging the protocol's frames.

mod common;

use bus::local::{bus_dir, LocalBus};
use bus::{BusEvent, CanBus};
use common::*;
use protocol::CanFrame;
use std::time::Duration;

fn unique(name: &str) -> String {
    format!(
        "test-{name}-{}-{}",
        std::process::id(),
        bus::clock::monotonic_ns()
    )
}

fn frame(id: u16, byte: u8) -> CanFrame {
    CanFrame::new(id, &[byte]).unwrap()
}

fn poll(bus: &mut LocalBus) -> Option<CanFrame> {
    next_frame(bus, Duration::from_millis(20))
}

#[test]
fn broadcast_reaches_every_other_node_but_not_the_sender() {
    let name = unique("bcast");
    let mut a = LocalBus::join(&name).unwrap();
    let mut b = LocalBus::join(&name).unwrap();
    let mut c = LocalBus::join(&name).unwrap();
    a.send(&frame(0x10, 1)).unwrap();
    assert_eq!(poll(&mut b), Some(frame(0x10, 1)));
    assert_eq!(poll(&mut c), Some(frame(0x10, 1)));
    assert_eq!(poll(&mut a), None, "the sender must not hear itself");
    assert_eq!(a.peer_count(), 2);
}

#[test]
fn a_dead_node_is_dropped_and_a_rejoining_node_is_heard() {
    let name = unique("rejoin");
    let mut a = LocalBus::join(&name).unwrap();
    // A node in another process that dies without cleaning up (SIGKILL).
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_hil-can"))
        .args([
            "dump",
            "--bus",
            &format!("local:{name}"),
            "--count",
            "1000000",
        ])
        .stdout(std::process::Stdio::null())
        .spawn_owned()
        .unwrap();
    let dir = bus_dir(&name);
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while a.peer_count() < 1 {
        assert!(std::time::Instant::now() < deadline, "child never joined");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let files = || std::fs::read_dir(&dir).unwrap().count();
    assert_eq!(files(), 2, "the killed node's socket file is still there");
    a.send(&frame(0x20, 1)).unwrap();
    assert_eq!(a.peer_count(), 0, "the dead node was not dropped");
    assert_eq!(files(), 1);
    let mut b = LocalBus::join(&name).unwrap();
    a.send(&frame(0x20, 2)).unwrap();
    assert_eq!(poll(&mut b), Some(frame(0x20, 2)));
    assert_eq!(a.tx_stats().dropped, 0);
}

#[test]
fn an_unpaced_burst_arrives_complete_and_in_order() {
    const N: u32 = 100_000;
    let name = unique("burst");
    let mut rx = LocalBus::join(&name).unwrap();
    let mut tx = LocalBus::join(&name).unwrap();
    // What is tested is back-pressure, not the scheduler: a loaded machine may leave the
    // reader unscheduled for longer than the default 20 ms wait (then a drop is counted).
    tx.set_peer_wait(Duration::from_secs(5)).unwrap();
    let reader = std::thread::spawn(move || {
        let mut got = 0u32;
        while let Some(BusEvent::Frame(f)) = rx.recv(Some(Duration::from_secs(5))).unwrap() {
            let n = u32::from_le_bytes(f.frame.data()[..4].try_into().unwrap());
            assert_eq!(n, got, "frame out of order or missing");
            got += 1;
            if got == N {
                break;
            }
        }
        got
    });
    for n in 0..N {
        tx.send(&CanFrame::new(0x100, &n.to_le_bytes()).unwrap())
            .unwrap();
    }
    let got = reader.join().unwrap();
    let stats = tx.tx_stats();
    println!(
        "burst of {N}: received {got}, sender waited {} times, dropped {}",
        stats.retries, stats.dropped
    );
    assert_eq!(got, N);
    assert_eq!(stats.dropped, 0);
}

#[test]
fn two_processes_exchange_protocol_frames() {
    let name = unique("2proc");
    let spec = format!("local:{name}");
    let mut bus = LocalBus::join(&name).unwrap();
    let mut child = spawn_responder(&spec, 500);
    let done = exchange_with_responder(&mut bus, 500);
    assert!(child.wait().unwrap().success());
    assert_eq!(done, 500);
}
