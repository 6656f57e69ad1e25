//! What the harness computes from a run, pure: samples and configurations in, figures out. No
//! log file, bus or plot is read or written here; `hil` gathers the samples and prints.
//!
//! - [`stats`]: order statistics (p50, p99, nearest rank) shared by every figure;
//! - [`metrics`]: a run's metrics (pantograph-model.md §5) over its logged samples;
//! - [`table`]: the comparison table laid out like the paper's Table 3;
//! - [`render`]: one run's metrics as text;
//! - [`identify`]: one servo axis fitted by least squares to logged samples, and its frequency
//!   response from chirp and multisine logs.

pub mod identify;
pub mod metrics;
pub mod render;
pub mod stats;
pub mod table;
