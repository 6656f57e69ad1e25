//! A real stall of the real-time controller process: SIGSTOP for 50 periods, then SIGCONT,
//! against the emulator in real time over the bus under test. Nothing here asserts a timing
//! figure: the stall only has to last at least that long (a loaded machine makes it longer),
//! and every check is on the log's own timestamps and counters.
//!
//! Under `--overrun skip` (the default) no SYNC after the stall follows another by less than a
//! fraction of the period, the logged skip accounts for the gap in SYNC times, and the cycle
//! after it carries its slot's trajectory time. Under `--overrun catch-up` the missed SYNCs
//! go out back to back, as before the policy existed.

use bus::log::{read_log, CanFrameRecord, EventRecord, LogContents, Topic, EVENTS_TOPIC};
use controller::schedule::{Skip, CYCLES_SKIPPED};
use hil_tests::*;
use std::path::Path;
use std::time::{Duration, Instant};

/// 250 Hz: a period long enough that a back-to-back SYNC (one round trip on a loaded machine)
/// is well below a quarter of it.
const PERIOD_MS: f64 = 4.0;
const T_NS: f64 = PERIOD_MS * 1e6;
/// The stall, in periods.
const STALL_PERIODS: f64 = 50.0;

/// A 3 s real-time run at 250 Hz with the controller stopped for 50 periods once it is well
/// under way; the controller's log.
fn stalled_run(dir: &Path, overrun: &str) -> LogContents {
    let bus = test_bus("stall");
    let cfg = dir.join("safety.toml");
    // The stall is the test, not the supervisor or the DAQ's watchdog: both generous.
    std::fs::write(&cfg, PATIENT_SAFETY).unwrap();
    let log = dir.join("controller.mcap");
    let period = PERIOD_MS.to_string();
    // Killed and reaped however the test ends (a stopped child too: SIGKILL ends it).
    let mut procs: Vec<Spawned> = vec![spawn_role(
        "plant-emulator",
        &["--bus", &bus, "--mode", "realtime", "--period-ms", &period],
        &dir.join("plant.err"),
    )];
    procs.push(spawn_role(
        "controller",
        &[
            "--bus",
            &bus,
            "--config",
            cfg.to_str().unwrap(),
            "--mode",
            "realtime",
            "--period-ms",
            &period,
            "--duration",
            "3",
            "--overrun",
            overrun,
            "--log",
            log.to_str().unwrap(),
        ],
        &dir.join("controller.err"),
    ));
    // Under way: a hundred cycles in the log (it is readable while written).
    let end = Instant::now() + Duration::from_secs(60);
    while !read_log(&log).is_ok_and(|l| cycles(&l).len() >= 100) {
        assert!(Instant::now() < end, "the run never got going");
        std::thread::sleep(Duration::from_millis(20));
    }
    procs[1].signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_secs_f64(STALL_PERIODS * T_NS / 1e9));
    procs[1].signal(libc::SIGCONT);
    let status = loop {
        if let Some(s) = procs[1].try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < end, "the controller did not finish");
        std::thread::sleep(Duration::from_millis(20));
    };
    let err = std::fs::read_to_string(dir.join("controller.err")).unwrap_or_default();
    assert!(status.success(), "controller: {status}: {err}");
    drop(procs);
    read_log(&log).unwrap()
}

/// The SYNCs the controller sent: (log time, ns; cycle on the wire).
fn syncs(log: &LogContents) -> Vec<(u64, u64)> {
    let mut out = vec![];
    for t in log.topics_of(Topic::Frames) {
        for (_, f) in log.decode::<CanFrameRecord>(&t).unwrap() {
            if f.transmitted && f.id == u32::from(protocol::id::SYNC) {
                let d = protocol::CanFrame::new(f.id as u16, &f.data)
                    .and_then(|c| protocol::decode(&c).ok())
                    .expect("a logged SYNC decodes");
                if let protocol::Message::Sync(s) = d.message {
                    out.push((f.timestamp_ns, u64::from(s.cycle)));
                }
            }
        }
    }
    out.sort_by_key(|s| s.0);
    out
}

/// The index of the SYNC after the longest gap, which must span the stall.
fn after_stall(syncs: &[(u64, u64)]) -> usize {
    let i = (1..syncs.len())
        .max_by_key(|&i| syncs[i].0 - syncs[i - 1].0)
        .unwrap();
    let gap = (syncs[i].0 - syncs[i - 1].0) as f64 / T_NS;
    // SIGSTOP held it for 50 periods: the SYNC before may have gone out up to one period
    // before the stop.
    assert!(
        gap >= STALL_PERIODS - 1.0,
        "no gap of a stall: the longest is {gap:.1} periods"
    );
    i
}

#[test]
fn after_a_real_stall_the_loop_skips_to_its_slot_instead_of_bursting() {
    let dir = tempfile::tempdir().unwrap();
    let log = stalled_run(dir.path(), "skip");
    let syncs = syncs(&log);
    let i = after_stall(&syncs);
    let ((t_before, c_before), (t_after, c_after)) = (syncs[i - 1], syncs[i]);

    // The logged skip names the slots between the SYNCs around the stall.
    let skips: Vec<Skip> = log
        .decode::<EventRecord>(EVENTS_TOPIC)
        .unwrap()
        .into_iter()
        .filter(|(_, e)| e.kind == CYCLES_SKIPPED)
        .map(|(_, e)| Skip::parse(&e.detail).unwrap())
        .collect();
    let first = skips
        .iter()
        .find(|s| s.from == c_before + 1)
        .unwrap_or_else(|| panic!("no skip from cycle {}: {skips:?}", c_before + 1));
    // A loaded machine may make the loop late again right after (seen beside a CPU hog): then
    // each further skip starts where the one before resumed, and the last resumes at the SYNC
    // after the stall. Every slot between the two SYNCs is a skipped one.
    let (mut skipped, mut resumed) = (first.count, first.resumed_at());
    while resumed < c_after {
        let next = skips
            .iter()
            .find(|s| s.from == resumed)
            .unwrap_or_else(|| panic!("cycle {resumed} neither sent nor skipped: {skips:?}"));
        skipped += next.count;
        resumed = next.resumed_at();
    }
    assert_eq!(
        resumed, c_after,
        "the skips resume past the SYNC after the stall: {skips:?}"
    );
    assert_eq!(skipped, c_after - c_before - 1);
    // Both SYNCs went out within their slots (at most 3/4 of a period late), so the gap is
    // the slots between them to within one period.
    let gap = (t_after - t_before) as f64 / T_NS;
    assert!(
        (gap - (skipped + 1) as f64).abs() < 1.0,
        "a gap of {gap:.2} periods against {skipped} skipped"
    );

    // No burst: the SYNCs after the stall are never back to back (the policy keeps them a
    // quarter period apart; a tenth leaves room for the time between deciding and logging).
    for w in syncs[i - 1..(i + 20).min(syncs.len())].windows(2) {
        let d = (w[1].0 - w[0].0) as f64 / T_NS;
        assert!(
            d >= 0.1,
            "SYNCs {} and {} {d:.3} periods apart",
            w[0].1,
            w[1].1
        );
    }
    let records = cycles(&log);
    for r in &records {
        assert!(
            r.period_ns == 0 || r.period_ns as f64 >= T_NS / 4.0,
            "cycle {}: {} ns after the SYNC before",
            r.cycle,
            r.period_ns
        );
    }

    // The cycle after the stall is the slot's: its trajectory time is its cycle times the
    // period, and that is the schedule's time when its SYNC went out. The grid's origin is
    // the earliest of the SYNCs' (log time − cycle · T) before the stall.
    let rec = records.iter().find(|r| r.cycle == c_after).unwrap();
    // t = k·T, to within rounding (k·T and k·4/1000 may differ in the last bit).
    let t_slot = c_after as f64 * PERIOD_MS / 1e3;
    assert!(
        (rec.t_s - t_slot).abs() < 1e-9,
        "cycle {c_after}: trajectory time {} s, its slot's {t_slot} s",
        rec.t_s
    );
    let origin = syncs[..i]
        .iter()
        .map(|&(t, c)| t as f64 - c as f64 * T_NS)
        .fold(f64::INFINITY, f64::min);
    let late = (t_after as f64 - origin) / T_NS - c_after as f64;
    assert!(
        (-0.1..1.0).contains(&late),
        "cycle {c_after} (t = {} s) went out {late:.2} periods from its slot",
        rec.t_s
    );

    // `hil report` counts the skipped cycles, and the log re-simulates bit for bit.
    let path = dir.path().join("controller.mcap");
    let report = hil_ok(&["report", path.to_str().unwrap(), "--json"]);
    let m: serde_json::Value = serde_json::from_slice(&report.stdout).unwrap();
    let skipped: u64 = skips.iter().map(|s| s.count).sum();
    assert_eq!(m["timing"]["cycles_skipped"], skipped);
    assert!(m["timing"]["deadline_misses"].as_u64().unwrap() >= skipped);
    let resim = hil_ok(&["resim", path.to_str().unwrap()]);
    assert!(
        String::from_utf8_lossy(&resim.stdout).contains("identical"),
        "{}",
        String::from_utf8_lossy(&resim.stdout)
    );
}

#[test]
fn under_catch_up_the_same_stall_sends_the_missed_syncs_back_to_back() {
    let dir = tempfile::tempdir().unwrap();
    let log = stalled_run(dir.path(), "catch-up");
    let syncs = syncs(&log);
    let i = after_stall(&syncs);
    let (t_before, c_before) = syncs[i - 1];
    // No slot is skipped: the first SYNC after the stall is the next cycle's.
    assert_eq!(syncs[i].1, c_before + 1);
    // The slots the stall spanned go out in a burst, most of them less than a quarter
    // period after the one before.
    let spanned = ((syncs[i].0 - t_before) as f64 / T_NS).floor() as usize;
    let burst = syncs[i..]
        .windows(2)
        .take(spanned)
        .filter(|w| ((w[1].0 - w[0].0) as f64) < T_NS / 4.0)
        .count();
    assert!(
        burst * 2 >= spanned,
        "{burst} of the {spanned} slots spanned sent back to back"
    );
}
