//! Speed-controller tunings computed from the plant parameters, and their discrete-time check.
//!
//! - Symmetrical optimum ("stiff", paper eqs. 13-14): `T_cω = 4 T_Σ`,
//!   `K_cω = (J_BSG + J_ICE/i²) / (2 T_Σ)`. It assumes a rigid belt, and T_Σ must hold every lag
//!   in the loop: `T_Σ = T_m + T_s/2 + T_delay + T_dead + T_age + T_f` (torque loop, zero-order
//!   hold, the loop delay, the inverter's dead time, the mean extra age `(T_report − T_s)/2` of a
//!   speed report slower than the ECU, and the inverter's speed-estimator lag).
//! - Damping optimum with active damping (eqs. 20-21): `T_cω = 1/(D2 √D3 Ω02)`,
//!   `K_cω = T_cω J Ω02² / (D2 T_cω² Ω02² − 1)`; D4 follows from eq. 16 and is not free.
//! - [`discrete_max_root`]: the largest closed-loop root magnitude of the linearised plant
//!   (two-mass belt with d_T, torque lag T_m) under the sampled I-P controller with its loop
//!   delay (fractional delays exact), so a run can say whether its tuning is stable at the
//!   configured ECU cycle rather than leave that to a blow-up in the trace.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::filter::Biquad;
use super::params::{EcuParams, TuningKind};
use crate::plant::belt::TwoMass;

/// A tuning that cannot be computed.
#[derive(Debug, thiserror::Error)]
pub enum TuningError {
    /// More loop delay than the discrete check can hold (its matrix grows with the delay in
    /// cycles).
    #[error("a loop delay of {delay_s} s is {cycles:.0} ECU cycles: more than the {max} the discrete stability check handles (ecu.loop_delay_s, inverter.dead_time_s, ecu.cycle_s)")]
    DelayTooLong {
        /// The delay.
        delay_s: f64,
        /// In cycles.
        cycles: f64,
        /// The most allowed.
        max: usize,
    },
    /// The eigenvalue solver did not converge, or the loop's matrix is not finite (parameters
    /// that no physical drive has).
    #[error("the discrete stability check cannot be computed for these parameters: {0}")]
    NoConvergence(&'static str),
    /// D2·D3 ≥ 1 leaves eq. 21 without a positive gain.
    #[error("damping optimum needs D2*D3 < 1 (got D2={d2}, D3={d3}): eq. 21 has no positive gain")]
    NoPositiveGain {
        /// D2.
        d2: f64,
        /// D3.
        d3: f64,
    },
}

/// Where T_Σ came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TSigmaSource {
    /// T_m + T_s/2 + loop delay + report age.
    Computed,
    /// `ecu.t_sigma_override_s`.
    Override,
}

/// A computed tuning and what it rests on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tuning {
    /// Which design.
    pub kind: TuningKind,
    /// Proportional gain K_cω (BSG side).
    pub kc_nms_rad: f64,
    /// Integral time T_cω.
    pub tc_s: f64,
    /// Equivalent lag T_Σ (used by the stiff design; reported for both).
    pub t_sigma_s: f64,
    /// `computed` (T_m + T_s/2 + delay + report age) or `override` (ecu.t_sigma_override_s).
    pub t_sigma_source: TSigmaSource,
    /// Equivalent closed-loop time constant T_e of the damping-optimum design (= T_cω).
    pub te_s: f64,
    /// Characteristic ratios D2, D3, D4 of the resulting continuous 4th-order closed loop
    /// (paper eqs. 15-19; T_Σ and d_T neglected as there).
    pub d2: f64,
    /// D3.
    pub d3: f64,
    /// D4 (not free for a PI).
    pub d4: f64,
    /// Largest |z| of the sampled closed loop at the configured cycle and delay.
    pub discrete_max_root: f64,
    /// `discrete_max_root < 1`.
    pub discrete_stable: bool,
    /// Stability margin 1 − |z|max (negative: unstable).
    pub stability_margin: f64,
    /// The sample period the check used.
    pub cycle_s: f64,
    /// The delay the check used (loop delay plus the mean extra age of a slower speed report).
    pub delay_s: f64,
    /// The design's own gain, before any fit to the loop.
    pub nominal_kc_nms_rad: f64,
    /// K_cω / nominal (1: the design as the formula gives it; below 1: reduced to fit the loop).
    pub gain_factor: f64,
    /// Damping ratio of the closed loop's belt mode (the root nearest Ω0), from the sampled loop
    /// (None: no oscillatory root).
    pub belt_mode_damping: Option<f64>,
    /// The notch on the measured speed the fit to the loop added (None: none).
    pub measurement_notch: Option<Biquad>,
    /// Its frequency (the assumed Ω0).
    pub notch_rad_s: Option<f64>,
}

/// The longest loop delay, in ECU cycles, the discrete check builds its matrix for (the cost
/// grows with the cube of it: 200 cycles take about 3 s, 1000 took minutes).
pub const MAX_DELAY_CYCLES: usize = 200;

/// T_Σ = T_m + T_s/2 + loop delay + mean extra age of the speed report.
pub fn computed_t_sigma_s(t_m_s: f64, cycle_s: f64, loop_delay_s: f64, report_s: f64) -> f64 {
    t_m_s + 0.5 * cycle_s + effective_delay_s(cycle_s, loop_delay_s, report_s)
}

/// Loop delay plus the mean extra age of a speed report slower than the ECU cycle.
pub fn effective_delay_s(cycle_s: f64, loop_delay_s: f64, report_s: f64) -> f64 {
    loop_delay_s + 0.5 * (report_s - cycle_s).max(0.0)
}

/// Eqs. 13-14.
pub fn symmetrical_optimum(j_total_bsg_kg_m2: f64, t_sigma_s: f64) -> (f64, f64) {
    (j_total_bsg_kg_m2 / (2.0 * t_sigma_s), 4.0 * t_sigma_s)
}

/// Eqs. 20-21: returns (K_cω, T_cω).
pub fn damping_optimum(m: &TwoMass, d2: f64, d3: f64) -> Result<(f64, f64), TuningError> {
    if d2 * d3 >= 1.0 {
        return Err(TuningError::NoPositiveGain { d2, d3 });
    }
    let (_, o02, _) = m.resonances_rad_s();
    let tc = 1.0 / (d2 * d3.sqrt() * o02);
    let kc = tc * m.j_total_bsg_kg_m2() * o02 * o02 / (d2 * tc * tc * o02 * o02 - 1.0);
    Ok((kc, tc))
}

/// Coefficients [a1, a2, a3, a4] of eqs. 16-19 (denominator `a4 s⁴ + a3 s³ + a2 s² + a1 s + 1`).
pub fn closed_loop_coefficients(m: &TwoMass, kc: f64, tc: f64) -> [f64; 4] {
    let (_, o02, o0) = m.resonances_rad_s();
    let j = m.j_total_bsg_kg_m2();
    [
        tc,
        j * tc / kc + 1.0 / (o02 * o02),
        tc / (o02 * o02),
        j * tc / kc / (o0 * o0),
    ]
}

/// Characteristic ratios (D2, D3, D4) with T_e = a1 (eq. 11).
pub fn characteristic_ratios(a: [f64; 4]) -> (f64, f64, f64) {
    let d2 = a[1] / (a[0] * a[0]);
    let d3 = a[2] / (a[1] * a[0]) / d2;
    let d4 = a[3] / (a[2] * a[0]) / (d2 * d3);
    (d2, d3, d4)
}

/// Roots of `a4 s⁴ + a3 s³ + a2 s² + a1 s + 1` (companion-matrix eigenvalues), as (re, im).
pub fn closed_loop_poles(a: [f64; 4]) -> Result<Vec<(f64, f64)>, TuningError> {
    let n = 4;
    let mut c = DMatrix::<f64>::zeros(n, n);
    // Monic: s⁴ + (a3/a4) s³ + (a2/a4) s² + (a1/a4) s + 1/a4.
    let coeffs = [1.0 / a[3], a[0] / a[3], a[1] / a[3], a[2] / a[3]];
    for i in 1..n {
        c[(i, i - 1)] = 1.0;
    }
    for (i, k) in coeffs.iter().enumerate() {
        c[(i, n - 1)] = -k;
    }
    eigenvalues(c)
}

/// Computes the tuning of `kind` from the plant the ECU assumes.
pub fn compute(s: &EcuParams, kind: TuningKind) -> Result<Tuning, TuningError> {
    let m = s.model;
    let report = s.speed_report_period_s;
    // The inverter's dead time is more loop delay; its speed estimator's lag is in T_Σ.
    let loop_delay = s.ecu.loop_delay_s + s.dead_time_s;
    let computed = computed_t_sigma_s(s.torque_time_constant_s, s.ecu.cycle_s, loop_delay, report)
        + s.speed_filter_s;
    let (t_sigma, source) = match s.ecu.t_sigma_override_s {
        Some(t) => (t, TSigmaSource::Override),
        None => (computed, TSigmaSource::Computed),
    };
    let (kc, tc) = match kind {
        TuningKind::Stiff => symmetrical_optimum(m.j_total_bsg_kg_m2(), t_sigma),
        TuningKind::ActiveDamping => damping_optimum(&m, s.ecu.d2, s.ecu.d3)?,
    };
    // A slower speed report is approximated by its mean age as extra delay.
    let delay = effective_delay_s(s.ecu.cycle_s, loop_delay, report);
    let cycles = delay / s.ecu.cycle_s;
    if cycles.is_nan() || cycles > MAX_DELAY_CYCLES as f64 {
        return Err(TuningError::DelayTooLong {
            delay_s: delay,
            cycles,
            max: MAX_DELAY_CYCLES,
        });
    }
    let roots = |kc: f64, f: Option<&Biquad>| {
        discrete_roots(
            &m,
            s.torque_time_constant_s,
            s.speed_filter_s,
            kc,
            tc,
            s.ecu.cycle_s,
            delay,
            f,
        )
    };
    let nominal = kc;
    let target = 1.0 - s.ecu.min_stability_margin;
    let mut z = roots(kc, None)?;
    let mut kc = kc;
    let mut notch = None;
    let (_, _, o0) = m.resonances_rad_s();
    if kind == TuningKind::ActiveDamping && s.ecu.fit_to_loop && largest_root(&z) >= 1.0 {
        // Too slow a loop to damp the belt mode: stop feeding it back (a notch at Ω0 in the
        // measured speed), then the largest gain whose sampled loop has the margin: the first
        // on a geometric grid from the design's down to 1/1000 of it, refined by bisection
        // towards the grid step above it (so that the gain follows the plant continuously, not
        // in the grid's 5.9 % steps); failing that, the smallest root on the grid.
        notch = Biquad::notch(o0, s.ecu.notch_q, s.ecu.cycle_s);
        let mut best = (f64::INFINITY, kc, z.clone());
        let mut above = None;
        for k in 0..=120 {
            let g = nominal * 10f64.powf(-3.0 * f64::from(k) / 120.0);
            let zz = roots(g, notch.as_ref())?;
            let r = largest_root(&zz);
            if r <= target {
                best = (r, g, zz);
                break;
            }
            above = Some(g);
            if r < best.0 {
                best = (r, g, zz);
            }
        }
        if let (true, Some(mut hi)) = (best.0 <= target, above) {
            let mut lo = best.1;
            for _ in 0..16 {
                let g = (lo * hi).sqrt();
                let zz = roots(g, notch.as_ref())?;
                let r = largest_root(&zz);
                if r <= target {
                    (lo, best) = (g, (r, g, zz));
                } else {
                    hi = g;
                }
            }
        }
        (kc, z) = (best.1, best.2);
    }
    let root = largest_root(&z);
    let a = closed_loop_coefficients(&m, kc, tc);
    let (d2, d3, d4) = characteristic_ratios(a);
    Ok(Tuning {
        kind,
        kc_nms_rad: kc,
        tc_s: tc,
        t_sigma_s: t_sigma,
        t_sigma_source: source,
        te_s: a[0],
        d2,
        d3,
        d4,
        discrete_max_root: root,
        discrete_stable: root < 1.0,
        stability_margin: 1.0 - root,
        cycle_s: s.ecu.cycle_s,
        delay_s: delay,
        nominal_kc_nms_rad: nominal,
        gain_factor: kc / nominal,
        belt_mode_damping: mode_damping(&z, o0, s.ecu.cycle_s),
        measurement_notch: notch,
        notch_rad_s: notch.map(|_| o0),
    })
}

/// A tuning's sampled loop closed around a plant (the true one, where the ECU designed from
/// an assumed one: what model error does to stability and damping).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LoopCheck {
    /// Largest |z|.
    pub max_root: f64,
    /// `max_root < 1`.
    pub stable: bool,
    /// Damping ratio of the least damped oscillatory root between 4 and 40 Hz (the belt band).
    pub least_damping: Option<f64>,
    /// Its frequency, Hz.
    pub least_damped_hz: Option<f64>,
}

/// Closes the loop of `tuning` (its gains, notch, cycle, and `delay_s`) around the plant `m`
/// with torque lag `t_m_s` and speed-estimator lag `speed_filter_s`.
pub fn check_on(
    m: &TwoMass,
    t_m_s: f64,
    speed_filter_s: f64,
    tuning: &Tuning,
    delay_s: f64,
) -> Result<LoopCheck, TuningError> {
    let z = discrete_roots(
        m,
        t_m_s,
        speed_filter_s,
        tuning.kc_nms_rad,
        tuning.tc_s,
        tuning.cycle_s,
        delay_s,
        tuning.measurement_notch.as_ref(),
    )?;
    let root = largest_root(&z);
    let (mut zeta, mut hz) = (f64::NAN, f64::NAN);
    for &(re, im) in z.iter().filter(|&&(_, im)| im > 0.0) {
        let (r, th) = (re.hypot(im).max(1e-300), im.atan2(re));
        let f = th / (2.0 * std::f64::consts::PI * tuning.cycle_s);
        let d = -r.ln() / (r.ln().powi(2) + th * th).sqrt();
        if (4.0..=40.0).contains(&f) && (zeta.is_nan() || d < zeta) {
            (zeta, hz) = (d, f);
        }
    }
    Ok(LoopCheck {
        max_root: root,
        stable: root < 1.0,
        least_damping: zeta.is_finite().then_some(zeta),
        least_damped_hz: hz.is_finite().then_some(hz),
    })
}

/// Damping ratio of the discrete root whose frequency is nearest `omega_rad_s`
/// (z = e^{sT}: ζ = −ln|z| / √(ln²|z| + arg²z)).
pub fn mode_damping(roots: &[(f64, f64)], omega_rad_s: f64, cycle_s: f64) -> Option<f64> {
    let target = omega_rad_s * cycle_s;
    roots
        .iter()
        .filter(|&&(_, im)| im > 0.0)
        .map(|&(re, im)| {
            let (r, th) = (re.hypot(im).max(1e-300), im.atan2(re));
            (
                (th - target).abs(),
                -r.ln() / (r.ln().powi(2) + th * th).sqrt(),
            )
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|x| x.1)
        .filter(|d| d.is_finite())
}

/// Iterations the Schur decomposition may take (it converges in a few per eigenvalue).
const MAX_SCHUR_ITERATIONS: usize = 100_000;

/// Eigenvalues (re, im) of `m` with a bounded iteration count: a matrix with non-finite or
/// absurd entries is an error, never a solver that runs for ever.
pub fn eigenvalues(m: DMatrix<f64>) -> Result<Vec<(f64, f64)>, TuningError> {
    if !m.iter().all(|x| x.is_finite()) {
        return Err(TuningError::NoConvergence(
            "the loop's matrix is not finite",
        ));
    }
    let schur = nalgebra::linalg::Schur::try_new(m, f64::EPSILON, MAX_SCHUR_ITERATIONS).ok_or(
        TuningError::NoConvergence("the eigenvalue solver did not converge"),
    )?;
    let z: Vec<(f64, f64)> = schur
        .complex_eigenvalues()
        .iter()
        .map(|z| (z.re, z.im))
        .collect();
    if z.iter().all(|&(re, im)| re.is_finite() && im.is_finite()) {
        Ok(z)
    } else {
        Err(TuningError::NoConvergence("an eigenvalue is not finite"))
    }
}

/// exp of the augmented matrix [[A, B], [0, 0]] t: returns (Φ(t), Γ(t)).
pub(crate) fn zoh(
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    t: f64,
) -> Result<(DMatrix<f64>, DVector<f64>), TuningError> {
    let n = a.nrows();
    let mut m = DMatrix::<f64>::zeros(n + 1, n + 1);
    m.view_mut((0, 0), (n, n)).copy_from(&(a * t));
    m.view_mut((0, n), (n, 1)).copy_from(&(b * t));
    // The exponential scales by the norm: bounded entries keep it finite and quick.
    if !m.iter().all(|x| x.is_finite() && x.abs() < 1e100) {
        return Err(TuningError::NoConvergence(
            "the plant's matrix is not finite",
        ));
    }
    let e = m.exp();
    if !e.iter().all(|x| x.is_finite()) {
        return Err(TuningError::NoConvergence(
            "the plant's transition matrix is not finite",
        ));
    }
    Ok((
        e.view((0, 0), (n, n)).into_owned(),
        e.view((0, n), (n, 1)).column(0).into_owned(),
    ))
}

/// Largest closed-loop root magnitude of the sampled loop (see [`discrete_roots`]).
pub fn discrete_max_root(
    m: &TwoMass,
    t_m_s: f64,
    kc: f64,
    tc: f64,
    cycle_s: f64,
    delay_s: f64,
) -> f64 {
    discrete_roots(m, t_m_s, 0.0, kc, tc, cycle_s, delay_s, None)
        .map_or(f64::INFINITY, |z| largest_root(&z))
}

/// The largest magnitude among roots (re, im).
pub fn largest_root(z: &[(f64, f64)]) -> f64 {
    z.iter().map(|&(r, i)| r.hypot(i)).fold(0.0, f64::max)
}

/// Closed-loop roots (re, im) of the sampled loop: plant (twist, ω_BSG, ω_ICE, m_BSG) with
/// torque lag `t_m_s`, the inverter's speed estimator (a first-order lag `speed_filter_s` on
/// ω_BSG, when > 0), I-P controller (K_cω, T_cω) sampled every `cycle_s` on the estimated BSG
/// speed (through the measurement filter, if any), its output applied through a zero-order
/// hold `delay_s` after sampling.
#[allow(clippy::too_many_arguments)]
pub fn discrete_roots(
    m: &TwoMass,
    t_m_s: f64,
    speed_filter_s: f64,
    kc: f64,
    tc: f64,
    cycle_s: f64,
    delay_s: f64,
    filter: Option<&Biquad>,
) -> Result<Vec<(f64, f64)>, TuningError> {
    let i = m.ratio;
    // Plant states: twist, ω_b, ω_i, m_bsg, and the estimated ω_b with an estimator.
    let np = if speed_filter_s > 0.0 { 5 } else { 4 };
    let mut a = DMatrix::<f64>::zeros(np, np);
    // twist' = ω_b/i − ω_i
    a[(0, 1)] = 1.0 / i;
    a[(0, 2)] = -1.0;
    // belt torque m = k twist + d (ω_b/i − ω_i)
    let (k, d) = (m.k_t_nm_rad, m.d_t_nms_rad);
    // ω_b' = (m_bsg − m/i)/J_b
    a[(1, 0)] = -k / i / m.j_bsg_kg_m2;
    a[(1, 1)] = -d / (i * i) / m.j_bsg_kg_m2;
    a[(1, 2)] = d / i / m.j_bsg_kg_m2;
    a[(1, 3)] = 1.0 / m.j_bsg_kg_m2;
    // ω_i' = m / J_i
    a[(2, 0)] = k / m.j_ice_kg_m2;
    a[(2, 1)] = d / i / m.j_ice_kg_m2;
    a[(2, 2)] = -d / m.j_ice_kg_m2;
    // m_bsg' = (u − m_bsg)/T_m
    a[(3, 3)] = -1.0 / t_m_s;
    // ω_est' = (ω_b − ω_est)/T_f
    if np == 5 {
        a[(4, 1)] = 1.0 / speed_filter_s;
        a[(4, 4)] = -1.0 / speed_filter_s;
    }
    let mut b = DVector::<f64>::zeros(np);
    b[3] = 1.0 / t_m_s;
    let omega_at = if np == 5 { 4 } else { 1 };

    let nd = ((delay_s / cycle_s) + 1e-9).floor() as usize;
    let frac = (delay_s - nd as f64 * cycle_s).max(0.0);
    if nd > MAX_DELAY_CYCLES {
        return Err(TuningError::DelayTooLong {
            delay_s,
            cycles: delay_s / cycle_s,
            max: MAX_DELAY_CYCLES,
        });
    }
    let (phi, _) = zoh(&a, &b, cycle_s)?;
    let (phi_rest, gamma_new) = zoh(&a, &b, cycle_s - frac)?;
    let (_, gamma_frac) = zoh(&a, &b, frac)?;
    let gamma_old = &phi_rest * gamma_frac; // input u_{k-nd-1} over [0, frac)

    // Augmented state: x (np), z (integrator, 1), w_1..w_{nd+1} with w_j = u_{k-j}, then the
    // filter's two states.
    let nw = nd + 1;
    let nf = if filter.is_some() { 2 } else { 0 };
    let iz = np; // the integrator
    let n = np + 1 + nw + nf;
    let fs = np + 1 + nw; // index of the filter's first state
    let mut mcl = DMatrix::<f64>::zeros(n, n);
    // What the controller measures: ω, or the filter's output b0 ω + s1.
    let mut y_row = DVector::<f64>::zeros(n);
    match filter {
        None => y_row[omega_at] = 1.0,
        Some(f) => {
            y_row[omega_at] = f.b[0];
            y_row[fs] = 1.0;
        }
    }
    // u_k = z − Kc y  as a row over the augmented state.
    let mut u_row = DVector::<f64>::zeros(n);
    for c in 0..n {
        u_row[c] = -kc * y_row[c];
    }
    u_row[iz] += 1.0;
    // x_{k+1} = Φ x + Γ_old u_{k-nd-1} + Γ_new u_{k-nd}
    mcl.view_mut((0, 0), (np, np)).copy_from(&phi);
    for r in 0..np {
        mcl[(r, iz + nw)] += gamma_old[r]; // w_{nd+1}
        if nd == 0 {
            for c in 0..n {
                mcl[(r, c)] += gamma_new[r] * u_row[c];
            }
        } else {
            mcl[(r, iz + nd)] += gamma_new[r]; // w_nd
        }
    }
    // z_{k+1} = z − (Kc T_s / T_c) y
    mcl[(iz, iz)] = 1.0;
    for c in 0..n {
        mcl[(iz, c)] -= kc * cycle_s / tc * y_row[c];
    }
    // s1' = b1 ω − a1 y + s2;  s2' = b2 ω − a2 y
    if let Some(f) = filter {
        for c in 0..n {
            mcl[(fs, c)] = -f.a[0] * y_row[c];
            mcl[(fs + 1, c)] = -f.a[1] * y_row[c];
        }
        mcl[(fs, omega_at)] += f.b[1];
        mcl[(fs + 1, omega_at)] += f.b[2];
        mcl[(fs, fs + 1)] += 1.0;
    }
    // w'_1 = u_k, w'_j = w_{j-1}
    for c in 0..n {
        mcl[(iz + 1, c)] = u_row[c];
    }
    for j in 2..=nw {
        mcl[(iz + j, iz + j - 1)] = 1.0;
    }
    eigenvalues(mcl)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Parameters no drive has (an inertia of 1e308 kg m², subnormal matrix entries) end in an
    /// error or an answer, never in a solver that runs for ever.
    #[test]
    fn absurd_parameters_do_not_hang_the_check() {
        for (jb, ji, k) in [
            (1e308, 0.12, 269.0),
            (0.003, 1e-300, 269.0),
            (0.003, 0.12, 1e300),
        ] {
            let m = TwoMass {
                j_bsg_kg_m2: jb,
                j_ice_kg_m2: ji,
                ratio: 2.38,
                k_t_nm_rad: k,
                d_t_nms_rad: 0.06,
            };
            let r = discrete_roots(&m, 1.6e-4, 0.0, 1.0, 0.06, 1e-3, 1e-3, None);
            if let Ok(z) = r {
                assert!(z.iter().all(|&(a, b)| a.is_finite() && b.is_finite()));
            }
        }
        let nan = DMatrix::from_element(3, 3, f64::NAN);
        assert!(eigenvalues(nan).is_err());
    }
}
