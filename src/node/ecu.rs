//! The ECU as a bus node: receive and judge the inverter's and the engine's status, run the ECU
//! with what is valid, send its requests at their DBC cycles.
//!
//! Feedback handling: the ECU gets `feedback_valid = false` whenever the inverter status message
//! is not usable (not yet qualified, or no accepted frame within the DBC timeout); it then
//! requests zero torque and does not advance its controller (see [`crate::ecu`]). Between a
//! rejected frame and the timeout it keeps using the last accepted values, never the rejected
//! ones.

use serde::{Deserialize, Serialize};

use super::arming::{
    ArmDecision, Arming, ArmingConfig, ArmingMode, ArmingReport, Envelope, EnvelopeConfig,
    EnvelopeCounts, PreView,
};
use super::cause::{self, intern, Cause, CauseReport};
use super::safety::{Implausible, InverterState, OpMode, SafetyConfig, SpeedPlausibility};
use super::{read, read_code, usable, Fields, Outbox, Resolved, RoleId, TxCounts};
use crate::bus::{Bus, BusStatus};
use crate::dbc::monitor::{MessageReport, Monitor, MonitorConfig, Verdict};
use crate::dbc::tx::TxReport;
use crate::dbc::Database;
use crate::ecu::hybrid::DriveInputs;
use crate::ecu::params::{EcuParams, TuningKind};
use crate::ecu::{Command, Ecu, EcuInputs, EcuOutputs, InverterReadiness, SafeReason};
use crate::plant::engine::EngineState;
use crate::rt::runner::{Event, EventKind, Flow, LoopExit, Node, Out, Sink};
use crate::trace::{EcuRow, TraceRecord};

/// Cycles of the disarm sequence on every way out by default (`envelope.disarm_cycles`): zero
/// torque, inverter mode Off, Enable 0.
pub const DISARM_CYCLES: u32 = 3;

/// The engine status's timeout where its message has none (not cyclic in the DBC).
const ENGINE_TIMEOUT_S: f64 = 0.1;

/// Counters of the ECU node.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct EcuNodeStats {
    /// I/O steps.
    pub io_steps: u64,
    /// Steps with invalid inverter feedback.
    pub feedback_invalid_steps: u64,
    /// Receive errors.
    pub recv_errors: u64,
    /// The transmit side.
    #[serde(flatten)]
    pub tx: TxCounts,
    /// Accepted speed frames that failed the plausibility checks.
    pub implausible: u64,
    /// Commands received (the bench-command role's message).
    pub commands: u64,
    /// Steps in which the inverter state was a code the binding does not know (feedback
    /// invalid).
    #[serde(default)]
    pub state_unmapped: u64,
}

/// Report of the node for JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    /// What took the feedback or the engine's status out of use at that entry: the message,
    /// why, its last frame's rejection (for `feedback-lost` and `engine-status-lost`).
    #[serde(default)]
    pub safe_cause: Option<CauseReport>,
    /// The first plausibility failure.
    pub first_implausible: Option<Implausible>,
    /// Cycles in which the last request was held for want of a fresh speed.
    pub held_cycles: u64,
    /// Cycles in which a start or drive waited for the inverter's torque control: standby until
    /// it reported ready, then the torque mode at 0 N m until it reported torque control.
    #[serde(default)]
    pub handshake_cycles: u64,
    /// Arming: mode, when, the preconditions.
    pub arming: ArmingReport,
    /// The envelope's clamps.
    pub envelope: EnvelopeCounts,
    /// Why the ECU disarmed itself, if it did.
    pub disarm_reason: Option<String>,
    /// The bus controller's error reports.
    pub bus_status: BusStatus,
}

/// The ECU node.
pub struct EcuNode {
    /// The controller.
    pub ecu: Ecu,
    db: Database,
    roles: Resolved,
    mon: Monitor,
    out: Outbox,
    /// The BSG speed read this cycle (traced).
    speed_read_rad_s: f64,
    /// The handshake as the trace shows it: the mode asked for in the last cycle (bench code,
    /// DBC value), the inverter state read (bench code; None: not usable or unmapped) and its
    /// DBC value (NaN before the first accepted frame).
    mode_sent: (u8, f64),
    inverter_state: (Option<u8>, f64),
    cycle_s: f64,
    last: Option<EcuOutputs>,
    feedback_valid: bool,
    /// The engine's status has been usable once.
    engine_seen: bool,
    /// The longest timeout of the engine roles' messages: a status never received is lost
    /// this long after the node's first cycle.
    engine_grace_s: f64,
    /// The node's first cycle.
    first_io_s: Option<f64>,
    plaus: SpeedPlausibility,
    first_implausible: Option<Implausible>,
    /// The cause of the last safe state's entry, where the reason has one.
    safe_cause: Option<Cause>,
    /// Every message's name, interned (events carry them without allocating).
    msg_names: Vec<&'static str>,
    arming: Arming,
    envelope: Envelope,
    margin: (f64, f64),
    bus_status: BusStatus,
    stop: Option<(LoopExit, &'static str)>,
    speed_limit_rpm: f64,
    /// Counters.
    pub stats: EcuNodeStats,
}

/// What the ECU node is built from.
#[derive(Debug, Clone)]
pub struct EcuNodeParams {
    /// The controller and the plant it assumes.
    pub ecu: EcuParams,
    /// Plausibility limits.
    pub safety: SafetyConfig,
    /// Receive monitor settings.
    pub monitor: MonitorConfig,
    /// Whether it must be armed (a physical interface) and whether the operator confirmed.
    pub arming: ArmingMode,
    /// The preconditions of arming.
    pub arming_cfg: ArmingConfig,
    /// The output envelope.
    pub envelope: EnvelopeConfig,
}

/// The ECU's parameters with the bus's timing: the speed report comes at the DBC cycle of the
/// message that carries the BSG speed (the vendor's, not the bench's), and the tuning is
/// designed and checked for that.
pub fn on_the_bus(p: &EcuParams, db: &Database, roles: &Resolved) -> EcuParams {
    let mut p = p.clone();
    if let Some(c) = roles
        .get(RoleId::BsgSpeed)
        .and_then(|b| db.messages[b.at.msg].cycle_s)
    {
        p.speed_report_period_s = c;
    }
    p
}

impl EcuNode {
    /// Builds the node with a tuning.
    pub fn new(
        p: &EcuNodeParams,
        db: &Database,
        roles: Resolved,
        kind: TuningKind,
        t0_s: f64,
    ) -> Result<Self, String> {
        let ecu = Ecu::new(&on_the_bus(&p.ecu, db, &roles), kind).map_err(|e| e.to_string())?;
        let margin = (
            ecu.tuning().stability_margin,
            p.ecu.ecu.min_stability_margin,
        );
        Ok(EcuNode {
            ecu,
            arming: Arming::new(p.arming, p.arming_cfg),
            envelope: Envelope::new(p.envelope, p.ecu.max_torque_nm),
            margin,
            bus_status: BusStatus::default(),
            stop: None,
            // What the ECU asks the inverter to keep to: the envelope's speed, else the ECU's
            // own plausibility limit.
            speed_limit_rpm: p
                .envelope
                .max_bsg_speed_rpm
                .unwrap_or(p.safety.ecu_max_speed_rpm),
            out: Outbox::new(db, &roles.ecu_tx(), t0_s, super::TX_TOL_S)?,
            mon: Monitor::new(db, p.monitor),
            speed_read_rad_s: f64::NAN,
            mode_sent: (OpMode::Off.code(), f64::NAN),
            inverter_state: (None, f64::NAN),
            db: db.clone(),
            roles,
            cycle_s: p.ecu.ecu.cycle_s,
            last: None,
            feedback_valid: false,
            engine_seen: false,
            first_io_s: None,
            engine_grace_s: [RoleId::CrankSpeed, RoleId::EngineState]
                .iter()
                .filter_map(|&r| roles.get(r))
                .map(|b| db.messages[b.at.msg].timeout_s.unwrap_or(ENGINE_TIMEOUT_S))
                .fold(0.0, f64::max),
            plaus: SpeedPlausibility::new(p.safety),
            first_implausible: None,
            safe_cause: None,
            msg_names: db.messages.iter().map(|m| intern(&m.name)).collect(),
            stats: EcuNodeStats::default(),
        })
    }

    /// One ECU cycle at `t_s`: receive, compute, send what is due.
    pub fn io(&mut self, t_s: f64, bus: &mut dyn Bus, events: &mut dyn Sink<Event>) -> EcuOutputs {
        use RoleId as R;
        self.stats.io_steps += 1;
        // Borrowed, not copied: the table is a few kilobytes.
        let roles = &self.roles;
        let speed_msg = roles.get(R::BsgSpeed).map_or(usize::MAX, |b| b.at.msg);
        let command_msg = roles.get(R::BenchCommand).map(|b| b.at.msg);
        let accepted_before = self.mon.counts(speed_msg).accepted;
        let mut command = None;
        let mut implausible = None;
        let (plaus, mut commands) = (&mut self.plaus, 0);
        let held_torque = self.last.map_or(0.0, |o| o.torque_request_nm);
        self.stats.recv_errors += super::drain(bus, &mut self.mon, t_s, |mon, v, mi| {
            if v != Verdict::Accepted {
                return;
            }
            if mi == Some(speed_msg) {
                let speed = read(mon, roles, R::BsgSpeed).unwrap_or(f64::NAN);
                // Without an actual-torque signal, the torque the ECU asks for stands in.
                let torque = read(mon, roles, R::BsgTorque).unwrap_or(held_torque);
                if let Some(why) = plaus.check(t_s, speed, torque) {
                    implausible = Some(why);
                }
            }
            if mi.is_some() && mi == command_msg {
                command = read_code(mon, roles, R::BenchCommand)
                    .and_then(|c| Command::from_code(f64::from(c)));
                commands += 1;
            }
        });
        self.stats.commands += commands;
        if let Some(why) = implausible {
            self.stats.implausible += 1;
            self.first_implausible.get_or_insert(why);
        }
        // A second sender of the inverter's status (`second_sender = "fault"`): told once.
        let status = [R::BsgSpeed, R::InverterState];
        let intrusion = super::take_intrusion(&mut self.mon, roles, &status);
        let mon = &self.mon;
        let feedback_fresh = mon.counts(speed_msg).accepted > accepted_before;
        // A state code the binding does not know is no valid feedback.
        let inv_state = read_code(mon, roles, R::InverterState).and_then(InverterState::from_code);
        if usable(mon, roles, R::InverterState, t_s, true)
            && roles.get(R::InverterState).is_some()
            && inv_state.is_none()
        {
            self.stats.state_unmapped += 1;
        }
        let feedback_valid = usable(mon, roles, R::BsgSpeed, t_s, false)
            && usable(mon, roles, R::InverterState, t_s, false)
            && inv_state.is_some();
        let engine_valid = usable(mon, roles, R::CrankSpeed, t_s, false)
            && usable(mon, roles, R::EngineState, t_s, false);
        // Lost: timed out once seen, or never usable one timeout after the start (a status
        // that never comes is no reason to crank blind).
        let engine_status = usable(mon, roles, R::CrankSpeed, t_s, true)
            && usable(mon, roles, R::EngineState, t_s, true);
        self.engine_seen |= engine_status;
        let since_start_s = t_s - *self.first_io_s.get_or_insert(t_s);
        let engine_status_lost =
            !engine_status && (self.engine_seen || since_start_s >= self.engine_grace_s);
        self.feedback_valid = feedback_valid;
        if !feedback_valid {
            self.stats.feedback_invalid_steps += 1;
        }
        let rpm = |r| crate::rpm_to_rad_s(read(mon, roles, r).unwrap_or(0.0));
        self.speed_read_rad_s = rpm(R::BsgSpeed);
        self.inverter_state = (
            inv_state
                .filter(|_| usable(mon, roles, R::InverterState, t_s, false))
                .map(InverterState::code),
            roles
                .get(R::InverterState)
                .filter(|b| mon.counts(b.at.msg).accepted > 0)
                .map_or(f64::NAN, |b| mon.values(b.at.msg)[b.at.sig]),
        );
        let inp = EcuInputs {
            bsg_speed_rad_s: self.speed_read_rad_s,
            crank_speed_rad_s: rpm(R::CrankSpeed),
            engine_running: engine_valid
                && read_code(mon, roles, R::EngineState) == Some(EngineState::Running.code()),
            feedback_valid,
            feedback_fresh,
            feedback_plausible: implausible.is_none(),
            inverter_fault: feedback_valid && inv_state == Some(InverterState::Fault),
            intrusion,
            command,
            drive: Some(self.drive_inputs(t_s)),
            // The inverter's derating, as last accepted.
            torque_available_nm: read(mon, roles, R::TorqueAvailable),
            engine_status_lost,
            // Torque only in torque control, or while the inverter enters it (a vendor's may
            // sit in init for a while, or need a standby request first); no state reported:
            // no wait.
            inverter: if roles.get(R::InverterState).is_none() {
                InverterReadiness::Torque
            } else if !feedback_valid {
                InverterReadiness::NotReady
            } else {
                match inv_state {
                    Some(InverterState::TorqueControl) => InverterReadiness::Torque,
                    Some(InverterState::Ready) => InverterReadiness::Ready,
                    Some(InverterState::Disabled) => InverterReadiness::Disabled,
                    _ => InverterReadiness::NotReady,
                }
            },
        };
        // A controller that went bus-off: disarm (the runner then sends the disarm sequence,
        // which reaches the inverter once the controller has restarted).
        let status = bus.status();
        let bus_off = status.bus_off > self.bus_status.bus_off;
        self.bus_status = status;
        let pre = PreView {
            status_fresh: feedback_fresh,
            status_valid: roles
                .get(R::InverterState)
                .is_some_and(|b| self.mon.valid(b.at.msg, t_s))
                && self.mon.valid(speed_msg, t_s),
            state: inv_state,
            faults: read(&self.mon, roles, R::InverterFaults),
            dc_voltage_v: read(&self.mon, roles, R::DcVoltage),
            margin: self.margin,
            engine_status_valid: engine_status,
        };
        if bus_off {
            self.stop_with(events, t_s, "bus-off");
        }
        match self.arming.step(t_s, &pre) {
            ArmDecision::Armed => {}
            ArmDecision::Arm => {
                events.push(Event {
                    t_s,
                    node: "ecu",
                    kind: EventKind::Safety {
                        action: "armed",
                        reason: "preconditions held",
                    },
                });
            }
            decision => {
                if decision == ArmDecision::Refuse {
                    for p in self.arming.preconditions().iter().filter(|p| !p.ok) {
                        events.push(Event {
                            t_s,
                            node: "ecu",
                            kind: EventKind::Note {
                                what: p.name,
                                value: p.value,
                            },
                        });
                    }
                    self.stop_with(events, t_s, "preconditions-not-met");
                }
                // Not armed: the disarmed request only; the controller does not run.
                let out = EcuOutputs {
                    torque_request_nm: 0.0,
                    inverter_enable: false,
                    fuel_enable: false,
                    engine_torque_request_nm: 0.0,
                    speed_ref_rad_s: 0.0,
                    saturated: false,
                    state: crate::ecu::EcuState::SafeState,
                };
                self.transmit(t_s, &out, bus);
                return EcuOutputs {
                    state: self.ecu.state(),
                    ..out
                };
            }
        }
        let (before, was) = (self.ecu.safe_entries(), self.ecu.state());
        let mut out = self.ecu.step(&inp, self.cycle_s);
        // The envelope, after the controller.
        let torque_on = out.inverter_enable;
        match self.envelope.apply(
            out.torque_request_nm,
            crate::rad_s_to_rpm(inp.bsg_speed_rad_s),
            torque_on,
            self.cycle_s,
        ) {
            Ok(t) => out.torque_request_nm = t,
            Err(why) => {
                out.torque_request_nm = 0.0;
                self.stop_with(events, t_s, why);
            }
        }
        if self.ecu.safe_entries() > before {
            let reason = self.ecu.safe_reason();
            events.push(Event {
                t_s,
                node: "ecu",
                kind: EventKind::Safety {
                    action: "safe-state",
                    reason: reason.map_or("?", |r| r.name()),
                },
            });
            // Which message, and why: what the counts alone leave to be worked out.
            let (mon, roles) = (&self.mon, &self.roles);
            self.safe_cause = match reason {
                Some(SafeReason::FeedbackLost) => cause::find(
                    mon,
                    roles,
                    &[R::BsgSpeed, R::InverterState],
                    Some((R::InverterState, inv_state.is_some())),
                    t_s,
                ),
                Some(SafeReason::EngineStatusLost) => {
                    cause::find(mon, roles, &[R::CrankSpeed, R::EngineState], None, t_s)
                }
                Some(SafeReason::InverterFault) => cause::inverter_fault(mon, roles),
                _ => None,
            };
            if let Some(c) = &self.safe_cause {
                events.push(Event {
                    t_s,
                    node: "ecu",
                    kind: c.event(&self.msg_names),
                });
            }
        }
        // A start asked for and not taken: said why (it was dropped silently before).
        let now = self.ecu.state();
        if inp.command == Some(Command::StartEngine)
            && now != crate::ecu::EcuState::Cranking
            && matches!(
                was,
                crate::ecu::EcuState::Standby
                    | crate::ecu::EcuState::SafeState
                    | crate::ecu::EcuState::StartFailed
                    | crate::ecu::EcuState::Rearming
            )
        {
            use crate::ecu::EcuState as S;
            let reason = if inp.inverter_fault {
                "the inverter reports its fault: re-arm first (BENCH_Control Command 2)"
            } else if matches!(was, S::SafeState | S::StartFailed) {
                "the ECU is stopped: re-arm first (BENCH_Control Command 2)"
            } else if was == S::Rearming {
                "the ECU is re-arming: start once it is back in standby"
            } else if !inp.feedback_valid {
                "the inverter's status is not usable"
            } else if inp.engine_status_lost {
                "the engine's status is lost"
            } else {
                "a safety check does not hold (see the report)"
            };
            events.push(Event {
                t_s,
                node: "ecu",
                kind: EventKind::Safety {
                    action: "start-refused",
                    reason,
                },
            });
        }
        // A failed start ends the run's purpose with its own reaction (torque 0, fuel off):
        // warned, as a safe state is.
        if now == crate::ecu::EcuState::StartFailed && was != now {
            events.push(Event {
                t_s,
                node: "ecu",
                kind: EventKind::Safety {
                    action: "start-failed",
                    reason: "the engine start failed: the crank did not reach the engine running within ecu.start.timeout_s",
                },
            });
        }
        self.last = Some(out);
        self.transmit(t_s, &out, bus);
        out
    }

    /// Pedal, vehicle and battery as received (usable only when every message is, and every
    /// role is bound).
    fn drive_inputs(&self, t_s: f64) -> DriveInputs {
        use RoleId as R;
        let (mon, r) = (&self.mon, &self.roles);
        let v = |role| read(mon, r, role).unwrap_or(0.0);
        let ok = |role| usable(mon, r, role, t_s, false);
        DriveInputs {
            pedal: v(R::AccelPedal) / 100.0,
            brake: v(R::BrakePedal) >= 0.5,
            speed_kmh: v(R::VehicleSpeed),
            clutch: v(R::ClutchState) as u8,
            soc: v(R::BatterySoc) / 100.0,
            engine_torque_nm: v(R::EngineTorque),
            valid: ok(R::AccelPedal)
                && ok(R::BrakePedal)
                && ok(R::VehicleSpeed)
                && ok(R::EngineTorque)
                && ok(R::ClutchState)
                && ok(R::BatterySoc),
        }
    }

    fn transmit(&mut self, t_s: f64, out: &EcuOutputs, bus: &mut dyn Bus) {
        use RoleId as R;
        let r = &self.roles;
        let mode = if out.state == crate::ecu::EcuState::SafeState {
            OpMode::Off
        } else if out.state == crate::ecu::EcuState::Rearming {
            OpMode::FaultReset
        } else if out.inverter_enable {
            OpMode::Torque
        } else {
            OpMode::Standby
        };
        let on = |b: bool| f64::from(u8::from(b));
        let (f, db) = (&mut self.out, &self.db);
        f.begin(t_s);
        f.value(db, r, R::EngineTorqueRequest, out.engine_torque_request_nm);
        f.value(db, r, R::TorqueRequest, out.torque_request_nm);
        // Every mode has a DBC code (checked when the map was resolved).
        f.code(db, r, R::InverterMode, mode.code());
        self.mode_sent = (
            mode.code(),
            r.get(R::InverterMode)
                .and_then(|b| b.encode_code(mode.code()))
                .unwrap_or(f64::NAN),
        );
        f.value(db, r, R::InverterEnable, on(out.inverter_enable));
        f.value(db, r, R::SpeedLimit, self.speed_limit_rpm);
        f.value(db, r, R::FuelEnable, on(out.fuel_enable));
        f.value(db, r, R::IgnitionEnable, on(out.fuel_enable));
        f.send_due(t_s, bus);
        self.stats.tx = self.out.counts;
    }

    fn stop_with(&mut self, events: &mut dyn Sink<Event>, t_s: f64, why: &'static str) {
        if self.stop.is_none() {
            self.stop = Some((LoopExit::Disarmed, why));
            events.push(Event {
                t_s,
                node: "ecu",
                kind: EventKind::Safety {
                    action: "disarm",
                    reason: why,
                },
            });
        }
    }

    /// Whether torque may be commanded (armed, or no arming needed).
    pub fn armed(&self) -> bool {
        self.arming.armed()
    }

    /// Whether the inverter feedback was usable in the last step.
    pub fn feedback_valid(&self) -> bool {
        self.feedback_valid
    }

    /// Sends the inverter's request in its safe form (zero torque, mode Off, Enable 0) now,
    /// outside the schedule, in every message that carries one of those roles: the disarm frame.
    pub fn send_safe(&mut self, t_s: f64, bus: &mut dyn Bus) {
        use RoleId as R;
        let r = &self.roles;
        let mut f = Fields::<4>::default();
        f.value(r, R::TorqueRequest, 0.0);
        f.code(r, R::InverterMode, OpMode::Off.code());
        f.value(r, R::InverterEnable, 0.0);
        let mut msgs = [usize::MAX; 3];
        for (k, role) in [R::TorqueRequest, R::InverterMode, R::InverterEnable]
            .into_iter()
            .enumerate()
        {
            if let Some(b) = r.get(role) {
                if !msgs[..k].contains(&b.at.msg) {
                    msgs[k] = b.at.msg;
                }
            }
        }
        for &m in msgs.iter().filter(|&&m| m != usize::MAX) {
            self.out.send_now(m, t_s, f.as_slice(), bus);
        }
        self.stats.tx = self.out.counts;
    }

    /// The node's receive monitor (offline campaigns read its verdict log).
    pub fn monitor_mut(&mut self) -> &mut crate::dbc::monitor::Monitor {
        &mut self.mon
    }

    /// Report (allocates; off the cycle).
    pub fn report(&self) -> EcuNodeReport {
        EcuNodeReport {
            stats: self.stats,
            rx: self.mon.report(),
            unknown_ids: self.mon.unknown_ids,
            tx: self.out.report(),
            safe_entries: self.ecu.safe_entries(),
            safe_reason: self.ecu.safe_reason(),
            safe_cause: self.safe_cause.map(|c| c.report(&self.db)),
            first_implausible: self.first_implausible,
            held_cycles: self.ecu.held_cycles(),
            handshake_cycles: self.ecu.handshake_cycles(),
            arming: self.arming.report(),
            envelope: self.envelope.counts,
            disarm_reason: self.stop.map(|(_, why)| why.to_string()),
            bus_status: self.bus_status,
        }
    }
}

impl Node for EcuNode {
    fn name(&self) -> &'static str {
        "ecu"
    }

    fn state_names(&self) -> &'static [&'static str] {
        &crate::ecu::EcuState::NAMES
    }

    fn state(&self) -> usize {
        usize::from(self.ecu.state().code())
    }

    fn cycle(&mut self, t_s: f64, bus: &mut dyn Bus, out: &mut Out) -> Flow {
        let o = self.io(t_s, bus, out.events);
        out.trace.push(TraceRecord::Ecu(EcuRow {
            t_s,
            speed_ref_rad_s: o.speed_ref_rad_s,
            torque_request_nm: o.torque_request_nm,
            state: o.state,
            saturated: o.saturated,
            feedback_valid: self.feedback_valid,
            bsg_speed_rad_s: self.speed_read_rad_s,
            excitation_nm: self.ecu.excitation_nm(),
            mode_sent: Some(self.mode_sent.0),
            mode_sent_dbc: self.mode_sent.1,
            inverter_state: self.inverter_state.0,
            inverter_state_dbc: self.inverter_state.1,
        }));
        match self.stop {
            Some((exit, _)) => Flow::Stop(exit),
            None => Flow::Continue,
        }
    }

    /// The disarm sequence: `envelope.disarm_cycles` safe torque requests on the ECU's grid,
    /// then silence (the inverter's own timeout takes over).
    fn deactivate(&mut self, t_s: f64, k: u32, bus: &mut dyn Bus, _out: &mut Out) -> bool {
        let n = self.envelope.disarm_cycles();
        if n == 0 {
            return false;
        }
        self.send_safe(t_s, bus);
        k + 1 < n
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
