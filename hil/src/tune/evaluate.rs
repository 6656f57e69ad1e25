//! Where a tuning's runs are evaluated: in this process, `jobs` at once ([`InProcess`]), or as a
//! Slurm array per evaluation ([`OnSlurm`]), whose tasks are `hil tune-worker`.

use super::{Evaluator, RunEnd, Terms};
use crate::runs::scenario::RunPlan;
use anyhow::{anyhow, Context, Result};
use canopen::select::DaqSelection;
use controller::node::Outcome;
use hil_analysis::metrics::run_metrics;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// Each run in this process, the controller node and the emulator node in lock-step in one
/// thread ([`crate::runs::sim`], as campaigns run), `jobs` runs at once.
#[derive(Debug)]
pub struct InProcess {
    pub jobs: usize,
    pub daq: DaqSelection,
}

impl InProcess {
    pub fn one(daq: &DaqSelection, plan: &RunPlan, t0: f64) -> RunEnd {
        let cc = &plan.controller;
        match crate::runs::sim::simulate_on(daq, cc, &plan.plant, t0, None, &|| false) {
            Ok(Some(run)) if run.outcome == Outcome::Finished => {
                match run_metrics(&run.after_t0, cc, t0, 1e6) {
                    Some(m) => RunEnd::Finished(Terms::of(&m)),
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
                    let end = Self::one(&self.daq, plan, t0);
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

/// Each evaluation's runs as a Slurm array: its plans written to `dir/eval-N/plans.json`, task K
/// running the runs i with i % tasks == K (`hil tune-worker`), their ends read back.
#[derive(Debug)]
pub struct OnSlurm {
    pub dir: PathBuf,
    /// The `hil` the tasks run.
    pub hil: PathBuf,
    pub array_size: Option<u64>,
    /// The `--daq` of the workers.
    pub daq_arg: Option<String>,
    /// Partition and time limit; one CPU per task.
    pub options: crate::campaign::slurm::SlurmOptions,
    pub evaluations: AtomicUsize,
}

impl OnSlurm {
    fn evaluate(&self, plans: &[RunPlan], t0: f64) -> Result<Vec<RunEnd>> {
        use crate::campaign::slurm::{quoted, sbatch, sbatch_header, wait_for};
        let n = self.evaluations.fetch_add(1, Ordering::Relaxed);
        let dir = self.dir.join(format!("eval-{n}"));
        std::fs::create_dir_all(dir.join("slurm"))?;
        std::fs::write(dir.join("plans.json"), serde_json::to_vec(plans)?)?;
        let tasks = self
            .array_size
            .unwrap_or(plans.len() as u64)
            .clamp(1, plans.len() as u64);
        let mut script = sbatch_header("hil-tune", &dir.join("slurm/task-%a.out"), &self.options)?;
        script += &format!("#SBATCH --array=0-{}\n", tasks - 1);
        script += &format!(
            "exec {} tune-worker {} --shard {tasks} --t0 {t0}{}\n",
            quoted(&self.hil),
            quoted(&dir),
            self.daq_arg.as_ref().map_or(String::new(), |d| format!(
                " --daq {}",
                quoted(Path::new(d))
            ))
        );
        let path = dir.join("slurm/array.sbatch");
        std::fs::write(&path, script)?;
        let id = sbatch(&[path.to_str().context("a UTF-8 path")?])?;
        wait_for(&id, &[], &dir)?;
        let mut ends: Vec<Option<RunEnd>> = vec![None; plans.len()];
        for k in 0..tasks {
            let file = dir.join(format!("ends-{k}.json"));
            let text = std::fs::read_to_string(&file)
                .with_context(|| format!("task {k} wrote no {}", file.display()))?;
            let part: Vec<(usize, RunEnd)> = serde_json::from_str(&text)
                .with_context(|| format!("{} is not a task's results", file.display()))?;
            for (i, e) in part {
                if let Some(slot) = ends.get_mut(i) {
                    *slot = Some(e);
                }
            }
        }
        ends.into_iter()
            .enumerate()
            .map(|(i, e)| e.ok_or_else(|| anyhow!("no task reported run {i} of {}", dir.display())))
            .collect()
    }
}

impl Evaluator for OnSlurm {
    fn run_all(&self, plans: &[RunPlan], t0: f64) -> Vec<RunEnd> {
        match self.evaluate(plans, t0) {
            Ok(ends) => ends,
            // The tuning stops on a failed evaluation, with its reason.
            Err(e) => vec![RunEnd::Failed(format!("{e:#}")); plans.len()],
        }
    }
}
