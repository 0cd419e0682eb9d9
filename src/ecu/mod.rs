//! The ECU under test: BSG speed control and the engine-start sequence, as one pure model.
//!
//! [`Ecu::step`] takes what the ECU has received (BSG speed from the inverter, crank speed and
//! engine state from the engine) and the time since its last step, and returns what it sends
//! (torque request, inverter enable, fuel enable). The tuning is computed from the plant
//! parameters at construction ([`tuning`]).
//!
//! Engine-start sequence (states visible in the trace):
//!
//! | state | entry | exit | commands |
//! |---|---|---|---|
//! | `standby` | power-up | t ≥ `ecu.start.begin_s` → `cranking` | torque 0, inverter off, fuel off |
//! | `cranking` | start request | t ≥ `release_s` and engine running → `running`; t ≥ `timeout_s` → `start-failed` | speed control to `crank_speed_rpm` (crank side), inverter on, fuel on; torque 0 and controller held while the BSG speed feedback is invalid |
//! | `running` | engine took over | — | speed control released: torque 0, inverter on, fuel on |
//! | `start-failed` | no run by the timeout | — | torque 0, inverter off, fuel off |
//! | `safe-state` | inverter feedback was usable, then timed out (cranking or running) | — (re-arm: safety issue) | torque 0, inverter mode off, fuel as before |

pub mod pi;
pub mod tuning;

use serde::Serialize;

use crate::config::{Scenario, TuningKind};
use crate::plant::inverter::torque_limit_nm;
use pi::SpeedController;
use tuning::{Tuning, TuningError};

/// ECU state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum EcuState {
    /// Waiting for the start request.
    Standby,
    /// BSG speed control cranks the engine.
    Cranking,
    /// Engine runs, speed control released.
    Running,
    /// The engine did not run in time; BSG and fuel off.
    StartFailed,
    /// Inverter feedback was lost (usable, then timed out): zero torque, inverter mode off.
    SafeState,
}

impl EcuState {
    /// Numeric code for traces.
    pub fn code(self) -> u8 {
        match self {
            EcuState::Standby => 0,
            EcuState::Cranking => 1,
            EcuState::Running => 2,
            EcuState::StartFailed => 3,
            EcuState::SafeState => 4,
        }
    }
}

/// What the ECU has received.
#[derive(Debug, Clone, Copy, Default)]
pub struct EcuInputs {
    /// BSG speed as reported by the inverter.
    pub bsg_speed_rad_s: f64,
    /// Crank speed as reported by the engine.
    pub crank_speed_rad_s: f64,
    /// The engine reports that it runs.
    pub engine_running: bool,
    /// The BSG speed is from a valid, fresh inverter status. When false the ECU requests zero
    /// torque and does not advance its speed controller.
    pub feedback_valid: bool,
}

/// What the ECU sends.
#[derive(Debug, Clone, Copy)]
pub struct EcuOutputs {
    /// Torque request to the inverter.
    pub torque_request_nm: f64,
    /// Inverter enable.
    pub inverter_enable: bool,
    /// Fuel and ignition enable to the engine.
    pub fuel_enable: bool,
    /// Speed reference (BSG side), 0 when speed control is off.
    pub speed_ref_rad_s: f64,
    /// The speed controller is at its torque/power limit.
    pub saturated: bool,
    /// ECU state.
    pub state: EcuState,
}

/// The ECU.
#[derive(Debug, Clone)]
pub struct Ecu {
    tuning: Tuning,
    ctl: SpeedController,
    state: EcuState,
    t_s: f64,
    ratio: f64,
    max_torque_nm: f64,
    max_power_w: f64,
    begin_s: f64,
    crank_ref_rad_s: f64,
    ramp_rad_s2: f64,
    release_s: f64,
    timeout_s: f64,
    ref_rad_s: f64,
    release_time_s: Option<f64>,
    feedback_seen: bool,
    fuel_before_safe: bool,
}

impl Ecu {
    /// Builds the ECU for a scenario with the given tuning (computed here, from the plant
    /// parameters).
    pub fn new(s: &Scenario, kind: TuningKind) -> Result<Self, TuningError> {
        let tuning = tuning::compute(s, kind)?;
        let ratio = s.ratio();
        Ok(Ecu {
            ctl: SpeedController::new(tuning.kc_nms_rad, tuning.tc_s, s.ecu.setpoint_weight),
            tuning,
            state: EcuState::Standby,
            t_s: 0.0,
            ratio,
            max_torque_nm: s.inverter.max_torque_nm,
            max_power_w: s.inverter.max_power_w,
            begin_s: s.ecu.start.begin_s,
            crank_ref_rad_s: crate::rpm_to_rad_s(s.ecu.start.crank_speed_rpm) * ratio,
            ramp_rad_s2: crate::rpm_to_rad_s(s.ecu.start.reference_ramp_rpm_s) * ratio,
            release_s: s.ecu.start.release_s,
            timeout_s: s.ecu.start.timeout_s,
            ref_rad_s: 0.0,
            release_time_s: None,
            feedback_seen: false,
            fuel_before_safe: false,
        })
    }

    /// The tuning in use.
    pub fn tuning(&self) -> &Tuning {
        &self.tuning
    }

    /// When speed control was released (engine took over), if it was.
    pub fn release_time_s(&self) -> Option<f64> {
        self.release_time_s
    }

    /// Current state.
    pub fn state(&self) -> EcuState {
        self.state
    }

    /// One ECU cycle of length `dt_s`, ending at the ECU's time `t + dt`.
    pub fn step(&mut self, inp: &EcuInputs, dt_s: f64) -> EcuOutputs {
        let t = self.t_s;
        self.t_s += dt_s;
        let lost = self.feedback_seen && !inp.feedback_valid;
        self.feedback_seen |= inp.feedback_valid;
        self.state = match self.state {
            EcuState::Cranking | EcuState::Running if lost => {
                self.fuel_before_safe = true;
                self.ctl.reset();
                EcuState::SafeState
            }
            EcuState::Standby if t >= self.begin_s => EcuState::Cranking,
            EcuState::Cranking if t >= self.release_s && inp.engine_running => {
                self.release_time_s = Some(t);
                self.ctl.reset();
                EcuState::Running
            }
            EcuState::Cranking if t >= self.timeout_s => {
                self.ctl.reset();
                EcuState::StartFailed
            }
            s => s,
        };
        let mut out = EcuOutputs {
            torque_request_nm: 0.0,
            inverter_enable: false,
            fuel_enable: false,
            speed_ref_rad_s: 0.0,
            saturated: false,
            state: self.state,
        };
        match self.state {
            EcuState::Standby | EcuState::StartFailed => {}
            EcuState::SafeState => {
                out.fuel_enable = self.fuel_before_safe;
            }
            EcuState::Running => {
                out.inverter_enable = true;
                out.fuel_enable = true;
            }
            EcuState::Cranking if !inp.feedback_valid => {
                // Never a torque from stale or rejected feedback: zero, controller held.
                out.inverter_enable = true;
                out.fuel_enable = true;
                out.speed_ref_rad_s = self.ref_rad_s;
            }
            EcuState::Cranking => {
                self.ref_rad_s = if self.ramp_rad_s2 > 0.0 {
                    (self.ref_rad_s + self.ramp_rad_s2 * dt_s).min(self.crank_ref_rad_s)
                } else {
                    self.crank_ref_rad_s
                };
                let meas = inp.bsg_speed_rad_s;
                let lim = torque_limit_nm(self.max_torque_nm, self.max_power_w, meas);
                let c = self.ctl.step(self.ref_rad_s, meas, lim, dt_s);
                out.torque_request_nm = c.torque_nm;
                out.saturated = c.saturated;
                out.inverter_enable = true;
                out.fuel_enable = true;
                out.speed_ref_rad_s = self.ref_rad_s;
            }
        }
        out
    }

    /// Belt ratio the ECU assumes.
    pub fn ratio(&self) -> f64 {
        self.ratio
    }
}
