//! The ECU's parameters: its own table (`[ecu]`, deserialisable here) and what it designs its
//! tuning from, the plant model it assumes ([`EcuParams`], assembled by [`crate::config`]).

use serde::{Deserialize, Serialize};

use crate::plant::belt::TwoMass;

/// Which speed-controller tuning the ECU computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TuningKind {
    /// Symmetrical optimum, stiff-transmission assumption (paper eqs. 13-14).
    Stiff,
    /// Damping optimum with active damping of the belt mode (paper eqs. 20-21).
    ActiveDamping,
}

impl TuningKind {
    /// The name used in files and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            TuningKind::Stiff => "stiff",
            TuningKind::ActiveDamping => "active-damping",
        }
    }
}

impl std::str::FromStr for TuningKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "stiff" => Ok(TuningKind::Stiff),
            "active-damping" => Ok(TuningKind::ActiveDamping),
            _ => Err(format!("`{s}`: a tuning is `stiff` or `active-damping`")),
        }
    }
}

/// `[ecu]`
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct EcuConfig {
    /// Controller sample period.
    pub cycle_s: f64,
    /// Delay from speed sampling to torque application beyond the zero-order hold
    /// (computation, transport, the peer's cycle).
    pub loop_delay_s: f64,
    /// Tuning computed at start-up.
    pub tuning: TuningKind,
    /// Damping optimum characteristic ratio D2 (active damping).
    pub d2: f64,
    /// Damping optimum characteristic ratio D3 (active damping).
    pub d3: f64,
    /// Override of the equivalent lag T_Σ used by the stiff design. When absent, T_Σ is computed
    /// as T_m + cycle/2 + loop delay (+ the mean extra age of a slower speed report).
    #[serde(default)]
    pub t_sigma_override_s: Option<f64>,
    /// Set-point weight b of the 2-DOF PI: 0 is the I-P form (no PI zero on the reference), 1 the
    /// textbook PI.
    pub setpoint_weight: f64,
    /// Fit the active-damping design to the loop: when the damping optimum's gain is unstable at
    /// the configured cycle and delay (a vendor's 10 ms loop), reduce K_cω until the sampled loop
    /// has `min_stability_margin` (the stiff design is the paper's formula, kept as it is).
    #[serde(default = "super::params::yes")]
    pub fit_to_loop: bool,
    /// Required stability margin 1 − |z|max of the sampled loop: the fitted design's target and
    /// a precondition of arming on real hardware.
    #[serde(default = "default_margin")]
    pub min_stability_margin: f64,
    /// How long a re-arm holds the inverter's fault-reset request before it asks for standby,
    /// whatever the inverter reports meanwhile (a vendor's manual: "fault reset for 100 ms, then
    /// standby"). Absent: at least `REARM_CYCLES` cycles and until the inverter no longer
    /// reports its fault, at most `REARM_MAX_S`.
    #[serde(default)]
    pub fault_reset_s: Option<f64>,
    /// Quality of the measurement notch at Ω0 that the fit to the loop adds (1: about one octave
    /// wide).
    #[serde(default = "default_notch_q")]
    pub notch_q: f64,
    /// Engine-start sequence.
    pub start: StartConfig,
    /// Drive logic (boost, fill, recuperation, start/stop) for scenarios with `[vehicle]`.
    #[serde(default)]
    pub hybrid: Option<crate::ecu::hybrid::HybridConfig>,
    /// What the ECU asks of the BSG after the release (step, ramp, friction compensation,
    /// idle damping).
    #[serde(default)]
    pub release: super::release::ReleaseConfig,
    /// The plant the ECU designs from, where it differs from the plant that runs (model error).
    #[serde(default)]
    pub assumed: AssumedPlant,
    /// A torque excitation once the engine idles, to identify the belt (`bsg-hil identify`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub identify: Option<super::excitation::IdentifyConfig>,
}

/// `[ecu.assumed]`: the plant parameters the ECU designs its tuning, notch, idle damping and
/// friction compensation from. Each key absent takes the plant's own (true) value, so by
/// default the ECU knows its plant exactly (the paper's case). Units as in the plant's tables.
#[derive(Debug, Clone, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AssumedPlant {
    /// Belt stiffness k_L (N/m); true value `belt.stiffness_n_m`.
    pub belt_stiffness_n_m: Option<f64>,
    /// Belt damping d_L (N s/m); true value `belt.damping_n_s_m`.
    pub belt_damping_n_s_m: Option<f64>,
    /// BSG rotor inertia; true value `bsg.inertia_kg_m2`.
    pub bsg_inertia_kg_m2: Option<f64>,
    /// Crank and flywheel inertia; true value `engine.inertia_kg_m2`.
    pub engine_inertia_kg_m2: Option<f64>,
    /// Pulley ratio i = r_ICE / r_BSG; true value from the two pulley radii.
    pub ratio: Option<f64>,
    /// Inverter torque lag T_m; true value `inverter.torque_time_constant_s`.
    pub torque_time_constant_s: Option<f64>,
    /// Inverter dead time; true value `inverter.dead_time_s`.
    pub dead_time_s: Option<f64>,
    /// Time constant of the inverter's speed estimator; true value `inverter.speed_filter_s`.
    pub speed_filter_s: Option<f64>,
    /// BSG Coulomb friction (friction compensation); true value `friction.coulomb_nm`.
    pub bsg_coulomb_nm: Option<f64>,
}

impl AssumedPlant {
    /// Range checks of the keys given.
    pub fn validate(&self, v: &mut crate::validate::Validator) {
        for (k, x) in [
            ("ecu.assumed.belt_stiffness_n_m", self.belt_stiffness_n_m),
            ("ecu.assumed.bsg_inertia_kg_m2", self.bsg_inertia_kg_m2),
            (
                "ecu.assumed.engine_inertia_kg_m2",
                self.engine_inertia_kg_m2,
            ),
            ("ecu.assumed.ratio", self.ratio),
            (
                "ecu.assumed.torque_time_constant_s",
                self.torque_time_constant_s,
            ),
        ] {
            if let Some(x) = x {
                v.pos(k, x);
            }
        }
        for (k, x) in [
            ("ecu.assumed.belt_damping_n_s_m", self.belt_damping_n_s_m),
            ("ecu.assumed.bsg_coulomb_nm", self.bsg_coulomb_nm),
        ] {
            if let Some(x) = x {
                v.non_neg(k, x);
            }
        }
        // The same ranges as the inverter's own keys.
        if let Some(x) = self.dead_time_s {
            v.range("ecu.assumed.dead_time_s", x, 0.0, 0.1);
        }
        if let Some(x) = self.speed_filter_s {
            v.range("ecu.assumed.speed_filter_s", x, 0.0, 1.0);
        }
    }
}

/// `[ecu.start]`
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct StartConfig {
    /// Time at which the ECU begins to crank.
    pub begin_s: f64,
    /// Crank speed the BSG speed controller is asked to hold while cranking.
    pub crank_speed_rpm: f64,
    /// Reference ramp rate (crank side); 0 means a step.
    pub reference_ramp_rpm_s: f64,
    /// Time after which speed control is released, once the engine runs (paper: 0.4 s).
    pub release_s: f64,
    /// If the engine does not run by this time, the start is aborted (torque zero, fuel off).
    pub timeout_s: f64,
}

fn default_margin() -> f64 {
    0.01
}

fn default_notch_q() -> f64 {
    1.0
}

pub(crate) fn yes() -> bool {
    true
}

/// Everything [`super::Ecu::new`] and [`super::tuning::compute`] need: the ECU's table and the
/// plant as the ECU assumes it.
#[derive(Debug, Clone)]
pub struct EcuParams {
    /// `[ecu]`.
    pub ecu: EcuConfig,
    /// The two-mass model the tuning is designed from.
    pub model: TwoMass,
    /// Inverter torque lag T_m it designs with.
    pub torque_time_constant_s: f64,
    /// Inverter dead time it designs with (added to the loop delay).
    pub dead_time_s: f64,
    /// Time constant of the inverter's speed estimator it designs with (a first-order lag on
    /// the reported speed; in T_Σ and in the discrete check).
    pub speed_filter_s: f64,
    /// BSG Coulomb friction it assumes (friction compensation after the release).
    pub bsg_coulomb_nm: f64,
    /// Torque limit.
    pub max_torque_nm: f64,
    /// Power limit.
    pub max_power_w: f64,
    /// Period of the inverter's speed report.
    pub speed_report_period_s: f64,
    /// Engine full-load curve (car scenarios).
    pub full_load: Option<Vec<[f64; 2]>>,
    /// A car is behind the crank (drive logic on).
    pub vehicle: bool,
}
