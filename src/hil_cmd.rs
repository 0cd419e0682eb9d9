//! `bsg-hil plant` and `bsg-hil ecu`: the real-time processes, and `bsg-hil rt-probe`.
//!
//! Each process: load the scenario and the DBC, build its node, open the CAN interface
//! (non-blocking), then run a fixed-rate loop on absolute deadlines (clock_nanosleep,
//! TIMER_ABSTIME) in a thread of its own with the optional real-time settings. The loop does no
//! allocation, locking or logging: trace rows leave it through a lock-free SPSC ring (rtrb) to
//! the non-real-time side, a tokio current-thread runtime that drains the ring into a file,
//! and turns SIGINT/SIGTERM into a stop flag. On stop or at the end of the scenario the node is
//! put in its safe state and the final report is written as JSON.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{bail, Context};
use serde::Serialize;

use bsg_hil::bus::socketcan::SocketCanBus;
use bsg_hil::bus::{Bus, BusError};
use bsg_hil::config::{Scenario, TuningKind};
use bsg_hil::dbc::Database;
use bsg_hil::node::ecu::EcuNode;
use bsg_hil::node::plant::PlantNode;
use bsg_hil::node::Resolved;
use bsg_hil::rt::{self, LatencySummary, LoopTiming, RtSettings, Schedule};
use bsg_hil::sim::TraceRow;

/// Arguments both processes take.
#[derive(Debug, Clone, clap::Args)]
pub struct ProcArgs {
    /// Scenario file (TOML).
    #[arg(long = "config")]
    pub config: PathBuf,
    /// Override a config key (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// CAN interface.
    #[arg(long, default_value = "vcan0")]
    pub iface: String,
    /// Directory for the trace and the report.
    #[arg(long, default_value = "target/hil")]
    pub out: PathBuf,
    /// Start of the first cycle, CLOCK_MONOTONIC ns; default: 100 ms after the loop is ready.
    #[arg(long, conflicts_with = "start_from_stdin")]
    pub start_at_ns: Option<i64>,
    /// Handshake for an orchestrator: once loaded and ready (real-time settings applied, memory
    /// locked), print `READY` on stdout and read the start time (CLOCK_MONOTONIC ns) from stdin.
    #[arg(long)]
    pub start_from_stdin: bool,
    /// Stop after this long; default: the scenario's duration. 0 runs until a signal.
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// SCHED_FIFO priority (overrides rt.fifo_priority).
    #[arg(long)]
    pub fifo: Option<i32>,
    /// Lock memory (overrides rt.mlockall).
    #[arg(long)]
    pub mlockall: bool,
    /// Pin the loop thread to a CPU (overrides rt.cpu).
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Give up when the bus has failed on every cycle for this long.
    #[arg(long, default_value_t = 1.0)]
    pub bus_fail_s: f64,
}

/// The final report of a process.
#[derive(Debug, Serialize)]
struct ProcessReport<N: Serialize> {
    process: &'static str,
    iface: String,
    scenario: String,
    tuning: Option<bsg_hil::ecu::tuning::Tuning>,
    release_s: Option<f64>,
    start_at_ns: i64,
    period_s: f64,
    exit: String,
    latency: LatencySummary,
    timing: LoopTiming,
    rt_warnings: Vec<String>,
    trace_rows: u64,
    trace_dropped: u64,
    states_s: std::collections::BTreeMap<String, f64>,
    node: N,
}

/// One row of the ECU's trace.
#[derive(Debug, Clone, Copy, Default)]
struct EcuRow {
    t_s: f64,
    speed_ref_rad_s: f64,
    torque_request_nm: f64,
    state: u8,
    saturated: bool,
    feedback_valid: bool,
}

/// Header of ecu-trace.csv.
pub const ECU_TRACE_HEADER: &str =
    "t_s,speed_ref_rad_s,torque_request_nm,ecu_state,saturated,feedback_valid";

struct LoopEnd {
    exit: String,
    latency: LatencySummary,
    timing: LoopTiming,
    rt_warnings: Vec<String>,
    trace_dropped: u64,
    states_s: std::collections::BTreeMap<String, f64>,
}

impl LoopEnd {
    /// What a loop leaves behind: its exit, timing, and time in each state (`cycles[i]` cycles
    /// in state `names[i]`).
    fn new(
        sched: &Schedule,
        exit: String,
        rt_warnings: Vec<String>,
        trace_dropped: u64,
        names: &[&str],
        cycles: &[u64],
        period_s: f64,
    ) -> Self {
        LoopEnd {
            exit,
            latency: sched.latency.summary(),
            timing: sched.timing,
            rt_warnings,
            trace_dropped,
            states_s: names
                .iter()
                .zip(cycles)
                .map(|(n, &c)| (n.to_string(), c as f64 * period_s))
                .collect(),
        }
    }
}

fn load(args: &ProcArgs) -> anyhow::Result<(Scenario, Database, Resolved, RtSettings)> {
    let s = Scenario::load(&args.config, &args.set)?;
    let db = Database::load(&s.bus.dbc)?;
    let roles = Resolved::new(&db, &s)?;
    let mut rt = s.rt.clone();
    if args.fifo.is_some() {
        rt.fifo_priority = args.fifo;
    }
    rt.mlockall |= args.mlockall;
    if args.cpu.is_some() {
        rt.cpu = args.cpu;
    }
    Ok((s, db, roles, rt))
}

fn open_bus(iface: &str) -> anyhow::Result<SocketCanBus> {
    SocketCanBus::open(iface).map_err(|e| {
        anyhow::anyhow!(
            "cannot open CAN interface {iface}: {e}. On a kernel with vcan run tools/vcan-up; \
             on one without CAN run the command inside tools/vcan-vm"
        )
    })
}

/// The non-real-time runtime with SIGINT and SIGTERM caught: made first thing in a process, so
/// that a signal during start-up is a clean stop too, not a kill.
struct Signals {
    rt: tokio::runtime::Runtime,
    term: tokio::signal::unix::Signal,
    int: tokio::signal::unix::Signal,
}

fn catch_signals() -> anyhow::Result<Signals> {
    use tokio::signal::unix::{signal, SignalKind};
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let (term, int) = rt.block_on(async {
        Ok::<_, std::io::Error>((
            signal(SignalKind::terminate())?,
            signal(SignalKind::interrupt())?,
        ))
    })?;
    Ok(Signals { rt, term, int })
}

/// Runs the non-real-time side: signals to the stop flag, the ring drained into `sink` every
/// 20 ms until the loop thread ends. Returns the loop thread's result.
fn supervise<R: Send + 'static, T: Send + 'static>(
    mut sig: Signals,
    stop: Arc<AtomicBool>,
    mut cons: rtrb::Consumer<R>,
    mut sink: impl FnMut(R) -> std::io::Result<()>,
    handle: std::thread::JoinHandle<T>,
) -> anyhow::Result<(T, u64)> {
    let rows = sig.rt.block_on(async {
        let mut tick = tokio::time::interval(std::time::Duration::from_millis(20));
        let mut rows = 0u64;
        loop {
            tokio::select! {
                _ = sig.int.recv() => stop.store(true, Ordering::SeqCst),
                _ = sig.term.recv() => stop.store(true, Ordering::SeqCst),
                _ = tick.tick() => {}
            }
            while let Ok(r) = cons.pop() {
                sink(r)?;
                rows += 1;
            }
            if handle.is_finished() {
                break;
            }
        }
        while let Ok(r) = cons.pop() {
            sink(r)?;
            rows += 1;
        }
        Ok::<u64, std::io::Error>(rows)
    })?;
    let out = handle
        .join()
        .map_err(|_| anyhow::anyhow!("the real-time thread panicked"))?;
    Ok((out, rows))
}

fn end_of(args: &ProcArgs, s: &Scenario) -> Option<f64> {
    let dur = args.duration_s.unwrap_or(s.scenario.duration_s);
    (dur > 0.0).then_some(dur)
}

/// The main thread's side of the start handshake with the loop thread.
struct Handshake {
    ready_rx: std::sync::mpsc::Receiver<()>,
    start_tx: std::sync::mpsc::Sender<i64>,
}

/// The loop thread's side: say ready, wait for the start time.
struct LoopSide {
    ready_tx: std::sync::mpsc::Sender<()>,
    start_rx: std::sync::mpsc::Receiver<i64>,
}

impl LoopSide {
    fn ready_then_start(self) -> i64 {
        let _ = self.ready_tx.send(());
        self.start_rx.recv().unwrap_or_else(|_| rt::now_ns())
    }
}

fn handshake() -> (Handshake, LoopSide) {
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let (start_tx, start_rx) = std::sync::mpsc::channel();
    (
        Handshake { ready_rx, start_tx },
        LoopSide { ready_tx, start_rx },
    )
}

impl Handshake {
    /// Waits until the loop thread is ready, then gives it the start time: from the arguments,
    /// from stdin after printing READY (orchestrated), or 100 ms from now.
    fn start(self, args: &ProcArgs) -> anyhow::Result<i64> {
        self.ready_rx
            .recv()
            .context("the real-time thread ended before it was ready")?;
        let start = if args.start_from_stdin {
            println!("READY");
            std::io::stdout().flush()?;
            let mut line = String::new();
            std::io::stdin().read_line(&mut line)?;
            line.trim()
                .parse::<i64>()
                .with_context(|| format!("start time on stdin: `{}`", line.trim()))?
        } else {
            args.start_at_ns
                .unwrap_or_else(|| rt::now_ns() + 100_000_000)
        };
        let _ = self.start_tx.send(start);
        Ok(start)
    }
}

/// What a process knows at its end besides the loop's and the node's reports.
struct Finish<'a> {
    process: &'static str,
    args: &'a ProcArgs,
    s: &'a Scenario,
    start_ns: i64,
    period_s: f64,
    rows: u64,
    tuning: Option<bsg_hil::ecu::tuning::Tuning>,
    release_s: Option<f64>,
}

/// Prints the warnings, writes `<process>-report.json`, and fails if the bus did.
fn finish<N: Serialize>(f: Finish, end: LoopEnd, node: N) -> anyhow::Result<()> {
    for warn in &end.rt_warnings {
        eprintln!("bsg-hil {}: warning: {warn}", f.process);
    }
    let failed = end.exit.starts_with("bus failed");
    let report = ProcessReport {
        process: f.process,
        iface: f.args.iface.clone(),
        scenario: f.s.scenario.name.clone(),
        tuning: f.tuning,
        release_s: f.release_s,
        start_at_ns: f.start_ns,
        period_s: f.period_s,
        exit: end.exit,
        latency: end.latency,
        timing: end.timing,
        rt_warnings: end.rt_warnings,
        trace_rows: f.rows,
        trace_dropped: end.trace_dropped,
        states_s: end.states_s,
        node,
    };
    write_report(&f.args.out, &format!("{}-report.json", f.process), &report)?;
    if failed {
        bail!("{}: the CAN bus failed persistently", f.process);
    }
    Ok(())
}

fn write_report<N: Serialize>(dir: &Path, name: &str, r: &ProcessReport<N>) -> anyhow::Result<()> {
    let p = dir.join(name);
    std::fs::write(&p, serde_json::to_string_pretty(r)? + "\n")
        .with_context(|| format!("writing {}", p.display()))?;
    eprintln!(
        "bsg-hil {}: {} after {} cycles, report {}",
        r.process,
        r.exit,
        r.timing.cycles,
        p.display()
    );
    Ok(())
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
    /// `errors` is the node's running total of send/receive errors (queue full excluded).
    fn persisted(&mut self, errors: u64) -> bool {
        if errors > self.last_errors {
            self.failing_cycles += 1;
        } else {
            self.failing_cycles = 0;
        }
        self.last_errors = errors;
        self.failing_cycles >= self.limit
    }
}

/// `bsg-hil plant`.
pub fn plant(args: ProcArgs) -> anyhow::Result<()> {
    let sig = catch_signals()?;
    let (s, db, roles, rts) = load(&args)?;
    let mut bus = open_bus(&args.iface)?;
    std::fs::create_dir_all(&args.out)?;
    let period_s = s.bus.plant_cycle_s;
    let trace_n = ((period_s / s.sim.trace_period_s).round() as usize).max(1);
    let trace_dt = period_s / trace_n as f64;
    let end_s = end_of(&args, &s);
    let (hs, side) = handshake();
    let mut node = PlantNode::new(&s, &db, roles, 0.0).map_err(anyhow::Error::msg)?;
    let mech = *node.plant.mechanics();
    let stop = Arc::new(AtomicBool::new(false));
    let (mut prod, cons) = rtrb::RingBuffer::<TraceRow>::new(1 << 16);
    let stop_rt = stop.clone();
    let bus_fail_s = args.bus_fail_s;
    let handle = std::thread::Builder::new()
        .name("plant-rt".into())
        .spawn(move || {
            let rt_warnings = rt::apply(&rts);
            let start_ns = side.ready_then_start();
            let mut sched = Schedule::new(start_ns, (period_s * 1e9).round() as i64);
            let mut health = BusHealth::new(bus_fail_s, period_s);
            let mut dropped = 0u64;
            let mut state_cycles = [0u64; 5];
            let exit = loop {
                let (_, t_ns) = sched.wait();
                let t = t_ns as f64 * 1e-9;
                if stop_rt.load(Ordering::Relaxed) {
                    break "signal".to_string();
                }
                if end_s.is_some_and(|e| t >= e - 0.5 * period_s) {
                    break "end of scenario".to_string();
                }
                let inputs = node.io(t, &mut bus);
                let code = node.state_code() as usize;
                state_cycles[code.min(state_cycles.len() - 1)] += 1;
                for _ in 0..trace_n {
                    let po = node.step(trace_dt);
                    // The ECU's fields are merged in by the bench from the ECU's own trace.
                    let idle = (0.0, bsg_hil::ecu::EcuState::Standby, false);
                    let row = TraceRow::from_plant(&po, &inputs, &mech, idle);
                    if prod.push(row).is_err() {
                        dropped += 1;
                    }
                }
                let st = node.stats;
                if health.persisted(st.tx.send_errors + st.recv_errors) {
                    break "bus failed persistently".to_string();
                }
                sched.done();
            };
            // Safe state: block the power stage; the last status frame says so.
            node.plant.inhibit_torque();
            let names = ["init", "disabled", "ready", "torque-control", "fault"];
            let end = LoopEnd::new(
                &sched,
                exit,
                rt_warnings,
                dropped,
                &names,
                &state_cycles,
                period_s,
            );
            (end, node)
        })?;
    let start_ns = hs.start(&args)?;
    let trace_path = args.out.join("plant-trace.csv");
    let mut w = std::io::BufWriter::new(std::fs::File::create(&trace_path)?);
    writeln!(w, "{}", bsg_hil::sim::output::TRACE_HEADER)?;
    let ratio = s.ratio();
    let ((end, node), rows) = supervise(
        sig,
        stop,
        cons,
        |r| bsg_hil::sim::output::write_trace_row(&mut w, &r, ratio),
        handle,
    )?;
    w.flush()?;
    finish(
        Finish {
            process: "plant",
            args: &args,
            s: &s,
            start_ns,
            period_s,
            rows,
            tuning: None,
            release_s: None,
        },
        end,
        node.report(),
    )
}

/// `bsg-hil ecu`.
pub fn ecu(args: ProcArgs, tuning: Option<TuningKind>) -> anyhow::Result<()> {
    let sig = catch_signals()?;
    let (s, db, roles, rts) = load(&args)?;
    let kind = tuning.unwrap_or(s.ecu.tuning);
    let mut bus = open_bus(&args.iface)?;
    std::fs::create_dir_all(&args.out)?;
    let period_s = s.ecu.cycle_s;
    let phase_s = s.bus.ecu_phase_s;
    let end_s = end_of(&args, &s);
    let (hs, side) = handshake();
    let mut node = EcuNode::new(&s, &db, roles, kind, 0.0).map_err(anyhow::Error::msg)?;
    let stop = Arc::new(AtomicBool::new(false));
    let (mut prod, cons) = rtrb::RingBuffer::<EcuRow>::new(1 << 16);
    let stop_rt = stop.clone();
    let bus_fail_s = args.bus_fail_s;
    let handle = std::thread::Builder::new()
        .name("ecu-rt".into())
        .spawn(move || {
            let rt_warnings = rt::apply(&rts);
            let start_ns = side.ready_then_start();
            let phase_ns = (phase_s * 1e9).round() as i64;
            let mut sched = Schedule::new(start_ns + phase_ns, (period_s * 1e9).round() as i64);
            let mut health = BusHealth::new(bus_fail_s, period_s);
            let mut dropped = 0u64;
            let mut state_cycles = [0u64; 6];
            let mut t;
            let exit = loop {
                let (_, t_ns) = sched.wait();
                t = (t_ns + phase_ns) as f64 * 1e-9;
                if stop_rt.load(Ordering::Relaxed) {
                    break "signal".to_string();
                }
                if end_s.is_some_and(|e| t >= e) {
                    break "end of scenario".to_string();
                }
                let out = node.io(t, &mut bus);
                state_cycles[(out.state.code() as usize).min(state_cycles.len() - 1)] += 1;
                let row = EcuRow {
                    t_s: t,
                    speed_ref_rad_s: out.speed_ref_rad_s,
                    torque_request_nm: out.torque_request_nm,
                    state: out.state.code(),
                    saturated: out.saturated,
                    feedback_valid: node.feedback_valid(),
                };
                if prod.push(row).is_err() {
                    dropped += 1;
                }
                let st = node.stats;
                if health.persisted(st.tx.send_errors + st.recv_errors) {
                    break "bus failed persistently".to_string();
                }
                sched.done();
            };
            // Safe state on the way out: zero torque, inverter off, for three cycles.
            for k in 0..3 {
                node.send_safe(t + k as f64 * period_s, &mut bus);
                rt::sleep_until_ns(rt::now_ns() + (period_s * 1e9) as i64);
            }
            let names = [
                "standby",
                "cranking",
                "running",
                "start-failed",
                "safe-state",
                "rearming",
            ];
            let end = LoopEnd::new(
                &sched,
                exit,
                rt_warnings,
                dropped,
                &names,
                &state_cycles,
                period_s,
            );
            (end, node)
        })?;
    let start_ns = hs.start(&args)?;
    let trace_path = args.out.join("ecu-trace.csv");
    let mut w = std::io::BufWriter::new(std::fs::File::create(&trace_path)?);
    writeln!(w, "{ECU_TRACE_HEADER}")?;
    let ((end, node), rows) = supervise(
        sig,
        stop,
        cons,
        |r| {
            writeln!(
                w,
                "{:.6},{:.4},{:.4},{},{},{}",
                r.t_s,
                r.speed_ref_rad_s,
                r.torque_request_nm,
                r.state,
                u8::from(r.saturated),
                u8::from(r.feedback_valid)
            )
        },
        handle,
    )?;
    w.flush()?;
    let tuning = Some(node.ecu.tuning().clone());
    let release_s = node.ecu.release_time_s();
    finish(
        Finish {
            process: "ecu",
            args: &args,
            s: &s,
            start_ns,
            period_s,
            rows,
            tuning,
            release_s,
        },
        end,
        node.report(),
    )
}

/// `bsg-hil rt-probe`: the bare fixed-rate loop and its wake-up latency, as JSON.
pub fn rt_probe(
    rate_hz: f64,
    duration_s: f64,
    fifo: Option<i32>,
    mlockall: bool,
) -> anyhow::Result<()> {
    let ok = (0.0..=100_000.0).contains(&rate_hz)
        && rate_hz > 0.0
        && duration_s > 0.0
        && duration_s.is_finite();
    if !ok {
        return Err(crate::dbc_cmd::UsageError(
            "--rate-hz must be in (0, 100000] and --duration-s > 0".into(),
        )
        .into());
    }
    // As cyclictest does by default: with a real-time priority, also hold cpu_dma_latency at 0.
    let settings = RtSettings {
        fifo_priority: fifo,
        mlockall,
        cpu: None,
        cpu_dma_latency_us: fifo.map(|_| 0),
    };
    let handle = std::thread::spawn(move || {
        let warnings = rt::apply(&settings);
        let period_ns = (1e9 / rate_hz).round() as i64;
        let n = (duration_s * rate_hz).round() as u64;
        let mut sched = Schedule::new(rt::now_ns() + period_ns, period_ns);
        for _ in 0..n {
            sched.wait();
            sched.done();
        }
        (sched.latency.summary(), sched.timing, warnings)
    });
    let (lat, timing, warnings) = handle
        .join()
        .map_err(|_| anyhow::anyhow!("probe thread panicked"))?;
    let v = serde_json::json!({
        "rate_hz": rate_hz, "duration_s": duration_s, "fifo_priority": fifo, "mlockall": mlockall,
        "latency": lat, "timing": timing, "warnings": warnings,
    });
    println!("{}", serde_json::to_string_pretty(&v)?);
    Ok(())
}

/// Used by the bench for a quick check that the interface exists.
pub fn check_iface(iface: &str) -> anyhow::Result<()> {
    let mut b = open_bus(iface)?;
    match b.try_recv() {
        Ok(_) | Err(BusError::QueueFull) => Ok(()),
        Err(e) => bail!("CAN interface {iface}: {e}"),
    }
}
