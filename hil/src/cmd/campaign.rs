//! `hil campaign`: a scenario over a grid or a Monte-Carlo draw of its configuration, on every
//! core; `collect` merges shards; `report` sums a campaign up.

use super::Failed;
use anyhow::{anyhow, bail, Context, Result};
use hil::campaign::exec::{self, ExecOptions};
use hil::campaign::{rows, spec};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct Args {
    #[command(subcommand)]
    command: Option<Sub>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(clap::Subcommand)]
enum Sub {
    /// Run a campaign file (the same as `hil campaign FILE`).
    Run(RunArgs),
    /// Submit a campaign file to a batch system as an array of shards (`--slurm`), and a job
    /// that collects them and writes the report once they all succeeded.
    Submit(SubmitArgs),
    /// Merge the shard files of a campaign directory into rows.jsonl and rows.csv.
    Collect { dir: PathBuf },
    /// Tables and plots of a campaign directory.
    Report {
        dir: PathBuf,
        /// Where the plots go (default: DIR/report).
        #[arg(long)]
        out: Option<PathBuf>,
        /// The tables as one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
}

#[derive(clap::Args)]
struct SubmitArgs {
    /// The campaign file (TOML).
    file: PathBuf,
    /// Submit to Slurm (sbatch): the one batch system built in; under any other indexed one
    /// run `hil campaign run FILE --shard N` as its tasks (see the README).
    #[arg(long, required = true)]
    slurm: bool,
    /// The campaign directory, which every node must see (default: campaigns/<campaign name>).
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long)]
    partition: Option<String>,
    /// Array tasks, one shard each (default: one per 8 runs, at most 100).
    #[arg(long)]
    array_size: Option<u64>,
    /// Each task's time limit, as sbatch takes it (`30`, `2:00:00`).
    #[arg(long)]
    time: Option<String>,
    /// CPUs per task; each task runs that many runs at once.
    #[arg(long, default_value_t = 1)]
    cpus_per_task: u32,
    /// Write the two sbatch scripts into DIR/slurm and submit nothing.
    #[arg(long)]
    no_submit: bool,
    /// Wait until the collector has ended; fail unless it completed.
    #[arg(long)]
    wait: bool,
    /// Start over: remove the rows, logs and report of the campaign directory first.
    #[arg(long)]
    force: bool,
}

#[derive(clap::Args)]
struct RunArgs {
    /// The campaign file (TOML).
    #[arg(required = true)]
    file: Option<PathBuf>,
    /// List the runs and their count; run nothing.
    #[arg(long)]
    dry_run: bool,
    /// The campaign directory (default: campaigns/<campaign name>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Runs at a time (default: one per core).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=4096))]
    jobs: Option<u64>,
    /// Run each one as `hil run` does: the controller and the plant emulator as two processes.
    #[arg(long)]
    two_process: bool,
    /// Only the runs i with i % N == K, as K/N; N alone takes K from SLURM_ARRAY_TASK_ID or
    /// JOB_COMPLETION_INDEX.
    #[arg(long)]
    shard: Option<String>,
    /// No progress bar or progress lines.
    #[arg(long)]
    no_progress: bool,
    /// Start over: remove the rows, logs and report of the campaign directory first (for a
    /// campaign whose file, scenario or way of running changed since they were written).
    #[arg(long)]
    force: bool,
}

pub fn run(args: Args) -> Result<i32> {
    match args.command {
        Some(Sub::Run(r)) => run_campaign(r),
        Some(Sub::Submit(s)) => submit(s),
        Some(Sub::Collect { dir }) => collect(&dir),
        Some(Sub::Report { dir, out, json }) => {
            hil::campaign::report::report(&dir, out.as_deref(), json)
        }
        None => run_campaign(args.run),
    }
}

/// `K/N`, or `N` with K from the batch system's task index.
fn parse_shard(text: &str) -> Result<(u64, u64)> {
    let number = |s: &str, what: &str| -> Result<u64> {
        s.trim()
            .parse()
            .map_err(|_| anyhow!("--shard {text}: {what} '{s}' is not a whole number"))
    };
    let (k, n) = match text.split_once('/') {
        Some((k, n)) => (number(k, "K")?, number(n, "N")?),
        None => {
            let n = number(text, "N")?;
            let (var, k) = ["SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX"]
                .iter()
                .find_map(|v| std::env::var(v).ok().map(|k| (*v, k)))
                .ok_or_else(|| anyhow!("--shard {text}: no task index: give K/N, or set SLURM_ARRAY_TASK_ID or JOB_COMPLETION_INDEX"))?;
            let k = k
                .trim()
                .parse()
                .map_err(|_| anyhow!("--shard {text}: {var}='{k}' is not a whole number"))?;
            (k, n)
        }
    };
    if n == 0 || k >= n {
        bail!("--shard {text}: K must be below N and N at least 1, got {k}/{n}");
    }
    Ok((k, n))
}

fn run_campaign(args: RunArgs) -> Result<i32> {
    let file = args.file.expect("clap requires the file");
    let c = spec::load(&file)?;
    let shard = args.shard.as_deref().map(parse_shard).transpose()?;
    let default_dir = args.out.is_none();
    let dir = args
        .out
        .unwrap_or_else(|| Path::new("campaigns").join(safe_name(&c.name)));
    if args.dry_run {
        dry_run(&c, shard, &dir, default_dir);
        return Ok(0);
    }
    if args.force {
        exec::start_over(&dir)?;
    }
    let jobs = args.jobs.map_or_else(
        || std::thread::available_parallelism().map_or(1, |n| n.get()),
        |j| j as usize,
    );
    let mut jobs = jobs;
    if jobs > 1 && !args.two_process {
        if let Some(fmu) = once_per_process_fmu(&c)? {
            if shard.is_none() {
                let workers = jobs.min(c.total() as usize);
                return in_processes(&c, &file, &dir, workers, args.no_progress, &fmu);
            }
            eprintln!(
                "hil campaign: the plant FMU {} can be instantiated only once per process: this shard runs one run at a time",
                fmu.display()
            );
            jobs = 1;
        }
    }
    exec::run(
        &c,
        &ExecOptions {
            dir,
            jobs,
            two_process: args.two_process,
            shard,
            progress: !args.no_progress,
        },
    )
}

/// A plant FMU of campaign `c`'s runs that can be instantiated only once per process: then
/// its runs cannot share one. (Two processes each run has a process of its own.)
fn once_per_process_fmu(c: &spec::Campaign) -> Result<Option<PathBuf>> {
    // Every run has the scenario's FMU unless an axis sets it: then only, each run is asked
    // (resolving every run's configuration costs a 10 000-run campaign its start).
    let varied = c
        .axes
        .iter()
        .any(|a| a.name == "plant.fmu" || a.also.iter().any(|n| n == "plant.fmu"));
    let mut seen = std::collections::BTreeSet::new();
    for i in 0..c.total() {
        let Ok((_, plant)) = c.run(i).plan else {
            continue;
        };
        let Some(path) = plant.fmu else {
            if varied {
                continue;
            }
            return Ok(None);
        };
        if !seen.insert(path.clone()) {
            continue;
        }
        let fmu = fmu::Fmu::open_shared(&path)?;
        if fmu
            .description()
            .co_simulation
            .as_ref()
            .is_some_and(|cs| cs.can_be_instantiated_only_once_per_process)
        {
            return Ok(Some(path));
        }
        if !varied {
            return Ok(None);
        }
    }
    Ok(None)
}

/// The campaign of `file` as `workers` processes of this executable, each a shard of one run
/// at a time, then their rows merged as `collect` merges them.
fn in_processes(
    c: &spec::Campaign,
    file: &Path,
    dir: &Path,
    workers: usize,
    no_progress: bool,
    fmu: &Path,
) -> Result<i32> {
    // The directory's own refusals (another campaign's) are one line here, not one a worker.
    exec::claim_dir(c, dir, false)?;
    eprintln!(
        "hil campaign: the plant FMU {} can be instantiated only once per process: {workers} processes of one run at a time",
        fmu.display()
    );
    bus::shutdown::install();
    let exe = std::env::current_exe().context("cannot find this executable")?;
    let mut children = Workers(vec![]);
    for k in 0..workers {
        let mut cmd = std::process::Command::new(&exe);
        cmd.arg("campaign")
            .arg("run")
            .arg(file)
            .arg("--out")
            .arg(dir)
            .args(["--jobs", "1", "--shard", &format!("{k}/{workers}")]);
        if no_progress || k > 0 {
            // One progress bar: the first worker's.
            cmd.arg("--no-progress");
        }
        children
            .0
            .push(cmd.spawn().context("cannot start a campaign worker")?);
    }
    let mut failed = vec![];
    let mut interrupted = false;
    // When the workers were told to stop (a signal, or one of them failed), and why.
    let mut told: Option<std::time::Instant> = None;
    let mut left: Vec<usize> = (0..workers).collect();
    while !left.is_empty() {
        if told.is_none() && (bus::shutdown::requested() || !failed.is_empty()) {
            // A signal to this process alone (a scheduler's SIGTERM) stops the workers too,
            // and so does one worker's failure, as in-process; each finishes its run's stop
            // and keeps its rows.
            told = Some(std::time::Instant::now());
            children.signal(&left, libc::SIGTERM);
        }
        if told.is_some_and(|t| t.elapsed() > WORKER_GRACE) {
            // A worker deaf to its stop (stuck in a plant FMU's step) is killed.
            children.signal(&left, libc::SIGKILL);
        }
        let mut still = vec![];
        for k in left {
            use std::os::unix::process::ExitStatusExt;
            match children.0[k]
                .try_wait()
                .context("cannot wait for a campaign worker")?
            {
                None => still.push(k),
                Some(status) => match (status.code(), status.signal()) {
                    (Some(0), _) => {}
                    (Some(hil::outcome::INTERRUPTED), _) => interrupted = true,
                    // Stopped by the signal it was sent (before its own handler was in place).
                    (None, Some(_)) if told.is_some() && failed.is_empty() => interrupted = true,
                    _ => failed.push(format!("shard {k}/{workers}: {status}")),
                },
            }
        }
        left = still;
        if !left.is_empty() {
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }
    children.0.clear();
    if !failed.is_empty() {
        return Err(Failed(anyhow!(
            "campaign workers failed ({}); the same command (with the same --jobs) runs what is missing",
            failed.join(", ")
        ))
        .into());
    }
    if interrupted {
        return Ok(hil::outcome::INTERRUPTED);
    }
    collect(dir)
}

/// The worker processes of a campaign: whatever ends the parent early (an error, a panic)
/// stops them and reaps them.
struct Workers(Vec<std::process::Child>);

/// How long workers told to stop may take before they are killed.
const WORKER_GRACE: std::time::Duration = std::time::Duration::from_secs(30);

impl Workers {
    /// Send `signal` to the workers `which`, none of them reaped yet.
    fn signal(&self, which: &[usize], signal: i32) {
        for &k in which {
            if let Ok(pid) = i32::try_from(self.0[k].id()) {
                // SAFETY: kill(2) on a child of ours that has not been reaped (its pid is ours
                // until it is: only the wait loop reaps, and `which` holds the unreaped).
                unsafe { libc::kill(pid, signal) };
            }
        }
    }
}

impl Drop for Workers {
    fn drop(&mut self) {
        for child in &mut self.0 {
            if matches!(child.try_wait(), Ok(None)) {
                let _ = child.kill();
                let _ = child.wait();
            }
        }
    }
}

fn submit(args: SubmitArgs) -> Result<i32> {
    debug_assert!(args.slurm, "clap requires --slurm");
    let c = spec::load(&args.file)?;
    let dir = args
        .out
        .unwrap_or_else(|| Path::new("campaigns").join(safe_name(&c.name)));
    hil::campaign::slurm::submit(
        &c,
        &args.file,
        &dir,
        &hil::campaign::slurm::SlurmOptions {
            partition: args.partition,
            array_size: args.array_size,
            time: args.time,
            cpus_per_task: args.cpus_per_task,
            no_submit: args.no_submit,
            wait: args.wait,
        },
        args.force,
    )
}

/// A name fit for a directory.
fn safe_name(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '.' | '_') {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn dry_run(c: &spec::Campaign, shard: Option<(u64, u64)>, dir: &Path, default_dir: bool) {
    println!(
        "campaign {}: rows into {}{}",
        c.name,
        dir.display(),
        if default_dir {
            " (campaigns/<name> under the current directory, not beside the campaign file; --out DIR elsewhere)"
        } else {
            ""
        }
    );
    for a in c.axes.iter().filter(|a| !a.also.is_empty()) {
        println!("axis {} also sets {}", a.name, a.also.join(", "));
    }
    let mut n = 0u64;
    for index in (0..c.total()).filter(|i| shard.is_none_or(|(k, m)| i % m == k)) {
        let r = c.run(index);
        let params: Vec<String> = r
            .params
            .iter()
            .map(|(k, v)| format!("{k}={}", spec::show_value(v)))
            .collect();
        let bad = r
            .plan
            .err()
            .map_or(String::new(), |e| format!("  (error: {e})"));
        println!(
            "{index:>7}  {:<10} {:<8} {}{bad}",
            r.law.label(),
            r.case,
            params.join(" ")
        );
        n += 1;
    }
    println!(
        "{n} run(s){}: {} point(s) x {} case(s) x {} law(s)",
        shard.map_or(String::new(), |(k, m)| format!(
            " in shard {k}/{m} of {}",
            c.total()
        )),
        c.n_points(),
        c.cases.len(),
        c.laws.len()
    );
}

/// `hil campaign collect DIR`.
fn collect(dir: &Path) -> Result<i32> {
    let manifest_path = dir.join("campaign.json");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&manifest_path).with_context(|| {
            format!(
                "{} is not a campaign directory (no campaign.json)",
                dir.display()
            )
        })?)
        .with_context(|| format!("{} is not a campaign manifest", manifest_path.display()))?;
    let total = manifest["total_runs"]
        .as_u64()
        .ok_or_else(|| anyhow!("{} has no total_runs", manifest_path.display()))?;
    if total > spec::MAX_RUNS {
        bail!(
            "{}: total_runs = {total} is above the limit of {} runs a campaign may have",
            manifest_path.display(),
            spec::MAX_RUNS
        );
    }
    let params: Vec<String> = manifest["axes"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|x| x["name"].as_str().map(str::to_owned))
                .collect()
        })
        .unwrap_or_default();
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("rows-shard-") && n.ends_with(".jsonl"))
        })
        .collect();
    files.sort();
    // Every shard ran the configuration the manifest records, the same way.
    for f in &files {
        let record_path = f.with_extension("json");
        let record: serde_json::Value = std::fs::read_to_string(&record_path)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .ok_or_else(|| {
                anyhow!(
                    "cannot collect {}: {} has no record of how its runs ran ({} is missing or unreadable); run that shard again with this hil",
                    dir.display(),
                    f.display(),
                    record_path.display()
                )
            })?;
        if let Some(why) = exec::mismatch(&record, &manifest) {
            bail!("cannot collect {}: {}: {why}", dir.display(), f.display());
        }
    }
    let shards = files.len();
    let whole = exec::rows_file(dir, None);
    if whole.exists() {
        files.push(whole.clone());
    }
    rows::merge(
        &files,
        total,
        &whole,
        &dir.join("rows.csv"),
        &exec::csv_layout_of(params),
    )
    .map_err(|e| Failed(e.context(format!("cannot collect {}", dir.display()))))?;
    if manifest["keep_logs"] == "worst" {
        for note in exec::rerank_worst(dir, &whole)? {
            eprintln!("hil campaign collect: {note}");
        }
    }
    eprintln!(
        "hil campaign collect: {total} rows from {shards} shard file(s) into {} and rows.csv",
        whole.display()
    );
    Ok(0)
}
