//! The control cycle, sans-IO: one call per cycle with that cycle's encoder counts (or none),
//! the volts to drive out. Deterministic in its inputs, so a logged run can be re-simulated
//! exactly. It knows no wire format: the DAQ profile quantises the volts ([`crate::daq`]).

use crate::config::{ControllerConfig, ErrorAngle};
use crate::daq::DaqStatus;
use crate::error::ConfigError;
use crate::estimator::Estimator;
use crate::excitation::{Hold, OpenLoop};
use crate::kinematics::fk;
use crate::laws::{Gains, JointLaw, LawInput, LawOutput};
use crate::record::CycleRecord;
use crate::trajectory::joint_reference;
use protocol::EStopReason;

/// Why the supervisor stopped the run.
#[derive(Debug, Clone, PartialEq)]
pub struct Stop {
    pub reason: EStopReason,
    pub detail: String,
}

/// The result of one cycle.
#[derive(Debug, Clone, Default)]
pub struct CycleOutput {
    /// Outputs enabled: false when the supervisor stops the run (the volts are then 0).
    pub enable: bool,
    /// The volts to drive, limited and quantised as the DAQ will apply them.
    pub volts: [f64; 2],
    pub record: CycleRecord,
    /// Set when the supervisor ends the run: the outputs are then off at 0 V.
    pub stop: Option<Stop>,
}

#[derive(Debug, Clone)]
pub struct ControllerCore {
    cfg: ControllerConfig,
    start: [f64; 2],
    rad_per_count: f64,
    estimators: [Estimator; 2],
    laws: [JointLaw; 2],
    u_prev: [f64; 2],
    missing_in_a_row: u32,
    last_daq_heartbeat_s: f64,
    /// A stop the DAQ caused since the last cycle; the next cycle sends 0 V.
    daq_stop: Option<Stop>,
}

impl ControllerCore {
    pub fn new(cfg: ControllerConfig) -> Result<Self, ConfigError> {
        cfg.validate()?;
        let start = cfg.start_angles()?;
        let t = cfg.period_s();
        let gains = [cfg.joint_gains(0), cfg.joint_gains(1)];
        let est = |j: usize| Estimator::new(cfg.estimator, gains[j].km, gains[j].tm, t, start[j]);
        // An excited joint runs its program; in an excitation run, the other one is held by
        // the run's law or left at 0 V.
        let ex = &cfg.excitation;
        let law = |j: usize| match ex.program(j) {
            Some(p) => JointLaw::with_law(
                cfg.law,
                Box::new(OpenLoop::new(Some(p.clone()), cfg.max_voltage)),
            ),
            None if ex.is_active() && ex.hold == Hold::ZeroVolts => {
                JointLaw::with_law(cfg.law, Box::new(OpenLoop::new(None, cfg.max_voltage)))
            }
            None => JointLaw::new(cfg.law, gains[j], cfg.max_voltage),
        };
        Ok(Self {
            start,
            rad_per_count: 2.0 * std::f64::consts::PI / f64::from(cfg.counts_per_rev),
            estimators: [est(0), est(1)],
            laws: [law(0), law(1)],
            u_prev: [0.0; 2],
            missing_in_a_row: 0,
            last_daq_heartbeat_s: 0.0,
            daq_stop: None,
            cfg,
        })
    }

    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    /// Whether the laws run on gains (an excitation run drives voltage programs instead).
    pub fn has_live_gains(&self) -> bool {
        !self.cfg.excitation.is_active()
    }

    /// The gains with one changed, checked against the config's bounds.
    pub fn gains_with(&self, name: &str, value: f64) -> Result<Gains, ConfigError> {
        let mut gains = self.cfg.gains;
        gains.set(name, value)?;
        Ok(gains)
    }

    /// Run the laws on `gains` from the next cycle on; their state (the PID integral) stays.
    pub fn retune(&mut self, gains: Gains) {
        self.cfg.gains = gains;
        for j in 0..2 {
            let g = self.cfg.joint_gains(j);
            self.laws[j].retune(&g);
        }
    }

    /// The DAQ's status at node time `t_s`: a latched fault there, or a DAQ that left
    /// operational (it reset, and does not follow commands), stops the next cycle.
    pub fn on_daq_status(&mut self, t_s: f64, status: &DaqStatus) {
        self.last_daq_heartbeat_s = t_s;
        // A joint against a hard stop is past every soft limit it should have met first.
        if let Some(j) = status.at_stop.iter().position(|&s| s) {
            self.daq_stop.get_or_insert(Stop {
                reason: EStopReason::LimitViolated,
                detail: format!("the DAQ reports joint {} against its hard stop", j + 1),
            });
            return;
        }
        let detail = match &status.latched_fault {
            Some(d) => d.clone(),
            None if !status.operational => "the DAQ is no longer operational".into(),
            None => return,
        };
        self.on_daq_fault(detail);
    }

    /// The DAQ itself stops the run (its e-stop): the next cycle sends 0 V.
    pub fn on_daq_fault(&mut self, detail: String) {
        self.daq_stop.get_or_insert(Stop {
            reason: EStopReason::PeerFault,
            detail,
        });
    }

    /// The absolute joint angle of encoder counts.
    pub fn angle_of(&self, joint: usize, counts: i32) -> f64 {
        self.start[joint]
            + f64::from(self.cfg.encoder_direction[joint]) * f64::from(counts) * self.rad_per_count
    }

    /// One cycle at nominal time t = cycle·T with its encoder counts (None when they were
    /// lost); `quantise` gives the volts the DAQ applies for the volts asked.
    pub fn step(
        &mut self,
        cycle: u64,
        counts: Option<[i32; 2]>,
        quantise: impl Fn([f64; 2]) -> [f64; 2],
    ) -> CycleOutput {
        let mut out = CycleOutput::default();
        self.step_into(cycle, counts, quantise, &mut out);
        out
    }

    /// `n` periods passed without a cycle (the real-time loop skipped them after a stall):
    /// the estimators predict through them with the command the plant held, so that the next
    /// measurement is not taken for one period's motion.
    pub fn skip_periods(&mut self, n: u64) {
        for _ in 0..n {
            for j in 0..2 {
                self.estimators[j].predict(self.u_prev[j]);
            }
        }
    }

    /// [`step`](Self::step) into `output`, reusing its record's arrays: a loop that keeps one
    /// output allocates nothing per cycle.
    pub fn step_into(
        &mut self,
        cycle: u64,
        counts: Option<[i32; 2]>,
        quantise: impl Fn([f64; 2]) -> [f64; 2],
        output: &mut CycleOutput,
    ) {
        let t = cycle as f64 * self.cfg.period_s();
        let mut stop = None;
        let mut theta_hat = [0.0; 2];
        let mut omega_hat = [0.0; 2];
        for j in 0..2 {
            let measured = counts.map(|c| self.angle_of(j, c[j]));
            let (th, om) = match measured {
                Some(m) => self.estimators[j].update(m, self.u_prev[j]),
                None => self.estimators[j].predict(self.u_prev[j]),
            };
            // pantograph-model.md §3: e = θd − θ̂ with θ̂ the angle of the counts; without
            // counts this cycle, the estimator's prediction stands in.
            theta_hat[j] = match self.cfg.error_angle {
                ErrorAngle::Measured => measured.unwrap_or(th),
                ErrorAngle::Estimated => th,
            };
            omega_hat[j] = om;
        }
        if counts.is_some() {
            self.missing_in_a_row = 0;
        } else {
            self.missing_in_a_row += 1;
            if self.missing_in_a_row >= self.cfg.safety.stale_cycles {
                stop = Some(Stop {
                    reason: EStopReason::StaleFeedback,
                    detail: format!(
                        "no valid feedback for {} cycles (up to cycle {cycle})",
                        self.missing_in_a_row
                    ),
                });
            }
        }
        let hb_age_ms = (t - self.last_daq_heartbeat_s) * 1e3;
        if stop.is_none() && hb_age_ms > self.cfg.safety.heartbeat_timeout_ms {
            stop = Some(Stop {
                reason: EStopReason::HeartbeatLost,
                detail: format!("no heartbeat from the DAQ for {hb_age_ms:.0} ms"),
            });
        }
        let (lo, hi) = self.cfg.safety.soft_limits_rad;
        for j in 0..2 {
            let rel = theta_hat[j] - self.start[j];
            if stop.is_none() && (rel < lo || rel > hi) {
                stop = Some(Stop {
                    reason: EStopReason::LimitViolated,
                    detail: format!("joint {} at {rel:.3} rad from its start pose, outside the soft limits ({lo}, {hi})", j + 1),
                });
            }
            if stop.is_none() && omega_hat[j].abs() > self.cfg.safety.max_speed_rad_s {
                stop = Some(Stop {
                    reason: EStopReason::LimitViolated,
                    detail: format!(
                        "joint {} speed {:.2} rad/s beyond the limit {}",
                        j + 1,
                        omega_hat[j],
                        self.cfg.safety.max_speed_rad_s
                    ),
                });
            }
        }
        if stop.is_none() {
            stop = self.daq_stop.take();
        }
        let reference = match joint_reference(&self.cfg.geometry, &self.cfg.trajectory, t) {
            Ok(r) => r,
            Err(e) => {
                // The guard checked the path before the run; this is a defect, fail safe.
                stop = Some(Stop {
                    reason: EStopReason::InternalFault,
                    detail: format!("reference at t = {t}: {e}"),
                });
                Default::default()
            }
        };
        let mut out = [LawOutput::default(); 2];
        let mut e = [0.0; 2];
        let mut e_dot = [0.0; 2];
        for j in 0..2 {
            e[j] = reference.theta[j] - theta_hat[j];
            e_dot[j] = reference.theta_dot[j] - omega_hat[j];
            out[j] = self.laws[j].step(&LawInput {
                e: e[j],
                e_dot: e_dot[j],
                theta_ddot_d: reference.theta_ddot[j],
                omega_hat: omega_hat[j],
                dt: self.cfg.period_s(),
            });
        }
        let enable = stop.is_none();
        let volts = if enable {
            quantise([out[0].u, out[1].u])
        } else {
            [0.0; 2]
        };
        // The observer must see what the plant gets: the command as quantised on the wire.
        self.u_prev = volts;
        let measured = fk(&self.cfg.geometry, theta_hat).unwrap_or([f64::NAN; 2]);
        fn set<T: Copy>(v: &mut Vec<T>, values: &[T]) {
            v.clear();
            v.extend_from_slice(values);
        }
        let r = &mut output.record;
        r.cycle = cycle;
        r.t_s = t;
        set(&mut r.theta_d, &reference.theta);
        set(&mut r.theta_dot_d, &reference.theta_dot);
        set(&mut r.theta_hat, &theta_hat);
        set(&mut r.omega_hat, &omega_hat);
        set(&mut r.e, &e);
        set(&mut r.e_dot, &e_dot);
        set(&mut r.s, &out.map(|o| o.s));
        set(&mut r.u_eq, &out.map(|o| o.u_eq));
        set(&mut r.u_sw, &out.map(|o| o.u_sw));
        set(&mut r.u, &volts);
        set(&mut r.saturated, &out.map(|o| o.saturated));
        set(&mut r.xy_desired_m, &reference.position);
        set(&mut r.xy_measured_m, &measured);
        r.feedback_valid = counts.is_some();
        match counts {
            Some(c) => set(&mut r.counts, &c),
            None => r.counts.clear(),
        }
        // Filled in by the loop that times the cycle.
        r.period_ns = 0;
        r.sync_to_feedback_ns = 0;
        r.compute_ns = 0;
        r.sync_to_command_ns = 0;
        r.deadline_missed = false;
        output.enable = enable;
        output.volts = volts;
        output.stop = stop;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    fn wire(v: [f64; 2]) -> [f64; 2] {
        v.map(|x| (x * 1e3).round() / 1e3)
    }

    #[test]
    fn a_reused_output_gets_what_a_fresh_one_gets() {
        let mut fresh = ControllerCore::new(ControllerConfig::default()).unwrap();
        let mut reused = fresh.clone();
        let mut out = CycleOutput::default();
        for k in 0..300u64 {
            // Feedback lost every 7th cycle: the record's counts must then be empty again.
            let fb = (k % 7 != 3).then(|| [(k as i32) * 3, -(k as i32)]);
            let a = fresh.step(k, fb, wire);
            reused.step_into(k, fb, wire, &mut out);
            // Bit for bit (NaN included, where the fake counts leave the workspace).
            assert_eq!(
                a.record.encode_to_vec(),
                out.record.encode_to_vec(),
                "cycle {k}"
            );
            assert_eq!(a.volts, out.volts, "cycle {k}");
            assert_eq!(a.stop.is_some(), out.stop.is_some(), "cycle {k}");
            assert_eq!(out.record.counts.is_empty(), fb.is_none(), "cycle {k}");
        }
    }
}
