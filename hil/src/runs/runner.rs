//! `hil run`: the plant emulator and the controller as two processes on one bus, one run per
//! case and law, each into its own directory of the run directory.

use crate::logs::analyse_controller_log;
use crate::runs::scenario::{RunPlan, Scenario};
use anyhow::{bail, Context, Result};
use bus::BusSpec;
use hil_analysis::metrics::RunMetrics;
use std::io::Write;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{ExitStatus, Stdio};
use std::time::{Duration, Instant};
use tokio::process::{Child, Command};

/// How one process of a run ended.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ProcessEnd {
    /// Its exit status, when it exited.
    pub exit: Option<i32>,
    /// The name of the signal that ended it (`SIGKILL`), when one did.
    pub signal: Option<String>,
    /// Its last line on stderr, when it exited with a status other than 0 (a process killed
    /// by a signal had no last word).
    pub message: Option<String>,
}

impl ProcessEnd {
    /// The end of a process with `status`, whose stderr went to `stderr`.
    fn of(status: ExitStatus, stderr: &Path) -> Self {
        let exit = status.code();
        Self {
            exit,
            signal: status.signal().map(signal_name),
            message: exit.filter(|&c| c != 0).and_then(|_| last_line(stderr)),
        }
    }

    pub fn succeeded(&self) -> bool {
        self.exit == Some(0)
    }

    /// `exit 1`, `killed by SIGKILL`.
    pub fn status(&self) -> String {
        match (&self.signal, self.exit) {
            (Some(sig), _) => format!("killed by {sig}"),
            (None, Some(code)) => format!("exit {code}"),
            (None, None) => "no exit status".into(),
        }
    }

    /// `(exit 1): its last line`.
    fn describe(&self) -> String {
        match &self.message {
            Some(m) => format!("({}): {m}", self.status()),
            None => format!("({})", self.status()),
        }
    }
}

/// The name of a signal (`SIGKILL`), or its number for one without a usual name.
pub fn signal_name(sig: i32) -> String {
    const NAMES: &[(i32, &str)] = &[
        (libc::SIGHUP, "SIGHUP"),
        (libc::SIGINT, "SIGINT"),
        (libc::SIGQUIT, "SIGQUIT"),
        (libc::SIGILL, "SIGILL"),
        (libc::SIGTRAP, "SIGTRAP"),
        (libc::SIGABRT, "SIGABRT"),
        (libc::SIGBUS, "SIGBUS"),
        (libc::SIGFPE, "SIGFPE"),
        (libc::SIGKILL, "SIGKILL"),
        (libc::SIGUSR1, "SIGUSR1"),
        (libc::SIGSEGV, "SIGSEGV"),
        (libc::SIGUSR2, "SIGUSR2"),
        (libc::SIGPIPE, "SIGPIPE"),
        (libc::SIGALRM, "SIGALRM"),
        (libc::SIGTERM, "SIGTERM"),
        (libc::SIGXCPU, "SIGXCPU"),
        (libc::SIGXFSZ, "SIGXFSZ"),
        (libc::SIGSYS, "SIGSYS"),
    ];
    NAMES
        .iter()
        .find(|(n, _)| *n == sig)
        .map_or_else(|| format!("signal {sig}"), |(_, name)| (*name).to_owned())
}

/// How one run went.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunOutcome {
    pub case: String,
    pub law: String,
    pub dir: PathBuf,
    pub controller: ProcessEnd,
    pub plant: ProcessEnd,
    /// The plant emulator outlived the grace after SIGTERM and was killed.
    pub plant_hung: bool,
    pub wall_s: f64,
    pub metrics: Option<RunMetrics>,
    /// Why there are no metrics.
    pub analysis_error: Option<String>,
    pub plant_summary: Option<serde_json::Value>,
}

impl RunOutcome {
    /// One line per way this run failed: a process that did not exit 0, a log that could not
    /// be analysed; the plant emulator first, as its failure stops the controller too.
    pub fn failures(&self) -> Vec<String> {
        let run = format!("{} {}", self.case, self.law);
        let mut v = vec![];
        if self.plant_hung {
            v.push(format!(
                "{run}: the plant emulator did not stop within {} s of SIGTERM and was killed",
                PLANT_GRACE.as_secs()
            ));
        } else if !self.plant.succeeded() {
            v.push(format!(
                "{run}: the plant emulator failed {}",
                self.plant.describe()
            ));
        }
        if !self.controller.succeeded() {
            v.push(format!(
                "{run}: the controller did not finish {}",
                self.controller.describe()
            ));
        }
        if let Some(e) = &self.analysis_error {
            v.push(format!(
                "{run}: the analysis of its controller log failed: {e}"
            ));
        }
        v
    }
}

/// How long the plant emulator has to finish its log once asked to stop.
const PLANT_GRACE: Duration = Duration::from_secs(5);

/// The best bus here: vcan0 when this kernel has it up and it opens, else the user-space bus.
pub fn best_bus() -> (BusSpec, &'static str) {
    if bus::socketcan::kernel_has_can() && Path::new("/sys/class/net/vcan0").exists() {
        let spec = BusSpec::SocketCan {
            interface: "vcan0".into(),
        };
        if spec.open(&[]).is_ok() {
            return (spec, "real vcan (SocketCAN)");
        }
    }
    (
        BusSpec::Local { name: format!("hil-{}", std::process::id()) },
        "the user-space bus (this kernel has no vcan0; `./vcan-setup.sh` or `hil run --uml` for real SocketCAN)",
    )
}

/// For the user-space bus every run gets a bus of its own, so a straggler cannot disturb the
/// next run.
fn bus_for(spec: &BusSpec, index: usize) -> BusSpec {
    match spec {
        BusSpec::Local { name } => BusSpec::Local {
            name: format!("{name}-{index}"),
        },
        other => other.clone(),
    }
}

/// How both processes of every run are started, beyond their configuration files.
#[derive(Debug, Clone, Default)]
pub struct ProcessOptions {
    /// Each process polls the bus this long before blocking (`--busy-poll-us`); 0: never.
    pub busy_poll_us: u64,
    /// The `--daq` both processes get (checked); none: their default, the native protocol.
    pub daq: Option<String>,
    /// More arguments for the controller process (the live view's).
    pub controller_args: Vec<String>,
}

fn spawn(
    exe: &Path,
    role: &str,
    bus: &BusSpec,
    config: &Path,
    log: &Path,
    stderr: &Path,
    options: &ProcessOptions,
) -> Result<Child> {
    let err = std::fs::File::create(stderr)
        .with_context(|| format!("cannot create {}", stderr.display()))?;
    let mut command = Command::new(exe);
    if let Some(daq) = &options.daq {
        command.arg(role).arg("--daq").arg(daq);
    } else {
        command.arg(role);
    }
    command
        .arg("--bus")
        .arg(bus.to_string())
        .arg("--config")
        .arg(config)
        .arg("--log")
        .arg(log)
        .arg("--busy-poll-us")
        .arg(options.busy_poll_us.to_string())
        .args(if role == "controller" {
            &options.controller_args[..]
        } else {
            &[]
        })
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(err)
        .kill_on_drop(true)
        .spawn()
        .with_context(|| format!("cannot start the {role} process"))
}

fn signal(child: &Child, sig: i32) {
    if let Some(pid) = child.id() {
        // SAFETY: kill(2) on a child we started and have not reaped.
        unsafe { libc::kill(pid as i32, sig) };
    }
}

/// SIGTERM, then SIGKILL after `grace`: how it ended, and whether it needed the SIGKILL.
async fn stop_child(child: &mut Child, grace: Duration) -> Result<(ExitStatus, bool)> {
    signal(child, libc::SIGTERM);
    if let Ok(status) = tokio::time::timeout(grace, child.wait()).await {
        return Ok((status?, false));
    }
    child.kill().await?;
    Ok((child.wait().await?, true))
}

fn last_line(path: &Path) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()?
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .map(str::to_owned)
}

fn plant_summary(path: &Path) -> Option<serde_json::Value> {
    let log = bus::log::scan_log(path, |_| Ok::<(), bus::log::LogError>(())).ok()?;
    let m = log.metadata_named("plant-emulator-summary")?;
    serde_json::from_str(m.get("summary")?).ok()
}

/// Run one plan in `dir`, saying how it goes on stderr unless `quiet`. The flag says it was
/// interrupted by Ctrl-C (both processes stopped, logs kept).
pub async fn run_one(
    exe: &Path,
    bus: &BusSpec,
    plan: &RunPlan,
    dir: &Path,
    label: &str,
    options: &ProcessOptions,
    quiet: bool,
) -> Result<(RunOutcome, bool)> {
    std::fs::create_dir_all(dir)?;
    let ctl_cfg = dir.join("controller.toml");
    let plant_cfg = dir.join("plant.toml");
    std::fs::write(&ctl_cfg, toml::to_string(&plan.controller)?)?;
    std::fs::write(&plant_cfg, toml::to_string(&plan.plant)?)?;
    let start = Instant::now();
    let mut plant = spawn(
        exe,
        "plant-emulator",
        bus,
        &plant_cfg,
        &dir.join("plant.mcap"),
        &dir.join("plant.stderr.txt"),
        options,
    )?;
    let mut ctl = spawn(
        exe,
        "controller",
        bus,
        &ctl_cfg,
        &dir.join("controller.mcap"),
        &dir.join("controller.stderr.txt"),
        options,
    )?;
    let mut tick = tokio::time::interval(Duration::from_millis(250));
    // A live line only where someone watches; a log file gets the final line alone.
    let show_progress = !quiet && std::io::IsTerminal::is_terminal(&std::io::stderr());
    let mut interrupted = false;
    // The plant emulator runs until stopped: an end of its own is its failure, kept for the
    // report (the controller sees its feedback stop and stops by itself).
    let mut plant_status = None;
    let ctl_status = loop {
        tokio::select! {
            s = ctl.wait() => break s?,
            s = plant.wait(), if plant_status.is_none() => plant_status = Some(s?),
            _ = tokio::signal::ctrl_c(), if !interrupted => {
                // The controller sends 0 V and an e-stop and finishes its log on SIGINT.
                interrupted = true;
                signal(&ctl, libc::SIGINT);
            }
            _ = tick.tick(), if show_progress => {
                let secs = start.elapsed().as_secs_f64();
                eprint!("\r  {label:<40} running {secs:5.1} s");
                let _ = std::io::stderr().flush();
            }
        }
    };
    let (plant_status, plant_hung) = match plant_status {
        Some(s) => (s, false),
        None => stop_child(&mut plant, PLANT_GRACE).await?,
    };
    let wall_s = start.elapsed().as_secs_f64();
    let controller = ProcessEnd::of(ctl_status, &dir.join("controller.stderr.txt"));
    let plant = ProcessEnd::of(plant_status, &dir.join("plant.stderr.txt"));
    let cr = if show_progress { "\r" } else { "" };
    if !quiet {
        eprintln!(
            "{cr}  {label:<40} {} in {wall_s:.2} s",
            if controller.succeeded() && plant.succeeded() && !plant_hung {
                "done"
            } else {
                "STOPPED"
            }
        );
    }
    let (metrics, analysis_error) =
        match analyse_controller_log(&dir.join("controller.mcap"), 0.0, 1e6) {
            Ok(m) => (Some(m), None),
            Err(e) => (None, Some(format!("{e:#}"))),
        };
    let outcome = RunOutcome {
        case: plan.case.clone(),
        law: plan.law.label().to_owned(),
        dir: dir.to_owned(),
        controller,
        plant,
        plant_hung,
        wall_s,
        metrics,
        analysis_error,
        plant_summary: plant_summary(&dir.join("plant.mcap")),
    };
    Ok((outcome, interrupted))
}

/// Run a whole scenario into a new directory under `out`.
pub async fn run_scenario(
    scenario: &Scenario,
    bus: &BusSpec,
    out: &Path,
    options: &ProcessOptions,
) -> Result<(PathBuf, Vec<RunOutcome>, bool)> {
    let exe = std::env::current_exe().context("cannot find this program's own path")?;
    let stamp = {
        let secs = bus::clock::wall_ns() / 1_000_000_000;
        // UTC date and time, without a date crate: days since the epoch to a civil date.
        let (d, s) = (secs / 86_400, secs % 86_400);
        let (y, m, dd) = civil_from_days(d as i64);
        format!(
            "{y:04}{m:02}{dd:02}-{:02}{:02}{:02}",
            s / 3600,
            s % 3600 / 60,
            s % 60
        )
    };
    let safe_name: String = scenario
        .name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let mut root = out.join(format!("{stamp}-{safe_name}"));
    let mut n = 1;
    while root.exists() {
        n += 1;
        root = out.join(format!("{stamp}-{safe_name}-{n}"));
    }
    std::fs::create_dir_all(&root).with_context(|| format!("cannot create {}", root.display()))?;
    std::fs::write(
        root.join("scenario.toml"),
        toml::to_string(&scenario.source)?,
    )?;
    let mut outcomes = vec![];
    let mut interrupted = false;
    for (i, plan) in scenario.runs.iter().enumerate() {
        let dir = root.join(format!("{}-{}", plan.case, plan.law.name()));
        let label = format!(
            "[{}/{}] {} {}",
            i + 1,
            scenario.runs.len(),
            plan.case,
            plan.law.label()
        );
        let (o, stop) = run_one(&exe, &bus_for(bus, i), plan, &dir, &label, options, false).await?;
        outcomes.push(o);
        if stop {
            interrupted = true;
            break;
        }
    }
    std::fs::write(
        root.join("summary.json"),
        serde_json::to_string_pretty(&outcomes)?,
    )?;
    Ok((root, outcomes, interrupted))
}

/// Days since 1970-01-01 to (year, month, day), proleptic Gregorian (H. Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

/// Check that a bus opens before anything is created.
pub fn check_bus(spec: &BusSpec) -> Result<()> {
    if let BusSpec::SocketCan { .. } = spec {
        if let Err(e) = spec.open(&[]) {
            bail!("{:#}", anyhow::Error::from(e));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_killed_process_is_named_by_its_signal() {
        let dir = tempfile::tempdir().unwrap();
        let stderr = dir.path().join("err.txt");
        std::fs::write(&stderr, "starting\nsafety stop: no feedback\n\n").unwrap();
        // Wait statuses as waitpid(2) gives them: a signal in the low 7 bits, an exit code
        // in the next 8.
        let killed = ProcessEnd::of(ExitStatus::from_raw(libc::SIGKILL), &stderr);
        assert_eq!(killed.describe(), "(killed by SIGKILL)");
        assert!(!killed.succeeded());
        let failed = ProcessEnd::of(ExitStatus::from_raw(1 << 8), &stderr);
        assert_eq!(failed.describe(), "(exit 1): safety stop: no feedback");
        let done = ProcessEnd::of(ExitStatus::from_raw(0), &stderr);
        assert!(done.succeeded() && done.message.is_none());
        assert_eq!(signal_name(libc::SIGTERM), "SIGTERM");
        assert_eq!(
            signal_name(libc::SIGRTMIN() + 1),
            format!("signal {}", libc::SIGRTMIN() + 1)
        );
    }

    #[test]
    fn civil_dates() {
        assert_eq!(super::civil_from_days(0), (1970, 1, 1));
        // 2026-12-12 is day 20799.
        assert_eq!(super::civil_from_days(20_799), (2026, 12, 12));
        assert_eq!(super::civil_from_days(11_016), (2000, 2, 29));
    }
}
