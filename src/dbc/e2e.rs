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
//!
//! The covered bytes are every byte of the frame but the checksum's, or the configured range.
//! The checksum is a plain unsigned byte-aligned 8-bit signal; the counter a plain unsigned signal
//! of 1 to 8 bits. A message's scheme comes from the DBC's attributes (`E2EDataID` with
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
    /// Profile 1's data ID mode.
    #[serde(default)]
    pub data_id_mode: DataIdMode,
    /// Profile 2's data ID list: 16 bytes, one per counter value.
    #[serde(default)]
    pub data_id_list: Option<Vec<u8>>,
    /// XOR: start value.
    #[serde(default)]
    pub init: u8,
    /// Covered bytes `[from, to)` (default: every byte but the checksum's).
    #[serde(default)]
    pub bytes: Option<[usize; 2]>,
    /// Largest accepted counter advance (default: `bus.monitor.max_delta_counter`).
    #[serde(default)]
    pub max_delta: Option<u8>,
}

/// Byte index of a message's checksum signal (byte-aligned by validation).
pub fn crc_byte(m: &MessageDef) -> Option<usize> {
    m.crc.map(|i| (m.signals[i].start_bit / 8) as usize)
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
pub fn checksum(m: &MessageDef, payload: &[u8]) -> Option<u8> {
    let e = &m.e2e;
    if !e.scheme.has_checksum() {
        return None;
    }
    let cb = crc_byte(m)?;
    let n = m.size.min(payload.len());
    let (from, to) = e.covered.unwrap_or((0, n));
    let (from, to) = (from.min(n), to.min(n));
    // The covered bytes without the checksum byte, in two slices.
    let (a, b) = if (from..to).contains(&cb) {
        (&payload[from..cb], &payload[cb + 1..to])
    } else {
        (&payload[from..to], &payload[to..to])
    };
    let id = e.data_id.to_le_bytes();
    Some(match e.scheme {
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
        Scheme::None | Scheme::Counter => return None,
    })
}

/// Fills the counter (taken modulo the scheme's) and the checksum of an encoded frame in place.
pub fn protect(m: &MessageDef, payload: &mut [u8], counter: u8) {
    write_counter(m, payload, counter);
    if let (Some(cb), Some(c)) = (crc_byte(m), checksum(m, payload)) {
        payload[cb] = c;
    }
}

/// Writes the counter (modulo its modulus) into a frame of `m`, if it has one.
pub fn write_counter(m: &MessageDef, payload: &mut [u8], counter: u8) {
    if let Some(ci) = m.counter {
        let c = u16::from(counter) % counter_modulus(m);
        super::codec::insert_raw(&m.signals[ci], u64::from(c), payload, m.size);
    }
}

/// Checks the checksum of a received frame (true for a message without one).
pub fn crc_ok(m: &MessageDef, payload: &[u8]) -> bool {
    if payload.len() < m.size {
        return !m.e2e.scheme.has_checksum();
    }
    match (checksum(m, payload), crc_byte(m)) {
        (Some(c), Some(cb)) => c == payload[cb],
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
