//! The DAQ on the far side of a bus that delivers at once: the plant of an in-process run and
//! of the controller node's test bench. What the DAQ sends waits, in order, until the
//! controller takes it; the controller hears only the IDs its bus filter would let through.
//! In lock-step the DAQ keeps its heartbeats before the start and its silence trip
//! ([`LockstepWatch`]) on the caller's clock, as its process does on the wall clock.

use crate::config::{EmulatorConfig, Mode};
use crate::daq::DaqNode;
use crate::lockstep::LockstepWatch;
use crate::plant::Plant;
use crate::profile::WireProfile;
use protocol::CanFrame;
use std::collections::VecDeque;

/// What [`InstantPeer::next`] brings the controller.
#[derive(Debug, Clone, PartialEq)]
pub enum Next {
    /// A frame from the DAQ.
    Frame(CanFrame),
    /// Its deadline came.
    Time,
}

#[derive(Debug)]
pub struct InstantPeer<P, W> {
    daq: DaqNode<P, W>,
    /// What the DAQ sent, not yet taken by the controller.
    inbox: VecDeque<CanFrame>,
    heard: Vec<u16>,
    /// Lock-step only.
    watch: Option<LockstepWatch>,
}

impl<P: Plant, W: WireProfile> InstantPeer<P, W> {
    /// `daq` of `cfg`, booted at time 0 (its boot frames waiting); the controller hears `heard`.
    pub fn new(mut daq: DaqNode<P, W>, cfg: &EmulatorConfig, heard: Vec<u16>) -> Self {
        let watch = (daq.mode() == Mode::Lockstep).then(|| LockstepWatch::new(cfg, 0));
        Self {
            inbox: daq.startup().into(),
            daq,
            heard,
            watch,
        }
    }

    pub fn daq(&self) -> &DaqNode<P, W> {
        &self.daq
    }

    pub fn daq_mut(&mut self) -> &mut DaqNode<P, W> {
        &mut self.daq
    }

    pub fn into_daq(self) -> DaqNode<P, W> {
        self.daq
    }

    /// The controller sent `frame` at `now_ns` on the caller's clock. In lock-step the DAQ
    /// takes it on its own clock (which SYNC moves) and releases what is then due, as its
    /// loop does after every frame; in real time it takes it at `now_ns`.
    pub fn deliver(&mut self, frame: &CanFrame, now_ns: u64) {
        if let Some(w) = &mut self.watch {
            w.heard(&self.daq, frame, now_ns);
            let t = self.daq.now_ns();
            self.inbox.extend(self.daq.on_frame(frame, t));
            let t = self.daq.now_ns();
            self.inbox.extend(self.daq.on_tick(t));
            self.advance(now_ns);
        } else {
            self.inbox.extend(self.daq.on_frame(frame, now_ns));
        }
    }

    /// The caller's clock reached `now_ns`: in lock-step, a heartbeat before the start or the
    /// silence trip when due; in real time, the DAQ's own deadlines up to `now_ns`.
    pub fn advance(&mut self, now_ns: u64) {
        match &mut self.watch {
            Some(w) => self.inbox.extend(w.poll(&mut self.daq, now_ns)),
            None => self.inbox.extend(self.daq.on_tick(now_ns)),
        }
    }

    /// Where the caller's clock, at `now_ns` and bound for `until_ns`, stops next: in real time
    /// at the DAQ's own deadline (its heartbeat, a delayed frame) when that comes first.
    pub fn next_stop_ns(&self, now_ns: u64, until_ns: u64) -> u64 {
        let due = self.daq.next_deadline_ns();
        if self.watch.is_none() && due > now_ns && due < until_ns {
            due
        } else {
            until_ns.max(now_ns)
        }
    }

    /// What the controller gets next, its clock at `now_ns` bound for `until_ns`: the first
    /// frame waiting for it, else its clock moved on (the DAQ advanced with it) to the
    /// deadline; `None` when nothing waits and there is no deadline (the controller is done).
    pub fn next(&mut self, now_ns: &mut u64, until_ns: Option<u64>) -> Option<Next> {
        loop {
            if let Some(frame) = self.take() {
                return Some(Next::Frame(frame));
            }
            let until = until_ns?;
            *now_ns = self.next_stop_ns(*now_ns, until);
            self.advance(*now_ns);
            if *now_ns >= until {
                return Some(Next::Time);
            }
        }
    }

    /// The next frame the controller hears; the ones it would not hear are passed over.
    pub fn take(&mut self) -> Option<CanFrame> {
        while let Some(frame) = self.inbox.pop_front() {
            if self.heard.contains(&frame.id()) {
                return Some(frame);
            }
        }
        None
    }
}
