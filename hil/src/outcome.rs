//! How a command ends, for the library's long-running work as for the commands: bad input
//! (nothing done), work that started and failed, or work stopped by a signal.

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
