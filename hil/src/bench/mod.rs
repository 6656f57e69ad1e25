//! The bench: `hil bench`'s figures of BENCHMARKS.md, measured on this machine and printed; the
//! machine's timer floor ([`wakeup`]), the live view's client ([`watch`]) and `hil doctor`'s
//! checks ([`doctor`]).

pub mod doctor;
pub mod wakeup;
pub mod watch;

use self::wakeup::WakeupOptions;
use crate::logs::analyse_controller_log;
use anyhow::{Context, Result};
use bus::busy_poll::with_busy_poll;
use bus::clock::monotonic_ns;
use bus::inproc::InProcHub;
use bus::{BusEvent, BusSpec, CanBus};
use controller::config::{ControllerConfig, Mode};
use controller::node::Outcome;
use hil_analysis::stats::{median, Percentiles};
use plant_emulator::EmulatorConfig;
use protocol::{encode, Message, Sync};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The busy-poll budget of the throughput figures: longer than one hand-off, shorter than a
/// scheduler tick.
const BUSY_POLL_US: u64 = 100;

/// The compute floor: the closed loop in one thread without any bus ([`crate::runs::sim`], samples
/// for the metrics collected) on the default scenario, in cycles/s, with the plant's exact
/// step or always sub-stepped; and the share of periods in one exact step.
fn pure_cycles_per_s(cycles: u64, exact_step: bool) -> (f64, f64) {
    let cfg = ControllerConfig {
        duration_s: cycles as f64 * 1e-3,
        ..Default::default()
    };
    let plant = EmulatorConfig {
        exact_step,
        ..Default::default()
    };
    let start = Instant::now();
    let run = crate::runs::sim::simulate(&cfg, &plant, 0.0, None, &|| false)
        .expect("the default configurations are valid")
        .expect("never stopped");
    let elapsed = start.elapsed().as_secs_f64();
    assert_eq!(
        run.outcome,
        Outcome::Finished,
        "the pure loop stopped: {:?}",
        run.summary.stop
    );
    let steps = run.plant_steps;
    let exact_share =
        steps.exact_periods as f64 / (steps.exact_periods + steps.substepped_periods) as f64;
    (run.summary.cycles as f64 / elapsed, exact_share)
}

/// The real loops on two threads over the in-process bus, each polling for `busy_poll` before
/// it blocks: (cycles, wall seconds).
fn in_process(
    cfg: ControllerConfig,
    log: Option<std::path::PathBuf>,
    busy_poll: Duration,
) -> Result<(u64, f64)> {
    let hub = InProcHub::new();
    let ctl = with_busy_poll(Box::new(hub.endpoint("controller")), busy_poll);
    let daq = with_busy_poll(Box::new(hub.endpoint("daq")), busy_poll);
    let plant = plant_emulator_io::run::EmulatorThread::spawn(EmulatorConfig::default(), None, daq);
    let start = Instant::now();
    let result = controller_io::run::run(controller_io::run::RunOptions { config: cfg, log }, ctl);
    let wall = start.elapsed().as_secs_f64();
    let _ = plant.stop();
    Ok((result?.cycles, wall))
}

fn inproc_cycles_per_s(seconds: f64, busy_poll: Duration) -> f64 {
    let (cycles, wall) = in_process(
        ControllerConfig {
            duration_s: seconds,
            ..Default::default()
        },
        None,
        busy_poll,
    )
    .expect("in-process run");
    cycles as f64 / wall
}

fn spawn(exe: &Path, args: &[&str]) -> Result<Child> {
    Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .context("spawn")
}

fn stop(mut c: Child) {
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
    let _ = c.wait();
}

/// Two processes, lock-step, on `bus`; wall time of the controller's run (after start-up).
fn two_process_cycles_per_s(
    exe: &Path,
    bus: &str,
    seconds: f64,
    dir: &Path,
    busy_poll: Duration,
) -> Result<f64> {
    let poll_us = busy_poll.as_micros().to_string();
    let plant = spawn(
        exe,
        &["plant-emulator", "--bus", bus, "--busy-poll-us", &poll_us],
    )?;
    let log = dir.join("tp.mcap");
    let status = Command::new(exe)
        .args([
            "controller",
            "--bus",
            bus,
            "--duration",
            &seconds.to_string(),
            "--log",
            log.to_str().unwrap(),
            "--busy-poll-us",
            &poll_us,
        ])
        .stderr(Stdio::null())
        .status()?;
    stop(plant);
    anyhow::ensure!(status.success(), "the controller did not finish");
    let l = bus::log::read_log(&log)?;
    let cycles: Vec<(u64, controller::record::CycleRecord)> =
        l.decode(controller::record::RECORD_TOPIC)?;
    let span = (cycles.last().unwrap().0 - cycles[0].0) as f64 / 1e9;
    Ok(cycles.len() as f64 / span)
}

/// The floor measured beside a real-time run, at the loop's period and priority: the doctor's
/// sleeper, and cyclictest too when it is installed (every wake-up printed, for its period
/// jitter as well as its lateness).
struct Floor {
    stop: Arc<AtomicBool>,
    sleeper: std::thread::JoinHandle<wakeup::Measured>,
    cyclictest: Option<std::process::Child>,
}

impl Floor {
    fn start(interval_us: u64, priority: Option<i32>, seconds: f64) -> Self {
        let opts = WakeupOptions {
            interval_us,
            priority,
            cpu: None,
        };
        let stop = Arc::new(AtomicBool::new(false));
        Self {
            sleeper: wakeup::spawn(opts, seconds, Some(stop.clone())),
            cyclictest: wakeup::cyclictest_installed()
                .then(|| wakeup::spawn_cyclictest_series(&opts, seconds).ok())
                .flatten(),
            stop,
        }
    }

    fn finish(self) -> (wakeup::Measured, Option<Result<Vec<f64>>>) {
        self.stop.store(true, Ordering::SeqCst);
        let measured = self.sleeper.join().expect("the floor's sleeper panicked");
        (
            measured,
            self.cyclictest.map(wakeup::finish_cyclictest_series),
        )
    }
}

/// Minor and major page faults of the children reaped so far.
fn children_faults() -> (i64, i64) {
    // SAFETY: getrusage writes into a valid, zeroed rusage.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut u) };
    (u.ru_minflt, u.ru_majflt)
}

/// p50 / p99 / max, µs, on one line.
fn pmm(p: &Percentiles) -> String {
    format!("p50 {:.1} / p99 {:.1} / max {:.0} us", p.p50, p.p99, p.max)
}

/// Like against like: the loop's p99 over the floor's p99 (a floor below 1 µs counts as 1).
fn ratio(loop_p99: f64, floor_p99: f64) -> f64 {
    loop_p99 / floor_p99.max(1.0)
}

/// The figures of one real-time run held against the floor measured beside it.
#[derive(Debug, Clone)]
struct RtRun {
    line: String,
    /// The loop's p99 wake-up lateness for its SYNCs (against the deadline slept toward) over the
    /// sleeper's p99 wake-up lateness, and over cyclictest's.
    lateness: f64,
    lateness_cyclictest: Option<f64>,
    /// The loop's p99 period jitter (between consecutive SYNCs) over the sleeper's (between
    /// consecutive wake-ups), and over cyclictest's.
    jitter: f64,
    jitter_cyclictest: Option<f64>,
}

#[allow(clippy::too_many_arguments)]
fn realtime(
    exe: &Path,
    bus: &str,
    hz: f64,
    seconds: f64,
    dir: &Path,
    controller_options: &[&str],
    emulator_options: &[&str],
    priority: Option<i32>,
) -> Result<RtRun> {
    let period = 1000.0 / hz;
    let period_ms = period.to_string();
    let mut plant_args = vec![
        "plant-emulator",
        "--bus",
        bus,
        "--mode",
        "realtime",
        "--period-ms",
        &period_ms,
    ];
    plant_args.extend(emulator_options);
    let plant = spawn(exe, &plant_args)?;
    let cfg_path = dir.join("rt.toml");
    std::fs::write(
        &cfg_path,
        // Timing is measured here, not safety: a stalled machine must not end the run (the
        // watchdog and the supervisor are tested elsewhere), so both are generous.
        "[safety]\nstale_cycles = 1000000\nheartbeat_timeout_ms = 600000.0\ndaq_watchdog_ms = 1000\n",
    )?;
    let log = dir.join(format!("rt-{hz}.mcap"));
    let floor = Floor::start((period * 1e3).round() as u64, priority, seconds);
    let faults_before = children_faults();
    let status = Command::new(exe)
        .args([
            "controller",
            "--bus",
            bus,
            "--config",
            cfg_path.to_str().unwrap(),
            "--mode",
            "realtime",
            "--period-ms",
            &period.to_string(),
            "--duration",
            &seconds.to_string(),
            "--log",
            log.to_str().unwrap(),
        ])
        .args(controller_options)
        .output()?;
    let faults_after = children_faults();
    let (floor, cyclictest) = floor.finish();
    stop(plant);
    anyhow::ensure!(
        status.status.success(),
        "the real-time controller at {hz} Hz did not finish: {}",
        String::from_utf8_lossy(&status.stderr).trim()
    );
    let m = analyse_controller_log(&log, 0.0, 1e6)?;
    let t = &m.timing;
    let missing = m.frames.get("feedback_missing").copied().unwrap_or(0);
    let lp = loop_figures(&log, period * 1e6)?;
    // Misses over the schedule's slots: those run late and those skipped.
    let slots = m.cycles + t.cycles_skipped;
    let miss_percent = t.deadline_misses as f64 / slots.max(1) as f64 * 100.0;
    // The floor's analogue of a miss: a wake-up later than half the loop's period (at 1 kHz,
    // the doctor's 500 us line), where the feedback wait is gone, or a deadline slept through.
    let floor_late_percent = floor.missed_share(period * 500.0) * 100.0;
    let sleeper_late = Percentiles::of(&floor.samples_us);
    let sleeper_jitter = Percentiles::of(&floor.period_jitter());
    let (mut lateness_cyclictest, mut jitter_cyclictest) = (None, None);
    let cyclic = match cyclictest {
        Some(Ok(series)) => {
            let late = Percentiles::of(&series);
            let jitter = Percentiles::of(&wakeup::period_jitter(&series));
            lateness_cyclictest = Some(ratio(lp.lateness.p99, late.p99));
            jitter_cyclictest = Some(ratio(lp.jitter.p99, jitter.p99));
            format!(
                "\n         cyclictest beside it ({} wake-ups): lateness {}; period jitter {}",
                series.len(),
                pmm(&late),
                pmm(&jitter)
            )
        }
        Some(Err(e)) => format!("\n         cyclictest failed: {e:#}"),
        None => String::new(),
    };
    let run = RtRun {
        line: String::new(),
        lateness: ratio(lp.lateness.p99, sleeper_late.p99),
        lateness_cyclictest,
        jitter: ratio(lp.jitter.p99, sleeper_jitter.p99),
        jitter_cyclictest,
    };
    let with_cyclictest =
        |r: Option<f64>| r.map_or(String::new(), |r| format!(" (cyclictest: {r:.2})"));
    let line = format!(
        "{hz:>5.0} Hz, {seconds} s: wake-up lateness for each SYNC {}; period jitter between wake-ups {}; SYNC-to-feedback {}; SYNC-to-command {}; deadline misses {} of {slots} slots ({miss_percent:.3} %, {} of them skipped after stalls); feedback missing {missing}\n         the sleeper beside it (the same period{}, {} wake-ups): lateness {}; period jitter {}{cyclic}\n         ratios, like against like (goal <= 1.2 each): lateness p99 {:.2}{}; period jitter p99 {:.2}{}; misses {miss_percent:.3} % against the sleeper's {floor_late_percent:.3} % (later than half a period, or slept through)\n         the loop's own work: feedback-to-command (compute and the command's send) {}; controller page faults {} minor, {} major; SYNCs less than a quarter period after the one before: {}",
        pmm(&lp.lateness), pmm(&lp.jitter),
        pmm(&t.sync_to_feedback_us), pmm(&t.latency_us),
        t.deadline_misses, t.cycles_skipped,
        floor.priority.map_or(String::new(), |p| format!(", SCHED_FIFO {p}")),
        floor.samples_us.len(),
        pmm(&sleeper_late), pmm(&sleeper_jitter),
        run.lateness, with_cyclictest(run.lateness_cyclictest),
        run.jitter, with_cyclictest(run.jitter_cyclictest),
        pmm(&lp.to_command),
        faults_after.0 - faults_before.0, faults_after.1 - faults_before.1,
        lp.bursts,
    );
    Ok(RtRun { line, ..run })
}

/// The loop's timing from its log, µs, each figure of the same kind as the floor's.
#[derive(Debug)]
pub(crate) struct LoopFigures {
    /// How late the loop woke for each SYNC against the deadline it slept toward (the
    /// node's own measure, in the run's summary): a timer wake-up's lateness.
    pub lateness: Percentiles,
    /// Its change between consecutive wake-ups: the floor's period jitter.
    pub jitter: Percentiles,
    /// From feedback to command: the compute and the command's send.
    pub to_command: Percentiles,
    /// SYNCs less than a quarter period after the one before (a catch-up burst; none under
    /// the default `--overrun skip`).
    pub bursts: usize,
}

pub(crate) fn loop_figures(log: &Path, period_ns: f64) -> Result<LoopFigures> {
    let l = bus::log::read_log(log)?;
    let summary: serde_json::Value = l
        .summary
        .metadata_named("controller-summary")
        .and_then(|m| m.get("summary"))
        .and_then(|s| serde_json::from_str(s).ok())
        .context("the log has no controller summary")?;
    let figures = |key: &str| -> Result<Percentiles> {
        let l: controller::schedule::Lateness = serde_json::from_value(summary[key].clone())
            .with_context(|| format!("the log's summary has no {key} (not a real-time run?)"))?;
        Ok(Percentiles {
            p50: l.p50,
            p99: l.p99,
            max: l.max,
        })
    };
    let cycles: Vec<(u64, controller::record::CycleRecord)> =
        l.decode(controller::record::RECORD_TOPIC)?;
    let mut to_command = vec![];
    let mut bursts = 0;
    for (_, r) in &cycles {
        if r.feedback_valid {
            to_command
                .push(r.sync_to_command_ns.saturating_sub(r.sync_to_feedback_ns) as f64 / 1e3);
        }
        bursts += usize::from(r.period_ns > 0 && (r.period_ns as f64) < period_ns / 4.0);
    }
    Ok(LoopFigures {
        lateness: figures("wake_late_us")?,
        jitter: figures("wake_jitter_us")?,
        to_command: Percentiles::of(&to_command),
        bursts,
    })
}

/// SYNC to FEEDBACK round trips against an emulator process (lock-step), µs.
fn round_trip(exe: &Path, bus: &str, n: usize) -> Result<Percentiles> {
    let plant = spawn(exe, &["plant-emulator", "--bus", bus])?;
    let mut b =
        BusSpec::parse(bus)?.open(&[protocol::id::FEEDBACK, protocol::id::HEARTBEAT_DAQ])?;
    // Wait for it to be there.
    let end = Instant::now() + Duration::from_secs(10);
    loop {
        anyhow::ensure!(Instant::now() < end, "no emulator heartbeat");
        if let Some(BusEvent::Frame(f)) = b.recv(Some(Duration::from_millis(50)))? {
            if f.frame.id() == protocol::id::HEARTBEAT_DAQ {
                break;
            }
        }
    }
    let mut rtt = vec![];
    for k in 0..n {
        let t0 = monotonic_ns();
        b.send(&encode(&Message::Sync(Sync { cycle: k as u16 }), k as u8))?;
        loop {
            match b.recv(Some(Duration::from_secs(1)))? {
                Some(BusEvent::Frame(f)) if f.frame.id() == protocol::id::FEEDBACK => break,
                Some(_) => continue,
                None => anyhow::bail!("no feedback for SYNC {k}"),
            }
        }
        rtt.push((monotonic_ns() - t0) as f64 / 1e3);
    }
    stop(plant);
    Ok(Percentiles::of(&rtt[100.min(rtt.len() - 1)..]))
}

/// The parts of `hil bench`, each of which can be run alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Section {
    /// The compute floor: the pure lock-step loop in one thread, with the plant's exact step
    /// and always sub-stepped.
    Floor,
    /// Lock-step cycles per second over buses: in-process, two processes.
    Throughput,
    /// SYNC-to-feedback round trips against an emulator process.
    RoundTrip,
    /// Real-time runs at 1, 2 and 5 kHz, and 1 kHz under SCHED_FIFO.
    Realtime,
    /// Real time at 1 kHz without and with a live view and a client on every channel.
    Live,
    /// Bus load of the frame plan.
    BusLoad,
    /// `hil report` on a long controller log.
    Report,
    /// A Monte-Carlo campaign of case 3 on every core.
    Campaign,
}

#[derive(Debug)]
pub struct BenchOptions {
    pub bus: String,
    pub realtime_seconds: f64,
    /// Runs of each real-time row; their ratios' medians are the figures.
    pub realtime_repeats: usize,
    pub report_minutes: f64,
    /// Runs of the campaign section (the goal is stated for 10 000).
    pub campaign_runs: u64,
    /// The sections to run; empty runs them all.
    pub only: Vec<Section>,
}

pub fn run(opts: &BenchOptions) -> Result<()> {
    let exe = std::env::current_exe()?;
    let dir = tempfile::tempdir()?;
    let on_local = opts.bus.starts_with("local");
    let bus_for = |tag: &str| {
        if on_local {
            format!("local:bench-{tag}-{}", std::process::id())
        } else {
            opts.bus.clone()
        }
    };
    println!(
        "hil bench on {} ({} cores); medians of 3 runs after a warm-up",
        opts.bus,
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    println!();
    let want = |s: Section| opts.only.is_empty() || opts.only.contains(&s);
    if want(Section::Floor) {
        floor_section();
    }
    if want(Section::Throughput) {
        throughput(opts, &exe, &bus_for, dir.path())?;
    }
    if want(Section::RoundTrip) {
        let rt = round_trip(&exe, &bus_for("rtt"), 5000)?;
        println!("SYNC-to-feedback round trip against an emulator process on {}: p50 {:.1} / p99 {:.1} / max {:.0} us (5000 trips)", opts.bus, rt.p50, rt.p99, rt.max);
        println!();
    }
    if want(Section::Realtime) {
        realtime_section(opts, &exe, &bus_for, on_local, dir.path())?;
    }
    if want(Section::Live) {
        live_section(opts, &exe, &bus_for, dir.path())?;
    }
    if want(Section::BusLoad) {
        bus_load_section();
    }
    if want(Section::Report) && opts.report_minutes > 0.0 {
        report_section(opts.report_minutes, dir.path())?;
    }
    if want(Section::Campaign) && opts.campaign_runs > 0 {
        campaign_section(opts.campaign_runs, dir.path())?;
    }
    Ok(())
}

fn throughput_line(what: &str, cps: f64, note: &str) {
    println!(
        "  {what:<56} {cps:>8.0} cycles/s = {:>5.0}x real time{note}",
        cps / 1000.0
    )
}

fn floor_section() {
    // A run is a few tens of ms: many of them, the two ways in turn, so that the machine's
    // drift falls on both alike.
    const RUNS: usize = 15;
    println!(
        "compute floor, 10 s scenario (case 2, HSF-SMC, nominal plant, 10 000 cycles), medians of {RUNS} runs each way, alternating:"
    );
    pure_cycles_per_s(2000, true);
    let (mut exact, mut sub, mut share) = (vec![], vec![], 0.0);
    for _ in 0..RUNS {
        let (cps, s) = pure_cycles_per_s(10_000, true);
        exact.push(cps);
        share = s;
        sub.push(pure_cycles_per_s(10_000, false).0);
    }
    throughput_line(
        "one thread, no bus (the compute floor)",
        median(exact),
        &format!(" ({:.1} % of periods in one exact step)", share * 100.0),
    );
    throughput_line(
        "the same, the plant always in 10 sub-steps per period",
        median(sub),
        "",
    );
    println!();
}

/// The campaign of the benchmark: case 3, HSF-SMC and SMC, Km, Tm, u_c and the pulse drawn.
const MONTE_CARLO: &str = include_str!("../../../campaigns/monte-carlo-case3.toml");
/// Its runs as committed.
const MONTE_CARLO_RUNS: u64 = 10_000;

fn campaign_section(runs: u64, dir: &Path) -> Result<()> {
    use crate::campaign::{exec, rows, spec};
    // Fewer runs: fewer samples of the same draws (two laws per sample).
    let samples = runs.div_ceil(2);
    let text = MONTE_CARLO.replace(
        &format!("samples = {}", MONTE_CARLO_RUNS / 2),
        &format!("samples = {samples}"),
    );
    let file = dir.join("monte-carlo-case3.toml");
    std::fs::write(&file, text)?;
    let c = spec::load(&file)?;
    let jobs = std::thread::available_parallelism().map_or(1, |n| n.get());
    let out = dir.join("campaign");
    let (start, cpu_start) = (Instant::now(), cpu_seconds());
    exec::run(
        &c,
        &exec::ExecOptions {
            dir: out.clone(),
            jobs,
            two_process: false,
            shard: None,
            progress: false,
        },
    )?;
    let (wall, cpu) = (start.elapsed().as_secs_f64(), cpu_seconds() - cpu_start);
    let mut cycles = 0u64;
    let n = rows::scan_rows(&exec::rows_file(&out, None), |row, _| {
        cycles += row
            .metrics
            .as_ref()
            .and_then(|m| m["cycles"].as_u64())
            .unwrap_or(0);
        Ok(())
    })?;
    // The machine is shared: the CPU time says what the cores this process had would do.
    let per_cpu = cycles as f64 / cpu;
    println!(
        "campaign: {n} runs of case 3 (10 s each, HSF-SMC and SMC, Km, Tm, u_c and the pulse drawn), in-process on {jobs} thread(s), metrics and rows included: {wall:.1} s wall, {:.0} runs/s, {:.2} M simulated cycles/s; {cpu:.1} s of CPU ({:.2} M cycles per CPU-second, so {:.0} s wall for {MONTE_CARLO_RUNS} runs on {jobs} idle core(s))",
        n as f64 / wall,
        cycles as f64 / wall / 1e6,
        per_cpu / 1e6,
        cycles as f64 / n as f64 * MONTE_CARLO_RUNS as f64 / per_cpu / jobs as f64,
    );
    numpy_peer(n, per_cpu);
    Ok(())
}

/// The campaign's peer, in the same run: the same runs simulated in numpy, every run a column
/// of the same arrays (tools/bench/campaign_peer.py says what it simulates), one core. The
/// ratio is of simulated cycles per CPU-second, so the cores each had do not enter it.
fn numpy_peer(runs: u64, per_cpu: f64) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/bench/campaign_peer.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(runs.to_string())
        .output();
    let peer = out
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| serde_json::from_slice::<serde_json::Value>(&o.stdout).ok());
    let Some(p) = peer else {
        println!(
            "campaign peer: not run (needs python3 with numpy, and {})",
            script.display()
        );
        return;
    };
    let (cycles, cpu, wall) = (
        p["cycles"].as_f64().unwrap_or(0.0),
        p["cpu_s"].as_f64().unwrap_or(f64::NAN),
        p["wall_s"].as_f64().unwrap_or(f64::NAN),
    );
    let peer_per_cpu = cycles / cpu;
    println!(
        "campaign peer (numpy, the same {runs} runs as columns of one array, one core): {wall:.1} s wall, {cpu:.1} s of CPU, {:.2} M cycles per CPU-second; the campaign does {:.2}x its cycles per CPU-second",
        peer_per_cpu / 1e6,
        per_cpu / peer_per_cpu,
    );
}

/// User and system CPU time of this process so far, s.
fn cpu_seconds() -> f64 {
    // SAFETY: getrusage(2) fills the struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
    s(u.ru_utime) + s(u.ru_stime)
}

fn throughput(
    opts: &BenchOptions,
    exe: &Path,
    bus_for: &dyn Fn(&str) -> String,
    dir: &Path,
) -> Result<()> {
    println!(
        "lock-step throughput, 10 s scenario (case 2, HSF-SMC, nominal plant, 10 000 cycles):"
    );
    let line = throughput_line;
    for poll_us in [0u64, BUSY_POLL_US] {
        let poll = Duration::from_micros(poll_us);
        let how = if poll_us == 0 {
            "blocking".to_owned()
        } else {
            format!("busy-poll {poll_us} us")
        };
        inproc_cycles_per_s(1.0, poll);
        let inproc = median((0..3).map(|_| inproc_cycles_per_s(10.0, poll)).collect());
        line(&format!("two threads, in-process bus, {how}"), inproc, "");
        let two = median(
            (0..3)
                .map(|i| {
                    let bus = bus_for(&format!("tp{poll_us}-{i}"));
                    two_process_cycles_per_s(exe, &bus, 10.0, dir, poll)
                })
                .collect::<Result<Vec<_>>>()?,
        );
        line(
            &format!("two processes on {}, {how}", opts.bus),
            two,
            " (controller logging)",
        );
    }
    println!();
    Ok(())
}

/// A real-time row: its label, rate, the controller's and the emulator's extra options, and
/// the SCHED_FIFO priority of the floor beside it.
type RtRow<'a> = (&'a str, f64, &'a [&'a str], &'a [&'a str], Option<i32>);

fn realtime_section(
    opts: &BenchOptions,
    exe: &Path,
    bus_for: &dyn Fn(&str) -> String,
    on_local: bool,
    dir: &Path,
) -> Result<()> {
    println!(
        "real time on {}{}, {} run(s) of each, the floor measured beside each run; load average before: {}",
        opts.bus,
        if on_local {
            ""
        } else {
            " (vcan in a UML guest has a 10 ms tick: no timing reference)"
        },
        opts.realtime_repeats,
        load_average()
    );
    let plain: [RtRow; 5] = [
        ("1 kHz", 1000.0, &[], &[], None),
        ("2 kHz", 2000.0, &[], &[], None),
        ("5 kHz", 5000.0, &[], &[], None),
        (
            "1 kHz, SCHED_FIFO 80 and memory locked (--rt-priority 80), the floor at SCHED_FIFO 80 too",
            1000.0,
            &["--rt-priority", "80"],
            &[],
            Some(80),
        ),
        (
            "1 kHz at the price of two busy cores: the controller spins the last 200 us before each SYNC and polls for feedback (--rt-spin-us 200 --busy-poll-us 500), the emulator polls for SYNC (--busy-poll-us 2000)",
            1000.0,
            &["--rt-spin-us", "200", "--busy-poll-us", "500"],
            &["--busy-poll-us", "2000"],
            None,
        ),
    ];
    let mut medians = vec![];
    for (i, (label, hz, ctl, emu, priority)) in plain.iter().enumerate() {
        println!("  {label}:");
        let mut runs = vec![];
        for k in 0..opts.realtime_repeats {
            let run = realtime(
                exe,
                &bus_for(&format!("rt{i}-{k}")),
                *hz,
                opts.realtime_seconds,
                dir,
                ctl,
                emu,
                *priority,
            )?;
            println!("  {}", run.line);
            runs.push(run);
        }
        let m = RatioMedians::of(&runs);
        println!("    {}", m.line());
        medians.push((label.split(':').next().unwrap_or(label).to_owned(), m));
    }
    println!(
        "  medians of the ratios (goal <= 1.2 each), load average after: {}",
        load_average()
    );
    for (label, m) in &medians {
        println!("    {label:<40.40} {}", m.line());
    }
    println!();
    Ok(())
}

/// The medians of the ratios of repeated runs.
struct RatioMedians {
    runs: usize,
    lateness: f64,
    lateness_cyclictest: Option<f64>,
    jitter: f64,
    jitter_cyclictest: Option<f64>,
}

impl RatioMedians {
    fn of(runs: &[RtRun]) -> Self {
        let all = |f: &dyn Fn(&RtRun) -> Option<f64>| -> Option<f64> {
            let v: Vec<f64> = runs.iter().filter_map(f).collect();
            (!v.is_empty()).then(|| median(v))
        };
        Self {
            runs: runs.len(),
            lateness: all(&|r| Some(r.lateness)).unwrap_or(f64::NAN),
            lateness_cyclictest: all(&|r| r.lateness_cyclictest),
            jitter: all(&|r| Some(r.jitter)).unwrap_or(f64::NAN),
            jitter_cyclictest: all(&|r| r.jitter_cyclictest),
        }
    }

    fn line(&self) -> String {
        let c = |r: Option<f64>| r.map_or(String::new(), |r| format!(" (cyclictest {r:.2})"));
        format!(
            "median of {}: lateness ratio {:.2}{}, period jitter ratio {:.2}{}",
            self.runs,
            self.lateness,
            c(self.lateness_cyclictest),
            self.jitter,
            c(self.jitter_cyclictest)
        )
    }
}

/// The 1, 5 and 15 minute load averages, as /proc/loadavg has them (or why not).
fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg").map_or_else(
        |e| format!("unknown ({e})"),
        |s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "),
    )
}

/// The 1 kHz real-time figures without a live view, and with one and a client subscribed to
/// every channel (at the default 100 Hz per channel, and at full rate), side by side.
fn live_section(
    opts: &BenchOptions,
    exe: &Path,
    bus_for: &dyn Fn(&str) -> String,
    dir: &Path,
) -> Result<()> {
    println!("real time at 1 kHz without and with a live view (a WebSocket client subscribed to every channel):");
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let addr = format!("127.0.0.1:{port}");
    let mut rows = vec![];
    for (label, rate) in [
        ("no live view", None),
        ("live view, 100 Hz per channel", Some("100")),
        ("live view, every cycle", Some("full")),
    ] {
        let live_args: Vec<String> = match rate {
            None => vec![],
            Some(r) => vec![
                "--live".into(),
                addr.clone(),
                "--live-rate".into(),
                r.into(),
            ],
        };
        let args: Vec<&str> = live_args.iter().map(String::as_str).collect();
        let watcher = rate.map(|_| {
            crate::bench::watch::Watcher::start(format!("ws://{addr}"), Duration::from_secs(10))
        });
        let line = realtime(
            exe,
            &bus_for("rtlive"),
            1000.0,
            opts.realtime_seconds,
            dir,
            &args,
            &[],
            None,
        )?
        .line;
        let received = watcher
            .map(crate::bench::watch::Watcher::finish)
            .transpose()?;
        let m = analyse_controller_log(&dir.join("rt-1000.mcap"), 0.0, 1e6)?;
        println!(
            "  {label}{}:\n  {line}",
            received.map_or(String::new(), |n| format!(
                " (the client received {n} messages)"
            ))
        );
        rows.push((label, m.timing));
    }
    let base = &rows[0].1;
    println!("  side by side (us; ratio to no live view in brackets):");
    for (label, t) in &rows {
        let r = |a: f64, b: f64| a / b.max(1e-9);
        println!(
            "    {label:<32} period jitter p50 {:.1} ({:.2}) / p99 {:.1} ({:.2}); SYNC-to-command p50 {:.1} ({:.2}) / p99 {:.1} ({:.2}); deadline misses {}",
            t.period_jitter_us.p50,
            r(t.period_jitter_us.p50, base.period_jitter_us.p50),
            t.period_jitter_us.p99,
            r(t.period_jitter_us.p99, base.period_jitter_us.p99),
            t.latency_us.p50,
            r(t.latency_us.p50, base.latency_us.p50),
            t.latency_us.p99,
            r(t.latency_us.p99, base.latency_us.p99),
            t.deadline_misses
        );
    }
    println!();
    Ok(())
}

fn bus_load_section() {
    println!("bus load of the frame plan (worst case with stuffing / without):");
    for (hz, br) in [(1000.0, 1e6), (1000.0, 5e5), (2000.0, 1e6), (2000.0, 5e5)] {
        let (lo, hi) = protocol::busload::bus_load(&protocol::busload::frame_plan(hz), br);
        println!(
            "  {hz:>5.0} Hz at {:>4.0} kbit/s: {:>6.1} % / {:>6.1} %",
            br / 1e3,
            hi * 100.0,
            lo * 100.0
        );
    }
    println!();
}

fn report_section(minutes: f64, dir: &Path) -> Result<()> {
    {
        let log = dir.join("long.mcap");
        let cfg = ControllerConfig {
            duration_s: minutes * 60.0,
            mode: Mode::Lockstep,
            ..Default::default()
        };
        in_process(cfg, Some(log.clone()), Duration::ZERO)?;
        let size = std::fs::metadata(&log)?.len() as f64 / 1e6;
        let frames = bus::log::scan_log(&log, |_| Ok::<(), bus::log::LogError>(()))?.message_count;
        let times: Vec<f64> = (0..3)
            .map(|_| {
                let t = Instant::now();
                analyse_controller_log(&log, 0.0, 1e6).map(|_| t.elapsed().as_secs_f64())
            })
            .collect::<Result<Vec<_>>>()?;
        println!(
            "report on a {}-minute controller log ({size:.0} MB, {frames} messages): median {:.2} s ({:.0} k messages/s)",
            minutes,
            median(times.clone()),
            frames as f64 / median(times) / 1e3
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runs::scenario::{load, Overrides};
    use plant_emulator::truth::TruthRecord;

    /// The emulator's truth of one closed-loop run, and its plant's steps.
    fn truth_of(
        plan: &crate::runs::scenario::RunPlan,
        profile: &str,
        exact_step: bool,
    ) -> (Vec<TruthRecord>, plant_emulator::daq::PlantSteps) {
        let plant = EmulatorConfig {
            profile: profile.into(),
            exact_step,
            ..plan.plant.clone()
        };
        let mut truth = vec![];
        let mut keep = |t: Vec<TruthRecord>| truth.extend(t);
        let run = crate::runs::sim::simulate_observed(
            &plan.controller,
            &plant,
            0.0,
            None,
            &|| false,
            Some(&mut keep),
        )
        .unwrap()
        .unwrap();
        assert_eq!(run.outcome, Outcome::Finished, "{}", plan.case);
        (truth, run.plant_steps)
    }

    #[test]
    fn the_papers_cases_in_closed_loop_give_the_same_plant_with_and_without_the_exact_step() {
        // Cases 1 to 3 with both laws, 10 s each, on the nominal plant and with friction.
        let mut plans = load("case1", &Overrides::default()).unwrap().runs;
        plans.extend(load("case3", &Overrides::default()).unwrap().runs);
        for plan in &plans {
            for profile in ["nominal", "realistic"] {
                let what = format!("{} {} {profile}", plan.case, plan.law.label());
                let (fast, steps) = truth_of(plan, profile, true);
                let (reference, _) = truth_of(plan, profile, false);
                assert_eq!(fast.len(), reference.len(), "{what}");
                for (a, b) in fast.iter().zip(&reference) {
                    for i in 0..2 {
                        assert!(
                            (a.theta_rad[i] - b.theta_rad[i]).abs() <= 1e-12
                                && (a.omega_rad_s[i] - b.omega_rad_s[i]).abs() <= 1e-12,
                            "{what} at {} s, axis {}: {:?} vs {:?}",
                            a.time_s,
                            i + 1,
                            (a.theta_rad[i], a.omega_rad_s[i]),
                            (b.theta_rad[i], b.omega_rad_s[i])
                        );
                    }
                    assert_eq!(a.counts, b.counts, "{what} at {} s", a.time_s);
                    assert_eq!(a.command_v, b.command_v, "{what} at {} s", a.time_s);
                }
                // Without friction nothing nonlinear acts within a period in these runs (the
                // stops are far, the pulse starts and ends on period boundaries): every period
                // is one exact step. With friction, some are.
                if profile == "nominal" {
                    assert_eq!(steps.substepped_periods, 0, "{what}: {steps:?}");
                } else {
                    assert!(steps.exact_periods > 1000, "{what}: {steps:?}");
                }
            }
        }
    }
}
