//! Two-mass elastic belt drive (paper eqs. 5-9), written on one side: referred to the crank.
//!
//! State: the belt twist `Δα = α_BSG/i − α_ICE` (crank side), the two speeds, the crank angle.
//! - `m = k_T Δα + d_T (ω_BSG/i − ω_ICE)`, with `k_T = k_L r_ICE²`, `d_T = d_L r_ICE²`;
//! - `J_BSG dω_BSG/dt = m_BSG − m/i − m_f`;
//! - `J_ICE dω_ICE/dt = m + T_engine` (the engine's net torque: gas + combustion − friction).
//!
//! Storing the twist rather than both absolute angles keeps the spring force exact however long
//! a run lasts.

use super::params::PlantParams;

/// Parameters of the two-mass model, all referred to the crank where a choice exists.
#[derive(Debug, Clone, Copy)]
pub struct TwoMass {
    /// BSG rotor inertia.
    pub j_bsg_kg_m2: f64,
    /// Crank + flywheel inertia.
    pub j_ice_kg_m2: f64,
    /// Belt ratio i = r_ICE / r_BSG.
    pub ratio: f64,
    /// Torsional stiffness at the crank, k_L r_ICE².
    pub k_t_nm_rad: f64,
    /// Torsional damping at the crank, d_L r_ICE².
    pub d_t_nms_rad: f64,
}

/// Mechanical state integrated by the plant.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MechState {
    /// Belt twist Δα (crank side).
    pub twist_rad: f64,
    /// BSG rotor speed.
    pub omega_bsg_rad_s: f64,
    /// Crank speed.
    pub omega_ice_rad_s: f64,
    /// Crank angle, kept in [0, 4π) (one engine cycle).
    pub theta_crank_rad: f64,
}

impl TwoMass {
    /// From the plant's `[bsg]`, `[belt]` and `[engine]` tables (eqs. 8-9).
    pub fn new(s: &PlantParams) -> Self {
        let r_ice = s.engine.pulley_radius_m;
        TwoMass {
            j_bsg_kg_m2: s.bsg.inertia_kg_m2,
            j_ice_kg_m2: s.engine.inertia_kg_m2,
            ratio: s.ratio(),
            k_t_nm_rad: s.belt.stiffness_n_m * r_ice * r_ice,
            d_t_nms_rad: s.belt.damping_n_s_m * r_ice * r_ice,
        }
    }

    /// Belt torque m at the crank (eq. 6, one-sided).
    pub fn belt_torque_nm(&self, x: &MechState) -> f64 {
        self.k_t_nm_rad * x.twist_rad
            + self.d_t_nms_rad * (x.omega_bsg_rad_s / self.ratio - x.omega_ice_rad_s)
    }

    /// Time derivatives of (twist, ω_BSG, ω_ICE) for the given torques. `bsg_friction_nm` opposes
    /// the BSG; `engine_nm` drives the crank.
    pub fn derivatives(
        &self,
        x: &MechState,
        bsg_torque_nm: f64,
        bsg_friction_nm: f64,
        engine_nm: f64,
    ) -> [f64; 3] {
        let m = self.belt_torque_nm(x);
        [
            x.omega_bsg_rad_s / self.ratio - x.omega_ice_rad_s,
            (bsg_torque_nm - m / self.ratio - bsg_friction_nm) / self.j_bsg_kg_m2,
            (m + engine_nm) / self.j_ice_kg_m2,
        ]
    }

    /// Belt torque a rigid belt would carry under the same BSG torque, BSG friction and engine
    /// torque: both pulleys then share one acceleration, `(J_ICE + J_BSG i²) a = i (m_BSG − m_f) +
    /// T_engine`, and `m = J_ICE a − T_engine`. The difference between the actual belt torque and
    /// this one is what the belt's compliance adds: its vibration.
    pub fn rigid_belt_torque_nm(
        &self,
        bsg_torque_nm: f64,
        bsg_friction_nm: f64,
        engine_nm: f64,
    ) -> f64 {
        let i = self.ratio;
        let jb = self.j_bsg_kg_m2 * i * i;
        (self.j_ice_kg_m2 * i * (bsg_torque_nm - bsg_friction_nm) - jb * engine_nm)
            / (self.j_ice_kg_m2 + jb)
    }

    /// Kinetic plus elastic energy.
    pub fn energy_j(&self, x: &MechState) -> f64 {
        0.5 * self.j_bsg_kg_m2 * x.omega_bsg_rad_s.powi(2)
            + 0.5 * self.j_ice_kg_m2 * x.omega_ice_rad_s.powi(2)
            + 0.5 * self.k_t_nm_rad * x.twist_rad.powi(2)
    }

    /// Inertia of the whole drive referred to the BSG: J_BSG + J_ICE / i².
    pub fn j_total_bsg_kg_m2(&self) -> f64 {
        self.j_bsg_kg_m2 + self.j_ice_kg_m2 / (self.ratio * self.ratio)
    }

    /// Eq. 12: (Ω01, Ω02, Ω0).
    pub fn resonances_rad_s(&self) -> (f64, f64, f64) {
        let o01 = (self.k_t_nm_rad / (self.j_bsg_kg_m2 * self.ratio * self.ratio)).sqrt();
        let o02 = (self.k_t_nm_rad / self.j_ice_kg_m2).sqrt();
        (o01, o02, (o01 * o01 + o02 * o02).sqrt())
    }
}

/// The paper's Table 1 drive, as `config/engine-start.toml` has it (unit tests of the modules
/// that take a [`TwoMass`]).
#[cfg(test)]
pub(crate) fn paper_table_1() -> TwoMass {
    let r_ice = 0.0753;
    TwoMass {
        j_bsg_kg_m2: 0.003,
        j_ice_kg_m2: 0.12,
        ratio: r_ice / 0.0316,
        k_t_nm_rad: 47_520.0 * r_ice * r_ice,
        d_t_nms_rad: 10.0 * r_ice * r_ice,
    }
}
