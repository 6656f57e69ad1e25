//! Plant identification, pure: one servo axis's Km, Tm and Coulomb band u_c (optionally an
//! input delay in whole periods and an encoder offset) fitted by least squares to logged
//! encoder angles, on the model of pantograph-model.md §1 driven by the logged commands.
//!
//! The fit is an output-error fit: the model is simulated from rest over each log with the
//! commands as sent (stepped exactly, zero-order hold, at a sub-step, with the emulator's own
//! friction and saturation logic from `plant_emulator::servo`), and the squared difference to
//! the measured angles is minimised by Levenberg-Marquardt, from a start given by an
//! equation-error (ARX) fit. Confidence intervals come from the Jacobian and the residual
//! variance; the frequency response of chirp and multisine logs from Welch's averaged spectra.

use nalgebra::{DMatrix, DVector};
use plant_emulator::servo::{Axis, AxisParams};
use rustfft::num_complex::Complex64;
use rustfft::FftPlanner;
use serde::Serialize;
use std::f64::consts::PI;
use thiserror::Error;

/// One log's data for one axis: the commands as sent and the measured angles relative to
/// the power-up pose (none where the feedback was lost), one per control period.
#[derive(Debug, Clone)]
pub struct Segment {
    pub u: Vec<f64>,
    pub theta: Vec<Option<f64>>,
}

/// What one axis is fitted from.
#[derive(Debug, Clone)]
pub struct AxisData {
    pub period_s: f64,
    /// Radians per encoder count (the quantisation the residual is judged against).
    pub rad_per_count: f64,
    pub segments: Vec<Segment>,
}

/// How to fit.
#[derive(Debug, Clone, Copy)]
pub struct FitOptions {
    /// Search an input delay of 0..=`MAX_DELAY` whole periods (else none).
    pub delay: bool,
    /// Fit an encoder offset (a constant added to the model's angle).
    pub offset: bool,
    /// Model sub-steps per control period.
    pub substeps: u32,
}

/// The largest input delay searched, periods.
pub const MAX_DELAY: usize = 5;
/// Fewer valid samples than this (0.3 s at 1 kHz) do not determine three parameters through
/// friction and quantisation.
pub const MIN_SAMPLES: usize = 300;
/// A shaft that moved less than this many counts was not excited (it sat in the friction
/// band, or the voltage was nothing).
pub const MIN_COUNTS: f64 = 20.0;

/// Why an axis cannot be identified from its logs.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum NotIdentifiable {
    #[error("too short: {samples} samples with feedback, at least {MIN_SAMPLES} needed")]
    TooShort { samples: usize },
    #[error("no voltage was applied (|u| = 0 throughout)")]
    NoVoltage,
    #[error("the shaft moved only {counts} counts (under {MIN_COUNTS}) with up to {peak_v} V applied: inside the friction band, or too little voltage")]
    NoMotion { counts: f64, peak_v: f64 },
    #[error("the fit did not settle on a physical plant (Km {km:.4}, Tm {tm:.5}): the log does not excite the dynamics")]
    Unphysical { km: f64, tm: f64 },
}

/// An estimate with its 95 % confidence half-width.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    pub value: f64,
    pub ci95: f64,
}

/// One axis's fit.
#[derive(Debug, Clone, Serialize)]
pub struct AxisFit {
    pub km: Estimate,
    pub tm: Estimate,
    pub coulomb_v: Estimate,
    pub delay_periods: usize,
    pub offset_rad: Option<Estimate>,
    /// RMS of measured minus fitted angle, rad.
    pub rms_residual_rad: f64,
    /// That RMS over the encoder's quantisation noise, (2π/CPR)/√12.
    pub residual_to_quantisation: f64,
    /// Share of the measured angle's variance the model explains.
    pub r_squared: f64,
    pub samples_used: usize,
    /// Cycles in the logs, with feedback or without.
    pub cycles: usize,
    pub fits: bool,
    pub verdict: String,
    /// The fitted model's angle at every cycle, per segment (for the overlay plot).
    #[serde(skip)]
    pub fitted: Vec<Vec<f64>>,
}

/// A residual this many times the quantisation noise still counts as a fit: a real rig adds
/// unmodelled effects (backlash, cogging, timing) the emulator does not have.
const FIT_RATIO: f64 = 5.0;

/// The plant's parameters. The fit moves them as a = 1/Tm, b = Km/Tm, c = Km·u_c/Tm (then
/// the offset), in which the speed's equation θ̈ = −a·θ̇ + b·u − c·sgn(θ̇) is linear: the
/// valleys along which Km, Tm and u_c trade for one another become straight.
#[derive(Debug, Clone, Copy)]
struct Params {
    km: f64,
    tm: f64,
    uc: f64,
    offset: f64,
}

impl Params {
    fn to_vec(self, offset: bool) -> Vec<f64> {
        let mut v = vec![
            1.0 / self.tm,
            self.km / self.tm,
            self.km * self.uc / self.tm,
        ];
        if offset {
            v.push(self.offset);
        }
        v
    }

    fn from_slice(p: &[f64]) -> Self {
        let (a, b, c) = (p[0], p[1], p[2]);
        Params {
            km: b / a,
            tm: 1.0 / a,
            uc: c / b,
            offset: p.get(3).copied().unwrap_or(0.0),
        }
    }

    /// Inside the physical range: positive gain and time constant, a non-negative band.
    fn clamped(mut self) -> Self {
        // NaN included: what is not positive is brought back.
        if self.tm.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            self.tm = 1e-5;
        }
        if self.km.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            self.km = 1e-6;
        }
        self.uc = self.uc.max(0.0);
        self
    }

    /// The gradients of Km, Tm and u_c with respect to the fit's (a, b, c).
    fn gradients(self) -> [[f64; 3]; 3] {
        let (a, b) = (1.0 / self.tm, self.km / self.tm);
        let c = self.uc * b;
        [
            [-b / (a * a), 1.0 / a, 0.0],
            [-1.0 / (a * a), 0.0, 0.0],
            [0.0, -c / (b * b), 1.0 / b],
        ]
    }
}

/// The model's angle at every cycle of a segment, from rest at the power-up pose.
fn simulate(p: Params, seg: &Segment, delay: usize, period_s: f64, substeps: u32) -> Vec<f64> {
    let params = AxisParams {
        km: p.km,
        tm: p.tm,
        coulomb_v: p.uc,
        // The commands were limited before they were sent; the model adds no limit of its own.
        saturation_v: f64::MAX,
        stops_rad: (f64::MIN, f64::MAX),
        ..AxisParams::NOMINAL
    };
    let mut axis = Axis::new(params, period_s / f64::from(substeps));
    let mut out = Vec::with_capacity(seg.u.len());
    for k in 0..seg.u.len() {
        out.push(axis.theta + p.offset);
        let u = if k >= delay { seg.u[k - delay] } else { 0.0 };
        for _ in 0..substeps {
            axis.substep(u, 0.0);
        }
    }
    out
}

/// What the fit minimises: the measured angle against the model's at every sample with
/// feedback, or (the first stage) their changes over `window` samples.
#[derive(Debug, Clone, Copy)]
struct Problem<'a> {
    data: &'a AxisData,
    delay: usize,
    substeps: u32,
    /// 0: absolute angles.
    window: usize,
    offset: bool,
}

impl Problem<'_> {
    /// Residuals (measured − model), all segments in order.
    fn residuals(&self, p: Params) -> Vec<f64> {
        let mut r = vec![];
        for seg in &self.data.segments {
            let model = simulate(p, seg, self.delay, self.data.period_s, self.substeps);
            if self.window == 0 {
                r.extend(
                    seg.theta
                        .iter()
                        .zip(&model)
                        .filter_map(|(m, y)| m.map(|m| m - y)),
                );
            } else {
                let w = self.window;
                r.extend((w..model.len()).filter_map(|k| {
                    let (a, b) = (seg.theta[k]?, seg.theta[k - w]?);
                    Some((a - b) - (model[k] - model[k - w]))
                }));
            }
        }
        r
    }
}

fn sum_sq(r: &[f64]) -> f64 {
    r.iter().map(|x| x * x).sum()
}

/// Solve the small system A·x = b (LU with partial pivoting); none when A is singular.
fn solve(a: Vec<Vec<f64>>, b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    DMatrix::from_fn(n, n, |r, c| a[r][c])
        .lu()
        .solve(&DVector::from_vec(b))
        .map(|x| x.as_slice().to_vec())
}

/// The inverse of a small matrix; none when it is singular.
fn inverse(a: &[Vec<f64>]) -> Option<Vec<Vec<f64>>> {
    let n = a.len();
    let inv = DMatrix::from_fn(n, n, |r, c| a[r][c]).try_inverse()?;
    Some(
        (0..n)
            .map(|r| (0..n).map(|c| inv[(r, c)]).collect())
            .collect(),
    )
}

/// The Jacobian of the residuals by central differences, one column per parameter. The steps
/// are wide (0.3 % of a and b, 10 mV of band): the model's stick-slip events make the
/// residuals jump at small scales, and a wide difference sees the trend through them.
fn jacobian(pb: &Problem, p: &[f64], _r0: &[f64]) -> Vec<Vec<f64>> {
    let steps = [
        p[0] * 3e-3,
        p[1] * 3e-3,
        p[1] * 1e-2,
        pb.data.rad_per_count * 0.3,
    ];
    (0..p.len())
        .map(|i| {
            let at = |s: f64| {
                let mut q = p.to_vec();
                q[i] += s;
                pb.residuals(Params::from_slice(&q))
            };
            let (hi, lo) = (at(steps[i]), at(-steps[i]));
            hi.iter()
                .zip(&lo)
                .map(|(a, b)| (a - b) / (2.0 * steps[i]))
                .collect()
        })
        .collect()
}

/// Levenberg-Marquardt from `start`: the parameters, the final residuals and J (columns).
fn levenberg_marquardt(pb: &Problem, start: Params) -> (Params, Vec<f64>, Vec<Vec<f64>>) {
    let mut p = start.to_vec(pb.offset);
    let mut r = pb.residuals(Params::from_slice(&p));
    let mut cost = sum_sq(&r);
    let mut lambda = 1e-3;
    let mut j = jacobian(pb, &p, &r);
    for _ in 0..80 {
        let m = p.len();
        // Normal equations of r(p + δ) ≈ r + J·δ: (JᵀJ + λ·diag)·δ = −Jᵀr.
        let jtj: Vec<Vec<f64>> = (0..m)
            .map(|a| (0..m).map(|b| dot(&j[a], &j[b])).collect())
            .collect();
        let jtr: Vec<f64> = (0..m).map(|a| -dot(&j[a], &r)).collect();
        let mut improved = false;
        while lambda < 1e12 {
            let mut a = jtj.clone();
            for (i, row) in a.iter_mut().enumerate() {
                row[i] += lambda * jtj[i][i].max(1e-30);
            }
            let Some(delta) = solve(a, jtr.clone()) else {
                lambda *= 10.0;
                continue;
            };
            let q: Vec<f64> = p.iter().zip(&delta).map(|(a, d)| a + d).collect();
            let qp = Params::from_slice(&q).clamped();
            let rq = pb.residuals(qp);
            let cq = sum_sq(&rq);
            if cq < cost {
                let rel = (cost - cq) / cost.max(1e-300);
                p = qp.to_vec(pb.offset);
                r = rq;
                cost = cq;
                lambda = (lambda / 3.0).max(1e-12);
                improved = rel > 1e-10;
                break;
            }
            lambda *= 4.0;
        }
        if !improved {
            break;
        }
        j = jacobian(pb, &p, &r);
    }
    (Params::from_slice(&p), r, j)
}

/// A compass search from `start`: each parameter in turn tried a step up and down, the steps
/// halved when nothing improves, down to 1e-4 of each (derivative-free, for where the model's
/// stick-slip events make the cost too rough for a Jacobian to point the way).
fn compass_search(pb: &Problem, start: Params) -> Params {
    let mut p = start.to_vec(pb.offset);
    let cost_of = |q: &[f64]| sum_sq(&pb.residuals(Params::from_slice(q).clamped()));
    let mut cost = cost_of(&p);
    let mut steps: Vec<f64> = p
        .iter()
        .enumerate()
        .map(|(i, v)| match i {
            2 => p[1] * 0.02,
            3 => pb.data.rad_per_count,
            _ => v.abs() * 0.01,
        })
        .collect();
    let floor: Vec<f64> = steps.iter().map(|s| s * 0.01).collect();
    while steps.iter().zip(&floor).any(|(s, f)| s > f) {
        let mut improved = false;
        for i in 0..p.len() {
            for dir in [1.0, -1.0] {
                let mut q = p.clone();
                q[i] += dir * steps[i];
                let c = cost_of(&q);
                if c < cost {
                    (p, cost, improved) = (q, c, true);
                    break;
                }
            }
        }
        if !improved {
            steps.iter_mut().for_each(|s| *s *= 0.5);
        }
    }
    Params::from_slice(&p).clamped()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Changes of the angle over these windows are fitted first, shortest first: the model's
/// speed forgets its start within a few Tm, its angle never does (a stick-slip event shifted
/// by one period offsets every later angle), so a fit of the changes converges from far away
/// where one of the angles stalls on a rough landscape. The angles themselves come last.
const WINDOWS_S: [f64; 2] = [0.02, 0.05];

/// The first stage's start: the nominal servo with some friction.
const START: Params = Params {
    km: 1.53,
    tm: 0.0254,
    uc: 0.1,
    offset: 0.0,
};

/// Check the data excite the axis at all, before any number is fitted.
fn check_excitation(data: &AxisData) -> Result<usize, NotIdentifiable> {
    let samples: usize = data
        .segments
        .iter()
        .map(|s| s.theta.iter().flatten().count())
        .sum();
    if samples < MIN_SAMPLES {
        return Err(NotIdentifiable::TooShort { samples });
    }
    let peak_v = data
        .segments
        .iter()
        .flat_map(|s| s.u.iter())
        .fold(0.0f64, |m, u| m.max(u.abs()));
    if peak_v == 0.0 {
        return Err(NotIdentifiable::NoVoltage);
    }
    let moved = data
        .segments
        .iter()
        .map(|s| {
            let (lo, hi) = s
                .theta
                .iter()
                .flatten()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &t| {
                    (lo.min(t), hi.max(t))
                });
            (hi - lo) / data.rad_per_count
        })
        .fold(0.0f64, f64::max);
    if moved < MIN_COUNTS {
        return Err(NotIdentifiable::NoMotion {
            counts: moved.round(),
            peak_v,
        });
    }
    Ok(samples)
}

/// Fit one axis.
pub fn fit_axis(data: &AxisData, opts: FitOptions) -> Result<AxisFit, NotIdentifiable> {
    let samples = check_excitation(data)?;
    let delays = if opts.delay { 0..=MAX_DELAY } else { 0..=0 };
    // (cost, delay, parameters, residuals, Jacobian) of the best delay so far.
    type Candidate = (f64, usize, Params, Vec<f64>, Vec<Vec<f64>>);
    let mut best: Option<Candidate> = None;
    for d in delays {
        let changes = |w: f64| Problem {
            data,
            delay: d,
            substeps: opts.substeps,
            window: ((w / data.period_s).round() as usize).max(1),
            offset: false,
        };
        let mut start = START;
        for w in WINDOWS_S {
            start = levenberg_marquardt(&changes(w), start).0;
        }
        start = compass_search(&changes(WINDOWS_S[1]), start);
        let angles = Problem {
            window: 0,
            offset: opts.offset,
            ..changes(0.0)
        };
        let (p, r, j) = levenberg_marquardt(&angles, start);
        let cost = sum_sq(&r);
        if best.as_ref().is_none_or(|b| cost < b.0) {
            best = Some((cost, d, p, r, j));
        }
    }
    let (cost, delay, p, r, j) = best.expect("at least one delay is tried");
    if !(p.km > 1e-3 && p.km < 1e3 && p.tm > 1e-4 && p.tm < 10.0) {
        return Err(NotIdentifiable::Unphysical { km: p.km, tm: p.tm });
    }
    let m = j.len();
    let n = r.len();
    let sigma2 = cost / (n - m) as f64;
    let jtj: Vec<Vec<f64>> = (0..m)
        .map(|a| (0..m).map(|b| dot(&j[a], &j[b])).collect())
        .collect();
    let cov = inverse(&jtj);
    // The delta method: var(f) = ∇fᵀ·Cov·∇f over (a, b, c); the offset is fitted as itself.
    let grads = p.gradients();
    let ci = |i: usize| {
        cov.as_ref().map_or(f64::INFINITY, |c| {
            let var = if i < 3 {
                let g = grads[i];
                (0..3)
                    .map(|r| (0..3).map(|k| g[r] * c[r][k] * g[k]).sum::<f64>())
                    .sum::<f64>()
            } else {
                c[i][i]
            };
            1.96 * (sigma2 * var).max(0.0).sqrt()
        })
    };
    let rms = (cost / n as f64).sqrt();
    let measured: Vec<f64> = data
        .segments
        .iter()
        .flat_map(|s| s.theta.iter().flatten().copied())
        .collect();
    let mean = measured.iter().sum::<f64>() / n as f64;
    let total: f64 = measured.iter().map(|y| (y - mean).powi(2)).sum();
    let r_squared = 1.0 - cost / total.max(1e-300);
    let quantisation = data.rad_per_count / 12f64.sqrt();
    let ratio = rms / quantisation;
    let (km, tm, uc) = (
        Estimate {
            value: p.km,
            ci95: ci(0),
        },
        Estimate {
            value: p.tm,
            ci95: ci(1),
        },
        Estimate {
            value: p.uc,
            ci95: ci(2),
        },
    );
    let fits = ratio <= FIT_RATIO && km.ci95 < 0.05 * km.value && tm.ci95 < 0.05 * tm.value;
    let verdict = if fits {
        format!("the model fits: residual {ratio:.2} x the encoder's quantisation noise")
    } else if ratio > FIT_RATIO {
        format!(
            "the model does not fit: residual {ratio:.1} x the quantisation noise (at most {FIT_RATIO} expected): dynamics the first-order model lacks, or a delay (--delay)"
        )
    } else {
        "the model fits but the log leaves Km or Tm uncertain by more than 5 %: excite more (a chirp, larger or longer)".into()
    };
    let fitted = data
        .segments
        .iter()
        .map(|s| simulate(p, s, delay, data.period_s, opts.substeps))
        .collect();
    Ok(AxisFit {
        km,
        tm,
        coulomb_v: uc,
        delay_periods: delay,
        offset_rad: opts.offset.then(|| Estimate {
            value: p.offset,
            ci95: ci(3),
        }),
        rms_residual_rad: rms,
        residual_to_quantisation: ratio,
        r_squared,
        samples_used: samples,
        cycles: data.segments.iter().map(|s| s.u.len()).sum(),
        fits,
        verdict,
        fitted,
    })
}

/// One point of a measured frequency response.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct FrequencyPoint {
    pub f_hz: f64,
    /// |Θ/U|, rad/V.
    pub magnitude: f64,
    pub phase_deg: f64,
    /// Magnitude-squared coherence of u and θ, 0-1.
    pub coherence: f64,
}

/// The frequency response θ/u of a segment by Welch's method (H1 = S_uθ/S_uu, Hann windows of
/// `nfft` samples, 75 % overlap, each detrended), with the coherence, in [f_lo, f_hi]. Missing
/// angles are interpolated linearly.
pub fn frequency_response(
    seg: &Segment,
    period_s: f64,
    nfft: usize,
    f_lo: f64,
    f_hi: f64,
) -> Vec<FrequencyPoint> {
    let theta = interpolate(&seg.theta);
    let n = theta.len().min(seg.u.len());
    if n < nfft {
        return vec![];
    }
    let hop = nfft / 4;
    let window: Vec<f64> = (0..nfft)
        .map(|i| 0.5 - 0.5 * (2.0 * PI * i as f64 / nfft as f64).cos())
        .collect();
    let fft = FftPlanner::new().plan_fft_forward(nfft);
    let half = nfft / 2;
    let (mut suu, mut syy) = (vec![0.0; half], vec![0.0; half]);
    let mut suy = vec![Complex64::new(0.0, 0.0); half];
    let mut start = 0;
    while start + nfft <= n {
        let spectrum = |x: &[f64]| {
            let detrended = detrend(x);
            let mut buf: Vec<Complex64> = detrended
                .iter()
                .zip(&window)
                .map(|(v, w)| Complex64::new(v * w, 0.0))
                .collect();
            fft.process(&mut buf);
            buf
        };
        let uf = spectrum(&seg.u[start..start + nfft]);
        let yf = spectrum(&theta[start..start + nfft]);
        for k in 0..half {
            suu[k] += uf[k].norm_sqr();
            syy[k] += yf[k].norm_sqr();
            suy[k] += uf[k].conj() * yf[k];
        }
        start += hop;
    }
    let df = 1.0 / (nfft as f64 * period_s);
    (1..half)
        .filter_map(|k| {
            let f = k as f64 * df;
            if f < f_lo || f > f_hi || suu[k] <= 0.0 {
                return None;
            }
            let h = suy[k] / suu[k];
            Some(FrequencyPoint {
                f_hz: f,
                magnitude: h.norm(),
                phase_deg: h.arg().to_degrees(),
                coherence: (suy[k].norm_sqr() / (suu[k] * syy[k])).min(1.0),
            })
        })
        .collect()
}

/// θ/u of the fitted model at `f_hz`: the exact discretisation at the control period,
/// C·(zI − Φ)⁻¹·Γ·z^(−delay) at z = e^(jωT), friction aside.
pub fn model_response(km: f64, tm: f64, delay: usize, period_s: f64, f_hz: f64) -> Complex64 {
    let h = period_s;
    let a = (-h / tm).exp();
    let (g1, g2) = (km * (h - tm * (1.0 - a)), km * (1.0 - a));
    let phi12 = tm * (1.0 - a);
    let z = Complex64::from_polar(1.0, 2.0 * PI * f_hz * h);
    // (zI − Φ)⁻¹ for Φ = [[1, φ12], [0, a]]: first row [1/(z−1), φ12/((z−1)(z−a))].
    let one = Complex64::new(1.0, 0.0);
    let th = g1 / (z - one) + phi12 * g2 / ((z - one) * (z - a));
    th * z.powi(-(delay as i32))
}

fn detrend(x: &[f64]) -> Vec<f64> {
    let n = x.len() as f64;
    let mt = (n - 1.0) / 2.0;
    let mx = x.iter().sum::<f64>() / n;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (i, v) in x.iter().enumerate() {
        let t = i as f64 - mt;
        sxy += t * (v - mx);
        sxx += t * t;
    }
    let slope = sxy / sxx;
    x.iter()
        .enumerate()
        .map(|(i, v)| v - mx - slope * (i as f64 - mt))
        .collect()
}

/// Missing samples filled in linearly between their neighbours (held at the ends).
fn interpolate(x: &[Option<f64>]) -> Vec<f64> {
    let known: Vec<(usize, f64)> = x
        .iter()
        .enumerate()
        .filter_map(|(i, v)| v.map(|v| (i, v)))
        .collect();
    if known.is_empty() {
        return vec![0.0; x.len()];
    }
    let mut out = Vec::with_capacity(x.len());
    let mut next = 0;
    for i in 0..x.len() {
        while next < known.len() && known[next].0 < i {
            next += 1;
        }
        out.push(
            match (next.checked_sub(1).map(|p| known[p]), known.get(next)) {
                (_, Some(&(k, v))) if k == i => v,
                (Some((i0, v0)), Some(&(i1, v1))) => {
                    v0 + (v1 - v0) * (i - i0) as f64 / (i1 - i0) as f64
                }
                (Some((_, v0)), None) => v0,
                (None, Some(&(_, v1))) => v1,
                (None, None) => 0.0,
            },
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A log of the model itself, quantised like the encoder: the fit gives back the
    /// parameters it was made with.
    fn synthetic(km: f64, tm: f64, uc: f64, delay: usize) -> AxisData {
        let period_s = 1e-3;
        let q = 2.0 * PI / 4096.0;
        let u: Vec<f64> = (0..4000)
            .map(|k| {
                let t = k as f64 * period_s;
                2.0 * (2.0 * PI * (0.5 + 2.0 * t) * t).cos()
            })
            .collect();
        let seg = Segment {
            u: u.clone(),
            theta: vec![None; u.len()],
        };
        let p = Params {
            km,
            tm,
            uc,
            offset: 0.0,
        };
        let truth = simulate(p, &seg, delay, period_s, 10);
        AxisData {
            period_s,
            rad_per_count: q,
            segments: vec![Segment {
                u,
                theta: truth
                    .iter()
                    .enumerate()
                    .map(|(k, t)| (k % 17 != 5).then_some((t / q).round() * q))
                    .collect(),
            }],
        }
    }

    #[test]
    fn the_fit_recovers_the_parameters_of_a_quantised_model_log() {
        let data = synthetic(1.79, 0.048, 0.2, 0);
        let opts = FitOptions {
            delay: false,
            offset: false,
            substeps: 10,
        };
        let fit = fit_axis(&data, opts).unwrap();
        let shown = (fit.km, fit.tm, fit.coulomb_v, fit.residual_to_quantisation);
        assert!((fit.km.value / 1.79 - 1.0).abs() < 0.005, "{shown:?}");
        assert!((fit.tm.value / 0.048 - 1.0).abs() < 0.005, "{shown:?}");
        assert!((fit.coulomb_v.value - 0.2).abs() < 0.01, "{shown:?}");
        // Quantisation alone: the residual is about q/√12.
        assert!(fit.residual_to_quantisation < 1.5 && fit.fits, "{shown:?}");
        // One sample in 17 has no feedback.
        assert_eq!(fit.samples_used, 4000 - (4000 + 11) / 17);
        let delayed = fit_axis(
            &synthetic(1.53, 0.0254, 0.0, 2),
            FitOptions {
                delay: true,
                ..opts
            },
        )
        .unwrap();
        assert_eq!(delayed.delay_periods, 2);
    }

    #[test]
    fn a_shaft_inside_the_friction_band_is_not_identifiable() {
        let mut data = synthetic(1.53, 0.0254, 0.2, 0);
        for s in &mut data.segments {
            s.u.iter_mut().for_each(|u| *u *= 0.05);
            s.theta.iter_mut().for_each(|t| *t = t.map(|_| 0.0));
        }
        let opts = FitOptions {
            delay: false,
            offset: false,
            substeps: 10,
        };
        assert!(matches!(
            fit_axis(&data, opts),
            Err(NotIdentifiable::NoMotion { .. })
        ));
        data.segments[0].theta.truncate(100);
        data.segments[0].u.truncate(100);
        assert!(matches!(
            fit_axis(&data, opts),
            Err(NotIdentifiable::TooShort { .. })
        ));
    }

    #[test]
    fn the_model_response_is_the_continuous_one_well_below_nyquist() {
        let (km, tm) = (1.53, 0.0254);
        for f in [0.5, 2.0, 10.0] {
            let w = 2.0 * PI * f;
            let cont =
                Complex64::new(km, 0.0) / (Complex64::new(0.0, w) * Complex64::new(1.0, w * tm));
            let d = model_response(km, tm, 0, 1e-3, f);
            // The zero-order hold adds half a period of delay: e^(−jωT/2).
            let hold = Complex64::from_polar(1.0, -w * 0.5e-3);
            assert!(((d - cont * hold).norm() / cont.norm()) < 2e-3, "{f} Hz");
        }
    }
}
