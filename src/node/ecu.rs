//! The ECU as a bus node: receive and judge the inverter's and the engine's status, run the ECU
//! with what is valid, send its requests at their DBC cycles.
//!
//! Feedback handling: the ECU gets `feedback_valid = false` whenever the inverter status message
//! is not usable (not yet qualified, or no accepted frame within the DBC timeout); it then
//! requests zero torque and does not advance its controller (see [`crate::ecu`]). Between a
//! rejected frame and the timeout it keeps using the last accepted values, never the rejected
//! ones.

use serde::Serialize;

use super::safety::{Implausible, SpeedPlausibility};
use super::{eng_state, inv_state, op_mode, Resolved, Role};
use crate::bus::{Bus, BusError, Frame};
use crate::config::{Scenario, TuningKind};
use crate::dbc::monitor::{MessageReport, Monitor, Verdict};
use crate::dbc::tx::{TxReport, TxScheduler};
use crate::dbc::Database;
use crate::ecu::{Command, Ecu, EcuInputs, EcuOutputs, SafeReason};

/// Counters of the ECU node.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct EcuNodeStats {
    /// I/O steps.
    pub io_steps: u64,
    /// Steps with invalid inverter feedback.
    pub feedback_invalid_steps: u64,
    /// Frames sent.
    pub frames_sent: u64,
    /// Frames not sent: transmit queue full.
    pub send_queue_full: u64,
    /// Frames not sent: other errors.
    pub send_errors: u64,
    /// Receive errors.
    pub recv_errors: u64,
    /// Values clamped into a signal's range before encoding.
    pub values_clamped: u64,
    /// Accepted speed frames that failed the plausibility checks.
    pub implausible: u64,
    /// Commands received (BENCH_Control).
    pub commands: u64,
}

/// Report of the node for JSON.
#[derive(Debug, Clone, Serialize)]
pub struct EcuNodeReport {
    /// Counters.
    pub stats: EcuNodeStats,
    /// Per received message.
    pub rx: Vec<MessageReport>,
    /// Unknown IDs seen.
    pub unknown_ids: u64,
    /// Per transmitted message.
    pub tx: Vec<TxReport>,
    /// Times the safe state was entered.
    pub safe_entries: u64,
    /// The last reason for it.
    pub safe_reason: Option<SafeReason>,
    /// The first plausibility failure.
    pub first_implausible: Option<Implausible>,
    /// Cycles in which the last request was held for want of a fresh speed.
    pub held_cycles: u64,
}

/// The ECU node.
pub struct EcuNode {
    /// The controller.
    pub ecu: Ecu,
    db: Database,
    roles: Resolved,
    mon: Monitor,
    tx: TxScheduler,
    values: Vec<Vec<f64>>,
    frame: Frame,
    cycle_s: f64,
    tol_s: f64,
    last: Option<EcuOutputs>,
    feedback_valid: bool,
    plaus: SpeedPlausibility,
    first_implausible: Option<Implausible>,
    command_role: Option<Role>,
    /// Counters.
    pub stats: EcuNodeStats,
}

impl EcuNode {
    /// Builds the node with a tuning.
    pub fn new(
        s: &Scenario,
        db: &Database,
        roles: Resolved,
        kind: TuningKind,
        t0_s: f64,
    ) -> Result<Self, String> {
        let tx_msgs = roles.ecu_tx();
        let names: Vec<&str> = tx_msgs
            .iter()
            .map(|&i| db.messages[i].name.as_str())
            .collect();
        Ok(EcuNode {
            ecu: Ecu::new(s, kind).map_err(|e| e.to_string())?,
            values: db
                .messages
                .iter()
                .map(|m| vec![0.0; m.signals.len()])
                .collect(),
            tx: TxScheduler::new(db, &names, t0_s)?,
            mon: Monitor::new(db, s.bus.monitor),
            db: db.clone(),
            roles,
            frame: Frame::new(0, false, &[]),
            cycle_s: s.ecu.cycle_s,
            tol_s: 0.25 / s.sim.substep_hz,
            last: None,
            feedback_valid: false,
            plaus: SpeedPlausibility::new(s.safety),
            first_implausible: None,
            command_role: db
                .resolve(&s.bus.roles.bench_command)
                .ok()
                .map(|(msg, sig)| Role { msg, sig }),
            stats: EcuNodeStats::default(),
        })
    }

    fn value(&self, r: Role) -> f64 {
        self.mon.values(r.msg)[r.sig]
    }

    /// One ECU cycle at `t_s`: receive, compute, send what is due.
    pub fn io(&mut self, t_s: f64, bus: &mut impl Bus) -> EcuOutputs {
        self.stats.io_steps += 1;
        let r = self.roles;
        let accepted_before = self.mon.counts(r.bsg_speed.msg).accepted;
        let mut command = None;
        let mut implausible = None;
        loop {
            match bus.try_recv() {
                Ok(Some(f)) => {
                    let v = self.mon.on_frame(t_s, f.id, f.extended, f.payload());
                    let mi = self.mon.db().by_id(f.id, f.extended).map(|x| x.0);
                    if v == Verdict::Accepted && mi == Some(r.bsg_speed.msg) {
                        let torque = self.value(r.bsg_torque);
                        if let Some(why) = self.plaus.check(t_s, self.value(r.bsg_speed), torque) {
                            implausible = Some(why);
                        }
                    }
                    if v == Verdict::Accepted && mi == self.command_role.map(|c| c.msg) {
                        command = self
                            .command_role
                            .and_then(|c| Command::from_code(self.value(c)));
                        self.stats.commands += 1;
                    }
                }
                Ok(None) => break,
                Err(_) => {
                    self.stats.recv_errors += 1;
                    break;
                }
            }
        }
        self.mon.poll(t_s);
        if let Some(why) = implausible {
            self.stats.implausible += 1;
            self.first_implausible.get_or_insert(why);
        }
        let feedback_fresh = self.mon.counts(r.bsg_speed.msg).accepted > accepted_before;
        let feedback_valid = self.mon.usable(r.bsg_speed.msg, t_s);
        let engine_valid =
            self.mon.usable(r.crank_speed.msg, t_s) && self.mon.usable(r.engine_state.msg, t_s);
        self.feedback_valid = feedback_valid;
        if !feedback_valid {
            self.stats.feedback_invalid_steps += 1;
        }
        let inp = EcuInputs {
            bsg_speed_rad_s: crate::rpm_to_rad_s(self.value(r.bsg_speed)),
            crank_speed_rad_s: crate::rpm_to_rad_s(self.value(r.crank_speed)),
            engine_running: engine_valid && self.value(r.engine_state) == eng_state::RUNNING,
            feedback_valid,
            feedback_fresh,
            feedback_plausible: implausible.is_none(),
            inverter_fault: feedback_valid && self.value(r.inverter_state) == inv_state::FAULT,
            command,
        };
        let out = self.ecu.step(&inp, self.cycle_s);
        self.last = Some(out);
        self.transmit(t_s, &out, bus);
        out
    }

    fn transmit(&mut self, t_s: f64, out: &EcuOutputs, bus: &mut impl Bus) {
        let r = self.roles;
        let mode = if out.state == crate::ecu::EcuState::SafeState {
            op_mode::OFF
        } else if out.state == crate::ecu::EcuState::Rearming {
            op_mode::FAULT_RESET
        } else if out.inverter_enable {
            op_mode::TORQUE_CONTROL
        } else {
            op_mode::STANDBY
        };
        let fields: [(Role, f64); 5] = [
            (r.torque_request, out.torque_request_nm),
            (r.inverter_mode, mode),
            (r.inverter_enable, f64::from(u8::from(out.inverter_enable))),
            (r.fuel_enable, f64::from(u8::from(out.fuel_enable))),
            (r.ignition_enable, f64::from(u8::from(out.fuel_enable))),
        ];
        while let Some(mi) = self.tx.due(t_s, self.tol_s) {
            for &(role, v) in &fields {
                if role.msg == mi {
                    let (v, clamped) = super::fit(&self.db, role, v);
                    self.stats.values_clamped += u64::from(clamped);
                    self.values[mi][role.sig] = v;
                }
            }
            if self
                .tx
                .build(mi, &self.values[mi], &mut self.frame)
                .is_err()
            {
                self.stats.send_errors += 1;
                continue;
            }
            match bus.send(&self.frame) {
                Ok(()) => self.stats.frames_sent += 1,
                Err(BusError::QueueFull) => self.stats.send_queue_full += 1,
                Err(_) => self.stats.send_errors += 1,
            }
        }
    }

    /// Whether the inverter feedback was usable in the last step.
    pub fn feedback_valid(&self) -> bool {
        self.feedback_valid
    }

    /// Sends the torque request in its safe form (zero torque, inverter mode off, disabled) now,
    /// outside the schedule: the process's last word when it stops.
    pub fn send_safe(&mut self, _t_s: f64, bus: &mut impl Bus) {
        let r = self.roles;
        let mi = r.torque_request.msg;
        self.values[mi][r.torque_request.sig] = 0.0;
        self.values[mi][r.inverter_mode.sig] = op_mode::OFF;
        self.values[mi][r.inverter_enable.sig] = 0.0;
        if self.tx.build(mi, &self.values[mi], &mut self.frame).is_ok() {
            match bus.send(&self.frame) {
                Ok(()) => self.stats.frames_sent += 1,
                Err(BusError::QueueFull) => self.stats.send_queue_full += 1,
                Err(_) => self.stats.send_errors += 1,
            }
        }
    }

    /// Report (allocates; off the cycle).
    pub fn report(&self) -> EcuNodeReport {
        EcuNodeReport {
            stats: self.stats,
            rx: self.mon.report(),
            unknown_ids: self.mon.unknown_ids,
            tx: self.tx.report(),
            safe_entries: self.ecu.safe_entries(),
            safe_reason: self.ecu.safe_reason(),
            first_implausible: self.first_implausible,
            held_cycles: self.ecu.held_cycles(),
        }
    }
}
