//! The plain tables of a scenario that belong to the run itself (`[scenario]`, `[sim]`), and
//! the models' own tables re-exported: each model owns its parameters, config assembles them.

use serde::{Deserialize, Serialize};

pub use crate::ecu::params::{EcuConfig, EcuParams, StartConfig, TuningKind};
pub use crate::plant::params::{
    BeltConfig, BeltModel, BsgConfig, EngineConfig, FrictionConfig, GovernorConfig, InverterConfig,
    PlantParams,
};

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
    /// Plant integrator substep rate: at least 10 kHz with RK4, 1 kHz with `exact`.
    pub substep_hz: f64,
    /// `rk4` (the reference, default) or `exact` (the two-mass belt's linear part exactly).
    #[serde(default)]
    pub integrator: crate::plant::params::Integrator,
    /// Period of the rows written to trace.csv.
    pub trace_period_s: f64,
}
