//! The machine's timer wake-up latency, the floor every real-time figure stands on: a thread
//! that sleeps to absolute deadlines (clock_nanosleep TIMER_ABSTIME) at a fixed rate, at the
//! priority and on the CPU the controller's thread would get, and how late it wakes; measured
//! as cyclictest measures it, and by cyclictest itself when it is installed.

use anyhow::{bail, Context, Result};
use bus::clock::{monotonic_ns, sleep_until_monotonic};
use hil_analysis::stats::quantiles;
use serde::Serialize;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// A wake-up later than this counts as late: at 1 kHz the controller waits for feedback for
/// half a period, so a wake-up this late costs the cycle its measurement.
pub const LATE_US: f64 = 500.0;

/// How a wake-up measurement runs.
#[derive(Debug, Clone, Copy)]
pub struct WakeupOptions {
    /// Sleep period, µs (1000: 1 kHz, as cyclictest's `-i1000`).
    pub interval_us: u64,
    /// SCHED_FIFO at this priority (none: normal scheduling), as the controller's
    /// `--rt-priority`.
    pub priority: Option<i32>,
    /// Pinned to this CPU, as the controller's `--cpu`.
    pub cpu: Option<usize>,
}

/// How late a periodic sleeper woke, µs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct WakeupLatency {
    pub samples: u64,
    pub min: f64,
    pub p50: f64,
    pub p99: f64,
    pub p99_9: f64,
    pub max: f64,
    /// The share of wake-ups later than [`LATE_US`], 0-1.
    pub late_share: f64,
}

impl WakeupLatency {
    /// The figures of a set of wake-up latencies, µs.
    pub fn of(late_us: &[f64]) -> Self {
        let q = quantiles(late_us, &[0.0, 0.5, 0.99, 0.999, 1.0]);
        let late = late_us.iter().filter(|&&l| l > LATE_US).count();
        Self {
            samples: late_us.len() as u64,
            min: q[0],
            p50: q[1],
            p99: q[2],
            p99_9: q[3],
            max: q[4],
            late_share: late as f64 / late_us.len().max(1) as f64,
        }
    }

    /// One line: min / p50 / p99 / p99.9 / max and the late share.
    pub fn line(&self) -> String {
        format!(
            "min {:.0} / p50 {:.0} / p99 {:.0} / p99.9 {:.0} / max {:.0} us, {:.2} % later than {LATE_US:.0} us ({} wake-ups)",
            self.min,
            self.p50,
            self.p99,
            self.p99_9,
            self.max,
            self.late_share * 100.0,
            self.samples
        )
    }
}

/// What the measuring thread got of what it asked for.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Measured {
    pub latency: WakeupLatency,
    /// SCHED_FIFO at this priority, when it was granted.
    pub priority: Option<i32>,
    /// Why what was asked for was not granted (priority, pinning), if it was not.
    pub refused: Vec<String>,
    /// Deadlines passed over because a wake-up came after them (as cyclictest, the sleeper
    /// then takes the next deadline still ahead).
    pub skipped_deadlines: u64,
    /// Every wake-up's latency, µs, in order.
    #[serde(skip)]
    pub samples_us: Vec<f64>,
}

impl Measured {
    /// The share of deadlines the sleeper missed by more than `us`: its wake-ups later than
    /// that and the deadlines it passed over, of all the deadlines in its time. The analogue
    /// of a loop's deadline misses, which a long stall costs one per period, not one.
    pub fn missed_share(&self, us: f64) -> f64 {
        let late = self.samples_us.iter().filter(|&&l| l > us).count() as u64;
        let all = self.samples_us.len() as u64 + self.skipped_deadlines;
        (late + self.skipped_deadlines) as f64 / all.max(1) as f64
    }

    /// The sleeper's period jitter, µs: see [`period_jitter`].
    pub fn period_jitter(&self) -> Vec<f64> {
        period_jitter(&self.samples_us)
    }
}

/// The period jitter of a periodic waker from its lateness against each deadline, in order:
/// how far each interval between consecutive wake-ups is from the whole number of periods
/// between their deadlines, |late_i − late_(i−1)|, µs. A deadline passed over (cyclictest,
/// the doctor's sleeper, a loop that skips) does not count against it, and a waker late by
/// the same amount every time has none: that is lateness, measured against the deadline.
pub fn period_jitter(late_us: &[f64]) -> Vec<f64> {
    late_us.windows(2).map(|w| (w[1] - w[0]).abs()).collect()
}

/// Measure for `seconds`, or until `stop` is set when given (beside another run).
pub fn measure(opts: WakeupOptions, seconds: f64, stop: Option<Arc<AtomicBool>>) -> Measured {
    spawn(opts, seconds, stop)
        .join()
        .expect("the wake-up measurement panicked")
}

/// [`measure`] on a thread of its own, joined by the caller.
pub fn spawn(
    opts: WakeupOptions,
    seconds: f64,
    stop: Option<Arc<AtomicBool>>,
) -> std::thread::JoinHandle<Measured> {
    std::thread::spawn(move || {
        let mut refused = vec![];
        // As the controller's thread: a 1 ns timer slack, pinned, SCHED_FIFO, memory locked.
        // SAFETY: prctl(PR_SET_TIMERSLACK) on the calling thread with a valid value.
        unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
        if let Some(cpu) = opts.cpu {
            if let Err(e) = bus::affinity::pin_current_thread(cpu) {
                refused.push(e.to_string());
            }
        }
        let priority = opts.priority.filter(|&p| match set_fifo(p) {
            Ok(()) => true,
            Err(e) => {
                refused.push(format!("SCHED_FIFO {p}: {e}"));
                false
            }
        });
        let interval_ns = opts.interval_us * 1000;
        let n_max = ((seconds * 1e9) / interval_ns as f64).ceil() as usize;
        let mut late = Vec::with_capacity(n_max.min(10_000_000));
        let end = monotonic_ns() + (seconds * 1e9) as u64;
        let mut next = monotonic_ns() + interval_ns;
        let mut skipped = 0;
        loop {
            let done = match &stop {
                Some(flag) => flag.load(Ordering::Relaxed),
                None => next > end,
            };
            if done {
                break;
            }
            sleep_until_monotonic(next);
            let now = monotonic_ns();
            late.push(now.saturating_sub(next) as f64 / 1e3);
            // As cyclictest: the next deadline on the grid, skipping those already past.
            next += interval_ns;
            while next <= now {
                next += interval_ns;
                skipped += 1;
            }
        }
        Measured {
            latency: WakeupLatency::of(&late),
            priority,
            refused,
            skipped_deadlines: skipped,
            samples_us: late,
        }
    })
}

fn set_fifo(priority: i32) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: sched_setscheduler on the calling thread with a valid parameter.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

/// Whether cyclictest (Debian's rt-tests) is on the PATH.
pub fn cyclictest_installed() -> bool {
    Command::new("cyclictest")
        .arg("--help")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok()
}

/// The histogram's range, µs: wake-ups later than this are counted as overflows.
const HISTOGRAM_US: u32 = 20_000;

/// The cyclictest command line of `opts` for `seconds`: `-m -p P -i I` as the facts quote it,
/// one thread, quiet, with a histogram to read the tail from.
pub fn cyclictest_args(opts: &WakeupOptions, seconds: f64) -> Vec<String> {
    let loops = ((seconds * 1e6) / opts.interval_us as f64).ceil().max(1.0) as u64;
    // One thread at the interval asked: `-d0`, or cyclictest adds its default 500 µs
    // "distance" to thread 0's interval (rt-tests 2.4 runs `-t1 -i1000` at 1500 µs).
    let mut a = vec![
        "-q".to_owned(),
        "-m".to_owned(),
        "-t1".to_owned(),
        "-d0".to_owned(),
        format!("-i{}", opts.interval_us),
        format!("-l{loops}"),
        format!("-h{HISTOGRAM_US}"),
    ];
    if let Some(p) = opts.priority {
        a.push(format!("-p{p}"));
    }
    if let Some(cpu) = opts.cpu {
        a.push(format!("-a{cpu}"));
    }
    a
}

/// The cyclictest command line of [`cyclictest_args`] printing every wake-up's latency in
/// order (`-v`) instead of the histogram, for the period jitter between wake-ups.
pub fn cyclictest_series_args(opts: &WakeupOptions, seconds: f64) -> Vec<String> {
    let mut a = cyclictest_args(opts, seconds);
    a.retain(|x| !x.starts_with("-h"));
    a.push("-v".to_owned());
    a
}

/// The latencies of cyclictest's `-v` output, µs, in order: lines `THREAD: COUNT: LATENCY`.
pub fn parse_cyclictest_series(text: &str) -> Result<Vec<f64>> {
    let mut v = vec![];
    for line in text.lines() {
        let fields: Vec<&str> = line.split(':').map(str::trim).collect();
        if let [thread, count, latency] = fields[..] {
            if let (Ok(_), Ok(_), Ok(l)) = (
                thread.parse::<u32>(),
                count.parse::<u64>(),
                latency.parse::<u64>(),
            ) {
                v.push(l as f64);
            }
        }
    }
    if v.is_empty() {
        bail!("cyclictest printed no wake-ups (expected THREAD: COUNT: LATENCY lines)");
    }
    Ok(v)
}

/// Start cyclictest printing every wake-up ([`cyclictest_series_args`]) beside something
/// else; [`finish_cyclictest_series`] reads it.
pub fn spawn_cyclictest_series(opts: &WakeupOptions, seconds: f64) -> Result<std::process::Child> {
    spawn_cyclictest_with(cyclictest_series_args(opts, seconds))
}

/// Wait for a cyclictest started by [`spawn_cyclictest_series`]: every wake-up's latency, µs.
pub fn finish_cyclictest_series(child: std::process::Child) -> Result<Vec<f64>> {
    parse_cyclictest_series(&cyclictest_output(child)?)
}

/// Start cyclictest with `args`, its output piped.
fn spawn_cyclictest_with(args: Vec<String>) -> Result<std::process::Child> {
    Command::new("cyclictest")
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .context("cannot run cyclictest")
}

/// What a cyclictest printed, once it exited; an error when it failed (its last line).
fn cyclictest_output(child: std::process::Child) -> Result<String> {
    let out = child
        .wait_with_output()
        .context("cannot wait for cyclictest")?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        bail!(
            "cyclictest failed ({}): {}",
            out.status,
            err.lines().last().unwrap_or("").trim()
        );
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// Run cyclictest with `opts` for `seconds`; an error when it fails (its last line).
pub fn run_cyclictest(opts: &WakeupOptions, seconds: f64) -> Result<WakeupLatency> {
    finish_cyclictest(spawn_cyclictest(opts, seconds)?)
}

/// Start cyclictest with `opts` for `seconds`, beside something else.
pub fn spawn_cyclictest(opts: &WakeupOptions, seconds: f64) -> Result<std::process::Child> {
    spawn_cyclictest_with(cyclictest_args(opts, seconds))
}

/// Wait for a cyclictest started by [`spawn_cyclictest`] and read its figures.
pub fn finish_cyclictest(child: std::process::Child) -> Result<WakeupLatency> {
    parse_cyclictest(&cyclictest_output(child)?)
}

/// The figures of cyclictest's histogram output (`-h N`, one thread): lines `BUCKET COUNT`
/// (µs), then `# Min Latencies`, `# Max Latencies` and `# Histogram Overflows` (wake-ups
/// beyond the histogram; their quantiles are taken as the maximum).
pub fn parse_cyclictest(text: &str) -> Result<WakeupLatency> {
    let mut buckets: Vec<(u64, u64)> = vec![];
    let (mut min, mut max, mut overflows) = (None, None, 0u64);
    let field = |line: &str, key: &str| -> Option<u64> {
        line.strip_prefix(key)?
            .split_whitespace()
            .next()?
            .parse()
            .ok()
    };
    for line in text.lines() {
        if let Some(v) = field(line, "# Min Latencies:") {
            min = Some(v);
        } else if let Some(v) = field(line, "# Max Latencies:") {
            max = Some(v);
        } else if let Some(v) = field(line, "# Histogram Overflows:") {
            overflows = v;
        } else if !line.starts_with('#') {
            let mut it = line.split_whitespace().map(str::parse::<u64>);
            if let (Some(Ok(us)), Some(Ok(count))) = (it.next(), it.next()) {
                buckets.push((us, count));
            }
        }
    }
    let (Some(min), Some(max)) = (min, max) else {
        bail!("cyclictest printed no histogram summary (Min/Max Latencies)");
    };
    let in_range: u64 = buckets.iter().map(|b| b.1).sum();
    let total = in_range + overflows;
    if total == 0 {
        bail!("cyclictest measured no wake-ups");
    }
    buckets.sort_unstable();
    // Nearest rank over the histogram, as `stats` ranks a list.
    let at = |p: f64| -> f64 {
        let rank = ((total - 1) as f64 * p).round() as u64;
        let mut seen = 0;
        for &(us, count) in &buckets {
            seen += count;
            if seen > rank {
                return us as f64;
            }
        }
        max as f64
    };
    let late: u64 = buckets
        .iter()
        .filter(|b| b.0 as f64 > LATE_US)
        .map(|b| b.1)
        .sum::<u64>()
        + if f64::from(HISTOGRAM_US) > LATE_US {
            overflows
        } else {
            0
        };
    Ok(WakeupLatency {
        samples: total,
        min: min as f64,
        p50: at(0.5),
        p99: at(0.99),
        p99_9: at(0.999),
        max: max as f64,
        late_share: late as f64 / total as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latencies_give_their_quantiles_and_late_share() {
        // 1000 wake-ups: 990 at 10 µs, 6 at 400 µs, 4 at 900 µs (beyond the 500 µs line).
        let mut v = vec![10.0; 990];
        v.extend([400.0; 6]);
        v.extend([900.0; 4]);
        let l = WakeupLatency::of(&v);
        assert_eq!(l.samples, 1000);
        assert_eq!((l.min, l.p50, l.max), (10.0, 10.0, 900.0));
        // Ranks round(999 · 0.99) = 989 (the last 10 µs) and round(999 · 0.999) = 998.
        assert_eq!((l.p99, l.p99_9), (10.0, 900.0));
        assert!((l.late_share - 0.004).abs() < 1e-12);
    }

    #[test]
    fn cyclictest_histograms_are_read_like_a_list() {
        // cyclictest -q -h N prints the buckets (µs, count) and then the summary; 100
        // wake-ups: 50 at 20 µs, 48 at 30, 1 at 600 and one beyond the histogram.
        let text = "# /dev/cpu_dma_latency set to 0us\n# Histogram\n000019 000000\n000020 000050\n000030 000048\n000600 000001\n# Total: 000000099\n# Min Latencies: 00020\n# Avg Latencies: 00040\n# Max Latencies: 25000\n# Histogram Overflows: 00001\n# Histogram Overflow at cycle number:\n# Thread 0: 00077\n";
        let l = parse_cyclictest(text).unwrap();
        assert_eq!(l.samples, 100);
        assert_eq!((l.min, l.max), (20.0, 25000.0));
        // Ranks round(99 · 0.5) = 50 (the first 30 µs), round(99 · 0.99) = 98 (the 600 µs
        // one), round(99 · 0.999) = 99 (the overflow: the maximum).
        assert_eq!((l.p50, l.p99, l.p99_9), (30.0, 600.0, 25000.0));
        assert!((l.late_share - 0.02).abs() < 1e-12);
        assert!(parse_cyclictest("T: 0 ( 1) P:0 I:1000 C: 10").is_err());
    }

    #[test]
    fn the_cyclictest_line_asks_for_what_the_controller_gets() {
        let a = cyclictest_args(
            &WakeupOptions {
                interval_us: 500,
                priority: Some(80),
                cpu: Some(1),
            },
            2.0,
        );
        for want in ["-m", "-d0", "-i500", "-l4000", "-p80", "-a1"] {
            assert!(a.iter().any(|x| x == want), "{want} in {a:?}");
        }
        let series = cyclictest_series_args(
            &WakeupOptions {
                interval_us: 200,
                priority: None,
                cpu: None,
            },
            1.0,
        );
        for want in ["-d0", "-i200", "-l5000", "-v"] {
            assert!(series.iter().any(|x| x == want), "{want} in {series:?}");
        }
        assert!(!series.iter().any(|x| x.starts_with("-h")), "{series:?}");
    }

    #[test]
    fn cyclictest_series_are_read_in_order() {
        // As rt-tests 2.4 prints `cyclictest -q -v`: a header, then THREAD: COUNT: LATENCY.
        let text = "Max CPUs = 2\nOnline CPUs = 2\n# /dev/cpu_dma_latency set to 0us\nThread 0 Interval: 1000\n       0:       0:      71\n       0:       1:    7121\n       0:       2:      97\n";
        assert_eq!(parse_cyclictest_series(text).unwrap(), [71.0, 7121.0, 97.0]);
        assert!(parse_cyclictest_series("Thread 0 Interval: 1000\n").is_err());
    }

    #[test]
    fn period_jitter_is_the_change_in_lateness_between_wake_ups() {
        // Always 40 µs late: no jitter. Then one wake-up 340 µs late, and back: 300 each way.
        assert_eq!(period_jitter(&[40.0, 40.0, 40.0]), [0.0, 0.0]);
        assert_eq!(
            period_jitter(&[40.0, 340.0, 40.0, 45.0]),
            [300.0, 300.0, 5.0]
        );
        assert!(period_jitter(&[40.0]).is_empty());
    }
}
