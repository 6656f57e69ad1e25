//! `hil conformance`: check whatever answers on a bus against the protocol, as a lab checks a
//! new DAQ box. One pass/fail line per rule, with the figure measured.
//!
//! The checks drive the DAQ in real time (SYNC every period) and only ever command small
//! voltages (±0.5 V for some tens of ms), so a real bench is not put at risk; everything ends
//! with 0 V, a disable and an e-stop.
//!
//! The safety rules (watchdog, e-stop) check behaviour, not only flags: the DAQ is driving
//! when the trip comes, and the encoders must stand still once a few of the plant's time
//! constants have passed since it, so a DAQ that reports the trip but keeps applying the
//! voltage fails them.

pub mod canopen;

use anyhow::Result;
use bus::clock::{monotonic_ns, sleep_until_monotonic};
use bus::{BusEvent, CanBus};
use hil_analysis::stats::Percentiles;
use protocol::messages::{ControlRequest, EStop, NodeControl, PROTOCOL_VERSION};
use protocol::{
    encode, id, Command, EStopReason, Feedback, Heartbeat, Message, NodeId, NodeState, Receiver,
    Sender, SkipPolicy, Sync,
};
use std::time::Duration;

/// One rule's verdict.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Verdict {
    pub rule: &'static str,
    pub pass: bool,
    pub figure: String,
}

#[derive(Debug)]
pub struct Options {
    pub period_ms: f64,
    /// Feedback must answer SYNC within this, µs (p99).
    pub latency_bound_us: f64,
    /// The watchdog time the DAQ is configured with, ms.
    pub watchdog_ms: u16,
}

struct Tester<'a> {
    bus: &'a mut dyn CanBus,
    rx: Receiver,
    tx: Sender,
    cycle: u16,
    period_ns: u64,
    next_sync: u64,
    heartbeats: Vec<(u64, Heartbeat)>,
    bad_frames: u64,
}

/// What one SYNC brought back.
struct Answer {
    feedback: Option<Feedback>,
    latency_ns: u64,
    /// Feedback frames that came in meanwhile for an earlier SYNC (late ones).
    late: u32,
    /// Feedback frames whose echo is of no SYNC sent yet.
    wrong_echo: u32,
}

/// What a feedback's SYNC echo says, against the cycle of the SYNC just sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Echo {
    /// The answer to this SYNC.
    This,
    /// An answer to an earlier SYNC, come late. However late (a DAQ stalled for several
    /// periods answers them in a burst), lateness is the timing rule's to judge, not a wrong
    /// echo. The echo is a byte: half its range behind, half ahead.
    Earlier,
    /// An echo of a SYNC not sent yet: wrong.
    Wrong,
}

fn echo_of(sent: u16, echo: u8) -> Echo {
    match (sent as u8).wrapping_sub(echo) {
        0 => Echo::This,
        1..=127 => Echo::Earlier,
        _ => Echo::Wrong,
    }
}

impl Tester<'_> {
    fn send(&mut self, m: Message) -> Result<()> {
        self.bus.send(&self.tx.encode(&m))?;
        Ok(())
    }

    fn note(&mut self, f: &protocol::CanFrame, at: u64) -> Option<Message> {
        match self.rx.accept(f) {
            Ok(a) => {
                if let Message::Heartbeat(h) = a.message {
                    if h.node == NodeId::Daq {
                        self.heartbeats.push((at, h));
                    }
                }
                Some(a.message)
            }
            Err(_) => {
                if matches!(f.id(), id::FEEDBACK | id::HEARTBEAT_DAQ) {
                    self.bad_frames += 1;
                }
                None
            }
        }
    }

    /// Listen for `ms` without sending.
    fn listen(&mut self, ms: f64) -> Result<()> {
        let end = monotonic_ns() + (ms * 1e6) as u64;
        while monotonic_ns() < end {
            interrupted()?;
            let left = Duration::from_nanos(end.saturating_sub(monotonic_ns()));
            if let Some(BusEvent::Frame(f)) = self.bus.recv(Some(left))? {
                self.note(&f.frame, monotonic_ns());
            }
        }
        Ok(())
    }

    /// One period: SYNC on its deadline, the feedback, then `command` if any.
    fn cycle(&mut self, command: Option<Command>) -> Result<Answer> {
        interrupted()?;
        sleep_until_monotonic(self.next_sync);
        self.next_sync = self.next_sync.max(monotonic_ns()) + self.period_ns;
        let k = self.cycle;
        self.cycle = self.cycle.wrapping_add(1);
        let t0 = monotonic_ns();
        self.send(Message::Sync(Sync { cycle: k }))?;
        let mut answer = Answer {
            feedback: None,
            latency_ns: 0,
            late: 0,
            wrong_echo: 0,
        };
        let deadline = t0 + self.period_ns * 8 / 10;
        while answer.feedback.is_none() {
            let left = deadline.saturating_sub(monotonic_ns());
            if left == 0 {
                break;
            }
            let Some(BusEvent::Frame(f)) = self.bus.recv(Some(Duration::from_nanos(left)))? else {
                break;
            };
            let at = monotonic_ns();
            if let Some(Message::Feedback(fb)) = self.note(&f.frame, at) {
                match echo_of(k, fb.sync_echo) {
                    Echo::This => {
                        answer.feedback = Some(fb);
                        answer.latency_ns = at - t0;
                    }
                    Echo::Earlier => answer.late += 1,
                    Echo::Wrong => answer.wrong_echo += 1,
                }
            }
        }
        if let Some(c) = command {
            self.send(Message::Command(c))?;
        }
        Ok(answer)
    }

    fn enable(&mut self, watchdog_ms: u16) -> Result<Option<NodeState>> {
        self.send(Message::NodeControl(NodeControl {
            request: ControlRequest::Enable,
            watchdog_ms,
        }))?;
        let before = self.heartbeats.len();
        let end = monotonic_ns() + 200_000_000;
        while monotonic_ns() < end {
            interrupted()?;
            if let Some(BusEvent::Frame(f)) = self.bus.recv(Some(Duration::from_millis(10)))? {
                self.note(&f.frame, monotonic_ns());
            }
            if let Some((_, h)) = self.heartbeats[before..]
                .iter()
                .find(|(_, h)| h.state == NodeState::Operational)
            {
                return Ok(Some(h.state));
            }
        }
        Ok(self.heartbeats.last().map(|(_, h)| h.state))
    }

    /// 0 V, a disable and an e-stop, each tried even when one before it failed (a bus error
    /// may be passing); the first error is returned.
    fn leave_safe(&mut self) -> Result<()> {
        let sent = [
            self.send(Message::Command(Command::zero())),
            self.send(Message::NodeControl(NodeControl {
                request: ControlRequest::Disable,
                watchdog_ms: 0,
            })),
            self.send(Message::EStop(EStop {
                source: NodeId::Controller as u8,
                reason: EStopReason::Shutdown,
            })),
        ];
        sent.into_iter().collect()
    }

    fn latest_heartbeat(&self) -> Option<&Heartbeat> {
        self.heartbeats.last().map(|(_, h)| h)
    }

    /// How far the shafts move over [`SETTLE_WINDOW_MS`] from `SETTLE_AFTER_TM` time constants
    /// after `off_at_ns` (0 V commands until then and during it): the largest change of counts
    /// between the first and the last answered cycle of the window; `None` with fewer than
    /// two answers.
    fn motion_after(&mut self, off_at_ns: u64) -> Result<Option<i32>> {
        let from = off_at_ns + (SETTLE_AFTER_TM * SLOWEST_TM_S * 1e9) as u64;
        while monotonic_ns() < from {
            self.cycle(Some(zero()))?;
        }
        let end = from + (SETTLE_WINDOW_MS * 1e6) as u64;
        let mut answered = vec![];
        while monotonic_ns() < end {
            answered.extend(self.cycle(Some(zero()))?.feedback.map(|f| f.counts));
        }
        Ok(match (answered.first(), answered.last()) {
            (Some(a), Some(b)) if answered.len() >= 2 => (0..2)
                .map(|i| (i32::from(b[i]) - i32::from(a[i])).abs())
                .max(),
            _ => None,
        })
    }
}

/// The rules were stopped by SIGINT or SIGTERM (`bus::shutdown`), carrying the signal.
#[derive(Debug, thiserror::Error)]
#[error("stopped by signal {0} (the DAQ was left at 0 V, disabled and e-stopped)")]
pub struct Interrupted(pub i32);

/// An error once SIGINT or SIGTERM asked for a stop, so the rules end at once.
pub(crate) fn interrupted() -> Result<()> {
    if bus::shutdown::requested() {
        return Err(Interrupted(bus::shutdown::signal()).into());
    }
    Ok(())
}

/// Run `rules` on `tester`, then `leave_safe` however they ended: an error (a bus error among
/// them), an interruption or a panic, which goes on unwinding once the DAQ was told to stop.
/// The rules' error comes first; else the safe exit's.
pub(crate) fn then_leave_safe<T>(
    tester: &mut T,
    rules: impl FnOnce(&mut T) -> Result<()>,
    leave_safe: impl FnOnce(&mut T) -> Result<()>,
) -> Result<()> {
    let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| rules(tester)));
    let left = leave_safe(tester);
    match ran {
        Ok(ran) => ran.and(left),
        Err(panic) => std::panic::resume_unwind(panic),
    }
}

fn zero() -> Command {
    Command::from_volts(true, [0.0, 0.0])
}

/// The slowest mechanical time constant of the plants checked: SRV02 units measure Tm up to
/// 0.048 s with the pantograph's links on (pantograph-model.md §1).
pub(crate) const SLOWEST_TM_S: f64 = 0.05;

/// Once the outputs are off, the shafts coast down as e^(−t/Tm): from 5 Tm on, a shaft that was
/// turning at ω0 = Km·0.5 V ≈ 0.77 rad/s covers at most ω0·Tm·e^−5 ≈ 0.0003 rad, under a
/// count (4096 per revolution), in all the time after. Still driven at 0.5 V it covers
/// ω0·0.1 s ≈ 0.077 rad ≈ 50 counts in the window.
pub(crate) const SETTLE_AFTER_TM: f64 = 5.0;
pub(crate) const SETTLE_WINDOW_MS: f64 = 100.0;
/// A shaft at rest may still sit on a count boundary.
pub(crate) const SETTLED_COUNTS: i32 = 1;

/// 0.5 V on both axes, `sign` the way.
fn drive(sign: f64) -> Command {
    Command::from_volts(true, [0.5 * sign, 0.5 * sign])
}

/// SYNCs the timing rule sends, at 0 V.
pub(crate) const TIMING_SYNCS: usize = 1000;

/// The timing rule's cycles: `cycle` runs one SYNC and gives the answer's latency, or `None`
/// when the DAQ did not answer within the deadline. The latencies in µs, and how many SYNCs
/// went unanswered.
pub(crate) fn sync_latencies(
    mut cycle: impl FnMut() -> Result<Option<u64>>,
) -> Result<(Vec<f64>, usize)> {
    let (mut lat_us, mut missing) = (Vec::with_capacity(TIMING_SYNCS), 0);
    for _ in 0..TIMING_SYNCS {
        match cycle()? {
            Some(ns) => lat_us.push(ns as f64 / 1e3),
            None => missing += 1,
        }
    }
    Ok((lat_us, missing))
}

/// The rule of [`TIMING_SYNCS`] SYNCs answered in time: a shared machine stalls now and then,
/// so up to 1 % may go unanswered within the deadline (counted, and shown); the p99 latency of
/// the answers must hold `bound_us`. Whether it passes, and the latency figures.
pub(crate) fn answered_in_time(lat_us: &[f64], missing: usize, bound_us: f64) -> (bool, String) {
    let p = Percentiles::of(lat_us);
    (
        missing <= 10 && p.p99 <= bound_us,
        format!(
            "latency p50 {:.0} us, p99 {:.0} us, max {:.0} us (bound p99 {bound_us} us)",
            p.p50, p.p99, p.max
        ),
    )
}

fn motion_figure(moved: Option<i32>) -> String {
    moved.map_or("not measured (fewer than 2 answers)".to_owned(), |m| {
        format!("{m} counts")
    })
}

/// Run every check against the DAQ on `bus`. However the rules end (a verdict, a bus error, a
/// panic, SIGINT or SIGTERM), the DAQ is left safe: 0 V, disabled, e-stopped.
pub fn check(bus: &mut dyn CanBus, opts: &Options) -> Result<Vec<Verdict>> {
    let period_ns = (opts.period_ms * 1e6) as u64;
    let mut t = Tester {
        bus,
        rx: Receiver::new(SkipPolicy::AcceptAndCount),
        tx: Sender::new(),
        cycle: 0,
        period_ns,
        next_sync: monotonic_ns(),
        heartbeats: vec![],
        bad_frames: 0,
    };
    let mut out = vec![];
    then_leave_safe(&mut t, |t| rules(t, opts, &mut out), Tester::leave_safe)?;
    Ok(out)
}

/// The rules, in order, each verdict into `out`.
fn rules(t: &mut Tester, opts: &Options, out: &mut Vec<Verdict>) -> Result<()> {
    let mut verdict = |rule, pass, figure: String| out.push(Verdict { rule, pass, figure });

    // 1. Heartbeat: present, at its rate, right version.
    t.listen(550.0)?;
    let times: Vec<u64> = t.heartbeats.iter().map(|(at, _)| *at).collect();
    let gaps: Vec<f64> = times
        .windows(2)
        .map(|w| (w[1] - w[0]) as f64 / 1e6)
        .collect();
    let mean = if gaps.is_empty() {
        f64::NAN
    } else {
        gaps.iter().sum::<f64>() / gaps.len() as f64
    };
    let version_ok = t
        .heartbeats
        .iter()
        .all(|(_, h)| h.protocol_version == PROTOCOL_VERSION);
    verdict(
        "heartbeat every 100 ms",
        gaps.len() >= 3 && (80.0..=120.0).contains(&mean) && version_ok,
        format!("{} heartbeats in 550 ms, mean interval {mean:.1} ms, protocol version ok: {version_ok}", times.len()),
    );
    if t.heartbeats.is_empty() {
        verdict(
            "DAQ present",
            false,
            "no heartbeat from node 2: nothing to check".into(),
        );
        return Ok(());
    }

    // 2. Enable.
    let state = t.enable(opts.watchdog_ms)?;
    verdict(
        "enable makes it operational",
        state == Some(NodeState::Operational),
        format!("state after enable: {state:?}"),
    );

    // 3. Feedback answers SYNC, echo, counters and CRCs right.
    let (mut echo_bad, mut late) = (0, 0);
    let (lat_us, missing) = sync_latencies(|| {
        let a = t.cycle(Some(zero()))?;
        echo_bad += a.wrong_echo;
        late += a.late;
        Ok(a.feedback.map(|_| a.latency_ns))
    })?;
    let (pass, latency) = answered_in_time(&lat_us, missing, opts.latency_bound_us);
    verdict(
        "feedback answers SYNC in time",
        pass,
        format!(
            "{TIMING_SYNCS} SYNCs: {missing} not answered within 0.8 period ({late} answers late), {latency}"
        ),
    );
    let rej = t.rx.stats().rejected.clone();
    let lost = t.rx.stats().lost_total();
    verdict(
        "echo, alive counters and CRCs right",
        echo_bad == 0 && t.bad_frames == 0 && lost == 0,
        format!(
            "{echo_bad} wrong echoes, {} bad frames from the DAQ ({rej:?}), {lost} lost by counter",
            t.bad_frames
        ),
    );

    // 4. A positive command turns the shaft the positive way (counts up). The first and the
    // last answered cycles of the drive are compared, so a SYNC lost to a stall of the
    // machine does not decide the rule.
    // Each motion rule starts from a DAQ enabled again: a stall of the machine longer than the
    // watchdog during the rule before must not decide this one (a latched, silent DAQ would
    // fail it, and let the bad-CRC rule below pass for nothing).
    t.enable(opts.watchdog_ms)?;
    let mut answered = vec![];
    for _ in 0..51 {
        let a = t.cycle(Some(Command::from_volts(true, [0.5, 0.5])))?;
        answered.extend(a.feedback.map(|f| f.counts));
    }
    answered.extend(t.cycle(Some(zero()))?.feedback.map(|f| f.counts));
    for _ in 0..100 {
        t.cycle(Some(zero()))?;
    }
    let moved = match (answered.first(), answered.last()) {
        (Some(b), Some(a)) if answered.len() >= 2 => [
            i32::from(a[0]) - i32::from(b[0]),
            i32::from(a[1]) - i32::from(b[1]),
        ],
        _ => [0, 0],
    };
    verdict(
        "+0.5 V for 50 ms counts up",
        moved[0] > 0 && moved[1] > 0,
        format!(
            "counts moved by {moved:?} ({} of 52 cycles answered)",
            answered.len()
        ),
    );

    // 5. Rejected frames are not acted on: a command with a bad CRC, then silence about it.
    // First let the shaft come to rest (counts unchanged for 30 cycles, at most 2 s).
    t.enable(opts.watchdog_ms)?;
    let mut rest = None;
    let mut same = 0;
    for _ in 0..2000 {
        let now = t.cycle(Some(zero()))?.feedback.map(|f| f.counts);
        same = if now.is_some() && now == rest {
            same + 1
        } else {
            0
        };
        rest = now;
        if same >= 30 {
            break;
        }
    }
    let rejected_before = t.latest_heartbeat().map_or(0, |h| h.rejected_frames);
    let mut bad = encode(&Message::Command(Command::from_volts(true, [3.0, 3.0])), 9);
    bad.data_mut()[0] ^= 0xFF;
    t.cycle(None)?;
    t.bus.send(&bad)?;
    for _ in 0..10 {
        t.cycle(None)?;
    }
    // The first answer after it: a loaded machine may miss one, and more cycles at 0 V move
    // no shaft at rest.
    let mut still = None;
    for _ in 0..20 {
        still = t.cycle(Some(zero()))?.feedback.map(|f| f.counts);
        if still.is_some() {
            break;
        }
    }
    t.listen(150.0)?;
    t.next_sync = monotonic_ns();
    let rejected_after = t.latest_heartbeat().map_or(0, |h| h.rejected_frames);
    let crc_flag = t
        .latest_heartbeat()
        .is_some_and(|h| h.faults.crc_errors_seen);
    // Acted on, 3 V for the 10 ms until the watchdog-free silence ends moves a shaft at rest by
    // Km·3·h²/(2·Tm) ≈ 0.009 rad ≈ 6 counts (nominal SRV02); at rest it moves by none. One
    // count of slack for a shaft that was still creeping across a count boundary.
    let drift = match (rest, still) {
        (Some(a), Some(b)) => (0..2)
            .map(|i| (i32::from(a[i]) - i32::from(b[i])).abs())
            .max()
            .unwrap_or(0),
        _ => i32::MAX,
    };
    verdict(
        "a frame with a bad CRC is not acted on",
        drift <= 1 && crc_flag && rejected_after > rejected_before,
        format!(
            "counts before {rest:?}, after {still:?}; rejected count {rejected_before} -> {rejected_after}, CRC flag {crc_flag}"
        ),
    );

    // 6. The watchdog trips on silence, latches, and the shafts stop. The DAQ is driving
    // (+0.5 V) when the commands stop, so outputs left on keep the shafts turning.
    t.enable(opts.watchdog_ms)?;
    for _ in 0..20 {
        t.cycle(Some(drive(1.0)))?;
    }
    let silence_start = monotonic_ns();
    let mut tripped_after_ms = None;
    for _ in 0..(3 * u32::from(opts.watchdog_ms)).max(60) {
        let a = t.cycle(None)?;
        if tripped_after_ms.is_none() && a.feedback.is_some_and(|f| f.status.output_disabled) {
            tripped_after_ms = Some((monotonic_ns() - silence_start) as f64 / 1e6);
        }
    }
    // Without a trip reported, the watchdog's own time stands for it.
    let off_at =
        silence_start + (tripped_after_ms.unwrap_or(f64::from(opts.watchdog_ms)) * 1e6) as u64;
    // Commands again: it must stay off until an explicit enable.
    let mut latched = true;
    for _ in 0..30 {
        let a = t.cycle(Some(zero()))?;
        if a.feedback.is_some_and(|f| !f.status.output_disabled) {
            latched = false;
        }
    }
    let hb_flag = t
        .latest_heartbeat()
        .is_some_and(|h| h.faults.watchdog_tripped);
    let moved = t.motion_after(off_at)?;
    // A DAQ that keeps driving is stopped here, not left running until the next rule.
    t.send(Message::NodeControl(NodeControl {
        request: ControlRequest::Disable,
        watchdog_ms: 0,
    }))?;
    let stopped = moved.is_some_and(|m| m <= SETTLED_COUNTS);
    let wd = f64::from(opts.watchdog_ms);
    verdict(
        "the watchdog trips on silence and latches",
        tripped_after_ms.is_some_and(|ms| ms <= 2.0 * wd + 2.0 * opts.period_ms)
            && latched
            && hb_flag
            && stopped,
        format!(
            "outputs off {} after the last command (watchdog {wd} ms), latched: {latched}, heartbeat flag: {hb_flag}, shafts moved {} over {SETTLE_WINDOW_MS} ms from {SETTLE_AFTER_TM} Tm after",
            tripped_after_ms.map_or("never".to_owned(), |ms| format!("{ms:.1} ms")),
            motion_figure(moved)
        ),
    );

    // 7. The e-stop latches and the shafts stop. Driving the other way (−0.5 V) when it comes,
    // and commanded so after it.
    t.enable(opts.watchdog_ms)?;
    for _ in 0..20 {
        t.cycle(Some(drive(-1.0)))?;
    }
    t.send(Message::EStop(EStop {
        source: NodeId::Controller as u8,
        reason: EStopReason::Operator,
    }))?;
    let estop_at = monotonic_ns();
    // Every answered cycle must show the outputs off (a late answer is not held against it).
    let (mut off, mut answered) = (0, 0);
    for _ in 0..30 {
        if let Some(f) = t.cycle(Some(drive(-1.0)))?.feedback {
            answered += 1;
            if f.status.output_disabled {
                off += 1;
            }
        }
    }
    t.listen(120.0)?;
    t.next_sync = monotonic_ns();
    let estop_flag = t
        .latest_heartbeat()
        .is_some_and(|h| h.faults.estop_latched && h.state == NodeState::Fault);
    let moved = t.motion_after(estop_at)?;
    let stopped = moved.is_some_and(|m| m <= SETTLED_COUNTS);
    verdict(
        "an e-stop latches 0 V",
        answered >= 20 && off == answered && estop_flag && stopped,
        format!(
            "outputs off in {off} of {answered} answered cycles after the e-stop with commands going on, heartbeat flag: {estop_flag}, shafts moved {} over {SETTLE_WINDOW_MS} ms from {SETTLE_AFTER_TM} Tm after",
            motion_figure(moved)
        ),
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::inproc::InProcHub;

    #[test]
    fn an_answer_five_periods_late_is_late_not_a_wrong_echo() {
        // A DAQ stalled for 5 periods answers SYNC k-5 while SYNC k is out (CI saw it under
        // load): late, for the timing rule; only an echo of a SYNC not yet sent is wrong.
        assert_eq!(echo_of(300, 300u16 as u8), Echo::This);
        assert_eq!(echo_of(300, 295u16 as u8), Echo::Earlier);
        assert_eq!(echo_of(3, 254), Echo::Earlier, "across the byte's wrap");
        assert_eq!(echo_of(300, 301u16 as u8), Echo::Wrong);
        assert_eq!(echo_of(0, 1), Echo::Wrong);
    }
    use bus::log::{read_log, EventRecord, EVENTS_TOPIC};
    use bus::{BusError, TxStats};

    /// How the bus between the checks and the DAQ misbehaves, once.
    #[derive(Clone, Copy)]
    enum Breaks {
        /// The send fails (a full transmit queue, as a loaded bus gives).
        Error,
        /// The send panics (a bug in a rule).
        Panic,
    }

    /// A bus that misbehaves once while the DAQ is driving: at the send after the
    /// `after`-th command of a nonzero voltage, which only the ±0.5 V rules send.
    struct Breaking {
        inner: Box<dyn CanBus>,
        driving: u32,
        after: u32,
        how: Breaks,
        broken: bool,
    }

    impl CanBus for Breaking {
        fn send(&mut self, frame: &protocol::CanFrame) -> Result<(), BusError> {
            if !self.broken {
                if let Ok(Message::Command(c)) = protocol::decode(frame).map(|d| d.message) {
                    self.driving += u32::from(c.millivolts != [0, 0]);
                }
                if self.driving > self.after {
                    self.broken = true;
                    match self.how {
                        Breaks::Error => {
                            return Err(BusError::TxQueueFull {
                                bus: "test".into(),
                                attempts: 3,
                            })
                        }
                        Breaks::Panic => panic!("a rule panicked while the DAQ was driving"),
                    }
                }
            }
            self.inner.send(frame)
        }
        fn recv(&mut self, timeout: Option<Duration>) -> Result<Option<BusEvent>, BusError> {
            self.inner.recv(timeout)
        }
        fn name(&self) -> &str {
            "breaking"
        }
        fn tx_stats(&self) -> TxStats {
            self.inner.tx_stats()
        }
    }

    /// The checks against the emulator in real time, over a bus that breaks mid-rule while
    /// the outputs are at ±0.5 V; how `check` ended ("ok", "error" or "panic"), whether the
    /// bus broke, and the DAQ's events from its log.
    fn broken_mid_rule(how: Breaks) -> (&'static str, bool, Vec<EventRecord>) {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("plant.mcap");
        let hub = InProcHub::new();
        let config = plant_emulator::EmulatorConfig {
            mode: plant_emulator::Mode::Realtime,
            ..Default::default()
        };
        let plant = plant_emulator_io::run::EmulatorThread::spawn(
            config,
            Some(log.clone()),
            Box::new(hub.endpoint("daq")),
        );
        let mut bus = Breaking {
            inner: Box::new(hub.endpoint("tester")),
            driving: 0,
            after: 5,
            how,
            broken: false,
        };
        let opts = Options {
            period_ms: 1.0,
            latency_bound_us: 1e6,
            watchdog_ms: 20,
        };
        let returned = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            check(&mut bus, &opts).is_ok()
        }));
        plant.stop().unwrap();
        let events = read_log(&log)
            .unwrap()
            .decode::<EventRecord>(EVENTS_TOPIC)
            .unwrap()
            .into_iter()
            .map(|(_, e)| e)
            .collect();
        let ended = match returned {
            Ok(true) => "ok",
            Ok(false) => "error",
            Err(_) => "panic",
        };
        (ended, bus.broken, events)
    }

    /// After the last enable, the DAQ was disabled and e-stopped by the tester's shutdown.
    fn left_safe(events: &[EventRecord]) -> bool {
        let last_enable = events.iter().rposition(|e| e.kind == "enabled");
        let after = &events[last_enable.map_or(0, |i| i + 1)..];
        after.iter().any(|e| e.kind == "disabled")
            && after
                .iter()
                .any(|e| e.kind == "estop_latched" && e.detail.contains("Shutdown"))
    }

    #[test]
    fn a_bus_error_mid_rule_still_leaves_the_daq_at_0_v_disabled_and_e_stopped() {
        let (ended, broke, events) = broken_mid_rule(Breaks::Error);
        assert!(broke, "the bus never broke: no rule drove the DAQ");
        assert_eq!(
            ended, "error",
            "the bus error ends the checks with an error"
        );
        assert!(left_safe(&events), "events after the break: {events:?}");
    }

    #[test]
    fn a_panic_mid_rule_still_leaves_the_daq_at_0_v_disabled_and_e_stopped() {
        let (ended, broke, events) = broken_mid_rule(Breaks::Panic);
        assert!(broke, "the bus never broke: no rule drove the DAQ");
        assert_eq!(
            ended, "panic",
            "the panic goes on unwinding once the DAQ is safe"
        );
        assert!(left_safe(&events), "events after the break: {events:?}");
    }
}
