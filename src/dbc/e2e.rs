//! End-to-end protection of a message: an alive counter and a checksum, by scheme.
//!
//! | scheme | checksum | counter |
//! |---|---|---|
//! | `none` | — | — |
//! | `counter` | — | the counter signal, modulo 2^width |
//! | `xor` | `init` XOR every covered byte | optional |
//! | `crc8-sae-j1850` (the bench DBC's default) | CRC-8 SAE J1850 (poly 0x1D, init 0xFF, final XOR 0xFF) over the data ID (low, high byte) and the covered bytes | modulo 2^width |
//! | `crc8-autosar` | CRC-8/AUTOSAR "H2F" (poly 0x2F, init 0xFF, final XOR 0xFF), same layout | modulo 2^width |
//! | `autosar-p1` | AUTOSAR E2E profile 1: CRC-8 SAE J1850 chained over the data ID (mode `both`, `low`, `alt` or `nibble`) and the data, i.e. register start 0x00, no final XOR | 0..14 (4 bits; 15 is invalid) |
//! | `autosar-p2` | AUTOSAR E2E profile 2: CRC-8/AUTOSAR over the covered bytes, then `data_id_list[counter]` | 0..15 |
//! | `sum` | `init` + the data ID's bytes + the covered bytes, modulo 256 ([`ByteSum`]); negated (two's complement) if `negate`; XOR `xor_out` | modulo 2^width |
//! | `crc8` | any CRC-8 of the Rocksoft model ([`Crc8Model`]: `poly`, `init`, `xor_out`, `reflect`, as the reveng catalogue gives them) over the data ID's bytes (none, low-high, high-low, low; before or after the data) and the covered bytes | modulo 2^width |
//! | `crc16`, `crc32` | any CRC-16 or CRC-32 of the Rocksoft model ([`CrcModel`]), same parameters and layout as `crc8` | modulo 2^width |
//! | `autosar-p5` | AUTOSAR E2E profile 5: CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final XOR) over the covered bytes, then the data ID (low byte, high byte) | 0..255 (8 bits) |
//!
//! The covered bytes are every byte of the frame but the checksum's, or the configured range.
//! The checksum is a plain unsigned byte-aligned signal of the scheme's width (8 bits; 16 for
//! `crc16` and `autosar-p5`; 32 for `crc32`), written in its own byte order (profile 5's CRC is
//! an Intel signal: low byte first); the counter a plain unsigned signal of 1 to 8 bits. A message's scheme comes from the DBC's attributes (`E2EDataID` with
//! `E2ESignalType` = `Counter`/`CRC`: `crc8-sae-j1850`) unless the scenario configures one
//! (`[bus.e2e.<Message>]`, [`E2eConfig`]).
//!
//! E2E detects loss, repetition, delay, insertion, corruption and masquerade by accident; it is no
//! defence against an attacker who knows the scheme (that would be SecOC's truncated CMAC).

use serde::{Deserialize, Serialize};

use super::MessageDef;

/// A CRC-8 lookup table for a polynomial.
const fn table(poly: u8) -> [u8; 256] {
    let mut t = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u8;
        let mut k = 0;
        while k < 8 {
            c = if c & 0x80 != 0 {
                (c << 1) ^ poly
            } else {
                c << 1
            };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
}

pub(super) const J1850: [u8; 256] = table(0x1D);
pub(super) const H2F: [u8; 256] = table(0x2F);

#[inline]
pub(super) fn run(t: &[u8; 256], mut crc: u8, bytes: &[u8]) -> u8 {
    for &b in bytes {
        crc = t[(crc ^ b) as usize];
    }
    crc
}

/// Feeds bytes into a running CRC-8 SAE J1850 register (no final XOR).
#[inline]
pub fn crc8_update(crc: u8, bytes: &[u8]) -> u8 {
    run(&J1850, crc, bytes)
}

/// CRC-8 SAE J1850 of a byte string: init 0xFF, final XOR 0xFF.
pub fn crc8_sae_j1850(bytes: &[u8]) -> u8 {
    run(&J1850, 0xFF, bytes) ^ 0xFF
}

/// CRC-8/AUTOSAR (CRC8H2F) of a byte string: poly 0x2F, init 0xFF, final XOR 0xFF.
pub fn crc8_autosar(bytes: &[u8]) -> u8 {
    run(&H2F, 0xFF, bytes) ^ 0xFF
}

/// The scheme of a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Scheme {
    /// Unprotected.
    #[default]
    None,
    /// A counter only.
    Counter,
    /// XOR of the covered bytes.
    Xor,
    /// CRC-8 SAE J1850 over data ID and data (the bench DBC's).
    Crc8SaeJ1850,
    /// CRC-8/AUTOSAR (0x2F) over data ID and data.
    Crc8Autosar,
    /// AUTOSAR E2E profile 1.
    AutosarP1,
    /// AUTOSAR E2E profile 2.
    AutosarP2,
    /// A CRC-8 of the Rocksoft model by its parameters ([`Crc8Model`]).
    Crc8,
    /// An 8-bit sum of the bytes ([`ByteSum`]).
    Sum,
    /// A CRC-16 of the Rocksoft model by its parameters ([`CrcModel`]).
    Crc16,
    /// A CRC-32 of the Rocksoft model by its parameters ([`CrcModel`]).
    Crc32,
    /// AUTOSAR E2E profile 5 (CRC-16/CCITT-FALSE, data ID after the data, 8-bit counter).
    AutosarP5,
}

impl Scheme {
    /// Its name in files.
    pub fn name(self) -> &'static str {
        match self {
            Scheme::None => "none",
            Scheme::Counter => "counter",
            Scheme::Xor => "xor",
            Scheme::Crc8SaeJ1850 => "crc8-sae-j1850",
            Scheme::Crc8Autosar => "crc8-autosar",
            Scheme::AutosarP1 => "autosar-p1",
            Scheme::AutosarP2 => "autosar-p2",
            Scheme::Crc8 => "crc8",
            Scheme::Sum => "sum",
            Scheme::Crc16 => "crc16",
            Scheme::Crc32 => "crc32",
            Scheme::AutosarP5 => "autosar-p5",
        }
    }
    /// The width of its checksum signal, bits (0 without a checksum).
    pub fn checksum_bits(self) -> u32 {
        match self {
            Scheme::None | Scheme::Counter => 0,
            Scheme::Crc16 | Scheme::AutosarP5 => 16,
            Scheme::Crc32 => 32,
            _ => 8,
        }
    }
    /// Whether it has a checksum.
    pub fn has_checksum(self) -> bool {
        !matches!(self, Scheme::None | Scheme::Counter)
    }
}

/// How profile 1 puts the data ID into the CRC.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DataIdMode {
    /// Low byte, then high byte.
    #[default]
    Both,
    /// Low byte only.
    Low,
    /// Low byte for even counters, high byte for odd.
    Alt,
    /// Low byte, then 0x00; the high byte's low nibble travels in the frame (the nibble signal).
    Nibble,
}

/// Which bytes of the data ID a `crc8` feeds into its register, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DataIdBytes {
    /// No data ID.
    #[default]
    None,
    /// Low byte, then high byte (as `crc8-sae-j1850` and `crc8-autosar` do).
    LowHigh,
    /// High byte, then low byte.
    HighLow,
    /// The low byte only.
    Low,
}

impl DataIdBytes {
    /// The bytes of `data_id` fed, in order (buffer, count).
    pub fn of(self, data_id: u16) -> ([u8; 2], usize) {
        let [lo, hi] = data_id.to_le_bytes();
        match self {
            DataIdBytes::None => ([0, 0], 0),
            DataIdBytes::LowHigh => ([lo, hi], 2),
            DataIdBytes::HighLow => ([hi, lo], 2),
            DataIdBytes::Low => ([lo, 0], 1),
        }
    }
}

/// Where a `crc8` feeds the data ID: before the data or after it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DataIdAt {
    /// Before the covered bytes.
    #[default]
    Start,
    /// After them (as profile 2 appends its data ID).
    End,
}

/// A CRC-8 by the parameters of the Rocksoft model (Williams, "A painless guide to CRC error
/// detection algorithms"), as the reveng catalogue lists every published CRC: the register
/// starts at `init`, each byte is reflected first when `reflect` (refin), the register is
/// reflected at the end when `reflect` (refout; the two are equal for every CRC-8 of the
/// catalogue), then XORed with `xor_out`. E.g. CRC-8/SAE-J1850 is (0x1D, 0xFF, 0xFF, false),
/// CRC-8/ROHC (0x07, 0xFF, 0x00, true).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Crc8Model {
    /// The generator polynomial without its x^8 term (MSB first, as the catalogue writes it).
    pub poly: u8,
    /// The register's start value.
    pub init: u8,
    /// XORed into the result.
    pub xor_out: u8,
    /// Input bytes and result reflected.
    pub reflect: bool,
    /// The data ID's bytes fed, in order.
    pub data_id_bytes: DataIdBytes,
    /// Before or after the data.
    pub data_id_at: DataIdAt,
}

impl Crc8Model {
    /// The same CRC as a [`CrcModel`] of width 8 (whose bitwise register does the work).
    fn model(&self) -> CrcModel {
        CrcModel {
            width: 8,
            poly: u32::from(self.poly),
            init: u32::from(self.init),
            xor_out: u32::from(self.xor_out),
            reflect: self.reflect,
            data_id_bytes: self.data_id_bytes,
            data_id_at: self.data_id_at,
        }
    }

    /// The CRC of a byte string alone (no data ID): the catalogue's `check` over
    /// `b"123456789"`.
    pub fn crc(&self, bytes: &[u8]) -> u8 {
        self.model().crc(bytes) as u8
    }

    /// The lookup table of its register update: `reg = t[reg ^ byte]`, in the reflected
    /// register's domain when `reflect` (start `init.reverse_bits()`, no reflection at the
    /// end), the plain one otherwise.
    pub(super) fn table(&self) -> [u8; 256] {
        if !self.reflect {
            return table(self.poly);
        }
        let rpoly = self.poly.reverse_bits();
        let mut t = [0u8; 256];
        for (i, e) in t.iter_mut().enumerate() {
            let mut c = i as u8;
            for _ in 0..8 {
                c = if c & 1 != 0 { (c >> 1) ^ rpoly } else { c >> 1 };
            }
            *e = c;
        }
        t
    }
}

/// A CRC of 8, 16 or 32 bits by the parameters of the Rocksoft model (schemes `crc16`,
/// `crc32`, and profile 5's CRC-16/CCITT-FALSE): as [`Crc8Model`], the register `width` bits
/// wide, each byte fed into its top 8 bits (MSB first), reflected first when `reflect` (refin),
/// the register reflected at the end when `reflect` (refout; the two are equal for every CRC-16
/// and CRC-32 of the reveng catalogue), then XORed with `xor_out`. E.g. CRC-16/CCITT-FALSE
/// (AUTOSAR's `Crc_CalculateCRC16`) is (16, 0x1021, 0xFFFF, 0, false), CRC-16/ARC (16, 0x8005,
/// 0, 0, true), CRC-32/AUTOSAR (32, 0xF4ACFB13, 0xFFFFFFFF, 0xFFFFFFFF, true). Bitwise: a
/// vendor's message or two at their cycle, not the bench's hot path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct CrcModel {
    /// Register width: 8, 16 or 32.
    pub width: u8,
    /// The generator polynomial without its x^width term (MSB first, as the catalogue writes
    /// it).
    pub poly: u32,
    /// The register's start value.
    pub init: u32,
    /// XORed into the result.
    pub xor_out: u32,
    /// Input bytes and result reflected.
    pub reflect: bool,
    /// The data ID's bytes fed, in order.
    pub data_id_bytes: DataIdBytes,
    /// Before or after the data.
    pub data_id_at: DataIdAt,
}

impl CrcModel {
    /// AUTOSAR E2E profile 5's CRC-16/CCITT-FALSE, the data ID (low byte, high byte) after
    /// the data.
    pub const AUTOSAR_P5: CrcModel = CrcModel {
        width: 16,
        poly: 0x1021,
        init: 0xFFFF,
        xor_out: 0,
        reflect: false,
        data_id_bytes: DataIdBytes::LowHigh,
        data_id_at: DataIdAt::End,
    };

    /// The register's mask.
    #[inline]
    fn mask(&self) -> u32 {
        u32::MAX >> (32 - u32::from(self.width.clamp(8, 32)))
    }

    /// Bytes into the register (bitwise, MSB first; each byte reflected first when
    /// `reflect`).
    fn feed(&self, mut reg: u32, bytes: &[u8]) -> u32 {
        let w = u32::from(self.width.clamp(8, 32));
        let (top, mask) = (1u32 << (w - 1), self.mask());
        for &b in bytes {
            let b = if self.reflect { b.reverse_bits() } else { b };
            reg ^= u32::from(b) << (w - 8);
            for _ in 0..8 {
                reg = if reg & top != 0 {
                    (reg << 1) ^ self.poly
                } else {
                    reg << 1
                } & mask;
            }
        }
        reg
    }

    /// The register's final value as the checksum: reflected when `reflect`, then XORed.
    fn finish(&self, reg: u32) -> u32 {
        let w = u32::from(self.width.clamp(8, 32));
        (if self.reflect {
            reg.reverse_bits() >> (32 - w)
        } else {
            reg
        }) ^ self.xor_out
    }

    /// The CRC of a byte string alone (no data ID): the catalogue's `check` over
    /// `b"123456789"`.
    pub fn crc(&self, bytes: &[u8]) -> u32 {
        self.finish(self.feed(self.init, bytes))
    }

    /// The CRC over the data ID's bytes (where the model puts them) and `a` then `b`.
    fn over(&self, data_id: u16, a: &[u8], b: &[u8]) -> u32 {
        let (id, k) = self.data_id_bytes.of(data_id);
        let mut r = self.init;
        if self.data_id_at == DataIdAt::Start {
            r = self.feed(r, &id[..k]);
        }
        r = self.feed(self.feed(r, a), b);
        if self.data_id_at == DataIdAt::End {
            r = self.feed(r, &id[..k]);
        }
        self.finish(r)
    }
}

/// An 8-bit sum checksum (scheme `sum`): `init` plus the data ID's bytes plus the covered
/// bytes, modulo 256; then its two's complement if `negate` (the byte that makes the sum of all
/// zero); then XOR `xor_out` (0xFF: the one's complement). E.g. Toyota's: the CAN ID's two bytes
/// as the data ID, the length as `init`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct ByteSum {
    /// Added first.
    pub init: u8,
    /// Two's complement of the sum.
    pub negate: bool,
    /// XORed into the result.
    pub xor_out: u8,
    /// The data ID's bytes added.
    pub data_id_bytes: DataIdBytes,
}

impl ByteSum {
    fn of(&self, id: &[u8], a: &[u8], b: &[u8]) -> u8 {
        let s = id
            .iter()
            .chain(a)
            .chain(b)
            .fold(self.init, |s, &x| s.wrapping_add(x));
        (if self.negate { s.wrapping_neg() } else { s }) ^ self.xor_out
    }
}

/// A message's protection as compiled: scheme, signals, parameters. Fixed-size (read in the
/// cycle).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct E2eSpec {
    /// Scheme.
    pub scheme: Scheme,
    /// Data ID (CRC schemes, profile 1).
    pub data_id: u16,
    /// Profile 1's data ID mode.
    pub data_id_mode: DataIdMode,
    /// Profile 2's data IDs, one per counter value.
    pub data_id_list: [u8; 16],
    /// XOR start value.
    pub xor_init: u8,
    /// Covered bytes `[from, to)`; None: every byte but the checksum's.
    pub covered: Option<(usize, usize)>,
    /// Largest accepted counter advance for this message (None: the monitor's setting).
    pub max_delta: Option<u8>,
    /// Bit width of the counter signal.
    pub counter_bits: u8,
    /// Scheme `crc8`'s parameters.
    pub crc8: Crc8Model,
    /// Scheme `sum`'s parameters.
    pub sum: ByteSum,
    /// Schemes `crc16`, `crc32` and `autosar-p5`: the CRC's parameters.
    pub crc: CrcModel,
    /// Profile 1's nibble mode: the first bit of the data ID's nibble in the frame.
    pub nibble_bit: Option<u32>,
}

impl Default for E2eSpec {
    fn default() -> Self {
        E2eSpec {
            scheme: Scheme::None,
            data_id: 0,
            data_id_mode: DataIdMode::Both,
            data_id_list: [0; 16],
            xor_init: 0,
            covered: None,
            max_delta: None,
            counter_bits: 4,
            crc8: Crc8Model::default(),
            sum: ByteSum::default(),
            crc: CrcModel::default(),
            nibble_bit: None,
        }
    }
}

/// `[bus.e2e.<Message>]`: a message's protection by configuration (overrides the DBC's
/// attributes).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct E2eConfig {
    /// Scheme.
    pub scheme: Scheme,
    /// The counter signal's name in the message.
    #[serde(default)]
    pub counter: Option<String>,
    /// The checksum signal's name in the message.
    #[serde(default)]
    pub checksum: Option<String>,
    /// Data ID (CRC schemes; profile 1).
    #[serde(default)]
    pub data_id: Option<u16>,
    /// Profile 1's data ID mode (default `both`).
    #[serde(default)]
    pub data_id_mode: Option<DataIdMode>,
    /// Profile 2's data ID list: 16 bytes, one per counter value.
    #[serde(default)]
    pub data_id_list: Option<Vec<u8>>,
    /// XOR: start value; `crc8`, `crc16`, `crc32`: the register's start value; `sum`: added
    /// first (default 0). A byte but for `crc16` (16 bits) and `crc32`.
    #[serde(default)]
    pub init: Option<u32>,
    /// `crc8`, `crc16`, `crc32`: the generator polynomial without its x^width term (required).
    #[serde(default)]
    pub poly: Option<u32>,
    /// `crc8`, `crc16`, `crc32`, `sum`: XORed into the result (default 0).
    #[serde(default)]
    pub xor_out: Option<u32>,
    /// `sum`: the two's complement of the sum (default false).
    #[serde(default)]
    pub negate: Option<bool>,
    /// `crc8`, `crc16`, `crc32`: input bytes and result reflected (default false).
    #[serde(default)]
    pub reflect: Option<bool>,
    /// `crc8`, `crc16`, `crc32`, `sum`: the data ID's bytes fed (default `low-high` with a
    /// `data_id`, `none` without).
    #[serde(default)]
    pub data_id_bytes: Option<DataIdBytes>,
    /// `crc8`, `crc16`, `crc32`: the data ID before or after the data (default `start`).
    #[serde(default)]
    pub data_id_at: Option<DataIdAt>,
    /// `autosar-p1` with `data_id_mode = "nibble"`: the first of the 4 bits (Intel numbering:
    /// bit k of byte b is 8 b + k) that carry the data ID's high byte's low nibble (default 12,
    /// byte 1's high nibble: AUTOSAR's DataIDNibbleOffset).
    #[serde(default)]
    pub data_id_nibble_bit: Option<u32>,
    /// Covered bytes `[from, to)` (default: every byte but the checksum's).
    #[serde(default)]
    pub bytes: Option<[usize; 2]>,
    /// Largest accepted counter advance (default: `bus.monitor.max_delta_counter`).
    #[serde(default)]
    pub max_delta: Option<u8>,
}

/// Byte index of a message's checksum signal (byte-aligned by validation): its first byte (the
/// most significant of a Motorola one, the least of an Intel one).
pub fn crc_byte(m: &MessageDef) -> Option<usize> {
    m.crc.map(|i| (m.signals[i].start_bit / 8) as usize)
}

/// The bytes of a message's checksum signal, `first..first + n` (one for the 8-bit schemes).
pub fn crc_bytes(m: &MessageDef) -> Option<std::ops::Range<usize>> {
    m.crc.map(|i| {
        let s = &m.signals[i];
        let first = (s.start_bit / 8) as usize;
        first..first + (s.size as usize).div_ceil(8)
    })
}

/// The counter's modulus: 2^width, 15 for profile 1 (0..14).
pub fn counter_modulus(m: &MessageDef) -> u16 {
    match m.e2e.scheme {
        Scheme::AutosarP1 => 15,
        _ => 1u16 << m.e2e.counter_bits.clamp(1, 8),
    }
}

/// Counter advance from `last` to `now` modulo `modulus` (0 = repeat, 1 = next, k = k − 1
/// lost).
#[inline]
pub fn counter_delta(last: u8, now: u8, modulus: u16) -> u8 {
    ((u16::from(now) + modulus - u16::from(last) % modulus) % modulus) as u8
}

/// The checksum a frame must carry (None without a checksum). `payload` is the frame's bytes.
pub fn checksum(m: &MessageDef, payload: &[u8]) -> Option<u32> {
    let e = &m.e2e;
    if !e.scheme.has_checksum() {
        return None;
    }
    let cbs = crc_bytes(m)?;
    let n = m.size.min(payload.len());
    let (from, to) = e.covered.unwrap_or((0, n));
    let (from, to) = (from.min(n), to.min(n));
    // The covered bytes without the checksum's, in two slices (validation keeps the checksum
    // wholly inside the covered range or wholly outside it).
    let (a, b) = if (from..to).contains(&cbs.start) {
        let end = cbs.end.min(to);
        (&payload[from..cbs.start], &payload[end..to])
    } else {
        (&payload[from..to], &payload[to..to])
    };
    let id = e.data_id.to_le_bytes();
    Some(match e.scheme {
        Scheme::Crc16 | Scheme::Crc32 => return Some(e.crc.over(e.data_id, a, b)),
        Scheme::AutosarP5 => return Some(CrcModel::AUTOSAR_P5.over(e.data_id, a, b)),
        Scheme::Xor => a.iter().chain(b).fold(e.xor_init, |x, &y| x ^ y),
        Scheme::Crc8SaeJ1850 => {
            let c = run(&J1850, 0xFF, &id);
            run(&J1850, run(&J1850, c, a), b) ^ 0xFF
        }
        Scheme::Crc8Autosar => {
            let c = run(&H2F, 0xFF, &id);
            run(&H2F, run(&H2F, c, a), b) ^ 0xFF
        }
        Scheme::AutosarP1 => {
            let counter = m.counter.map_or(0, |i| {
                super::codec::extract_raw(&m.signals[i], payload, m.size) as u8
            });
            let c = match e.data_id_mode {
                DataIdMode::Both => run(&J1850, 0, &id),
                DataIdMode::Low => run(&J1850, 0, &id[..1]),
                DataIdMode::Alt if counter % 2 == 0 => run(&J1850, 0, &id[..1]),
                DataIdMode::Alt => run(&J1850, 0, &id[1..]),
                DataIdMode::Nibble => run(&J1850, 0, &[id[0], 0]),
            };
            run(&J1850, run(&J1850, c, a), b)
        }
        Scheme::AutosarP2 => {
            let counter = m.counter.map_or(0, |i| {
                super::codec::extract_raw(&m.signals[i], payload, m.size) as u8
            });
            let c = run(&H2F, run(&H2F, 0xFF, a), b);
            run(&H2F, c, &[e.data_id_list[usize::from(counter & 0x0F)]]) ^ 0xFF
        }
        Scheme::Crc8 => e.crc8.model().over(e.data_id, a, b) as u8,
        Scheme::Sum => {
            let (id, k) = e.sum.data_id_bytes.of(e.data_id);
            e.sum.of(&id[..k], a, b)
        }
        Scheme::None | Scheme::Counter => return None,
    } as u32)
}

/// Writes checksum `c` into message `m`'s checksum signal of `payload` (in its byte order).
#[inline]
pub fn write_checksum(m: &MessageDef, payload: &mut [u8], c: u32) {
    if let Some(ci) = m.crc {
        let s = &m.signals[ci];
        if s.size == 8 {
            payload[(s.start_bit / 8) as usize] = c as u8;
        } else {
            super::codec::insert_raw(s, u64::from(c), payload, m.size);
        }
    }
}

/// The checksum a frame of `m` carries (its checksum signal's raw value).
#[inline]
pub fn carried_checksum(m: &MessageDef, payload: &[u8]) -> Option<u32> {
    m.crc.map(|ci| {
        let s = &m.signals[ci];
        if s.size == 8 {
            u32::from(payload[(s.start_bit / 8) as usize])
        } else {
            super::codec::extract_raw(s, payload, m.size) as u32
        }
    })
}

/// Fills the counter (taken modulo the scheme's) and the checksum of an encoded frame in place.
pub fn protect(m: &MessageDef, payload: &mut [u8], counter: u8) {
    write_counter(m, payload, counter);
    if let Some(c) = checksum(m, payload) {
        write_checksum(m, payload, c);
    }
}

/// Writes the counter (modulo its modulus) into a frame of `m`, if it has one, and in profile
/// 1's nibble mode the data ID's nibble: the header a checksum then covers.
pub fn write_counter(m: &MessageDef, payload: &mut [u8], counter: u8) {
    if let Some(ci) = m.counter {
        let c = u16::from(counter) % counter_modulus(m);
        super::codec::insert_raw(&m.signals[ci], u64::from(c), payload, m.size);
    }
    write_nibble(m, payload);
}

/// The nibble profile 1's nibble mode sends: the data ID's high byte's low nibble.
fn id_nibble(m: &MessageDef) -> u8 {
    ((m.e2e.data_id >> 8) & 0x0F) as u8
}

/// Profile 1's nibble mode: the data ID's nibble into its 4 bits of the frame (validation puts
/// them on a nibble boundary inside the frame, clear of every other signal).
#[inline]
pub fn write_nibble(m: &MessageDef, payload: &mut [u8]) {
    if let Some(bit) = m.e2e.nibble_bit {
        let shift = bit % 8;
        if let Some(b) = payload.get_mut((bit / 8) as usize) {
            *b = (*b & !(0x0F << shift)) | (id_nibble(m) << shift);
        }
    }
}

/// Whether a frame carries its data ID's nibble (true but in profile 1's nibble mode): the CRC
/// covers the nibble, so a frame of another data ID's high nibble would pass it.
#[inline]
pub fn nibble_ok(m: &MessageDef, payload: &[u8]) -> bool {
    m.e2e.nibble_bit.is_none_or(|bit| {
        payload
            .get((bit / 8) as usize)
            .is_some_and(|b| (b >> (bit % 8)) & 0x0F == id_nibble(m))
    })
}

/// Checks the checksum of a received frame (true for a message without one).
pub fn crc_ok(m: &MessageDef, payload: &[u8]) -> bool {
    if payload.len() < m.size {
        return !m.e2e.scheme.has_checksum();
    }
    if !nibble_ok(m, payload) {
        return false;
    }
    match (checksum(m, payload), carried_checksum(m, payload)) {
        (Some(c), Some(carried)) => c == carried,
        _ => true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc8_sae_j1850_published_check_values() {
        // reveng catalogue (crc-catalog's CRC_8_SAE_J1850): check over "123456789".
        assert_eq!(crc8_sae_j1850(b"123456789"), 0x4B);
        // AUTOSAR SWS CRC Library, SWS_Crc_00052 (Crc_CalculateCRC8).
        for (data, crc) in [
            (&[0x00, 0x00, 0x00, 0x00][..], 0x59),
            (&[0xF2, 0x01, 0x83][..], 0x37),
            (&[0x0F, 0xAA, 0x00, 0x55][..], 0x79),
            (&[0x00, 0xFF, 0x55, 0x11][..], 0xB8),
            (
                &[0x33, 0x22, 0x55, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xFF][..],
                0xCB,
            ),
            (&[0x92, 0x6B, 0x55][..], 0x8C),
            (&[0xFF, 0xFF, 0xFF, 0xFF][..], 0x74),
        ] {
            assert_eq!(crc8_sae_j1850(data), crc, "{data:02X?}");
        }
    }

    #[test]
    fn crc8_autosar_published_check_values() {
        // reveng catalogue (crc-catalog's CRC_8_AUTOSAR): check over "123456789".
        assert_eq!(crc8_autosar(b"123456789"), 0xDF);
        // AUTOSAR SWS CRC Library, SWS_Crc_00053 (Crc_CalculateCRC8H2F).
        for (data, crc) in [
            (&[0x00, 0x00, 0x00, 0x00][..], 0x12),
            (&[0xF2, 0x01, 0x83][..], 0xC2),
            (&[0x0F, 0xAA, 0x00, 0x55][..], 0xC6),
            (&[0x00, 0xFF, 0x55, 0x11][..], 0x77),
            (
                &[0x33, 0x22, 0x55, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xFF][..],
                0x11,
            ),
            (&[0x92, 0x6B, 0x55][..], 0x33),
            (&[0xFF, 0xFF, 0xFF, 0xFF][..], 0x6C),
        ] {
            assert_eq!(crc8_autosar(data), crc, "{data:02X?}");
        }
    }

    fn model(poly: u8, init: u8, xor_out: u8, reflect: bool) -> Crc8Model {
        Crc8Model {
            poly,
            init,
            xor_out,
            reflect,
            ..Crc8Model::default()
        }
    }

    #[test]
    fn crc8_models_give_the_catalogue_check_values() {
        // The reveng CRC catalogue (as the crc-catalog crate carries it): every CRC-8 with its
        // check over "123456789", reflected ones among them.
        for (name, poly, init, xor_out, reflect, check) in [
            ("AUTOSAR", 0x2F, 0xFF, 0xFF, false, 0xDF),
            ("BLUETOOTH", 0xA7, 0x00, 0x00, true, 0x26),
            ("CDMA2000", 0x9B, 0xFF, 0x00, false, 0xDA),
            ("DARC", 0x39, 0x00, 0x00, true, 0x15),
            ("DVB-S2", 0xD5, 0x00, 0x00, false, 0xBC),
            ("GSM-A", 0x1D, 0x00, 0x00, false, 0x37),
            ("HITAG", 0x1D, 0xFF, 0x00, false, 0xB4),
            ("I-432-1", 0x07, 0x00, 0x55, false, 0xA1),
            ("I-CODE", 0x1D, 0xFD, 0x00, false, 0x7E),
            ("LTE", 0x9B, 0x00, 0x00, false, 0xEA),
            ("MAXIM-DOW", 0x31, 0x00, 0x00, true, 0xA1),
            ("MIFARE-MAD", 0x1D, 0xC7, 0x00, false, 0x99),
            ("NRSC-5", 0x31, 0xFF, 0x00, false, 0xF7),
            ("OPENSAFETY", 0x2F, 0x00, 0x00, false, 0x3E),
            ("ROHC", 0x07, 0xFF, 0x00, true, 0xD0),
            ("SAE-J1850", 0x1D, 0xFF, 0xFF, false, 0x4B),
            ("SMBUS", 0x07, 0x00, 0x00, false, 0xF4),
            ("TECH-3250", 0x1D, 0xFF, 0x00, true, 0x97),
            ("WCDMA", 0x9B, 0x00, 0x00, true, 0x25),
        ] {
            let m = model(poly, init, xor_out, reflect);
            assert_eq!(m.crc(b"123456789"), check, "CRC-8/{name}");
            // The table's update is the bitwise one (the compiled message's fast path).
            let t = m.table();
            let mut r = if reflect { init.reverse_bits() } else { init };
            for &b in b"123456789" {
                r = t[(r ^ b) as usize];
            }
            assert_eq!(r ^ xor_out, check, "CRC-8/{name} by its table");
        }
    }

    #[test]
    fn crc8_models_of_the_named_schemes_give_their_checksums() {
        let db =
            crate::dbc::Database::load(std::path::Path::new("tests/dbc/e2e_schemes.dbc")).unwrap();
        let base = db.messages.iter().find(|m| m.name == "J_Crc").unwrap();
        let mut m = base.clone();
        m.crc = m.signal_index("Crc");
        m.counter = m.signal_index("Cnt");
        let mut payload = [0u8; 8];
        let mut x = 0x1234_5678_9abc_def1u64;
        for (scheme, crc8, data_id_mode) in [
            (
                Scheme::Crc8SaeJ1850,
                model(0x1D, 0xFF, 0xFF, false),
                DataIdMode::Both,
            ),
            (
                Scheme::Crc8Autosar,
                model(0x2F, 0xFF, 0xFF, false),
                DataIdMode::Both,
            ),
            (
                Scheme::AutosarP1,
                model(0x1D, 0x00, 0x00, false),
                DataIdMode::Both,
            ),
        ] {
            for k in 0..200u16 {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                payload.copy_from_slice(&x.to_le_bytes());
                let data_id = k.wrapping_mul(0x9E37);
                m.e2e = E2eSpec {
                    scheme,
                    data_id,
                    data_id_mode,
                    ..E2eSpec::default()
                };
                let named = checksum(&m, &payload);
                m.e2e.scheme = Scheme::Crc8;
                m.e2e.crc8 = Crc8Model {
                    data_id_bytes: DataIdBytes::LowHigh,
                    ..crc8
                };
                assert_eq!(checksum(&m, &payload), named, "{scheme:?} {payload:02X?}");
                // The data ID after the data, and its bytes swapped: the CRC of the bytes so
                // laid out (the checksum is byte 0 of J_Crc).
                let [lo, hi] = data_id.to_le_bytes();
                let data = &payload[1..];
                m.e2e.crc8.data_id_at = DataIdAt::End;
                let end = m.e2e.crc8.crc(&[data, &[lo, hi]].concat());
                assert_eq!(checksum(&m, &payload), Some(u32::from(end)));
                m.e2e.crc8.data_id_bytes = DataIdBytes::HighLow;
                m.e2e.crc8.data_id_at = DataIdAt::Start;
                let swapped = m.e2e.crc8.crc(&[&[hi, lo], data].concat());
                assert_eq!(checksum(&m, &payload), Some(u32::from(swapped)));
                m.e2e.crc8.data_id_bytes = DataIdBytes::Low;
                assert_eq!(
                    checksum(&m, &payload),
                    Some(u32::from(m.e2e.crc8.crc(&[&[lo], data].concat())))
                );
                m.e2e.crc8.data_id_bytes = DataIdBytes::None;
                assert_eq!(
                    checksum(&m, &payload),
                    Some(u32::from(m.e2e.crc8.crc(data)))
                );
            }
        }
    }

    fn wide(width: u8, poly: u32, init: u32, xor_out: u32, reflect: bool) -> CrcModel {
        CrcModel {
            width,
            poly,
            init,
            xor_out,
            reflect,
            ..CrcModel::default()
        }
    }

    #[test]
    fn crc16_and_crc32_models_give_the_catalogue_check_values() {
        // The reveng CRC catalogue: check over "123456789".
        for (name, width, poly, init, xor_out, reflect, check) in [
            ("16/ARC", 16, 0x8005, 0, 0, true, 0xBB3D),
            (
                "16/IBM-3740 (CCITT-FALSE)",
                16,
                0x1021,
                0xFFFF,
                0,
                false,
                0x29B1,
            ),
            ("16/XMODEM", 16, 0x1021, 0, 0, false, 0x31C3),
            ("16/KERMIT", 16, 0x1021, 0, 0, true, 0x2189),
            ("16/MODBUS", 16, 0x8005, 0xFFFF, 0, true, 0x4B37),
            (
                "16/IBM-SDLC (X-25)",
                16,
                0x1021,
                0xFFFF,
                0xFFFF,
                true,
                0x906E,
            ),
            ("16/GENIBUS", 16, 0x1021, 0xFFFF, 0xFFFF, false, 0xD64E),
            ("16/USB", 16, 0x8005, 0xFFFF, 0xFFFF, true, 0xB4C8),
            ("16/UMTS", 16, 0x8005, 0, 0, false, 0xFEE8),
            ("16/DNP", 16, 0x3D65, 0, 0xFFFF, true, 0xEA82),
            ("16/PROFIBUS", 16, 0x1DCF, 0xFFFF, 0xFFFF, false, 0xA819),
            ("32/ISO-HDLC", 32, 0x04C1_1DB7, !0, !0, true, 0xCBF4_3926),
            ("32/BZIP2", 32, 0x04C1_1DB7, !0, !0, false, 0xFC89_1918),
            ("32/ISCSI", 32, 0x1EDC_6F41, !0, !0, true, 0xE306_9283),
            ("32/AUTOSAR", 32, 0xF4AC_FB13, !0, !0, true, 0x1697_D06A),
            ("32/MPEG-2", 32, 0x04C1_1DB7, !0, 0, false, 0x0376_E6E7),
            ("32/CKSUM", 32, 0x04C1_1DB7, 0, !0, false, 0x765E_7680),
            ("32/XFER", 32, 0xAF, 0, 0, false, 0xBD0B_E338),
        ] {
            let m = wide(width, poly, init, xor_out, reflect);
            assert_eq!(m.crc(b"123456789"), check, "CRC-{name}");
        }
        // Width 8 is the CRC-8 of the same parameters, as its lookup table computes it (the
        // compiled message's fast path: separate code).
        for (poly, init, xor_out, reflect) in [(0x1D, 0xFF, 0xFF, false), (0x07, 0xFF, 0, true)] {
            let w = wide(8, poly, init, xor_out, reflect).crc(b"123456789");
            let t = model(poly as u8, init as u8, xor_out as u8, reflect).table();
            let start = if reflect {
                (init as u8).reverse_bits()
            } else {
                init as u8
            };
            assert_eq!(w, u32::from(run(&t, start, b"123456789") ^ xor_out as u8));
        }
    }

    #[test]
    fn autosar_crc16_and_crc32_published_check_values() {
        // AUTOSAR SWS CRC Library: Crc_CalculateCRC16 (CCITT-FALSE, profile 5's) and
        // Crc_CalculateCRC32P4 (CRC-32/AUTOSAR), the specification's seven test vectors.
        let p5 = CrcModel {
            data_id_bytes: DataIdBytes::None,
            ..CrcModel::AUTOSAR_P5
        };
        let p4 = wide(32, 0xF4AC_FB13, !0, !0, true);
        for (data, crc16, crc32p4) in [
            (&[0x00, 0x00, 0x00, 0x00][..], 0x84C0, 0x6FB3_2240),
            (&[0xF2, 0x01, 0x83][..], 0xD374, 0x4F72_1A25),
            (&[0x0F, 0xAA, 0x00, 0x55][..], 0x2023, 0x2066_2DF8),
            (&[0x00, 0xFF, 0x55, 0x11][..], 0xB8F9, 0x9BD7_996E),
            (
                &[0x33, 0x22, 0x55, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xFF][..],
                0xF53F,
                0xA65A_343D,
            ),
            (&[0x92, 0x6B, 0x55][..], 0x0745, 0xEE68_8A78),
            (&[0xFF, 0xFF, 0xFF, 0xFF][..], 0x1D0F, 0xFFFF_FFFF),
        ] {
            assert_eq!(p5.crc(data), crc16, "{data:02X?}");
            assert_eq!(p4.crc(data), crc32p4, "{data:02X?}");
        }
    }

    /// Profile 5 as its specification lays it out: the CRC (16 bits, low byte first) at the
    /// offset, over the bytes before it, the bytes after it, then the data ID's low and high
    /// byte; CRC-16/CCITT-FALSE starting at 0xFFFF, each part continuing the last.
    #[test]
    fn profile_5_is_the_crc16_of_the_data_then_the_data_id() {
        let db =
            crate::dbc::Database::load(std::path::Path::new("tests/dbc/e2e_schemes.dbc")).unwrap();
        let mut m = db.messages.iter().find(|m| m.name == "P5").unwrap().clone();
        m.crc = m.signal_index("Crc");
        m.counter = m.signal_index("Cnt");
        m.e2e = E2eSpec {
            scheme: Scheme::AutosarP5,
            data_id: 0x1234,
            counter_bits: 8,
            ..E2eSpec::default()
        };
        let mut payload = [0x00, 0x00, 0x2A, 0x10, 0x20, 0x30, 0x40, 0x50];
        protect(&m, &mut payload, 0x2A);
        let bare = CrcModel {
            data_id_bytes: DataIdBytes::None,
            ..CrcModel::AUTOSAR_P5
        };
        let want = bare.crc(&[0x2A, 0x10, 0x20, 0x30, 0x40, 0x50, 0x34, 0x12]);
        assert_eq!(u16::from_le_bytes([payload[0], payload[1]]), want as u16);
        assert_eq!(payload[2], 0x2A, "the counter");
        assert!(crc_ok(&m, &payload));
        for bit in 0..64 {
            let mut bad = payload;
            bad[bit / 8] ^= 1 << (bit % 8);
            assert!(!crc_ok(&m, &bad), "bit {bit} flipped");
        }
        // Another data ID: another CRC.
        m.e2e.data_id = 0x1235;
        assert!(!crc_ok(&m, &payload));
    }

    #[test]
    fn byte_sums_worked_by_hand() {
        let (a, b) = (&[0x10u8, 0x20, 0xF0][..], &[0x05u8][..]);
        // 0x10 + 0x20 + 0xF0 + 0x05 = 0x125: 0x25 modulo 256.
        let plain = ByteSum::default();
        assert_eq!(plain.of(&[], a, b), 0x25);
        assert_eq!(
            ByteSum {
                init: 0x08,
                ..plain
            }
            .of(&[], a, b),
            0x2D
        );
        // The byte that makes the whole sum zero: 0x25 + 0xDB = 0x100.
        let neg = ByteSum {
            negate: true,
            ..plain
        };
        assert_eq!(neg.of(&[], a, b), 0xDB);
        assert_eq!(
            ByteSum {
                xor_out: 0xFF,
                ..plain
            }
            .of(&[], a, b),
            0xDA
        );
        // Toyota's layout: the CAN ID 0x2E4's bytes 0x02, 0xE4 and the length 5 first.
        assert_eq!(
            ByteSum { init: 5, ..plain }.of(&[0xE4, 0x02], a, b),
            (0x25u16 + 5 + 0xE4 + 0x02) as u8
        );
    }

    #[test]
    fn counters_wrap_at_their_modulus() {
        assert_eq!(counter_delta(15, 0, 16), 1);
        assert_eq!(counter_delta(3, 4, 16), 1);
        assert_eq!(counter_delta(7, 7, 16), 0);
        assert_eq!(counter_delta(14, 1, 16), 3);
        assert_eq!(counter_delta(0, 15, 16), 15);
        assert_eq!(counter_delta(14, 0, 15), 1, "profile 1: 14 -> 0");
        assert_eq!(counter_delta(255, 0, 256), 1);
        assert_eq!(counter_delta(1, 0, 2), 1);
    }
}
