//! Scenarios of `hil run`: which cases, which laws, which plant. Built in for the paper, or a
//! TOML file (see `scenarios/` for examples).

use anyhow::{anyhow, bail, Result};
use controller::config::{ControllerConfig, ErrorAngle, Mode};
use controller::estimator::EstimatorConfig;
use controller::excitation::{Excitation, JointModel, Program};
use controller::laws::{Gains, LawKind};
use controller::scenario::{builtin, MotionFile};
use controller::trajectory::Trajectory;
use plant_emulator::config::{EmulatorConfig, ScheduledDisturbance};
use plant_emulator::disturbance::Disturbance;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One case of a scenario file: a paper case by name, or a motion of its own.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaseFile {
    pub name: String,
    pub trajectory: Option<Trajectory>,
    pub waypoints_csv: Option<String>,
    pub duration_s: Option<f64>,
    pub start_in: Option<[f64; 2]>,
    /// Plant input disturbances of this case (case3 brings its pulse by itself).
    #[serde(default)]
    pub disturbances: Vec<ScheduledDisturbance>,
    /// Open-loop excitation programs of this case (identification), [cases.excitation].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub excitation: Option<Excitation>,
}

/// A scenario file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    pub name: Option<String>,
    /// Laws to compare, run one after the other on every case.
    #[serde(default = "default_laws")]
    pub laws: Vec<LawKind>,
    /// table1 or table2.
    pub params: Option<String>,
    /// Gain overrides by dotted name (`"hsf.c1" = 10`).
    #[serde(default)]
    pub gains: BTreeMap<String, f64>,
    pub mode: Option<Mode>,
    pub period_ms: Option<f64>,
    /// Overrides every case's duration.
    pub duration_s: Option<f64>,
    pub estimator: Option<EstimatorConfig>,
    /// The angle the tracking error is taken from: "measured" (the encoder counts, the
    /// default) or "estimated" (the speed estimator's filtered angle).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error_angle: Option<ErrorAngle>,
    pub max_voltage: Option<f64>,
    /// The controller's supervisor limits ([safety] table).
    pub safety: Option<controller::config::SafetyConfig>,
    /// What a live gain change may do ([live] table: max_step_factor, [live.bounds]).
    pub live: Option<controller::gain_change::LiveLimits>,
    pub cases: Vec<CaseFile>,
    /// Plant emulator settings (profile, [plant.axis1], [plant.faults], ...).
    #[serde(default)]
    pub plant: EmulatorConfig,
    /// The plant the controller's laws and observers assume, per joint (a measured rig, as
    /// `hil identify --profile-out` writes it); none: the gains' km and tm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<[JointModel; 2]>,
}

fn default_laws() -> Vec<LawKind> {
    PAPER_PAIR.to_vec()
}

/// One process pair to start: a case with a law.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunPlan {
    pub case: String,
    pub law: LawKind,
    pub controller: ControllerConfig,
    pub plant: EmulatorConfig,
}

/// A resolved scenario.
#[derive(Debug, Clone, Serialize)]
pub struct Scenario {
    pub name: String,
    pub source: ScenarioFile,
    pub runs: Vec<RunPlan>,
}

/// The paper's comparison, every scenario's default: HSF-SMC against SMC.
const PAPER_PAIR: &[LawKind] = &[LawKind::HSF_SMC, LawKind::SMC];
/// The paper's §4 studies: SMC, HSF-SMC and the power-rate law standing for its ASMC.
const STUDY: &[LawKind] = &[LawKind::SMC, LawKind::HSF_SMC, LawKind::POWER_RATE];

/// A built-in scenario: one of the paper's cases or studies.
#[derive(Debug)]
pub struct Builtin {
    pub name: &'static str,
    /// What it runs, laws and gains aside.
    what: &'static str,
    cases: &'static [&'static str],
    laws: &'static [LawKind],
    params: &'static str,
    note: &'static str,
}

impl Builtin {
    /// One line: what it runs, its laws by label, its gains.
    pub fn description(&self) -> String {
        let laws: Vec<&str> = self.laws.iter().map(|l| l.label()).collect();
        format!(
            "{}: {}, {} gains{}",
            self.what,
            laws.join(" vs "),
            self.params,
            self.note
        )
    }
}

pub const BUILTIN: &[Builtin] = &[
    Builtin {
        name: "case1",
        what: "the paper's case 1 (single sine)",
        cases: &["case1"],
        laws: PAPER_PAIR,
        params: "table1",
        note: "",
    },
    Builtin {
        name: "case2",
        what: "the paper's case 2 (dual sine; the default)",
        cases: &["case2"],
        laws: PAPER_PAIR,
        params: "table1",
        note: "",
    },
    Builtin {
        name: "case3",
        what: "case 2 with the 0.2 V input pulse at 4.0-4.1 s",
        cases: &["case3"],
        laws: PAPER_PAIR,
        params: "table1",
        note: "",
    },
    Builtin {
        name: "sim-4.1",
        what: "the paper's §4.1 study, cases 2 and 3",
        cases: &["case2", "case3"],
        laws: STUDY,
        params: "table1",
        note: "",
    },
    Builtin {
        name: "sim-4.2",
        what: "the paper's §4.2 study, cases 2 and 3",
        cases: &["case2", "case3"],
        laws: STUDY,
        params: "table2",
        note: " (its SMC K = 0.14 is kept as printed)",
    },
    Builtin {
        name: "ident-step",
        what: "bump test of 0.6, 1.2 and 2.5 V on axis 1, then on axis 2, the other axis held",
        cases: &["bumps-axis1", "bumps-axis2"],
        laws: HOLD,
        params: "table1",
        note: "; for hil identify",
    },
    Builtin {
        name: "ident-chirp",
        what: "2 V log chirp 0.5-40 Hz over 10 s on axis 1, then on axis 2, the other axis held",
        cases: &["chirp-axis1", "chirp-axis2"],
        laws: HOLD,
        params: "table1",
        note: "; for hil identify",
    },
];

/// The law that holds the axis an identification case does not excite.
const HOLD: &[LawKind] = &[LawKind::HSF_SMC];

/// The excitation cases of the built-in identification scenarios: `KIND-axisN` runs KIND's
/// program on axis N while the run's law holds the other at the start pose (a held path).
fn excitation_case(name: &str) -> Option<CaseFile> {
    let (kind, axis) = name.rsplit_once("-axis")?;
    let program = match kind {
        // Each hold lasts 5 time constants of a rig's Tm (0.048 s at most); 2.5 V for 0.25 s
        // moves a nominal shaft 1.53·2.5·0.25 = 0.96 rad, inside the ±1.5 rad soft limits.
        "bumps" => Program::Bumps {
            levels_v: vec![0.6, 1.2, 2.5],
            hold_s: 0.25,
            rest_s: 0.25,
        },
        "chirp" => Program::Chirp {
            amplitude_v: 2.0,
            f0_hz: 0.5,
            f1_hz: 40.0,
            duration_s: 10.0,
        },
        _ => return None,
    };
    let mut excitation = Excitation::default();
    match axis {
        "1" => excitation.axis1 = Some(program),
        "2" => excitation.axis2 = Some(program),
        _ => return None,
    }
    let start = [5.0, 5.0];
    Some(CaseFile {
        name: name.into(),
        trajectory: Some(Trajectory::Line {
            from_in: start,
            to_in: start,
            duration_s: 1.0,
        }),
        waypoints_csv: None,
        // Half a second at rest after the program: the shaft coasts to a stop.
        duration_s: Some(excitation.end_s() + 0.5),
        start_in: Some(start),
        disturbances: vec![],
        excitation: Some(excitation),
    })
}

fn builtin_file(name: &str) -> Option<ScenarioFile> {
    let b = BUILTIN.iter().find(|b| b.name == name)?;
    let case = |n: &&str| {
        excitation_case(n).unwrap_or_else(|| CaseFile {
            name: (*n).into(),
            trajectory: None,
            waypoints_csv: None,
            duration_s: None,
            start_in: None,
            disturbances: vec![],
            excitation: None,
        })
    };
    Some(ScenarioFile {
        name: Some(name.into()),
        laws: b.laws.to_vec(),
        params: Some(b.params.into()),
        gains: BTreeMap::new(),
        mode: None,
        period_ms: None,
        duration_s: None,
        estimator: None,
        error_angle: None,
        max_voltage: None,
        safety: None,
        live: None,
        cases: b.cases.iter().map(case).collect(),
        plant: EmulatorConfig::default(),
        model: None,
    })
}

/// What `hil run` overrides of a scenario from its command line.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides {
    pub laws: Option<Vec<LawKind>>,
    pub duration_s: Option<f64>,
    pub mode: Option<Mode>,
    pub error_angle: Option<ErrorAngle>,
    /// A plant profile (`hil identify --profile-out`) whose [plant] replaces the scenario's
    /// plant axes: the emulator becomes the measured rig's twin.
    pub plant_profile: Option<PlantProfile>,
    /// A plant profile whose `model` the controller is told.
    pub model_profile: Option<PlantProfile>,
}

impl Overrides {
    fn apply(&self, file: &mut ScenarioFile) {
        if let Some(l) = &self.laws {
            file.laws.clone_from(l);
        }
        file.duration_s = self.duration_s.or(file.duration_s);
        file.mode = self.mode.or(file.mode);
        file.error_angle = self.error_angle.or(file.error_angle);
        if let Some(p) = &self.plant_profile {
            file.plant.profile.clone_from(&p.plant.profile);
            file.plant.axis1 = p.plant.axis1.clone();
            file.plant.axis2 = p.plant.axis2.clone();
        }
        if let Some(p) = &self.model_profile {
            file.model = p.model;
        }
    }
}

/// A measured plant as `hil identify --profile-out` writes it: the emulator's profile and axes
/// ([plant], [plant.axis1], [plant.axis2], as in a scenario file) and the controller's model
/// of each joint (`model`, as in a scenario file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantProfile {
    pub model: Option<[JointModel; 2]>,
    pub plant: ProfilePlant,
}

/// The [plant] table of a plant profile.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProfilePlant {
    pub profile: String,
    #[serde(default)]
    pub axis1: plant_emulator::config::AxisOverrides,
    #[serde(default)]
    pub axis2: plant_emulator::config::AxisOverrides,
}

impl PlantProfile {
    /// Read a profile file; one line naming the file and what is wrong.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow!("cannot read plant profile {}: {e}", path.display()))?;
        let p: PlantProfile = toml::from_str(&text)
            .map_err(|e| anyhow!("bad plant profile {}: {}", path.display(), e.message()))?;
        let cfg = EmulatorConfig {
            profile: p.plant.profile.clone(),
            axis1: p.plant.axis1.clone(),
            axis2: p.plant.axis2.clone(),
            ..EmulatorConfig::default()
        };
        cfg.validate()
            .map_err(|e| anyhow!("bad plant profile {}: {e}", path.display()))?;
        if let Some(m) = &p.model {
            for (j, jm) in m.iter().enumerate() {
                jm.validate(j)
                    .map_err(|e| anyhow!("bad plant profile {}: {e}", path.display()))?;
            }
        }
        Ok(p)
    }
}

/// A built-in name or a TOML file, with `overrides` applied before it is resolved (paths in a
/// file stay relative to the file).
pub fn load(name_or_file: &str, overrides: &Overrides) -> Result<Scenario> {
    let (mut file, path) = load_file(name_or_file, Path::new(""))?;
    overrides.apply(&mut file);
    resolve(file, &path)
}

/// A built-in scenario by name, or a scenario TOML file relative to `dir`, unresolved: with the
/// path its own relative paths are resolved against.
pub fn load_file(name_or_file: &str, dir: &Path) -> Result<(ScenarioFile, PathBuf)> {
    match builtin_file(name_or_file) {
        Some(f) => Ok((f, PathBuf::from("."))),
        None => {
            let path = dir.join(name_or_file);
            Ok((read_file(&path)?, path))
        }
    }
}

/// `file` with one value set by its dotted name (`plant.axis1.km`, `gains.hsf.c1`,
/// `period_ms`): set in the file's TOML form, then read back, so that a name no field has is
/// refused by the same checks as a scenario file.
pub fn with_value(file: &ScenarioFile, name: &str, value: toml::Value) -> Result<ScenarioFile> {
    let mut root = toml::Value::try_from(file).map_err(|e| anyhow!("cannot set {name}: {e}"))?;
    let (path, last) = match name.rsplit_once('.') {
        Some((p, l)) => (p.split('.').collect::<Vec<_>>(), l),
        None => (vec![], name),
    };
    // Gains are one table keyed by dotted names (`"hsf.c1" = 10`), not nested tables.
    let (path, last) = match path.first() {
        Some(&"gains") => (vec!["gains"], &name["gains.".len()..]),
        _ => (path, last),
    };
    let mut table = root.as_table_mut().expect("a scenario is a table");
    for seg in path {
        table = table
            .entry(seg)
            .or_insert_with(|| toml::Value::Table(Default::default()))
            .as_table_mut()
            .ok_or_else(|| anyhow!("cannot set {name}: {seg} is a value, not a table"))?;
    }
    table.insert(last.to_owned(), value);
    ScenarioFile::deserialize(root).map_err(|e| anyhow!("cannot set {name}: {}", e.message()))
}

/// A name that can only be meant as a file: a path with a directory, or a `.toml` name.
fn looks_like_a_file(path: &Path) -> bool {
    path.extension().is_some_and(|e| e == "toml") || path.components().count() > 1
}

/// The 1-based line of byte `offset` in `text`, for a TOML error's span; an unknown field is
/// looked for from there, as the span of a table read through a tagged enum or a flattened
/// struct is the whole table (its header), not the key.
pub fn toml_error_line(text: &str, offset: usize, message: &str) -> usize {
    let offset = offset.min(text.len());
    let line_of = |at: usize| text[..at].matches('\n').count() + 1;
    let key = message
        .strip_prefix("unknown field `")
        .and_then(|rest| rest.split_once('`'))
        .map(|(k, _)| k);
    if let Some(key) = key {
        let mut at = offset;
        for line in text[offset..].split_inclusive('\n') {
            let t = line.trim_start().trim_start_matches('"');
            if t.strip_prefix(key).is_some_and(|r| {
                r.trim_start_matches('"')
                    .trim_start()
                    .starts_with(['=', '.'])
            }) {
                return line_of(at);
            }
            at += line.len();
        }
    }
    line_of(offset)
}

/// A scenario file, named after itself when it has no name.
fn read_file(path: &Path) -> Result<ScenarioFile> {
    if !path.exists() {
        if looks_like_a_file(path) {
            bail!("no such scenario file: {}", path.display());
        }
        let names: Vec<&str> = BUILTIN.iter().map(|b| b.name).collect();
        bail!(
            "unknown scenario '{}': expected {} or a TOML file",
            path.display(),
            names.join(", ")
        );
    }
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow!("cannot read scenario {}: {e}", path.display()))?;
    let mut file: ScenarioFile = toml::from_str(&text).map_err(|e| {
        let line = e
            .span()
            .map(|s| toml_error_line(&text, s.start, e.message()));
        anyhow!(
            "bad scenario {}{}: {}",
            path.display(),
            line.map_or(String::new(), |l| format!(" line {l}")),
            e.message()
        )
    })?;
    if file.name.is_none() {
        file.name = path.file_stem().map(|s| s.to_string_lossy().into_owned());
    }
    Ok(file)
}

/// A scenario file resolved into its runs; `path` is what its relative paths are relative to.
pub fn resolve_file(file: ScenarioFile, path: &Path) -> Result<Scenario> {
    resolve(file, path)
}

/// When each joint's disturbances start (axis 1 is joint 1; no axis: both).
pub fn disturbance_starts(disturbances: &[ScheduledDisturbance]) -> [Vec<f64>; 2] {
    let mut starts = [vec![], vec![]];
    for d in disturbances {
        let t = match d.disturbance {
            Disturbance::Impulse { start_s, .. }
            | Disturbance::Step { start_s, .. }
            | Disturbance::Sine { start_s, .. } => start_s,
        };
        for (j, s) in starts.iter_mut().enumerate() {
            if d.axis.is_none_or(|a| usize::from(a) == j + 1) {
                s.push(t);
            }
        }
    }
    starts
}

fn resolve(file: ScenarioFile, path: &Path) -> Result<Scenario> {
    if file.laws.is_empty() {
        bail!("scenario has no laws");
    }
    if file.cases.is_empty() {
        bail!("scenario has no cases");
    }
    let params = file.params.clone().unwrap_or_else(|| "table1".into());
    let mut gains = Gains::preset(&params)
        .ok_or_else(|| anyhow!("unknown parameter set '{params}': expected table1 or table2"))?;
    for (k, v) in &file.gains {
        gains.set(k, *v).map_err(|e| anyhow!(e))?;
    }
    let mut runs = vec![];
    for c in &file.cases {
        let motion = match (builtin(&c.name), &c.trajectory, &c.waypoints_csv) {
            (Some(m), None, None) => m,
            _ => MotionFile {
                name: Some(c.name.clone()),
                trajectory: c.trajectory.clone(),
                waypoints_csv: c.waypoints_csv.clone(),
                duration_s: c.duration_s,
                start_in: c.start_in,
            }
            .resolve(path)
            .map_err(|e| anyhow!("case '{}': {e}", c.name))?,
        };
        let mut plant = file.plant.clone();
        plant.disturbances.extend(c.disturbances.iter().cloned());
        if c.name == "case3" && c.trajectory.is_none() {
            plant.disturbances.push(ScheduledDisturbance {
                axis: None,
                disturbance: Disturbance::PAPER_CASE3,
            });
        }
        for &law in &file.laws {
            let mut cc = ControllerConfig {
                law,
                params: params.clone(),
                gains,
                trajectory: motion.trajectory.clone(),
                scenario: c.name.clone(),
                duration_s: file
                    .duration_s
                    .or(c.duration_s)
                    .unwrap_or(motion.duration_s),
                start_in: c.start_in.unwrap_or(motion.start_in),
                ..ControllerConfig::default()
            };
            if let Some(m) = file.mode {
                cc.mode = m;
            }
            if let Some(p) = file.period_ms {
                cc.period_ms = p;
            }
            if let Some(e) = file.estimator {
                cc.estimator = e;
            }
            if let Some(v) = file.max_voltage {
                cc.max_voltage = v;
            }
            if let Some(s) = file.safety {
                cc.safety = s;
            }
            if let Some(l) = &file.live {
                cc.live = l.clone();
            }
            cc.model = file.model;
            if let Some(a) = file.error_angle {
                cc.error_angle = a;
            }
            cc.disturbance_starts_s = disturbance_starts(&plant.disturbances);
            if let Some(e) = &c.excitation {
                cc.excitation = e.clone();
            }
            cc.validate()
                .map_err(|e| anyhow!("case '{}', {}: {e}", c.name, law.label()))?;
            cc.check_motion().map_err(|e| {
                anyhow!(
                    "case '{}': trajectory rejected by the kinematic guard: {e}",
                    c.name
                )
            })?;
            let mut p = plant.clone();
            p.mode = cc.mode;
            p.period_ms = cc.period_ms;
            p.initial_angles_rad = cc.start_angles().map_err(|e| anyhow!(e))?;
            p.validate()
                .map_err(|e| anyhow!("case '{}': plant: {e}", c.name))?;
            runs.push(RunPlan {
                case: c.name.clone(),
                law,
                controller: cc,
                plant: p,
            });
        }
    }
    Ok(Scenario {
        name: file.name.clone().unwrap_or_else(|| "scenario".into()),
        source: file,
        runs,
    })
}

/// The `daq` of a campaign or tuning file, as `--daq` takes it, with a device map relative to
/// the file's directory `dir`: the selection, and the argument for processes started
/// elsewhere (the map's path made whole). None: the native protocol.
pub fn daq_beside(
    arg: Option<&str>,
    dir: &Path,
) -> anyhow::Result<(canopen::select::DaqSelection, Option<String>)> {
    let Some(arg) = arg else {
        return Ok((canopen::select::DaqSelection::Native, None));
    };
    let arg = match arg.split_once(':') {
        Some((profile, map)) => {
            let whole = std::path::absolute(dir.join(map))
                .map_err(|e| anyhow::anyhow!("daq: cannot resolve {map}: {e}"))?;
            format!("{profile}:{}", whole.display())
        }
        None => arg.to_owned(),
    };
    let daq =
        canopen::select::DaqSelection::parse(&arg).map_err(|e| anyhow::anyhow!("daq: {e}"))?;
    Ok((daq, Some(arg)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_resolve_to_the_paper_studies() {
        let s = load("sim-4.1", &Overrides::default()).unwrap();
        assert_eq!(s.runs.len(), 6);
        assert!(s
            .runs
            .iter()
            .filter(|r| r.case == "case3")
            .all(|r| r.plant.disturbances.len() == 1));
        assert!(s
            .runs
            .iter()
            .filter(|r| r.case == "case2")
            .all(|r| r.plant.disturbances.is_empty()));
        let s = load("sim-4.2", &Overrides::default()).unwrap();
        assert_eq!(s.runs[0].controller.gains.smc.k, 0.14);
        let d = load("case2", &Overrides::default()).unwrap();
        assert_eq!(
            d.runs.iter().map(|r| r.law).collect::<Vec<_>>(),
            vec![LawKind::HSF_SMC, LawKind::SMC]
        );
        assert!(load("case9", &Overrides::default())
            .unwrap_err()
            .to_string()
            .contains("unknown scenario 'case9'"));
    }

    #[test]
    fn builtin_descriptions_name_the_laws_they_run() {
        for b in BUILTIN {
            let s = load(b.name, &Overrides::default()).unwrap();
            let d = b.description();
            for r in &s.runs {
                assert!(d.contains(r.law.label()), "{}: {d}", b.name);
                assert!(d.contains(&r.controller.params), "{}: {d}", b.name);
            }
        }
        assert_eq!(
            BUILTIN[3].description(),
            "the paper's §4.1 study, cases 2 and 3: SMC vs HSF-SMC vs power-rate SMC, table1 gains"
        );
    }

    #[test]
    fn overrides_apply_in_memory_and_paths_stay_relative_to_the_file() {
        let file =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/waypoints-with-faults.toml");
        let file = file.to_str().unwrap();
        let plain = load(file, &Overrides::default()).unwrap();
        assert_eq!(plain.name, "waypoints-with-faults");
        assert_eq!(plain.runs.len(), 2, "hsf-smc and smc");
        let o = Overrides {
            laws: Some(vec![LawKind::SMC]),
            duration_s: Some(0.5),
            mode: Some(Mode::Realtime),
            ..Overrides::default()
        };
        let s = load(file, &o).unwrap();
        assert_eq!(s.name, "waypoints-with-faults");
        assert_eq!(s.runs.len(), 1);
        let run = &s.runs[0];
        assert_eq!(run.law, LawKind::SMC);
        assert_eq!(run.controller.duration_s, 0.5);
        assert_eq!(
            (run.controller.mode, run.plant.mode),
            (Mode::Realtime, Mode::Realtime)
        );
        // The waypoints came from the CSV beside the file, whatever the working directory.
        assert_eq!(
            run.controller.trajectory,
            plain.runs[0].controller.trajectory
        );
        assert_eq!(
            s.source.laws,
            vec![LawKind::SMC],
            "the stored scenario has the overrides"
        );
    }
}
