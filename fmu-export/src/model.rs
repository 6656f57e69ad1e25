//! What an exported FMU computes, without FMI: a [`Model`] names its variables and steps, and a
//! [`Session`] keeps its values and the rules of the FMI state machine (parameters before
//! initialisation only, outputs never set, no step before initialisation nor after a failed
//! one). The C API in `ffi` only marshals to a session; tests drive one directly.

use crate::controller_model::ControllerModel;
use crate::plant_model::PlantModel;
use controller::config::ControllerConfig;
use plant_emulator::EmulatorConfig;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The file in an FMU's `resources/` that says which model it is and how it is configured.
pub const RESOURCE_FILE: &str = "pantograph.json";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Causality {
    /// Set before initialisation, fixed after.
    Parameter,
    Input,
    Output,
}

/// How an output changes: only at communication points (a sampled controller) or
/// continuously (a plant).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variability {
    Fixed,
    Discrete,
    Continuous,
}

/// One Float64 variable; its value reference is its index in [`Model::variables`].
#[derive(Debug, Clone, PartialEq)]
pub struct Variable {
    pub name: String,
    pub causality: Causality,
    pub variability: Variability,
    /// Its value before anything is set (inputs and parameters), or before the first step
    /// (outputs).
    pub start: f64,
    pub unit: Option<&'static str>,
    pub description: String,
}

impl Variable {
    pub fn new(name: impl Into<String>, causality: Causality, start: f64) -> Self {
        let variability = match causality {
            Causality::Parameter => Variability::Fixed,
            Causality::Input | Causality::Output => Variability::Continuous,
        };
        Self {
            name: name.into(),
            causality,
            variability,
            start,
            unit: None,
            description: String::new(),
        }
    }

    pub fn unit(mut self, unit: &'static str) -> Self {
        self.unit = Some(unit);
        self
    }

    pub fn discrete(mut self) -> Self {
        self.variability = Variability::Discrete;
        self
    }

    pub fn describe(mut self, text: impl Into<String>) -> Self {
        self.description = text.into();
        self
    }
}

/// The experiment the FMU suggests: its tools' defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Experiment {
    pub stop_s: f64,
    pub step_s: f64,
}

/// Why a call was refused or a step failed: one line, with the values.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ModelError {
    #[error("no Float64 variable has value reference {0}")]
    UnknownReference(u32),
    #[error("{0} is an output: it cannot be set")]
    SetOutput(String),
    #[error("{0} is a parameter: it is set before initialisation, not after")]
    ParameterAfterInit(String),
    #[error("{name} = {value}: {reason}")]
    BadValue {
        name: String,
        value: f64,
        reason: String,
    },
    #[error("{call} is not allowed {state}")]
    State {
        call: &'static str,
        state: &'static str,
    },
    #[error("{0}")]
    Config(String),
    /// The model stopped computing: every later step fails with the same line.
    #[error("{0}")]
    Stopped(String),
    #[error("{0}")]
    Step(String),
}

/// A model an FMU exports.
pub trait Model: Send {
    /// Its variables in value-reference order, with their start values.
    fn variables(&self) -> Vec<Variable>;
    /// The experiment tools should run by default.
    fn experiment(&self) -> Experiment;
    /// Whether a step may be of any length (a plant) or must be the model's own (a sampled
    /// controller).
    fn variable_step(&self) -> bool;
    /// Outputs whose value at the start follows from parameters, with those parameters
    /// (value references); every other output starts at its start value.
    fn calculated(&self) -> Vec<(usize, Vec<usize>)> {
        vec![]
    }
    /// While initialising: the calculated outputs' values from the parameters in `values`, so
    /// that a master reading them before the end of initialisation gets them right.
    fn initial_outputs(&self, _values: &mut [f64]) {}
    /// A line worth telling the importer once (the scenario has ended), taken.
    fn take_note(&mut self) -> Option<String> {
        None
    }
    /// Leave initialisation at `start_s`, the parameters and inputs as `values` hold them;
    /// the outputs' values at the start are written into `values`.
    fn initialise(&mut self, start_s: f64, values: &mut [f64]) -> Result<(), ModelError>;
    /// One communication step from `t` over `h`: inputs read from `values`, outputs written
    /// there.
    fn step(&mut self, t: f64, h: f64, values: &mut [f64]) -> Result<(), ModelError>;
}

/// What an exported FMU holds in its resources: the model and its whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "snake_case")]
pub enum Exported {
    /// The controller node of `controller`, reading the encoders of `plant`.
    Controller {
        controller: Box<ControllerConfig>,
        plant: Box<EmulatorConfig>,
    },
    /// The two servos of `plant`, behind its amplifiers.
    Plant { plant: Box<EmulatorConfig> },
}

/// Of a plant's configuration, what an exported model reads: no FMU of its own, no faults
/// (the wire inside an FMU loses nothing), no disturbances (an importer adds them at the
/// plant's inputs).
pub(crate) fn bare(plant: &EmulatorConfig) -> EmulatorConfig {
    let mut p = plant.clone();
    p.fmu = None;
    p.fmu_map = None;
    p.fmu_params.clear();
    p.faults = Default::default();
    p.disturbances.clear();
    p
}

impl Exported {
    /// The controller of `controller`, reading the encoders of `plant`.
    pub fn controller(controller: &ControllerConfig, plant: &EmulatorConfig) -> Self {
        Exported::Controller {
            controller: Box::new(controller.clone()),
            plant: Box::new(bare(plant)),
        }
    }

    /// The built-in servos of `plant`; refused when its plant is an FMU already.
    pub fn plant(plant: &EmulatorConfig) -> Result<Self, ModelError> {
        if let Some(fmu) = &plant.fmu {
            return Err(ModelError::Config(format!(
                "the scenario's plant is the FMU {}: only the built-in plant is exported",
                fmu.display()
            )));
        }
        Ok(Exported::Plant {
            plant: Box::new(bare(plant)),
        })
    }

    pub fn from_json(text: &str) -> Result<Self, ModelError> {
        serde_json::from_str(text).map_err(|e| ModelError::Config(format!("{RESOURCE_FILE}: {e}")))
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("configurations serialise")
    }

    /// The model, checked: its configuration must be one the harness would run.
    pub fn model(&self) -> Result<Box<dyn Model>, ModelError> {
        Ok(match self {
            Exported::Controller { controller, plant } => {
                Box::new(ControllerModel::new(controller, plant)?)
            }
            Exported::Plant { plant } => Box::new(PlantModel::new(plant)?),
        })
    }

    /// The FMU's GUID (FMI 2.0) and instantiation token (FMI 3.0): a digest of the
    /// configuration, so that an archive whose resources were swapped is refused.
    pub fn token(&self) -> String {
        let json = self.to_json();
        let a = fnv1a(json.as_bytes(), 0xcbf2_9ce4_8422_2325);
        let b = fnv1a(json.as_bytes(), 0x8422_2325_cbf2_9ce4);
        format!(
            "{{{:08x}-{:04x}-{:04x}-{:04x}-{:012x}}}",
            a >> 32,
            (a >> 16) & 0xffff,
            a & 0xffff,
            b >> 48,
            b & 0xffff_ffff_ffff
        )
    }
}

fn fnv1a(bytes: &[u8], seed: u64) -> u64 {
    bytes.iter().fold(seed, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Instantiated,
    Initialising,
    Stepping,
    Terminated,
}

/// One instance of a model and the FMI rules around it.
pub struct Session {
    model: Box<dyn Model>,
    variables: Vec<Variable>,
    values: Vec<f64>,
    phase: Phase,
    start_s: f64,
    /// The last communication point reached.
    time_s: f64,
    /// Why the model stopped, once it has: every later step says so again.
    failed: Option<ModelError>,
}

impl std::fmt::Debug for Session {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Session")
            .field("phase", &self.phase)
            .field("values", &self.values)
            .finish_non_exhaustive()
    }
}

impl Session {
    pub fn new(model: Box<dyn Model>) -> Self {
        let variables = model.variables();
        let values = variables.iter().map(|v| v.start).collect();
        Self {
            model,
            variables,
            values,
            phase: Phase::Instantiated,
            start_s: 0.0,
            time_s: 0.0,
            failed: None,
        }
    }

    pub fn variables(&self) -> &[Variable] {
        &self.variables
    }

    fn variable(&self, vr: u32) -> Result<&Variable, ModelError> {
        self.variables
            .get(vr as usize)
            .ok_or(ModelError::UnknownReference(vr))
    }

    /// The value reference of the time, FMI 3.0's independent variable: the one past the
    /// model's.
    pub fn time_reference(&self) -> u32 {
        self.variables.len() as u32
    }

    pub fn get(&self, vr: u32) -> Result<f64, ModelError> {
        if vr == self.time_reference() {
            return Ok(self.time_s);
        }
        self.variable(vr)?;
        Ok(self.values[vr as usize])
    }

    pub fn set(&mut self, vr: u32, value: f64) -> Result<(), ModelError> {
        if vr == self.time_reference() {
            return Err(ModelError::Config(
                "time is the independent variable: it is not set".into(),
            ));
        }
        let v = self.variable(vr)?;
        if self.phase == Phase::Terminated {
            return Err(ModelError::State {
                call: "setting a variable",
                state: "after termination",
            });
        }
        let parameter = v.causality == Causality::Parameter;
        match v.causality {
            Causality::Output => return Err(ModelError::SetOutput(v.name.clone())),
            Causality::Parameter
                if !matches!(self.phase, Phase::Instantiated | Phase::Initialising) =>
            {
                return Err(ModelError::ParameterAfterInit(v.name.clone()))
            }
            _ => {}
        }
        if !value.is_finite() {
            return Err(ModelError::BadValue {
                name: v.name.clone(),
                value,
                reason: "not a finite number".into(),
            });
        }
        self.values[vr as usize] = value;
        if parameter {
            self.model.initial_outputs(&mut self.values);
        }
        Ok(())
    }

    /// Whether the model stopped (a controller's safety stop): the importer is asked to end
    /// the simulation.
    pub fn stopped(&self) -> bool {
        matches!(self.failed, Some(ModelError::Stopped(_)))
    }

    /// A line the model has for the importer, once.
    pub fn take_note(&mut self) -> Option<String> {
        self.model.take_note()
    }

    /// FMI 3.0's fmi3EnterStepMode: without event mode an instance is in step mode from
    /// initialisation on, so this only checks that it is.
    pub fn in_step_mode(&self) -> Result<(), ModelError> {
        self.expect(Phase::Stepping, "entering step mode")
    }

    /// FMI 2.0's fmi2SetupExperiment, FMI 3.0's part of fmi3EnterInitializationMode.
    pub fn setup(&mut self, start_s: f64) -> Result<(), ModelError> {
        self.expect(Phase::Instantiated, "setting up the experiment")?;
        self.start_s = start_s;
        self.time_s = start_s;
        Ok(())
    }

    pub fn enter_initialisation(&mut self) -> Result<(), ModelError> {
        self.expect(Phase::Instantiated, "entering initialisation")?;
        self.phase = Phase::Initialising;
        Ok(())
    }

    pub fn exit_initialisation(&mut self) -> Result<(), ModelError> {
        self.expect(Phase::Initialising, "leaving initialisation")?;
        let start = self.start_s;
        self.model.initialise(start, &mut self.values)?;
        self.phase = Phase::Stepping;
        Ok(())
    }

    pub fn step(&mut self, t: f64, h: f64) -> Result<(), ModelError> {
        self.expect(Phase::Stepping, "a step")?;
        if let Some(e) = &self.failed {
            return Err(e.clone());
        }
        self.model.step(t, h, &mut self.values).inspect_err(|e| {
            if matches!(e, ModelError::Stopped(_)) {
                self.failed = Some(e.clone());
            }
        })?;
        self.time_s = t + h;
        Ok(())
    }

    pub fn terminate(&mut self) -> Result<(), ModelError> {
        self.expect(Phase::Stepping, "terminating")?;
        self.phase = Phase::Terminated;
        Ok(())
    }

    fn expect(&self, phase: Phase, call: &'static str) -> Result<(), ModelError> {
        if self.phase == phase {
            return Ok(());
        }
        let state = match self.phase {
            Phase::Instantiated => "before initialisation",
            Phase::Initialising => "in initialisation mode",
            Phase::Stepping => "after initialisation",
            Phase::Terminated => "after termination",
        };
        Err(ModelError::State { call, state })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plant() -> Session {
        Exported::Plant {
            plant: Box::default(),
        }
        .model()
        .map(Session::new)
        .unwrap()
    }

    fn reference(s: &Session, name: &str) -> u32 {
        s.variables().iter().position(|v| v.name == name).unwrap() as u32
    }

    #[test]
    fn the_fmi_rules_hold_whatever_the_importer_calls() {
        let mut s = plant();
        let (u1, theta1, km1) = (
            reference(&s, "u1"),
            reference(&s, "theta1"),
            reference(&s, "km1"),
        );
        assert_eq!(
            s.step(0.0, 1e-3),
            Err(ModelError::State {
                call: "a step",
                state: "before initialisation"
            })
        );
        assert_eq!(
            s.set(theta1, 1.0),
            Err(ModelError::SetOutput("theta1".into()))
        );
        assert_eq!(s.set(99, 1.0), Err(ModelError::UnknownReference(99)));
        assert!(matches!(
            s.set(u1, f64::NAN),
            Err(ModelError::BadValue { .. })
        ));
        s.set(km1, 2.0).unwrap();
        s.setup(0.0).unwrap();
        s.enter_initialisation().unwrap();
        s.set(u1, 1.0).unwrap();
        s.exit_initialisation().unwrap();
        assert_eq!(
            s.set(km1, 3.0),
            Err(ModelError::ParameterAfterInit("km1".into()))
        );
        // Inputs may change between steps; the time is FMI 3.0's independent variable.
        s.step(0.0, 0.1).unwrap();
        assert_eq!(s.get(s.time_reference()), Ok(0.1));
        // Km 2, Tm 0.0254 and 1 V for 0.1 s from rest (pantograph-model.md §1):
        // θ − θ0 = Km·(t − Tm(1 − e^(−t/Tm))).
        let (km, tm, t) = (2.0, 0.0254, 0.1_f64);
        let moved = s.get(theta1).unwrap() - std::f64::consts::FRAC_PI_2;
        let expected = km * (t - tm * (1.0 - (-t / tm).exp()));
        assert!((moved - expected).abs() < 1e-12, "{moved} vs {expected}");
        // A step from elsewhere than where the plant is, or of no length, is refused.
        assert!(matches!(s.step(0.5, 0.1), Err(ModelError::Step(_))));
        assert!(matches!(s.step(0.1, 0.0), Err(ModelError::Step(_))));
        s.terminate().unwrap();
        assert!(s.step(0.1, 0.1).is_err());
    }

    #[test]
    fn a_token_is_a_digest_of_the_configuration() {
        let a = Exported::Plant {
            plant: Box::default(),
        };
        let mut cfg = EmulatorConfig::default();
        cfg.initial_angles_rad[0] += 1e-9;
        let b = Exported::Plant {
            plant: Box::new(cfg),
        };
        assert_ne!(a.token(), b.token());
        assert_eq!(a.token().len(), 38, "{}", a.token());
        // An instance computes the token from the resources the archive holds: the JSON read
        // back must give the token written into the description.
        let back = Exported::from_json(&b.to_json()).unwrap();
        assert_eq!(back.token(), b.token());
        assert_eq!(back, b);
    }
}
