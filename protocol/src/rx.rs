//! The receiving side of the E2E rules: decode, then the alive-counter check per ID, with every
//! rejection counted by reason. Pure: no clock, no I/O.

use crate::e2e::{CounterCheck, CounterError};
use crate::frame::CanFrame;
use crate::messages::{decode, id, DecodeError, Message};
use alloc::borrow::ToOwned;
use alloc::collections::BTreeMap;
use alloc::string::String;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Why a received frame was not acted on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum RxError {
    #[error(transparent)]
    Decode(#[from] DecodeError),
    #[error(transparent)]
    Counter(#[from] CounterError),
    /// Valid, but not for now: `stale` (late) or `replayed` (an old frame again).
    #[error("{reason} frame on ID 0x{id:03X}")]
    NotCurrent { id: u16, reason: &'static str },
}

impl RxError {
    pub fn reason(&self) -> &'static str {
        match self {
            RxError::Decode(e) => e.reason(),
            RxError::Counter(CounterError::Repeated { .. }) => "repeated_counter",
            RxError::Counter(CounterError::Skipped { .. }) => "skipped_counter",
            RxError::NotCurrent { reason, .. } => reason,
        }
    }
}

/// What to do with a frame whose counter jumped forward.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum SkipPolicy {
    /// Accept it (the newest data is the best data after a loss) and count the frames lost.
    #[default]
    AcceptAndCount,
    /// Reject it too.
    Reject,
}

/// An accepted frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Accepted {
    pub message: Message,
    pub alive: u8,
    /// Frames of this ID lost just before this one, as the counter tells (0 when in order).
    pub lost_before: u8,
}

/// Counts kept by a [`Receiver`].
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RxStats {
    pub accepted: u64,
    /// Rejected frames by reason (`bad_crc`, `wrong_length`, `unknown_id`, ...).
    pub rejected: BTreeMap<String, u64>,
    /// Frames lost per CAN ID, counted from alive-counter gaps.
    pub lost_by_id: BTreeMap<u16, u64>,
}

impl RxStats {
    pub fn rejected_total(&self) -> u64 {
        self.rejected.values().sum()
    }

    pub fn lost_total(&self) -> u64 {
        self.lost_by_id.values().sum()
    }

    pub fn rejected_for(&self, reason: &str) -> u64 {
        self.rejected.get(reason).copied().unwrap_or(0)
    }
}

/// Decoder plus one counter check per ID.
#[derive(Debug, Clone, Default)]
pub struct Receiver {
    checks: BTreeMap<u16, CounterCheck>,
    policy: SkipPolicy,
    stats: RxStats,
}

impl Receiver {
    pub fn new(policy: SkipPolicy) -> Self {
        Self {
            policy,
            ..Self::default()
        }
    }

    /// Check one frame. The e-stop frame is exempt from the counter check: a stop request with a
    /// good CRC is always obeyed (failing safe beats rejecting a repeated stop).
    pub fn accept(&mut self, frame: &CanFrame) -> Result<Accepted, RxError> {
        let result = self.check(frame);
        match &result {
            Ok(a) => {
                self.stats.accepted += 1;
                if a.lost_before > 0 {
                    *self.stats.lost_by_id.entry(frame.id()).or_default() +=
                        u64::from(a.lost_before);
                }
            }
            Err(e) => {
                *self
                    .stats
                    .rejected
                    .entry(e.reason().to_owned())
                    .or_default() += 1;
                if let RxError::Counter(CounterError::Skipped { lost, .. }) = e {
                    *self.stats.lost_by_id.entry(frame.id()).or_default() += u64::from(*lost);
                }
            }
        }
        result
    }

    fn check(&mut self, frame: &CanFrame) -> Result<Accepted, RxError> {
        let decoded = decode(frame)?;
        let mut lost_before = 0;
        if frame.id() != id::ESTOP {
            let check = self.checks.entry(frame.id()).or_default();
            match check.check(frame.id(), decoded.alive) {
                Ok(()) => {}
                Err(CounterError::Skipped { lost, .. })
                    if self.policy == SkipPolicy::AcceptAndCount =>
                {
                    lost_before = lost;
                }
                Err(e) => return Err(e.into()),
            }
        }
        Ok(Accepted {
            message: decoded.message,
            alive: decoded.alive,
            lost_before,
        })
    }

    /// Check a frame whose use also depends on its content: `is_current` says whether the
    /// message belongs to now (a feedback frame echoing this cycle's SYNC). A frame that is
    /// in sequence but not current (late) advances the sequence and is rejected as `stale`; a
    /// frame whose counter jumped and that is not current is an old frame played again: it is
    /// rejected as `replayed` and leaves the sequence as it was, so the genuine next frame is
    /// not mistaken for a loss.
    pub fn accept_where(
        &mut self,
        frame: &CanFrame,
        is_current: impl Fn(&Message) -> bool,
    ) -> Result<Accepted, RxError> {
        let before = self.checks.get(&frame.id()).copied();
        let stats_before = self.stats.clone();
        let result = self.accept(frame);
        match result {
            Ok(a) if is_current(&a.message) => Ok(a),
            Ok(a) => {
                let reason = if a.lost_before > 0 {
                    "replayed"
                } else {
                    "stale"
                };
                if a.lost_before > 0 {
                    // Undo: the sequence and the loss count stay as they were.
                    match before {
                        Some(c) => self.checks.insert(frame.id(), c),
                        None => self.checks.remove(&frame.id()),
                    };
                    self.stats = stats_before;
                } else {
                    self.stats.accepted -= 1;
                }
                *self.stats.rejected.entry(reason.to_owned()).or_default() += 1;
                Err(RxError::NotCurrent {
                    id: frame.id(),
                    reason,
                })
            }
            Err(e) => Err(e),
        }
    }

    /// Forget the sequence of every ID (after a peer restarts).
    pub fn reset_sequences(&mut self) {
        self.checks.clear();
    }

    /// Forget the sequence of one ID.
    pub fn reset_sequence(&mut self, can_id: u16) {
        self.checks.remove(&can_id);
    }

    pub fn stats(&self) -> &RxStats {
        &self.stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::{encode, EStop, EStopReason, Sync};

    fn sync(cycle: u16) -> CanFrame {
        encode(&Message::Sync(Sync { cycle }), cycle as u8)
    }

    #[test]
    fn counts_loss_duplicates_and_corruption() {
        let mut rx = Receiver::new(SkipPolicy::AcceptAndCount);
        rx.accept(&sync(0)).unwrap();
        rx.accept(&sync(1)).unwrap();
        assert_eq!(
            rx.accept(&sync(1)).unwrap_err().reason(),
            "repeated_counter"
        );
        // 2, 3, 4 dropped.
        assert_eq!(rx.accept(&sync(5)).unwrap().lost_before, 3);
        let mut corrupt = sync(6);
        corrupt.data_mut()[3] ^= 0x80;
        assert_eq!(rx.accept(&corrupt).unwrap_err().reason(), "bad_crc");
        // The corrupted 6 counts as lost when 7 arrives.
        assert_eq!(rx.accept(&sync(7)).unwrap().lost_before, 1);
        let s = rx.stats();
        assert_eq!(s.accepted, 4);
        assert_eq!(s.rejected_for("repeated_counter"), 1);
        assert_eq!(s.rejected_for("bad_crc"), 1);
        assert_eq!(s.lost_by_id[&0x080], 4);
    }

    #[test]
    fn strict_policy_rejects_skips() {
        let mut rx = Receiver::new(SkipPolicy::Reject);
        rx.accept(&sync(0)).unwrap();
        assert_eq!(rx.accept(&sync(2)).unwrap_err().reason(), "skipped_counter");
        assert_eq!(rx.stats().lost_by_id[&0x080], 1);
    }

    #[test]
    fn late_and_replayed_frames_are_told_apart() {
        let mut rx = Receiver::new(SkipPolicy::AcceptAndCount);
        let current =
            |want: u16| move |m: &Message| matches!(m, Message::Sync(s) if s.cycle == want);
        rx.accept_where(&sync(0), current(0)).unwrap();
        rx.accept_where(&sync(1), current(1)).unwrap();
        // An old frame played again: its counter jumps, its content is old.
        let err = rx.accept_where(&sync(10), current(2)).unwrap_err();
        assert_eq!(err.reason(), "replayed");
        // The genuine next frame is in sequence: no loss counted.
        assert_eq!(
            rx.accept_where(&sync(2), current(2)).unwrap().lost_before,
            0
        );
        // A late frame: in sequence, but not current.
        assert_eq!(
            rx.accept_where(&sync(3), current(4)).unwrap_err().reason(),
            "stale"
        );
        assert_eq!(
            rx.accept_where(&sync(4), current(4)).unwrap().lost_before,
            0
        );
        assert_eq!(rx.stats().lost_total(), 0);
        assert_eq!(
            (
                rx.stats().rejected_for("replayed"),
                rx.stats().rejected_for("stale")
            ),
            (1, 1)
        );
        assert_eq!(rx.stats().accepted, 4);
    }

    #[test]
    fn estop_is_never_rejected_for_its_counter() {
        let mut rx = Receiver::new(SkipPolicy::Reject);
        let stop = encode(
            &Message::EStop(EStop {
                source: 1,
                reason: EStopReason::Operator,
            }),
            0,
        );
        rx.accept(&stop).unwrap();
        rx.accept(&stop).unwrap();
    }
}
