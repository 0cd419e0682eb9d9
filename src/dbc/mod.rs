//! The DBC contract: load a DBC file at run time, check it, and compile it into a message table
//! the codec, the E2E protection, the receive monitor and the transmit scheduler work from.
//!
//! Parsing is the can-dbc crate's; this module resolves what the bench needs from it:
//! - timing per message: `GenMsgCycleTime` (ms; falling back to the `BA_DEF_DEF_` default), gated
//!   on `GenMsgSendType` (a non-cyclic message has no cycle even if the default says so), and
//!   `GenMsgTimeoutTime` (ms; default [`DEFAULT_TIMEOUT_CYCLES`] cycles);
//! - E2E protection per message, declared by attributes, not by signal names:
//!   `E2EDataID` (message, 0..65535) and `E2ESignalType` (signal: `Counter` or `CRC`);
//! - value tables (`VAL_`), float signals (`SIG_VALTYPE_`), multiplexing;
//! - the frame format: `VFrameFormat` (`StandardCAN_FD`/`ExtendedCAN_FD`: CAN FD whatever the
//!   length; more than 8 bytes is CAN FD in any case) and `CANFD_BRS` (bit-rate switch of an FD
//!   frame; default on, Vector's default).
//!
//! Validation rejects what would make the codec wrong or unsafe: a signal past the frame end or
//! of size 0 or over 64 bits, overlapping signals (multiplex-aware), a zero or non-finite
//! factor, a float signal not 32/64 bits, an inverted range, a frame over 64 bytes, duplicate
//! IDs or names, E2E declarations that do not fit (counter not 4 bits, CRC not 8 bits, both
//! needed). Every error names the file and, where it has one, the line.

pub mod candump;
pub mod codec;
pub mod e2e;
mod index;
pub mod layout;
pub mod monitor;
pub mod secoc;
pub mod tx;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use can_dbc::{AttributeValue, ByteOrder, MultiplexIndicator};
use index::{LineIndex, Lookups};

/// Largest DBC file accepted (a real one is well below 1 MiB).
pub const MAX_FILE_BYTES: u64 = 16 << 20;
/// Timeout of a cyclic message without `GenMsgTimeoutTime`, in cycles.
pub const DEFAULT_TIMEOUT_CYCLES: f64 = 3.0;

/// A DBC that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum DbcError {
    /// Unreadable file.
    #[error("{file}: cannot read: {err}")]
    Io {
        /// File.
        file: PathBuf,
        /// OS error.
        err: std::io::Error,
    },
    /// Larger than [`MAX_FILE_BYTES`].
    #[error("{file}: {bytes} bytes is not a plausible DBC file (limit {MAX_FILE_BYTES})")]
    TooLarge {
        /// File.
        file: PathBuf,
        /// Size.
        bytes: u64,
    },
    /// Syntax error from the parser.
    #[error("{file}:{line}: DBC syntax error: {message}")]
    Syntax {
        /// File.
        file: PathBuf,
        /// 1-based line (0 if unknown).
        line: usize,
        /// The parser's message.
        message: String,
    },
    /// Parsed, but not usable.
    #[error("{file}:{line}: {message}")]
    Invalid {
        /// File.
        file: PathBuf,
        /// 1-based line (0 if unknown).
        line: usize,
        /// What is wrong.
        message: String,
    },
}

/// Signal value encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ValueKind {
    /// Unsigned integer.
    Unsigned,
    /// Two's complement integer.
    Signed,
    /// IEEE 754 single.
    Float32,
    /// IEEE 754 double.
    Float64,
}

/// Multiplexing role of a signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mux {
    /// Always present.
    Plain,
    /// The multiplexor switch.
    Switch,
    /// Present when the switch has this value.
    When(u64),
}

/// E2E role of a signal (attribute `E2ESignalType`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum E2eRole {
    /// A data signal.
    None,
    /// 4-bit alive counter.
    Counter,
    /// CRC-8 SAE J1850 over data ID and payload.
    Crc,
    /// Profile 1's nibble mode: the 4-bit signal that carries the data ID's nibble.
    DataIdNibble,
}

/// One signal, compiled.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SignalDef {
    /// Name.
    pub name: String,
    /// DBC start bit (LSB for Intel, MSB in the sawtooth numbering for Motorola).
    pub start_bit: u32,
    /// Width in bits.
    pub size: u32,
    /// Intel (little endian) or Motorola (big endian).
    pub little_endian: bool,
    /// Encoding.
    pub kind: ValueKind,
    /// Physical = raw × factor + offset.
    pub factor: f64,
    /// Offset.
    pub offset: f64,
    /// Physical minimum (with `max`: no range when both are 0).
    pub min: f64,
    /// Physical maximum.
    pub max: f64,
    /// Unit.
    pub unit: String,
    /// Multiplexing role.
    pub mux: Mux,
    /// E2E role.
    pub e2e: E2eRole,
    /// Value table (raw value → label).
    pub values: Vec<(i64, String)>,
    /// 1-based line of the `SG_` in the file.
    pub line: usize,
    /// Extended multiplexing (`SG_MUL_VAL_`): the switch this signal depends on and the raw
    /// values of it (inclusive ranges) for which it is present; None otherwise.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mux_on: Option<(usize, Vec<(u64, u64)>)>,
    /// Precomputed (byte, bit) positions, LSB first (for the generic path and overlap checks).
    #[serde(skip)]
    pub(crate) bits: Vec<(u16, u8)>,
    /// The values the codec accepts: [min, max] widened by its rounding tolerance, or all of
    /// them without a range (precomputed: every frame checks every signal against it).
    #[serde(skip)]
    pub(crate) accept: (f64, f64),
}

impl SignalDef {
    /// [`SignalDef::accept`] for a range and factor.
    pub(crate) fn accept_range(min: f64, max: f64, factor: f64) -> (f64, f64) {
        if min == 0.0 && max == 0.0 {
            return (f64::NEG_INFINITY, f64::INFINITY);
        }
        let tol = 1e-9 * (max - min).abs().max(factor.abs());
        (min - tol, max + tol)
    }

    /// The range check applies (DBC convention: `[0|0]` means no range).
    pub fn has_range(&self) -> bool {
        !(self.min == 0.0 && self.max == 0.0)
    }

    /// The physical values an integer signal's bits can carry, lowest first (its raw range
    /// times the factor plus the offset); `None` for a float signal.
    pub fn raw_span(&self) -> Option<(f64, f64)> {
        let n = self.size.min(64) as i32;
        let (lo, hi) = match self.kind {
            ValueKind::Unsigned => (0.0, 2f64.powi(n) - 1.0),
            ValueKind::Signed => (-(2f64.powi(n - 1)), 2f64.powi(n - 1) - 1.0),
            ValueKind::Float32 | ValueKind::Float64 => return None,
        };
        let (a, b) = (
            lo * self.factor + self.offset,
            hi * self.factor + self.offset,
        );
        Some((a.min(b), a.max(b)))
    }

    /// Where the declared range `[min, max]` goes beyond what the bits carry (a value there is
    /// valid by the DBC but cannot be encoded): the span the bits carry.
    pub fn range_beyond_bits(&self) -> Option<(f64, f64)> {
        let (lo, hi) = self.raw_span()?;
        let tol = 0.5 * self.factor.abs();
        (self.has_range() && (self.min < lo - tol || self.max > hi + tol)).then_some((lo, hi))
    }

    /// Label of a raw value from the value table.
    pub fn label(&self, raw: i64) -> Option<&str> {
        self.values
            .iter()
            .find(|v| v.0 == raw)
            .map(|v| v.1.as_str())
    }

    /// Physical resolution (one raw step).
    pub fn resolution(&self) -> f64 {
        match self.kind {
            ValueKind::Float32 | ValueKind::Float64 => 0.0,
            _ => self.factor.abs(),
        }
    }
}

/// One message, compiled.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MessageDef {
    /// Name.
    pub name: String,
    /// CAN ID without flags.
    pub id: u32,
    /// 29-bit ID.
    pub extended: bool,
    /// Frame length in bytes (the DLC it must have).
    pub size: usize,
    /// Sent as CAN FD frames (a `VFrameFormat` label ending in `CAN_FD`, or more than 8 bytes).
    pub fd: bool,
    /// CAN FD frames with the bit-rate switch (`CANFD_BRS`, default on); false for classic.
    pub brs: bool,
    /// Transmitter node.
    pub transmitter: Option<String>,
    /// `GenMsgSendType` as resolved (None: attribute not defined).
    pub send_type: Option<String>,
    /// Cycle time if cyclic.
    pub cycle_s: Option<f64>,
    /// Receive timeout if cyclic.
    pub timeout_s: Option<f64>,
    /// E2E data ID if protected by the DBC's attributes (informative; the scheme is `e2e`).
    pub e2e_data_id: Option<u16>,
    /// Index of the counter signal.
    pub counter: Option<usize>,
    /// Index of the checksum (CRC, XOR) signal.
    pub crc: Option<usize>,
    /// The protection scheme and its parameters.
    pub e2e: e2e::E2eSpec,
    /// Authentication (`[bus.secoc]`); the key is never serialized.
    #[serde(skip)]
    pub secoc: Option<secoc::Authenticator>,
    /// Index of the multiplexor switch.
    pub mux_switch: Option<usize>,
    /// Uses extended multiplexing (`SG_MUL_VAL_`: value ranges, several or cascaded switches):
    /// each multiplexed signal's presence is its [`SignalDef::mux_on`].
    pub extended_mux: bool,
    /// Signals.
    pub signals: Vec<SignalDef>,
    /// 1-based line of the `BO_`.
    pub line: usize,
    /// Index of its file in [`Database::files`].
    pub source: usize,
    /// A `GenMsgCycleTime` the send type made void (`NoMsgSendType`, `Spontaneous`, ...): shown
    /// by `dbc check`, so that a missing send type is not mistaken for a missing cycle.
    pub ignored_cycle_s: Option<f64>,
}

impl MessageDef {
    /// A frame of this message with `payload`, in its format (CAN FD and bit-rate switch as
    /// declared).
    pub fn frame(&self, payload: &[u8]) -> crate::bus::Frame {
        crate::bus::Frame::new(self.id, self.extended, payload)
            .fd(self.fd)
            .brs(self.brs)
    }

    /// Whether a frame of this size can travel as declared: classic CAN up to 8 bytes, CAN FD
    /// only at its lengths (12, 16, 20, 24, 32, 48, 64). A DBC may declare another (cantools
    /// loads it), but a controller pads it to the next FD length, and the receiver then sees a
    /// length the DBC does not declare.
    pub fn size_on_the_wire_ok(&self) -> bool {
        self.size <= 8 || [12, 16, 20, 24, 32, 48, 64].contains(&self.size)
    }

    /// Index of a signal by name.
    pub fn signal_index(&self, name: &str) -> Option<usize> {
        self.signals.iter().position(|s| s.name == name)
    }

    /// Worst-case frame length on the wire in bits (classic CAN, bit stuffing included).
    pub fn wire_bits(&self) -> u32 {
        frame_bits_worst_case(self.extended, self.size.min(8) as u32)
    }
}

/// Worst-case bits of a classic CAN data frame with `n` data bytes, stuffing and the 3-bit
/// interframe space included (the standard bound: `g + 8n + ⌊(g' + 8n − 1)/4⌋` with g = 47 or 67
/// unstuffable-inclusive, g' = 34 or 54 stuffable).
pub fn frame_bits_worst_case(extended: bool, n: u32) -> u32 {
    let (g, s) = if extended { (67, 54) } else { (47, 34) };
    g + 8 * n + (s + 8 * n - 1) / 4
}

/// A loaded and validated DBC.
#[derive(Debug, Clone)]
pub struct Database {
    /// Source file (the first, when several are merged).
    pub file: PathBuf,
    /// Every source file.
    pub files: Vec<PathBuf>,
    /// Messages in file order.
    pub messages: Vec<MessageDef>,
    by_key: HashMap<u32, usize, IdHash>,
    by_name: HashMap<String, usize>,
    /// Messages whose E2E attributes declare a 16- or 32-bit CRC, which the attributes' scheme
    /// (CRC-8 SAE J1850) cannot be: (message, the error). A scenario's `[bus.e2e.<Message>]`
    /// resolves one ([`Self::apply_e2e`]); [`Self::load`] refuses any, as does a scenario
    /// that leaves one ([`Self::take_unresolved_e2e`]).
    unresolved_e2e: Vec<(String, Unresolved)>,
}

/// A DBC file's bytes, refused unreadable or larger than [`MAX_FILE_BYTES`].
fn read_dbc_file(path: &Path) -> Result<Vec<u8>, DbcError> {
    let meta = std::fs::metadata(path).map_err(|err| DbcError::Io {
        file: path.to_path_buf(),
        err,
    })?;
    if meta.len() > MAX_FILE_BYTES {
        return Err(DbcError::TooLarge {
            file: path.to_path_buf(),
            bytes: meta.len(),
        });
    }
    std::fs::read(path).map_err(|err| DbcError::Io {
        file: path.to_path_buf(),
        err,
    })
}

/// A load error kept for later (see `Database::unresolved_e2e`): file, line, message.
#[derive(Debug, Clone)]
struct Unresolved(PathBuf, usize, String);

/// The ID table's hasher: every received frame looks its ID up (twice a millisecond per node
/// offline), and keys are IDs, not attacker-chosen strings, so SipHash's flood resistance buys
/// nothing here; a Fibonacci multiply spreads them.
pub type IdHash = std::hash::BuildHasherDefault<IdHasher>;

/// See [`IdHash`].
#[derive(Debug, Default, Clone, Copy)]
pub struct IdHasher(u64);

impl std::hash::Hasher for IdHasher {
    fn finish(&self) -> u64 {
        // The table picks buckets from the low bits, and a product's low bits depend only on
        // the ID's low bits: fold the well-mixed high half in.
        self.0 ^ (self.0 >> 32)
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0.rotate_left(8) ^ u64::from(b)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        }
    }
    fn write_u32(&mut self, i: u32) {
        self.0 = (u64::from(i) ^ self.0).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    }
}

/// Key of an ID in the lookup table: the ID with bit 31 set for extended frames.
pub fn id_key(id: u32, extended: bool) -> u32 {
    if extended {
        id | 0x8000_0000
    } else {
        id
    }
}

impl Database {
    /// Loads and validates a DBC file.
    pub fn load(path: &Path) -> Result<Database, DbcError> {
        Self::from_bytes(path, &read_dbc_file(path)?)
    }

    /// As [`Self::load`], but a message whose E2E attributes declare a 16- or 32-bit CRC is
    /// kept for a scenario's `[bus.e2e]` to resolve (then [`Self::take_unresolved_e2e`]).
    pub fn load_for_scenario(path: &Path) -> Result<Database, DbcError> {
        Self::parse(path, &read_dbc_file(path)?)
    }

    /// The first message left with E2E attributes its scheme cannot serve (a 16- or 32-bit
    /// CRC no `[bus.e2e]` table configured), as its load error.
    pub fn take_unresolved_e2e(&mut self) -> Option<DbcError> {
        let first = std::mem::take(&mut self.unresolved_e2e).into_iter().next();
        first.map(|(_, Unresolved(file, line, message))| DbcError::Invalid {
            file,
            line,
            message,
        })
    }

    /// Parses and validates DBC text given as bytes (UTF-8, else Windows-1252).
    pub fn from_bytes(file: &Path, bytes: &[u8]) -> Result<Database, DbcError> {
        let mut db = Self::parse(file, bytes)?;
        match db.take_unresolved_e2e() {
            Some(e) => Err(e),
            None => Ok(db),
        }
    }

    /// [`Self::from_bytes`], keeping the messages of [`Self::unresolved_e2e`].
    fn parse(file: &Path, bytes: &[u8]) -> Result<Database, DbcError> {
        let text: std::borrow::Cow<str> = match std::str::from_utf8(bytes) {
            Ok(t) => t.into(),
            Err(_) => {
                can_dbc::decode_cp1252(bytes).unwrap_or_else(|| String::from_utf8_lossy(bytes))
            }
        };
        // A UTF-8 byte-order mark, as Windows editors write one: not part of the DBC.
        let text = text.as_ref().trim_start_matches('\u{FEFF}');
        if text.trim().is_empty() {
            return Err(DbcError::Syntax {
                file: file.to_path_buf(),
                line: 1,
                message: "empty file: not a DBC".into(),
            });
        }
        // The parser copes with anything as text, but it recurses; bound the work on hostile input.
        if text.contains('\0') {
            return Err(DbcError::Syntax {
                file: file.to_path_buf(),
                line: text[..text.find('\0').unwrap_or(0)].lines().count().max(1),
                message: "NUL byte: this is not a text file".into(),
            });
        }
        let dbc = match std::panic::catch_unwind(|| can_dbc::Dbc::try_from(text)) {
            Ok(Ok(d)) => d,
            Ok(Err(e)) => {
                let message = e.to_string();
                let line = match pest_line(&message) {
                    0 => value_line(text, &message),
                    l => l,
                };
                // Names are C identifiers: a letter outside ASCII is where the grammar stops.
                let hint = text
                    .lines()
                    .nth(line.max(1) - 1)
                    .filter(|l| line > 0 && !l.is_ascii())
                    .map_or("", |_| {
                        " (the line has a character outside ASCII: DBC names are letters, digits \
                         and _ only)"
                    });
                return Err(DbcError::Syntax {
                    file: file.to_path_buf(),
                    line,
                    message: format!("{}{hint}", message.replace('\n', " ")),
                });
            }
            Err(_) => {
                return Err(DbcError::Syntax {
                    file: file.to_path_buf(),
                    line: 0,
                    message: "the parser failed on this input".into(),
                })
            }
        };
        compile(file, text, &dbc)
    }

    /// Message by ID.
    pub fn by_id(&self, id: u32, extended: bool) -> Option<(usize, &MessageDef)> {
        self.by_key
            .get(&id_key(id, extended))
            .map(|&i| (i, &self.messages[i]))
    }

    /// Message by name.
    pub fn by_name(&self, name: &str) -> Option<(usize, &MessageDef)> {
        self.by_name.get(name).map(|&i| (i, &self.messages[i]))
    }

    /// Resolves `Message.Signal` to (message index, signal index).
    pub fn resolve(&self, dotted: &str) -> Result<(usize, usize), String> {
        let (m, s) = dotted
            .split_once('.')
            .ok_or_else(|| format!("`{dotted}` is not of the form Message.Signal"))?;
        let (mi, msg) = self
            .by_name(m)
            .ok_or_else(|| format!("no message `{m}` in the DBC"))?;
        let si = msg
            .signal_index(s)
            .ok_or_else(|| format!("message `{m}` has no signal `{s}`"))?;
        Ok((mi, si))
    }

    /// Bus load of the cyclic classic-CAN messages at a bit rate, worst-case stuffing (a CAN FD
    /// message's data phase runs at the controller's data bit rate, which the DBC does not give:
    /// not counted).
    pub fn bus_load(&self, bitrate: f64) -> f64 {
        self.messages
            .iter()
            .filter(|m| !m.fd)
            .filter_map(|m| m.cycle_s.map(|c| m.wire_bits() as f64 / c))
            .fold(0.0, |a, b| a + b)
            / bitrate
    }
}

/// The line of a value the parser could not convert (`Invalid Uint value: '-1'`: can-dbc gives
/// no position for those): the first line with that token as a whole word; 0 if none.
fn value_line(text: &str, message: &str) -> usize {
    let Some(v) = message
        .split_once("value: '")
        .and_then(|(_, r)| r.split_once('\''))
        .map(|(v, _)| v)
        .filter(|v| !v.is_empty())
    else {
        return 0;
    };
    text.lines()
        .position(|l| {
            l.split(|c: char| {
                c.is_whitespace()
                    || matches!(c, ':' | ';' | '|' | '@' | '(' | ')' | ',' | '[' | ']')
            })
            .any(|t| t == v)
        })
        .map_or(0, |i| i + 1)
}

/// Extracts the line from a pest message (` --> 12:5`).
fn pest_line(msg: &str) -> usize {
    msg.split("-->")
        .nth(1)
        .and_then(|r| r.trim().split(':').next())
        .and_then(|l| l.trim().parse().ok())
        .unwrap_or(0)
}

fn attr_number(v: &AttributeValue) -> Option<f64> {
    match v {
        AttributeValue::Uint(u) => Some(*u as f64),
        AttributeValue::Int(i) => Some(*i as f64),
        AttributeValue::Double(d) => Some(*d),
        AttributeValue::String(_) => None,
    }
}

/// Resolves an enum attribute to its label (values may be given as index or as label). A value
/// that names no label is an error (the reason).
fn enum_label(look: &Lookups, name: &str, v: &AttributeValue) -> Result<String, String> {
    let labels = look.enum_labels(name);
    match (v, labels) {
        (AttributeValue::String(s), None) => Ok(s.clone()),
        (AttributeValue::String(s), Some(l)) if l.contains(s) => Ok(s.clone()),
        (AttributeValue::String(s), Some(l)) => Err(format!(
            "{name} \"{s}\" is not one of its labels ({})",
            l.join(", ")
        )),
        (other, Some(l)) => {
            let i = attr_number(other).unwrap_or(-1.0);
            if i >= 0.0 && i.fract() == 0.0 && (i as usize) < l.len() {
                Ok(l[i as usize].clone())
            } else {
                Err(format!(
                    "{name} {i} is not an index of its {} labels",
                    l.len()
                ))
            }
        }
        (other, None) => Err(format!(
            "{name} {} has no ENUM definition to name it",
            attr_number(other).unwrap_or(f64::NAN)
        )),
    }
}

/// Largest `GenMsgCycleTime` / `GenMsgTimeoutTime` accepted, ms (a bench watches cycles of
/// milliseconds to seconds; ten minutes is a typo, not a cycle).
pub const MAX_TIMING_MS: f64 = 600_000.0;

/// A timing attribute of a message in ms (its own value or the default): a number in
/// 0..=[`MAX_TIMING_MS`], 0 meaning none. Errors as (line, reason).
fn timing_ms(
    look: &Lookups,
    lines: &LineIndex,
    m: &can_dbc::Message,
    name: &str,
) -> Result<Option<f64>, (usize, String)> {
    let Some(v) = look.resolved_message_attribute(m.id, name) else {
        return Ok(None);
    };
    let line = if look.is_own(m.id, name) {
        lines
            .message_attributes
            .get(&(name.to_string(), u64::from(m.id.raw())))
            .copied()
    } else {
        lines.defaults.get(name).copied()
    }
    .unwrap_or(0);
    let why = match attr_number(v) {
        None => format!(
            "{name} of message {} is a string, not a number of ms",
            m.name
        ),
        Some(ms) if !ms.is_finite() || ms < 0.0 => {
            format!("{name} of message {} is {ms} ms (not a duration)", m.name)
        }
        Some(ms) if ms > MAX_TIMING_MS => format!(
            "{name} of message {} is {ms} ms, over the {MAX_TIMING_MS} ms a bench can watch",
            m.name
        ),
        // A tool that honours the INT type (CANoe, cantools) reads another cycle than this.
        Some(ms) if ms.fract() != 0.0 && look.is_integer(name) => format!(
            "{name} of message {} is {ms} ms, not a whole number, but the attribute is defined \
             as INT (BA_DEF_)",
            m.name
        ),
        Some(ms) => return Ok((ms > 0.0).then_some(ms)),
    };
    Err((line, why))
}

fn numeric(v: &can_dbc::NumericValue) -> f64 {
    match *v {
        can_dbc::NumericValue::Uint(u) => u as f64,
        can_dbc::NumericValue::Int(i) => i as f64,
        can_dbc::NumericValue::Double(d) => d,
    }
}

/// A message's frame format from `VFrameFormat` and `CANFD_BRS` (own value or default): (CAN
/// FD, bit-rate switch). A `VFrameFormat` label ending in `CAN_FD` is CAN FD (Vector's
/// `StandardCAN_FD`, `ExtendedCAN_FD`; cantools reads `is_fd` so); without an ENUM definition,
/// Vector's indices 14 and 15 are. More than 8 bytes is CAN FD whatever it says. `CANFD_BRS` is
/// read for CAN FD messages only (a classic one has no bit-rate switch). Errors: the reason.
fn frame_format(look: &Lookups, m: &can_dbc::Message) -> Result<(bool, bool), String> {
    let declared_fd = match look.resolved_message_attribute(m.id, "VFrameFormat") {
        None => false,
        Some(v) if look.enum_labels("VFrameFormat").is_none() => match v {
            AttributeValue::String(s) => s.ends_with("CAN_FD"),
            other => matches!(attr_number(other), Some(x) if x == 14.0 || x == 15.0),
        },
        Some(v) => enum_label(look, "VFrameFormat", v)
            .map_err(|why| format!("message {}: {why}", m.name))?
            .ends_with("CAN_FD"),
    };
    if !(declared_fd || m.size > 8) {
        return Ok((false, false));
    }
    let brs = match look.resolved_message_attribute(m.id, "CANFD_BRS") {
        None => true,
        Some(v) if look.enum_labels("CANFD_BRS").is_some() => {
            let l = enum_label(look, "CANFD_BRS", v)
                .map_err(|why| format!("message {}: {why}", m.name))?;
            l == "1" || l.eq_ignore_ascii_case("on") || l.eq_ignore_ascii_case("yes")
        }
        Some(v) => match attr_number(v) {
            Some(x) if x == 0.0 || x == 1.0 => x == 1.0,
            _ => {
                return Err(format!(
                    "message {}: CANFD_BRS must be 0 or 1, not {v:?}",
                    m.name
                ))
            }
        },
    };
    Ok((true, brs))
}

/// Send types that mean "sent on a cycle".
fn is_cyclic_send_type(t: &str) -> bool {
    let t = t.to_ascii_lowercase();
    t.starts_with("cyclic") || t == "ifactive" || t == "cyclicifactive"
}

fn compile(file: &Path, text: &str, dbc: &can_dbc::Dbc) -> Result<Database, DbcError> {
    let invalid = |line: usize, message: String| DbcError::Invalid {
        file: file.to_path_buf(),
        line,
        message,
    };
    let look = Lookups::of(dbc);
    let mut unresolved_e2e: Vec<(String, Unresolved)> = Vec::new();
    let has_send_type = look.is_defined("GenMsgSendType");
    let mut messages = Vec::with_capacity(dbc.messages.len());
    let mut by_key = HashMap::with_hasher(IdHash::default());
    let mut by_name = HashMap::new();
    let lines = LineIndex::of(text);
    if let Some((line, name, raw)) = &lines.bad_id {
        let what = if raw & (1 << 31) != 0 {
            format!("extended ID {:#x} exceeds 29 bits", raw & !(1 << 31))
        } else {
            format!("standard ID {raw:#x} exceeds 11 bits (an extended ID has bit 31 set)")
        };
        return Err(invalid(*line, format!("message {name}: {what}")));
    }
    for m in &dbc.messages {
        // CANdb++ keeps signals that belong to no message in this pseudo message (size 0).
        if m.name == "VECTOR__INDEPENDENT_SIG_MSG" {
            continue;
        }
        let (id, extended) = match m.id {
            can_dbc::MessageId::Standard(id) => (u32::from(id), false),
            can_dbc::MessageId::Extended(id) => (id & 0x1FFF_FFFF, true),
        };
        // can-dbc keeps the DBC's raw decimal ID; find the line by it.
        let raw_id = u64::from(m.id.raw());
        let line = lines.messages.get(&raw_id).copied().unwrap_or(0);
        let size = usize::try_from(m.size).unwrap_or(usize::MAX);
        if size > 64 {
            return Err(invalid(
                line,
                format!(
                    "message {}: size {} bytes exceeds 64 (CAN FD maximum)",
                    m.name, m.size
                ),
            ));
        }
        if !extended && id > 0x7FF {
            return Err(invalid(
                line,
                format!("message {}: standard ID {id:#x} exceeds 11 bits", m.name),
            ));
        }
        let key = id_key(id, extended);
        if let Some(&first) = by_key.get(&key) {
            let first: &MessageDef = &messages[first];
            return Err(invalid(
                lines
                    .repeated_messages
                    .get(&raw_id)
                    .copied()
                    .unwrap_or(line),
                format!(
                    "message {}: ID {id:#x} defined twice (message {} has it, line {line})",
                    m.name, first.name
                ),
            ));
        }
        by_key.insert(key, messages.len());
        if by_name.insert(m.name.clone(), messages.len()).is_some() {
            return Err(invalid(
                line,
                format!("message name {} defined twice", m.name),
            ));
        }
        let send_type = match look.resolved_message_attribute(m.id, "GenMsgSendType") {
            None => None,
            Some(v) => Some(enum_label(&look, "GenMsgSendType", v).map_err(|why| {
                let l = lines
                    .message_attributes
                    .get(&("GenMsgSendType".to_string(), raw_id))
                    .or(lines.defaults.get("GenMsgSendType"))
                    .copied()
                    .unwrap_or(line);
                invalid(l, format!("message {}: {why}", m.name))
            })?),
        };
        let (fd, brs) = frame_format(&look, m).map_err(|why| {
            let l = ["VFrameFormat", "CANFD_BRS"]
                .iter()
                .find_map(|a| lines.message_attributes.get(&(a.to_string(), raw_id)))
                .copied()
                .unwrap_or(line);
            invalid(l, why)
        })?;
        let cyclic = match &send_type {
            Some(t) => is_cyclic_send_type(t),
            None => !has_send_type,
        };
        let timing = |name: &str| {
            timing_ms(&look, &lines, m, name).map_err(|(l, why)| invalid(l.max(1), why))
        };
        let cycle_attr_s = timing("GenMsgCycleTime")?.map(|ms| ms / 1000.0);
        let timeout_attr_s = timing("GenMsgTimeoutTime")?.map(|ms| ms / 1000.0);
        let cycle_s = cycle_attr_s.filter(|_| cyclic);
        let ignored_cycle_s = cycle_attr_s.filter(|_| !cyclic);
        let timeout_s = cycle_s.map(|c| timeout_attr_s.unwrap_or(DEFAULT_TIMEOUT_CYCLES * c));
        if let (Some(c), Some(t)) = (cycle_s, timeout_s) {
            if t < c {
                // At the timeout's own BA_ line where it has one (the cycle is fine).
                let at = lines
                    .message_attributes
                    .get(&("GenMsgTimeoutTime".to_string(), raw_id))
                    .copied()
                    .filter(|_| timeout_attr_s.is_some())
                    .unwrap_or(line);
                return Err(invalid(
                    at,
                    format!(
                        "message {}: timeout {} ms is shorter than its cycle {} ms (every frame \
                         would be late)",
                        m.name,
                        t * 1000.0,
                        c * 1000.0
                    ),
                ));
            }
        }
        let e2e_data_id = match look
            .message_attribute(m.id, "E2EDataID")
            .and_then(attr_number)
        {
            Some(v) if (0.0..=65535.0).contains(&v) && v.fract() == 0.0 => Some(v as u16),
            Some(v) => {
                return Err(invalid(
                    line,
                    format!("message {}: E2EDataID {v} is not in 0..65535", m.name),
                ))
            }
            None => None,
        };
        // SG_MUL_VAL_ lines that say no more than the `m<v>` of simple multiplexing are that.
        let extended_mux = look.is_extended_mux(m.id) && !look.mul_val_is_simple(m);
        let mut signals = Vec::with_capacity(m.signals.len());
        let mut signal_names = std::collections::HashSet::new();
        for s in &m.signals {
            let sline = lines
                .signals
                .get(&(raw_id, s.name.clone()))
                .copied()
                .unwrap_or(0);
            let bad = |message: String| {
                invalid(sline, format!("signal {}.{}: {message}", m.name, s.name))
            };
            if !signal_names.insert(s.name.as_str()) {
                let again = lines
                    .repeated_signals
                    .get(&(raw_id, s.name.clone()))
                    .copied()
                    .unwrap_or(sline);
                return Err(invalid(
                    again,
                    format!("signal {}.{}: defined twice in the message", m.name, s.name),
                ));
            }
            if s.size == 0 || s.size > 64 {
                return Err(bad(format!("size {} bits is not in 1..64", s.size)));
            }
            if !s.factor.is_finite() || s.factor == 0.0 || !s.offset.is_finite() {
                return Err(bad(format!(
                    "factor {} / offset {} unusable",
                    s.factor, s.offset
                )));
            }
            let kind = match (look.value_type(m.id, &s.name), s.value_type) {
                (Some(can_dbc::SignalExtendedValueType::IEEEfloat32Bit), _) => ValueKind::Float32,
                (Some(can_dbc::SignalExtendedValueType::IEEEdouble64bit), _) => ValueKind::Float64,
                (_, can_dbc::ValueType::Signed) => ValueKind::Signed,
                (_, can_dbc::ValueType::Unsigned) => ValueKind::Unsigned,
            };
            if (kind == ValueKind::Float32 && s.size != 32)
                || (kind == ValueKind::Float64 && s.size != 64)
            {
                return Err(bad(format!("float signal of {} bits", s.size)));
            }
            let (min, max) = (numeric(&s.min), numeric(&s.max));
            if !(min.is_finite() && max.is_finite()) || min > max {
                return Err(bad(format!("range [{min}|{max}] unusable")));
            }
            let mux = match s.multiplexer_indicator {
                MultiplexIndicator::Plain => Mux::Plain,
                MultiplexIndicator::Multiplexor => Mux::Switch,
                MultiplexIndicator::MultiplexedSignal(v) => Mux::When(v),
                MultiplexIndicator::MultiplexorAndMultiplexedSignal(v) => Mux::When(v),
            };
            let little_endian = s.byte_order == ByteOrder::LittleEndian;
            let bits = codec::bit_positions(s.start_bit, s.size, little_endian, size).ok_or_else(
                || {
                    bad(format!(
                        "bits {}|{} do not fit in {} bytes",
                        s.start_bit, s.size, size
                    ))
                },
            )?;
            let e2e = match look.resolved_signal_attribute(m.id, &s.name, "E2ESignalType") {
                None => E2eRole::None,
                Some(v) => match enum_label(&look, "E2ESignalType", v).map_err(bad)?.as_str() {
                    "Counter" => E2eRole::Counter,
                    "CRC" => E2eRole::Crc,
                    _ => E2eRole::None,
                },
            };
            let values = look
                .value_descriptions(m.id, &s.name)
                .map(|v| v.iter().map(|d| (d.id, d.description.clone())).collect())
                .unwrap_or_default();
            signals.push(SignalDef {
                name: s.name.clone(),
                start_bit: s.start_bit as u32,
                size: s.size as u32,
                little_endian,
                kind,
                factor: s.factor,
                offset: s.offset,
                min,
                max,
                unit: s.unit.clone(),
                mux,
                e2e,
                values,
                line: sline,
                mux_on: None,
                bits,
                accept: SignalDef::accept_range(min, max, s.factor),
            });
        }
        check_overlaps(&m.name, &signals, extended_mux).map_err(|(l, msg)| invalid(l, msg))?;
        let switches: Vec<usize> = (0..signals.len())
            .filter(|&i| signals[i].mux == Mux::Switch)
            .collect();
        if switches.len() > 1 && !extended_mux {
            return Err(invalid(
                line,
                format!(
                    "message {}: {} multiplexor switches",
                    m.name,
                    switches.len()
                ),
            ));
        }
        if extended_mux {
            mux_links(&look, m, &mut signals).map_err(|(l, why)| invalid(l.max(line), why))?;
        } else {
            // A multiplexed signal no switch value can select would never be decoded or sent.
            let top = switches.first().map(|&i| &signals[i]);
            for s in &signals {
                let Mux::When(v) = s.mux else { continue };
                let why = match top {
                    None => "the message has no multiplexor (M)".to_string(),
                    Some(t) if t.size < 64 && v >> t.size != 0 => {
                        format!("its multiplexor {} has {} bits", t.name, t.size)
                    }
                    _ => continue,
                };
                return Err(invalid(
                    s.line.max(line),
                    format!(
                        "signal {}.{}: multiplexed (m{v}), but {why}: it could never be present",
                        m.name, s.name
                    ),
                ));
            }
        }
        let role = |r: E2eRole| -> Result<Option<usize>, DbcError> {
            let found: Vec<usize> = (0..signals.len())
                .filter(|&i| signals[i].e2e == r)
                .collect();
            match found.as_slice() {
                [] => Ok(None),
                [i] => Ok(Some(*i)),
                _ => Err(invalid(
                    line,
                    format!("message {}: more than one {r:?} signal", m.name),
                )),
            }
        };
        let (counter, crc) = (role(E2eRole::Counter)?, role(E2eRole::Crc)?);
        if let Some(i) = counter {
            counter_shape(&signals[i]).map_err(|why| {
                let s = &signals[i];
                invalid(s.line, format!("signal {}.{}: {why}", m.name, s.name))
            })?;
        }
        if let Some(i) = crc {
            let s = &signals[i];
            let wide = matches!(s.size, 16 | 32) && checksum_shape(s, s.size).is_ok();
            let why = checksum_shape(s, 8).err();
            match why {
                // A wide CRC: a scenario's [bus.e2e] may say which (the attributes cannot).
                Some(why) if wide => unresolved_e2e.push((
                    m.name.clone(),
                    Unresolved(
                        file.to_path_buf(),
                        s.line,
                        format!(
                            "signal {}.{}: {why}: the E2E attributes mean CRC-8 SAE J1850; give \
                             this {}-bit CRC's scheme in the scenario's [bus.e2e.{}] (`crc16`, \
                             `crc32` or `autosar-p5`, config/README.md)",
                            m.name, s.name, s.size, m.name
                        ),
                    ),
                )),
                Some(why) => {
                    return Err(invalid(
                        s.line,
                        format!(
                            "signal {}.{}: {why}: the E2E attributes mean CRC-8 SAE J1850",
                            m.name, s.name
                        ),
                    ))
                }
                None => {}
            }
        }
        if (counter.is_some() || crc.is_some() || e2e_data_id.is_some())
            && !(counter.is_some() && crc.is_some() && e2e_data_id.is_some())
        {
            return Err(invalid(
                line,
                format!(
                    "message {}: E2E needs E2EDataID, a Counter and a CRC signal together",
                    m.name
                ),
            ));
        }
        messages.push(MessageDef {
            name: m.name.clone(),
            id,
            extended,
            size,
            fd,
            brs,
            transmitter: m.transmitter.clone(),
            send_type,
            cycle_s,
            timeout_s,
            e2e: match (e2e_data_id, counter) {
                (Some(data_id), Some(ci)) => e2e::E2eSpec {
                    scheme: e2e::Scheme::Crc8SaeJ1850,
                    data_id,
                    counter_bits: signals[ci].size as u8,
                    ..e2e::E2eSpec::default()
                },
                _ => e2e::E2eSpec::default(),
            },
            e2e_data_id,
            counter,
            crc,
            secoc: None,
            mux_switch: switches.first().copied(),
            extended_mux,
            signals,
            line,
            source: 0,
            ignored_cycle_s,
        });
    }
    // An attribute or value table for a message or signal the file does not have: a typo in an
    // ID or a name, and the cycle, timeout or E2E role it carries would be silently lost.
    // Sets, not scans: loading stays linear in the file (tests/dbc.rs holds it to that).
    let ids: std::collections::HashSet<u32> = dbc.messages.iter().map(|m| m.id.raw()).collect();
    let sigs: std::collections::HashSet<(u32, &str)> = dbc
        .messages
        .iter()
        .flat_map(|m| m.signals.iter().map(move |s| (m.id.raw(), s.name.as_str())))
        .collect();
    let has_msg = |id: &can_dbc::MessageId| ids.contains(&id.raw());
    let has_sig = |id: &can_dbc::MessageId, sig: &str| sigs.contains(&(id.raw(), sig));
    let line_of = |needle: &str| {
        text.lines()
            .position(|l| {
                l.split_whitespace()
                    .collect::<Vec<_>>()
                    .join(" ")
                    .starts_with(needle)
            })
            .map_or(0, |i| i + 1)
    };
    for a in &dbc.attribute_values_message {
        if !has_msg(&a.message_id) {
            let raw = a.message_id.raw();
            let line = lines
                .message_attributes
                .get(&(a.name.clone(), u64::from(raw)))
                .copied()
                .unwrap_or_else(|| line_of(&format!("BA_ \"{}\" BO_ {raw}", a.name)));
            return Err(invalid(
                line,
                format!(
                    "attribute {} for message ID {raw}: there is no such message",
                    a.name
                ),
            ));
        }
    }
    // Statements that name a signal: one for a signal the file does not have would drop what it
    // carries without a word (an attribute, a value table, a float type, multiplexing).
    // (message, signal, the statement's start before the ID, what it is, an attribute's name)
    let named = dbc
        .attribute_values_signal
        .iter()
        .map(|a| {
            (
                &a.message_id,
                a.signal_name.as_str(),
                "BA_",
                "attribute",
                Some(a.name.as_str()),
            )
        })
        .chain(dbc.value_descriptions.iter().filter_map(|v| match v {
            can_dbc::ValueDescription::Signal {
                message_id, name, ..
            } => Some((message_id, name.as_str(), "VAL_", "value table", None)),
            _ => None,
        }))
        .chain(dbc.signal_extended_value_type_list.iter().map(|t| {
            (
                &t.message_id,
                t.signal_name.as_str(),
                "SIG_VALTYPE_",
                "value type (SIG_VALTYPE_)",
                None,
            )
        }))
        .chain(dbc.extended_multiplex.iter().map(|x| {
            (
                &x.message_id,
                x.signal_name.as_str(),
                "SG_MUL_VAL_",
                "multiplexing (SG_MUL_VAL_)",
                None,
            )
        }));
    for (id, sig, stmt, what, attr) in named {
        if !has_sig(id, sig) {
            let raw = id.raw();
            let (stmt, what) = match attr {
                Some(a) => (format!("{stmt} \"{a}\" SG_"), format!("{what} {a}")),
                None => (stmt.to_string(), what.to_string()),
            };
            return Err(invalid(
                line_of(&format!("{stmt} {raw} {sig}")),
                format!("{what} for signal {sig} of message ID {raw}: there is no such signal"),
            ));
        }
    }
    // A file without messages is a valid DBC (nodes, comments, value tables); what a run needs
    // from it is checked when its roles are resolved.
    Ok(Database {
        file: file.to_path_buf(),
        files: vec![file.to_path_buf()],
        messages,
        by_key,
        by_name,
        unresolved_e2e,
    })
}

/// An E2E counter: a plain unsigned signal of 1 to 8 bits.
fn counter_shape(s: &SignalDef) -> Result<(), String> {
    let why = if !(1..=8).contains(&s.size) {
        format!("{} has {} bits", s.name, s.size)
    } else if s.kind != ValueKind::Unsigned {
        format!("{} is {}", s.name, kind_name(s.kind))
    } else if s.mux != Mux::Plain {
        format!("{} is multiplexed", s.name)
    } else {
        return Ok(());
    };
    Err(format!(
        "an E2E counter is a plain unsigned signal of 1 to 8 bits ({why})"
    ))
}

/// A signal's value type, in words.
fn kind_name(k: ValueKind) -> &'static str {
    match k {
        ValueKind::Unsigned => "unsigned",
        ValueKind::Signed => "signed",
        ValueKind::Float32 => "a 32-bit float",
        ValueKind::Float64 => "a 64-bit float",
    }
}

/// An E2E checksum: a plain unsigned byte-aligned signal of `bits` (8, 16 or 32).
fn checksum_shape(s: &SignalDef, bits: u32) -> Result<(), String> {
    let why = if s.size != bits {
        format!("{} has {} bits", s.name, s.size)
    } else if s.kind != ValueKind::Unsigned {
        format!("{} is {}", s.name, kind_name(s.kind))
    } else if s.start_bit % 8 != if s.little_endian { 0 } else { 7 } {
        format!(
            "{} starts at bit {}, not on a byte boundary ({})",
            s.name,
            s.start_bit,
            if s.little_endian {
                "Intel: bit 8k"
            } else {
                "Motorola: bit 8k+7"
            }
        )
    } else if s.mux != Mux::Plain {
        format!("{} is multiplexed", s.name)
    } else {
        return Ok(());
    };
    Err(format!(
        "an E2E checksum is a plain unsigned byte-aligned {bits}-bit signal ({why})"
    ))
}

/// `[bus.secoc.<Message>]`: authenticate a message (src/dbc/secoc.rs).
#[derive(Debug, Clone, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct SecocConfig {
    /// File of the AES-128 key: 32 hex digits, readable by its owner only.
    pub key_file: PathBuf,
    /// Data ID in the MAC.
    pub data_id: u32,
    /// The signal carrying the truncated freshness value (plain unsigned Intel, 1-32 bits).
    pub freshness: String,
    /// The signal carrying the truncated MAC (plain unsigned Intel, whole bytes, 8-64 bits).
    pub mac: String,
    /// Largest distance of a frame's freshness from the receiver's clock, ms.
    #[serde(default = "default_window_ms")]
    pub window_ms: u32,
}

fn default_window_ms() -> u32 {
    100
}

impl Database {
    /// Applies `[bus.secoc]`: loads each key and attaches the authenticator to its message.
    /// Errors as (key under `bus.secoc`, reason).
    pub fn apply_secoc(
        &mut self,
        cfg: &std::collections::BTreeMap<String, SecocConfig>,
    ) -> Result<(), (String, String)> {
        let mut ids = std::collections::HashMap::new();
        for (name, c) in cfg {
            let key = |k: &str| format!("bus.secoc.{name}.{k}");
            // The MAC covers the data ID, not the CAN ID: two messages sharing one would accept
            // each other's frames re-sent under the other ID.
            if let Some(other) = ids.insert(c.data_id, name) {
                return Err((
                    key("data_id"),
                    format!("{:#x} is also the data ID of {other}: each authenticated message needs its own", c.data_id),
                ));
            }
            let Some((mi, _)) = self.by_name(name) else {
                return Err((
                    format!("bus.secoc.{name}"),
                    format!("no message `{name}` in the DBC"),
                ));
            };
            let m = &self.messages[mi];
            let field = |sig: &str, what: &str| -> Result<(u32, u32), (String, String)> {
                let s = m
                    .signal_index(sig)
                    .map(|i| &m.signals[i])
                    .ok_or_else(|| (key(what), format!("message {name} has no signal `{sig}`")))?;
                if !s.little_endian || s.kind != ValueKind::Unsigned || s.mux != Mux::Plain {
                    return Err((
                        key(what),
                        format!("{name}.{sig} must be a plain unsigned Intel signal"),
                    ));
                }
                Ok((s.start_bit, s.size))
            };
            let (fs, fb) = field(&c.freshness, "freshness")?;
            let (ms, mb) = field(&c.mac, "mac")?;
            if m.cycle_s.is_some_and(|cy| cy < 1e-3) {
                return Err((
                    key("freshness"),
                    "the time-based freshness allows one frame per ms: the cycle is shorter".into(),
                ));
            }
            let layout = secoc::Layout {
                data_id: u16::try_from(c.data_id)
                    .map_err(|_| (key("data_id"), format!("{} is not in 0..65535", c.data_id)))?,
                freshness_start: fs,
                freshness_bits: fb,
                mac_start: ms,
                mac_bits: mb,
                zero_bytes: e2e::crc_bytes(m).map(|r| (r.start, r.len())),
                window: u64::from(c.window_ms),
            };
            layout.check(m.size).map_err(|why| {
                let k = if why.starts_with("window") {
                    "window_ms"
                } else {
                    "mac"
                };
                (key(k), format!("{name}: {why}"))
            })?;
            let k = secoc::Key::load(&c.key_file).map_err(|e| (key("key_file"), e.to_string()))?;
            self.messages[mi].secoc = Some(secoc::Authenticator::new(k, layout));
        }
        Ok(())
    }

    /// Adds the messages of another DBC (a vendor's inverter beside the bench network). An ID or
    /// a message name defined in both is an error naming both files.
    pub fn merge(&mut self, other: Database) -> Result<(), DbcError> {
        let base = self.files.len();
        for mut m in other.messages {
            m.source += base;
            let key = id_key(m.id, m.extended);
            // Named by the file and line that defined it first (of several merged files).
            let clash = |what: String, first: usize| {
                let f = &self.messages[first];
                DbcError::Invalid {
                    file: other.file.clone(),
                    line: m.line,
                    message: format!(
                        "{what} is also defined in {}:{} (message {})",
                        self.files.get(f.source).unwrap_or(&self.file).display(),
                        f.line,
                        f.name
                    ),
                }
            };
            if let Some(&first) = self.by_key.get(&key) {
                return Err(clash(format!("message {}: ID {:#x}", m.name, m.id), first));
            }
            if let Some((first, _)) = self.by_name(&m.name) {
                return Err(clash(format!("message name {}", m.name), first));
            }
            self.by_key.insert(key, self.messages.len());
            self.by_name.insert(m.name.clone(), self.messages.len());
            self.messages.push(m);
        }
        self.files.extend(other.files);
        self.unresolved_e2e.extend(other.unresolved_e2e);
        Ok(())
    }

    /// Applies `[bus.e2e]`: each named message's scheme, signals and parameters, replacing what
    /// the DBC's attributes declared. Errors as (key under `bus.e2e`, reason).
    pub fn apply_e2e(
        &mut self,
        cfg: &std::collections::BTreeMap<String, e2e::E2eConfig>,
    ) -> Result<(), (String, String)> {
        use e2e::Scheme;
        for (name, c) in cfg {
            let key = |k: &str| {
                if k.is_empty() {
                    format!("bus.e2e.{name}")
                } else {
                    format!("bus.e2e.{name}.{k}")
                }
            };
            let Some((mi, _)) = self.by_name(name) else {
                return Err((key(""), format!("no message `{name}` in the DBC")));
            };
            // Its scheme given here: the attributes' wide CRC is resolved.
            self.unresolved_e2e.retain(|(n, _)| n != name);
            let m = &mut self.messages[mi];
            let find =
                |sig: &Option<String>, what: &str| -> Result<Option<usize>, (String, String)> {
                    match sig {
                        None => Ok(None),
                        Some(s) => {
                            let s = s.rsplit('.').next().unwrap_or(s);
                            m.signal_index(s).map(Some).ok_or_else(|| {
                                (key(what), format!("message {name} has no signal `{s}`"))
                            })
                        }
                    }
                };
            let counter = find(&c.counter, "counter")?;
            let crc = find(&c.checksum, "checksum")?;
            let need_counter = matches!(
                c.scheme,
                Scheme::Counter | Scheme::AutosarP1 | Scheme::AutosarP2 | Scheme::AutosarP5
            );
            if need_counter && counter.is_none() {
                return Err((
                    key("counter"),
                    format!("scheme `{}` needs a counter signal", c.scheme.name()),
                ));
            }
            if c.scheme.has_checksum() && crc.is_none() {
                return Err((
                    key("checksum"),
                    format!("scheme `{}` needs a checksum signal", c.scheme.name()),
                ));
            }
            if !c.scheme.has_checksum() && crc.is_some() {
                return Err((
                    key("checksum"),
                    format!("scheme `{}` has no checksum", c.scheme.name()),
                ));
            }
            if c.scheme == Scheme::None && counter.is_some() {
                return Err((key("counter"), "scheme `none` has no counter".into()));
            }
            if let Some(i) = counter {
                counter_shape(&m.signals[i]).map_err(|w| (key("counter"), w))?;
                if c.scheme == Scheme::AutosarP1 && m.signals[i].size != 4 {
                    return Err((key("counter"), "profile 1's counter is 4 bits".into()));
                }
                // Profile 2 counts 0..15, one data ID per value: a wider counter would run past
                // its list.
                if c.scheme == Scheme::AutosarP2 && m.signals[i].size != 4 {
                    return Err((
                        key("counter"),
                        "profile 2's counter is 4 bits (0..15, one data_id_list entry each)".into(),
                    ));
                }
                if c.scheme == Scheme::AutosarP5 && m.signals[i].size != 8 {
                    return Err((key("counter"), "profile 5's counter is 8 bits".into()));
                }
            }
            if let Some(i) = crc {
                let bits = c.scheme.checksum_bits();
                let wider = m.signals[i].size > bits;
                checksum_shape(&m.signals[i], bits).map_err(|w| {
                    let hint = match bits {
                        8 if wider => {
                            " (a 16- or 32-bit CRC is scheme `crc16`, `crc32` or `autosar-p5`)"
                        }
                        _ => "",
                    };
                    (
                        key("checksum"),
                        format!("scheme `{}`: {w}{hint}", c.scheme.name()),
                    )
                })?;
                let s = &m.signals[i];
                // Profile 5 writes its CRC low byte first, whatever else the DBC's signals do.
                if c.scheme == Scheme::AutosarP5 && !s.little_endian {
                    return Err((
                        key("checksum"),
                        format!(
                            "{} is a Motorola (big-endian) signal; profile 5's CRC is sent low \
                             byte first: an Intel signal (`@1`). A vendor's own big-endian CRC-16 \
                             is scheme `crc16` (poly 0x1021, init 0xFFFF, data_id_at = \"end\")",
                            s.name
                        ),
                    ));
                }
                if (s.start_bit / 8) as usize + (s.size as usize) / 8 > m.size {
                    return Err((
                        key("checksum"),
                        format!("{} runs past the end of the {}-byte frame", s.name, m.size),
                    ));
                }
            }
            if counter.is_some() && counter == crc {
                return Err((
                    key("checksum"),
                    "the counter and the checksum are one signal".into(),
                ));
            }
            let needs_id = matches!(c.scheme, Scheme::AutosarP1 | Scheme::AutosarP5);
            if needs_id && c.data_id.is_none() {
                return Err((
                    key("data_id"),
                    format!("scheme `{}` needs a data_id", c.scheme.name()),
                ));
            }
            let (crc8, sum, wide) = checksum_models(c).map_err(|(k, w)| (key(k), w))?;
            let mut list = [0u8; 16];
            match (&c.data_id_list, c.scheme) {
                (Some(l), Scheme::AutosarP2) if l.len() == 16 => list.copy_from_slice(l),
                (_, Scheme::AutosarP2) => {
                    return Err((
                        key("data_id_list"),
                        "profile 2 needs a data_id_list of 16 bytes, one per counter value".into(),
                    ))
                }
                // Given with another scheme: refused by checksum_models.
                _ => {}
            }
            if let Some([a, b]) = c.bytes {
                if a >= b || b > m.size {
                    return Err((
                        key("bytes"),
                        format!(
                            "[{a}, {b}) is not a byte range inside the {}-byte frame",
                            m.size
                        ),
                    ));
                }
                // A wide checksum half inside the covered bytes would cover part of itself.
                if let Some(i) = crc {
                    let s = &m.signals[i];
                    let (c0, c1) = (
                        (s.start_bit / 8) as usize,
                        (s.start_bit / 8 + s.size / 8) as usize,
                    );
                    if c0 < b && a < c1 && !(a <= c0 && c1 <= b) {
                        return Err((
                            key("bytes"),
                            format!(
                                "[{a}, {b}) covers part of the checksum {} (bytes {c0}..{c1}): all of it or none",
                                s.name
                            ),
                        ));
                    }
                }
            }
            if let Some(d) = c.max_delta {
                if d == 0 {
                    return Err((key("max_delta"), "must be at least 1".into()));
                }
                // A tolerated jump as large as the counter's round leaves no jump to detect.
                if let Some(i) = counter {
                    let modulus = match c.scheme {
                        Scheme::AutosarP1 => 15,
                        _ => 1u32 << m.signals[i].size.clamp(1, 8),
                    };
                    if u32::from(d) + 2 > modulus {
                        return Err((
                            key("max_delta"),
                            format!(
                                "{d} on a counter of {modulus} values would accept every advance \
                                 but a repeat: at most {} (2 tolerates one lost frame)",
                                modulus.saturating_sub(2).max(1)
                            ),
                        ));
                    }
                }
            }
            let nibble_bit = (c.scheme == Scheme::AutosarP1
                && c.data_id_mode == Some(e2e::DataIdMode::Nibble))
            .then(|| c.data_id_nibble_bit.unwrap_or(12));
            let nibble_signal = match nibble_bit {
                // The nibble carries bits 8..11 of the data ID: bits 12..15 go nowhere.
                Some(_) if c.data_id.is_some_and(|id| id > 0x0FFF) => {
                    return Err((
                        key("data_id"),
                        format!(
                            "{:#06x}: data_id_mode \"nibble\" sends the low byte and one nibble \
                             of the high byte, a 12-bit data ID (at most 0x0FFF)",
                            c.data_id.unwrap_or(0)
                        ),
                    ));
                }
                Some(bit) => nibble_place(m, bit, &[counter, crc])
                    .map_err(|w| (key("data_id_nibble_bit"), w))?,
                None => None,
            };
            // The signals the scheme uses are not data: no role may bind them.
            for s in &mut m.signals {
                if s.e2e != E2eRole::None {
                    s.e2e = E2eRole::None;
                }
            }
            if let Some(i) = counter {
                m.signals[i].e2e = E2eRole::Counter;
            }
            if let Some(i) = crc {
                m.signals[i].e2e = E2eRole::Crc;
            }
            if let Some(i) = nibble_signal {
                m.signals[i].e2e = E2eRole::DataIdNibble;
            }
            m.counter = counter;
            m.crc = crc;
            m.e2e = e2e::E2eSpec {
                scheme: c.scheme,
                data_id: c.data_id.unwrap_or(0),
                data_id_mode: c.data_id_mode.unwrap_or_default(),
                data_id_list: list,
                xor_init: c.init.unwrap_or(0) as u8,
                covered: c.bytes.map(|[a, b]| (a, b)),
                max_delta: c.max_delta,
                counter_bits: counter.map_or(4, |i| m.signals[i].size as u8),
                crc8,
                sum,
                crc: wide,
                nibble_bit,
            };
        }
        Ok(())
    }
}

/// Where profile 1's nibble mode may put the data ID's nibble in message `m`: 4 bits on a
/// nibble boundary inside the frame, none of them another signal's but for a 4-bit signal
/// exactly there (a DBC that names the nibble: returned), none of them the scheme's `e2e`
/// signals; the reason if not.
fn nibble_place(m: &MessageDef, bit: u32, e2e: &[Option<usize>]) -> Result<Option<usize>, String> {
    if bit % 4 != 0 || bit + 4 > 8 * m.size as u32 {
        return Err(format!(
            "bit {bit}: the nibble's 4 bits start on a multiple of 4 inside the {}-byte frame \
             (AUTOSAR's default is 12: byte 1's high nibble)",
            m.size
        ));
    }
    let (byte, lo) = ((bit / 8) as u16, (bit % 8) as u8);
    let mine = |&(b, k): &(u16, u8)| b == byte && (lo..lo + 4).contains(&k);
    let mut named = None;
    for (i, s) in m.signals.iter().enumerate() {
        let shared = s.bits.iter().filter(|p| mine(p)).count();
        if shared > 0 && e2e.contains(&Some(i)) {
            return Err(format!(
                "bits {bit}..{} hold {}, this message's E2E counter or checksum: the data ID's \
                 nibble needs bits of its own",
                bit + 3,
                s.name
            ));
        }
        if shared > 0 && !(shared == 4 && s.bits.len() == 4) {
            return Err(format!(
                "bits {bit}..{} hold signal {}'s: the data ID's nibble needs them to itself (or \
                 a 4-bit signal exactly there)",
                bit + 3,
                s.name
            ));
        }
        if shared == 4 {
            named = Some(i);
        }
    }
    Ok(named)
}

/// The parameters of schemes `crc8`, `crc16`, `crc32` and `sum` from a `[bus.e2e.<Message>]`
/// table; a key of any scheme given with one that does not use it (it would be ignored
/// silently) is an error (key, reason), as is a CRC without a polynomial, with one lacking its
/// x^0 term (an even value: no published CRC has one, and it would leave the last bit
/// unchecked), or a value wider than the scheme's register.
fn checksum_models(
    c: &e2e::E2eConfig,
) -> Result<(e2e::Crc8Model, e2e::ByteSum, e2e::CrcModel), (&'static str, String)> {
    use e2e::{DataIdBytes, Scheme};
    let (crc8, sum) = (c.scheme == Scheme::Crc8, c.scheme == Scheme::Sum);
    let wide = matches!(c.scheme, Scheme::Crc16 | Scheme::Crc32);
    let model = crc8 || wide;
    let named_crc = matches!(c.scheme, Scheme::Crc8SaeJ1850 | Scheme::Crc8Autosar);
    let p1 = c.scheme == Scheme::AutosarP1;
    let p5 = c.scheme == Scheme::AutosarP5;
    for (k, given, takes, who) in [
        (
            "init",
            c.init.is_some(),
            model || sum || c.scheme == Scheme::Xor,
            "`xor`, `crc8`, `crc16`, `crc32` and `sum` (the named CRCs and profiles start where \
             their standard says; another start value is scheme `crc8`, `crc16` or `crc32` \
             with its `poly`)",
        ),
        (
            "data_id",
            c.data_id.is_some(),
            model || sum || named_crc || p1 || p5,
            "the CRC schemes, profiles 1 and 5 and `sum` (profile 2 takes a `data_id_list`)",
        ),
        ("data_id_mode", c.data_id_mode.is_some(), p1, "`autosar-p1`"),
        (
            "data_id_nibble_bit",
            c.data_id_nibble_bit.is_some(),
            p1 && c.data_id_mode == Some(e2e::DataIdMode::Nibble),
            "`autosar-p1` with `data_id_mode = \"nibble\"`",
        ),
        (
            "data_id_list",
            c.data_id_list.is_some(),
            c.scheme == Scheme::AutosarP2,
            "`autosar-p2`",
        ),
        (
            "poly",
            c.poly.is_some(),
            model,
            "`crc8`, `crc16` and `crc32`",
        ),
        (
            "reflect",
            c.reflect.is_some(),
            model,
            "`crc8`, `crc16` and `crc32`",
        ),
        (
            "data_id_at",
            c.data_id_at.is_some(),
            model,
            "`crc8`, `crc16` and `crc32` (a sum has no order)",
        ),
        (
            "xor_out",
            c.xor_out.is_some(),
            model || sum,
            "`crc8`, `crc16`, `crc32` and `sum`",
        ),
        (
            "data_id_bytes",
            c.data_id_bytes.is_some(),
            model || sum,
            "`crc8`, `crc16`, `crc32` and `sum`",
        ),
        ("negate", c.negate.is_some(), sum, "`sum`"),
    ] {
        if given && !takes {
            return Err((
                k,
                format!(
                    "only {who} takes `{k}` (this scheme is `{}`)",
                    c.scheme.name()
                ),
            ));
        }
    }
    // Every value within the register (a byte but for crc16 and crc32).
    let width = match c.scheme {
        Scheme::Crc16 => 16,
        Scheme::Crc32 => 32,
        _ => 8,
    };
    let max = u32::MAX >> (32 - width);
    for (k, v) in [("init", c.init), ("poly", c.poly), ("xor_out", c.xor_out)] {
        if let Some(v) = v.filter(|&v| v > max) {
            return Err((
                k,
                format!(
                    "{v:#x} does not fit in the {width} bits of scheme `{}` (at most {max:#x})",
                    c.scheme.name()
                ),
            ));
        }
    }
    let data_id_bytes = c.data_id_bytes.unwrap_or(if c.data_id.is_some() {
        DataIdBytes::LowHigh
    } else {
        DataIdBytes::None
    });
    let xor_out = c.xor_out.unwrap_or(0);
    if sum {
        let s = e2e::ByteSum {
            init: c.init.unwrap_or(0) as u8,
            negate: c.negate.unwrap_or(false),
            xor_out: xor_out as u8,
            data_id_bytes,
        };
        return Ok((e2e::Crc8Model::default(), s, e2e::CrcModel::default()));
    }
    if !model {
        return Ok(Default::default());
    }
    let Some(poly) = c.poly else {
        return Err((
            "poly",
            format!(
                "scheme `{}` needs its polynomial, without the x^{width} term and MSB first as \
                 the reveng catalogue writes it (e.g. 0x1D for CRC-8/SAE-J1850, 0x1021 for \
                 CRC-16/CCITT-FALSE, 0x04C11DB7 for CRC-32)",
                c.scheme.name()
            ),
        ));
    };
    if poly & 1 == 0 {
        return Err((
            "poly",
            format!(
                "{poly:#04x} has no x^0 term (an even value); a CRC's polynomial is odd, e.g. \
                 0x1D, 0x2F, 0x07, 0x1021, 0x8005 (a reversed polynomial? give the normal one and \
                 reflect = true)"
            ),
        ));
    }
    if c.data_id_at.is_some() && data_id_bytes == DataIdBytes::None {
        return Err((
            "data_id_at",
            "no data ID is fed (no `data_id`, or `data_id_bytes = \"none\"`): nothing to place"
                .into(),
        ));
    }
    let (init, reflect, data_id_at) = (
        c.init.unwrap_or(0),
        c.reflect.unwrap_or(false),
        c.data_id_at.unwrap_or_default(),
    );
    if wide {
        let m = e2e::CrcModel {
            width: width as u8,
            poly,
            init,
            xor_out,
            reflect,
            data_id_bytes,
            data_id_at,
        };
        return Ok((e2e::Crc8Model::default(), e2e::ByteSum::default(), m));
    }
    let m = e2e::Crc8Model {
        poly: poly as u8,
        init: init as u8,
        xor_out: xor_out as u8,
        reflect,
        data_id_bytes,
        data_id_at,
    };
    Ok((m, e2e::ByteSum::default(), e2e::CrcModel::default()))
}

/// Extended multiplexing: links each multiplexed signal of `m` to its switch and the switch's
/// values for which it is present, from the message's `SG_MUL_VAL_` lines (a signal without
/// one: its `m<v>` under the message's one top-level switch). A line naming no switch of the
/// message, a signal with no switch to depend on, or a cycle of switches is an error
/// (line, reason).
fn mux_links(
    look: &Lookups,
    m: &can_dbc::Message,
    signals: &mut [SignalDef],
) -> Result<(), (usize, String)> {
    use can_dbc::MultiplexIndicator as I;
    let is_switch = |s: &can_dbc::Signal| {
        matches!(
            s.multiplexer_indicator,
            I::Multiplexor | I::MultiplexorAndMultiplexedSignal(_)
        )
    };
    // A switch of its own SG_MUL_VAL_ line is cascaded (cantools writes such a one `M`).
    let top: Vec<usize> = (0..m.signals.len())
        .filter(|&i| {
            m.signals[i].multiplexer_indicator == I::Multiplexor
                && look.mul_val(m.id, &m.signals[i].name).is_none()
        })
        .collect();
    for (i, s) in m.signals.iter().enumerate() {
        let line = signals[i].line;
        let v = match (s.multiplexer_indicator, look.mul_val(m.id, &s.name)) {
            (I::MultiplexedSignal(v) | I::MultiplexorAndMultiplexedSignal(v), _) => v,
            (_, Some(_)) => 0,
            _ => continue,
        };
        if signals[i].mux == Mux::Plain {
            return Err((
                line,
                format!(
                    "signal {}.{}: an SG_MUL_VAL_ line for a signal that is not multiplexed",
                    m.name, s.name
                ),
            ));
        }
        let on = match look.mul_val(m.id, &s.name) {
            Some(x) => {
                let p = m
                    .signals
                    .iter()
                    .position(|t| t.name == x.multiplexor_signal_name && is_switch(t))
                    .ok_or_else(|| {
                        (
                            line,
                            format!(
                                "signal {}.{}: SG_MUL_VAL_ names {} as its multiplexor, which is no \
                                 multiplexor (M) of the message",
                                m.name, s.name, x.multiplexor_signal_name
                            ),
                        )
                    })?;
                let ranges: Vec<(u64, u64)> = x
                    .mappings
                    .iter()
                    .map(|r| (r.min_value, r.max_value))
                    .collect();
                if ranges.is_empty() || ranges.iter().any(|&(a, b)| a > b) {
                    return Err((
                        line,
                        format!(
                            "signal {}.{}: SG_MUL_VAL_ ranges {ranges:?} are not low-high pairs",
                            m.name, s.name
                        ),
                    ));
                }
                (p, ranges)
            }
            None => match top.as_slice() {
                [p] => (*p, vec![(v, v)]),
                _ => {
                    return Err((
                        line,
                        format!(
                        "signal {}.{}: multiplexed (m{v}), but no SG_MUL_VAL_ line says which of \
                             the message's {} multiplexors it depends on",
                        m.name,
                        s.name,
                        top.len()
                    ),
                    ))
                }
            },
        };
        if on.0 == i {
            return Err((
                line,
                format!("signal {}.{}: multiplexed by itself", m.name, s.name),
            ));
        }
        signals[i].mux_on = Some(on);
    }
    // Every chain of switches ends at a top-level one.
    for i in 0..signals.len() {
        let (mut at, mut steps) = (i, 0);
        while let Some((p, _)) = &signals[at].mux_on {
            at = *p;
            steps += 1;
            if steps > signals.len() {
                return Err((
                    signals[i].line,
                    format!(
                        "signal {}.{}: its multiplexors depend on each other in a cycle",
                        m.name, signals[i].name
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Overlap check: plain signals and the switch must be disjoint; a multiplexed signal must be
/// disjoint from those and from the others of its multiplexor value. Pairwise on 512-bit masks.
/// With extended multiplexing (`SG_MUL_VAL_`: several, cascaded multiplexors) the multiplexed
/// signals of different branches may share bits; the codec decodes such a message without its
/// multiplexed signals, so only the plain signals are checked.
fn check_overlaps(
    msg: &str,
    signals: &[SignalDef],
    extended_mux: bool,
) -> Result<(), (usize, String)> {
    if signals.len() > MAX_SIGNALS_PER_MESSAGE {
        return Err((
            signals.first().map_or(0, |s| s.line),
            format!(
                "message {msg}: {} signals (limit {MAX_SIGNALS_PER_MESSAGE})",
                signals.len()
            ),
        ));
    }
    let masks: Vec<[u64; 8]> = signals
        .iter()
        .map(|s| {
            let mut m = [0u64; 8];
            for &(byte, bit) in &s.bits {
                let k = byte as usize * 8 + bit as usize;
                m[k / 64] |= 1 << (k % 64);
            }
            m
        })
        .collect();
    let group = |s: &SignalDef| match s.mux {
        Mux::When(v) => Some(v),
        _ => None,
    };
    for i in 0..signals.len() {
        for j in 0..i {
            let (a, b) = (&signals[i], &signals[j]);
            let (ga, gb) = (group(a), group(b));
            if extended_mux && (a.mux != Mux::Plain || b.mux != Mux::Plain) {
                continue;
            }
            if ga.is_some() && gb.is_some() && ga != gb {
                continue;
            }
            if masks[i].iter().zip(&masks[j]).any(|(x, y)| x & y != 0) {
                return Err((
                    a.line,
                    format!("signal {msg}.{} overlaps {msg}.{}", a.name, b.name),
                ));
            }
        }
    }
    Ok(())
}

/// More signals than this in one message is not a real DBC.
pub const MAX_SIGNALS_PER_MESSAGE: usize = 4096;
