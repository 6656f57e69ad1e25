//! Identifying the rig end to end: excitation runs of the controller on emulated rigs of known
//! parameters, `hil identify` on their logs, the plant profile it writes loaded as the twin,
//! and `hil compare` of the rig and its twin.

use hil_tests::*;
use serde_json::Value;
use std::path::{Path, PathBuf};

/// Both axes swept at once by a 2 V log chirp 0.5-40 Hz over 6 s (each servo is its own plant
/// in the emulator), then half a second at rest.
fn chirp_scenario(name: &str, plant: &str) -> String {
    format!(
        r#"name = "{name}"
laws = ["hsf-smc"]
[[cases]]
name = "chirp"
duration_s = 6.5
[cases.trajectory]
kind = "line"
from_in = [5.0, 5.0]
to_in = [5.0, 5.0]
duration_s = 1.0
[cases.excitation.axis1]
kind = "chirp"
amplitude_v = 2.0
duration_s = 6.0
[cases.excitation.axis2]
kind = "chirp"
amplitude_v = 2.0
duration_s = 6.0
{plant}
"#
    )
}

/// A run of `scenario` on the bus under test; its run directory.
fn run(dir: &Path, name: &str, scenario: &str, extra: &[&str]) -> PathBuf {
    let (run, out) = run_scenario_with(dir, name, scenario, &test_bus(name), extra);
    assert!(
        out.status.success(),
        "{name}: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    run
}

/// `hil identify --json ARGS`: the parsed result.
fn identify(args: &[&str]) -> Value {
    let mut all = vec!["identify", "--json"];
    all.extend(args);
    let out = hil(&all);
    assert!(
        out.status.success(),
        "hil identify {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The result of axis `axis` (1 or 2).
fn axis_of(result: &Value, axis: u64) -> &Value {
    result["axes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|a| a["axis"] == axis)
        .unwrap()
}

/// The fit of axis `axis` (1 or 2).
fn fit(result: &Value, axis: u64) -> &Value {
    &axis_of(result, axis)["fit"]
}

/// Km and Tm within 1 %, u_c within 0.02 V of the rig's, the issue's tolerances.
fn assert_recovered(what: &str, f: &Value, km: f64, tm: f64, uc: f64) {
    let got = |k: &str| f[k]["value"].as_f64().unwrap();
    let (gkm, gtm, guc) = (got("km"), got("tm"), got("coulomb_v"));
    println!(
        "{what}: Km {gkm:.5} ({:+.3} %), Tm {gtm:.6} ({:+.3} %), u_c {guc:.4} V ({:+.4}), {} samples",
        (gkm / km - 1.0) * 100.0,
        (gtm / tm - 1.0) * 100.0,
        guc - uc,
        f["samples_used"]
    );
    assert!(
        (gkm / km - 1.0).abs() < 0.01 && (gtm / tm - 1.0).abs() < 0.01 && (guc - uc).abs() < 0.02,
        "{what}: Km {gkm} (rig {km}), Tm {gtm} (rig {tm}), u_c {guc} (rig {uc}): {f}"
    );
    assert_eq!(f["fits"], true, "{what}: {}", f["verdict"]);
}

/// The profiles' values, as plant-emulator/src/config.rs defines them (and
/// pantograph-model.md §1 states them: nominal Km 1.53, Tm 0.0254, no friction; a realistic
/// unit Km 1.7-1.8, Tm 0.044-0.048, u_c ≈ 0.2 V).
const NOMINAL: (f64, f64, f64) = (1.53, 0.0254, 0.0);
const REALISTIC: (f64, f64, f64) = (1.75, 0.046, 0.2);
/// The published measurement of a real SRV02 (the issue): on axis 1 only.
const MEASURED_SRV02: (f64, f64) = (1.79, 0.048);

/// Realistic friction, a measured SRV02 on axis 1, the realistic profile on axis 2.
const RIG: &str = "[plant]\nprofile = \"realistic\"\n[plant.axis1]\nkm = 1.79\ntm = 0.048\n";

#[test]
fn identify_recovers_known_plants_and_the_twin_reproduces_the_rig() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let rigs = [
        (
            "nominal",
            "[plant]\nprofile = \"nominal\"\n",
            [NOMINAL, NOMINAL],
        ),
        (
            "realistic",
            "[plant]\nprofile = \"realistic\"\n",
            [REALISTIC, REALISTIC],
        ),
        (
            "rig",
            RIG,
            [(MEASURED_SRV02.0, MEASURED_SRV02.1, REALISTIC.2), REALISTIC],
        ),
    ];
    let profile = d.join("twin.toml");
    for (name, plant, truth) in rigs {
        let run_dir = run(d, name, &chirp_scenario(name, plant), &[]);
        let mut args = vec![run_dir.to_str().unwrap()];
        if name == "rig" {
            args.extend(["--profile-out", profile.to_str().unwrap()]);
        }
        let result = identify(&args);
        for axis in [1, 2] {
            let (km, tm, uc) = truth[axis as usize - 1];
            assert_recovered(
                &format!("{name}, axis {axis}"),
                fit(&result, axis),
                km,
                tm,
                uc,
            );
        }
    }

    // The twin: the emulator loads the profile as it is (`--plant`), and runs case 2 as the
    // rig does. Both runs have the same controller; what differs is the plant, by the
    // identification's errors, bounded above: |δKm/Km|, |δTm/Tm| ≤ 1 %, |δu_c| ≤ 0.02 V.
    //
    // The bound on the RMS joint-angle difference, after the first second (the reaching phase,
    // where the laws saturate, is not the linear regime below):
    // - near the surface HSF-SMC is linear, Q(S) ≈ C1·K·S, so S obeys
    //   Ṡ = −ρ·C1·K·S + Δ(t), ρ = g/g_model (g = Km/Tm; the controller assumes the nominal
    //   60.2, the rig's axes 37.3 and 38.0: ρ ≥ 0.62), Δ the acceleration the model misses;
    // - the rig and the twin differ in Δ by δΔ = ω·δ(1/Tm) + δg·u + g·δu_c with, in case 2,
    //   |ω| ≤ 1.5 rad/s and |u| ≤ 1 V while tracking: δ(1/Tm) ≤ 1 % of 1/0.046 = 0.22 /s,
    //   δg ≤ 2 % of 38.0 = 0.76, g·δu_c ≤ 38.0·0.02 = 0.76, so |δΔ| ≤ 0.33 + 0.76 + 0.76
    //   = 1.85 rad/s²;
    // - quasi-statically (case 2's π and π/2 rad/s are well below λ = 14 and C1·K·ρ = 56 /s)
    //   δS = δΔ/(ρ·C1·K) ≤ 1.85/(0.62·91) = 0.033 rad/s and δe = δS/λ ≤ 2.3 mrad;
    // - each angle is read from counts: within ±q/2 of the true angle, q = 2π/4096 = 1.53 mrad,
    //   a difference of two of them at most q/√6 = 0.63 mrad RMS.
    // So RMS |θ_rig − θ_twin| ≤ 2.3 + 0.63 ≈ 3.0 mrad per joint.
    const BOUND_RAD: f64 = 3.0e-3;
    let case2 = |name: &str, plant: &str, extra: &[&str]| {
        let text = format!(
            "name = \"{name}\"\nlaws = [\"hsf-smc\"]\nduration_s = 5.0\n[[cases]]\nname = \"case2\"\n{plant}"
        );
        run(d, name, &text, extra).join("case2-hsf-smc")
    };
    let rig = case2("rig-case2", RIG, &[]);
    let twin = case2("twin-case2", "", &["--plant", profile.to_str().unwrap()]);
    let out = hil_ok(&[
        "compare",
        rig.to_str().unwrap(),
        twin.to_str().unwrap(),
        "--t0",
        "1.0",
    ]);
    let text = String::from_utf8(out.stdout).unwrap();
    let line = text
        .lines()
        .find(|l| l.contains("RMS joint 1 (A)"))
        .unwrap_or_else(|| panic!("no joint-angle difference in:\n{text}"));
    let number_after = |key: &str| -> f64 {
        let rest = &line[line.find(key).unwrap() + key.len()..];
        rest.split_whitespace().next().unwrap().parse().unwrap()
    };
    let rms = [
        number_after("RMS joint 1 (A) "),
        number_after("joint 2 (B) "),
    ];
    println!("rig against its twin, case 2 after 1 s: RMS joint-angle difference {rms:?} rad (bound {BOUND_RAD})");
    assert!(rms.iter().all(|&r| r < BOUND_RAD), "{line}");
    // And the twin is not the nominal plant: case 2 on the nominal emulator is further away
    // than the bound (the check can fail).
    let nominal = case2("nominal-case2", "", &[]);
    let out = hil(&[
        "compare",
        rig.to_str().unwrap(),
        nominal.to_str().unwrap(),
        "--t0",
        "1.0",
    ]);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.lines()
            .filter(|l| l.contains("RMS joint 1 (A)"))
            .any(|l| {
                let v: Vec<f64> = l
                    .split_whitespace()
                    .filter_map(|w| w.parse().ok())
                    .collect();
                v[1] > BOUND_RAD || v[3] > BOUND_RAD
            }),
        "the nominal plant should not pass for the rig's twin:\n{text}"
    );
}

#[test]
fn identification_with_five_percent_feedback_loss_says_how_many_samples_it_used() {
    let dir = tempfile::tempdir().unwrap();
    // A lost feedback frame costs the lock-step controller its wait for it: 10 ms of wall time.
    let plant = "[safety]\nlockstep_feedback_timeout_ms = 10.0\n[plant]\nprofile = \"realistic\"\n[plant.faults]\nseed = 7\ndrop_probability = 0.05\n";
    let scenario = chirp_scenario("lossy", "").replace("[[cases]]", &format!("{plant}[[cases]]"));
    let run_dir = run(dir.path(), "lossy", &scenario, &[]);
    let log = log_of(&run_dir, "chirp-hsf-smc", "controller");
    let injected = summary(
        &log_of(&run_dir, "chirp-hsf-smc", "plant"),
        "plant-emulator-summary",
    )["injected"]["drop"]
        .as_u64()
        .unwrap() as usize;
    let records = cycles(&log);
    let with_feedback = records.iter().filter(|r| r.feedback_valid).count();
    let result = identify(&[run_dir.to_str().unwrap()]);
    for axis in [1, 2] {
        let f = fit(&result, axis);
        let (km, tm, uc) = REALISTIC;
        assert_recovered(&format!("axis {axis} with 5 % loss"), f, km, tm, uc);
        assert_eq!(f["samples_used"].as_u64().unwrap() as usize, with_feedback);
        assert_eq!(f["cycles"].as_u64().unwrap() as usize, records.len());
    }
    // About 5 % were dropped (binomial: 6500 cycles, mean 325, σ = 18), and each of them is a
    // cycle without feedback (a stalled machine may add late ones).
    assert!((250..=400).contains(&injected), "{injected} dropped");
    assert!(records.len() - with_feedback >= injected);
    // The text says it too.
    let out = hil(&["identify", run_dir.to_str().unwrap()]);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains(&format!(
            "{with_feedback} samples used of {} cycles",
            records.len()
        )),
        "{text}"
    );
}

#[test]
fn a_log_that_excites_nothing_is_not_identifiable_and_a_chirp_too_large_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // A program on axis 1 of a realistic rig (plus `axis1`, overrides of its axis 1).
    let excite = |name: &str, program: &str, duration: f64, axis1: &str| {
        format!(
            "name = \"{name}\"\nlaws = [\"hsf-smc\"]\n[[cases]]\nname = \"step\"\nduration_s = {duration}\n[cases.trajectory]\nkind = \"line\"\nfrom_in = [5.0, 5.0]\nto_in = [5.0, 5.0]\nduration_s = 1.0\n[cases.excitation.axis1]\n{program}\n[plant]\nprofile = \"realistic\"\n[plant.axis1]\n{axis1}\n"
        )
    };
    let step = |name: &str, volts: f64, duration: f64| {
        excite(
            name,
            &format!("kind = \"step\"\nvolts = {volts}\nduration_s = {duration}"),
            duration,
            "",
        )
    };
    // 0.15 V, inside the realistic profile's 0.2 V Coulomb band: the shaft never moves.
    for (name, volts, duration, reason) in [
        (
            "stuck",
            0.15,
            1.0,
            "not identifiable: the shaft moved only 0 counts",
        ),
        (
            "short",
            1.0,
            0.2,
            "not identifiable: too short: 200 samples",
        ),
    ] {
        let run_dir = run(d, name, &step(name, volts, duration), &[]);
        let out = hil(&["identify", run_dir.to_str().unwrap(), "--axis", "1"]);
        assert_eq!(out.status.code(), Some(2), "{name}");
        let err = last_line(&out.stderr);
        assert!(
            err.starts_with("hil identify: axis 1: ") && err.contains(reason),
            "{name}: {err}"
        );
        // No number for that axis.
        let json: Value = serde_json::from_slice(
            &hil(&[
                "identify",
                "--json",
                run_dir.to_str().unwrap(),
                "--axis",
                "1",
            ])
            .stdout,
        )
        .unwrap();
        assert!(json["axes"][0]["fit"].is_null(), "{json}");
        assert!(json["axes"][0]["not_identifiable"]
            .as_str()
            .unwrap()
            .contains(&reason[18..]));
    }
    // A 4 V chirp from 0.5 Hz would swing a nominal shaft 4·0.486 = 1.94 rad: refused before
    // anything moves, with one line and exit 2.
    let big = chirp_scenario("big", "").replace("amplitude_v = 2.0", "amplitude_v = 4.0");
    let file = d.join("big.toml");
    std::fs::write(&file, big).unwrap();
    let out_dir = d.join("big-runs");
    let bus = test_bus("big");
    let out = hil(&[
        "run",
        file.to_str().unwrap(),
        "--bus",
        &bus,
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(!out_dir.exists(), "nothing is created before the refusal");
    let err = last_line(&out.stderr);
    assert!(
        err.contains("excitation on axis 1 (chirp): predicted excursion"),
        "{err}"
    );
    assert_eq!(String::from_utf8_lossy(&out.stderr).lines().count(), 1);

    // A rig far above the model (Km 4 against the 1.53 the check predicts with): a 2.5 V bump
    // of 0.25 s passes the check (1.53·2.5·0.25·1.25 = 1.20 rad) but moves this shaft
    // 4·2.5·0.25 = 2.5 rad; the supervisor stops it at the soft limit, at 0 V.
    let runaway = excite(
        "runaway",
        "kind = \"bumps\"\nlevels_v = [2.5]\nhold_s = 0.25\nrest_s = 0.25",
        1.5,
        "km = 4.0",
    );
    let (_, out) = run_scenario(d, "runaway", &runaway, &test_bus("runaway"));
    assert_eq!(out.status.code(), Some(1));
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(
        report.contains("joint 1 at") && report.contains("outside the soft limits (-1.5, 1.5)"),
        "{report}"
    );
}

#[test]
fn the_built_in_bump_test_runs_and_identifies_each_axis_from_its_own_log() {
    let dir = tempfile::tempdir().unwrap();
    let bus = test_bus("ident-step");
    let out_dir = dir.path().join("runs");
    let out = hil_ok(&[
        "run",
        "ident-step",
        "--bus",
        &bus,
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    let run_dir = run_dir(&out_dir, "ident-step", &out);
    let result = identify(&[run_dir.to_str().unwrap()]);
    for axis in [1u64, 2] {
        let a = &result["axes"][axis as usize - 1];
        assert_eq!(
            a["logs"],
            serde_json::json!([format!("bumps-axis{axis}-hsf-smc")])
        );
        let (km, tm, uc) = NOMINAL;
        assert_recovered(&format!("bumps, axis {axis}"), &a["fit"], km, tm, uc);
    }
}

/// The fitted model checked by an independent implementation: Python's `control` discretises
/// Km/(s·(Tm·s + 1)) with a zero-order hold and drives it with the logged commands; its angles
/// miss the logged ones by the residual `hil identify` reports (the golden case 2 log, a
/// nominal plant without friction, where the fitted model is linear).
#[test]
fn the_fitted_model_agrees_with_python_control() {
    if !python_with(&["control", "mcap", "mcap_protobuf"]) {
        return;
    }
    let log = workspace_dir().join("hil-tests/golden/case2-hsf-smc.mcap");
    let result = identify(&[log.to_str().unwrap()]);
    let script = r#"
import sys, math
import control
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
u, theta = [[], []], [[], []]
with open(sys.argv[1], "rb") as f:
    for _, _, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/controller/cycle"]):
        for j in range(2):
            u[j].append(m.u[j])
            theta[j].append(m.counts[j] * 2 * math.pi / 4096 if m.feedback_valid else None)
for j in range(2):
    km, tm = float(sys.argv[2 + 2 * j]), float(sys.argv[3 + 2 * j])
    g = control.c2d(control.tf([km], [tm, 1.0, 0.0]), 0.001, "zoh")
    y = control.forced_response(g, U=u[j]).outputs
    r = [t - yy for t, yy in zip(theta[j], y) if t is not None]
    print(repr(math.sqrt(sum(v * v for v in r) / len(r))))
"#;
    let mut args = vec![log.to_str().unwrap().to_owned()];
    for axis in [1u64, 2] {
        let f = fit(&result, axis);
        assert!(f["coulomb_v"]["value"].as_f64().unwrap() < 0.01, "{f}");
        for k in ["km", "tm"] {
            args.push(f[k]["value"].as_f64().unwrap().to_string());
        }
    }
    let out = std::process::Command::new("python3")
        .arg("-c")
        .arg(script)
        .args(&args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    for (axis, line) in (1u64..).zip(text.lines()) {
        let rms: f64 = line.trim().parse().unwrap();
        let ours = fit(&result, axis)["rms_residual_rad"].as_f64().unwrap();
        println!("axis {axis}: residual {ours:.4e} rad here, {rms:.4e} rad with python-control");
        assert!(
            (rms / ours - 1.0).abs() < 0.02,
            "axis {axis}: {rms} vs {ours}"
        );
    }
    assert_eq!(text.lines().count(), 2);
}

/// A rig of CiA 402 drives in torque mode: `hil identify` fits each axis in the drive's torque
/// units, from the torque each drive was sent, and the profile it writes holds the model's
/// volts. The drives' rated torque is 0.5 N·m and the map takes it as 10 V of the servo model,
/// so one model volt is 0.05 N·m: a plant of Km volts is Km / 0.05 rad/(N·m·s) in torque, its
/// Coulomb band u_c · 0.05 N·m. Logs in volts and in torque are refused together.
#[test]
fn a_drive_rig_is_identified_in_torque_units() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let map = d.join("drive-map.toml");
    std::fs::write(
        &map,
        "[[drives]]\nnode = 0x21\nrated_torque_mnm = 500\nvolts_at_rated_torque = 10.0\n\
         [[drives]]\nnode = 0x22\nrated_torque_mnm = 500\nvolts_at_rated_torque = 10.0\n",
    )
    .unwrap();
    let nm_per_volt = 0.5 / 10.0;
    let daq = format!("cia402:{}", map.display());
    let plant = "[plant]\nprofile = \"realistic\"\n";
    let drives = run(
        d,
        "drives",
        &chirp_scenario("drives", plant),
        &["--daq", &daq],
    );
    let profile = d.join("drive-twin.toml");
    let result = identify(&[
        drives.to_str().unwrap(),
        "--profile-out",
        profile.to_str().unwrap(),
    ]);
    let (km, tm, uc) = REALISTIC;
    for axis in [1, 2] {
        let a = axis_of(&result, axis);
        // The fit in the model's volts recovers the plant as a voltage-driven rig's does.
        assert_recovered(&format!("drives, axis {axis}"), &a["fit"], km, tm, uc);
        let t = &a["torque"];
        let got = |k: &str| t[k]["value"].as_f64().unwrap();
        let (km_t, uc_t) = (got("km_rad_per_nm_s"), got("coulomb_nm"));
        println!("drives, axis {axis}: Km {km_t:.3} rad/(N·m·s), u_c {uc_t:.5} N·m");
        assert!(
            (km_t / (km / nm_per_volt) - 1.0).abs() < 0.01,
            "axis {axis}: Km {km_t} rad/(N·m·s), expected {} within 1 %: {t}",
            km / nm_per_volt
        );
        assert!(
            (uc_t - uc * nm_per_volt).abs() < 0.02 * nm_per_volt,
            "axis {axis}: u_c {uc_t} N·m, expected {}: {t}",
            uc * nm_per_volt
        );
        assert_eq!(t["nm_per_model_volt"].as_f64(), Some(nm_per_volt));
    }
    // The text says the unit.
    let out = hil_ok(&["identify", drives.to_str().unwrap(), "--axis", "1"]);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("rad/(N·m·s)") && text.contains(" N·m ("),
        "{text}"
    );
    // The profile is in the model's volts: the emulator and the controller's model take it.
    let written = std::fs::read_to_string(&profile).unwrap();
    let table: toml::Value = toml::from_str(&written).unwrap();
    let model_km = table["model"][0]["km"].as_float().unwrap();
    assert!((model_km / km - 1.0).abs() < 0.01, "{written}");
    assert!(written.contains("in the drive's torque"), "{written}");
    // A log in volts with one in torque: one line, no fit.
    let volts = run(d, "volts", &chirp_scenario("volts", plant), &[]);
    let out = hil(&[
        "identify",
        drives.to_str().unwrap(),
        volts.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("identify logs of one command unit together"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}
