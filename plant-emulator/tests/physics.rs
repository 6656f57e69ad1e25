//! The servo model's nonlinear parts, with numbers derived here from the model.

use plant_emulator::servo::{Axis, AxisParams};

const WIDE: (f64, f64) = (-1e6, 1e6);

fn axis(p: AxisParams) -> Axis {
    Axis::new(p, 1e-4)
}

#[test]
fn the_amplifier_saturates_and_says_so() {
    let mut a = axis(AxisParams {
        stops_rad: WIDE,
        ..AxisParams::NOMINAL
    });
    let r = a.substep(12.0, 0.0);
    assert_eq!((r.applied_v, r.saturated), (10.0, true));
    let r = a.substep(-7.5, 0.0);
    assert_eq!((r.applied_v, r.saturated), (-7.5, false));
    let six = axis(AxisParams {
        saturation_v: 6.0,
        ..AxisParams::NOMINAL
    });
    assert_eq!(six.amplify(-8.0), (-6.0, true));
    // Saturated long enough, the speed tends to Km·10 V.
    for _ in 0..20_000 {
        a.substep(50.0, 0.0);
    }
    assert!((a.omega - 1.53 * 10.0).abs() < 1e-6);
}

#[test]
fn coulomb_friction_sticks_inside_the_band_and_breaks_away_above() {
    let p = AxisParams {
        coulomb_v: 0.2,
        stops_rad: WIDE,
        ..AxisParams::NOMINAL
    };
    let mut a = axis(p);
    for _ in 0..1000 {
        a.substep(0.19, 0.0);
    }
    assert_eq!(
        (a.theta, a.omega),
        (0.0, 0.0),
        "0.19 V is inside the 0.2 V band"
    );
    // Above the band it moves as if driven by u − u_c: final speed Km·(0.5 − 0.2).
    for _ in 0..20_000 {
        a.substep(0.5, 0.0);
    }
    assert!((a.omega - 1.53 * 0.3).abs() < 1e-6, "{}", a.omega);
    // Released, it slows under friction alone and sticks: the speed never reverses.
    let mut min_speed = f64::INFINITY;
    for _ in 0..20_000 {
        a.substep(0.0, 0.0);
        min_speed = min_speed.min(a.omega);
    }
    assert_eq!(a.omega, 0.0);
    assert!(min_speed >= 0.0);
    let rest = a.theta;
    for _ in 0..1000 {
        a.substep(-0.15, 0.0);
    }
    assert_eq!(a.theta, rest, "stuck again inside the band");
}

#[test]
fn a_hard_stop_holds_the_shaft_until_driven_back() {
    let p = AxisParams {
        stops_rad: (-0.1, 0.1),
        ..AxisParams::NOMINAL
    };
    let mut a = axis(p);
    for _ in 0..10_000 {
        a.substep(5.0, 0.0);
    }
    assert_eq!((a.theta, a.omega, a.at_stop), (0.1, 0.0, 1));
    a.substep(5.0, 0.0);
    assert_eq!(
        (a.theta, a.at_stop),
        (0.1, 1),
        "pushed into the stop it stays"
    );
    a.substep(-5.0, 0.0);
    assert!(
        a.theta < 0.1 && a.omega < 0.0 && a.at_stop == 0,
        "driven back it leaves"
    );
}

#[test]
fn the_encoder_quantises_to_the_nearest_count_with_its_direction() {
    let res = 2.0 * std::f64::consts::PI / 4096.0;
    let mut a = axis(AxisParams::NOMINAL);
    for (theta, counts) in [
        (0.0, 0),
        (0.49 * res, 0),
        (0.51 * res, 1),
        (-2.5 * res, -3),
        (100.2 * res, 100),
    ] {
        a.theta = theta;
        assert_eq!(a.encoder_counts(), (counts, false), "θ = {theta}");
    }
    let mut rev = axis(AxisParams {
        encoder_direction: -1,
        counts_per_rev: 8192,
        ..AxisParams::NOMINAL
    });
    rev.theta = 10.0 * res;
    assert_eq!(rev.encoder_counts().0, -20);
    rev.theta = 100.0;
    assert_eq!(
        rev.encoder_counts(),
        (i16::MIN, true),
        "clamped to the wire's range and flagged"
    );
}

#[test]
fn a_small_positive_command_gives_a_positive_speed() {
    let mut a = axis(AxisParams::NOMINAL);
    a.substep(0.05, 0.0);
    assert!(a.omega > 0.0 && a.theta > 0.0);
}
