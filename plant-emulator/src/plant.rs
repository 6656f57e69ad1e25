//! The physics behind the DAQ: a [`Plant`] turns the voltages at the DAQ's two outputs into
//! motion and encoder readings. It knows nothing of the bus, the protocol or the safety logic:
//! the DAQ state machine ([`crate::daq`]) decides which voltages reach it (0 V while the outputs
//! are off) and when it is stepped.
//!
//! [`ServoPlant`] is the pantograph's plant: two SRV02 axes ([`crate::servo`]) with their input
//! disturbances ([`crate::disturbance`]).

use crate::config::{EmulatorConfig, EmulatorConfigError};
use crate::disturbance::{total, Disturbance};
use crate::servo::{Axis, AxisParams, StepReport};

/// One reading of an encoder channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EncoderReading {
    /// Counts, within the 16-bit wire range.
    pub counts: i16,
    /// Whether the true count was outside that range (and `counts` is clamped).
    pub clamped: bool,
}

impl EncoderReading {
    /// What the encoders of `axes` read at the angles `from_zero`, each counted from its zero
    /// (the power-up pose): a plant whose angles come from outside its own servos (an FMU's
    /// outputs, an exported controller's inputs) reads them so.
    pub fn of(axes: &[AxisParams; 2], from_zero: [f64; 2]) -> [EncoderReading; 2] {
        [0, 1].map(|i| {
            let (counts, clamped) = axes[i].encoder_counts(from_zero[i]);
            EncoderReading { counts, clamped }
        })
    }
}

/// What one step of the plant did, for the DAQ's status bits.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Advanced {
    /// An amplifier saturated during the step.
    pub saturated: bool,
}

/// The plant's side of a truth record, per axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantTruth {
    /// True joint angles, absolute (power-up pose included), rad.
    pub theta_rad: [f64; 2],
    pub omega_rad_s: [f64; 2],
    /// After the amplifier during the last step, V.
    pub applied_v: [f64; 2],
    /// What drove the shafts during the last step, after disturbance and friction, V.
    pub effective_v: [f64; 2],
    /// The input disturbance during the last step, V.
    pub disturbance_v: [f64; 2],
    pub at_stop: [bool; 2],
}

/// A two-channel plant behind a DAQ (two voltage outputs, two encoder inputs).
pub trait Plant {
    /// Integrate over `dt_ns` of node time from `from_ns`, with `volts` at the outputs.
    fn advance(&mut self, from_ns: u64, dt_ns: u64, volts: [f64; 2]) -> Advanced;
    /// Integrate over `dt_ns` from `from_ns` in one exact step, when that equals the sub-steps
    /// of `substep_ns` [`Self::advance`] would take (nothing nonlinear can act within the
    /// span). None, with the plant untouched, when something may: the caller sub-steps. A
    /// plant without an exact step always says None.
    fn advance_exact(
        &mut self,
        _from_ns: u64,
        _dt_ns: u64,
        _substep_ns: u64,
        _volts: [f64; 2],
    ) -> Option<Advanced> {
        None
    }
    /// The encoders as they read now.
    fn encoder_counts(&self) -> [EncoderReading; 2];
    /// Whether each axis rests against a hard stop.
    fn at_stop(&self) -> [bool; 2];
    /// The true state, for the truth log.
    fn truth(&self) -> PlantTruth;
    /// One phrase naming the plant, for the power-up event (e.g. `profile nominal`).
    fn describe(&self) -> String;
    /// Why the plant stopped computing (an FMU that failed a step); none while it computes.
    /// Its loop then stops with that line: no plant, no outputs.
    fn fault(&self) -> Option<String> {
        None
    }
}

/// Two SRV02 servos and the disturbances at their inputs.
#[derive(Debug, Clone)]
pub struct ServoPlant {
    profile: String,
    axes: [Axis; 2],
    disturbances: [Vec<Disturbance>; 2],
    initial_angles_rad: [f64; 2],
    last_report: [StepReport; 2],
    last_disturbance: [f64; 2],
    /// Whether [`Plant::advance_exact`] may step a span in one piece.
    exact_step: bool,
}

impl ServoPlant {
    /// The plant of `cfg`: its profile and per-axis overrides, sub-step, disturbances and
    /// power-up pose.
    pub fn new(cfg: &EmulatorConfig) -> Result<Self, EmulatorConfigError> {
        let [p1, p2] = cfg.axes()?;
        let substep_s = cfg.substep_ms / 1e3;
        Ok(Self {
            profile: cfg.profile.clone(),
            axes: [Axis::new(p1, substep_s), Axis::new(p2, substep_s)],
            disturbances: [cfg.disturbances_of(0), cfg.disturbances_of(1)],
            initial_angles_rad: cfg.initial_angles_rad,
            last_report: [StepReport::default(); 2],
            last_disturbance: [0.0; 2],
            exact_step: cfg.exact_step,
        })
    }

    pub fn axes(&self) -> &[Axis; 2] {
        &self.axes
    }
}

/// The disturbance of `list` at the start of every sub-step of `substep_ns` within the span
/// (as [`Plant::advance`] would sample it), when it is one value; None when it changes (an
/// edge within the span, a sine).
fn held_disturbance(
    list: &[Disturbance],
    from_ns: u64,
    dt_ns: u64,
    substep_ns: u64,
) -> Option<f64> {
    let at = |ns: u64| total(list, ns as f64 / 1e9);
    let first = at(from_ns);
    if list.is_empty() {
        return Some(first);
    }
    let mut t = from_ns + substep_ns;
    while t < from_ns + dt_ns {
        if at(t) != first {
            return None;
        }
        t += substep_ns;
    }
    Some(first)
}

impl Plant for ServoPlant {
    fn advance(&mut self, from_ns: u64, dt_ns: u64, volts: [f64; 2]) -> Advanced {
        let t = from_ns as f64 / 1e9;
        let h = dt_ns as f64 / 1e9;
        let mut saturated = false;
        for i in 0..2 {
            let d = total(&self.disturbances[i], t);
            self.last_disturbance[i] = d;
            let r = self.axes[i].step_for(h, volts[i], d);
            saturated |= r.saturated;
            self.last_report[i] = r;
        }
        Advanced { saturated }
    }

    fn advance_exact(
        &mut self,
        from_ns: u64,
        dt_ns: u64,
        substep_ns: u64,
        volts: [f64; 2],
    ) -> Option<Advanced> {
        if !self.exact_step {
            return None;
        }
        let held = |i: usize| held_disturbance(&self.disturbances[i], from_ns, dt_ns, substep_ns);
        let d = [held(0)?, held(1)?];
        let h = dt_ns as f64 / 1e9;
        let spans = [
            self.axes[0].exact_span(h, volts[0], d[0])?,
            self.axes[1].exact_span(h, volts[1], d[1])?,
        ];
        for i in 0..2 {
            self.axes[i].take(&spans[i]);
            self.last_report[i] = spans[i].report;
        }
        self.last_disturbance = d;
        Some(Advanced {
            saturated: spans[0].report.saturated || spans[1].report.saturated,
        })
    }

    fn encoder_counts(&self) -> [EncoderReading; 2] {
        self.axes.each_ref().map(|a| {
            let (counts, clamped) = a.encoder_counts();
            EncoderReading { counts, clamped }
        })
    }

    fn at_stop(&self) -> [bool; 2] {
        self.axes.each_ref().map(|a| a.at_stop != 0)
    }

    fn truth(&self) -> PlantTruth {
        PlantTruth {
            theta_rad: std::array::from_fn(|i| self.initial_angles_rad[i] + self.axes[i].theta),
            omega_rad_s: self.axes.each_ref().map(|a| a.omega),
            applied_v: self.last_report.map(|r| r.applied_v),
            effective_v: self.last_report.map(|r| r.effective_v),
            disturbance_v: self.last_disturbance,
            at_stop: self.at_stop(),
        }
    }

    fn describe(&self) -> String {
        format!("profile {}", self.profile)
    }
}
