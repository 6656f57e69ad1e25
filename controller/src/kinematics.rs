//! Kinematics of the five-bar pantograph (pantograph-model.md §2).
//!
//! Base joints A = (0, 0) and B = (d, 0); proximal links AC, BD of length L driven by the
//! servos; distal links CE, DE of length L meet at the end-effector E. θ1 is the angle of AC
//! and θ2 of BD, both from +x, counter-clockwise. Units: m and rad.

use crate::error::ConfigError;
use crate::jet::Jet;
use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Inches to metres.
pub const INCH: f64 = 0.0254;

/// Link lengths, base distance and working mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Geometry {
    /// Length of every link, m.
    pub link: f64,
    /// Distance between the base joints, m.
    pub base: f64,
    /// Working-mode signs of the inverse kinematics (σ1, σ2) and of the forward (σ).
    pub sigma1: i8,
    pub sigma2: i8,
    pub sigma: i8,
}

impl Geometry {
    /// The paper's robot: L = 5 in, d = 2L, the well-conditioned mode σ1 = σ2 = σ = +1.
    pub const PAPER: Geometry = Geometry {
        link: 5.0 * INCH,
        base: 10.0 * INCH,
        sigma1: 1,
        sigma2: 1,
        sigma: 1,
    };
    /// The coaxial parallelogram: d = 0, σ1 = +1, σ2 = −1.
    pub const PARALLELOGRAM: Geometry = Geometry {
        link: 5.0 * INCH,
        base: 0.0,
        sigma1: 1,
        sigma2: -1,
        sigma: 1,
    };

    pub fn preset(name: &str) -> Option<Geometry> {
        match name {
            "paper" => Some(Self::PAPER),
            "parallelogram" => Some(Self::PARALLELOGRAM),
            _ => None,
        }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.link.is_finite() && self.link > 0.0) {
            return Err(ConfigError::range("link length", self.link, "positive"));
        }
        if !(self.base.is_finite() && self.base >= 0.0 && self.base < 4.0 * self.link) {
            return Err(ConfigError::range("base distance", self.base, "in [0, 4L)"));
        }
        for (n, s) in [
            ("sigma1", self.sigma1),
            ("sigma2", self.sigma2),
            ("sigma", self.sigma),
        ] {
            if s != 1 && s != -1 {
                return Err(ConfigError::range(n, f64::from(s), "1 or -1"));
            }
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum KinematicsError {
    #[error("({x:.4}, {y:.4}) m is out of reach of arm {arm}: distance {rho:.4} m not inside (0, {max:.4}) m")]
    OutOfReach {
        arm: u8,
        x: f64,
        y: f64,
        rho: f64,
        max: f64,
    },
    #[error("joint angles ({t1:.4}, {t2:.4}) rad put the elbows {rho:.4} m apart, beyond 2L = {max:.4} m")]
    ElbowsApart {
        t1: f64,
        t2: f64,
        rho: f64,
        max: f64,
    },
}

/// Inverse kinematics over jets: E(t) with its derivatives gives θ(t) with its derivatives.
pub fn ik_jet(g: &Geometry, ex: Jet, ey: Jet) -> Result<[Jet; 2], KinematicsError> {
    let two_l = 2.0 * g.link;
    let rho1 = (ex * ex + ey * ey).sqrt();
    let bx = ex - g.base;
    let rho2 = (bx * bx + ey * ey).sqrt();
    for (arm, rho) in [(1u8, rho1.v), (2, rho2.v)] {
        if !(rho > 0.0 && rho < two_l) {
            return Err(KinematicsError::OutOfReach {
                arm,
                x: ex.v,
                y: ey.v,
                rho,
                max: two_l,
            });
        }
    }
    let t1 = ey.atan2(ex) + (rho1 / two_l).acos() * f64::from(g.sigma1);
    let t2 = ey.atan2(bx) + (rho2 / two_l).acos() * f64::from(g.sigma2);
    Ok([t1, t2])
}

/// Inverse kinematics of a point.
pub fn ik(g: &Geometry, e: [f64; 2]) -> Result<[f64; 2], KinematicsError> {
    let [a, b] = ik_jet(g, Jet::constant(e[0]), Jet::constant(e[1]))?;
    Ok([a.v, b.v])
}

/// The elbows C and D of a joint pose.
pub fn elbows(g: &Geometry, theta: [f64; 2]) -> ([f64; 2], [f64; 2]) {
    let c = [g.link * theta[0].cos(), g.link * theta[0].sin()];
    let d = [g.base + g.link * theta[1].cos(), g.link * theta[1].sin()];
    (c, d)
}

/// Forward kinematics, with h (the distance from the elbows' midpoint to E: 0 at a Type II
/// singularity).
pub fn fk_with_h(g: &Geometry, theta: [f64; 2]) -> Result<([f64; 2], f64), KinematicsError> {
    let (c, d) = elbows(g, theta);
    let (dx, dy) = (d[0] - c[0], d[1] - c[1]);
    let rho = (dx * dx + dy * dy).sqrt();
    let max = 2.0 * g.link;
    if !(rho > 0.0 && rho < max) {
        return Err(KinematicsError::ElbowsApart {
            t1: theta[0],
            t2: theta[1],
            rho,
            max,
        });
    }
    let m = [(c[0] + d[0]) / 2.0, (c[1] + d[1]) / 2.0];
    let h = (g.link * g.link - rho * rho / 4.0).sqrt();
    let n = [-dy / rho, dx / rho];
    let s = f64::from(g.sigma);
    Ok(([m[0] + s * h * n[0], m[1] + s * h * n[1]], h))
}

pub fn fk(g: &Geometry, theta: [f64; 2]) -> Result<[f64; 2], KinematicsError> {
    fk_with_h(g, theta).map(|(e, _)| e)
}

/// The Jacobian dE = J·dθ, from A·dE = B·dθ with A = [(E−C)ᵀ; (E−D)ᵀ] and
/// B = diag((E−C)·∂C/∂θ1, (E−D)·∂D/∂θ2).
pub fn jacobian(g: &Geometry, theta: [f64; 2]) -> Result<Matrix2<f64>, KinematicsError> {
    let e = fk(g, theta)?;
    let (c, d) = elbows(g, theta);
    let ec = [e[0] - c[0], e[1] - c[1]];
    let ed = [e[0] - d[0], e[1] - d[1]];
    let a = Matrix2::new(ec[0], ec[1], ed[0], ed[1]);
    let dc = [-g.link * theta[0].sin(), g.link * theta[0].cos()];
    let dd = [-g.link * theta[1].sin(), g.link * theta[1].cos()];
    let b = Matrix2::new(
        ec[0] * dc[0] + ec[1] * dc[1],
        0.0,
        0.0,
        ed[0] * dd[0] + ed[1] * dd[1],
    );
    let a_inv = a.try_inverse().ok_or(KinematicsError::ElbowsApart {
        t1: theta[0],
        t2: theta[1],
        rho: 0.0,
        max: 0.0,
    })?;
    Ok(a_inv * b)
}

/// The 2-norm condition number of the Jacobian (∞ at a singularity).
pub fn condition_number(j: &Matrix2<f64>) -> f64 {
    let sv = j.singular_values();
    let (hi, lo) = (sv.max(), sv.min());
    if lo <= 0.0 {
        f64::INFINITY
    } else {
        hi / lo
    }
}

/// Limits of the motion guard.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GuardLimits {
    /// Type I margin: each ρi must stay within (margin, 2L − margin), m.
    pub reach_margin_m: f64,
    /// Type II margin: h must stay above this share of L.
    pub min_h_fraction: f64,
    /// Largest condition number of the Jacobian allowed.
    pub max_condition: f64,
}

impl Default for GuardLimits {
    fn default() -> Self {
        // The paper's paths stay below 1.6 and the start transient near 1.7 (model notes);
        // 4 leaves room for other paths while keeping speed amplification bounded.
        Self {
            reach_margin_m: 0.005,
            min_h_fraction: 0.1,
            max_condition: 4.0,
        }
    }
}

/// Why the guard refused a motion, and where.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GuardError {
    #[error("at t = {t:.3} s, ({x_in:.3}, {y_in:.3}) in: {detail}")]
    Rejected {
        t: f64,
        x_in: f64,
        y_in: f64,
        detail: String,
    },
}

/// Check one task-space point against the guard; `t` only labels the error.
pub fn check_point(
    g: &Geometry,
    limits: &GuardLimits,
    t: f64,
    e: [f64; 2],
) -> Result<[f64; 2], GuardError> {
    let err = |detail: String| GuardError::Rejected {
        t,
        x_in: e[0] / INCH,
        y_in: e[1] / INCH,
        detail,
    };
    // A NaN fails every comparison below, so it would pass them all.
    if !(e[0].is_finite() && e[1].is_finite()) {
        return Err(err(format!(
            "the point ({}, {}) m is not finite",
            e[0], e[1]
        )));
    }
    let two_l = 2.0 * g.link;
    let rho1 = (e[0] * e[0] + e[1] * e[1]).sqrt();
    let rho2 = ((e[0] - g.base).powi(2) + e[1] * e[1]).sqrt();
    for (arm, rho) in [(1, rho1), (2, rho2)] {
        if rho <= limits.reach_margin_m || rho >= two_l - limits.reach_margin_m {
            return Err(err(format!(
                "arm {arm} reach {:.3} in is within {:.3} in of its limits (0, {:.3}) in (Type I singularity or out of the workspace)",
                rho / INCH,
                limits.reach_margin_m / INCH,
                two_l / INCH
            )));
        }
    }
    let theta = ik(g, e).map_err(|e| err(e.to_string()))?;
    let (_, h) = fk_with_h(g, theta).map_err(|e| err(e.to_string()))?;
    if h < limits.min_h_fraction * g.link {
        return Err(err(format!(
            "distal links nearly collinear (h = {:.3} in < {:.3} in): Type II singularity",
            h / INCH,
            limits.min_h_fraction * g.link / INCH
        )));
    }
    let j = jacobian(g, theta).map_err(|e| err(e.to_string()))?;
    let k = condition_number(&j);
    if k > limits.max_condition {
        return Err(err(format!(
            "Jacobian condition number {k:.2} exceeds the limit {:.2}",
            limits.max_condition
        )));
    }
    Ok(theta)
}

/// Joint speed from a task-space velocity: θ̇ = J⁻¹·Ė.
pub fn joint_velocity(
    g: &Geometry,
    theta: [f64; 2],
    e_dot: [f64; 2],
) -> Result<[f64; 2], KinematicsError> {
    let j = jacobian(g, theta)?;
    let inv = j.try_inverse().ok_or(KinematicsError::ElbowsApart {
        t1: theta[0],
        t2: theta[1],
        rho: 0.0,
        max: 0.0,
    })?;
    let v = inv * Vector2::new(e_dot[0], e_dot[1]);
    Ok([v[0], v[1]])
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    #[test]
    fn the_start_pose_of_the_spec() {
        // pantograph-model.md §2: at E = (5, 5) in, θ1 = 90°, θ2 = 180°, C = (0, 5), D = (5, 0).
        let g = Geometry::PAPER;
        let t = ik(&g, [5.0 * INCH, 5.0 * INCH]).unwrap();
        assert!(
            (t[0] - FRAC_PI_2).abs() < 1e-12 && (t[1] - PI).abs() < 1e-12,
            "{t:?}"
        );
        let (c, d) = elbows(&g, t);
        assert!((c[0]).abs() < 1e-12 && (c[1] - 5.0 * INCH).abs() < 1e-12);
        assert!((d[0] - 5.0 * INCH).abs() < 1e-12 && d[1].abs() < 1e-12);
        let e = fk(&g, t).unwrap();
        assert!((e[0] - 5.0 * INCH).abs() < 1e-12 && (e[1] - 5.0 * INCH).abs() < 1e-12);
    }

    #[test]
    fn fk_inverts_ik_in_both_presets() {
        for g in [Geometry::PAPER, Geometry::PARALLELOGRAM] {
            for &(x, y) in &[(5.0, 5.0), (4.2, 6.1), (6.0, 4.5), (3.0, 7.0)] {
                let e = [x * INCH, y * INCH];
                let t = ik(&g, e).unwrap();
                let back = fk(&g, t).unwrap();
                assert!(
                    (back[0] - e[0]).abs() < 1e-12 && (back[1] - e[1]).abs() < 1e-12,
                    "{g:?} {e:?} {back:?}"
                );
            }
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let g = Geometry::PAPER;
        let t = ik(&g, [4.5 * INCH, 5.5 * INCH]).unwrap();
        let j = jacobian(&g, t).unwrap();
        let h = 1e-6;
        for col in 0..2 {
            let mut p = t;
            let mut m = t;
            p[col] += h;
            m[col] -= h;
            let (ep, em) = (fk(&g, p).unwrap(), fk(&g, m).unwrap());
            for row in 0..2 {
                let fd = (ep[row] - em[row]) / (2.0 * h);
                assert!(
                    (j[(row, col)] - fd).abs() < 1e-8,
                    "J[{row},{col}] {} vs {fd}",
                    j[(row, col)]
                );
            }
        }
    }

    #[test]
    fn the_guard_names_where_and_why() {
        let g = Geometry::PAPER;
        let limits = GuardLimits::default();
        assert!(check_point(&g, &limits, 0.0, [5.0 * INCH, 5.0 * INCH]).is_ok());
        let far = check_point(&g, &limits, 1.5, [5.0 * INCH, 14.0 * INCH])
            .unwrap_err()
            .to_string();
        assert!(
            far.contains("t = 1.500 s")
                && far.contains("(5.000, 14.000) in")
                && far.contains("reach"),
            "{far}"
        );
        let origin = check_point(&g, &limits, 0.0, [0.01 * INCH, 0.0])
            .unwrap_err()
            .to_string();
        assert!(origin.contains("arm 1"), "{origin}");
    }

    #[test]
    fn a_point_that_is_not_finite_is_rejected_not_passed() {
        let g = Geometry::PAPER;
        let limits = GuardLimits::default();
        for e in [
            [f64::NAN, 5.0 * INCH],
            [5.0 * INCH, f64::NAN],
            [f64::INFINITY, 5.0 * INCH],
        ] {
            let why = check_point(&g, &limits, 2.0, e).unwrap_err().to_string();
            assert!(
                why.contains("t = 2.000 s") && why.contains("not finite"),
                "{why}"
            );
        }
    }
}
