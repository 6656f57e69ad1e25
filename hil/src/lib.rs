//! The library behind the `hil` tool: everything a command does, by concern. The binary's
//! commands (`cmd/`) parse their arguments, call in here and print.
//!
//! - [`runs`]: the closed loop as two processes on a bus, or in one thread; scenarios;
//! - [`campaign`]: a scenario over a grid or a Monte-Carlo draw, on every core or on Slurm;
//!   result rows and their report;
//! - [`tune`]: the gains of a law optimised over cases and plant variations;
//! - [`logs`]: finding, checking and reading logs; export, re-simulation and playback;
//! - [`plots`]: the paper's figures from logs, and a campaign's;
//! - [`identify_rig`]: a rig's plant identified from its logs, reported, written, plotted;
//! - [`conformance`]: a DAQ on a bus checked against the protocol (native or CANopen);
//! - [`bench`]: the figures of BENCHMARKS.md, the machine's timer floor, the doctor;
//! - [`outcome`]: how a command ends (bad input, failed, interrupted) and its exit status.
//!
//! The pure analysis (metrics, statistics, tables, identification) is `hil-analysis`.

pub mod bench;
pub mod campaign;
pub mod conformance;
pub mod identify_rig;
pub mod logs;
pub mod outcome;
pub mod plots;
pub mod runs;
pub mod tune;
