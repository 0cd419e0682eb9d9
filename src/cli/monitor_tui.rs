//! `bsg-hil monitor --tui`: the listen-only monitor as a live terminal view (ratatui on
//! crossterm): the messages (rate over the last second, cycle jitter, age, E2E/counter state,
//! error counts), the decoded signals of the selected one, the mapped roles with sparklines, and
//! an event log (timeouts, rejections, intrusions, state changes, bus errors).
//!
//! Two threads: the reader takes every frame from the source into the monitor (counts are never
//! dropped) and, every 100 ms of wall time, offers a snapshot to the display through a channel
//! of one; a display still drawing the last one makes the reader skip this one, so a slow
//! terminal costs frames of the display, never frames of the counts. Keys: ↑/↓ select, `p`
//! pause the display, `/` filter by name or ID (Enter applies, Esc clears), `q` or Ctrl-C quit.
//! On quit the final JSON object goes to stdout (as without `--tui`; its rates are the means
//! since the first frame).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossterm::event::{self, Event as TermEvent, KeyCode, KeyEventKind};
use ratatui::layout::{Constraint, Direction, Layout};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Cell, Paragraph, Row, Sparkline, Table, TableState};
use serde_json::Value;

use bsg_hil::bus::BusStatus;
use bsg_hil::dbc::monitor::{Monitor, RxCounts};
use bsg_hil::dbc::Database;
use bsg_hil::node::roles::{Resolved, RoleId, ROLES};

use crate::cli::monitor::RoleValue;

use super::monitor::{rate_hz, Arrivals, Source};

/// Events kept.
const EVENTS: usize = 500;
/// Sparkline samples (one per 20 ms of bus time: 8 s).
const HISTORY: usize = 400;
/// Bus time between samples and event checks.
const SAMPLE_S: f64 = 0.02;

/// One message's line.
#[derive(Debug, Clone)]
pub struct MsgLine {
    /// Identifier.
    pub id: u32,
    /// 29-bit.
    pub extended: bool,
    /// Name.
    pub name: String,
    /// Frames per second over the last second of bus time.
    pub rate_hz: f64,
    /// The DBC's rate.
    pub dbc_hz: Option<f64>,
    /// Cycle jitter (standard deviation), ms.
    pub jitter_ms: f64,
    /// Age of the last frame, ms.
    pub age_ms: Option<f64>,
    /// E2E/counter state in a word.
    pub state: &'static str,
    /// Counts.
    pub counts: RxCounts,
    /// The decoded signals: name, value, unit.
    pub signals: Vec<(String, String, String)>,
}

/// A role's line.
#[derive(Debug, Clone)]
pub struct RoleLine {
    /// Role name.
    pub name: &'static str,
    /// Its value as text.
    pub text: String,
    /// Its history (numeric roles).
    pub history: Vec<f64>,
}

/// What the display draws.
#[derive(Debug, Clone, Default)]
pub struct Snap {
    /// Bus time, s.
    pub t_s: f64,
    /// Messages seen.
    pub messages: Vec<MsgLine>,
    /// Roles.
    pub roles: Vec<RoleLine>,
    /// Newest last.
    pub events: Vec<(f64, bool, String)>,
    /// Frames of unknown ID.
    pub unknown_ids: u64,
    /// Frames in all.
    pub frames: u64,
    /// The source ended (a log).
    pub ended: bool,
    /// Bus status.
    pub bus: BusStatus,
    /// The source, for the title.
    pub source: String,
}

/// Roles shown with a sparkline.
const NUMERIC: [RoleId; 4] = [
    RoleId::BsgSpeed,
    RoleId::CrankSpeed,
    RoleId::TorqueRequest,
    RoleId::BsgTorque,
];
/// Coded roles whose changes are events.
const CODED: [RoleId; 4] = [
    RoleId::InverterState,
    RoleId::InverterMode,
    RoleId::EngineState,
    RoleId::InverterEnable,
];

/// The reader's own state besides the monitor.
pub struct Reader {
    db: Database,
    roles: Option<Resolved>,
    last: Vec<RxCounts>,
    /// Snapshots of the last second: time, and per message the frames received and when the
    /// last one arrived.
    window: VecDeque<(f64, Vec<Arrivals>)>,
    history: Vec<VecDeque<f64>>,
    coded: Vec<Option<String>>,
    events: VecDeque<(f64, bool, String)>,
    next_sample: f64,
    last_bus: BusStatus,
    last_unknown: u64,
    /// Rejections per message at the last snapshot (its `errors` state).
    snap_rejected: Vec<u64>,
}

/// A role's value as text (with its unit) and, for a numeric role, the number.
fn role_text(roles: &Resolved, mon: &Monitor, id: RoleId) -> Option<(String, Option<f64>)> {
    let spec = ROLES.iter().find(|r| r.id == id)?;
    Some(match crate::cli::monitor::role_value(roles, mon, spec)? {
        RoleValue::Number(v) => {
            let text = if spec.unit.is_empty() && v.fract() == 0.0 {
                format!("{v}") // a flag or a count
            } else {
                format!("{v:.2} {}", spec.unit)
            };
            (text.trim_end().to_string(), Some(v))
        }
        RoleValue::Code(name) => (name, None),
    })
}

impl Reader {
    /// For a database and its roles.
    pub fn new(db: &Database, roles: Option<Resolved>) -> Self {
        let n = db.messages.len();
        Reader {
            db: db.clone(),
            roles,
            last: vec![RxCounts::default(); n],
            window: VecDeque::new(),
            history: vec![VecDeque::new(); NUMERIC.len()],
            coded: vec![None; CODED.len()],
            events: VecDeque::new(),
            next_sample: 0.0,
            last_bus: BusStatus::default(),
            last_unknown: 0,
            snap_rejected: vec![0; n],
        }
    }

    fn event(&mut self, t: f64, alarm: bool, text: String) {
        if self.events.len() == EVENTS {
            self.events.pop_front();
        }
        self.events.push_back((t, alarm, text));
    }

    /// After the monitor saw frames up to `t_s`: events and samples every [`SAMPLE_S`].
    pub fn observe(&mut self, mon: &Monitor, t_s: f64, bus: &BusStatus) {
        // State changes on every frame (a one-cycle fault-reset must not be missed); the rest
        // every SAMPLE_S of bus time.
        self.coded_changes(mon, t_s);
        if t_s < self.next_sample {
            return;
        }
        self.next_sample = t_s + SAMPLE_S;
        for i in 0..self.db.messages.len() {
            let c = *mon.counts(i);
            let l = self.last[i];
            if c == l {
                continue;
            }
            let name = self.db.messages[i].name.clone();
            let d = |a: u64, b: u64| a.saturating_sub(b);
            if c.timeouts > l.timeouts {
                self.event(
                    t_s,
                    true,
                    format!("timeout: {name} missing past its timeout"),
                );
            }
            if c.intrusion_second_sender > l.intrusion_second_sender {
                self.event(t_s, true, format!("intrusion: a second sender of {name}"));
            }
            let parts: Vec<String> = [
                ("CRC", d(c.crc_error, l.crc_error)),
                (
                    "counter",
                    d(
                        c.counter_repeat + c.counter_jump,
                        l.counter_repeat + l.counter_jump,
                    ),
                ),
                ("DLC", d(c.wrong_dlc, l.wrong_dlc)),
                ("range", d(c.out_of_range, l.out_of_range)),
                ("early", d(c.too_early, l.too_early)),
                (
                    "MAC",
                    d(c.auth_bad_mac + c.auth_stale, l.auth_bad_mac + l.auth_stale),
                ),
            ]
            .iter()
            .filter(|(_, n)| *n > 0)
            .map(|(k, n)| format!("{n} {k}"))
            .collect();
            if !parts.is_empty() {
                self.event(t_s, false, format!("rejected {name}: {}", parts.join(", ")));
            }
            self.last[i] = c;
        }
        if mon.unknown_ids > self.last_unknown {
            let n = mon.unknown_ids - self.last_unknown;
            self.event(t_s, false, format!("{n} frames of unknown ID"));
            self.last_unknown = mon.unknown_ids;
        }
        let b = *bus;
        let errs = |s: &BusStatus| {
            s.error_frames + s.error_passive + s.error_warning + s.protocol + s.controller
        };
        if b.rx_dropped > self.last_bus.rx_dropped {
            let n = b.rx_dropped - self.last_bus.rx_dropped;
            self.event(
                t_s,
                true,
                format!("{n} frames dropped by the kernel: this monitor's receive queue was full"),
            );
        }
        if b.bus_off > self.last_bus.bus_off {
            self.event(t_s, true, "bus-off".into());
        } else if errs(&b) > errs(&self.last_bus) {
            self.event(
                t_s,
                true,
                format!(
                    "bus errors: {} error frames, {} protocol",
                    b.error_frames, b.protocol
                ),
            );
        }
        self.last_bus = b;
        if let Some(roles) = self.roles {
            for (k, id) in NUMERIC.iter().enumerate() {
                if let Some((_, Some(v))) = role_text(&roles, mon, *id) {
                    let h = &mut self.history[k];
                    if h.len() == HISTORY {
                        h.pop_front();
                    }
                    h.push_back(v);
                }
            }
        }
    }

    fn coded_changes(&mut self, mon: &Monitor, t_s: f64) {
        if let Some(roles) = self.roles {
            for (k, id) in CODED.iter().enumerate() {
                if let Some((text, _)) = role_text(&roles, mon, *id) {
                    let name = ROLES.iter().find(|r| r.id == *id).map_or("?", |r| r.name);
                    if self.coded[k].as_deref() != Some(text.as_str()) {
                        let from = self.coded[k].clone().unwrap_or_else(|| "-".into());
                        // The safe reactions as the bus shows them: the inverter's fault state,
                        // the ECU commanding the inverter off (its safe state, or its shutdown).
                        let alarm = (*id == RoleId::InverterState && text == "fault")
                            || (*id == RoleId::InverterMode && text == "off" && from != "-");
                        let what = if alarm && *id == RoleId::InverterMode {
                            " (ECU safe state or shutdown)"
                        } else if alarm {
                            " (inverter safe state)"
                        } else {
                            ""
                        };
                        self.event(t_s, alarm, format!("{name}: {from} -> {text}{what}"));
                        self.coded[k] = Some(text);
                    }
                }
            }
        }
    }

    /// The display's snapshot.
    pub fn snapshot(
        &mut self,
        mon: &Monitor,
        t_s: f64,
        ended: bool,
        bus: BusStatus,
        source: &str,
    ) -> Snap {
        let n = self.db.messages.len();
        let counts: Vec<Arrivals> = (0..n)
            .map(|i| (mon.counts(i).received, mon.last_rx_s(i)))
            .collect();
        self.window.push_back((t_s, counts.clone()));
        while self.window.len() > 2 && t_s - self.window[1].0 >= 1.0 {
            self.window.pop_front();
        }
        let (t0, c0) = self
            .window
            .front()
            .cloned()
            .unwrap_or((t_s, counts.clone()));
        let span = t_s - t0;
        let messages = (0..n)
            .filter(|&i| mon.counts(i).received > 0)
            .map(|i| {
                let m = &self.db.messages[i];
                let c = *mon.counts(i);
                let recent_errors = c.rejected() > self.snap_rejected[i];
                let state = if !mon.usable(i, t_s) {
                    "LOST"
                } else if recent_errors {
                    "errors"
                } else if m.crc.is_some() || m.counter.is_some() {
                    "ok"
                } else {
                    "-"
                };
                let vals = mon.values(i);
                let signals = m
                    .signals
                    .iter()
                    .zip(vals)
                    .map(|(s, &v)| {
                        let text = s
                            .label(v.round() as i64)
                            .filter(|_| v.fract() == 0.0)
                            .map_or_else(|| format!("{v:.3}"), |l| format!("{v} {l}"));
                        (s.name.clone(), text, s.unit.clone())
                    })
                    .collect();
                MsgLine {
                    id: m.id,
                    extended: m.extended,
                    name: m.name.clone(),
                    rate_hz: rate_hz(c0[i], counts[i], mon.first_rx_s(i), m.cycle_s, t_s, span),
                    dbc_hz: m.cycle_s.map(|c| 1.0 / c),
                    jitter_ms: mon.jitter(i).std_s * 1e3,
                    age_ms: mon.age_s(i, t_s).map(|a| a * 1e3),
                    state,
                    counts: c,
                    signals,
                }
            })
            .collect();
        for i in 0..n {
            self.snap_rejected[i] = mon.counts(i).rejected();
        }
        let roles = match &self.roles {
            None => Vec::new(),
            Some(r) => ROLES
                .iter()
                .filter_map(|spec| {
                    let (text, _) = role_text(r, mon, spec.id)?;
                    let history = NUMERIC
                        .iter()
                        .position(|x| *x == spec.id)
                        .map(|k| self.history[k].iter().copied().collect())
                        .unwrap_or_default();
                    Some(RoleLine {
                        name: spec.name,
                        text,
                        history,
                    })
                })
                .collect(),
        };
        Snap {
            t_s,
            messages,
            roles,
            events: self.events.iter().rev().take(60).rev().cloned().collect(),
            unknown_ids: mon.unknown_ids,
            frames: counts.iter().map(|c| c.0).sum::<u64>() + mon.unknown_ids,
            ended,
            bus,
            source: source.to_string(),
        }
    }
}

/// The display's state.
struct View {
    selected: usize,
    paused: Option<Snap>,
    filter: String,
    typing: Option<String>,
}

fn visible<'a>(s: &'a Snap, v: &View) -> Vec<&'a MsgLine> {
    let f = v.filter.to_lowercase();
    s.messages
        .iter()
        .filter(|m| {
            f.is_empty()
                || m.name.to_lowercase().contains(&f)
                || format!("{:x}", m.id).contains(f.trim_start_matches("0x"))
        })
        .collect()
}

fn draw(frame: &mut ratatui::Frame, s: &Snap, v: &View) {
    let area = frame.area();
    let msgs = visible(s, v);
    // The table as tall as its messages (up to 40 % of the screen), the events a third of what
    // is left, at least 6 lines.
    let table_h = (msgs.len() as u16 + 3).clamp(5, (area.height * 2 / 5).max(5));
    let rest = area.height.saturating_sub(table_h + 2);
    let events_h = (rest / 3).max(6);
    let rows = Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Length(1),
            Constraint::Length(table_h),
            Constraint::Min(4),
            Constraint::Length(events_h),
            Constraint::Length(1),
        ])
        .split(area);
    // The states first: a long source name is what the width cuts.
    let title = format!(
        " bsg-hil monitor{}{}{}  t = {:.2} s  frames {}  unknown IDs {}  error frames {}  bus-off {}  {}",
        if s.ended { "  (log ended)" } else { "" },
        if v.paused.is_some() { "  [PAUSED]" } else { "" },
        if v.filter.is_empty() {
            String::new()
        } else {
            format!("  filter: {}", v.filter)
        },
        s.t_s,
        s.frames,
        s.unknown_ids,
        s.bus.error_frames,
        s.bus.bus_off,
        s.source,
    );
    frame.render_widget(
        Paragraph::new(title).style(Style::default().add_modifier(Modifier::BOLD)),
        rows[0],
    );
    let header = Row::new(
        [
            "ID",
            "message",
            "rate/Hz",
            "DBC/Hz",
            "jitter/ms",
            "age/ms",
            "E2E",
            "rx",
            "rej",
            "CRC",
            "ctr",
            "timeouts",
        ]
        .map(|h| Cell::from(h).style(Style::default().add_modifier(Modifier::BOLD))),
    );
    let body: Vec<Row> = msgs
        .iter()
        .map(|m| {
            let c = &m.counts;
            let st = match m.state {
                "LOST" => Style::default().fg(Color::Red),
                "errors" => Style::default().fg(Color::Yellow),
                _ => Style::default().fg(Color::Green),
            };
            Row::new(vec![
                Cell::from(if m.extended {
                    format!("{:08X}", m.id)
                } else {
                    format!("{:03X}", m.id)
                }),
                Cell::from(m.name.clone()),
                Cell::from(format!("{:.1}", m.rate_hz)),
                Cell::from(m.dbc_hz.map_or("-".into(), |r| format!("{r:.1}"))),
                Cell::from(format!("{:.3}", m.jitter_ms)),
                Cell::from(m.age_ms.map_or("-".into(), |a| format!("{a:.1}"))),
                Cell::from(m.state).style(st),
                Cell::from(c.received.to_string()),
                Cell::from(c.rejected().to_string()),
                Cell::from(c.crc_error.to_string()),
                Cell::from((c.counter_repeat + c.counter_jump).to_string()),
                Cell::from(c.timeouts.to_string()),
            ])
        })
        .collect();
    let widths = [
        Constraint::Length(8),
        Constraint::Length(18),
        Constraint::Length(8),
        Constraint::Length(7),
        Constraint::Length(9),
        Constraint::Length(8),
        Constraint::Length(6),
        Constraint::Length(8),
        Constraint::Length(6),
        Constraint::Length(5),
        Constraint::Length(5),
        Constraint::Length(8),
    ];
    let mut ts = TableState::default();
    if !msgs.is_empty() {
        ts.select(Some(v.selected.min(msgs.len() - 1)));
    }
    frame.render_stateful_widget(
        Table::new(body, widths)
            .header(header)
            .row_highlight_style(Style::default().add_modifier(Modifier::REVERSED))
            .block(Block::default().borders(Borders::ALL).title(" messages ")),
        rows[1],
        &mut ts,
    );
    let mid = Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Percentage(40), Constraint::Percentage(60)])
        .split(rows[2]);
    let sel = msgs.get(v.selected.min(msgs.len().saturating_sub(1)));
    let sig_lines: Vec<Line> = sel
        .map(|m| {
            m.signals
                .iter()
                .map(|(n, val, u)| Line::from(format!("{n:<18} {val:>14} {u}")))
                .collect()
        })
        .unwrap_or_default();
    frame.render_widget(
        Paragraph::new(sig_lines).block(Block::default().borders(Borders::ALL).title(format!(
            " signals of {} ",
            sel.map_or("-", |m| m.name.as_str())
        ))),
        mid[0],
    );
    // Roles: a line each; the numeric ones with a sparkline beside.
    let block = Block::default().borders(Borders::ALL).title(" roles ");
    let inner = block.inner(mid[1]);
    frame.render_widget(block, mid[1]);
    let n = s.roles.len().min(inner.height as usize);
    let lines = Layout::default()
        .direction(Direction::Vertical)
        .constraints(vec![Constraint::Length(1); n.max(1)])
        .split(inner);
    for (r, area) in s.roles.iter().zip(lines.iter()) {
        let cols = Layout::default()
            .direction(Direction::Horizontal)
            .constraints([Constraint::Length(42), Constraint::Min(1)])
            .split(*area);
        frame.render_widget(
            Paragraph::new(format!("{:<22} {}", r.name, r.text)),
            cols[0],
        );
        if !r.history.is_empty() {
            let w = cols[1].width as usize;
            let h = &r.history[r.history.len().saturating_sub(w)..];
            let (lo, hi) = h
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                    (a.min(x), b.max(x))
                });
            let data: Vec<u64> = h
                .iter()
                .map(|&x| {
                    if hi > lo {
                        (1.0 + 99.0 * (x - lo) / (hi - lo)) as u64
                    } else {
                        50
                    }
                })
                .collect();
            frame.render_widget(
                Sparkline::default()
                    .data(&data)
                    .max(100)
                    .style(Style::default().fg(Color::Cyan)),
                cols[1],
            );
        }
    }
    let ev_h = rows[3].height.saturating_sub(2) as usize;
    let ev: Vec<Line> = s
        .events
        .iter()
        .rev()
        .take(ev_h)
        .rev()
        .map(|(t, alarm, text)| {
            let st = if *alarm {
                Style::default().fg(Color::Red).add_modifier(Modifier::BOLD)
            } else {
                Style::default()
            };
            Line::from(vec![
                Span::raw(format!("{t:>9.3} s  ")),
                Span::styled(text.clone(), st),
            ])
        })
        .collect();
    frame.render_widget(
        Paragraph::new(ev).block(Block::default().borders(Borders::ALL).title(" events ")),
        rows[3],
    );
    let keys = match &v.typing {
        Some(t) => format!(" filter: {t}_   (Enter apply, Esc clear)"),
        None => " ↑/↓ select   p pause   / filter   q quit   (never sends)".into(),
    };
    frame.render_widget(Paragraph::new(keys), rows[4]);
}

/// The reader's loop: every frame into the monitor; snapshots offered every 100 ms.
pub fn read(
    mut src: Source,
    mut mon: Monitor,
    mut reader: Reader,
    tx: SyncSender<Snap>,
    stop: Arc<AtomicBool>,
    duration_s: Option<f64>,
    final_json: impl Fn(&Monitor, f64, &Source) -> Value,
) -> anyhow::Result<Value> {
    /// Stops the display on every way out of the reader (an error, a panic).
    struct StopOnDrop(Arc<AtomicBool>);
    impl Drop for StopOnDrop {
        fn drop(&mut self) {
            self.0.store(true, Ordering::Relaxed);
        }
    }
    let _guard = StopOnDrop(stop.clone());
    let wall0 = Instant::now();
    let mut next_snap = Instant::now();
    let label = src.label();
    let mut ended = false;
    loop {
        if stop.load(Ordering::Relaxed)
            || duration_s.is_some_and(|d| wall0.elapsed().as_secs_f64() >= d)
        {
            break;
        }
        if !ended {
            match src.next(&mut mon, Duration::from_millis(10))? {
                Some(true) => {}
                Some(false) => {}
                None => ended = true,
            }
        } else {
            std::thread::sleep(Duration::from_millis(20));
        }
        let t = src.t_now();
        reader.observe(&mon, t, &src.status());
        if Instant::now() >= next_snap {
            next_snap += Duration::from_millis(100);
            let snap = reader.snapshot(&mon, t, ended, src.status(), &label);
            match tx.try_send(snap) {
                Ok(()) | Err(TrySendError::Full(_)) => {}
                Err(TrySendError::Disconnected(_)) => break,
            }
        }
    }
    Ok(final_json(&mon, src.t_now(), &src))
}

/// The display's loop until `q` (or the stop flag); restores the terminal on every way out.
pub fn display(rx: Receiver<Snap>, stop: Arc<AtomicBool>) -> anyhow::Result<()> {
    // On stderr, so that stdout (the final JSON) can go to a file or a pipe.
    use crossterm::terminal::{EnterAlternateScreen, LeaveAlternateScreen};
    fn restore() {
        let _ = crossterm::terminal::disable_raw_mode();
        let _ = crossterm::execute!(
            std::io::stderr(),
            LeaveAlternateScreen,
            crossterm::cursor::Show
        );
    }
    crossterm::terminal::enable_raw_mode()?;
    crossterm::execute!(std::io::stderr(), EnterAlternateScreen)?;
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |p| {
        restore();
        hook(p)
    }));
    let mut term =
        ratatui::Terminal::new(ratatui::backend::CrosstermBackend::new(std::io::stderr()))?;
    let r = (|| -> anyhow::Result<()> {
        let mut view = View {
            selected: 0,
            paused: None,
            filter: String::new(),
            typing: None,
        };
        let mut snap = Snap::default();
        loop {
            if stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            loop {
                match rx.try_recv() {
                    Ok(s) => snap = s,
                    Err(std::sync::mpsc::TryRecvError::Empty) => break,
                    // The reader ended (its error is reported after the terminal is restored).
                    Err(std::sync::mpsc::TryRecvError::Disconnected) => return Ok(()),
                }
            }
            let shown = view.paused.clone().unwrap_or_else(|| snap.clone());
            term.draw(|f| draw(f, &shown, &view))?;
            if event::poll(Duration::from_millis(100))? {
                if let TermEvent::Key(k) = event::read()? {
                    if k.kind != KeyEventKind::Press {
                        continue;
                    }
                    if let Some(t) = &mut view.typing {
                        match k.code {
                            KeyCode::Enter => {
                                view.filter = t.clone();
                                view.typing = None;
                                view.selected = 0;
                            }
                            KeyCode::Esc => {
                                view.filter.clear();
                                view.typing = None;
                            }
                            KeyCode::Backspace => {
                                t.pop();
                            }
                            KeyCode::Char(c) => t.push(c),
                            _ => {}
                        }
                        continue;
                    }
                    let ctrl_c = k.code == KeyCode::Char('c')
                        && k.modifiers
                            .contains(crossterm::event::KeyModifiers::CONTROL);
                    match k.code {
                        _ if ctrl_c => return Ok(()),
                        KeyCode::Char('q') | KeyCode::Esc => return Ok(()),
                        KeyCode::Char('p') => {
                            view.paused = match view.paused {
                                Some(_) => None,
                                None => Some(snap.clone()),
                            }
                        }
                        KeyCode::Char('/') => view.typing = Some(view.filter.clone()),
                        KeyCode::Up => view.selected = view.selected.saturating_sub(1),
                        KeyCode::Down => {
                            let n = visible(&shown, &view).len();
                            view.selected = (view.selected + 1).min(n.saturating_sub(1));
                        }
                        _ => {}
                    }
                }
            }
        }
    })();
    restore();
    r
}

/// Runs reader and display; returns the final JSON object.
pub fn run(
    src: Source,
    mon: Monitor,
    db: &Database,
    roles: Option<Resolved>,
    stop: Arc<AtomicBool>,
    duration_s: Option<f64>,
    final_json: impl Fn(&Monitor, f64, &Source) -> Value + Send + 'static,
) -> anyhow::Result<Value> {
    let (tx, rx) = sync_channel::<Snap>(1);
    let reader = Reader::new(db, roles);
    let rstop = stop.clone();
    let h = std::thread::Builder::new()
        .name("monitor-reader".into())
        .spawn(move || read(src, mon, reader, tx, rstop, duration_s, final_json))?;
    let shown = display(rx, stop.clone());
    stop.store(true, Ordering::Relaxed);
    let v = h
        .join()
        .map_err(|_| anyhow::anyhow!("the monitor's reader thread panicked"))??;
    shown?;
    Ok(v)
}
