//! `hil tune`: the gains of a law, optimised within bounds for one objective taken over a set of
//! cases and plant variations, so that the tuning holds for the plants one may really have
//! rather than for one. Nelder–Mead (argmin) in a unit box, from a seeded starting simplex.

pub mod evaluate;

use crate::runs::scenario::{self, RunPlan, ScenarioFile};
use anyhow::{anyhow, bail, Context, Result};
use argmin::core::{CostFunction, Executor};
use argmin::solver::neldermead::NelderMead;
use controller::laws::LawKind;
use hil_analysis::metrics::RunMetrics;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// A tuning file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TuneFile {
    pub name: Option<String>,
    /// The base scenario: built in, or a scenario TOML relative to this file.
    pub scenario: String,
    /// The laws to tune, each on its own (default: the scenario's).
    pub laws: Option<Vec<LawKind>>,
    /// Overrides every case's duration, s.
    pub duration_s: Option<f64>,
    /// The objective leaves out t < t0_s (the start transient).
    #[serde(default)]
    pub t0_s: f64,
    #[serde(default)]
    pub seed: u64,
    /// Objective evaluations per law, the starting simplex included.
    #[serde(default = "default_evaluations")]
    pub max_evaluations: u64,
    /// Fresh simplexes at the best point so far, after the first one settles (within the same
    /// budget of evaluations).
    #[serde(default = "default_restarts")]
    pub restarts: u32,
    /// The gains to tune by their dotted names (`smc.k`), with their bounds.
    pub gains: BTreeMap<String, GainBounds>,
    #[serde(default)]
    pub objective: Objective,
    /// The DAQ's wire protocol the runs speak, as `--daq` takes it: native (default), canopen,
    /// or canopen:MAP.toml (relative to this file).
    pub daq: Option<String>,
    /// Plant variations by dotted name (`"plant.axis1.km" = 1.79`); the objective is their
    /// mean. None: the scenario's plant alone.
    #[serde(default)]
    pub variations: Vec<BTreeMap<String, toml::Value>>,
}

fn default_evaluations() -> u64 {
    150
}

fn default_restarts() -> u32 {
    2
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainBounds {
    pub low: f64,
    pub high: f64,
    /// Search in log scale (for gains spanning decades).
    #[serde(default)]
    pub log: bool,
}

/// Cost of one run: `rms`·√(RMS e1² + RMS e2²) after t0 (rad) + `tv_u`·(TV u1 + TV u2) (V/s),
/// or a penalty for a run that does not end well.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Objective {
    pub rms: f64,
    pub tv_u: f64,
    /// Added for a run that converges too late or never (either joint).
    pub not_converged: f64,
    /// The whole cost of a run that ends in a safety stop or an error.
    pub safety_stop: f64,
}

impl Default for Objective {
    fn default() -> Self {
        Self {
            rms: 1.0,
            tv_u: 0.0,
            not_converged: 0.1,
            safety_stop: 10.0,
        }
    }
}

/// How one run ended, as far as the objective is concerned (what a batch task reports back).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub enum RunEnd {
    Finished(Terms),
    /// A safety stop, with its reason.
    Stopped(String),
    /// The run could not be made (a configuration the gains made invalid): the tuning stops.
    Failed(String),
}

/// One run's share of the objective.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct Terms {
    pub rms_rad: f64,
    pub tv_u_per_s: f64,
    pub not_converged: u32,
    pub stopped: u32,
}

impl Terms {
    /// What the objective takes of a finished run's metrics after t0.
    pub fn of(m: &RunMetrics) -> Self {
        Terms {
            rms_rad: hil_analysis::metrics::combined_rms(m.joints.iter().map(|j| j.rms_rad)),
            tv_u_per_s: m.joints.iter().map(|j| j.tv_u_per_s).sum(),
            not_converged: u32::from(m.joints.iter().any(|j| !j.settled())),
            stopped: 0,
        }
    }
}

impl Objective {
    pub fn terms(end: &RunEnd) -> Terms {
        match end {
            RunEnd::Stopped(_) | RunEnd::Failed(_) => Terms {
                stopped: 1,
                ..Terms::default()
            },
            RunEnd::Finished(t) => *t,
        }
    }

    pub fn cost(&self, t: &Terms) -> f64 {
        if t.stopped > 0 {
            return self.safety_stop * f64::from(t.stopped);
        }
        self.rms * t.rms_rad
            + self.tv_u * t.tv_u_per_s
            + self.not_converged * f64::from(t.not_converged)
    }

    fn validate(&self) -> Result<()> {
        for (name, w) in [
            ("rms", self.rms),
            ("tv_u", self.tv_u),
            ("not_converged", self.not_converged),
            ("safety_stop", self.safety_stop),
        ] {
            if !(w.is_finite() && w >= 0.0) {
                bail!("objective.{name} must be zero or positive, got {w}");
            }
        }
        if self.rms == 0.0 && self.tv_u == 0.0 {
            bail!("the objective weighs nothing: set objective.rms or objective.tv_u above 0");
        }
        Ok(())
    }
}

/// Runs plans: in-process by default; the campaign executors plug in here.
pub trait Evaluator: Sync {
    /// Every plan's end, in order, t0 seconds left out of the metrics.
    fn run_all(&self, plans: &[RunPlan], t0: f64) -> Vec<RunEnd>;
}

fn gains_text(gains: &BTreeMap<String, f64>) -> String {
    gains
        .iter()
        .map(|(k, v)| format!("{k} = {v}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// One gain's place in the unit box the simplex moves in.
#[derive(Debug, Clone)]
struct GainAxis {
    name: String,
    bounds: GainBounds,
}

impl GainAxis {
    fn value(&self, x: f64) -> f64 {
        let (lo, hi) = (self.bounds.low, self.bounds.high);
        let x = x.clamp(0.0, 1.0);
        if self.bounds.log {
            (lo.ln() + x * (hi.ln() - lo.ln())).exp()
        } else {
            lo + x * (hi - lo)
        }
    }

    fn unit(&self, v: f64) -> f64 {
        let (lo, hi) = (self.bounds.low, self.bounds.high);
        let x = if self.bounds.log {
            (v.ln() - lo.ln()) / (hi.ln() - lo.ln())
        } else {
            (v - lo) / (hi - lo)
        };
        x.clamp(0.0, 1.0)
    }
}

/// A tuning, checked and resolved.
#[derive(Debug)]
pub struct Tuning {
    pub name: String,
    pub file: TuneFile,
    /// The DAQ profile of every run, and its `--daq` argument for batch nodes.
    pub daq: canopen::select::DaqSelection,
    pub daq_arg: Option<String>,
    base: ScenarioFile,
    base_path: PathBuf,
}

/// What one evaluation gave.
#[derive(Debug, Clone, Serialize)]
pub struct Point {
    pub gains: BTreeMap<String, f64>,
    pub objective: f64,
    /// Sums over the runs of the evaluation.
    pub rms_rad_mean: f64,
    pub tv_u_per_s_mean: f64,
    pub not_converged: u32,
    pub stopped: u32,
    pub runs: usize,
    /// Why the first stopped run stopped.
    pub first_stop: Option<String>,
}

/// The result of tuning one law.
#[derive(Debug, Clone, Serialize)]
pub struct LawResult {
    pub law: String,
    pub start: Point,
    pub best: Point,
    pub evaluations: u64,
}

impl Tuning {
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow!("cannot read tuning file {}: {e}", path.display()))?;
        let file: TuneFile = toml::from_str(&text).map_err(|e| {
            let line = e.span().map(|s| text[..s.start].lines().count().max(1));
            anyhow!(
                "bad tuning file {}{}: {}",
                path.display(),
                line.map_or(String::new(), |l| format!(" line {l}")),
                e.message()
            )
        })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let (daq, daq_arg) = scenario::daq_beside(file.daq.as_deref(), dir)?;
        let (mut base, base_path) = scenario::load_file(&file.scenario, dir)?;
        if let Some(laws) = &file.laws {
            base.laws.clone_from(laws);
        }
        base.duration_s = file.duration_s.or(base.duration_s);
        let name = file.name.clone().unwrap_or_else(|| {
            path.file_stem()
                .map_or("tuning".into(), |s| s.to_string_lossy().into_owned())
        });
        let t = Self {
            name,
            file,
            daq,
            daq_arg,
            base,
            base_path,
        };
        t.validate()?;
        Ok(t)
    }

    fn validate(&self) -> Result<()> {
        let f = &self.file;
        if !(f.t0_s.is_finite() && f.t0_s >= 0.0) {
            bail!("t0_s must be zero or positive, got {}", f.t0_s);
        }
        if f.gains.is_empty() {
            bail!("no gains to tune: add a [gains.\"<law>.<gain>\"] table with low and high");
        }
        for (name, b) in &f.gains {
            if controller::laws::Gains::TABLE1.get(name).is_none() {
                bail!("gains.\"{name}\" names no gain of any law");
            }
            if !(b.low.is_finite() && b.high.is_finite() && b.low < b.high) {
                bail!(
                    "gains.\"{name}\": bounds must be finite with low < high, got {} and {}",
                    b.low,
                    b.high
                );
            }
            if b.log && b.low <= 0.0 {
                bail!(
                    "gains.\"{name}\": a log-scale search needs low > 0, got {}",
                    b.low
                );
            }
        }
        if f.max_evaluations < 2 {
            bail!(
                "max_evaluations must be at least 2, got {}",
                f.max_evaluations
            );
        }
        f.objective.validate()?;
        for law in &self.base.laws {
            if self.axes(*law).is_empty() {
                bail!(
                    "law {} owns none of the gains to tune ({})",
                    law.label(),
                    f.gains.keys().cloned().collect::<Vec<_>>().join(", ")
                );
            }
        }
        // Every variation and the starting point must resolve before anything runs, and the
        // objective needs cycles after t0.
        for law in &self.base.laws {
            for p in self.plans(*law, &BTreeMap::new())? {
                if f.t0_s >= p.controller.duration_s {
                    bail!(
                        "t0_s = {} s is not before the end of case '{}' ({} s): nothing would be measured after it",
                        f.t0_s,
                        p.case,
                        p.controller.duration_s
                    );
                }
            }
        }
        Ok(())
    }

    pub fn laws(&self) -> &[LawKind] {
        &self.base.laws
    }

    /// The gains to tune that `law` owns.
    fn axes(&self, law: LawKind) -> Vec<GainAxis> {
        let owned = law.spec().gains;
        self.file
            .gains
            .iter()
            .filter(|(n, _)| owned.iter().any(|g| g.name == n.as_str()))
            .map(|(n, b)| GainAxis {
                name: n.clone(),
                bounds: *b,
            })
            .collect()
    }

    /// The scenario file of `law` with `gains` set.
    fn scenario_with(&self, law: LawKind, gains: &BTreeMap<String, f64>) -> ScenarioFile {
        let mut f = self.base.clone();
        f.laws = vec![law];
        f.gains.extend(gains.iter().map(|(k, v)| (k.clone(), *v)));
        f
    }

    /// Every run of one evaluation: the scenario's cases on each plant variation.
    fn plans(&self, law: LawKind, gains: &BTreeMap<String, f64>) -> Result<Vec<RunPlan>> {
        let file = self.scenario_with(law, gains);
        let variations: Vec<BTreeMap<String, toml::Value>> = if self.file.variations.is_empty() {
            vec![BTreeMap::new()]
        } else {
            self.file.variations.clone()
        };
        let mut plans = vec![];
        for (i, v) in variations.iter().enumerate() {
            let mut f = file.clone();
            for (name, value) in v {
                f = scenario::with_value(&f, name, value.clone())
                    .with_context(|| format!("variations[{i}]"))?;
            }
            plans.extend(scenario::resolve_file(f, &self.base_path)?.runs);
        }
        Ok(plans)
    }

    /// The starting gains: the scenario's, inside the bounds.
    fn start(&self, law: LawKind) -> Result<BTreeMap<String, f64>> {
        let resolved =
            scenario::resolve_file(self.scenario_with(law, &BTreeMap::new()), &self.base_path)?;
        let gains = resolved.runs[0].controller.gains;
        Ok(self
            .axes(law)
            .iter()
            .map(|a| {
                let v = gains.get(&a.name).expect("validated gain name");
                (a.name.clone(), v.clamp(a.bounds.low, a.bounds.high))
            })
            .collect())
    }

    /// Evaluate `gains` for `law`.
    fn evaluate(
        &self,
        law: LawKind,
        gains: &BTreeMap<String, f64>,
        runner: &dyn Evaluator,
    ) -> Result<Point> {
        let plans = self.plans(law, gains)?;
        let ends = runner.run_all(&plans, self.file.t0_s);
        if let Some((i, RunEnd::Failed(why))) = ends
            .iter()
            .enumerate()
            .find(|(_, e)| matches!(e, RunEnd::Failed(_)))
        {
            bail!("{}, case {}: {why}", gains_text(gains), plans[i].case);
        }
        let obj = &self.file.objective;
        let mut p = Point {
            gains: gains.clone(),
            objective: 0.0,
            rms_rad_mean: 0.0,
            tv_u_per_s_mean: 0.0,
            not_converged: 0,
            stopped: 0,
            runs: ends.len(),
            first_stop: None,
        };
        let n = ends.len() as f64;
        for e in &ends {
            if let (RunEnd::Stopped(why), None) = (e, &p.first_stop) {
                p.first_stop = Some(why.clone());
            }
            let t = Objective::terms(e);
            p.objective += obj.cost(&t) / n;
            p.rms_rad_mean += t.rms_rad / n;
            p.tv_u_per_s_mean += t.tv_u_per_s / n;
            p.not_converged += t.not_converged;
            p.stopped += t.stopped;
        }
        Ok(p)
    }

    /// Tune `law`; `progress` hears of every evaluation.
    pub fn tune(
        &self,
        law: LawKind,
        runner: &dyn Evaluator,
        progress: &dyn Fn(u64, &Point, &Point),
    ) -> Result<LawResult> {
        let axes = self.axes(law);
        let start_gains = self.start(law)?;
        let start = self.evaluate(law, &start_gains, runner)?;
        progress(1, &start, &start);
        let mut rng = ChaCha8Rng::seed_from_u64(self.file.seed);
        let mut problem = Problem {
            tuning: self,
            law,
            axes: &axes,
            runner,
            best: Mutex::new(start.clone()),
            evaluations: Mutex::new(1),
            seen: Mutex::new(HashMap::from([(
                start_gains.values().map(|v| v.to_bits()).collect(),
                start.objective,
            )])),
            progress,
        };
        // Nelder–Mead is local and its simplex collapses early on a rough cost: each restart
        // begins a fresh simplex, larger, at the best point so far.
        for restart in 0..=self.file.restarts {
            let best = problem.best.lock().expect("not poisoned").gains.clone();
            let x0: Vec<f64> = axes.iter().map(|a| a.unit(best[&a.name])).collect();
            // The start and one vertex per gain, a seeded step of 10–25 % of its range away
            // (twice that on a restart), towards the inside of the box.
            let scale = if restart == 0 { 1.0 } else { 2.0 };
            let mut simplex = vec![x0.clone()];
            for i in 0..axes.len() {
                let mut v = x0.clone();
                let step = scale * rng.random_range(0.10..0.25);
                v[i] = if v[i] + step <= 1.0 {
                    v[i] + step
                } else {
                    (v[i] - step).max(0.0)
                };
                simplex.push(v);
            }
            let solver = NelderMead::new(simplex)
                .with_sd_tolerance(1e-9)
                .map_err(|e| anyhow!("{e}"))?;
            // The simplex stops when its costs agree to 1e-9 or the budget is spent (checked
            // in the cost: an iteration costs one to n + 2 evaluations).
            problem = Executor::new(problem, solver)
                .configure(|s| s.max_iters(self.file.max_evaluations))
                .run()
                .map_err(|e| anyhow!("{e}"))?
                .problem
                .problem
                .expect("the executor gives its problem back");
            if *problem.evaluations.lock().expect("not poisoned") >= self.file.max_evaluations {
                break;
            }
        }
        let evaluations = *problem.evaluations.lock().expect("not poisoned");
        let best = problem.best.into_inner().expect("not poisoned");
        Ok(LawResult {
            law: law.label().into(),
            start,
            best,
            evaluations,
        })
    }

    /// The scenario file with the best gains of every tuned law, as TOML.
    pub fn tuned_scenario(&self, results: &[(LawKind, LawResult)]) -> Result<String> {
        let mut f = self.base.clone();
        f.name = Some(format!("{}-tuned", self.name));
        f.laws = results.iter().map(|(l, _)| *l).collect();
        for (_, r) in results {
            f.gains
                .extend(r.best.gains.iter().map(|(k, v)| (k.clone(), *v)));
        }
        let mut text = format!(
            "# Written by `hil tune` from {} ({} evaluations per law).\n",
            self.name, self.file.max_evaluations
        );
        text += &toml::to_string(&f).context("cannot write the tuned scenario")?;
        Ok(text)
    }
}

struct Problem<'a> {
    tuning: &'a Tuning,
    law: LawKind,
    axes: &'a [GainAxis],
    runner: &'a dyn Evaluator,
    best: Mutex<Point>,
    evaluations: Mutex<u64>,
    seen: Mutex<HashMap<Vec<u64>, f64>>,
    progress: &'a dyn Fn(u64, &Point, &Point),
}

impl CostFunction for Problem<'_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, x: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        let gains: BTreeMap<String, f64> = self
            .axes
            .iter()
            .zip(x)
            .map(|(a, &u)| (a.name.clone(), a.value(u)))
            .collect();
        // Outside the box the gains are clamped to it: a penalty keeps the simplex inside.
        let outside: f64 = x.iter().map(|u| (u - u.clamp(0.0, 1.0)).abs()).sum();
        // The simplex comes back to points it has seen (its start, after a shrink): the runs
        // are deterministic, so they are not run again.
        let key: Vec<u64> = gains.values().map(|v| v.to_bits()).collect();
        if let Some(seen) = self.seen.lock().expect("not poisoned").get(&key) {
            return Ok(seen * (1.0 + outside));
        }
        let n = {
            let mut n = self.evaluations.lock().expect("not poisoned");
            if *n >= self.tuning.file.max_evaluations {
                // The budget is spent: a flat cost lets the simplex shrink and stop.
                return Ok(self.best.lock().expect("not poisoned").objective);
            }
            *n += 1;
            *n
        };
        let p = self
            .tuning
            .evaluate(self.law, &gains, self.runner)
            .map_err(|e| argmin::core::Error::msg(e.to_string()))?;
        self.seen
            .lock()
            .expect("not poisoned")
            .insert(key, p.objective);
        let mut best = self.best.lock().expect("not poisoned");
        if p.objective < best.objective {
            *best = p.clone();
        }
        (self.progress)(n, &p, &best);
        Ok(p.objective * (1.0 + outside))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_axis_maps_the_unit_box_onto_its_bounds_and_back() {
        let lin = GainAxis {
            name: "smc.k".into(),
            bounds: GainBounds {
                low: 2.0,
                high: 12.0,
                log: false,
            },
        };
        assert_eq!(lin.value(0.5), 7.0);
        assert_eq!(lin.unit(4.5), 0.25);
        assert_eq!(lin.value(-1.0), 2.0, "outside the box it is clamped");
        let log = GainAxis {
            name: "smc.k".into(),
            bounds: GainBounds {
                low: 0.1,
                high: 1000.0,
                log: true,
            },
        };
        // Four decades: the middle of the box is their middle, 10.
        assert!((log.value(0.5) - 10.0).abs() < 1e-9);
        assert!((log.unit(1.0) - 0.25).abs() < 1e-12);
    }

    #[test]
    fn a_stopped_run_costs_its_penalty_and_nothing_else() {
        let o = Objective::default();
        let t = Objective::terms(&RunEnd::Stopped("hard stop".into()));
        assert_eq!(o.cost(&t), o.safety_stop);
    }
}
