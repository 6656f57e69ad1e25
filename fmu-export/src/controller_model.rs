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
        let mut plant = crate::model::bare(plant);
        plant.mode = Mode::Lockstep;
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

/// The gains the law of `cc` reads: the model constants (no law's own) unless the
/// configuration gives the law a plant model per joint (a measured rig's), then its own.
fn law_gains(cc: &ControllerConfig) -> Vec<&'static GainSpec> {
    let own = cc.law.spec().gains;
    Gains::specs()
        .into_iter()
        .filter(|s| {
            let owned = |g: &[GainSpec]| g.iter().any(|o| o.name == s.name);
            let model_constant = !LAWS.iter().any(|l| owned(l.gains));
            owned(own) || (model_constant && cc.model.is_none())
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

    fn take_note(&mut self) -> Option<String> {
        self.run.as_mut().and_then(|r| r.note.take())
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
        // A master's h is its `next − t`: rounding of the order of t's last bits.
        if (h - period).abs() > period * 1e-9 + 4.0 * f64::EPSILON * t.abs() {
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
    told_finished: bool,
    /// A line for the importer, not yet taken.
    note: Option<String>,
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
            told_finished: false,
            note: None,
        })
    }

    /// The next cycle on the angles `theta`: its command; 0 V past the scenario's end; the
    /// node's stop line when it stopped (a safety stop, a DAQ it could not start).
    fn cycle_with(&mut self, theta: [f64; 2]) -> Result<[f64; 2], ModelError> {
        self.edge.peer.daq_mut().plant_mut().theta = theta;
        self.edge.command = None;
        let Ok(()) = edge::resume(&mut self.node, &mut self.fx, &mut self.edge);
        self.cycle += 1;
        let command = self.edge.command.take();
        match (self.node.outcome(), command) {
            // Stopped in this cycle (its command, if any, was the stop's 0 V): said now.
            (Some(stop), _) if *stop != Outcome::Finished => Err(ModelError::Stopped(format!(
                "the controller stopped: {stop}"
            ))),
            (_, Some(u)) => Ok(u),
            (Some(_), None) => {
                if !self.told_finished {
                    self.told_finished = true;
                    self.note = Some(format!(
                        "the scenario ended at t = {} s: the commands are 0 V from here",
                        (self.cycle - 1) as f64 * self.period_s
                    ));
                }
                Ok([0.0; 2])
            }
            (None, None) => unreachable!("the node pauses only on a command or at its end"),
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
        EncoderReading::of(&self.axes, [0, 1].map(|i| self.theta[i] - self.zero[i]))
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

#[cfg(test)]
mod tests {
    use crate::model::{Exported, ModelError, Session};
    use controller::config::ControllerConfig;
    use plant_emulator::EmulatorConfig;

    /// A controller session of 10 cycles (10 ms of case 2), initialised.
    fn session() -> (Session, [f64; 2]) {
        let cc = ControllerConfig {
            duration_s: 0.01,
            ..Default::default()
        };
        let plant = EmulatorConfig::default();
        let mut s = Session::new(Exported::controller(&cc, &plant).model().unwrap());
        s.setup(0.0).unwrap();
        s.enter_initialisation().unwrap();
        s.exit_initialisation().unwrap();
        (s, plant.initial_angles_rad)
    }

    fn step(s: &mut Session, k: u64, theta: [f64; 2]) -> Result<[f64; 2], ModelError> {
        s.set(0, theta[0])?;
        s.set(1, theta[1])?;
        s.step(k as f64 * 1e-3, 1e-3)?;
        Ok([s.get(2)?, s.get(3)?])
    }

    #[test]
    fn cycle_k_takes_the_angles_set_before_step_k_and_holds_its_command_over_the_step() {
        let (mut a, zero) = session();
        let (mut b, _) = session();
        // 2π/4096 rad a count: b's joint 1 reads 20 counts more from step 5 on.
        let count = 2.0 * std::f64::consts::PI / 4096.0;
        let mut parted = None;
        for k in 0..10 {
            let off = if k >= 5 { 20.0 * count } else { 0.0 };
            let ua = step(&mut a, k, zero).unwrap();
            let ub = step(&mut b, k, [zero[0] + off, zero[1]]).unwrap();
            if ua != ub && parted.is_none() {
                parted = Some(k);
            }
        }
        assert_eq!(
            parted,
            Some(5),
            "the commands part at the step whose inputs differ"
        );
        // Past the scenario's 10 cycles: 0 V, once told why.
        assert_eq!(step(&mut a, 10, zero).unwrap(), [0.0, 0.0]);
        let note = a.take_note().expect("the end is told");
        assert!(note.contains("the scenario ended at t = 0.01 s"), "{note}");
        assert_eq!(step(&mut a, 11, zero).unwrap(), [0.0, 0.0]);
        assert_eq!(a.take_note(), None, "told once");
    }

    #[test]
    fn a_step_off_the_period_is_refused_and_a_safety_stop_holds_at_0_v() {
        let (mut s, zero) = session();
        assert!(matches!(s.step(0.0, 2e-3), Err(ModelError::Step(_))));
        assert!(matches!(s.step(1e-3, 1e-3), Err(ModelError::Step(_))));
        step(&mut s, 0, zero).unwrap();
        // 3 rad from the start pose, beyond the soft limits: the guard stops the controller.
        let stop = step(&mut s, 1, [zero[0] + 3.0, zero[1]]).unwrap_err();
        let ModelError::Stopped(line) = &stop else {
            panic!("{stop:?}")
        };
        assert!(
            line.contains("safety stop") && line.contains("joint 1"),
            "{line}"
        );
        assert_eq!([s.get(2).unwrap(), s.get(3).unwrap()], [0.0, 0.0]);
        // It stays stopped, whatever comes after.
        assert_eq!(step(&mut s, 2, zero), Err(stop));
    }
}
