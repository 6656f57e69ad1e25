//! The controller's mathematics against the spec's formulas and independent derivations.

use controller::estimator::{Estimator, EstimatorConfig};
use controller::kinematics::{condition_number, ik, jacobian, Geometry, INCH};
use controller::laws::{hsf, sgn, Gains, JointLaw, LawInput, LawKind};
use controller::trajectory::{joint_reference, Trajectory};
use std::f64::consts::PI;

/// θd by finite differences of order 8 (first derivative) and 6 (second) in step h.
fn fd_reference(g: &Geometry, traj: &Trajectory, t: f64, h: f64) -> ([f64; 2], [f64; 2]) {
    let theta = |t: f64| ik(g, traj.position(t).map(|j| j.v)).unwrap();
    let c1 = [4.0 / 5.0, -1.0 / 5.0, 4.0 / 105.0, -1.0 / 280.0];
    let c2 = [3.0 / 2.0, -3.0 / 20.0, 1.0 / 90.0];
    let mut d1 = [0.0; 2];
    let mut d2 = [0.0; 2];
    for j in 0..2 {
        d1[j] = (1..=4)
            .map(|k| c1[k - 1] * (theta(t + k as f64 * h)[j] - theta(t - k as f64 * h)[j]))
            .sum::<f64>()
            / h;
        d2[j] = ((1..=3)
            .map(|k| c2[k - 1] * (theta(t + k as f64 * h)[j] + theta(t - k as f64 * h)[j]))
            .sum::<f64>()
            - 49.0 / 18.0 * theta(t)[j])
            / (h * h);
    }
    (d1, d2)
}

#[test]
fn joint_references_match_high_order_finite_differences() {
    let g = Geometry::PAPER;
    let trajectories = [
        Trajectory::PaperCase1,
        Trajectory::PaperCase2,
        Trajectory::Circle {
            center_in: [5.0, 5.0],
            radius_in: 1.0,
            period_s: 3.0,
            phase_rad: 0.3,
        },
        Trajectory::Line {
            from_in: [4.5, 4.5],
            to_in: [5.5, 5.8],
            duration_s: 2.0,
        },
    ];
    for traj in &trajectories {
        for &t in &[0.37, 1.2, 2.9, 6.1] {
            if traj.end_s().is_some_and(|e| t + 0.01 > e) {
                continue;
            }
            let r = joint_reference(&g, traj, t).unwrap();
            let (d1, d2) = fd_reference(&g, traj, t, 1e-3);
            for j in 0..2 {
                assert!(
                    (r.theta_dot[j] - d1[j]).abs() < 1e-8,
                    "{traj:?} t={t} θ̇{j}: {} vs {}",
                    r.theta_dot[j],
                    d1[j]
                );
                assert!(
                    (r.theta_ddot[j] - d2[j]).abs() < 1e-5,
                    "{traj:?} t={t} θ̈{j}: {} vs {}",
                    r.theta_ddot[j],
                    d2[j]
                );
            }
            // θ̇d = J⁻¹·Ėd as the spec writes it.
            let e_dot = traj.position(t).map(|p| p.d1);
            let jm = jacobian(&g, r.theta).unwrap();
            let back = jm * nalgebra::Vector2::new(r.theta_dot[0], r.theta_dot[1]);
            assert!((back[0] - e_dot[0]).abs() < 1e-12 && (back[1] - e_dot[1]).abs() < 1e-12);
        }
    }
}

#[test]
fn paper_paths_stay_well_conditioned_in_the_chosen_mode() {
    // pantograph-model.md §2: the condition number stays below 1.6 along both paper paths.
    let g = Geometry::PAPER;
    for traj in [Trajectory::PaperCase1, Trajectory::PaperCase2] {
        let worst = (0..=4000)
            .map(|k| {
                let p = traj.position(k as f64 * 1e-3).map(|j| j.v);
                condition_number(&jacobian(&g, ik(&g, p).unwrap()).unwrap())
            })
            .fold(0.0, f64::max);
        assert!(worst < 1.6, "{traj:?}: {worst}");
    }
}

fn input(e: f64, e_dot: f64, theta_ddot_d: f64, omega_hat: f64) -> LawInput {
    LawInput {
        e,
        e_dot,
        theta_ddot_d,
        omega_hat,
        dt: 1e-3,
    }
}

#[test]
fn each_sliding_mode_law_is_its_formula() {
    let (km, tm) = (1.53, 0.0254);
    let b = tm / km;
    let cases = [
        (0.02, -0.3, 1.5, 0.8),
        (-0.004, 0.05, -3.0, -0.2),
        (0.0, 0.0, 0.0, 0.0),
        (0.3, 2.0, 0.0, 1.0),
    ];
    for (e, ed, tdd, w) in cases {
        let g = Gains::TABLE1;
        // SMC: λ = 14, K = 14.
        let s = ed + 14.0 * e;
        let ueq = b * (tdd + w / tm + 14.0 * ed);
        let expect = [
            (LawKind::SMC, ueq + b * 14.0 * sgn(s)),
            (
                LawKind::HSF_SMC,
                ueq + b * 6.5 * 14.0 * s.abs().powf(1.0 / s.abs().cosh()) * sgn(s),
            ),
            (
                LawKind::HSF_SMC_ADDITIVE,
                ueq + b * (14.0 * sgn(s) + 6.5 * s.abs().powf(1.0 / s.abs().cosh()) * sgn(s)),
            ),
            (
                LawKind::POWER_RATE,
                ueq + b * (140.0 * s.abs().powf(0.2) * sgn(s) + 50.0 * s),
            ),
        ];
        for (kind, u) in expect {
            let mut law = JointLaw::new(kind, g, 1e9);
            let out = law.step(&input(e, ed, tdd, w));
            assert!((out.s - s).abs() < 1e-15, "{kind:?}");
            assert!((out.u_eq - ueq).abs() < 1e-12, "{kind:?}");
            assert!(
                (out.u - u).abs() < 1e-12,
                "{kind:?} at S = {s}: {} vs {u}",
                out.u
            );
        }
    }
    assert_eq!(hsf(0.0), 0.0);
}

#[test]
fn table2_uses_its_own_gains_per_law() {
    let g = Gains::TABLE2;
    let (km, tm) = (1.53, 0.0254);
    let (e, ed) = (0.01, 0.1);
    // SMC with λ = 10, K = 0.14; HSF-SMC with λ = 14, K = 14, C1 = 27.
    let smc = JointLaw::new(LawKind::SMC, g, 1e9).step(&input(e, ed, 0.0, 0.0));
    let s = ed + 10.0 * e;
    assert!((smc.u - tm / km * (10.0 * ed + 0.14)).abs() < 1e-12 && (smc.s - s).abs() < 1e-15);
    let hsf_out = JointLaw::new(LawKind::HSF_SMC, g, 1e9).step(&input(e, ed, 0.0, 0.0));
    let s = ed + 14.0 * e;
    let expect = tm / km * (14.0 * ed + 27.0 * 14.0 * s.powf(1.0 / s.cosh()));
    assert!((hsf_out.u - expect).abs() < 1e-12);
}

#[test]
fn outputs_are_clamped_and_flagged() {
    let mut law = JointLaw::new(LawKind::SMC, Gains::TABLE1, 10.0);
    let out = law.step(&input(5.0, 50.0, 0.0, 0.0));
    assert!(out.u_raw > 10.0 && out.u == 10.0 && out.saturated);
    let out = law.step(&input(-5.0, -50.0, 0.0, 0.0));
    assert!(out.u == -10.0 && out.saturated);
}

#[test]
fn pid_integral_does_not_wind_up_while_saturated() {
    let g = Gains::TABLE1;
    let mut law = JointLaw::new(LawKind::PID, g, 1.0);
    // A large constant error saturates the output for a long time.
    for _ in 0..10_000 {
        law.step(&input(1.0, 0.0, 0.0, 0.0));
    }
    // Once the error reverses, the output follows at once: no wound-up integral holds it.
    let out = law.step(&input(-0.05, 0.0, 0.0, 0.0));
    let p = g.pid.kp * -0.05;
    assert!(out.u < 0.0, "u = {} (proportional part {p})", out.u);
}

/// Counts of a known motion θ(t) = A·sin(ωt), quantised like the encoder.
fn counts_of(t: f64, a: f64, w: f64) -> f64 {
    let res = 2.0 * PI / 4096.0;
    ((a * (w * t).sin()) / res).round() * res
}

#[test]
fn both_estimators_follow_a_known_motion() {
    let (km, tm, dt) = (1.53, 0.0254, 1e-3);
    let (a, w) = (0.3, 2.0 * PI);
    // The voltage that makes the model move so: u = (Tm·θ̈ + θ̇)/Km.
    let u_of = |t: f64| (tm * -a * w * w * (w * t).sin() + a * w * (w * t).cos()) / km;
    // The filtered difference's bound: one count per period through the filter's first step
    // (α = 1 − e^(−T/τ)) plus its lag of τ + T/2 on a speed of amplitude a·ω.
    let tau = 1.0 / (2.0 * PI * 50.0);
    let alpha = 1.0 - (-dt / tau).exp();
    let res = 2.0 * PI / 4096.0;
    let diff_bound = alpha * res / dt + a * w * w * (tau + dt / 2.0);
    let mut worsts = vec![];
    for (cfg, tol) in [
        // The observer has no lag and sees through the quantisation: a tenth of that bound.
        (
            EstimatorConfig::Observer {
                poles_hz: [25.0, 25.0],
            },
            diff_bound / 10.0,
        ),
        (
            EstimatorConfig::FilteredDifference { cutoff_hz: 50.0 },
            diff_bound,
        ),
    ] {
        let mut est = Estimator::new(cfg, km, tm, dt, 0.0);
        let mut worst: f64 = 0.0;
        let mut u_prev = 0.0;
        for k in 0..3000 {
            let t = k as f64 * dt;
            // The ZOH input over [t − T, t) is the voltage at t − T; the sinusoid's own voltage
            // is continuous, so the observer sees a small model mismatch, as in reality.
            let (_, omega) = est.update(counts_of(t, a, w), u_prev);
            u_prev = u_of(t);
            if t > 0.5 {
                worst = worst.max((omega - a * w * (w * t).cos()).abs());
            }
        }
        // Speed amplitude a·ω = 1.88 rad/s.
        println!("{cfg:?}: worst speed error after 0.5 s {worst:.4} rad/s (bound {tol:.4})");
        assert!(worst < tol, "{cfg:?}: {worst}");
        worsts.push(worst);
    }
    assert!(
        worsts[0] * 5.0 < worsts[1],
        "the observer must beat the filtered difference clearly"
    );
}

#[test]
fn the_start_pose_is_the_zero_of_the_encoders() {
    let cfg = controller::ControllerConfig::default();
    let start = cfg.start_angles().unwrap();
    assert!((start[0] - PI / 2.0).abs() < 1e-12 && (start[1] - PI).abs() < 1e-12);
    let core = controller::ControllerCore::new(cfg).unwrap();
    // A positive count is a positive (counter-clockwise) angle change.
    assert!(core.angle_of(0, 10) > start[0]);
    assert!((core.angle_of(1, -2048) - (PI - PI)).abs() < 1e-12);
    let _ = INCH;
}
