//! `hil campaign report DIR`: what a campaign's result rows say, per law and case (outcomes,
//! the spread of the main metrics, the worst run), law against law per case, and plots over
//! the campaign's axes ([`crate::plots::campaign_report`]).
//!
//! The rows are streamed: each line of `rows.jsonl` is parsed into the few columns kept here
//! (a handful of numbers per run), so memory grows with the runs by tens of bytes each, never
//! by their JSON.

use crate::plots::campaign_report as report_plots;
use anyhow::Result;
use std::path::Path;

mod load;
mod render;
mod summary;

pub use load::*;
pub use render::*;
pub use summary::*;

/// `hil campaign report DIR [--out PLOTS_DIR] [--json]`: the tables on stdout (as text, or
/// one JSON object), the plots into `out` (default DIR/report/). Exit status 0.
pub fn report(dir: &Path, out: Option<&Path>, json: bool) -> Result<i32> {
    let campaign = load(dir)?;
    let mut summary = summarise(&campaign);
    let plots_dir = out.map_or_else(|| dir.join("report"), Path::to_owned);
    summary.plots = report_plots::write_all(&campaign, &plots_dir)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print!("{}", render(&summary));
    }
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hil_analysis::metrics::{
        BusErrors, BusLoad, JointMetrics, RunMetrics, TaskMetrics, TimingMetrics,
    };
    use hil_analysis::stats::Percentiles;
    use serde_json::json;
    use std::collections::BTreeMap;

    /// A `hil report --json` object with these figures (the rest zero).
    fn metrics(rms: [f64; 2], convergence: [Option<f64>; 2]) -> serde_json::Value {
        let joint = |j: usize| JointMetrics {
            rms_rad: rms[j],
            max_rad: 3.0 * rms[j],
            convergence_s: convergence[j],
            converged_before_t0: false,
            disturbance_s: None,
            recovery_s: None,
            reaching_s: None,
            tv_u_per_s: 100.0 * rms[j],
            hf_u_rms_v: 0.0,
            hf_u_energy_v2s: 0.0,
            s_zero_crossings_per_s: 0.0,
            saturation_duty: 0.0,
        };
        serde_json::to_value(RunMetrics {
            scenario: "case3".into(),
            law: "HSF-SMC".into(),
            params: "table1".into(),
            cycles: 10_000,
            duration_s: 10.0,
            t0_s: 1.0,
            joints: vec![joint(0), joint(1)],
            task: TaskMetrics {
                rms_mm: 1e3 * rms[0],
                max_mm: 0.0,
                rms_in: 0.0,
                max_in: 0.0,
            },
            frames: BTreeMap::new(),
            timing: TimingMetrics {
                mode: "lockstep".into(),
                period_jitter_us: Percentiles::default(),
                latency_us: Percentiles::default(),
                sync_to_feedback_us: Percentiles::default(),
                deadline_misses: 0,
                cycles_skipped: 0,
            },
            bus_load: BusLoad {
                bitrate: 1e6,
                unstuffed_percent: 0.0,
                worst_case_percent: 0.0,
            },
            bus_errors: BusErrors::default(),
            recovered_from_truncated_log: false,
            drives: vec![],
        })
        .unwrap()
    }

    /// One synthetic run.
    struct Run {
        point: u64,
        law: &'static str,
        params: Vec<(&'static str, f64)>,
        outcome: &'static str,
        rms: Option<[f64; 2]>,
        convergence: [Option<f64>; 2],
        log: Option<String>,
    }

    fn write_campaign(dir: &Path, axes: serde_json::Value, runs: &[Run]) {
        let manifest = json!({
            "name": "synthetic", "source": "name = \"synthetic\"\n", "axes": axes,
            "laws": ["HSF-SMC", "SMC"], "cases": ["case3"], "total_runs": runs.len(), "t0_s": 1.0,
        });
        std::fs::write(dir.join(MANIFEST), manifest.to_string()).unwrap();
        let mut rows = String::new();
        for (index, r) in runs.iter().enumerate() {
            let params: serde_json::Map<String, serde_json::Value> = r
                .params
                .iter()
                .map(|(k, v)| (k.to_string(), json!(v)))
                .collect();
            let row = json!({
                "index": index, "point": r.point, "law": r.law, "case": "case3",
                "params": params, "outcome": r.outcome,
                "reason": if r.outcome == "error" { json!("the emulator died") } else { json!(null) },
                "metrics": r.rms.map(|e| metrics(e, r.convergence)),
                "metrics_after_t0": r.rms.map(|e| metrics(e, r.convergence)),
                "log": r.log, "wall_s": 0.5,
            });
            rows.push_str(&row.to_string());
            rows.push('\n');
        }
        std::fs::write(dir.join(ROWS), rows).unwrap();
    }

    /// Nearest rank, from its definition: the value at round((n − 1)·p) in order.
    fn nearest_rank(values: &[f64], p: f64) -> f64 {
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * p).round() as usize]
    }

    /// A 3 × 4 grid: HSF-SMC's error grows with the pulse, SMC's with Km; SMC fails to
    /// converge at the largest Km, and one SMC run is an error without metrics.
    fn grid_runs() -> Vec<Run> {
        let kms = [1.2, 1.53, 1.9];
        let volts = [0.1, 0.2, 0.3, 0.4];
        let mut runs = vec![];
        let mut point = 0;
        for (i, &km) in kms.iter().enumerate() {
            for (j, &v) in volts.iter().enumerate() {
                let params = vec![("plant.axis1.km", km), ("case3.pulse.volts", v)];
                let hsf = [0.002 + 0.004 * v, 0.001 + 0.0001 * i as f64];
                let smc = [0.001 + 0.002 * i as f64 + 0.0001 * j as f64, 0.0015];
                let error = i == 1 && j == 2;
                runs.push(Run {
                    point,
                    law: "HSF-SMC",
                    params: params.clone(),
                    outcome: "converged",
                    rms: Some(hsf),
                    convergence: [Some(0.2 + v), Some(0.3)],
                    log: (point == 11).then(|| "logs/run-22.mcap".to_owned()),
                });
                runs.push(Run {
                    point,
                    law: "SMC",
                    params,
                    outcome: if error {
                        "error"
                    } else if i == 2 {
                        "not_converged"
                    } else {
                        "converged"
                    },
                    rms: (!error).then_some(smc),
                    convergence: [(i < 2).then_some(0.5), Some(0.4)],
                    log: None,
                });
                point += 1;
            }
        }
        runs
    }

    #[test]
    fn a_grid_campaign_gives_its_percentiles_success_rates_win_shares_and_plots() {
        let dir = tempfile::tempdir().unwrap();
        let runs = grid_runs();
        let axes = json!([
            {"name": "plant.axis1.km", "kind": "grid", "values": [1.2, 1.53, 1.9]},
            {"name": "case3.pulse.volts", "kind": "grid", "values": [0.1, 0.2, 0.3, 0.4]},
        ]);
        write_campaign(dir.path(), axes, &runs);
        let c = load(dir.path()).unwrap();
        let s = summarise(&c);
        assert_eq!(s.rows, runs.len());
        for law in ["HSF-SMC", "SMC"] {
            let mine: Vec<&Run> = runs.iter().filter(|r| r.law == law).collect();
            let g = s.groups.iter().find(|g| g.law == law).unwrap();
            let converged = mine.iter().filter(|r| r.outcome == "converged").count();
            assert_eq!(g.runs, mine.len());
            assert_eq!(g.outcomes["converged"], converged);
            assert_eq!(g.success_rate, converged as f64 / mine.len() as f64);
            let with: Vec<[f64; 2]> = mine.iter().filter_map(|r| r.rms).collect();
            let check = |key: &str, values: Vec<f64>| {
                let sp = g.metrics[key];
                assert_eq!(sp.n, values.len(), "{law} {key}");
                for (p, got) in [(0.05, sp.p5), (0.5, sp.p50), (0.95, sp.p95), (1.0, sp.max)] {
                    // The JSON reader may round the last bit.
                    let want = nearest_rank(&values, p);
                    assert!(
                        (got - want).abs() <= 1e-12 * want.abs(),
                        "{law} {key} p{p}: {got} vs {want}"
                    );
                }
            };
            check("rms_e1_after_t0_rad", with.iter().map(|e| e[0]).collect());
            check("rms_e2_after_t0_rad", with.iter().map(|e| e[1]).collect());
            check(
                "rms_after_t0_rad",
                with.iter()
                    .map(|e| (e[0] * e[0] + e[1] * e[1]).sqrt())
                    .collect(),
            );
            check(
                "max_e_after_t0_rad",
                with.iter().map(|e| 3.0 * e[0].max(e[1])).collect(),
            );
            check(
                "tv_u_after_t0_per_s",
                with.iter().map(|e| 100.0 * e[0] + 100.0 * e[1]).collect(),
            );
            check(
                "task_rms_after_t0_mm",
                with.iter().map(|e| 1e3 * e[0]).collect(),
            );
            check(
                "convergence_s",
                mine.iter()
                    .filter(|r| r.rms.is_some())
                    .filter_map(|r| Some(r.convergence[0]?.max(r.convergence[1]?)))
                    .collect(),
            );
            // The worst run: the largest combined RMS.
            let (worst_index, worst) = runs
                .iter()
                .enumerate()
                .filter(|(_, r)| r.law == law && r.rms.is_some())
                .max_by(|a, b| {
                    let h = |r: &Run| r.rms.map(|e| e[0].hypot(e[1])).unwrap();
                    h(a.1).total_cmp(&h(b.1))
                })
                .unwrap();
            assert_eq!(g.worst.index, worst_index as u64, "{law}");
            assert_eq!(g.worst.params["plant.axis1.km"], worst.params[0].1);
            assert_eq!(g.worst.log, worst.log.as_ref().map(|l| dir.path().join(l)));
        }
        // HSF-SMC's worst is point 11 (the largest pulse and Km), whose log was kept.
        let hsf = s.groups.iter().find(|g| g.law == "HSF-SMC").unwrap();
        assert_eq!(hsf.worst.point, 11);
        assert!(hsf.worst.log.is_some());
        // Law against law: per point, from the written figures.
        let v = &s.law_vs_law[0];
        let (mut a, mut b, mut out) = (0, 0, 0);
        for p in 0..12 {
            let fig = |law: &str| {
                runs.iter()
                    .find(|r| r.point == p && r.law == law)
                    .and_then(|r| r.rms)
                    .map(|e| e[0].hypot(e[1]))
            };
            match (fig("HSF-SMC"), fig("SMC")) {
                (Some(x), Some(y)) if x < y => a += 1,
                (Some(x), Some(y)) if x > y => b += 1,
                (Some(_), Some(_)) => {}
                _ => out += 1,
            }
        }
        assert!(a > 0 && b > 0, "the data must favour each law somewhere");
        assert_eq!(
            (
                v.a.as_str(),
                v.b.as_str(),
                v.a_better,
                v.b_better,
                v.left_out
            ),
            ("HSF-SMC", "SMC", a, b, out)
        );
        assert_eq!(v.points, 12 - out);
        let text = render(&s);
        let line = format!(
            "HSF-SMC better than SMC in {:.0} % of {} points",
            100.0 * a as f64 / (12 - out) as f64,
            12 - out
        );
        assert!(text.contains(&line), "{text}");
        assert!(text.contains("sqrt(e1² + e2²)"));
        // What "better" compares, and how the runs that did not converge count in it.
        assert!(
            text.contains("better = the lower RMS after t0")
                && text.contains(
                    "converged or not (the success rate above counts only converged runs)"
                ),
            "{text}"
        );
        let unconverged_compared = (0..12)
            .filter(|&p| {
                let smc = runs
                    .iter()
                    .find(|r| r.point == p && r.law == "SMC")
                    .unwrap();
                smc.outcome == "not_converged" && smc.rms.is_some()
            })
            .count();
        assert_eq!(v.not_converged_points, unconverged_compared);
        assert!(
            text.contains(&format!(
                "; at {unconverged_compared} of these points one of the two did not converge"
            )),
            "{text}"
        );
        // The same words for the outcomes as the progress line, and why figures are missing.
        assert!(
            text.contains("SMC on case3: 12 runs, success rate 58.3 % converged (7 converged, 4 not converged, 0 safety stop, 1 failed (a process, log or configuration error))"),
            "{text}"
        );
        let smc = s.groups.iter().find(|g| g.law == "SMC").unwrap();
        assert_eq!(
            smc.missing["rms_after_t0_rad"],
            BTreeMap::from([("no metrics after t0 (an error)", 1)])
        );
        assert_eq!(
            smc.missing["convergence_s"],
            BTreeMap::from([("a joint never converged", 4), ("no metrics (an error)", 1)])
        );
        assert!(
            text.contains("  convergence, slower joint, whole run [s]: 5 of 12 runs without it: 4 a joint never converged, 1 no metrics (an error)"),
            "{text}"
        );
        // The plots, into DIR/report/ by default.
        assert_eq!(report(dir.path(), None, false).unwrap(), 0);
        let plots = dir.path().join("report");
        for name in [
            "metrics_vs_plant_axis1_km_case3",
            "metrics_vs_case3_pulse_volts_case3",
            "rms_plant_axis1_km_case3_pulse_volts_case3",
            "beats_hsf_smc_vs_smc_plant_axis1_km_case3_pulse_volts_case3",
        ] {
            for ext in ["png", "svg"] {
                let f = plots.join(format!("{name}.{ext}"));
                let size = std::fs::metadata(&f).map(|m| m.len()).unwrap_or(0);
                assert!(size > 5000, "{} has {size} bytes", f.display());
            }
        }
    }

    #[test]
    fn random_axes_get_scatter_maps_and_the_json_has_the_tables() {
        let dir = tempfile::tempdir().unwrap();
        let mut runs = vec![];
        for p in 0..30u64 {
            let km = 1.2 + 0.7 * ((p * 7) % 30) as f64 / 30.0;
            let tm = 0.02 * (1.0 + ((p * 11) % 30) as f64 / 15.0);
            for (law, e) in [("HSF-SMC", 0.002 * km), ("SMC", 0.3 * tm)] {
                runs.push(Run {
                    point: p,
                    law,
                    params: vec![("plant.axis1.km", km), ("plant.axis1.tm", tm)],
                    outcome: "converged",
                    rms: Some([e, e]),
                    convergence: [Some(0.3), Some(0.3)],
                    log: None,
                });
            }
        }
        let axes = json!([
            {"name": "plant.axis1.km", "kind": "random", "draw": "uniform", "low": 1.2, "high": 1.9, "samples": 30, "seed": 1},
            {"name": "plant.axis1.tm", "kind": "random", "draw": "log-uniform", "low": 0.02, "high": 0.06, "samples": 30, "seed": 2},
        ]);
        write_campaign(dir.path(), axes, &runs);
        let out = dir.path().join("elsewhere");
        assert_eq!(report(dir.path(), Some(&out), true).unwrap(), 0);
        let c = load(dir.path()).unwrap();
        let v = serde_json::to_value(summarise(&c)).unwrap();
        let wins = runs
            .chunks(2)
            .filter(|pair| pair[0].rms.unwrap()[0] < pair[1].rms.unwrap()[0])
            .count();
        assert_eq!(v["law_vs_law"][0]["a_better"], json!(wins));
        assert_eq!(v["law_vs_law"][0]["points"], json!(30));
        assert_eq!(v["groups"][0]["success_rate"], json!(1.0));
        assert_eq!(
            v["groups"][1]["metrics"]["rms_e1_after_t0_rad"]["n"],
            json!(30)
        );
        for name in [
            "metrics_vs_plant_axis1_tm_case3.png",
            "rms_plant_axis1_km_plant_axis1_tm_case3.svg",
            "beats_hsf_smc_vs_smc_plant_axis1_km_plant_axis1_tm_case3.png",
        ] {
            let size = std::fs::metadata(out.join(name))
                .map(|m| m.len())
                .unwrap_or(0);
            assert!(size > 5000, "{name} has {size} bytes");
        }
    }

    #[test]
    fn missing_or_malformed_files_get_one_clear_error_naming_the_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let err = |d: &Path| format!("{:#}", load(d).unwrap_err());
        assert!(
            err(dir.path()).contains("campaign.json"),
            "{}",
            err(dir.path())
        );
        let axes = json!([{"name": "plant.axis1.km", "kind": "grid", "values": [1.5]}]);
        let run = |law: &'static str| Run {
            point: 0,
            law,
            params: vec![("plant.axis1.km", 1.5)],
            outcome: "converged",
            rms: Some([0.01, 0.01]),
            convergence: [None, None],
            log: None,
        };
        write_campaign(dir.path(), axes, &[run("SMC"), run("HSF-SMC")]);
        std::fs::remove_file(dir.path().join(ROWS)).unwrap();
        let e = err(dir.path());
        assert!(e.contains("cannot read") && e.contains("rows.jsonl"), "{e}");
        let good = json!({"index": 0, "point": 0, "law": "SMC", "case": "case3",
            "params": {"plant.axis1.km": 1.5}, "outcome": "converged", "reason": null,
            "metrics": null, "metrics_after_t0": null, "log": null, "wall_s": 1.0});
        let cases = [
            ("{\"index\": 1, \"point\":", "line 2"),
            ("{\"index\": 1, \"point\": 0, \"law\": \"SMC\"}", "line 2"),
            (
                &good
                    .to_string()
                    .replace("\"SMC\"", "\"PID\"")
                    .replace("\"index\":0", "\"index\":1"),
                "law 'PID'",
            ),
            (&good.to_string(), "run index 0 appears twice"),
            (
                &good
                    .to_string()
                    .replace("plant.axis1.km", "plant.axis2.km")
                    .replace("\"index\":0", "\"index\":1"),
                "no value for axis 'plant.axis1.km'",
            ),
        ];
        for (second, expected) in cases {
            std::fs::write(dir.path().join(ROWS), format!("{good}\n{second}\n")).unwrap();
            let e = err(dir.path());
            assert!(
                e.contains("rows.jsonl line 2") && e.contains(expected),
                "{second}: {e}"
            );
            assert_eq!(e.lines().count(), 1, "{e}");
        }
    }
}
