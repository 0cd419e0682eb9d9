//! What the ECU asks of the BSG once the engine has taken over (state `running` of an engine
//! start): the hand-over of the crank from speed control to the engine's idle governor.
//!
//! The paper steps the torque request to zero at the release. The BSG then stops carrying its
//! own Coulomb friction (9 N m, 21 N m at the crank) at once; the governor needs ~0.1 s to pick
//! it up, the crank dips from 800 to ~620 rpm, where the engine's second order sits on the free
//! belt mode Ω0, and the belt rings. Three measures a production ECU would take, each off by
//! default (`[ecu.release]`), and combinable:
//! - `ramp_s`: the request ramps linearly from its mean over the last cranking cycles (20 ms
//!   low-pass) to zero over `ramp_s`, so the governor takes the load over gradually;
//! - `friction_compensation`: the BSG keeps carrying its own Coulomb friction (the value the ECU
//!   assumes, `ecu.assumed.bsg_coulomb_nm`), faded out over `friction_fade_s` (0: held);
//! - `idle_damping_zeta`: active damping of the belt mode at idle, the BSG in torque mode:
//!   `m* = −K_d BP(ω_BSG)`, with `BP` a band-pass at the assumed Ω0 (quality
//!   `idle_damping_q`, unit gain and zero phase at Ω0, zero at DC: zero mean torque) and
//!   `K_d = 2 ζ J_BSG (1 + J_BSG i² / J_ICE) Ω0` (a damper to ground on the light side of the
//!   free mode adds ζ to it), limited to ±`idle_damping_max_nm`.
//!
//! [`Release::step`] is pure: speed in, time step in, request out.

use serde::{Deserialize, Serialize};

use super::filter::Biquad;
use crate::plant::belt::TwoMass;

/// `[ecu.release]`
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ReleaseConfig {
    /// Ramp of the torque request from its mean while cranking to zero (0: a step, the paper).
    #[serde(default)]
    pub ramp_s: f64,
    /// After the release the BSG carries its own Coulomb friction (as the ECU assumes it).
    #[serde(default)]
    pub friction_compensation: bool,
    /// Linear fade-out of the friction compensation (0: held for as long as the engine runs).
    #[serde(default)]
    pub friction_fade_s: f64,
    /// Active damping at idle: the damping ratio it adds to the free belt mode Ω0 (0: off).
    #[serde(default)]
    pub idle_damping_zeta: f64,
    /// Quality of the band-pass at Ω0 that idle damping feeds back (1: about one octave wide,
    /// which holds the engine's second order from 620 to 830 rpm).
    #[serde(default = "one")]
    pub idle_damping_q: f64,
    /// Torque authority of idle damping, N m at the BSG.
    #[serde(default = "default_idle_max")]
    pub idle_damping_max_nm: f64,
}

fn one() -> f64 {
    1.0
}

fn default_idle_max() -> f64 {
    20.0
}

impl Default for ReleaseConfig {
    fn default() -> Self {
        ReleaseConfig {
            ramp_s: 0.0,
            friction_compensation: false,
            friction_fade_s: 0.0,
            idle_damping_zeta: 0.0,
            idle_damping_q: one(),
            idle_damping_max_nm: default_idle_max(),
        }
    }
}

impl ReleaseConfig {
    /// Range checks.
    pub fn validate(&self, v: &mut crate::validate::Validator) {
        v.non_neg("ecu.release.ramp_s", self.ramp_s);
        v.non_neg("ecu.release.friction_fade_s", self.friction_fade_s);
        v.range(
            "ecu.release.idle_damping_zeta",
            self.idle_damping_zeta,
            0.0,
            2.0,
        );
        v.range("ecu.release.idle_damping_q", self.idle_damping_q, 0.1, 20.0);
        v.pos("ecu.release.idle_damping_max_nm", self.idle_damping_max_nm);
    }

    /// The step release of the paper: nothing after it.
    pub fn is_step(&self) -> bool {
        self.ramp_s == 0.0 && !self.friction_compensation && self.idle_damping_zeta == 0.0
    }
}

/// Gain K_d (N m s/rad at the BSG) that adds damping ratio `zeta` to the free belt mode of
/// `m` when fed back as a damper to ground on the BSG.
pub fn idle_damping_gain(m: &TwoMass, zeta: f64) -> f64 {
    let (_, _, o0) = m.resonances_rad_s();
    let j_b = m.j_bsg_kg_m2;
    // Modal inertia of the free mode seen at the BSG (BSG amplitude 1).
    let modal = j_b * (1.0 + j_b * m.ratio * m.ratio / m.j_ice_kg_m2);
    2.0 * zeta * modal * o0
}

/// Active damping of the free belt mode in torque mode: `−K_d BP(ω_BSG)`, limited.
#[derive(Debug, Clone)]
pub struct BeltDamper {
    kd_nms_rad: f64,
    band: Biquad,
    max_nm: f64,
    primed: bool,
}

impl BeltDamper {
    /// Adds `zeta` to the free mode of `m` (the assumed plant), band quality `q`, limited to
    /// ±`max_nm`, sampled every `cycle_s`. None when off (ζ = 0) or Ω0 is above Nyquist.
    pub fn new(m: &TwoMass, zeta: f64, q: f64, max_nm: f64, cycle_s: f64) -> Option<Self> {
        if zeta <= 0.0 {
            return None;
        }
        let (_, _, o0) = m.resonances_rad_s();
        Some(BeltDamper {
            kd_nms_rad: idle_damping_gain(m, zeta),
            band: Biquad::band_pass(o0, q, cycle_s)?,
            max_nm,
            primed: false,
        })
    }

    /// The gain fed back.
    pub fn kd_nms_rad(&self) -> f64 {
        self.kd_nms_rad
    }

    /// Forgets the speed history: the next step starts as if that speed had always been.
    pub fn reset(&mut self) {
        self.primed = false;
    }

    /// One sample of the BSG speed: the damping torque.
    pub fn step(&mut self, omega_bsg_rad_s: f64) -> f64 {
        if !self.primed {
            self.band.reset_to(omega_bsg_rad_s);
            self.primed = true;
        }
        let bp = self.band.step(omega_bsg_rad_s);
        (-self.kd_nms_rad * bp).clamp(-self.max_nm, self.max_nm)
    }
}

/// Largest phase lag at Ω0 a belt damper is allowed: at 45° it keeps cos 45° = 71 % of its
/// damping; beyond 90° it would feed the mode.
pub const MAX_DAMPER_LAG_RAD: f64 = std::f64::consts::FRAC_PI_4;

/// Phase lag of the ECU's loop at the assumed Ω0: the zero-order hold (T_s/2), the loop delay,
/// the inverter's dead time and the mean extra age of a slower speed report as pure delay, the
/// torque lag T_m and the speed-estimator lag as first-order lags.
pub fn damper_lag_rad(p: &super::params::EcuParams) -> f64 {
    let (_, _, o0) = p.model.resonances_rad_s();
    let delay = super::tuning::effective_delay_s(
        p.ecu.cycle_s,
        p.ecu.loop_delay_s + p.dead_time_s,
        p.speed_report_period_s,
    ) + 0.5 * p.ecu.cycle_s;
    o0 * delay + (o0 * p.torque_time_constant_s).atan() + (o0 * p.speed_filter_s).atan()
}

/// The release in progress.
#[derive(Debug, Clone)]
pub struct Release {
    cfg: ReleaseConfig,
    coulomb_nm: f64,
    damper: Option<BeltDamper>,
    since_s: f64,
    from_nm: f64,
}

/// What the release asks for this cycle, split by measure (for traces and tests).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ReleaseOutput {
    /// The whole request, limited to `limit_nm`.
    pub torque_nm: f64,
    /// The ramp's part.
    pub ramp_nm: f64,
    /// The friction compensation's part.
    pub friction_nm: f64,
    /// Idle damping's part.
    pub damping_nm: f64,
}

impl Release {
    /// For the plant the ECU assumes (`m`, its BSG Coulomb friction), sampled every `cycle_s`.
    pub fn new(cfg: &ReleaseConfig, m: &TwoMass, coulomb_nm: f64, cycle_s: f64) -> Self {
        Release {
            cfg: cfg.clone(),
            coulomb_nm,
            damper: BeltDamper::new(
                m,
                cfg.idle_damping_zeta,
                cfg.idle_damping_q,
                cfg.idle_damping_max_nm,
                cycle_s,
            ),
            since_s: 0.0,
            from_nm: 0.0,
        }
    }

    /// The gain idle damping feeds back (0: off).
    pub fn kd_nms_rad(&self) -> f64 {
        self.damper.as_ref().map_or(0.0, BeltDamper::kd_nms_rad)
    }

    /// Starts a release from the (mean) cranking request `from_nm`.
    pub fn begin(&mut self, from_nm: f64) {
        self.since_s = 0.0;
        self.from_nm = if from_nm.is_finite() { from_nm } else { 0.0 };
        if let Some(d) = &mut self.damper {
            d.reset();
        }
    }

    /// One cycle `dt_s` long, on a fresh BSG speed; `limit_nm` is the torque available now.
    pub fn step(&mut self, omega_bsg_rad_s: f64, limit_nm: f64, dt_s: f64) -> ReleaseOutput {
        let c = &self.cfg;
        let ramp_nm = if c.ramp_s > 0.0 {
            self.from_nm * (1.0 - self.since_s / c.ramp_s).max(0.0)
        } else {
            0.0
        };
        let friction_nm = if c.friction_compensation {
            let fade = if c.friction_fade_s > 0.0 {
                (1.0 - self.since_s / c.friction_fade_s).max(0.0)
            } else {
                1.0
            };
            // Coulomb friction opposes the motion; below 1 rad/s it is faded in smoothly.
            self.coulomb_nm * (omega_bsg_rad_s / 1.0).clamp(-1.0, 1.0) * fade
        } else {
            0.0
        };
        // Primed with the first speed of the release: no start-up transient.
        let damping_nm = self
            .damper
            .as_mut()
            .map_or(0.0, |d| d.step(omega_bsg_rad_s));
        self.since_s += dt_s;
        // The ramp alone ends at zero: it never adds to what the other two ask.
        let total = ramp_nm + friction_nm + damping_nm;
        let lim = limit_nm.abs();
        ReleaseOutput {
            torque_nm: total.clamp(-lim, lim),
            ramp_nm,
            friction_nm,
            damping_nm,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::plant::belt::paper_table_1 as belt;

    /// The ramp goes linearly from the last request to zero in `ramp_s`; a step is zero at once.
    #[test]
    fn ramp_is_linear_and_a_step_is_immediate() {
        let m = belt();
        let cfg = ReleaseConfig {
            ramp_s: 0.1,
            ..Default::default()
        };
        let mut r = Release::new(&cfg, &m, 9.0, 1e-3);
        r.begin(12.0);
        let out: Vec<f64> = (0..150)
            .map(|_| r.step(200.0, 75.0, 1e-3).torque_nm)
            .collect();
        assert!((out[0] - 12.0).abs() < 1e-12);
        assert!((out[50] - 6.0).abs() < 1e-9, "{}", out[50]);
        assert!(out[100..].iter().all(|&x| x == 0.0));
        let mut s = Release::new(&ReleaseConfig::default(), &m, 9.0, 1e-3);
        s.begin(12.0);
        assert_eq!(s.step(200.0, 75.0, 1e-3).torque_nm, 0.0);
    }

    /// Friction compensation carries the assumed Coulomb friction in the direction of motion,
    /// fading out linearly.
    #[test]
    fn friction_compensation_follows_the_motion_and_fades() {
        let cfg = ReleaseConfig {
            friction_compensation: true,
            friction_fade_s: 1.0,
            ..Default::default()
        };
        let mut r = Release::new(&cfg, &belt(), 9.0, 1e-3);
        r.begin(0.0);
        assert!((r.step(200.0, 75.0, 1e-3).friction_nm - 9.0).abs() < 1e-12);
        for _ in 0..499 {
            r.step(200.0, 75.0, 1e-3);
        }
        assert!((r.step(200.0, 75.0, 1e-3).friction_nm - 4.5).abs() < 1e-9);
        let mut back = Release::new(&cfg, &belt(), 9.0, 1e-3);
        back.begin(0.0);
        assert!((back.step(-200.0, 75.0, 1e-3).friction_nm + 9.0).abs() < 1e-12);
    }

    /// Idle damping: zero mean on a steady speed, and at Ω0 a torque in phase with −ω of
    /// amplitude K_d·ω̂ (a damper); far below or above Ω0, little.
    #[test]
    fn idle_damping_is_a_damper_at_the_belt_mode_only() {
        let m = belt();
        let (_, _, o0) = m.resonances_rad_s();
        let cfg = ReleaseConfig {
            idle_damping_zeta: 0.3,
            idle_damping_max_nm: 1e3,
            ..Default::default()
        };
        let kd = idle_damping_gain(&m, 0.3);
        let dt = 1e-4;
        let run = |w: f64| {
            let mut r = Release::new(&cfg, &m, 9.0, dt);
            r.begin(0.0);
            let (mut peak, mut corr, mut norm, mut mean, mut n) = (0f64, 0.0, 0.0, 0.0, 0.0);
            for k in 0..40_000 {
                let t = k as f64 * dt;
                let osc = 5.0 * (w * t).sin();
                let u = r.step(250.0 + osc, 75.0, dt).damping_nm;
                if k > 20_000 {
                    peak = peak.max(u.abs());
                    corr += -u * osc;
                    norm += u * u;
                    mean += u;
                    n += 1.0;
                }
            }
            // corr / sqrt(norm · Σosc²) ≈ 1 means the torque is exactly −K ω.
            let osc2 = 12.5 * n;
            (peak, corr / (norm * osc2).sqrt(), mean / n)
        };
        let (peak, phase, mean) = run(o0);
        assert!(
            (peak / (kd * 5.0) - 1.0).abs() < 0.02,
            "{peak} vs {}",
            kd * 5.0
        );
        assert!(phase > 0.99, "in phase with −ω: {phase}");
        // Zero mean: over ~43 periods, not a whole number of them, a sinusoid leaves up to
        // peak / (π · 43) ≈ 0.7 % of its peak in the mean.
        assert!(mean.abs() < 1e-2 * peak, "zero mean: {mean}");
        assert!(run(o0 / 10.0).0 < 0.15 * kd * 5.0);
        assert!(run(o0 * 10.0).0 < 0.15 * kd * 5.0);
    }
}
