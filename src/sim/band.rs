//! Zero-phase band filters of a trace, for vibration figures a drives engineer would use:
//! belt torque band-passed to the belt's band (4-40 Hz), to the band of each belt mode (Ω0, Ω02
//! ±20 %), the inverter's torque above the belt band.
//!
//! The filter is applied in the frequency domain: the signal is extended at both ends by its odd
//! reflection (so that the ends join without a step, as `scipy.signal.filtfilt` pads), Fourier
//! transformed (rustfft), multiplied by a real gain and transformed back. A real gain is zero
//! phase by construction: a component in the pass band comes back with its amplitude and its
//! timing, one outside does not come back. The gain is 1 inside `[f_lo, f_hi]`, 0 outside, with
//! raised-cosine edges `±EDGE` (relative) about each corner (0.5 at the corner), narrow enough
//! for the ±20 % mode bands and smooth enough not to ring far.

use rustfft::num_complex::Complex;
use rustfft::FftPlanner;

/// Half width of the raised-cosine edges, relative to the corner frequency.
pub const EDGE: f64 = 0.1;

/// Gain of the band `[f_lo, f_hi]` at `f` (Hz); `f_hi = ∞` is a high-pass.
pub fn gain(f: f64, f_lo: f64, f_hi: f64) -> f64 {
    let edge = |f: f64, corner: f64, rising: bool| {
        let (a, b) = (corner * (1.0 - EDGE), corner * (1.0 + EDGE));
        let x = ((f - a) / (b - a)).clamp(0.0, 1.0);
        // Flat outside the edge (no cosine for the thousands of bins there).
        let up = if x == 0.0 {
            0.0
        } else if x == 1.0 {
            1.0
        } else {
            0.5 - 0.5 * (std::f64::consts::PI * x).cos()
        };
        if rising {
            up
        } else {
            1.0 - up
        }
    };
    let lo = if f_lo > 0.0 { edge(f, f_lo, true) } else { 1.0 };
    let hi = if f_hi.is_finite() {
        edge(f, f_hi, false)
    } else {
        1.0
    };
    lo * hi
}

/// `x`, sampled every `dt_s`, filtered to the band `[f_lo, f_hi]` Hz, zero phase.
pub fn band_pass(x: &[f64], dt_s: f64, f_lo: f64, f_hi: f64) -> Vec<f64> {
    band_pass_many(&mut FftPlanner::new(), x, dt_s, &[(f_lo, f_hi)])
        .pop()
        .unwrap_or_default()
}

/// `x` filtered to each of `bands`, zero phase: one forward transform for all of them, and the
/// planner's plans (by length) shared with the caller's other signals.
pub fn band_pass_many(
    planner: &mut FftPlanner<f64>,
    x: &[f64],
    dt_s: f64,
    bands: &[(f64, f64)],
) -> Vec<Vec<f64>> {
    let n = x.len();
    if n < 2 || dt_s.is_nan() || dt_s <= 0.0 {
        return bands.iter().map(|_| vec![0.0; n]).collect();
    }
    // Odd reflection at both ends: x(−k) = 2 x(0) − x(k), x(n−1+k) = 2 x(n−1) − x(n−1−k).
    let (first, last) = (x[0], x[n - 1]);
    let mut ext: Vec<Complex<f64>> = Vec::with_capacity(3 * n - 2);
    ext.extend((1..n).rev().map(|k| Complex::new(2.0 * first - x[k], 0.0)));
    ext.extend(x.iter().map(|&v| Complex::new(v, 0.0)));
    ext.extend(
        (0..n - 1)
            .rev()
            .map(|k| Complex::new(2.0 * last - x[k], 0.0)),
    );
    let m = ext.len();
    planner.plan_fft_forward(m).process(&mut ext);
    let inverse = planner.plan_fft_inverse(m);
    let df = 1.0 / (m as f64 * dt_s);
    let mut work = vec![Complex::new(0.0, 0.0); m];
    bands
        .iter()
        .map(|&(f_lo, f_hi)| {
            for (k, (w, c)) in work.iter_mut().zip(&ext).enumerate() {
                // Bin k and bin m − k are the same frequency, ±.
                let f = df * k.min(m - k) as f64;
                *w = *c * gain(f, f_lo, f_hi);
            }
            inverse.process(&mut work);
            work[n - 1..2 * n - 1]
                .iter()
                .map(|c| c.re / m as f64)
                .collect()
        })
        .collect()
}

/// RMS of `x` over the samples with `t` in `[t0, t1)` (None: no sample there).
pub fn window_rms(t: &[f64], x: &[f64], t0: f64, t1: f64) -> Option<f64> {
    let (mut s, mut n) = (0.0, 0usize);
    for (&t, &v) in t.iter().zip(x) {
        if t >= t0 && t < t1 {
            s += v * v;
            n += 1;
        }
    }
    (n > 0).then(|| (s / n as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// Known sinusoids in and out of each band, on a ramp: each band's RMS is that of its own
    /// sinusoids to 2 %, and an in-band sinusoid comes back in place (zero phase).
    #[test]
    fn bands_recover_their_sinusoids_and_keep_their_phase() {
        let dt = 5e-4;
        let t: Vec<f64> = (0..5000).map(|k| k as f64 * dt).collect();
        let comps = [
            (1.0, 30.0),
            (7.54, 3.0),
            (12.0, 4.0),
            (21.4, 5.0),
            (150.0, 20.0),
        ];
        let x: Vec<f64> = t
            .iter()
            .map(|&t| {
                200.0 * t
                    + comps
                        .iter()
                        .map(|&(f, a)| a * (2.0 * PI * f * t + f).sin())
                        .sum::<f64>()
            })
            .collect();
        let rms =
            |parts: &[(f64, f64)]| (parts.iter().map(|p| p.1 * p.1 / 2.0).sum::<f64>()).sqrt();
        let check = |lo: f64, hi: f64, inside: &[(f64, f64)]| {
            let y = band_pass(&x, dt, lo, hi);
            let got = window_rms(&t, &y, 0.5, 2.0).unwrap();
            let want = rms(inside);
            assert!(
                (got / want - 1.0).abs() < 0.02,
                "[{lo}, {hi}]: {got} vs {want}"
            );
        };
        check(4.0, 40.0, &[comps[1], comps[2], comps[3]]);
        check(0.8 * 21.4, 1.2 * 21.4, &[comps[3]]);
        check(0.8 * 7.54, 1.2 * 7.54, &[comps[1]]);
        check(40.0, f64::INFINITY, &[comps[4]]);
        // Zero phase: a lone in-band sinusoid comes back sample for sample.
        let s: Vec<f64> = t
            .iter()
            .map(|&t| 3.0 * (2.0 * PI * 12.0 * t + 0.3).sin())
            .collect();
        let y = band_pass(&s, dt, 4.0, 40.0);
        let worst = s[1000..4000]
            .iter()
            .zip(&y[1000..4000])
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(worst < 0.02 * 3.0, "shifted or distorted by {worst}");
        assert!(window_rms(&t, &y, 9.0, 10.0).is_none());
    }
}
