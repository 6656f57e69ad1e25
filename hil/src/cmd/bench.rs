//! `hil bench`: the figures of BENCHMARKS.md.

use anyhow::Result;
use hil::bench::{self, BenchOptions, Section};

#[derive(clap::Args)]
pub struct Args {
    /// The bus of the two-process figures.
    #[arg(long, default_value = "local")]
    bus: String,
    /// Length of each real-time run (1, 2 and 5 kHz), s.
    #[arg(long, default_value_t = 60.0)]
    realtime_seconds: f64,
    /// Runs of each real-time row (their ratios' medians are the figures).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=100))]
    realtime_repeats: u64,
    /// Length of the log the report is timed on, minutes (0 skips it).
    #[arg(long, default_value_t = 10.0)]
    report_minutes: f64,
    /// Runs of the Monte-Carlo campaign (10 000 is the benchmark; fewer extrapolate).
    #[arg(long, default_value_t = 10_000)]
    campaign_runs: u64,
    /// Run only these sections (comma-separated); all of them by default.
    #[arg(long, value_enum, value_delimiter = ',')]
    only: Vec<Section>,
}

pub fn run(args: Args) -> Result<i32> {
    let Args {
        bus,
        realtime_seconds,
        realtime_repeats,
        report_minutes,
        campaign_runs,
        only,
    } = args;
    bench::run(&BenchOptions {
        bus,
        realtime_seconds,
        realtime_repeats: realtime_repeats as usize,
        report_minutes,
        campaign_runs,
        only,
    })?;
    Ok(0)
}
