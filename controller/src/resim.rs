//! Re-simulation, sans-IO: the frames of a controller log, in the order the controller saw
//! them, go through a fresh [`ControllerNode`]; every command frame it sends must equal the
//! logged one byte for byte (volts, enable, alive counter and CRC). The node is the one that
//! ran: start-up, feedback matching, heartbeats, DAQ faults and e-stops, stops and the finish
//! are decided by the same code, over the same DAQ profile.
//!
//! The log gives the decisions that hung on the wall clock (a measurement that came too late
//! is logged after the command sent without it), so the clock passed to the node is the log's
//! order: a logged SYNC means the node's next SYNC is due, a logged command before the node
//! computed means the measurement's wait ran out.

use crate::config::ControllerConfig;
use crate::daq::{DaqProfile, NativeProfile, SentKind};
use crate::error::ConfigError;
use crate::node::{ControllerNode, Effects, Wake};
use protocol::CanFrame;
use std::collections::VecDeque;

/// How a re-simulation went.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// Every logged command was reproduced.
    Identical { cycles: u64, commands: u64 },
    /// The first command frame that differs, in cycle `cycle`; none re-simulated: the node
    /// sent no command there.
    Diverged {
        cycle: u64,
        logged: CanFrame,
        resimulated: Option<CanFrame>,
    },
}

/// Feeds a logged run through a fresh node.
#[derive(Debug)]
pub struct Resimulator<P: DaqProfile = NativeProfile> {
    node: ControllerNode<P>,
    fx: Effects,
    /// Command frames the node sent that the log has not shown yet, with their cycle.
    sent: VecDeque<(u64, CanFrame)>,
    commands: u64,
    now_ns: u64,
    verdict: Option<Verdict>,
}

impl Resimulator<NativeProfile> {
    /// A re-simulation of a log of the native protocol.
    pub fn native(cfg: ControllerConfig) -> Result<Self, ConfigError> {
        Self::new(cfg, NativeProfile::new())
    }
}

impl<P: DaqProfile> Resimulator<P> {
    pub fn new(cfg: ControllerConfig, profile: P) -> Result<Self, ConfigError> {
        let mut node = ControllerNode::new(cfg, profile)?;
        let mut fx = Effects::default();
        node.start(0, &mut fx);
        let mut r = Self {
            node,
            fx,
            sent: VecDeque::new(),
            commands: 0,
            now_ns: 0,
            verdict: None,
        };
        r.collect();
        Ok(r)
    }

    /// Whether the comparison is over (a divergence was found).
    pub fn diverged(&self) -> bool {
        self.verdict.is_some()
    }

    /// The next logged frame: `transmitted` by the controller, or received by it, at
    /// `timestamp_ns` (any clock that does not go back).
    pub fn frame(&mut self, timestamp_ns: u64, transmitted: bool, frame: &CanFrame) {
        if self.verdict.is_some() {
            return;
        }
        self.now_ns = self.now_ns.max(timestamp_ns);
        if !transmitted {
            self.node.on_frame(self.now_ns, frame, &mut self.fx);
            self.collect();
            return;
        }
        match self.node.profile().sent_kind(frame) {
            SentKind::Sync => {
                // The logged controller sent its next SYNC: it is due for the node too.
                if let Wake::Sleep { until_ns } = self.node.wake() {
                    self.now_ns = self.now_ns.max(until_ns);
                    self.node.on_time(self.now_ns, &mut self.fx);
                    self.collect();
                }
            }
            SentKind::Command => {
                if self.sent.is_empty() {
                    // Sent without a measurement: the node's wait runs out too.
                    if let Wake::Listen { until_ns } = self.node.wake() {
                        self.now_ns = self.now_ns.max(until_ns);
                        self.node.on_time(self.now_ns, &mut self.fx);
                        self.collect();
                    }
                }
                let cycle = self.node.cycle();
                match self.sent.pop_front() {
                    Some((_, mine)) if mine == *frame => self.commands += 1,
                    Some((k, mine)) => {
                        self.verdict = Some(Verdict::Diverged {
                            cycle: k,
                            logged: *frame,
                            resimulated: Some(mine),
                        })
                    }
                    None => {
                        self.verdict = Some(Verdict::Diverged {
                            cycle,
                            logged: *frame,
                            resimulated: None,
                        })
                    }
                }
            }
            SentKind::Other => {}
        }
    }

    /// Take the node's command frames; complete a computed cycle as sent.
    fn collect(&mut self) {
        loop {
            let cycle = self.node.cycle();
            let profile = self.node.profile();
            for f in self.fx.frames.drain(..) {
                if profile.sent_kind(&f) == SentKind::Command {
                    self.sent.push_back((cycle, f));
                }
            }
            self.fx.events.clear();
            if !std::mem::take(&mut self.fx.cycle_done) {
                return;
            }
            self.node.cycle_sent(self.now_ns, &mut self.fx);
        }
    }

    /// The verdict once the log is read: commands the node sent beyond the log's end are not
    /// held against it (a log cut short by a kill).
    pub fn finish(self) -> Verdict {
        match self.verdict {
            Some(v) => v,
            None => Verdict::Identical {
                cycles: self.node.summary().cycles,
                commands: self.commands,
            },
        }
    }
}
