#![allow(dead_code)]
//! The test bench of the node's tests: the controller node and the emulator node handing each
//! other their frames in one thread, on a clock that is a value, every frame kept in the order
//! the controller saw it, as a log has them. In lock-step the emulator answers each frame at
//! once on its own clock; in real time it shares the bench's clock and its own deadlines (its
//! heartbeat) come first. One stall and one gain change can be scripted.

use controller::config::ControllerConfig;
use controller::daq::{DaqProfile, NativeProfile};
use controller::edge::{self, Edge, Input, LoopEdge, SendFailure};
use controller::node::{Effects, NodeEvent, Outcome, RunSummary, Wake};
use controller::record::CycleRecord;
use controller::ControllerNode;
use plant_emulator::peer::InstantPeer;
use plant_emulator::plant::ServoPlant;
use plant_emulator::profile::NativeWire;
use plant_emulator::{EmulatorConfig, EmulatorNode, Mode};
use protocol::{decode, CanFrame, Message};

/// What a run leaves: the controller's frames in order (time, sent, frame), its records, its
/// events (kind, detail), its summary and how it ended.
#[derive(Debug)]
pub struct Run {
    pub frames: Vec<(u64, bool, CanFrame)>,
    pub records: Vec<CycleRecord>,
    pub events: Vec<(&'static str, String)>,
    pub summary: RunSummary,
    pub outcome: Option<Outcome>,
}

impl Run {
    /// The SYNCs sent: (time, cycle on the wire).
    pub fn syncs(&self) -> Vec<(u64, u16)> {
        self.frames
            .iter()
            .filter(|(_, sent, _)| *sent)
            .filter_map(|(t, _, f)| match decode(f).ok()?.message {
                Message::Sync(s) => Some((*t, s.cycle)),
                _ => None,
            })
            .collect()
    }

    /// The events of one kind, their details.
    pub fn details(&self, kind: &str) -> Vec<&str> {
        self.events
            .iter()
            .filter(|(k, _)| *k == kind)
            .map(|(_, d)| d.as_str())
            .collect()
    }
}

/// What a run scripts besides its configuration.
#[derive(Debug, Default, Clone, Copy)]
pub struct Script {
    /// Before slot `.0`'s SYNC, wake `.1` ns late; once.
    pub stall: Option<(u64, u64)>,
    /// Set gain `.1` to `.2` once cycle `.0` has been sent.
    pub change: Option<(u64, &'static str, f64)>,
}

struct Bench {
    peer: InstantPeer<ServoPlant, NativeWire>,
    now: u64,
    out: Run,
    script: Script,
    /// The cycle the node is in, as its last frame or record said.
    cycle: u64,
}

impl Edge for Bench {
    type Error = std::convert::Infallible;

    fn now_ns(&mut self) -> u64 {
        self.now
    }

    fn send(&mut self, f: &CanFrame, cycle: u64) -> Result<(), SendFailure<Self::Error>> {
        self.cycle = cycle;
        self.out.frames.push((self.now, true, *f));
        self.peer.deliver(f, self.now);
        Ok(())
    }

    fn event(&mut self, e: &NodeEvent) {
        self.out.events.push((e.kind, e.detail.clone()));
    }

    fn cycle(&mut self, record: &CycleRecord) {
        self.cycle = record.cycle + 1;
        self.out.records.push(record.clone());
    }
}

impl LoopEdge for Bench {
    fn wait(&mut self, wake: Wake) -> Result<Option<Input>, Self::Error> {
        let _ = self.peer.daq_mut().drain_events();
        loop {
            if let Some(frame) = self.peer.take() {
                self.out.frames.push((self.now, false, frame));
                return Ok(Some(Input::Frame {
                    now_ns: self.now,
                    frame,
                }));
            }
            let (Wake::Sleep { until_ns } | Wake::Listen { until_ns }) = wake else {
                return Ok(None);
            };
            if matches!(wake, Wake::Sleep { .. })
                && self.script.stall.is_some_and(|s| s.0 == self.cycle)
            {
                let late = self.script.stall.take().expect("a stall").1;
                self.now = self.now.max(until_ns + late);
                return Ok(Some(Input::Time { now_ns: self.now }));
            }
            // In real time the emulator's own deadlines (its heartbeat) come first.
            self.now = self.peer.next_stop_ns(self.now, until_ns);
            self.peer.advance(self.now);
            if self.now >= until_ns {
                return Ok(Some(Input::Time { now_ns: self.now }));
            }
        }
    }

    fn between<P: DaqProfile>(
        &mut self,
        node: &mut ControllerNode<P>,
        _: &mut Effects,
    ) -> Result<(), Self::Error> {
        if let Some((at, name, value)) = self.script.change {
            if self.out.records.last().is_some_and(|r| r.cycle == at) {
                node.set_gain(name, value).expect("a valid change");
                self.script.change = None;
            }
        }
        Ok(())
    }
}

/// A run of `cfg` against an emulator in `emulator_mode`, with `script`.
pub fn run(cfg: &ControllerConfig, emulator_mode: Mode, script: Script) -> Run {
    let profile = NativeProfile::new();
    let heard = profile.receive_ids();
    let mut ctl = ControllerNode::new(cfg.clone(), profile).expect("a valid configuration");
    let emulator = EmulatorConfig {
        mode: emulator_mode,
        ..Default::default()
    };
    let emu = EmulatorNode::new(emulator.clone()).expect("the default emulator");
    let mut bench = Bench {
        peer: InstantPeer::new(emu, &emulator, heard),
        now: 0,
        out: Run {
            frames: vec![],
            records: vec![],
            events: vec![],
            summary: RunSummary::default(),
            outcome: None,
        },
        script,
        cycle: 0,
    };
    let Ok(()) = edge::drive(&mut ctl, &mut Effects::default(), &mut bench);
    let mut out = bench.out;
    out.summary = ctl.summary();
    out.outcome = ctl.outcome().cloned();
    out
}
