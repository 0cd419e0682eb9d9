//! How far an excitation swings the belt: the belt torque at the crank that the fitted
//! (linear) two-mass model gives for the excitation the ECU added, its largest value over the
//! window. The ECU's record holds no belt torque; the model identified from that record does.
//! It is the excitation's own share, open loop: the ECU's feedback on the response (an idle
//! damper, `[ecu.release] idle_damping_zeta`) is left out, so with one the real swing is lower.
//!
//! Why a bench engineer wants it: a sweep puts its whole amplitude on the lightly damped belt
//! mode as it passes it (the response there is Q ≈ 1/(2ζ), tens of times the off-resonance
//! one), and the belt's rating is theirs to compare with: a 2 N m chirp adds ±118 N m to the
//! stiffer belt (the plant: ±124 N m), a 5 N m one swung it to ±300 N m and stalled the BSG.

use rustfft::num_complex::Complex;
use rustfft::FftPlanner;

use super::fit::{self, Known, NP};

/// Largest |belt torque at the crank| (N m) that the model with parameters `p` gives for the
/// excitation `r_nm` (sampled every `dt_s`, its mean removed), every bin below the loop's
/// Nyquist frequency (the model's gain at and above it is a few thousandths). 0 for a record
/// too short to transform.
pub fn predicted_swing_nm(r_nm: &[f64], dt_s: f64, p: &[f64; NP], k: &Known) -> f64 {
    let n = r_nm.len();
    if n < 8 || dt_s.is_nan() || dt_s <= 0.0 {
        return 0.0;
    }
    let mut planner = FftPlanner::<f64>::new();
    let (fwd, inv) = (planner.plan_fft_forward(n), planner.plan_fft_inverse(n));
    let mean = r_nm.iter().sum::<f64>() / n as f64;
    let mut c: Vec<Complex<f64>> = r_nm.iter().map(|&v| Complex::new(v - mean, 0.0)).collect();
    fwd.process(&mut c);
    let df = 1.0 / (n as f64 * dt_s);
    let mut out = vec![Complex::new(0.0, 0.0); n];
    for k_bin in 1..=(n - 1) / 2 {
        let b = c[k_bin] * fit::belt_torque_model(p, k, k_bin as f64 * df);
        out[k_bin] = b;
        out[n - k_bin] = b.conj();
    }
    inv.process(&mut out);
    out.iter()
        .map(|v| v.re.abs() / n as f64)
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tone on the record's frequency grid comes out as its amplitude times the model's gain
    /// at that frequency (the response of a linear model to a sine, analytically).
    #[test]
    fn a_tone_swings_the_belt_by_the_models_gain() {
        let k = Known {
            ratio: 2.38,
            torque_lag_s: 1.6e-4,
            speed_filter_s: 0.0,
            sample_s: 1e-3,
        };
        // J₁ = J_BSG i², J_ICE, k_T, d_T, b_c, τ, k_c, g, τ_g of the paper's drive at idle.
        let p = [
            (0.003 * 2.38f64 * 2.38).ln(),
            0.12f64.ln(),
            269.4f64.ln(),
            0.0567f64.ln(),
            0.02f64.ln(),
            1.5e-3,
            1e-6f64.ln(),
            2.0f64.ln(),
            0.05f64.ln(),
        ];
        let (dt, n) = (1e-3, 20_000);
        for f in [5.0, 21.4, 30.0] {
            let r: Vec<f64> = (0..n)
                .map(|i| 2.0 * (2.0 * std::f64::consts::PI * f * i as f64 * dt).sin())
                .collect();
            let want = 2.0 * fit::belt_torque_model(&p, &k, f).norm();
            let got = predicted_swing_nm(&r, dt, &p, &k);
            assert!((got / want - 1.0).abs() < 1e-3, "{f} Hz: {got} vs {want}");
        }
    }
}
