//! What every test of the workspace shares:
//!
//! - [`Spawned`]: a child process that dies with the test that started it, on panic too. It is
//!   started in a process group of its own, so whatever it starts in turn (the `hil run`
//!   roles, a Python master's helpers) dies with it: one failing test must not leave a process
//!   on a bus that answers the next test's frames.
//! - [`require`]: one rule for a test whose dependency (vcan, Python's reference packages,
//!   Slurm) is missing: it fails, unless the developer set `PANTOGRAPH_ALLOW_SKIP=1` by hand,
//!   and then the skip is printed and written to `PANTOGRAPH_SKIP_LOG`, which `run-tests.sh`
//!   counts at the end. No test passes without testing.
//! - [`stand_in`]: a controller stand-in for the emulator's tests, numbering frames as a
//!   controller does.

pub mod stand_in;

use std::io::Write;
use std::os::unix::process::CommandExt;
use std::process::{Child, Command, ExitStatus, Output};

/// The variable a developer sets by hand to let tests with missing dependencies skip.
pub const ALLOW_SKIP: &str = "PANTOGRAPH_ALLOW_SKIP";
/// The file each skip is appended to (one line each), when set.
pub const SKIP_LOG: &str = "PANTOGRAPH_SKIP_LOG";

/// Whether a test may go on: true when `available`. When not, the test fails naming `what` and
/// `how` to get it, unless [`ALLOW_SKIP`] is `1`: then the skip is recorded and this returns
/// false, and the test returns without asserting anything.
#[track_caller]
pub fn require(available: bool, what: &str, how: &str) -> bool {
    if available {
        return true;
    }
    let caller = std::panic::Location::caller();
    let test = std::thread::current().name().unwrap_or("a test").to_owned();
    if std::env::var(ALLOW_SKIP).as_deref() != Ok("1") {
        panic!(
            "{test} needs {what}, which is missing here ({how}); set {ALLOW_SKIP}=1 to skip such tests on purpose"
        );
    }
    let line = format!("{test} ({caller}): skipped, needs {what}");
    eprintln!("SKIPPED {line}");
    if let Some(path) = std::env::var_os(SKIP_LOG) {
        let written = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .and_then(|mut f| writeln!(f, "{line}"));
        if let Err(e) = written {
            panic!("cannot record the skip in {}: {e}", path.to_string_lossy());
        }
    }
    false
}

/// Whether `python3` can import every one of `modules` (a test then calls [`require`]).
pub fn python_has(modules: &[&str]) -> bool {
    Command::new("python3")
        .arg("-c")
        .arg(format!("import {}", modules.join(", ")))
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

/// [`require`] for Python's reference packages, which `run-tests.sh` installs.
#[track_caller]
pub fn require_python(modules: &[&str]) -> bool {
    require(
        python_has(modules),
        &format!("python3 with {}", modules.join(", ")),
        "run-tests.sh installs them with pip",
    )
}

/// A child process owned by a test: on drop (the test's end, or its panic) its whole process
/// group is killed with SIGKILL and the child reaped.
#[derive(Debug)]
pub struct Spawned {
    /// None once its output was taken by [`Spawned::wait_with_output`].
    child: Option<Child>,
    group: i32,
    reaped: bool,
}

/// Start `cmd` as a [`Spawned`] child in a process group of its own, which the kernel also
/// kills when the thread that started it ends (PR_SET_PDEATHSIG), so not even a killed test
/// binary leaves it running.
pub fn spawn(cmd: &mut Command) -> std::io::Result<Spawned> {
    cmd.process_group(0);
    // SAFETY: prctl(2) is async-signal-safe, and nothing else runs between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let child = cmd.spawn()?;
    Ok(Spawned {
        group: child.id() as i32,
        child: Some(child),
        reaped: false,
    })
}

/// [`spawn`] as a method of the command being built.
pub trait SpawnOwned {
    /// Start the command as a [`Spawned`] child, owned by the calling test.
    fn spawn_owned(&mut self) -> std::io::Result<Spawned>;
}

impl SpawnOwned for Command {
    fn spawn_owned(&mut self) -> std::io::Result<Spawned> {
        spawn(self)
    }
}

impl Spawned {
    /// The child's process ID (also its process group's).
    pub fn id(&self) -> u32 {
        self.group as u32
    }

    /// Send `signal` to the child alone (as Ctrl-C would to the process it names).
    pub fn signal(&self, signal: i32) {
        if !self.reaped {
            // SAFETY: kill(2) on our own child, not yet reaped, so its PID is still ours.
            unsafe { libc::kill(self.group, signal) };
        }
    }

    /// Wait for the child to exit.
    pub fn wait(&mut self) -> std::io::Result<ExitStatus> {
        let status = self.child_mut().wait()?;
        self.reaped = true;
        Ok(status)
    }

    /// Whether the child has exited (reaping it if so).
    pub fn try_wait(&mut self) -> std::io::Result<Option<ExitStatus>> {
        let status = self.child_mut().try_wait()?;
        self.reaped |= status.is_some();
        Ok(status)
    }

    /// Stop the child as Ctrl-C would (SIGTERM) and reap it.
    pub fn terminate(&mut self) -> std::io::Result<ExitStatus> {
        self.signal(libc::SIGTERM);
        self.wait()
    }

    /// Kill the child's whole process group (SIGKILL) and reap the child.
    pub fn kill(&mut self) -> std::io::Result<()> {
        // SAFETY: killpg(2) on the group this child leads, its leader not yet reaped.
        unsafe { libc::killpg(self.group, libc::SIGKILL) };
        self.wait().map(drop)
    }

    /// Wait for the child and collect the output it piped.
    pub fn wait_with_output(mut self) -> std::io::Result<Output> {
        let child = self.child.take().expect("the child is still held");
        let out = child.wait_with_output();
        self.reaped = true;
        out
    }

    /// The child itself, for its pipes.
    pub fn child_mut(&mut self) -> &mut Child {
        self.child.as_mut().expect("the child is still held")
    }
}

impl Drop for Spawned {
    fn drop(&mut self) {
        // The group outlives a reaped leader while any member lives, and its ID is not reused
        // until the last member is gone: killing it is always safe, and ESRCH means none is left.
        // SAFETY: killpg(2) on the group this child leads.
        unsafe { libc::killpg(self.group, libc::SIGKILL) };
        if let (Some(child), false) = (self.child.as_mut(), self.reaped) {
            let _ = child.wait();
        }
    }
}

/// The variable naming the bus under test (`socketcan:IFACE` inside the UML guest).
pub const TEST_BUS: &str = "PANTOGRAPH_TEST_BUS";

/// The SocketCAN interface a vcan test runs on (such tests are `#[ignore]`d, so a plain
/// `cargo test` lists them as ignored, and `run-tests.sh` runs them with `--include-ignored`): the one [`TEST_BUS`] names, which must exist.
/// A missing one fails the test ([`require`]); `None` only when skips were allowed by hand.
#[track_caller]
pub fn vcan_under_test() -> Option<String> {
    let bus = std::env::var(TEST_BUS).unwrap_or_default();
    let iface = bus.strip_prefix("socketcan:").unwrap_or_default();
    let up = !iface.is_empty() && std::path::Path::new("/sys/class/net").join(iface).exists();
    require(
        up,
        &format!("a vcan interface named by {TEST_BUS}=socketcan:IFACE (it is '{bus}')"),
        "./run-tests.sh runs these tests on real vcan, in a User-Mode Linux guest where the kernel has no CAN",
    )
    .then(|| iface.to_owned())
}
