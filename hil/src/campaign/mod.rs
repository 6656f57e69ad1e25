//! Campaigns: one scenario run over a grid or a Monte-Carlo draw of its configuration, on
//! every core (`hil campaign`).
//!
//! - [`spec`]: the campaign file, its axes, and run `index` rebuilt from the index alone;
//! - [`exec`]: the runs still missing, in-process or as two processes each, streamed rows,
//!   progress, Ctrl-C, shards;
//! - [`rows`]: the rows (JSON lines and CSV), restarts, and merging shards;
//! - [`report`]: the tables and plots of a campaign directory;
//! - [`slurm`]: a campaign as a Slurm job array and a collector that depends on it.

pub mod exec;
pub mod report;
pub mod rows;
pub mod slurm;
pub mod spec;
