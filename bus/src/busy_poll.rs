//! Spinning on a bus for a short while before blocking on it.
//!
//! A lock-step cycle is three hand-offs between processes (SYNC, FEEDBACK, COMMAND); when each
//! receiver sleeps in the kernel, every hand-off pays a scheduler wake-up, 20–30 µs on a shared
//! VM, and that bounds the loop near 15 k cycles/s. A receiver that polls for a few tens of
//! microseconds first catches the frame without sleeping, at the price of keeping a core busy:
//! worth it with a core per process, harmful when processes share one.

use crate::{BusError, BusEvent, CanBus};
use protocol::CanFrame;
use std::time::{Duration, Instant};

/// A bus whose `recv` polls for up to `budget` before it blocks for the rest of its timeout.
#[derive(Debug)]
pub struct BusyPoll<B> {
    inner: B,
    budget: Duration,
}

impl<B: CanBus> BusyPoll<B> {
    pub fn new(inner: B, budget: Duration) -> Self {
        Self { inner, budget }
    }
}

impl<B: CanBus> CanBus for BusyPoll<B> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.inner.send(frame)
    }

    fn recv(&mut self, timeout: Option<Duration>) -> Result<Option<BusEvent>, BusError> {
        let spin = timeout.map_or(self.budget, |t| t.min(self.budget));
        if !spin.is_zero() {
            let start = Instant::now();
            loop {
                if let Some(event) = self.inner.recv(Some(Duration::ZERO))? {
                    return Ok(Some(event));
                }
                if start.elapsed() >= spin {
                    break;
                }
                std::hint::spin_loop();
            }
        }
        self.inner.recv(timeout.map(|t| t.saturating_sub(spin)))
    }

    crate::pass_through_bus_info!(|this| &this.inner);
}

/// `bus` polled for `budget` before each blocking wait; `bus` itself for a zero budget.
pub fn with_busy_poll(bus: Box<dyn CanBus>, budget: Duration) -> Box<dyn CanBus> {
    if budget.is_zero() {
        bus
    } else {
        Box::new(BusyPoll::new(bus, budget))
    }
}

/// The `--busy-poll-us` option of the node binaries (controller, emulator).
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct BusyPollArg {
    /// Before each blocking wait for a frame, poll the bus for up to this many microseconds
    /// (lock-step speed with a core per process; 0: never).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u64).range(0..=100_000))]
    pub busy_poll_us: u64,
}

impl BusyPollArg {
    /// `bus`, polled as asked.
    pub fn wrap(&self, bus: Box<dyn CanBus>) -> Box<dyn CanBus> {
        with_busy_poll(bus, Duration::from_micros(self.busy_poll_us))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::inproc::InProcHub;
    use protocol::{encode, Message, Sync};

    #[test]
    fn frames_pass_in_order_and_a_timeout_still_ends_the_wait() {
        let hub = InProcHub::new();
        let mut tx = hub.endpoint("tx");
        let mut rx = BusyPoll::new(hub.endpoint("rx"), Duration::from_micros(200));
        for k in 0..5u16 {
            tx.send(&encode(&Message::Sync(Sync { cycle: k }), k as u8))
                .unwrap();
        }
        for k in 0..5u16 {
            match rx.recv(Some(Duration::from_secs(1))).unwrap() {
                Some(BusEvent::Frame(f)) => assert_eq!(
                    protocol::decode(&f.frame).unwrap().message,
                    Message::Sync(Sync { cycle: k })
                ),
                other => panic!("expected SYNC {k}, got {other:?}"),
            }
        }
        // Nothing more: both a poll and a wait longer than the budget give up, and the wait
        // lasts at least its timeout (spin included).
        assert!(rx.recv(Some(Duration::ZERO)).unwrap().is_none());
        let start = Instant::now();
        assert!(rx.recv(Some(Duration::from_millis(5))).unwrap().is_none());
        assert!(start.elapsed() >= Duration::from_millis(5));
        assert!(rx.name().ends_with("rx"), "{}", rx.name());
    }
}
