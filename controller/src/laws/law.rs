//! The laws themselves: sgn and the hyperbolic-secant function, what a law sees and produces,
//! the sliding-mode family over its reaching laws Q(S), PID, and a joint's law with its state.

use super::*;

/// sgn with sgn(0) = 0.
pub fn sgn(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// |S|^sech(|S|)·sgn(S): ≈ S near 0 (continuous), ≈ sgn(S) far from 0.
pub fn hsf(s: f64) -> f64 {
    let a = s.abs();
    if a == 0.0 {
        return 0.0;
    }
    a.powf(1.0 / a.cosh()) * sgn(s)
}

/// What the law sees at one step, for one joint.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LawInput {
    pub e: f64,
    pub e_dot: f64,
    pub theta_ddot_d: f64,
    pub omega_hat: f64,
    /// Control period, s (PID integration).
    pub dt: f64,
}

/// What the law produced.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LawOutput {
    pub s: f64,
    pub u_eq: f64,
    pub u_sw: f64,
    /// u_eq + u_sw (or the PID sum) before the voltage limit.
    pub u_raw: f64,
    /// After the voltage limit.
    pub u: f64,
    pub saturated: bool,
}

impl LawOutput {
    /// The parts with `u_raw` limited to ±`max_voltage`.
    pub fn limited(s: f64, u_eq: f64, u_sw: f64, u_raw: f64, max_voltage: f64) -> Self {
        LawOutput {
            s,
            u_eq,
            u_sw,
            u_raw,
            u: u_raw.clamp(-max_voltage, max_voltage),
            saturated: u_raw.abs() > max_voltage,
        }
    }
}

/// One joint's law, with its state (the PID integral) inside; built by its [`LawSpec`].
pub trait Law: LawClone + fmt::Debug + Send + Sync {
    fn step(&mut self, input: &LawInput) -> LawOutput;
    /// Take new gains from the next step on, keeping the law's state (a live gain change).
    fn retune(&mut self, gains: &Gains);
}

/// Cloning a boxed law (a controller is cloned with its laws' state); every `Law + Clone` has it.
pub trait LawClone {
    fn clone_box(&self) -> Box<dyn Law>;
}

impl<T: Law + Clone + 'static> LawClone for T {
    fn clone_box(&self) -> Box<dyn Law> {
        Box::new(self.clone())
    }
}

impl Clone for Box<dyn Law> {
    fn clone(&self) -> Self {
        self.clone_box()
    }
}

/// The reaching law Q(S) of a sliding-mode law, with the slope λ of its surface.
pub trait Reaching: fmt::Debug + Clone + Send + Sync + 'static {
    fn lambda(&self) -> f64;
    fn q(&self, s: f64) -> f64;
    /// Take this law's section of `gains`.
    fn retune(&mut self, gains: &Gains);
}

/// A sliding-mode law: u = u_eq + (Tm/Km)·Q(S), S = ė + λ·e.
#[derive(Debug, Clone)]
pub struct SlidingMode<R> {
    reaching: R,
    km: f64,
    tm: f64,
    max_voltage: f64,
}

impl<R: Reaching> SlidingMode<R> {
    pub fn new(reaching: R, gains: &Gains, max_voltage: f64) -> Self {
        Self {
            reaching,
            km: gains.km,
            tm: gains.tm,
            max_voltage,
        }
    }
}

impl<R: Reaching> Law for SlidingMode<R> {
    fn step(&mut self, i: &LawInput) -> LawOutput {
        let b = self.tm / self.km;
        let lambda = self.reaching.lambda();
        let s = i.e_dot + lambda * i.e;
        let u_eq = b * (i.theta_ddot_d + i.omega_hat / self.tm + lambda * i.e_dot);
        let u_sw = b * self.reaching.q(s);
        LawOutput::limited(s, u_eq, u_sw, u_eq + u_sw, self.max_voltage)
    }

    fn retune(&mut self, gains: &Gains) {
        self.reaching.retune(gains);
        self.km = gains.km;
        self.tm = gains.tm;
    }
}

/// Classic SMC: Q(S) = K·sgn(S).
#[derive(Debug, Clone)]
pub struct Smc(pub SmcGains);

impl Reaching for Smc {
    fn lambda(&self) -> f64 {
        self.0.lambda
    }
    fn q(&self, s: f64) -> f64 {
        self.0.k * sgn(s)
    }
    fn retune(&mut self, g: &Gains) {
        self.0 = g.smc;
    }
}

/// The paper's HSF-SMC, product form: Q(S) = C1·K·|S|^sech(|S|)·sgn(S).
#[derive(Debug, Clone)]
pub struct HsfSmc(pub HsfGains);

impl Reaching for HsfSmc {
    fn lambda(&self) -> f64 {
        self.0.lambda
    }
    fn q(&self, s: f64) -> f64 {
        self.0.c1 * self.0.k * hsf(s)
    }
    fn retune(&mut self, g: &Gains) {
        self.0 = g.hsf;
    }
}

/// HSF-SMC, additive variant: Q(S) = K·sgn(S) + C1·|S|^sech(|S|)·sgn(S).
#[derive(Debug, Clone)]
pub struct HsfSmcAdditive(pub HsfGains);

impl Reaching for HsfSmcAdditive {
    fn lambda(&self) -> f64 {
        self.0.lambda
    }
    fn q(&self, s: f64) -> f64 {
        self.0.k * sgn(s) + self.0.c1 * hsf(s)
    }
    fn retune(&mut self, g: &Gains) {
        self.0 = g.hsf;
    }
}

/// Power-rate reaching SMC (stands for the paper's ASMC), surface slope c:
/// Q(S) = k·|S|^α·sgn(S) + n·S.
#[derive(Debug, Clone)]
pub struct PowerRate(pub PowerRateGains);

impl Reaching for PowerRate {
    fn lambda(&self) -> f64 {
        self.0.c
    }
    fn q(&self, s: f64) -> f64 {
        let g = self.0;
        g.k * s.abs().powf(g.alpha) * sgn(s) + g.n * s
    }
    fn retune(&mut self, g: &Gains) {
        self.0 = g.power_rate;
    }
}

/// PID with anti-windup by conditional integration.
#[derive(Debug, Clone)]
pub struct Pid {
    gains: PidGains,
    /// S is reported with the SMC surface, for comparable plots.
    report_lambda: f64,
    max_voltage: f64,
    integral: f64,
}

impl Pid {
    pub fn new(gains: &Gains, max_voltage: f64) -> Self {
        Self {
            gains: gains.pid,
            report_lambda: gains.smc.lambda,
            max_voltage,
            integral: 0.0,
        }
    }
}

impl Law for Pid {
    fn step(&mut self, i: &LawInput) -> LawOutput {
        let pid = self.gains;
        let p = pid.kp * i.e + pid.kd * i.e_dot;
        let candidate = self.integral + i.e * i.dt;
        let u_try = p + pid.ki * candidate;
        // The integral only grows while the output is inside the limit, or when the error
        // pulls it back.
        if u_try.abs() <= self.max_voltage || sgn(i.e) != sgn(u_try) {
            self.integral = candidate;
        }
        let u_raw = p + pid.ki * self.integral;
        let s = i.e_dot + self.report_lambda * i.e;
        LawOutput::limited(s, p, pid.ki * self.integral, u_raw, self.max_voltage)
    }

    fn retune(&mut self, gains: &Gains) {
        self.gains = gains.pid;
        self.report_lambda = gains.smc.lambda;
    }
}

/// One joint's controller: the law of `kind`, with its state.
#[derive(Debug, Clone)]
pub struct JointLaw {
    kind: LawKind,
    law: Box<dyn Law>,
}

impl JointLaw {
    pub fn new(kind: LawKind, gains: Gains, max_voltage: f64) -> Self {
        Self {
            kind,
            law: (kind.spec().build)(&gains, max_voltage),
        }
    }

    /// A joint running `law` in place of `kind`'s (an excitation program), reported as `kind`.
    pub fn with_law(kind: LawKind, law: Box<dyn Law>) -> Self {
        Self { kind, law }
    }

    pub fn kind(&self) -> LawKind {
        self.kind
    }

    pub fn step(&mut self, input: &LawInput) -> LawOutput {
        self.law.step(input)
    }

    pub fn retune(&mut self, gains: &Gains) {
        self.law.retune(gains)
    }
}
