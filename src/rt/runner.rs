//! The one loop every bus node runs in: the plant and ECU processes, the bench, and the offline
//! simulator's DBC link (there on a [`SimClock`](super::clock::SimClock) over the in-process bus).
//!
//! A [`Node`] computes; the runner does the rest:
//! 1. **deadlines**: each task cycles on its own [`Schedule`] (`start + phase + k·period`); with
//!    several tasks on one clock the earliest deadline runs first (ties in task order), so two
//!    nodes in one thread interleave exactly as two processes on one bus would;
//! 2. **stop conditions**, checked after each wake-up and before the cycle, in this order: the
//!    stop flag (a signal) → [`LoopExit::Signal`]; the end of the scenario (`t ≥ end − period/2`)
//!    → [`LoopExit::EndOfScenario`]; then the node's cycle, which may itself stop the run
//!    ([`Flow::Stop`]: a diverged plant, a disarm); then the bus health (send/receive errors on
//!    every cycle for `bus_fail_s`) → [`LoopExit::BusFailed`];
//! 3. **accounting**: wake-up latency, overruns and missed deadlines, cycles in each of the
//!    node's states ([`Node::state_names`]), every state change as an [`Event`];
//! 4. **the exit path**: whatever ended the loop, every task then runs its safe deactivation
//!    ([`Node::deactivate`]) on its own schedule until the node says it is done (at most
//!    `deactivate_max_cycles`), so an ECU sends its disarm frames on its cycle grid.
//!
//! Nothing in the loop allocates, locks or does I/O: trace rows and events go into [`Sink`]s
//! (lock-free rings to a non-real-time thread in a process, vectors in the offline sim), and a
//! full sink drops and counts.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};

use serde::{Deserialize, Serialize};

use super::clock::Clock;
use super::latency::{LatencySummary, LoopTiming};
use super::schedule::Schedule;
use crate::bus::Bus;
use crate::trace::TraceRecord;

/// Why a loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LoopExit {
    /// The scenario's duration was reached.
    EndOfScenario,
    /// SIGINT or SIGTERM (the stop flag).
    Signal,
    /// The bus failed on every cycle for `bus_fail_s`.
    BusFailed,
    /// The plant's state went non-finite or beyond its bound.
    Diverged,
    /// The node disarmed itself (envelope breach, bus-off, lost preconditions).
    Disarmed,
}

impl LoopExit {
    /// Every exit, in code order.
    pub const ALL: [LoopExit; 5] = [
        LoopExit::EndOfScenario,
        LoopExit::Signal,
        LoopExit::BusFailed,
        LoopExit::Diverged,
        LoopExit::Disarmed,
    ];

    /// Numeric code (process exit codes and traces).
    pub fn code(self) -> u8 {
        self as u8
    }

    /// From a numeric code.
    pub fn from_code(c: u8) -> Option<LoopExit> {
        Self::ALL.get(usize::from(c)).copied()
    }

    /// The name in reports and logs.
    pub fn name(self) -> &'static str {
        match self {
            LoopExit::EndOfScenario => "end-of-scenario",
            LoopExit::Signal => "signal",
            LoopExit::BusFailed => "bus-failed",
            LoopExit::Diverged => "diverged",
            LoopExit::Disarmed => "disarmed",
        }
    }

    /// Whether the run failed (the process exits non-zero).
    pub fn is_failure(self) -> bool {
        matches!(
            self,
            LoopExit::BusFailed | LoopExit::Diverged | LoopExit::Disarmed
        )
    }
}

impl std::fmt::Display for LoopExit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What a node says after its cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Go on.
    Continue,
    /// End the run (every task deactivates).
    Stop(LoopExit),
}

/// Something worth a log line, made in the cycle without formatting: `Copy`, static strings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Event {
    /// Node time.
    pub t_s: f64,
    /// The node's name.
    pub node: &'static str,
    /// What happened.
    pub kind: EventKind,
}

/// Kinds of [`Event`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EventKind {
    /// The node's state changed (names from [`Node::state_names`]).
    State {
        /// From.
        from: &'static str,
        /// To.
        to: &'static str,
    },
    /// A safety reaction with its reason (safe state, latched fault, disarm).
    Safety {
        /// What the node did.
        action: &'static str,
        /// Why.
        reason: &'static str,
    },
    /// A cycle overran; this many deadlines were missed.
    Overrun {
        /// Deadlines skipped.
        missed: u64,
    },
    /// Send or receive errors started (first failing cycle after a good one).
    BusErrors {
        /// The node's running total.
        total: u64,
    },
    /// A notable count (e.g. the first rejected frame of a message).
    Note {
        /// What.
        what: &'static str,
        /// A figure.
        value: f64,
    },
    /// What took an input out of use when the node reacted ([`crate::node::cause`]).
    Cause {
        /// The message.
        message: &'static str,
        /// Why it was out of use (`timed-out`, `state-unmapped`, ...).
        cause: &'static str,
        /// Why its last frame was rejected (`none`: it was not).
        last_frame_rejected: &'static str,
        /// The last accepted frame's age, s (NaN: none), or the state code received.
        value: f64,
    },
    /// The loop ended.
    Exit {
        /// Why.
        exit: LoopExit,
    },
    /// The safe deactivation finished after this many cycles.
    Deactivated {
        /// Cycles.
        cycles: u32,
    },
}

/// Where rows and events go; `push` never blocks or allocates, and a full sink drops and counts.
pub trait Sink<T> {
    /// Takes one item.
    fn push(&mut self, item: T);
    /// Items dropped so far.
    fn dropped(&self) -> u64 {
        0
    }
}

/// A sink into a lock-free ring to another thread.
pub struct RingSink<T> {
    prod: rtrb::Producer<T>,
    dropped: u64,
}

impl<T> RingSink<T> {
    /// A ring of `capacity` items and its consumer side.
    pub fn new(capacity: usize) -> (Self, rtrb::Consumer<T>) {
        let (prod, cons) = rtrb::RingBuffer::new(capacity);
        (RingSink { prod, dropped: 0 }, cons)
    }
}

impl<T> Sink<T> for RingSink<T> {
    fn push(&mut self, item: T) {
        if self.prod.push(item).is_err() {
            self.dropped += 1;
        }
    }
    fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// A sink into a vector (the offline sim: everything in one thread, capacity reserved up front).
impl<T> Sink<T> for Vec<T> {
    fn push(&mut self, item: T) {
        Vec::push(self, item);
    }
}

/// A sink that keeps nothing.
pub struct Discard;

impl<T> Sink<T> for Discard {
    fn push(&mut self, _item: T) {}
}

/// What a node's cycle may write to.
pub struct Out<'a> {
    /// Trace rows.
    pub trace: &'a mut dyn Sink<TraceRecord>,
    /// Events.
    pub events: &'a mut dyn Sink<Event>,
}

/// A bus participant: computes from frames and time; the runner and the bus do the I/O.
pub trait Node {
    /// Short name ("plant", "ecu") for reports and logs.
    fn name(&self) -> &'static str;
    /// Names of the node's states, indexed by [`Node::state`].
    fn state_names(&self) -> &'static [&'static str];
    /// The current state's index.
    fn state(&self) -> usize;
    /// One cycle at node time `t_s`: receive, compute, send what is due, record.
    fn cycle(&mut self, t_s: f64, bus: &mut dyn Bus, out: &mut Out) -> Flow;
    /// Safe deactivation, called on the node's cycle grid after the loop ended (`k` = 0, 1, …)
    /// until it returns false: e.g. zero torque and inverter off for N cycles, then silence.
    fn deactivate(&mut self, t_s: f64, k: u32, bus: &mut dyn Bus, out: &mut Out) -> bool;
    /// Running total of bus send/receive errors (a full transmit queue excluded).
    fn bus_errors(&self) -> u64;
    /// The common start on the clock every node shares (CLOCK_MONOTONIC ns; 0 offline), told
    /// before the first cycle: authenticated messages take their freshness from it.
    fn clock_origin(&mut self, _start_ns: i64) {}
}

/// One node on one bus in a run.
pub struct Task<'a> {
    /// The node.
    pub node: &'a mut dyn Node,
    /// Its bus.
    pub bus: &'a mut dyn Bus,
    /// Cycle.
    pub period_ns: i64,
    /// Offset of its cycle grid from the common start (the ECU reads after the plant sent).
    pub phase_ns: i64,
}

/// Settings of a run.
#[derive(Debug, Clone, Copy)]
pub struct RunConfig {
    /// Common start (first deadline before phases), on the clock.
    pub start_ns: i64,
    /// Stop at this node time (none: until a signal or a node stops it).
    pub end_s: Option<f64>,
    /// A bus failing on every cycle this long ends the run.
    pub bus_fail_s: f64,
    /// Upper bound of deactivation cycles per task.
    pub deactivate_max_cycles: u32,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            start_ns: 0,
            end_s: None,
            bus_fail_s: 1.0,
            deactivate_max_cycles: 100,
        }
    }
}

/// What a task leaves behind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskReport {
    /// Why the loop ended.
    pub exit: LoopExit,
    /// Wake-up latency.
    pub latency: LatencySummary,
    /// Cycles, overruns, missed deadlines.
    pub timing: LoopTiming,
    /// Time in each state, s (cycles × period).
    pub states_s: BTreeMap<String, f64>,
    /// Node time of the last cycle of the loop.
    pub last_t_s: f64,
    /// Deactivation cycles run.
    pub deactivation_cycles: u32,
}

/// Counts bus failures per cycle and says when they have persisted.
struct BusHealth {
    failing_cycles: u64,
    limit: u64,
    last_errors: u64,
}

impl BusHealth {
    fn new(limit_s: f64, period_s: f64) -> Self {
        BusHealth {
            failing_cycles: 0,
            limit: (limit_s / period_s).ceil().max(1.0) as u64,
            last_errors: 0,
        }
    }
    /// (errors started this cycle, failure persisted).
    fn update(&mut self, errors: u64) -> (bool, bool) {
        let failing = errors > self.last_errors;
        let onset = failing && self.failing_cycles == 0;
        self.failing_cycles = if failing { self.failing_cycles + 1 } else { 0 };
        self.last_errors = errors;
        (onset, self.failing_cycles >= self.limit)
    }
}

struct TaskState {
    sched: Schedule,
    period_s: f64,
    health: BusHealth,
    state_cycles: Vec<u64>,
    last_state: usize,
    last_t_s: f64,
}

impl TaskState {
    fn t_s(&self, deadline_ns: i64, start_ns: i64) -> f64 {
        (deadline_ns - start_ns) as f64 * 1e-9
    }
}

/// Runs the tasks on `clock` until a stop condition, then deactivates each; returns one report
/// per task, in order.
pub fn run<C: Clock>(
    clock: &mut C,
    tasks: &mut [Task],
    cfg: &RunConfig,
    stop: &AtomicBool,
    trace: &mut dyn Sink<TraceRecord>,
    events: &mut dyn Sink<Event>,
) -> Vec<TaskReport> {
    // Set-up allocates; the loop below does not.
    let mut st: Vec<TaskState> = tasks
        .iter()
        .map(|t| {
            let period_s = t.period_ns as f64 * 1e-9;
            TaskState {
                sched: Schedule::new(cfg.start_ns + t.phase_ns, t.period_ns),
                period_s,
                health: BusHealth::new(cfg.bus_fail_s, period_s),
                state_cycles: vec![0; t.node.state_names().len().max(1)],
                last_state: t.node.state(),
                last_t_s: 0.0,
            }
        })
        .collect();
    let mut reports = Vec::with_capacity(tasks.len());
    let mut out = Out { trace, events };
    let exit = 'run: loop {
        let Some(i) = (0..st.len()).min_by_key(|&i| st[i].sched.deadline_ns()) else {
            break LoopExit::EndOfScenario;
        };
        let (task, s) = (&mut tasks[i], &mut st[i]);
        let deadline = s.sched.wait(clock);
        let t = s.t_s(deadline, cfg.start_ns);
        if stop.load(Ordering::Relaxed) {
            break LoopExit::Signal;
        }
        if cfg.end_s.is_some_and(|e| t >= e - 0.5 * s.period_s) {
            break LoopExit::EndOfScenario;
        }
        let flow = task.node.cycle(t, task.bus, &mut out);
        s.last_t_s = t;
        let name = task.node.name();
        let now_state = task.node.state();
        if let Some(c) = s.state_cycles.get_mut(now_state) {
            *c += 1;
        }
        if now_state != s.last_state {
            let names = task.node.state_names();
            let label = |k: usize| names.get(k).copied().unwrap_or("?");
            out.events.push(Event {
                t_s: t,
                node: name,
                kind: EventKind::State {
                    from: label(s.last_state),
                    to: label(now_state),
                },
            });
            s.last_state = now_state;
        }
        let (onset, failed) = s.health.update(task.node.bus_errors());
        if onset {
            out.events.push(Event {
                t_s: t,
                node: name,
                kind: EventKind::BusErrors {
                    total: task.node.bus_errors(),
                },
            });
        }
        let missed_before = s.sched.timing.missed_deadlines;
        s.sched.done(clock.now_ns());
        let missed = s.sched.timing.missed_deadlines - missed_before;
        if missed > 0 {
            out.events.push(Event {
                t_s: t,
                node: name,
                kind: EventKind::Overrun { missed },
            });
        }
        match flow {
            Flow::Stop(e) => break 'run e,
            Flow::Continue if failed => break 'run LoopExit::BusFailed,
            Flow::Continue => {}
        }
    };
    // The exit path: every task deactivates on its own grid, whatever ended the loop.
    for (task, s) in tasks.iter_mut().zip(&mut st) {
        out.events.push(Event {
            t_s: s.last_t_s,
            node: task.node.name(),
            kind: EventKind::Exit { exit },
        });
        let mut k = 0;
        while k < cfg.deactivate_max_cycles {
            // Deactivation cycles are not the scenario's: on its grid, but not in its timing.
            let deadline = s.sched.deadline_ns();
            clock.sleep_until_ns(deadline);
            let t = s.t_s(deadline, cfg.start_ns);
            let more = task.node.deactivate(t, k, task.bus, &mut out);
            k += 1;
            s.sched.skip_to_next(clock.now_ns());
            if !more {
                break;
            }
        }
        out.events.push(Event {
            t_s: s.last_t_s,
            node: task.node.name(),
            kind: EventKind::Deactivated { cycles: k },
        });
        let names = task.node.state_names();
        reports.push(TaskReport {
            exit,
            latency: s.sched.latency.summary(),
            timing: s.sched.timing,
            states_s: names
                .iter()
                .zip(&s.state_cycles)
                .map(|(n, &c)| (n.to_string(), c as f64 * s.period_s))
                .collect(),
            last_t_s: s.last_t_s,
            deactivation_cycles: k,
        });
    }
    reports
}
