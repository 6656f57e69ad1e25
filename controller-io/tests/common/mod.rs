#![allow(dead_code)]
//! A scripted DAQ on the in-process bus: answers SYNC and heartbeats like the real thing until
//! told to misbehave, and keeps every frame it heard.

use bus::inproc::InProcBus;
use bus::{BusEvent, CanBus};
use protocol::messages::{FeedbackStatus, PROTOCOL_VERSION};
use protocol::{
    decode, CanFrame, ControlRequest, FaultBits, Feedback, Heartbeat, Message, NodeId, NodeState,
};
use std::time::Duration;

#[derive(Clone, Copy, Default)]
pub struct Script {
    /// Stop answering SYNC from this cycle on.
    pub silent_from: Option<u16>,
    /// Stop sending heartbeats from this cycle on.
    pub no_heartbeat_from: Option<u16>,
    /// Report a tripped watchdog in the heartbeat from this cycle on.
    pub fault_from: Option<u16>,
    /// The encoder counts it reports at each cycle (default: at rest, 0).
    pub counts: Option<fn(u16) -> [i16; 2]>,
    /// At this cycle, send a copy of the feedback with one bit flipped first (a bad CRC).
    pub corrupt_at: Option<u16>,
    /// Report joint 2 against its hard stop in the heartbeat from this cycle on.
    pub at_stop_from: Option<u16>,
}

pub fn fake_daq(mut bus: InProcBus, script: Script) -> std::thread::JoinHandle<Vec<CanFrame>> {
    std::thread::spawn(move || {
        let mut heard = vec![];
        let mut tx = protocol::Sender::new();
        let mut state = NodeState::Ready;
        let hb = |state: NodeState, fault: bool, at_stop: bool| {
            Message::Heartbeat(Heartbeat {
                node: NodeId::Daq,
                state,
                faults: FaultBits {
                    watchdog_tripped: fault,
                    at_stop: [false, at_stop],
                    ..Default::default()
                },
                rejected_frames: 0,
                protocol_version: PROTOCOL_VERSION,
            })
        };
        let m = hb(state, false, false);
        bus.send(&tx.encode(&m)).unwrap();
        // Ends when the controller has been quiet for a second.
        while let Ok(Some(BusEvent::Frame(f))) = bus.recv(Some(Duration::from_secs(1))) {
            heard.push(f.frame);
            let Ok(d) = decode(&f.frame) else { continue };
            match d.message {
                Message::NodeControl(nc) if nc.request == ControlRequest::Enable => {
                    state = NodeState::Operational;
                    let m = hb(state, false, false);
                    bus.send(&tx.encode(&m)).unwrap();
                }
                Message::Sync(s) => {
                    let k = s.cycle;
                    if script.no_heartbeat_from.is_none_or(|c| k < c) && k % 100 == 0 {
                        let m = hb(
                            state,
                            script.fault_from.is_some_and(|c| k >= c),
                            script.at_stop_from.is_some_and(|c| k >= c),
                        );
                        bus.send(&tx.encode(&m)).unwrap();
                    }
                    if script.fault_from.is_some_and(|c| k == c) {
                        let m = hb(NodeState::Fault, true, false);
                        bus.send(&tx.encode(&m)).unwrap();
                    }
                    if script.silent_from.is_none_or(|c| k < c) {
                        let fb = Message::Feedback(Feedback {
                            sync_echo: k as u8,
                            counts: script.counts.map_or([0, 0], |f| f(k)),
                            status: FeedbackStatus::default(),
                        });
                        let frame = tx.encode(&fb);
                        if script.corrupt_at == Some(k) {
                            let mut bad = frame;
                            bad.data_mut()[3] ^= 0x10;
                            bus.send(&bad).unwrap();
                        }
                        bus.send(&frame).unwrap();
                    }
                }
                _ => {}
            }
        }
        heard
    })
}

/// The controller's last frames as the DAQ heard them, decoded.
pub fn tail(heard: &[CanFrame], n: usize) -> Vec<Message> {
    heard
        .iter()
        .rev()
        .take(n)
        .rev()
        .filter_map(|f| decode(f).ok().map(|d| d.message))
        .collect()
}
