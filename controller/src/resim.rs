//! Re-simulation, sans-IO: the frames of a controller log, in the order the controller saw
//! them, go through a fresh [`ControllerNode`]; every command frame it sends must equal the
//! logged one byte for byte (volts, enable, alive counter and CRC). The node is the one that
//! ran: start-up, feedback matching, heartbeats, DAQ faults and e-stops, stops and the finish
//! are decided by the same code, over the same DAQ profile.
//!
//! The log gives the decisions that hung on the wall clock (a measurement that came too late
//! is logged after the command sent without it), so the clock passed to the node is the log's
//! order: a logged SYNC means the node's next SYNC is due, a logged command before the node
//! computed means the measurement's wait ran out. The e-stops are compared too; an operator's
//! (a signal) ends the comparison, since nothing in the frames foretells it. Gains changed
//! while the run went (its `gain_changed` events) are handed to the node before the SYNC of
//! the cycle they applied from, as the running node had them. The slots a real-time run
//! skipped after a stall (its `cycles_skipped` events) are skipped at the same cycles: the
//! node here never decides a skip from the log's clock, which is not the one the run read.

use crate::config::ControllerConfig;
use crate::daq::{DaqProfile, NativeProfile, SentKind};
use crate::edge::{self, Edge, SendFailure};
use crate::error::ConfigError;
use crate::gain_change::GainChange;
use crate::node::{ControllerNode, Effects, NodeEvent, Wake};
use crate::record::CycleRecord;
use crate::schedule::{OverrunPolicy, Skip};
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
    /// A command that differs, pending the next logged frame.
    mismatch: Option<Verdict>,
    /// The logged run was stopped by its operator: nothing after is compared.
    interrupted: bool,
    /// The node was started, at the first logged frame's time (a profile's start-up time-outs
    /// count from there).
    started: bool,
    verdict: Option<Verdict>,
    /// The logged gain changes not yet applied, in cycle order.
    gain_changes: VecDeque<GainChange>,
    /// The logged skips not yet applied, in cycle order.
    skips: VecDeque<Skip>,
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
        // Skips come from the log (`with_skips`), never from this clock.
        node.set_overrun(OverrunPolicy::CatchUp);
        Ok(Self {
            node,
            fx: Effects::default(),
            sent: VecDeque::new(),
            commands: 0,
            now_ns: 0,
            mismatch: None,
            interrupted: false,
            started: false,
            verdict: None,
            gain_changes: VecDeque::new(),
            skips: VecDeque::new(),
        })
    }

    /// The slots the logged run skipped after stalls (its `cycles_skipped` events), to skip
    /// at the same cycles.
    pub fn with_skips(mut self, mut skips: Vec<Skip>) -> Self {
        skips.sort_by_key(|s| s.from);
        self.skips = skips.into();
        self
    }

    /// Skip where the logged run skipped: once the node is between the cycle before a skip
    /// and the next, before whatever the controller sent next.
    fn apply_skips(&mut self) {
        while let Some(s) = self.skips.front().copied() {
            if s.from > self.node.cycle() {
                break;
            }
            if s.from == self.node.cycle() && !matches!(self.node.wake(), Wake::Sleep { .. }) {
                // Not between cycles yet (a skip from cycle 0 while the DAQ is still being
                // enabled): it applies at a later frame.
                break;
            }
            self.skips.pop_front();
            if s.from == self.node.cycle() {
                self.node.skip_to(s.resumed_at(), &mut self.fx);
                self.collect();
            }
        }
    }

    /// The gain changes the logged run applied (its `gain_changed` events), to apply at the
    /// same cycles.
    pub fn with_gain_changes(mut self, mut changes: Vec<GainChange>) -> Self {
        changes.sort_by_key(|c| c.cycle);
        self.gain_changes = changes.into();
        self
    }

    /// Hand the node the changes that applied from its next cycle. One the node refuses is
    /// left out: the commands then show it.
    fn apply_gain_changes(&mut self) {
        let cycle = self.node.cycle();
        while let Some(c) = self.gain_changes.front() {
            if c.cycle > cycle {
                break;
            }
            let c = self.gain_changes.pop_front().expect("a front");
            if c.cycle == cycle {
                let _ = self.node.set_gain(&c.name, c.value);
            }
        }
    }

    /// Whether the comparison is over (a divergence was found, or the logged run was
    /// interrupted by its operator).
    fn done(&self) -> bool {
        self.verdict.is_some() || self.interrupted
    }

    /// The next logged frame: `transmitted` by the controller, or received by it, at
    /// `timestamp_ns` (any clock that does not go back).
    pub fn frame(&mut self, timestamp_ns: u64, transmitted: bool, frame: &CanFrame) {
        if self.done() {
            return;
        }
        self.now_ns = self.now_ns.max(timestamp_ns);
        if !std::mem::replace(&mut self.started, true) {
            self.node.start(self.now_ns, &mut self.fx);
            self.collect();
        }
        if !transmitted {
            self.settle();
            self.node.on_frame(self.now_ns, frame, &mut self.fx);
            self.collect();
            return;
        }
        let kind = self.node.profile().sent_kind(frame);
        if kind == (SentKind::EStop { operator: true }) {
            // An operator's stop (a signal), which nothing in the frames foretells; a zero
            // command that differed just before it was its first half.
            self.mismatch = None;
            self.interrupted = true;
            return;
        }
        self.settle();
        self.apply_skips();
        match kind {
            SentKind::Sync => {
                // The logged controller sent its next SYNC: it is due for the node too.
                if let Wake::Sleep { until_ns } = self.node.wake() {
                    self.apply_gain_changes();
                    self.now_ns = self.now_ns.max(until_ns);
                    self.node.on_time(self.now_ns, &mut self.fx);
                    self.collect();
                }
            }
            SentKind::Step => {
                // The logged controller took a step toward ready on its own clock: its
                // answers came first (in lock-step they must), so it is due for the node too.
                if let Wake::Listen { until_ns } | Wake::Sleep { until_ns } = self.node.wake() {
                    self.now_ns = self.now_ns.max(until_ns);
                    self.node.on_time(self.now_ns, &mut self.fx);
                    self.collect();
                }
            }
            SentKind::Command | SentKind::EStop { .. } => {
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
                    // Decided at the next logged frame: an operator's e-stop may explain it.
                    Some((k, mine)) => {
                        self.mismatch = Some(Verdict::Diverged {
                            cycle: k,
                            logged: *frame,
                            resimulated: Some(mine),
                        })
                    }
                    None => {
                        self.mismatch = Some(Verdict::Diverged {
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

    /// A mismatch that the next frame did not explain is the verdict.
    fn settle(&mut self) {
        if let Some(v) = self.mismatch.take() {
            self.verdict = Some(v);
        }
    }

    /// Take the node's command frames; complete a computed cycle as sent, at the log's time.
    fn collect(&mut self) {
        let mut edge = Collect {
            sent: &mut self.sent,
            now_ns: self.now_ns,
        };
        let Ok(()) = edge::deliver(&mut self.node, &mut self.fx, &mut edge);
        let profile = self.node.profile();
        self.sent.retain(|(_, f)| {
            matches!(
                profile.sent_kind(f),
                SentKind::Command | SentKind::EStop { .. }
            )
        });
    }

    /// The verdict once the log is read: commands the node sent beyond the log's end are not
    /// held against it (a log cut short by a kill).
    pub fn finish(mut self) -> Verdict {
        self.settle();
        match self.verdict {
            Some(v) => v,
            None => Verdict::Identical {
                cycles: self.node.summary().cycles,
                commands: self.commands,
            },
        }
    }
}

/// The re-simulation's edge: frames are kept (the caller keeps the commands) to compare with
/// the log's, at the log's clock; events and records go nowhere.
struct Collect<'a> {
    sent: &'a mut VecDeque<(u64, CanFrame)>,
    now_ns: u64,
}

impl Edge for Collect<'_> {
    type Error = std::convert::Infallible;

    fn now_ns(&mut self) -> u64 {
        self.now_ns
    }

    fn send(&mut self, frame: &CanFrame, cycle: u64) -> Result<(), SendFailure<Self::Error>> {
        self.sent.push_back((cycle, *frame));
        Ok(())
    }

    fn event(&mut self, _: &NodeEvent) {}

    fn cycle(&mut self, _: &CycleRecord) {}
}
