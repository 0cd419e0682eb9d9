//! The two-mass belt fitted to a measured frequency response (Levenberg-Marquardt, nalgebra).
//!
//! Model, torque request → BSG speed as the ECU reads it, on the crank side (J₁ = J_BSG i²,
//! T' = i T, ω' = ω_BSG / i), belt impedance Z = d_T + k_T / s, a crank load
//! C = b_c + k_c / s + g / (1 + s τ_g) (the engine's friction slope, and its idle governor,
//! whose PI acts on the crank as a damper, a spring through its integral, and a lagged damper
//! behind its torque build-up):
//!
//! `G(s) = i² (J_ICE s + C + Z) / (J₁ s (J_ICE s + C + Z) + Z (J_ICE s + C))
//!         · e^{−sτ} / ((1 + s T_m)(1 + s T_f))`
//!
//! with the inverter's torque lag T_m and speed-filter lag T_f known (the ECU's values) and the
//! loop's whole delay τ (the ECU's hold, the bus, the inverter's dead time and report age)
//! fitted. Its pole pair is the free belt mode Ω0 = √(k_T (J₁ + J_ICE) / (J₁ J_ICE)), its zero pair
//! Ω02 = √(k_T / J_ICE) (the crank's mode with the BSG held). Parameters, all fitted:
//! ln J₁, ln J_ICE, ln k_T, ln d_T, ln b_c, τ, ln k_c, ln g, ln τ_g. The residual is the complex log ratio
//! ln(G_model / G_measured) at each bin, weighted by √(γ² / (1 − γ²)) (the inverse of the
//! estimate's standard deviation up to a constant); the bounds are 1.96 σ from the covariance
//! s² (JᵀJ)⁻¹ at the optimum, carried to Ω0, Ω02 and the rest by their gradients.

use nalgebra::{DMatrix, DVector};
use rustfft::num_complex::Complex;
use serde::Serialize;

use super::frf::Frf;

/// What the fit holds fixed.
#[derive(Debug, Clone, Copy)]
pub struct Known {
    /// Pulley ratio i (geometry).
    pub ratio: f64,
    /// Inverter torque lag T_m.
    pub torque_lag_s: f64,
    /// Inverter speed-filter lag T_f.
    pub speed_filter_s: f64,
    /// The loop's cycle T: the request held and the speed read once per cycle, so the model
    /// is the sampled response of [`super::sampled`]; 0 for the continuous response.
    pub sample_s: f64,
}

/// Start values.
#[derive(Debug, Clone, Copy)]
pub struct Guess {
    /// Total inertia at the crank, J₁ + J_ICE (from the design).
    pub j_total_crank_kg_m2: f64,
    /// Loop delay τ.
    pub delay_s: f64,
    /// The plant the ECU's design assumes (`[ecu.assumed]`), a second start beside the one read
    /// from the response's notch and peak: that reading fails on a response whose band edge
    /// holds a spurious peak (a fast chirp's leakage), and the fit then runs away.
    pub design: Option<DesignPlant>,
}

/// The two-mass plant a design assumes (as [`TwoMassFit`]: the BSG's own inertia, the belt's
/// stiffness and damping at the crank).
#[derive(Debug, Clone, Copy)]
pub struct DesignPlant {
    /// BSG rotor inertia.
    pub j_bsg_kg_m2: f64,
    /// Crank inertia.
    pub j_ice_kg_m2: f64,
    /// Belt stiffness at the crank.
    pub k_t_nm_rad: f64,
    /// Belt damping at the crank.
    pub d_t_nms_rad: f64,
}

/// How far (a factor either way) the fit may take the inertias, the belt's stiffness and its
/// damping from the total inertia and from where it started: a bound that only a fit which ran
/// away reaches (a real plant is within a factor of a few of any design of it).
pub const RUN_AWAY_FACTOR: f64 = 1e3;

/// The fitted model.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TwoMassFit {
    /// BSG rotor inertia.
    pub j_bsg_kg_m2: f64,
    /// Crank inertia.
    pub j_ice_kg_m2: f64,
    /// Belt stiffness at the crank.
    pub k_t_nm_rad: f64,
    /// Belt damping at the crank.
    pub d_t_nms_rad: f64,
    /// Viscous load on the crank.
    pub b_crank_nms_rad: f64,
    /// Elastic load on the crank (the idle governor's integral action, compression).
    pub k_crank_nm_rad: f64,
    /// A lagged damper on the crank (the governor's gain behind its torque build-up).
    pub g_crank_nms_rad: f64,
    /// Its lag.
    pub tau_crank_s: f64,
    /// Loop delay.
    pub delay_s: f64,
}

/// A fitted value and its 95 % bound (± half width).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Bounded {
    /// Value.
    pub value: f64,
    /// 95 % half width.
    pub ci95: f64,
}

/// The fit and its figures.
#[derive(Debug, Clone, Serialize)]
pub struct Fit {
    /// The model.
    pub model: TwoMassFit,
    /// Ω0.
    pub omega0_rad_s: Bounded,
    /// Ω02.
    pub omega02_rad_s: Bounded,
    /// Ω01.
    pub omega01_rad_s: Bounded,
    /// d_T.
    pub d_t_nms_rad: Bounded,
    /// k_T.
    pub k_t_nm_rad: Bounded,
    /// J_ICE / (J_BSG i²).
    pub inertia_ratio: Bounded,
    /// Damping ratio of the free belt mode, ζ = d_T / (2 √(k_T J₁ J_ICE / (J₁ + J_ICE))).
    pub zeta_belt: f64,
    /// RMS of the weighted log residual (1: as the coherence expects).
    pub rms_residual: f64,
    /// Bins used.
    pub bins: usize,
    /// Iterations.
    pub iterations: usize,
}

/// Why the fit failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// Too few usable bins.
    #[error("only {0} bins with coherence above the threshold: excite more (ecu.identify.amplitude_nm) or longer")]
    TooFewBins(usize),
    /// The normal equations are singular.
    #[error("the fit is singular at its optimum: the response does not determine the two-mass model (is the band around both Ω02 and Ω0?)")]
    Singular,
    /// Every start ran away: a parameter reached its bound ([`RUN_AWAY_FACTOR`]) or stopped
    /// being finite.
    #[error("the fit ran away ({0}): the measured response does not show the two-mass model's notch (Ω02) and peak (Ω0) clearly enough; widen the band (ecu.identify.f_min_hz, f_max_hz) around both, and excite longer or harder (duration_s, amplitude_nm)")]
    RanAway(String),
    /// A fitted mode lies outside the band the response was measured in: the fit extrapolated
    /// it (a drive too stiff or too soft for the band, or no belt mode in it).
    #[error("the fitted {name} is at {f_hz:.2} Hz, more than 10 % outside the measured band {lo_hz:.2}-{hi_hz:.2} Hz: it was not measured, only extrapolated; move ecu.identify's band (f_min_hz, f_max_hz) to hold both the notch Ω02 and the peak Ω0")]
    OutOfBand {
        /// Which mode.
        name: &'static str,
        /// Where the fit put it.
        f_hz: f64,
        /// The lowest usable bin.
        lo_hz: f64,
        /// The highest usable bin.
        hi_hz: f64,
    },
}

/// Parameters: ln J₁, ln J_ICE, ln k_T, ln d_T, ln b_c, τ, ln k_c, ln g, ln τ_g.
pub const NP: usize = 9;

/// The model's pieces at `f_hz` for parameters `p`: s, the belt's Z and the crank's whole
/// impedance C' = J_ICE s + C (Z and C as in the module docs), and the factor both responses
/// share, i e^{−sτ} / ((1 + s T_m)(J₁ s (C' + Z) + Z C')).
fn drive(
    p: &[f64; NP],
    k: &Known,
    f_hz: f64,
) -> (Complex<f64>, Complex<f64>, Complex<f64>, Complex<f64>) {
    let s = Complex::new(0.0, 2.0 * std::f64::consts::PI * f_hz);
    let (j1, j2, kt, dt, bc, tau) = (
        p[0].exp(),
        p[1].exp(),
        p[2].exp(),
        p[3].exp(),
        p[4].exp(),
        p[5],
    );
    let (kc, gc, tg) = (p[6].exp(), p[7].exp(), p[8].exp());
    let one = Complex::new(1.0, 0.0);
    let z = dt + kt / s;
    let crank = j2 * s + bc + kc / s + gc / (one + s * tg);
    let shared = k.ratio * (-s * tau).exp()
        / ((one + s * k.torque_lag_s) * (j1 * s * (crank + z) + z * crank));
    (s, z, crank, shared)
}

/// The model's response at `f_hz` for parameters `p` (see the module docs).
pub fn model(p: &[f64; NP], k: &Known, f_hz: f64) -> Complex<f64> {
    let (s, z, crank, shared) = drive(p, k, f_hz);
    k.ratio * (crank + z) * shared / (1.0 + s * k.speed_filter_s)
}

/// The belt torque at the crank per N m of torque request at `f_hz` (continuous, with the
/// inverter's torque lag and the loop's delay; no speed filter: nothing is measured), for
/// parameters `p`: with the crank-side BSG torque M₁ = i M and the module docs' Z and C, the belt
/// carries Z (J_ICE s + C) / (J₁ s (J_ICE s + C + Z) + Z (J_ICE s + C)) · M₁.
pub fn belt_torque_model(p: &[f64; NP], k: &Known, f_hz: f64) -> Complex<f64> {
    let (_, z, crank, shared) = drive(p, k, f_hz);
    z * crank * shared
}

/// The response the fit compares with the measurement at each of `f_hz`: the sampled one on a
/// loop of `k.sample_s`, else the continuous [`model`].
pub fn responses(p: &[f64; NP], k: &Known, f_hz: &[f64]) -> Vec<Complex<f64>> {
    if k.sample_s > 0.0 {
        super::sampled::responses(p, k, f_hz)
    } else {
        f_hz.iter().map(|&f| model(p, k, f)).collect()
    }
}

/// Parameters of a fitted model, as the fit and [`responses`] take them.
pub fn params(m: &TwoMassFit, ratio: f64) -> [f64; NP] {
    [
        (m.j_bsg_kg_m2 * ratio * ratio).ln(),
        m.j_ice_kg_m2.ln(),
        m.k_t_nm_rad.ln(),
        m.d_t_nms_rad.ln(),
        m.b_crank_nms_rad.max(1e-12).ln(),
        m.delay_s,
        m.k_crank_nm_rad.max(1e-12).ln(),
        m.g_crank_nms_rad.max(1e-12).ln(),
        m.tau_crank_s.max(1e-6).ln(),
    ]
}

fn unpack(p: &[f64; NP], ratio: f64) -> TwoMassFit {
    TwoMassFit {
        j_bsg_kg_m2: p[0].exp() / (ratio * ratio),
        j_ice_kg_m2: p[1].exp(),
        k_t_nm_rad: p[2].exp(),
        d_t_nms_rad: p[3].exp(),
        b_crank_nms_rad: p[4].exp(),
        delay_s: p[5],
        k_crank_nm_rad: p[6].exp(),
        g_crank_nms_rad: p[7].exp(),
        tau_crank_s: p[8].exp(),
    }
}

/// Bins used and their weights: coherence at least `min_coherence`.
fn usable(frf: &Frf, min_coherence: f64) -> Vec<(usize, f64)> {
    (0..frf.f_hz.len())
        .filter(|&k| frf.coherence[k] >= min_coherence && frf.h(k).norm() > 0.0)
        .map(|k| {
            let g = frf.coherence[k].min(0.9999);
            (k, (g / (1.0 - g)).sqrt())
        })
        .collect()
}

fn residuals(p: &[f64; NP], frf: &Frf, bins: &[(usize, f64)], k: &Known) -> DVector<f64> {
    let mut r = DVector::zeros(2 * bins.len());
    let f: Vec<f64> = bins.iter().map(|&(b, _)| frf.f_hz[b]).collect();
    let g = responses(p, k, &f);
    for (j, &(b, w)) in bins.iter().enumerate() {
        let q = (g[j] / frf.h(b)).ln();
        r[2 * j] = w * q.re;
        r[2 * j + 1] = w * q.im;
    }
    r
}

/// Start values from the measured response: Ω02 at the deepest notch of |G|·ω, Ω0 at the
/// highest peak above it, the total inertia from the design.
pub fn initial(frf: &Frf, k: &Known, g: &Guess) -> TwoMassFit {
    let a: Vec<f64> = (0..frf.f_hz.len())
        .map(|b| frf.h(b).norm() * 2.0 * std::f64::consts::PI * frf.f_hz[b])
        .collect();
    let w = |b: usize| 2.0 * std::f64::consts::PI * frf.f_hz[b];
    let notch = (0..a.len())
        .min_by(|&x, &y| a[x].total_cmp(&a[y]))
        .unwrap_or(0);
    let peak = (notch..a.len())
        .max_by(|&x, &y| a[x].total_cmp(&a[y]))
        .unwrap_or(notch);
    let (o02, mut o0) = (w(notch), w(peak));
    if o0 <= 1.05 * o02 {
        o0 = 2.0 * o02;
    }
    let jt = g.j_total_crank_kg_m2;
    let j1 = jt * o02 * o02 / (o0 * o0);
    let j2 = (jt - j1).max(1e-6 * jt);
    let kt = j2 * o02 * o02;
    let jr = j1 * j2 / (j1 + j2);
    TwoMassFit {
        j_bsg_kg_m2: j1 / (k.ratio * k.ratio),
        j_ice_kg_m2: j2,
        k_t_nm_rad: kt,
        d_t_nms_rad: 2.0 * 0.02 * (kt * jr).sqrt(),
        b_crank_nms_rad: 0.01 * jt * o02,
        delay_s: g.delay_s,
        k_crank_nm_rad: 0.01 * kt,
        g_crank_nms_rad: 0.1 * jt * o02,
        tau_crank_s: 1.0 / o02,
    }
}

/// Fits the model to `frf` (bins with coherence ≥ `min_coherence`).
pub fn fit(frf: &Frf, k: &Known, g: &Guess, min_coherence: f64) -> Result<Fit, FitError> {
    let bins = usable(frf, min_coherence);
    if bins.len() < 8 {
        return Err(FitError::TooFewBins(bins.len()));
    }
    let read = initial(frf, k, g);
    let mut starts = vec![read];
    if let Some(d) = g.design {
        // The design's belt and inertias, the crank's load as read from the response.
        starts.push(TwoMassFit {
            j_bsg_kg_m2: d.j_bsg_kg_m2,
            j_ice_kg_m2: d.j_ice_kg_m2,
            k_t_nm_rad: d.k_t_nm_rad,
            d_t_nms_rad: d.d_t_nms_rad,
            ..read
        });
    }
    // Each start with a few delays (the phase wraps): the best fit that did not run away is
    // kept.
    let mut best: Option<([f64; NP], f64, usize)> = None;
    let mut ran_away = None;
    let mut out_of_band = None;
    let (lo_hz, hi_hz) = (frf.f_hz[bins[0].0], frf.f_hz[bins[bins.len() - 1].0]);
    for start in &starts {
        let p_start = params(start, k.ratio);
        let bounds = Bounds::around(&p_start, g.j_total_crank_kg_m2);
        for dtau in [0.0, -0.5e-3, 0.5e-3, 1e-3] {
            let mut p0 = p_start;
            p0[5] = (g.delay_s + dtau).max(0.0);
            let (p, cost, it) = levenberg_marquardt(p0, frf, &bins, k, &bounds);
            if let Some(why) = bounds.reached(&p, k.ratio) {
                ran_away.get_or_insert(why);
                continue;
            }
            // A candidate whose modes lie outside the band is no measurement of them: another
            // start may have found them in it.
            if let Some(e) = out_of_band_mode(&p, lo_hz, hi_hz) {
                out_of_band.get_or_insert(e);
                continue;
            }
            if cost.is_finite() && best.as_ref().is_none_or(|b| cost < b.1) {
                best = Some((p, cost, it));
            }
        }
    }
    let (p, cost, iterations) = match (best, out_of_band) {
        (Some(b), _) => b,
        (None, Some(e)) => return Err(e),
        (None, None) => {
            return Err(FitError::RanAway(
                ran_away.unwrap_or_else(|| "no start gave a finite residual".into()),
            ))
        }
    };
    let n = 2 * bins.len();
    let jac = jacobian(&p, frf, &bins, k);
    let s2 = cost / (n as f64 - NP as f64).max(1.0);
    // A crank load that went to nothing leaves its column empty: the pseudo-inverse bounds the
    // rest.
    let cov = (jac.transpose() * &jac)
        .pseudo_inverse(1e-12)
        .map_err(|_| FitError::Singular)?
        * s2;
    let derived = |f: &dyn Fn(&[f64; NP]) -> f64| -> Bounded {
        let v = f(&p);
        let mut grad = DVector::zeros(NP);
        for i in 0..NP {
            let h = 1e-6 * p[i].abs().max(1e-3);
            let mut q = p;
            q[i] += h;
            grad[i] = (f(&q) - v) / h;
        }
        let var = (grad.transpose() * &cov * &grad)[0].max(0.0);
        Bounded {
            value: v,
            ci95: 1.96 * var.sqrt(),
        }
    };
    let o0 = |p: &[f64; NP]| {
        let (j1, j2, kt) = (p[0].exp(), p[1].exp(), p[2].exp());
        (kt * (j1 + j2) / (j1 * j2)).sqrt()
    };
    let o02 = |p: &[f64; NP]| (p[2].exp() / p[1].exp()).sqrt();
    let o01 = |p: &[f64; NP]| (p[2].exp() / p[0].exp()).sqrt();
    let model = unpack(&p, k.ratio);
    let (j1, j2) = (p[0].exp(), p[1].exp());
    Ok(Fit {
        omega0_rad_s: derived(&o0),
        omega02_rad_s: derived(&o02),
        omega01_rad_s: derived(&o01),
        d_t_nms_rad: derived(&|p| p[3].exp()),
        k_t_nm_rad: derived(&|p| p[2].exp()),
        inertia_ratio: derived(&|p| (p[1] - p[0]).exp()),
        zeta_belt: model.d_t_nms_rad / (2.0 * (model.k_t_nm_rad * j1 * j2 / (j1 + j2)).sqrt()),
        rms_residual: (cost / n as f64).sqrt(),
        bins: bins.len(),
        iterations,
        model,
    })
}

fn jacobian(p: &[f64; NP], frf: &Frf, bins: &[(usize, f64)], k: &Known) -> DMatrix<f64> {
    let r0 = residuals(p, frf, bins, k);
    let mut j = DMatrix::zeros(r0.len(), NP);
    for i in 0..NP {
        let h = 1e-6;
        let mut q = *p;
        q[i] += h;
        let r1 = residuals(&q, frf, bins, k);
        j.set_column(i, &((r1 - &r0) / h));
    }
    j
}

/// How far (relative) outside the measured band a fitted mode may lie: its flank in the band
/// still fixes it (the response climbs towards it), as it does a belt somewhat stiffer than a
/// vendor's band was chosen for.
pub const BAND_MARGIN: f64 = 0.10;

/// The first of Ω02 and Ω0 of parameters `p` outside `lo_hz..hi_hz` widened by [`BAND_MARGIN`].
fn out_of_band_mode(p: &[f64; NP], lo_hz: f64, hi_hz: f64) -> Option<FitError> {
    let (j1, j2, kt) = (p[0].exp(), p[1].exp(), p[2].exp());
    let o02 = (kt / j2).sqrt();
    let o0 = (kt * (j1 + j2) / (j1 * j2)).sqrt();
    [("Ω02", o02), ("Ω0", o0)]
        .into_iter()
        .find_map(|(name, omega)| {
            let f_hz = omega / (2.0 * std::f64::consts::PI);
            let inside = f_hz >= lo_hz / (1.0 + BAND_MARGIN) && f_hz <= hi_hz * (1.0 + BAND_MARGIN);
            (!inside).then_some(FitError::OutOfBand {
                name,
                f_hz,
                lo_hz,
                hi_hz,
            })
        })
}

/// The box the fit keeps its inertias, stiffness and damping in (their logarithms, p[0..4]).
struct Bounds {
    lo: [f64; 4],
    hi: [f64; 4],
}

impl Bounds {
    /// [`RUN_AWAY_FACTOR`] either way of the start, and the inertias no larger than that factor
    /// times the total.
    fn around(p: &[f64; NP], j_total_crank_kg_m2: f64) -> Self {
        let f = RUN_AWAY_FACTOR.ln();
        let mut lo = [0.0; 4];
        let mut hi = [0.0; 4];
        for i in 0..4 {
            lo[i] = p[i] - f;
            hi[i] = p[i] + f;
        }
        let j_max = (RUN_AWAY_FACTOR * j_total_crank_kg_m2).ln();
        hi[0] = hi[0].min(j_max);
        hi[1] = hi[1].min(j_max);
        Bounds { lo, hi }
    }

    fn clamp(&self, q: &mut [f64; NP]) {
        for (i, v) in q.iter_mut().enumerate().take(4) {
            *v = v.clamp(self.lo[i], self.hi[i]);
        }
    }

    /// Which parameter a fit ended on a bound of (or not finite), named for the user.
    fn reached(&self, p: &[f64; NP], ratio: f64) -> Option<String> {
        const NAMES: [&str; 4] = [
            "the BSG's inertia",
            "the crank's inertia",
            "the belt's stiffness",
            "the belt's damping",
        ];
        if let Some(i) = p.iter().position(|v| !v.is_finite()) {
            return Some(format!("parameter {i} is not finite"));
        }
        let m = unpack(p, ratio);
        let value = [m.j_bsg_kg_m2, m.j_ice_kg_m2, m.k_t_nm_rad, m.d_t_nms_rad];
        let unit = ["kg m²", "kg m²", "N m/rad", "N m s/rad"];
        // The damping may settle low where the data barely fix it: only its upper bound is a
        // run-away; the inertias and the stiffness either way.
        (0..4)
            .find(|&i| (i < 3 && p[i] <= self.lo[i] + 1e-9) || p[i] >= self.hi[i] - 1e-9)
            .map(|i| format!("{} went to {:.4e} {}", NAMES[i], value[i], unit[i]))
    }
}

fn levenberg_marquardt(
    mut p: [f64; NP],
    frf: &Frf,
    bins: &[(usize, f64)],
    k: &Known,
    bounds: &Bounds,
) -> ([f64; NP], f64, usize) {
    let mut r = residuals(&p, frf, bins, k);
    let mut cost = r.norm_squared();
    let mut lambda = 1e-3;
    let mut it = 0;
    while it < 200 {
        it += 1;
        let j = jacobian(&p, frf, bins, k);
        let jtj = j.transpose() * &j;
        let jtr = j.transpose() * &r;
        let mut improved = false;
        for _ in 0..12 {
            let mut a = jtj.clone();
            for d in 0..NP {
                a[(d, d)] += lambda * jtj[(d, d)].max(1e-12);
            }
            let Some(step) = a.lu().solve(&(-&jtr)) else {
                lambda *= 10.0;
                continue;
            };
            let mut q = p;
            for d in 0..NP {
                q[d] += step[d];
            }
            q[4] = q[4].max(-30.0);
            q[6] = q[6].max(-30.0);
            q[7] = q[7].max(-30.0);
            q[8] = q[8].clamp(-12.0, 3.0);
            q[5] = q[5].clamp(0.0, 0.2);
            bounds.clamp(&mut q);
            let rq = residuals(&q, frf, bins, k);
            let cq = rq.norm_squared();
            if cq.is_finite() && cq < cost {
                let rel = (cost - cq) / cost.max(1e-300);
                p = q;
                r = rq;
                cost = cq;
                lambda = (lambda / 3.0).max(1e-12);
                improved = true;
                if rel < 1e-10 {
                    return (p, cost, it);
                }
                break;
            }
            lambda *= 4.0;
        }
        if !improved {
            break;
        }
    }
    (p, cost, it)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bench's known lags, continuous (no sampling).
    fn bench_known() -> Known {
        Known {
            ratio: 2.14,
            torque_lag_s: 0.00016,
            speed_filter_s: 0.0005,
            sample_s: 0.0,
        }
    }

    /// A response `h` on the grid `f_hz` with coherence 0.98 everywhere.
    fn frf_of(f_hz: Vec<f64>, h: &[Complex<f64>]) -> Frf {
        Frf {
            re: h.iter().map(|c| c.re).collect(),
            im: h.iter().map(|c| c.im).collect(),
            coherence: vec![0.98; f_hz.len()],
            f_hz,
            segments: 9,
        }
    }

    #[test]
    fn the_fit_recovers_a_synthetic_response_with_known_parameters() {
        // The bench's belt (Ω01 125.75, Ω02 47.38, Ω0 134.38 rad/s) with d_T 0.0567, a crank
        // load, 2.1 ms of delay: the exact model on a 0.5 Hz grid, 2-40 Hz, coherence 0.98.
        let k = bench_known();
        let truth = TwoMassFit {
            j_bsg_kg_m2: 0.0037,
            j_ice_kg_m2: 0.12,
            k_t_nm_rad: 269.4,
            d_t_nms_rad: 0.0567,
            b_crank_nms_rad: 0.05,
            delay_s: 0.0021,
            k_crank_nm_rad: 20.0,
            g_crank_nms_rad: 2.0,
            tau_crank_s: 0.05,
        };
        let p = params(&truth, k.ratio);
        let f_hz: Vec<f64> = (4..=80).map(|i| i as f64 * 0.5).collect();
        let h: Vec<Complex<f64>> = f_hz.iter().map(|&f| model(&p, &k, f)).collect();
        let frf = frf_of(f_hz, &h);
        let fit = fit(
            &frf,
            &k,
            &Guess {
                j_total_crank_kg_m2: 0.8 * (truth.j_ice_kg_m2 + truth.j_bsg_kg_m2 * 2.14 * 2.14),
                delay_s: 0.001,
                design: None,
            },
            0.5,
        )
        .unwrap();
        let m = fit.model;
        let rel = |a: f64, b: f64| (a / b - 1.0).abs();
        assert!(rel(m.k_t_nm_rad, truth.k_t_nm_rad) < 1e-4, "{m:?}");
        assert!(rel(m.d_t_nms_rad, truth.d_t_nms_rad) < 1e-3, "{m:?}");
        assert!(rel(m.j_ice_kg_m2, truth.j_ice_kg_m2) < 1e-4, "{m:?}");
        assert!(rel(m.j_bsg_kg_m2, truth.j_bsg_kg_m2) < 1e-4, "{m:?}");
        assert!((m.delay_s - truth.delay_s).abs() < 1e-7, "{m:?}");
        let o02 = (truth.k_t_nm_rad / truth.j_ice_kg_m2).sqrt();
        assert!(rel(fit.omega02_rad_s.value, o02) < 1e-4);
        // Exact data: the bounds are tiny.
        assert!(fit.omega0_rad_s.ci95 < 1e-3 * fit.omega0_rad_s.value);
    }

    #[test]
    fn a_response_without_a_belt_mode_is_refused_not_fitted_to_infinity() {
        // A rigid drive: the BSG and the crank as one inertia behind the loop's lags, no notch
        // and no peak anywhere in 2-40 Hz. A two-mass model fits it only with its modes outside
        // the band (measured: a crank of 1e-4 kg m², Ω0 at 292 Hz), or by running an inertia or
        // the belt to its bound: either is said, instead of a model that is not finite or a
        // resonance nobody measured.
        let k = bench_known();
        let j_total = 0.12 + 0.0037 * 2.14 * 2.14;
        let f_hz: Vec<f64> = (4..=80).map(|i| i as f64 * 0.5).collect();
        let h: Vec<Complex<f64>> = f_hz
            .iter()
            .map(|&f| {
                let s = Complex::new(0.0, 2.0 * std::f64::consts::PI * f);
                k.ratio * k.ratio * (-s * 0.002).exp()
                    / (j_total * s * (1.0 + s * k.torque_lag_s) * (1.0 + s * k.speed_filter_s))
            })
            .collect();
        let frf = frf_of(f_hz, &h);
        let guess = Guess {
            j_total_crank_kg_m2: j_total,
            delay_s: 0.001,
            design: Some(DesignPlant {
                j_bsg_kg_m2: 0.0037,
                j_ice_kg_m2: 0.12,
                k_t_nm_rad: 269.4,
                d_t_nms_rad: 0.0567,
            }),
        };
        match fit(&frf, &k, &guess, 0.5) {
            Err(FitError::RanAway(why)) => {
                assert!(why.contains("went to") || why.contains("finite"), "{why}")
            }
            Err(FitError::OutOfBand { f_hz, hi_hz, .. }) => assert!(f_hz > hi_hz, "{f_hz}"),
            Err(FitError::Singular) => {}
            other => panic!("a rigid drive fitted as a belt: {other:?}"),
        }
    }
}
