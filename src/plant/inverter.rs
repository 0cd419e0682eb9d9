//! The 48 V inverter as the speed controller sees it: a torque loop, its limits, and the speed
//! it reports.
//!
//! - Torque: unit-gain first-order lag T_m (paper eq. 1), discretised exactly over each step:
//!   `m(t+h) = m* + (m(t) − m*) e^{−h/T_m}`; the mechanical integrator gets the exact mean
//!   torque over the step.
//! - Limits on the request: |m*| ≤ M_max and |m* ω| ≤ P_max (a 48 V machine is power-limited
//!   well below its torque limit above a few hundred rpm).
//! - Speed report: sampled and held at the reporting period and quantised to the resolution of
//!   the reported signal, as a real inverter's status frame would carry it.
//!
//! What a bench engineer's inverter adds, each off by default (the paper has none of them):
//! - `dead_time_s`: the request reaches the torque loop this much later (PWM, current-loop
//!   computation), in whole plant substeps;
//! - `torque_slew_nm_s`: the torque set point moves at most this fast (the vendor's ramp);
//! - `speed_filter_s`: the speed estimator's first-order lag (resolver or sensorless observer
//!   filter) before the speed is sampled for the report;
//! - `[inverter.dc_link]`: the 48 V battery and cables behind the inverter, `V = OCV − R I`
//!   with `I = P_dc / V`; the power limit follows the voltage (`P_max V / V_nominal`), so the
//!   start sags the DC link and the inverter's power with it.

use serde::{Deserialize, Serialize};

/// `[inverter]`
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct InverterConfig {
    /// Torque loop first-order lag T_m.
    pub torque_time_constant_s: f64,
    /// Torque limit M_max (both directions).
    pub max_torque_nm: f64,
    /// Mechanical power limit (both directions).
    pub max_power_w: f64,
    /// Resolution of the reported BSG speed.
    pub speed_resolution_rpm: f64,
    /// Measurement noise on the reported speed: the standard deviation of a white Gaussian
    /// added to each report before quantisation (a resolver's; the same sequence every run).
    #[serde(default)]
    pub speed_noise_rpm: f64,
    /// Seed of the speed noise's generator: runs with the same seed see the same noise (a sweep
    /// varies it for repeated noisy runs).
    #[serde(default)]
    pub speed_noise_seed: u64,
    /// Period at which the inverter samples and reports its speed (sample and hold).
    pub speed_report_period_s: f64,
    /// Dead time from the torque request to the torque loop (0: none).
    #[serde(default)]
    pub dead_time_s: f64,
    /// Rate limit of the torque set point, N m/s (absent: none).
    #[serde(default)]
    pub torque_slew_nm_s: Option<f64>,
    /// Time constant of the speed estimator's first-order lag (0: none).
    #[serde(default)]
    pub speed_filter_s: f64,
    /// The DC link behind the inverter (absent: a stiff DC link at the nominal voltage).
    #[serde(default)]
    pub dc_link: Option<DcLinkConfig>,
}

/// `[inverter.dc_link]`: battery and cables as a voltage source behind a resistance.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DcLinkConfig {
    /// Open-circuit voltage of the battery.
    pub ocv_v: f64,
    /// Battery internal resistance plus cables.
    pub resistance_ohm: f64,
    /// Voltage at which the inverter delivers `max_power_w`.
    pub nominal_v: f64,
}

impl InverterConfig {
    /// Range checks of the optional keys.
    pub fn validate_extras(&self, v: &mut crate::validate::Validator) {
        v.non_neg("inverter.dead_time_s", self.dead_time_s);
        v.range("inverter.dead_time_s", self.dead_time_s, 0.0, 0.1);
        if let Some(r) = self.torque_slew_nm_s {
            v.pos("inverter.torque_slew_nm_s", r);
        }
        v.range("inverter.speed_filter_s", self.speed_filter_s, 0.0, 1.0);
        if let Some(d) = &self.dc_link {
            v.pos("inverter.dc_link.ocv_v", d.ocv_v);
            v.non_neg("inverter.dc_link.resistance_ohm", d.resistance_ohm);
            v.pos("inverter.dc_link.nominal_v", d.nominal_v);
        }
    }
}

/// Inverter state and parameters.
#[derive(Debug, Clone)]
pub struct Inverter {
    t_m_s: f64,
    max_torque_nm: f64,
    max_power_w: f64,
    speed_resolution_rad_s: f64,
    /// Standard deviation of the speed report's noise, and its generator's state.
    speed_noise_rad_s: f64,
    noise_state: u64,
    report_period_s: f64,
    torque_nm: f64,
    reported_speed_rad_s: f64,
    until_report_s: f64,
    /// (step, e^{−step/T_m}) of the last step: the step is nearly always the same.
    lag_cache: (f64, f64),
    /// Requests in flight through the dead time (a ring, allocated once), and where the next
    /// one goes.
    dead: Vec<f64>,
    dead_at: usize,
    slew_nm_s: Option<f64>,
    /// The set point after the slew limit.
    set_point_nm: f64,
    speed_filter_s: f64,
    filtered_speed_rad_s: f64,
    /// Power limit scale from the DC-link voltage (1: nominal).
    power_scale: f64,
}

impl Inverter {
    /// From the `[inverter]` table, for a plant stepped in substeps of `substep_s` (the dead
    /// time is a whole number of them).
    pub fn new(c: &InverterConfig, substep_s: f64) -> Self {
        let n = if substep_s > 0.0 {
            (c.dead_time_s / substep_s).round() as usize
        } else {
            0
        };
        Inverter {
            dead: vec![0.0; n],
            ..Self::from_config(c)
        }
    }

    /// From the `[inverter]` table, without dead time (see [`Inverter::new`]).
    pub fn from_config(c: &InverterConfig) -> Self {
        Inverter {
            dead: Vec::new(),
            dead_at: 0,
            slew_nm_s: c.torque_slew_nm_s,
            set_point_nm: 0.0,
            speed_filter_s: c.speed_filter_s,
            filtered_speed_rad_s: 0.0,
            power_scale: 1.0,
            t_m_s: c.torque_time_constant_s,
            max_torque_nm: c.max_torque_nm,
            max_power_w: c.max_power_w,
            speed_resolution_rad_s: crate::rpm_to_rad_s(c.speed_resolution_rpm),
            speed_noise_rad_s: crate::rpm_to_rad_s(c.speed_noise_rpm),
            // Seed 0 (the default) is the generator's original state; xorshift needs non-zero.
            noise_state: (0x9E37_79B9_7F4A_7C15
                ^ c.speed_noise_seed.wrapping_mul(0xD6E8_FEB8_6659_FD93))
            .max(1),
            report_period_s: c.speed_report_period_s,
            torque_nm: 0.0,
            // The plant starts at rest, so the report at t = 0 is 0; the first sample is due
            // one period later (samples at P, 2P, ...).
            reported_speed_rad_s: 0.0,
            until_report_s: c.speed_report_period_s,
            lag_cache: (0.0, 1.0),
        }
    }

    /// Largest torque magnitude available at speed ω: min(M_max, P_max/|ω|).
    pub fn torque_limit_nm(&self, omega_rad_s: f64) -> f64 {
        torque_limit_nm(
            self.max_torque_nm,
            self.max_power_w * self.power_scale,
            omega_rad_s,
        )
    }

    /// The DC-link voltage relative to the nominal one: the power limit follows it.
    pub fn set_power_scale(&mut self, scale: f64) {
        self.power_scale = if scale.is_finite() {
            scale.clamp(0.0, 1.5)
        } else {
            0.0
        };
    }

    /// Advances the torque loop by `dt_s` towards `request_nm` (limited at speed ω) and returns
    /// the mean torque over the step.
    #[inline]
    pub fn step_torque(&mut self, request_nm: f64, omega_rad_s: f64, dt_s: f64) -> f64 {
        let mut request = if request_nm.is_finite() {
            request_nm
        } else {
            0.0
        };
        if !self.dead.is_empty() {
            // The request of `dead.len()` substeps ago comes out; this one goes in.
            request = std::mem::replace(&mut self.dead[self.dead_at], request);
            self.dead_at = (self.dead_at + 1) % self.dead.len();
        }
        // Limited at the speed and DC-link voltage of now, when it reaches the torque loop.
        let lim = self.torque_limit_nm(omega_rad_s);
        let mut target = request.clamp(-lim, lim);
        if let Some(r) = self.slew_nm_s {
            let d = r * dt_s;
            target = target.clamp(self.set_point_nm - d, self.set_point_nm + d);
        }
        self.set_point_nm = target;
        if self.lag_cache.0 != dt_s {
            self.lag_cache = (dt_s, (-dt_s / self.t_m_s).exp());
        }
        let a = self.lag_cache.1;
        let m0 = self.torque_nm;
        self.torque_nm = target + (m0 - target) * a;
        // Settled: snap to the target. A lag decaying to zero otherwise ends in the subnormal
        // range (the smallest subnormal times e^{-h/T_m} rounds back to itself), where every
        // multiplication with it costs a hundred cycles.
        if (self.torque_nm - target).abs() < 1e-12 {
            self.torque_nm = target;
        }
        // Mean of the exponential over the step.
        target + (m0 - target) * (1.0 - a) * self.t_m_s / dt_s
    }

    /// Blocks the power stage (pulse inhibit): the torque is zero at once, not through the lag.
    /// The inverter's reaction to a lost or invalid torque request.
    pub fn block(&mut self) {
        self.torque_nm = 0.0;
        self.set_point_nm = 0.0;
        self.dead.iter_mut().for_each(|x| *x = 0.0);
    }

    /// Torque now, after the last step.
    pub fn torque_nm(&self) -> f64 {
        self.torque_nm
    }

    /// Advances the speed sampler by `dt_s`; samples `omega_rad_s` when a report falls due.
    pub fn step_speed_report(&mut self, omega_rad_s: f64, dt_s: f64) {
        let estimate = if self.speed_filter_s > 0.0 {
            // Exact for a speed held over the step.
            let a = (-dt_s / self.speed_filter_s).exp();
            self.filtered_speed_rad_s = omega_rad_s + (self.filtered_speed_rad_s - omega_rad_s) * a;
            self.filtered_speed_rad_s
        } else {
            omega_rad_s
        };
        self.until_report_s -= dt_s;
        if self.until_report_s <= 1e-12 {
            let q = self.speed_resolution_rad_s;
            let noisy = estimate + self.speed_noise_rad_s * self.gaussian();
            self.reported_speed_rad_s = (noisy / q).round() * q;
            self.until_report_s += self.report_period_s;
            if self.until_report_s <= 0.0 {
                self.until_report_s = self.report_period_s;
            }
        }
    }

    /// A standard normal draw (xorshift64* and Box-Muller; 0 without noise).
    fn gaussian(&mut self) -> f64 {
        if self.speed_noise_rad_s == 0.0 {
            return 0.0;
        }
        let mut u = || {
            self.noise_state ^= self.noise_state >> 12;
            self.noise_state ^= self.noise_state << 25;
            self.noise_state ^= self.noise_state >> 27;
            let x = self.noise_state.wrapping_mul(0x2545_F491_4F6C_DD1D);
            ((x >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let (a, b) = (u(), u());
        (-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos()
    }

    /// The last reported (sampled, quantised) BSG speed.
    pub fn reported_speed_rad_s(&self) -> f64 {
        self.reported_speed_rad_s
    }

    /// Torque limit M_max.
    pub fn max_torque_nm(&self) -> f64 {
        self.max_torque_nm
    }

    /// Power limit P_max.
    pub fn max_power_w(&self) -> f64 {
        self.max_power_w
    }
}

/// min(M_max, P_max/|ω|), shared by the inverter and the ECU's anti-windup.
pub fn torque_limit_nm(max_torque_nm: f64, max_power_w: f64, omega_rad_s: f64) -> f64 {
    let w = omega_rad_s.abs();
    if w * max_torque_nm <= max_power_w {
        max_torque_nm
    } else {
        max_power_w / w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> InverterConfig {
        InverterConfig {
            torque_time_constant_s: 0.16e-3,
            max_torque_nm: 75.0,
            max_power_w: 10_000.0,
            speed_resolution_rpm: 0.5,
            speed_noise_rpm: 0.0,
            speed_noise_seed: 0,
            speed_report_period_s: 1e-3,
            dead_time_s: 0.0,
            torque_slew_nm_s: None,
            speed_filter_s: 0.0,
            dc_link: None,
        }
    }

    fn inv() -> Inverter {
        Inverter::from_config(&config())
    }

    fn with(f: impl FnOnce(&mut InverterConfig), substep_s: f64) -> Inverter {
        let mut c = config();
        f(&mut c);
        Inverter::new(&c, substep_s)
    }

    /// Dead time: the torque loop sees the request exactly n substeps later; the slew limit
    /// bounds the set point's rate; the estimator filter is an exact first-order lag.
    #[test]
    fn dead_time_slew_and_estimator_lag() {
        let h = 5e-5;
        let mut d = with(|c| c.dead_time_s = 5e-4, h);
        for k in 0..10 {
            d.step_torque(10.0, 0.0, h);
            assert_eq!(d.torque_nm(), 0.0, "substep {k}: still in flight");
        }
        d.step_torque(10.0, 0.0, h);
        assert!(d.torque_nm() > 0.0);
        let mut s = with(|c| c.torque_slew_nm_s = Some(1000.0), h);
        let mut t_sp = 0.0;
        for _ in 0..200 {
            s.step_torque(50.0, 0.0, h);
            t_sp = s.set_point_nm;
        }
        // 200 substeps of 50 us at 1000 N m/s: 10 N m.
        assert!((t_sp - 10.0).abs() < 1e-9, "{t_sp}");
        let mut f = with(|c| c.speed_filter_s = 2e-3, h);
        for _ in 0..40 {
            f.step_speed_report(100.0, h);
        }
        // After 2 ms (one time constant): 63.2 % of the step, reported at the 1 ms sample.
        let want = 100.0 * (1.0 - (-1.0f64).exp());
        assert!((f.filtered_speed_rad_s - want).abs() < 1e-9);
        assert!((f.reported_speed_rad_s() - want).abs() < crate::rpm_to_rad_s(0.5));
    }

    #[test]
    fn lag_is_exact_first_order() {
        // Whatever the step size, the torque after T_m is 1 − 1/e of a 10 N m step.
        for n in [1usize, 3, 16, 160] {
            let mut i = inv();
            let h = 0.16e-3 / n as f64;
            for _ in 0..n {
                i.step_torque(10.0, 0.0, h);
            }
            let expect = 10.0 * (1.0 - (-1.0_f64).exp());
            assert!((i.torque_nm() - expect).abs() < 1e-12, "n={n}");
        }
        // The mean over one step from zero: 10 (1 − T_m/h (1 − e^{−h/T_m})).
        let mut i = inv();
        let h = 1e-4;
        let mean = i.step_torque(10.0, 0.0, h);
        let expect = 10.0 * (1.0 - 0.16e-3 / h * (1.0 - (-h / 0.16e-3_f64).exp()));
        assert!((mean - expect).abs() < 1e-12);
    }

    #[test]
    fn limits_torque_and_power() {
        let i = inv();
        assert_eq!(i.torque_limit_nm(0.0), 75.0);
        assert_eq!(i.torque_limit_nm(100.0), 75.0);
        assert!((i.torque_limit_nm(-200.0) - 50.0).abs() < 1e-12);
        let mut i = inv();
        for _ in 0..1000 {
            i.step_torque(500.0, 200.0, 1e-4);
        }
        assert!((i.torque_nm() - 50.0).abs() < 1e-9);
        // Garbage requests are treated as zero, never applied.
        let mut i = inv();
        i.step_torque(f64::NAN, 0.0, 1e-3);
        assert_eq!(i.torque_nm(), 0.0);
    }

    #[test]
    fn speed_report_holds_and_quantises() {
        let mut i = inv();
        let q = crate::rpm_to_rad_s(0.5);
        // Nothing reported before the first period ends (the plant starts at rest).
        for _ in 0..9 {
            i.step_speed_report(10.0, 1e-4);
            assert_eq!(i.reported_speed_rad_s(), 0.0);
        }
        i.step_speed_report(10.0, 1e-4);
        let first = i.reported_speed_rad_s();
        assert!((first - (10.0 / q).round() * q).abs() < 1e-12);
        assert!(first != 10.0, "quantised to the resolution");
        // Held for the rest of the next period.
        for _ in 0..9 {
            i.step_speed_report(20.0, 1e-4);
            assert_eq!(i.reported_speed_rad_s(), first);
        }
        i.step_speed_report(20.0, 1e-4);
        assert!((i.reported_speed_rad_s() - 20.0).abs() <= q / 2.0 + 1e-12);
    }
}
