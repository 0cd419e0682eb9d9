//! Safety behaviour: the inverter's state machine and the ECU's plausibility checks, pure and
//! time-passed-in like the models.
//!
//! Inverter (what the plant does, and what a real inverter on the bench is expected to do):
//!
//! | state | entry | exit | torque |
//! |---|---|---|---|
//! | `init` (0) | power-up | first I/O step → `disabled` | 0 |
//! | `disabled` (1) | no usable request (never had one, or it lapsed while not in torque control) | usable request → `ready` | 0 |
//! | `ready` (2) | usable request, not (TorqueControl and Enable) | TorqueControl and Enable → `torque-control` | 0 |
//! | `torque-control` (3) | usable request with mode TorqueControl and Enable | request not usable (timeout, or invalid past the timeout) → `fault`; mode/enable off → `ready` | the request, within M_max and P_max |
//! | `fault` (4, latched) | request lost in torque control; BSG overspeed; implausible request step | re-enable sequence only: `reset_frames` consecutive usable requests with mode FaultReset and Enable 0 → `ready` | 0, power stage blocked at entry |
//!
//! Fault bits in the status: bit 0 request timeout, bit 1 last request frame rejected, bit 2
//! overspeed, bit 3 implausible request. Bits 0 and 1 show the present condition; a latched fault
//! keeps its cause's bit until the re-enable sequence.
//!
//! ECU feedback plausibility ([`SpeedPlausibility`]): the BSG speed is implausible if beyond
//! `ecu_max_speed_rpm`, if it runs backwards faster than `ecu_max_reverse_rpm` (a P0 BSG is
//! belted to the crank, and an engine turns backwards only when it rocks back at a stop; a
//! machine driven backwards is a sign or mapping error), if it changes faster than `ecu_max_accel_rpm_s` between two frames, or if
//! it is exactly stuck for `stuck_frames` frames while the inverter reports at least
//! `stuck_min_torque_nm` of torque (a live, loaded rotor's speed always moves).

use serde::{Deserialize, Serialize};

/// `[safety]` limits (defaults documented in config/README.md).
#[derive(Debug, Clone, Copy, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Inverter: BSG overspeed fault above this.
    pub inverter_max_speed_rpm: f64,
    /// Inverter: a torque request changing by more than this between two I/O steps is implausible.
    pub max_request_step_nm: f64,
    /// Inverter: consecutive FaultReset requests that clear a latched fault.
    pub reset_frames: u32,
    /// ECU: the reported BSG speed is implausible beyond this.
    pub ecu_max_speed_rpm: f64,
    /// ECU: ... or below minus this (turning backwards).
    pub ecu_max_reverse_rpm: f64,
    /// ECU: ... or changing faster than this.
    pub ecu_max_accel_rpm_s: f64,
    /// ECU: ... or exactly the same for this many frames under torque.
    pub stuck_frames: u32,
    /// ECU: torque (reported by the inverter) above which a stuck speed is implausible.
    pub stuck_min_torque_nm: f64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig {
            inverter_max_speed_rpm: 18_000.0,
            max_request_step_nm: 150.0,
            reset_frames: 3,
            ecu_max_speed_rpm: 20_000.0,
            // The start/stop cycle's engine rocks back to -679 rpm at the BSG when it stops
            // (-285 rpm at the crank); twice that and more is no engine's rock-back.
            ecu_max_reverse_rpm: 1500.0,
            // 75 N m on the BSG alone (0.003 kg m²) is 2.4e5 rpm/s; twice that is not physics.
            ecu_max_accel_rpm_s: 500_000.0,
            stuck_frames: 20,
            stuck_min_torque_nm: 5.0,
        }
    }
}

/// Inverter states (the bench's codes, as in `bsg_p0.dbc`'s `InvState`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InverterState {
    /// Starting up.
    #[default]
    Init,
    /// No usable request.
    Disabled,
    /// Usable request, no torque enabled.
    Ready,
    /// Applying torque.
    TorqueControl,
    /// Latched fault.
    Fault,
}

impl InverterState {
    /// Every state, in code order.
    pub const ALL: [InverterState; 5] = [
        InverterState::Init,
        InverterState::Disabled,
        InverterState::Ready,
        InverterState::TorqueControl,
        InverterState::Fault,
    ];
    /// Names, in code order.
    pub const NAMES: [&'static str; 5] = ["init", "disabled", "ready", "torque-control", "fault"];

    /// The bench's code.
    pub fn code(self) -> u8 {
        self as u8
    }
    /// From the bench's code.
    pub fn from_code(c: u8) -> Option<Self> {
        Self::ALL.get(usize::from(c)).copied()
    }
    /// Name in reports, logs and value maps.
    pub fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }
    /// From its name.
    pub fn from_name(n: &str) -> Option<Self> {
        Self::ALL.iter().copied().find(|s| s.name() == n)
    }
}

/// Inverter operating modes the ECU requests (the bench's codes, as in `bsg_p0.dbc`'s `OpMode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OpMode {
    /// Power stage off.
    #[default]
    Off,
    /// Ready, no torque.
    Standby,
    /// Follow the torque request.
    Torque,
    /// Clear a latched fault (re-enable sequence).
    FaultReset,
}

impl OpMode {
    /// Every mode, in code order.
    pub const ALL: [OpMode; 4] = [
        OpMode::Off,
        OpMode::Standby,
        OpMode::Torque,
        OpMode::FaultReset,
    ];
    /// The bench's code.
    pub fn code(self) -> u8 {
        self as u8
    }
    /// From the bench's code.
    pub fn from_code(c: u8) -> Option<Self> {
        Self::ALL.get(usize::from(c)).copied()
    }
    /// Name in reports and value maps.
    pub fn name(self) -> &'static str {
        match self {
            OpMode::Off => "off",
            OpMode::Standby => "standby",
            OpMode::Torque => "torque",
            OpMode::FaultReset => "fault-reset",
        }
    }
    /// From its name.
    pub fn from_name(n: &str) -> Option<Self> {
        Self::ALL.iter().copied().find(|s| s.name() == n)
    }
}

/// Fault bit values.
pub mod bit {
    /// Request timed out.
    pub const TIMEOUT: u8 = 1;
    /// Last request frame rejected.
    pub const INVALID: u8 = 2;
    /// BSG overspeed.
    pub const OVERSPEED: u8 = 4;
    /// Implausible request.
    pub const PLAUSIBILITY: u8 = 8;
    /// A second sender of the request (an intrusion; `bus.monitor.second_sender = "fault"`):
    /// the DBC's bit 7, "internal" (bits 4-6 are the power stage's own, which the plant has not).
    pub const INTRUSION: u8 = 128;
}

/// What the inverter saw in one I/O step.
#[derive(Debug, Clone, Copy)]
pub struct InverterView {
    /// The request message is usable.
    pub usable: bool,
    /// It timed out (no accepted frame within the timeout).
    pub timed_out: bool,
    /// Its last frame was rejected.
    pub last_rejected: bool,
    /// Requested mode (None: a code that is no mode).
    pub mode: Option<OpMode>,
    /// Enable flag.
    pub enable: bool,
    /// Requested torque.
    pub torque_nm: f64,
    /// BSG speed.
    pub speed_rpm: f64,
    /// A second sender of the request was detected this step (the reaction: a latched fault).
    pub intrusion: bool,
}

/// The inverter's decision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InverterAction {
    /// State after the step.
    pub state: InverterState,
    /// Torque to apply (0 unless in torque control).
    pub torque_nm: f64,
    /// Block the power stage now (entering the fault state).
    pub block: bool,
    /// Fault bits to report.
    pub fault_bits: u8,
}

/// The inverter state machine.
#[derive(Debug, Clone)]
pub struct InverterSm {
    cfg: SafetyConfig,
    state: InverterState,
    latched: u8,
    resets: u32,
    last_torque_nm: Option<f64>,
    /// Times the fault state was entered.
    pub faults: u64,
}

impl InverterSm {
    /// A state machine in `init`.
    pub fn new(cfg: SafetyConfig) -> Self {
        InverterSm {
            cfg,
            state: InverterState::Init,
            latched: 0,
            resets: 0,
            last_torque_nm: None,
            faults: 0,
        }
    }

    /// Current state.
    pub fn state(&self) -> InverterState {
        self.state
    }

    /// One I/O step.
    pub fn step(&mut self, v: &InverterView) -> InverterAction {
        let now_bits =
            (u8::from(v.timed_out) * bit::TIMEOUT) | (u8::from(v.last_rejected) * bit::INVALID);
        let mut block = false;
        let torque_mode = v.mode == Some(OpMode::Torque) && v.enable;
        let step_ok = match self.last_torque_nm {
            Some(last) if v.usable && torque_mode => {
                (v.torque_nm - last).abs() <= self.cfg.max_request_step_nm
            }
            _ => true,
        };
        let mut fault = |this: &mut Self, cause: u8| {
            if this.state != InverterState::Fault {
                this.faults += 1;
                block = true;
            }
            this.state = InverterState::Fault;
            this.latched |= cause;
            this.resets = 0;
        };
        if v.speed_rpm.abs() > self.cfg.inverter_max_speed_rpm {
            fault(self, bit::OVERSPEED);
        }
        if v.intrusion {
            fault(self, bit::INTRUSION);
        }
        match self.state {
            InverterState::Fault => {
                if v.usable && v.mode == Some(OpMode::FaultReset) && !v.enable {
                    self.resets += 1;
                    if self.resets >= self.cfg.reset_frames {
                        self.state = InverterState::Ready;
                        self.latched = 0;
                        self.resets = 0;
                    }
                } else {
                    self.resets = 0;
                }
            }
            InverterState::TorqueControl if !v.usable => fault(
                self,
                if v.timed_out {
                    bit::TIMEOUT
                } else {
                    bit::INVALID
                },
            ),
            _ if v.usable && torque_mode && !step_ok => fault(self, bit::PLAUSIBILITY),
            _ if !v.usable => self.state = InverterState::Disabled,
            _ if torque_mode => self.state = InverterState::TorqueControl,
            _ => self.state = InverterState::Ready,
        }
        let torque_nm = if self.state == InverterState::TorqueControl {
            v.torque_nm
        } else {
            0.0
        };
        self.last_torque_nm = (self.state == InverterState::TorqueControl)
            .then_some(v.torque_nm)
            .or(Some(0.0));
        InverterAction {
            state: self.state,
            torque_nm,
            block,
            fault_bits: now_bits | self.latched,
        }
    }
}

/// Why the ECU found its speed feedback implausible.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Implausible {
    /// Beyond the speed limit.
    Overspeed,
    /// Turning backwards faster than an engine rocks back.
    Reverse,
    /// Changing faster than physics allows.
    Jump,
    /// Exactly stuck under torque.
    Stuck,
}

impl Implausible {
    /// What it means, naming the limit's key, for a report.
    pub fn describe(self) -> &'static str {
        match self {
            Implausible::Overspeed => "overspeed: beyond safety.ecu_max_speed_rpm",
            Implausible::Reverse => "reverse: turning backwards beyond safety.ecu_max_reverse_rpm",
            Implausible::Jump => "jump: changing faster than safety.ecu_max_accel_rpm_s",
            Implausible::Stuck => {
                "stuck: the same value for safety.stuck_frames frames under at least \
                 safety.stuck_min_torque_nm: a frozen speed report, or a rotor that does not turn \
                 (its torque, derated perhaps, below what breaks it away)"
            }
        }
    }
}

/// The ECU's plausibility check of the BSG speed, fed one accepted frame at a time.
#[derive(Debug, Clone)]
pub struct SpeedPlausibility {
    cfg: SafetyConfig,
    last: Option<(f64, f64)>,
    same: u32,
}

impl SpeedPlausibility {
    /// A fresh check.
    pub fn new(cfg: SafetyConfig) -> Self {
        SpeedPlausibility {
            cfg,
            last: None,
            same: 0,
        }
    }

    /// Checks a new speed value received at `t_s` with the torque the inverter reports.
    pub fn check(&mut self, t_s: f64, speed_rpm: f64, torque_nm: f64) -> Option<Implausible> {
        if speed_rpm.abs() > self.cfg.ecu_max_speed_rpm {
            return Some(Implausible::Overspeed);
        }
        if speed_rpm < -self.cfg.ecu_max_reverse_rpm {
            return Some(Implausible::Reverse);
        }
        let mut verdict = None;
        if let Some((t0, s0)) = self.last {
            let dt = t_s - t0;
            if dt > 0.0 && (speed_rpm - s0).abs() / dt > self.cfg.ecu_max_accel_rpm_s {
                verdict = Some(Implausible::Jump);
            }
            if speed_rpm == s0 && torque_nm.abs() >= self.cfg.stuck_min_torque_nm {
                self.same += 1;
                if self.same >= self.cfg.stuck_frames {
                    verdict = verdict.or(Some(Implausible::Stuck));
                }
            } else {
                self.same = 0;
            }
        }
        self.last = Some((t_s, speed_rpm));
        verdict
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(usable: bool, mode: OpMode, enable: bool, torque: f64) -> InverterView {
        InverterView {
            usable,
            timed_out: !usable,
            last_rejected: false,
            mode: Some(mode),
            enable,
            torque_nm: torque,
            intrusion: false,
            speed_rpm: 100.0,
        }
    }

    #[test]
    fn fault_latches_until_the_re_enable_sequence() {
        let mut sm = InverterSm::new(SafetyConfig::default());
        assert_eq!(
            sm.step(&view(false, OpMode::Off, false, 0.0)).state,
            InverterState::Disabled
        );
        assert_eq!(
            sm.step(&view(true, OpMode::Standby, false, 0.0)).state,
            InverterState::Ready
        );
        let a = sm.step(&view(true, OpMode::Torque, true, 20.0));
        assert_eq!((a.state, a.torque_nm), (InverterState::TorqueControl, 20.0));
        // Request lost: fault, blocked once, torque zero.
        let a = sm.step(&view(false, OpMode::Torque, true, 20.0));
        assert_eq!(
            (a.state, a.torque_nm, a.block, a.fault_bits & bit::TIMEOUT),
            (InverterState::Fault, 0.0, true, bit::TIMEOUT)
        );
        // Requests come back: still faulted, never by itself.
        for _ in 0..10 {
            let a = sm.step(&view(true, OpMode::Torque, true, 20.0));
            assert_eq!(
                (a.state, a.torque_nm, a.block),
                (InverterState::Fault, 0.0, false)
            );
        }
        // FaultReset with Enable set does not count; two resets then an interruption restart it.
        sm.step(&view(true, OpMode::FaultReset, true, 0.0));
        sm.step(&view(true, OpMode::FaultReset, false, 0.0));
        sm.step(&view(true, OpMode::FaultReset, false, 0.0));
        assert_eq!(
            sm.step(&view(true, OpMode::Standby, false, 0.0)).state,
            InverterState::Fault
        );
        for _ in 0..2 {
            assert_eq!(
                sm.step(&view(true, OpMode::FaultReset, false, 0.0)).state,
                InverterState::Fault
            );
        }
        let a = sm.step(&view(true, OpMode::FaultReset, false, 0.0));
        assert_eq!((a.state, a.fault_bits), (InverterState::Ready, 0));
        assert_eq!(
            sm.step(&view(true, OpMode::Torque, true, 5.0)).state,
            InverterState::TorqueControl
        );
        assert_eq!(sm.faults, 1);
    }

    #[test]
    fn overspeed_and_implausible_steps_fault() {
        let mut sm = InverterSm::new(SafetyConfig {
            max_request_step_nm: 30.0,
            ..Default::default()
        });
        sm.step(&view(true, OpMode::Torque, true, 10.0));
        let a = sm.step(&view(true, OpMode::Torque, true, 50.0));
        assert_eq!(
            (a.state, a.fault_bits & bit::PLAUSIBILITY),
            (InverterState::Fault, bit::PLAUSIBILITY)
        );
        let mut sm = InverterSm::new(SafetyConfig::default());
        let mut v = view(true, OpMode::Torque, true, 10.0);
        v.speed_rpm = 19_000.0;
        assert_eq!(sm.step(&v).fault_bits & bit::OVERSPEED, bit::OVERSPEED);
    }

    /// A second sender of the request: a latched fault from any state, the power stage blocked,
    /// cleared only by the re-enable sequence.
    #[test]
    fn an_intrusion_latches_a_fault() {
        let mut sm = InverterSm::new(SafetyConfig::default());
        sm.step(&view(true, OpMode::Torque, true, 10.0));
        let mut v = view(true, OpMode::Torque, true, 60.0);
        v.intrusion = true;
        let a = sm.step(&v);
        assert_eq!(
            (a.state, a.torque_nm, a.block, a.fault_bits & bit::INTRUSION),
            (InverterState::Fault, 0.0, true, bit::INTRUSION)
        );
        let a = sm.step(&view(true, OpMode::Torque, true, 60.0));
        assert_eq!((a.state, a.torque_nm), (InverterState::Fault, 0.0));
        for _ in 0..3 {
            sm.step(&view(true, OpMode::FaultReset, false, 0.0));
        }
        assert_eq!(sm.state(), InverterState::Ready);
    }

    #[test]
    fn speed_plausibility() {
        let mut p = SpeedPlausibility::new(SafetyConfig::default());
        assert_eq!(p.check(0.0, 100.0, 20.0), None);
        assert_eq!(p.check(0.001, 110.0, 20.0), None);
        assert_eq!(p.check(0.002, 2000.0, 20.0), Some(Implausible::Jump));
        assert_eq!(p.check(0.003, 25_000.0, 20.0), Some(Implausible::Overspeed));
        let mut p = SpeedPlausibility::new(SafetyConfig::default());
        let mut got = None;
        for k in 0..25 {
            got = got.or(p.check(k as f64 * 1e-3, 500.0, 20.0));
        }
        assert_eq!(got, Some(Implausible::Stuck));
        // At rest without torque the same value is normal.
        let mut p = SpeedPlausibility::new(SafetyConfig::default());
        assert!((0..100).all(|k| p.check(k as f64 * 1e-3, 0.0, 0.0).is_none()));
        // Backwards: an engine's rock-back at a stop is plausible, a machine driven backwards
        // (a flipped torque or speed sign) is not, ramping down at 30 000 rpm/s.
        let mut p = SpeedPlausibility::new(SafetyConfig::default());
        let first = (0..100)
            .map(|k| (k, p.check(k as f64 * 1e-3, -30.0 * k as f64, 40.0)))
            .find(|(_, v)| v.is_some());
        assert_eq!(
            first,
            Some((51, Some(Implausible::Reverse))),
            "past -1500 rpm"
        );
        let mut p = SpeedPlausibility::new(SafetyConfig::default());
        assert!((0..24).all(|k| p.check(k as f64 * 1e-3, -30.0 * k as f64, 0.0).is_none()));
    }
}
