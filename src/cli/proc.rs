//! `bsg-hil plant` and `bsg-hil ecu`: one node each as a real-time process on a bus.
//!
//! Each: catch signals first, load the scenario and the DBC, build the node, open the bus by
//! name (`--iface vcan0 | socketcan:can0 | udp:GROUP:PORT`), then hand node and bus to the
//! library's real-time process ([`bsg_hil::rt::process`]: loop thread, handshake, rings, the
//! deactivation on every way out) and write the trace and the typed report.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

use bsg_hil::bus::{Bus, BusError, BusSpec};
use bsg_hil::config::{Scenario, TuningKind};
use bsg_hil::dbc::Database;
use bsg_hil::ecu::tuning::Tuning;
use bsg_hil::node::arming::ArmingMode;
use bsg_hil::node::ecu::EcuNode;
use bsg_hil::node::plant::PlantNode;
use bsg_hil::node::Resolved;
use bsg_hil::rt::process::{self, ProcessConfig, ProcessOutcome, Signals, Start};
use bsg_hil::rt::report::ProcessReport;
use bsg_hil::rt::runner::LoopExit;
use bsg_hil::rt::RtSettings;
use bsg_hil::trace::{self, TraceRecord};

/// Arguments both processes take.
#[derive(Debug, Clone, clap::Args)]
pub struct ProcArgs {
    /// Scenario file (TOML).
    #[arg(long = "config")]
    pub config: PathBuf,
    /// Override a config key (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Bus: a SocketCAN interface (`vcan0`, `socketcan:can0`), `udp:GROUP:PORT` (python-can's
    /// udp_multicast), see README "Buses".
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

/// `bsg-hil ecu` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct EcuArgs {
    #[command(flatten)]
    pub args: ProcArgs,
    /// Tuning (`stiff` or `active-damping`); default: the scenario's.
    #[arg(long, value_parser = clap::builder::ValueParser::new(|s: &str| s.parse::<TuningKind>()))]
    pub tuning: Option<TuningKind>,
    /// Arm: on a physical interface the ECU sends nothing that enables or requests torque
    /// unless armed. Asks for the interface name to be typed, or takes --confirm.
    #[arg(long)]
    pub arm: bool,
    /// Non-interactive confirmation of --arm for a scripted bench: the interface's name, as
    /// the operator would type it (e.g. --confirm can0).
    #[arg(long, value_name = "IFACE", requires = "arm")]
    pub confirm: Option<String>,
    /// Treat the bus as physical (arming, as on can0) on a virtual one: the dry run of a bench.
    #[arg(long)]
    pub require_arming: bool,
}

struct Loaded {
    s: Scenario,
    db: Database,
    roles: Resolved,
    rt: RtSettings,
    spec: BusSpec,
}

fn load(args: &ProcArgs) -> anyhow::Result<Loaded> {
    let s = Scenario::load(&args.config, &args.set)?;
    let db = s.load_dbc()?;
    let roles = s.resolve_roles(&db)?;
    for w in roles.warnings(&db) {
        tracing::warn!("{w}");
    }
    let mut rt = s.rt.clone();
    if args.fifo.is_some() {
        rt.fifo_priority = args.fifo;
    }
    rt.mlockall |= args.mlockall;
    if args.cpu.is_some() {
        rt.cpu = args.cpu;
    }
    let spec: BusSpec = args.iface.parse()?;
    if let Some(d) = args.duration_s.filter(|d| !(d.is_finite() && *d >= 0.0)) {
        bail!(crate::cli::UsageError(format!(
            "--duration-s {d}: must be a finite number ≥ 0"
        )));
    }
    if !(args.bus_fail_s.is_finite() && args.bus_fail_s > 0.0) {
        bail!(crate::cli::UsageError(format!(
            "--bus-fail-s {}: must be a finite number > 0",
            args.bus_fail_s
        )));
    }
    Ok(Loaded {
        s,
        db,
        roles,
        rt,
        spec,
    })
}

/// Opens a bus by name for a node, with what to do when it cannot be opened.
pub fn open_bus(spec: &BusSpec) -> anyhow::Result<Box<dyn Bus + Send>> {
    spec.open().map_err(|e| match (&e, spec) {
        (BusError::Spec(_), _) => anyhow::Error::new(e),
        (_, BusSpec::SocketCan(i)) => anyhow::anyhow!(
            "cannot open CAN interface {i}: {e}. On a kernel with vcan run tools/vcan-up; on one \
             without CAN run the command inside tools/vcan-vm, or use a udp: bus"
        ),
        _ => anyhow::anyhow!("cannot open bus {spec}: {e}"),
    })
}

/// Refuses to start a node whose messages include CAN FD ones on a bus that carries classic CAN
/// only (every such frame would fail to send): names them and the cure.
fn require_fd(bus: &dyn Bus, l: &Loaded, sent: &[usize]) -> anyhow::Result<()> {
    let fd: Vec<&str> = sent
        .iter()
        .map(|&mi| &l.db.messages[mi])
        .filter(|m| m.fd)
        .map(|m| m.name.as_str())
        .collect();
    if fd.is_empty() || bus.carries_fd() {
        return Ok(());
    }
    anyhow::bail!(
        "{} carries classic CAN only (its MTU is not CAN FD's 72), but {} {} CAN FD in the DBC (VFrameFormat, or more \
         than 8 bytes): set up a CAN FD controller with `ip link set IF type can bitrate B \
         dbitrate D fd on`, a vcan with `ip link set IF mtu 72`",
        l.spec,
        fd.join(", "),
        if fd.len() == 1 { "is" } else { "are" }
    )
}

fn config(args: &ProcArgs, l: &Loaded, period_s: f64, phase_s: f64) -> ProcessConfig {
    let dur = args.duration_s.unwrap_or(l.s.scenario.duration_s);
    ProcessConfig {
        rt: l.rt.clone(),
        period_ns: (period_s * 1e9).round() as i64,
        phase_ns: (phase_s * 1e9).round() as i64,
        end_s: (dur > 0.0).then_some(dur),
        bus_fail_s: args.bus_fail_s,
        start: match (args.start_from_stdin, args.start_at_ns) {
            (true, _) => Start::Stdin,
            (false, Some(t)) => Start::At(t),
            (false, None) => Start::AfterReady(100_000_000),
        },
        trace_capacity: 1 << 16,
    }
}

/// What a process knows at its end besides the loop's and the node's reports.
struct Finish<'a, N> {
    process: &'static str,
    args: &'a ProcArgs,
    s: &'a Scenario,
    period_s: f64,
    tuning: Option<Tuning>,
    release_s: Option<f64>,
    node: N,
}

/// Peak resident set size of this process, KiB (0 if getrusage fails).
fn max_rss_kib() -> u64 {
    // SAFETY: getrusage writes into the zeroed struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } == 0 {
        u64::try_from(u.ru_maxrss).unwrap_or(0) // Linux: KiB
    } else {
        0
    }
}

/// Writes `<process>-report.json`, logs the end, and fails if the loop did.
fn finish<N: serde::Serialize, M>(f: Finish<N>, o: &ProcessOutcome<M>) -> anyhow::Result<()> {
    for warn in &o.rt_warnings {
        tracing::warn!(process = f.process, "{warn}");
    }
    let report = ProcessReport {
        process: f.process.to_string(),
        iface: f.args.iface.clone(),
        scenario: f.s.scenario.name.clone(),
        tuning: f.tuning,
        release_s: f.release_s,
        start_at_ns: o.start_ns,
        period_s: f.period_s,
        exit: o.task.exit,
        latency: o.task.latency,
        timing: o.task.timing,
        rt_warnings: o.rt_warnings.clone(),
        max_rss_kib: max_rss_kib(),
        trace_rows: o.trace_rows,
        trace_dropped: o.trace_dropped,
        events_dropped: o.events_dropped,
        last_t_s: o.task.last_t_s,
        deactivation_cycles: o.task.deactivation_cycles,
        states_s: o.task.states_s.clone(),
        node: f.node,
    };
    let p = f.args.out.join(format!("{}-report.json", f.process));
    write_json(&p, &report)?;
    tracing::info!(
        process = f.process,
        exit = report.exit.name(),
        cycles = report.timing.cycles,
        missed_deadlines = report.timing.missed_deadlines,
        report = %p.display(),
        "process ended"
    );
    if report.exit.is_failure() {
        bail!("{}: the loop ended with `{}`", f.process, report.exit);
    }
    Ok(())
}

fn write_json<T: serde::Serialize>(p: &Path, v: &T) -> anyhow::Result<()> {
    std::fs::write(p, serde_json::to_string_pretty(v)? + "\n")
        .with_context(|| format!("writing {}", p.display()))
}

fn trace_file(
    dir: &Path,
    name: &str,
    header: &str,
) -> anyhow::Result<std::io::BufWriter<std::fs::File>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let p = dir.join(name);
    let mut w = std::io::BufWriter::new(
        std::fs::File::create(&p).with_context(|| format!("creating {}", p.display()))?,
    );
    writeln!(w, "{header}")?;
    Ok(w)
}

/// `bsg-hil plant`.
pub fn plant(args: ProcArgs) -> anyhow::Result<()> {
    let sig = Signals::catch()?;
    let l = load(&args)?;
    let bus = open_bus(&l.spec)?;
    require_fd(&*bus, &l, &l.roles.plant_tx())?;
    let mut w = trace_file(&args.out, "plant-trace.csv", trace::TRACE_HEADER)?;
    let node = PlantNode::new(&l.s.plant_node_params(), &l.db, l.roles, 0.0)
        .map_err(anyhow::Error::msg)?;
    let period_s = l.s.bus.plant_cycle_s;
    let ratio = l.s.ratio();
    let o = process::run(
        sig,
        node,
        bus,
        config(&args, &l, period_s, 0.0),
        |r| match r {
            TraceRecord::Plant(row) => trace::write_trace_row(&mut w, row, ratio),
            TraceRecord::Ecu(_) => Ok(()),
        },
    )?;
    w.flush().context("writing plant-trace.csv")?;
    let f = Finish {
        process: "plant",
        args: &args,
        s: &l.s,
        period_s,
        tuning: None,
        release_s: None,
        node: o.node.report(),
    };
    finish(f, &o)
}

/// The interface name of a SocketCAN bus spec (what the operator types to arm).
fn iface_name(spec: &BusSpec) -> String {
    match spec {
        BusSpec::SocketCan(i) => i.clone(),
        other => other.to_string(),
    }
}

/// Whether the ECU must be armed, and whether the operator confirmed it.
fn arming_mode(a: &EcuArgs, spec: &BusSpec, s: &Scenario) -> anyhow::Result<ArmingMode> {
    use std::io::IsTerminal;
    let name = iface_name(spec);
    if !(spec.is_physical() || a.require_arming) {
        if a.arm {
            tracing::info!(bus = %spec, "virtual bus: no arming needed (--arm ignored)");
        }
        return Ok(ArmingMode::NotRequired);
    }
    if !a.arm {
        tracing::warn!(
            bus = %spec,
            "physical interface and no --arm: the ECU sends only the disarmed request \
             (zero torque, inverter mode off) for the whole run"
        );
        return Ok(ArmingMode::Unconfirmed);
    }
    let arming = &s.arming;
    tracing::info!(
        bus = %spec,
        "arming: preconditions, each for {} consecutive cycles within {} s: {} (DC link {}..{} V, \
         stability margin >= {})",
        arming.precondition_cycles,
        arming.timeout_s,
        bsg_hil::node::arming::PRECONDITIONS.join(", "),
        arming.dc_voltage_min_v,
        arming.dc_voltage_max_v,
        s.ecu.min_stability_margin
    );
    let typed = match &a.confirm {
        Some(c) => c.clone(),
        None => {
            if a.args.start_from_stdin || !std::io::stdin().is_terminal() {
                bail!(crate::cli::UsageError(format!(
                    "--arm on {name} needs the interface name typed at a terminal, or \
                     --confirm {name} on a scripted bench"
                )));
            }
            crate::errw!(
                "bsg-hil ecu: about to command torque into the inverter on {name}. \
                 Type the interface name to arm: "
            );
            let mut line = String::new();
            std::io::stdin().read_line(&mut line)?;
            line.trim().to_string()
        }
    };
    if typed != name {
        bail!(crate::cli::UsageError(format!(
            "arming not confirmed: `{typed}` is not `{name}`"
        )));
    }
    tracing::warn!(bus = %spec, "armed by the operator: torque once the preconditions hold");
    Ok(ArmingMode::Confirmed)
}

/// `bsg-hil ecu`.
pub fn ecu(a: EcuArgs) -> anyhow::Result<()> {
    let sig = Signals::catch()?;
    let l = load(&a.args)?;
    for w in l.s.envelope_warnings() {
        tracing::warn!("{w}");
    }
    // The interface must open before the operator is asked to arm (and told "armed"): opened
    // once to find out, and again after (a socket held open while the operator types would
    // queue frames that are stale when the loop starts).
    let probe = open_bus(&l.spec)?;
    require_fd(&*probe, &l, &l.roles.ecu_tx())?;
    drop(probe);
    let mode = arming_mode(&a, &l.spec, &l.s)?;
    let args = a.args;
    let kind = a.tuning.unwrap_or(l.s.ecu.tuning);
    let bus = open_bus(&l.spec)?;
    let mut w = trace_file(&args.out, "ecu-trace.csv", trace::ECU_TRACE_HEADER)?;
    let mut params = l.s.ecu_node_params();
    params.arming = mode;
    let node = EcuNode::new(&params, &l.db, l.roles, kind, 0.0).map_err(anyhow::Error::msg)?;
    let period_s = l.s.ecu.cycle_s;
    let cfg = config(&args, &l, period_s, l.s.bus.ecu_phase_s);
    let o = process::run(sig, node, bus, cfg, |r| match r {
        TraceRecord::Ecu(row) => trace::write_ecu_row(&mut w, row),
        TraceRecord::Plant(_) => Ok(()),
    })?;
    w.flush().context("writing ecu-trace.csv")?;
    let f = Finish {
        process: "ecu",
        args: &args,
        s: &l.s,
        period_s,
        tuning: Some(o.node.ecu.tuning().clone()),
        release_s: o.node.ecu.release_time_s(),
        node: o.node.report(),
    };
    // Why the loop ended, for the error line: a disarm's reason; a run that ended while arming
    // still waited is a refusal too (never "done" unarmed after --arm).
    let a = &f.node.arming;
    let unmet = || {
        let list = a
            .preconditions
            .iter()
            .filter(|p| !p.1)
            .map(|p| match p.2 {
                Some(v) => format!("{} ({v})", p.0),
                None => p.0.clone(),
            })
            .collect::<Vec<_>>()
            .join(", ");
        if list.is_empty() {
            // Each held at the last cycle, not yet for long enough.
            "none at the last cycle, but they had not yet held for arming.precondition_cycles \
             cycles in a row"
                .to_string()
        } else {
            list
        }
    };
    let ended_unarmed = a.mode == bsg_hil::node::arming::ArmingMode::Confirmed
        && a.armed_at_s.is_none()
        && !a.refused
        && o.task.exit == LoopExit::EndOfScenario;
    let why = match (&f.node.disarm_reason, ended_unarmed) {
        (_, true) => Some(format!(
            "the run ended before the ECU armed (arming.timeout_s is longer): preconditions \
             not met: {}",
            unmet()
        )),
        (Some(r), _) if a.refused => Some(format!("{r}: {}", unmet())),
        (Some(r), _) => Some(r.clone()),
        (None, _) => None,
    };
    finish(f, &o)
        .map_err(|e| match &why {
            Some(w) => anyhow::anyhow!("{e} ({w})"),
            None => e,
        })
        .and_then(|()| match why {
            Some(w) if ended_unarmed => bail!("ecu: {w}"),
            _ => Ok(()),
        })
}

/// A quick check that a bus can be opened and read (the bench, before it spawns anything).
pub fn check_bus(spec: &BusSpec) -> anyhow::Result<()> {
    let mut b = open_bus(spec)?;
    match b.try_recv() {
        Ok(_) | Err(BusError::QueueFull) => Ok(()),
        Err(e) => bail!("bus {spec}: {e}"),
    }
}
