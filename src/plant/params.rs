//! The plant's parameters, as the scenario's tables give them (`[bsg]`, `[belt]`, and the
//! tables the submodels own): deserialisable here, assembled by [`crate::config`], validated by
//! the model that uses them.

use serde::{Deserialize, Serialize};

pub use super::engine::{EngineConfig, GovernorConfig};
pub use super::friction::FrictionConfig;
pub use super::inverter::InverterConfig;
use crate::validate::Validator;

/// Everything [`super::Plant::new`] needs.
#[derive(Debug, Clone)]
pub struct PlantParams {
    /// BSG rotor and pulley.
    pub bsg: BsgConfig,
    /// Belt.
    pub belt: BeltConfig,
    /// Stribeck friction at the BSG.
    pub friction: FrictionConfig,
    /// Inverter.
    pub inverter: InverterConfig,
    /// Engine.
    pub engine: EngineConfig,
    /// The car behind the crank, if any.
    pub vehicle: Option<super::vehicle::VehicleConfig>,
    /// Substep rate.
    pub substep_hz: f64,
    /// How the two-mass belt is integrated (the slip belt always takes RK4).
    pub integrator: Integrator,
}

/// `sim.integrator`: how the plant integrates a substep.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Integrator {
    /// Classic fourth-order Runge-Kutta of the whole plant: the reference (≥ 10 kHz).
    #[default]
    Rk4,
    /// The two-mass belt's linear part exactly, the engine and friction torques at the
    /// substep's midpoint (`crate::plant::exact`; two-mass belt only, ≥ 1 kHz).
    Exact,
}

impl PlantParams {
    /// Belt ratio i = r_ICE / r_BSG.
    pub fn ratio(&self) -> f64 {
        self.engine.pulley_radius_m / self.bsg.pulley_radius_m
    }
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
    pub slip: super::slip::SlipConfig,
    /// `[belt.tensioner]`, for `model = "slip"`.
    #[serde(default)]
    pub tensioner: super::slip::TensionerConfig,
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

pub(crate) fn yes() -> bool {
    true
}

impl BsgConfig {
    /// Range checks.
    pub fn validate(&self, v: &mut Validator) {
        v.pos("bsg.inertia_kg_m2", self.inertia_kg_m2);
        v.pos("bsg.pulley_radius_m", self.pulley_radius_m);
    }
}
