//! The controller as an FMU: the harness's controller node, unchanged, on a wire inside the
//! FMU to the emulator's own DAQ, whose encoders read the FMU's inputs. A step from t_k is
//! control cycle k: SYNC(k), the DAQ samples the angles the inputs hold at t_k, the node
//! computes and sends its command, and that command is the output from then on, held over
//! the step as the DAQ holds it until the next SYNC. So its commands are a harness run's, bit
//! for bit, on the same measurements; a master that steps this FMU before its plant (each
//! plant step taking the command of the same instant) closes the loop as the harness does.

use crate::model::{Causality, Experiment, Model, ModelError, Variable};
use controller::config::{ControllerConfig, Mode};
use controller::daq::{DaqProfile, NativeProfile};
use controller::edge::{self, Edge, Input, LoopEdge, SendFailure};
use controller::laws::{GainSpec, Gains, LAWS};
use controller::node::{Effects, NodeEvent, Outcome, Wake};
use controller::record::CycleRecord;
use controller::ControllerNode;
use plant_emulator::config::EmulatorConfig;
use plant_emulator::peer::{InstantPeer, Next};
use plant_emulator::plant::{Advanced, EncoderReading, Plant, PlantTruth};
use plant_emulator::profile::NativeWire;
use plant_emulator::servo::AxisParams;
use protocol::CanFrame;
use std::convert::Infallible;

/// Value references: the two measured angles, the two commands, then the gains.
const THETA: [usize; 2] = [0, 1];
const U: [usize; 2] = [2, 3];
const FIRST_GAIN: usize = 4;

/// A sampled controller: one cycle a step.
#[derive(Debug)]
pub struct ControllerModel {
    controller: ControllerConfig,
    plant: EmulatorConfig,
    gains: Vec<&'static GainSpec>,
    run: Option<Run>,
}

impl ControllerModel {
    /// The controller of `controller` in lock-step, reading the encoders of `plant` (its
    /// counts per revolution and directions, from its power-up pose).
    pub fn new(controller: &ControllerConfig, plant: &EmulatorConfig) -> Result<Self, ModelError> {
        let mut controller = controller.clone();
        controller.mode = Mode::Lockstep;
        controller
            .validate()
            .map_err(|e| ModelError::Config(format!("the controller: {e}")))?;
        let mut plant = plant.clone();
        plant.mode = Mode::Lockstep;
        // The wire inside the FMU loses nothing; the plant is the FMU's inputs.
        plant.faults = Default::default();
        plant.disturbances.clear();
        plant.fmu = None;
        plant
            .validate()
            .map_err(|e| ModelError::Config(format!("the encoders' plant: {e}")))?;
        Ok(Self {
            gains: law_gains(&controller),
            controller,
            plant,
            run: None,
        })
    }
}

/// The gains the law of `cc` reads: the model constants (no law's own), then its own.
fn law_gains(cc: &ControllerConfig) -> Vec<&'static GainSpec> {
    let own = cc.law.spec().gains;
    Gains::specs()
        .into_iter()
        .filter(|s| {
            let owned = |g: &[GainSpec]| g.iter().any(|o| o.name == s.name);
            own.iter().any(|o| o.name == s.name) || !LAWS.iter().any(|l| owned(l.gains))
        })
        .collect()
}

impl Model for ControllerModel {
    fn variables(&self) -> Vec<Variable> {
        let zero = self.plant.initial_angles_rad;
        let mut v = vec![];
        for i in 0..2 {
            v.push(
                Variable::new(format!("theta{}", i + 1), Causality::Input, zero[i])
                    .unit("rad")
                    .describe(format!(
                        "joint {} angle as measured, absolute (the encoders count from {:.6} rad)",
                        i + 1,
                        zero[i]
                    )),
            );
        }
        for i in 0..2 {
            v.push(
                Variable::new(format!("u{}", i + 1), Causality::Output, 0.0)
                    .unit("V")
                    .discrete()
                    .describe(format!(
                        "command to servo {}, as sent (limited, 1 mV steps)",
                        i + 1
                    )),
            );
        }
        let own = self.controller.law.spec().gains;
        for g in &self.gains {
            let value = self
                .controller
                .gains
                .get(g.name)
                .expect("a gain of the table");
            let what = if own.iter().any(|o| o.name == g.name) {
                format!("{} gain", self.controller.law.label())
            } else {
                "the model constant the law assumes,".into()
            };
            v.push(
                Variable::new(g.name, Causality::Parameter, value).describe(format!(
                    "{what} {} (Table 1: {})",
                    g.name,
                    g.table1()
                )),
            );
        }
        v
    }

    fn experiment(&self) -> Experiment {
        Experiment {
            stop_s: self.controller.duration_s,
            step_s: self.controller.period_s(),
        }
    }

    fn variable_step(&self) -> bool {
        false
    }

    fn initialise(&mut self, start_s: f64, values: &mut [f64]) -> Result<(), ModelError> {
        if start_s != 0.0 {
            return Err(ModelError::Config(format!(
                "start time {start_s} s: the controller's scenario starts at 0 s"
            )));
        }
        let mut cc = self.controller.clone();
        for (i, g) in self.gains.iter().enumerate() {
            let value = values[FIRST_GAIN + i];
            cc.gains
                .set(g.name, value)
                .map_err(|e| ModelError::BadValue {
                    name: g.name.into(),
                    value,
                    reason: e.to_string(),
                })?;
        }
        self.run = Some(Run::start(cc, &self.plant)?);
        for u in U {
            values[u] = 0.0;
        }
        Ok(())
    }

    fn step(&mut self, t: f64, h: f64, values: &mut [f64]) -> Result<(), ModelError> {
        let run = self
            .run
            .as_mut()
            .expect("initialised before its first step");
        let period = run.period_s;
        if (h - period).abs() > period * 1e-9 {
            return Err(ModelError::Step(format!(
                "a step of {h} s: the controller steps by its period, {period} s"
            )));
        }
        let due = run.cycle as f64 * period;
        if (t - due).abs() > period * 1e-6 {
            return Err(ModelError::Step(format!(
                "a step from t = {t} s: the controller's next cycle, {}, is at {due} s \
                 (one period a step from 0, none skipped or repeated)",
                run.cycle
            )));
        }
        // A stopped controller's command is 0 V, as it sent to its DAQ.
        let cycle = run.cycle_with([values[THETA[0]], values[THETA[1]]]);
        let u = *cycle.as_ref().unwrap_or(&[0.0; 2]);
        values[U[0]] = u[0];
        values[U[1]] = u[1];
        cycle.map(|_| ())
    }
}

/// The node and the DAQ it drives.
#[derive(Debug)]
struct Run {
    node: ControllerNode<NativeProfile>,
    edge: InsideFmu,
    fx: Effects,
    /// The next cycle's index.
    cycle: u64,
    period_s: f64,
}

impl Run {
    fn start(cc: ControllerConfig, plant: &EmulatorConfig) -> Result<Self, ModelError> {
        let period_s = cc.period_s();
        let mut node = ControllerNode::native(cc)
            .map_err(|e| ModelError::Config(format!("the controller: {e}")))?;
        let held = HeldAngles {
            axes: plant
                .axes()
                .map_err(|e| ModelError::Config(format!("the encoders: {e}")))?,
            zero: plant.initial_angles_rad,
            theta: plant.initial_angles_rad,
            volts: [0.0; 2],
        };
        let daq = plant_emulator::node::native_node(plant, held)
            .map_err(|e| ModelError::Config(format!("the encoders' plant: {e}")))?;
        let heard = node.profile().receive_ids();
        let mut edge = InsideFmu {
            peer: InstantPeer::new(daq, plant, heard),
            now: 0,
            command: None,
        };
        let mut fx = Effects::default();
        node.start(edge.now_ns(), &mut fx);
        Ok(Self {
            node,
            edge,
            fx,
            cycle: 0,
            period_s,
        })
    }

    /// The next cycle on the angles `theta`: its command; 0 V past the scenario's end; the
    /// node's stop line when it stopped (a safety stop, a DAQ it could not start).
    fn cycle_with(&mut self, theta: [f64; 2]) -> Result<[f64; 2], ModelError> {
        self.edge.peer.daq_mut().plant_mut().theta = theta;
        self.edge.command = None;
        let Ok(()) = edge::resume(&mut self.node, &mut self.fx, &mut self.edge);
        self.cycle += 1;
        if let Some(u) = self.edge.command.take() {
            return Ok(u);
        }
        match self.node.outcome() {
            Some(Outcome::Finished) => Ok([0.0; 2]),
            Some(stop) => Err(ModelError::Stopped(format!(
                "the controller stopped: {stop}"
            ))),
            None => unreachable!("the node pauses only on a command or at its end"),
        }
    }
}

/// The loop inside the FMU: a bus that delivers at once, the simulated clock, and a pause
/// once a cycle's command is out.
#[derive(Debug)]
struct InsideFmu {
    peer: InstantPeer<HeldAngles, NativeWire>,
    now: u64,
    command: Option<[f64; 2]>,
}

impl Edge for InsideFmu {
    type Error = Infallible;

    fn now_ns(&mut self) -> u64 {
        self.now
    }

    fn send(&mut self, frame: &CanFrame, _cycle: u64) -> Result<(), SendFailure<Infallible>> {
        self.peer.deliver(frame, self.now);
        Ok(())
    }

    fn event(&mut self, _event: &NodeEvent) {}

    fn cycle(&mut self, record: &CycleRecord) {
        self.command = Some([record.u[0], record.u[1]]);
    }
}

impl LoopEdge for InsideFmu {
    fn wait(&mut self, wake: Wake) -> Result<Option<Input>, Infallible> {
        if self.command.is_some() {
            // This step's cycle is done: the next waits for the next step's angles.
            return Ok(None);
        }
        Ok(match self.peer.next(&mut self.now, wake.until_ns()) {
            Some(Next::Frame(frame)) => Some(Input::Frame {
                now_ns: self.now,
                frame,
            }),
            Some(Next::Time) => Some(Input::Time { now_ns: self.now }),
            None => None,
        })
    }
}

/// The plant the FMU's DAQ reads: angles set from outside, quantised by the emulator's
/// encoders; what it is driven with goes nowhere (it is the FMU's output already).
#[derive(Debug)]
struct HeldAngles {
    axes: [AxisParams; 2],
    /// The power-up pose, where the encoders read zero.
    zero: [f64; 2],
    theta: [f64; 2],
    volts: [f64; 2],
}

impl Plant for HeldAngles {
    fn advance(&mut self, _from_ns: u64, _dt_ns: u64, volts: [f64; 2]) -> Advanced {
        self.volts = volts;
        Advanced::default()
    }

    fn encoder_counts(&self) -> [EncoderReading; 2] {
        [0, 1].map(|i| {
            let (counts, clamped) = self.axes[i].encoder_counts(self.theta[i] - self.zero[i]);
            EncoderReading { counts, clamped }
        })
    }

    fn at_stop(&self) -> [bool; 2] {
        [false; 2]
    }

    fn truth(&self) -> PlantTruth {
        PlantTruth {
            theta_rad: self.theta,
            omega_rad_s: [0.0; 2],
            applied_v: self.volts,
            effective_v: self.volts,
            disturbance_v: [0.0; 2],
            at_stop: [false; 2],
        }
    }

    fn describe(&self) -> String {
        "the FMU's inputs".into()
    }
}
