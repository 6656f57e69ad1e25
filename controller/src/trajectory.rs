//! Desired end-effector paths, written over [`Jet`] so that velocity and acceleration are
//! exact, and the joint references θd, θ̇d, θ̈d derived from them through the inverse kinematics.

use crate::error::ConfigError;
use crate::jet::Jet;
use crate::kinematics::{ik_jet, Geometry, KinematicsError, INCH};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// A task-space path. Positions in inches (the paper's unit) in the fields, metres out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Trajectory {
    /// Case 1: X = sin(πt) + 5, Y = sin(πt − π/2) + 5 (inches).
    PaperCase1,
    /// Cases 2 and 3: X = sin(πt) + 0.5·sin(πt/2) + 5, Y = sin(πt − π/2) + 0.5·sin(πt/2 − π/2) + 5.
    PaperCase2,
    /// A circle traversed counter-clockwise, starting at angle `phase_rad`.
    Circle {
        center_in: [f64; 2],
        radius_in: f64,
        period_s: f64,
        #[serde(default)]
        phase_rad: f64,
    },
    /// A straight line with a smooth (quintic) start and stop, then held.
    Line {
        from_in: [f64; 2],
        to_in: [f64; 2],
        duration_s: f64,
    },
    /// Rest-to-rest moves through the points, `segment_s` each (quintic time scaling).
    PointToPoint {
        points_in: Vec<[f64; 2]>,
        segment_s: f64,
    },
    /// Waypoints (t, x, y) joined by a natural cubic spline (continuous acceleration); held
    /// after the last one.
    Waypoints {
        times_s: Vec<f64>,
        points_in: Vec<[f64; 2]>,
    },
}

fn quintic(s: Jet) -> Jet {
    // 10s³ − 15s⁴ + 6s⁵: zero speed and acceleration at both ends.
    s.powi(3) * 10.0 - s.powi(4) * 15.0 + s.powi(5) * 6.0
}

/// Time scaling from 0 to 1 over [0, duration], held at the ends.
fn smooth_progress(t: Jet, duration: f64) -> Jet {
    if t.v <= 0.0 {
        Jet::constant(0.0)
    } else if t.v >= duration {
        Jet::constant(1.0)
    } else {
        quintic(t / duration)
    }
}

impl Trajectory {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ConfigError::range(name, v, "positive"))
            }
        };
        match self {
            Trajectory::PaperCase1 | Trajectory::PaperCase2 => Ok(()),
            Trajectory::Circle {
                radius_in,
                period_s,
                ..
            } => {
                pos("radius_in", *radius_in)?;
                pos("period_s", *period_s)
            }
            Trajectory::Line { duration_s, .. } => pos("duration_s", *duration_s),
            Trajectory::PointToPoint {
                points_in,
                segment_s,
            } => {
                pos("segment_s", *segment_s)?;
                if points_in.len() < 2 {
                    return Err(ConfigError::Path(format!(
                        "point-to-point needs at least 2 points, got {}",
                        points_in.len()
                    )));
                }
                Ok(())
            }
            Trajectory::Waypoints { times_s, points_in } => {
                if times_s.len() != points_in.len() || times_s.len() < 2 {
                    return Err(ConfigError::Path(format!(
                        "waypoints need at least 2 times and as many points, got {} times and {} points",
                        times_s.len(),
                        points_in.len()
                    )));
                }
                if let Some(w) = times_s
                    .windows(2)
                    .find(|w| w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater))
                {
                    return Err(ConfigError::Path(format!(
                        "waypoint times must increase, got {} then {}",
                        w[0], w[1]
                    )));
                }
                Ok(())
            }
        }
    }

    /// The end of the motion (after which it holds still), if it has one.
    pub fn end_s(&self) -> Option<f64> {
        match self {
            Trajectory::Line { duration_s, .. } => Some(*duration_s),
            Trajectory::PointToPoint {
                points_in,
                segment_s,
            } => Some(*segment_s * (points_in.len() - 1) as f64),
            Trajectory::Waypoints { times_s, .. } => times_s.last().copied(),
            _ => None,
        }
    }

    /// The end-effector position (m) with its time derivatives at time `t` (s).
    pub fn position(&self, t: f64) -> [Jet; 2] {
        let tj = Jet::time(t);
        let inch = |p: [Jet; 2]| [p[0] * INCH, p[1] * INCH];
        match self {
            Trajectory::PaperCase1 => {
                let w = tj * PI;
                inch([w.sin() + 5.0, (w - PI / 2.0).sin() + 5.0])
            }
            Trajectory::PaperCase2 => {
                let w = tj * PI;
                let half = tj * (PI / 2.0);
                inch([
                    w.sin() + (half.sin() * 0.5) + 5.0,
                    (w - PI / 2.0).sin() + ((half - PI / 2.0).sin() * 0.5) + 5.0,
                ])
            }
            Trajectory::Circle {
                center_in,
                radius_in,
                period_s,
                phase_rad,
            } => {
                let a = tj * (2.0 * PI / period_s) + *phase_rad;
                inch([
                    a.cos() * *radius_in + center_in[0],
                    a.sin() * *radius_in + center_in[1],
                ])
            }
            Trajectory::Line {
                from_in,
                to_in,
                duration_s,
            } => {
                let s = smooth_progress(tj, *duration_s);
                inch([
                    s * (to_in[0] - from_in[0]) + from_in[0],
                    s * (to_in[1] - from_in[1]) + from_in[1],
                ])
            }
            Trajectory::PointToPoint {
                points_in,
                segment_s,
            } => {
                let n = points_in.len() - 1;
                let k = ((t / segment_s).floor().max(0.0) as usize).min(n - 1);
                let s = smooth_progress(tj - k as f64 * segment_s, *segment_s);
                let (a, b) = (points_in[k], points_in[k + 1]);
                inch([s * (b[0] - a[0]) + a[0], s * (b[1] - a[1]) + a[1]])
            }
            Trajectory::Waypoints { times_s, points_in } => {
                let xs: Vec<f64> = points_in.iter().map(|p| p[0]).collect();
                let ys: Vec<f64> = points_in.iter().map(|p| p[1]).collect();
                inch([spline(times_s, &xs, tj), spline(times_s, &ys, tj)])
            }
        }
    }

    /// Read waypoints from CSV text: a header, then rows `t_s,x_in,y_in`.
    pub fn waypoints_from_csv(text: &str) -> Result<Trajectory, ConfigError> {
        let mut times = vec![];
        let mut points = vec![];
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty()
                || line.starts_with('#')
                || n == 0 && line.chars().any(|c| c.is_ascii_alphabetic())
            {
                continue;
            }
            let cols: Vec<&str> = line.split(',').map(str::trim).collect();
            let parsed: Result<Vec<f64>, _> = cols.iter().map(|c| c.parse::<f64>()).collect();
            match parsed {
                Ok(v) if v.len() == 3 && v.iter().all(|x| x.is_finite()) => {
                    times.push(v[0]);
                    points.push([v[1], v[2]]);
                }
                _ => {
                    return Err(ConfigError::WaypointLine {
                        line: n + 1,
                        text: line.to_owned(),
                    })
                }
            }
        }
        let t = Trajectory::Waypoints {
            times_s: times,
            points_in: points,
        };
        t.validate()?;
        Ok(t)
    }
}

/// Natural cubic spline through (ts, ys), evaluated at t (held before the first and after the
/// last knot).
fn spline(ts: &[f64], ys: &[f64], t: Jet) -> Jet {
    let n = ts.len();
    if t.v <= ts[0] {
        return Jet::constant(ys[0]);
    }
    if t.v >= ts[n - 1] {
        return Jet::constant(ys[n - 1]);
    }
    // Second derivatives M with M0 = Mn-1 = 0 (tridiagonal, Thomas algorithm).
    let h: Vec<f64> = ts.windows(2).map(|w| w[1] - w[0]).collect();
    let mut m = vec![0.0; n];
    if n > 2 {
        let mut c = vec![0.0; n];
        let mut d = vec![0.0; n];
        for i in 1..n - 1 {
            let a = h[i - 1];
            let b = 2.0 * (h[i - 1] + h[i]);
            let cc = h[i];
            let r = 6.0 * ((ys[i + 1] - ys[i]) / h[i] - (ys[i] - ys[i - 1]) / h[i - 1]);
            let denom = b - a * c[i - 1];
            c[i] = cc / denom;
            d[i] = (r - a * d[i - 1]) / denom;
        }
        for i in (1..n - 1).rev() {
            m[i] = d[i] - c[i] * m[i + 1];
        }
    }
    let k = ts
        .windows(2)
        .position(|w| t.v >= w[0] && t.v < w[1])
        .unwrap_or(n - 2);
    let hk = h[k];
    let a = (Jet::constant(ts[k + 1]) - t) / hk;
    let b = (t - ts[k]) / hk;
    a * ys[k]
        + b * ys[k + 1]
        + (a.powi(3) - a) * (m[k] * hk * hk / 6.0)
        + (b.powi(3) - b) * (m[k + 1] * hk * hk / 6.0)
}

/// The joint reference at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointReference {
    pub theta: [f64; 2],
    pub theta_dot: [f64; 2],
    pub theta_ddot: [f64; 2],
    /// The desired end-effector position, m.
    pub position: [f64; 2],
}

/// θd, θ̇d, θ̈d at time t: the inverse kinematics applied to the path's jets.
pub fn joint_reference(
    g: &Geometry,
    traj: &Trajectory,
    t: f64,
) -> Result<JointReference, KinematicsError> {
    let [x, y] = traj.position(t);
    let [a, b] = ik_jet(g, x, y)?;
    Ok(JointReference {
        theta: [a.v, b.v],
        theta_dot: [a.d1, b.d1],
        theta_ddot: [a.d2, b.d2],
        position: [x.v, y.v],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_paths_start_where_the_formulas_say() {
        // Case 1 at t = 0: X = 5, Y = sin(−π/2) + 5 = 4 in. Case 2: X = 5, Y = 5 − 1 − 0.5 = 3.5 in.
        let p = Trajectory::PaperCase1.position(0.0);
        assert!((p[0].v - 5.0 * INCH).abs() < 1e-15 && (p[1].v - 4.0 * INCH).abs() < 1e-15);
        let p = Trajectory::PaperCase2.position(0.0);
        assert!((p[1].v - 3.5 * INCH).abs() < 1e-15);
        // dX/dt at 0 for case 1 is π in/s.
        assert!((Trajectory::PaperCase1.position(0.0)[0].d1 - PI * INCH).abs() < 1e-15);
    }

    #[test]
    fn spline_passes_through_its_waypoints() {
        let t =
            Trajectory::waypoints_from_csv("t_s,x_in,y_in\n0,5,5\n1,5.5,5.2\n2,5.2,4.6\n3,5,5\n")
                .unwrap();
        for (tt, x, y) in [
            (0.0, 5.0, 5.0),
            (1.0, 5.5, 5.2),
            (2.0, 5.2, 4.6),
            (2.9999999, 5.0, 5.0),
        ] {
            let p = t.position(tt);
            assert!(
                (p[0].v / INCH - x).abs() < 1e-5 && (p[1].v / INCH - y).abs() < 1e-5,
                "{tt}"
            );
        }
        assert!(Trajectory::waypoints_from_csv("t,x,y\n0,1,1\n0,2,2\n").is_err());
        let bad = Trajectory::waypoints_from_csv("t,x,y\n0,1\n").unwrap_err();
        assert!(bad.to_string().contains("line 2"), "{bad}");
    }
}
