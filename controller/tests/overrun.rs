//! A real-time stall, through the node's API on a clock of its own (no timing here, the time
//! is a value): under `skip` the loop passes over the slots it slept through, runs the slot
//! it woke in with that slot's trajectory time, and logs the skip; under `catch-up` it sends
//! every missed SYNC back to back. A re-simulation that applies the logged skip reproduces
//! every command bit for bit, and one that leaves it out does not.
//!
//! The run is the controller node and the emulator node (real-time mode, on the same virtual
//! clock) handing each other their frames in one thread, every frame kept in the order the
//! controller saw it, as a log has them.

use controller::config::{ControllerConfig, Mode, SafetyConfig};
use controller::node::Outcome;
use controller::resim::{Resimulator, Verdict};
use controller::schedule::{OverrunPolicy, Skip, CYCLES_SKIPPED};

/// 1 kHz.
const T: u64 = 1_000_000;

mod common;

use common::{Run, Script};

/// The skips a run logged.
fn skips(r: &Run) -> Vec<Skip> {
    r.details(CYCLES_SKIPPED)
        .into_iter()
        .map(|d| Skip::parse(d).unwrap())
        .collect()
}

fn config(policy: OverrunPolicy) -> ControllerConfig {
    ControllerConfig {
        mode: Mode::Realtime,
        duration_s: 0.5,
        overrun: policy,
        // The DAQ's watchdog and the heartbeat checks are not what is tested: a stall of 50
        // periods must not stop the run.
        safety: SafetyConfig {
            daq_watchdog_ms: 1000,
            heartbeat_timeout_ms: 10_000.0,
            ..Default::default()
        },
        ..Default::default()
    }
}

/// A real-time run of `cfg` on a virtual clock; when the loop is about to sleep to slot
/// `stall.0`'s SYNC, it wakes `stall.1` ns after that slot's due time instead (the stall).
/// Frames take no time, so a burst is SYNCs at one instant.
fn run(cfg: &ControllerConfig, stall: (u64, u64)) -> Run {
    let script = Script {
        stall: Some(stall),
        ..Script::default()
    };
    common::run(cfg, plant_emulator::Mode::Realtime, script)
}

fn resim(cfg: &ControllerConfig, run: &Run, skips: Vec<Skip>) -> Verdict {
    let mut sim = Resimulator::native(cfg.clone()).unwrap().with_skips(skips);
    for (t, sent, f) in &run.frames {
        sim.frame(*t, *sent, f);
    }
    sim.finish()
}

/// The stall: slot 200's SYNC, due at its time, goes out 50.3 periods late.
const STALL: (u64, u64) = (200, 50 * T + 3 * T / 10);

#[test]
fn a_stall_under_skip_runs_the_slot_it_woke_in_with_that_slots_time_and_logs_the_skip() {
    let cfg = config(OverrunPolicy::Skip);
    let r = run(&cfg, STALL);
    assert_eq!(r.outcome, Some(Outcome::Finished), "{:?}", r.summary.stop);
    // Woken 50.3 periods after slot 200's time: that is inside slot 250 with 0.7 of it left,
    // so slots 200 to 249 are skipped and 250 runs at once.
    let (woke_in, skipped) = (200 + 50, 50);
    assert_eq!(
        skips(&r),
        [Skip {
            from: 200,
            count: skipped
        }]
    );
    let cycles: Vec<u64> = r.records.iter().map(|c| c.cycle).collect();
    let after = cycles.iter().position(|&c| c == 199).unwrap() + 1;
    assert_eq!(cycles[after], woke_in, "the cycle after the stall");
    // Every cycle of the schedule ran but the skipped ones, in order.
    let total = (cfg.duration_s / cfg.period_s()).round() as u64;
    assert_eq!(cycles.len() as u64, total - skipped);
    assert!(cycles.windows(2).all(|w| w[1] > w[0]));
    // The trajectory's time is the slot's: 250 periods.
    let rec = &r.records[after];
    assert_eq!(rec.t_s, woke_in as f64 * cfg.period_s());
    // One SYNC on waking, none back to back: the next is a whole slot later less the 0.3
    // of a period it woke late.
    let syncs = r.syncs();
    let i = syncs.iter().position(|s| s.1 == woke_in as u16).unwrap();
    assert_eq!(syncs[i - 1].1, 199);
    let woke_at = syncs[i - 1].0 + 51 * T + 3 * T / 10;
    assert_eq!(syncs[i].0, woke_at);
    assert_eq!(syncs[i + 1].0 - syncs[i].0, 7 * T / 10);
    assert!(syncs.windows(2).all(|w| w[1].0 - w[0].0 >= T / 4));
    // Every wake-up on its deadline but the one after the stall, 50.3 periods late (50.3 ms,
    // beyond the 20 ms histogram: its maximum is exact); the jitter is that change, twice
    // (late, then on time again).
    let late = r.summary.wake_late_us.unwrap();
    assert_eq!((late.p50, late.max), (0.0, 50_300.0));
    assert_eq!(late.samples, total - skipped);
    let jitter = r.summary.wake_jitter_us.unwrap();
    assert_eq!(
        (jitter.p50, jitter.max, jitter.samples),
        (0.0, 50_300.0, late.samples - 1)
    );
    // Counted as missed, and said in the finish.
    assert_eq!(r.summary.cycles, total - skipped);
    assert_eq!(r.summary.cycles_skipped, skipped);
    assert!(r.summary.deadline_misses >= skipped);
    let finished = r.events.iter().find(|e| e.0 == "finished").unwrap();
    assert!(finished.1.contains("50 skipped"), "{}", finished.1);

    // The log's skip makes the re-simulation exact; without it the node catches up instead
    // and its commands differ from the stall on.
    assert!(
        matches!(
            resim(&cfg, &r, skips(&r)),
            Verdict::Identical { cycles, .. } if cycles == total - skipped
        ),
        "{:?}",
        resim(&cfg, &r, skips(&r))
    );
    match resim(&cfg, &r, vec![]) {
        Verdict::Diverged { cycle, .. } => assert!(cycle >= 200, "diverged at {cycle}"),
        v => panic!("without the skip the commands must differ, got {v:?}"),
    }
}

#[test]
fn a_stall_under_catch_up_sends_every_missed_sync_back_to_back() {
    let cfg = config(OverrunPolicy::CatchUp);
    let r = run(&cfg, STALL);
    assert_eq!(r.outcome, Some(Outcome::Finished), "{:?}", r.summary.stop);
    assert!(skips(&r).is_empty());
    let syncs = r.syncs();
    let woke_at = syncs.iter().find(|s| s.1 == 199).unwrap().0 + 51 * T + 3 * T / 10;
    // Slots 200 to 250 are all due when it wakes (250's at 50 periods, the wake-up at 50.3).
    let burst: Vec<u16> = syncs
        .iter()
        .filter(|s| s.0 == woke_at)
        .map(|s| s.1)
        .collect();
    assert_eq!(burst, (200..=250).collect::<Vec<u16>>());
    // The trajectory is behind the clock: cycle 200 runs at 250.3 periods with t = 200 T.
    let rec = r.records.iter().find(|c| c.cycle == 200).unwrap();
    assert_eq!(rec.t_s, 200.0 * cfg.period_s());
    let total = (cfg.duration_s / cfg.period_s()).round() as u64;
    assert_eq!(r.summary.cycles, total);
    assert_eq!(r.summary.cycles_skipped, 0);
    assert!(matches!(
        resim(&cfg, &r, vec![]),
        Verdict::Identical { cycles, .. } if cycles == total
    ));
}

#[test]
fn a_stall_past_the_runs_end_skips_the_rest_and_finishes() {
    let cfg = config(OverrunPolicy::Skip);
    // 0.5 s is 500 slots: woken 400 periods after slot 200's time, at slot 600.
    let r = run(&cfg, (200, 400 * T));
    assert_eq!(r.outcome, Some(Outcome::Finished), "{:?}", r.summary.stop);
    assert_eq!(
        skips(&r),
        [Skip {
            from: 200,
            count: 300
        }]
    );
    assert_eq!(r.records.last().unwrap().cycle, 199);
    assert_eq!(r.summary.cycles_skipped, 300);
    assert!(matches!(
        resim(&cfg, &r, skips(&r)),
        Verdict::Identical { cycles: 200, .. }
    ));
}

#[test]
fn a_stall_before_the_first_sync_is_skipped_and_resimulated_from_cycle_0() {
    // A loaded machine may wake late for the very first SYNC: slot 0 due, woken 2.3 periods
    // later, inside slot 2. The skip's cycle 0 is the node's before the DAQ is even enabled,
    // so a re-simulation must hold it until the node is between cycles.
    let cfg = config(OverrunPolicy::Skip);
    let r = run(&cfg, (0, 2 * T + 3 * T / 10));
    assert_eq!(r.outcome, Some(Outcome::Finished), "{:?}", r.summary.stop);
    assert_eq!(skips(&r), [Skip { from: 0, count: 2 }]);
    assert_eq!(r.records[0].cycle, 2);
    let total = (cfg.duration_s / cfg.period_s()).round() as u64;
    let verdict = resim(&cfg, &r, skips(&r));
    assert!(
        matches!(verdict, Verdict::Identical { cycles, .. } if cycles == total - 2),
        "{verdict:?}"
    );
}
