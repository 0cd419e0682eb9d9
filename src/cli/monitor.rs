//! `bsg-hil monitor`: listen to a bus and judge every frame against the DBC, never sending.
//!
//! What a bench engineer runs first on a new inverter: per message its rate against the DBC's
//! cycle, cycle jitter, timeouts, checksum and counter errors (the same receive monitor the ECU
//! runs, on the kernel's receive timestamps), and, with `--config`, the decoded values of the
//! mapped roles in bench units. Every `--period-s` a JSON object on stdout and a table on stderr;
//! at the end a final object (`"final": true`). The bus is opened behind an adapter that refuses
//! to send, and on SocketCAN the controller's listen-only mode is checked and shown (without it
//! the controller still acknowledges frames on the wire, though this program sends none).

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use serde_json::{json, Value};

use bsg_hil::bus::{Bus, BusError, BusSpec, BusStatus, Frame};
use bsg_hil::config::Scenario;
use bsg_hil::dbc::monitor::{Monitor, MonitorConfig};
use bsg_hil::dbc::Database;
use bsg_hil::node::roles::{Codes, Resolved, RoleSpec, ROLES};

use crate::cli::UsageError;
use crate::out;

/// `bsg-hil monitor` arguments.
#[derive(Debug, clap::Args)]
pub struct MonitorArgs {
    /// The DBC (repeatable: merged); or --config.
    #[arg(long, required_unless_present = "config")]
    pub dbc: Vec<PathBuf>,
    /// A scenario: its DBC files, [bus.e2e] schemes, [bus.monitor] settings and [bus.roles]
    /// (the roles' values are shown).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The bus to listen on (`can0`, `vcan0`, `udp:GROUP:PORT`); or --log.
    #[arg(long, required_unless_present = "log")]
    pub iface: Option<String>,
    /// Report period.
    #[arg(long, default_value_t = 1.0)]
    pub period_s: f64,
    /// Stop after this long (0: until SIGINT/SIGTERM).
    #[arg(long, default_value_t = 0.0)]
    pub duration_s: f64,
    /// No table on stderr, only the JSON lines.
    #[arg(long)]
    pub quiet: bool,
    /// A live view in the terminal (messages, signals, roles with sparklines, events) instead
    /// of the table; keys: arrows select, p pause, / filter, q quit. The final JSON object goes
    /// to stdout on quit.
    #[arg(long)]
    pub tui: bool,
    /// Read a candump log (`candump -l` format, e.g. a bench's or `sim --bus-log`'s
    /// candump.log) instead of a bus.
    #[arg(long, value_name = "FILE", conflicts_with = "iface")]
    pub log: Option<PathBuf>,
    /// With --log: replay speed, 1 = as recorded, 10 = ten times faster, 0 = as fast as it
    /// reads.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
}

/// Where frames come from: a bus (kernel receive times) or a candump log (its times, replayed
/// at a speed).
pub struct Source {
    kind: SourceKind,
    t0: Option<f64>,
    t_now: f64,
    label: String,
}

enum SourceKind {
    Bus(ListenOnly),
    Log {
        frames: Vec<(f64, Frame)>,
        next: usize,
        speed: f64,
        wall0: std::time::Instant,
    },
}

impl Source {
    /// Takes one frame, if one is due within `timeout`, into the monitor and polls it. `None`:
    /// a log has ended (nothing more will come).
    pub fn next(&mut self, mon: &mut Monitor, timeout: Duration) -> anyhow::Result<Option<bool>> {
        match &mut self.kind {
            SourceKind::Bus(bus) => {
                // Time is the kernel's receive time from the first frame on; without frames,
                // the wall clock (so that a silent bus times out).
                let got = if let Some((ts, f)) = bus.recv_timeout(timeout)? {
                    if self.t0.is_none() {
                        // Authenticated messages carry the sender's CLOCK_MONOTONIC ms; the
                        // receive times here are the wall clock: place the first frame on the
                        // monotonic one.
                        let age_s = (bsg_hil::bus::unix_now_s() - ts).max(0.0);
                        mon.set_clock_origin_ms(
                            bsg_hil::rt::clock::now_ns() as f64 / 1e6 - age_s * 1e3,
                        );
                    }
                    let base = *self.t0.get_or_insert(ts);
                    self.t_now = ts - base;
                    mon.on_frame(self.t_now, f.id, f.extended, f.payload());
                    true
                } else {
                    if let Some(base) = self.t0 {
                        self.t_now = self.t_now.max(bsg_hil::bus::unix_now_s() - base);
                    }
                    false
                };
                if self.t0.is_some() {
                    mon.poll(self.t_now);
                }
                Ok(Some(got))
            }
            SourceKind::Log {
                frames,
                next,
                speed,
                wall0,
            } => {
                let Some(&(ts, f)) = frames.get(*next) else {
                    return Ok(None);
                };
                if self.t0.is_none() {
                    // A log's times are its senders' only for `sim --bus-log` (from 0):
                    // authenticated messages of a bench's log read as stale.
                    mon.set_clock_origin_ms(ts * 1e3);
                }
                let base = *self.t0.get_or_insert(ts);
                let rel = ts - base;
                if *speed > 0.0 {
                    let due = rel / *speed;
                    let el = wall0.elapsed().as_secs_f64();
                    if el < due {
                        std::thread::sleep(
                            Duration::try_from_secs_f64(due - el)
                                .map_or(timeout, |d| d.min(timeout)),
                        );
                        if wall0.elapsed().as_secs_f64() < due {
                            return Ok(Some(false));
                        }
                    }
                }
                *next += 1;
                self.t_now = rel;
                mon.on_frame(rel, f.id, f.extended, f.payload());
                // Every frame of one instant before the timeouts of that instant, as a node
                // drains its socket before it polls: a frame due exactly at its timeout, logged
                // after another message's frame of the same instant, has not timed out.
                if frames.get(*next).is_none_or(|&(t, _)| t != ts) {
                    mon.poll(rel);
                }
                Ok(Some(true))
            }
        }
    }

    /// Time now, s from the first frame.
    pub fn t_now(&self) -> f64 {
        self.t_now
    }

    /// What it reads, for a title.
    pub fn label(&self) -> String {
        self.label.clone()
    }

    /// The bus's status (a log: none).
    pub fn status(&self) -> BusStatus {
        match &self.kind {
            SourceKind::Bus(b) => b.status(),
            SourceKind::Log { .. } => BusStatus::default(),
        }
    }

    /// Sends refused (always 0: nothing here sends).
    pub fn send_refused(&self) -> u64 {
        match &self.kind {
            SourceKind::Bus(b) => b.1,
            SourceKind::Log { .. } => 0,
        }
    }
}

/// Reads a candump log's frames with their times; a bad line stops it, naming the line.
fn read_log(path: &std::path::Path) -> anyhow::Result<Vec<(f64, Frame)>> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| UsageError(format!("{}: cannot read: {e}", path.display())))?;
    let mut frames = Vec::new();
    for (n, line) in text.lines().enumerate() {
        match bsg_hil::dbc::candump::parse_line(line) {
            Ok(None) => {}
            Ok(Some(l)) => {
                let t = l.t_s.filter(|t| t.is_finite() && t.abs() < 1e12).ok_or_else(|| {
                    UsageError(format!(
                        "{}:{}: a line without a finite time (UNIX seconds or from 0): --log reads `candump -l` lines, `(t) iface ID#DATA`",
                        path.display(),
                        n + 1
                    ))
                })?;
                if let Some(&(prev, _)) = frames.last() {
                    if t < prev {
                        return Err(UsageError(format!(
                            "{}:{}: time {t} goes back from {prev}",
                            path.display(),
                            n + 1
                        ))
                        .into());
                    }
                }
                frames.push((t, l.frame));
            }
            Err(e) => {
                return Err(UsageError(format!("{}:{}: {e}", path.display(), n + 1)).into());
            }
        }
    }
    if frames.is_empty() {
        return Err(UsageError(format!("{}: no frames", path.display())).into());
    }
    Ok(frames)
}

/// A bus that cannot send: the monitor's guarantee, in the type.
pub struct ListenOnly(Box<dyn Bus + Send>, u64);

impl Bus for ListenOnly {
    fn send(&mut self, _f: &Frame) -> Result<(), BusError> {
        self.1 += 1;
        Err(BusError::Io("the monitor never sends".into()))
    }
    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        self.0.try_recv()
    }
    fn recv_timeout(&mut self, t: Duration) -> Result<Option<(f64, Frame)>, BusError> {
        self.0.recv_timeout(t)
    }
    fn status(&self) -> BusStatus {
        self.0.status()
    }
}

/// The controller's listen-only mode, from `ip -details -json link show` (None: not SocketCAN,
/// or not known).
fn listen_only(spec: &BusSpec) -> Option<bool> {
    let BusSpec::SocketCan(i) = spec else {
        return None;
    };
    let out = std::process::Command::new("ip")
        .args(["-details", "-json", "link", "show", i])
        .output()
        .ok()?;
    let v: Value = serde_json::from_slice(&out.stdout).ok()?;
    let info = &v[0]["linkinfo"];
    if info["info_kind"] != "can" {
        return Some(false); // vcan: no controller, no mode
    }
    let modes = info["info_data"]["ctrlmode"].as_array()?;
    Some(modes.iter().any(|m| m == "LISTEN-ONLY"))
}

/// `bsg-hil monitor`.
pub fn run(a: MonitorArgs) -> anyhow::Result<()> {
    if !(a.period_s > 0.0
        && a.period_s.is_finite()
        && a.duration_s >= 0.0
        && a.duration_s.is_finite())
    {
        return Err(UsageError("--period-s must be > 0 and --duration-s ≥ 0".into()).into());
    }
    let (db, monitor_cfg, roles) = match &a.config {
        Some(c) => {
            let s = Scenario::load(c, &[])?;
            let db = s.load_dbc()?;
            let roles = Some(s.resolve_roles(&db)?);
            (db, s.bus.monitor, roles)
        }
        None => {
            let mut files = a.dbc.iter();
            let first = files.next().context("--dbc")?;
            let mut db = Database::load(first)?;
            for f in files {
                db.merge(Database::load(f)?)?;
            }
            (db, MonitorConfig::default(), None)
        }
    };
    if !(a.speed == 0.0 || (1e-3..=1e6).contains(&a.speed)) {
        return Err(UsageError(
            "--speed must be 0 (as fast as it reads) or in [0.001, 1e6]".into(),
        )
        .into());
    }
    let (mut src, lo) = match (&a.log, &a.iface) {
        (Some(log), _) => (
            Source {
                kind: SourceKind::Log {
                    frames: read_log(log)?,
                    next: 0,
                    speed: a.speed,
                    wall0: std::time::Instant::now(),
                },
                t0: None,
                t_now: 0.0,
                label: format!("log {}", log.display()),
            },
            None,
        ),
        (None, Some(iface)) => {
            let spec: BusSpec = iface.parse()?;
            let lo = listen_only(&spec);
            match lo {
                Some(true) => tracing::info!(bus = %spec, "controller in listen-only mode"),
                Some(false) if spec.is_physical() => tracing::warn!(
                    bus = %spec,
                    "the controller is not in listen-only mode: it acknowledges frames on the wire \
                     (this program sends none); for a silent listener: ip link set {} down; ip link set {} \
                     type can listen-only on; ip link set {} up",
                    iface, iface, iface
                ),
                _ => {}
            }
            (
                Source {
                    kind: SourceKind::Bus(ListenOnly(crate::cli::proc::open_bus(&spec)?, 0)),
                    t0: None,
                    t_now: 0.0,
                    label: format!("{spec}"),
                },
                lo,
            )
        }
        (None, None) => return Err(UsageError("give --iface IF or --log FILE".into()).into()),
    };
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook_like::SIGINT, signal_hook_like::SIGTERM] {
        signal_hook_like::register(sig, stop.clone())?;
    }
    let mut mon = Monitor::new(&db, monitor_cfg);
    if a.tui {
        let (db2, roles2) = (db.clone(), roles);
        let duration = (a.duration_s > 0.0).then_some(a.duration_s);
        let v = crate::cli::monitor_tui::run(
            src,
            mon,
            &db,
            roles,
            stop,
            duration,
            move |mon, t, src| {
                // The final object's rates: the mean since the first frame.
                let mut last = vec![(0, None); db2.messages.len()];
                snapshot(
                    &db2,
                    mon,
                    &mut last,
                    roles2.as_ref(),
                    t,
                    t,
                    lo,
                    src.send_refused(),
                    src.status(),
                    true,
                )
            },
        )?;
        out!("{}", serde_json::to_string(&v)?)?;
        return Ok(());
    }
    let mut last_counts: Vec<Arrivals> = vec![(0, None); db.messages.len()];
    let mut next_report = a.period_s;
    let mut last_report_t = 0.0;
    let wall0 = std::time::Instant::now();
    let mut ended = false;
    loop {
        let stopping = ended
            || stop.load(std::sync::atomic::Ordering::Relaxed)
            || (a.duration_s > 0.0 && wall0.elapsed().as_secs_f64() >= a.duration_s);
        if !stopping && src.next(&mut mon, Duration::from_millis(20))?.is_none() {
            ended = true;
            continue;
        }
        let t_now = src.t_now();
        if stopping || t_now >= next_report {
            // One report per crossing, however far a gap in the bus carried the time; its rates
            // over the bus time it covers.
            let span = t_now - last_report_t;
            last_report_t = t_now;
            next_report = ((t_now / a.period_s).floor() + 1.0) * a.period_s;
            let v = snapshot(
                &db,
                &mon,
                &mut last_counts,
                roles.as_ref(),
                t_now,
                span,
                lo,
                src.send_refused(),
                src.status(),
                stopping,
            );
            out!("{}", serde_json::to_string(&v)?)?;
            if !a.quiet {
                table(&v)?;
            }
            if stopping {
                return Ok(());
            }
        }
    }
}

/// A message's frames received and when the last one arrived.
pub(crate) type Arrivals = (u64, Option<f64>);

/// A message's rate over the window: the frames received since its start over the time between
/// the last frame before it and the last one now, so a periodic message reads its rate exactly
/// (frames counted between two snapshot instants are ±1: ±10 % for a 10 Hz message in a
/// second). A message first seen within the window: from its first frame (`first_s`), the
/// frames after it over the time since. A message silent for more than two cycles over the time
/// to now (a stalled message's rate falls as it stays silent).
pub(crate) fn rate_hz(
    (c0, l0): Arrivals,
    (c, l): Arrivals,
    first_s: Option<f64>,
    cycle_s: Option<f64>,
    t_s: f64,
    span_s: f64,
) -> f64 {
    // n frames over n intervals: the first frame is where the span starts, not one of them.
    let (c0, l0) = match (l0, first_s) {
        (None, Some(f)) if c >= 2 => (1, Some(f)),
        _ => (c0, l0),
    };
    let n = c.saturating_sub(c0) as f64;
    match (l0, l) {
        (Some(a), Some(b)) if c > c0 && b > a => {
            let stalled = cycle_s.is_none_or(|cy| t_s - b > 2.0 * cy);
            n / if stalled { t_s - a } else { b - a }
        }
        _ if span_s > 0.05 => n / span_s,
        _ => 0.0,
    }
}

/// A mapped role's value as the monitor last accepted it.
pub(crate) enum RoleValue {
    /// In bench units (a flag or a count as a plain number).
    Number(f64),
    /// A coded role by its bench name; a code the binding does not know as `unmapped N`.
    Code(String),
}

/// The value of role `spec` now, or `None` if it is not mapped or its message has not been
/// accepted yet: what both the JSON reports and the TUI show.
pub(crate) fn role_value(roles: &Resolved, mon: &Monitor, spec: &RoleSpec) -> Option<RoleValue> {
    let b = roles.get(spec.id)?;
    if mon.counts(b.at.msg).accepted == 0 {
        return None;
    }
    let raw = mon.values(b.at.msg)[b.at.sig];
    Some(if spec.codes == Codes::None {
        RoleValue::Number(b.to_bench(raw))
    } else {
        let name = b
            .decode_code(raw)
            .and_then(|c| spec.codes.names().iter().find(|n| n.1 == c).map(|n| n.0));
        RoleValue::Code(name.map_or_else(|| format!("unmapped {raw}"), str::to_string))
    })
}

#[allow(clippy::too_many_arguments)]
fn snapshot(
    db: &Database,
    mon: &Monitor,
    last: &mut [Arrivals],
    roles: Option<&Resolved>,
    t_s: f64,
    span_s: f64,
    listen_only: Option<bool>,
    send_refused: u64,
    status: BusStatus,
    fin: bool,
) -> Value {
    let msgs: Vec<Value> = db
        .messages
        .iter()
        .enumerate()
        .filter(|(i, _)| mon.counts(*i).received > 0)
        .map(|(i, m)| {
            let c = mon.counts(i);
            let j = mon.jitter(i);
            let now = (c.received, mon.last_rx_s(i));
            let rate = rate_hz(last[i], now, mon.first_rx_s(i), m.cycle_s, t_s, span_s);
            last[i] = now;
            json!({
                "message": m.name, "id": m.id, "extended": m.extended,
                "received": c.received, "accepted": c.accepted,
                // The frames since the previous report over the time between their arrivals
                // (the first report's and a newly seen message's: over the report's bus time).
                "rate_hz": rate,
                "dbc_rate_hz": m.cycle_s.map(|c| 1.0 / c),
                "mean_cycle_ms": j.mean_s * 1e3, "jitter_ms": j.std_s * 1e3,
                "min_cycle_ms": j.min_s * 1e3, "max_cycle_ms": j.max_s * 1e3,
                "timeouts": c.timeouts, "crc_errors": c.crc_error,
                "counter_errors": c.counter_repeat + c.counter_jump,
                "wrong_dlc": c.wrong_dlc, "out_of_range": c.out_of_range,
                "too_early": c.too_early, "rejected": c.rejected(),
                "usable": mon.usable(i, t_s),
            })
        })
        .collect();
    let mut role_values = serde_json::Map::new();
    if let Some(r) = roles {
        for spec in &ROLES {
            match role_value(r, mon, spec) {
                Some(RoleValue::Number(v)) => role_values.insert(spec.name.into(), json!(v)),
                Some(RoleValue::Code(name)) => role_values.insert(spec.name.into(), json!(name)),
                None => None,
            };
        }
    }
    json!({
        "t_s": t_s, "final": fin, "messages": msgs, "roles": role_values,
        "unknown_ids": mon.unknown_ids, "listen_only": listen_only,
        "frames_sent": 0, "send_attempts_refused": send_refused, "bus_status": status,
    })
}

fn table(v: &Value) -> std::io::Result<()> {
    let mut e = std::io::stderr().lock();
    writeln!(
        e,
        "t = {:.1} s{}   unknown IDs {}   listen-only {}",
        v["t_s"].as_f64().unwrap_or(0.0),
        if v["final"] == true { " (final)" } else { "" },
        v["unknown_ids"],
        v["listen_only"]
            .as_bool()
            .map_or("n/a (not a CAN controller)".into(), |b| b.to_string())
    )?;
    writeln!(
        e,
        "  {:<20} {:>9} {:>8} {:>8} {:>9} {:>8} {:>5} {:>5} {:>5}",
        "message", "received", "rate/Hz", "DBC/Hz", "jitter/ms", "timeouts", "CRC", "ctr", "rej"
    )?;
    for m in v["messages"].as_array().into_iter().flatten() {
        writeln!(
            e,
            "  {:<20} {:>9} {:>8.1} {:>8} {:>9.3} {:>8} {:>5} {:>5} {:>5}",
            m["message"].as_str().unwrap_or("?"),
            m["received"].as_u64().unwrap_or(0),
            m["rate_hz"].as_f64().unwrap_or(0.0),
            m["dbc_rate_hz"]
                .as_f64()
                .map_or("-".into(), |r| format!("{r:.1}")),
            m["jitter_ms"].as_f64().unwrap_or(0.0),
            m["timeouts"].as_u64().unwrap_or(0),
            m["crc_errors"].as_u64().unwrap_or(0),
            m["counter_errors"].as_u64().unwrap_or(0),
            m["rejected"].as_u64().unwrap_or(0)
        )?;
    }
    if let Some(r) = v["roles"].as_object().filter(|r| !r.is_empty()) {
        let s: Vec<String> = r
            .iter()
            .map(|(k, x)| match x.as_f64() {
                Some(f) => format!("{k} {f:.2}"),
                None => format!("{k} {}", x.as_str().unwrap_or("?")),
            })
            .collect();
        writeln!(e, "  roles: {}", s.join(", "))?;
    }
    Ok(())
}

/// SIGINT/SIGTERM to a flag, without a runtime (the monitor is a plain blocking loop).
mod signal_hook_like {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, OnceLock};

    pub const SIGINT: i32 = libc::SIGINT;
    pub const SIGTERM: i32 = libc::SIGTERM;
    static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();

    extern "C" fn on_signal(_: libc::c_int) {
        if let Some(f) = FLAG.get() {
            f.store(true, Ordering::Relaxed);
        }
    }

    pub fn register(sig: i32, flag: Arc<AtomicBool>) -> std::io::Result<()> {
        let _ = FLAG.set(flag);
        // SAFETY: installs an async-signal-safe handler (an atomic store) for sig.
        let r = unsafe { libc::signal(sig, on_signal as *const () as libc::sighandler_t) };
        if r == libc::SIG_ERR {
            return Err(std::io::Error::last_os_error());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::rate_hz;

    /// A 10 Hz message over a window from a snapshot at 1.05 s (10 frames, the last at 1.0 s) to
    /// one at 2.1 s (21, the last at 2.1 s): 11 frames in 1.1 s of arrivals, 10 Hz exactly (the
    /// frames over the snapshots' 1.05 s read 10.48 Hz). Silent since, it falls; a message first
    /// seen inside the window counts from its first frame: 5 frames from 1.6 s to 2.0 s are 4
    /// intervals of 0.1 s, 10 Hz (5 frames over the 0.4 s read 12.5 Hz, the 102 Hz a new user saw
    /// for a 100 Hz message over a whole log); without a first time, the window's.
    #[test]
    fn a_periodic_message_reads_its_rate_exactly() {
        let r = rate_hz((10, Some(1.0)), (21, Some(2.1)), None, Some(0.1), 2.1, 1.05);
        assert!((r - 10.0).abs() < 1e-9, "{r}");
        let stalled = rate_hz((10, Some(1.0)), (21, Some(2.1)), None, Some(0.1), 2.5, 1.45);
        assert!((stalled - 11.0 / 1.5).abs() < 1e-9, "{stalled}");
        let first = rate_hz((0, None), (5, Some(2.0)), Some(1.6), Some(0.1), 2.0, 0.5);
        assert!((first - 10.0).abs() < 1e-9, "{first}");
        assert_eq!(
            rate_hz((0, None), (5, Some(2.0)), None, Some(0.1), 2.0, 0.5),
            10.0
        );
        assert_eq!(
            rate_hz((3, Some(1.0)), (3, Some(1.0)), None, Some(0.1), 2.0, 1.0),
            0.0
        );
    }
}
