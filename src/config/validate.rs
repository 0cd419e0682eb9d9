//! Range checks of a loaded scenario that the types cannot express.

use super::*;
use crate::plant::params::Integrator;
use crate::validate::Validator;

impl Scenario {
    /// Range checks that types cannot express. Returns the offending key and why.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let mut v = Validator::default();
        v.pos("scenario.duration_s", self.scenario.duration_s);
        match self.sim.integrator {
            Integrator::Rk4 => v.min("sim.substep_hz", self.sim.substep_hz, 10_000.0),
            Integrator::Exact => {
                v.min("sim.substep_hz", self.sim.substep_hz, 1_000.0);
                v.check(
                    "sim.integrator",
                    self.belt.model == BeltModel::TwoMass,
                    || {
                        "\"exact\" integrates the two-mass belt; the slip belt needs \"rk4\" \
                         (and sim.substep_hz >= 10000)"
                            .into()
                    },
                );
            }
        }
        v.pos("sim.trace_period_s", self.sim.trace_period_s);
        // A run shorter than the slowest cycle would compute nothing: no row, no figure.
        let slowest = self
            .ecu
            .cycle_s
            .max(self.bus.plant_cycle_s)
            .max(self.sim.trace_period_s);
        v.check(
            "scenario.duration_s",
            self.scenario.duration_s >= 2.0 * slowest,
            || {
                format!(
                    "{} s is shorter than two cycles of the slowest of ecu.cycle_s, \
                     bus.plant_cycle_s and sim.trace_period_s ({slowest} s): nothing to compute",
                    self.scenario.duration_s
                )
            },
        );
        self.bsg.validate(&mut v);
        v.pos("belt.stiffness_n_m", self.belt.stiffness_n_m);
        v.non_neg("belt.damping_n_s_m", self.belt.damping_n_s_m);
        if let Some(h) = &self.ecu.hybrid {
            h.validate(&mut v);
        }
        if let Some(veh) = &self.vehicle {
            veh.validate(&mut v);
            if self.engine.full_load.is_none() {
                v.fail(
                    "engine.full_load",
                    "a scenario with [vehicle] needs the engine's full-load curve".into(),
                );
            }
        }
        if let Some(fl) = &self.engine.full_load {
            if fl.is_empty()
                || fl.windows(2).any(|w| w[1][0] <= w[0][0])
                || fl.iter().any(|p| p[1] < 0.0)
            {
                v.fail(
                    "engine.full_load",
                    "needs [rpm, N m] points in rising rpm order, torques ≥ 0".into(),
                );
            }
        }
        if self.belt.model == BeltModel::Slip {
            self.belt.slip.validate(&mut v);
            self.belt.tensioner.validate(&mut v);
            // A sliding contact leaves the span stretch a first-order system with rate
            // k_L / d_L; RK4 needs h k_L / d_L well inside its stability region (2.78).
            let rate = self.belt.stiffness_n_m / self.belt.damping_n_s_m.max(1e-12);
            if self.belt.slip.enabled && rate / self.sim.substep_hz > 2.0 {
                v.fail(
                    "belt.damping_n_s_m",
                    format!(
                        "too small for sim.substep_hz with belt slip: needs k_L / d_L ≤ 2 × substep_hz, got {rate:.0} 1/s"
                    ),
                );
            }
            if self.belt.slip.enabled && self.belt.damping_n_s_m <= 0.0 {
                v.fail(
                    "belt.damping_n_s_m",
                    "must be > 0 with belt slip: the sliding belt's speed is set by the span damping".into(),
                );
            }
        }
        v.non_neg("friction.coulomb_nm", self.friction.coulomb_nm);
        v.non_neg("friction.static_nm", self.friction.static_nm);
        v.pos(
            "friction.stribeck_speed_rad_s",
            self.friction.stribeck_speed_rad_s,
        );
        v.range(
            "friction.stribeck_exponent",
            self.friction.stribeck_exponent,
            0.5,
            2.0,
        );
        v.pos(
            "inverter.torque_time_constant_s",
            self.inverter.torque_time_constant_s,
        );
        v.pos("inverter.max_torque_nm", self.inverter.max_torque_nm);
        self.inverter.validate_extras(&mut v);
        // Periods the plant keeps in whole substeps: a remainder would be rounded away silently
        // (a 4 kHz substep makes a 0.1 ms trace or speed report 0.25 ms, a 2.95 ms loop delay
        // 3 ms). The ECU's and plant's cycles are checked when a run starts.
        let substep_s = 1.0 / self.sim.substep_hz;
        let whole = |x: f64| {
            let n = x / substep_s;
            (n - n.round()).abs() < 1e-6 && n.round() >= 1.0
        };
        let why =
            || format!("must be a whole number of plant substeps ({substep_s} s, sim.substep_hz)");
        let n = self.inverter.dead_time_s / substep_s;
        v.check("inverter.dead_time_s", (n - n.round()).abs() < 1e-6, why);
        v.check("sim.trace_period_s", whole(self.sim.trace_period_s), why);
        v.check(
            "inverter.speed_report_period_s",
            whole(self.inverter.speed_report_period_s),
            why,
        );
        if self.bus.link == LinkKind::Direct && self.ecu.loop_delay_s > 0.0 {
            v.check("ecu.loop_delay_s", whole(self.ecu.loop_delay_s), why);
        }
        if self.inverter.dc_link.is_some() && self.vehicle.is_some() {
            v.fail(
                "inverter.dc_link",
                "a scenario with [vehicle] has its battery in [vehicle.battery]".into(),
            );
        }
        v.pos("inverter.max_power_w", self.inverter.max_power_w);
        v.pos(
            "inverter.speed_resolution_rpm",
            self.inverter.speed_resolution_rpm,
        );
        v.non_neg("inverter.speed_noise_rpm", self.inverter.speed_noise_rpm);
        v.pos(
            "inverter.speed_report_period_s",
            self.inverter.speed_report_period_s,
        );
        let e = &self.engine;
        v.pos("engine.inertia_kg_m2", e.inertia_kg_m2);
        v.pos("engine.pulley_radius_m", e.pulley_radius_m);
        v.pos("engine.bore_m", e.bore_m);
        v.pos("engine.stroke_m", e.stroke_m);
        v.min("engine.conrod_m", e.conrod_m, e.stroke_m * 0.5 * 1.5);
        v.min("engine.compression_ratio", e.compression_ratio, 1.5);
        v.range(
            "engine.polytropic_exponent",
            e.polytropic_exponent,
            1.0,
            1.67,
        );
        v.pos("engine.intake_pressure_pa", e.intake_pressure_pa);
        v.pos("engine.ambient_pressure_pa", e.ambient_pressure_pa);
        v.non_neg("engine.friction_nm", e.friction_nm);
        v.non_neg(
            "engine.viscous_friction_nm_s_rad",
            e.viscous_friction_nm_s_rad,
        );
        v.pos(
            "engine.friction_regularisation_rad_s",
            e.friction_regularisation_rad_s,
        );
        v.finite("engine.initial_crank_angle_deg", e.initial_crank_angle_deg);
        v.pos("engine.fire_speed_rpm", e.fire_speed_rpm);
        v.pos("engine.stall_speed_rpm", e.stall_speed_rpm);
        v.pos("engine.idle_speed_rpm", e.idle_speed_rpm);
        v.non_neg("engine.governor.kp_nm_s_rad", e.governor.kp_nm_s_rad);
        v.pos("engine.governor.ti_s", e.governor.ti_s);
        v.finite("engine.governor.feedforward_nm", e.governor.feedforward_nm);
        v.pos("engine.governor.torque_lag_s", e.governor.torque_lag_s);
        v.pos("engine.governor.max_torque_nm", e.governor.max_torque_nm);
        let c = &self.ecu;
        v.pos("ecu.cycle_s", c.cycle_s);
        v.non_neg("ecu.loop_delay_s", c.loop_delay_s);
        v.range("ecu.d2", c.d2, 0.05, 2.0);
        v.range("ecu.d3", c.d3, 0.05, 2.0);
        if let Some(t) = c.t_sigma_override_s {
            v.pos("ecu.t_sigma_override_s", t);
        }
        v.range("ecu.setpoint_weight", c.setpoint_weight, 0.0, 1.0);
        v.non_neg("ecu.start.begin_s", c.start.begin_s);
        v.pos("ecu.start.crank_speed_rpm", c.start.crank_speed_rpm);
        v.non_neg(
            "ecu.start.reference_ramp_rpm_s",
            c.start.reference_ramp_rpm_s,
        );
        v.non_neg("ecu.start.release_s", c.start.release_s);
        v.pos("ecu.start.timeout_s", c.start.timeout_s);
        v.pos("bus.plant_cycle_s", self.bus.plant_cycle_s);
        v.non_neg("bus.latency_s", self.bus.latency_s);
        let (phase, plant) = (self.bus.ecu_phase_s, self.bus.plant_cycle_s);
        v.finite("bus.ecu_phase_s", phase);
        v.check(
            "bus.ecu_phase_s",
            !phase.is_finite() || (0.0..=plant * 0.99).contains(&phase),
            || {
                format!(
                    "{phase} s: the ECU's offset within the plant's cycle, from 0 to under \
                     bus.plant_cycle_s = {plant} s (a 10 ms inverter: set bus.plant_cycle_s too)"
                )
            },
        );
        if let Some(p) = self.rt.fifo_priority {
            v.range("rt.fifo_priority", p as f64, 1.0, 99.0);
        }
        v.range(
            "bus.monitor.early_fraction",
            self.bus.monitor.early_fraction,
            0.0,
            1.0,
        );
        v.min(
            "bus.monitor.sync_frames",
            self.bus.monitor.sync_frames as f64,
            1.0,
        );
        v.range(
            "bus.monitor.max_delta_counter",
            self.bus.monitor.max_delta_counter as f64,
            1.0,
            14.0,
        );
        c.release.validate(&mut v);
        c.assumed.validate(&mut v);
        if let Some(id) = &c.identify {
            id.validate(&mut v);
            if self.vehicle.is_some() {
                v.fail(
                    "ecu.identify",
                    "identifies the belt at idle after an engine start; not with [vehicle]".into(),
                );
            }
            if id.f_max_hz * c.cycle_s > 0.25 {
                v.fail(
                    "ecu.identify.f_max_hz",
                    format!(
                        "{} Hz needs at least 4 ECU cycles per period (ecu.cycle_s = {} s)",
                        id.f_max_hz, c.cycle_s
                    ),
                );
            }
        }
        if self.vehicle.is_some() && !c.release.is_step() {
            v.fail(
                "ecu.release",
                "applies to the engine start without [vehicle]; with a car the drive logic takes over at the release (its belt damper: ecu.hybrid.belt_damping_zeta)".into(),
            );
        }
        v.range("ecu.min_stability_margin", c.min_stability_margin, 0.0, 0.5);
        v.pos("ecu.notch_q", c.notch_q);
        let env = &self.envelope;
        for (k, x) in [
            ("envelope.max_torque_nm", env.max_torque_nm),
            ("envelope.max_torque_rate_nm_s", env.max_torque_rate_nm_s),
            ("envelope.max_bsg_speed_rpm", env.max_bsg_speed_rpm),
            ("envelope.max_torque_time_s", env.max_torque_time_s),
        ] {
            if let Some(x) = x {
                v.pos(k, x);
            }
        }
        v.range(
            "envelope.disarm_cycles",
            f64::from(env.disarm_cycles),
            1.0,
            1000.0,
        );
        let a = &self.arming;
        v.range(
            "arming.precondition_cycles",
            f64::from(a.precondition_cycles),
            1.0,
            100_000.0,
        );
        v.pos("arming.timeout_s", a.timeout_s);
        v.pos("arming.dc_voltage_min_v", a.dc_voltage_min_v);
        v.check(
            "arming.dc_voltage_max_v",
            a.dc_voltage_max_v.is_finite() && a.dc_voltage_max_v > a.dc_voltage_min_v,
            || "must be above arming.dc_voltage_min_v".into(),
        );
        // The preconditions are counted in ECU cycles: a timeout shorter than they take to hold
        // could never be met, and the inverter would never arm.
        let hold_s = f64::from(a.precondition_cycles) * c.cycle_s;
        v.check("arming.timeout_s", a.timeout_s > hold_s, || {
            format!(
                "{} s is no longer than arming.precondition_cycles ({}) of ecu.cycle_s ({} s) = \
                 {hold_s} s: arming could never succeed",
                a.timeout_s, a.precondition_cycles, c.cycle_s
            )
        });
        v.result()?;
        // The discrete check's matrix grows with the delay in cycles.
        let cycles = (c.loop_delay_s + self.inverter.dead_time_s) / c.cycle_s;
        if cycles > crate::ecu::tuning::MAX_DELAY_CYCLES as f64 {
            return Err((
                "ecu.loop_delay_s".into(),
                format!(
                    "with inverter.dead_time_s it is {cycles:.0} ECU cycles: more than the {} the stability check handles",
                    crate::ecu::tuning::MAX_DELAY_CYCLES
                ),
            ));
        }
        // A belt damper needs a loop fast enough to act on Ω0 with little lag.
        let p = self.ecu_params();
        let lag = crate::ecu::release::damper_lag_rad(&p);
        for (key, on) in [
            (
                "ecu.release.idle_damping_zeta",
                c.release.idle_damping_zeta > 0.0,
            ),
            (
                "ecu.hybrid.belt_damping_zeta",
                self.vehicle.is_some()
                    && c.hybrid.as_ref().is_some_and(|h| h.belt_damping_zeta > 0.0),
            ),
        ] {
            if on && lag > crate::ecu::release::MAX_DAMPER_LAG_RAD {
                return Err((
                    key.into(),
                    format!(
                        "the loop lags {:.0}° at the belt mode Ω0 (cycle, delay, report age, T_m, dead time, speed filter): a damper needs under {:.0}°, it would excite the mode instead",
                        lag.to_degrees(),
                        crate::ecu::release::MAX_DAMPER_LAG_RAD.to_degrees()
                    ),
                ));
            }
        }
        // Relations between keys.
        let substep_s = 1.0 / self.sim.substep_hz;
        if c.cycle_s < substep_s * 0.999 {
            return Err((
                "ecu.cycle_s".into(),
                format!(
                    "{} s is shorter than the plant substep {substep_s} s",
                    c.cycle_s
                ),
            ));
        }
        if self.engine.stall_speed_rpm >= self.engine.fire_speed_rpm {
            return Err((
                "engine.stall_speed_rpm".into(),
                "must be below engine.fire_speed_rpm".into(),
            ));
        }
        if self.friction.static_nm < self.friction.coulomb_nm {
            return Err((
                "friction.static_nm".into(),
                "breakaway torque below the Coulomb torque".into(),
            ));
        }
        Ok(())
    }
}
