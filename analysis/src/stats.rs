//! Order statistics shared by every figure of the tool (report, play, bench, conformance): one
//! definition of p50/p99, nearest rank.

use serde::Serialize;

#[derive(Debug, Clone, Copy, Serialize, Default, PartialEq)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// The nearest-rank index of quantile `p` in `n` sorted values.
fn rank(n: usize, p: f64) -> usize {
    ((n - 1) as f64 * p).round() as usize
}

impl Percentiles {
    /// p50 and p99 (nearest rank) and the maximum; selection, not a sort, as logs are long.
    /// All zero for no values.
    pub fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Self::default();
        }
        let mut v = values.to_vec();
        let (i50, i99) = (rank(v.len(), 0.5), rank(v.len(), 0.99));
        let (below, &mut p99, above) = v.select_nth_unstable_by(i99, f64::total_cmp);
        let max = above.iter().copied().fold(p99, f64::max);
        let p50 = if i50 == i99 {
            p99
        } else {
            *below.select_nth_unstable_by(i50, f64::total_cmp).1
        };
        Self { p50, p99, max }
    }
}

/// p5, p50 and p95 (nearest rank, as [`Percentiles`]) and the maximum of some values, with
/// their count: the spread of a metric over the runs of a campaign. All zero for no values.
#[derive(Debug, Clone, Copy, Serialize, Default, PartialEq)]
pub struct Spread {
    pub n: usize,
    pub p5: f64,
    pub p50: f64,
    pub p95: f64,
    pub max: f64,
}

impl Spread {
    /// Of the values that are numbers (NaN stands for a figure a run could not give).
    pub fn of(values: &[f64]) -> Self {
        let values: Vec<f64> = values.iter().copied().filter(|v| !v.is_nan()).collect();
        if values.is_empty() {
            return Self::default();
        }
        let q = quantiles(&values, &[0.05, 0.5, 0.95, 1.0]);
        Self {
            n: values.len(),
            p5: q[0],
            p50: q[1],
            p95: q[2],
            max: q[3],
        }
    }
}

/// Several quantiles at once (nearest rank, as [`Percentiles`]), from one sort: for the
/// tails beyond p99. All zero for no values.
pub fn quantiles(values: &[f64], ps: &[f64]) -> Vec<f64> {
    if values.is_empty() {
        return vec![0.0; ps.len()];
    }
    let mut v = values.to_vec();
    v.sort_unstable_by(f64::total_cmp);
    ps.iter().map(|&p| v[rank(v.len(), p)]).collect()
}

/// The median (nearest rank, as [`Percentiles::p50`]) of a few values, e.g. repeated timings.
/// Panics on none.
pub fn median(mut values: Vec<f64>) -> f64 {
    assert!(!values.is_empty(), "the median of no values");
    let i = rank(values.len(), 0.5);
    *values.select_nth_unstable_by(i, f64::total_cmp).1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_by_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        let p = Percentiles::of(&v);
        // Ranks round(99 · 0.5) = 50 and round(99 · 0.99) = 98, from 0.
        assert_eq!((p.p50, p.p99, p.max), (51.0, 99.0, 100.0));
        let mut shuffled = v.clone();
        shuffled.reverse();
        assert_eq!(Percentiles::of(&shuffled), p, "order does not matter");
        assert_eq!(Percentiles::of(&[]), Percentiles::default());
        let one = Percentiles::of(&[3.0]);
        assert_eq!((one.p50, one.p99, one.max), (3.0, 3.0, 3.0));
    }

    #[test]
    fn spread_by_nearest_rank() {
        let v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        let s = Spread::of(&v);
        // Ranks round(99 · 0.05) = 5, round(99 · 0.5) = 50, round(99 · 0.95) = 94, from 0.
        assert_eq!(
            (s.n, s.p5, s.p50, s.p95, s.max),
            (100, 6.0, 51.0, 95.0, 100.0)
        );
        assert_eq!(s.p50, Percentiles::of(&v).p50);
        assert_eq!(Spread::of(&[]), Spread::default());
        assert_eq!(Spread::of(&[f64::NAN, 2.0]).n, 1, "NaN is no figure");
    }

    #[test]
    fn quantiles_agree_with_percentiles() {
        let v: Vec<f64> = (1..=1000).rev().map(f64::from).collect();
        let q = quantiles(&v, &[0.5, 0.99, 0.999, 1.0]);
        let p = Percentiles::of(&v);
        assert_eq!((q[0], q[1], q[3]), (p.p50, p.p99, p.max));
        // Rank round(999 · 0.999) = 998, from 0.
        assert_eq!(q[2], 999.0);
        assert_eq!(quantiles(&[], &[0.5]), vec![0.0]);
    }

    #[test]
    fn median_agrees_with_p50() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        // Even counts take the upper middle value (rank round(1.5) = 2).
        assert_eq!(median(vec![4.0, 1.0, 3.0, 2.0]), 3.0);
        let v = vec![5.0, 9.0, 1.0, 7.0];
        assert_eq!(median(v.clone()), Percentiles::of(&v).p50);
    }
}
