//! A message compiled once for the cycle: what [`codec`] and [`e2e`] work out from a
//! [`MessageDef`] on every frame (each signal's shift, mask, sign and scaling, whether any
//! signal is multiplexed, where the checksum sits, the CRC register after the data ID), worked
//! out when a node starts, so that decoding, encoding and the E2E checksum of a frame in the
//! cycle are a few word operations per signal.
//!
//! The results are those of the general functions bit for bit: [`codec::decode`],
//! [`codec::encode_cached`], [`e2e::checksum`], [`e2e::protect`] and [`e2e::crc_ok`] (tested on every message of the shipped and test DBCs
//! under each checksum scheme, below; decoding and encoding also on the generated DBC files of
//! `tests/dbc_props.rs`). Each part falls back on its own: decoding and encoding take the
//! general function for a multiplexed or CAN FD message or one with a float signal; the
//! checksum for every scheme but the plain CRC-8s (`crc8-sae-j1850`, `crc8-autosar`, `crc8`)
//! and for a payload shorter than the message.

use super::codec::{self, Decoded, EncodeError};
use super::e2e::{self, Scheme};
use super::{MessageDef, Mux, SignalDef, ValueKind};

/// One integer signal of a classic frame.
#[derive(Debug, Clone, Copy)]
struct Packed {
    /// Shift of its bits in the little- or big-endian word of the payload.
    shift: u32,
    /// Its width's mask.
    mask: u64,
    /// Little-endian (Intel).
    le: bool,
    /// `64 − width` for a signed signal (sign extension by two shifts), none for unsigned.
    sext: Option<u32>,
    factor: f64,
    offset: f64,
    /// The accepted range with its tolerance (`SignalDef::accept`).
    lo: f64,
    hi: f64,
    /// Factor 1 and offset 0: the value is its raw count (no division).
    unit: bool,
    /// The raw counts the bits hold, as floats: `[0, 2^n − 1]` or `[−2^(n−1), 2^(n−1) − 1]`.
    raw_lo: f64,
    raw_hi: f64,
}

impl Packed {
    fn of(s: &SignalDef) -> Option<Packed> {
        let sext = match s.kind {
            ValueKind::Unsigned => None,
            ValueKind::Signed => Some(64 - s.size),
            ValueKind::Float32 | ValueKind::Float64 => return None,
        };
        let (raw_lo, raw_hi) = match sext {
            None => (0.0, codec::mask(s.size) as f64),
            Some(_) => {
                let lim = (1u64 << (s.size - 1)) as f64;
                (-lim, lim - 1.0)
            }
        };
        Some(Packed {
            shift: codec::fast_shift(s),
            mask: codec::mask(s.size),
            le: s.little_endian,
            sext,
            factor: s.factor,
            offset: s.offset,
            lo: s.accept.0,
            hi: s.accept.1,
            unit: s.factor == 1.0 && s.offset == 0.0,
            raw_lo,
            raw_hi,
        })
    }

    /// What [`codec::physical_to_raw`] gives for a value it accepts (the same arithmetic);
    /// None where it would refuse (not finite, out of range, not fitting the bits), for the
    /// general function to name the error.
    #[inline]
    fn raw_of(&self, v: f64) -> Option<u64> {
        // NaN fails both comparisons; ±∞ is outside any finite range, and with no range the
        // rounded count is outside the bits.
        if !(v >= self.lo && v <= self.hi && v.is_finite()) {
            return None;
        }
        let scaled = if self.unit {
            v + 0.0
        } else {
            (v - self.offset) / self.factor
        };
        let r = codec::round_half_away(scaled);
        if !(r >= self.raw_lo && r <= self.raw_hi) {
            return None;
        }
        Some(match self.sext {
            None => r as u64,
            Some(_) => (r as i64) as u64 & self.mask,
        })
    }

    #[inline]
    fn raw(&self, le: u64, be: u64) -> u64 {
        (if self.le { le } else { be } >> self.shift) & self.mask
    }

    /// What [`codec::raw_to_physical`] gives.
    #[inline]
    fn physical(&self, raw: u64) -> f64 {
        let v = match self.sext {
            None => raw as f64,
            Some(sh) => (((raw << sh) as i64) >> sh) as f64,
        };
        v * self.factor + self.offset
    }
}

/// A plain CRC-8 over the data ID and the covered bytes but the checksum's own (a reflected
/// `crc8` in its reflected register's domain).
#[derive(Debug, Clone)]
struct Crc {
    table: Box<[u8; 256]>,
    /// The register after what comes before the data (the data ID's leading bytes).
    after_id: u8,
    /// Bytes fed after the data (a trailing data ID), and how many.
    tail: [u8; 2],
    tail_n: usize,
    /// XORed into the register at the end.
    xor_out: u8,
    /// The checksum's byte.
    byte: usize,
    /// Covered bytes `from..to`.
    from: usize,
    to: usize,
}

/// A message compiled for the cycle (see the module docs).
#[derive(Debug, Clone)]
pub struct Layout {
    /// Every signal, when all are plain integer signals of a classic frame.
    signals: Option<Vec<Packed>>,
    crc: Option<Crc>,
    size: usize,
}

impl Layout {
    /// Compiles message `m`.
    pub fn new(m: &MessageDef) -> Layout {
        let classic = m.size <= 8;
        let plain = classic
            && m.mux_switch.is_none()
            && !m.extended_mux
            && m.signals.iter().all(|s| s.mux == Mux::Plain);
        let signals = if plain {
            m.signals.iter().map(Packed::of).collect()
        } else {
            None
        };
        // (table, register start, leading bytes, trailing bytes, final XOR)
        let id = e2e::DataIdBytes::LowHigh.of(m.e2e.data_id);
        let plan = match m.e2e.scheme {
            Scheme::Crc8SaeJ1850 => Some((Box::new(e2e::J1850), 0xFF, id, ([0, 0], 0), 0xFF)),
            Scheme::Crc8Autosar => Some((Box::new(e2e::H2F), 0xFF, id, ([0, 0], 0), 0xFF)),
            Scheme::Crc8 => {
                let c = &m.e2e.crc8;
                let bytes = c.data_id_bytes.of(m.e2e.data_id);
                let none = ([0, 0], 0);
                let (head, tail) = match c.data_id_at {
                    e2e::DataIdAt::Start => (bytes, none),
                    e2e::DataIdAt::End => (none, bytes),
                };
                let start = if c.reflect {
                    c.init.reverse_bits()
                } else {
                    c.init
                };
                Some((Box::new(c.table()), start, head, tail, c.xor_out))
            }
            _ => None,
        };
        // An 8-bit checksum signal only (the wide CRCs take the general function).
        let byte8 = e2e::crc_byte(m).filter(|_| m.crc.is_some_and(|i| m.signals[i].size == 8));
        let crc = plan.zip(byte8).and_then(
            |((table, start, (head, head_n), (tail, tail_n), xor_out), byte)| {
                let n = m.size;
                let (from, to) = m.e2e.covered.unwrap_or((0, n));
                let (from, to) = (from.min(n), to.min(n));
                let after_id = e2e::run(&table, start, &head[..head_n]);
                (byte < n).then_some(Crc {
                    table,
                    after_id,
                    tail,
                    tail_n,
                    xor_out,
                    byte,
                    from,
                    to,
                })
            },
        );
        Layout {
            signals,
            crc,
            size: m.size,
        }
    }

    /// [`codec::decode`] of message `m` (this layout's). `data` must hold at least `m.size`
    /// bytes.
    #[inline]
    pub fn decode(&self, m: &MessageDef, data: &[u8], out: &mut [f64]) -> Decoded {
        let Some(sigs) = &self.signals else {
            return codec::decode(m, data, out);
        };
        let b = codec::bytes8(data);
        let (le, be) = (u64::from_le_bytes(b), u64::from_be_bytes(b));
        let mut out_of_range = None;
        for (i, (p, o)) in sigs.iter().zip(out.iter_mut()).enumerate() {
            let v = p.physical(p.raw(le, be));
            let bad = !(v.is_finite() && v >= p.lo && v <= p.hi);
            if bad && out_of_range.is_none() {
                out_of_range = Some(i);
            }
            *o = v;
        }
        Decoded { out_of_range }
    }

    /// [`codec::encode_cached`] of message `m` (this layout's).
    #[inline]
    pub fn encode_cached(
        &self,
        m: &MessageDef,
        values: &[f64],
        data: &mut [u8],
        cache: &mut [Option<(u64, u64)>],
    ) -> Result<(), EncodeError> {
        let Some(sigs) = &self.signals else {
            return codec::encode_cached(m, values, data, cache);
        };
        if cache.len() != sigs.len() {
            return codec::encode_cached(m, values, data, cache);
        }
        if data.len() < self.size || values.len() < sigs.len() {
            return Err(EncodeError::Buffer);
        }
        let (mut le, mut be) = (0u64, 0u64);
        for (i, ((p, c), &v)) in sigs.iter().zip(cache.iter_mut()).zip(values).enumerate() {
            let bits = v.to_bits();
            let raw = match *c {
                Some((b, r)) if b == bits => r,
                _ => {
                    let r = match p.raw_of(v) {
                        Some(r) => r,
                        None => codec::physical_to_raw(&m.signals[i], i, v)?,
                    };
                    *c = Some((bits, r));
                    r
                }
            };
            let placed = (raw & p.mask) << p.shift;
            if p.le {
                le |= placed;
            } else {
                be |= placed;
            }
        }
        codec::store_words(&mut data[..self.size], le, be);
        Ok(())
    }

    /// [`e2e::checksum`] of message `m` (this layout's).
    #[inline]
    pub fn checksum(&self, m: &MessageDef, payload: &[u8]) -> Option<u32> {
        match &self.crc {
            Some(c) if payload.len() >= self.size => {
                let mut r = c.after_id;
                for (k, &b) in payload[c.from..c.to].iter().enumerate() {
                    if c.from + k != c.byte {
                        r = c.table[(r ^ b) as usize];
                    }
                }
                Some(u32::from(
                    e2e::run(&c.table, r, &c.tail[..c.tail_n]) ^ c.xor_out,
                ))
            }
            _ => e2e::checksum(m, payload),
        }
    }

    /// [`e2e::protect`] of message `m` (this layout's): counter and checksum written.
    #[inline]
    pub fn protect(&self, m: &MessageDef, payload: &mut [u8], counter: u8) {
        let Some(byte) = self.crc.as_ref().map(|c| c.byte) else {
            return e2e::protect(m, payload, counter);
        };
        e2e::write_counter(m, payload, counter);
        if let Some(sum) = self.checksum(m, payload) {
            payload[byte] = sum as u8;
        }
    }

    /// [`e2e::crc_ok`] of message `m` (this layout's).
    #[inline]
    pub fn crc_ok(&self, m: &MessageDef, payload: &[u8]) -> bool {
        match &self.crc {
            Some(c) if payload.len() >= self.size => {
                e2e::nibble_ok(m, payload)
                    && self.checksum(m, payload) == Some(u32::from(payload[c.byte]))
            }
            _ => e2e::crc_ok(m, payload),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Layout;
    use crate::dbc::codec::{decode, encode_cached};
    use crate::dbc::e2e::{self, Scheme};
    use crate::dbc::{Database, MessageDef};

    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
        fn unit(&mut self) -> f64 {
            (self.next() >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// Every message of the shipped and test DBCs, and each one's variants under the other
    /// checksum schemes, data IDs and covered ranges a scenario may configure.
    fn messages() -> Vec<MessageDef> {
        let mut out = Vec::new();
        for file in [
            "dbc/bsg_p0.dbc",
            "dbc/bsg_p0_secoc.dbc",
            "dbc/examples/acme_bsg48_mcu.dbc",
            "tests/dbc/e2e_schemes.dbc",
            "tests/dbc/foreign_j1939.dbc",
            // Floats, a 3-byte frame, a 64-bit Motorola signal, a multiplexed message.
            "tests/dbc/foreign_mixed.dbc",
        ] {
            let db = Database::load(std::path::Path::new(file)).unwrap();
            for m in &db.messages {
                out.push(m.clone());
                if m.crc.is_none() {
                    continue;
                }
                // A generic CRC-8 each way: plain, data ID high-low at the start; reflected,
                // data ID after the data, an asymmetric start value.
                let plain = e2e::Crc8Model {
                    poly: 0x07,
                    init: 0x00,
                    xor_out: 0x55,
                    reflect: false,
                    data_id_bytes: e2e::DataIdBytes::HighLow,
                    data_id_at: e2e::DataIdAt::Start,
                };
                let reflected = e2e::Crc8Model {
                    poly: 0x9B,
                    init: 0xC1,
                    xor_out: 0x0F,
                    reflect: true,
                    data_id_bytes: e2e::DataIdBytes::LowHigh,
                    data_id_at: e2e::DataIdAt::End,
                };
                for (k, (scheme, crc8)) in [
                    (Scheme::Crc8SaeJ1850, plain),
                    (Scheme::Crc8Autosar, plain),
                    (Scheme::Xor, plain),
                    (Scheme::AutosarP1, plain),
                    (Scheme::AutosarP2, plain),
                    (Scheme::Crc8, plain),
                    (Scheme::Crc8, reflected),
                    (Scheme::Sum, plain),
                ]
                .into_iter()
                .enumerate()
                {
                    let mut v = m.clone();
                    v.e2e.scheme = scheme;
                    v.e2e.crc8 = crc8;
                    v.e2e.sum = e2e::ByteSum {
                        init: 0x33,
                        negate: true,
                        xor_out: 0x0F,
                        data_id_bytes: e2e::DataIdBytes::HighLow,
                    };
                    v.e2e.data_id = 0x1234 + 0x0F0F * k as u16;
                    v.e2e.xor_init = 0x5A;
                    out.push(v.clone());
                    // Two covered ranges: the first five bytes, and all but the first (the
                    // checksum inside one or both, by where it sits).
                    v.e2e.covered = Some((0, m.size.min(5)));
                    out.push(v.clone());
                    v.e2e.covered = Some((1.min(m.size), m.size));
                    out.push(v);
                }
            }
        }
        out
    }

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// Decoding, the checksum and its check give what the general functions give, bit for bit: on random payloads, on payloads with a good checksum, and with
    /// out-of-range values (random payloads hit them often).
    #[test]
    fn receive_side_is_the_general_one() {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        let (mut fast_paths, mut n) = (0, 0);
        for m in messages() {
            let l = Layout::new(&m);
            fast_paths += usize::from(l.signals.is_some()) + usize::from(l.crc.is_some());
            for _ in 0..500 {
                let mut data = [0u8; 64];
                data.iter_mut().for_each(|b| *b = rng.next() as u8);
                if rng.unit() < 0.5 {
                    if let Some(c) = e2e::checksum(&m, &data) {
                        e2e::write_checksum(&m, &mut data, c);
                    }
                }
                let frame = &data[..m.size];
                let (mut a, mut b) = (vec![0.0; m.signals.len()], vec![0.0; m.signals.len()]);
                assert_eq!(
                    l.decode(&m, frame, &mut a),
                    decode(&m, frame, &mut b),
                    "{}",
                    m.name
                );
                assert_eq!(bits(&a), bits(&b), "{}", m.name);
                assert_eq!(
                    l.checksum(&m, frame),
                    e2e::checksum(&m, frame),
                    "{}",
                    m.name
                );
                assert_eq!(l.crc_ok(&m, frame), e2e::crc_ok(&m, frame), "{}", m.name);
                // A short frame (the monitor rejects its DLC first; the answer still agrees).
                let short = &data[..m.size.saturating_sub(1)];
                assert_eq!(l.crc_ok(&m, short), e2e::crc_ok(&m, short), "{}", m.name);
                n += 1;
            }
        }
        // The compiled paths were taken (not only the fall-backs), on thousands of frames.
        assert!(fast_paths > 20 && n > 10_000, "{fast_paths} {n}");
    }

    /// Encoding with the cache and protecting give the general functions' bytes and errors,
    /// frame after frame, with values from each signal's range and beyond, NaN and infinities
    /// now and then, ties half a step between raw counts, the range's and the tolerance's ends,
    /// and every counter value.
    #[test]
    fn transmit_side_is_the_general_one() {
        let mut rng = Rng(0x2545_f491_4f6c_dd1d);
        for m in messages() {
            let l = Layout::new(&m);
            let (mut ca, mut cb) = (vec![None; m.signals.len()], vec![None; m.signals.len()]);
            let mut values: Vec<f64> = m.signals.iter().map(|s| s.min).collect();
            for k in 0..600u32 {
                for (v, s) in values.iter_mut().zip(&m.signals) {
                    let u = rng.unit();
                    if u < 0.6 {
                        continue; // unchanged: the cache's case
                    }
                    *v = if u < 0.62 {
                        f64::NAN
                    } else if u < 0.66 {
                        s.max + (s.max - s.min).abs() * 0.5 + 1.0
                    } else if u < 0.70 {
                        // Half a step between two raw counts: the rounding's tie.
                        let k = (rng.unit() * 200.0).floor() - 100.0;
                        s.offset + (k + 0.5) * s.factor
                    } else if u < 0.72 {
                        [f64::INFINITY, f64::NEG_INFINITY, 1e300, -1e300][(rng.next() % 4) as usize]
                    } else if u < 0.74 {
                        [s.min, s.max, s.accept.0, s.accept.1][(rng.next() % 4) as usize]
                    } else {
                        s.min + (s.max - s.min) * rng.unit()
                    };
                }
                let (mut a, mut b) = ([0u8; 64], [0u8; 64]);
                let fast = l.encode_cached(&m, &values, &mut a, &mut ca);
                let general = encode_cached(&m, &values, &mut b, &mut cb);
                assert_eq!(fast, general, "{}: {values:?}", m.name);
                if general.is_err() {
                    continue;
                }
                let counter = (k % 17) as u8;
                l.protect(&m, &mut a, counter);
                e2e::protect(&m, &mut b, counter);
                assert_eq!(a, b, "{}: {values:?} counter {counter}", m.name);
            }
        }
    }
}
