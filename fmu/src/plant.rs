//! An FMU as the plant behind the DAQ: its two inputs take the amplifiers' outputs (after the
//! emulator's gain and saturation) plus the scenario's input disturbances, its two outputs
//! are the shaft angles the encoders quantise. The watchdog, faults and the truth log work as
//! with the built-in plant; the truth log records the FMU's outputs. The FMU's own friction
//! and stops are its business: the emulator's (`coulomb_v`, `stops_rad`) do not apply.
//!
//! A map TOML names what differs from the defaults:
//!
//! ```toml
//! inputs = ["u1", "u2"]          # volts into each servo
//! outputs = ["theta1", "theta2"] # shaft angles, rad
//! speeds = ["omega1", "omega2"]  # optional: found by these names when present
//! step_ms = 0.1                  # the communication step; default the emulator's sub-step
//! preload = ["/usr/lib/x86_64-linux-gnu/libpython3.11.so.1.0"]  # libraries to load first
//! [parameters]                   # set before initialisation
//! km = 1.75
//! ```

use crate::{Causality, Fmu, FmuError, Instance};
use plant_emulator::config::EmulatorConfig;
use plant_emulator::disturbance::{total, Disturbance};
use plant_emulator::plant::{Advanced, EncoderReading, Plant, PlantTruth};
use plant_emulator::servo::AxisParams;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// How an FMU's variables stand for the plant's.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FmuMap {
    pub inputs: [String; 2],
    pub outputs: [String; 2],
    /// Shaft speeds, rad/s, for the truth log; by default `omega1`/`omega2` when the FMU has
    /// both.
    pub speeds: Option<[String; 2]>,
    pub step_ms: Option<f64>,
    pub preload: Vec<PathBuf>,
    pub parameters: BTreeMap<String, f64>,
}

impl Default for FmuMap {
    fn default() -> Self {
        Self {
            inputs: ["u1".into(), "u2".into()],
            outputs: ["theta1".into(), "theta2".into()],
            speeds: None,
            step_ms: None,
            preload: vec![],
            parameters: BTreeMap::new(),
        }
    }
}

impl FmuMap {
    pub fn from_toml(text: &str) -> Result<Self, FmuError> {
        let map: Self = toml::from_str(text).map_err(|e| FmuError::Map(e.message().into()))?;
        if let Some(s) = map.step_ms {
            if !(s.is_finite() && s > 0.0) {
                return Err(FmuError::Map(format!("step_ms = {s}: must be positive")));
            }
        }
        Ok(map)
    }

    pub fn read(path: &Path) -> Result<Self, FmuError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| FmuError::Map(format!("cannot read {}: {e}", path.display())))?;
        Self::from_toml(&text)
    }
}

/// The two servos as an FMU computes them.
#[derive(Debug)]
pub struct FmuPlant {
    /// Before `fmu`: fields drop in order, and the instance is freed before the unpacked
    /// files it may still use are removed.
    instance: Instance,
    fmu: Arc<Fmu>,
    inputs: [u32; 2],
    outputs: [u32; 2],
    speeds: Option<[u32; 2]>,
    axes: [AxisParams; 2],
    /// The input disturbances of the scenario, added at the FMU's inputs after the
    /// amplifier, as the built-in plant adds them.
    disturbances: [Vec<Disturbance>; 2],
    disturbance: [f64; 2],
    step_ns: u64,
    variable_step: bool,
    /// The FMU's time, and the span not yet stepped (an FMU of a fixed step), ns: integers,
    /// so that sub-steps add up to a communication step exactly.
    time_ns: u64,
    owed_ns: u64,
    /// The outputs at power-up: the encoders count from there.
    theta0: [f64; 2],
    theta: [f64; 2],
    omega: [f64; 2],
    applied: [f64; 2],
    initial_angles_rad: [f64; 2],
    /// The first call the FMU failed: it is stepped no more.
    failed: Option<String>,
}

impl FmuPlant {
    /// The FMU of `fmu` as configured by `map`, behind the amplifiers and encoders of `cfg`:
    /// every mapped variable checked, the parameters set, initialised at t = 0.
    pub fn new(fmu: Arc<Fmu>, map: &FmuMap, cfg: &EmulatorConfig) -> Result<Self, FmuError> {
        for lib in &map.preload {
            crate::preload(lib)?;
        }
        let vr = |name: &str, c: &[Causality]| fmu.real(name, c).map(|v| v.value_reference);
        let inputs = [
            vr(&map.inputs[0], &[Causality::Input])?,
            vr(&map.inputs[1], &[Causality::Input])?,
        ];
        let outputs = [
            vr(&map.outputs[0], &[Causality::Output])?,
            vr(&map.outputs[1], &[Causality::Output])?,
        ];
        let speeds = match &map.speeds {
            Some([a, b]) => Some([vr(a, &[Causality::Output])?, vr(b, &[Causality::Output])?]),
            None => match (
                vr("omega1", &[Causality::Output]),
                vr("omega2", &[Causality::Output]),
            ) {
                (Ok(a), Ok(b)) => Some([a, b]),
                _ => None,
            },
        };
        let mut params = vec![];
        let mut values = map.parameters.clone();
        values.extend(cfg.fmu_params.clone());
        for (name, value) in &values {
            params.push((vr(name, &[Causality::Parameter])?, *value));
        }
        let axes = cfg
            .axes()
            .map_err(|e| FmuError::Map(format!("the emulator's axes: {e}")))?;
        let cs = fmu
            .description()
            .co_simulation
            .clone()
            .expect("checked on open");
        let mut instance = fmu.instantiate("pantograph-plant")?;
        let (refs, values): (Vec<u32>, Vec<f64>) = params.into_iter().unzip();
        if !refs.is_empty() {
            instance.set_real(&refs, &values)?;
        }
        instance.set_real(&inputs, &[0.0, 0.0])?;
        instance.initialise(0.0)?;
        let mut theta0 = [0.0; 2];
        instance.get_real(&outputs, &mut theta0)?;
        Ok(Self {
            fmu,
            instance,
            inputs,
            outputs,
            speeds,
            axes,
            disturbances: [cfg.disturbances_of(0), cfg.disturbances_of(1)],
            disturbance: [0.0; 2],
            step_ns: (map.step_ms.unwrap_or(cfg.substep_ms) * 1e6)
                .round()
                .max(1.0) as u64,
            variable_step: cs.can_handle_variable_communication_step_size,
            time_ns: 0,
            owed_ns: 0,
            theta0,
            theta: theta0,
            omega: [0.0; 2],
            applied: [0.0; 2],
            initial_angles_rad: cfg.initial_angles_rad,
            failed: None,
        })
    }

    fn read_outputs(&mut self) -> Result<(), FmuError> {
        let mut theta = [0.0; 2];
        self.instance.get_real(&self.outputs, &mut theta)?;
        self.theta = theta;
        if let Some(vr) = self.speeds {
            let mut omega = [0.0; 2];
            self.instance.get_real(&vr, &mut omega)?;
            self.omega = omega;
        }
        Ok(())
    }

    /// Step the FMU over `dt_ns` with the inputs held: in communication steps of `step_ns`
    /// (an FMU of a fixed step carries a remainder to the next span).
    fn step(&mut self, dt_ns: u64) -> Result<(), FmuError> {
        self.owed_ns += dt_ns;
        while self.owed_ns > 0 {
            let piece = if self.owed_ns < self.step_ns {
                if !self.variable_step {
                    break;
                }
                self.owed_ns
            } else {
                self.step_ns
            };
            self.instance
                .do_step(self.time_ns as f64 / 1e9, piece as f64 / 1e9)?;
            self.time_ns += piece;
            self.owed_ns -= piece;
        }
        self.read_outputs()
    }

    /// Advance from `from_ns`, or say why not: an FMU that fails a step stops the emulator.
    pub fn try_advance(
        &mut self,
        from_ns: u64,
        dt_ns: u64,
        volts: [f64; 2],
    ) -> Result<Advanced, FmuError> {
        let mut saturated = false;
        let mut input = [0.0; 2];
        for i in 0..2 {
            let (applied, limited) = self.axes[i].amplify(volts[i]);
            saturated |= limited;
            self.applied[i] = applied;
            self.disturbance[i] = total(&self.disturbances[i], from_ns as f64 / 1e9);
            input[i] = self.applied[i] + self.disturbance[i];
        }
        self.instance.set_real(&self.inputs, &input)?;
        self.step(dt_ns)?;
        Ok(Advanced { saturated })
    }

    pub fn fmu(&self) -> &Fmu {
        &self.fmu
    }
}

impl Plant for FmuPlant {
    fn advance(&mut self, from_ns: u64, dt_ns: u64, volts: [f64; 2]) -> Advanced {
        if self.failed.is_some() {
            return Advanced::default();
        }
        match self.try_advance(from_ns, dt_ns, volts) {
            Ok(a) => a,
            // Told by `fault`: the emulator's loop stops with it.
            Err(e) => {
                self.failed = Some(format!(
                    "the plant FMU {} stopped at t = {:.4} s: {e}",
                    self.fmu.path().display(),
                    self.time_ns as f64 / 1e9
                ));
                Advanced::default()
            }
        }
    }

    fn fault(&self) -> Option<String> {
        self.failed.clone()
    }

    fn encoder_counts(&self) -> [EncoderReading; 2] {
        EncoderReading::of(&self.axes, [0, 1].map(|i| self.theta[i] - self.theta0[i]))
    }

    fn at_stop(&self) -> [bool; 2] {
        [false; 2]
    }

    fn truth(&self) -> PlantTruth {
        PlantTruth {
            theta_rad: [0, 1].map(|i| self.initial_angles_rad[i] + self.theta[i] - self.theta0[i]),
            omega_rad_s: self.omega,
            applied_v: self.applied,
            effective_v: [0, 1].map(|i| self.applied[i] + self.disturbance[i]),
            disturbance_v: self.disturbance,
            at_stop: [false; 2],
        }
    }

    fn describe(&self) -> String {
        format!(
            "FMU {} ({})",
            self.fmu.path().display(),
            self.fmu.description().model_name
        )
    }
}
