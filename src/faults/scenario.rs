//! Fault scenario files (`tests/faults/*.toml`): the format the python-can gateway
//! (`tools/bsghil_tools/gateway.py`) reads, loaded and checked here for the offline campaign.
//!
//! The rules are the gateway's, key for key (its `COMMON`, `KIND_KEYS`, `REQUIRED`, `NOT_FOR`):
//! a key a kind does not take, a wrong type, a value out of range, a message or signal the DBC
//! does not have is an error naming the file, the fault and the key. One difference, towards the
//! general case: the E2E kinds need what they work on in the database *as configured*
//! (`[bus.e2e]` included): `bad_crc` a checksum, `counter_freeze` / `counter_jump` a counter
//! (the gateway reads E2E from DBC attributes only, and needs both).

use std::path::{Path, PathBuf};

use toml::Value;

use crate::dbc::{e2e, Database, MessageDef};

/// A fault scenario that cannot be used: the file, the fault and the key, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {place}{}{message}", if key.is_empty() { String::new() } else { format!("key '{key}': ") })]
pub struct ScenarioError {
    /// The file.
    pub file: String,
    /// "fault 3 (corrupt): " or "" for the file's top level.
    pub place: String,
    /// The key ("" for the file as a whole: it cannot be read).
    pub key: String,
    /// Why.
    pub message: String,
}

/// Frames forwarded from the ECU's side (A) to the plant's (B), or back.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Dir {
    /// ECU → plant.
    AToB,
    /// Plant → ECU.
    BToA,
}

/// The side a node sits on: the ECU on A, the plant on B.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Side {
    /// The ECU's side.
    A,
    /// The plant's side.
    B,
}

impl Side {
    /// The direction of frames arriving at this side.
    pub fn inbound(self) -> Dir {
        match self {
            Side::A => Dir::BToA,
            Side::B => Dir::AToB,
        }
    }

    /// Index 0 (A) or 1 (B).
    pub fn index(self) -> usize {
        self as usize
    }
}

impl Dir {
    /// The side frames of this direction arrive at.
    pub fn to(self) -> Side {
        match self {
            Dir::AToB => Side::B,
            Dir::BToA => Side::A,
        }
    }
}

/// How `corrupt` picks its bits.
#[derive(Debug, Clone, PartialEq)]
pub enum Bits {
    /// These bit positions (bit b is bit b % 8 of byte b / 8).
    Positions(Vec<u32>),
    /// This many distinct random bits per frame, drawn from the fault's seed.
    Random(u32),
}

/// What an injected frame's E2E fields are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InjectE2e {
    /// The next counter and a valid checksum (what an attacker who watched the bus sends).
    Valid,
    /// The next counter, the checksum xor 0x5A.
    BadCrc,
    /// The counter 7 ahead (a 1-bit counter: the last one again), a valid checksum.
    WrongCounter,
}

/// A fault's kind and its own parameters.
#[derive(Debug, Clone, PartialEq)]
pub enum Kind {
    /// Frames lost.
    Drop,
    /// Frames sent later.
    Delay {
        /// How much later.
        delay_s: f64,
    },
    /// Frames sent twice.
    Duplicate,
    /// Bits flipped.
    Corrupt(Bits),
    /// Checksum inverted (its first byte: a 16- or 32-bit CRC is then wrong too).
    BadCrc,
    /// Counter held at its first value, checksum recomputed.
    CounterFreeze,
    /// Counter advanced by `jump`, checksum recomputed.
    CounterJump {
        /// 1..15.
        jump: u8,
    },
    /// A signal set to a value (E2E kept valid).
    Override {
        /// Signal index.
        signal: usize,
        /// Physical value.
        value: f64,
    },
    /// A signal frozen at its first value (E2E kept valid).
    Stuck {
        /// Signal index.
        signal: usize,
    },
    /// Frames cut or padded to `dlc` bytes.
    Dlc {
        /// Data bytes.
        dlc: u8,
    },
    /// A frame held back and sent after the next of its message.
    Reorder,
    /// Every frame of the direction lost.
    Blackout,
    /// Frames of a message sent by a tester.
    Inject {
        /// (signal index, physical value); the others are 0.
        signals: Vec<(usize, f64)>,
        /// E2E fields.
        e2e: InjectE2e,
        /// Period between repeats.
        every_s: f64,
    },
    /// A captured genuine frame sent again later.
    Replay {
        /// From capture to the first resend.
        replay_after_s: f64,
        /// Period between repeats.
        every_s: f64,
    },
    /// A flood of high-priority frames on the emulated wire.
    Flood {
        /// Identifier.
        id: u32,
        /// Data bytes.
        dlc: u8,
        /// Fraction of the bit rate.
        load: f64,
    },
    /// cangen-like random frames.
    Random {
        /// Frames per second.
        rate_hz: f64,
        /// IDs from the whole 11-bit range, not only those the DBC does not use.
        any_id: bool,
    },
}

impl Kind {
    /// The kind's name in the file.
    pub fn name(&self) -> &'static str {
        match self {
            Kind::Drop => "drop",
            Kind::Delay { .. } => "delay",
            Kind::Duplicate => "duplicate",
            Kind::Corrupt(_) => "corrupt",
            Kind::BadCrc => "bad_crc",
            Kind::CounterFreeze => "counter_freeze",
            Kind::CounterJump { .. } => "counter_jump",
            Kind::Override { .. } => "override",
            Kind::Stuck { .. } => "stuck",
            Kind::Dlc { .. } => "dlc",
            Kind::Reorder => "reorder",
            Kind::Blackout => "blackout",
            Kind::Inject { .. } => "inject",
            Kind::Replay { .. } => "replay",
            Kind::Flood { .. } => "flood",
            Kind::Random { .. } => "random",
        }
    }

    /// Not tied to the frames of one forwarded message (the gateway's `BUS_LEVEL`), blackout
    /// aside.
    pub fn is_injector(&self) -> bool {
        matches!(
            self,
            Kind::Inject { .. } | Kind::Replay { .. } | Kind::Flood { .. } | Kind::Random { .. }
        )
    }
}

/// One `[[fault]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Fault {
    /// What it does.
    pub kind: Kind,
    /// The message it works on (index into the database), for the kinds that take one.
    pub message: Option<usize>,
    /// Forwarding kinds: the direction it applies to (None: both).
    pub direction: Option<Dir>,
    /// Injectors: the side their frames go to (default B, the plant's).
    pub send_to: Side,
    /// Start, seconds after the first frame.
    pub at_s: f64,
    /// How long (exclusive with `count`).
    pub duration_s: Option<f64>,
    /// How many frames (default 1 without `duration_s`).
    pub count: Option<u64>,
    /// Applied to each matching frame with this probability.
    pub probability: f64,
    /// The seed of its random draws (default: its index).
    pub seed: u64,
    /// The flood's frames are also sent to `send_to` (it has a `direction`).
    pub flood_sent: bool,
}

/// The emulated wire (`[bus]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WireConfig {
    /// Bit rate, bit/s.
    pub bitrate: f64,
    /// Frames per sending node's queue.
    pub tx_queue_len: usize,
}

/// A loaded, checked fault scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultScenario {
    /// Where it came from.
    pub file: PathBuf,
    /// The faults, in file order.
    pub faults: Vec<Fault>,
    /// `[bus]`: emulate the wire.
    pub wire: Option<WireConfig>,
}

const COMMON: &[&str] = &["kind", "at_s", "duration_s", "count", "probability", "seed"];

/// The keys of each kind beyond [`COMMON`], and the common ones it refuses.
fn kind_keys(kind: &str) -> Option<(&'static [&'static str], &'static [&'static str])> {
    const FWD: &[&str] = &["message", "direction"];
    Some(match kind {
        "drop" | "duplicate" | "bad_crc" | "counter_freeze" | "reorder" => (FWD, &[]),
        "delay" => (&["message", "direction", "delay_s"], &[]),
        "corrupt" => (&["message", "direction", "bits"], &[]),
        "counter_jump" => (&["message", "direction", "jump"], &[]),
        "override" => (&["message", "direction", "signal", "value"], &[]),
        "stuck" => (&["message", "direction", "signal"], &[]),
        "dlc" => (&["message", "direction", "dlc"], &[]),
        "blackout" => (&["direction"], &[]),
        "inject" => (
            &["message", "direction", "signals", "e2e", "every_s"],
            &["duration_s", "probability"],
        ),
        "replay" => (
            &["message", "direction", "replay_after_s", "every_s"],
            &["duration_s", "probability"],
        ),
        // A source on the wire, not frames to pick from: no `probability` (and a flood lasts
        // its `duration_s`, no `count`).
        "flood" => (
            &["direction", "id", "dlc", "load"],
            &["count", "probability"],
        ),
        "random" => (&["direction", "rate_hz", "ids"], &["probability"]),
        _ => return None,
    })
}

/// Every kind, in the gateway's order.
pub const KINDS: &[&str] = &[
    "drop",
    "delay",
    "duplicate",
    "corrupt",
    "bad_crc",
    "counter_freeze",
    "counter_jump",
    "override",
    "stuck",
    "dlc",
    "reorder",
    "blackout",
    "inject",
    "replay",
    "flood",
    "random",
];

struct Ctx<'a> {
    file: &'a str,
    place: String,
}

impl Ctx<'_> {
    fn err(&self, key: &str, message: impl Into<String>) -> ScenarioError {
        ScenarioError {
            file: self.file.to_string(),
            place: self.place.clone(),
            key: key.to_string(),
            message: message.into(),
        }
    }
}

/// A number (an integer or a float, not a bool, finite) in a range.
fn number(
    cx: &Ctx,
    t: &toml::Table,
    key: &str,
    lo: f64,
    hi: f64,
    lo_open: bool,
) -> Result<Option<f64>, ScenarioError> {
    let Some(v) = t.get(key) else {
        return Ok(None);
    };
    let x = match v {
        Value::Integer(i) => *i as f64,
        Value::Float(f) => *f,
        _ => {
            return Err(cx.err(
                key,
                format!("{v} must be a number in {}", range(lo, hi, lo_open)),
            ))
        }
    };
    let below = if lo_open { x <= lo } else { x < lo };
    if !x.is_finite() || below || x > hi {
        return Err(cx.err(
            key,
            format!(
                "{} must be a number in {}",
                crate::config::bounds::num(x),
                range(lo, hi, lo_open)
            ),
        ));
    }
    Ok(Some(x))
}

/// An integer in [lo, hi].
fn integer(
    cx: &Ctx,
    t: &toml::Table,
    key: &str,
    lo: i64,
    hi: i64,
) -> Result<Option<i64>, ScenarioError> {
    match t.get(key) {
        None => Ok(None),
        Some(Value::Integer(i)) if (lo..=hi).contains(i) => Ok(Some(*i)),
        Some(v) => Err(cx.err(key, format!("{v} must be an integer in [{lo}, {hi}]"))),
    }
}

fn range(lo: f64, hi: f64, lo_open: bool) -> String {
    // No upper bound: ∞ itself is no value (refused as not finite), so the interval is open.
    let hi = if hi.is_infinite() {
        "inf)".to_string()
    } else {
        format!("{hi}]")
    };
    format!("{}{lo}, {hi}", if lo_open { "(" } else { "[" })
}

fn string<'t>(cx: &Ctx, t: &'t toml::Table, key: &str) -> Result<Option<&'t str>, ScenarioError> {
    match t.get(key) {
        None => Ok(None),
        Some(Value::String(s)) => Ok(Some(s)),
        Some(v) => Err(cx.err(key, format!("{v} must be a string"))),
    }
}

fn one_of<'t>(
    cx: &Ctx,
    t: &'t toml::Table,
    key: &str,
    opts: &[&str],
) -> Result<Option<&'t str>, ScenarioError> {
    match string(cx, t, key)? {
        Some(s) if !opts.contains(&s) => Err(cx.err(key, format!("{s:?} must be one of {opts:?}"))),
        x => Ok(x),
    }
}

/// The raw value a physical value needs, if it fits the signal's bits (range not checked: an
/// out-of-range value is a fault of its own).
pub fn raw_fitting(s: &crate::dbc::SignalDef, value: f64) -> Option<u64> {
    // Ties to even, as Python's round() (the gateway's encoder).
    let raw = ((value - s.offset) / s.factor).round_ties_even();
    if !raw.is_finite() {
        return None;
    }
    let bits = s.size.min(64);
    match s.kind {
        crate::dbc::ValueKind::Signed => {
            let half = 2f64.powi(bits as i32 - 1);
            (raw >= -half && raw < half).then(|| (raw as i64 as u64) & mask(bits))
        }
        crate::dbc::ValueKind::Unsigned => {
            (raw >= 0.0 && raw < 2f64.powi(bits as i32)).then_some(raw as u64)
        }
        // IEEE floats: the value itself.
        crate::dbc::ValueKind::Float32 => Some(u64::from((value as f32).to_bits())),
        crate::dbc::ValueKind::Float64 => Some(value.to_bits()),
    }
}

fn mask(bits: u32) -> u64 {
    if bits >= 64 {
        u64::MAX
    } else {
        (1u64 << bits) - 1
    }
}

impl FaultScenario {
    /// Loads and checks `path` against `db`.
    pub fn load(path: &Path, db: &Database) -> Result<Self, ScenarioError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ScenarioError {
            file: file.clone(),
            place: String::new(),
            // No key: the file itself.
            key: String::new(),
            message: format!("cannot read: {e}"),
        })?;
        Self::parse(path, &text, db)
    }

    /// Checks scenario text (`path` names it in errors).
    pub fn parse(path: &Path, text: &str, db: &Database) -> Result<Self, ScenarioError> {
        let file = path.display().to_string();
        let top = Ctx {
            file: &file,
            place: String::new(),
        };
        let data: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            // Not a key's fault: the file's, at a place.
            let at = e.span().map_or(String::new(), |r| {
                let before = &text[..r.start.min(text.len())];
                let line = before.matches('\n').count() + 1;
                let col = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
                format!(" at line {line}, column {col}")
            });
            ScenarioError {
                file: file.clone(),
                place: String::new(),
                key: String::new(),
                message: format!("TOML syntax error{at}: {}", e.message().trim()),
            }
        })?;
        if let Some(k) = data.keys().find(|k| *k != "fault" && *k != "bus") {
            return Err(top.err(k, "unknown table; expected [bus] and [[fault]]"));
        }
        let wire = match data.get("bus") {
            None => None,
            Some(Value::Table(b)) => {
                let cx = Ctx {
                    file: &file,
                    place: "[bus] ".into(),
                };
                if let Some(k) = b.keys().find(|k| *k != "bitrate" && *k != "tx_queue_len") {
                    return Err(cx.err(k, "unknown (bitrate, tx_queue_len)"));
                }
                let bitrate = number(&cx, b, "bitrate", 0.0, 10e6, true)?
                    .ok_or_else(|| cx.err("bitrate", "missing"))?;
                let q = integer(&cx, b, "tx_queue_len", 1, 10_000)?.unwrap_or(10);
                Some(WireConfig {
                    bitrate,
                    tx_queue_len: q as usize,
                })
            }
            Some(_) => return Err(top.err("bus", "must be a table [bus]")),
        };
        let list = match data.get("fault") {
            None => Vec::new(),
            Some(Value::Array(a)) if a.iter().all(Value::is_table) => a.clone(),
            Some(_) => return Err(top.err("fault", "must be an array of tables [[fault]]")),
        };
        let mut faults = Vec::with_capacity(list.len());
        for (i, f) in list.iter().enumerate() {
            let Some(t) = f.as_table() else { continue };
            faults.push(fault(&file, i, t, db, wire.is_some())?);
        }
        Ok(FaultScenario {
            file: path.to_path_buf(),
            faults,
            wire,
        })
    }
}

impl FaultScenario {
    /// Checks the faults against the run they will act in, before it starts: a fault that
    /// starts at or after the run's end, a forwarding fault (or a replay's capture) on a
    /// message its direction never carries, or on one neither node sends, would never act, and
    /// the run would be void only after it. Offline the ECU (side A) sends its roles' messages
    /// and the plant (side B) its own.
    pub fn check_run(
        &self,
        db: &Database,
        duration_s: f64,
        roles: &crate::node::Resolved,
    ) -> Result<(), ScenarioError> {
        let (a_sends, b_sends) = (roles.ecu_tx(), roles.plant_tx());
        let file = self.file.display().to_string();
        for (i, f) in self.faults.iter().enumerate() {
            let err = |key: &str, message: String| ScenarioError {
                file: file.clone(),
                place: format!("fault {i} ({}): ", f.kind.name()),
                key: key.into(),
                message,
            };
            if f.at_s >= duration_s {
                return Err(err(
                    "at_s",
                    format!(
                        "{} s is at or after the end of the run (scenario.duration_s = {duration_s} s): the fault would never act",
                        crate::config::bounds::num(f.at_s)
                    ),
                ));
            }
            // (A replay whose resend falls after the end is left to the account's `inert`: the
            // campaign draws such replays, and its saved scenarios must run under `sim`.)
            let Some(mi) = f.message else { continue };
            let name = &db.messages[mi].name;
            let by_a = a_sends.contains(&mi);
            let by_b = b_sends.contains(&mi);
            // Which frames of the message the fault meets: forwarded ones in `direction` (both
            // when not given); a replay captures those sent towards `send_to`.
            let dirs: Vec<Dir> = match (&f.kind, f.direction) {
                (Kind::Replay { .. }, _) => vec![f.send_to.inbound()],
                (k, _) if k.is_injector() => continue,
                (_, Some(d)) => vec![d],
                (_, None) => vec![Dir::AToB, Dir::BToA],
            };
            if !dirs.iter().any(|d| match d {
                Dir::AToB => by_a,
                Dir::BToA => by_b,
            }) {
                let who = match (by_a, by_b) {
                    (true, _) => "the ECU (side A, a_to_b)",
                    (_, true) => "the plant (side B, b_to_a)",
                    _ => "neither node in this run (no role of the scenario's is in it)",
                };
                // Sent by the other side: the direction is wrong; by neither: the message.
                let replay = matches!(f.kind, Kind::Replay { .. });
                let key = if (by_a || by_b) && (f.direction.is_some() || replay) {
                    "direction"
                } else {
                    "message"
                };
                return Err(err(
                    key,
                    format!("{name} is sent by {who}: the fault would never meet a frame of it"),
                ));
            }
        }
        Ok(())
    }
}

fn fault(
    file: &str,
    i: usize,
    t: &toml::Table,
    db: &Database,
    has_wire: bool,
) -> Result<Fault, ScenarioError> {
    let mut cx = Ctx {
        file,
        place: format!("fault {i}: "),
    };
    let kind = match t.get("kind") {
        Some(Value::String(k)) if KINDS.contains(&k.as_str()) => k.as_str(),
        v => {
            let shown = v.map_or("missing".to_string(), |v| v.to_string());
            return Err(cx.err("kind", format!("{shown} is not one of {KINDS:?}")));
        }
    };
    cx.place = format!("fault {i} ({kind}): ");
    let (own, refused) = kind_keys(kind).unwrap_or((&[], &[]));
    for key in t.keys() {
        let known = (COMMON.contains(&key.as_str()) && !refused.contains(&key.as_str()))
            || own.contains(&key.as_str());
        if !known {
            let mut all: Vec<&str> = COMMON
                .iter()
                .chain(own)
                .filter(|k| !refused.contains(k))
                .copied()
                .collect();
            all.sort_unstable();
            return Err(cx.err(
                key,
                format!("unknown for {kind} (known: {})", all.join(", ")),
            ));
        }
    }
    let at_s = number(&cx, t, "at_s", 0.0, f64::INFINITY, false)?
        .ok_or_else(|| cx.err("at_s", "missing"))?;
    let duration_s = number(&cx, t, "duration_s", 0.0, f64::INFINITY, true)?;
    let count = integer(&cx, t, "count", 1, i64::MAX)?.map(|c| c as u64);
    let probability = number(&cx, t, "probability", 0.0, 1.0, true)?.unwrap_or(1.0);
    let seed = match t.get("seed") {
        None => i as u64,
        Some(Value::Integer(s)) => *s as u64,
        Some(v) => return Err(cx.err("seed", format!("{v} must be an integer"))),
    };
    if duration_s.is_some() && count.is_some() {
        return Err(cx.err("count", "give duration_s or count, not both"));
    }
    let injector = matches!(kind, "inject" | "replay" | "flood" | "random");
    let (direction, send_to) = if injector {
        let d = one_of(&cx, t, "direction", &["to_a", "to_b"])?;
        (None, if d == Some("to_a") { Side::A } else { Side::B })
    } else {
        let d = one_of(&cx, t, "direction", &["a_to_b", "b_to_a"])?;
        let dir = d.map(|d| if d == "a_to_b" { Dir::AToB } else { Dir::BToA });
        (dir, Side::B)
    };
    let mut message: Option<(usize, &MessageDef)> = None;
    if own.contains(&"message") {
        let name = string(&cx, t, "message")?.ok_or_else(|| cx.err("message", "missing"))?;
        message = Some(
            db.by_name(name)
                .ok_or_else(|| cx.err("message", format!("{name:?} is not in the DBC")))?,
        );
    }
    let signal_of = |cx: &Ctx, key: &str, name: &str| -> Result<usize, ScenarioError> {
        let (_, m) = message.expect("kinds with signals have a message");
        m.signal_index(name)
            .ok_or_else(|| cx.err(key, format!("{} has no signal {name:?}", m.name)))
    };
    // The counter and checksum are written by the gateway after a fault's values (E2E kept
    // valid): a fault that sets them would change nothing it names.
    // (`counter_ok`: an override or stuck of the counter is a counter fault, the checksum made
    // valid over it; an inject writes its own counter by its `e2e`.)
    let not_e2e = |cx: &Ctx, key: &str, si: usize, counter_ok: bool| -> Result<(), ScenarioError> {
        use crate::dbc::E2eRole;
        let (_, m) = message.expect("kinds with signals have a message");
        match m.signals[si].e2e {
            E2eRole::None => return Ok(()),
            E2eRole::Counter if counter_ok => return Ok(()),
            _ => {}
        }
        Err(cx.err(
            key,
            format!(
                "{} is {}'s E2E {}, which the gateway writes itself: use bad_crc, \
                 counter_freeze, counter_jump or inject's e2e",
                m.signals[si].name,
                m.name,
                if counter_ok {
                    "checksum or data ID nibble"
                } else {
                    "counter, checksum or data ID nibble"
                }
            ),
        ))
    };
    let fits = |cx: &Ctx, key: &str, si: usize, v: f64| -> Result<(), ScenarioError> {
        let (_, m) = message.expect("kinds with signals have a message");
        let s = &m.signals[si];
        if raw_fitting(s, v).is_none() {
            return Err(cx.err(
                key,
                format!(
                    "{} does not fit in {}.{}'s {} bits",
                    crate::config::bounds::num(v),
                    m.name,
                    s.name,
                    s.size
                ),
            ));
        }
        Ok(())
    };
    let need = |cx: &Ctx, key: &str, counter: bool, checksum: bool| -> Result<(), ScenarioError> {
        let (_, m) = message.expect("E2E kinds have a message");
        let has_sum = e2e::crc_byte(m).is_some() && m.e2e.scheme.has_checksum();
        if (counter && m.counter.is_none()) || (checksum && !has_sum) {
            let what = match (counter, checksum) {
                (true, true) => "E2E counter and checksum",
                (true, false) => "E2E counter",
                _ => "E2E checksum",
            };
            return Err(cx.err(key, format!("{} has no {what} to work on", m.name)));
        }
        Ok(())
    };
    let required = |key: &str| -> Result<(), ScenarioError> {
        if t.contains_key(key) {
            Ok(())
        } else {
            Err(cx.err(key, "missing"))
        }
    };
    if matches!(kind, "inject" | "replay") && t.contains_key("every_s") && count.is_none() {
        return Err(cx.err(
            "every_s",
            "the period between repeats: it needs a count (without one the fault sends once)",
        ));
    }
    let kind = match kind {
        "drop" => Kind::Drop,
        "duplicate" => Kind::Duplicate,
        "reorder" => Kind::Reorder,
        "blackout" => Kind::Blackout,
        "bad_crc" => {
            need(&cx, "kind", false, true)?;
            Kind::BadCrc
        }
        "counter_freeze" => {
            need(&cx, "kind", true, false)?;
            Kind::CounterFreeze
        }
        "counter_jump" => {
            need(&cx, "kind", true, false)?;
            let jump = integer(&cx, t, "jump", 1, 15)?.unwrap_or(5) as u8;
            // A whole turn of the counter lands where it was: nothing would change.
            let (_, m) = message.expect("E2E kinds have a message");
            let modulus = e2e::counter_modulus(m);
            if u16::from(jump) >= modulus {
                return Err(cx.err(
                    "jump",
                    format!(
                        "a jump of {jump} is a turn or more of {}'s counter (it counts modulo {modulus}): give 1 to {} (a whole turn changes nothing, more is a shorter jump)",
                        m.name,
                        (modulus - 1).min(15)
                    ),
                ));
            }
            Kind::CounterJump { jump }
        }
        "delay" => {
            required("delay_s")?;
            Kind::Delay {
                delay_s: number(&cx, t, "delay_s", 0.0, 10.0, true)?.unwrap_or(0.0),
            }
        }
        "corrupt" => {
            let (_, m) = message.expect("corrupt has a message");
            let width = 8 * m.size as i64;
            // The default, [17], is checked like a list given (a message of two bytes or
            // fewer has no bit 17).
            let default = Value::Array(vec![Value::Integer(17)]);
            Kind::Corrupt(match t.get("bits").unwrap_or(&default) {
                Value::Array(a) => {
                    let ok: Option<Vec<u32>> = a
                        .iter()
                        .map(|b| match b {
                            Value::Integer(b) if (0..width).contains(b) => Some(*b as u32),
                            _ => None,
                        })
                        .collect();
                    let twice = ok.as_ref().and_then(|v| {
                        v.iter()
                            .enumerate()
                            .find(|&(i, b)| v[..i].contains(b))
                            .map(|(_, b)| *b)
                    });
                    if let Some(b) = twice {
                        return Err(cx.err(
                            "bits",
                            format!("bit {b} given twice: flipped twice it is unchanged"),
                        ));
                    }
                    match ok {
                        Some(v) if !v.is_empty() => Bits::Positions(v),
                        _ => {
                            return Err(cx.err(
                                "bits",
                                format!(
                                    "a list of bit positions in [0, {}] ({} has {} bytes)",
                                    width - 1,
                                    m.name,
                                    m.size
                                ),
                            ))
                        }
                    }
                }
                Value::Integer(n) if (1..=width).contains(n) => Bits::Random(*n as u32),
                _ => {
                    return Err(cx.err(
                        "bits",
                        format!(
                            "a list of bit positions or a number of random bits in [1, {width}]"
                        ),
                    ))
                }
            })
        }
        "override" => {
            required("signal")?;
            required("value")?;
            let name = string(&cx, t, "signal")?.unwrap_or_default();
            let si = signal_of(&cx, "signal", name)?;
            not_e2e(&cx, "signal", si, true)?;
            let value =
                number(&cx, t, "value", f64::NEG_INFINITY, f64::INFINITY, false)?.unwrap_or(0.0);
            fits(&cx, "value", si, value)?;
            Kind::Override { signal: si, value }
        }
        "stuck" => {
            required("signal")?;
            let name = string(&cx, t, "signal")?.unwrap_or_default();
            let si = signal_of(&cx, "signal", name)?;
            not_e2e(&cx, "signal", si, true)?;
            Kind::Stuck { signal: si }
        }
        "dlc" => {
            required("dlc")?;
            let dlc = integer(&cx, t, "dlc", 0, 8)?.unwrap_or(0) as u8;
            let (_, m) = message.expect("dlc has a message");
            if usize::from(dlc) == m.size {
                return Err(cx.err(
                    "dlc",
                    format!("{dlc} is {}'s own length: nothing would change", m.name),
                ));
            }
            Kind::Dlc { dlc }
        }
        "inject" => {
            let e2e = match one_of(&cx, t, "e2e", &["valid", "bad_crc", "wrong_counter"])? {
                None | Some("valid") => InjectE2e::Valid,
                Some("bad_crc") => {
                    need(&cx, "e2e", false, true)?;
                    InjectE2e::BadCrc
                }
                Some(_) => {
                    need(&cx, "e2e", true, false)?;
                    InjectE2e::WrongCounter
                }
            };
            let mut signals = Vec::new();
            match t.get("signals") {
                None => {}
                Some(Value::Table(sig)) => {
                    for (name, v) in sig {
                        let key = format!("signals.{name}");
                        let si = signal_of(&cx, &key, name)?;
                        not_e2e(&cx, &key, si, false)?;
                        let x = match v {
                            Value::Integer(i) => *i as f64,
                            Value::Float(f) if f.is_finite() => *f,
                            _ => return Err(cx.err(&key, format!("{v} must be a number"))),
                        };
                        fits(&cx, &key, si, x)?;
                        signals.push((si, x));
                    }
                }
                Some(v) => {
                    return Err(cx.err("signals", format!("{v} must be a table of signal = value")))
                }
            }
            Kind::Inject {
                signals,
                e2e,
                every_s: number(&cx, t, "every_s", 0.0, 10.0, true)?.unwrap_or(0.001),
            }
        }
        "replay" => Kind::Replay {
            replay_after_s: number(&cx, t, "replay_after_s", 0.0, 3600.0, true)?.unwrap_or(0.1),
            every_s: number(&cx, t, "every_s", 0.0, 10.0, true)?.unwrap_or(0.001),
        },
        "flood" => {
            required("load")?;
            required("duration_s")?;
            let load = number(&cx, t, "load", 0.0, 1.0, true)?.unwrap_or(1.0);
            if !has_wire {
                return Err(cx.err(
                    "load",
                    "a flood needs [bus] bitrate (a vcan has no bus load of its own)",
                ));
            }
            Kind::Flood {
                id: integer(&cx, t, "id", 0, 0x7FF)?.unwrap_or(0) as u32,
                dlc: integer(&cx, t, "dlc", 0, 8)?.unwrap_or(8) as u8,
                load,
            }
        }
        _ => {
            // random
            required("rate_hz")?;
            let rate_hz = number(&cx, t, "rate_hz", 0.0, 100_000.0, true)?.unwrap_or(1.0);
            let any_id = one_of(&cx, t, "ids", &["unused", "any"])? == Some("any");
            if duration_s.is_none() && count.is_none() {
                return Err(cx.err("duration_s", "random needs duration_s or count"));
            }
            Kind::Random { rate_hz, any_id }
        }
    };
    Ok(Fault {
        flood_sent: matches!(kind, Kind::Flood { .. }) && t.contains_key("direction"),
        kind,
        message: message.map(|m| m.0),
        direction,
        send_to,
        at_s,
        duration_s,
        count,
        probability,
        seed,
    })
}
