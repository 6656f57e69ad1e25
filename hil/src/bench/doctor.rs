//! The checks of `hil doctor`: is this machine ready for a bench? Each check is a pure
//! function of what the kernel reports (files, `ip -json` output, limits), so each is tested
//! on the texts a kernel writes; [`gather`] reads them.

use crate::bench::wakeup::{Measured, WakeupLatency};
use hil_analysis::stats::Percentiles;
use serde::Serialize;
use serde_json::Value;

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    Pass,
    Warn,
    Fail,
}

impl Status {
    pub fn label(self) -> &'static str {
        match self {
            Status::Pass => "PASS",
            Status::Warn => "WARN",
            Status::Fail => "FAIL",
        }
    }
}

/// One line of the doctor's answer.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    pub name: String,
    pub status: Status,
    pub detail: String,
    /// What to do about it, when it is not a pass.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fix: Option<String>,
}

impl Check {
    fn pass(name: impl Into<String>, detail: impl Into<String>) -> Self {
        Self {
            name: name.into(),
            status: Status::Pass,
            detail: detail.into(),
            fix: None,
        }
    }
    fn warn(name: impl Into<String>, detail: impl Into<String>, fix: impl Into<String>) -> Self {
        Self {
            name: name.into(),
            status: Status::Warn,
            detail: detail.into(),
            fix: Some(fix.into()),
        }
    }
    fn fail(name: impl Into<String>, detail: impl Into<String>, fix: impl Into<String>) -> Self {
        Self {
            name: name.into(),
            status: Status::Fail,
            detail: detail.into(),
            fix: Some(fix.into()),
        }
    }

    /// The line as printed: status, name, detail, and the fix when there is one.
    pub fn line(&self) -> String {
        let mut l = format!("{} {:<32} {}", self.status.label(), self.name, self.detail);
        if let Some(f) = &self.fix {
            l.push_str("; fix: ");
            l.push_str(f);
        }
        l
    }
}

/// What the kernel says about CAN.
#[derive(Debug, Clone, Default)]
pub struct KernelCan {
    /// socket(AF_CAN, SOCK_RAW, CAN_RAW) works (modules load on demand).
    pub socket_ok: bool,
    /// The CAN protocols of /proc/net/protocols (CAN_RAW, CAN_BCM, ...).
    pub protocols: Vec<String>,
    /// Which of can, can_raw, can_dev, vcan /sys/module or /proc/modules name.
    pub modules: Vec<String>,
}

/// The CAN protocols /proc/net/protocols lists (its first column).
pub fn can_protocols(proc_net_protocols: &str) -> Vec<String> {
    proc_net_protocols
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .filter(|p| p.starts_with("CAN"))
        .map(str::to_owned)
        .collect()
}

/// How the user gets a vcan0 on a kernel that has CAN, or a guest where it has none.
const UML_HINT: &str = "a kernel without CAN (`# CONFIG_CAN is not set` in /proc/config.gz) cannot: use one with CAN, or check the harness in the UML guest: ./vcan-setup.sh --uml -- hil doctor --bus socketcan:vcan0";

/// The kernel's CAN support, and the vcan driver when the bus is a vcan.
pub fn check_kernel_can(k: &KernelCan, vcan: bool) -> Vec<Check> {
    let seen = format!(
        "protocols [{}], modules [{}]",
        k.protocols.join(", "),
        k.modules.join(", ")
    );
    let mut out = vec![if k.socket_ok {
        Check::pass(
            "kernel CAN (can, can_raw)",
            format!("a raw CAN socket opens; {seen}"),
        )
    } else {
        Check::fail(
            "kernel CAN (can, can_raw)",
            format!("socket(AF_CAN) fails: this kernel has no SocketCAN; {seen}"),
            format!("sudo modprobe can can_raw; {UML_HINT}"),
        )
    }];
    if vcan {
        let loaded = k.modules.iter().any(|m| m == "vcan");
        out.push(if loaded {
            Check::pass("vcan driver", "loaded")
        } else if k.socket_ok {
            Check::fail(
                "vcan driver",
                "not loaded",
                "sudo ./vcan-setup.sh (modprobe vcan, then creates and raises vcan0)",
            )
        } else {
            Check::fail("vcan driver", "no CAN in this kernel, so no vcan", UML_HINT)
        });
    }
    out
}

/// The interface as `ip -details -statistics -json link show dev IFACE` reports it.
#[derive(Debug, Clone)]
pub enum LinkReport {
    /// The JSON `ip` printed.
    Json(String),
    /// `ip` says there is no such device.
    Missing,
    /// `ip` could not be asked (not installed, failed otherwise).
    Unavailable(String),
}

fn up_command(iface: &str, bitrate: u32) -> String {
    format!("sudo ip link set {iface} up type can bitrate {bitrate} restart-ms 100")
}

/// The interface's state and settings: up, bit rate against `bitrate`, controller state,
/// restart-ms, error counters, txqueuelen. A vcan has no bit rate, state or counters.
pub fn check_interface(iface: &str, report: &LinkReport, bitrate: u32) -> Vec<Check> {
    let name = |what: &str| format!("{iface}: {what}");
    let json = match report {
        LinkReport::Missing => {
            let fix = if iface.starts_with("vcan") {
                "sudo ./vcan-setup.sh".to_owned()
            } else {
                format!("connect the adapter (is its driver loaded? `ip link` lists the interfaces), then {}", up_command(iface, bitrate))
            };
            return vec![Check::fail(name("interface"), "no such interface", fix)];
        }
        LinkReport::Unavailable(why) => {
            return vec![Check::fail(
                name("interface"),
                format!("cannot ask `ip` about it: {why}"),
                "install iproute2 (sudo apt-get install iproute2)",
            )]
        }
        LinkReport::Json(j) => j,
    };
    let link: Value = match serde_json::from_str::<Value>(json) {
        Ok(Value::Array(mut a)) if !a.is_empty() => a.swap_remove(0),
        _ => {
            return vec![Check::fail(
                name("interface"),
                "`ip -json` printed something unreadable",
                "check `ip -details -statistics -json link show dev IFACE` by hand",
            )]
        }
    };
    let kind = link["linkinfo"]["info_kind"].as_str().unwrap_or("");
    let up = link["flags"]
        .as_array()
        .is_some_and(|f| f.iter().any(|x| x == "UP"));
    let mut out = vec![];
    if link["link_type"] != "can" {
        return vec![Check::fail(
            name("interface"),
            format!("not a CAN interface (link type {})", link["link_type"]),
            "name the CAN interface: --bus socketcan:IFACE",
        )];
    }
    out.push(if up {
        Check::pass(
            name("interface"),
            format!("up, {} ({kind})", link["operstate"].as_str().unwrap_or("?")),
        )
    } else {
        let fix = if kind == "vcan" {
            format!("sudo ip link set {iface} up")
        } else {
            up_command(iface, bitrate)
        };
        Check::fail(name("interface"), format!("down ({kind})"), fix)
    });
    let txqlen = link["txqlen"].as_u64();
    if kind == "vcan" {
        out.push(Check::pass(
            name("bit rate"),
            format!("vcan has no bit rate: frames move at memory speed, none is ever lost to the wire; a real bus at {bitrate} bit/s must carry the load `hil busload` gives"),
        ));
        out.push(Check::pass(
            name("controller state"),
            "vcan has no controller: always error-active, no error counters, no restart-ms",
        ));
        out.push(Check::pass(
            name("txqueuelen"),
            format!(
                "{} (vcan delivers at once, no queue fills)",
                txqlen.map_or("?".into(), |q| q.to_string())
            ),
        ));
        return out;
    }
    let data = &link["linkinfo"]["info_data"];
    out.push(match data["bittiming"]["bitrate"].as_u64() {
        Some(b) if b == u64::from(bitrate) => Check::pass(
            name("bit rate"),
            format!(
                "{b} bit/s, sample point {}",
                data["bittiming"]["sample_point"].as_str().unwrap_or("?")
            ),
        ),
        Some(b) => Check::fail(
            name("bit rate"),
            format!("{b} bit/s, expected {bitrate}: every node on a bus must use the same rate"),
            format!(
                "sudo ip link set {iface} down; {}",
                up_command(iface, bitrate)
            ),
        ),
        None => Check::fail(
            name("bit rate"),
            "no bit timing set",
            up_command(iface, bitrate),
        ),
    });
    let wiring = "check the termination (120 ohm at each end: 60 ohm between CAN_H and CAN_L with the power off), the wiring, and that every node runs the same bit rate";
    let state = data["state"].as_str().unwrap_or("?");
    out.push(match state {
        "ERROR-ACTIVE" => Check::pass(name("controller state"), "ERROR-ACTIVE"),
        "ERROR-WARNING" | "ERROR-PASSIVE" => Check::warn(
            name("controller state"),
            format!("{state}: errors on the bus; frames still flow"),
            wiring,
        ),
        "BUS-OFF" => Check::fail(
            name("controller state"),
            "BUS-OFF: no frame can leave this controller",
            format!("{wiring}; then sudo ip link set {iface} type can restart"),
        ),
        other => Check::fail(
            name("controller state"),
            format!("{other}: not running"),
            up_command(iface, bitrate),
        ),
    });
    out.push(match data["restart_ms"].as_u64() {
        Some(0) | None => Check::warn(
            name("restart-ms"),
            "0: after a bus-off the controller stays off until restarted by hand",
            format!("sudo ip link set {iface} type can restart-ms 100"),
        ),
        Some(ms) => Check::pass(name("restart-ms"), format!("{ms} ms")),
    });
    let x = &link["linkinfo"]["info_xstats"];
    let history = format!(
        "since up: {} bus errors, {} error-warning, {} error-passive, {} bus-off, {} restarts, {} arbitration lost",
        x["bus_error"], x["error_warning"], x["error_passive"], x["bus_off"], x["restarts"], x["arbitration_lost"]
    );
    out.push(
        match (
            data["berr_counter"]["tx"].as_u64(),
            data["berr_counter"]["rx"].as_u64(),
        ) {
            (Some(tx), Some(rx)) if tx.max(rx) < 96 => Check::pass(
                name("error counters"),
                format!("TX {tx}, RX {rx} (warning at 96); {history}"),
            ),
            (Some(tx), Some(rx)) => Check::warn(
                name("error counters"),
                format!("TX {tx}, RX {rx}: at or past the warning level of 96; {history}"),
                wiring,
            ),
            _ => Check::pass(
                name("error counters"),
                format!("not reported by this driver; {history}"),
            ),
        },
    );
    out.push(match txqlen {
        Some(q) if q >= 100 => Check::pass(name("txqueuelen"), q.to_string()),
        q => Check::warn(
            name("txqueuelen"),
            format!(
                "{}: a short stall fills it (3 frames a cycle), and a full queue refuses frames (ENOBUFS: retried, then counted as dropped)",
                q.map_or("?".into(), |q| q.to_string())
            ),
            format!("sudo ip link set {iface} txqueuelen 1000"),
        ),
    });
    out
}

/// The process's real-time limits and capabilities.
#[derive(Debug, Clone, Copy, Default)]
pub struct Limits {
    /// RLIMIT_RTPRIO (soft).
    pub rtprio: u64,
    /// RLIMIT_MEMLOCK (soft), bytes; `None`: unlimited.
    pub memlock: Option<u64>,
    pub cap_sys_nice: bool,
    pub cap_ipc_lock: bool,
}

/// The SCHED_FIFO priority the controller would get when it asks for `wanted`.
pub fn granted_priority(l: &Limits, wanted: i32) -> Option<i32> {
    if l.cap_sys_nice {
        Some(wanted)
    } else if l.rtprio > 0 {
        Some(wanted.min(l.rtprio.min(99) as i32))
    } else {
        None
    }
}

const LIMITS_FILE: &str = "/etc/security/limits.d/99-realtime.conf";

pub fn check_rtprio(l: &Limits, wanted: i32) -> Check {
    let name = "real-time priority (rtprio)";
    let how = if l.cap_sys_nice {
        "CAP_SYS_NICE (no limit applies)".to_owned()
    } else {
        format!("RLIMIT_RTPRIO {}", l.rtprio)
    };
    match granted_priority(l, wanted) {
        Some(p) if p == wanted => Check::pass(name, format!("SCHED_FIFO {p} permitted: {how}")),
        Some(p) => Check::warn(
            name,
            format!("SCHED_FIFO only up to {p} ({how}), {wanted} asked"),
            format!("'@realtime - rtprio 95' (or the user's name) in {LIMITS_FILE}, then log in again"),
        ),
        None => Check::warn(
            name,
            format!("SCHED_FIFO refused ({how}): the controller runs at normal priority, behind every other process"),
            format!("'USER - rtprio 95' in {LIMITS_FILE} and log in again (root, or CAP_SYS_NICE, needs no limit)"),
        ),
    }
}

pub fn check_memlock(l: &Limits) -> Check {
    let name = "locked memory (memlock)";
    const ENOUGH: u64 = 1 << 30;
    match l.memlock {
        _ if l.cap_ipc_lock => Check::pass(name, "CAP_IPC_LOCK: mlockall needs no limit"),
        None => Check::pass(name, "RLIMIT_MEMLOCK unlimited"),
        Some(b) if b >= ENOUGH => {
            Check::pass(name, format!("RLIMIT_MEMLOCK {} MiB", b >> 20))
        }
        Some(b) => Check::warn(
            name,
            format!("RLIMIT_MEMLOCK {} KiB: the controller's mlockall fails (it maps far more), so page faults can stall the loop", b >> 10),
            format!("'USER - memlock unlimited' in {LIMITS_FILE} and log in again (root has CAP_IPC_LOCK)"),
        ),
    }
}

/// What says how preemptible the kernel is.
#[derive(Debug, Clone)]
pub struct Preemption {
    /// /sys/kernel/realtime (1 on PREEMPT_RT), when present.
    pub realtime: Option<String>,
    pub uname_v: String,
    pub cmdline: String,
    /// /sys/kernel/debug/sched/preempt (`none voluntary (full) lazy`), or why it could not be read.
    pub debug_preempt: Result<String, String>,
}

impl Default for Preemption {
    fn default() -> Self {
        Self {
            realtime: None,
            uname_v: String::new(),
            cmdline: String::new(),
            debug_preempt: Err("not read".into()),
        }
    }
}

pub fn check_preemption(p: &Preemption) -> Check {
    let name = "preemption model";
    if p.realtime.as_deref().map(str::trim) == Some("1") || p.uname_v.contains("PREEMPT_RT") {
        return Check::pass(name, "PREEMPT_RT");
    }
    let selected = p.debug_preempt.as_ref().ok().and_then(|s| {
        let start = s.find('(')?;
        let end = s[start..].find(')')? + start;
        Some(s[start + 1..end].to_owned())
    });
    let on_cmdline = p
        .cmdline
        .split_whitespace()
        .find_map(|w| w.strip_prefix("preempt="));
    let dynamic = p.uname_v.contains("PREEMPT_DYNAMIC");
    let model = match (&selected, on_cmdline) {
        (Some(s), _) => format!("{s} (from /sys/kernel/debug/sched/preempt)"),
        (None, Some(c)) => format!("{c} (preempt= on the command line)"),
        (None, None) if dynamic => match &p.debug_preempt {
            Err(why) => format!("chosen at boot, not readable here ({why}; root with debugfs mounted would show it)"),
            Ok(_) => "chosen at boot".into(),
        },
        (None, None) if p.uname_v.contains("PREEMPT") => "full (PREEMPT)".into(),
        (None, None) => "none or voluntary".into(),
    };
    let kernel = if dynamic {
        "a PREEMPT_DYNAMIC kernel, "
    } else {
        ""
    };
    let full = selected.as_deref() == Some("full") || on_cmdline == Some("full");
    Check::warn(
        name,
        format!("{kernel}model {model}: not PREEMPT_RT, so a kernel path can hold a wake-up back for milliseconds"),
        if full {
            "a PREEMPT_RT kernel (mainline since 6.12; Debian: linux-image-rt-amd64) bounds worst cases to tens of us on isolated cores".to_owned()
        } else {
            "a PREEMPT_RT kernel (mainline since 6.12; Debian: linux-image-rt-amd64); short of that, boot with preempt=full".to_owned()
        },
    )
}

/// Isolated CPUs: /sys/devices/system/cpu/isolated and nohz_full.
pub fn check_isolated(isolated: &str, nohz_full: Option<&str>) -> Check {
    let name = "isolated CPUs";
    let iso = isolated.trim();
    let nohz = nohz_full
        .map(str::trim)
        .filter(|s| !s.is_empty() && *s != "(null)");
    if iso.is_empty() {
        Check::warn(
            name,
            "none: the controller's thread shares every CPU with everything else",
            "boot with isolcpus=N nohz_full=N rcu_nocbs=N (N: a core kept for the controller), then run it with --cpu N",
        )
    } else {
        Check::pass(
            name,
            format!("{iso} (nohz_full: {})", nohz.unwrap_or("none")),
        )
    }
}

/// The first CPU of a kernel CPU list (`2-3,6`).
pub fn first_cpu(list: &str) -> Option<usize> {
    list.trim()
        .split(',')
        .next()?
        .split('-')
        .next()?
        .parse()
        .ok()
}

/// The CPU frequency governors, one per CPU that has cpufreq.
pub fn check_governor(governors: &[String]) -> Check {
    let name = "CPU frequency governor";
    if governors.is_empty() {
        return Check::pass(
            name,
            "no cpufreq here (a VM, or the firmware sets the frequency): nothing to set",
        );
    }
    let mut kinds: Vec<&str> = governors.iter().map(|g| g.trim()).collect();
    kinds.sort_unstable();
    kinds.dedup();
    if kinds == ["performance"] {
        Check::pass(name, format!("performance on {} CPUs", governors.len()))
    } else {
        Check::warn(
            name,
            format!("{}: a CPU that slows down between cycles wakes slower", kinds.join(", ")),
            "sudo cpupower frequency-set -g performance (or write performance to /sys/devices/system/cpu/cpu*/cpufreq/scaling_governor)",
        )
    }
}

/// A wake-up measurement against the period the controller runs at: its feedback waits half
/// a period, so a p99 beyond that loses cycles; a tenth of it is a machine that keeps time.
pub fn check_wakeup(name: &str, how: &str, l: &WakeupLatency, period_us: f64) -> Check {
    let detail = format!("{how}: {}", l.line());
    let fix = "see the preemption, isolated-CPU and rtprio lines; run the controller with the options below";
    if l.p99 <= period_us / 10.0 && l.late_share < 0.001 {
        Check::pass(name, detail)
    } else if l.p99 <= period_us / 2.0 {
        Check::warn(name, detail, fix)
    } else {
        Check::fail(
            name,
            format!("{detail}: p99 beyond half a period, where the controller stops waiting for feedback"),
            fix,
        )
    }
}

/// A short real-time run of the controller's own loop (its node and scheduler, against an
/// in-process emulator), measured as `hil bench` measures one: what the doctor predicts from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LoopMeasurement {
    pub seconds: f64,
    pub hz: f64,
    /// The cycles it ran, and the slots it skipped after stalls.
    pub cycles: u64,
    pub cycles_skipped: u64,
    /// SCHED_FIFO at this priority, as the controller would ask.
    pub priority: Option<i32>,
    /// How late it woke for each SYNC against the deadline it slept toward, µs.
    pub lateness_us: Percentiles,
    /// The change in that lateness between consecutive wake-ups, µs.
    pub period_jitter_us: Percentiles,
    /// Deadline misses (late and skipped) of the slots, %.
    pub miss_percent: f64,
}

/// What follows for the controller on this machine.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Advice {
    /// The loop measured, when it ran.
    pub measured: Option<LoopMeasurement>,
    /// A run of the controller here should show about the measured loop's figures.
    pub expected_p99_jitter_us: Option<f64>,
    pub expected_p99_lateness_us: Option<f64>,
    pub expected_miss_percent: Option<f64>,
    /// The measured loop's p99 lateness over the timer's p99 wake-up lateness (`hil bench`'s
    /// goal: at most 1.2).
    pub lateness_vs_floor: Option<f64>,
    /// Why no loop was measured.
    pub not_measured: Option<String>,
    pub controller_options: Vec<String>,
}

/// The options to use: SCHED_FIFO when granted; a spin window covering the p99 wake-up lateness
/// (the measured loop's, or the timer's without it) when a core can be spared for it (more
/// than one CPU) and it fits well inside the period; the first isolated CPU. The figures to
/// expect are the measured loop's.
pub fn advise(
    measured: Result<LoopMeasurement, String>,
    floor: &WakeupLatency,
    priority: Option<i32>,
    cpus: usize,
    isolated: Option<usize>,
    period_us: f64,
) -> Advice {
    let mut o = vec!["--mode realtime".to_owned()];
    if let Some(p) = priority {
        o.push(format!("--rt-priority {p}"));
    }
    let late_p99 = measured.as_ref().map_or(floor.p99, |m| m.lateness_us.p99);
    let spin = (late_p99 / 50.0).ceil() * 50.0;
    if cpus > 1 && spin > 0.0 && spin <= period_us / 2.0 {
        o.push(format!("--rt-spin-us {spin:.0}"));
    }
    if let Some(c) = isolated {
        o.push(format!("--cpu {c}"));
    }
    let m = measured.as_ref().ok().copied();
    Advice {
        measured: m,
        expected_p99_jitter_us: m.map(|m| m.period_jitter_us.p99),
        expected_p99_lateness_us: m.map(|m| m.lateness_us.p99),
        expected_miss_percent: m.map(|m| m.miss_percent),
        lateness_vs_floor: m.map(|m| m.lateness_us.p99 / floor.p99.max(1.0)),
        not_measured: measured.err(),
        controller_options: o,
    }
}

impl Advice {
    pub fn check(&self) -> Check {
        let run = format!("run: controller {}", self.controller_options.join(" "));
        match (&self.measured, &self.not_measured) {
            (Some(m), _) => Check::pass(
                "what follows",
                format!(
                    "measured: the controller's own loop (its node and scheduler against an in-process emulator) in real time at {:.0} Hz for {} s{}, {} cycles: wake-up lateness for each SYNC p50 {:.0} / p99 {:.0} / max {:.0} us ({:.2}x the timer's p99 wake-up), period jitter p50 {:.0} / p99 {:.0} / max {:.0} us, {:.2} % deadline misses ({} cycles skipped after stalls); expect about that: p99 period jitter near {:.0} us, p99 wake-up lateness near {:.0} us, {:.2} % misses; {run}",
                    m.hz,
                    m.seconds,
                    m.priority.map_or(String::new(), |p| format!(", SCHED_FIFO {p}")),
                    m.cycles,
                    m.lateness_us.p50,
                    m.lateness_us.p99,
                    m.lateness_us.max,
                    self.lateness_vs_floor.unwrap_or(f64::NAN),
                    m.period_jitter_us.p50,
                    m.period_jitter_us.p99,
                    m.period_jitter_us.max,
                    m.miss_percent,
                    m.cycles_skipped,
                    m.period_jitter_us.p99,
                    m.lateness_us.p99,
                    m.miss_percent,
                ),
            ),
            (None, why) => Check::warn(
                "what follows",
                format!(
                    "no prediction: the loop could not be measured ({}); {run}",
                    why.as_deref().unwrap_or("not run")
                ),
                "run hil bench --only realtime for the loop's figures",
            ),
        }
    }
}

/// Everything the doctor found.
#[derive(Debug, Clone, Serialize)]
pub struct Diagnosis {
    pub bus: String,
    pub checks: Vec<Check>,
    pub wakeup: Measured,
    pub cyclictest: Option<WakeupLatency>,
    pub advice: Advice,
    pub failed: usize,
    pub warned: usize,
}

/// Reading what the checks need from this machine (the I/O edge of the doctor).
pub mod gather {
    use super::*;
    use std::path::Path;
    use std::process::Command;

    fn read(path: &str) -> Option<String> {
        std::fs::read_to_string(path).ok()
    }

    pub fn kernel_can() -> KernelCan {
        let protocols = can_protocols(&read("/proc/net/protocols").unwrap_or_default());
        let proc_modules = read("/proc/modules").unwrap_or_default();
        let modules = ["can", "can_raw", "can_dev", "vcan"]
            .into_iter()
            .filter(|m| {
                Path::new("/sys/module").join(m).exists()
                    || proc_modules
                        .lines()
                        .any(|l| l.split_whitespace().next() == Some(*m))
            })
            .map(str::to_owned)
            .collect();
        KernelCan {
            socket_ok: bus::socketcan::kernel_has_can(),
            protocols,
            modules,
        }
    }

    pub fn link(iface: &str) -> LinkReport {
        match Command::new("ip")
            .args([
                "-details",
                "-statistics",
                "-json",
                "link",
                "show",
                "dev",
                iface,
            ])
            .output()
        {
            Err(e) => LinkReport::Unavailable(format!("ip: {e}")),
            Ok(o) if o.status.success() => {
                LinkReport::Json(String::from_utf8_lossy(&o.stdout).into_owned())
            }
            Ok(o) => {
                let err = String::from_utf8_lossy(&o.stderr).trim().to_owned();
                if err.contains("does not exist")
                    || !Path::new("/sys/class/net").join(iface).exists()
                {
                    LinkReport::Missing
                } else {
                    LinkReport::Unavailable(err)
                }
            }
        }
    }

    fn rlimit(resource: libc::__rlimit_resource_t) -> Option<u64> {
        let mut r = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: getrlimit writes into a valid rlimit.
        if unsafe { libc::getrlimit(resource, &mut r) } != 0 {
            return Some(0);
        }
        (r.rlim_cur != libc::RLIM_INFINITY).then_some(r.rlim_cur)
    }

    /// The effective capabilities of this process (CapEff of /proc/self/status).
    fn capabilities() -> u64 {
        read("/proc/self/status")
            .and_then(|s| {
                s.lines()
                    .find_map(|l| l.strip_prefix("CapEff:"))
                    .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
            })
            .unwrap_or(0)
    }

    pub fn limits() -> Limits {
        const CAP_IPC_LOCK: u32 = 14;
        const CAP_SYS_NICE: u32 = 23;
        let caps = capabilities();
        Limits {
            rtprio: rlimit(libc::RLIMIT_RTPRIO).unwrap_or(u64::MAX),
            memlock: rlimit(libc::RLIMIT_MEMLOCK),
            cap_sys_nice: caps & (1 << CAP_SYS_NICE) != 0,
            cap_ipc_lock: caps & (1 << CAP_IPC_LOCK) != 0,
        }
    }

    pub fn preemption() -> Preemption {
        let uname_v = Command::new("uname")
            .arg("-v")
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
            .unwrap_or_default();
        let debug = "/sys/kernel/debug/sched/preempt";
        Preemption {
            realtime: read("/sys/kernel/realtime"),
            uname_v,
            cmdline: read("/proc/cmdline").unwrap_or_default(),
            debug_preempt: std::fs::read_to_string(debug).map_err(|e| format!("{debug}: {e}")),
        }
    }

    pub fn isolated() -> (String, Option<String>) {
        (
            read("/sys/devices/system/cpu/isolated").unwrap_or_default(),
            read("/sys/devices/system/cpu/nohz_full"),
        )
    }

    /// Run the controller's own loop in real time at `hz` for `seconds` against an
    /// in-process emulator, at the priority and on the CPU the controller would get, and
    /// measure it from its log as `hil bench` does.
    pub fn measure_loop(
        hz: f64,
        seconds: f64,
        priority: Option<i32>,
        cpu: Option<usize>,
    ) -> anyhow::Result<LoopMeasurement> {
        use controller::config::{ControllerConfig, Mode, SafetyConfig};
        let dir = tempfile::tempdir()?;
        let log = dir.path().join("doctor-loop.mcap");
        let period_ms = 1000.0 / hz;
        let config = ControllerConfig {
            mode: Mode::Realtime,
            duration_s: seconds,
            period_ms,
            rt_priority: priority,
            cpu,
            // Timing is measured here: a stalled machine must not stop the run.
            safety: SafetyConfig {
                stale_cycles: 1_000_000,
                heartbeat_timeout_ms: 600_000.0,
                daq_watchdog_ms: 1000,
                ..Default::default()
            },
            ..Default::default()
        };
        let hub = bus::inproc::InProcHub::new();
        let plant = plant_emulator_io::run::EmulatorThread::spawn(
            plant_emulator::EmulatorConfig {
                mode: plant_emulator::Mode::Realtime,
                period_ms,
                ..Default::default()
            },
            None,
            Box::new(hub.endpoint("daq")),
        );
        let summary = controller_io::run::run_with(
            controller_io::run::RunOptions {
                config,
                log: Some(log.clone()),
            },
            Box::new(hub.endpoint("controller")),
            &std::sync::atomic::AtomicBool::new(false),
        );
        let _ = plant.stop();
        let summary = summary?;
        let figures = crate::bench::loop_figures(&log, period_ms * 1e6)?;
        let slots = summary.cycles + summary.cycles_skipped;
        Ok(LoopMeasurement {
            seconds,
            hz,
            cycles: summary.cycles,
            cycles_skipped: summary.cycles_skipped,
            priority,
            lateness_us: figures.lateness,
            period_jitter_us: figures.jitter,
            miss_percent: summary.deadline_misses as f64 / slots.max(1) as f64 * 100.0,
        })
    }

    pub fn governors() -> Vec<String> {
        let mut g = vec![];
        if let Ok(dir) = std::fs::read_dir("/sys/devices/system/cpu") {
            for e in dir.flatten() {
                let name = e.file_name();
                let name = name.to_string_lossy();
                if name.starts_with("cpu") && name[3..].chars().all(|c| c.is_ascii_digit()) {
                    if let Ok(s) =
                        std::fs::read_to_string(e.path().join("cpufreq/scaling_governor"))
                    {
                        g.push(s.trim().to_owned());
                    }
                }
            }
        }
        g
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn status_of(checks: &[Check], name: &str) -> Status {
        checks
            .iter()
            .find(|c| c.name.ends_with(name))
            .unwrap_or_else(|| panic!("no {name} in {checks:?}"))
            .status
    }

    #[test]
    fn can_protocols_are_the_first_column() {
        let t = "protocol  size sockets  memory press maxhdr  slab module     cl co\nCAN_BCM    1120      0      -1   NI       0   no   can_bcm    n  n\nCAN_RAW    1040      2      -1   NI       0   no   can_raw    n  n\nUDP       1344      0       0   NI       0   yes  kernel      y  y\n";
        assert_eq!(can_protocols(t), vec!["CAN_BCM", "CAN_RAW"]);
    }

    #[test]
    fn no_can_in_the_kernel_fails_both_can_checks_with_a_way_out() {
        let checks = check_kernel_can(&KernelCan::default(), true);
        assert_eq!(checks.len(), 2);
        for c in &checks {
            assert_eq!(c.status, Status::Fail, "{c:?}");
            assert!(c.fix.as_deref().unwrap().contains("--uml"), "{c:?}");
        }
        let ok = KernelCan {
            socket_ok: true,
            protocols: vec!["CAN_RAW".into()],
            modules: vec!["can".into(), "can_raw".into(), "vcan".into()],
        };
        assert!(check_kernel_can(&ok, true)
            .iter()
            .all(|c| c.status == Status::Pass));
        // A real interface does not need vcan.
        assert_eq!(check_kernel_can(&ok, false).len(), 1);
    }

    // As iproute2 prints a real controller (a sample of its JSON, trimmed).
    fn can0(state: &str, bitrate: u32, restart_ms: u32, tx: u32, txqlen: u32) -> LinkReport {
        LinkReport::Json(format!(
            r#"[{{"ifname":"can0","flags":["NOARP","UP","LOWER_UP","ECHO"],"mtu":16,"operstate":"UP","txqlen":{txqlen},"link_type":"can","linkinfo":{{"info_kind":"can","info_data":{{"ctrlmode":[],"state":"{state}","berr_counter":{{"tx":{tx},"rx":0}},"restart_ms":{restart_ms},"bittiming":{{"bitrate":{bitrate},"sample_point":"0.875"}}}},"info_xstats":{{"restarts":0,"bus_error":0,"arbitration_lost":0,"error_warning":0,"error_passive":0,"bus_off":0}}}}}}]"#
        ))
    }

    #[test]
    fn a_healthy_can0_passes_every_interface_check() {
        let c = check_interface(
            "can0",
            &can0("ERROR-ACTIVE", 1_000_000, 100, 0, 1000),
            1_000_000,
        );
        assert_eq!(c.len(), 6, "{c:?}");
        assert!(c.iter().all(|c| c.status == Status::Pass), "{c:?}");
    }

    #[test]
    fn a_wrong_bit_rate_bus_off_and_defaults_are_named() {
        let c = check_interface("can0", &can0("BUS-OFF", 500_000, 0, 256, 10), 1_000_000);
        assert_eq!(status_of(&c, "bit rate"), Status::Fail);
        assert!(c[1].detail.contains("500000") && c[1].detail.contains("1000000"));
        assert_eq!(status_of(&c, "controller state"), Status::Fail);
        assert_eq!(status_of(&c, "restart-ms"), Status::Warn);
        assert_eq!(status_of(&c, "error counters"), Status::Warn);
        assert_eq!(status_of(&c, "txqueuelen"), Status::Warn);
        let passive = check_interface(
            "can0",
            &can0("ERROR-PASSIVE", 1_000_000, 100, 130, 1000),
            1_000_000,
        );
        assert_eq!(status_of(&passive, "controller state"), Status::Warn);
    }

    #[test]
    fn vcan_says_it_has_no_bit_rate_and_a_missing_interface_fails_once() {
        let vcan = LinkReport::Json(r#"[{"ifname":"vcan0","flags":["NOARP","UP","LOWER_UP"],"mtu":72,"operstate":"UNKNOWN","txqlen":1000,"link_type":"can","linkinfo":{"info_kind":"vcan"}}]"#.into());
        let c = check_interface("vcan0", &vcan, 1_000_000);
        assert!(c.iter().all(|c| c.status == Status::Pass), "{c:?}");
        assert!(c.iter().any(|c| c.detail.contains("vcan has no bit rate")));
        let missing = check_interface("can0", &LinkReport::Missing, 1_000_000);
        assert_eq!(missing.len(), 1);
        assert_eq!(missing[0].status, Status::Fail);
        let down = LinkReport::Json(r#"[{"ifname":"vcan0","flags":["NOARP"],"operstate":"DOWN","txqlen":1000,"link_type":"can","linkinfo":{"info_kind":"vcan"}}]"#.into());
        assert_eq!(
            check_interface("vcan0", &down, 1_000_000)[0].status,
            Status::Fail
        );
    }

    #[test]
    fn priority_and_memory_limits() {
        let user = Limits {
            rtprio: 0,
            memlock: Some(8 << 20),
            ..Default::default()
        };
        assert_eq!(granted_priority(&user, 80), None);
        assert_eq!(check_rtprio(&user, 80).status, Status::Warn);
        assert_eq!(check_memlock(&user).status, Status::Warn);
        let limited = Limits { rtprio: 50, ..user };
        assert_eq!(granted_priority(&limited, 80), Some(50));
        let root = Limits {
            cap_sys_nice: true,
            cap_ipc_lock: true,
            ..user
        };
        assert_eq!(granted_priority(&root, 80), Some(80));
        assert_eq!(check_rtprio(&root, 80).status, Status::Pass);
        assert_eq!(check_memlock(&root).status, Status::Pass);
    }

    #[test]
    fn the_preemption_model_is_read_from_each_source() {
        let rt = Preemption {
            realtime: Some("1\n".into()),
            ..Default::default()
        };
        assert_eq!(check_preemption(&rt).status, Status::Pass);
        let dynamic = Preemption {
            uname_v: "#1 SMP PREEMPT_DYNAMIC Debian 6.1.0".into(),
            debug_preempt: Ok("none voluntary (full) lazy\n".into()),
            ..Default::default()
        };
        let c = check_preemption(&dynamic);
        assert_eq!(c.status, Status::Warn);
        assert!(c.detail.contains("model full"), "{c:?}");
        let cmdline = Preemption {
            uname_v: "#1 SMP PREEMPT_DYNAMIC".into(),
            cmdline: "quiet preempt=voluntary".into(),
            debug_preempt: Err("permission denied".into()),
            ..Default::default()
        };
        let c = check_preemption(&cmdline);
        assert!(c.detail.contains("voluntary"), "{c:?}");
        assert!(c.fix.unwrap().contains("preempt=full"));
        let unknown = Preemption {
            uname_v: "#1 SMP PREEMPT_DYNAMIC".into(),
            debug_preempt: Err("permission denied".into()),
            ..Default::default()
        };
        assert!(check_preemption(&unknown).detail.contains("root"));
    }

    #[test]
    fn isolated_cpus_and_governors() {
        assert_eq!(check_isolated("\n", None).status, Status::Warn);
        assert_eq!(check_isolated("2-3\n", Some("2-3")).status, Status::Pass);
        assert_eq!(first_cpu("2-3,6"), Some(2));
        assert_eq!(first_cpu(""), None);
        assert_eq!(check_governor(&[]).status, Status::Pass);
        assert_eq!(
            check_governor(&["performance".into(), "performance".into()]).status,
            Status::Pass
        );
        assert_eq!(
            check_governor(&["performance".into(), "powersave".into()]).status,
            Status::Warn
        );
    }

    #[test]
    fn the_wakeup_judged_against_the_period_and_the_advice_follows_the_measured_loop() {
        let floor = |p99: f64, late: f64| WakeupLatency {
            samples: 1000,
            p99,
            late_share: late,
            ..Default::default()
        };
        // At 1 kHz: a tenth of the period passes, half of it warns, beyond fails.
        assert_eq!(
            check_wakeup("w", "", &floor(80.0, 0.0), 1000.0).status,
            Status::Pass
        );
        assert_eq!(
            check_wakeup("w", "", &floor(240.0, 0.004), 1000.0).status,
            Status::Warn
        );
        assert_eq!(
            check_wakeup("w", "", &floor(600.0, 0.02), 1000.0).status,
            Status::Fail
        );
        // The loop measured: 1.2x the timer's p99 in lateness, its jitter its own.
        let measured = LoopMeasurement {
            seconds: 2.0,
            hz: 1000.0,
            cycles: 2000,
            lateness_us: Percentiles {
                p50: 20.0,
                p99: 124.8,
                max: 900.0,
            },
            period_jitter_us: Percentiles {
                p50: 3.0,
                p99: 61.0,
                max: 880.0,
            },
            miss_percent: 0.25,
            ..Default::default()
        };
        let a = advise(
            Ok(measured),
            &floor(104.0, 0.0038),
            Some(80),
            2,
            None,
            1000.0,
        );
        // The figures to expect are the loop's, not the timer's.
        assert_eq!(a.expected_p99_jitter_us, Some(61.0));
        assert_eq!(a.expected_p99_lateness_us, Some(124.8));
        assert_eq!(a.expected_miss_percent, Some(0.25));
        assert!((a.lateness_vs_floor.unwrap() - 1.2).abs() < 1e-12);
        // The spin window covers the loop's p99 lateness, rounded up to 50 us.
        assert_eq!(
            a.controller_options,
            ["--mode realtime", "--rt-priority 80", "--rt-spin-us 150"]
        );
        let line = a.check();
        assert_eq!(line.status, Status::Pass);
        for said in [
            "measured:",
            "for 2 s",
            "2000 cycles",
            "p99 125",
            "near 61 us",
        ] {
            assert!(line.detail.contains(said), "{said}: {}", line.detail);
        }
        // Without a loop there is nothing to predict from, and the line says why.
        let none = advise(
            Err("no bus".into()),
            &floor(104.0, 0.0),
            None,
            1,
            Some(0),
            1000.0,
        );
        assert_eq!(none.expected_p99_jitter_us, None);
        assert_eq!(none.check().status, Status::Warn);
        assert!(none.check().detail.contains("no bus"));
        let one_cpu = none;
        assert_eq!(one_cpu.controller_options, ["--mode realtime", "--cpu 0"]);
    }
}
