//! `hil tune FILE.toml`: the best gains of each law for the file's objective, over its cases
//! and plant variations; writes a scenario with them.

use crate::metrics::run_metrics;
use crate::scenario::RunPlan;
use crate::tune::{Evaluator, LawResult, Point, RunEnd, Tuning};
use anyhow::{anyhow, Context, Result};
use controller::node::Outcome;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

#[derive(clap::Args)]
pub struct Args {
    /// The tuning file (see tuning/tune-paper.toml).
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

/// Each run in this process, the controller node and the emulator node in lock-step in one
/// thread ([`crate::sim`], as campaigns run), `jobs` runs at once.
struct InProcess {
    jobs: usize,
}

impl InProcess {
    fn one(plan: &RunPlan, t0: f64) -> RunEnd {
        let cc = &plan.controller;
        match crate::sim::simulate(cc, &plan.plant, t0, None, &|| false) {
            Ok(Some(run)) if run.outcome == Outcome::Finished => {
                match run_metrics(&run.after_t0, cc, t0, 1e6) {
                    Some(m) => RunEnd::Finished(Box::new(m)),
                    None => RunEnd::Stopped(format!("no cycle after t0 = {t0} s")),
                }
            }
            Ok(Some(run)) => RunEnd::Stopped(run.outcome.to_string()),
            Ok(None) => RunEnd::Failed("abandoned".into()),
            Err(e) => RunEnd::Failed(e.to_string()),
        }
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
