//! Seeded, deterministic fault injection on the emulator's outgoing frames and encoders: how
//! the reliability tests make their faults.

use protocol::CanFrame;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use thiserror::Error;

/// A fault configuration out of range, with the offending value.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FaultConfigError {
    #[error("{name} must be within [0, 1], got {value}")]
    Probability { name: &'static str, value: f64 },
    #[error("delay_ms must be zero or positive, got {0}")]
    NegativeDelay(f64),
    #[error("encoder fault axis must be 0 or 1, got {0}")]
    EncoderAxis(usize),
}

/// What to do to outgoing frames and encoders. Probabilities are per frame, in [0, 1].
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FaultConfig {
    pub seed: u64,
    pub drop_probability: f64,
    pub duplicate_probability: f64,
    pub corrupt_probability: f64,
    pub delay_probability: f64,
    /// Probability of sending, after a feedback frame, the feedback of 5 cycles before again
    /// (a replayed frame: valid CRC, old counter, old SYNC echo).
    pub replay_probability: f64,
    /// How long a delayed frame is held, ms of node time.
    pub delay_ms: f64,
    /// Feedback frames of these SYNC cycles are dropped.
    pub drop_feedback_at_cycles: Vec<u32>,
    /// Only feedback frames are faulted (the default); with false every outgoing frame is.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub all_frames: bool,
    /// Encoder of this axis (0 or 1) freezes from this cycle on.
    pub stuck_encoder: Option<(usize, u32)>,
    /// Encoder of this axis jumps by `counts` at this cycle: (axis, cycle, counts).
    pub jump_encoder: Option<(usize, u32, i32)>,
    /// Deliberately wrong behaviour for the conformance check: the command watchdog never trips.
    pub ignore_watchdog: bool,
    /// Deliberately wrong: ESTOP frames are ignored.
    pub ignore_estop: bool,
    /// Deliberately wrong: frames with a bad CRC are acted on.
    pub accept_bad_crc: bool,
    /// Deliberately wrong: a watchdog trip or an e-stop sets the flags and the `Fault` state
    /// as it should, but the last command keeps driving the outputs.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub flag_but_keep_driving: bool,
}

impl FaultConfig {
    pub fn validate(&self) -> Result<(), FaultConfigError> {
        for (name, value) in [
            ("drop_probability", self.drop_probability),
            ("duplicate_probability", self.duplicate_probability),
            ("corrupt_probability", self.corrupt_probability),
            ("delay_probability", self.delay_probability),
            ("replay_probability", self.replay_probability),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return Err(FaultConfigError::Probability { name, value });
            }
        }
        if !(self.delay_ms.is_finite() && self.delay_ms >= 0.0) {
            return Err(FaultConfigError::NegativeDelay(self.delay_ms));
        }
        for (axis, _) in self
            .stuck_encoder
            .iter()
            .copied()
            .chain(self.jump_encoder.map(|(a, c, _)| (a, c)))
        {
            if axis > 1 {
                return Err(FaultConfigError::EncoderAxis(axis));
            }
        }
        Ok(())
    }

    pub fn is_active(&self) -> bool {
        *self
            != FaultConfig {
                seed: self.seed,
                ..FaultConfig::default()
            }
    }
}

/// What the injector did to one outgoing frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outgoing {
    /// Send these frames now (none when dropped; two when duplicated).
    Now(Vec<CanFrame>),
    /// Hold the frame for the configured delay.
    Delayed(CanFrame),
}

#[derive(Debug, Clone)]
pub struct FaultInjector {
    config: FaultConfig,
    rng: ChaCha8Rng,
    /// Injected faults by kind: `drop`, `duplicate`, `corrupt`, `delay`, `replay`.
    pub counts: BTreeMap<String, u64>,
    /// The last feedback frames as sent, newest last, for replays.
    history: std::collections::VecDeque<CanFrame>,
}

/// How many feedback frames back a replay reaches.
pub const REPLAY_DEPTH: usize = 5;

impl FaultInjector {
    pub fn new(config: FaultConfig) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            config,
            counts: BTreeMap::new(),
            history: std::collections::VecDeque::new(),
        }
    }

    pub fn config(&self) -> &FaultConfig {
        &self.config
    }

    fn count(&mut self, kind: &str) {
        *self.counts.entry(kind.to_owned()).or_default() += 1;
    }

    /// Decide the fate of one outgoing frame; `feedback_cycle` is the SYNC cycle it answers
    /// when it is a feedback frame.
    pub fn outgoing(&mut self, frame: CanFrame, feedback_cycle: Option<u32>) -> Outgoing {
        let eligible = self.config.all_frames || feedback_cycle.is_some();
        if let Some(cycle) = feedback_cycle {
            if self.config.drop_feedback_at_cycles.contains(&cycle) {
                self.count("drop");
                return Outgoing::Now(vec![]);
            }
        }
        if !eligible {
            return Outgoing::Now(vec![frame]);
        }
        // One draw per decision, always in the same order, so a seed fixes the whole run.
        let draws: [f64; 5] = std::array::from_fn(|_| self.rng.random());
        let [d, u, c, l, r] = draws;
        let replay = (feedback_cycle.is_some()
            && r < self.config.replay_probability
            && self.history.len() == REPLAY_DEPTH)
            .then(|| self.history.front().copied())
            .flatten();
        if feedback_cycle.is_some() {
            self.history.push_back(frame);
            if self.history.len() > REPLAY_DEPTH {
                self.history.pop_front();
            }
        }
        if replay.is_some() {
            self.count("replay");
        }
        let with_replay = |mut v: Vec<CanFrame>| {
            v.extend(replay);
            v
        };
        if d < self.config.drop_probability {
            self.count("drop");
            return Outgoing::Now(with_replay(vec![]));
        }
        // At most one fault per frame, so every fault is counted once by its receiver.
        let mut frame = frame;
        if c < self.config.corrupt_probability && !frame.is_empty() {
            let bit = self.rng.random_range(0..frame.len() * 8);
            frame.data_mut()[bit / 8] ^= 1 << (bit % 8);
            self.count("corrupt");
            return Outgoing::Now(with_replay(vec![frame]));
        }
        if l < self.config.delay_probability {
            self.count("delay");
            return Outgoing::Delayed(frame);
        }
        if u < self.config.duplicate_probability {
            self.count("duplicate");
            return Outgoing::Now(with_replay(vec![frame, frame]));
        }
        Outgoing::Now(with_replay(vec![frame]))
    }

    /// Encoder counts after the encoder faults at `cycle`; `frozen` holds the counts a stuck
    /// encoder keeps reporting.
    pub fn encoder(
        &self,
        axis: usize,
        cycle: u32,
        counts: i32,
        frozen: &mut [Option<i32>; 2],
    ) -> i32 {
        let mut out = counts;
        if let Some((a, from)) = self.config.stuck_encoder {
            if a == axis && cycle >= from {
                out = *frozen[axis].get_or_insert(counts);
            }
        }
        if let Some((a, at, jump)) = self.config.jump_encoder {
            if a == axis && cycle >= at {
                out += jump;
            }
        }
        out
    }

    /// Whether an encoder fault acts on `axis` at `cycle`.
    pub fn encoder_fault_active(&self, axis: usize, cycle: u32) -> bool {
        let stuck = self
            .config
            .stuck_encoder
            .is_some_and(|(a, from)| a == axis && cycle >= from);
        let jump = self
            .config
            .jump_encoder
            .is_some_and(|(a, at, _)| a == axis && cycle >= at);
        stuck || jump
    }

    pub fn injected(&self, kind: &str) -> u64 {
        self.counts.get(kind).copied().unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fb() -> CanFrame {
        CanFrame::new(0x180, &[0; 7]).unwrap()
    }

    #[test]
    fn same_seed_same_faults() {
        let cfg = FaultConfig {
            seed: 7,
            drop_probability: 0.2,
            corrupt_probability: 0.1,
            ..Default::default()
        };
        let run = || {
            let mut inj = FaultInjector::new(cfg.clone());
            (0..1000)
                .map(|k| inj.outgoing(fb(), Some(k)))
                .collect::<Vec<_>>()
        };
        assert_eq!(run(), run());
    }

    #[test]
    fn drop_rate_is_near_its_probability_and_counted() {
        let mut inj = FaultInjector::new(FaultConfig {
            seed: 1,
            drop_probability: 0.05,
            ..Default::default()
        });
        let sent: usize = (0..20_000)
            .map(|k| match inj.outgoing(fb(), Some(k)) {
                Outgoing::Now(v) => v.len(),
                Outgoing::Delayed(_) => 1,
            })
            .sum();
        let dropped = inj.injected("drop");
        assert_eq!(sent as u64 + dropped, 20_000);
        // Binomial(20000, 0.05): mean 1000, sd about 31; ±6 sd.
        assert!((814..=1186).contains(&dropped), "{dropped}");
    }

    #[test]
    fn only_feedback_is_faulted_by_default() {
        let mut inj = FaultInjector::new(FaultConfig {
            drop_probability: 1.0,
            ..Default::default()
        });
        let hb = CanFrame::new(0x702, &[0; 5]).unwrap();
        assert_eq!(inj.outgoing(hb, None), Outgoing::Now(vec![hb]));
        assert_eq!(inj.outgoing(fb(), Some(0)), Outgoing::Now(vec![]));
    }
}
