//! Bench nodes: the plant and the ECU as bus participants. A node owns its model, a receive
//! [`Monitor`](crate::dbc::monitor::Monitor) and a transmit
//! [`TxScheduler`](crate::dbc::tx::TxScheduler), and does one I/O step per call with time
//! passed in. The offline simulator runs both nodes over an in-process bus; the real-time
//! processes run one node each over SocketCAN. The same code either way.
//!
//! Roles (`[bus.roles]` in the scenario) map what the nodes exchange to `Message.Signal` names
//! of the DBC. At start-up every role is resolved and checked: it exists, its message is cyclic
//! (so it has a timeout), and its range can carry what the bench needs (e.g. the torque request
//! must span ±M_max).

pub mod ecu;
pub mod plant;
pub mod safety;

use crate::config::{Roles, Scenario};
use crate::dbc::Database;

/// A role that the DBC cannot serve.
#[derive(Debug, thiserror::Error)]
#[error("{file}: role `{role}` = `{dotted}`: {problem}")]
pub struct RoleError {
    /// DBC file.
    pub file: String,
    /// Role name.
    pub role: &'static str,
    /// Its `Message.Signal`.
    pub dotted: String,
    /// What is wrong.
    pub problem: String,
}

/// A resolved role: message and signal indices.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Role {
    /// Message index in the database.
    pub msg: usize,
    /// Signal index in the message.
    pub sig: usize,
}

/// Inverter operating mode requested by the ECU (`inverter_mode`).
pub mod op_mode {
    /// Power stage off.
    pub const OFF: f64 = 0.0;
    /// Ready, no torque.
    pub const STANDBY: f64 = 1.0;
    /// Follow the torque request.
    pub const TORQUE_CONTROL: f64 = 2.0;
    /// Clear a latched fault (re-enable sequence).
    pub const FAULT_RESET: f64 = 3.0;
}

/// Inverter state reported (`inverter_state`).
pub mod inv_state {
    /// Starting up.
    pub const INIT: f64 = 0.0;
    /// No valid request: no torque.
    pub const DISABLED: f64 = 1.0;
    /// Valid requests, torque not enabled.
    pub const READY: f64 = 2.0;
    /// Applying the torque request.
    pub const TORQUE_CONTROL: f64 = 3.0;
    /// Latched fault: no torque until a re-enable sequence.
    pub const FAULT: f64 = 4.0;
}

/// Engine state reported (`engine_state`).
pub mod eng_state {
    /// At rest.
    pub const STOPPED: f64 = 0.0;
    /// Turning without combustion.
    pub const CRANKING: f64 = 1.0;
    /// Running.
    pub const RUNNING: f64 = 2.0;
}

/// Every role, resolved.
#[derive(Debug, Clone, Copy)]
pub struct Resolved {
    /// Torque request.
    pub torque_request: Role,
    /// Inverter mode.
    pub inverter_mode: Role,
    /// Inverter enable.
    pub inverter_enable: Role,
    /// BSG speed.
    pub bsg_speed: Role,
    /// BSG torque.
    pub bsg_torque: Role,
    /// Inverter state.
    pub inverter_state: Role,
    /// Inverter fault bits.
    pub inverter_faults: Role,
    /// Available torque.
    pub torque_available: Role,
    /// DC-link voltage.
    pub dc_voltage: Role,
    /// DC-link current.
    pub dc_current: Role,
    /// Fuel enable.
    pub fuel_enable: Role,
    /// Ignition enable.
    pub ignition_enable: Role,
    /// Crank speed.
    pub crank_speed: Role,
    /// Engine state.
    pub engine_state: Role,
    /// Engine torque.
    pub engine_torque: Role,
}

impl Resolved {
    /// Resolves and checks every role against the database for a scenario.
    pub fn new(db: &Database, s: &Scenario) -> Result<Resolved, RoleError> {
        let r: &Roles = &s.bus.roles;
        let m_max = s.inverter.max_torque_nm;
        // Speeds the DBC must carry: the crank to 7000 rpm, the BSG to the same times the ratio.
        let crank_max = 7000.0;
        let bsg_max = crank_max * s.ratio();
        let file = db.file.display().to_string();
        let get = |role: &'static str,
                   dotted: &str,
                   span: Option<(f64, f64)>|
         -> Result<Role, RoleError> {
            let err = |problem: String| RoleError {
                file: file.clone(),
                role,
                dotted: dotted.to_string(),
                problem,
            };
            let (msg, sig) = db.resolve(dotted).map_err(err)?;
            let m = &db.messages[msg];
            if m.cycle_s.is_none() {
                return Err(err(format!("message {} is not cyclic in the DBC (no GenMsgCycleTime), so it has no timeout", m.name)));
            }
            let sd = &m.signals[sig];
            if let (Some((lo, hi)), true) = (span, sd.has_range()) {
                if sd.min > lo || sd.max < hi {
                    return Err(err(format!(
                        "range [{}, {}] cannot carry [{lo}, {hi}]",
                        sd.min, sd.max
                    )));
                }
            }
            if sd.e2e != crate::dbc::E2eRole::None {
                return Err(err("this is an E2E counter/CRC signal, not data".into()));
            }
            Ok(Role { msg, sig })
        };
        Ok(Resolved {
            torque_request: get("torque_request", &r.torque_request, Some((-m_max, m_max)))?,
            inverter_mode: get("inverter_mode", &r.inverter_mode, Some((0.0, 3.0)))?,
            inverter_enable: get("inverter_enable", &r.inverter_enable, Some((0.0, 1.0)))?,
            bsg_speed: get("bsg_speed", &r.bsg_speed, Some((-bsg_max, bsg_max)))?,
            bsg_torque: get("bsg_torque", &r.bsg_torque, Some((-m_max, m_max)))?,
            inverter_state: get("inverter_state", &r.inverter_state, Some((0.0, 4.0)))?,
            inverter_faults: get("inverter_faults", &r.inverter_faults, Some((0.0, 3.0)))?,
            torque_available: get("torque_available", &r.torque_available, Some((0.0, m_max)))?,
            dc_voltage: get("dc_voltage", &r.dc_voltage, Some((0.0, 60.0)))?,
            dc_current: get("dc_current", &r.dc_current, None)?,
            fuel_enable: get("fuel_enable", &r.fuel_enable, Some((0.0, 1.0)))?,
            ignition_enable: get("ignition_enable", &r.ignition_enable, Some((0.0, 1.0)))?,
            crank_speed: get("crank_speed", &r.crank_speed, Some((0.0, crank_max)))?,
            engine_state: get("engine_state", &r.engine_state, Some((0.0, 2.0)))?,
            engine_torque: get("engine_torque", &r.engine_torque, None)?,
        })
    }

    /// Messages the plant sends (inverter and engine status), deduplicated.
    pub fn plant_tx(&self) -> Vec<usize> {
        dedup(&[
            self.bsg_speed,
            self.bsg_torque,
            self.inverter_state,
            self.inverter_faults,
            self.torque_available,
            self.dc_voltage,
            self.dc_current,
            self.crank_speed,
            self.engine_state,
            self.engine_torque,
        ])
    }

    /// Messages the ECU sends.
    pub fn ecu_tx(&self) -> Vec<usize> {
        dedup(&[
            self.torque_request,
            self.inverter_mode,
            self.inverter_enable,
            self.fuel_enable,
            self.ignition_enable,
        ])
    }
}

fn dedup(roles: &[Role]) -> Vec<usize> {
    let mut v: Vec<usize> = Vec::new();
    for r in roles {
        if !v.contains(&r.msg) {
            v.push(r.msg);
        }
    }
    v
}

/// Clamps a value into a signal's range and rounds it to the raw grid, so a node never fails to
/// encode a physical value that drifted a hair past a limit. Counted by the caller.
pub fn fit(db: &Database, r: Role, v: f64) -> (f64, bool) {
    let s = &db.messages[r.msg].signals[r.sig];
    if !v.is_finite() {
        return (0.0f64.clamp(s.min, s.max.max(s.min)), true);
    }
    if s.has_range() && (v < s.min || v > s.max) {
        return (v.clamp(s.min, s.max), true);
    }
    (v, false)
}
