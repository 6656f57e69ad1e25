//! The real-time loop's schedule, sans-IO: the SYNC of slot k is due at `start + k·T`, and
//! what the loop does when it wakes after slots have passed (a stall, a late wake-up) is the
//! overrun policy's. Time is a value here; the loop passes `now`.
//!
//! `skip` (the default) decides as a bench's timer does (cyclictest, the doctor's sleeper):
//! the slots slept through are skipped and counted as missed, and the loop runs the slot it
//! woke in, so the cycle index stays the schedule's and the reference trajectory, t = k·T,
//! stays on the wall clock the plant follows. `catch-up` runs every missed slot in turn, back
//! to back, as the loop did before: the trajectory then lags the wall clock by the stall until
//! the burst has caught up.

use crate::error::ConfigError;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// What the real-time loop does with the slots it woke too late for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OverrunPolicy {
    /// Skip to the slot the loop woke in; the slots passed over count as missed.
    #[default]
    Skip,
    /// Run every slot, the missed ones back to back.
    CatchUp,
}

impl OverrunPolicy {
    pub fn label(self) -> &'static str {
        match self {
            Self::Skip => "skip",
            Self::CatchUp => "catch-up",
        }
    }
}

impl std::str::FromStr for OverrunPolicy {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, ConfigError> {
        match s {
            "skip" => Ok(Self::Skip),
            "catch-up" => Ok(Self::CatchUp),
            _ => Err(ConfigError::Unknown {
                what: "overrun policy",
                value: s.to_owned(),
                expected: "skip or catch-up".into(),
            }),
        }
    }
}

/// The absolute grid of a real-time run: slot k is due at `start_ns + k · period_ns`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schedule {
    pub start_ns: u64,
    pub period_ns: u64,
}

/// The slot to run next, as the policy decides it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Slot {
    /// The cycle index to run: the trajectory's time is `cycle · T`.
    pub cycle: u64,
    /// Slots passed over before it (counted as missed).
    pub skipped: u64,
    /// When its SYNC is due: now or earlier (send at once), or later (sleep until then).
    pub due_ns: u64,
}

impl Schedule {
    /// When slot `k`'s SYNC is due.
    pub fn due_ns(&self, k: u64) -> u64 {
        self.start_ns + k * self.period_ns
    }

    /// The slot to run at `now_ns`, when `next` is the first slot not yet run.
    ///
    /// Under `skip`, the loop runs the slot it woke in, unless less than a quarter period of
    /// it is left: a SYNC that late would leave its cycle (the measurement, the command) no
    /// time before the next slot's, so that slot is skipped too and the loop sleeps to the
    /// next one. Two SYNCs are then never less than a quarter period apart. A stall of 3.5
    /// periods from slot k's due time skips k, k+1 and k+2 and runs k+3 at once.
    pub fn next_slot(&self, policy: OverrunPolicy, next: u64, now_ns: u64) -> Slot {
        let due = self.due_ns(next);
        if now_ns <= due || policy == OverrunPolicy::CatchUp || self.period_ns == 0 {
            return Slot {
                cycle: next,
                skipped: 0,
                due_ns: due,
            };
        }
        let mut k = (now_ns - self.start_ns) / self.period_ns;
        let left = self.due_ns(k + 1) - now_ns;
        if left < self.period_ns / 4 {
            k += 1;
        }
        Slot {
            cycle: k,
            skipped: k - next,
            due_ns: self.due_ns(k),
        }
    }
}

/// How late each SYNC went out against its slot's due time, kept as a histogram of 1 µs
/// buckets (allocated at the first SYNC, nothing per cycle after), so that a run's figures
/// stand beside a timer's wake-up latency, cyclictest's measure.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LatenessHistogram {
    buckets: Vec<u32>,
    samples: u64,
    /// Beyond the histogram's range: counted, and their quantiles taken as the maximum.
    overflows: u64,
    max_ns: u64,
}

/// The histogram's range, µs (later SYNCs are overflows).
const LATENESS_RANGE_US: usize = 20_000;

/// A set of lateness figures, µs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Lateness {
    pub samples: u64,
    pub p50: f64,
    pub p99: f64,
    pub p99_9: f64,
    pub max: f64,
}

impl LatenessHistogram {
    pub fn record(&mut self, late_ns: u64) {
        if self.buckets.is_empty() {
            self.buckets = vec![0; LATENESS_RANGE_US];
        }
        let us = (late_ns / 1000) as usize;
        match self.buckets.get_mut(us) {
            Some(b) => *b += 1,
            None => self.overflows += 1,
        }
        self.samples += 1;
        self.max_ns = self.max_ns.max(late_ns);
    }

    /// Nearest-rank quantiles (rank round((n − 1) · p)), each the lower edge of its 1 µs
    /// bucket; none without samples.
    pub fn lateness(&self) -> Option<Lateness> {
        if self.samples == 0 {
            return None;
        }
        let max = self.max_ns as f64 / 1e3;
        let at = |p: f64| -> f64 {
            let rank = ((self.samples - 1) as f64 * p).round() as u64;
            let mut seen = 0u64;
            for (us, &n) in self.buckets.iter().enumerate() {
                seen += u64::from(n);
                if seen > rank {
                    return us as f64;
                }
            }
            max
        };
        Some(Lateness {
            samples: self.samples,
            p50: at(0.5),
            p99: at(0.99),
            p99_9: at(0.999),
            max,
        })
    }
}

/// The event kind of a skip.
pub const CYCLES_SKIPPED: &str = "cycles_skipped";

/// Slots `from .. from + count` skipped: the next cycle run is `from + count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Skip {
    pub from: u64,
    pub count: u64,
}

impl Skip {
    /// The cycle run after the skip.
    pub fn resumed_at(&self) -> u64 {
        self.from + self.count
    }

    /// The event's detail, which [`Skip::parse`] reads back: `3 cycle(s) skipped after an
    /// overrun: cycles 120 to 122 (t = 0.12 to 0.122 s); resumed at cycle 123 (t = 0.123 s)`.
    pub fn detail(&self, period_s: f64) -> String {
        let last = self.resumed_at() - 1;
        format!(
            "{} cycle(s) skipped after an overrun: cycles {} to {last} (t = {} to {} s); resumed at cycle {} (t = {} s)",
            self.count,
            self.from,
            self.from as f64 * period_s,
            last as f64 * period_s,
            self.resumed_at(),
            self.resumed_at() as f64 * period_s,
        )
    }

    /// The skip a `cycles_skipped` event's detail describes.
    pub fn parse(detail: &str) -> Result<Self, BadSkipEvent> {
        let bad = || BadSkipEvent(detail.to_owned());
        let number = |s: &str| s.parse::<u64>().map_err(|_| bad());
        let (count, rest) = detail.split_once(" cycle(s) skipped").ok_or_else(bad)?;
        let (_, rest) = rest.split_once("cycles ").ok_or_else(bad)?;
        let from = rest.split(' ').next().ok_or_else(bad)?;
        let skip = Self {
            from: number(from)?,
            count: number(count)?,
        };
        if skip.count == 0 {
            return Err(bad());
        }
        Ok(skip)
    }
}

/// A `cycles_skipped` event whose detail does not say which cycles.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("a cycles_skipped event that does not read 'N cycle(s) skipped ...: cycles A to B': '{0}'")]
pub struct BadSkipEvent(pub String);

#[cfg(test)]
mod tests {
    use super::*;

    const T: u64 = 1_000_000;

    fn grid() -> Schedule {
        Schedule {
            start_ns: 5 * T,
            period_ns: T,
        }
    }

    /// The SYNCs a loop sends between waking at `now` and its next sleep, when each cycle
    /// takes no time: (cycle, sent at) in order, the loop starting with slot `next` due.
    fn sent_before_sleeping(policy: OverrunPolicy, next: u64, now: u64) -> Vec<(u64, u64)> {
        let s = grid();
        let mut sent = vec![];
        let mut next = next;
        loop {
            let slot = s.next_slot(policy, next, now);
            if slot.due_ns > now {
                return sent;
            }
            sent.push((slot.cycle, now));
            next = slot.cycle + 1;
        }
    }

    #[test]
    fn a_stall_of_three_and_a_half_periods_skips_three_slots_or_sends_four_back_to_back() {
        let s = grid();
        // Slot 10 was due at start + 10 T; the loop woke 3.5 periods after that.
        let now = s.due_ns(10) + 3 * T + T / 2;
        assert_eq!(
            s.next_slot(OverrunPolicy::Skip, 10, now),
            Slot {
                cycle: 13,
                skipped: 3,
                due_ns: s.due_ns(13)
            }
        );
        assert_eq!(
            sent_before_sleeping(OverrunPolicy::Skip, 10, now),
            [(13, now)],
            "one SYNC, the slot it woke in"
        );
        assert_eq!(
            sent_before_sleeping(OverrunPolicy::CatchUp, 10, now),
            [(10, now), (11, now), (12, now), (13, now)],
            "slots 10 to 13, back to back"
        );
        // Either way the next SYNC is slot 14 on the grid.
        for policy in [OverrunPolicy::Skip, OverrunPolicy::CatchUp] {
            assert_eq!(s.next_slot(policy, 14, now).due_ns, s.due_ns(14));
        }
    }

    #[test]
    fn on_time_and_slightly_late_wake_ups_run_their_own_slot() {
        let s = grid();
        for policy in [OverrunPolicy::Skip, OverrunPolicy::CatchUp] {
            // Early: the slot is still ahead, nothing skipped.
            let early = s.next_slot(policy, 3, s.due_ns(3) - 1);
            assert_eq!((early.cycle, early.skipped), (3, 0));
            assert!(early.due_ns > s.due_ns(3) - 1);
            for late in [0, 1, T / 2, 3 * T / 4] {
                let slot = s.next_slot(policy, 3, s.due_ns(3) + late);
                assert_eq!((slot.cycle, slot.skipped), (3, 0), "{policy:?} late {late}");
            }
        }
    }

    #[test]
    fn a_slot_with_less_than_a_quarter_period_left_is_skipped_too() {
        let s = grid();
        // Woke 0.8 periods after slot 3's due time: 0.2 T left before slot 4's.
        let now = s.due_ns(3) + 4 * T / 5;
        let slot = s.next_slot(OverrunPolicy::Skip, 3, now);
        assert_eq!((slot.cycle, slot.skipped), (4, 1));
        assert_eq!(slot.due_ns, s.due_ns(4), "sleep until slot 4");
        assert!(sent_before_sleeping(OverrunPolicy::Skip, 3, now).is_empty());
        // Catch-up sends slot 3 now and slot 4 a fifth of a period later.
        assert_eq!(
            sent_before_sleeping(OverrunPolicy::CatchUp, 3, now),
            [(3, now)]
        );
    }

    #[test]
    fn skipped_sync_gaps_never_fall_below_a_quarter_period() {
        // Wake-ups at every phase of a period, after stalls of 0 to 60 periods: the SYNC
        // sent on waking and the next one on the grid are at least T/4 apart.
        let s = grid();
        for stall in 0..60 {
            for phase in (0..T).step_by((T / 97) as usize) {
                let now = s.due_ns(7) + stall * T + phase;
                let slot = s.next_slot(OverrunPolicy::Skip, 7, now);
                let sent_at = now.max(slot.due_ns);
                let next_due = s.due_ns(slot.cycle + 1);
                assert!(
                    next_due - sent_at >= T / 4,
                    "stall {stall} phase {phase}: {slot:?}"
                );
                // The slot run is the one of the time it is sent at (t = k·T on the grid).
                assert_eq!((sent_at - s.start_ns) / T, slot.cycle);
                assert_eq!(slot.cycle - 7, slot.skipped);
            }
        }
    }

    #[test]
    fn lateness_quantiles_are_read_like_a_sorted_list() {
        let mut h = LatenessHistogram::default();
        assert_eq!(h.lateness(), None);
        // 1000 SYNCs: 980 at 12.4 µs, 15 at 300 µs, 4 at 2 ms, one at 45 ms (an overflow).
        for (late_ns, n) in [
            (12_400, 980),
            (300_000, 15),
            (2_000_000, 4),
            (45_000_000, 1),
        ] {
            for _ in 0..n {
                h.record(late_ns);
            }
        }
        let l = h.lateness().unwrap();
        assert_eq!(l.samples, 1000);
        // Ranks round(999 · 0.5) = 500 and round(999 · 0.99) = 989 (the 300 µs ones,
        // 980..994), round(999 · 0.999) = 998 (the 2 ms ones, 995..998); buckets of 1 µs.
        assert_eq!(
            (l.p50, l.p99, l.p99_9, l.max),
            (12.0, 300.0, 2000.0, 45_000.0)
        );
    }

    #[test]
    fn a_skip_reads_back_from_its_event() {
        let skip = Skip {
            from: 120,
            count: 3,
        };
        let text = skip.detail(1e-3);
        assert!(text.starts_with("3 cycle(s) skipped"), "{text}");
        assert!(text.contains("resumed at cycle 123"), "{text}");
        assert_eq!(Skip::parse(&text), Ok(skip));
        assert!(Skip::parse("3 cycles skipped").is_err());
        assert!(Skip::parse("0 cycle(s) skipped after an overrun: cycles 5 to 4").is_err());
    }

    #[test]
    fn policies_read_from_their_names() {
        assert_eq!("skip".parse(), Ok(OverrunPolicy::Skip));
        assert_eq!("catch-up".parse(), Ok(OverrunPolicy::CatchUp));
        let e = "burst".parse::<OverrunPolicy>().unwrap_err().to_string();
        assert!(
            e.contains("'burst'") && e.contains("skip or catch-up"),
            "{e}"
        );
    }
}
