//! The runner without any CAN interface: deadline accounting, overruns, interleaving of tasks on
//! one clock, bus failure → safe exit, signals, a node that stops the run, the exit path's
//! deactivation on the node's grid, and the real-time process's start handshake.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use bsg_hil::bus::{inproc, Bus, BusError, Frame};
use bsg_hil::config::{Scenario, TuningKind};
use bsg_hil::dbc::Database;
use bsg_hil::node::ecu::{EcuNode, DISARM_CYCLES};
use bsg_hil::rt::clock::Clock;
use bsg_hil::rt::process::{self, ProcessConfig, Signals, Start};
use bsg_hil::rt::runner::{
    self, Discard, Event, EventKind, Flow, LoopExit, Node, Out, RunConfig, Task,
};
use bsg_hil::rt::{MonotonicClock, RtSettings, SimClock};

/// (node, clock time, node time) of every cycle.
type CycleLog = Arc<Mutex<Vec<(&'static str, i64, f64)>>>;

/// Records its cycle times (from the clock, as the runner woke it) and the node times.
struct Probe {
    name: &'static str,
    clock: SimClock,
    log: CycleLog,
    /// Cycle index at which the cycle takes this long (an overrun).
    slow: Option<(u64, i64)>,
    /// Cycle index at which it stops the run.
    stop_at: Option<u64>,
    cycles: u64,
    deactivations: Vec<f64>,
    deactivate_for: u32,
    state: usize,
}

impl Probe {
    fn new(name: &'static str, clock: &SimClock, log: &CycleLog) -> Self {
        Probe {
            name,
            clock: clock.clone(),
            log: log.clone(),
            slow: None,
            stop_at: None,
            cycles: 0,
            deactivations: Vec::new(),
            deactivate_for: 1,
            state: 0,
        }
    }
}

impl Node for Probe {
    fn name(&self) -> &'static str {
        self.name
    }
    fn state_names(&self) -> &'static [&'static str] {
        &["low", "high"]
    }
    fn state(&self) -> usize {
        self.state
    }
    fn cycle(&mut self, t_s: f64, _bus: &mut dyn Bus, _out: &mut Out) -> Flow {
        self.log
            .lock()
            .unwrap()
            .push((self.name, self.clock.now_ns(), t_s));
        if let Some((_, d)) = self.slow.filter(|s| s.0 == self.cycles) {
            self.clock.advance_ns(d);
        }
        // Two cycles low, then high.
        self.state = usize::from(self.cycles >= 2);
        self.cycles += 1;
        match self.stop_at {
            Some(k) if self.cycles == k => Flow::Stop(LoopExit::Diverged),
            _ => Flow::Continue,
        }
    }
    fn deactivate(&mut self, t_s: f64, k: u32, _bus: &mut dyn Bus, _out: &mut Out) -> bool {
        self.deactivations.push(t_s);
        k + 1 < self.deactivate_for
    }
    fn bus_errors(&self) -> u64 {
        0
    }
}

struct NoBus;
impl Bus for NoBus {
    fn send(&mut self, _f: &Frame) -> Result<(), BusError> {
        Ok(())
    }
    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        Ok(None)
    }
}

fn cfg(end_s: f64) -> RunConfig {
    RunConfig {
        start_ns: 1_000_000_000,
        end_s: Some(end_s),
        bus_fail_s: 1.0,
        deactivate_max_cycles: 10,
    }
}

#[test]
fn deadlines_interleave_tasks_and_states_are_accounted() {
    let mut clock = SimClock::new(0);
    let log = Arc::new(Mutex::new(Vec::new()));
    let mut a = Probe::new("a", &clock, &log);
    let mut b = Probe::new("b", &clock, &log);
    b.deactivate_for = 3;
    let (mut ba, mut bb) = (NoBus, NoBus);
    let mut events: Vec<Event> = Vec::new();
    let reps = {
        let mut tasks = [
            Task {
                node: &mut a,
                bus: &mut ba,
                period_ns: 1_000_000,
                phase_ns: 0,
            },
            Task {
                node: &mut b,
                bus: &mut bb,
                period_ns: 2_000_000,
                phase_ns: 500_000,
            },
        ];
        runner::run(
            &mut clock,
            &mut tasks,
            &cfg(0.010),
            &AtomicBool::new(false),
            &mut Discard,
            &mut events,
        )
    };
    let log = log.lock().unwrap();
    // a every 1 ms from the start, b every 2 ms from 0.5 ms: ordered by deadline.
    let expect: Vec<(&str, i64)> = {
        let mut v: Vec<(&str, i64)> = (0..10).map(|k| ("a", k * 1_000_000)).collect();
        v.extend((0..5).map(|k| ("b", 500_000 + k * 2_000_000)));
        v.sort_by_key(|x| x.1);
        v
    };
    let got: Vec<(&str, i64)> = log
        .iter()
        .map(|&(n, ns, _)| (n, ns - 1_000_000_000))
        .collect();
    assert_eq!(got, expect);
    // Node time is the deadline from the common start (phase included).
    assert!(log
        .iter()
        .all(|&(_, ns, t)| ((ns - 1_000_000_000) as f64 * 1e-9 - t).abs() < 1e-12));
    assert_eq!(reps[0].timing.cycles, 10);
    assert_eq!(reps[1].timing.cycles, 5);
    assert_eq!(
        (reps[0].timing.overruns, reps[0].timing.missed_deadlines),
        (0, 0)
    );
    assert_eq!(reps[0].exit, LoopExit::EndOfScenario);
    // 2 cycles low, 8 high, × 1 ms.
    assert!(
        (reps[0].states_s["low"] - 0.002).abs() < 1e-12
            && (reps[0].states_s["high"] - 0.008).abs() < 1e-12
    );
    // Deactivation on each task's own grid after the last cycle: a once (it is done), b three
    // times at its 2 ms cycle.
    assert_eq!(a.deactivations, [0.010]);
    assert_eq!(b.deactivations.len(), 3);
    for (k, t) in b.deactivations.iter().enumerate() {
        assert!(
            (t - (0.0105 + 2e-3 * k as f64)).abs() < 1e-12,
            "{:?}",
            b.deactivations
        );
    }
    assert_eq!(reps[1].deactivation_cycles, 3);
    // One state change event per task, with the names.
    let changes: Vec<_> = events
        .iter()
        .filter_map(|e| match e.kind {
            EventKind::State { from, to } => Some((e.node, from, to)),
            _ => None,
        })
        .collect();
    assert_eq!(changes, [("a", "low", "high"), ("b", "low", "high")]);
}

#[test]
fn an_overrun_is_counted_and_skipped_without_a_burst() {
    let mut clock = SimClock::new(0);
    let log = Arc::new(Mutex::new(Vec::new()));
    let mut a = Probe::new("a", &clock, &log);
    a.slow = Some((3, 3_400_000)); // cycle 3 (at 3 ms) takes 3.4 ms: ends at 6.4 ms
    let mut bus = NoBus;
    let mut events: Vec<Event> = Vec::new();
    let reps = {
        let mut tasks = [Task {
            node: &mut a,
            bus: &mut bus,
            period_ns: 1_000_000,
            phase_ns: 0,
        }];
        runner::run(
            &mut clock,
            &mut tasks,
            &cfg(0.010),
            &AtomicBool::new(false),
            &mut Discard,
            &mut events,
        )
    };
    let times: Vec<i64> = log
        .lock()
        .unwrap()
        .iter()
        .map(|x| (x.1 - 1_000_000_000) / 1_000_000)
        .collect();
    // 4, 5 and 6 ms are missed; the loop resumes at 7 ms, not with three late cycles.
    assert_eq!(times, [0, 1, 2, 3, 7, 8, 9]);
    assert_eq!(
        (reps[0].timing.overruns, reps[0].timing.missed_deadlines),
        (1, 3)
    );
    assert!(events
        .iter()
        .any(|e| e.kind == EventKind::Overrun { missed: 3 }));
}

/// Fails every send and receive.
struct Dead;
impl Bus for Dead {
    fn send(&mut self, _f: &Frame) -> Result<(), BusError> {
        Err(BusError::Down("can0: Network is down".into()))
    }
    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        Err(BusError::Down("can0: Network is down".into()))
    }
}

fn ecu_node() -> (EcuNode, Database) {
    let s = Scenario::load(Path::new("config/engine-start.toml"), &[]).unwrap();
    let db = s.load_dbc().unwrap();
    let roles = s.resolve_roles(&db).unwrap();
    (
        EcuNode::new(
            &s.ecu_node_params(),
            &db,
            roles,
            TuningKind::ActiveDamping,
            0.0,
        )
        .unwrap(),
        db,
    )
}

/// A persistently failing bus ends the run after `bus_fail_s` with `bus-failed`, and the ECU
/// still runs its disarm sequence on its grid.
#[test]
fn a_failed_bus_ends_the_run_and_the_ecu_disarms() {
    let (mut ecu, _) = ecu_node();
    let mut clock = SimClock::new(0);
    let mut bus = Dead;
    let mut events: Vec<Event> = Vec::new();
    let c = RunConfig {
        end_s: None,
        bus_fail_s: 0.05,
        ..cfg(0.0)
    };
    let reps = {
        let mut tasks = [Task {
            node: &mut ecu,
            bus: &mut bus,
            period_ns: 1_000_000,
            phase_ns: 0,
        }];
        runner::run(
            &mut clock,
            &mut tasks,
            &c,
            &AtomicBool::new(false),
            &mut Discard,
            &mut events,
        )
    };
    assert_eq!(reps[0].exit, LoopExit::BusFailed);
    // Failing from the first cycle: 50 failing cycles.
    assert_eq!(reps[0].timing.cycles, 50);
    assert_eq!(reps[0].deactivation_cycles, DISARM_CYCLES);
    assert!(events
        .iter()
        .any(|e| matches!(e.kind, EventKind::BusErrors { .. })));
    assert!(events.iter().any(|e| e.kind
        == EventKind::Exit {
            exit: LoopExit::BusFailed
        }));
}

/// Records what is sent.
struct Tap(Arc<Mutex<Vec<Frame>>>);
impl Bus for Tap {
    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        self.0.lock().unwrap().push(*f);
        Ok(())
    }
    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        Ok(None)
    }
}

/// The stop flag (a signal) ends the run at the next wake-up; the ECU's last frames are its
/// disarm sequence: zero torque, mode Off, Enable 0, decoded with the DBC.
#[test]
fn a_signal_ends_the_run_and_the_last_frames_are_the_disarm_sequence() {
    let (mut ecu, db) = ecu_node();
    let sent = Arc::new(Mutex::new(Vec::new()));
    let mut bus = Tap(sent.clone());
    let stop = AtomicBool::new(false);
    // The flag is raised from another thread after the loop has run a while.
    let mut clock = SimClock::new(0);
    let c = RunConfig {
        end_s: None,
        ..cfg(0.0)
    };
    std::thread::scope(|sc| {
        sc.spawn(|| {
            std::thread::sleep(std::time::Duration::from_millis(30));
            stop.store(true, Ordering::SeqCst);
        });
        struct Pace<'a>(&'a mut SimClock);
        impl Clock for Pace<'_> {
            fn now_ns(&self) -> i64 {
                self.0.now_ns()
            }
            fn sleep_until_ns(&mut self, d: i64) {
                std::thread::sleep(std::time::Duration::from_micros(20));
                self.0.sleep_until_ns(d)
            }
        }
        let mut tasks = [Task {
            node: &mut ecu,
            bus: &mut bus,
            period_ns: 1_000_000,
            phase_ns: 0,
        }];
        let reps = runner::run(
            &mut Pace(&mut clock),
            &mut tasks,
            &c,
            &stop,
            &mut Discard,
            &mut Discard,
        );
        assert_eq!(reps[0].exit, LoopExit::Signal);
    });
    let sent = sent.lock().unwrap();
    let (_, m) = db.by_name("ECU_TorqueReq").unwrap();
    let last: Vec<&Frame> = sent
        .iter()
        .filter(|f| f.id == m.id)
        .rev()
        .take(DISARM_CYCLES as usize)
        .collect();
    assert_eq!(last.len(), DISARM_CYCLES as usize);
    for f in last {
        let mut v = vec![0.0; m.signals.len()];
        bsg_hil::dbc::codec::decode(m, f.payload(), &mut v);
        let sig = |n: &str| v[m.signal_index(n).unwrap()];
        assert_eq!(
            (sig("TorqueReq"), sig("OpMode"), sig("Enable")),
            (0.0, 0.0, 0.0),
            "{f:?}"
        );
    }
}

/// A node that stops the run (a diverged plant) ends it for every task, each deactivating.
#[test]
fn a_node_that_stops_the_run_stops_every_task() {
    let mut clock = SimClock::new(0);
    let log = Arc::new(Mutex::new(Vec::new()));
    let mut a = Probe::new("a", &clock, &log);
    a.stop_at = Some(5);
    let mut b = Probe::new("b", &clock, &log);
    let (mut x, mut y) = (NoBus, NoBus);
    let reps = {
        let mut tasks = [
            Task {
                node: &mut a,
                bus: &mut x,
                period_ns: 1_000_000,
                phase_ns: 0,
            },
            Task {
                node: &mut b,
                bus: &mut y,
                period_ns: 1_000_000,
                phase_ns: 0,
            },
        ];
        runner::run(
            &mut clock,
            &mut tasks,
            &cfg(1.0),
            &AtomicBool::new(false),
            &mut Discard,
            &mut Discard,
        )
    };
    assert!(reps.iter().all(|r| r.exit == LoopExit::Diverged));
    assert_eq!(reps[0].timing.cycles, 5);
    assert_eq!((a.deactivations.len(), b.deactivations.len()), (1, 1));
}

/// The process's handshake: the loop cycles from the start time it is given, never before, on
/// the monotonic clock, over an in-process bus, and returns the node and its report.
#[test]
fn the_process_starts_its_loop_at_the_start_time() {
    struct Stamp(Vec<i64>);
    impl Node for Stamp {
        fn name(&self) -> &'static str {
            "stamp"
        }
        fn state_names(&self) -> &'static [&'static str] {
            &["on"]
        }
        fn state(&self) -> usize {
            0
        }
        fn cycle(&mut self, _t: f64, bus: &mut dyn Bus, _o: &mut Out) -> Flow {
            self.0.push(MonotonicClock.now_ns());
            let _ = bus.send(&Frame::new(0x10, false, &[1]));
            Flow::Continue
        }
        fn deactivate(&mut self, _t: f64, _k: u32, _b: &mut dyn Bus, _o: &mut Out) -> bool {
            false
        }
        fn bus_errors(&self) -> u64 {
            0
        }
    }
    let mut hub = inproc::hub(2, 64, None);
    let mut peer = hub.pop().unwrap();
    let bus = hub.pop().unwrap();
    let start = MonotonicClock.now_ns() + 50_000_000;
    let cfg = ProcessConfig {
        rt: RtSettings::default(),
        period_ns: 2_000_000,
        phase_ns: 0,
        end_s: Some(0.02),
        bus_fail_s: 1.0,
        start: Start::At(start),
        trace_capacity: 16,
    };
    let o = process::run(
        Signals::catch().unwrap(),
        Stamp(Vec::new()),
        bus,
        cfg,
        |_| Ok(()),
    )
    .unwrap();
    assert_eq!(o.start_ns, start);
    assert_eq!(o.task.timing.cycles + o.task.timing.missed_deadlines, 10);
    assert!(o.node.0[0] >= start, "no cycle before the start time");
    // No cycle before its deadline: the k-th cycle run is at or after start + k periods (its
    // own deadline, or a later one if deadlines were missed). Two cycles may still be closer
    // than a period when the first ran late on a busy host: absolute deadlines catch up.
    for (k, &t) in o.node.0.iter().enumerate() {
        assert!(
            t >= start + k as i64 * 2_000_000,
            "cycle {k} early: {:?}",
            o.node.0
        );
    }
    let got = std::iter::from_fn(|| peer.try_recv().unwrap()).count();
    assert_eq!(
        got as u64, o.task.timing.cycles,
        "every cycle's frame reached the peer"
    );
}
