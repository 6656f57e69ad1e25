//! `hil doctor`: is this machine ready for a bench? One line per check (pass, warn or fail,
//! with the fix when not a pass); exit 0 when nothing failed, 1 otherwise.

use super::Failed;
use anyhow::{bail, Result};
use bus::BusSpec;
use hil::bench::doctor::{self, gather, Advice, Check, Diagnosis, LinkReport, Status};
use hil::bench::wakeup::{self, WakeupOptions};

#[derive(clap::Args)]
pub struct Args {
    /// The bus the controller will use: socketcan:IFACE (checked: kernel CAN, the interface's
    /// state and settings) or local[:NAME] (no CAN to check).
    #[arg(long, default_value = "socketcan:can0")]
    bus: String,
    /// The bit rate the bus must run at, bit/s.
    #[arg(long, default_value_t = 1_000_000)]
    bitrate: u32,
    /// Length of the timer wake-up measurement, s; cyclictest, when installed, runs as long
    /// again after it, and so does the controller loop the prediction is measured on.
    #[arg(long, default_value_t = 10.0, allow_negative_numbers = true)]
    seconds: f64,
    /// The SCHED_FIFO priority the controller would ask for (--rt-priority).
    #[arg(long, default_value_t = 80)]
    rt_priority: i32,
    /// Measure on this CPU, as the controller would run with --cpu.
    #[arg(long)]
    cpu: Option<usize>,
    /// One JSON object instead of lines.
    #[arg(long)]
    json: bool,
}

/// The controller's period the wake-ups are timed at, µs (1 kHz).
const PERIOD_US: u64 = 1000;

pub fn run(args: Args) -> Result<i32> {
    let Args {
        bus,
        bitrate,
        seconds,
        rt_priority,
        cpu,
        json,
    } = args;
    let spec = BusSpec::parse(&bus)?;
    if !(seconds.is_finite() && seconds > 0.0 && seconds <= 600.0) {
        bail!("--seconds must be in (0, 600], got {seconds}");
    }
    if !(10_000..=1_000_000).contains(&bitrate) {
        bail!("--bitrate must be a classic CAN rate, 10000 to 1000000 bit/s, got {bitrate}");
    }
    if !(1..=99).contains(&rt_priority) {
        bail!("--rt-priority must be 1 to 99, got {rt_priority}");
    }
    if let Some(c) = cpu {
        bus::affinity::check_cpu(c)?;
    }
    let mut checks: Vec<Check> = vec![];
    let emit = |c: Check, checks: &mut Vec<Check>| {
        if !json {
            println!("{}", c.line());
        }
        checks.push(c);
    };
    if !json {
        let total = if wakeup::cyclictest_installed() {
            format!(
                ", then cyclictest for {seconds} s more ({} s in all)",
                2.0 * seconds
            )
        } else {
            String::new()
        };
        println!("hil doctor: {spec}, timer wake-ups at 1 kHz for {seconds} s{total}");
    }
    match &spec {
        BusSpec::SocketCan { interface } => {
            let kernel = gather::kernel_can();
            for c in doctor::check_kernel_can(&kernel, interface.starts_with("vcan")) {
                emit(c, &mut checks);
            }
            let link = if kernel.socket_ok {
                gather::link(interface)
            } else {
                LinkReport::Missing
            };
            for c in doctor::check_interface(interface, &link, bitrate) {
                emit(c, &mut checks);
            }
        }
        BusSpec::Local { .. } => emit(
            Check {
                name: "CAN".into(),
                status: Status::Pass,
                detail:
                    "the user-space bus needs no kernel CAN (a real DAQ does: --bus socketcan:can0)"
                        .into(),
                fix: None,
            },
            &mut checks,
        ),
    }
    let limits = gather::limits();
    emit(doctor::check_rtprio(&limits, rt_priority), &mut checks);
    emit(doctor::check_memlock(&limits), &mut checks);
    emit(doctor::check_preemption(&gather::preemption()), &mut checks);
    let (isolated, nohz) = gather::isolated();
    emit(
        doctor::check_isolated(&isolated, nohz.as_deref()),
        &mut checks,
    );
    emit(doctor::check_governor(&gather::governors()), &mut checks);
    let opts = WakeupOptions {
        interval_us: PERIOD_US,
        priority: doctor::granted_priority(&limits, rt_priority),
        cpu,
    };
    let measured = wakeup::measure(opts, seconds, None);
    let mut how = match measured.priority {
        Some(p) => format!("SCHED_FIFO {p}"),
        None => "normal scheduling (SCHED_FIFO not permitted: root or an rtprio limit would measure what a real-time controller gets)".to_owned(),
    };
    if let Some(c) = cpu {
        how.push_str(&format!(", CPU {c}"));
    }
    for r in &measured.refused {
        how.push_str(&format!(", refused: {r}"));
    }
    let period = PERIOD_US as f64;
    emit(
        doctor::check_wakeup("timer wake-up latency", &how, &measured.latency, period),
        &mut checks,
    );
    let cyclictest = if wakeup::cyclictest_installed() {
        let opts = WakeupOptions {
            priority: measured.priority,
            ..opts
        };
        match wakeup::run_cyclictest(&opts, seconds) {
            Ok(l) => {
                let how = format!(
                    "cyclictest {}",
                    wakeup::cyclictest_args(&opts, seconds).join(" ")
                );
                emit(
                    doctor::check_wakeup("cyclictest", &how, &l, period),
                    &mut checks,
                );
                Some(l)
            }
            Err(e) => {
                emit(
                    Check {
                        name: "cyclictest".into(),
                        status: Status::Warn,
                        detail: format!("{e:#}"),
                        fix: Some("run it by hand: cyclictest -m -p80 -i1000 -l10000".into()),
                    },
                    &mut checks,
                );
                None
            }
        }
    } else {
        emit(
            Check {
                name: "cyclictest".into(),
                status: Status::Pass,
                detail:
                    "not installed (Debian's rt-tests); the measurement above is the same method"
                        .into(),
                fix: None,
            },
            &mut checks,
        );
        None
    };
    // The worse of the two floors, when both were measured.
    let floor = match &cyclictest {
        Some(c) if c.p99 > measured.latency.p99 => *c,
        _ => measured.latency,
    };
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    // The prediction is a measurement: the controller's own loop, as long as the timer's.
    let measured_loop = gather::measure_loop(1e6 / period, seconds, measured.priority, cpu)
        .map_err(|e| format!("{e:#}"));
    let advice: Advice = doctor::advise(
        measured_loop,
        &floor,
        measured.priority,
        cpus,
        cpu.or_else(|| doctor::first_cpu(&isolated)),
        period,
    );
    emit(advice.check(), &mut checks);
    let failed = checks.iter().filter(|c| c.status == Status::Fail).count();
    let warned = checks.iter().filter(|c| c.status == Status::Warn).count();
    if json {
        let d = Diagnosis {
            bus: spec.to_string(),
            checks,
            wakeup: measured,
            cyclictest,
            advice,
            failed,
            warned,
        };
        println!("{}", serde_json::to_string_pretty(&d)?);
    } else {
        println!(
            "{} checks: {} passed, {warned} warned, {failed} failed",
            checks.len(),
            checks.len() - warned - failed
        );
    }
    if failed > 0 {
        return Err(Failed(anyhow::anyhow!("{failed} check(s) failed")).into());
    }
    Ok(0)
}
