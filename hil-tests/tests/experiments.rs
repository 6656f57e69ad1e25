//! The paper's experiments over two OS processes (`hil run`), on the bus under test.
//! Expectations come from the model and the paper, never from this program's output.

use controller::metrics::{joint_convergence_time, max_abs, total_variation_per_s};
use hil_tests::*;

const LAWS: &str = r#"laws = ["hsf-smc", "smc", "hsf-smc-additive", "power-rate", "pid"]"#;

#[test]
fn the_paper_cases_over_two_processes() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = format!("name = \"paper\"\n{LAWS}\n[[cases]]\nname = \"case1\"\n[[cases]]\nname = \"case2\"\n[[cases]]\nname = \"case3\"\n");
    let (run, out) = run_scenario(dir.path(), "paper", &scenario, &test_bus("paper"));
    assert!(
        out.status.success(),
        "hil run failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let tv = |r: &[controller::record::CycleRecord]| {
        (0..2)
            .map(|j| total_variation_per_s(&joint(r, j, |c| &c.u), 10.0))
            .sum::<f64>()
    };
    for case in ["case1", "case2", "case3"] {
        for law in ["hsf-smc", "smc", "hsf-smc-additive", "power-rate", "pid"] {
            let r = cycles(&log_of(&run, &format!("{case}-{law}"), "controller"));
            assert_eq!(r.len(), 10_000, "{case} {law}");
            for j in 0..2 {
                let u = joint(&r, j, |c| &c.u);
                let e = joint(&r, j, |c| &c.e);
                assert!(max_abs(&u) <= 10.0, "{case} {law}: |u| beyond the limit");
                assert!(
                    max_abs(&e[5000..]) < 0.05,
                    "{case} {law} joint {}: late error {}",
                    j + 1,
                    max_abs(&e[5000..])
                );
            }
        }
        if case != "case3" {
            let hsf = cycles(&log_of(&run, &format!("{case}-hsf-smc"), "controller"));
            let smc = cycles(&log_of(&run, &format!("{case}-smc"), "controller"));
            let t: Vec<f64> = hsf.iter().map(|c| c.t_s).collect();
            let conv = |r: &[controller::record::CycleRecord]| {
                joint_convergence_time(&t, &joint(r, 1, |c| &c.e)).unwrap()
            };
            println!(
                "{case}: convergence HSF-SMC {:.3} s vs SMC {:.3} s; TV(u) {:.1} vs {:.1} V/s",
                conv(&hsf),
                conv(&smc),
                tv(&hsf),
                tv(&smc)
            );
            assert!(conv(&hsf) < conv(&smc));
            assert!(tv(&hsf) < tv(&smc));
        }
    }
    // The case 3 pulse, in the emulator's truth: 0.2 V on both inputs exactly for the samples
    // of (4.0, 4.1] s (a sample at SYNC k shows the last sub-step before it), nothing elsewhere.
    let t3 = truth(&log_of(&run, "case3-hsf-smc", "plant"));
    let t2 = truth(&log_of(&run, "case2-hsf-smc", "plant"));
    for s in t3.iter().filter(|s| s.cycle > 0) {
        let on = s.time_s > 4.0 + 1e-9 && s.time_s < 4.1 + 1e-9;
        assert_eq!(
            s.disturbance_v,
            if on { vec![0.2, 0.2] } else { vec![0.0, 0.0] },
            "t = {}",
            s.time_s
        );
    }
    assert!(t2.iter().all(|s| s.disturbance_v == vec![0.0, 0.0]));
    // Identical runs until the pulse, different right after it.
    let at = |t: &[plant_emulator::truth::TruthRecord], c: u64| {
        t.iter().find(|s| s.cycle == c).unwrap().theta_rad.clone()
    };
    assert_eq!(at(&t3, 4000), at(&t2, 4000));
    assert_ne!(at(&t3, 4050), at(&t2, 4050));
}

fn lockstep_case3(dir: &std::path::Path, name: &str, extra: &[&str]) -> std::path::PathBuf {
    let scenario = format!(
        "name = \"{name}\"\nlaws = [\"hsf-smc\"]\nduration_s = 5.0\n[[cases]]\nname = \"case3\"\n"
    );
    let (run, out) = run_scenario_with(dir, name, &scenario, &test_bus(name), extra);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    run
}

/// A cycle record without its wall-clock timing fields.
fn values(r: &controller::record::CycleRecord) -> controller::record::CycleRecord {
    controller::record::CycleRecord {
        period_ns: 0,
        sync_to_feedback_ns: 0,
        compute_ns: 0,
        sync_to_command_ns: 0,
        deadline_missed: false,
        ..r.clone()
    }
}

#[test]
fn lockstep_runs_are_deterministic_blocking_or_busy_polling() {
    let dir = tempfile::tempdir().unwrap();
    let a = lockstep_case3(dir.path(), "det-a", &["--busy-poll-us", "0"]);
    // Polling the bus instead of sleeping on it changes the timing, never a frame.
    let b = lockstep_case3(dir.path(), "det-b", &["--busy-poll-us", "50"]);
    for which in ["controller", "plant"] {
        let fa = loop_frames(&log_of(&a, "case3-hsf-smc", which));
        let fb = loop_frames(&log_of(&b, "case3-hsf-smc", which));
        assert_same_frames(which, &fa, &fb);
    }
    let ca: Vec<_> = cycles(&log_of(&a, "case3-hsf-smc", "controller"))
        .iter()
        .map(values)
        .collect();
    let cb: Vec<_> = cycles(&log_of(&b, "case3-hsf-smc", "controller"))
        .iter()
        .map(values)
        .collect();
    assert_eq!(ca.len(), 5000);
    assert!(ca == cb, "the controller outputs differ");
}

#[test]
fn two_processes_give_the_in_process_result() {
    use bus::inproc::InProcHub;
    let dir = tempfile::tempdir().unwrap();
    let two = lockstep_case3(dir.path(), "two-proc", &[]);
    // The same configurations, as the run stored them, in one process over the in-process bus.
    let ccfg: controller::ControllerConfig = toml::from_str(
        &std::fs::read_to_string(two.join("case3-hsf-smc/controller.toml")).unwrap(),
    )
    .unwrap();
    let pcfg: plant_emulator::EmulatorConfig =
        toml::from_str(&std::fs::read_to_string(two.join("case3-hsf-smc/plant.toml")).unwrap())
            .unwrap();
    let hub = InProcHub::new();
    let ctl = hub.endpoint("controller");
    let daq = hub.endpoint("daq");
    let plant = plant_emulator_io::run::EmulatorThread::spawn(pcfg, None, Box::new(daq));
    let log = dir.path().join("inproc.mcap");
    controller_io::run::run(
        controller_io::run::RunOptions {
            config: ccfg,
            log: Some(log.clone()),
        },
        Box::new(ctl),
    )
    .unwrap();
    plant.stop().unwrap();
    let inproc = bus::log::read_log(&log).unwrap();
    let twolog = log_of(&two, "case3-hsf-smc", "controller");
    // Same frames (the controller's view: sent and received, in order) and same errors.
    let (fi, ft) = (loop_frames(&inproc), loop_frames(&twolog));
    assert_same_frames("in-process vs two processes", &fi, &ft);
    let e = |l: &bus::log::LogContents| cycles(l).iter().map(|c| c.e.clone()).collect::<Vec<_>>();
    assert!(e(&inproc) == e(&twolog), "errors differ");
}
