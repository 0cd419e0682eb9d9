//! The plant: what the ECU's bus partner is in reality (inverter, BSG, belt, engine), as one
//! pure model.
//!
//! [`Plant::step`] advances by an I/O period `dt` in fixed substeps of at most `1/sim.substep_hz`
//! (RK4 at ≥ 10 kHz; or, with `sim.integrator = "exact"`, the two-mass belt's exact step of
//! [`exact`] at ≥ 1 kHz), independent of the I/O rate: the same plant serves the offline
//! simulator (one call per substep or per ECU cycle) and the real-time process (one call per bus
//! cycle). Within a substep the inverter torque is the exact mean of its first-order lag, the
//! engine's slow states (combustion, governor) are held, and the BSG friction mode is fixed by
//! the stick/slip test at the start of the substep (see [`friction`]). The belt is the paper's
//! two-mass model ([`belt`]) or, with `belt.model = "slip"`, spans with pre-tension, slip at each
//! pulley and tensioner arms ([`slip`]).

pub mod belt;
pub mod engine;
pub mod exact;
pub mod friction;
pub mod inverter;
pub mod params;
pub mod slip;
pub mod vehicle;

use std::f64::consts::PI;

use belt::{MechState, TwoMass};
use engine::{Engine, EngineState};
use exact::ExactTwoMass;
use friction::{FrictionMode, Stribeck};
use inverter::Inverter;
use params::{BeltModel, Integrator, PlantParams};
use slip::{BeltForces, Contact, SlipBelt, SlipState};
use vehicle::{Clutch, Vehicle};

/// Inverter efficiency between DC and shaft power (both directions).
pub const INVERTER_EFFICIENCY: f64 = 0.92;

/// DC-link voltage reported without `[inverter.dc_link]` or a car: the nominal 48 V...
pub const DC_NOMINAL_V: f64 = 48.0;
/// ... less this resistance times the current (the power limit does not follow it).
pub const DC_RESISTANCE_OHM: f64 = 0.02;

/// DC power drawn (positive) or fed back for a shaft power `p_mech_w`.
#[inline]
pub fn dc_power_w(p_mech_w: f64) -> f64 {
    // A multiplication by the constant reciprocal: this runs every substep.
    const INV_EFFICIENCY: f64 = 1.0 / INVERTER_EFFICIENCY;
    if p_mech_w >= 0.0 {
        p_mech_w * INV_EFFICIENCY
    } else {
        p_mech_w * INVERTER_EFFICIENCY
    }
}

/// Terminal voltage of a source `ocv_v` behind `r_ohm` delivering `p_w`: the larger root of
/// `V² − OCV V + R P = 0` (a load beyond the source's maximum power gets OCV/2).
pub fn terminal_v(ocv_v: f64, r_ohm: f64, p_w: f64) -> f64 {
    let disc = (ocv_v * ocv_v - 4.0 * r_ohm * p_w).max(0.0);
    0.5 * (ocv_v + disc.sqrt())
}

/// What the plant receives each I/O period (from the bus, in the end).
#[derive(Debug, Clone, Copy, Default)]
pub struct PlantInputs {
    /// Torque request to the inverter.
    pub torque_request_nm: f64,
    /// Inverter enabled (otherwise its torque goes to zero through its lag).
    pub inverter_enable: bool,
    /// Fuel and ignition enabled.
    pub fuel_enable: bool,
    /// Brake torque the ECU demands from the engine (car scenarios).
    pub engine_torque_request_nm: f64,
}

/// What the plant's status frames carry ([`Plant::status`]); each field as in [`PlantOutputs`].
#[derive(Debug, Clone, Copy)]
pub struct PlantStatus {
    /// Crank speed, rad/s.
    pub omega_ice_rad_s: f64,
    /// BSG speed as the inverter reports it, rad/s.
    pub reported_bsg_speed_rad_s: f64,
    /// BSG air-gap torque, N m.
    pub bsg_torque_nm: f64,
    /// The inverter's torque limit at the present speed, N m.
    pub torque_limit_nm: f64,
    /// Mean indicated engine torque, N m.
    pub engine_indicated_nm: f64,
    /// Engine state.
    pub engine_state: EngineState,
    /// The car, when simulated.
    pub vehicle: Option<VehicleOutputs>,
    /// DC-link voltage, V.
    pub dc_link_v: f64,
    /// DC-link current, A.
    pub dc_link_a: f64,
}

/// What the plant reports after a step: true physical values and what its sensors report.
#[derive(Debug, Clone, Copy, Default)]
pub struct PlantOutputs {
    /// Plant time.
    pub t_s: f64,
    /// BSG speed (true).
    pub omega_bsg_rad_s: f64,
    /// Crank speed (true).
    pub omega_ice_rad_s: f64,
    /// BSG speed as the inverter reports it (sampled, held, quantised).
    pub reported_bsg_speed_rad_s: f64,
    /// Inverter torque (air-gap torque at the BSG).
    pub bsg_torque_nm: f64,
    /// Belt torque at the crank.
    pub belt_torque_nm: f64,
    /// Belt twist (crank side).
    pub twist_rad: f64,
    /// Crank angle in the engine cycle [0, 4π).
    pub theta_crank_rad: f64,
    /// Engine net torque at the crank (gas + combustion − friction).
    pub engine_torque_nm: f64,
    /// Mean indicated torque asked by the idle governor.
    pub engine_indicated_nm: f64,
    /// Engine state.
    pub engine_state: Option<EngineState>,
    /// BSG friction torque (opposing the rotor; while stuck, the torque that holds it).
    pub bsg_friction_nm: f64,
    /// BSG friction stuck (rotor at rest, holding).
    pub bsg_stuck: bool,
    /// Inverter torque limit at the current speed.
    pub torque_limit_nm: f64,
    /// Slip at the BSG pulley, % of its surface speed (0 for the two-mass model).
    pub slip_bsg_pct: f64,
    /// Slip at the crank pulley.
    pub slip_crank_pct: f64,
    /// Span tensions (span 1: tight when the BSG drives). Two-mass model: the tensions of a
    /// belt that never goes slack, T0 ± m / (2 r_ICE).
    pub span_tension_n: [f64; 2],
    /// Tensioner arm angles from their installed positions (0 without arms).
    pub tensioner_deg: [f64; 2],
    /// The car, in scenarios with `[vehicle]`.
    pub vehicle: Option<VehicleOutputs>,
    /// DC-link voltage at the inverter: the car's battery, `[inverter.dc_link]`, or the
    /// nominal 48 V less 0.02 Ω × the current.
    pub dc_link_v: f64,
    /// DC-link current (discharge positive).
    pub dc_link_a: f64,
}

/// What the car reports.
#[derive(Debug, Clone, Copy, Default)]
pub struct VehicleOutputs {
    /// Speed.
    pub speed_kmh: f64,
    /// Gear (0 neutral).
    pub gear: u8,
    /// Clutch code (0 open, 1 slipping, 2 locked).
    pub clutch: u8,
    /// Accelerator pedal 0..1.
    pub pedal: f64,
    /// Brake on.
    pub brake: bool,
    /// Battery state of charge 0..1.
    pub soc: f64,
    /// Battery terminal voltage.
    pub battery_v: f64,
    /// Battery current (discharge positive).
    pub battery_a: f64,
    /// Speed target of the driver.
    pub target_kmh: f64,
}

/// The whole plant.
#[derive(Debug, Clone)]
pub struct Plant {
    mech: TwoMass,
    /// The exact two-mass step (`sim.integrator = "exact"`), else RK4.
    exact: Option<ExactTwoMass>,
    friction: Stribeck,
    inverter: Inverter,
    engine: Engine,
    x: MechState,
    substep_s: f64,
    /// (I/O period, substeps, substep) of the last [`Plant::step`].
    split: (f64, usize, f64),
    t_s: f64,
    last_mode: FrictionMode,
    slip: Option<SlipBelt>,
    belt_state: SlipState,
    contact: Contact,
    mu: f64,
    forces: BeltForces,
    slip_ratio: [f64; 2],
    pretension_n: f64,
    r_crank_m: f64,
    vehicle: Option<Vehicle>,
    /// External torque on the crank (clutch, or road load when locked) over this substep.
    crank_ext_nm: f64,
    /// Inertia the locked clutch adds to the crank.
    crank_extra_j: f64,
    /// Clutch slip speed at the start of the substep.
    clutch_dw0: f64,
    /// End of the first substep with the engine running.
    t_fire_s: Option<f64>,
    dc_link: Option<crate::plant::inverter::DcLinkConfig>,
    dc_link_v: f64,
}

impl Plant {
    /// Builds the plant at rest from validated parameters.
    pub fn new(s: &PlantParams) -> Self {
        let theta0 = (s.engine.initial_crank_angle_deg.to_radians()).rem_euclid(4.0 * PI);
        Plant {
            mech: TwoMass::new(s),
            exact: (s.integrator == Integrator::Exact && s.belt.model == BeltModel::TwoMass)
                .then(|| ExactTwoMass::new(TwoMass::new(s)).prewarmed(1.0 / s.substep_hz)),
            friction: Stribeck::from_config(&s.friction),
            inverter: Inverter::new(&s.inverter, 1.0 / s.substep_hz),
            engine: Engine::from_config(&s.engine),
            x: MechState {
                theta_crank_rad: theta0,
                ..MechState::default()
            },
            substep_s: 1.0 / s.substep_hz,
            split: (0.0, 1, 0.0),
            t_s: 0.0,
            last_mode: FrictionMode::Stuck,
            slip: (s.belt.model == BeltModel::Slip).then(|| {
                SlipBelt::new(
                    s.belt.stiffness_n_m,
                    s.belt.damping_n_s_m,
                    s.bsg.pulley_radius_m,
                    s.engine.pulley_radius_m,
                    &s.belt.slip,
                    &s.belt.tensioner,
                )
            }),
            belt_state: SlipState::default(),
            contact: Contact::Stick,
            mu: s.belt.slip.mu_max,
            forces: BeltForces {
                tension_n: [s.belt.slip.pretension_n; 2],
                ..BeltForces::default()
            },
            slip_ratio: [0.0; 2],
            pretension_n: s.belt.slip.pretension_n,
            r_crank_m: s.engine.pulley_radius_m,
            vehicle: s.vehicle.as_ref().map(Vehicle::new),
            crank_ext_nm: 0.0,
            crank_extra_j: 0.0,
            clutch_dw0: 0.0,
            t_fire_s: None,
            dc_link: s.inverter.dc_link.clone(),
            dc_link_v: s
                .inverter
                .dc_link
                .as_ref()
                .map_or(DC_NOMINAL_V, |d| d.ocv_v),
        }
    }

    /// The car, when the scenario has one (tests, initial conditions).
    pub fn vehicle_mut(&mut self) -> Option<&mut Vehicle> {
        self.vehicle.as_mut()
    }

    /// The slip belt, when the scenario selects it.
    pub fn slip_belt(&self) -> Option<&SlipBelt> {
        self.slip.as_ref()
    }

    /// Belt state of the slip model (spans, arms).
    pub fn belt_state(&self) -> &SlipState {
        &self.belt_state
    }

    /// Which contact slides now.
    pub fn contact(&self) -> Contact {
        self.contact
    }

    /// Belt torque at the crank for the current state, whichever model.
    pub fn belt_torque_nm(&self) -> f64 {
        match &self.slip {
            Some(b) => self.forces.crank_torque_nm(b.r_crank_m),
            None => self.mech.belt_torque_nm(&self.x),
        }
    }

    /// The two-mass parameters.
    pub fn mechanics(&self) -> &TwoMass {
        &self.mech
    }

    /// Mechanical state.
    pub fn state(&self) -> &MechState {
        &self.x
    }

    /// Replaces the mechanical state (tests, initial conditions).
    pub fn set_state(&mut self, x: MechState) {
        self.x = x;
    }

    /// Advances the plant by `dt_s` (split into equal substeps no longer than the configured
    /// substep) with the inputs held, and returns the outputs at the end.
    pub fn step(&mut self, inputs: &PlantInputs, dt_s: f64) -> PlantOutputs {
        self.advance(inputs, dt_s);
        self.outputs()
    }

    /// [`Plant::step`] without working out the outputs: for a caller that reads them only
    /// some of the time (the plant node between trace rows). The same state either way.
    pub fn advance(&mut self, inputs: &PlantInputs, dt_s: f64) {
        if dt_s > 0.0 && dt_s.is_finite() {
            // The same I/O period every call, in the common case: its split is remembered.
            if self.split.0 != dt_s {
                let n = ((dt_s / self.substep_s) - 1e-9).ceil().max(1.0) as usize;
                self.split = (dt_s, n, dt_s / n as f64);
            }
            let (_, n, h) = self.split;
            for _ in 0..n {
                self.substep(inputs, h);
            }
        }
    }

    fn substep(&mut self, inputs: &PlantInputs, h: f64) {
        self.engine.step_slow_with_demand(
            inputs.fuel_enable,
            self.x.omega_ice_rad_s,
            inputs.engine_torque_request_nm,
            h,
        );
        let mut request = if inputs.inverter_enable {
            inputs.torque_request_nm
        } else {
            0.0
        };
        if let Some(v) = &mut self.vehicle {
            let running = self.engine.state() == EngineState::Running;
            v.step_driver(self.t_s, self.x.omega_ice_rad_s, running, h);
            // The battery limits what the inverter may draw or feed.
            let (dis_w, ch_w) = v.dc_power_limits_w();
            let w = self.x.omega_bsg_rad_s.abs().max(10.0);
            request = request.clamp(
                -ch_w / (INVERTER_EFFICIENCY * w),
                dis_w * INVERTER_EFFICIENCY / w,
            );
        }
        if let Some(d) = &self.dc_link {
            // The voltage of the last substep (50 us ago) sets the power available now.
            self.inverter.set_power_scale(self.dc_link_v / d.nominal_v);
        }
        let m_bsg = self
            .inverter
            .step_torque(request, self.x.omega_bsg_rad_s, h);
        self.couple_vehicle();
        if let Some(belt) = self.slip {
            self.substep_slip(&belt, m_bsg, h);
        } else if self.exact.is_some() {
            self.substep_exact(m_bsg, h);
        } else {
            self.substep_two_mass(m_bsg, h);
        }
        self.t_s += h;
        if self.t_fire_s.is_none() && self.engine.state() == EngineState::Running {
            self.t_fire_s = Some(self.t_s);
        }
        self.inverter.step_speed_report(self.x.omega_bsg_rad_s, h);
        self.after_vehicle(h);
        self.step_dc_link();
    }

    /// The configured DC link after the substep (its voltage sets the next substep's power
    /// limit). Without one, nothing to integrate: [`Plant::dc_link`] computes the report.
    fn step_dc_link(&mut self) {
        if let Some(d) = &self.dc_link {
            let p_dc = dc_power_w(self.inverter.torque_nm() * self.x.omega_bsg_rad_s);
            self.dc_link_v = terminal_v(d.ocv_v, d.resistance_ohm, p_dc);
        }
    }

    /// DC-link voltage and current now: the car's battery, the configured DC link, or the
    /// nominal 48 V less 0.02 Ω × the current.
    fn dc_link(&self) -> (f64, f64) {
        let p_dc = dc_power_w(self.inverter.torque_nm() * self.x.omega_bsg_rad_s);
        let v = match (&self.vehicle, &self.dc_link) {
            (Some(v), _) => v.battery_v,
            (None, Some(_)) => self.dc_link_v,
            (None, None) => {
                const DROP_PER_W: f64 = DC_RESISTANCE_OHM / DC_NOMINAL_V;
                DC_NOMINAL_V - DROP_PER_W * p_dc
            }
        };
        (v, if v > 0.0 { p_dc / v } else { 0.0 })
    }

    /// The end of the first substep in which the engine ran (fired), if it has.
    pub fn t_fire_s(&self) -> Option<f64> {
        self.t_fire_s
    }

    /// Clutch torque on the crank for this substep (held over it, like the other slow states),
    /// or with the clutch locked the car's inertia and road load referred to the crank.
    fn couple_vehicle(&mut self) {
        self.crank_ext_nm = 0.0;
        self.crank_extra_j = 0.0;
        if self.vehicle.is_none() {
            return;
        }
        // What drives the crank now (belt and engine), for the lock-up test.
        let drive = self.belt_torque_nm()
            + self
                .engine
                .crank_torque_nm(self.x.theta_crank_rad, self.x.omega_ice_rad_s);
        let Some(v) = &mut self.vehicle else {
            return;
        };
        let ratio = v.ratio();
        if ratio == 0.0 {
            v.clutch = Clutch::Open;
            return;
        }
        let eta = v.cfg.driveline_efficiency;
        let load_crank = v.road_load_n(v.v_m_s) * v.cfg.wheel_radius_m / (ratio * eta);
        let rpm = crate::rad_s_to_rpm(self.x.omega_ice_rad_s);
        let cap = v.clutch_capacity_nm(self.t_s, rpm);
        if v.clutch == Clutch::Locked {
            // Torque the clutch must carry to keep both sides together.
            let jv = v.inertia_at_crank_kg_m2();
            let jc = self.mech.j_ice_kg_m2;
            let carried = (jv * drive + jc * load_crank) / (jc + jv);
            if carried.abs() > cap {
                v.clutch = Clutch::Slipping {
                    since_s: self.t_s - 1e9,
                    ramp_s: 1.0,
                };
            } else {
                self.crank_extra_j = jv;
                self.crank_ext_nm = load_crank;
                return;
            }
        }
        if let Clutch::Slipping { .. } = v.clutch {
            let dw = self.x.omega_ice_rad_s - v.input_speed_rad_s(v.v_m_s);
            self.crank_ext_nm = cap * dw.signum();
            self.clutch_dw0 = dw;
        }
    }

    /// The car's speed over the substep just done, lock-up, and the battery.
    fn after_vehicle(&mut self, h: f64) {
        if self.vehicle.is_none() {
            return;
        }
        let p_dc = {
            let p = self.inverter.torque_nm() * self.x.omega_bsg_rad_s;
            if p >= 0.0 {
                p / INVERTER_EFFICIENCY
            } else {
                p * INVERTER_EFFICIENCY
            }
        };
        let jc = self.mech.j_ice_kg_m2;
        let Some(v) = &mut self.vehicle else {
            return;
        };
        v.step_battery(p_dc, h);
        let ratio = v.ratio();
        let r = v.cfg.wheel_radius_m;
        if v.clutch == Clutch::Locked && ratio > 0.0 {
            v.v_m_s = (self.x.omega_ice_rad_s * r / ratio).max(0.0);
            return;
        }
        let m_eff = v.cfg.mass_kg + v.cfg.wheel_inertia_kg_m2 / (r * r);
        let drive_n = if ratio > 0.0 {
            self.crank_ext_nm * ratio * v.cfg.driveline_efficiency / r
        } else {
            0.0
        };
        // The slip speed at the substep's start (before the crank moved): the speeds met if
        // its sign changed over the step, whichever side moved more.
        let before = self.clutch_dw0;
        v.v_m_s = (v.v_m_s + h * (drive_n - v.road_load_n(v.v_m_s)) / m_eff).max(0.0);
        if let Clutch::Slipping { .. } = v.clutch {
            let after = self.x.omega_ice_rad_s - v.input_speed_rad_s(v.v_m_s);
            let rpm = crate::rad_s_to_rpm(self.x.omega_ice_rad_s);
            if before * after <= 0.0 && v.clutch_capacity_nm(self.t_s, rpm) > 0.0 {
                // Speeds met: lock, sharing the momentum.
                let jv = v.inertia_at_crank_kg_m2();
                let w_in = v.input_speed_rad_s(v.v_m_s);
                let w = (jc * self.x.omega_ice_rad_s + jv * w_in) / (jc + jv);
                self.x.omega_ice_rad_s = w;
                v.v_m_s = w * r / ratio;
                v.clutch = Clutch::Locked;
            }
        }
    }

    fn substep_two_mass(&mut self, m_bsg: f64, h: f64) {
        let applied = m_bsg - self.mech.belt_torque_nm(&self.x) / self.mech.ratio;
        let mode = self.friction.mode(self.x.omega_bsg_rad_s, applied);
        self.last_mode = mode;

        let deriv = |x: &MechState| -> [f64; 4] {
            let friction_nm = match mode {
                FrictionMode::Stuck => m_bsg - self.mech.belt_torque_nm(x) / self.mech.ratio,
                FrictionMode::Slipping(dir) => dir * self.friction.magnitude_nm(x.omega_bsg_rad_s),
            };
            let eng = self
                .engine
                .crank_torque_nm(x.theta_crank_rad, x.omega_ice_rad_s)
                - self.crank_ext_nm;
            let d = self.mech.derivatives(x, m_bsg, friction_nm, eng);
            let jc = self.mech.j_ice_kg_m2;
            [
                d[0],
                d[1],
                d[2] * jc / (jc + self.crank_extra_j),
                x.omega_ice_rad_s,
            ]
        };
        let add = |x: &MechState, k: &[f64; 4], s: f64| MechState {
            twist_rad: x.twist_rad + s * k[0],
            omega_bsg_rad_s: x.omega_bsg_rad_s + s * k[1],
            omega_ice_rad_s: x.omega_ice_rad_s + s * k[2],
            theta_crank_rad: x.theta_crank_rad + s * k[3],
        };
        let x0 = self.x;
        let k1 = deriv(&x0);
        let k2 = deriv(&add(&x0, &k1, h / 2.0));
        let k3 = deriv(&add(&x0, &k2, h / 2.0));
        let k4 = deriv(&add(&x0, &k3, h));
        let mut k = [0.0; 4];
        for i in 0..4 {
            k[i] = (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) / 6.0;
        }
        let mut x = add(&x0, &k, h);
        end_of_substep(&mut x, mode);
        self.x = x;
    }

    /// One exact substep of the two-mass belt ([`exact`]): the friction mode as for RK4, the
    /// engine torque at the midpoint angle, the Stribeck friction at the midpoint speed.
    fn substep_exact(&mut self, m_bsg: f64, h: f64) {
        let (inv_ratio, inv_j) = (1.0 / self.mech.ratio, 1.0 / self.mech.j_bsg_kg_m2);
        let belt = self.mech.belt_torque_nm(&self.x) * inv_ratio;
        let mode = self.friction.mode(self.x.omega_bsg_rad_s, m_bsg - belt);
        self.last_mode = mode;
        let x0 = self.x;
        let (stuck, bsg_nm) = match mode {
            FrictionMode::Stuck => (true, 0.0),
            FrictionMode::Slipping(dir) => {
                let f0 = dir * self.friction.magnitude_nm(x0.omega_bsg_rad_s);
                let w_mid = x0.omega_bsg_rad_s + 0.5 * h * (m_bsg - belt - f0) * inv_j;
                (false, m_bsg - dir * self.friction.magnitude_nm(w_mid))
            }
        };
        let theta_mid = x0.theta_crank_rad + 0.5 * h * x0.omega_ice_rad_s;
        let crank_nm =
            self.engine.crank_torque_nm(theta_mid, x0.omega_ice_rad_s) - self.crank_ext_nm;
        let extra_j = self.crank_extra_j;
        let Some(ex) = &mut self.exact else {
            return;
        };
        let mut x = ex.step(&x0, stuck, extra_j, bsg_nm, crank_nm, h);
        end_of_substep(&mut x, mode);
        self.x = x;
    }

    /// One RK4 substep of the slip model: contact and BSG-bearing modes and μ fixed from the
    /// state at the start, then end stops and re-stick after it.
    fn substep_slip(&mut self, belt: &SlipBelt, m_bsg: f64, h: f64) {
        let (rb, rc) = (belt.r_bsg_m, belt.r_crank_m);
        let (jb, jc) = (self.mech.j_bsg_kg_m2, self.mech.j_ice_kg_m2);
        let surf = |x: &MechState| (rb * x.omega_bsg_rad_s, rc * x.omega_ice_rad_s);
        let (sb, sc) = surf(&self.x);
        let f0 = belt.forces(&self.belt_state, sb, sc, self.contact, self.mu);
        let contact = belt.breakaway(&f0, self.contact);
        let mu = if contact == self.contact {
            self.mu
        } else {
            belt.mu(0.0) // breakaway: μ at the peak
        };
        let f0 = belt.forces(&self.belt_state, sb, sc, contact, mu);
        let d0 = f0.tension_n[0] - f0.tension_n[1];
        let mode = self.friction.mode(self.x.omega_bsg_rad_s, m_bsg - rb * d0);
        self.last_mode = mode;
        let friction = self.friction;
        let engine = &self.engine;
        let (ext, extra_j) = (self.crank_ext_nm, self.crank_extra_j);
        let deriv = |x: &MechState, st: &SlipState| -> ([f64; 3], SlipState) {
            let (sb, sc) = surf(x);
            let f = belt.forces(st, sb, sc, contact, mu);
            let d = f.tension_n[0] - f.tension_n[1];
            let friction_nm = match mode {
                FrictionMode::Stuck => m_bsg - rb * d,
                FrictionMode::Slipping(dir) => dir * friction.magnitude_nm(x.omega_bsg_rad_s),
            };
            let eng = engine.crank_torque_nm(x.theta_crank_rad, x.omega_ice_rad_s) - ext;
            (
                [
                    (m_bsg - rb * d - friction_nm) / jb,
                    (rc * d + eng) / (jc + extra_j),
                    x.omega_ice_rad_s,
                ],
                belt.derivatives(st, &f),
            )
        };
        let add = |x: &MechState, k: &[f64; 3], s: f64| MechState {
            twist_rad: x.twist_rad,
            omega_bsg_rad_s: x.omega_bsg_rad_s + s * k[0],
            omega_ice_rad_s: x.omega_ice_rad_s + s * k[1],
            theta_crank_rad: x.theta_crank_rad + s * k[2],
        };
        let (x0, b0) = (self.x, self.belt_state);
        let (k1, l1) = deriv(&x0, &b0);
        let (k2, l2) = deriv(&add(&x0, &k1, h / 2.0), &slip::axpy(&b0, &l1, h / 2.0));
        let (k3, l3) = deriv(&add(&x0, &k2, h / 2.0), &slip::axpy(&b0, &l2, h / 2.0));
        let (k4, l4) = deriv(&add(&x0, &k3, h), &slip::axpy(&b0, &l3, h));
        let mut k = [0.0; 3];
        for i in 0..3 {
            k[i] = (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) / 6.0;
        }
        let mut b = b0;
        for (l, w) in [
            (&l1, h / 6.0),
            (&l2, h / 3.0),
            (&l3, h / 3.0),
            (&l4, h / 6.0),
        ] {
            b = slip::axpy(&b, l, w);
        }
        belt.end_stops(&mut b);
        let mut x = add(&x0, &k, h);
        end_of_substep(&mut x, mode);
        // Twist of the equivalent two-mass belt, for the trace.
        x.twist_rad = (b.e_m[0] - b.e_m[1]) / (2.0 * rc);
        self.x = x;
        self.belt_state = b;
        // Re-stick when the slip changed sign; μ for the next substep from the slip now.
        let (sb, sc) = surf(&x);
        let mut f = belt.forces(&b, sb, sc, contact, mu);
        let ratio = [
            belt.slip_ratio(sb, f.v_bsg_m_s),
            belt.slip_ratio(sc, f.v_crank_m_s),
        ];
        self.contact = match contact {
            Contact::Bsg(dir) if ratio[0] * dir <= 0.0 => Contact::Stick,
            Contact::Crank(dir) if ratio[1] * dir <= 0.0 => Contact::Stick,
            c => c,
        };
        if self.contact == Contact::Stick && contact != Contact::Stick {
            f = belt.forces(&b, sb, sc, Contact::Stick, mu);
        }
        self.slip_ratio = match self.contact {
            Contact::Stick => [0.0, 0.0],
            _ => ratio,
        };
        self.mu = match self.contact {
            Contact::Stick => belt.mu(0.0),
            Contact::Bsg(_) => belt.mu(ratio[0]),
            Contact::Crank(_) => belt.mu(ratio[1]),
        };
        self.forces = f;
    }

    /// What the status frames carry (the inverter's, the engine's, the car's): the fields of
    /// [`Plant::outputs`] they read, without the rest (the crank-angle torque, the belt's and the
    /// friction's), for a node that sends them every cycle.
    pub fn status(&self) -> PlantStatus {
        let o = self.x.omega_bsg_rad_s;
        let (dc_link_v, dc_link_a) = self.dc_link();
        PlantStatus {
            omega_ice_rad_s: self.x.omega_ice_rad_s,
            reported_bsg_speed_rad_s: self.inverter.reported_speed_rad_s(),
            bsg_torque_nm: self.inverter.torque_nm(),
            torque_limit_nm: self.inverter.torque_limit_nm(o),
            engine_indicated_nm: self.engine.indicated_nm(),
            engine_state: self.engine.state(),
            vehicle: self.vehicle.as_ref().map(|v| VehicleOutputs {
                speed_kmh: v.v_m_s * 3.6,
                gear: v.gear as u8,
                clutch: v.clutch.code(),
                pedal: v.pedal,
                brake: v.brake,
                soc: v.soc,
                battery_v: v.battery_v,
                battery_a: v.battery_a,
                target_kmh: v.target_kmh(self.t_s),
            }),
            dc_link_v,
            dc_link_a,
        }
    }

    /// Outputs for the current state.
    pub fn outputs(&self) -> PlantOutputs {
        let x = &self.x;
        let st = self.status();
        PlantOutputs {
            t_s: self.t_s,
            omega_bsg_rad_s: x.omega_bsg_rad_s,
            omega_ice_rad_s: x.omega_ice_rad_s,
            reported_bsg_speed_rad_s: st.reported_bsg_speed_rad_s,
            bsg_torque_nm: st.bsg_torque_nm,
            belt_torque_nm: self.belt_torque_nm(),
            twist_rad: x.twist_rad,
            theta_crank_rad: x.theta_crank_rad,
            engine_torque_nm: self
                .engine
                .crank_torque_nm(x.theta_crank_rad, x.omega_ice_rad_s),
            engine_indicated_nm: st.engine_indicated_nm,
            engine_state: Some(st.engine_state),
            bsg_friction_nm: self.friction.torque_in_mode_nm(
                self.last_mode,
                x.omega_bsg_rad_s,
                st.bsg_torque_nm - self.belt_torque_nm() / self.mech.ratio,
            ),
            bsg_stuck: self.last_mode == FrictionMode::Stuck,
            torque_limit_nm: st.torque_limit_nm,
            slip_bsg_pct: 100.0 * self.slip_ratio[0],
            slip_crank_pct: 100.0 * self.slip_ratio[1],
            span_tension_n: match &self.slip {
                Some(_) => self.forces.tension_n,
                None => {
                    let half = self.mech.belt_torque_nm(x) / (2.0 * self.mech_r_crank_m());
                    [self.pretension_n + half, self.pretension_n - half]
                }
            },
            tensioner_deg: match &self.slip {
                Some(b) => [0, 1].map(|i| {
                    if b.arm[i] {
                        self.belt_state.phi_rad[i].to_degrees()
                    } else {
                        0.0
                    }
                }),
                None => [0.0; 2],
            },
            vehicle: st.vehicle,
            dc_link_v: st.dc_link_v,
            dc_link_a: st.dc_link_a,
        }
    }

    fn mech_r_crank_m(&self) -> f64 {
        self.r_crank_m
    }

    /// Blocks the inverter's power stage: torque zero at once (fault reaction).
    pub fn inhibit_torque(&mut self) {
        self.inverter.block();
    }

    /// The inverter (limits, for the ECU's own copy of them).
    pub fn inverter(&self) -> &Inverter {
        &self.inverter
    }

    /// The engine model.
    pub fn engine(&self) -> &Engine {
        &self.engine
    }
}

/// After a substep, whichever belt: a stuck BSG stays at rest, and friction cannot reverse
/// motion (a sign change within the step is a stop); the crank angle wraps into one cycle.
fn end_of_substep(x: &mut MechState, mode: FrictionMode) {
    match mode {
        FrictionMode::Stuck => x.omega_bsg_rad_s = 0.0,
        FrictionMode::Slipping(dir) if x.omega_bsg_rad_s * dir < 0.0 => x.omega_bsg_rad_s = 0.0,
        FrictionMode::Slipping(_) => {}
    }
    x.theta_crank_rad = wrap_cycle(x.theta_crank_rad);
}

/// Wraps a crank angle into one engine cycle [0, 4π); a substep moves it by far less than a
/// cycle, so a conditional add or subtract is exact in the common case.
fn wrap_cycle(theta_rad: f64) -> f64 {
    let four_pi = 4.0 * PI;
    let t = if theta_rad >= four_pi {
        theta_rad - four_pi
    } else if theta_rad < 0.0 {
        theta_rad + four_pi
    } else {
        theta_rad
    };
    if (0.0..four_pi).contains(&t) {
        t
    } else {
        t.rem_euclid(four_pi)
    }
}
