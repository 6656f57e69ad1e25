//! `hil tune FILE.toml`: the best gains of each law for the file's objective, over its cases
//! and plant variations; writes a scenario with them.

use anyhow::{Context, Result};
use canopen::select::DaqSelection;
use hil::runs::scenario::RunPlan;
use hil::tune::evaluate::{InProcess, OnSlurm};
use hil::tune::{Evaluator, LawResult, Point, RunEnd, Tuning};
use std::path::PathBuf;
use std::sync::atomic::AtomicUsize;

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
    /// Each evaluation's runs as a Slurm job array (sbatch) instead of on this machine's
    /// cores; the nodes must see the work directory and the hil executable.
    #[arg(long)]
    slurm: bool,
    /// Array tasks per evaluation (default: one per run).
    #[arg(long, requires = "slurm")]
    array_size: Option<u64>,
    #[arg(long, requires = "slurm")]
    partition: Option<String>,
    /// Each task's time limit, as sbatch takes it.
    #[arg(long, requires = "slurm")]
    time: Option<String>,
    /// Where the evaluations' plans and results go (default: <name>-tune beside the file).
    #[arg(long, requires = "slurm")]
    work_dir: Option<PathBuf>,
}

/// `hil tune-worker`: shard K of an evaluation's runs, on a batch node.
#[derive(clap::Args)]
pub struct WorkerArgs {
    /// The evaluation's directory: plans.json in, ends-K.json out.
    dir: PathBuf,
    /// N; K comes from SLURM_ARRAY_TASK_ID.
    #[arg(long)]
    shard: u64,
    #[arg(long)]
    t0: f64,
    /// The DAQ profile of the runs, as `hil tune` resolved it (default: native).
    #[arg(long, value_name = "PROFILE")]
    daq: Option<String>,
}

pub fn run(args: Args) -> Result<i32> {
    let tuning = Tuning::load(&args.file)?;
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if jobs == 0 {
        anyhow::bail!("--jobs must be at least 1, got 0");
    }
    let local = InProcess {
        jobs,
        daq: tuning.daq.clone(),
    };
    let cluster;
    let runner: &dyn Evaluator = if args.slurm {
        let dir = args
            .work_dir
            .clone()
            .unwrap_or_else(|| args.file.with_file_name(format!("{}-tune", tuning.name)));
        let options = hil::campaign::slurm::SlurmOptions {
            partition: args.partition.clone(),
            array_size: None,
            time: args.time.clone(),
            cpus_per_task: 1,
            no_submit: false,
            wait: true,
        };
        // What goes into the #SBATCH lines, refused before anything is written.
        options.check()?;
        hil::campaign::slurm::check_sbatch_path(
            "--work-dir",
            &std::path::absolute(&dir)
                .with_context(|| format!("cannot resolve {}", dir.display()))?,
        )?;
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        cluster = OnSlurm {
            dir: dir
                .canonicalize()
                .with_context(|| format!("cannot resolve {}", dir.display()))?,
            hil: std::env::current_exe().context("cannot find the hil executable")?,
            array_size: args.array_size,
            daq_arg: tuning.daq_arg.clone(),
            options,
            evaluations: AtomicUsize::new(0),
        };
        &cluster
    } else {
        &local
    };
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
            .tune(law, runner, &progress)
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

/// `hil tune-worker DIR --shard N --t0 T`: the runs i with i % N == K of DIR/plans.json, K from
/// SLURM_ARRAY_TASK_ID; their ends to DIR/ends-K.json.
pub fn worker(args: WorkerArgs) -> Result<i32> {
    let k: u64 = std::env::var("SLURM_ARRAY_TASK_ID")
        .context("tune-worker runs as a Slurm array task: SLURM_ARRAY_TASK_ID is not set")?
        .trim()
        .parse()
        .context("SLURM_ARRAY_TASK_ID is not a whole number")?;
    if args.shard == 0 || k >= args.shard {
        anyhow::bail!("--shard {} with task {k}: K must be below N", args.shard);
    }
    let daq = match &args.daq {
        Some(d) => DaqSelection::parse(d)?,
        None => DaqSelection::Native,
    };
    let file = args.dir.join("plans.json");
    let plans: Vec<RunPlan> = serde_json::from_slice(
        &std::fs::read(&file).with_context(|| format!("cannot read {}", file.display()))?,
    )
    .with_context(|| format!("{} holds no plans", file.display()))?;
    let ends: Vec<(usize, RunEnd)> = plans
        .iter()
        .enumerate()
        .filter(|(i, _)| *i as u64 % args.shard == k)
        .map(|(i, p)| (i, InProcess::one(&daq, p, args.t0)))
        .collect();
    let out = args.dir.join(format!("ends-{k}.json"));
    let tmp = args.dir.join(format!(".ends-{k}.json.tmp"));
    std::fs::write(&tmp, serde_json::to_vec(&ends)?)?;
    std::fs::rename(&tmp, &out)?;
    Ok(0)
}
