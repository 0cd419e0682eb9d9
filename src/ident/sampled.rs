//! The two-mass model as the ECU measures it on its own loop.
//!
//! The ECU sends a request once per cycle T, which the inverter holds until the next one (a
//! zero-order hold), and reads the speed once per cycle. What it measures is the frequency
//! response of that sampled system, not the continuous G(jω) of [`super::fit::model`]: the
//! hold lets the belt resonance's aliases (ω ± 2πk/T) reach every frequency, and at the
//! anti-resonance, where the continuous response is smallest, they fill the notch and move it
//! (about 3 % on a 10 ms loop for the bench's belt; nothing measurable at 1 ms).
//!
//! The same physics as [`super::fit::model`], as a state space: belt twist φ, the speeds ω₁ ω₂
//! (crank side), the crank load's angle ψ (its spring k_c) and lagged torque q (g, τ_g), and the
//! inverter's torque lag T_m and speed filter T_f where they are non-zero. It is discretised
//! exactly for a held input behind the loop delay τ = mT + ε, 0 ≤ ε < T (Franklin, Powell and
//! Workman, *Digital Control of Dynamic Systems*, §4.3.4):
//!
//! `x[k+1] = Φ x[k] + Γ₀ u[k−m] + Γ₁ u[k−m−1]`, `Φ = e^{AT}`, `Γ₀ = ∫₀^{T−ε} e^{Aσ} dσ B`,
//! `Γ₁ = e^{A(T−ε)} ∫₀^{ε} e^{Aσ} dσ B`,
//!
//! so that `G_d(e^{jωT}) = i² z^{−m} C (zI − Φ)⁻¹ (Γ₀ + Γ₁ z⁻¹)`, `z = e^{jωT}`. Both integrals
//! come from one matrix exponential of `[[A, B], [0, 0]]` each (nalgebra's Padé `exp`).

use nalgebra::{DMatrix, DVector};
use rustfft::num_complex::Complex;

use super::fit::{Known, NP};
use crate::ecu::tuning::zoh;

/// The sampled response at each of `f_hz` for parameters `p` (as [`super::fit::model`]'s) on a
/// loop of `k.sample_s` (> 0).
pub fn responses(p: &[f64; NP], k: &Known, f_hz: &[f64]) -> Vec<Complex<f64>> {
    let t = k.sample_s;
    let (a, b, c) = state_space(p, k);
    let n = a.nrows();
    // A trial step of the fit can reach absurd parameters: a matrix this large (or not finite)
    // has no useful exponential (Padé's squarings grow with its norm), and the fit rejects a
    // non-finite residual.
    let norm = (&a * t).amax().max(b.amax() * t);
    if !norm.is_finite() || norm > 1e8 {
        return vec![Complex::new(f64::NAN, f64::NAN); f_hz.len()];
    }
    let tau = p[5].max(0.0);
    let m = (tau / t).floor();
    let eps = tau - m * t;
    let (Ok((phi_a, gamma0)), Ok((phi_b, gamma_eps))) = (zoh(&a, &b, t - eps), zoh(&a, &b, eps))
    else {
        return vec![Complex::new(f64::NAN, f64::NAN); f_hz.len()];
    };
    let phi = &phi_a * &phi_b;
    let gamma1 = &phi_a * &gamma_eps;
    let to_c = |x: f64| Complex::new(x, 0.0);
    let phi_c: DMatrix<Complex<f64>> = phi.map(to_c);
    let i2 = k.ratio * k.ratio;
    f_hz.iter()
        .map(|&f| {
            let z = Complex::from_polar(1.0, 2.0 * std::f64::consts::PI * f * t);
            let zi = z.inv();
            let lhs = DMatrix::<Complex<f64>>::identity(n, n) * z - &phi_c;
            let rhs: DVector<Complex<f64>> =
                DVector::from_fn(n, |r, _| to_c(gamma0[r]) + to_c(gamma1[r]) * zi);
            match lhs.lu().solve(&rhs) {
                Some(x) => {
                    let y: Complex<f64> = (0..n).map(|r| to_c(c[r]) * x[r]).sum();
                    y * zi.powi(m as i32) * i2
                }
                None => Complex::new(f64::NAN, f64::NAN),
            }
        })
        .collect()
}

/// A, B, C of the crank-side model (input: the torque at the crank side; output: ω₁ after the
/// speed filter; the ratio² is applied by the caller).
fn state_space(p: &[f64; NP], k: &Known) -> (DMatrix<f64>, DVector<f64>, DVector<f64>) {
    let (j1, j2, kt, dt, bc) = (p[0].exp(), p[1].exp(), p[2].exp(), p[3].exp(), p[4].exp());
    let (kc, gc, tg) = (p[6].exp(), p[7].exp(), p[8].exp());
    let lag = k.torque_lag_s > 0.0;
    let filt = k.speed_filter_s > 0.0;
    let n = 5 + usize::from(lag) + usize::from(filt);
    let (um, yf) = (5, 5 + usize::from(lag));
    let mut a = DMatrix::zeros(n, n);
    let mut b = DVector::zeros(n);
    let mut c = DVector::zeros(n);
    // φ' = ω₁ − ω₂
    a[(0, 1)] = 1.0;
    a[(0, 2)] = -1.0;
    // J₁ ω₁' = T − k_T φ − d_T (ω₁ − ω₂)
    a[(1, 0)] = -kt / j1;
    a[(1, 1)] = -dt / j1;
    a[(1, 2)] = dt / j1;
    // J_ICE ω₂' = k_T φ + d_T (ω₁ − ω₂) − b_c ω₂ − k_c ψ − q
    a[(2, 0)] = kt / j2;
    a[(2, 1)] = dt / j2;
    a[(2, 2)] = -(dt + bc) / j2;
    a[(2, 3)] = -kc / j2;
    a[(2, 4)] = -1.0 / j2;
    // ψ' = ω₂; τ_g q' = g ω₂ − q
    a[(3, 2)] = 1.0;
    a[(4, 2)] = gc / tg;
    a[(4, 4)] = -1.0 / tg;
    if lag {
        // T_m T' = T_request − T
        a[(1, um)] = 1.0 / j1;
        a[(um, um)] = -1.0 / k.torque_lag_s;
        b[um] = 1.0 / k.torque_lag_s;
    } else {
        b[1] = 1.0 / j1;
    }
    if filt {
        // T_f y' = ω₁ − y
        a[(yf, 1)] = 1.0 / k.speed_filter_s;
        a[(yf, yf)] = -1.0 / k.speed_filter_s;
        c[yf] = 1.0;
    } else {
        c[1] = 1.0;
    }
    (a, b, c)
}

#[cfg(test)]
mod tests {
    use super::super::fit::model;
    use super::*;

    /// The bench's belt with a crank load and a delay of 1.3 cycles of a 10 ms loop.
    fn bench_belt(delay_s: f64) -> ([f64; NP], Known) {
        let k = Known {
            ratio: 2.14,
            torque_lag_s: 0.00016,
            speed_filter_s: 0.0005,
            sample_s: 0.010,
        };
        let m = super::super::fit::TwoMassFit {
            j_bsg_kg_m2: 0.0037,
            j_ice_kg_m2: 0.12,
            k_t_nm_rad: 269.4,
            d_t_nms_rad: 0.0567,
            b_crank_nms_rad: 0.05,
            delay_s,
            k_crank_nm_rad: 20.0,
            g_crank_nms_rad: 2.0,
            tau_crank_s: 0.05,
        };
        let p = super::super::fit::params(&m, k.ratio);
        (p, k)
    }

    /// The sampled response by the other road: the continuous model's aliases,
    /// `G_d(e^{jωT}) = (1 − e^{−jωT}) Σ_k G(jω_k) / (jω_k T)`, ω_k = ω + 2πk/T (the held input's
    /// spectrum sampled), summed to |k| = 20 000 (terms fall as 1/k⁴ beyond the lags' corners).
    fn alias_sum(p: &[f64; NP], k: &Known, f_hz: f64) -> Complex<f64> {
        let t = k.sample_s;
        let w = 2.0 * std::f64::consts::PI * f_hz;
        let mut acc = Complex::new(0.0, 0.0);
        for i in -20_000i64..=20_000 {
            let fk = f_hz + i as f64 / t;
            let wk = Complex::new(0.0, 2.0 * std::f64::consts::PI * fk);
            acc += model(p, k, fk) / (wk * t);
        }
        acc * (Complex::new(1.0, 0.0) - Complex::from_polar(1.0, -w * t))
    }

    #[test]
    fn the_discretisation_equals_the_alias_sum_of_the_continuous_model() {
        for delay in [0.0, 0.004, 0.013, 0.02] {
            let (p, k) = bench_belt(delay);
            let f: Vec<f64> = [2.0, 5.0, 7.3, 7.7, 8.1, 12.0, 21.0, 21.4, 30.0, 45.0].to_vec();
            let d = responses(&p, &k, &f);
            for (i, &fi) in f.iter().enumerate() {
                let a = alias_sum(&p, &k, fi);
                let err = (d[i] - a).norm() / a.norm();
                assert!(
                    err < 1e-4,
                    "delay {delay} s, {fi} Hz: {} vs {a}, {err:e}",
                    d[i]
                );
            }
        }
    }

    #[test]
    fn at_a_fast_loop_the_sampled_response_is_the_continuous_one_behind_half_a_cycle() {
        // A held input delays by T/2 on average: at 0.1 ms the sampled response is the
        // continuous one with 0.05 ms more delay, to the hold's sinc (< 1e-4 below 40 Hz).
        let (p, mut k) = bench_belt(0.0021);
        k.sample_s = 1e-4;
        let mut q = p;
        q[5] += 0.5 * k.sample_s;
        for f in [3.0, 7.5, 21.4, 40.0] {
            let d = responses(&p, &k, &[f])[0];
            let c = model(&q, &k, f);
            assert!((d - c).norm() / c.norm() < 2e-3, "{f} Hz: {d} vs {c}");
        }
    }
}
