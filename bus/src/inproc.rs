//! An in-process bus with CAN broadcast semantics: every other endpoint receives a frame, its
//! sender does not. Frames are delivered in send order, so lock-step tests are deterministic.

use crate::clock::wall_ns;
use crate::{BusError, BusEvent, CanBus, RxFrame, TxStats};
use protocol::CanFrame;
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Every endpoint's key and inbox.
type Endpoints = Arc<Mutex<Vec<(usize, Sender<RxFrame>)>>>;

/// The shared medium; endpoints are made from it.
#[derive(Debug, Clone, Default)]
pub struct InProcHub {
    endpoints: Endpoints,
}

impl InProcHub {
    pub fn new() -> Self {
        Self::default()
    }

    /// A new endpoint on the bus.
    pub fn endpoint(&self, name: &str) -> InProcBus {
        let (tx, rx) = channel();
        let mut endpoints = self.endpoints.lock().expect("hub lock");
        let key = endpoints.iter().map(|(k, _)| k + 1).max().unwrap_or(0);
        endpoints.push((key, tx));
        InProcBus {
            hub: self.clone(),
            key,
            rx,
            name: format!("inproc:{name}"),
            stats: TxStats::default(),
        }
    }
}

#[derive(Debug)]
pub struct InProcBus {
    hub: InProcHub,
    key: usize,
    rx: Receiver<RxFrame>,
    name: String,
    stats: TxStats,
}

impl CanBus for InProcBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let rx = RxFrame {
            frame: *frame,
            timestamp_ns: wall_ns(),
        };
        let mut endpoints = self.hub.endpoints.lock().expect("hub lock");
        // An endpoint that was dropped is simply gone from the bus.
        endpoints.retain(|(key, tx)| *key == self.key || tx.send(rx).is_ok());
        self.stats.sent += 1;
        Ok(())
    }

    fn recv(&mut self, timeout: Option<Duration>) -> Result<Option<BusEvent>, BusError> {
        let got = match timeout {
            Some(t) if t.is_zero() => match self.rx.try_recv() {
                Ok(f) => Some(f),
                Err(TryRecvError::Empty) => None,
                Err(TryRecvError::Disconnected) => return Err(BusError::Closed),
            },
            Some(t) => match self.rx.recv_timeout(t) {
                Ok(f) => Some(f),
                Err(RecvTimeoutError::Timeout) => None,
                Err(RecvTimeoutError::Disconnected) => return Err(BusError::Closed),
            },
            None => Some(self.rx.recv().map_err(|_| BusError::Closed)?),
        };
        Ok(got.map(BusEvent::Frame))
    }

    fn name(&self) -> &str {
        &self.name
    }

    fn tx_stats(&self) -> TxStats {
        self.stats
    }
}

impl Drop for InProcBus {
    fn drop(&mut self) {
        if let Ok(mut endpoints) = self.hub.endpoints.lock() {
            endpoints.retain(|(key, _)| *key != self.key);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(id: u16) -> CanFrame {
        CanFrame::new(id, &[id as u8]).unwrap()
    }

    fn next_id(bus: &mut InProcBus) -> Option<u16> {
        match bus.recv(Some(Duration::ZERO)).unwrap() {
            Some(BusEvent::Frame(f)) => Some(f.frame.id()),
            _ => None,
        }
    }

    #[test]
    fn broadcast_to_others_not_to_sender_in_order() {
        let hub = InProcHub::new();
        let mut a = hub.endpoint("a");
        let mut b = hub.endpoint("b");
        let mut c = hub.endpoint("c");
        a.send(&frame(1)).unwrap();
        a.send(&frame(2)).unwrap();
        b.send(&frame(3)).unwrap();
        assert_eq!(next_id(&mut a), Some(3));
        assert_eq!(next_id(&mut a), None);
        assert_eq!(
            (next_id(&mut b), next_id(&mut b), next_id(&mut b)),
            (Some(1), Some(2), None)
        );
        assert_eq!(
            (next_id(&mut c), next_id(&mut c), next_id(&mut c)),
            (Some(1), Some(2), Some(3))
        );
        drop(c);
        a.send(&frame(4)).unwrap();
        assert_eq!(next_id(&mut b), Some(4));
        assert_eq!(a.tx_stats().sent, 3);
    }
}
