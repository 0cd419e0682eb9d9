//! The offline simulator: plant and ECU in one thread, faster than real time.
//!
//! Time advances in integer ticks of the plant substep (`1/sim.substep_hz`), so scheduling is
//! exact. Two links (`bus.link`):
//! - `dbc`: the plant and ECU nodes ([`crate::node`]) exchange real frames encoded with the DBC
//!   over an in-process bus at the DBC's cycle times: the exact codec, E2E and monitor code the
//!   real-time processes run. Each plant I/O step (every `bus.plant_cycle_s`) receives the
//!   requests, sends the status of that instant, and the physics then runs to the next step;
//!   the ECU runs every `ecu.cycle_s`. A speed sampled at t thus drives torque from
//!   t + plant cycle (+ `bus.latency_s`).
//! - `direct`: values passed straight, the ECU's commands reaching the plant
//!   `ecu.loop_delay_s` later: the paper's fast loop, which no CAN bus could carry.

pub mod band;
pub mod metrics;
pub mod output;
pub mod plot;
pub mod vibration;

use std::collections::VecDeque;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use serde::Serialize;

use crate::config::{LinkKind, Scenario, TuningKind};
use crate::ecu::tuning::{Tuning, TuningError};
use crate::ecu::{Ecu, EcuInputs, EcuState};
use crate::faults::FaultScenario;
use crate::node::ecu::EcuNode;
use crate::node::plant::PlantNode;
use crate::plant::engine::EngineState;
use crate::plant::{Plant, PlantInputs, PlantOutputs};
use crate::rt::runner::{self, Event, RunConfig, Task, TaskReport};
use crate::rt::SimClock;
pub use crate::trace::TraceRow;
use crate::trace::{EcuRow, TraceRecord};
pub use vibration::{VibrationSummary, BELT_BAND_HZ};

/// A simulation that cannot run.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The tuning cannot be computed.
    #[error(transparent)]
    Tuning(#[from] TuningError),
    /// The DBC cannot be used.
    #[error(transparent)]
    Dbc(#[from] crate::dbc::DbcError),
    /// The DBC files or their `[bus.e2e]` configuration cannot be used.
    #[error(transparent)]
    DbcLoad(#[from] crate::config::DbcLoadError),
    /// A role the DBC cannot serve.
    #[error(transparent)]
    Role(#[from] crate::node::RoleError),
    /// A node could not be built.
    #[error("{0}")]
    Node(String),
    /// Periods that do not fit the substep grid.
    #[error("{}: key `{key}`: {message}", file.display())]
    Timing {
        /// The scenario file.
        file: std::path::PathBuf,
        /// Dotted key.
        key: &'static str,
        /// Why.
        message: String,
    },
}

impl SimError {
    /// Errors in what the user gave (config, DBC, roles), as opposed to failures of the run.
    pub fn is_input_error(&self) -> bool {
        !matches!(self, SimError::Node(_))
    }
}

/// Figures of a drive.
#[derive(Debug, Clone, Serialize)]
pub struct VehicleSummary {
    /// Top speed reached.
    pub max_speed_kmh: f64,
    /// Speed at the end.
    pub final_speed_kmh: f64,
    /// State of charge at the start and end (%).
    pub soc_start_pct: f64,
    /// At the end.
    pub soc_end_pct: f64,
    /// Time in each drive state (boost, fill, recuperation, engine-off), s.
    pub boost_s: f64,
    /// Time filling.
    pub fill_s: f64,
    /// Time recuperating.
    pub recuperation_s: f64,
    /// Time with the engine stopped by start/stop.
    pub engine_off_s: f64,
    /// Automatic engine stops and BSG restarts.
    pub engine_stops: u32,
    /// Upshifts.
    pub upshifts: u32,
}

impl VehicleSummary {
    /// From a car trace; with the 10 → 80 km/h launch time if it happened.
    pub fn of(trace: &[TraceRow]) -> (Self, Option<f64>) {
        let first = trace.first().copied().unwrap_or_default();
        let last = trace.last().copied().unwrap_or_default();
        let mut v = VehicleSummary {
            max_speed_kmh: 0.0,
            final_speed_kmh: last.vehicle_speed_kmh,
            soc_start_pct: first.soc_pct,
            soc_end_pct: last.soc_pct,
            boost_s: 0.0,
            fill_s: 0.0,
            recuperation_s: 0.0,
            engine_off_s: 0.0,
            engine_stops: 0,
            upshifts: 0,
        };
        for w in trace.windows(2) {
            let (a, b) = (&w[0], &w[1]);
            let dt = b.t_s - a.t_s;
            v.max_speed_kmh = v.max_speed_kmh.max(b.vehicle_speed_kmh);
            match b.ecu_state {
                6 => v.boost_s += dt,
                7 => v.fill_s += dt,
                8 => v.recuperation_s += dt,
                9 => v.engine_off_s += dt,
                _ => {}
            }
            v.engine_stops += u32::from(b.ecu_state == 9 && a.ecu_state != 9);
            v.upshifts += u32::from(b.gear > a.gear && a.gear > 0);
        }
        // From the later of the last time below 10 km/h and the driver's request for more than
        // 10 km/h (a car creeping at 10.5 km/h starts when asked), to the first time at 80.
        let t80 = trace.iter().position(|r| r.vehicle_speed_kmh >= 80.0);
        let launch = t80.and_then(|i| {
            let below = trace[..i].iter().rposition(|r| r.vehicle_speed_kmh < 10.0);
            let asked = trace[..i].iter().rposition(|r| r.target_kmh <= 10.0);
            let t10 = below.max(asked)?;
            Some(trace[i].t_s - trace[t10].t_s)
        });
        (v, launch)
    }
}

/// Slip figures of a run on the slip belt.
#[derive(Debug, Clone, Serialize)]
pub struct BeltSummary {
    /// Largest slip at the BSG pulley (magnitude, %).
    pub peak_slip_bsg_pct: f64,
    /// Largest slip at the crank pulley.
    pub peak_slip_crank_pct: f64,
    /// When the largest slip (either pulley) occurred.
    pub peak_slip_t_s: f64,
    /// Time with either contact sliding.
    pub slipping_s: f64,
    /// Lowest span tension.
    pub min_span_tension_n: f64,
    /// Highest span tension.
    pub max_span_tension_n: f64,
    /// While the ECU boosts (car scenarios; None without a boost): the largest tension
    /// difference the belt carries, the lowest slack-span tension, the largest slip.
    pub boost: Option<BoostBelt>,
}

/// The belt while the BSG boosts.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct BoostBelt {
    /// Largest |T1 − T2|, N.
    pub max_tension_difference_n: f64,
    /// Crank speed at that moment.
    pub at_crank_rpm: f64,
    /// Lowest span tension while boosting.
    pub min_span_tension_n: f64,
    /// Largest slip at either pulley while boosting, %.
    pub peak_slip_pct: f64,
}

impl BeltSummary {
    /// From a trace on the slip belt.
    pub fn of(trace: &[TraceRow]) -> Self {
        let mut b = BeltSummary {
            peak_slip_bsg_pct: 0.0,
            peak_slip_crank_pct: 0.0,
            peak_slip_t_s: 0.0,
            slipping_s: 0.0,
            min_span_tension_n: f64::INFINITY,
            max_span_tension_n: f64::NEG_INFINITY,
            boost: None,
        };
        let mut prev_t = None;
        for r in trace {
            if r.ecu_state == crate::ecu::EcuState::Boost.code() {
                let d = (r.span_tension_n[0] - r.span_tension_n[1]).abs();
                let lo = r.span_tension_n[0].min(r.span_tension_n[1]);
                let slip = r.slip_bsg_pct.abs().max(r.slip_crank_pct.abs());
                let b = b.boost.get_or_insert(BoostBelt {
                    max_tension_difference_n: d,
                    at_crank_rpm: crate::rad_s_to_rpm(r.omega_ice_rad_s),
                    min_span_tension_n: lo,
                    peak_slip_pct: slip,
                });
                if d > b.max_tension_difference_n {
                    b.max_tension_difference_n = d;
                    b.at_crank_rpm = crate::rad_s_to_rpm(r.omega_ice_rad_s);
                }
                b.min_span_tension_n = b.min_span_tension_n.min(lo);
                b.peak_slip_pct = b.peak_slip_pct.max(slip);
            }
            let (sb, sc) = (r.slip_bsg_pct.abs(), r.slip_crank_pct.abs());
            if sb.max(sc) > b.peak_slip_bsg_pct.max(b.peak_slip_crank_pct) {
                b.peak_slip_t_s = r.t_s;
            }
            b.peak_slip_bsg_pct = b.peak_slip_bsg_pct.max(sb);
            b.peak_slip_crank_pct = b.peak_slip_crank_pct.max(sc);
            if let Some(p) = prev_t {
                if sb > 0.0 || sc > 0.0 {
                    b.slipping_s += r.t_s - p;
                }
            }
            prev_t = Some(r.t_s);
            for t in r.span_tension_n {
                b.min_span_tension_n = b.min_span_tension_n.min(t);
                b.max_span_tension_n = b.max_span_tension_n.max(t);
            }
        }
        b
    }
}

/// The figures of one run, written as summary.json.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Tuning used and its checks.
    pub tuning: Tuning,
    /// Free belt resonance Ω0 (eq. 12).
    pub omega0_rad_s: f64,
    /// Resonance with the crank locked, Ω01.
    pub omega01_rad_s: f64,
    /// Resonance with the BSG locked, Ω02.
    pub omega02_rad_s: f64,
    /// First time the crank reaches 750 rpm.
    pub t_750rpm_s: Option<f64>,
    /// First time the engine runs (fired).
    pub t_fire_s: Option<f64>,
    /// Time the ECU released speed control.
    pub release_s: Option<f64>,
    /// Belt vibration during the start (the primary figure): RMS of the belt torque band-passed
    /// to the belt's band (4-40 Hz, zero phase) while the BSG speed controller cranks, from the
    /// start to the release ([`VibrationSummary`]).
    pub start_vibration_nm: Option<f64>,
    /// The same over the 0.6 s after the release.
    pub residual_vibration_nm: Option<f64>,
    /// The old measure, labelled: belt torque minus the torque a rigid belt would carry under
    /// the same torques, while cranking. It counts the inverter's torque chatter as vibration
    /// (the rigid-belt torque follows the BSG torque, 2.14 × it): meaningful only where the BSG
    /// torque is smooth.
    pub start_vibration_rigid_ref_nm: Option<f64>,
    /// The old measure after release, to the end of the run.
    pub residual_vibration_rigid_ref_nm: Option<f64>,
    /// Band-passed belt vibration by band and window, and the inverter's own stress.
    pub vibration: VibrationSummary,
    /// Largest |belt torque|.
    pub peak_belt_torque_nm: f64,
    /// Engine running at the end of the run.
    pub engine_running_at_end: bool,
    /// Mean crank speed over the last 0.1 s.
    pub final_crank_speed_rpm: f64,
    /// Lowest crank speed after the release: the dip while the idle governor takes over the
    /// load the BSG stops carrying.
    pub min_crank_after_release_rpm: Option<f64>,
    /// Lowest DC-link voltage at the inverter over the run (the start's sag).
    pub dc_link_min_v: Option<f64>,
    /// The release strategy in force (`[ecu.release]`).
    pub release: crate::ecu::release::ReleaseConfig,
    /// The plant parameters the ECU designed from where they differ from the plant's
    /// (`[ecu.assumed]`; empty: the true ones).
    pub assumed: crate::ecu::params::AssumedPlant,
    /// The ECU's loop closed around the plant that runs (its true parameters): with
    /// `[ecu.assumed]` set, what the model error does to stability and the damping of the
    /// least damped mode in the belt band; without, the design's own loop.
    pub true_loop: Option<crate::ecu::tuning::LoopCheck>,
    /// Engine running at the end with the mean crank speed within 10 % of idle.
    pub idle_held: bool,
    /// The run was stopped because a state went non-finite or beyond 10⁴ rad/s.
    pub diverged: bool,
    /// Simulated seconds per wall-clock second.
    pub realtime_factor: f64,
    /// Simulated time.
    pub simulated_s: f64,
    /// ECU cycle.
    pub ecu_cycle_s: f64,
    /// Loop delay as simulated (rounded to a substep).
    pub loop_delay_s: f64,
    /// Plant substep rate.
    pub substep_hz: f64,
    /// How the plant was integrated (`sim.integrator`; the slip belt always on RK4).
    pub integrator: crate::plant::params::Integrator,
    /// Things a reader must know (unstable tuning, divergence, no start).
    pub warnings: Vec<String>,
    /// Slip and span tensions, for `belt.model = "slip"`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub belt: Option<BeltSummary>,
    /// Launch: from the last time below 10 km/h to the first at 80 km/h (car scenarios).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub time_10_80_kmh_s: Option<f64>,
    /// Launch: mean acceleration over that interval, (80 − 10) km/h / time.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean_accel_10_80_m_s2: Option<f64>,
    /// The drive, for car scenarios.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<VehicleSummary>,
    /// Frames, rejections and timing of both nodes (DBC link only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bus: Option<BusReport>,
}

/// The smallest finite value (None: none).
fn finite_min(x: impl Iterator<Item = f64>) -> Option<f64> {
    x.filter(|v| v.is_finite()).reduce(f64::min)
}

/// A finished run.
#[derive(Debug, Clone)]
pub struct SimRun {
    /// Trace rows at `sim.trace_period_s`.
    pub trace: Vec<TraceRow>,
    /// Summary figures.
    pub summary: Summary,
    /// The ECU's rows, as its process writes ecu-trace.csv (DBC link; empty for `direct`).
    pub ecu_trace: Vec<EcuRow>,
    /// Every frame on the bus with its simulated time, when asked for (`sim --bus-log`).
    pub bus_log: Vec<(f64, crate::bus::Frame)>,
}

fn ticks(s: &Scenario, key: &'static str, period_s: f64, h: f64) -> Result<u64, SimError> {
    let n = (period_s / h).round();
    if n < 1.0 || ((n * h - period_s).abs() > 1e-6 * period_s.max(h)) {
        return Err(SimError::Timing {
            file: s.source.clone(),
            key,
            message: format!("{period_s} s is not a whole number of plant substeps ({h} s)"),
        });
    }
    Ok(n as u64)
}

/// Collects trace rows and run events, the same for both links.
struct Recorder {
    mech: crate::plant::belt::TwoMass,
    trace_every: u64,
    trace: Vec<TraceRow>,
    /// The ECU node's own rows (DBC link).
    ecu_rows: Vec<EcuRow>,
    t_fire: Option<f64>,
    diverged: bool,
    /// Every frame each node received, with the simulated time (`sim --bus-log`).
    bus_log: Option<Vec<(f64, crate::bus::Frame)>>,
}

/// A node's bus that records what the node receives (offline: allocation is allowed here).
struct Tap<'a> {
    inner: &'a mut dyn crate::bus::Bus,
    clock: SimClock,
    log: Vec<(f64, crate::bus::Frame)>,
}

impl crate::bus::Bus for Tap<'_> {
    fn send(&mut self, frame: &crate::bus::Frame) -> Result<(), crate::bus::BusError> {
        self.inner.send(frame)
    }
    fn try_recv(&mut self) -> Result<Option<crate::bus::Frame>, crate::bus::BusError> {
        let f = self.inner.try_recv()?;
        if let Some(f) = &f {
            self.log.push((
                crate::rt::clock::Clock::now_ns(&self.clock) as f64 * 1e-9,
                *f,
            ));
        }
        Ok(f)
    }
    fn status(&self) -> crate::bus::BusStatus {
        self.inner.status()
    }
}

impl Recorder {
    /// Records after a substep; returns false when the run must stop (divergence).
    fn after_step(
        &mut self,
        tick: u64,
        po: &PlantOutputs,
        applied: &PlantInputs,
        ctl: (f64, EcuState, bool),
    ) -> bool {
        if self.t_fire.is_none() && po.engine_state == Some(EngineState::Running) {
            self.t_fire = Some(po.t_s);
        }
        if (tick + 1) % self.trace_every == 0 {
            self.trace
                .push(TraceRow::from_plant(po, applied, &self.mech, ctl));
        }
        let finite = po.omega_bsg_rad_s.is_finite() && po.omega_ice_rad_s.is_finite();
        if !finite || po.omega_bsg_rad_s.abs() > 1e4 || po.omega_ice_rad_s.abs() > 1e4 {
            self.diverged = true;
            return false;
        }
        true
    }
}

/// The loop's trace sink offline: plant rows and ECU rows apart.
struct SplitTrace {
    plant: Vec<TraceRow>,
    ecu: Vec<EcuRow>,
}

impl runner::Sink<TraceRecord> for SplitTrace {
    fn push(&mut self, item: TraceRecord) {
        match item {
            TraceRecord::Plant(row) => self.plant.push(row),
            TraceRecord::Ecu(row) => self.ecu.push(row),
        }
    }
}

/// A figure below a limit, with the decimals it takes to read as below it (0.00997 against
/// 0.01 is 0.00997, not 0.0100): at least 4.
pub fn fmt_below(x: f64, limit: f64) -> String {
    (4..=12)
        .map(|d| format!("{x:.d$}"))
        .find(|t| t.parse::<f64>().is_ok_and(|y| y < limit))
        .unwrap_or_else(|| format!("{x}"))
}

/// Writes a vector's reserved capacity once, so its pages are mapped before the loop: reserved
/// memory is only address space until first written, and the loop would otherwise take a page
/// fault every 4 KiB of trace (what `mlockall` spares a real-time process).
fn prefault<T: Copy + Default>(v: &mut Vec<T>) {
    let n = v.len();
    v.resize(v.capacity(), T::default());
    v.truncate(n);
}

/// Runs the plant and ECU nodes through the runner on a simulated clock over an in-process bus
/// (the real-time processes' loop, with time made exact); fills the recorder's trace with the
/// plant's rows, the ECU's columns merged in. Returns the two loops' reports and the wall time.
fn run_link(
    s: &Scenario,
    pnode: &mut PlantNode,
    enode: &mut EcuNode,
    rec: &mut Recorder,
    faults: Option<(&crate::dbc::Database, &FaultScenario)>,
) -> Result<(Vec<TaskReport>, f64, Option<crate::faults::hub::HubLog>), SimError> {
    let ns = |x: f64| (x * 1e9).round() as i64;
    let mut clock = SimClock::new(0);
    // Over the fault gateway (side A the ECU, B the plant), or a plain in-process hub.
    let mut plain;
    let mut gw;
    let (pbus, ebus, handle): (&mut dyn crate::bus::Bus, &mut dyn crate::bus::Bus, _) = match faults
    {
        Some((db, sc)) => {
            gw = crate::faults::hub::hub(db, sc, clock.clone(), s.bus.latency_s);
            (&mut gw.1, &mut gw.0, Some(gw.2))
        }
        None => {
            plain = crate::bus::inproc::hub(2, 1024, Some((clock.clone(), ns(s.bus.latency_s))));
            let (p, e) = plain.split_at_mut(1);
            (&mut p[0], &mut e[0], None)
        }
    };
    let logging = rec.bus_log.is_some();
    let mut ptap = Tap {
        inner: pbus,
        clock: clock.clone(),
        log: Vec::new(),
    };
    let mut etap = Tap {
        inner: ebus,
        clock: clock.clone(),
        log: Vec::new(),
    };
    let (pbus, ebus): (&mut dyn crate::bus::Bus, &mut dyn crate::bus::Bus) = if logging {
        (&mut ptap, &mut etap)
    } else {
        (ptap.inner, etap.inner)
    };
    // Each node's rows into their own vector: an ECU row then takes its own size, not the
    // plant row's (the enum's), and nothing is sorted out after the loop.
    let rows = |per_s: f64| (s.scenario.duration_s * per_s * 1.05) as usize + 16;
    let mut trace = SplitTrace {
        plant: std::mem::take(&mut rec.trace),
        ecu: Vec::with_capacity(rows(1.0 / s.ecu.cycle_s)),
    };
    trace.plant.reserve(rows(1.0 / s.sim.trace_period_s));
    prefault(&mut trace.plant);
    prefault(&mut trace.ecu);
    let mut events: Vec<Event> = Vec::with_capacity(256);
    let cfg = RunConfig {
        start_ns: 0,
        end_s: Some(s.scenario.duration_s),
        bus_fail_s: f64::INFINITY,
        deactivate_max_cycles: 16,
    };
    let wall = Instant::now();
    let reports = {
        let mut tasks = [
            Task {
                node: pnode,
                bus: pbus,
                period_ns: ns(s.bus.plant_cycle_s),
                phase_ns: 0,
            },
            Task {
                node: enode,
                bus: ebus,
                period_ns: ns(s.ecu.cycle_s),
                phase_ns: 0,
            },
        ];
        runner::run(
            &mut clock,
            &mut tasks,
            &cfg,
            &AtomicBool::new(false),
            &mut trace,
            &mut events,
        )
    };
    let wall_s = wall.elapsed().as_secs_f64();
    // Offline, the loop's events are detail: debug level.
    events
        .iter()
        .for_each(|e| crate::rt::process::log_event_at(e, true));
    rec.trace = trace.plant;
    let ecu_rows = trace.ecu;
    rec.diverged = reports[0].exit == runner::LoopExit::Diverged;
    rec.t_fire = pnode.plant.t_fire_s();
    crate::trace::merge_ecu(&mut rec.trace, &ecu_rows);
    rec.ecu_rows = ecu_rows;
    if let Some(log) = &mut rec.bus_log {
        log.append(&mut ptap.log);
        log.append(&mut etap.log);
        log.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    Ok((reports, wall_s, handle.map(|h| h.take_log())))
}

/// Reports of the two bus nodes of a run over the DBC link.
#[derive(Debug, Clone, Serialize)]
pub struct BusReport {
    /// DBC file.
    pub dbc: String,
    /// Frames rejected by either node's monitor.
    pub frames_rejected: u64,
    /// Frames either node could not send.
    pub frames_not_sent: u64,
    /// The plant node.
    pub plant: crate::node::plant::PlantNodeReport,
    /// The ECU node.
    pub ecu: crate::node::ecu::EcuNodeReport,
    /// The plant's loop (exit, timing, time in each inverter state).
    pub plant_loop: TaskReport,
    /// The ECU's loop (exit, timing, time in each ECU state).
    pub ecu_loop: TaskReport,
}

/// Runs a scenario with a tuning.
pub fn run(s: &Scenario, kind: TuningKind) -> Result<SimRun, SimError> {
    run_with_faults(s, kind, None).map(|r| r.0)
}

/// What a run through the offline fault gateway did: its log, and each node's monitor verdicts
/// (index 0 the ECU's, side A; 1 the plant's, side B).
#[derive(Debug, Clone)]
pub struct FaultRun {
    /// The gateway's log.
    pub log: crate::faults::hub::HubLog,
    /// Every verdict and timeout of the ECU's and the plant's monitors.
    pub verdicts: [Vec<crate::dbc::monitor::Logged>; 2],
}

/// Runs a scenario with a tuning, with a fault scenario applied between the nodes (the DBC link
/// only: faults act on frames).
pub fn run_with_faults(
    s: &Scenario,
    kind: TuningKind,
    faults: Option<&FaultScenario>,
) -> Result<(SimRun, Option<FaultRun>), SimError> {
    run_logged(s, kind, faults, false)
}

/// [`run_with_faults`], and with `bus_log` every frame either node received, in time order, in
/// [`SimRun::bus_log`] (the DBC link only; what a listener on the wire behind the gateway sees).
pub fn run_logged(
    s: &Scenario,
    kind: TuningKind,
    faults: Option<&FaultScenario>,
    bus_log: bool,
) -> Result<(SimRun, Option<FaultRun>), SimError> {
    if faults.is_some() && s.bus.link != LinkKind::Dbc {
        return Err(SimError::Timing {
            file: s.source.clone(),
            key: "bus.link",
            message: "a fault scenario acts on frames: it needs bus.link = \"dbc\"".into(),
        });
    }
    let mut fault_run = None;
    let mut link_warnings = Vec::new();
    let h = 1.0 / s.sim.substep_hz;
    let ecu_every = ticks(s, "ecu.cycle_s", s.ecu.cycle_s, h)?;
    let trace_every = ((s.sim.trace_period_s / h).round() as u64).max(1);
    let n_ticks = (s.scenario.duration_s / h).round() as u64;
    let mut rec = Recorder {
        mech: crate::plant::belt::TwoMass::new(&s.plant_params()),
        trace_every,
        // Grown as needed beyond a first million rows: the capacity is a hint, not a promise.
        trace: Vec::with_capacity(((n_ticks / trace_every + 1) as usize).min(1 << 20)),
        ecu_rows: Vec::new(),
        t_fire: None,
        diverged: false,
        bus_log: bus_log.then(Vec::new),
    };
    // Set-up (DBC parsing, tables) is not part of the real-time factor: each branch times its loop.
    let (tuning, release, po, loop_delay_s, bus, wall_s) = match s.bus.link {
        LinkKind::Direct => {
            let delay_ticks = (s.ecu.loop_delay_s / h).round() as u64;
            let mut plant = Plant::new(&s.plant_params());
            let mut ecu = Ecu::new(&s.ecu_params(), kind)?;
            let mut pending: VecDeque<(u64, PlantInputs, (f64, EcuState, bool))> =
                VecDeque::with_capacity((delay_ticks / ecu_every + 2) as usize);
            let mut applied = PlantInputs::default();
            let mut ctl = (0.0, EcuState::Standby, false);
            let mut po = plant.outputs();
            let wall = Instant::now();
            for tick in 0..n_ticks {
                if tick % ecu_every == 0 {
                    let mut inp = EcuInputs::fresh(
                        po.reported_bsg_speed_rad_s,
                        po.omega_ice_rad_s,
                        po.engine_state == Some(EngineState::Running),
                    );
                    // The car's values as the DBC would carry them, straight.
                    inp.drive = po.vehicle.map(|v| crate::ecu::hybrid::DriveInputs {
                        pedal: v.pedal,
                        brake: v.brake,
                        speed_kmh: v.speed_kmh,
                        clutch: v.clutch,
                        soc: v.soc,
                        engine_torque_nm: po.engine_indicated_nm
                            - plant.engine().friction_nm(po.omega_ice_rad_s),
                        valid: true,
                    });
                    let out = ecu.step(&inp, s.ecu.cycle_s);
                    let cmd = PlantInputs {
                        torque_request_nm: out.torque_request_nm,
                        inverter_enable: out.inverter_enable,
                        fuel_enable: out.fuel_enable,
                        engine_torque_request_nm: out.engine_torque_request_nm,
                    };
                    pending.push_back((
                        tick + delay_ticks,
                        cmd,
                        (out.speed_ref_rad_s, out.state, out.saturated),
                    ));
                }
                while pending.front().is_some_and(|p| p.0 <= tick) {
                    if let Some(p) = pending.pop_front() {
                        (applied, ctl) = (p.1, p.2);
                    }
                }
                po = plant.step(&applied, h);
                if !rec.after_step(tick, &po, &applied, ctl) {
                    break;
                }
            }
            let wall_s = wall.elapsed().as_secs_f64();
            (
                ecu.tuning().clone(),
                ecu.release_time_s(),
                po,
                delay_ticks as f64 * h,
                None,
                wall_s,
            )
        }
        LinkKind::Dbc => {
            let db = s.load_dbc()?;
            let roles = s.resolve_roles(&db)?;
            link_warnings = dbc_link_warnings(s, &db, &roles);
            ticks(s, "bus.plant_cycle_s", s.bus.plant_cycle_s, h)?;
            let mut pnode =
                PlantNode::new(&s.plant_node_params(), &db, roles, 0.0).map_err(SimError::Node)?;
            let mut enode = EcuNode::new(&s.ecu_node_params(), &db, roles, kind, 0.0)
                .map_err(SimError::Node)?;
            if faults.is_some() {
                pnode.monitor_mut().log_verdicts();
                enode.monitor_mut().log_verdicts();
            }
            let (link, wall_s, log) = run_link(
                s,
                &mut pnode,
                &mut enode,
                &mut rec,
                faults.map(|f| (&db, f)),
            )?;
            if let Some(log) = log {
                fault_run = Some(FaultRun {
                    log,
                    verdicts: [
                        enode.monitor_mut().take_log(),
                        pnode.monitor_mut().take_log(),
                    ],
                });
            }
            let (pr, er) = (pnode.report(), enode.report());
            let rejected = pr.rx.iter().chain(&er.rx).map(|m| m.rejected).sum();
            let not_sent = pr.stats.tx.send_queue_full
                + pr.stats.tx.send_errors
                + er.stats.tx.send_queue_full
                + er.stats.tx.send_errors;
            let bus = BusReport {
                dbc: s.bus.dbc.display(),
                frames_rejected: rejected,
                frames_not_sent: not_sent,
                plant: pr,
                ecu: er,
                plant_loop: link[0].clone(),
                ecu_loop: link[1].clone(),
            };
            // From a speed sample to the torque it causes: the plant reads the request one plant
            // cycle later, plus the link latency.
            let structural = s.bus.plant_cycle_s + (s.bus.latency_s / h).round() * h;
            (
                enode.ecu.tuning().clone(),
                enode.ecu.release_time_s(),
                pnode.plant.outputs(),
                structural,
                Some(bus),
                wall_s,
            )
        }
    };
    let simulated_s = po.t_s;
    let mut summary = summarize(
        s,
        tuning,
        &rec.trace,
        RunFacts {
            t_fire: rec.t_fire,
            release,
            diverged: rec.diverged,
            simulated_s,
            wall_s,
            loop_delay_s,
            running_at_end: po.engine_state == Some(EngineState::Running),
        },
    );
    summary.warnings.extend(s.envelope_warnings());
    summary.warnings.extend(link_warnings);
    if (loop_delay_s - s.ecu.loop_delay_s).abs() > 0.5 * h {
        summary.warnings.push(format!(
            "ecu.loop_delay_s = {} s (used for T_sigma) but the link gives {} s",
            s.ecu.loop_delay_s, loop_delay_s
        ));
    }
    if let Some(b) = &bus {
        // Expected under a fault scenario, a sign of a mismatch (a loop's cycle, a DBC's
        // timeout, a plausibility limit) without one: said either way.
        if b.ecu.safe_entries > 0 {
            summary.warnings.push(format!(
                "the ECU entered its safe state {} time(s) (last reason: {}{}{})",
                b.ecu.safe_entries,
                b.ecu.safe_reason.map_or("?", |r| r.name()),
                b.ecu
                    .safe_cause
                    .as_ref()
                    .map(|c| format!(": {}", c.text))
                    .unwrap_or_default(),
                b.ecu
                    .first_implausible
                    .as_ref()
                    .map(|i| format!("; first implausible speed report: {}", i.describe()))
                    .unwrap_or_default()
            ));
        }
        for (node, tx) in [("plant", &b.plant.stats.tx), ("ECU", &b.ecu.stats.tx)] {
            let lost = tx.send_errors + tx.send_queue_full;
            if lost > 0 {
                summary.warnings.push(format!(
                    "the {node} could not send {lost} frames (a value its DBC signal cannot carry, or the bus refused them): bus.{}.tx",
                    node.to_lowercase()
                ));
            }
        }
    }
    summary.bus = bus;
    Ok((
        SimRun {
            trace: rec.trace,
            summary,
            ecu_trace: rec.ecu_rows,
            bus_log: rec.bus_log.unwrap_or_default(),
        },
        fault_run,
    ))
}

/// What a run knows besides its trace, for [`summarize`].
#[derive(Debug, Clone, Copy)]
pub struct RunFacts {
    /// First time the engine ran.
    pub t_fire: Option<f64>,
    /// Time speed control was released.
    pub release: Option<f64>,
    /// The run was stopped as diverged.
    pub diverged: bool,
    /// Simulated (or run) time.
    pub simulated_s: f64,
    /// Wall time of the loop.
    pub wall_s: f64,
    /// Loop delay as run.
    pub loop_delay_s: f64,
    /// Engine running at the end.
    pub running_at_end: bool,
}

/// Reduces a trace to the summary figures (shared by `sim` and `bench`).
pub fn summarize(s: &Scenario, tuning: Tuning, trace: &[TraceRow], r: RunFacts) -> Summary {
    let m = crate::plant::belt::TwoMass::new(&s.plant_params());
    let (o01, o02, o0) = m.resonances_rad_s();
    let t: Vec<f64> = trace.iter().map(|r| r.t_s).collect();
    let belt: Vec<f64> = trace.iter().map(|r| r.belt_torque_nm).collect();
    let crank: Vec<f64> = trace.iter().map(|r| r.omega_ice_rad_s).collect();
    let begin = s.ecu.start.begin_s;
    let end_crank = r.release.unwrap_or(r.simulated_s);
    let rigid: Vec<f64> = trace.iter().map(|r| r.rigid_belt_torque_nm).collect();
    let start_vib = metrics::deviation_rms(&t, &belt, &rigid, begin, end_crank);
    let residual_vib = r
        .release
        .and_then(|rel| metrics::deviation_rms(&t, &belt, &rigid, rel, f64::INFINITY));
    let hold_from = metrics::first_crossing(
        &t,
        &crank,
        0.95 * crate::rpm_to_rad_s(s.ecu.start.crank_speed_rpm),
    );
    let vib = vibration::summarize(trace, o0, o02, begin, r.release, hold_from, r.simulated_s);
    let tail: Vec<f64> = trace
        .iter()
        .filter(|row| row.t_s > r.simulated_s - 0.1)
        .map(|row| row.omega_ice_rad_s)
        .collect();
    let final_rpm = if tail.is_empty() {
        0.0
    } else {
        crate::rad_s_to_rpm(tail.iter().sum::<f64>() / tail.len() as f64)
    };
    let idle = s.engine.idle_speed_rpm;
    let idle_held = r.running_at_end && (final_rpm - idle).abs() <= 0.1 * idle;
    let t750 = metrics::first_crossing(&t, &crank, crate::rpm_to_rad_s(750.0));
    // The true plant's loop: the same gains and timing, the true belt, inertias, lags and
    // dead time (the tuning's delay less the dead time the ECU assumed, plus the true one).
    let p = s.ecu_params();
    let true_loop = crate::ecu::tuning::check_on(
        &m,
        s.inverter.torque_time_constant_s,
        s.inverter.speed_filter_s,
        &tuning,
        tuning.delay_s - p.dead_time_s + s.inverter.dead_time_s,
    );
    let mut warnings = Vec::new();
    let true_loop = match true_loop {
        Ok(l) => Some(l),
        Err(e) => {
            warnings.push(format!("the loop on the true plant: {e}"));
            None
        }
    };
    if let Some(l) = true_loop.filter(|l| !l.stable) {
        if s.ecu.assumed != crate::ecu::params::AssumedPlant::default() {
            warnings.push(format!(
                "with the plant the ECU assumes ([ecu.assumed]) its loop is unstable on the true plant: largest root |z| = {:.3}",
                l.max_root
            ));
        }
    }
    // Stable, but short of the margin the ECU is to have (the fit to the loop found no gain on
    // its grid with it): arming would refuse it on a bench (`tuning-stable`).
    if tuning.discrete_stable && tuning.stability_margin < s.ecu.min_stability_margin - 1e-9 {
        warnings.push(format!(
            "{} tuning's stability margin at the loop is {}, below ecu.min_stability_margin = {} (gain factor {:.3}{}): arming refuses it on a bench",
            tuning.kind.as_str(),
            fmt_below(tuning.stability_margin, s.ecu.min_stability_margin),
            s.ecu.min_stability_margin,
            tuning.gain_factor,
            if tuning.notch_rad_s.is_some() {
                ", the smallest root the fit to the loop found"
            } else {
                ""
            }
        ));
    }
    if !tuning.discrete_stable {
        warnings.push(format!(
            "{} tuning is unstable at ecu.cycle_s = {} s with loop delay {} s: largest closed-loop root |z| = {:.3}",
            tuning.kind.as_str(),
            s.ecu.cycle_s,
            s.ecu.loop_delay_s,
            tuning.discrete_max_root
        ));
    }
    if r.diverged {
        warnings.push(
            "the run diverged (a speed went non-finite or beyond 1e4 rad/s) and was stopped".into(),
        );
    }
    if t750.is_none() {
        warnings.push("the crank never reached 750 rpm".into());
    }
    if r.release.is_none() {
        // Why, as far as the run shows it: the engine never ran, or the ECU stopped first.
        let release_due_s = s.ecu.start.begin_s + s.ecu.start.release_s;
        warnings.push(if s.scenario.duration_s < release_due_s {
            format!(
                "speed control was never released: the run ends at {} s, before the release at {} s",
                s.scenario.duration_s, release_due_s
            )
        } else if r.t_fire.is_none() {
            "speed control was never released (the engine never fired)".into()
        } else {
            "speed control was never released: the engine fired, but the ECU stopped cranking \
             before the release (see its state and the safe-state warning)"
                .into()
        });
    }
    let drive = s.vehicle.as_ref().map(|_| VehicleSummary::of(trace));
    let launch = drive.as_ref().and_then(|d| d.1);
    Summary {
        time_10_80_kmh_s: launch,
        mean_accel_10_80_m_s2: launch.map(|t| (80.0 - 10.0) / 3.6 / t),
        vehicle: drive.map(|d| d.0),
        belt: (s.belt.model == crate::config::BeltModel::Slip && !trace.is_empty())
            .then(|| BeltSummary::of(trace)),
        scenario: s.scenario.name.clone(),
        tuning,
        omega0_rad_s: o0,
        omega01_rad_s: o01,
        omega02_rad_s: o02,
        t_750rpm_s: t750,
        t_fire_s: r.t_fire,
        release_s: r.release,
        start_vibration_nm: vib.belt_nm.get("start").copied(),
        residual_vibration_nm: vib.belt_nm.get("after_release").copied(),
        start_vibration_rigid_ref_nm: start_vib,
        residual_vibration_rigid_ref_nm: residual_vib,
        vibration: vib,
        peak_belt_torque_nm: belt.iter().fold(0.0, |a, b| a.max(b.abs())),
        engine_running_at_end: r.running_at_end,
        final_crank_speed_rpm: final_rpm,
        true_loop,
        dc_link_min_v: finite_min(trace.iter().map(|r| r.dc_link_v)),
        release: s.ecu.release.clone(),
        assumed: s.ecu.assumed.clone(),
        min_crank_after_release_rpm: r.release.and_then(|rel| {
            finite_min(
                trace
                    .iter()
                    .filter(|row| row.t_s >= rel)
                    .map(|row| crate::rad_s_to_rpm(row.omega_ice_rad_s)),
            )
        }),
        idle_held,
        diverged: r.diverged,
        realtime_factor: if r.wall_s > 0.0 {
            r.simulated_s / r.wall_s
        } else {
            f64::INFINITY
        },
        simulated_s: r.simulated_s,
        ecu_cycle_s: s.ecu.cycle_s,
        loop_delay_s: r.loop_delay_s,
        substep_hz: s.sim.substep_hz,
        integrator: s.sim.integrator,
        warnings,
        bus: None,
    }
}

/// What a scenario says of the inverter that its DBC contradicts (a vendor's DBC attached with
/// the bench's own timing or resolution left in): each a warning in the summary, since the run
/// is still valid for what it is, but not a model of that inverter.
fn dbc_link_warnings(
    s: &Scenario,
    db: &crate::dbc::Database,
    roles: &crate::node::Resolved,
) -> Vec<String> {
    let mut w = roles.warnings(db);
    let Some(b) = roles.get(crate::node::RoleId::BsgSpeed) else {
        return w;
    };
    let m = &db.messages[b.at.msg];
    let sd = &m.signals[b.at.sig];
    if let Some(cycle_s) = m.cycle_s {
        if s.ecu.cycle_s < 0.99 * cycle_s {
            w.push(format!(
                "ecu.cycle_s = {} s is shorter than the {} s DBC cycle of {}, which carries the \
                 BSG speed: the controller sees a new speed every {:.0} of its cycles (a vendor's \
                 loop: set ecu.cycle_s and bus.plant_cycle_s to its cycle)",
                s.ecu.cycle_s,
                cycle_s,
                m.name,
                cycle_s / s.ecu.cycle_s
            ));
        }
    }
    let step_rpm = (b.to_bench(sd.factor) - b.to_bench(0.0)).abs();
    let res = s.inverter.speed_resolution_rpm;
    if step_rpm.is_finite() && step_rpm > 0.0 && (res - step_rpm).abs() > 0.01 * step_rpm {
        w.push(format!(
            "inverter.speed_resolution_rpm = {res} rpm, but {}.{} carries the BSG speed in steps \
             of {step_rpm} rpm: the plant quantises it unlike the DBC (set it to {step_rpm})",
            m.name, sd.name
        ));
    }
    w
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_figure_below_its_limit_reads_below_it() {
        assert_eq!(super::fmt_below(0.00997, 0.01), "0.00997");
        assert_eq!(super::fmt_below(0.0093, 0.01), "0.0093");
        assert_eq!(super::fmt_below(0.00999999, 0.01), "0.00999999");
    }
}
