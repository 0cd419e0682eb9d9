//! The engine: crank-angle-resolved gas torque of a four-cylinder, friction, firing and the
//! engine's own idle governor.
//!
//! - Gas torque: each cylinder (firing order 1-3-4-2, top dead centres 180° apart) compresses
//!   and expands its charge polytropically, `p V^n = const`, from intake-valve closing at bottom
//!   dead centre to exhaust-valve opening at the next bottom dead centre; the valves are open for
//!   the other two strokes and the cylinder is at manifold/ambient pressure. The torque is
//!   `(p − p_amb) A_p dx/dθ` with exact slider-crank kinematics. Without combustion it averages
//!   to zero over a cycle and its dominant component is the second engine order.
//! - Combustion: once fired, each cylinder's power stroke adds `T_i (π/2) sin φ` (φ from its
//!   firing top dead centre), so the mean indicated torque is the governor's `T_i` and the
//!   firing pulsation is at the second order as well.
//! - Friction: dry plus viscous at the crank, the dry part regularised linearly below a small
//!   speed so that it is well-behaved at rest.
//! - States: stopped → cranking (turned by the BSG, no fuel or too slow) → running (fired once
//!   the crank passed the fire speed with fuel enabled) → stalled back to cranking below the
//!   stall speed or on fuel cut.
//! - Idle governor: PI on crank speed plus a feed-forward, with a first-order torque build-up
//!   lag (manifold filling) and clamped integral (anti-windup).

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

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
    #[serde(default = "super::params::yes")]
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

/// Engine operating state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum EngineState {
    /// At rest, not fuelled.
    Stopped,
    /// Turning without combustion.
    Cranking,
    /// Fired and under its idle governor.
    Running,
}

impl EngineState {
    /// Numeric code for traces.
    pub fn code(self) -> u8 {
        match self {
            EngineState::Stopped => 0,
            EngineState::Cranking => 1,
            EngineState::Running => 2,
        }
    }
}

/// Cycle angle (radians, mod 4π) of each cylinder's firing TDC, firing order 1-3-4-2.
const FIRING_TDC_RAD: [f64; 4] = [0.0, 3.0 * PI, 2.0 * PI, PI];

/// Engine model: parameters and the slow states (combustion, governor). The fast states (crank
/// angle and speed) belong to the mechanical integrator in [`super::Plant`].
#[derive(Debug, Clone)]
pub struct Engine {
    crank_radius_m: f64,
    conrod_m: f64,
    piston_area_m2: f64,
    clearance_volume_m3: f64,
    bdc_volume_m3: f64,
    polytropic_exponent: f64,
    intake_pressure_pa: f64,
    ambient_pressure_pa: f64,
    friction_nm: f64,
    viscous_nm_s_rad: f64,
    friction_reg_rad_s: f64,
    fire_speed_rad_s: f64,
    stall_speed_rad_s: f64,
    idle_speed_rad_s: f64,
    gov_kp: f64,
    gov_ti_s: f64,
    gov_ff_nm: f64,
    gov_lag_s: f64,
    gov_max_nm: f64,
    state: EngineState,
    gov_integral_nm: f64,
    indicated_nm: f64,
    gas_table_nm: Vec<f64>,
    /// `(π/2) |sin θ|` on the same grid: the combustion torque shape.
    shape_table: Vec<f64>,
    /// (step, e^{−step/τ}) of the last governor step.
    lag_cache: (f64, f64),
    /// Full-load brake torque curve (rpm, N m), if the scenario drives a car.
    full_load: Vec<[f64; 2]>,
    /// Brake torque demanded by the ECU (`ECU_EngineCmd.EngTorqueReq`).
    demand_nm: f64,
}

/// Points of the gas-torque table over one cycle (4π): 0.05° spacing.
const GAS_TABLE_POINTS: usize = 14_400;

impl Engine {
    /// From the `[engine]` table.
    pub fn from_config(c: &EngineConfig) -> Self {
        let area = PI * c.bore_m * c.bore_m / 4.0;
        let displacement = area * c.stroke_m;
        let clearance = displacement / (c.compression_ratio - 1.0);
        let mut e = Engine {
            crank_radius_m: c.stroke_m / 2.0,
            conrod_m: c.conrod_m,
            piston_area_m2: area,
            clearance_volume_m3: clearance,
            bdc_volume_m3: clearance + displacement,
            polytropic_exponent: c.polytropic_exponent,
            intake_pressure_pa: c.intake_pressure_pa,
            ambient_pressure_pa: c.ambient_pressure_pa,
            friction_nm: c.friction_nm,
            viscous_nm_s_rad: c.viscous_friction_nm_s_rad,
            friction_reg_rad_s: c.friction_regularisation_rad_s,
            fire_speed_rad_s: crate::rpm_to_rad_s(c.fire_speed_rpm),
            stall_speed_rad_s: crate::rpm_to_rad_s(c.stall_speed_rpm),
            idle_speed_rad_s: crate::rpm_to_rad_s(c.idle_speed_rpm),
            gov_kp: c.governor.kp_nm_s_rad,
            gov_ti_s: c.governor.ti_s,
            gov_ff_nm: c.governor.feedforward_nm,
            gov_lag_s: c.governor.torque_lag_s,
            gov_max_nm: c.governor.max_torque_nm,
            state: EngineState::Stopped,
            gov_integral_nm: 0.0,
            indicated_nm: 0.0,
            gas_table_nm: Vec::new(),
            shape_table: Vec::new(),
            lag_cache: (0.0, 1.0),
            full_load: c.full_load.clone().unwrap_or_default(),
            demand_nm: 0.0,
        };
        // Both tables have period π (four cylinders, firing TDCs π apart, each closed for 2π of
        // the 4π cycle), so one period is computed and repeated.
        let step = 4.0 * PI / GAS_TABLE_POINTS as f64;
        const PERIOD: usize = GAS_TABLE_POINTS / 4;
        let shape: Vec<f64> = (0..=PERIOD)
            .map(|j| (PI / 2.0) * (j as f64 * step).sin().abs())
            .collect();
        e.shape_table = (0..=GAS_TABLE_POINTS).map(|k| shape[k % PERIOD]).collect();
        if !c.gas_torque {
            return e;
        }
        // Over [0, π] two cylinders are closed: the one after its TDC (φ = θ) and the one
        // before its next (φ = θ − π); one cylinder's torque is odd in φ (the volume is even,
        // dx/dθ odd), so the sum is c(θ) − c(π − θ): 3601 evaluations of the exact expression
        // (a powf and a square root each) instead of 4 × 14 401.
        let one: Vec<f64> = (0..=PERIOD)
            .map(|j| e.cylinder_torque_nm(j as f64 * step))
            .collect();
        let period: Vec<f64> = (0..PERIOD).map(|j| one[j] - one[PERIOD - j]).collect();
        let table = (0..=GAS_TABLE_POINTS).map(|k| period[k % PERIOD]).collect();
        e.gas_table_nm = table;
        e
    }

    /// Current state.
    pub fn state(&self) -> EngineState {
        self.state
    }

    /// Mean indicated (combustion) torque now.
    pub fn indicated_nm(&self) -> f64 {
        self.indicated_nm
    }

    /// Advances the state machine, the governor and the torque build-up by `dt_s` at crank
    /// speed ω. Called once per integrator substep, before the mechanical step.
    pub fn step_slow(&mut self, fuel_enable: bool, omega_rad_s: f64, dt_s: f64) {
        self.step_slow_with_demand(fuel_enable, omega_rad_s, 0.0, dt_s);
    }

    /// Full-load brake torque at a crank speed (the curve's end values beyond its ends); the
    /// governor's limit when the scenario has no curve.
    pub fn full_load_nm(&self, omega_rad_s: f64) -> f64 {
        full_load_at(&self.full_load, crate::rad_s_to_rpm(omega_rad_s)).unwrap_or(self.gov_max_nm)
    }

    /// Brake torque demanded now.
    pub fn demand_nm(&self) -> f64 {
        self.demand_nm
    }

    /// [`Engine::step_slow`] with a brake-torque demand from the ECU: the mean indicated torque
    /// follows the larger of the idle governor's command and demand + friction, capped at full
    /// load + friction, through the torque build-up lag.
    pub fn step_slow_with_demand(
        &mut self,
        fuel_enable: bool,
        omega_rad_s: f64,
        demand_nm: f64,
        dt_s: f64,
    ) {
        self.demand_nm = demand_nm.max(0.0);
        self.state = match self.state {
            EngineState::Running if !fuel_enable || omega_rad_s < self.stall_speed_rad_s => {
                EngineState::Cranking
            }
            EngineState::Running => EngineState::Running,
            _ if fuel_enable && omega_rad_s >= self.fire_speed_rad_s => EngineState::Running,
            _ if omega_rad_s.abs() > 1e-3 => EngineState::Cranking,
            _ => EngineState::Stopped,
        };
        if self.state != EngineState::Running {
            self.gov_integral_nm = 0.0;
            self.indicated_nm = 0.0;
            return;
        }
        let err = self.idle_speed_rad_s - omega_rad_s;
        let p = self.gov_kp * err;
        let ki = self.gov_kp / self.gov_ti_s;
        let cmd_unsat = self.gov_ff_nm + p + self.gov_integral_nm;
        let cmd = cmd_unsat.clamp(0.0, self.gov_max_nm);
        // Conditional integration: do not wind further into a limit.
        let winding_up =
            (cmd_unsat > self.gov_max_nm && err > 0.0) || (cmd_unsat < 0.0 && err < 0.0);
        if !winding_up {
            self.gov_integral_nm += ki * err * dt_s;
        }
        if self.lag_cache.0 != dt_s {
            self.lag_cache = (dt_s, (-dt_s / self.gov_lag_s).exp());
        }
        let a = self.lag_cache.1;
        let cmd = if self.full_load.is_empty() {
            cmd
        } else {
            let fr = self.friction_nm(omega_rad_s).max(0.0);
            cmd.max(self.demand_nm + fr)
                .min(self.full_load_nm(omega_rad_s) + fr)
        };
        self.indicated_nm = cmd + (self.indicated_nm - cmd) * a;
    }

    /// Piston displacement from TDC and its derivative dx/dφ at crank angle φ (slider-crank).
    fn kinematics(&self, phi: f64) -> (f64, f64) {
        let r = self.crank_radius_m;
        let l = self.conrod_m;
        let (s, c) = phi.sin_cos();
        let root = (l * l - r * r * s * s).sqrt();
        let x = r * (1.0 - c) + l - root;
        let dx = r * s * (1.0 + r * c / root);
        (x, dx)
    }

    /// Gas torque from the table, linearly interpolated (zero if `engine.gas_torque = false`) (0.05° spacing; the error against
    /// [`Self::gas_torque_exact_nm`] is below 0.01 N m, see the tests).
    pub fn gas_torque_nm(&self, theta_rad: f64) -> f64 {
        if self.gas_table_nm.is_empty() {
            return 0.0;
        }
        let (k, f) = self.table_index(theta_rad);
        self.gas_table_nm[k] * (1.0 - f) + self.gas_table_nm[k + 1] * f
    }

    /// Table interval and fraction for a crank angle.
    fn table_index(&self, theta_rad: f64) -> (usize, f64) {
        let step = 4.0 * PI / GAS_TABLE_POINTS as f64;
        // The integrator keeps θ in [0, 4π) and a stage moves it by far less than a cycle,
        // so one conditional wrap replaces a floating-point remainder in the common case.
        let four_pi = 4.0 * PI;
        let th = if (0.0..four_pi).contains(&theta_rad) {
            theta_rad
        } else if (four_pi..2.0 * four_pi).contains(&theta_rad) {
            theta_rad - four_pi
        } else {
            theta_rad.rem_euclid(four_pi)
        };
        let x = th / step;
        let k = (x as usize).min(GAS_TABLE_POINTS - 1);
        (k, x - k as f64)
    }

    /// Gas (compression/expansion) torque of all four cylinders at crank angle θ (rad, any
    /// value; the cycle is 4π), without combustion, evaluated exactly.
    pub fn gas_torque_exact_nm(&self, theta_rad: f64) -> f64 {
        let mut total = 0.0;
        for tdc in FIRING_TDC_RAD {
            // Cylinder angle in (−2π, 2π]: [−π, π] is the closed part (compression, expansion).
            let phi = wrap_4pi(theta_rad - tdc);
            if phi.abs() > PI {
                continue;
            }
            total += self.cylinder_torque_nm(phi);
        }
        total
    }

    /// One cylinder's gas torque at cylinder angle φ ∈ [−π, π] from its TDC (closed).
    fn cylinder_torque_nm(&self, phi: f64) -> f64 {
        let (x, dx) = self.kinematics(phi);
        let v = self.clearance_volume_m3 + self.piston_area_m2 * x;
        let p = self.intake_pressure_pa * (self.bdc_volume_m3 / v).powf(self.polytropic_exponent);
        (p - self.ambient_pressure_pa) * self.piston_area_m2 * dx
    }

    /// Combustion torque at crank angle θ for the current mean indicated torque.
    ///
    /// The four power strokes tile the cycle (firing TDCs at multiples of π), so the sum over
    /// cylinders of `T_i (π/2) sin φ` on each power stroke is `T_i (π/2) |sin θ|`.
    pub fn combustion_torque_nm(&self, theta_rad: f64) -> f64 {
        if self.indicated_nm == 0.0 {
            return 0.0;
        }
        // Tabulated like the gas torque (interpolation error < 2e-7 of T_i at 0.05°).
        let (k, f) = self.table_index(theta_rad);
        self.indicated_nm * (self.shape_table[k] * (1.0 - f) + self.shape_table[k + 1] * f)
    }

    /// Friction torque (opposing motion) at crank speed ω.
    pub fn friction_nm(&self, omega_rad_s: f64) -> f64 {
        let dry = self.friction_nm * (omega_rad_s / self.friction_reg_rad_s).clamp(-1.0, 1.0);
        dry + self.viscous_nm_s_rad * omega_rad_s
    }

    /// Net engine torque driving the crank (gas + combustion − friction) at angle θ, speed ω.
    pub fn crank_torque_nm(&self, theta_rad: f64, omega_rad_s: f64) -> f64 {
        // One table look-up for both tables (the same grid): what `gas_torque_nm` plus
        // `combustion_torque_nm` give, without finding the interval twice.
        let (k, f) = self.table_index(theta_rad);
        let lerp = |t: &[f64]| t[k] * (1.0 - f) + t[k + 1] * f;
        let gas = if self.gas_table_nm.is_empty() {
            0.0
        } else {
            lerp(&self.gas_table_nm)
        };
        let combustion = if self.indicated_nm == 0.0 {
            0.0
        } else {
            self.indicated_nm * lerp(&self.shape_table)
        };
        gas + combustion - self.friction_nm(omega_rad_s)
    }
}

/// Wraps an angle into (−2π, 2π].
/// Linear interpolation in a (rpm, N m) curve, held at its ends; `None` for no curve.
pub fn full_load_at(curve: &[[f64; 2]], rpm: f64) -> Option<f64> {
    let (first, last) = (curve.first()?, curve.last()?);
    if rpm <= first[0] {
        return Some(first[1]);
    }
    if rpm >= last[0] {
        return Some(last[1]);
    }
    let i = curve.iter().position(|p| p[0] > rpm)?;
    let (a, b) = (curve[i - 1], curve[i]);
    Some(a[1] + (b[1] - a[1]) * (rpm - a[0]) / (b[0] - a[0]))
}

fn wrap_4pi(a: f64) -> f64 {
    let four_pi = 4.0 * PI;
    let mut x = a.rem_euclid(four_pi);
    if x > 2.0 * PI {
        x -= four_pi;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn generic_14l() -> EngineConfig {
        EngineConfig {
            inertia_kg_m2: 0.12,
            pulley_radius_m: 0.0753,
            bore_m: 0.0745,
            stroke_m: 0.080,
            conrod_m: 0.130,
            compression_ratio: 10.0,
            gas_torque: true,
            polytropic_exponent: 1.2,
            intake_pressure_pa: 1.0e5,
            ambient_pressure_pa: 1.0e5,
            friction_nm: 10.0,
            viscous_friction_nm_s_rad: 0.02,
            friction_regularisation_rad_s: 0.5,
            initial_crank_angle_deg: 90.0,
            fire_speed_rpm: 750.0,
            stall_speed_rpm: 300.0,
            idle_speed_rpm: 800.0,
            full_load: None,
            governor: GovernorConfig {
                kp_nm_s_rad: 1.0,
                ti_s: 0.3,
                feedforward_nm: 12.0,
                torque_lag_s: 0.08,
                max_torque_nm: 60.0,
            },
        }
    }

    #[test]
    fn compression_torque_is_conservative_and_second_order() {
        let e = Engine::from_config(&generic_14l());
        let n = 7200;
        let (mut mean, mut c2, mut s2, mut peak) = (0.0, 0.0, 0.0, 0.0_f64);
        for k in 0..n {
            let th = 4.0 * PI * k as f64 / n as f64;
            let t = e.gas_torque_exact_nm(th);
            mean += t / n as f64;
            c2 += 2.0 * t * (2.0 * th).cos() / n as f64;
            s2 += 2.0 * t * (2.0 * th).sin() / n as f64;
            peak = peak.max(t.abs());
        }
        // A closed polytropic cycle does no net work: mean ~ 0 (quadrature error only).
        assert!(mean.abs() < 0.05, "mean {mean}");
        // Design notes §4 (computed for this engine): peaks ±70-86 N m, 2nd order 59-70 N m.
        let second = (c2 * c2 + s2 * s2).sqrt();
        assert!((70.0..=86.0).contains(&peak), "peak {peak}");
        assert!((59.0..=70.0).contains(&second), "2nd order {second}");
        // Symmetry: torque is odd about each TDC.
        assert!((e.gas_torque_exact_nm(0.3) + e.gas_torque_exact_nm(-0.3)).abs() < 1e-9);
        // The table the integrator uses matches the exact expression between its points.
        let worst = (0..10_007)
            .map(|k| 4.0 * PI * k as f64 / 10_007.0)
            .map(|th| (e.gas_torque_nm(th) - e.gas_torque_exact_nm(th)).abs())
            .fold(0.0, f64::max);
        assert!(worst < 0.01, "table error {worst}");
    }

    #[test]
    fn combustion_mean_is_the_indicated_torque() {
        let mut e = Engine::from_config(&generic_14l());
        e.state = EngineState::Running;
        e.indicated_nm = 20.0;
        let n = 7200;
        let mean: f64 = (0..n)
            .map(|k| e.combustion_torque_nm(4.0 * PI * k as f64 / n as f64))
            .sum::<f64>()
            / n as f64;
        assert!((mean - 20.0).abs() < 0.01, "mean {mean}");
    }

    #[test]
    fn fires_at_fire_speed_and_stalls_below_stall_speed() {
        let mut e = Engine::from_config(&generic_14l());
        let w750 = crate::rpm_to_rad_s(750.0);
        e.step_slow(true, w750 * 0.99, 1e-4);
        assert_eq!(e.state(), EngineState::Cranking);
        e.step_slow(false, w750 * 1.01, 1e-4);
        assert_eq!(e.state(), EngineState::Cranking, "no fuel, no fire");
        e.step_slow(true, w750 * 1.01, 1e-4);
        assert_eq!(e.state(), EngineState::Running);
        e.step_slow(true, crate::rpm_to_rad_s(400.0), 1e-4);
        assert_eq!(
            e.state(),
            EngineState::Running,
            "hysteresis down to stall speed"
        );
        e.step_slow(true, crate::rpm_to_rad_s(290.0), 1e-4);
        assert_eq!(e.state(), EngineState::Cranking);
        e.step_slow(true, 0.0, 1e-4);
        assert_eq!(e.state(), EngineState::Stopped);
    }
}
