//! Metrics of a run, from its logs (pantograph-model.md §5).

use anyhow::{anyhow, bail, Context, Result};
use bus::log::{read_log, CanFrameRecord, LogContents};
use controller::config::ControllerConfig;
use controller::metrics::{
    joint_convergence_time, max_abs, rms, total_variation_per_s, zero_crossings_per_s,
};
use controller::record::{CycleRecord, RECORD_TOPIC};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// Hysteresis band of the S zero-crossing count, rad/s.
pub const S_BAND: f64 = 1e-3;

#[derive(Debug, Clone, Serialize)]
pub struct JointMetrics {
    pub rms_rad: f64,
    pub max_rad: f64,
    pub convergence_s: Option<f64>,
    pub tv_u_per_s: f64,
    pub s_zero_crossings_per_s: f64,
    pub saturation_duty: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TaskMetrics {
    pub rms_mm: f64,
    pub max_mm: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct RunMetrics {
    pub scenario: String,
    pub law: String,
    pub params: String,
    pub cycles: u64,
    pub duration_s: f64,
    pub joints: Vec<JointMetrics>,
    pub task: TaskMetrics,
    /// Frames by kind and direction as the controller logged them, and its counters.
    pub frames: BTreeMap<String, u64>,
    /// The log had no footer (its writer was killed): figures cover what was recovered.
    pub recovered_from_truncated_log: bool,
}

/// The controller's configuration stored in its log.
pub fn stored_config(log: &LogContents) -> Result<ControllerConfig> {
    let json = log
        .info("config")
        .ok_or_else(|| anyhow!("the log has no stored configuration"))?;
    serde_json::from_str(json).context("the stored configuration does not parse")
}

/// Metrics of a controller log, excluding t < t0.
pub fn analyse_controller_log(path: &Path, t0: f64) -> Result<RunMetrics> {
    let log = read_log(path)?;
    match log.info("kind") {
        Some("controller") => {}
        Some(other) => bail!("{} is a {other} log, not a controller log", path.display()),
        None => bail!(
            "{} is not a log of this harness (no pantograph metadata)",
            path.display()
        ),
    }
    let cfg = stored_config(&log)?;
    let records: Vec<CycleRecord> = log
        .decode::<CycleRecord>(RECORD_TOPIC)?
        .into_iter()
        .map(|(_, r)| r)
        .collect();
    let kept: Vec<&CycleRecord> = records
        .iter()
        .filter(|r| r.t_s >= t0 && r.e.len() == 2)
        .collect();
    if kept.is_empty() {
        bail!("{}: no control cycles after t0 = {t0} s", path.display());
    }
    let t: Vec<f64> = kept.iter().map(|r| r.t_s).collect();
    let span = kept.len() as f64 * cfg.period_s();
    let joints = (0..2)
        .map(|j| {
            let e: Vec<f64> = kept.iter().map(|r| r.e[j]).collect();
            let u: Vec<f64> = kept.iter().map(|r| r.u[j]).collect();
            let s: Vec<f64> = kept.iter().map(|r| r.s[j]).collect();
            JointMetrics {
                rms_rad: rms(&e),
                max_rad: max_abs(&e),
                convergence_s: joint_convergence_time(&t, &e),
                tv_u_per_s: total_variation_per_s(&u, span),
                s_zero_crossings_per_s: zero_crossings_per_s(&s, S_BAND, span),
                saturation_duty: kept.iter().filter(|r| r.saturated[j]).count() as f64
                    / kept.len() as f64,
            }
        })
        .collect();
    let task_err: Vec<f64> = kept
        .iter()
        .map(|r| {
            ((r.xy_desired_m[0] - r.xy_measured_m[0]).powi(2)
                + (r.xy_desired_m[1] - r.xy_measured_m[1]).powi(2))
            .sqrt()
                * 1e3
        })
        .collect();
    let mut frames = BTreeMap::new();
    for topic in log
        .topics()
        .iter()
        .filter(|t| t.starts_with("/can/") && !t.ends_with("/errors"))
    {
        for (_, f) in log.decode::<CanFrameRecord>(topic)? {
            let kind = protocol::messages::spec_of(f.id as u16).map_or("foreign", |s| s.name);
            let dir = if f.transmitted { "sent" } else { "received" };
            *frames.entry(format!("{dir}.{kind}")).or_default() += 1;
        }
    }
    let summary: Option<serde_json::Value> = log
        .metadata
        .iter()
        .find(|(n, _)| n == "controller-summary")
        .and_then(|(_, m)| m.get("summary"))
        .and_then(|s| serde_json::from_str(s).ok());
    if let Some(s) = &summary {
        for key in ["feedback_missing", "stale_echo", "deadline_misses"] {
            frames.insert(key.to_owned(), s[key].as_u64().unwrap_or(0));
        }
        if let Some(r) = s["rejected"].as_object() {
            for (k, v) in r {
                frames.insert(format!("rejected.{k}"), v.as_u64().unwrap_or(0));
            }
        }
        if let Some(l) = s["lost_by_id"].as_object() {
            frames.insert("lost".into(), l.values().filter_map(|v| v.as_u64()).sum());
        }
    }
    Ok(RunMetrics {
        scenario: cfg.scenario.clone(),
        law: cfg.law.label().to_owned(),
        params: cfg.params.clone(),
        cycles: records.len() as u64,
        duration_s: span,
        joints,
        task: TaskMetrics {
            rms_mm: rms(&task_err),
            max_mm: max_abs(&task_err),
        },
        frames,
        recovered_from_truncated_log: !log.complete,
    })
}
