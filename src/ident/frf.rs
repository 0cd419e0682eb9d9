//! Frequency response from an excitation experiment: Welch-averaged cross-spectra with the
//! excitation as the reference signal.
//!
//! With `r` the excitation the ECU added, `u` the torque request it sent and `y` the BSG speed it
//! read, both over the same segments (Hann window, 50 % overlap, mean and slope removed):
//! `G = S_ry / S_ru`. In open loop (`u = r` + a constant) this is the H1 estimate `S_uy / S_uu`;
//! with any feedback in the request (a damper after the release) it stays unbiased where H1 is
//! not, since the engine's disturbances are uncorrelated with `r`. The coherence
//! `γ² = |S_ry|² / (S_rr S_yy)` says how much of the speed the excitation explains at each
//! frequency (1: all; the engine's firing orders pull it down at theirs).

use rustfft::num_complex::Complex;
use rustfft::FftPlanner;
use serde::Serialize;

/// A measured frequency response.
#[derive(Debug, Clone, Serialize)]
pub struct Frf {
    /// Frequencies.
    pub f_hz: Vec<f64>,
    /// Response, (rad/s) / (N m): real parts.
    pub re: Vec<f64>,
    /// Imaginary parts.
    pub im: Vec<f64>,
    /// Coherence of the speed with the excitation, 0..1.
    pub coherence: Vec<f64>,
    /// Segments averaged.
    pub segments: usize,
}

impl Frf {
    /// The response at bin `k`.
    pub fn h(&self, k: usize) -> Complex<f64> {
        Complex::new(self.re[k], self.im[k])
    }
}

/// Why there is no frequency response.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrfError {
    /// Too few samples for one segment.
    #[error("{n} samples do not hold one segment of {seg} (the excitation is shorter than ecu.identify.period_s, or the run did not reach it)")]
    TooShort {
        /// Samples.
        n: usize,
        /// Segment length.
        seg: usize,
    },
    /// A sample is not finite (the feedback was lost during the excitation).
    #[error("sample {0} is not finite: the speed feedback was missing during the excitation")]
    NotFinite(usize),
}

fn detrend(x: &mut [f64]) {
    let n = x.len() as f64;
    let tm = (n - 1.0) / 2.0;
    let mean = x.iter().sum::<f64>() / n;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (i, v) in x.iter().enumerate() {
        let t = i as f64 - tm;
        sxy += t * (v - mean);
        sxx += t * t;
    }
    let slope = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    for (i, v) in x.iter_mut().enumerate() {
        *v -= mean + slope * (i as f64 - tm);
    }
}

/// The response of `y` to `u` with reference `r`, all sampled every `dt_s`, in segments of
/// `seg` samples, at the bins within [f_lo, f_hi].
pub fn estimate(
    r: &[f64],
    u: &[f64],
    y: &[f64],
    dt_s: f64,
    seg: usize,
    f_lo: f64,
    f_hi: f64,
) -> Result<Frf, FrfError> {
    let n = r.len().min(u.len()).min(y.len());
    if seg < 8 || n < seg {
        return Err(FrfError::TooShort { n, seg });
    }
    if let Some(i) = (0..n).find(|&i| !(r[i].is_finite() && u[i].is_finite() && y[i].is_finite())) {
        return Err(FrfError::NotFinite(i));
    }
    let hop = seg / 2;
    let window: Vec<f64> = (0..seg)
        .map(|i| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / seg as f64).cos())
        .collect();
    let fft = FftPlanner::<f64>::new().plan_fft_forward(seg);
    let df = 1.0 / (seg as f64 * dt_s);
    let bins: Vec<usize> = (1..seg / 2)
        .filter(|&k| {
            let f = k as f64 * df;
            f >= f_lo - 1e-9 && f <= f_hi + 1e-9
        })
        .collect();
    let nb = bins.len();
    let (mut sry, mut sru) = (
        vec![Complex::new(0.0, 0.0); nb],
        vec![Complex::new(0.0, 0.0); nb],
    );
    let (mut srr, mut syy) = (vec![0.0; nb], vec![0.0; nb]);
    let mut segments = 0;
    let spectrum = |x: &[f64]| -> Vec<Complex<f64>> {
        let mut v: Vec<f64> = x.to_vec();
        detrend(&mut v);
        let mut c: Vec<Complex<f64>> = v
            .iter()
            .zip(&window)
            .map(|(a, w)| Complex::new(a * w, 0.0))
            .collect();
        fft.process(&mut c);
        c
    };
    let mut start = 0;
    while start + seg <= n {
        let (rs, us, ys) = (
            spectrum(&r[start..start + seg]),
            spectrum(&u[start..start + seg]),
            spectrum(&y[start..start + seg]),
        );
        for (j, &k) in bins.iter().enumerate() {
            sry[j] += rs[k].conj() * ys[k];
            sru[j] += rs[k].conj() * us[k];
            srr[j] += rs[k].norm_sqr();
            syy[j] += ys[k].norm_sqr();
        }
        segments += 1;
        start += hop;
    }
    let mut f = Frf {
        f_hz: Vec::with_capacity(nb),
        re: Vec::with_capacity(nb),
        im: Vec::with_capacity(nb),
        coherence: Vec::with_capacity(nb),
        segments,
    };
    for (j, &k) in bins.iter().enumerate() {
        if sru[j].norm() == 0.0 || srr[j] == 0.0 || syy[j] == 0.0 {
            continue; // a bin the excitation does not reach
        }
        let g = sry[j] / sru[j];
        f.f_hz.push(k as f64 * df);
        f.re.push(g.re);
        f.im.push(g.im);
        f.coherence
            .push((sry[j].norm_sqr() / (srr[j] * syy[j])).clamp(0.0, 1.0));
    }
    Ok(f)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_known_first_order_lag_is_recovered_with_its_coherence() {
        // y = first-order lag (T = 10 ms) of u, u = r = a multisine-like random-phase sum,
        // discretised exactly (zero-order hold), plus no noise: coherence 1, G = the ZOH lag.
        let dt = 1e-3;
        let t_lag: f64 = 0.01;
        let a = (-dt / t_lag).exp();
        let n = 8000;
        let mut s = 12345u64;
        let r: Vec<f64> = (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s % 2001) as f64 / 1000.0 - 1.0
            })
            .collect();
        let mut y = vec![0.0; n];
        for i in 1..n {
            y[i] = a * y[i - 1] + (1.0 - a) * r[i - 1];
        }
        // From the second bin: detrending each segment takes some of the first.
        let f = estimate(&r, &r, &y, dt, 1000, 2.0, 100.0).unwrap();
        assert_eq!(f.segments, 15);
        for k in 0..f.f_hz.len() {
            let z = Complex::from_polar(1.0, -2.0 * std::f64::consts::PI * f.f_hz[k] * dt);
            let exact = (1.0 - a) * z / (Complex::new(1.0, 0.0) - a * z);
            let err = (f.h(k) - exact).norm() / exact.norm();
            assert!(err < 0.02, "{} Hz: {err}", f.f_hz[k]);
            assert!(
                f.coherence[k] > 0.99,
                "{} Hz: coherence {}",
                f.f_hz[k],
                f.coherence[k]
            );
        }
    }
}
