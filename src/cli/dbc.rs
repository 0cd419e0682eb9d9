//! `bsg-hil dbc check | decode | encode`: the DBC tools a user (and the cantools comparison
//! tests) call. All I/O; the work is in `bsg_hil::dbc`.

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;
use bsg_hil::bus::Frame;
use bsg_hil::dbc::{candump, codec, e2e, Database, E2eRole, MessageDef, Mux, ValueKind};
use serde_json::{json, Map, Value};

use crate::cli::UsageError;
use crate::out;

/// `bsg-hil dbc` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum DbcCmd {
    /// Load and validate DBC files; print messages, signals, cycle times and bus load.
    /// Exit 0 if every file is usable, else 2 with the file and line.
    Check {
        /// DBC files.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Print one JSON object per file instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Decode candump frames (`123#DEADBEEF`, or candump log/screen lines on stdin) to JSON lines.
    /// A line that is not a frame is reported on stderr and skipped; the count of skipped lines
    /// ends the run (exit 0), unless --strict.
    Decode {
        #[command(flatten)]
        src: DbcSource,
        /// Frames; none: read lines from stdin.
        frames: Vec<String>,
        /// Stop at the first line that is not a frame (exit 2).
        #[arg(long)]
        strict: bool,
    },
    /// Encode one frame and print it in candump format (`ID#DATA`). Signals not named are 0;
    /// the E2E counter is as given (default 0) and the CRC is computed. A value that would change
    /// its meaning is refused (exit 2), never rounded: a fraction into an unscaled integer
    /// signal, or a number that is no code of an enumerated signal's value table. A scaled
    /// physical value takes the nearest step, told on stderr (`sent as`).
    Encode {
        #[command(flatten)]
        src: DbcSource,
        /// Message name.
        message: String,
        /// SIGNAL=VALUE (a number, an integer in 0x hexadecimal or 0b binary, or a value-table label).
        signals: Vec<String>,
        /// Take every value as given, E2E CRC included (no protection filled in), and allow codes
        /// outside a value table (to test how a receiver answers them).
        #[arg(long)]
        raw: bool,
    },
    /// Benchmark: per-frame cost of encode + E2E + monitor + decode over the DBC's cyclic
    /// messages, printed with a reference measured in the same run.
    Bench {
        /// The DBC.
        #[arg(long, default_value = "dbc/bsg_p0.dbc")]
        dbc: PathBuf,
        /// Frames to process (at least 4: one of each kind of work).
        #[arg(long, default_value_t = 2_000_000, value_parser = clap::value_parser!(u64).range(4..=1_000_000_000))]
        frames: u64,
    },
}

/// Where the network comes from: one DBC file, or a scenario's (its DBC files merged, with its
/// `[bus.e2e]` schemes).
#[derive(Debug, clap::Args)]
#[group(required = true, multiple = false)]
pub struct DbcSource {
    /// The DBC.
    #[arg(long)]
    dbc: Option<PathBuf>,
    /// A scenario: its `bus.dbc` file(s) and its `[bus.e2e]` schemes.
    #[arg(long)]
    config: Option<PathBuf>,
}

impl DbcSource {
    fn load(&self) -> anyhow::Result<Database> {
        match (&self.dbc, &self.config) {
            (Some(d), _) => Ok(Database::load(d)?),
            (None, Some(c)) => Ok(bsg_hil::config::Scenario::load(c, &[])?.load_dbc()?),
            (None, None) => Err(UsageError("give --dbc FILE or --config SCENARIO".into()).into()),
        }
    }
}

/// Runs a `bsg-hil dbc` subcommand.
pub fn run(cmd: DbcCmd) -> anyhow::Result<()> {
    match cmd {
        DbcCmd::Check { files, json } => check(&files, json),
        DbcCmd::Decode {
            src,
            frames,
            strict,
        } => decode(&src.load()?, &frames, strict),
        DbcCmd::Encode {
            src,
            message,
            signals,
            raw,
        } => encode(&src.load()?, &message, &signals, raw),
        DbcCmd::Bench { dbc, frames } => bench(&dbc, frames),
    }
}

/// `dbc check`: loads each file, prints its table (or JSON), fails on the first bad one.
pub fn check(files: &[PathBuf], as_json: bool) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    for f in files {
        let db = Database::load(f)?;
        // Valid DBC, but values the range admits cannot be sent: said, not refused (the
        // roles' check refuses it where a role needs those values).
        for m in &db.messages {
            if !m.size_on_the_wire_ok() {
                crate::errln!(
                    "{}: warning: {}: {} bytes is no CAN FD length (0-8, 12, 16, 20, 24, 32, 48, 64): a controller pads it, and a receiver sees another length (a role on it is refused)",
                    f.display(), m.name, m.size
                );
            }
            for sd in &m.signals {
                if let Some((lo, hi)) = sd.range_beyond_bits() {
                    crate::errln!(
                        "{}: warning: {}.{}: its range [{}, {}] is wider than its {} bits carry ([{lo}, {hi}]): a value beyond them cannot be encoded",
                        f.display(), m.name, sd.name, sd.min, sd.max, sd.size
                    );
                }
            }
        }
        if as_json {
            writeln!(out, "{}", serde_json::to_string(&summary_json(&db))?)?;
        } else {
            print_table(&mut out, &db)?;
        }
    }
    Ok(())
}

fn summary_json(db: &Database) -> Value {
    let msgs: Vec<Value> = db
        .messages
        .iter()
        .map(|m| {
            json!({
                "name": m.name, "id": m.id, "extended": m.extended, "dlc": m.size, "fd": m.fd, "brs": m.brs,
                "transmitter": m.transmitter, "send_type": m.send_type,
                "cycle_ms": m.cycle_s.map(round_ms), "timeout_ms": m.timeout_s.map(round_ms),
                "e2e_data_id": m.e2e_data_id, "e2e_scheme": m.e2e.scheme, "wire_bits_worst_case": (!m.fd).then(|| m.wire_bits()),
                "signals": m.signals.iter().map(|s| json!({
                    "name": s.name, "start_bit": s.start_bit, "size": s.size,
                    "byte_order": if s.little_endian { "little_endian" } else { "big_endian" },
                    "kind": s.kind, "factor": s.factor, "offset": s.offset, "min": s.min, "max": s.max,
                    "unit": s.unit, "mux": s.mux, "e2e": s.e2e,
                })).collect::<Vec<_>>(),
            })
        })
        .collect();
    json!({
        "file": db.file, "messages": msgs,
        "bus_load_500k": db.bus_load(500e3), "bus_load_1m": db.bus_load(1e6),
    })
}

/// Seconds to milliseconds, rounded to the ns (cycle times are ms figures computed in floating
/// point: 0.1 + 0.2 s must print as 300 ms, not 300.00000000000006 ms).
fn round_ms(s: f64) -> f64 {
    (s * 1e9).round() / 1e6
}

/// A millisecond figure as written: trailing zeros trimmed.
fn fmt_ms(s: f64) -> String {
    let t = format!("{:.6}", round_ms(s));
    t.trim_end_matches('0').trim_end_matches('.').to_string()
}

fn print_table(out: &mut impl Write, db: &Database) -> std::io::Result<()> {
    let nsig: usize = db.messages.iter().map(|m| m.signals.len()).sum();
    writeln!(
        out,
        "{}: {} messages, {} signals: usable",
        db.file.display(),
        db.messages.len(),
        nsig
    )?;
    writeln!(
        out,
        "  {:<10} {:<20} {:>3} {:>9} {:>9}  {:<14} {:<22} tx",
        "ID", "message", "DLC", "cycle", "timeout", "send type", "E2E"
    )?;
    let ms = |v: Option<f64>| v.map_or("-".to_string(), |c| format!("{} ms", fmt_ms(c)));
    for m in &db.messages {
        let id = if m.extended {
            format!("{:08X}x", m.id)
        } else {
            format!("{:03X}", m.id)
        };
        writeln!(
            out,
            "  {:<10} {:<20} {:>3} {:>9} {:>9}  {:<14} {:<22} {}",
            id,
            m.name,
            m.size,
            ms(m.cycle_s),
            ms(m.timeout_s),
            m.send_type.as_deref().unwrap_or("-"),
            match m.e2e.scheme {
                e2e::Scheme::None => "-".to_string(),
                e2e::Scheme::Crc8SaeJ1850 | e2e::Scheme::Crc8Autosar | e2e::Scheme::AutosarP1 => {
                    format!("{} {:#06x}", m.e2e.scheme.name(), m.e2e.data_id)
                }
                e2e::Scheme::Crc8 => format!("crc8 poly {:#04x}", m.e2e.crc8.poly),
                e2e::Scheme::Crc16 | e2e::Scheme::Crc32 => {
                    format!("{} poly {:#x}", m.e2e.scheme.name(), m.e2e.crc.poly)
                }
                e2e::Scheme::AutosarP5 => format!("autosar-p5 {:#06x}", m.e2e.data_id),
                sch => sch.name().to_string(),
            },
            m.transmitter.as_deref().unwrap_or("-")
        )?;
        if m.fd {
            writeln!(
                out,
                "      CAN FD frames, bit-rate switch {}",
                if m.brs { "on" } else { "off" }
            )?;
        }
        if let Some(c) = m.ignored_cycle_s {
            writeln!(
                out,
                "      note: GenMsgCycleTime {} ms is void: the send type is `{}` (not cyclic), so the message has no cycle and no timeout",
                fmt_ms(c),
                m.send_type.as_deref().unwrap_or("?")
            )?;
        }
        for s in &m.signals {
            let kind = match s.kind {
                ValueKind::Unsigned => "+",
                ValueKind::Signed => "-",
                ValueKind::Float32 => "f32",
                ValueKind::Float64 => "f64",
            };
            let role = match (s.e2e, s.mux) {
                (E2eRole::Counter, _) => " [E2E counter]".to_string(),
                (E2eRole::Crc, _) => " [E2E checksum]".to_string(),
                (E2eRole::DataIdNibble, _) => " [E2E data ID nibble]".to_string(),
                (_, Mux::Switch) => " [multiplexor]".to_string(),
                (_, Mux::When(v)) => format!(" [mux = {v}]"),
                _ => String::new(),
            };
            writeln!(
                out,
                "      {:<18} {}|{}@{}{} ({},{}) [{}|{}] \"{}\"{}",
                s.name,
                s.start_bit,
                s.size,
                if s.little_endian { 1 } else { 0 },
                kind,
                s.factor,
                s.offset,
                s.min,
                s.max,
                s.unit,
                role
            )?;
        }
    }
    let fd = db
        .messages
        .iter()
        .filter(|m| m.fd && m.cycle_s.is_some())
        .count();
    writeln!(
        out,
        "  bus load of the cyclic {}messages (worst-case bit stuffing): {:.1} % at 500 kbit/s, {:.1} % at 1 Mbit/s{}",
        if fd > 0 { "classic " } else { "" },
        100.0 * db.bus_load(500e3),
        100.0 * db.bus_load(1e6),
        if fd > 0 {
            format!(" ({fd} cyclic CAN FD messages not counted: their data phase runs at the data bit rate)")
        } else {
            String::new()
        }
    )
}

/// Decodes one frame to a JSON object.
pub fn decode_json(db: &Database, f: &Frame, t_s: Option<f64>) -> Value {
    let mut o = Map::new();
    if let Some(t) = t_s {
        o.insert("t".into(), json!(t));
    }
    o.insert("id".into(), json!(f.id));
    if f.extended {
        o.insert("extended".into(), json!(true));
    }
    let Some((_, m)) = db.by_id(f.id, f.extended) else {
        o.insert("error".into(), json!("ID not in the DBC"));
        return Value::Object(o);
    };
    o.insert("message".into(), json!(m.name));
    if f.len as usize != m.size {
        o.insert(
            "error".into(),
            json!(format!("DLC {} but the DBC says {}", f.len, m.size)),
        );
        return Value::Object(o);
    }
    let mut vals = vec![0.0; m.signals.len()];
    let d = codec::decode(m, f.payload(), &mut vals);
    let mut sigs = Map::new();
    let mut labels = Map::new();
    for (s, v) in m.signals.iter().zip(&vals) {
        if v.is_nan() && (matches!(s.mux, Mux::When(_)) || s.mux_on.is_some()) {
            continue;
        }
        sigs.insert(s.name.clone(), json!(v));
        if !s.values.is_empty() {
            let raw = codec::raw_as_i64(s, codec::extract_raw(s, f.payload(), m.size));
            if let Some(l) = s.label(raw) {
                labels.insert(s.name.clone(), json!(l));
            }
        }
    }
    o.insert("signals".into(), Value::Object(sigs));
    if !labels.is_empty() {
        o.insert("labels".into(), Value::Object(labels));
    }
    if m.e2e.scheme.has_checksum() {
        o.insert("e2e_crc_ok".into(), json!(e2e::crc_ok(m, f.payload())));
    }
    if let Some(i) = d.out_of_range {
        o.insert("out_of_range".into(), json!(m.signals[i].name));
    }
    Value::Object(o)
}

/// Bad input lines `dbc decode` reports one by one before it only counts them.
const BAD_LINES_SHOWN: usize = 20;

/// `dbc decode`: frames from arguments, else candump lines from stdin, to JSON lines. A line that
/// is not a frame is reported (the first [`BAD_LINES_SHOWN`]) and counted; `strict` stops at it.
pub fn decode(db: &Database, frames: &[String], strict: bool) -> anyhow::Result<()> {
    // A log's name where frames go: it would be one line that is not a frame, skipped.
    if let Some(f) = frames
        .iter()
        .find(|f| !f.contains('#') && Path::new(f).is_file())
    {
        return Err(UsageError(format!(
            "{f} is a file, not a frame: pipe a candump log on stdin (bsg-hil dbc decode --dbc DBC < {f})"
        ))
        .into());
    }
    let db = db.clone();
    let mut out = std::io::stdout().lock();
    let (mut bad, mut decoded) = (0usize, 0usize);
    // Where a bad frame came from: a line of stdin, or an argument.
    let place = if frames.is_empty() {
        "input line"
    } else {
        "argument"
    };
    let mut emit = |line: &str, n: usize| -> anyhow::Result<()> {
        match candump::parse_line(line) {
            Ok(Some(l)) => {
                writeln!(out, "{}", decode_json(&db, &l.frame, l.t_s))?;
                decoded += 1;
            }
            Ok(None) => {}
            Err(e) if strict => return Err(UsageError(format!("{place} {n}: {e}")).into()),
            Err(e) => {
                bad += 1;
                if bad <= BAD_LINES_SHOWN {
                    // An argument is shown (it is short and typed); a line of a stream is not
                    // (it may be binary or very long): its number finds it.
                    if frames.is_empty() {
                        crate::errln!("dbc decode: {place} {n} skipped: {e}");
                    } else {
                        crate::errln!("dbc decode: {place} {n} (`{line}`) skipped: {e}");
                    }
                }
            }
        }
        Ok(())
    };
    if frames.is_empty() {
        for (n, line) in std::io::stdin().lock().split(b'\n').enumerate() {
            // Bytes, not text: a line of binary garbage is a bad line, not the end of the input.
            let line = line.context("reading stdin")?;
            emit(String::from_utf8_lossy(&line).trim_end_matches('\r'), n + 1)?;
        }
    } else {
        for (n, f) in frames.iter().enumerate() {
            emit(f, n + 1)?;
        }
    }
    if bad > 0 {
        crate::errln!(
            "dbc decode: {decoded} frames decoded, {bad} {place}s skipped (not frames; \
             --strict stops at the first)"
        );
    }
    Ok(())
}

/// Parses `SIGNAL=VALUE` (a number, or a value-table label).
fn signal_value(
    m: &MessageDef,
    arg: &str,
    raw: bool,
) -> Result<(usize, f64, Option<String>), UsageError> {
    let (name, v) = arg
        .split_once('=')
        .ok_or_else(|| UsageError(format!("`{arg}`: expected SIGNAL=VALUE")))?;
    let i = m
        .signal_index(name)
        .ok_or_else(|| UsageError(format!("message {} has no signal `{name}`", m.name)))?;
    let s = &m.signals[i];
    // Values travel as f64: an integer of more than 53 significant bits would be sent rounded.
    if let Ok(n) = v.trim().parse::<i128>() {
        if (n as f64) as i128 != n {
            return Err(UsageError(format!(
                "{}.{name}: {n} has more significant bits than the 53 an f64 value carries \
                 exactly: it would be sent as {}",
                m.name, n as f64 as i128
            )));
        }
    }
    // The checksum (and profile 1's data ID nibble) is computed over the frame: a value given
    // for it would be dropped without a word. The counter is taken as given.
    if !raw && !matches!(s.e2e, E2eRole::None | E2eRole::Counter) {
        return Err(UsageError(format!(
            "{}.{name} is computed by the message's E2E scheme, not taken as given (--raw \
             writes every value as given)",
            m.name
        )));
    }
    let mut note = None;
    // Hexadecimal and binary integers as TOML and the manuals write fault bits (`0x8001`, `0b101`).
    let radix = |p: &str, r: u32| {
        let (neg, t) = v.strip_prefix('-').map_or((false, v), |t| (true, t));
        t.strip_prefix(p)
            .filter(|d| !d.is_empty())
            .and_then(|d| i128::from_str_radix(&d.replace('_', ""), r).ok())
            .filter(|x| x.unsigned_abs() <= 1 << 53)
            .map(|x| if neg { -(x as f64) } else { x as f64 })
    };
    let parsed = radix("0x", 16)
        .or_else(|| radix("0X", 16))
        .or_else(|| radix("0b", 2))
        .map_or_else(|| v.parse::<f64>(), Ok);
    let value = match parsed {
        Ok(x) => {
            note = exact(m, s, x, raw)?;
            x
        }
        Err(_) => {
            let raw = s
                .values
                .iter()
                .find(|(_, l)| l == v)
                .map(|(r, _)| *r)
                .ok_or_else(|| {
                    UsageError(format!(
                        "{}.{name}: `{v}` is neither a number (decimal, 0x hexadecimal or 0b \
                         binary) nor a label of its value table",
                        m.name
                    ))
                })?;
            raw as f64 * s.factor + s.offset
        }
    };
    Ok((i, value, note))
}

/// A value on a signal's grid, with as many decimals as its factor and offset have (12.35, not
/// 12.350000000000009).
fn on_grid(s: &bsg_hil::dbc::SignalDef, v: f64) -> String {
    let decimals = |x: f64| {
        (0..=15)
            .find(|&d| {
                let y = x.abs() * 10f64.powi(d);
                (y - y.round()).abs() <= 1e-9 * y.max(1.0)
            })
            .unwrap_or(15)
    };
    let d = decimals(s.factor).max(decimals(s.offset)) as usize;
    format!("{v:.d$}")
}

/// Whether a signal's value table is its whole meaning (an enumeration: no unit, raw = physical)
/// rather than a few marked values of a physical quantity (`0xFFFF "SNA"` of a speed).
/// A table of only the top raw codes (`0xFF "SNA"`, `0xFE "Error"`: the J1939 convention) marks
/// special values of a number, not an enumeration.
fn enumerated(s: &bsg_hil::dbc::SignalDef) -> bool {
    let top = if s.size >= 63 {
        i64::MAX
    } else {
        (1i64 << s.size) - 1
    };
    let only_special = s.values.iter().all(|(c, _)| *c >= top - 3);
    !s.values.is_empty()
        && !only_special
        && s.unit.trim().is_empty()
        && s.factor == 1.0
        && s.offset == 0.0
}

/// Refuses a number the signal cannot carry exactly: a fraction into an integer signal (factor
/// and offset whole numbers: counts, codes, modes), or (unless `raw`) no code of an enumerated
/// signal's value table. A scaled physical signal (0.01 N m per bit) takes the nearest step, as
/// on the bus, and says so on stderr. Range and finiteness are the codec's checks.
fn exact(
    m: &MessageDef,
    s: &bsg_hil::dbc::SignalDef,
    x: f64,
    raw: bool,
) -> Result<Option<String>, UsageError> {
    if !x.is_finite() || matches!(s.kind, ValueKind::Float32 | ValueKind::Float64) {
        return Ok(None);
    }
    let r = (x - s.offset) / s.factor;
    let nearest = r.round();
    // A decimal value like 0.3 with factor 0.1 is 2.9999999999999996 raw steps: allow the
    // rounding error of the division, nothing more.
    let integer = s.factor.fract() == 0.0 && s.offset.fract() == 0.0;
    // The division's own rounding error, and nothing more: 0.3 / 0.1 is 2.9999999999999996.
    let off_step = (r - nearest).abs() > 8.0 * f64::EPSILON * nearest.abs().max(1.0);
    let mut note = None;
    if off_step && !integer {
        // Told once the frame is encoded (a value the range refuses is not "sent as").
        note = Some(format!(
            "dbc encode: {}.{} = {x} sent as {} (its resolution is {})",
            m.name,
            s.name,
            on_grid(s, nearest * s.factor + s.offset),
            s.factor
        ));
    } else if off_step {
        let (lo, hi) = (r.floor(), r.ceil());
        return Err(UsageError(format!(
            "{}.{}: {x} is not a whole number of its resolution {}; the nearest values are {} \
             and {}",
            m.name,
            s.name,
            s.factor,
            lo * s.factor + s.offset,
            hi * s.factor + s.offset
        )));
    }
    if !raw && enumerated(s) && !s.values.iter().any(|(c, _)| *c as f64 == nearest) {
        let codes: Vec<String> = s.values.iter().map(|(c, l)| format!("{c}={l}")).collect();
        return Err(UsageError(format!(
            "{}.{}: {x} is no code of its value table ({}); --raw sends it anyway",
            m.name,
            s.name,
            codes.join(", ")
        )));
    }
    Ok(note)
}

/// `dbc encode`: one frame in candump format. Unnamed signals are 0; the E2E counter is the given
/// value (or 0) and the CRC is computed, unless `raw` (then every value is taken as given).
pub fn encode(
    db: &Database,
    message: &str,
    assignments: &[String],
    raw: bool,
) -> anyhow::Result<()> {
    let (_, m) = db.by_name(message).ok_or_else(|| {
        let files: Vec<String> = db.files.iter().map(|f| f.display().to_string()).collect();
        UsageError(format!("no message `{message}` in {}", files.join(" + ")))
    })?;
    let mut vals = vec![0.0; m.signals.len()];
    let mut given = Vec::new();
    let mut notes = Vec::new();
    for a in assignments {
        let (i, v, note) = signal_value(m, a, raw)?;
        notes.extend(note);
        if given.contains(&i) {
            return Err(
                UsageError(format!("{}.{}: given twice", m.name, m.signals[i].name)).into(),
            );
        }
        given.push(i);
        vals[i] = v;
    }
    // A multiplexed signal the switch values do not select would be left out without a word.
    if let Some(&i) = given.iter().find(|&&i| !codec::present_for(m, i, &vals)) {
        return Err(UsageError(format!(
            "{}.{} is multiplexed and not selected by the multiplexor value(s) given (set its \
             multiplexor to a value that selects it)",
            m.name, m.signals[i].name
        ))
        .into());
    }
    let mut data = [0u8; 64];
    codec::encode(m, &vals, &mut data).map_err(|e| UsageError(describe(m, e)))?;
    if !raw && m.e2e.scheme != e2e::Scheme::None {
        let counter = m.counter.map_or(0, |i| vals[i] as u8);
        let modulus = e2e::counter_modulus(m);
        if let Some(ci) = m.counter.filter(|_| u16::from(counter) >= modulus) {
            // Profile 1 counts 0..14: a 15 would be written as 0, not "as given".
            return Err(UsageError(format!(
                "{}.{}: {counter} is no counter value of {}'s scheme (0..{}); --raw writes it as given",
                m.name,
                m.signals[ci].name,
                m.name,
                modulus - 1
            ))
            .into());
        }
        e2e::protect(m, &mut data, counter);
    }
    // Told once nothing more can refuse the frame (a value the range refuses is not "sent as").
    for n in notes {
        crate::errln!("{n}");
    }
    let f = m.frame(&data[..m.size]);
    out!("{}", candump::format_frame(&f))?;
    Ok(())
}

fn describe(m: &MessageDef, e: codec::EncodeError) -> String {
    let name = |i: usize| format!("{}.{}", m.name, m.signals[i].name);
    match e {
        codec::EncodeError::NotFinite(i) => format!("{}: value is not finite", name(i)),
        codec::EncodeError::OutOfRange {
            signal,
            value,
            min,
            max,
        } => {
            format!(
                "{}: {value} is outside the DBC range [{min}, {max}]",
                name(signal)
            )
        }
        codec::EncodeError::DoesNotFit { signal, value } => {
            format!(
                "{}: {value} does not fit in {} bits",
                name(signal),
                m.signals[signal].size
            )
        }
        codec::EncodeError::Buffer => "internal: buffer too short".into(),
    }
}

/// `dbc bench`: per-frame cost of encode (with E2E) + monitor (checks and decode) for the bench's
/// torque-loop messages, against the cost of one 1 ms plant I/O cycle in the same run.
pub fn bench(dbc: &Path, frames: u64) -> anyhow::Result<()> {
    use bsg_hil::dbc::monitor::{Monitor, MonitorConfig, Verdict};
    use bsg_hil::dbc::tx::TxScheduler;
    use std::time::Instant;
    let db = Database::load(dbc)?;
    let names: Vec<&str> = db
        .messages
        .iter()
        .filter(|m| m.cycle_s.is_some())
        .map(|m| m.name.as_str())
        .collect();
    if names.is_empty() {
        return Err(
            UsageError(format!("{}: no cyclic message to benchmark", dbc.display())).into(),
        );
    }
    let mut tx = TxScheduler::new(&db, &names, 0.0).map_err(UsageError)?;
    let mut mon = Monitor::new(&db, MonitorConfig::default());
    let idx: Vec<usize> = names
        .iter()
        .filter_map(|n| db.by_name(n).map(|x| x.0))
        .collect();
    let values: Vec<Vec<f64>> = idx
        .iter()
        .map(|&i| {
            db.messages[i]
                .signals
                .iter()
                .map(|s| {
                    if s.has_range() {
                        (s.min + s.max) / 2.0
                    } else {
                        0.0
                    }
                })
                .collect()
        })
        .collect();
    let mut f = Frame::new(0, false, &[]);
    let mut accepted = 0u64;
    let start = Instant::now();
    for k in 0..frames {
        let j = (k % idx.len() as u64) as usize;
        let mi = idx[j];
        if tx.build(mi, &values[j], &mut f).is_err() {
            continue;
        }
        let t = k as f64 * 1e-3;
        if mon.on_frame(t, f.id, f.extended, f.payload()) == Verdict::Accepted {
            accepted += 1;
        }
    }
    let per_frame_ns = start.elapsed().as_secs_f64() * 1e9 / frames as f64;
    // Reference in the same run: one 1 ms I/O cycle of the engine-start plant (20 substeps).
    let s = bsg_hil::config::Scenario::load(Path::new("config/engine-start.toml"), &[]);
    let plant_ns = s.ok().map(|s| {
        let mut p = bsg_hil::plant::Plant::new(&s.plant_params());
        let inp = bsg_hil::plant::PlantInputs {
            torque_request_nm: 20.0,
            inverter_enable: true,
            fuel_enable: true,
            engine_torque_request_nm: 0.0,
        };
        let n = 2000;
        let t0 = Instant::now();
        for _ in 0..n {
            std::hint::black_box(p.step(&inp, 1e-3));
        }
        t0.elapsed().as_secs_f64() * 1e9 / n as f64
    });
    out!(
        "dbc bench {}: {} frames of {} messages, {} accepted; encode + E2E + monitor + decode {:.0} ns per frame",
        dbc.display(),
        frames,
        idx.len(),
        accepted,
        per_frame_ns
    )?;
    if let Some(p) = plant_ns {
        out!(
            "reference, same run: one 1 ms plant I/O cycle (config/engine-start.toml) {:.0} ns; a frame costs {:.1} % of it",
            p,
            100.0 * per_frame_ns / p
        )?;
    }
    // Authentication (src/dbc/secoc.rs) of an 8-byte frame: sign at the sender, verify at the
    // receiver (24-bit MAC, 8-bit freshness), against the plain path above.
    use bsg_hil::dbc::secoc::{Authenticator, FreshnessRx, FreshnessTx, Key, Layout};
    let auth = Authenticator::new(
        Key::from_bytes([0x5A; 16]),
        Layout {
            data_id: 0x1100,
            freshness_start: 32,
            freshness_bits: 8,
            mac_start: 40,
            mac_bits: 24,
            zero_bytes: None,
            window: 16,
        },
    );
    let (mut ftx, mut rx) = (FreshnessTx::default(), FreshnessRx::default());
    let n = (frames / 4).max(1);
    let mut ok = 0u64;
    let t0 = Instant::now();
    for k in 1..=n {
        let mut f = [k as u8, (k >> 8) as u8, 0x10, 0x20, 0, 0, 0, 0];
        auth.sign(&mut f, ftx.next(k));
        ok += u64::from(rx.verify(&auth, std::hint::black_box(&f), k).is_ok());
    }
    let auth_ns = t0.elapsed().as_secs_f64() * 1e9 / n as f64;
    out!(
        "authentication, same run: AES-128-CMAC sign + verify {:.0} ns per frame ({} of {} verified), {:.1}x the plain path",
        auth_ns,
        ok,
        n,
        auth_ns / per_frame_ns
    )?;
    Ok(())
}
