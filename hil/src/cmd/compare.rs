//! `hil compare`: one table across runs, laid out like the paper's Table 3; with several runs,
//! how far each one's joint trajectories are from the first's (a rig against its twin).

use anyhow::Result;
use hil::logs::{all_controller_logs, analyse_controller_log, read_cycle_series};
use hil_analysis::metrics::RunMetrics;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// Controller logs, or run directories holding them; with several, each is compared
    /// with the first.
    #[arg(required = true)]
    logs: Vec<PathBuf>,
    /// Leave out t < T0 seconds (the start transient).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    t0: f64,
    /// Skip a log's damaged chunks and records (with a note naming each) and read the rest,
    /// instead of refusing it.
    #[arg(long)]
    recover: bool,
}

pub fn run(args: Args) -> Result<i32> {
    hil::logs::recover_damaged_logs(args.recover);
    if !(args.t0.is_finite() && args.t0 >= 0.0) {
        anyhow::bail!("--t0 must be zero or positive, got {}", args.t0);
    }
    let paths = all_controller_logs(&args.logs)?;
    let metrics = paths
        .iter()
        .map(|p| analyse_controller_log(p, args.t0, 1e6))
        .collect::<Result<Vec<_>>>()?;
    let refs: Vec<&RunMetrics> = metrics.iter().collect();
    print!("{}", hil_analysis::table::render(&refs));
    if let [first, rest @ ..] = paths.as_slice() {
        if !rest.is_empty() {
            print!("{}", joint_differences(first, rest, args.t0)?);
        }
    }
    Ok(0)
}

/// Joint-angle difference of two runs, per joint, over the cycles both measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointDifference {
    pub rms_rad: [f64; 2],
    pub max_rad: [f64; 2],
    pub cycles: usize,
}

/// The measured joint angles (of the counts) of `a` and `b` compared cycle by cycle from `t0`.
pub fn joint_difference(a: &Path, b: &Path, t0: f64) -> Result<JointDifference> {
    /// Cycle, time and both joints' angles (none without feedback).
    type Angles = Vec<(u64, f64, [Option<f64>; 2])>;
    let angles = |p: &Path| -> Result<Angles> {
        // Absolute angles: runs that start at different poses still compare.
        let (s, cfg) = read_cycle_series(p)?;
        let start = cfg.start_angles().map_err(anyhow::Error::from)?;
        let rad = 2.0 * std::f64::consts::PI / f64::from(cfg.counts_per_rev);
        Ok((0..s.cycle.len())
            .map(|k| {
                let th = |j: usize| {
                    s.counts[j][k].map(|c| {
                        start[j] + f64::from(cfg.encoder_direction[j]) * f64::from(c) * rad
                    })
                };
                (s.cycle[k], s.t_s[k], [th(0), th(1)])
            })
            .collect())
    };
    let (a, b) = (angles(a)?, angles(b)?);
    let by_cycle: std::collections::HashMap<u64, [Option<f64>; 2]> =
        b.iter().map(|(c, _, th)| (*c, *th)).collect();
    let (mut sum, mut max, mut n) = ([0.0f64; 2], [0.0f64; 2], 0usize);
    for (c, _, tha) in a.iter().filter(|x| x.1 >= t0) {
        let Some(thb) = by_cycle.get(c) else { continue };
        if let ([Some(a0), Some(a1)], [Some(b0), Some(b1)]) = (tha, thb) {
            for (j, d) in [a0 - b0, a1 - b1].into_iter().enumerate() {
                sum[j] += d * d;
                max[j] = max[j].max(d.abs());
            }
            n += 1;
        }
    }
    let rms = sum.map(|s| {
        if n > 0 {
            (s / n as f64).sqrt()
        } else {
            f64::NAN
        }
    });
    Ok(JointDifference {
        rms_rad: rms,
        max_rad: max,
        cycles: n,
    })
}

fn joint_differences(first: &Path, rest: &[PathBuf], t0: f64) -> Result<String> {
    let mut s = format!(
        "\njoint-angle difference from {} (angles of the counts, cycles both measured, t >= {t0} s):\n",
        first.display()
    );
    for p in rest {
        let d = joint_difference(first, p, t0)?;
        s += &format!(
            "  {}: RMS joint 1 (A) {:.6} rad, joint 2 (B) {:.6} rad; max {:.6}/{:.6} rad; {} cycles\n",
            p.display(),
            d.rms_rad[0],
            d.rms_rad[1],
            d.max_rad[0],
            d.max_rad[1],
            d.cycles
        );
    }
    Ok(s)
}
