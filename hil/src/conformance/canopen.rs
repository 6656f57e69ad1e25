//! `hil conformance --daq canopen` and `--daq cia402`: a CANopen plant (the device map's I/O
//! module and encoders, or the drive map's CiA 402 drives) checked before a lab trusts it,
//! one pass/fail line per rule with its figure: identity and device types (the controller's
//! own start-up sequence, so what passes here is what the controller accepts); for drives, the
//! power state machine walked to operation enabled; TPDOs answering each SYNC in time,
//! heartbeats at their producer times, and the outputs going to their error value (or the
//! drives stopping) when the master's heartbeat stops, seen as the encoder counts settling.
//! Only ±0.5 V (or its torque) is ever commanded; everything ends with 0 V and NMT stop. The
//! plant's frames are the controller's own ([`controller::canopen::Plant`]).

use crate::conformance::{
    answered_in_time, sync_latencies, Options, Verdict, SETTLED_COUNTS, SETTLE_AFTER_TM,
    SETTLE_WINDOW_MS, SLOWEST_TM_S, TIMING_SYNCS,
};
use anyhow::Result;
use bus::clock::{monotonic_ns, sleep_until_monotonic};
use bus::{BusEvent, CanBus};
use canopen::configure::Progress;
use canopen::{CanopenMessage, NmtCommand, NmtState, NodeId};
use controller::canopen::{IoPlant, Plant, TpdoIn};
use controller::cia402::DrivePlant;
use protocol::CanFrame;
use std::time::Duration;

struct Tester<'a, P: Plant> {
    bus: &'a mut dyn CanBus,
    plant: P,
    period_ns: u64,
    next_sync: u64,
    /// Send the master's heartbeat (the last rule stops it).
    heartbeat: bool,
    next_heartbeat: u64,
    /// Heartbeats heard: (time, node, state).
    heartbeats: Vec<(u64, NodeId, NmtState)>,
    emcy: Vec<(NodeId, u16)>,
}

/// What one SYNC brought back: both positions and the latency of the later one.
struct Answer {
    positions: Option<[i32; 2]>,
    latency_ns: u64,
}

impl<P: Plant> Tester<'_, P> {
    fn send(&mut self, m: CanopenMessage) -> Result<()> {
        self.bus.send(&m.encode())?;
        Ok(())
    }

    /// Heartbeats and EMCY noted; the message decoded.
    fn note(&mut self, f: &CanFrame, at: u64) -> Option<CanopenMessage> {
        let m = CanopenMessage::decode(f).ok()?;
        match m {
            CanopenMessage::Heartbeat { node, state } => self.heartbeats.push((at, node, state)),
            CanopenMessage::Emcy {
                node, error_code, ..
            } if error_code != 0 => self.emcy.push((node, error_code)),
            _ => {}
        }
        Some(m)
    }

    fn master_heartbeat(&mut self) -> Result<()> {
        let now = monotonic_ns();
        if self.heartbeat && now >= self.next_heartbeat {
            self.next_heartbeat = now + u64::from(self.plant.master_heartbeat_ms()) * 1_000_000;
            self.send(CanopenMessage::Heartbeat {
                node: self.plant.master(),
                state: NmtState::Operational,
            })?;
        }
        Ok(())
    }

    /// The master's start-up sequence: the identities, or the line that refused the plant.
    fn configure(&mut self) -> Result<std::result::Result<Vec<String>, String>> {
        let mut c = self.plant.configurator();
        let mut out = vec![];
        c.start(monotonic_ns(), &mut out);
        let mut identities = vec![];
        loop {
            crate::conformance::interrupted()?;
            for f in out.drain(..) {
                self.bus.send(&f)?;
            }
            self.master_heartbeat()?;
            if c.started() {
                return Ok(Ok(identities));
            }
            let now = monotonic_ns();
            if let Err(e) = c.poll(now, &mut out) {
                return Ok(Err(e.to_string()));
            }
            let Some(BusEvent::Frame(f)) = self.bus.recv(Some(Duration::from_millis(5)))? else {
                continue;
            };
            let at = monotonic_ns();
            let Some(m) = self.note(&f.frame, at) else {
                continue;
            };
            match c.on_message(at, &m, &mut out) {
                Err(e) => return Ok(Err(e.to_string())),
                Ok(Some(Progress::AllBooted)) => {
                    c.configure(at, &mut out);
                }
                Ok(Some(Progress::Identified {
                    node,
                    role,
                    device_type,
                    identity,
                })) => identities.push(format!(
                    "{node} ({role}): 0x{device_type:08X}, vendor {}",
                    identity.vendor.map_or("-".into(), |v| format!("0x{v:08X}"))
                )),
                Ok(_) => {}
            }
        }
    }

    fn send_all(&mut self, frames: Vec<CanFrame>) -> Result<()> {
        for f in frames {
            self.bus.send(&f)?;
        }
        Ok(())
    }

    /// One period: SYNC on its deadline, both TPDOs until 0.8 period, then the plant's
    /// command of `volts` on both outputs (`None`: the plant's step toward ready instead).
    fn cycle(&mut self, volts: Option<f64>) -> Result<Answer> {
        crate::conformance::interrupted()?;
        sleep_until_monotonic(self.next_sync);
        self.next_sync = self.next_sync.max(monotonic_ns()) + self.period_ns;
        self.master_heartbeat()?;
        let t0 = monotonic_ns();
        let mut out = vec![];
        if volts.is_none() {
            // The plant's step: its own SYNC first, then its controlwords.
            self.plant.prepare(&mut out);
        } else {
            out.push(CanopenMessage::Sync { counter: None }.encode());
        }
        let sync = out.remove(0);
        self.bus.send(&sync)?;
        let mut got: [Option<i32>; 2] = [None; 2];
        let mut latency_ns = 0;
        let deadline = t0 + self.period_ns * 8 / 10;
        while got.iter().any(Option::is_none) {
            let left = deadline.saturating_sub(monotonic_ns());
            if left == 0 {
                break;
            }
            let Some(BusEvent::Frame(f)) = self.bus.recv(Some(Duration::from_nanos(left)))? else {
                break;
            };
            let at = monotonic_ns();
            if let Some(CanopenMessage::Tpdo {
                node,
                number: 1,
                data,
                len,
            }) = self.note(&f.frame, at)
            {
                match self.plant.tpdo(node, &data[..usize::from(len)]) {
                    TpdoIn::Position { joint, counts } | TpdoIn::Fault { joint, counts, .. } => {
                        got[joint] = Some(counts);
                        latency_ns = at - t0;
                    }
                    TpdoIn::NotOurs | TpdoIn::Malformed => {}
                }
            }
        }
        if let Some(v) = volts {
            self.plant.drive(Some([v, v]), &mut out);
        }
        self.send_all(out)?;
        Ok(Answer {
            positions: match got {
                [Some(a), Some(b)] => Some([a, b]),
                _ => None,
            },
            latency_ns,
        })
    }

    /// The largest change of either encoder's counts over `cycles` periods at `volts`.
    fn motion(&mut self, cycles: usize, volts: f64) -> Result<Option<i32>> {
        let mut answered = vec![];
        for _ in 0..cycles {
            answered.extend(self.cycle(Some(volts))?.positions);
        }
        Ok(match (answered.first(), answered.last()) {
            (Some(a), Some(b)) if answered.len() >= 2 => {
                (0..2).map(|i| (b[i].wrapping_sub(a[i])).abs()).max()
            }
            _ => None,
        })
    }

    /// 0 V (drives: quick stop, disable voltage), then NMT stop of every node, each tried
    /// even when one before it failed; the first error is returned.
    fn stop(&mut self) -> Result<()> {
        let mut out = vec![];
        self.plant.stop(true, &mut out);
        let mut sent: Vec<Result<()>> = out
            .into_iter()
            .map(|f| self.bus.send(&f).map_err(anyhow::Error::from))
            .collect();
        let nodes: Vec<NodeId> = self
            .plant
            .configurator()
            .nodes()
            .iter()
            .map(|(n, _)| *n)
            .collect();
        for n in nodes {
            sent.push(self.send(CanopenMessage::Nmt {
                command: NmtCommand::Stop,
                node: Some(n),
            }));
        }
        sent.into_iter().collect()
    }
}

/// Whether heartbeats at `times_ns` keep the producer time `producer_ms`, with the median and
/// the mean interval, ms. Judged by the median, within 20 %: a producer at the wrong period
/// moves it, one stall of a shared machine (a late heartbeat, then an early one) does not.
fn heartbeat_period(times_ns: &[u64], producer_ms: u16) -> (bool, f64, f64) {
    let mut gaps: Vec<f64> = times_ns
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]) as f64 / 1e6)
        .collect();
    let mean = gaps.iter().sum::<f64>() / gaps.len().max(1) as f64;
    gaps.sort_by(f64::total_cmp);
    let median = gaps.get(gaps.len() / 2).copied().unwrap_or(f64::NAN);
    let p = f64::from(producer_ms);
    (
        gaps.len() >= 3 && (median - p).abs() <= 0.2 * p,
        median,
        mean,
    )
}

/// Run every check against the CANopen plant of `map` on `bus`.
pub fn check(
    bus: &mut dyn CanBus,
    map: canopen::DeviceMap,
    opts: &Options,
) -> Result<Vec<Verdict>> {
    check_plant(bus, IoPlant::new(map), opts)
}

/// Run every check against the CiA 402 drives of `map` on `bus`.
pub fn check_drives(
    bus: &mut dyn CanBus,
    map: canopen::drives::DriveMap,
    opts: &Options,
) -> Result<Vec<Verdict>> {
    check_plant(bus, DrivePlant::new(map), opts)
}

fn check_plant<P: Plant>(bus: &mut dyn CanBus, plant: P, opts: &Options) -> Result<Vec<Verdict>> {
    let period_ns = (opts.period_ms * 1e6).round() as u64;
    let mut t = Tester {
        bus,
        plant,
        period_ns,
        next_sync: 0,
        heartbeat: true,
        next_heartbeat: 0,
        heartbeats: vec![],
        emcy: vec![],
    };
    let mut out = vec![];
    // Whatever ends the rules (a bus error, a panic, SIGINT or SIGTERM among them), 0 V and
    // NMT stop are tried.
    crate::conformance::then_leave_safe(&mut t, |t| rules(t, opts, &mut out), Tester::stop)?;
    Ok(out)
}

/// The rules, in order, each verdict into `out`.
fn rules<P: Plant>(t: &mut Tester<P>, opts: &Options, out: &mut Vec<Verdict>) -> Result<()> {
    let mut verdict = |rule, pass, figure: String| out.push(Verdict { rule, pass, figure });

    // 1. Boot-ups, device types, identities, and the configuration the controller writes.
    let configured = t.configure()?;
    let started_at = monotonic_ns();
    match &configured {
        Ok(ids) => verdict("identity and device types", true, ids.join("; ")),
        Err(line) => verdict("identity and device types", false, line.clone()),
    }
    if configured.is_err() {
        return Ok(());
    }
    t.next_sync = monotonic_ns();

    // 1b. A plant that must be brought to ready (drives): walked there, within 1 s.
    if !t.plant.ready() {
        let mut steps = 0;
        while !t.plant.ready() && steps * t.period_ns < 1_000_000_000 {
            t.cycle(None)?;
            steps += 1;
        }
        let ready = t.plant.ready();
        verdict(
            "the power state machine walked to operation enabled",
            ready,
            if ready {
                format!("in {steps} SYNCs, one CiA 402 controlword a step")
            } else {
                t.plant.not_ready()
            },
        );
        if !ready {
            return Ok(());
        }
    }

    // 2. Both TPDOs answer each SYNC, at 0 V.
    let (lat_us, missing) = sync_latencies(|| {
        let a = t.cycle(Some(0.0))?;
        Ok(a.positions.map(|_| a.latency_ns))
    })?;
    let (pass, latency) = answered_in_time(&lat_us, missing, opts.latency_bound_us);
    verdict(
        "TPDOs answer each SYNC in time",
        pass,
        format!("{TIMING_SYNCS} SYNCs: {missing} without both TPDOs within 0.8 period, {latency}"),
    );

    // 3. Every node's heartbeat, operational, at its producer time.
    let nodes = t.plant.configurator().nodes().to_vec();
    let mut worst = String::new();
    let mut heartbeats_ok = true;
    for (node, role) in &nodes {
        let producer_ms = t.plant.heartbeat_ms(*role);
        let times: Vec<u64> = t
            .heartbeats
            .iter()
            .filter(|(at, n, s)| n == node && *at >= started_at && *s == NmtState::Operational)
            .map(|(at, _, _)| *at)
            .collect();
        let (ok, median, mean) = heartbeat_period(&times, producer_ms);
        heartbeats_ok &= ok;
        worst += &format!(
            "{node}: {} operational, median {median:.1} ms, mean {mean:.1} ms (0x1017 = {producer_ms}); ",
            times.len()
        );
    }
    verdict(
        "heartbeats at their producer time",
        heartbeats_ok,
        worst.trim_end_matches("; ").into(),
    );

    // 4. The master falls silent while driving 0.5 V: the outputs go to their error value
    // (0 V; drives: by their abort connection option), so the shafts, turning before, stand
    // still a few time constants later. Every node started again first: a stall of the
    // machine during the rules before may have tripped the I/O module's own output watchdog,
    // which must not decide this rule (a start leaves a drive's power state as it is).
    for (node, _) in &nodes {
        t.send(CanopenMessage::Nmt {
            command: NmtCommand::Start,
            node: Some(*node),
        })?;
    }
    // 200 ms of driving: from rest at 0.5 V the nominal shaft turns 0.13 rad (87 counts) in
    // it, so a loaded tester that misses answers still sees the motion (a 50 ms window saw 1
    // count beside a CPU hog).
    let driven = t.motion((200_000_000 / t.period_ns).max(10) as usize, 0.5)?;
    t.heartbeat = false;
    let silent_at = monotonic_ns();
    let consumer_ns = u64::from(t.plant.master_timeout_ms()) * 1_000_000;
    let from = silent_at + consumer_ns + (SETTLE_AFTER_TM * SLOWEST_TM_S * 1e9) as u64;
    while monotonic_ns() < from {
        t.cycle(Some(0.5))?;
    }
    let settled = t.motion((SETTLE_WINDOW_MS * 1e6 / t.period_ns as f64) as usize, 0.5)?;
    let emcy: Vec<String> = t
        .emcy
        .iter()
        .map(|(n, c)| format!("{n}: 0x{c:04X}"))
        .collect();
    verdict(
        "outputs to the error value when the master's heartbeat stops",
        driven.is_some_and(|m| m > SETTLED_COUNTS) && settled.is_some_and(|m| m <= SETTLED_COUNTS),
        format!(
            "driven at 0.5 V: {}, {} ms after the master's silence: {} (EMCY: {})",
            driven.map_or("not measured".into(), |m| format!("{m} counts")),
            (from - silent_at) / 1_000_000,
            settled.map_or("not measured".into(), |m| format!("{m} counts")),
            if emcy.is_empty() {
                "none".into()
            } else {
                emcy.join(", ")
            }
        ),
    );
    Ok(())
}

/// The CAN IDs the checks listen to.
pub fn receive_ids(map: &canopen::DeviceMap) -> Vec<u16> {
    map.master_receive_ids()
}

/// The CAN IDs the checks of drives listen to.
pub fn drive_receive_ids(map: &canopen::drives::DriveMap) -> Vec<u16> {
    DrivePlant::new(map.clone()).receive_ids()
}

#[cfg(test)]
mod tests {
    use super::heartbeat_period;

    #[test]
    fn a_stall_does_not_fail_the_heartbeat_rule_and_a_wrong_period_does() {
        let ms = 1_000_000u64;
        // Heartbeats at 100 ms with a stall: one at 760 ms instead of 600, then on time again
        // at 800. Intervals 100 ×5, 260, 40, 100 ×2: median 100 ms, mean 1000/9 = 111.1 ms.
        let stalled: Vec<u64> = [0, 100, 200, 300, 400, 500, 760, 800, 900, 1000]
            .iter()
            .map(|t| t * ms)
            .collect();
        let (ok, median, mean) = heartbeat_period(&stalled, 100);
        assert!(ok, "{median} {mean}");
        assert_eq!(median, 100.0);
        assert!((mean - 1000.0 / 9.0).abs() < 1e-9, "{mean}");
        // A producer at 125 ms fails.
        let slow: Vec<u64> = (0..10).map(|k| k * 125 * ms).collect();
        assert!(!heartbeat_period(&slow, 100).0);
        // Fewer than 4 heartbeats say nothing.
        assert!(!heartbeat_period(&stalled[..3], 100).0);
    }
}
