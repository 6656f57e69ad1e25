//! The emulator's two SRV02 servos as an FMU: the same [`ServoPlant`], stepped as the DAQ
//! steps it (one exact step over the communication step where nothing nonlinear can act
//! within it, else the emulator's sub-steps). Its inputs are the motor voltages, after the
//! amplifier: an importer (this harness's `FmuPlant` among them) applies the amplifier's gain
//! and saturation and the input disturbances before them. Friction and the hard stops are
//! the servo's, and parameters.

use crate::model::{Causality, Experiment, Model, ModelError, Variable};
use plant_emulator::config::{AxisOverrides, EmulatorConfig};
use plant_emulator::plant::{Plant, ServoPlant};
use plant_emulator::servo::AxisParams;

const U: [usize; 2] = [0, 1];
const THETA: [usize; 2] = [2, 3];
const OMEGA: [usize; 2] = [4, 5];
/// Then, per axis, the parameters of [`PARAMS`] in that order.
const FIRST_PARAM: usize = 6;
const PARAMS: [(&str, Option<&str>, &str); 6] = [
    ("km", Some("rad/(V.s)"), "steady-state gain"),
    ("tm", Some("s"), "time constant"),
    (
        "coulomb_v",
        Some("V"),
        "Coulomb friction as a voltage band (0: none)",
    ),
    (
        "stop_lower",
        Some("rad"),
        "lower hard stop, from the start angle",
    ),
    (
        "stop_upper",
        Some("rad"),
        "upper hard stop, from the start angle",
    ),
    ("theta_start", Some("rad"), "angle at t = start, absolute"),
];

/// Two servos, a communication step of any length.
#[derive(Debug)]
pub struct PlantModel {
    base: EmulatorConfig,
    axes: [AxisParams; 2],
    plant: Option<ServoPlant>,
    time_ns: u64,
}

impl PlantModel {
    pub fn new(cfg: &EmulatorConfig) -> Result<Self, ModelError> {
        let base = crate::model::bare(cfg);
        let axes = base
            .axes()
            .map_err(|e| ModelError::Config(format!("the plant: {e}")))?;
        Ok(Self {
            base,
            axes,
            plant: None,
            time_ns: 0,
        })
    }

    fn param(i: usize, k: usize) -> usize {
        FIRST_PARAM + i * PARAMS.len() + k
    }

    fn outputs(&self, values: &mut [f64]) {
        let truth = self.plant.as_ref().expect("initialised").truth();
        for i in 0..2 {
            values[THETA[i]] = truth.theta_rad[i];
            values[OMEGA[i]] = truth.omega_rad_s[i];
        }
    }
}

impl Model for PlantModel {
    fn variables(&self) -> Vec<Variable> {
        let mut v = vec![];
        for i in 0..2 {
            v.push(
                Variable::new(format!("u{}", i + 1), Causality::Input, 0.0)
                    .unit("V")
                    .describe(format!(
                        "voltage at motor {}, after the amplifier and any disturbance",
                        i + 1
                    )),
            );
        }
        let start = self.base.initial_angles_rad;
        for i in 0..2 {
            v.push(
                Variable::new(format!("theta{}", i + 1), Causality::Output, start[i])
                    .unit("rad")
                    .describe(format!("shaft angle {}, absolute", i + 1)),
            );
        }
        for i in 0..2 {
            v.push(
                Variable::new(format!("omega{}", i + 1), Causality::Output, 0.0)
                    .unit("rad/s")
                    .describe(format!("shaft speed {}", i + 1)),
            );
        }
        for i in 0..2 {
            let a = &self.axes[i];
            let values = [
                a.km,
                a.tm,
                a.coulomb_v,
                a.stops_rad.0,
                a.stops_rad.1,
                start[i],
            ];
            for (k, (name, unit, what)) in PARAMS.iter().enumerate() {
                let mut p =
                    Variable::new(format!("{name}{}", i + 1), Causality::Parameter, values[k])
                        .describe(format!("servo {}: {what}", i + 1));
                p.unit = *unit;
                v.push(p);
            }
        }
        v
    }

    fn calculated(&self) -> Vec<(usize, Vec<usize>)> {
        // Each angle starts where its theta_start parameter says.
        (0..2)
            .map(|i| (THETA[i], vec![Self::param(i, PARAMS.len() - 1)]))
            .collect()
    }

    fn initial_outputs(&self, values: &mut [f64]) {
        for i in 0..2 {
            values[THETA[i]] = values[Self::param(i, PARAMS.len() - 1)];
        }
    }

    fn experiment(&self) -> Experiment {
        Experiment {
            stop_s: 10.0,
            step_s: self.base.period_ms / 1e3,
        }
    }

    fn variable_step(&self) -> bool {
        true
    }

    fn initialise(&mut self, start_s: f64, values: &mut [f64]) -> Result<(), ModelError> {
        if !(start_s.is_finite() && start_s >= 0.0) {
            return Err(ModelError::Config(format!(
                "start time {start_s} s: it must be zero or positive"
            )));
        }
        let mut cfg = self.base.clone();
        let p = |i: usize, k: usize| values[Self::param(i, k)];
        for i in 0..2 {
            let overrides = AxisOverrides {
                km: Some(p(i, 0)),
                tm: Some(p(i, 1)),
                coulomb_v: Some(p(i, 2)),
                stops_rad: Some((p(i, 3), p(i, 4))),
                // The importer's amplifier is before the inputs: none here.
                amplifier_gain: Some(1.0),
                saturation_v: Some(f64::MAX),
                ..Default::default()
            };
            let merged = overrides.apply(self.axes[i]);
            merged
                .validate()
                .map_err(|e| ModelError::Config(format!("servo {}: {e}", i + 1)))?;
            if i == 0 {
                cfg.axis1 = overrides;
            } else {
                cfg.axis2 = overrides;
            }
            cfg.initial_angles_rad[i] = p(i, 5);
        }
        let plant =
            ServoPlant::new(&cfg).map_err(|e| ModelError::Config(format!("the plant: {e}")))?;
        self.plant = Some(plant);
        self.time_ns = (start_s * 1e9).round() as u64;
        self.outputs(values);
        Ok(())
    }

    fn step(&mut self, t: f64, h: f64, values: &mut [f64]) -> Result<(), ModelError> {
        let at_s = self.time_ns as f64 / 1e9;
        if (t - at_s).abs() > 1e-6 {
            return Err(ModelError::Step(format!(
                "a step from t = {t} s: the plant is at {at_s} s"
            )));
        }
        // The step's end on the plant's integer clock, from the master's own sum (each step
        // rounded on its own would drift from a master's t by up to 0.5 ns a step).
        let end_ns = ((t + h) * 1e9).round();
        if !(h.is_finite() && h > 0.0 && end_ns < u64::MAX as f64 && end_ns as u64 > self.time_ns) {
            return Err(ModelError::Step(format!(
                "a step of {h} s: it must be at least 1 ns"
            )));
        }
        let dt_ns = end_ns as u64 - self.time_ns;
        let volts = [values[U[0]], values[U[1]]];
        let substep_ns = (self.base.substep_ms * 1e6).round() as u64;
        let from = self.time_ns;
        let plant = self.plant.as_mut().expect("initialised");
        if plant
            .advance_exact(from, dt_ns, substep_ns, volts)
            .is_none()
        {
            let mut now = from;
            while now < from + dt_ns {
                let piece = substep_ns.min(from + dt_ns - now);
                plant.advance(now, piece, volts);
                now += piece;
            }
        }
        self.time_ns += dt_ns;
        self.outputs(values);
        Ok(())
    }
}
