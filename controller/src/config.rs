//! Controller configuration: what a run needs, resolved and validated; stored in the log so a
//! run can be re-simulated from it.

use crate::error::ConfigError;
use crate::estimator::EstimatorConfig;
use crate::excitation::{Excitation, JointModel};
use crate::gain_change::LiveLimits;
use crate::kinematics::{check_point, ik, Geometry, GuardError, GuardLimits, INCH};
use crate::laws::{Gains, LawKind};
use crate::schedule::OverrunPolicy;
use crate::trajectory::Trajectory;
use serde::{Deserialize, Serialize};

pub use protocol::Mode;

/// The supervisor's limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyConfig {
    /// Consecutive cycles without valid feedback before 0 V, e-stop and exit.
    pub stale_cycles: u32,
    /// The DAQ's heartbeat may be missing this long (node time) before the run stops, ms.
    pub heartbeat_timeout_ms: f64,
    /// Soft joint limits relative to the start pose, rad (lower, upper) for both joints.
    pub soft_limits_rad: (f64, f64),
    /// Largest estimated joint speed allowed, rad/s (the SRV02 tops out near 9 rad/s).
    pub max_speed_rad_s: f64,
    /// Lock-step: how long (wall clock) to wait for one feedback frame, ms.
    pub lockstep_feedback_timeout_ms: f64,
    /// At start: how long to wait for the DAQ's heartbeat, ms.
    pub startup_timeout_ms: f64,
    /// The DAQ's command watchdog, set at enable, ms.
    pub daq_watchdog_ms: u16,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            stale_cycles: 5,
            heartbeat_timeout_ms: 350.0,
            soft_limits_rad: (-1.5, 1.5),
            max_speed_rad_s: 12.0,
            lockstep_feedback_timeout_ms: 500.0,
            startup_timeout_ms: 5000.0,
            daq_watchdog_ms: 20,
        }
    }
}

/// Which angle the tracking error is taken from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ErrorAngle {
    /// The angle of the encoder counts (pantograph-model.md §3: e = θd − θ̂).
    #[default]
    Measured,
    /// The speed estimator's filtered angle (smoother, not the paper's comparison). Logs
    /// written before this setting existed used it.
    Estimated,
}

impl std::str::FromStr for ErrorAngle {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, ConfigError> {
        match s {
            "measured" => Ok(Self::Measured),
            "estimated" => Ok(Self::Estimated),
            _ => Err(ConfigError::Unknown {
                what: "error angle",
                value: s.to_owned(),
                expected: "measured or estimated".into(),
            }),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerConfig {
    pub law: LawKind,
    /// Name of the parameter set the gains came from (table1, table2), for reports.
    pub params: String,
    pub gains: Gains,
    pub estimator: EstimatorConfig,
    /// The angle e = θd − θ is taken from.
    pub error_angle: ErrorAngle,
    pub geometry: Geometry,
    pub trajectory: Trajectory,
    /// Name of the scenario (case1, a file name, ...), for reports.
    pub scenario: String,
    pub duration_s: f64,
    pub period_ms: f64,
    pub mode: Mode,
    /// Commands are limited to ±this before they are sent, V.
    pub max_voltage: f64,
    /// End-effector position at power-up, where the encoders read zero, inches.
    pub start_in: [f64; 2],
    pub counts_per_rev: u32,
    pub encoder_direction: [i8; 2],
    pub guard: GuardLimits,
    pub safety: SafetyConfig,
    /// Try SCHED_FIFO at this priority (real-time mode); none: normal scheduling.
    pub rt_priority: Option<i32>,
    /// Real-time mode: sleep until this long before each SYNC is due, then spin on the clock
    /// (0: sleep all the way). Trades a busy core for wake-up jitter, µs.
    pub rt_spin_us: f64,
    /// Real-time mode: pin the control thread to this CPU (an isolated core, best); none:
    /// wherever the scheduler puts it.
    pub cpu: Option<usize>,
    /// Real-time mode: what the loop does after a stall, with the slots it slept through:
    /// skip them (counted as missed; the trajectory stays on the schedule's time) or catch
    /// up on them back to back.
    pub overrun: OverrunPolicy,
    /// Per joint, the plant (Km, Tm) its law's u_eq and its observer assume, e.g. a rig
    /// measured by `hil identify`; none: the gains' km and tm for both.
    pub model: Option<[JointModel; 2]>,
    /// Open-loop excitation programs (identification); none by default.
    pub excitation: Excitation,
    /// What a live gain change may do (ranges, the largest step).
    pub live: LiveLimits,
    /// When the plant's scheduled input disturbances start, per joint, s (the scenario's, so
    /// that reports time convergence before them and recovery after them); the control does
    /// not use it.
    pub disturbance_starts_s: [Vec<f64>; 2],
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            law: LawKind::HSF_SMC,
            params: "table1".into(),
            gains: Gains::TABLE1,
            estimator: EstimatorConfig::default(),
            error_angle: ErrorAngle::Measured,
            geometry: Geometry::PAPER,
            trajectory: Trajectory::PaperCase2,
            scenario: "case2".into(),
            duration_s: 10.0,
            period_ms: 1.0,
            mode: Mode::Lockstep,
            max_voltage: 10.0,
            start_in: [5.0, 5.0],
            counts_per_rev: 4096,
            encoder_direction: [1, 1],
            guard: GuardLimits::default(),
            safety: SafetyConfig::default(),
            rt_priority: None,
            rt_spin_us: 0.0,
            cpu: None,
            overrun: OverrunPolicy::Skip,
            model: None,
            excitation: Excitation::default(),
            live: LiveLimits::default(),
            disturbance_starts_s: [vec![], vec![]],
        }
    }
}

impl ControllerConfig {
    /// The configuration stored in a log. Fields added since the log was written take their
    /// defaults, except the error angle and the overrun policy: logs from before they were
    /// settings used the estimator's angle and caught up after stalls, so they read as they
    /// ran.
    pub fn from_logged_json(json: &str) -> Result<Self, serde_json::Error> {
        let mut value: serde_json::Value = serde_json::from_str(json)?;
        if let Some(map) = value.as_object_mut() {
            map.entry("error_angle")
                .or_insert_with(|| serde_json::Value::from("estimated"));
            // Logs from before the overrun policy caught up after every stall.
            map.entry("overrun")
                .or_insert_with(|| serde_json::Value::from("catch-up"));
        }
        serde_json::from_value(value)
    }

    pub fn period_s(&self) -> f64 {
        self.period_ms / 1e3
    }

    /// The gains of joint `j` (0 or 1), with its own model's Km and Tm when it has one.
    pub fn joint_gains(&self, j: usize) -> Gains {
        match self.model {
            Some(m) => Gains {
                km: m[j].km,
                tm: m[j].tm,
                ..self.gains
            },
            None => self.gains,
        }
    }

    /// The model joint `j` assumes.
    pub fn joint_model(&self, j: usize) -> JointModel {
        let g = self.joint_gains(j);
        JointModel { km: g.km, tm: g.tm }
    }

    /// Number of control cycles in the run.
    pub fn cycles(&self) -> u64 {
        (self.duration_s / self.period_s()).round() as u64
    }

    /// Joint angles at power-up.
    pub fn start_angles(&self) -> Result<[f64; 2], ConfigError> {
        ik(
            &self.geometry,
            [self.start_in[0] * INCH, self.start_in[1] * INCH],
        )
        .map_err(ConfigError::StartPose)
    }

    /// Everything but the motion guard.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.gains.validate()?;
        self.live.validate()?;
        self.geometry.validate()?;
        self.trajectory.validate()?;
        // 0.5-10 ms is the range for a real bus (below 0.5 ms the frame plan does not fit
        // 1 Mbit/s); down to 0.2 ms is allowed for vcan and the user-space bus (benchmarks).
        if !(self.period_ms >= 0.2 && self.period_ms <= 10.0) {
            return Err(ConfigError::OutOfRange {
                name: "period".into(),
                value: self.period_ms,
                expected: "within 0.2-10 ms (0.5-10 ms on a real bus)".into(),
                unit: " ms",
            });
        }
        if !(self.rt_spin_us >= 0.0 && self.rt_spin_us * 1e-3 < self.period_ms) {
            return Err(ConfigError::OutOfRange {
                name: "the real-time spin".into(),
                value: self.rt_spin_us,
                expected: format!("within [0, period) = [0, {} us)", self.period_ms * 1e3),
                unit: " us",
            });
        }
        if !(self.duration_s.is_finite() && self.duration_s > 0.0 && self.duration_s <= 86_400.0) {
            return Err(ConfigError::range(
                "duration",
                self.duration_s,
                "within (0, 86400] s",
            ));
        }
        if !(self.max_voltage.is_finite() && self.max_voltage > 0.0 && self.max_voltage <= 24.0) {
            return Err(ConfigError::range(
                "max voltage",
                self.max_voltage,
                "within (0, 24] V",
            ));
        }
        if self.counts_per_rev == 0 {
            return Err(ConfigError::range("counts per revolution", 0.0, "positive"));
        }
        for d in self.encoder_direction {
            if d != 1 && d != -1 {
                return Err(ConfigError::range(
                    "encoder direction",
                    f64::from(d),
                    "1 or -1",
                ));
            }
        }
        self.estimator.validate(self.period_s())?;
        let s = &self.safety;
        if s.stale_cycles == 0 {
            return Err(ConfigError::range("stale_cycles", 0.0, "at least 1"));
        }
        let (lo, hi) = s.soft_limits_rad;
        if !(lo < 0.0 && hi > 0.0) {
            return Err(ConfigError::SoftLimits { lo, hi });
        }
        self.start_angles()?;
        if let Some(m) = &self.model {
            m[0].validate(0)?;
            m[1].validate(1)?;
        }
        self.excitation.check(
            [self.joint_model(0), self.joint_model(1)],
            self.period_s(),
            self.max_voltage,
            s.soft_limits_rad,
            s.max_speed_rad_s,
        )?;
        Ok(())
    }

    /// The kinematic guard over the whole motion, before anything moves: the straight segment
    /// from the start pose to the path's first point, then the path itself every period.
    pub fn check_motion(&self) -> Result<(), GuardError> {
        let g = &self.geometry;
        let start = [self.start_in[0] * INCH, self.start_in[1] * INCH];
        let first = self.trajectory.position(0.0).map(|j| j.v);
        for i in 0..=100 {
            let s = f64::from(i) / 100.0;
            let p = [
                start[0] + s * (first[0] - start[0]),
                start[1] + s * (first[1] - start[1]),
            ];
            check_point(g, &self.guard, 0.0, p).map_err(|e| match e {
                GuardError::Rejected {
                    x_in, y_in, detail, ..
                } => GuardError::Rejected {
                    t: 0.0,
                    x_in,
                    y_in,
                    detail: format!("on the way from the start pose to the path: {detail}"),
                },
            })?;
        }
        for k in 0..=self.cycles() {
            let t = k as f64 * self.period_s();
            let p = self.trajectory.position(t).map(|j| j.v);
            check_point(g, &self.guard, t, p)?;
        }
        Ok(())
    }
}
