//! The commands of `hil`, one module each. Every command returns its exit status; an error is
//! printed by `main` as one line, with status 2 (bad input, nothing done) unless it is a
//! [`Failed`] (the work started and failed: status 1).

pub mod bench;
pub mod busload;
pub mod campaign;
pub mod compare;
pub mod conformance;
pub mod doctor;
pub mod export;
pub mod identify;
pub mod play;
pub mod plot;
pub mod report;
pub mod resim;
pub mod run;
pub mod scenarios;
pub mod tune;

/// Exit status of an error of input.
pub const BAD_INPUT: i32 = 2;
/// Exit status of work that failed.
pub const FAILED: i32 = 1;
/// Exit status of work stopped by SIGINT or SIGTERM (as a shell reports Ctrl-C).
pub const INTERRUPTED: i32 = 130;

/// An error of work that was started and failed, rather than of bad input.
#[derive(Debug)]
pub struct Failed(pub anyhow::Error);

impl std::fmt::Display for Failed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:#}", self.0)
    }
}

impl std::error::Error for Failed {}

/// The exit status of a command's error.
pub fn exit_status(error: &anyhow::Error) -> i32 {
    if error.is::<Failed>() {
        FAILED
    } else {
        BAD_INPUT
    }
}
