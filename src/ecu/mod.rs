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
//! | `standby` | power-up; re-arm done; Stop command | first: t ≥ `ecu.start.begin_s`; later: StartEngine command → `cranking`; neither before the inverter status is usable nor while it reports its fault | torque 0, inverter standby, fuel off |
//! | `cranking` | start | `release_s − begin_s` after the start with the engine running → `running`; `timeout_s − begin_s` after it → `start-failed` | speed control to `crank_speed_rpm` (crank side), inverter on, fuel on; before the feedback is usable torque 0; without a fresh accepted speed this cycle the last request is held and the controller not advanced |
//! | `running` | engine took over | — | speed control released: torque 0 (the paper's step), or the `[ecu.release]` hand-over (ramp, friction compensation, idle damping: [`release`]); inverter on, fuel on |
//! | `start-failed` | no run by the timeout | StartEngine → `cranking` is not offered: Stop, then StartEngine | torque 0, inverter standby, fuel off |
//! | `safe-state` | in cranking or running: the inverter status timed out (usable before), the BSG speed failed plausibility, or the inverter reports its fault state | ReArm command while the feedback is usable and plausible → `rearming` | torque 0, inverter mode Off, fuel as it was |
//! | `rearming` | ReArm in `safe-state`, `standby` or `start-failed` (also while the inverter reports its latched fault: that is what re-arming clears; e.g. an ECU restarted after a crash finds the inverter faulted) | after `REARM_CYCLES` cycles, once the inverter no longer reports its fault (at most `REARM_MAX_S`), or after `ecu.fault_reset_s` where set → `standby`; the timed first start is then not taken, only StartEngine | torque 0, inverter mode FaultReset, Enable 0 (the inverter's re-enable sequence) |
//!
//! Commands come from the DBC's `BENCH_Control` (1 StartEngine, 2 ReArm, 3 Stop).

pub mod excitation;
pub mod filter;
pub mod hybrid;
pub mod limits;
pub mod params;
pub mod pi;
pub mod release;
pub mod tuning;

use serde::{Deserialize, Serialize};

use crate::plant::inverter::torque_limit_nm;
use params::{EcuParams, TuningKind};
use pi::SpeedController;
use tuning::{Tuning, TuningError};

/// ECU state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EcuState {
    /// Waiting for the start request.
    #[default]
    Standby,
    /// BSG speed control cranks the engine.
    Cranking,
    /// Engine runs, speed control released.
    Running,
    /// The engine did not run in time; BSG and fuel off.
    StartFailed,
    /// Inverter feedback lost (usable, then timed out), implausible, or the inverter in fault:
    /// zero torque, inverter mode off.
    SafeState,
    /// Re-arm after the safe state: the inverter's re-enable sequence (mode FaultReset,
    /// Enable 0) for a few cycles, then standby.
    Rearming,
    /// Driving, the BSG adds torque beyond the engine's full load ([`hybrid`]).
    Boost,
    /// Driving, the BSG fills while the engine's torque builds up.
    Fill,
    /// Driving, the BSG recuperates.
    Recuperation,
    /// Start/stop: engine off at standstill; the BSG restarts it on pedal.
    EngineOff,
}

/// Why the ECU went to its safe state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SafeReason {
    /// The inverter status timed out.
    FeedbackLost,
    /// The BSG speed was implausible.
    Implausible,
    /// The inverter reported its fault state.
    InverterFault,
    /// A second sender of the inverter's status (an intrusion) was detected.
    Intrusion,
    /// The engine's status (crank speed, engine state) timed out, or never came.
    EngineStatusLost,
}

impl SafeReason {
    /// The reason's name in reports and logs.
    pub fn name(self) -> &'static str {
        match self {
            SafeReason::FeedbackLost => "feedback-lost",
            SafeReason::Implausible => "implausible",
            SafeReason::InverterFault => "inverter-fault",
            SafeReason::Intrusion => "intrusion",
            SafeReason::EngineStatusLost => "engine-status-lost",
        }
    }
}

/// Operator or test command (the DBC's `BENCH_Control.Command`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Start the engine (from standby).
    StartEngine,
    /// Leave the safe state (once feedback is valid again).
    ReArm,
    /// Stop: standby, no torque, no fuel.
    Stop,
}

impl Command {
    /// From the DBC code (1, 2, 3).
    pub fn from_code(c: f64) -> Option<Command> {
        match c as i64 {
            1 => Some(Command::StartEngine),
            2 => Some(Command::ReArm),
            3 => Some(Command::Stop),
            _ => None,
        }
    }
}

/// Below this crank speed an engine reported not running has stalled (400 rpm).
const STALLED_RAD_S: f64 = 400.0 * std::f64::consts::PI / 30.0;

/// Start/stop arms once the car has gone faster than this since the engine's last start.
const MOVED_KMH: f64 = 5.0;

/// Cycles of the re-enable sequence sent while re-arming at least (the bench's inverter needs
/// `safety.reset_frames`, default 3; two more for margin). The sequence goes on while the
/// inverter still reports its fault, up to [`REARM_MAX_S`]: a vendor's may want the reset
/// request for 100 ms or more.
pub const REARM_CYCLES: u32 = 5;

/// The longest re-enable sequence: an inverter that still reports its fault after it is left
/// so (the ECU in standby; a start is refused, and said so, until a re-arm clears it).
pub const REARM_MAX_S: f64 = 1.0;

/// How long a ReArm that came while it could not be taken (the feedback invalid for a cycle or
/// two: a late status frame) stays asked for: taken as soon as it can be within this time, never
/// after. A re-arm only clears a fault (zero torque, the reset request), so a late one is safe.
pub const REARM_PENDING_S: f64 = 0.1;

impl EcuState {
    /// Every state, in code order.
    pub const ALL: [EcuState; 10] = [
        EcuState::Standby,
        EcuState::Cranking,
        EcuState::Running,
        EcuState::StartFailed,
        EcuState::SafeState,
        EcuState::Rearming,
        EcuState::Boost,
        EcuState::Fill,
        EcuState::Recuperation,
        EcuState::EngineOff,
    ];

    /// Every state's name, in code order (reports' `states_s` keys).
    pub const NAMES: [&'static str; 10] = [
        "standby",
        "cranking",
        "running",
        "start-failed",
        "safe-state",
        "rearming",
        "boost",
        "fill",
        "recuperation",
        "engine-off",
    ];

    /// Numeric code for traces (the index in [`EcuState::ALL`]).
    pub fn code(self) -> u8 {
        self as u8
    }

    /// From a numeric code.
    pub fn from_code(c: u8) -> Option<EcuState> {
        Self::ALL.get(usize::from(c)).copied()
    }

    /// The state's name in reports and logs.
    pub fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }
}

/// ECU cycles a disabled inverter has, under the torque mode at 0 N m, to report torque
/// control (many go there from standby on the mode request): the request reaches it at its
/// next cycle and its status comes back (one cycle of either loop, with room for a late frame).
/// Past them the ECU falls back on the handshake: standby until the inverter reports ready (a
/// strict one needs the standby request to get there), then the torque mode at 0 N m. No torque
/// is asked for before the inverter reports torque control, and the controller is held reset
/// until then, so torque starts from zero.
pub const ENTRY_CYCLES: u32 = 3;

/// What the inverter's reported state means for a torque request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum InverterReadiness {
    /// Not able to take one (init, fault, a state not known, or no usable status).
    NotReady,
    /// Disabled: no usable request yet (a torque-mode request may take it to torque control).
    Disabled,
    /// Ready: a usable request, no torque.
    Ready,
    /// In torque control (or no state reported, as on the direct link).
    #[default]
    Torque,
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
    /// The inverter status is usable (qualified, last accepted frame within the timeout).
    pub feedback_valid: bool,
    /// A new accepted inverter status arrived since the last ECU cycle. Without one the speed
    /// controller is not advanced and the last request is held.
    pub feedback_fresh: bool,
    /// The BSG speed passed the plausibility checks.
    pub feedback_plausible: bool,
    /// The inverter reports its fault state.
    pub inverter_fault: bool,
    /// A second sender of the inverter's status was detected this cycle (`bus.monitor.
    /// second_sender = "fault"`): the feedback cannot be trusted.
    pub intrusion: bool,
    /// A command received this cycle.
    pub command: Option<Command>,
    /// Pedal, vehicle and battery (car scenarios).
    pub drive: Option<hybrid::DriveInputs>,
    /// The torque the inverter says it can give now (derating), N m; None: not reported (the
    /// configured limit).
    pub torque_available_nm: Option<f64>,
    /// The engine's status is lost: timed out, or not there one timeout after the node
    /// started. No start then, and the safe state while cranking or driving.
    pub engine_status_lost: bool,
    /// The inverter's state as it bears on torque ([`InverterReadiness`], [`ENTRY_CYCLES`]).
    pub inverter: InverterReadiness,
}

impl EcuInputs {
    /// Inputs with fresh, valid, plausible feedback and no command.
    pub fn fresh(bsg_speed_rad_s: f64, crank_speed_rad_s: f64, engine_running: bool) -> Self {
        EcuInputs {
            bsg_speed_rad_s,
            crank_speed_rad_s,
            engine_running,
            feedback_valid: true,
            feedback_fresh: true,
            feedback_plausible: true,
            inverter_fault: false,
            intrusion: false,
            command: None,
            drive: None,
            torque_available_nm: None,
            engine_status_lost: false,
            inverter: InverterReadiness::Torque,
        }
    }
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
    /// Brake torque demanded from the engine (car scenarios; 0 otherwise: idle governor).
    pub engine_torque_request_nm: f64,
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
    ref_rad_s: f64,
    release_time_s: Option<f64>,
    feedback_seen: bool,
    fuel_on: bool,
    started_once: bool,
    crank_t0: f64,
    release_after_s: f64,
    timeout_after_s: f64,
    held_torque_nm: f64,
    held_cycles: u64,
    handshake_cycles: u64,
    /// Cycles left for the inverter to report torque control under the torque mode.
    entry_left: u32,
    /// Those ran out: the handshake (standby until ready, then 0 N m) until torque control.
    handshake: bool,
    rearm_left: u32,
    /// When the re-enable sequence began.
    rearm_t0_s: f64,
    /// `ecu.fault_reset_s`: a fixed length of the sequence.
    fault_reset_s: Option<f64>,
    /// A ReArm not yet taken stays asked for until then ([`REARM_PENDING_S`]).
    rearm_pending_until_s: f64,
    safe_reason: Option<SafeReason>,
    safe_entries: u64,
    hybrid: Option<hybrid::HybridConfig>,
    full_load: Vec<[f64; 2]>,
    standing_since_s: Option<f64>,
    drive_torque_nm: f64,
    drive_engine_nm: f64,
    moved_since_start: bool,
    notch: Option<filter::Biquad>,
    notch_primed: bool,
    /// The controller restarts at the next speed sample with a zero output
    /// ([`SpeedController::reset_at`]): set while the inverter is out of torque control after
    /// the controller has run in this start (a dropout; the entry at a start keeps the plain
    /// reset, from rest).
    ctl_fresh: bool,
    /// The speed controller has run in this start.
    ctl_ran: bool,
    release: release::Release,
    /// `[ecu.identify]`: the excitation, from the release + its settle time.
    excitation: Option<excitation::Excitation>,
    /// The excitation's value this cycle (0 outside it).
    excitation_nm: f64,
    release_torque_nm: f64,
    /// The cranking request low-passed over `RAMP_FROM_MEAN_S`: where a ramp release starts
    /// (the request itself chatters on an unstable loop).
    mean_request_nm: f64,
    /// Belt-mode damping in the drive states (`ecu.hybrid.belt_damping_zeta`).
    drive_damper: Option<release::BeltDamper>,
    drive_request_nm: f64,
}

/// Time constant of the mean request a ramp release starts from.
const RAMP_FROM_MEAN_S: f64 = 0.02;

impl Ecu {
    /// Builds the ECU with the given tuning (computed here, from the plant it assumes).
    pub fn new(s: &EcuParams, kind: TuningKind) -> Result<Self, TuningError> {
        let tuning = tuning::compute(s, kind)?;
        let ratio = s.model.ratio;
        Ok(Ecu {
            ctl: SpeedController::new(tuning.kc_nms_rad, tuning.tc_s, s.ecu.setpoint_weight),
            state: EcuState::Standby,
            t_s: 0.0,
            ratio,
            max_torque_nm: s.max_torque_nm,
            max_power_w: s.max_power_w,
            begin_s: s.ecu.start.begin_s,
            crank_ref_rad_s: crate::rpm_to_rad_s(s.ecu.start.crank_speed_rpm) * ratio,
            ramp_rad_s2: crate::rpm_to_rad_s(s.ecu.start.reference_ramp_rpm_s) * ratio,
            ref_rad_s: 0.0,
            release_time_s: None,
            feedback_seen: false,
            fuel_on: false,
            started_once: false,
            crank_t0: s.ecu.start.begin_s,
            release_after_s: s.ecu.start.release_s - s.ecu.start.begin_s,
            timeout_after_s: s.ecu.start.timeout_s - s.ecu.start.begin_s,
            held_torque_nm: 0.0,
            held_cycles: 0,
            handshake_cycles: 0,
            entry_left: ENTRY_CYCLES,
            handshake: false,
            rearm_left: 0,
            rearm_t0_s: 0.0,
            fault_reset_s: s.ecu.fault_reset_s,
            rearm_pending_until_s: f64::NEG_INFINITY,
            safe_reason: None,
            safe_entries: 0,
            hybrid: s.vehicle.then(|| s.ecu.hybrid.clone().unwrap_or_default()),
            full_load: s.full_load.clone().unwrap_or_default(),
            standing_since_s: None,
            drive_torque_nm: 0.0,
            drive_engine_nm: 0.0,
            moved_since_start: false,
            notch: tuning.measurement_notch,
            notch_primed: false,
            ctl_fresh: false,
            ctl_ran: false,
            excitation: s.ecu.identify.as_ref().map(excitation::Excitation::new),
            excitation_nm: 0.0,
            release: release::Release::new(
                &s.ecu.release,
                &s.model,
                s.bsg_coulomb_nm,
                s.ecu.cycle_s,
            ),
            release_torque_nm: 0.0,
            mean_request_nm: 0.0,
            drive_damper: s.ecu.hybrid.as_ref().filter(|_| s.vehicle).and_then(|h| {
                release::BeltDamper::new(
                    &s.model,
                    h.belt_damping_zeta,
                    s.ecu.release.idle_damping_q,
                    s.ecu.release.idle_damping_max_nm,
                    s.ecu.cycle_s,
                )
            }),
            drive_request_nm: 0.0,
            tuning,
        })
    }

    /// The tuning in use.
    pub fn tuning(&self) -> &Tuning {
        &self.tuning
    }

    /// The excitation added this cycle (`[ecu.identify]`; 0 outside it).
    pub fn excitation_nm(&self) -> f64 {
        self.excitation_nm
    }

    /// When speed control was released (engine took over), if it was.
    pub fn release_time_s(&self) -> Option<f64> {
        self.release_time_s
    }

    /// Current state.
    pub fn state(&self) -> EcuState {
        self.state
    }

    /// The torque limit before the power limit: the configured one, below it what the inverter
    /// reports available (never negative; a report that is not a number: 0 N m, none available).
    fn max_nm(&self, inp: &EcuInputs) -> f64 {
        match inp.torque_available_nm {
            Some(a) if a.is_finite() => self.max_torque_nm.min(a.max(0.0)),
            // A derating that cannot be read is none available, never "no derating".
            Some(_) => 0.0,
            None => self.max_torque_nm,
        }
    }

    /// One ECU cycle of length `dt_s`, ending at the ECU's time `t + dt`.
    pub fn step(&mut self, inp: &EcuInputs, dt_s: f64) -> EcuOutputs {
        let t = self.t_s;
        self.t_s += dt_s;
        self.excitation_nm = 0.0;
        let trouble = if inp.intrusion {
            Some(SafeReason::Intrusion)
        } else if self.feedback_seen && !inp.feedback_valid {
            Some(SafeReason::FeedbackLost)
        } else if inp.feedback_valid && inp.inverter_fault {
            Some(SafeReason::InverterFault)
        } else if !inp.feedback_plausible {
            Some(SafeReason::Implausible)
        } else if inp.engine_status_lost {
            Some(SafeReason::EngineStatusLost)
        } else {
            None
        };
        self.feedback_seen |= inp.feedback_valid;
        let driving = matches!(
            self.state,
            EcuState::Running | EcuState::Boost | EcuState::Fill | EcuState::Recuperation
        );
        let auto_stop = self.auto_stop(driving, t, inp);
        let restart = self.state == EcuState::EngineOff
            && inp
                .drive
                .is_some_and(|d| d.valid && (d.pedal > 0.02 || !d.brake));
        // A ReArm stays asked for a while (a status frame late by a cycle must not lose the
        // operator's re-arm); any other command ends it.
        let command = match inp.command {
            Some(Command::ReArm) => {
                // Only where a re-arm means something: a stopped ECU.
                if matches!(
                    self.state,
                    EcuState::SafeState | EcuState::Standby | EcuState::StartFailed
                ) {
                    self.rearm_pending_until_s = t + REARM_PENDING_S;
                }
                Some(Command::ReArm)
            }
            Some(c) => {
                self.rearm_pending_until_s = f64::NEG_INFINITY;
                Some(c)
            }
            None => (t < self.rearm_pending_until_s).then_some(Command::ReArm),
        };
        self.state = match (self.state, trouble, command) {
            (_, Some(reason), _)
                if driving || matches!(self.state, EcuState::Cranking | EcuState::EngineOff) =>
            {
                self.ctl.reset();
                self.safe_reason = Some(reason);
                self.safe_entries += 1;
                EcuState::SafeState
            }
            (_, _, Some(Command::Stop)) => {
                self.ctl.reset();
                EcuState::Standby
            }
            // Re-arm from any stopped state, also while the inverter still reports its latched
            // fault: clearing that fault is what the re-arm is for. Feedback must be usable
            // and plausible again.
            (
                EcuState::SafeState | EcuState::Standby | EcuState::StartFailed,
                None | Some(SafeReason::InverterFault),
                Some(Command::ReArm),
            ) if inp.feedback_valid => {
                self.rearm_left = REARM_CYCLES;
                self.rearm_t0_s = t;
                self.rearm_pending_until_s = f64::NEG_INFINITY;
                // After a re-arm the operator starts the engine (StartEngine), never the
                // scenario's timed first start.
                self.started_once = true;
                EcuState::Rearming
            }
            // At least REARM_CYCLES, and until the inverter has left its fault (or gave no sign
            // of leaving it for REARM_MAX_S).
            (EcuState::Rearming, _, _)
                if self.rearm_left == 0
                    && match self.fault_reset_s {
                        // The manual's time, then standby (which may be what clears it).
                        Some(hold_s) => t - self.rearm_t0_s >= hold_s - 1e-9,
                        None => !inp.inverter_fault || t - self.rearm_t0_s >= REARM_MAX_S - 1e-9,
                    } =>
            {
                EcuState::Standby
            }
            // Never a start before the inverter's status is usable: its fault state must be
            // known (an ECU restarted on a running bus finds it faulted).
            (EcuState::Standby, None, Some(Command::StartEngine)) if inp.feedback_valid => {
                self.begin_crank(t)
            }
            (EcuState::Standby, None, _)
                if !self.started_once && t >= self.begin_s && inp.feedback_valid =>
            {
                self.begin_crank(t)
            }
            (EcuState::Cranking, _, _)
                if t - self.crank_t0 >= self.release_after_s && inp.engine_running =>
            {
                self.release_time_s = Some(t);
                self.ctl.reset();
                self.release.begin(self.mean_request_nm);
                self.release_torque_nm = 0.0;
                EcuState::Running
            }
            // The engine died while driving (stall): the BSG restarts it. Only on a usable
            // engine status that says so with the crank nearly stopped: a status that merely
            // timed out must not make the ECU "crank" (brake) a running engine.
            (
                EcuState::Running | EcuState::Boost | EcuState::Fill | EcuState::Recuperation,
                None,
                _,
            ) if self.hybrid.is_some()
                && inp.feedback_valid
                && inp.drive.is_some_and(|d| d.valid)
                && !inp.engine_running
                && inp.crank_speed_rad_s < STALLED_RAD_S =>
            {
                self.begin_crank(t)
            }
            (_, None, None) if auto_stop => {
                self.ctl.reset();
                EcuState::EngineOff
            }
            (EcuState::EngineOff, None, _) if restart && inp.feedback_valid => self.begin_crank(t),
            (EcuState::Cranking, _, _) if t - self.crank_t0 >= self.timeout_after_s => {
                self.ctl.reset();
                EcuState::StartFailed
            }
            (s, _, _) => s,
        };
        let wants_torque = matches!(
            self.state,
            EcuState::Cranking
                | EcuState::EngineOff
                | EcuState::Running
                | EcuState::Boost
                | EcuState::Fill
                | EcuState::Recuperation
        );
        let (torque_allowed, torque_mode) = self.torque_handshake(wants_torque, inp.inverter);
        let mut out = EcuOutputs {
            torque_request_nm: 0.0,
            inverter_enable: false,
            fuel_enable: false,
            speed_ref_rad_s: 0.0,
            saturated: false,
            state: self.state,
            engine_torque_request_nm: 0.0,
        };
        match self.state {
            EcuState::Standby | EcuState::StartFailed => {}
            EcuState::SafeState => out.fuel_enable = self.fuel_on,
            EcuState::Rearming => {
                out.fuel_enable = self.fuel_on;
                self.rearm_left = self.rearm_left.saturating_sub(1);
            }
            EcuState::EngineOff => out.inverter_enable = true,
            EcuState::Running | EcuState::Boost | EcuState::Fill | EcuState::Recuperation => {
                out.inverter_enable = true;
                out.fuel_enable = true;
                if self.hybrid.is_none() {
                    // An engine start's hand-over ([`release`]): on a fresh speed only; without
                    // one, the last request is held.
                    if inp.feedback_fresh {
                        let lim = torque_limit_nm(
                            self.max_nm(inp),
                            self.max_power_w,
                            inp.bsg_speed_rad_s,
                        );
                        self.release_torque_nm =
                            self.release.step(inp.bsg_speed_rad_s, lim, dt_s).torque_nm;
                    } else {
                        self.held_cycles += 1;
                    }
                    out.torque_request_nm = self.release_torque_nm;
                    // The identification's excitation on top, within the torque available.
                    if let (Some(x), Some(rel)) = (&self.excitation, self.release_time_s) {
                        self.excitation_nm = x.value_nm(t - rel - x.config().settle_s);
                        let lim = torque_limit_nm(
                            self.max_nm(inp),
                            self.max_power_w,
                            inp.bsg_speed_rad_s,
                        );
                        out.torque_request_nm =
                            (self.release_torque_nm + self.excitation_nm).clamp(-lim, lim);
                    }
                } else if !inp.feedback_fresh {
                    // No new accepted inverter status this cycle: hold the last request,
                    // compute nothing from stale data (as while cranking).
                    out.torque_request_nm = self.drive_request_nm;
                    out.engine_torque_request_nm = self.drive_engine_nm;
                    out.state = self.state;
                    self.held_cycles += 1;
                } else if let (Some(c), Some(d)) = (&self.hybrid, inp.drive.filter(|d| d.valid)) {
                    let lim = hybrid::Limits {
                        ratio: self.ratio,
                        bsg_max_nm: torque_limit_nm(
                            self.max_nm(inp),
                            self.max_power_w,
                            inp.bsg_speed_rad_s,
                        ),
                        full_load_nm: crate::plant::engine::full_load_at(
                            &self.full_load,
                            crate::rad_s_to_rpm(inp.crank_speed_rad_s),
                        )
                        .unwrap_or(0.0),
                    };
                    let sp = hybrid::split(c, &d, &lim);
                    self.state = sp.state;
                    out.state = sp.state;
                    let step = c.torque_rate_nm_s * dt_s;
                    self.drive_torque_nm = sp
                        .bsg_nm
                        .clamp(self.drive_torque_nm - step, self.drive_torque_nm + step);
                    // The belt-mode damping on top of the rate-limited request (it must act
                    // at the mode's 20 Hz), within the torque available.
                    let damp = self
                        .drive_damper
                        .as_mut()
                        .map_or(0.0, |d| d.step(inp.bsg_speed_rad_s));
                    self.drive_request_nm =
                        (self.drive_torque_nm + damp).clamp(-lim.bsg_max_nm, lim.bsg_max_nm);
                    out.torque_request_nm = self.drive_request_nm;
                    out.engine_torque_request_nm = sp.engine_nm;
                    self.drive_engine_nm = sp.engine_nm;
                } else {
                    // No usable drive inputs: no assistance; the engine idles.
                    self.drive_torque_nm = 0.0;
                    self.drive_request_nm = 0.0;
                    if let Some(d) = &mut self.drive_damper {
                        d.reset();
                    }
                    self.drive_engine_nm = 0.0;
                    self.state = EcuState::Running;
                    out.state = EcuState::Running;
                }
            }
            EcuState::Cranking if !inp.feedback_valid => {
                // Not yet usable (start-up): no torque, controller not advanced.
                out.inverter_enable = true;
                out.fuel_enable = true;
                out.speed_ref_rad_s = self.ref_rad_s;
                self.held_torque_nm = 0.0;
            }
            EcuState::Cranking if !torque_allowed => {
                // The inverter is not in torque control (entering it, the handshake, or it left
                // it mid-start): 0 N m, the controller reset. It never winds up against torque
                // nobody applies, and torque starts from zero, also with the rotor spinning: the
                // controller restarts at the speed it then reads, the measurement notch too.
                self.ctl.reset();
                self.ctl_fresh = self.ctl_ran;
                self.notch_primed = false;
                out.inverter_enable = torque_mode;
                out.fuel_enable = true;
                out.speed_ref_rad_s = self.ref_rad_s;
                self.held_torque_nm = 0.0;
                self.handshake_cycles += 1;
            }
            EcuState::Cranking if !inp.feedback_fresh => {
                // No new accepted speed since the last cycle (lost, late or rejected frame): hold
                // the last request, computed from valid feedback; compute nothing from stale data.
                out.torque_request_nm = self.held_torque_nm;
                out.inverter_enable = true;
                out.fuel_enable = true;
                out.speed_ref_rad_s = self.ref_rad_s;
                self.held_cycles += 1;
            }
            EcuState::Cranking => {
                self.ref_rad_s = if self.ramp_rad_s2 > 0.0 {
                    (self.ref_rad_s + self.ramp_rad_s2 * dt_s).min(self.crank_ref_rad_s)
                } else {
                    self.crank_ref_rad_s
                };
                let raw = inp.bsg_speed_rad_s;
                // The measurement notch of a design fitted to a slow loop (none otherwise),
                // primed with the first sample of each start so it starts without a transient.
                let meas = match &mut self.notch {
                    Some(f) => {
                        if !self.notch_primed {
                            f.reset_to(raw);
                            self.notch_primed = true;
                        }
                        f.step(raw)
                    }
                    None => raw,
                };
                let lim = torque_limit_nm(self.max_nm(inp), self.max_power_w, raw);
                if self.ctl_fresh {
                    self.ctl.reset_at(self.ref_rad_s, meas);
                    self.ctl_fresh = false;
                }
                let c = self.ctl.step(self.ref_rad_s, meas, lim, dt_s);
                self.ctl_ran = true;
                out.torque_request_nm = c.torque_nm;
                out.saturated = c.saturated;
                out.inverter_enable = true;
                out.fuel_enable = true;
                out.speed_ref_rad_s = self.ref_rad_s;
                self.held_torque_nm = c.torque_nm;
                let a = (dt_s / RAMP_FROM_MEAN_S).min(1.0);
                self.mean_request_nm += a * (c.torque_nm - self.mean_request_nm);
            }
        }
        // Driving or stopped with the machine enabled, the inverter out of torque control
        // (it left it, or has not reached it): no torque asked for until it is back.
        if out.inverter_enable && !torque_allowed && self.state != EcuState::Cranking {
            out.torque_request_nm = 0.0;
            out.inverter_enable = torque_mode;
            self.handshake_cycles += 1;
        }
        if out.fuel_enable {
            self.fuel_on = true;
        } else if matches!(
            self.state,
            EcuState::Standby | EcuState::StartFailed | EcuState::EngineOff
        ) {
            self.fuel_on = false;
        }
        out
    }

    /// Whether torque may be asked for this cycle, and whether the torque mode is requested
    /// (else standby). Torque only in torque control. A ready inverter gets the torque mode at
    /// 0 N m; a disabled one too for ENTRY_CYCLES, past them the handshake: standby while it is
    /// not ready, then the torque mode at 0 N m. Not able to take a request: standby. Restarts
    /// whenever the ECU stops wanting torque.
    fn torque_handshake(&mut self, wants_torque: bool, r: InverterReadiness) -> (bool, bool) {
        use InverterReadiness as R;
        if !wants_torque || matches!(r, R::Torque | R::NotReady) {
            self.entry_left = ENTRY_CYCLES;
            self.handshake = false;
            let torque = r == R::Torque || !wants_torque;
            return (torque, torque);
        }
        if !self.handshake && self.entry_left > 0 {
            self.entry_left -= 1;
            return (false, true);
        }
        self.handshake = true;
        (false, r == R::Ready)
    }

    /// Start/stop: standing with the brake on and no pedal for `stop_delay_s` while driving.
    fn auto_stop(&mut self, driving: bool, t: f64, inp: &EcuInputs) -> bool {
        let (Some(c), Some(d)) = (&self.hybrid, inp.drive) else {
            return false;
        };
        let (enabled, delay_s) = (c.start_stop, c.stop_delay_s);
        if d.valid && d.speed_kmh > MOVED_KMH {
            self.moved_since_start = true;
        }
        // Only once the car has moved since the engine's last start (as production start/stop
        // does: no stop before the driver has pulled away).
        let standing = driving
            && self.moved_since_start
            && enabled
            && d.valid
            && d.speed_kmh < 0.5
            && d.brake
            && d.pedal < 0.02;
        if !standing {
            self.standing_since_s = None;
            return false;
        }
        let since = *self.standing_since_s.get_or_insert(t);
        if t - since >= delay_s {
            self.moved_since_start = false;
            return true;
        }
        false
    }

    fn begin_crank(&mut self, t: f64) -> EcuState {
        self.notch_primed = false;
        self.drive_request_nm = 0.0;
        if let Some(d) = &mut self.drive_damper {
            d.reset();
        }
        self.mean_request_nm = 0.0;
        self.drive_torque_nm = 0.0;
        self.started_once = true;
        self.crank_t0 = t;
        self.ref_rad_s = 0.0;
        self.ctl.reset();
        self.ctl_fresh = false;
        self.ctl_ran = false;
        EcuState::Cranking
    }

    /// Why the ECU last went to its safe state (kept after a re-arm, for the report).
    pub fn safe_reason(&self) -> Option<SafeReason> {
        self.safe_reason
    }

    /// Times the safe state was entered.
    pub fn safe_entries(&self) -> u64 {
        self.safe_entries
    }

    /// Cycles in which the last request was held for want of a fresh speed.
    pub fn held_cycles(&self) -> u64 {
        self.held_cycles
    }

    /// Cycles in which the ECU wanted torque but the inverter did not report torque control
    /// (standby, or the torque mode at 0 N m, until it does).
    pub fn handshake_cycles(&self) -> u64 {
        self.handshake_cycles
    }

    /// Belt ratio the ECU assumes.
    pub fn ratio(&self) -> f64 {
        self.ratio
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    /// Codes, names and the serialised names agree for every state (reports key on them).
    #[test]
    fn state_codes_and_names_agree() {
        for (k, s) in EcuState::ALL.iter().enumerate() {
            assert_eq!(usize::from(s.code()), k);
            assert_eq!(EcuState::from_code(s.code()), Some(*s));
            assert_eq!(
                serde_json::to_string(s).unwrap(),
                format!("\"{}\"", s.name())
            );
        }
        assert_eq!(EcuState::from_code(10), None);
        for r in [
            SafeReason::FeedbackLost,
            SafeReason::Implausible,
            SafeReason::InverterFault,
        ] {
            assert_eq!(
                serde_json::to_string(&r).unwrap(),
                format!("\"{}\"", r.name())
            );
        }
    }

    fn ecu() -> Ecu {
        let s = crate::config::Scenario::load(Path::new("config/engine-start.toml"), &[]).unwrap();
        Ecu::new(&s.ecu_params(), TuningKind::ActiveDamping).unwrap()
    }

    fn faulted(command: Option<Command>) -> EcuInputs {
        EcuInputs {
            inverter_fault: true,
            intrusion: false,
            command,
            ..EcuInputs::fresh(0.0, 0.0, false)
        }
    }

    /// An ECU restarted after a crash finds the inverter latched in its fault: it must not
    /// start (torque 0 throughout), a ReArm must be able to clear the fault, and the engine
    /// then starts only on StartEngine.
    #[test]
    fn restarted_ecu_re_arms_a_faulted_inverter_and_starts_only_on_command() {
        let mut e = ecu();
        for _ in 0..50 {
            let o = e.step(&faulted(None), 1e-3);
            assert_eq!(o.state, EcuState::Standby, "no timed start while faulted");
            assert_eq!(o.torque_request_nm, 0.0);
        }
        // StartEngine is refused while the inverter reports the fault.
        assert_eq!(
            e.step(&faulted(Some(Command::StartEngine)), 1e-3).state,
            EcuState::Standby
        );
        // An inverter that clears its fault within REARM_CYCLES: the sequence is that long.
        // One that wants the reset request for 100 cycles: it lasts until the fault clears. One
        // that never clears it: REARM_MAX_S, then standby, the start still refused.
        let mut last = None;
        for clears_after in [1usize, 100, usize::MAX] {
            let mut e = ecu();
            let o = e.step(&faulted(Some(Command::ReArm)), 1e-3);
            assert_eq!(o.state, EcuState::Rearming);
            let mut rearming = 1;
            loop {
                let inp = if rearming < clears_after {
                    faulted(None)
                } else {
                    EcuInputs::fresh(0.0, 0.0, false)
                };
                let o = e.step(&inp, 1e-3);
                assert_eq!(o.torque_request_nm, 0.0);
                assert!(!o.inverter_enable);
                if o.state != EcuState::Rearming {
                    assert_eq!(o.state, EcuState::Standby);
                    break;
                }
                rearming += 1;
            }
            let want = match clears_after {
                1 => REARM_CYCLES as usize,
                usize::MAX => (REARM_MAX_S / 1e-3).round() as usize,
                n => n,
            };
            assert_eq!(rearming, want, "clears after {clears_after}");
            last = Some(e);
        }
        let mut never = last.unwrap();
        assert_eq!(
            never.step(&faulted(Some(Command::StartEngine)), 1e-3).state,
            EcuState::Standby
        );
        // A manual's fixed hold (`ecu.fault_reset_s` = 0.1 s): 100 cycles, then standby though
        // the inverter still reports its fault (its standby request is what clears it).
        let sc = crate::config::Scenario::load(
            Path::new("config/engine-start.toml"),
            &["ecu.fault_reset_s=0.1".to_string()],
        )
        .unwrap();
        let mut e = Ecu::new(&sc.ecu_params(), TuningKind::ActiveDamping).unwrap();
        e.step(&faulted(Some(Command::ReArm)), 1e-3);
        let mut rearming = 1;
        while e.step(&faulted(None), 1e-3).state == EcuState::Rearming {
            rearming += 1;
        }
        assert_eq!(rearming, 100);
        // The inverter that cleared at once, again from the top.
        let mut e = ecu();
        e.step(&faulted(Some(Command::ReArm)), 1e-3);
        for _ in 0..REARM_CYCLES {
            e.step(&EcuInputs::fresh(0.0, 0.0, false), 1e-3);
        }
        assert_eq!(e.state(), EcuState::Standby);
        // Fault cleared: no timed start after a re-arm, only the command.
        for _ in 0..10 {
            let o = e.step(&EcuInputs::fresh(0.0, 0.0, false), 1e-3);
            assert_eq!(o.state, EcuState::Standby);
        }
        let cmd = EcuInputs {
            command: Some(Command::StartEngine),
            ..EcuInputs::fresh(0.0, 0.0, false)
        };
        assert_eq!(e.step(&cmd, 1e-3).state, EcuState::Cranking);
    }

    /// The safe state after lost feedback is left only by ReArm once feedback is usable again.
    #[test]
    fn re_arm_needs_usable_feedback() {
        let mut e = ecu();
        for _ in 0..5 {
            e.step(&EcuInputs::fresh(0.0, 0.0, false), 1e-3);
        }
        assert_eq!(e.state(), EcuState::Cranking);
        let lost = |command| EcuInputs {
            feedback_valid: false,
            feedback_fresh: false,
            command,
            ..EcuInputs::fresh(0.0, 0.0, false)
        };
        assert_eq!(e.step(&lost(None), 1e-3).state, EcuState::SafeState);
        assert_eq!(e.safe_reason(), Some(SafeReason::FeedbackLost));
        let o = e.step(&lost(Some(Command::ReArm)), 1e-3);
        assert_eq!((o.state, o.torque_request_nm), (EcuState::SafeState, 0.0));
        let back = EcuInputs {
            command: Some(Command::ReArm),
            ..EcuInputs::fresh(0.0, 0.0, false)
        };
        assert_eq!(e.step(&back, 1e-3).state, EcuState::Rearming);
        assert_eq!(e.safe_entries(), 1);
    }

    /// A ReArm that comes in the one cycle the feedback is invalid (a status frame late) is
    /// taken once it is valid again, within REARM_PENDING_S; not after, and not at all when it
    /// came while the ECU was cranking (a later safe state is never re-armed by it).
    #[test]
    fn a_re_arm_during_a_feedback_glitch_is_taken_once_it_is_valid() {
        let lost = |command| EcuInputs {
            feedback_valid: false,
            feedback_fresh: false,
            command,
            ..EcuInputs::fresh(0.0, 0.0, false)
        };
        let ok = EcuInputs::fresh(0.0, 0.0, false);
        let safe = |e: &mut Ecu| {
            for _ in 0..5 {
                e.step(&ok, 1e-3);
            }
            e.step(&lost(None), 1e-3);
            assert_eq!(e.state(), EcuState::SafeState);
        };
        // Valid again two cycles later: re-armed.
        let mut e = ecu();
        safe(&mut e);
        e.step(&lost(Some(Command::ReArm)), 1e-3);
        assert_eq!(e.step(&lost(None), 1e-3).state, EcuState::SafeState);
        assert_eq!(e.step(&ok, 1e-3).state, EcuState::Rearming);
        // Valid again only after REARM_PENDING_S: not re-armed.
        let mut e = ecu();
        safe(&mut e);
        e.step(&lost(Some(Command::ReArm)), 1e-3);
        for _ in 0..(REARM_PENDING_S / 1e-3) as usize {
            e.step(&lost(None), 1e-3);
        }
        assert_eq!(e.step(&ok, 1e-3).state, EcuState::SafeState);
        // A ReArm while cranking means nothing, and a safe state soon after stays.
        let mut e = ecu();
        for _ in 0..5 {
            e.step(&ok, 1e-3);
        }
        assert_eq!(e.state(), EcuState::Cranking);
        let rearm = EcuInputs {
            command: Some(Command::ReArm),
            ..ok
        };
        e.step(&rearm, 1e-3);
        e.step(&lost(None), 1e-3);
        assert_eq!(e.state(), EcuState::SafeState);
        assert_eq!(e.step(&ok, 1e-3).state, EcuState::SafeState);
    }

    /// A second sender of the inverter's status: the safe state at once, reason `intrusion`,
    /// though the feedback itself still looks valid.
    #[test]
    fn an_intrusion_is_a_safe_state_of_its_own() {
        let mut e = ecu();
        for _ in 0..5 {
            e.step(&EcuInputs::fresh(0.0, 0.0, false), 1e-3);
        }
        assert_eq!(e.state(), EcuState::Cranking);
        let attacked = EcuInputs {
            intrusion: true,
            ..EcuInputs::fresh(0.0, 0.0, false)
        };
        let o = e.step(&attacked, 1e-3);
        assert_eq!((o.state, o.torque_request_nm), (EcuState::SafeState, 0.0));
        assert_eq!(e.safe_reason(), Some(SafeReason::Intrusion));
        assert_eq!(SafeReason::Intrusion.name(), "intrusion");
    }

    /// No start, timed or commanded, before the inverter's status is usable.
    #[test]
    fn no_start_before_the_feedback_is_usable() {
        let mut e = ecu();
        let unknown = |command| EcuInputs {
            feedback_valid: false,
            feedback_fresh: false,
            command,
            ..EcuInputs::fresh(0.0, 0.0, false)
        };
        for _ in 0..10 {
            assert_eq!(e.step(&unknown(None), 1e-3).state, EcuState::Standby);
        }
        let cmd = unknown(Some(Command::StartEngine));
        assert_eq!(e.step(&cmd, 1e-3).state, EcuState::Standby);
        let o = e.step(&EcuInputs::fresh(0.0, 0.0, false), 1e-3);
        assert_eq!(o.state, EcuState::Cranking);
    }

    /// An inverter derating to 20 N m (its reported available torque): the speed controller's
    /// request stays within it while cranking from standstill, where it asks for the configured
    /// 75 N m otherwise, and its integrator holds (saturated, anti-windup); a report of NaN or
    /// below zero is read as zero available (a derating the ECU cannot read is no licence for
    /// the full limit).
    #[test]
    fn the_request_stays_within_the_torque_the_inverter_reports_available() {
        let run = |available: Option<f64>| {
            let mut e = ecu();
            let inp = EcuInputs {
                torque_available_nm: available,
                ..EcuInputs::fresh(0.0, 0.0, false)
            };
            (0..60)
                .map(|_| e.step(&inp, 1e-3))
                .filter(|o| o.state == EcuState::Cranking)
                .map(|o| (o.torque_request_nm, o.saturated))
                .collect::<Vec<_>>()
        };
        let free = run(None);
        assert!(free.iter().any(|o| o.0 > 70.0), "{free:?}");
        let derated = run(Some(20.0));
        assert!(!derated.is_empty());
        assert!(derated.iter().all(|o| o.0.abs() <= 20.0), "{derated:?}");
        assert!(
            derated.iter().filter(|o| o.0 == 20.0).all(|o| o.1),
            "{derated:?}"
        );
        assert!(derated.iter().filter(|o| o.0 == 20.0).count() > 40);
        assert!(run(Some(f64::NAN)).iter().all(|o| o.0 == 0.0));
        assert!(run(Some(-5.0)).iter().all(|o| o.0 == 0.0));
    }

    /// A vendor's inverter that needs a standby request before it is ready (it stays disabled
    /// under the torque mode): the ECU asks for the torque mode at 0 N m for ENTRY_CYCLES, then
    /// for standby at 0 N m with its controller reset; once the inverter is ready, the torque
    /// mode at 0 N m (never a torque before it reports torque control);
    /// once it reports torque control, the controller starts from zero, so the first requests
    /// are those of a start from rest (not 70 N m wound up against no torque, as before).
    #[test]
    fn a_strict_inverter_gets_the_handshake_and_torque_from_zero() {
        let at = |inverter| EcuInputs {
            inverter,
            ..EcuInputs::fresh(0.0, 0.0, false)
        };
        // The reference: an inverter in torque control at once.
        let mut e = ecu();
        let free: Vec<f64> = (0..6)
            .map(|_| e.step(&at(InverterReadiness::Torque), 1e-3))
            .filter(|o| o.state == EcuState::Cranking)
            .map(|o| o.torque_request_nm)
            .collect();
        assert!(
            free[5] > 10.0 && free.windows(2).all(|w| w[1] > w[0]),
            "{free:?}"
        );
        let mut e = ecu();
        let mut out = Vec::new();
        for k in 0..200 {
            let r = match k {
                0..=99 => InverterReadiness::Disabled,
                100..=109 => InverterReadiness::Ready,
                _ => InverterReadiness::Torque,
            };
            out.push(e.step(&at(r), 1e-3));
        }
        let crank = out
            .iter()
            .position(|o| o.state == EcuState::Cranking)
            .unwrap();
        // ENTRY_CYCLES under the torque mode at 0 N m (the inverter is not in torque control).
        let entry = &out[crank..crank + ENTRY_CYCLES as usize];
        assert!(
            entry
                .iter()
                .all(|o| o.inverter_enable && o.torque_request_nm == 0.0),
            "{entry:?}"
        );
        // Then standby at 0 N m while disabled; the torque mode at 0 N m while ready.
        for o in &out[crank + ENTRY_CYCLES as usize..100] {
            assert!(!o.inverter_enable && o.torque_request_nm == 0.0, "{o:?}");
        }
        for o in &out[100..110] {
            assert!(o.inverter_enable && o.torque_request_nm == 0.0, "{o:?}");
        }
        // In torque control: the requests of a start from rest, from the reset controller.
        let resumed: Vec<f64> = out[110..116].iter().map(|o| o.torque_request_nm).collect();
        for (a, b) in resumed.iter().zip(&free) {
            assert!((a - b).abs() < 1e-9, "{resumed:?} vs {free:?}");
        }
        assert_eq!(e.handshake_cycles(), 110 - crank as u64);
        // An inverter in init (or unable to take a request): standby, no torque, at once.
        let mut e = ecu();
        for _ in 0..30 {
            let o = e.step(&at(InverterReadiness::NotReady), 1e-3);
            assert!(!o.inverter_enable && o.torque_request_nm == 0.0, "{o:?}");
        }
        assert_eq!(e.state(), EcuState::Cranking);
    }

    /// No start on an engine status that is lost; lost while cranking, the safe state.
    #[test]
    fn a_lost_engine_status_stops_a_start() {
        let mut e = ecu();
        let lost = EcuInputs {
            engine_status_lost: true,
            ..EcuInputs::fresh(0.0, 0.0, false)
        };
        for _ in 0..10 {
            assert_eq!(e.step(&lost, 1e-3).state, EcuState::Standby);
        }
        assert_eq!(
            e.step(&EcuInputs::fresh(0.0, 0.0, false), 1e-3).state,
            EcuState::Cranking
        );
        let o = e.step(&lost, 1e-3);
        assert_eq!((o.state, o.torque_request_nm), (EcuState::SafeState, 0.0));
        assert_eq!(e.safe_reason(), Some(SafeReason::EngineStatusLost));
    }

    /// A running engine whose status merely timed out is not "stalled": no BSG restart (which
    /// would brake it towards the crank speed); a usable status saying stopped is.
    #[test]
    fn stall_restart_only_on_a_usable_engine_status() {
        let s = crate::config::Scenario::load(Path::new("config/launch.toml"), &[]).unwrap();
        let mut e = Ecu::new(&s.ecu_params(), TuningKind::ActiveDamping).unwrap();
        let drive = |valid| hybrid::DriveInputs {
            pedal: 0.5,
            speed_kmh: 40.0,
            clutch: 2,
            soc: 0.6,
            engine_torque_nm: 80.0,
            valid,
            brake: false,
        };
        let w = |rpm: f64| rpm * std::f64::consts::PI / 30.0;
        let running = |valid| EcuInputs {
            drive: Some(drive(valid)),
            ..EcuInputs::fresh(w(2000.0) * 2.38, w(2000.0), true)
        };
        for _ in 0..600 {
            e.step(&running(true), 1e-3);
        }
        assert!(matches!(
            e.state(),
            EcuState::Running | EcuState::Fill | EcuState::Boost
        ));
        // Engine status timed out (not running as far as the ECU knows), crank still fast.
        let stale = EcuInputs {
            engine_running: false,
            ..running(false)
        };
        for _ in 0..100 {
            let o = e.step(&stale, 1e-3);
            assert_ne!(o.state, EcuState::Cranking);
            assert_eq!(
                o.torque_request_nm, 0.0,
                "no assistance without usable drive inputs"
            );
        }
        // A usable status: stopped, crank at rest: restart.
        let stalled = EcuInputs {
            engine_running: false,
            ..EcuInputs {
                drive: Some(drive(true)),
                ..EcuInputs::fresh(0.0, 0.0, false)
            }
        };
        assert_eq!(e.step(&stalled, 1e-3).state, EcuState::Cranking);
    }
}
