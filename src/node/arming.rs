//! What stands between the ECU and real metal: arming with preconditions, the output envelope,
//! and the reasons to disarm. Pure, time passed in, used by the ECU node.
//!
//! **Arming** (on a physical interface, or when asked for): the ECU sends only the disarmed
//! request (zero torque, inverter mode Off, Enable 0) until it is armed. Arming needs the
//! operator's confirmation (`--arm`, typed or scripted, see the CLI) and then, live, every
//! precondition for [`ArmingConfig::precondition_cycles`] consecutive cycles:
//! 1. `status-at-cycle`: a fresh accepted inverter status in every cycle;
//! 2. `e2e-valid`: its last frame passed every check (checksum, counter, range);
//! 3. `no-fault`: the inverter reports no fault (state, and the fault signal where bound);
//! 4. `state-ready`: the inverter is in `init`, `disabled` or `ready` (not already applying torque);
//! 5. `dc-voltage`: the DC link within `[dc_voltage_min_v, dc_voltage_max_v]` (where bound);
//! 6. `tuning-stable`: the tuning's stability margin at the real loop at least
//!    `ecu.min_stability_margin`.
//!
//! If they do not all hold within `timeout_s`, arming is refused and the process ends
//! (`disarmed`), naming the ones that failed.
//!
//! **The envelope**, in the output stage after the controller, on every bus: |torque| ≤
//! `max_torque_nm`, its change ≤ `max_torque_rate_nm_s` (with the torque on: a request with it
//! off is zero at once, never ramped down), zero torque while the BSG is above
//! `max_bsg_speed_rpm`, and at most `max_torque_time_s` in torque control (a breach: disarm).
//! Every clamp is counted.

use serde::{Deserialize, Serialize};

use super::safety::InverterState;

/// `[envelope]`: limits on what the ECU commands (all optional; absent: no limit beyond the
/// inverter's own `max_torque_nm`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvelopeConfig {
    /// Largest |torque request| (default: `inverter.max_torque_nm`).
    pub max_torque_nm: Option<f64>,
    /// Largest change of the request per second.
    pub max_torque_rate_nm_s: Option<f64>,
    /// Torque request zero while the BSG runs faster than this.
    pub max_bsg_speed_rpm: Option<f64>,
    /// Longest time in torque control (enable on, torque requested); beyond it: disarm.
    pub max_torque_time_s: Option<f64>,
    /// Cycles of the disarm sequence (zero torque, mode Off, Enable 0) on every way out.
    pub disarm_cycles: u32,
}

impl Default for EnvelopeConfig {
    fn default() -> Self {
        EnvelopeConfig {
            max_torque_nm: None,
            max_torque_rate_nm_s: None,
            max_bsg_speed_rpm: None,
            max_torque_time_s: None,
            disarm_cycles: 3,
        }
    }
}

/// `[arming]`: the preconditions of arming.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmingConfig {
    /// Consecutive cycles every precondition must hold.
    pub precondition_cycles: u32,
    /// Time from the start within which they must.
    pub timeout_s: f64,
    /// DC-link voltage window (48 V systems: 36-54 V).
    pub dc_voltage_min_v: f64,
    /// Upper end.
    pub dc_voltage_max_v: f64,
}

impl Default for ArmingConfig {
    fn default() -> Self {
        ArmingConfig {
            precondition_cycles: 20,
            timeout_s: 3.0,
            dc_voltage_min_v: 36.0,
            dc_voltage_max_v: 54.0,
        }
    }
}

/// Whether the ECU must be armed before it may command torque.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ArmingMode {
    /// A virtual bus: no arming (the envelope still applies).
    NotRequired,
    /// Arming required and confirmed by the operator: arm when the preconditions hold.
    Confirmed,
    /// Arming required and not confirmed: stay disarmed for the whole run.
    Unconfirmed,
}

/// The preconditions, in order.
pub const PRECONDITIONS: [&str; 7] = [
    "status-at-cycle",
    "e2e-valid",
    "no-fault",
    "state-ready",
    "dc-voltage",
    "tuning-stable",
    "engine-status",
];

/// What the ECU sees in one cycle, for the preconditions.
#[derive(Debug, Clone, Copy)]
pub struct PreView {
    /// A fresh accepted inverter status this cycle.
    pub status_fresh: bool,
    /// Its last frame passed every check.
    pub status_valid: bool,
    /// The inverter's state (None: unknown code or no status).
    pub state: Option<InverterState>,
    /// The fault signal's value (None: not bound).
    pub faults: Option<f64>,
    /// DC-link voltage (None: not bound).
    pub dc_voltage_v: Option<f64>,
    /// The tuning's margin and the required one.
    pub margin: (f64, f64),
    /// The engine's status (crank speed, engine state) is usable: a start needs it.
    pub engine_status_valid: bool,
}

/// One precondition's last evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Precondition {
    /// Name (one of [`PRECONDITIONS`]).
    pub name: &'static str,
    /// Held in the last cycle.
    pub ok: bool,
    /// The figure it was judged on.
    pub value: f64,
}

/// What arming decided this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmDecision {
    /// Not (yet) armed: send the disarmed request.
    Wait,
    /// Armed now.
    Arm,
    /// Armed before.
    Armed,
    /// The preconditions did not hold in time: disarm and end.
    Refuse,
}

/// The arming state machine.
#[derive(Debug, Clone)]
pub struct Arming {
    mode: ArmingMode,
    cfg: ArmingConfig,
    armed_at_s: Option<f64>,
    refused: bool,
    streak: u32,
    last: [Precondition; PRECONDITIONS.len()],
}

/// For the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmingReport {
    /// The mode.
    pub mode: ArmingMode,
    /// When it armed.
    pub armed_at_s: Option<f64>,
    /// Refused: the preconditions did not hold within the timeout.
    pub refused: bool,
    /// The last evaluation of each precondition: name, held, the figure (None: not measured).
    /// Empty where arming is not required (a virtual bus): none is evaluated.
    pub preconditions: Vec<(String, bool, Option<f64>)>,
}

impl Arming {
    /// A state machine; armed from the start when arming is not required.
    pub fn new(mode: ArmingMode, cfg: ArmingConfig) -> Self {
        Arming {
            mode,
            cfg,
            armed_at_s: (mode == ArmingMode::NotRequired).then_some(0.0),
            refused: false,
            streak: 0,
            last: PRECONDITIONS.map(|name| Precondition {
                name,
                ok: false,
                value: f64::NAN,
            }),
        }
    }

    /// Whether torque may be commanded.
    pub fn armed(&self) -> bool {
        self.armed_at_s.is_some()
    }

    /// The last evaluation.
    pub fn preconditions(&self) -> &[Precondition; PRECONDITIONS.len()] {
        &self.last
    }

    /// One cycle at `t_s`.
    pub fn step(&mut self, t_s: f64, v: &PreView) -> ArmDecision {
        if self.armed() {
            return ArmDecision::Armed;
        }
        if self.refused {
            return ArmDecision::Wait;
        }
        let state_ok = matches!(
            v.state,
            Some(InverterState::Init | InverterState::Disabled | InverterState::Ready)
        );
        let fault = v.state == Some(InverterState::Fault) || v.faults.is_some_and(|f| f != 0.0);
        let dc_ok = v
            .dc_voltage_v
            .is_none_or(|u| (self.cfg.dc_voltage_min_v..=self.cfg.dc_voltage_max_v).contains(&u));
        let results = [
            (v.status_fresh, f64::from(u8::from(v.status_fresh))),
            (v.status_valid, f64::from(u8::from(v.status_valid))),
            (!fault, v.faults.unwrap_or(f64::from(u8::from(fault)))),
            (state_ok, v.state.map_or(f64::NAN, |s| f64::from(s.code()))),
            (dc_ok, v.dc_voltage_v.unwrap_or(f64::NAN)),
            (v.margin.0 >= v.margin.1, v.margin.0),
            (
                v.engine_status_valid,
                f64::from(u8::from(v.engine_status_valid)),
            ),
        ];
        for (p, (ok, value)) in self.last.iter_mut().zip(results) {
            p.ok = ok;
            p.value = value;
        }
        if self.last.iter().all(|p| p.ok) {
            self.streak += 1;
        } else {
            self.streak = 0;
        }
        // Unconfirmed: the preconditions are evaluated (and reported), never acted on.
        if self.mode == ArmingMode::Unconfirmed {
            return ArmDecision::Wait;
        }
        if self.streak >= self.cfg.precondition_cycles.max(1) {
            self.armed_at_s = Some(t_s);
            return ArmDecision::Arm;
        }
        if t_s >= self.cfg.timeout_s {
            self.refused = true;
            return ArmDecision::Refuse;
        }
        ArmDecision::Wait
    }

    /// For the report (allocates).
    pub fn report(&self) -> ArmingReport {
        ArmingReport {
            mode: self.mode,
            armed_at_s: self.armed_at_s,
            refused: self.refused,
            preconditions: self
                .last
                .iter()
                .filter(|_| self.mode != ArmingMode::NotRequired)
                .map(|p| {
                    (
                        p.name.to_string(),
                        p.ok,
                        p.value.is_finite().then_some(p.value),
                    )
                })
                .collect(),
        }
    }
}

/// Clamps counted by the envelope.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct EnvelopeCounts {
    /// Requests clamped to `max_torque_nm`.
    pub torque_clamped: u64,
    /// Requests limited by `max_torque_rate_nm_s`.
    pub rate_clamped: u64,
    /// Requests zeroed above `max_bsg_speed_rpm`.
    pub overspeed_zeroed: u64,
    /// Breaches that disarmed (time in torque control).
    pub breaches: u64,
}

/// The envelope in the output stage.
#[derive(Debug, Clone)]
pub struct Envelope {
    max_torque_nm: f64,
    cfg: EnvelopeConfig,
    last_nm: f64,
    torque_time_s: f64,
    /// Counts.
    pub counts: EnvelopeCounts,
}

impl Envelope {
    /// An envelope; `inverter_max_nm` is the default torque limit.
    pub fn new(cfg: EnvelopeConfig, inverter_max_nm: f64) -> Self {
        Envelope {
            max_torque_nm: cfg.max_torque_nm.unwrap_or(inverter_max_nm),
            cfg,
            last_nm: 0.0,
            torque_time_s: 0.0,
            counts: EnvelopeCounts::default(),
        }
    }

    /// Cycles of the disarm sequence.
    pub fn disarm_cycles(&self) -> u32 {
        self.cfg.disarm_cycles
    }

    /// Applies the envelope to a request over one cycle of `dt_s`; `Err` is a breach (disarm).
    pub fn apply(
        &mut self,
        torque_nm: f64,
        bsg_speed_rpm: f64,
        torque_on: bool,
        dt_s: f64,
    ) -> Result<f64, &'static str> {
        // A request with the torque off is zero at once, not ramped down: the rate limit keeps
        // torque from jumping at the belt; it never holds torque up in a safe state or a stop.
        if !torque_on {
            self.last_nm = 0.0;
            return Ok(0.0);
        }
        let mut t = if torque_nm.is_finite() {
            torque_nm
        } else {
            0.0
        };
        if t.abs() > self.max_torque_nm {
            t = t.clamp(-self.max_torque_nm, self.max_torque_nm);
            self.counts.torque_clamped += 1;
        }
        if let Some(r) = self.cfg.max_torque_rate_nm_s {
            let step = r * dt_s;
            let limited = t.clamp(self.last_nm - step, self.last_nm + step);
            if limited != t {
                self.counts.rate_clamped += 1;
                t = limited;
            }
        }
        if let Some(n) = self.cfg.max_bsg_speed_rpm {
            let over = bsg_speed_rpm.is_nan() || bsg_speed_rpm.abs() > n;
            if over && t != 0.0 {
                self.counts.overspeed_zeroed += 1;
                t = 0.0;
            }
        }
        self.last_nm = t;
        if torque_on && t != 0.0 {
            self.torque_time_s += dt_s;
        }
        if self
            .cfg
            .max_torque_time_s
            .is_some_and(|m| self.torque_time_s > m)
        {
            self.counts.breaches += 1;
            return Err("max-torque-time");
        }
        Ok(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good() -> PreView {
        PreView {
            status_fresh: true,
            status_valid: true,
            state: Some(InverterState::Ready),
            faults: Some(0.0),
            dc_voltage_v: Some(48.0),
            margin: (0.02, 0.01),
            engine_status_valid: true,
        }
    }

    #[test]
    fn arms_after_n_good_cycles_and_a_bad_one_restarts_the_count() {
        let cfg = ArmingConfig {
            precondition_cycles: 5,
            ..Default::default()
        };
        let mut a = Arming::new(ArmingMode::Confirmed, cfg);
        for k in 0..4 {
            assert_eq!(a.step(k as f64 * 0.01, &good()), ArmDecision::Wait);
        }
        let bad = PreView {
            dc_voltage_v: Some(60.0),
            ..good()
        };
        assert_eq!(a.step(0.04, &bad), ArmDecision::Wait);
        assert!(!a.preconditions()[4].ok);
        for k in 0..4 {
            assert_eq!(a.step(0.05 + k as f64 * 0.01, &good()), ArmDecision::Wait);
        }
        assert_eq!(a.step(0.09, &good()), ArmDecision::Arm);
        assert!(a.armed());
        assert_eq!(a.step(0.10, &bad), ArmDecision::Armed);
    }

    #[test]
    fn refuses_in_time_names_the_failures_and_never_arms_unconfirmed() {
        let mut a = Arming::new(ArmingMode::Confirmed, ArmingConfig::default());
        let unstable = PreView {
            margin: (-0.87, 0.01),
            ..good()
        };
        let mut d = ArmDecision::Wait;
        let mut t = 0.0;
        while d == ArmDecision::Wait {
            d = a.step(t, &unstable);
            t += 0.01;
        }
        assert_eq!(d, ArmDecision::Refuse);
        assert!((t - 3.01).abs() < 0.02, "at the timeout: {t}");
        let failed: Vec<&str> = a
            .preconditions()
            .iter()
            .filter(|p| !p.ok)
            .map(|p| p.name)
            .collect();
        assert_eq!(failed, ["tuning-stable"]);
        let mut u = Arming::new(ArmingMode::Unconfirmed, ArmingConfig::default());
        assert!((0..1000).all(|k| u.step(k as f64 * 0.01, &good()) == ArmDecision::Wait));
        for bad in [
            PreView {
                state: Some(InverterState::Fault),
                ..good()
            },
            PreView {
                state: Some(InverterState::TorqueControl),
                ..good()
            },
            PreView {
                faults: Some(1.0),
                ..good()
            },
            PreView {
                status_fresh: false,
                ..good()
            },
            PreView {
                state: None,
                ..good()
            },
            // No engine status: a start would crank blind.
            PreView {
                engine_status_valid: false,
                ..good()
            },
        ] {
            let mut a = Arming::new(ArmingMode::Confirmed, ArmingConfig::default());
            assert!(
                (0..200).all(|k| a.step(k as f64 * 0.01, &bad) == ArmDecision::Wait),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn the_envelope_clamps_counts_and_breaches() {
        let mut e = Envelope::new(
            EnvelopeConfig {
                max_torque_nm: Some(50.0),
                max_torque_rate_nm_s: Some(1000.0),
                max_bsg_speed_rpm: Some(15000.0),
                max_torque_time_s: Some(0.05),
                disarm_cycles: 3,
            },
            75.0,
        );
        assert_eq!(
            e.apply(70.0, 0.0, true, 0.01),
            Ok(10.0),
            "rate: 10 N m per 10 ms"
        );
        for _ in 0..3 {
            e.apply(70.0, 0.0, true, 0.01).unwrap();
        }
        assert_eq!(
            e.apply(70.0, 0.0, true, 0.01).unwrap(),
            50.0,
            "clamped to 50"
        );
        assert_eq!(
            e.apply(20.0, 16000.0, true, 0.01),
            Ok(0.0),
            "zero above the speed"
        );
        assert!(e.apply(f64::NAN, 0.0, true, 0.01).is_ok_and(|t| t == 0.0));
        assert_eq!(e.apply(5.0, 0.0, true, 0.01), Err("max-torque-time"));
        let c = e.counts;
        assert!(
            c.torque_clamped >= 2
                && c.rate_clamped >= 3
                && c.overspeed_zeroed == 1
                && c.breaches == 1,
            "{c:?}"
        );
    }

    #[test]
    fn torque_off_is_zero_at_once_whatever_the_rate_limit() {
        // A safe state entered at 50 N m: the request sent with the torque off is 0 in that
        // very cycle, not 40, 30, ... down the 10 N m-per-cycle ramp; and the next torque on
        // ramps up from 0 again.
        let mut e = Envelope::new(
            EnvelopeConfig {
                max_torque_nm: None,
                max_torque_rate_nm_s: Some(1000.0),
                max_bsg_speed_rpm: None,
                max_torque_time_s: None,
                disarm_cycles: 3,
            },
            75.0,
        );
        for _ in 0..5 {
            e.apply(50.0, 0.0, true, 0.01).unwrap();
        }
        assert_eq!(e.apply(50.0, 0.0, true, 0.01), Ok(50.0));
        assert_eq!(e.apply(0.0, 0.0, false, 0.01), Ok(0.0));
        assert_eq!(
            e.apply(50.0, 0.0, false, 0.01),
            Ok(0.0),
            "off: zero whatever is asked"
        );
        assert_eq!(e.apply(50.0, 0.0, true, 0.01), Ok(10.0));
    }
}
