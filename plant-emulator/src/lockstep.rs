//! Lock-step on the loop's own clock. In lock-step the node's time moves only with SYNC, so
//! what must follow real time is decided here, on a clock the loop passes in: the wall clock
//! of the emulator's process, the simulated clock of an in-process run. Before the first SYNC
//! the DAQ still sends its heartbeats; once started, a controller silent for longer than
//! `peer_silence_ms` (its process died) trips the outputs to 0 V.

use crate::config::EmulatorConfig;
use crate::daq::DaqNode;
use crate::plant::Plant;
use crate::profile::WireProfile;
use protocol::CanFrame;

/// The heartbeats before the start and the silence trip of a lock-step DAQ.
#[derive(Debug, Clone)]
pub struct LockstepWatch {
    heartbeat_ns: u64,
    silence_ns: u64,
    last_heartbeat_ns: u64,
    last_controller_ns: u64,
}

impl LockstepWatch {
    /// The watch of `cfg`, its clock starting at `now_ns` (the first heartbeat just sent).
    pub fn new(cfg: &EmulatorConfig, now_ns: u64) -> Self {
        Self {
            heartbeat_ns: (cfg.heartbeat_ms * 1e6) as u64,
            silence_ns: (cfg.peer_silence_ms * 1e6) as u64,
            last_heartbeat_ns: now_ns,
            last_controller_ns: now_ns,
        }
    }

    /// A frame reached the DAQ at `now_ns`; a controller's one resets the silence.
    pub fn heard<P: Plant, W: WireProfile>(
        &mut self,
        node: &DaqNode<P, W>,
        frame: &CanFrame,
        now_ns: u64,
    ) {
        if node.wire().is_from_controller(frame.id()) {
            self.last_controller_ns = now_ns;
        }
    }

    /// What is due at `now_ns`: a heartbeat before the start, the trip of a silent controller.
    pub fn poll<P: Plant, W: WireProfile>(
        &mut self,
        node: &mut DaqNode<P, W>,
        now_ns: u64,
    ) -> Vec<CanFrame> {
        let mut out = vec![];
        if !node.started() && now_ns.saturating_sub(self.last_heartbeat_ns) >= self.heartbeat_ns {
            out.extend(node.heartbeat_now());
            self.last_heartbeat_ns = now_ns;
        }
        let silent = now_ns.saturating_sub(self.last_controller_ns);
        if node.started() && silent > self.silence_ns {
            out.extend(node.controller_silent(silent as f64 / 1e6));
        }
        out
    }
}
