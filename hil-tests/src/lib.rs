//! Helpers of the end-to-end tests: the built binaries, the bus under test, runs of `hil` and
//! reading their logs back.
//!
//! The bus is the user-space bus unless `PANTOGRAPH_TEST_BUS` names another (the test script
//! sets `socketcan:vcan0` inside the UML guest), so the same tests run on both.

use bus::log::{read_log, CanFrameRecord, LogContents, Topic};
use controller::record::{CycleRecord, RECORD_TOPIC};
use plant_emulator::truth::{TruthRecord, TRUTH_TOPIC};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Once;
pub use testkit::{SpawnOwned, Spawned};

static BUILD: Once = Once::new();
static SERIAL: AtomicU32 = AtomicU32::new(0);

/// The directory of the workspace's built binaries (beside this test's `deps/`).
/// A `[safety]` table no loaded machine can trip: a supervisor that waits for feedback and
/// heartbeats almost for ever, and a minute's DAQ watchdog. For tests whose subject is not the
/// supervisor but must run in real time beside other tests (the machine stalls 10–130 ms).
pub const PATIENT_SAFETY: &str =
    "[safety]\nstale_cycles = 1000000\nheartbeat_timeout_ms = 600000.0\ndaq_watchdog_ms = 60000\n";

pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    exe.parent()
        .and_then(Path::parent)
        .expect("target profile directory")
        .to_path_buf()
}

/// A workspace binary, brought up to date first (`cargo test -p hil-tests` alone does not
/// build other packages' binaries); `PANTOGRAPH_SKIP_BUILD=1` skips that where the binaries
/// are known to be fresh (the test script inside the UML guest).
pub fn binary(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    BUILD.call_once(|| {
        if std::env::var_os("PANTOGRAPH_SKIP_BUILD").is_none() {
            let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
            let release = bin_dir().ends_with("release");
            let mut cmd = Command::new(cargo);
            cmd.args(["build", "-p", "hil", "-p", "bus", "--bins"]);
            if release {
                cmd.arg("--release");
            }
            assert!(
                cmd.status().expect("run cargo build").success(),
                "cargo build of the binaries failed"
            );
        }
    });
    assert!(path.exists(), "{} is missing", path.display());
    path
}

/// The bus under test; on the user-space bus a fresh one per call, so tests never share.
pub fn test_bus(tag: &str) -> String {
    match std::env::var("PANTOGRAPH_TEST_BUS") {
        Ok(b) if !b.is_empty() => b,
        _ => format!(
            "local:t-{tag}-{}-{}",
            std::process::id(),
            SERIAL.fetch_add(1, Ordering::SeqCst)
        ),
    }
}

/// Whether the bus under test is real SocketCAN.
pub fn on_socketcan() -> bool {
    test_bus("probe").starts_with("socketcan:")
}

/// Run `hil ARGS...` to completion.
pub fn hil(args: &[&str]) -> Output {
    Command::new(binary("hil"))
        .args(args)
        .output()
        .expect("run hil")
}

/// Start `hil ROLE ARGS...` (plant-emulator, controller) in the background, its stderr to a
/// file.
pub fn spawn_role(role: &str, args: &[&str], stderr: &Path) -> Spawned {
    Command::new(binary("hil"))
        .arg(role)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(stderr).unwrap())
        .spawn_owned()
        .unwrap()
}

/// Stop a child as Ctrl-C would (SIGTERM) and reap it.
pub fn sigterm(child: &mut Spawned) {
    child.terminate().unwrap();
}

/// Run `hil ARGS...`, which must succeed (its stderr in the failure).
pub fn hil_ok(args: &[&str]) -> Output {
    let out = hil(args);
    assert!(
        out.status.success(),
        "hil {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Write a scenario file into `dir` and run it with `hil run`; returns the run directory.
pub fn run_scenario(dir: &Path, name: &str, toml_text: &str, bus: &str) -> (PathBuf, Output) {
    run_scenario_with(dir, name, toml_text, bus, &[])
}

/// [`run_scenario`] with more options for `hil run`.
pub fn run_scenario_with(
    dir: &Path,
    name: &str,
    toml_text: &str,
    bus: &str,
    extra: &[&str],
) -> (PathBuf, Output) {
    let file = dir.join(format!("{name}.toml"));
    std::fs::write(&file, toml_text).unwrap();
    let out_dir = dir.join("runs");
    let mut args = vec![
        "run",
        file.to_str().unwrap(),
        "--bus",
        bus,
        "--out",
        out_dir.to_str().unwrap(),
    ];
    args.extend(extra);
    let out = hil(&args);
    (run_dir(&out_dir, name, &out), out)
}

/// The run directory of scenario `name` under `out_dir`; panics with `hil run`'s stderr when
/// there is none.
pub fn run_dir(out_dir: &Path, name: &str, out: &Output) -> PathBuf {
    std::fs::read_dir(out_dir)
        .ok()
        .and_then(|mut d| {
            d.find_map(|e| {
                e.ok()
                    .map(|e| e.path())
                    .filter(|p| p.is_dir() && p.to_string_lossy().contains(name))
            })
        })
        .unwrap_or_else(|| {
            panic!(
                "no run directory for {name}: {}",
                String::from_utf8_lossy(&out.stderr)
            )
        })
}

/// The workspace's root directory (where `scenarios/` is).
pub fn workspace_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the workspace holds hil-tests")
        .to_path_buf()
}

/// Run `hil ARGS...` to completion in the working directory `cwd`.
pub fn hil_in(cwd: &Path, args: &[&str]) -> Output {
    Command::new(binary("hil"))
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("run hil")
}

/// The last line a process wrote, trimmed.
pub fn last_line(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes)
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("")
        .trim()
        .to_owned()
}

/// The rows of a campaign's rows file (`rows.jsonl`, or a shard's), sorted by run index.
pub fn campaign_rows(path: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut rows: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    rows.sort_by_key(|r| r["index"].as_u64().unwrap());
    rows
}

/// The controller configuration stored in a controller log, as JSON.
pub fn stored_config(log: &LogContents) -> serde_json::Value {
    serde_json::from_str(log.info("config").expect("a stored configuration")).unwrap()
}

/// The controller's cycles from a log.
pub fn cycles(log: &LogContents) -> Vec<CycleRecord> {
    log.decode::<CycleRecord>(RECORD_TOPIC)
        .unwrap()
        .into_iter()
        .map(|(_, r)| r)
        .collect()
}

/// The emulator's truth samples from a log.
pub fn truth(log: &LogContents) -> Vec<TruthRecord> {
    log.decode::<TruthRecord>(TRUTH_TOPIC)
        .unwrap()
        .into_iter()
        .map(|(_, r)| r)
        .collect()
}

/// Every raw frame in a log: (sent by this node, ID, data), in order.
pub fn frames(log: &LogContents) -> Vec<(bool, u32, Vec<u8>)> {
    let mut out = vec![];
    // Every frames topic: `/can`, or an older log's `/can/<iface>`.
    for t in log.topics_of(Topic::Frames) {
        out.extend(
            log.decode::<CanFrameRecord>(&t)
                .unwrap()
                .into_iter()
                .map(|(_, f)| (f.transmitted, f.id, f.data)),
        );
    }
    out
}

/// The decoded messages of the loop itself, with their direction: from the first SYNC to the
/// closing NODE_CONTROL (Disable). What comes before (heartbeats while the processes start,
/// whose number follows the wall clock and so shifts the heartbeats' alive counters) and
/// after (the emulator's shutdown) is not part of the simulation. A frame that does not
/// decode is kept as its raw bytes.
pub fn loop_frames(log: &LogContents) -> Vec<(bool, u32, String)> {
    let all: Vec<(bool, u32, String)> = frames(log)
        .into_iter()
        .map(|(tx, id, data)| {
            let text = protocol::CanFrame::new(id as u16, &data)
                .and_then(|f| protocol::decode(&f).ok())
                .map_or_else(
                    || format!("raw {data:02X?}"),
                    |d| format!("{:?}", d.message),
                );
            (tx, id, text)
        })
        .collect();
    let sync = u32::from(protocol::id::SYNC);
    let control = u32::from(protocol::id::NODE_CONTROL);
    let first = all
        .iter()
        .position(|f| f.1 == sync)
        .expect("a SYNC in the log");
    let last = all
        .iter()
        .rposition(|f| f.1 == control)
        .filter(|&l| l > first)
        .unwrap_or(all.len() - 1);
    all[first..=last].to_vec()
}

pub fn log_of(dir: &Path, run: &str, which: &str) -> LogContents {
    read_log(&dir.join(run).join(format!("{which}.mcap")))
        .unwrap_or_else(|e| panic!("{run}/{which}.mcap: {e}"))
}

/// A metadata summary (JSON) written at the end of a log.
pub fn summary(log: &LogContents, name: &str) -> serde_json::Value {
    let m = log
        .summary
        .metadata_named(name)
        .unwrap_or_else(|| panic!("no {name} in the log"));
    serde_json::from_str(&m["summary"]).unwrap()
}

/// Per-joint signal from cycle records.
pub fn joint(records: &[CycleRecord], j: usize, f: impl Fn(&CycleRecord) -> &Vec<f64>) -> Vec<f64> {
    records.iter().map(|r| f(r)[j]).collect()
}

/// Panics naming the first place where two frame streams differ.
pub fn assert_same_frames<T: PartialEq + std::fmt::Debug>(what: &str, a: &[T], b: &[T]) {
    if let Some(i) = (0..a.len().min(b.len())).find(|&i| a[i] != b[i]) {
        let around = |s: &[T]| format!("{:?}", &s[i.saturating_sub(2)..(i + 3).min(s.len())]);
        panic!(
            "{what}: frame streams differ first at {i} of {}: {} vs {}",
            a.len(),
            around(a),
            around(b)
        );
    }
    assert_eq!(a.len(), b.len(), "{what}: frame counts differ");
}

// The Python reference readers' helpers, shared with the log's and the recorder's tests.
#[path = "../../log/tests/support/mod.rs"]
mod python_support;
pub use python_support::{python, python_with};

/// The controller as master of Python `canopen` LocalNodes on real vcan: the devices' script
/// started and read, the controller started against them.
pub mod python_nodes {
    use super::{binary, python_with, SpawnOwned, Spawned};
    use std::io::{BufRead, BufReader};
    use std::path::Path;
    use std::process::{ChildStdout, Command, Output, Stdio};

    /// The committed EDS files the devices' object dictionaries are imported from.
    pub const EDS_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../canopen/eds");

    /// The interface, when the bus under test is SocketCAN and Python has canopen.
    pub fn vcan_with_python_canopen() -> Option<String> {
        let iface = testkit::vcan_under_test()?;
        python_with(&["canopen", "can"]).then_some(iface)
    }

    /// A devices script (`python3 -c SCRIPT IFACE FAULT LIMIT_S EDS_DIR`), running, and what
    /// it prints: `ready` once it listens, then one JSON report of what it saw.
    #[derive(Debug)]
    pub struct Devices {
        child: Spawned,
        out: BufReader<ChildStdout>,
    }

    impl Devices {
        /// Started, and listening.
        pub fn start(script: &str, iface: &str, fault: &str, limit_s: f64) -> Self {
            let mut child = Command::new("python3")
                .args(["-c", script, iface, fault, &limit_s.to_string(), EDS_DIR])
                .stdin(Stdio::null())
                .stdout(Stdio::piped())
                .spawn_owned()
                .unwrap();
            let mut out = BufReader::new(child.child_mut().stdout.take().unwrap());
            let mut line = String::new();
            out.read_line(&mut line).unwrap();
            assert_eq!(line.trim(), "ready", "the devices did not start");
            Self { child, out }
        }

        /// What the devices saw, once they are done.
        pub fn report(mut self) -> serde_json::Value {
            let mut line = String::new();
            self.out.read_line(&mut line).unwrap();
            assert!(self.child.wait().unwrap().success());
            serde_json::from_str(&line).expect("the devices' JSON report")
        }
    }

    /// The controller as master of `daq`'s devices on `iface`: case 2 in real time at a 10 ms
    /// period (time for a Python device to answer each SYNC), for `duration` s, logged.
    pub fn controller(iface: &str, daq: &str, log: &Path, duration: &str) -> Output {
        Command::new(binary("hil"))
            .args([
                "controller",
                "--bus",
                &format!("socketcan:{iface}"),
                "--daq",
                daq,
                "--scenario",
                "case2",
                "--mode",
                "realtime",
                "--period-ms",
                "10",
                "--duration",
                duration,
                "--log",
                log.to_str().unwrap(),
            ])
            .output()
            .unwrap()
    }

    /// What a Python master script (`python3 -c SCRIPT IFACE EDS_DIR PERIOD_S`) reports, run
    /// against the emulator as `daq` in lock-step at `period_s` on `iface`, once the
    /// emulator's node `boot_id` (its boot-up COB-ID) has said it is up; and the emulator's
    /// log, in `dir`.
    pub fn master_the_emulator(
        script: &str,
        iface: &str,
        daq: &str,
        boot_id: u16,
        extra_args: &[&str],
        period_s: f64,
        dir: &Path,
    ) -> (serde_json::Value, std::path::PathBuf) {
        use bus::{BusEvent, CanBus};
        use std::time::Duration;
        let bus = format!("socketcan:{iface}");
        let log = dir.join("plant.mcap");
        // Opened before the emulator starts, so its power-up boot-up message is seen.
        let mut boot = bus::socketcan::SocketCanBus::open(iface, &[boot_id]).unwrap();
        let period_ms = (period_s * 1e3).to_string();
        let mut args = vec!["--bus", &bus, "--daq", daq, "--period-ms", &period_ms];
        args.extend(extra_args);
        args.extend(["--log", log.to_str().unwrap()]);
        let mut plant = super::spawn_role("plant-emulator", &args, &dir.join("plant.err"));
        loop {
            match boot.recv(Some(Duration::from_secs(30))).unwrap() {
                Some(BusEvent::Frame(f)) if f.frame.data() == [0x00] => break,
                Some(_) => continue,
                None => panic!(
                    "no boot-up from the emulator's node 0x{:02X} within 30 s",
                    boot_id - 0x700
                ),
            }
        }
        let out = super::python(script, &[iface, EDS_DIR, &period_s.to_string()]);
        super::sigterm(&mut plant);
        (serde_json::from_str(out.trim()).unwrap(), log)
    }

    /// Bytes as the scripts report them: lower-case hex, no separators.
    pub fn hex(b: &[u8]) -> String {
        b.iter().map(|x| format!("{x:02x}")).collect()
    }
}
