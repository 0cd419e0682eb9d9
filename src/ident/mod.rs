//! Identifying the belt through the inverter: the ECU's own record of an excitation
//! (`[ecu.identify]`: what it added to its torque request, what it sent, the BSG speed it read)
//! → a frequency response ([`frf`]) → the two-mass model fitted to it ([`fit`]) → Ω0 and Ω02
//! with bounds, and the tunings both designs get from the identified plant, with their
//! discrete-time check at the real loop.
//!
//! The record is the ECU's, so the same analysis serves the offline simulator, the bench over
//! CAN and a real inverter (its `ecu-trace.csv`): what the loop adds (the ECU's hold, the bus,
//! the inverter's dead time, report age and filters) is in the measured response, and the fit
//! carries it as a delay and the inverter's two lags.

pub mod bode;
pub mod fit;
pub mod frf;
pub mod sampled;
pub mod swing;

use serde::Serialize;

use crate::config::Scenario;
use crate::ecu::params::TuningKind;
use crate::ecu::tuning::{self, Tuning};
use crate::ecu::EcuState;
use crate::trace::EcuRow;

/// Why a record cannot be identified.
#[derive(Debug, thiserror::Error)]
pub enum IdentError {
    /// The scenario has no excitation.
    #[error("the scenario has no [ecu.identify] table: nothing was excited")]
    NoExcitation,
    /// The record has no excitation window.
    #[error("the record never reached its excitation: {0}")]
    NoWindow(String),
    /// The response.
    #[error(transparent)]
    Frf(#[from] frf::FrfError),
    /// The fit.
    #[error(transparent)]
    Fit(#[from] fit::FitError),
    /// A tuning from the identified values.
    #[error(transparent)]
    Tuning(#[from] tuning::TuningError),
}

/// The two tunings a plant gets.
#[derive(Debug, Clone, Serialize)]
pub struct Tunings {
    /// Symmetrical optimum.
    pub stiff: Tuning,
    /// Damping optimum with active damping.
    pub active_damping: Tuning,
}

/// `identify.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Identification {
    /// Scenario name.
    pub scenario: String,
    /// Identified free belt resonance Ω0 (as in summary.json).
    pub omega0_rad_s: f64,
    /// Its 95 % bound (±).
    pub omega0_rad_s_ci95: f64,
    /// Identified Ω02, the crank's mode with the BSG held (as in summary.json).
    pub omega02_rad_s: f64,
    /// Its 95 % bound.
    pub omega02_rad_s_ci95: f64,
    /// Ω01, the BSG's mode with the crank held.
    pub omega01_rad_s: f64,
    /// Its 95 % bound.
    pub omega01_rad_s_ci95: f64,
    /// Belt stiffness k_L (as `belt.stiffness_n_m`).
    pub belt_stiffness_n_m: f64,
    /// Its 95 % bound.
    pub belt_stiffness_n_m_ci95: f64,
    /// Belt damping d_L (as `belt.damping_n_s_m`).
    pub belt_damping_n_s_m: f64,
    /// Its 95 % bound.
    pub belt_damping_n_s_m_ci95: f64,
    /// Damping ratio of the belt mode.
    pub zeta_belt: f64,
    /// J_ICE / (J_BSG i²).
    pub inertia_ratio: f64,
    /// BSG rotor inertia.
    pub bsg_inertia_kg_m2: f64,
    /// Crank inertia.
    pub engine_inertia_kg_m2: f64,
    /// The loop's delay as fitted.
    pub loop_delay_s: f64,
    /// What the ECU's design assumed: Ω0, Ω02.
    pub assumed_omega0_rad_s: f64,
    /// Assumed Ω02.
    pub assumed_omega02_rad_s: f64,
    /// Coherence over the band: the lowest and the mean.
    pub coherence_min: f64,
    /// Mean coherence.
    pub coherence_mean: f64,
    /// The excitation.
    pub excitation: crate::ecu::excitation::IdentifyConfig,
    /// From when to when it was analysed (ECU time).
    pub window_s: [f64; 2],
    /// The fit (model, bounds, residual).
    pub fit: fit::Fit,
    /// The tunings from the identified plant (with their discrete check at the real loop).
    pub tunings: Tunings,
    /// The measured response.
    pub frf: frf::Frf,
    /// Wall time of the analysis, s.
    pub analysis_s: f64,
    /// The engine's mean crank speed over the excitation, rpm.
    pub crank_speed_rpm: f64,
    /// The largest belt torque at the crank that the identified (linear) model gives for the
    /// excitation alone, N m ([`swing`]): what the excitation adds to the belt's load.
    pub belt_torque_swing_nm: f64,
    /// The BSG's lowest speed over the excitation as the ECU read it, rpm.
    pub bsg_speed_min_rpm: f64,
    /// Its mean over the excitation, rpm.
    pub bsg_speed_mean_rpm: f64,
    /// Where the result is less sure than its bounds say (an engine order on the belt mode, the
    /// BSG near a stop, segments too short for a chirp or a PRBS).
    pub warnings: Vec<String>,
}

/// An engine order closer than this (relative) to Ω0 makes the belt damping unreliable.
pub const ORDER_CLEARANCE: f64 = 0.15;

/// Warnings for the engine's firing orders (2nd and 4th of a four-cylinder four-stroke) near the
/// identified belt mode: their pulses (tens of N m of gas torque at idle) sit on the resonance's
/// flank, and the damping read from it is off by more than its bound (measured: −33 / +46 % with
/// the second order 9 % above Ω0).
pub fn order_warnings(crank_rpm: f64, omega0_rad_s: f64) -> Vec<String> {
    let f0 = omega0_rad_s / (2.0 * std::f64::consts::PI);
    let rot = crank_rpm / 60.0;
    [(2.0, "second"), (4.0, "fourth")]
        .iter()
        .filter(|(k, _)| (k * rot / f0 - 1.0).abs() < ORDER_CLEARANCE)
        .map(|(k, name)| {
            format!(
                "the engine's {name} order ({:.1} Hz at {crank_rpm:.0} rpm) lies within {:.0} % of the belt mode Ω0 ({f0:.1} Hz): Ω0 and Ω02 hold, the belt damping does not; identify again at an idle speed that moves the order clear (e.g. {:.0} rpm)",
                k * rot,
                100.0 * ORDER_CLEARANCE,
                // The nearest idle speed putting this order 25 % above Ω0.
                1.25 * f0 * 60.0 / k
            )
        })
        .collect()
}

/// The BSG's speed may fall to this fraction of its mean over the excitation before
/// [`stall_warning`] speaks: below it the next dip may cross zero (a 10 ms loop samples a
/// 24 Hz swing only every 86°, so its lowest sample can sit well above the true minimum).
pub const STALL_FRACTION: f64 = 0.25;

/// A warning when the BSG's speed fell near a stop during the excitation: where it crosses zero
/// its dry friction flips sign, the response is not the small-signal one the fit assumes, and
/// the damping reads wrong (a 5 N m chirp on the stiffer belt: the speed through zero at the
/// belt mode, the damping +53 %; the engine's firing beside the mode at 800 rpm: the same).
pub fn stall_warning(
    min_rpm: f64,
    mean_rpm: f64,
    cfg: &crate::ecu::excitation::IdentifyConfig,
) -> Option<String> {
    (min_rpm < STALL_FRACTION * mean_rpm).then(|| {
        format!(
            "the BSG's speed fell to {min_rpm:.0} rpm during the excitation (mean {mean_rpm:.0} rpm): near a stop its dry friction makes the response non-linear and the damping reads wrong; lower ecu.identify.amplitude_nm (now {} N m; offered: multisine 5, chirp 2, prbs 4), or raise the idle if an engine order sits on the belt mode",
            cfg.amplitude_nm
        )
    })
}

/// A warning for a sweep or a PRBS analysed in segments shorter than the 4 s they are offered
/// with: their damping reads high there ([`crate::ecu::excitation::default_period`]).
pub fn segment_warning(cfg: &crate::ecu::excitation::IdentifyConfig) -> Option<String> {
    use crate::ecu::excitation::{default_period, Signal};
    let offered = default_period(cfg.signal);
    (cfg.signal != Signal::Multisine && cfg.period_s < offered).then(|| {
        format!(
            "a {} analysed in {} s segments (ecu.identify.period_s): it is not periodic in a segment, and the belt mode's damping reads high in short ones (the stiffer belt: +15-22 % in 2 s); {offered} s is the default",
            if cfg.signal == Signal::Chirp { "chirp" } else { "PRBS" },
            cfg.period_s
        )
    })
}

/// The sweep rate the chirp is offered and checked with, octaves per minute: 2-40 Hz in 20 s
/// (4.32 octaves).
pub const OFFERED_CHIRP_OCT_PER_MIN: f64 = 60.0 * 4.321_928_094_887_363 / 20.0;

/// A warning for a chirp that sweeps faster than offered ([`OFFERED_CHIRP_OCT_PER_MIN`]). The
/// chirp is logarithmic, so it crosses a mode's half-power band (f_n / Q wide) in
/// `T / (Q ln(f_max / f_min))` whatever f_n: the rate in octaves per unit time says how long it
/// dwells on the belt mode (about 0.4 Hz wide on the stiffer belt, ringing for about a
/// second). Faster, Ω02 reads high (measured, 2 N m over 2-40 Hz on belts of 40 000 to
/// 61 776 N/m at the 1000 rpm idle: +0.8 to +1.1 % in 30 s, +1.1 to +1.6 % in 20 s, +1.7 to
/// +3.5 % in 15 s, +3.2 to +5.6 % in 10 s; the stiffest belt worst). A narrower band may take
/// less time.
pub fn sweep_warning(cfg: &crate::ecu::excitation::IdentifyConfig) -> Option<String> {
    use crate::ecu::excitation::Signal;
    let octaves = (cfg.f_max_hz / cfg.f_min_hz).log2();
    let rate = 60.0 * octaves / cfg.duration_s;
    (cfg.signal == Signal::Chirp && rate > OFFERED_CHIRP_OCT_PER_MIN * 1.001).then(|| {
        format!(
            "the chirp sweeps {rate:.1} oct/min ({}-{} Hz in {} s, ecu.identify): faster than the {OFFERED_CHIRP_OCT_PER_MIN:.1} oct/min it is checked at, it passes the belt mode too quickly and Ω02 reads high (2-40 Hz on the stiffer belts: +1.6 % in 20 s, +3.5 % in 15 s, +5.6 % in 10 s); give it at least {:.1} s (and scenario.duration_s room for it)",
            cfg.f_min_hz,
            cfg.f_max_hz,
            cfg.duration_s,
            60.0 * octaves / OFFERED_CHIRP_OCT_PER_MIN
        )
    })
}

/// The scenario with `[ecu.assumed]` set to what was identified.
pub fn with_identified(s: &Scenario, id: &fit::TwoMassFit) -> Scenario {
    let mut s = s.clone();
    let r2 = s.engine.pulley_radius_m.powi(2);
    let a = &mut s.ecu.assumed;
    a.belt_stiffness_n_m = Some(id.k_t_nm_rad / r2);
    a.belt_damping_n_s_m = Some(id.d_t_nms_rad / r2);
    a.bsg_inertia_kg_m2 = Some(id.j_bsg_kg_m2);
    a.engine_inertia_kg_m2 = Some(id.j_ice_kg_m2);
    s
}

/// Both tunings of a scenario's ECU.
pub fn tunings(s: &Scenario) -> Result<Tunings, tuning::TuningError> {
    let p = s.ecu_params();
    Ok(Tunings {
        stiff: tuning::compute(&p, TuningKind::Stiff)?,
        active_damping: tuning::compute(&p, TuningKind::ActiveDamping)?,
    })
}

/// What the fit holds fixed for a scenario: the pulley ratio, the ECU's inverter lags, and its
/// loop's cycle (the record is sampled at it).
pub fn known(s: &Scenario) -> fit::Known {
    let p = s.ecu_params();
    fit::Known {
        ratio: p.model.ratio,
        torque_lag_s: p.torque_time_constant_s,
        speed_filter_s: p.speed_filter_s,
        sample_s: s.ecu.cycle_s,
    }
}

/// Identifies the belt from the ECU's record of a run of `s`.
pub fn identify(s: &Scenario, rows: &[EcuRow]) -> Result<Identification, IdentError> {
    let t0 = std::time::Instant::now();
    let cfg = s.ecu.identify.clone().ok_or(IdentError::NoExcitation)?;
    let release = rows
        .iter()
        .find(|r| r.state == EcuState::Running)
        .map(|r| r.t_s)
        .ok_or_else(|| IdentError::NoWindow("the engine was never released to run".into()))?;
    let from = release + cfg.settle_s;
    let to = from + cfg.duration_s;
    let end = rows.last().map_or(0.0, |r| r.t_s);
    if end < to - 2.0 * s.ecu.cycle_s {
        return Err(IdentError::NoWindow(format!(
            "the record ends at {end:.3} s, before the excitation's end at {to:.3} s (release {release:.3} s + settle_s + duration_s): raise scenario.duration_s"
        )));
    }
    let w: Vec<&EcuRow> = rows
        .iter()
        .filter(|r| r.t_s >= from - 1e-9 && r.t_s < to - 1e-9)
        .collect();
    if let Some(r) = w
        .iter()
        .find(|r| r.state != EcuState::Running || !r.feedback_valid)
    {
        return Err(IdentError::NoWindow(format!(
            "at {:.3} s the ECU was in state {} with feedback {} (the excitation must run at idle)",
            r.t_s,
            r.state.name(),
            if r.feedback_valid { "valid" } else { "lost" }
        )));
    }
    let r: Vec<f64> = w.iter().map(|x| x.excitation_nm).collect();
    let u: Vec<f64> = w.iter().map(|x| x.torque_request_nm).collect();
    let y: Vec<f64> = w.iter().map(|x| x.bsg_speed_rad_s).collect();
    let dt = s.ecu.cycle_s;
    let seg = (cfg.period_s / dt).round() as usize;
    let frf = frf::estimate(&r, &u, &y, dt, seg, cfg.f_min_hz, cfg.f_max_hz)?;
    let p = s.ecu_params();
    let known = known(s);
    let i2 = p.model.ratio * p.model.ratio;
    let guess = fit::Guess {
        j_total_crank_kg_m2: p.model.j_bsg_kg_m2 * i2 + p.model.j_ice_kg_m2,
        delay_s: s.ecu.loop_delay_s + p.dead_time_s + 0.5 * dt,
        design: Some(fit::DesignPlant {
            j_bsg_kg_m2: p.model.j_bsg_kg_m2,
            j_ice_kg_m2: p.model.j_ice_kg_m2,
            k_t_nm_rad: p.model.k_t_nm_rad,
            d_t_nms_rad: p.model.d_t_nms_rad,
        }),
    };
    let f = fit::fit(&frf, &known, &guess, MIN_COHERENCE)?;
    let r2 = s.engine.pulley_radius_m.powi(2);
    let tun = tunings(&with_identified(s, &f.model))?;
    let (_, ao02, ao0) = p.model.resonances_rad_s();
    let band = &frf.coherence;
    let coherence_min = band.iter().copied().fold(1.0, f64::min);
    let coherence_mean = band.iter().sum::<f64>() / band.len().max(1) as f64;
    let mean_rpm = crate::rad_s_to_rpm(y.iter().sum::<f64>() / y.len().max(1) as f64);
    let min_rpm = crate::rad_s_to_rpm(y.iter().copied().fold(f64::INFINITY, f64::min));
    let crank_rpm = mean_rpm / p.model.ratio;
    let mut warnings = order_warnings(crank_rpm, f.omega0_rad_s.value);
    let swing = swing::predicted_swing_nm(&r, dt, &fit::params(&f.model, p.model.ratio), &known);
    warnings.extend(stall_warning(min_rpm, mean_rpm, &cfg));
    warnings.extend(segment_warning(&cfg));
    warnings.extend(sweep_warning(&cfg));
    Ok(Identification {
        scenario: s.scenario.name.clone(),
        omega0_rad_s: f.omega0_rad_s.value,
        omega0_rad_s_ci95: f.omega0_rad_s.ci95,
        omega02_rad_s: f.omega02_rad_s.value,
        omega02_rad_s_ci95: f.omega02_rad_s.ci95,
        omega01_rad_s: f.omega01_rad_s.value,
        omega01_rad_s_ci95: f.omega01_rad_s.ci95,
        belt_stiffness_n_m: f.k_t_nm_rad.value / r2,
        belt_stiffness_n_m_ci95: f.k_t_nm_rad.ci95 / r2,
        belt_damping_n_s_m: f.d_t_nms_rad.value / r2,
        belt_damping_n_s_m_ci95: f.d_t_nms_rad.ci95 / r2,
        zeta_belt: f.zeta_belt,
        inertia_ratio: f.inertia_ratio.value,
        bsg_inertia_kg_m2: f.model.j_bsg_kg_m2,
        engine_inertia_kg_m2: f.model.j_ice_kg_m2,
        loop_delay_s: f.model.delay_s,
        assumed_omega0_rad_s: ao0,
        assumed_omega02_rad_s: ao02,
        coherence_min,
        coherence_mean,
        excitation: cfg,
        window_s: [from, to],
        fit: f,
        tunings: tun,
        frf,
        analysis_s: t0.elapsed().as_secs_f64(),
        crank_speed_rpm: crank_rpm,
        belt_torque_swing_nm: swing,
        bsg_speed_min_rpm: min_rpm,
        bsg_speed_mean_rpm: mean_rpm,
        warnings,
    })
}

/// Bins below this coherence are left out of the fit.
pub const MIN_COHERENCE: f64 = 0.05;

/// The `[ecu.assumed]` override for a scenario to include (`identify --write-tuning`).
pub fn assumed_toml(id: &Identification, source: &str) -> String {
    format!(
        "# Identified by `bsg-hil identify` from {source}: Ω0 = {:.2} ± {:.2} rad/s, Ω02 = {:.2} ± {:.2} rad/s\n\
         # (95 %), coherence mean {:.2}. Include this file in a scenario to design from it; review it first.\n\
         [ecu.assumed]\n\
         belt_stiffness_n_m = {:.1}     # ± {:.1}\n\
         belt_damping_n_s_m = {:.4}     # ± {:.4}\n\
         bsg_inertia_kg_m2 = {:.6}\n\
         engine_inertia_kg_m2 = {:.5}\n",
        id.omega0_rad_s,
        id.omega0_rad_s_ci95,
        id.omega02_rad_s,
        id.omega02_rad_s_ci95,
        id.coherence_mean,
        id.belt_stiffness_n_m,
        id.belt_stiffness_n_m_ci95,
        id.belt_damping_n_s_m,
        id.belt_damping_n_s_m_ci95,
        id.bsg_inertia_kg_m2,
        id.engine_inertia_kg_m2,
    )
}

#[cfg(test)]
mod tests {
    use super::sweep_warning;
    use crate::ecu::excitation::{IdentifyConfig, Signal};

    fn chirp(f_min_hz: f64, f_max_hz: f64, duration_s: f64) -> IdentifyConfig {
        let t = format!(
            "signal = \"chirp\"\namplitude_nm = 2.0\nf_min_hz = {f_min_hz}\nf_max_hz = {f_max_hz}\nduration_s = {duration_s}"
        );
        toml::from_str(&t).unwrap()
    }

    /// The offered chirp and slower ones pass; a faster one is warned of, by its rate in
    /// octaves: a narrower band in less time passes, the same band in 15 s does not; the
    /// multisine and the PRBS are no sweeps.
    #[test]
    fn a_chirp_faster_than_offered_is_warned_of() {
        assert_eq!(sweep_warning(&chirp(2.0, 40.0, 20.0)), None);
        assert_eq!(sweep_warning(&chirp(3.0, 35.0, 20.0)), None);
        // log2(3) = 1.585 octaves at 12.97 oct/min: 7.33 s.
        assert_eq!(sweep_warning(&chirp(10.0, 30.0, 7.4)), None);
        assert!(sweep_warning(&chirp(10.0, 30.0, 7.2)).is_some());
        let w = sweep_warning(&chirp(2.0, 40.0, 15.0)).expect("15 s is too fast");
        assert!(w.contains("17.3 oct/min") && w.contains("20.0 s"), "{w}");
        for signal in [Signal::Multisine, Signal::Prbs] {
            let mut c = chirp(2.0, 40.0, 5.0);
            c.signal = signal;
            assert_eq!(sweep_warning(&c), None, "{signal:?}");
        }
    }
}
