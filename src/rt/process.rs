//! A node as a real-time process: the loop thread, the start handshake, signals, and the rings
//! out of the cycle.
//!
//! [`run`] spawns the loop thread, which applies the real-time settings, says it is ready, waits
//! for the start time and runs [`super::runner::run`] on the monotonic clock. The calling thread
//! is the non-real-time side (a tokio current-thread runtime): it turns SIGINT/SIGTERM into the
//! stop flag, drains the trace ring into the caller's sink and the event ring into `tracing`
//! every 20 ms, and joins the loop thread. A sink that fails (a full disk) stops the loop, which
//! still runs its deactivation; the error is returned after that, never swallowed.

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};

use super::clock::{now_ns, Clock, MonotonicClock};
use super::runner::{self, Event, EventKind, Node, RingSink, RunConfig, Sink, Task, TaskReport};
use super::settings::{apply, RtSettings};
use crate::bus::Bus;
use crate::trace::TraceRecord;

/// SIGINT and SIGTERM caught, and the runtime that watches them. Made first thing in a process,
/// so that a signal during start-up is a clean stop too, not a kill.
pub struct Signals {
    rt: tokio::runtime::Runtime,
    term: tokio::signal::unix::Signal,
    int: tokio::signal::unix::Signal,
}

impl Signals {
    /// Catches SIGINT and SIGTERM from now on.
    pub fn catch() -> std::io::Result<Signals> {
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
}

/// How the loop learns its start time.
#[derive(Debug, Clone, Copy)]
pub enum Start {
    /// At this CLOCK_MONOTONIC time.
    At(i64),
    /// This long after the loop is ready.
    AfterReady(i64),
    /// Orchestrated: print `READY` on stdout once ready, read the start time (ns) from stdin,
    /// optionally followed by the end time (CLOCK_MONOTONIC ns; it replaces `end_s`): a process
    /// started late then still ends with the others.
    Stdin,
}

/// A process's loop.
#[derive(Debug, Clone)]
pub struct ProcessConfig {
    /// Real-time settings for the loop thread.
    pub rt: RtSettings,
    /// Cycle.
    pub period_ns: i64,
    /// Phase of the cycle grid after the start.
    pub phase_ns: i64,
    /// Stop at this node time.
    pub end_s: Option<f64>,
    /// Persistent bus failure ends the run.
    pub bus_fail_s: f64,
    /// Start time.
    pub start: Start,
    /// Trace ring capacity, rows.
    pub trace_capacity: usize,
}

/// What a process run leaves.
pub struct ProcessOutcome<N> {
    /// The node, for its report.
    pub node: N,
    /// The loop's report.
    pub task: TaskReport,
    /// Common start.
    pub start_ns: i64,
    /// Settings that could not be applied.
    pub rt_warnings: Vec<String>,
    /// Rows given to the sink.
    pub trace_rows: u64,
    /// Rows dropped (ring full).
    pub trace_dropped: u64,
    /// Events dropped (ring full).
    pub events_dropped: u64,
}

/// A process that could not run or finish.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    /// The loop thread could not start, or its output could not be written.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// The loop thread ended before it was ready.
    #[error("the real-time thread ended before it was ready")]
    NotReady,
    /// The start time on stdin was not a number.
    #[error("start time on stdin: `{0}` is not a CLOCK_MONOTONIC time in ns")]
    BadStart(String),
    /// The loop thread panicked.
    #[error("the real-time thread panicked")]
    Panicked,
}

/// Runs `node` on `bus` as the process's real-time loop; `sink` gets every trace row.
pub fn run<N, B>(
    mut sig: Signals,
    node: N,
    bus: B,
    cfg: ProcessConfig,
    mut sink: impl FnMut(&TraceRecord) -> std::io::Result<()>,
) -> Result<ProcessOutcome<N>, ProcessError>
where
    N: Node + Send + 'static,
    B: Bus + Send + 'static,
{
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = mpsc::channel::<()>();
    let (start_tx, start_rx) = mpsc::channel::<(i64, Option<i64>)>();
    let (mut trace, mut trace_rx) = RingSink::<TraceRecord>::new(cfg.trace_capacity.max(1));
    let (mut events, mut events_rx) = RingSink::<Event>::new(4096);
    let stop_rt = stop.clone();
    let rt_settings = cfg.rt.clone();
    let (period_ns, phase_ns, end_s, bus_fail_s) =
        (cfg.period_ns, cfg.phase_ns, cfg.end_s, cfg.bus_fail_s);
    let handle = std::thread::Builder::new()
        .name(format!("{}-rt", node.name()))
        .spawn(move || {
            let mut node = node;
            let mut bus = bus;
            let mut warnings = apply(&rt_settings);
            let _ = ready_tx.send(());
            let (start_ns, end_at_ns) = start_rx.recv().unwrap_or_else(|_| (now_ns(), None));
            node.clock_origin(start_ns);
            // Frames queued while the process waited for its start (a peer that ran before it)
            // are stale: read away at the start time, not judged in the first cycle as if they
            // had all just arrived (their intervals would read as jitter and early frames).
            // Read 200 us before the start, so that no peer's first frame (a peer started at the
            // same time) is read away; not at all when the start is that close or past.
            let mut clock = MonotonicClock;
            let flush_at_ns = start_ns - 200_000;
            let mut stale = 0u64;
            if clock.now_ns() < flush_at_ns {
                clock.sleep_until_ns(flush_at_ns);
                while stale < 1_000_000 && matches!(bus.try_recv(), Ok(Some(_))) {
                    stale += 1;
                }
            }
            if stale > 0 {
                warnings.push(format!(
                    "{stale} frame(s) received before the start time were discarded (stale)"
                ));
            }
            let run_cfg = RunConfig {
                start_ns,
                end_s: end_at_ns.map_or(end_s, |e| Some((e - start_ns) as f64 * 1e-9)),
                bus_fail_s,
                ..RunConfig::default()
            };
            let mut tasks = [Task {
                node: &mut node,
                bus: &mut bus,
                period_ns,
                phase_ns,
            }];
            let mut reports = runner::run(
                &mut clock,
                &mut tasks,
                &run_cfg,
                &stop_rt,
                &mut trace,
                &mut events,
            );
            let report = reports.remove(0);
            (
                node,
                report,
                start_ns,
                warnings,
                trace.dropped(),
                events.dropped(),
            )
        })?;
    if ready_rx.recv().is_err() {
        return Err(match handle.join() {
            Err(_) => ProcessError::Panicked,
            Ok(_) => ProcessError::NotReady,
        });
    }
    let start = match cfg.start {
        Start::At(t) => (t, None),
        Start::AfterReady(d) => (now_ns() + d, None),
        Start::Stdin => {
            println!("READY");
            std::io::stdout().flush()?;
            let mut line = String::new();
            std::io::stdin().read_line(&mut line)?;
            // `START_NS` or `START_NS END_NS`.
            let nums: Vec<Option<i64>> = line.split_whitespace().map(|w| w.parse().ok()).collect();
            match nums.as_slice() {
                [Some(t)] => (*t, None),
                [Some(t), Some(e)] if e > t => (*t, Some(*e)),
                _ => {
                    // Stop at once: the loop still deactivates (it has sent nothing yet).
                    stop.store(true, Ordering::SeqCst);
                    let _ = start_tx.send((now_ns(), None));
                    let _ = handle.join();
                    return Err(ProcessError::BadStart(line.trim().to_string()));
                }
            }
        }
    };
    let _ = start_tx.send(start);
    let mut rows = 0u64;
    let mut failure: Option<std::io::Error> = None;
    let mut drain = |trace_rx: &mut rtrb::Consumer<TraceRecord>,
                     events_rx: &mut rtrb::Consumer<Event>,
                     failure: &mut Option<std::io::Error>| {
        while let Ok(e) = events_rx.pop() {
            log_event(&e);
        }
        while let Ok(r) = trace_rx.pop() {
            if failure.is_none() {
                match sink(&r) {
                    Ok(()) => rows += 1,
                    Err(e) => {
                        tracing::error!("writing the trace failed: {e}; stopping the loop");
                        stop.store(true, Ordering::SeqCst);
                        *failure = Some(e);
                    }
                }
            }
        }
    };
    sig.rt.block_on(async {
        let mut tick = tokio::time::interval(std::time::Duration::from_millis(20));
        loop {
            tokio::select! {
                _ = sig.int.recv() => stop.store(true, Ordering::SeqCst),
                _ = sig.term.recv() => stop.store(true, Ordering::SeqCst),
                _ = tick.tick() => {}
            }
            drain(&mut trace_rx, &mut events_rx, &mut failure);
            if handle.is_finished() {
                break;
            }
        }
    });
    let joined = handle.join();
    drain(&mut trace_rx, &mut events_rx, &mut failure);
    let (node, task, start_ns, rt_warnings, trace_dropped, events_dropped) =
        joined.map_err(|_| ProcessError::Panicked)?;
    if let Some(e) = failure {
        return Err(ProcessError::Io(e));
    }
    Ok(ProcessOutcome {
        node,
        task,
        start_ns,
        rt_warnings,
        trace_rows: rows,
        trace_dropped,
        events_dropped,
    })
}

/// Writes an event as a `tracing` event: state changes at debug, safety reactions, overruns
/// and bus errors as warnings, the exit at info.
pub fn log_event(e: &Event) {
    log_event_at(e, false)
}

/// As [`log_event`]; `quiet` logs everything at debug (the offline sim, where the loop's
/// events are detail).
pub fn log_event_at(e: &Event, quiet: bool) {
    let (node, t_s) = (e.node, e.t_s);
    if quiet {
        tracing::debug!(node, t_s, event = ?e.kind, "loop event");
        return;
    }
    match e.kind {
        EventKind::State { from, to } => {
            tracing::debug!(node, t_s, from, to, "state change")
        }
        EventKind::Safety { action, reason } => {
            tracing::warn!(node, t_s, action, reason, "safety reaction")
        }
        EventKind::Overrun { missed } => {
            tracing::warn!(node, t_s, missed, "cycle overran its deadline")
        }
        EventKind::BusErrors { total } => {
            tracing::warn!(node, t_s, total, "bus send/receive errors")
        }
        EventKind::Note { what, value } => tracing::info!(node, t_s, what, value, "note"),
        EventKind::Cause {
            message,
            cause,
            last_frame_rejected,
            value,
        } => tracing::warn!(
            node,
            t_s,
            message,
            cause,
            last_frame_rejected,
            value,
            "the reaction's cause"
        ),
        EventKind::Exit { exit } => tracing::info!(node, t_s, exit = exit.name(), "loop ended"),
        EventKind::Deactivated { cycles } => {
            tracing::info!(node, t_s, cycles, "safe deactivation done")
        }
    }
}
