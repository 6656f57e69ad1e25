//! `hil tune FILE.toml`: the best gains of each law for the file's objective, over its cases
//! and plant variations; writes a scenario with them.

use crate::logs::analyse_controller_log;
use crate::scenario::RunPlan;
use crate::tune::{Evaluator, LawResult, Point, RunEnd, Tuning};
use anyhow::{anyhow, Context, Result};
use bus::inproc::InProcHub;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

#[derive(clap::Args)]
pub struct Args {
    /// The tuning file (see scenarios/tune-paper.toml).
    file: PathBuf,
    /// Where the scenario with the tuned gains goes (default: <name>-tuned.toml beside the file).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Runs at once (default: every core).
    #[arg(long)]
    jobs: Option<usize>,
    /// The results as JSON on stdout.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<i32> {
    let tuning = Tuning::load(&args.file)?;
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if jobs == 0 {
        anyhow::bail!("--jobs must be at least 1, got 0");
    }
    let runner = InProcess { jobs };
    let mut results = vec![];
    for &law in tuning.laws() {
        eprintln!(
            "tuning {} ({} evaluations at most, {jobs} at once)",
            law.label(),
            tuning.file.max_evaluations
        );
        let progress = |n: u64, p: &Point, best: &Point| {
            eprintln!(
                "  {n:>4}  {:<40} objective {:.5}  (best {:.5})",
                gains_line(p),
                p.objective,
                best.objective
            );
        };
        let r = tuning
            .tune(law, &runner, &progress)
            .map_err(crate::cmd::Failed)?;
        results.push((law, r));
    }
    let out = args.out.unwrap_or_else(|| {
        args.file
            .with_file_name(format!("{}-tuned.toml", tuning.name))
    });
    std::fs::write(&out, tuning.tuned_scenario(&results)?)
        .with_context(|| format!("cannot write {}", out.display()))?;
    if args.json {
        let v: Vec<&LawResult> = results.iter().map(|(_, r)| r).collect();
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        for (_, r) in &results {
            println!("{}", render(r));
        }
    }
    // Stdout stays one JSON document with --json.
    let wrote = format!("wrote {} (hil run {0})", out.display());
    if args.json {
        eprintln!("{wrote}");
    } else {
        println!("{wrote}");
    }
    Ok(0)
}

fn gains_line(p: &Point) -> String {
    p.gains
        .iter()
        .map(|(k, v)| format!("{k}={v:.4}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn render(r: &LawResult) -> String {
    let line = |what: &str, p: &Point| {
        format!(
            "  {what:<6} {:<44} objective {:.5}  RMS {:.5} rad  TV(u) {:.1} V/s  not converged {}/{}  stopped {}/{}",
            gains_line(p),
            p.objective,
            p.rms_rad_mean,
            p.tv_u_per_s_mean,
            p.not_converged,
            p.runs,
            p.stopped,
            p.runs
        )
    };
    format!(
        "{} after {} evaluations:\n{}\n{}",
        r.law,
        r.evaluations,
        line("start", &r.start),
        line("best", &r.best)
    )
}

/// Each run in this process: the plant emulator on a thread of its own and the controller,
/// over the in-process bus in lock-step, `jobs` runs at once.
struct InProcess {
    jobs: usize,
}

impl InProcess {
    fn one(plan: &RunPlan, t0: f64) -> RunEnd {
        let go = || -> Result<RunEnd> {
            let dir = tempfile::tempdir()?;
            let log = dir.path().join("controller.mcap");
            let hub = InProcHub::new();
            let plant = plant_emulator::run::EmulatorThread::spawn(
                plan.plant.clone(),
                None,
                Box::new(hub.endpoint("daq")),
            );
            let stop = AtomicBool::new(false);
            let result = controller::run::run_with(
                controller::run::RunOptions {
                    config: plan.controller.clone(),
                    log: Some(log.clone()),
                },
                Box::new(hub.endpoint("controller")),
                &stop,
            );
            let _ = plant.stop();
            match result {
                Ok(_) => Ok(RunEnd::Finished(Box::new(analyse_controller_log(
                    &log, t0, 1e6,
                )?))),
                Err(e) => Ok(RunEnd::Stopped(e.to_string())),
            }
        };
        go().unwrap_or_else(|e| RunEnd::Stopped(format!("{e:#}")))
    }
}

impl Evaluator for InProcess {
    fn run_all(&self, plans: &[RunPlan], t0: f64) -> Vec<RunEnd> {
        let next = AtomicUsize::new(0);
        let ends: Mutex<Vec<Option<RunEnd>>> = Mutex::new(vec![None; plans.len()]);
        std::thread::scope(|s| {
            for _ in 0..self.jobs.min(plans.len()) {
                s.spawn(|| loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(plan) = plans.get(i) else { break };
                    let end = Self::one(plan, t0);
                    ends.lock().expect("not poisoned")[i] = Some(end);
                });
            }
        });
        ends.into_inner()
            .expect("not poisoned")
            .into_iter()
            .map(|e| {
                e.ok_or_else(|| anyhow!("a run did not report"))
                    .expect("every run reports")
            })
            .collect()
    }
}
