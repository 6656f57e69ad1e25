//! The NMT slave (CiA 301, 7.3.2): a device's state machine under the master's commands, its
//! boot-up message, its heartbeat producer (0x1017) and its heartbeat consumer (0x1016),
//! sans-IO: commands and node time (ns) in, frames and transitions out.
//!
//! ```text
//! power-on ─> Initialising ─(boot-up)─> PreOperational <─> Operational
//!                  ^                          ^   \           /
//!                  │                          │    └> Stopped <┘
//!     reset node / reset communication (from any state)
//! ```

use crate::frame::{CanopenMessage, NmtCommand, NmtState, NodeId};
use protocol::CanFrame;

/// A device's NMT state; `Initialising` is only passed through, ending in the boot-up message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SlaveState {
    Initialising,
    PreOperational,
    Operational,
    Stopped,
}

impl SlaveState {
    /// What its heartbeat says.
    pub fn heartbeat(self) -> NmtState {
        match self {
            Self::Initialising => NmtState::BootUp,
            Self::PreOperational => NmtState::PreOperational,
            Self::Operational => NmtState::Operational,
            Self::Stopped => NmtState::Stopped,
        }
    }
}

/// Which part of the object dictionary a reset restores.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Reset {
    /// The communication objects 0x1000..=0x1FFF.
    Communication,
    /// Everything (the application objects too).
    Node,
}

/// What one NMT command did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Transition {
    pub from: SlaveState,
    pub to: SlaveState,
    /// A reset happened: the caller restores the objects and sends the boot-up message.
    pub reset: Option<Reset>,
}

/// The NMT slave of one node.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NmtSlave {
    node: NodeId,
    state: SlaveState,
    /// When the next heartbeat is due (none while the producer time is 0).
    next_heartbeat_ns: Option<u64>,
}

impl NmtSlave {
    /// A node at power-on, still initialising: [`Self::boot`] ends that.
    pub fn new(node: NodeId) -> Self {
        Self {
            node,
            state: SlaveState::Initialising,
            next_heartbeat_ns: None,
        }
    }

    pub fn node(&self) -> NodeId {
        self.node
    }

    pub fn state(&self) -> SlaveState {
        self.state
    }

    /// Initialisation done: pre-operational, and the boot-up message to send. The heartbeat
    /// producer starts with `producer_ms` (0x1017) from `now_ns`.
    pub fn boot(&mut self, now_ns: u64, producer_ms: u16) -> CanFrame {
        self.state = SlaveState::PreOperational;
        self.set_producer_time(now_ns, producer_ms);
        CanopenMessage::Heartbeat {
            node: self.node,
            state: NmtState::BootUp,
        }
        .encode()
    }

    /// A command addressed to this node (or to all). Resets leave the node `Initialising`:
    /// the caller restores its objects and calls [`Self::boot`].
    pub fn on_command(&mut self, command: NmtCommand) -> Transition {
        let from = self.state;
        let (to, reset) = match (command, from) {
            // No command but a reset leaves initialisation (it ends by itself).
            (NmtCommand::ResetNode, _) => (SlaveState::Initialising, Some(Reset::Node)),
            (NmtCommand::ResetCommunication, _) => {
                (SlaveState::Initialising, Some(Reset::Communication))
            }
            (_, SlaveState::Initialising) => (from, None),
            (NmtCommand::Start, _) => (SlaveState::Operational, None),
            (NmtCommand::Stop, _) => (SlaveState::Stopped, None),
            (NmtCommand::EnterPreOperational, _) => (SlaveState::PreOperational, None),
        };
        self.state = to;
        if reset.is_some() {
            self.next_heartbeat_ns = None;
        }
        Transition { from, to, reset }
    }

    /// The device's own transition (e.g. to pre-operational on a communication error).
    pub fn enter(&mut self, state: SlaveState) -> Transition {
        let from = self.state;
        self.state = state;
        Transition {
            from,
            to: state,
            reset: None,
        }
    }

    /// 0x1017 was written: the producer restarts with the new time (0: off).
    pub fn set_producer_time(&mut self, now_ns: u64, producer_ms: u16) {
        self.next_heartbeat_ns =
            (producer_ms != 0).then(|| now_ns + u64::from(producer_ms) * 1_000_000);
    }

    /// When the next heartbeat is due.
    pub fn next_heartbeat_ns(&self) -> Option<u64> {
        self.next_heartbeat_ns
    }

    /// The heartbeat due at `now_ns`, if one is (at most one: a late call does not burst).
    pub fn heartbeat_due(&mut self, now_ns: u64, producer_ms: u16) -> Option<CanFrame> {
        let due = self.next_heartbeat_ns?;
        if now_ns < due || self.state == SlaveState::Initialising {
            return None;
        }
        let period = u64::from(producer_ms) * 1_000_000;
        // The schedule keeps its phase; after a long gap it resumes from now.
        let next = due + period;
        self.next_heartbeat_ns = Some(if next > now_ns { next } else { now_ns + period });
        Some(self.heartbeat())
    }

    /// The heartbeat of the present state.
    pub fn heartbeat(&self) -> CanFrame {
        CanopenMessage::Heartbeat {
            node: self.node,
            state: self.state.heartbeat(),
        }
        .encode()
    }
}

/// A heartbeat consumer (one entry of 0x1016: `node << 16 | time_ms`): watches one producer
/// from its first heartbeat on, and reports once when it stays silent longer than the time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HeartbeatConsumer {
    watched: Option<NodeId>,
    time_ms: u16,
    last_ns: Option<u64>,
    timed_out: bool,
}

/// The watched producer was silent longer than the consumer time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConsumerTimeout {
    pub node: NodeId,
    /// How long it was silent, ns.
    pub silent_ns: u64,
    pub time_ms: u16,
}

impl HeartbeatConsumer {
    /// The consumer an entry of 0x1016 describes; node 0 or time 0: off.
    pub fn from_entry(entry: u32) -> Self {
        let node = ((entry >> 16) & 0x7F) as u8;
        let time_ms = entry as u16;
        Self {
            watched: NodeId::new(node).ok().filter(|_| time_ms != 0),
            time_ms,
            last_ns: None,
            timed_out: false,
        }
    }

    pub fn watched(&self) -> Option<NodeId> {
        self.watched
    }

    /// A heartbeat from `node` at `now_ns` (a boot-up counts too).
    pub fn on_heartbeat(&mut self, node: NodeId, now_ns: u64) {
        if self.watched == Some(node) {
            self.last_ns = Some(now_ns);
            self.timed_out = false;
        }
    }

    /// When the watched producer times out if it stays silent.
    pub fn deadline_ns(&self) -> Option<u64> {
        let last = self.last_ns.filter(|_| !self.timed_out)?;
        self.watched?;
        Some(last + u64::from(self.time_ms) * 1_000_000)
    }

    /// The timeout at `now_ns`, reported once per silence.
    pub fn poll(&mut self, now_ns: u64) -> Option<ConsumerTimeout> {
        let deadline = self.deadline_ns()?;
        if now_ns <= deadline {
            return None;
        }
        self.timed_out = true;
        Some(ConsumerTimeout {
            node: self.watched?,
            silent_ns: now_ns - self.last_ns?,
            time_ms: self.time_ms,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn boot_up_then_the_master_commands() {
        let node = NodeId::new(0x10).unwrap();
        let mut s = NmtSlave::new(node);
        // A command before the boot-up is ignored (initialisation ends by itself).
        assert_eq!(s.on_command(NmtCommand::Start).to, SlaveState::Initialising);
        // Boot-up: 0x710 [00].
        assert_eq!(s.boot(0, 0), CanFrame::new(0x710, &[0x00]).unwrap());
        assert_eq!(s.state(), SlaveState::PreOperational);
        assert_eq!(s.on_command(NmtCommand::Start).to, SlaveState::Operational);
        assert_eq!(s.heartbeat(), CanFrame::new(0x710, &[0x05]).unwrap());
        assert_eq!(s.on_command(NmtCommand::Stop).to, SlaveState::Stopped);
        assert_eq!(s.heartbeat(), CanFrame::new(0x710, &[0x04]).unwrap());
        let t = s.on_command(NmtCommand::ResetCommunication);
        assert_eq!(
            t,
            Transition {
                from: SlaveState::Stopped,
                to: SlaveState::Initialising,
                reset: Some(Reset::Communication)
            }
        );
        s.boot(0, 0);
        assert_eq!(s.heartbeat(), CanFrame::new(0x710, &[0x7F]).unwrap());
    }

    #[test]
    fn the_producer_keeps_its_period() {
        let mut s = NmtSlave::new(NodeId::new(0x11).unwrap());
        s.boot(0, 100);
        assert_eq!(s.heartbeat_due(99 * MS, 100), None);
        assert_eq!(
            s.heartbeat_due(101 * MS, 100),
            Some(CanFrame::new(0x711, &[0x7F]).unwrap())
        );
        assert_eq!(s.next_heartbeat_ns(), Some(200 * MS));
        assert_eq!(s.heartbeat_due(150 * MS, 100), None);
        s.set_producer_time(150 * MS, 0);
        assert_eq!(s.heartbeat_due(500 * MS, 0), None, "0x1017 = 0: off");
    }

    #[test]
    fn the_consumer_starts_at_the_first_heartbeat_and_reports_once() {
        let master = NodeId::new(1).unwrap();
        // 0x1016:1 = 0x0001_0032: node 1, 50 ms.
        let mut c = HeartbeatConsumer::from_entry(0x0001_0032);
        assert_eq!(c.poll(1_000 * MS), None, "not started before a heartbeat");
        c.on_heartbeat(NodeId::new(2).unwrap(), 0);
        assert_eq!(c.poll(1_000 * MS), None, "another node's heartbeat");
        c.on_heartbeat(master, 1_000 * MS);
        assert_eq!(c.poll(1_050 * MS), None);
        let t = c.poll(1_051 * MS).unwrap();
        assert_eq!((t.node, t.silent_ns, t.time_ms), (master, 51 * MS, 50));
        assert_eq!(c.poll(1_200 * MS), None, "once per silence");
        c.on_heartbeat(master, 1_300 * MS);
        assert!(c.poll(1_400 * MS).is_some());
        assert_eq!(HeartbeatConsumer::from_entry(0x0001_0000).watched(), None);
    }
}
