//! A campaign as a Slurm job array: task K of N runs `hil campaign run FILE --shard N` (K from
//! SLURM_ARRAY_TASK_ID), and a job that waits for the whole array to succeed (`afterok`)
//! collects the shards and writes the report. The nodes must see the same paths: the hil
//! executable, the campaign file and the campaign directory (a shared filesystem).

use crate::campaign::exec::claim_dir;
use crate::campaign::spec::Campaign;
use crate::outcome::Failed;
use anyhow::{anyhow, bail, Context, Result};
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

/// What `hil campaign submit --slurm` was asked.
#[derive(Debug, Clone)]
pub struct SlurmOptions {
    pub partition: Option<String>,
    /// Array tasks (default: one per 8 runs, at most 100, at least 1).
    pub array_size: Option<u64>,
    /// Each task's time limit, as sbatch takes it (`30`, `1:00:00`).
    pub time: Option<String>,
    /// CPUs per task: each task runs that many runs at once.
    pub cpus_per_task: u32,
    /// Write the scripts, submit nothing.
    pub no_submit: bool,
    /// Wait for the collector to end, and fail if it did not complete.
    pub wait: bool,
}

/// The two scripts of a submission.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Scripts {
    pub array: String,
    pub collect: String,
}

/// Single-quoted for a POSIX shell.
pub(crate) fn quoted(p: &Path) -> String {
    format!("'{}'", p.display().to_string().replace('\'', r"'\''"))
}

/// A word of an `#SBATCH` line (a job name, a partition, a time limit): sbatch reads those
/// lines itself, so only characters that need no quoting in any version are let through.
fn check_word(key: &str, value: &str, also: &[char]) -> Result<()> {
    let fine = |c: char| c.is_ascii_alphanumeric() || also.contains(&c);
    if value.is_empty() || !value.chars().all(fine) {
        let allowed: String = also.iter().map(|c| format!(" '{c}'")).collect();
        bail!(
            "{key} {value:?} cannot go into an #SBATCH line: use letters, digits and{allowed} only"
        );
    }
    Ok(())
}

/// A path of an `#SBATCH` line: no quoting works for it in every Slurm version, so a space, a
/// quote, a backslash, a control character (a newline would start a shell line) or `%` (a
/// Slurm file-name pattern) is refused.
pub fn check_sbatch_path(key: &str, path: &Path) -> Result<()> {
    let text = path.to_str().ok_or_else(|| {
        anyhow!(
            "{key} {} is not UTF-8: it cannot go into an #SBATCH line",
            path.display()
        )
    })?;
    if let Some(c) = text
        .chars()
        .find(|&c| c.is_whitespace() || c.is_control() || matches!(c, '"' | '\'' | '\\' | '%'))
    {
        bail!(
            "{key} {text:?} cannot go into an #SBATCH line: it holds {c:?} (no space, quote, backslash, control character or '%'); choose a directory without it"
        );
    }
    Ok(())
}

impl SlurmOptions {
    /// The partition and time limit, refused unless they fit an `#SBATCH` line as they are.
    pub fn check(&self) -> Result<()> {
        if let Some(p) = &self.partition {
            check_word("--partition", p, &['-', '_', '.', ','])?;
        }
        if let Some(t) = &self.time {
            check_word("--time", t, &[':', '-'])?;
        }
        Ok(())
    }
}

/// A script's first lines: its job name, where its output goes, and the options asked for,
/// each checked to fit an `#SBATCH` line unquoted.
pub(crate) fn sbatch_header(job: &str, output: &Path, opts: &SlurmOptions) -> Result<String> {
    check_word("the job name", job, &['-', '_', '.'])?;
    // The file name may hold Slurm's patterns (`%a`: the task); the directory may not.
    let (Some(parent), Some(name)) = (output.parent(), output.file_name()) else {
        bail!("the output path {} names no file", output.display());
    };
    check_sbatch_path("the output directory", parent)?;
    check_word(
        "the output file",
        &name.to_string_lossy(),
        &['-', '_', '.', '%'],
    )?;
    opts.check()?;
    let mut s = format!(
        "#!/bin/sh\n#SBATCH --job-name={job}\n#SBATCH --output={}\n#SBATCH --cpus-per-task={}\n",
        output.display(),
        opts.cpus_per_task
    );
    if let Some(p) = &opts.partition {
        s += &format!("#SBATCH --partition={p}\n");
    }
    if let Some(t) = &opts.time {
        s += &format!("#SBATCH --time={t}\n");
    }
    Ok(s)
}

/// The sbatch scripts that run campaign `name` of `file` into `dir` as `tasks` shards.
pub(crate) fn scripts(
    hil: &Path,
    file: &Path,
    dir: &Path,
    name: &str,
    tasks: u64,
    opts: &SlurmOptions,
) -> Result<Scripts> {
    let logs = dir.join("slurm");
    let header = |job: &str, output: &str| sbatch_header(job, &logs.join(output), opts);
    let (hil, file, dir) = (quoted(hil), quoted(file), quoted(dir));
    let array = format!(
        "{}#SBATCH --array=0-{}\n# Shard K of N: the runs i with i % N == K, K from SLURM_ARRAY_TASK_ID.\n\
         exec {hil} campaign run {file} --out {dir} --shard {tasks} --jobs \"${{SLURM_CPUS_PER_TASK:-1}}\" --no-progress\n",
        header(&format!("hil-{name}"), "task-%a.out")?,
        tasks - 1
    );
    let collect = format!(
        "{}# Runs once every array task succeeded (--dependency=afterok).\nset -e\n\
         {hil} campaign collect {dir}\n{hil} campaign report {dir}\n",
        header(&format!("hil-{name}-collect"), "collect.out")?
    );
    Ok(Scripts { array, collect })
}

/// Submit campaign `c` of `file` into `dir`; its exit status.
pub fn submit(
    c: &Campaign,
    file: &Path,
    dir: &Path,
    opts: &SlurmOptions,
    force: bool,
) -> Result<i32> {
    let total = c.total();
    let tasks = match opts.array_size {
        Some(0) => bail!("--array-size must be at least 1, got 0"),
        Some(n) => n.min(total),
        None => total.div_ceil(8).clamp(1, 100),
    };
    if opts.cpus_per_task == 0 {
        bail!("--cpus-per-task must be at least 1, got 0");
    }
    // Everything that goes into an #SBATCH line is checked before anything is written.
    opts.check()?;
    check_word("campaign name", &c.name, &['-', '_', '.'])?;
    let planned = std::path::absolute(dir)
        .with_context(|| format!("cannot resolve {}", dir.display()))?
        .join("slurm");
    check_sbatch_path("--out", &planned)?;
    if force {
        crate::campaign::exec::start_over(dir)?;
    }
    std::fs::create_dir_all(dir.join("slurm"))
        .with_context(|| format!("cannot create {}", dir.display()))?;
    // The tasks run elsewhere and later: every path they are given is absolute.
    let abs = |p: &Path| {
        p.canonicalize()
            .with_context(|| format!("cannot resolve {}", p.display()))
    };
    let (file, dir) = (abs(file)?, abs(dir)?);
    let hil = std::env::current_exe().context("cannot find the hil executable")?;
    // The manifest is written before any task starts: a directory of another campaign is
    // refused here, not in every task.
    claim_dir(c, &dir, false)?;
    let s = scripts(&hil, &file, &dir, &c.name, tasks, opts)?;
    let (array_path, collect_path) = (
        dir.join("slurm/array.sbatch"),
        dir.join("slurm/collect.sbatch"),
    );
    std::fs::write(&array_path, &s.array)?;
    std::fs::write(&collect_path, &s.collect)?;
    if opts.no_submit {
        println!(
            "wrote {} and {} ({total} runs in {tasks} tasks): submit with\n  sbatch --parsable {}  # then: sbatch --dependency=afterok:<its id> {}",
            array_path.display(),
            collect_path.display(),
            array_path.display(),
            collect_path.display()
        );
        return Ok(0);
    }
    let array_id = sbatch(&[array_path.as_os_str().to_str().expect("a UTF-8 path")])?;
    let dependency = format!("--dependency=afterok:{array_id}");
    let collect_id = sbatch(&[&dependency, collect_path.to_str().expect("a UTF-8 path")])?;
    println!(
        "submitted {}: array job {array_id} ({total} runs in {tasks} tasks), collector job {collect_id}; results in {}\n  watch: squeue -j {array_id},{collect_id}",
        c.name,
        dir.display()
    );
    if !opts.wait {
        return Ok(0);
    }
    wait_for(&array_id, &[&collect_id], &dir)?;
    match job_state(&collect_id)?.as_str() {
        "COMPLETED" => {
            println!("done: {}", dir.join("rows.csv").display());
            Ok(0)
        }
        state => Err(Failed(anyhow!(
            "the collector job {collect_id} ended {state}: see the task logs in {}",
            dir.join("slurm").display()
        ))
        .into()),
    }
}

/// `sbatch --parsable ARGS`: the job id.
pub(crate) fn sbatch(args: &[&str]) -> Result<String> {
    let out = Command::new("sbatch")
        .arg("--parsable")
        .args(args)
        .output()
        .map_err(|e| anyhow!("cannot run sbatch (is Slurm installed here?): {e}"))?;
    if !out.status.success() {
        return Err(Failed(anyhow!(
            "sbatch {} failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr)
                .trim()
                .lines()
                .collect::<Vec<_>>()
                .join("; ")
        ))
        .into());
    }
    // `ID` or `ID;CLUSTER`.
    let text = String::from_utf8_lossy(&out.stdout);
    let id = text.trim().split(';').next().unwrap_or("").to_owned();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        bail!("sbatch gave no job id: '{}'", text.trim());
    }
    Ok(id)
}

/// Until squeue lists neither the array nor the jobs that depend on it (polled every 0.2 s:
/// `sbatch --wait` polls every 2 s). A failed task fails the wait at once, the dependent jobs
/// cancelled: without `kill_invalid_depend` a job whose dependency can never be met would
/// wait forever. Task K's output is `dir/slurm/task-K.out`.
pub(crate) fn wait_for(array_id: &str, dependents: &[&str], dir: &Path) -> Result<()> {
    let list = std::iter::once(array_id)
        .chain(dependents.iter().copied())
        .collect::<Vec<_>>()
        .join(",");
    let start = Instant::now();
    let mut last_note = Instant::now();
    loop {
        if let Some((task, state)) = failed_task(array_id) {
            if !dependents.is_empty() {
                let _ = Command::new("scancel").args(dependents).status();
            }
            return Err(Failed(anyhow!(
                "array task {task} of job {array_id} ended {state}: see {}",
                dir.join(format!("slurm/task-{task}.out")).display()
            ))
            .into());
        }
        let out = Command::new("squeue")
            .args(["-h", "-o", "%i", "-j", &list])
            .output()
            .map_err(|e| anyhow!("cannot run squeue: {e}"))?;
        // squeue fails for jobs it has forgotten: they are gone.
        if !out.status.success() || String::from_utf8_lossy(&out.stdout).trim().is_empty() {
            return Ok(());
        }
        if last_note.elapsed() > Duration::from_secs(30) {
            eprintln!(
                "waiting for jobs {list} ({:.0} s)",
                start.elapsed().as_secs_f64()
            );
            last_note = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// A task of the array that ended without completing: its index and state.
fn failed_task(array_id: &str) -> Option<(String, String)> {
    let out = Command::new("scontrol")
        .args(["show", "job", "-o", array_id])
        .output()
        .ok()?;
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .find_map(|line| {
            let field = |k: &str| {
                line.split_whitespace()
                    .find_map(|w| w.strip_prefix(k))
                    .map(str::to_owned)
            };
            let state = field("JobState=")?;
            let ended_badly = matches!(
                state.as_str(),
                "FAILED"
                    | "CANCELLED"
                    | "TIMEOUT"
                    | "NODE_FAIL"
                    | "OUT_OF_MEMORY"
                    | "BOOT_FAIL"
                    | "DEADLINE"
            );
            ended_badly.then(|| (field("ArrayTaskId=").unwrap_or_default(), state))
        })
}

/// A finished job's state from `scontrol show job` (no accounting needed).
fn job_state(id: &str) -> Result<String> {
    let out = Command::new("scontrol")
        .args(["show", "job", "-o", id])
        .output()
        .map_err(|e| anyhow!("cannot run scontrol: {e}"))?;
    let text = String::from_utf8_lossy(&out.stdout);
    text.split_whitespace()
        .find_map(|w| w.strip_prefix("JobState="))
        .map(str::to_owned)
        .ok_or_else(|| anyhow!("scontrol knows no job {id}: {}", text.trim()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_array_script_runs_one_shard_per_task_and_quotes_its_paths() {
        let opts = SlurmOptions {
            partition: Some("batch".into()),
            array_size: None,
            time: Some("10:00".into()),
            cpus_per_task: 2,
            no_submit: true,
            wait: false,
        };
        let s = scripts(
            Path::new("/opt/hil"),
            Path::new("/c/it's.toml"),
            Path::new("/out/x"),
            "x",
            4,
            &opts,
        )
        .unwrap();
        assert!(s.array.contains("#SBATCH --array=0-3\n"));
        assert!(s.array.contains("#SBATCH --partition=batch\n"));
        assert!(s.array.contains("#SBATCH --time=10:00\n"));
        assert!(s.array.contains("--shard 4 "));
        assert!(s.array.contains(r"'/c/it'\''s.toml'"), "{}", s.array);
        assert!(s.collect.contains("campaign collect '/out/x'\n"));
        assert!(!s.collect.contains("--array"));
    }

    #[test]
    fn what_goes_into_an_sbatch_line_is_refused_unless_it_needs_no_quoting() {
        let opts = |partition: &str, time: &str| SlurmOptions {
            partition: Some(partition.into()),
            array_size: None,
            time: Some(time.into()),
            cpus_per_task: 1,
            no_submit: true,
            wait: false,
        };
        let good = opts("batch,gpu", "1-02:00:00");
        let out = Path::new("/out/x/slurm/task-%a.out");
        assert!(sbatch_header("hil-x_1.2", out, &good).is_ok());
        let err = |job: &str, out: &str, o: &SlurmOptions| {
            sbatch_header(job, Path::new(out), o)
                .unwrap_err()
                .to_string()
        };
        let e = err("hil-x\n#SBATCH --wrap=id", "/out/x/a.out", &good);
        assert!(
            e.starts_with(
                "the job name \"hil-x\\n#SBATCH --wrap=id\" cannot go into an #SBATCH line"
            ),
            "{e}"
        );
        let e = err("hil-x", "/out/my runs/slurm/task-%a.out", &good);
        assert!(
            e.contains("\"/out/my runs/slurm\"") && e.contains("' '"),
            "{e}"
        );
        let e = err("hil-x", "/out/x\n#SBATCH --wrap=id/a.out", &good);
        assert!(e.contains("'\\n'"), "{e}");
        let e = err("hil-x", "/out/50%/a.out", &good);
        assert!(e.contains("'%'"), "{e}");
        let e = err("hil-x", "/out/x/a.out", &opts("batch --x", "10"));
        assert!(e.starts_with("--partition \"batch --x\""), "{e}");
        let e = err("hil-x", "/out/x/a.out", &opts("batch", "10; rm"));
        assert!(e.starts_with("--time \"10; rm\""), "{e}");
    }
}
