//! The plain tables of a scenario: run, integrator, BSG, belt, friction, inverter, engine, ECU.

use serde::{Deserialize, Serialize};

/// `[scenario]`
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Human-readable name.
    pub name: String,
    /// Simulated duration.
    pub duration_s: f64,
}

/// `[sim]`
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Plant integrator substep rate (RK4), at least 10 kHz.
    pub substep_hz: f64,
    /// Period of the rows written to trace.csv.
    pub trace_period_s: f64,
}

/// `[bsg]`
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BsgConfig {
    /// Rotor inertia J_BSG.
    pub inertia_kg_m2: f64,
    /// Pulley radius r_BSG.
    pub pulley_radius_m: f64,
}

/// `[belt]`
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BeltConfig {
    /// Longitudinal stiffness k_L.
    pub stiffness_n_m: f64,
    /// Longitudinal damping d_L.
    pub damping_n_s_m: f64,
    /// `two-mass` (paper eqs. 5-9) or `slip` (spans, slip, tensioner: `crate::plant::slip`).
    #[serde(default)]
    pub model: BeltModel,
    /// `[belt.slip]`, for `model = "slip"`.
    #[serde(default)]
    pub slip: crate::plant::slip::SlipConfig,
    /// `[belt.tensioner]`, for `model = "slip"`.
    #[serde(default)]
    pub tensioner: crate::plant::slip::TensionerConfig,
}

/// Which belt model the plant integrates.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum BeltModel {
    /// The paper's two-mass elastic model.
    #[default]
    TwoMass,
    /// Two spans with pre-tension, slip at each pulley, optional tensioner arms.
    Slip,
}

/// `[friction]`: Stribeck friction at the BSG, paper eq. 10.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionConfig {
    /// Coulomb friction M_C.
    pub coulomb_nm: f64,
    /// Static (breakaway) friction M_S.
    pub static_nm: f64,
    /// Stribeck speed ω_s.
    pub stribeck_speed_rad_s: f64,
    /// Stribeck exponent δ (0.5..2).
    pub stribeck_exponent: f64,
}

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
    /// Period at which the inverter samples and reports its speed (sample and hold).
    pub speed_report_period_s: f64,
}

/// `[engine]`
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct EngineConfig {
    /// Crankshaft plus flywheel inertia J_ICE.
    pub inertia_kg_m2: f64,
    /// Crank pulley radius r_ICE.
    pub pulley_radius_m: f64,
    /// Cylinder bore (four cylinders, firing order 1-3-4-2).
    pub bore_m: f64,
    /// Piston stroke.
    pub stroke_m: f64,
    /// Connecting rod length (centre to centre).
    pub conrod_m: f64,
    /// Geometric compression ratio.
    pub compression_ratio: f64,
    /// Crank-angle-resolved gas (compression) torque on; `false` leaves a pure inertia with
    /// friction (for tests of the drive alone).
    #[serde(default = "yes")]
    pub gas_torque: bool,
    /// Polytropic exponent of compression and expansion.
    pub polytropic_exponent: f64,
    /// Manifold pressure at intake valve closing.
    pub intake_pressure_pa: f64,
    /// Crankcase (ambient) pressure.
    pub ambient_pressure_pa: f64,
    /// Dry friction torque at the crank (regularised near zero speed).
    pub friction_nm: f64,
    /// Viscous friction coefficient at the crank.
    pub viscous_friction_nm_s_rad: f64,
    /// Speed below which the dry friction is regularised (linear through zero).
    pub friction_regularisation_rad_s: f64,
    /// Crank angle at t = 0, degrees after top dead centre of cylinder 1 (firing).
    pub initial_crank_angle_deg: f64,
    /// The engine fires once the crank passes this speed with fuel enabled.
    pub fire_speed_rpm: f64,
    /// A running engine below this speed has stalled.
    pub stall_speed_rpm: f64,
    /// Idle governor set point.
    pub idle_speed_rpm: f64,
    /// Full-load brake torque curve, `[[rpm, N m], ...]` in rpm order (car scenarios); the ECU
    /// demands torque within it.
    #[serde(default)]
    pub full_load: Option<Vec<[f64; 2]>>,
    /// Idle governor.
    pub governor: GovernorConfig,
}

/// `[engine.governor]`: the engine's own idle speed governor (PI on crank speed).
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct GovernorConfig {
    /// Proportional gain.
    pub kp_nm_s_rad: f64,
    /// Integral time.
    pub ti_s: f64,
    /// Indicated-torque feed-forward (the engine's own friction estimate at idle).
    pub feedforward_nm: f64,
    /// Torque build-up lag (manifold filling), first order.
    pub torque_lag_s: f64,
    /// Largest mean indicated torque the governor may ask for.
    pub max_torque_nm: f64,
}

/// Which speed-controller tuning the ECU computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, clap::ValueEnum)]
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
    /// Engine-start sequence.
    pub start: StartConfig,
    /// Drive logic (boost, fill, recuperation, start/stop) for scenarios with `[vehicle]`.
    #[serde(default)]
    pub hybrid: Option<crate::ecu::hybrid::HybridConfig>,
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

pub(crate) fn yes() -> bool {
    true
}
