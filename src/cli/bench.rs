//! `bsg-hil bench`: the main job. Starts the plant and the ECU as child processes on a CAN
//! interface with one common start time, records the bus (kernel receive timestamps, candump
//! `-l` format), waits for the scenario to end, and reduces the processes' traces and reports to
//! the same `summary.json`, `trace.csv` and plots as `bsg-hil sim`, plus `timing.json`, the bus
//! log `candump.log` and `comparison.json` against the offline sim of the same scenario.
//! `--kill-ecu-at` / `--kill-plant-at` SIGKILL a process mid-run (safety tests);
//! `--restart-ecu-at` then starts a fresh ECU process on the running bus (its report and trace
//! go to `<out>/ecu-restarted/`), as an ECU reset or a crashed process restarted by a watchdog.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context};
use serde_json::json;

use bsg_hil::bus::{BusSpec, Frame};
use bsg_hil::config::{Scenario, TuningKind};
use bsg_hil::dbc::candump;
use bsg_hil::node::ecu::EcuNodeReport;
use bsg_hil::node::plant::PlantNodeReport;
use bsg_hil::rt;
use bsg_hil::rt::report::{self, ProcessReport};
use bsg_hil::sim::{self, output, RunFacts, TraceRow};
use bsg_hil::trace;

use crate::cli::{LogFormat, UsageError};
use crate::out;

/// `bsg-hil bench` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Tuning (`stiff` or `active-damping`); default: the scenario's.
    #[arg(long, value_parser = clap::builder::ValueParser::new(|s: &str| s.parse::<TuningKind>()))]
    pub tuning: Option<TuningKind>,
    /// Override a config key (repeatable; passed to both processes).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Output directory.
    #[arg(long, default_value = "target/bench")]
    pub out: PathBuf,
    /// Bus (the ECU's; the plant's too unless --plant-iface): a SocketCAN interface (`vcan0`,
    /// `socketcan:can0`) or `udp:GROUP:PORT` (python-can's udp_multicast).
    #[arg(long, default_value = "vcan0")]
    pub iface: String,
    /// The plant's bus, when a gateway (the fault injector) sits between the two.
    #[arg(long)]
    pub plant_iface: Option<String>,
    /// SIGKILL the ECU process this long after the start.
    #[arg(long, value_name = "S")]
    pub kill_ecu_at: Option<f64>,
    /// Spawn a new ECU process this long after the start (later than --kill-ecu-at); it starts
    /// cycling --start-delay-s later (its load time), on the running bus and the same cycle
    /// grid, and runs to the scenario's end.
    #[arg(long, value_name = "S", requires = "kill_ecu_at")]
    pub restart_ecu_at: Option<f64>,
    /// SIGKILL the plant process this long after the start.
    #[arg(long, value_name = "S")]
    pub kill_plant_at: Option<f64>,
    /// SIGINT the ECU process this long after the start (an operator's Ctrl-C: it disarms).
    #[arg(long, value_name = "S")]
    pub interrupt_ecu_at: Option<f64>,
    /// The buses to record into candump.log (repeatable; default: the ECU's and the plant's).
    /// One is enough when both interfaces are on one wire (can0 and can1 of one bus).
    #[arg(long, value_name = "BUS")]
    pub record: Vec<String>,
    /// Time from both processes being ready to the common start.
    #[arg(long, default_value_t = 0.1)]
    pub start_delay_s: f64,
    /// Go on with traces of more than a million rows (see `sim --allow-large-output`).
    #[arg(long)]
    pub allow_large_output: bool,
    /// SCHED_FIFO priority for both processes.
    #[arg(long)]
    pub fifo: Option<i32>,
    /// Arm the ECU (a physical interface needs it); the bench is scripted, so with --confirm.
    #[arg(long, requires = "confirm")]
    pub arm: bool,
    /// The ECU's interface name, confirming --arm.
    #[arg(long, value_name = "IFACE", requires = "arm")]
    pub confirm: Option<String>,
    /// Arming as on a physical interface, on a virtual one (a dry run).
    #[arg(long)]
    pub require_arming: bool,
}

struct Recorder {
    stop: Arc<AtomicBool>,
    handle: std::thread::JoinHandle<anyhow::Result<Vec<(f64, Frame)>>>,
    label: String,
}

/// The name a bus has in candump.log: the interface, or `udp<port>` (candump log readers want
/// an alphanumeric channel).
fn log_label(spec: &BusSpec) -> String {
    match spec {
        BusSpec::SocketCan(i) => i.clone(),
        BusSpec::Udp { port, .. } => format!("udp{port}"),
        BusSpec::Inproc => "inproc".into(),
    }
}

/// Records every frame on a bus with its receive time (the kernel's where the backend has one).
fn start_recorder(spec: &BusSpec) -> anyhow::Result<Recorder> {
    let mut bus = spec
        .open()
        .map_err(|e| anyhow::anyhow!("recorder on {spec}: {e}"))?;
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    let name = spec.to_string();
    let handle = std::thread::Builder::new()
        .name("recorder".into())
        .spawn(move || {
            let mut log = Vec::with_capacity(1 << 16);
            while !stop2.load(Ordering::Relaxed) {
                match bus.recv_timeout(Duration::from_millis(50)) {
                    Ok(Some(x)) => log.push(x),
                    Ok(None) => {}
                    Err(e) => bail!("recorder on {name}: {e}"),
                }
            }
            Ok(log)
        })?;
    Ok(Recorder {
        stop,
        handle,
        label: log_label(spec),
    })
}

/// Starts a plant or ECU process. With `die_with_parent` it gets SIGTERM when the thread that
/// started it ends (`PR_SET_PDEATHSIG`): a bench killed or crashed takes its processes down
/// through their own stop path (the ECU disarms), instead of leaving them on the bus holding
/// its pipes. Linux ties that signal to the spawning thread, so only children spawned by the
/// thread that also waits for them ask for it.
fn spawn(
    kind: &str,
    a: &BenchArgs,
    log: LogFormat,
    out: &Path,
    extra: &[String],
    die_with_parent: bool,
) -> anyhow::Result<Child> {
    let exe = std::env::current_exe()?;
    let mut c = Command::new(exe);
    if die_with_parent {
        let parent = std::process::id() as libc::pid_t;
        // SAFETY: between fork and exec only async-signal-safe calls: prctl(2), getppid(2).
        unsafe {
            std::os::unix::process::CommandExt::pre_exec(&mut c, move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The bench ended before the signal was asked for: do not run orphaned (an OS
                // error code, as nothing may allocate here).
                if libc::getppid() != parent {
                    return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
                }
                Ok(())
            });
        }
    }
    let iface = match (kind, &a.plant_iface) {
        ("plant", Some(p)) => p,
        _ => &a.iface,
    };
    c.arg(kind)
        .arg("--config")
        .arg(&a.scenario)
        .arg("--iface")
        .arg(iface)
        .arg("--out")
        .arg(out)
        .arg("--start-from-stdin")
        .arg("--log-format")
        .arg(log.as_str())
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped());
    for s in &a.set {
        c.arg("--set").arg(s);
    }
    if let Some(p) = a.fifo {
        c.arg("--fifo").arg(p.to_string());
    }
    c.args(extra);
    c.spawn()
        .with_context(|| format!("starting the {kind} process"))
}

/// Reads the child's READY line (it has loaded and applied its real-time settings).
fn wait_ready(name: &str, child: &mut Child) -> anyhow::Result<()> {
    let out = child.stdout.take().context("child stdout")?;
    let mut line = String::new();
    std::io::BufRead::read_line(&mut std::io::BufReader::new(out), &mut line)?;
    if line.trim() != "READY" {
        let _ = child.kill();
        bail!("the {name} process did not get ready (see its messages above)");
    }
    Ok(())
}

/// Starts a fresh ECU at `at_s` after the common start, on the bench's cycle grid (its first
/// cycle on a multiple of `cycle_s` after `start_ns`), running to the scenario's end.
fn restart_ecu(
    a: &BenchArgs,
    log: LogFormat,
    tuning_arg: &[String],
    start_ns: i64,
    at_s: f64,
    cycle_s: f64,
    duration_s: f64,
) -> anyhow::Result<Child> {
    rt::sleep_until_ns(start_ns + (at_s * 1e9) as i64);
    let out = a.out.join("ecu-restarted");
    std::fs::create_dir_all(&out)?;
    let cycle_ns = (cycle_s * 1e9).round() as i64;
    // The new process's own clock starts at 0; it runs what is left of the scenario.
    let remaining = |t0_ns: i64| duration_s - (t0_ns - start_ns) as f64 * 1e-9;
    let mut extra = tuning_arg.to_vec();
    let planned = start_ns + (((at_s + a.start_delay_s) * 1e9) as i64 / cycle_ns + 1) * cycle_ns;
    extra.extend([
        "--set".into(),
        format!("scenario.duration_s={}", remaining(planned).max(cycle_s)),
    ]);
    // Spawned by a thread that ends before the child does: no parent-death signal (above).
    let mut child = spawn("ecu", a, log, &out, &extra, false)?;
    wait_ready("restarted ECU", &mut child)?;
    let now = rt::now_ns();
    let t0 = planned.max(now + cycle_ns - (now - start_ns).rem_euclid(cycle_ns));
    // And the scenario's end: started later than planned (a slow spawn), it must still end
    // with the plant, not outlive it by the delay and time its status out.
    let end_ns = start_ns + (duration_s * 1e9).round() as i64;
    let mut stdin = child.stdin.take().context("child stdin")?;
    writeln!(stdin, "{t0} {end_ns}")?;
    Ok(child)
}

fn kill_at(pid: u32, at_ns: i64) -> std::thread::JoinHandle<()> {
    signal_at(pid, at_ns, libc::SIGKILL)
}

fn signal_at(pid: u32, at_ns: i64, sig: i32) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        rt::sleep_until_ns(at_ns);
        // SAFETY: kill(2) on a child's pid; the worst case is ESRCH if it already ended.
        unsafe { libc::kill(pid as i32, sig) };
    })
}

/// RMS difference of the crank speed between two traces, the second interpolated at the first's
/// times (rpm).
fn crank_rms_diff_rpm(a: &[TraceRow], b: &[TraceRow]) -> Option<f64> {
    if b.len() < 2 {
        return None;
    }
    let (mut sum, mut n, mut j) = (0.0, 0usize, 0);
    for r in a {
        while j + 2 < b.len() && b[j + 1].t_s < r.t_s {
            j += 1;
        }
        let (p, q) = (&b[j], &b[j + 1]);
        if r.t_s < p.t_s || r.t_s > q.t_s {
            continue;
        }
        let f = (r.t_s - p.t_s) / (q.t_s - p.t_s);
        let v = p.omega_ice_rad_s + f * (q.omega_ice_rad_s - p.omega_ice_rad_s);
        let d = bsg_hil::rad_s_to_rpm(r.omega_ice_rad_s - v);
        sum += d * d;
        n += 1;
    }
    (n > 0).then(|| (sum / n as f64).sqrt())
}

/// `bsg-hil bench`.
pub fn bench(a: BenchArgs, log: LogFormat) -> anyhow::Result<()> {
    let s = Scenario::load(&a.scenario, &a.set)?;
    s.check_output(a.allow_large_output)?;
    let kind = a.tuning.unwrap_or(s.ecu.tuning);
    if s.bus.link != bsg_hil::config::LinkKind::Dbc {
        bail!(UsageError(format!(
            "{}: bus.link must be \"dbc\" for the bench (it runs over a bus)",
            a.scenario.display()
        )));
    }
    if let (Some(k), Some(r)) = (a.kill_ecu_at, a.restart_ecu_at) {
        if r <= k {
            bail!(UsageError(format!(
                "--restart-ecu-at ({r} s) must be after --kill-ecu-at ({k} s): two ECUs would send at once"
            )));
        }
    }
    // Everything the processes will load, checked here first: a bad DBC, role, map or E2E
    // scheme is the user's to fix (exit 2), before anything is started.
    {
        let db = s.load_dbc()?;
        let roles = s.resolve_roles(&db)?;
        bsg_hil::node::plant::PlantNode::new(&s.plant_node_params(), &db, roles, 0.0)
            .map_err(UsageError)?;
        bsg_hil::node::ecu::EcuNode::new(&s.ecu_node_params(), &db, roles, kind, 0.0)
            .map_err(UsageError)?;
    }
    let ecu_spec: BusSpec = a.iface.parse()?;
    let plant_spec: BusSpec = match &a.plant_iface {
        Some(p) => p.parse()?,
        None => ecu_spec.clone(),
    };
    crate::cli::proc::check_bus(&ecu_spec)?;
    crate::cli::proc::check_bus(&plant_spec)?;
    std::fs::create_dir_all(&a.out)?;
    for f in [
        "plant-report.json",
        "ecu-report.json",
        "plant-trace.csv",
        "ecu-trace.csv",
    ] {
        let _ = std::fs::remove_file(a.out.join(f));
    }
    let mut record: Vec<BusSpec> = a
        .record
        .iter()
        .map(|r| r.parse())
        .collect::<Result<_, _>>()?;
    if record.is_empty() {
        record.push(ecu_spec.clone());
        if plant_spec != ecu_spec {
            record.push(plant_spec.clone());
        }
    }
    let mut recs = Vec::new();
    for r in &record {
        recs.push(start_recorder(r)?);
    }
    let mut tuning_arg = vec!["--tuning".to_string(), kind.as_str().to_string()];
    if a.arm {
        tuning_arg.push("--arm".into());
    }
    if let Some(c) = &a.confirm {
        tuning_arg.extend(["--confirm".into(), c.clone()]);
    }
    if a.require_arming {
        tuning_arg.push("--require-arming".into());
    }
    let mut plant = spawn("plant", &a, log, &a.out, &[], true)?;
    let mut ecu = spawn("ecu", &a, log, &a.out, &tuning_arg, true)?;
    // Both load, apply their real-time settings and say READY; then one common start time.
    for (name, child) in [("plant", &mut plant), ("ecu", &mut ecu)] {
        wait_ready(name, child)?;
    }
    let start_ns = rt::now_ns() + (a.start_delay_s * 1e9) as i64;
    for child in [&mut plant, &mut ecu] {
        let mut stdin = child.stdin.take().context("child stdin")?;
        writeln!(stdin, "{start_ns}")?;
    }
    tracing::info!(bus = %ecu_spec, plant_bus = %plant_spec, scenario = %s.scenario.name, "bench started");
    let restarted = a.restart_ecu_at.map(|at| {
        let (a2, tuning_arg, cycle_s, duration_s) = (
            a.clone(),
            tuning_arg.clone(),
            s.bus.plant_cycle_s,
            s.scenario.duration_s,
        );
        std::thread::spawn(move || {
            restart_ecu(&a2, log, &tuning_arg, start_ns, at, cycle_s, duration_s)
        })
    });
    let wall0 = std::time::Instant::now();
    let mut killers = Vec::new();
    if let Some(t) = a.kill_ecu_at {
        killers.push(kill_at(ecu.id(), start_ns + (t * 1e9) as i64));
    }
    if let Some(t) = a.kill_plant_at {
        killers.push(kill_at(plant.id(), start_ns + (t * 1e9) as i64));
    }
    if let Some(t) = a.interrupt_ecu_at {
        killers.push(signal_at(
            ecu.id(),
            start_ns + (t * 1e9) as i64,
            libc::SIGINT,
        ));
    }
    let ps = plant.wait()?;
    let es = ecu.wait()?;
    for k in killers {
        let _ = k.join();
    }
    if let Some(h) = restarted {
        let mut child = h
            .join()
            .map_err(|_| anyhow::anyhow!("ECU restart thread panicked"))??;
        let rs = child.wait()?;
        if !rs.success() {
            bail!("the restarted ECU process failed ({rs}); see its messages above");
        }
    }
    std::thread::sleep(Duration::from_millis(100));
    let mut log_rows: Vec<(f64, String, Frame)> = Vec::new();
    for rec in &recs {
        rec.stop.store(true, Ordering::Relaxed);
    }
    for rec in recs {
        let label = rec.label.clone();
        let part = rec
            .handle
            .join()
            .map_err(|_| anyhow::anyhow!("recorder panicked"))??;
        log_rows.extend(part.into_iter().map(|(t, f)| (t, label.clone(), f)));
    }
    log_rows.sort_by(|x, y| x.0.total_cmp(&y.0));
    let wall_s = (wall0.elapsed().as_secs_f64() - a.start_delay_s).max(0.0);

    // The bus log, candump -l format.
    let log_path = a.out.join("candump.log");
    {
        let mut w = std::io::BufWriter::new(std::fs::File::create(&log_path)?);
        for (t, label, f) in &log_rows {
            writeln!(w, "{}", candump::format_log_line(*t, label, f))?;
        }
        w.flush()?;
    }
    let killed_ecu = a.kill_ecu_at.is_some();
    let killed_plant = a.kill_plant_at.is_some();
    if !ps.success() && !killed_plant {
        bail!("the plant process failed ({ps}); see its messages above");
    }
    if !es.success() && !killed_ecu {
        bail!("the ECU process failed ({es}); see its messages above");
    }
    // A killed process wrote no report; any other must have written a valid one.
    let plant_rep: Option<ProcessReport<PlantNodeReport>> =
        read_report(&a.out.join("plant-report.json"), killed_plant)?;
    let ecu_rep: Option<ProcessReport<EcuNodeReport>> =
        read_report(&a.out.join("ecu-report.json"), killed_ecu)?;

    // Trace and summary, as the sim writes them.
    let ratio = s.ratio();
    let (mut rows, bad) = trace::read_trace_csv(&a.out.join("plant-trace.csv"), ratio)
        .context("reading the plant's trace")?;
    let ecu_trace = match trace::read_ecu_csv(&a.out.join("ecu-trace.csv")) {
        Ok((ecu_rows, _)) => {
            trace::merge_ecu(&mut rows, &ecu_rows);
            ecu_rows
        }
        Err(_) => Vec::new(),
    };
    // The ECU process computed the same tuning from the same scenario at its start-up.
    let tuning = bsg_hil::ecu::tuning::compute(&s.ecu_params(), kind)?;
    let facts = RunFacts {
        t_fire: rows.iter().find(|r| r.engine_state == 2).map(|r| r.t_s),
        release: ecu_rep.as_ref().and_then(|r| r.release_s),
        diverged: false,
        simulated_s: rows.last().map_or(0.0, |r| r.t_s),
        wall_s,
        loop_delay_s: s.bus.plant_cycle_s,
        running_at_end: rows.last().is_some_and(|r| r.engine_state == 2),
    };
    let summary = sim::summarize(&s, tuning, &rows, facts);
    let run = sim::SimRun {
        trace: rows,
        summary,
        ecu_trace,
        bus_log: Vec::new(),
    };
    output::write_run(&a.out, &run, ratio)?;
    let frames_rejected: u64 = plant_rep
        .iter()
        .flat_map(|r| &r.node.rx)
        .chain(ecu_rep.iter().flat_map(|r| &r.node.rx))
        .map(|m| m.rejected)
        .sum();
    let missed: u64 = plant_rep.as_ref().map_or(0, |r| r.timing.missed_deadlines)
        + ecu_rep.as_ref().map_or(0, |r| r.timing.missed_deadlines);
    let timing = json!({
        "plant": plant_rep.as_ref().map(loop_json),
        "ecu": ecu_rep.as_ref().map(loop_json),
        "missed_deadlines": missed,
        "frames_rejected": frames_rejected,
        "frames_logged": log_rows.len(),
        "trace_rows_unparsed": bad,
        "in_vm": std::env::var("BSG_HIL_IN_VM").is_ok(),
    });
    output::write_json(&a.out.join("timing.json"), &timing)?;
    let mut sum_v = serde_json::to_value(&run.summary)?;
    sum_v["bus"] = json!({
        "iface": a.iface, "frames_rejected": frames_rejected, "frames_logged": log_rows.len(),
        "plant": plant_rep.as_ref().map(|r| &r.node),
        "ecu": ecu_rep.as_ref().map(|r| &r.node),
        "plant_states_s": plant_rep.as_ref().map(|r| &r.states_s),
        "ecu_states_s": ecu_rep.as_ref().map(|r| &r.states_s),
    });
    output::write_json(&a.out.join("summary.json"), &sum_v)?;

    // The offline sim of the same scenario, for comparison.
    let offline = sim::run(&s, kind)?;
    let pct = |x: Option<f64>, y: Option<f64>| match (x, y) {
        (Some(x), Some(y)) if y != 0.0 => Some(100.0 * (x / y - 1.0)),
        _ => None,
    };
    let b = &run.summary;
    let o = &offline.summary;
    let cmp = json!({
        "scenario": s.scenario.name, "tuning": kind.as_str(),
        "bench": {"t_750rpm_s": b.t_750rpm_s, "start_vibration_nm": b.start_vibration_nm, "residual_vibration_nm": b.residual_vibration_nm, "idle_held": b.idle_held},
        "sim": {"t_750rpm_s": o.t_750rpm_s, "start_vibration_nm": o.start_vibration_nm, "residual_vibration_nm": o.residual_vibration_nm, "idle_held": o.idle_held},
        "t_750rpm_diff_pct": pct(b.t_750rpm_s, o.t_750rpm_s),
        "start_vibration_diff_pct": pct(b.start_vibration_nm, o.start_vibration_nm),
        "crank_speed_rms_diff_rpm": crank_rms_diff_rpm(&run.trace, &offline.trace),
        "time_10_80_kmh_s": {"bench": b.time_10_80_kmh_s, "sim": o.time_10_80_kmh_s},
        "time_10_80_diff_pct": pct(b.time_10_80_kmh_s, o.time_10_80_kmh_s),
    });
    output::write_json(&a.out.join("comparison.json"), &cmp)?;
    out!(
        "bench {} [{}] on {}: t_750rpm {} s (sim {}), start vibration {} N m (sim {}), idle held {}, missed deadlines {}, frames rejected {}, ECU cycles held {}",
        s.scenario.name,
        kind.as_str(),
        ecu_spec,
        fmt(b.t_750rpm_s, 3),
        fmt(o.t_750rpm_s, 3),
        fmt(b.start_vibration_nm, 2),
        fmt(o.start_vibration_nm, 2),
        b.idle_held,
        missed,
        frames_rejected,
        ecu_rep.as_ref().map_or(0, |r| r.node.held_cycles)
    )?;
    out!("report:  {}", a.out.join("summary.json").display())?;
    out!("timing:  {}", a.out.join("timing.json").display())?;
    out!("vs sim:  {}", a.out.join("comparison.json").display())?;
    out!("plot:    {}", a.out.join("plot.svg").display())?;
    out!(
        "bus log: {} ({} frames, candump -l format)",
        log_path.display(),
        log_rows.len()
    )?;
    Ok(())
}

/// A process's loop figures for timing.json.
fn loop_json<N>(r: &ProcessReport<N>) -> serde_json::Value {
    json!({"latency": r.latency, "timing": r.timing, "rt_warnings": r.rt_warnings, "exit": r.exit})
}

/// A process's report: required unless the process was killed (then it may be missing).
fn read_report<N: serde::de::DeserializeOwned>(
    p: &Path,
    killed: bool,
) -> anyhow::Result<Option<ProcessReport<N>>> {
    match report::read(p) {
        Ok(r) => Ok(Some(r)),
        Err(report::ReportError::Io { .. }) if killed => Ok(None),
        Err(e) => Err(e.into()),
    }
}

fn fmt(v: Option<f64>, d: usize) -> String {
    v.map_or("n/a".into(), |v| format!("{v:.d$}"))
}
