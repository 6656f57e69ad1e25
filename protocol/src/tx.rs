//! The sending rules: every frame a node sends carries the next alive counter of its CAN ID.

use crate::e2e::CounterSource;
use crate::frame::CanFrame;
use crate::messages::{encode, Message};
use alloc::collections::BTreeMap;

/// A node's sending side: messages encoded with their ID's next alive counter.
#[derive(Debug, Clone, Default)]
pub struct Sender {
    alive: BTreeMap<u16, CounterSource>,
}

impl Sender {
    pub fn new() -> Self {
        Self::default()
    }

    /// `message` as its next frame on the wire.
    pub fn encode(&mut self, message: &Message) -> CanFrame {
        let alive = self.alive.entry(message.id()).or_default().next_value();
        encode(message, alive)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::{decode, Sync};
    use std::vec::Vec;

    #[test]
    fn each_id_counts_on_its_own() {
        let mut tx = Sender::new();
        let sync = |k| Message::Sync(Sync { cycle: k });
        let estop = Message::EStop(crate::messages::EStop {
            source: 1,
            reason: crate::messages::EStopReason::Operator,
        });
        let counters: Vec<u8> = [sync(0), sync(1), estop, sync(2)]
            .iter()
            .map(|m| decode(&tx.encode(m)).unwrap().alive)
            .collect();
        // The e-stop's ID starts its own count; the SYNCs go on with theirs.
        assert_eq!(counters, [0, 1, 0, 2]);
    }
}
