//! The plant as a bus node: it plays the inverter and the engine ECU.
//!
//! Each I/O step at time t: take every received frame through the monitor, decide the plant's
//! inputs from valid requests only, then send the status frames that are due (describing the
//! state at t). The physics then advances with those inputs until the next I/O step.
//!
//! Inverter reaction: the state machine of [`super::safety`]. Torque is applied only in torque
//! control, i.e. while the torque-request message is usable (see [`crate::dbc::monitor`]: valid
//! once, last accepted frame younger than the DBC timeout), its mode is TorqueControl and Enable
//! is set. A lost or rejected request frame changes nothing until the timeout; at the first I/O
//! step at or after it, a torque-controlling inverter latches its fault, blocks its power stage
//! (torque zero at once) and the status frame sent in that step shows it: zero torque within the
//! DBC timeout plus one cycle of the last request frame, and no torque again until the ECU sends
//! the re-enable sequence. State reported: TorqueControl, Ready (valid requests, no
//! torque enabled) or Disabled (no valid request); fault bit 0 = request timed out, bit 1 = last
//! request frame rejected. The engine keeps its last valid fuel command.

use serde::{Deserialize, Serialize};

use super::safety::{InverterSm, InverterState, InverterView, OpMode};
use super::{read, read_code, usable, Outbox, Resolved, RoleId, TxCounts};
use crate::bus::Bus;
use crate::dbc::monitor::MonitorConfig;
use crate::dbc::monitor::{MessageReport, Monitor};
use crate::dbc::tx::TxReport;
use crate::dbc::Database;
use crate::ecu::EcuState;
use crate::plant::belt::TwoMass;
use crate::plant::params::PlantParams;
use crate::plant::{Plant, PlantInputs, PlantOutputs};
use crate::rt::runner::{Event, EventKind, Flow, LoopExit, Node, Out, Sink};
use crate::trace::{TraceRecord, TraceRow};

/// Counters of the plant node.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PlantNodeStats {
    /// I/O steps.
    pub io_steps: u64,
    /// Steps without a valid torque request (torque forced to zero).
    pub request_invalid_steps: u64,
    /// Power stage blocked while applying torque (request lost or invalid).
    pub torque_inhibits: u64,
    /// Steps with the torque held at zero by the speed limit the ECU sent.
    #[serde(default)]
    pub speed_limited_steps: u64,
    /// Receive errors from the bus.
    pub recv_errors: u64,
    /// The transmit side.
    #[serde(flatten)]
    pub tx: TxCounts,
}

/// Report of the node for JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantNodeReport {
    /// Counters.
    pub stats: PlantNodeStats,
    /// Per received message.
    pub rx: Vec<MessageReport>,
    /// Unknown IDs seen.
    pub unknown_ids: u64,
    /// Per transmitted message.
    pub tx: Vec<TxReport>,
}

/// What the plant node is built from.
#[derive(Debug, Clone)]
pub struct PlantNodeParams {
    /// The physics.
    pub plant: PlantParams,
    /// Its I/O cycle.
    pub period_s: f64,
    /// Trace row period.
    pub trace_period_s: f64,
    /// The inverter's safety limits.
    pub safety: super::safety::SafetyConfig,
    /// Receive monitor settings.
    pub monitor: MonitorConfig,
}

/// The plant node.
pub struct PlantNode {
    /// The physics.
    pub plant: Plant,
    db: Database,
    roles: Resolved,
    mon: Monitor,
    out: Outbox,
    inputs: PlantInputs,
    state: InverterState,
    fault_bits: f64,
    sm: InverterSm,
    mech: TwoMass,
    chunks: usize,
    chunk_s: f64,
    trace_every: u64,
    cycles: u64,
    /// Counters.
    pub stats: PlantNodeStats,
}

/// A plant whose speeds pass this (rad/s) has diverged: the run stops.
pub const DIVERGED_RAD_S: f64 = 1e4;

impl PlantNode {
    /// Builds the node; `db` and `roles` are checked already. It records a trace row every
    /// `trace_period_s` (its cycle split into equal chunks, or one row every few cycles).
    pub fn new(
        p: &PlantNodeParams,
        db: &Database,
        roles: Resolved,
        t0_s: f64,
    ) -> Result<Self, String> {
        let period_s = p.period_s;
        let chunks = ((period_s / p.trace_period_s).round() as usize).max(1);
        Ok(PlantNode {
            plant: Plant::new(&p.plant),
            mech: TwoMass::new(&p.plant),
            chunks,
            chunk_s: period_s / chunks as f64,
            trace_every: ((p.trace_period_s / period_s).round() as u64).max(1),
            cycles: 0,
            out: Outbox::new(db, &roles.plant_tx(), t0_s, super::TX_TOL_S)?,
            mon: Monitor::new(db, p.monitor),
            db: db.clone(),
            roles,
            inputs: PlantInputs::default(),
            state: InverterState::Init,
            fault_bits: 0.0,
            sm: InverterSm::new(p.safety),
            stats: PlantNodeStats::default(),
        })
    }

    /// One I/O step at `t_s`: receive, decide inputs, send what is due. Returns the inputs the
    /// physics is to use until the next step.
    pub fn io(&mut self, t_s: f64, bus: &mut dyn Bus, events: &mut dyn Sink<Event>) -> PlantInputs {
        use RoleId as R;
        self.stats.io_steps += 1;
        self.stats.recv_errors += super::drain(bus, &mut self.mon, t_s, |_, _, _| {});
        let (mon, r) = (&self.mon, &self.roles);
        let req = r.get(R::TorqueRequest).map(|b| b.at.msg);
        let req_ok = usable(mon, r, R::TorqueRequest, t_s, false)
            && usable(mon, r, R::InverterMode, t_s, false)
            && usable(mon, r, R::InverterEnable, t_s, true);
        let timed_out = req
            .and_then(|m| mon.age_s(m, t_s).zip(self.db.messages[m].timeout_s))
            .is_some_and(|(age, to)| age >= to - crate::dbc::monitor::TIME_EPS_S);
        let last_rejected =
            req.is_some_and(|m| !mon.valid(m, t_s) && !timed_out && mon.counts(m).received > 0);
        // A second sender of any request message (`second_sender = "fault"`): told once.
        let requests = [R::TorqueRequest, R::InverterMode, R::InverterEnable];
        let intrusion = super::take_intrusion(&mut self.mon, &self.roles, &requests);
        let (mon, r) = (&self.mon, &self.roles);
        let mode = read_code(mon, r, R::InverterMode).and_then(OpMode::from_code);
        // Without an enable signal, torque mode is the enable.
        let enable =
            read(mon, r, R::InverterEnable).map_or(mode == Some(OpMode::Torque), |v| v >= 0.5);
        let view = InverterView {
            usable: req_ok,
            timed_out,
            last_rejected,
            mode,
            enable,
            torque_nm: read(mon, r, R::TorqueRequest).unwrap_or(0.0),
            speed_rpm: crate::rad_s_to_rpm(self.plant.state().omega_bsg_rad_s),
            intrusion,
        };
        let act = self.sm.step(&view);
        if act.block {
            // Fault reaction: block the power stage, torque zero now (not through T_m), so the
            // status sent below already shows it.
            self.plant.inhibit_torque();
            self.stats.torque_inhibits += 1;
            self.event(events, t_s, "inverter-fault", act.fault_bits);
        }
        if !req_ok {
            self.stats.request_invalid_steps += 1;
        }
        self.fault_bits = f64::from(act.fault_bits);
        self.state = act.state;
        self.inputs.torque_request_nm = act.torque_nm;
        // The inverter keeps to the speed limit it is sent: no torque above it.
        if let Some(limit) =
            read(mon, r, R::SpeedLimit).filter(|_| usable(mon, r, R::SpeedLimit, t_s, false))
        {
            let rpm = crate::rad_s_to_rpm(self.plant.state().omega_bsg_rad_s).abs();
            if rpm > limit {
                self.inputs.torque_request_nm = 0.0;
                self.stats.speed_limited_steps += 1;
            }
        }
        self.inputs.inverter_enable = act.state == InverterState::TorqueControl;
        // Fuel: the last usable command; without a fuel signal the engine fuels itself.
        match r.get(R::FuelEnable) {
            None => self.inputs.fuel_enable = true,
            Some(_) if usable(mon, r, R::FuelEnable, t_s, false) => {
                self.inputs.fuel_enable = read(mon, r, R::FuelEnable).unwrap_or(0.0) >= 0.5;
            }
            Some(_) => {}
        }
        // The engine's torque demand: only from a usable command (else no demand: the engine's
        // own idle governor keeps it alive).
        self.inputs.engine_torque_request_nm = if usable(mon, r, R::EngineTorqueRequest, t_s, false)
        {
            read(mon, r, R::EngineTorqueRequest).unwrap_or(0.0)
        } else {
            0.0
        };
        self.transmit(t_s, bus);
        self.inputs
    }

    fn transmit(&mut self, t_s: f64, bus: &mut dyn Bus) {
        use RoleId as R;
        let o = self.plant.status();
        let r = &self.roles;
        let rpm = crate::rad_s_to_rpm;
        let veh = o.vehicle.unwrap_or_default();
        let (dc_v, i_dc) = (o.dc_link_v, o.dc_link_a);
        // Engine torque as an engine ECU reports it: the mean brake torque (indicated less
        // friction), not the crank-angle pulsation.
        let brake_nm = o.engine_indicated_nm - self.plant.engine().friction_nm(o.omega_ice_rad_s);
        let (f, db) = (&mut self.out, &self.db);
        f.begin(t_s);
        f.value(db, r, R::BsgSpeed, rpm(o.reported_bsg_speed_rad_s));
        f.value(db, r, R::BsgTorque, o.bsg_torque_nm);
        let mut mapped = f.code(db, r, R::InverterState, self.state.code());
        f.value(db, r, R::InverterFaults, self.fault_bits);
        f.value(db, r, R::TorqueAvailable, o.torque_limit_nm);
        f.value(db, r, R::DcVoltage, dc_v);
        f.value(db, r, R::DcCurrent, i_dc);
        f.value(db, r, R::CrankSpeed, rpm(o.omega_ice_rad_s));
        mapped &= f.code(db, r, R::EngineState, o.engine_state.code());
        f.value(db, r, R::EngineTorque, brake_nm);
        f.value(db, r, R::VehicleSpeed, veh.speed_kmh);
        f.value(db, r, R::Gear, f64::from(veh.gear));
        f.value(db, r, R::ClutchState, f64::from(veh.clutch));
        f.value(db, r, R::BatterySoc, 100.0 * veh.soc);
        let v_batt = if o.vehicle.is_some() {
            veh.battery_v
        } else {
            o.dc_link_v
        };
        f.value(db, r, R::BatteryVoltage, v_batt);
        f.value(db, r, R::AccelPedal, 100.0 * veh.pedal);
        f.value(db, r, R::BrakePedal, f64::from(u8::from(veh.brake)));
        f.counts.codes_unmapped += u64::from(!mapped);
        f.send_due(t_s, bus);
        self.stats.tx = self.out.counts;
    }

    /// Advances the physics by `dt_s` with the inputs of the last I/O step.
    pub fn step(&mut self, dt_s: f64) -> PlantOutputs {
        self.plant.step(&self.inputs, dt_s)
    }

    /// Inverter state reported.
    pub fn inverter_state(&self) -> InverterState {
        self.state
    }

    fn event(&self, events: &mut dyn Sink<Event>, t_s: f64, action: &'static str, bits: u8) {
        let reason = match bits {
            b if b & super::safety::bit::INTRUSION != 0 => "intrusion",
            b if b & super::safety::bit::OVERSPEED != 0 => "overspeed",
            b if b & super::safety::bit::PLAUSIBILITY != 0 => "implausible-request",
            b if b & super::safety::bit::TIMEOUT != 0 => "request-timeout",
            _ => "request-invalid",
        };
        events.push(Event {
            t_s,
            node: "plant",
            kind: EventKind::Safety { action, reason },
        });
    }

    /// Inputs in force.
    pub fn inputs(&self) -> &PlantInputs {
        &self.inputs
    }

    /// The node's receive monitor (offline campaigns read its verdict log).
    pub fn monitor_mut(&mut self) -> &mut crate::dbc::monitor::Monitor {
        &mut self.mon
    }

    /// Report (allocates; off the cycle).
    pub fn report(&self) -> PlantNodeReport {
        PlantNodeReport {
            stats: self.stats,
            rx: self.mon.report(),
            unknown_ids: self.mon.unknown_ids,
            tx: self.out.report(),
        }
    }
}

impl Node for PlantNode {
    fn name(&self) -> &'static str {
        "plant"
    }

    fn state_names(&self) -> &'static [&'static str] {
        &InverterState::NAMES
    }

    fn state(&self) -> usize {
        usize::from(self.state.code())
    }

    /// I/O at `t_s`, then the physics to the next cycle with those inputs, recording trace rows.
    fn cycle(&mut self, t_s: f64, bus: &mut dyn Bus, out: &mut Out) -> Flow {
        self.io(t_s, bus, out.events);
        self.cycles += 1;
        let record = self.cycles % self.trace_every == 0;
        // The ECU's columns are merged in from the ECU's own trace.
        let idle = (0.0, EcuState::Standby, false);
        for _ in 0..self.chunks {
            // The outputs are worked out only for a trace row (the status frames take theirs
            // at the next I/O step).
            self.plant.advance(&self.inputs, self.chunk_s);
            if record {
                let po = self.plant.outputs();
                let row = TraceRow::from_plant(&po, &self.inputs, &self.mech, idle);
                out.trace.push(TraceRecord::Plant(row));
            }
            let x = self.plant.state();
            let finite = x.omega_bsg_rad_s.is_finite() && x.omega_ice_rad_s.is_finite();
            let fast = x.omega_bsg_rad_s.abs().max(x.omega_ice_rad_s.abs());
            if !finite || fast > DIVERGED_RAD_S {
                return Flow::Stop(LoopExit::Diverged);
            }
        }
        Flow::Continue
    }

    /// Blocks the power stage: torque zero at once, whatever the last request was.
    fn deactivate(&mut self, _t_s: f64, _k: u32, _bus: &mut dyn Bus, _out: &mut Out) -> bool {
        self.plant.inhibit_torque();
        self.inputs.torque_request_nm = 0.0;
        self.inputs.inverter_enable = false;
        false
    }

    fn clock_origin(&mut self, start_ns: i64) {
        let ms = start_ns as f64 / 1e6;
        self.out.set_clock_origin_ms(ms);
        self.mon.set_clock_origin_ms(ms);
    }

    fn bus_errors(&self) -> u64 {
        self.stats.tx.send_errors + self.stats.recv_errors
    }
}
