//! The plant's exact step (a control period in one step when nothing nonlinear can act within
//! it) against its sub-steps: the same states within rounding and the same frames over long
//! runs, and sub-steps taken at every event that needs them. Which periods need them is worked
//! out here from the sub-stepped run's own trajectory and the schedules, not from the counters.

use plant_emulator::config::{AxisOverrides, EmulatorConfig, ScheduledDisturbance};
use plant_emulator::disturbance::Disturbance;
use plant_emulator::EmulatorNode;
use protocol::CanFrame;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use testkit::stand_in::Ctl;

/// One control period as the emulator ended it.
#[derive(Debug)]
struct Period {
    theta: [f64; 2],
    omega: [f64; 2],
    counts: Vec<i32>,
    at_stop: Vec<bool>,
    saturated: bool,
    output_enabled: bool,
    /// Every frame the emulator sent during the period and at its SYNC.
    frames: Vec<CanFrame>,
    exact_steps: u64,
    substeps: u64,
}

impl Period {
    fn exact(&self) -> bool {
        self.substeps == 0
    }
}

/// `cfg` in lock-step, enabled at 0, with `volts(k)` commanded for period k (none: no
/// command), the exact step on or off.
fn run(
    cfg: &EmulatorConfig,
    exact_step: bool,
    periods: usize,
    volts: impl Fn(usize) -> Option<[f64; 2]>,
) -> Vec<Period> {
    let mut node = EmulatorNode::new(EmulatorConfig {
        exact_step,
        ..cfg.clone()
    })
    .unwrap();
    let mut c = Ctl::default();
    node.startup();
    node.on_frame(&c.sync(0), 0);
    node.on_frame(&c.enable(), 0);
    node.drain_truth();
    (0..periods)
        .map(|k| {
            let mut frames = vec![];
            if let Some(v) = volts(k) {
                frames.extend(node.on_frame(&c.command(v), 0));
            }
            let before = node.plant_steps();
            frames.extend(node.on_frame(&c.sync((k + 1) as u16), 0));
            let after = node.plant_steps();
            let t = node
                .drain_truth()
                .pop()
                .expect("a truth record at each SYNC");
            Period {
                theta: [t.theta_rad[0], t.theta_rad[1]],
                omega: [t.omega_rad_s[0], t.omega_rad_s[1]],
                counts: t.counts,
                at_stop: t.at_stop,
                saturated: t.saturated,
                output_enabled: t.output_enabled,
                frames,
                exact_steps: after.exact_steps - before.exact_steps,
                substeps: after.substeps - before.substeps,
            }
        })
        .collect()
}

/// Both ways; asserts they agree (within 1e-12 on the state, exactly on the counts and the
/// frames) and that the reference never took an exact step. Returns (exact, reference).
fn both(
    cfg: &EmulatorConfig,
    periods: usize,
    volts: impl Fn(usize) -> Option<[f64; 2]>,
) -> (Vec<Period>, Vec<Period>) {
    let fast = run(cfg, true, periods, &volts);
    let reference = run(cfg, false, periods, &volts);
    for (k, (a, b)) in fast.iter().zip(&reference).enumerate() {
        assert_eq!(b.exact_steps, 0, "period {k}: the reference only sub-steps");
        for i in 0..2 {
            assert!(
                (a.theta[i] - b.theta[i]).abs() <= 1e-12
                    && (a.omega[i] - b.omega[i]).abs() <= 1e-12,
                "period {k}, axis {}: exact ({}, {}) vs sub-stepped ({}, {})",
                i + 1,
                a.theta[i],
                a.omega[i],
                b.theta[i],
                b.omega[i]
            );
        }
        assert_eq!(a.counts, b.counts, "period {k}: encoder counts");
        assert_eq!(a.at_stop, b.at_stop, "period {k}: at stop");
        assert_eq!(a.saturated, b.saturated, "period {k}: saturated");
        assert_eq!(a.frames, b.frames, "period {k}: frames sent");
    }
    (fast, reference)
}

/// Random held voltages: segments of 1–200 periods, some beyond the ±10 V saturation, some
/// inside the 0.2 V friction band, some in between.
fn random_volts(seed: u64, periods: usize) -> Vec<[f64; 2]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(periods);
    while out.len() < periods {
        let len = rng.random_range(1..=200);
        let mut v = [0.0; 2];
        for x in &mut v {
            *x = match rng.random_range(0..10) {
                0..=1 => rng.random_range(-0.3..0.3),
                2 => rng.random_range(-14.0..14.0),
                _ => rng.random_range(-6.0..6.0),
            };
        }
        out.extend(std::iter::repeat_n(v, len));
    }
    out.truncate(periods);
    out
}

fn on_both(d: Disturbance) -> ScheduledDisturbance {
    ScheduledDisturbance {
        axis: None,
        disturbance: d,
    }
}

fn on_axis(axis: u8, d: Disturbance) -> ScheduledDisturbance {
    ScheduledDisturbance {
        axis: Some(axis),
        disturbance: d,
    }
}

#[test]
fn long_random_runs_give_the_sub_stepped_states_counts_and_frames() {
    // Friction, near stops on axis 1, disturbance edges inside periods, and a sine at the end;
    // then the nominal plant, the paper's case-3 pulse, and the stops of axis 2 near.
    let realistic = EmulatorConfig {
        profile: "realistic".into(),
        axis1: AxisOverrides {
            stops_rad: Some((-0.6, 0.6)),
            ..Default::default()
        },
        disturbances: vec![
            on_axis(
                1,
                Disturbance::Impulse {
                    start_s: 1.23456,
                    end_s: 1.54321,
                    volts: 0.5,
                },
            ),
            on_axis(
                2,
                Disturbance::Step {
                    start_s: 3.21005,
                    volts: -0.3,
                },
            ),
            on_both(Disturbance::Sine {
                start_s: 9.0,
                amplitude_v: 0.3,
                freq_hz: 5.0,
                phase_rad: 0.0,
            }),
        ],
        ..Default::default()
    };
    let nominal = EmulatorConfig {
        axis2: AxisOverrides {
            stops_rad: Some((-0.4, 0.8)),
            ..Default::default()
        },
        disturbances: vec![on_both(Disturbance::PAPER_CASE3)],
        ..Default::default()
    };
    for (name, cfg, seed) in [("realistic", realistic, 7), ("nominal", nominal, 8)] {
        let volts = random_volts(seed, 10_000);
        let (fast, _) = both(&cfg, volts.len(), |k| Some(volts[k]));
        let exact = fast.iter().filter(|p| p.exact()).count();
        // Both ways must have been exercised for the comparison to mean anything.
        assert!(
            exact > 1000 && fast.len() - exact > 100,
            "{name}: {exact} of {} periods exact",
            fast.len()
        );
    }
}

#[test]
fn friction_sticking_and_breaking_away_are_sub_stepped() {
    let cfg = EmulatorConfig {
        profile: "realistic".into(),
        ..Default::default()
    };
    // Forward, reverse, a command inside the band (the shaft stops and sticks), forward again.
    let volts = |k: usize| {
        Some(match k {
            0..100 => [3.0, -2.0],
            100..200 => [-3.0, 2.0],
            200..300 => [0.1, -0.1],
            _ => [3.0, 3.0],
        })
    };
    let (fast, reference) = both(&cfg, 400, volts);
    let mut events = 0;
    for (k, p) in fast.iter().enumerate() {
        let start = if k == 0 {
            [0.0; 2]
        } else {
            reference[k - 1].omega
        };
        let end = reference[k].omega;
        // The sub-stepped run stuck, started from rest, or reversed within the period.
        let event = (0..2).any(|i| start[i] == 0.0 || end[i] == 0.0 || start[i] * end[i] < 0.0);
        // Clear of zero at both ends, with the same sign: the speed (monotonic within a
        // period) never reached zero.
        let clear = (0..2).all(|i| start[i] * end[i] > 0.0 && end[i].abs() > 1e-6);
        if event {
            events += 1;
            assert!(!p.exact(), "period {k}: friction acted, yet one exact step");
        } else if clear {
            assert!(
                p.exact() && p.exact_steps == 1,
                "period {k}: nothing nonlinear, yet {} sub-steps",
                p.substeps
            );
        }
    }
    // At least: the start from rest, each reversal's stop and restart, the stick in the band,
    // the last start.
    assert!(events >= 6, "{events} friction events");
}

#[test]
fn reaching_resting_on_and_leaving_a_stop_are_sub_stepped() {
    let stops = (-0.3, 0.3);
    let cfg = EmulatorConfig {
        axis1: AxisOverrides {
            stops_rad: Some(stops),
            ..Default::default()
        },
        axis2: AxisOverrides {
            stops_rad: Some(stops),
            ..Default::default()
        },
        ..Default::default()
    };
    let volts = |k: usize| {
        Some(match k {
            0..200 => [5.0, -5.0],
            200..400 => [-5.0, 5.0],
            _ => [0.0, 0.0],
        })
    };
    let (fast, reference) = both(&cfg, 500, volts);
    // Within one period of 1 ms a shaft moves at most 10 V · Km · 1 ms = 0.0153 rad.
    let far = |theta: f64| theta - stops.0 > 0.05 && stops.1 - theta > 0.05;
    let initial = cfg.initial_angles_rad;
    let mut at_stop_periods = 0;
    for (k, p) in fast.iter().enumerate() {
        let prev = (k > 0).then(|| &reference[k - 1]);
        let stop_at_start = prev.is_some_and(|r| r.at_stop.iter().any(|&s| s));
        let stop_at_end = reference[k].at_stop.iter().any(|&s| s);
        if stop_at_start || stop_at_end {
            at_stop_periods += 1;
            assert!(!p.exact(), "period {k}: at a stop, yet one exact step");
        }
        let relative = |r: &Period, i: usize| r.theta[i] - initial[i];
        let start_far = prev.is_none_or(|r| (0..2).all(|i| far(relative(r, i))));
        if start_far && (0..2).all(|i| far(relative(&reference[k], i))) {
            assert!(p.exact(), "period {k}: far from the stops, yet sub-stepped");
        }
    }
    // Both stops reached and rested on for a while.
    assert!(at_stop_periods > 100, "{at_stop_periods} periods at a stop");
    assert!(fast[199].at_stop.iter().all(|&s| s) && fast[399].at_stop.iter().all(|&s| s));
}

#[test]
fn a_disturbance_edge_within_a_period_is_sub_stepped_one_on_its_boundary_is_not() {
    let cfg = EmulatorConfig {
        disturbances: vec![
            // Edges at 2.05 and 6.05 ms: within periods 2 and 6.
            on_axis(
                1,
                Disturbance::Impulse {
                    start_s: 2.05e-3,
                    end_s: 6.05e-3,
                    volts: 0.5,
                },
            ),
            // On the boundary of period 10: the voltage is held through every period.
            on_axis(
                2,
                Disturbance::Step {
                    start_s: 10e-3,
                    volts: 0.5,
                },
            ),
            // A sine changes at every sub-step from its start, 20 ms, on.
            on_axis(
                2,
                Disturbance::Sine {
                    start_s: 20e-3,
                    amplitude_v: 0.1,
                    freq_hz: 50.0,
                    phase_rad: 0.0,
                },
            ),
        ],
        ..Default::default()
    };
    let (fast, _) = both(&cfg, 30, |_| Some([1.0, 1.0]));
    for (k, p) in fast.iter().enumerate() {
        let expect_sub = k == 2 || k == 6 || k >= 20;
        assert_eq!(!p.exact(), expect_sub, "period {k}: {p:?}");
    }
}

#[test]
fn a_timer_within_a_period_splits_it_into_exact_steps_at_the_sub_step_it_fires() {
    // The watchdog (2.5 ms after the last command, at the start of period 9) and the heartbeat
    // (every 3.35 ms) fire at the first sub-step end (0.1 ms grid) at or after they are due.
    let cfg = EmulatorConfig {
        watchdog_ms: 2.5,
        heartbeat_ms: 3.35,
        ..Default::default()
    };
    let periods = 16;
    let (fast, reference) = both(&cfg, periods, |k| (k < 10).then_some([2.0, -2.0]));
    let fires_ns = |due_ns: u64| due_ns.div_ceil(100_000) * 100_000;
    let mut split = vec![0usize; periods];
    let mut mark = |at_ns: u64| {
        // A timer on a period's end does not split it.
        if !at_ns.is_multiple_of(1_000_000) && ((at_ns / 1_000_000) as usize) < periods {
            split[(at_ns / 1_000_000) as usize] += 1;
        }
    };
    for j in 1..=5 {
        mark(fires_ns(j * 3_350_000));
    }
    let trip_ns = fires_ns(9_000_000 + 2_500_000);
    mark(trip_ns);
    for (k, p) in fast.iter().enumerate() {
        assert!(p.exact(), "period {k}: sub-stepped");
        assert_eq!(p.exact_steps, 1 + split[k] as u64, "period {k}");
    }
    assert!(split.iter().filter(|&&s| s > 0).count() >= 5);
    // The trip took the voltage off in period 11, in both runs.
    assert_eq!(trip_ns, 11_500_000);
    assert!(fast[10].output_enabled && !fast[11].output_enabled);
    assert!(!reference[11].output_enabled);
}

#[test]
fn a_saturated_command_is_one_held_input_and_keeps_the_exact_step() {
    // The amplifier clamps the command it holds for the whole period: one constant voltage,
    // so saturation cannot act within a period.
    let (fast, _) = both(&EmulatorConfig::default(), 40, |k| {
        Some(if k < 20 { [15.0, -12.0] } else { [3.0, -3.0] })
    });
    for (k, p) in fast.iter().enumerate() {
        assert_eq!(p.saturated, k < 20, "period {k}");
        assert!(p.exact() && p.exact_steps == 1, "period {k}");
    }
    // It did saturate: 20 ms at 10 V from rest, against the continuous solution.
    let (km, tm, t): (f64, f64, f64) = (1.53, 0.0254, 0.02);
    let expected = km * 10.0 * (t - tm * (1.0 - (-t / tm).exp()));
    let moved = fast[19].theta[0] - EmulatorConfig::default().initial_angles_rad[0];
    assert!((moved - expected).abs() < 1e-9, "{moved} vs {expected}");
}

#[test]
fn in_real_time_spans_of_any_length_give_the_sub_stepped_states() {
    // Frames at random node times: spans end off the 0.1 ms grid, partial sub-steps included.
    let cfg = EmulatorConfig {
        mode: plant_emulator::config::Mode::Realtime,
        profile: "realistic".into(),
        disturbances: vec![on_both(Disturbance::Impulse {
            start_s: 0.31234,
            end_s: 0.45678,
            volts: 0.4,
        })],
        ..Default::default()
    };
    let drive = |exact_step: bool| {
        let mut node = EmulatorNode::new(EmulatorConfig {
            exact_step,
            ..cfg.clone()
        })
        .unwrap();
        let mut c = Ctl::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        node.startup();
        node.on_frame(&c.enable(), 0);
        let mut now = 0u64;
        let mut states = vec![];
        for _ in 0..2000 {
            now += rng.random_range(50_000..1_500_000);
            let v = [rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0)];
            node.on_frame(&c.command(v), now);
            let a = node.axes();
            states.push([a[0].theta, a[0].omega, a[1].theta, a[1].omega]);
        }
        (states, node.plant_steps())
    };
    let (fast, steps) = drive(true);
    let (reference, _) = drive(false);
    for (k, (a, b)) in fast.iter().zip(&reference).enumerate() {
        for i in 0..4 {
            assert!((a[i] - b[i]).abs() <= 1e-12, "frame {k}: {a:?} vs {b:?}");
        }
    }
    // Both ways were taken.
    assert!(
        steps.exact_steps > 100 && steps.substeps > 1000,
        "{steps:?}"
    );
}
