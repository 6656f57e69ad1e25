//! The metrics of pantograph-model.md §5 on sampled signals (pure functions).

/// Root mean square.
pub fn rms(x: &[f64]) -> f64 {
    if x.is_empty() {
        return 0.0;
    }
    (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt()
}

/// Largest absolute value.
pub fn max_abs(x: &[f64]) -> f64 {
    x.iter().fold(0.0, |m, v| m.max(v.abs()))
}

/// Convergence time: the first t after which |e(t)| ≤ max(floor, share·|e(0)|) for all later
/// samples. None when the signal never settles.
pub fn convergence_time(t: &[f64], e: &[f64], floor: f64, share: f64) -> Option<f64> {
    let band = floor.max(share * e.first().map_or(0.0, |v| v.abs()));
    // Walk back from the end to the last sample outside the band.
    match e.iter().rposition(|v| v.abs() > band) {
        None => t.first().copied(),
        Some(i) if i + 1 < t.len() => Some(t[i + 1]),
        Some(_) => None,
    }
}

/// The pantograph-model.md §5 convergence time: band max(0.01 rad, 2 % of the initial error).
pub fn joint_convergence_time(t: &[f64], e: &[f64]) -> Option<f64> {
    convergence_time(t, e, 0.01, 0.02)
}

/// Total variation per second: Σ|x[k+1] − x[k]| / duration.
pub fn total_variation_per_s(x: &[f64], duration_s: f64) -> f64 {
    if duration_s <= 0.0 {
        return 0.0;
    }
    x.windows(2).map(|w| (w[1] - w[0]).abs()).sum::<f64>() / duration_s
}

/// Zero crossings per second with a hysteresis band: a crossing counts when the signal goes
/// from below −band to above +band or back.
pub fn zero_crossings_per_s(x: &[f64], band: f64, duration_s: f64) -> f64 {
    let mut side = 0i8;
    let mut n = 0u64;
    for &v in x {
        let s = if v > band {
            1
        } else if v < -band {
            -1
        } else {
            0
        };
        if s != 0 {
            if side != 0 && s != side {
                n += 1;
            }
            side = s;
        }
    }
    if duration_s > 0.0 {
        n as f64 / duration_s
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn sine_rms_is_amplitude_over_root_two() {
        let x: Vec<f64> = (0..10_000)
            .map(|k| 0.3 * (2.0 * PI * k as f64 / 1000.0).sin())
            .collect();
        assert!((rms(&x) - 0.3 / 2f64.sqrt()).abs() < 1e-9);
        assert!((max_abs(&x) - 0.3).abs() < 1e-6);
    }

    #[test]
    fn square_wave_total_variation() {
        // ±1 V at 5 Hz for 2 s: 20 edges of 2 V each (the first sample starts high).
        let x: Vec<f64> = (0..2000)
            .map(|k| if (k / 100) % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        assert!((total_variation_per_s(&x, 2.0) - 19.0 * 2.0 / 2.0).abs() < 1e-12);
        assert!((zero_crossings_per_s(&x, 0.1, 2.0) - 19.0 / 2.0).abs() < 1e-12);
    }

    #[test]
    fn settling_at_a_known_time() {
        let t: Vec<f64> = (0..1000).map(|k| k as f64 * 1e-3).collect();
        // 0.5 rad decaying with a 0.1 s time constant: inside 0.01 rad after 0.1·ln(50).
        let e: Vec<f64> = t.iter().map(|t| 0.5 * (-t / 0.1).exp()).collect();
        let ts = joint_convergence_time(&t, &e).unwrap();
        assert!((ts - 0.1 * 50f64.ln()).abs() < 1e-3, "{ts}");
        assert_eq!(convergence_time(&t, &vec![1.0; 1000], 0.01, 0.0), None);
    }
}
