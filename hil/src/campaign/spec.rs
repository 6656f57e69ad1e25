//! A campaign file: a base scenario, axes over its configuration by dotted name, and what to
//! keep. It resolves to a numbered list of runs without holding them: run `index` is
//! `(point · n_cases + case) · n_laws + law`, and each is rebuilt from its index alone.
//!
//! A point is one value of every grid axis (the first axis varying slowest) and one sample of
//! the random axes, which share their N samples and are zipped (varying fastest). Sample k of
//! a random axis is drawn from an RNG seeded by (its seed, k, its name): every grid point sees
//! the same N draws, and nothing depends on which runs ran before.

use crate::runs::scenario::{self, Overrides, RunPlan};
use anyhow::{anyhow, bail, Result};
use canopen::select::DaqSelection;
use controller::config::ControllerConfig;
use controller::laws::LawKind;
use plant_emulator::EmulatorConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// The most runs a campaign may have. Its bookkeeping holds a few bytes per run in memory
/// (the runs still to do, the offsets of the rows when shards are merged): at this cap, about
/// 250 MB; a count beyond it in a file is refused before anything is sized by it.
pub const MAX_RUNS: u64 = 10_000_000;

/// Which runs keep their MCAP log (under `DIR/logs/`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KeepLogs {
    #[default]
    None,
    /// Runs that did not converge (not converged, safety stop, error).
    Failed,
    /// Per law, the run with the largest RMS error after t0.
    Worst,
    All,
}

/// A random draw's distribution; every one is bounded by `low` and `high`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Draw {
    Uniform,
    /// Normal with `mean` and `sd`, truncated to [low, high] (redrawn until inside).
    Normal,
    LogUniform,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CampaignFile {
    name: Option<String>,
    scenario: String,
    laws: Option<Vec<LawKind>>,
    cases: Option<Vec<String>>,
    duration_s: Option<f64>,
    #[serde(default)]
    t0_s: f64,
    #[serde(default)]
    keep_logs: KeepLogs,
    /// The DAQ's wire protocol, as `--daq` takes it: native (default), canopen, or
    /// canopen:MAP.toml (relative to the campaign file).
    daq: Option<String>,
    #[serde(default)]
    axes: Vec<AxisFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AxisFile {
    name: String,
    /// More settings that take the same value (both servos' Km, say).
    #[serde(default)]
    also: Vec<String>,
    // A grid: listed values, or `steps` evenly spaced values from `from` to `to`.
    values: Option<Vec<toml::Value>>,
    from: Option<f64>,
    to: Option<f64>,
    steps: Option<u64>,
    // A random draw.
    draw: Option<Draw>,
    low: Option<f64>,
    high: Option<f64>,
    mean: Option<f64>,
    sd: Option<f64>,
    samples: Option<u64>,
    seed: Option<u64>,
}

/// What an axis varies over.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum AxisKind {
    Grid {
        values: Vec<Value>,
    },
    Random {
        draw: Draw,
        low: f64,
        high: f64,
        #[serde(skip_serializing_if = "Option::is_none")]
        mean: Option<f64>,
        #[serde(skip_serializing_if = "Option::is_none")]
        sd: Option<f64>,
        samples: u64,
        seed: u64,
    },
}

/// One axis: a configuration value by its dotted name, and what it takes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Axis {
    pub name: String,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub also: Vec<String>,
    #[serde(flatten)]
    pub kind: AxisKind,
}

/// Settings a campaign may not vary because the run derives them from others.
const DERIVED: &[(&str, &str)] = &[
    ("plant.period_ms", "period_ms"),
    ("plant.mode", "mode"),
    ("plant.initial_angles_rad", "start_in"),
    ("law", "the campaign's laws"),
    ("mode", "nothing: campaigns run in lock-step"),
];

/// Settings that move the motion: varying one re-runs the kinematic guard over the path.
const MOTION: &[&str] = &[
    "trajectory",
    "geometry",
    "guard",
    "start_in",
    "duration_s",
    "period_ms",
];

/// A resolved campaign.
#[derive(Debug)]
pub struct Campaign {
    pub name: String,
    /// The campaign file's text, kept in the manifest.
    pub text: String,
    pub t0_s: f64,
    pub keep_logs: KeepLogs,
    /// The DAQ profile both sides speak, and its `--daq` argument for two-process runs (its
    /// device map's path made absolute); none: the native protocol.
    pub daq: DaqSelection,
    pub daq_arg: Option<String>,
    pub axes: Vec<Axis>,
    pub laws: Vec<LawKind>,
    pub cases: Vec<String>,
    /// The scenario's runs, case by case and law by law within a case.
    base: Vec<RunPlan>,
    /// Grid sizes in axis order (random axes count 1), and the random samples per point.
    grid_sizes: Vec<u64>,
    samples: u64,
}

/// One run of a campaign, resolved.
#[derive(Debug, Clone)]
pub struct RunSpec {
    pub index: u64,
    pub point: u64,
    pub law: LawKind,
    pub case: String,
    /// The axes' values at this point, in axis order.
    pub params: Vec<(String, Value)>,
    /// The configurations, or why this point does not make a valid run.
    pub plan: Result<(ControllerConfig, EmulatorConfig), String>,
}

impl AxisFile {
    fn resolve(self) -> Result<Axis> {
        let n = &self.name;
        let grid = self.values.is_some() || self.from.is_some() || self.to.is_some();
        let kind = match (grid, self.draw) {
            (true, Some(_)) => {
                bail!("axis '{n}': either a grid (values, or from/to/steps) or a draw, not both")
            }
            (false, None) => bail!("axis '{n}': give values, from/to/steps or a draw"),
            (true, None) => {
                if self.low.is_some()
                    || self.high.is_some()
                    || self.mean.is_some()
                    || self.sd.is_some()
                    || self.samples.is_some()
                    || self.seed.is_some()
                {
                    bail!("axis '{n}': low, high, mean, sd, samples and seed belong to a draw, not a grid");
                }
                let values = match (self.values, self.from, self.to, self.steps) {
                    (Some(v), None, None, None) => {
                        if v.is_empty() {
                            bail!("axis '{n}': values is empty");
                        }
                        v.into_iter()
                            .map(|t| {
                                serde_json::to_value(t).map_err(|e| anyhow!("axis '{n}': {e}"))
                            })
                            .collect::<Result<_>>()?
                    }
                    (None, Some(from), Some(to), Some(steps)) => {
                        if steps == 0 {
                            bail!("axis '{n}': steps must be at least 1, got 0");
                        }
                        if !(from.is_finite() && to.is_finite() && from <= to) {
                            bail!("axis '{n}': from ({from}) must not be above to ({to})");
                        }
                        (0..steps)
                            .map(|i| {
                                let x = if steps == 1 {
                                    from
                                } else {
                                    from + (to - from) * i as f64 / (steps - 1) as f64
                                };
                                Value::from(x)
                            })
                            .collect()
                    }
                    _ => bail!(
                        "axis '{n}': a grid is either values = [...] or all of from, to and steps"
                    ),
                };
                AxisKind::Grid { values }
            }
            (false, Some(draw)) => {
                if self.steps.is_some() {
                    bail!("axis '{n}': steps belongs to a grid; a draw has samples");
                }
                let (Some(low), Some(high)) = (self.low, self.high) else {
                    bail!("axis '{n}': a {draw:?} draw needs both bounds, low and high");
                };
                if !(low.is_finite() && high.is_finite() && low < high) {
                    bail!("axis '{n}': low ({low}) must be below high ({high})");
                }
                let samples = self
                    .samples
                    .ok_or_else(|| anyhow!("axis '{n}': a draw needs samples (its count)"))?;
                if samples == 0 {
                    bail!("axis '{n}': samples must be at least 1, got 0");
                }
                match draw {
                    Draw::LogUniform if low <= 0.0 => {
                        bail!("axis '{n}': a log-uniform draw needs low > 0, got {low}")
                    }
                    Draw::Normal => match (self.mean, self.sd) {
                        (Some(m), Some(sd)) if m.is_finite() && sd.is_finite() && sd > 0.0 => {}
                        (Some(_), Some(sd)) => {
                            bail!("axis '{n}': sd must be positive, got {sd}")
                        }
                        _ => bail!("axis '{n}': a normal draw needs mean and sd"),
                    },
                    _ if self.mean.is_some() || self.sd.is_some() => {
                        bail!("axis '{n}': mean and sd belong to a normal draw")
                    }
                    _ => {}
                }
                AxisKind::Random {
                    draw,
                    low,
                    high,
                    mean: self.mean,
                    sd: self.sd,
                    samples,
                    seed: self.seed.unwrap_or(0),
                }
            }
        };
        Ok(Axis {
            name: self.name,
            also: self.also,
            kind,
        })
    }
}

/// FNV-1a of a name: a stable number for it, whatever the axis order.
fn name_hash(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// A value for people: rounded to 12 significant digits, so that a grid step computed as
/// 0.765 + 2.295 · 4/6 shows as 2.6775, not 2.6774999999999998 (the run uses the exact value).
pub fn show(x: f64) -> String {
    if !x.is_finite() || x == 0.0 {
        return format!("{x}");
    }
    let rounded: f64 = format!("{x:.11e}").parse().unwrap_or(x);
    format!("{rounded}")
}

/// An axis value for people: a float as [`show`] gives it, anything else as JSON.
pub fn show_value(v: &Value) -> String {
    match v {
        Value::Number(n) if n.is_f64() => n.as_f64().map_or_else(|| n.to_string(), show),
        other => other.to_string(),
    }
}

/// A run's configurations as canonical JSON (object keys sorted at every level, numbers as
/// serde_json writes them: the shortest form that reads back to the same value).
fn canonical(v: &Value, out: &mut String) {
    match v {
        Value::Object(map) => {
            let mut keys: Vec<&String> = map.keys().collect();
            keys.sort();
            out.push('{');
            for (i, k) in keys.into_iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                out.push_str(&Value::from(k.as_str()).to_string());
                out.push(':');
                canonical(&map[k], out);
            }
            out.push('}');
        }
        Value::Array(items) => {
            out.push('[');
            for (i, x) in items.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                canonical(x, out);
            }
            out.push(']');
        }
        other => out.push_str(&other.to_string()),
    }
}

/// The hash of a run's full configuration, controller and plant, as resolved after the axes:
/// FNV-1a (64 bits) of its canonical JSON. Two rows with the same hash ran the same settings.
pub fn config_hash(controller: &ControllerConfig, plant: &EmulatorConfig) -> String {
    let tree = serde_json::json!({ "controller": controller, "plant": plant });
    let mut text = String::new();
    canonical(&tree, &mut text);
    format!("fnv1a64:{:016x}", name_hash(&text))
}

/// What differs between two configuration trees, as `dotted.name old -> new` (at most `limit`
/// entries; a key only on one side shows as `(none)` on the other).
pub fn differences(old: &Value, new: &Value, limit: usize) -> Vec<String> {
    fn walk(old: Option<&Value>, new: Option<&Value>, at: &str, out: &mut Vec<String>) {
        let join = |k: &str| {
            if at.is_empty() {
                k.to_owned()
            } else {
                format!("{at}.{k}")
            }
        };
        match (old, new) {
            (Some(Value::Object(a)), Some(Value::Object(b))) => {
                let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
                keys.sort();
                keys.dedup();
                for k in keys {
                    walk(a.get(k), b.get(k), &join(k), out);
                }
            }
            (Some(Value::Array(a)), Some(Value::Array(b))) if a.len() == b.len() => {
                for (i, (x, y)) in a.iter().zip(b).enumerate() {
                    walk(Some(x), Some(y), &join(&i.to_string()), out);
                }
            }
            (a, b) if a != b => {
                let show = |v: Option<&Value>| v.map_or("(none)".to_owned(), Value::to_string);
                out.push(format!("{at} {} -> {}", show(a), show(b)));
            }
            _ => {}
        }
    }
    let mut out = vec![];
    walk(Some(old), Some(new), "", &mut out);
    out.dedup();
    let more = out.len().saturating_sub(limit);
    out.truncate(limit);
    if more > 0 {
        out.push(format!("and {more} more"));
    }
    out
}

/// SplitMix64's finaliser: neighbouring seeds give unrelated streams.
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl Axis {
    /// Sample `k` of a random axis.
    fn draw(&self, k: u64) -> f64 {
        let AxisKind::Random {
            draw,
            low,
            high,
            mean,
            sd,
            seed,
            ..
        } = self.kind
        else {
            unreachable!("only random axes draw")
        };
        let s = mix(mix(mix(seed) ^ k) ^ name_hash(&self.name));
        let mut rng = ChaCha8Rng::seed_from_u64(s);
        match draw {
            Draw::Uniform => low + (high - low) * rng.random::<f64>(),
            Draw::LogUniform => (low.ln() + (high.ln() - low.ln()) * rng.random::<f64>()).exp(),
            Draw::Normal => {
                let normal = rand_distr::Normal::new(mean.unwrap_or(0.0), sd.unwrap_or(1.0))
                    .expect("sd checked positive");
                // Truncation by redrawing; a band far out in the tail ends at its nearer bound.
                for _ in 0..10_000 {
                    let x: f64 = rng.sample(normal);
                    if (low..=high).contains(&x) {
                        return x;
                    }
                }
                mean.unwrap_or(0.0).clamp(low, high)
            }
        }
    }
}

/// The value at a dotted path of a configuration tree (array elements by number).
fn slot<'a>(tree: &'a mut Value, path: &str) -> Result<&'a mut Value, String> {
    let mut at = tree;
    let mut walked = String::new();
    for seg in path.split('.') {
        let here = if walked.is_empty() {
            "the configuration".to_owned()
        } else {
            format!("'{walked}'")
        };
        at = match at {
            Value::Object(map) => {
                let known: Vec<String> = map.keys().cloned().collect();
                map.get_mut(seg).ok_or_else(|| {
                    format!("{here} has no '{seg}' (it has: {})", known.join(", "))
                })?
            }
            Value::Array(items) => {
                let len = items.len();
                seg.parse::<usize>()
                    .ok()
                    .and_then(|i| items.get_mut(i))
                    .ok_or_else(|| {
                        format!("{here} is a list of {len}: '{seg}' is not an index into it")
                    })?
            }
            _ => return Err(format!("{here} is a single value: it has no '{seg}'")),
        };
        if !walked.is_empty() {
            walked.push('.');
        }
        walked.push_str(seg);
    }
    Ok(at)
}

/// A run's configurations as one tree: the controller's settings at the top, the plant's
/// under `plant`. Every field is there, unset options as null.
fn tree_of(plan: &RunPlan) -> Value {
    let mut tree = serde_json::to_value(&plan.controller).expect("configurations serialise");
    let plant = serde_json::to_value(&plan.plant).expect("configurations serialise");
    tree.as_object_mut()
        .expect("the controller configuration is a table")
        .insert("plant".into(), plant);
    tree
}

/// `plan` with `params` set, or why that is not a run. `Err(Ok(_))`: a value that does not
/// fit its setting (the file is wrong); `Err(Err(_))`: a valid setting that makes no valid run.
fn apply(
    plan: &RunPlan,
    axes: &[Axis],
    params: &[(String, Value)],
) -> Result<(ControllerConfig, EmulatorConfig), Result<String, String>> {
    let mut tree = tree_of(plan);
    for (axis, (_, value)) in axes.iter().zip(params) {
        for name in std::iter::once(&axis.name).chain(&axis.also) {
            *slot(&mut tree, name)
                .map_err(|e| Ok(format!("axis '{name}' names no configuration value: {e}")))? =
                value.clone();
        }
    }
    let plant = tree
        .as_object_mut()
        .and_then(|t| t.remove("plant"))
        .expect("the tree has its plant");
    let names = || {
        params
            .iter()
            .map(|p| p.0.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut cc: ControllerConfig = serde_json::from_value(tree)
        .map_err(|e| Ok(format!("axes {}: a value does not fit: {e}", names())))?;
    let mut p: EmulatorConfig = serde_json::from_value(plant)
        .map_err(|e| Ok(format!("axes {}: a value does not fit: {e}", names())))?;
    // The report times recovery from the disturbances as this point moved them.
    cc.disturbance_starts_s = crate::runs::scenario::disturbance_starts(&p.disturbances);
    cc.validate().map_err(|e| Err(e.to_string()))?;
    if axes
        .iter()
        .flat_map(|a| std::iter::once(&a.name).chain(&a.also))
        .any(|n| {
            MOTION
                .iter()
                .any(|m| n == m || n.starts_with(&format!("{m}.")))
        })
    {
        cc.check_motion()
            .map_err(|e| Err(format!("trajectory rejected by the kinematic guard: {e}")))?;
    }
    // What `hil run` derives, derived again from the values set.
    p.mode = cc.mode;
    p.period_ms = cc.period_ms;
    p.initial_angles_rad = cc.start_angles().map_err(|e| Err(e.to_string()))?;
    p.validate().map_err(|e| Err(format!("plant: {e}")))?;
    Ok((cc, p))
}

/// Refuse a campaign of more than [`MAX_RUNS`] runs (or one whose count overflows) before any
/// axis is expanded, naming the factors: everything after is sized from these counts.
fn check_size(axes: &[AxisFile], cases: usize, laws: usize, per_point: usize) -> Result<()> {
    let mut counts: Vec<u64> = vec![];
    let mut factors: Vec<String> = vec![];
    let mut samples = None;
    for a in axes {
        let (n, key) = match (&a.values, a.steps, a.samples) {
            (Some(v), _, _) => (v.len() as u64, "values"),
            (None, Some(n), _) => (n, "steps"),
            (None, None, Some(n)) if a.draw.is_some() => {
                // The random axes share their samples: they count once.
                if samples.replace(n).is_some() {
                    continue;
                }
                (n, "samples")
            }
            _ => continue,
        };
        counts.push(n);
        factors.push(format!("{key} = {n} of axis '{}'", a.name));
    }
    counts.push(per_point as u64);
    factors.push(format!("{cases} case(s) x {laws} law(s)"));
    let total = counts.iter().try_fold(1u64, |t, &n| t.checked_mul(n));
    match total {
        Some(t) if t <= MAX_RUNS => Ok(()),
        Some(t) => bail!(
            "the campaign has {t} runs ({}), above the limit of {MAX_RUNS}",
            factors.join(" x ")
        ),
        None => bail!(
            "the campaign has more than 2^64 runs ({}), above the limit of {MAX_RUNS}",
            factors.join(" x ")
        ),
    }
}

/// Read and resolve a campaign file; every error is one line (bad input).
pub fn load(path: &Path) -> Result<Campaign> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow!("cannot read campaign {}: {e}", path.display()))?;
    let file: CampaignFile = toml::from_str(&text).map_err(|e| {
        let line = e
            .span()
            .map(|s| crate::runs::scenario::toml_error_line(&text, s.start, e.message()));
        anyhow!(
            "bad campaign {}{}: {}",
            path.display(),
            line.map_or(String::new(), |l| format!(" line {l}")),
            e.message()
        )
    })?;
    let name = file
        .name
        .clone()
        .or_else(|| path.file_stem().map(|s| s.to_string_lossy().into_owned()))
        .unwrap_or_else(|| "campaign".into());
    if !(file.t0_s.is_finite() && file.t0_s >= 0.0) {
        bail!("t0_s must be zero or positive, got {}", file.t0_s);
    }
    // A scenario file is relative to the campaign file; a built-in name is itself.
    let scenario_arg = if scenario::BUILTIN.iter().any(|b| b.name == file.scenario) {
        file.scenario.clone()
    } else {
        let p = PathBuf::from(&file.scenario);
        let p = if p.is_absolute() {
            p
        } else {
            path.parent().unwrap_or(Path::new(".")).join(p)
        };
        p.to_string_lossy().into_owned()
    };
    let (daq, daq_arg) =
        scenario::daq_beside(file.daq.as_deref(), path.parent().unwrap_or(Path::new(".")))?;
    let overrides = Overrides {
        laws: file.laws.clone(),
        duration_s: file.duration_s,
        mode: Some(controller::config::Mode::Lockstep),
        ..Overrides::default()
    };
    let sc = scenario::load(&scenario_arg, &overrides)?;
    let mut cases: Vec<String> = vec![];
    for r in &sc.runs {
        if !cases.contains(&r.case) {
            cases.push(r.case.clone());
        }
    }
    let laws = sc.source.laws.clone();
    let mut base = sc.runs;
    if let Some(wanted) = &file.cases {
        if wanted.is_empty() {
            bail!("cases is empty");
        }
        for c in wanted {
            if !cases.contains(c) {
                bail!(
                    "case '{c}' is not in scenario {} (it has: {})",
                    sc.name,
                    cases.join(", ")
                );
            }
        }
        base.retain(|r| wanted.contains(&r.case));
        base.sort_by_key(|r| wanted.iter().position(|c| *c == r.case));
        cases = wanted.clone();
    }
    check_size(&file.axes, cases.len(), laws.len(), base.len())?;
    let mut axes: Vec<Axis> = vec![];
    for a in file.axes {
        let axis = a.resolve()?;
        let names = |a: &Axis| -> Vec<String> {
            std::iter::once(a.name.clone())
                .chain(a.also.iter().cloned())
                .collect()
        };
        for n in names(&axis) {
            if axes.iter().any(|b| names(b).contains(&n)) {
                bail!("axis '{n}' is given twice");
            }
            if let Some((_, instead)) = DERIVED
                .iter()
                .find(|(d, _)| n == *d || n.starts_with(&format!("{d}.")))
            {
                bail!("axis '{n}' cannot be varied: a run derives it from {instead}");
            }
        }
        axes.push(axis);
    }
    let mut samples = None;
    for a in &axes {
        if let AxisKind::Random { samples: n, .. } = a.kind {
            match samples {
                None => samples = Some((n, a.name.clone())),
                Some((m, ref first)) if m != n => bail!(
                    "random axes share their samples: '{first}' has {m}, '{}' has {n}",
                    a.name
                ),
                _ => {}
            }
        }
    }
    let grid_sizes: Vec<u64> = axes
        .iter()
        .map(|a| match &a.kind {
            AxisKind::Grid { values } => values.len() as u64,
            AxisKind::Random { .. } => 1,
        })
        .collect();
    let samples_n = samples.as_ref().map_or(1, |s| s.0);
    let campaign = Campaign {
        name,
        text,
        t0_s: file.t0_s,
        keep_logs: file.keep_logs,
        daq,
        daq_arg,
        axes,
        laws,
        cases,
        base,
        grid_sizes,
        samples: samples_n,
    };
    // Every axis must name a value of every run, and each of a grid's values must fit it
    // (the first point, with one grid value changed at a time).
    let first = campaign.params(0);
    let mut checks = vec![first.clone()];
    for (i, axis) in campaign.axes.iter().enumerate() {
        if let AxisKind::Grid { values } = &axis.kind {
            for v in values.iter().skip(1) {
                let mut p = first.clone();
                p[i].1 = v.clone();
                checks.push(p);
            }
        }
    }
    for params in &checks {
        for plan in &campaign.base {
            if let Err(Ok(e)) = apply(plan, &campaign.axes, params) {
                bail!("case '{}': {e}", plan.case);
            }
        }
    }
    // The metrics after t0 need cycles after it.
    if let Some(plan) = campaign
        .base
        .iter()
        .find(|p| campaign.t0_s >= p.controller.duration_s)
    {
        bail!(
            "t0_s = {} s is not before the end of case '{}' ({} s): nothing would be measured after it",
            campaign.t0_s,
            plan.case,
            plan.controller.duration_s
        );
    }
    Ok(campaign)
}

impl Campaign {
    pub fn n_points(&self) -> u64 {
        self.grid_sizes.iter().product::<u64>() * self.samples
    }

    /// Runs per point: cases × laws.
    fn per_point(&self) -> u64 {
        self.base.len() as u64
    }

    pub fn total(&self) -> u64 {
        self.n_points() * self.per_point()
    }

    /// Every axis's value at `point`.
    pub fn params(&self, point: u64) -> Vec<(String, Value)> {
        let k = point % self.samples;
        let mut rest = point / self.samples;
        let mut idx = vec![0; self.axes.len()];
        for i in (0..self.axes.len()).rev() {
            idx[i] = rest % self.grid_sizes[i];
            rest /= self.grid_sizes[i];
        }
        self.axes
            .iter()
            .zip(idx)
            .map(|(a, i)| {
                let v = match &a.kind {
                    AxisKind::Grid { values } => values[i as usize].clone(),
                    AxisKind::Random { .. } => Value::from(a.draw(k)),
                };
                (a.name.clone(), v)
            })
            .collect()
    }

    /// Run `index` (below [`Self::total`]), rebuilt from the index alone.
    pub fn run(&self, index: u64) -> RunSpec {
        let point = index / self.per_point();
        let plan = &self.base[(index % self.per_point()) as usize];
        let params = self.params(point);
        RunSpec {
            index,
            point,
            law: plan.law,
            case: plan.case.clone(),
            plan: apply(plan, &self.axes, &params).map_err(|e| e.unwrap_or_else(|e| e)),
            params,
        }
    }

    /// What the manifest records of the campaign.
    pub fn manifest(&self) -> Value {
        let mut manifest = serde_json::json!({
            "name": self.name,
            "file": self.text,
            "axes": self.axes,
            "laws": self.laws.iter().map(|l| l.label()).collect::<Vec<_>>(),
            "cases": self.cases,
            "points": self.n_points(),
            "total_runs": self.total(),
            "t0_s": self.t0_s,
            "keep_logs": self.keep_logs,
            "base": self.base_record(),
        });
        // Native runs record nothing more: a campaign begun before there was a choice
        // resumes as the same campaign.
        if let Some(daq) = self.daq_record() {
            manifest["daq"] = daq;
        }
        manifest
    }

    /// The DAQ profile as the manifest records it, none for the native protocol: a CANopen
    /// plant's device map (a changed map shows up in it).
    pub fn daq_record(&self) -> Option<Value> {
        match &self.daq {
            DaqSelection::Native => None,
            DaqSelection::Canopen { map, .. } => {
                Some(serde_json::json!({ "profile": "canopen", "map": map }))
            }
            DaqSelection::Cia402 { map, .. } => {
                Some(serde_json::json!({ "profile": "cia402", "map": map }))
            }
        }
    }

    /// The base configuration of every case and law, as resolved before the axes: what a
    /// changed scenario file, device map or plant profile shows up in.
    pub fn base_record(&self) -> Value {
        Value::Array(
            self.base
                .iter()
                .map(|p| serde_json::json!({ "case": p.case, "law": p.law.label(), "config": tree_of(p) }))
                .collect(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn campaign(text: &str) -> Result<Campaign> {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.toml");
        std::fs::write(&p, text).unwrap();
        load(&p)
    }

    #[test]
    fn runs_are_the_product_of_grids_and_zipped_draws_with_cases_and_laws() {
        let c = campaign(
            r#"
scenario = "sim-4.1"
laws = ["smc", "hsf-smc"]
[[axes]]
name = "plant.axis1.km"
values = [1.2, 1.5, 1.8]
[[axes]]
name = "plant.axis2.tm"
draw = "uniform"
low = 0.02
high = 0.03
samples = 4
seed = 7
[[axes]]
name = "gains.hsf.c1"
draw = "normal"
mean = 6.5
sd = 1.0
low = 5.0
high = 8.0
samples = 4
"#,
        )
        .unwrap();
        // 3 grid values × 4 zipped samples, × 2 cases × 2 laws.
        assert_eq!(c.n_points(), 12);
        assert_eq!(c.total(), 48);
        let r = c.run((5 * 2 + 1) * 2 + 1);
        assert_eq!(
            (r.point, r.case.as_str(), r.law),
            (5, "case3", LawKind::HSF_SMC)
        );
        // Point 5 = grid value 1 (the slow axis), sample 1.
        assert_eq!(r.params[0].1, Value::from(1.5));
        let (cc, plant) = r.plan.unwrap();
        assert_eq!(plant.axis1.km, Some(1.5));
        assert_eq!(Some(cc.gains.hsf.c1), r.params[2].1.as_f64());
        // Sample 1 again at another grid point: the same draws.
        assert_eq!(c.params(9)[1..], c.params(5)[1..]);
        assert_ne!(c.params(4)[1], c.params(5)[1]);
        for p in 0..12 {
            let tm = c.params(p)[1].1.as_f64().unwrap();
            let c1 = c.params(p)[2].1.as_f64().unwrap();
            assert!((0.02..0.03).contains(&tm) && (5.0..=8.0).contains(&c1));
        }
    }

    #[test]
    fn bad_files_say_what_is_wrong() {
        let err = |t: &str| campaign(t).unwrap_err().to_string();
        assert!(err("scenario = \"case3\"\nbogus = 1\n").contains("unknown field `bogus`"));
        let e = err("scenario = \"case3\"\n[[axes]]\nname = \"plant.axis1.km\"\ndraw = \"uniform\"\nlow = 2.0\nhigh = 1.0\nsamples = 3\n");
        assert!(e.contains("low (2) must be below high (1)"), "{e}");
        let e = err("scenario = \"case3\"\n[[axes]]\nname = \"plant.axis1.km\"\ndraw = \"uniform\"\nlow = 1.0\nhigh = 2.0\nsamples = 0\n");
        assert!(e.contains("samples must be at least 1, got 0"), "{e}");
        let e = err("scenario = \"case3\"\n[[axes]]\nname = \"plant.axis1.kmm\"\nvalues = [1.0]\n");
        assert!(
            e.contains("axis 'plant.axis1.kmm' names no configuration value"),
            "{e}"
        );
        assert!(e.contains("'plant.axis1' has no 'kmm'"), "{e}");
        let e = err("scenario = \"case3\"\n[[axes]]\nname = \"plant.period_ms\"\nvalues = [2.0]\n");
        assert!(e.contains("derives it from period_ms"), "{e}");
    }

    #[test]
    fn the_case3_pulse_and_the_period_are_reachable() {
        let c = campaign(
            "scenario = \"case3\"\nlaws = [\"smc\"]\n[[axes]]\nname = \"plant.disturbances.0.volts\"\nvalues = [0.5]\n[[axes]]\nname = \"period_ms\"\nvalues = [2.0]\n",
        )
        .unwrap();
        let (cc, plant) = c.run(0).plan.unwrap();
        assert_eq!(cc.period_ms, 2.0);
        assert_eq!(
            plant.period_ms, 2.0,
            "the plant follows the controller's period"
        );
        assert!(matches!(
            plant.disturbances[0].disturbance,
            plant_emulator::disturbance::Disturbance::Impulse { volts, .. } if volts == 0.5
        ));
    }

    #[test]
    fn values_show_at_twelve_significant_digits_and_runs_keep_the_exact_value() {
        // The 6th of 7 steps from 0.765 to 3.06: 0.765 + 5 × 0.3825 = 2.6775 in decimals.
        let x = 0.765 + (3.06 - 0.765) * 5.0 / 6.0;
        assert_ne!(format!("{x}"), "2.6775", "the float is not 2.6775 exactly");
        assert_eq!(show(x), "2.6775");
        assert_eq!(show(1.0 / 3.0), "0.333333333333");
        assert_eq!(show_value(&Value::from(x)), "2.6775");
        assert_eq!(show_value(&Value::from(3)), "3");
        let c = campaign(
            "scenario = \"case3\"\nlaws = [\"smc\"]\n[[axes]]\nname = \"plant.axis1.km\"\nfrom = 0.765\nto = 3.06\nsteps = 7\n",
        )
        .unwrap();
        assert_eq!(
            c.params(5)[0].1.as_f64(),
            Some(x),
            "the run uses the value computed"
        );
    }

    #[test]
    fn counts_beyond_the_limit_name_their_key_and_value() {
        let err = |t: &str| campaign(t).unwrap_err().to_string();
        let e = err("scenario = \"case3\"\nlaws = [\"smc\"]\n[[axes]]\nname = \"plant.axis1.km\"\nfrom = 1.0\nto = 2.0\nsteps = 10000001\n");
        assert_eq!(
            e,
            "the campaign has 10000001 runs (steps = 10000001 of axis 'plant.axis1.km' x 1 case(s) x 1 law(s)), above the limit of 10000000"
        );
        // Exactly at the limit is fine: 10^7 draws of one case and law (not resolved here:
        // the count alone is checked).
        assert!(check_size(&[], 1, 1, MAX_RUNS as usize).is_ok());
        assert!(check_size(&[], 1, 1, MAX_RUNS as usize + 1).is_err());
    }

    #[test]
    fn the_configuration_hash_is_fnv1a_of_canonical_json_and_follows_every_setting() {
        // FNV-1a's published 64-bit test vector.
        assert_eq!(name_hash("a"), 0xaf63_dc4c_8601_ec8c);
        let mut text = String::new();
        canonical(
            &serde_json::json!({"b": [1, {"d": 2.5, "c": null}], "a": "x"}),
            &mut text,
        );
        assert_eq!(text, r#"{"a":"x","b":[1,{"c":null,"d":2.5}]}"#);
        let c = campaign("scenario = \"case3\"\nlaws = [\"smc\"]\n").unwrap();
        let (cc, plant) = c.run(0).plan.unwrap();
        let h = config_hash(&cc, &plant);
        assert!(h.starts_with("fnv1a64:") && h.len() == 8 + 16, "{h}");
        assert_eq!(config_hash(&cc.clone(), &plant.clone()), h);
        let mut other = plant.clone();
        other.axis1.tm = Some(0.03);
        assert_ne!(config_hash(&cc, &other), h);
    }

    #[test]
    fn differences_name_the_dotted_setting_and_both_values() {
        let a = serde_json::json!({"plant": {"axis1": {"tm": 0.0254, "km": 1.5}}, "period_ms": 1.0, "l": [1, 2]});
        let b = serde_json::json!({"plant": {"axis1": {"tm": 0.03, "km": 1.5}}, "period_ms": 1.0, "l": [1, 3], "new": true});
        assert_eq!(
            differences(&a, &b, 5),
            vec![
                "l.1 2 -> 3",
                "new (none) -> true",
                "plant.axis1.tm 0.0254 -> 0.03"
            ]
        );
        assert_eq!(differences(&a, &b, 1), vec!["l.1 2 -> 3", "and 2 more"]);
        assert!(differences(&a, &a, 5).is_empty());
    }
}
