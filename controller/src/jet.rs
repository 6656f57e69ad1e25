//! Second-order forward-mode automatic differentiation: a value with its first and second
//! time derivatives. Trajectories and the inverse kinematics are written once over [`Jet`],
//! so θd, θ̇d and θ̈d come out exact (to rounding) from the task-space path.

use std::ops::{Add, Div, Mul, Neg, Sub};

/// (f, f', f'') of a function of time at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jet {
    pub v: f64,
    pub d1: f64,
    pub d2: f64,
}

impl Jet {
    pub const fn constant(v: f64) -> Self {
        Self {
            v,
            d1: 0.0,
            d2: 0.0,
        }
    }

    /// The time variable itself: t, dt/dt = 1, d²t/dt² = 0.
    pub const fn time(t: f64) -> Self {
        Self {
            v: t,
            d1: 1.0,
            d2: 0.0,
        }
    }

    /// Apply a scalar function with derivative `f1` and second derivative `f2` at `self.v`.
    fn chain(self, f: f64, f1: f64, f2: f64) -> Self {
        Self {
            v: f,
            d1: f1 * self.d1,
            d2: f2 * self.d1 * self.d1 + f1 * self.d2,
        }
    }

    pub fn sin(self) -> Self {
        let (s, c) = self.v.sin_cos();
        self.chain(s, c, -s)
    }

    pub fn cos(self) -> Self {
        let (s, c) = self.v.sin_cos();
        self.chain(c, -s, -c)
    }

    pub fn sqrt(self) -> Self {
        let r = self.v.sqrt();
        self.chain(r, 0.5 / r, -0.25 / (r * self.v))
    }

    pub fn acos(self) -> Self {
        let q = 1.0 - self.v * self.v;
        self.chain(self.v.acos(), -1.0 / q.sqrt(), -self.v / (q * q.sqrt()))
    }

    pub fn powi(self, n: i32) -> Self {
        let x = self.v;
        let n_f = f64::from(n);
        self.chain(
            x.powi(n),
            n_f * x.powi(n - 1),
            n_f * (n_f - 1.0) * x.powi(n - 2),
        )
    }

    /// atan2(self, x) with derivatives: d = (x·y' − y·x')/(x² + y²).
    pub fn atan2(self, x: Jet) -> Self {
        let y = self;
        let r2 = x.v * x.v + y.v * y.v;
        let num1 = x.v * y.d1 - y.v * x.d1;
        let d1 = num1 / r2;
        let num2 = x.v * y.d2 - y.v * x.d2;
        let r2_dot = 2.0 * (x.v * x.d1 + y.v * y.d1);
        let d2 = num2 / r2 - num1 * r2_dot / (r2 * r2);
        Self {
            v: y.v.atan2(x.v),
            d1,
            d2,
        }
    }
}

impl Add for Jet {
    type Output = Jet;
    fn add(self, o: Jet) -> Jet {
        Jet {
            v: self.v + o.v,
            d1: self.d1 + o.d1,
            d2: self.d2 + o.d2,
        }
    }
}

impl Sub for Jet {
    type Output = Jet;
    fn sub(self, o: Jet) -> Jet {
        Jet {
            v: self.v - o.v,
            d1: self.d1 - o.d1,
            d2: self.d2 - o.d2,
        }
    }
}

impl Neg for Jet {
    type Output = Jet;
    fn neg(self) -> Jet {
        Jet {
            v: -self.v,
            d1: -self.d1,
            d2: -self.d2,
        }
    }
}

impl Mul for Jet {
    type Output = Jet;
    fn mul(self, o: Jet) -> Jet {
        Jet {
            v: self.v * o.v,
            d1: self.d1 * o.v + self.v * o.d1,
            d2: self.d2 * o.v + 2.0 * self.d1 * o.d1 + self.v * o.d2,
        }
    }
}

impl Div for Jet {
    type Output = Jet;
    fn div(self, o: Jet) -> Jet {
        let inv = o.chain(1.0 / o.v, -1.0 / (o.v * o.v), 2.0 / (o.v * o.v * o.v));
        self * inv
    }
}

impl Add<f64> for Jet {
    type Output = Jet;
    fn add(self, c: f64) -> Jet {
        Jet {
            v: self.v + c,
            ..self
        }
    }
}

impl Sub<f64> for Jet {
    type Output = Jet;
    fn sub(self, c: f64) -> Jet {
        Jet {
            v: self.v - c,
            ..self
        }
    }
}

impl Mul<f64> for Jet {
    type Output = Jet;
    fn mul(self, c: f64) -> Jet {
        Jet {
            v: self.v * c,
            d1: self.d1 * c,
            d2: self.d2 * c,
        }
    }
}

impl Div<f64> for Jet {
    type Output = Jet;
    fn div(self, c: f64) -> Jet {
        self * (1.0 / c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Central differences of order 8 in step h for f', and order 6 for f''.
    fn fd(f: impl Fn(f64) -> f64, t: f64, h: f64) -> (f64, f64) {
        let c1 = [4.0 / 5.0, -1.0 / 5.0, 4.0 / 105.0, -1.0 / 280.0];
        let d1: f64 = (1..=4)
            .map(|k| c1[k - 1] * (f(t + k as f64 * h) - f(t - k as f64 * h)))
            .sum::<f64>()
            / h;
        let c2 = [3.0 / 2.0, -3.0 / 20.0, 1.0 / 90.0];
        let d2: f64 = ((1..=3)
            .map(|k| c2[k - 1] * (f(t + k as f64 * h) + f(t - k as f64 * h)))
            .sum::<f64>()
            - 49.0 / 18.0 * f(t))
            / (h * h);
        (d1, d2)
    }

    #[test]
    fn derivatives_match_high_order_finite_differences() {
        let g = |t: Jet| {
            ((t * 3.0).sin() + Jet::constant(2.0))
                .sqrt()
                .atan2(t.cos() + 1.5)
                / (t * t + 1.0)
                + (t * 0.3).acos()
        };
        let gf = |t: f64| {
            ((3.0 * t).sin() + 2.0).sqrt().atan2(t.cos() + 1.5) / (t * t + 1.0) + (0.3 * t).acos()
        };
        for &t in &[0.1, 0.7, 1.9] {
            let j = g(Jet::time(t));
            let (d1, d2) = fd(gf, t, 1e-3);
            assert!((j.v - gf(t)).abs() < 1e-14);
            assert!((j.d1 - d1).abs() < 1e-9, "d1 {} vs {d1}", j.d1);
            assert!((j.d2 - d2).abs() < 1e-6, "d2 {} vs {d2}", j.d2);
        }
    }
}
