//! Signal codec: raw bits ↔ physical values for Intel and Motorola byte order, unsigned, signed
//! and IEEE float signals, factor and offset, multiplexed messages.
//!
//! Frames of up to 8 bytes take a fast path (the payload as one u64, one shift and mask per
//! signal); longer (CAN FD) frames go bit by bit over positions precomputed at load. Nothing
//! allocates: decoded values go into a caller's slice, encoded bytes into a caller's buffer.
//! Out-of-range values on encode are errors, never a silent wrap or clamp.

use super::{MessageDef, Mux, SignalDef, ValueKind};

/// Why a value could not be encoded. Carries the signal index; names are looked up at the edge.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum EncodeError {
    /// NaN or infinite.
    #[error("signal #{0}: value is not finite")]
    NotFinite(usize),
    /// Outside the DBC's [min|max].
    #[error("signal #{signal}: {value} outside [{min}, {max}]")]
    OutOfRange {
        /// Signal index.
        signal: usize,
        /// Value.
        value: f64,
        /// Min.
        min: f64,
        /// Max.
        max: f64,
    },
    /// Within range but not representable in the signal's bits.
    #[error("signal #{signal}: {value} does not fit in its bits")]
    DoesNotFit {
        /// Signal index.
        signal: usize,
        /// Value.
        value: f64,
    },
    /// The buffer or value slice is too short.
    #[error("buffer too short")]
    Buffer,
}

/// Result of decoding one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decoded {
    /// Index of the first signal outside its [min|max], if any.
    pub out_of_range: Option<usize>,
}

/// (byte, bit) positions of a signal, LSB first, or None if it does not fit in `frame_bytes`.
pub fn bit_positions(
    start_bit: u64,
    size: u64,
    little_endian: bool,
    frame_bytes: usize,
) -> Option<Vec<(u16, u8)>> {
    if size == 0 || size > 64 || start_bit >= 8 * frame_bytes as u64 {
        return None;
    }
    let mut v = Vec::with_capacity(size as usize);
    if little_endian {
        for k in 0..size {
            let p = start_bit + k;
            v.push(((p / 8) as u16, (p % 8) as u8));
        }
    } else {
        let mut p = start_bit as i64;
        for k in 0..size {
            if p < 0 {
                return None;
            }
            v.push(((p / 8) as u16, (p % 8) as u8));
            if k + 1 < size {
                p = if p % 8 == 0 { p + 15 } else { p - 1 };
            }
        }
        v.reverse();
    }
    v.iter()
        .all(|&(b, _)| (b as usize) < frame_bytes)
        .then_some(v)
}

#[inline]
pub(super) fn mask(size: u32) -> u64 {
    if size >= 64 {
        u64::MAX
    } else {
        (1u64 << size) - 1
    }
}

#[inline]
pub(super) fn fast_shift(s: &SignalDef) -> u32 {
    if s.little_endian {
        s.start_bit
    } else {
        let msb_lin = (s.start_bit / 8) * 8 + 7 - s.start_bit % 8;
        63 - (msb_lin + s.size - 1)
    }
}

/// The first (up to) eight payload bytes, zero-padded, by a fixed-size copy when there are
/// eight (a variable-length `copy_from_slice` is a `memcpy` call, per signal).
#[inline]
pub(super) fn bytes8(data: &[u8]) -> [u8; 8] {
    if let Some(b) = data.first_chunk::<8>() {
        return *b;
    }
    let mut b = [0u8; 8];
    for (d, s) in b.iter_mut().zip(data) {
        *d = *s;
    }
    b
}

#[inline]
fn word(data: &[u8], le: bool) -> u64 {
    let b = bytes8(data);
    if le {
        u64::from_le_bytes(b)
    } else {
        u64::from_be_bytes(b)
    }
}

/// Writes the first (up to) eight bytes of `b` into `data`.
#[inline]
pub(super) fn store8(data: &mut [u8], b: [u8; 8]) {
    if let Some(d) = data.first_chunk_mut::<8>() {
        *d = b;
        return;
    }
    for (d, s) in data.iter_mut().zip(b) {
        *d = s;
    }
}

/// Raw bits of a signal (the payload must be at least the message size).
#[inline]
pub fn extract_raw(s: &SignalDef, data: &[u8], frame_bytes: usize) -> u64 {
    if frame_bytes <= 8 {
        (word(data, s.little_endian) >> fast_shift(s)) & mask(s.size)
    } else {
        let mut raw = 0u64;
        for (k, &(byte, bit)) in s.bits.iter().enumerate() {
            raw |= u64::from((data[byte as usize] >> bit) & 1) << k;
        }
        raw
    }
}

/// Writes raw bits of a signal into the payload.
#[inline]
pub fn insert_raw(s: &SignalDef, raw: u64, data: &mut [u8], frame_bytes: usize) {
    let raw = raw & mask(s.size);
    if frame_bytes <= 8 {
        let sh = fast_shift(s);
        let mut w = word(data, s.little_endian);
        w = (w & !(mask(s.size) << sh)) | (raw << sh);
        let b = if s.little_endian {
            w.to_le_bytes()
        } else {
            w.to_be_bytes()
        };
        store8(data, b);
    } else {
        for (k, &(byte, bit)) in s.bits.iter().enumerate() {
            let v = ((raw >> k) & 1) as u8;
            let d = &mut data[byte as usize];
            *d = (*d & !(1 << bit)) | (v << bit);
        }
    }
}

/// Physical value of raw bits.
#[inline]
pub fn raw_to_physical(s: &SignalDef, raw: u64) -> f64 {
    let v = match s.kind {
        ValueKind::Unsigned => raw as f64,
        ValueKind::Signed => {
            let sh = 64 - s.size;
            (((raw << sh) as i64) >> sh) as f64
        }
        ValueKind::Float32 => f32::from_bits(raw as u32) as f64,
        ValueKind::Float64 => f64::from_bits(raw),
    };
    v * s.factor + s.offset
}

/// Raw integer value of a signal as its value table sees it (sign-extended for signed signals).
#[inline]
pub fn raw_as_i64(s: &SignalDef, raw: u64) -> i64 {
    match s.kind {
        ValueKind::Signed => {
            let sh = 64 - s.size;
            ((raw << sh) as i64) >> sh
        }
        _ => raw as i64,
    }
}

/// Raw bits for a physical value, checking range and fit.
pub fn physical_to_raw(s: &SignalDef, idx: usize, value: f64) -> Result<u64, EncodeError> {
    if !value.is_finite() {
        return Err(EncodeError::NotFinite(idx));
    }
    // Without a range `accept` is all of the reals.
    if value < s.accept.0 || value > s.accept.1 {
        return Err(EncodeError::OutOfRange {
            signal: idx,
            value,
            min: s.min,
            max: s.max,
        });
    }
    // Counters, checksums, codes and flags have factor 1 and offset 0: no division.
    // (`+ 0.0` makes −0.0 the +0.0 the division gives: a float signal's sign bit stays clear.)
    let scaled = if s.factor == 1.0 && s.offset == 0.0 {
        value + 0.0
    } else {
        (value - s.offset) / s.factor
    };
    match s.kind {
        ValueKind::Float32 => Ok(u64::from((scaled as f32).to_bits())),
        ValueKind::Float64 => Ok(scaled.to_bits()),
        ValueKind::Unsigned => {
            let r = round_half_away(scaled);
            if r < 0.0 || r > mask(s.size) as f64 {
                return Err(EncodeError::DoesNotFit { signal: idx, value });
            }
            Ok(r as u64)
        }
        ValueKind::Signed => {
            let r = round_half_away(scaled);
            // 2^(size-1), exact (size ≤ 64).
            let lim = (1u64 << (s.size - 1)) as f64;
            if r < -lim || r > lim - 1.0 {
                return Err(EncodeError::DoesNotFit { signal: idx, value });
            }
            Ok((r as i64) as u64 & mask(s.size))
        }
    }
}

/// `x.round()` (half away from zero) without the libm call it compiles to on x86-64 without
/// SSE4.1: the truncation by integer conversion is exact below 2^52, and from there on every f64
/// is an integer already. NaN and infinities pass through as `round` leaves them.
#[inline]
pub fn round_half_away(x: f64) -> f64 {
    if x.abs() >= 4_503_599_627_370_496.0 || x.is_nan() {
        return x;
    }
    let t = x as i64 as f64;
    let frac = x - t;
    if frac >= 0.5 {
        t + 1.0
    } else if frac <= -0.5 {
        t - 1.0
    } else {
        t.copysign(x)
    }
}

/// Whether a signal is present in this frame (multiplexing); `switch` is the decoded raw switch.
/// With extended multiplexing see [`present_ext`].
#[inline]
pub fn present(s: &SignalDef, switch: Option<u64>, extended_mux: bool) -> bool {
    match s.mux {
        Mux::Plain | Mux::Switch => true,
        Mux::When(v) => !extended_mux && switch == Some(v),
    }
}

/// Extended multiplexing: signal `i` is present if it depends on no switch, or its switch is
/// present with a raw value in one of its ranges (`raw_of(j)`: signal j's raw value), up the
/// chain of cascaded switches (acyclic: checked at load).
pub fn present_ext(m: &MessageDef, i: usize, raw_of: &impl Fn(usize) -> Option<u64>) -> bool {
    let mut at = i;
    for _ in 0..=m.signals.len() {
        match &m.signals[at].mux_on {
            None => return true,
            Some((p, ranges)) => {
                let Some(r) = raw_of(*p) else {
                    return false;
                };
                if !ranges.iter().any(|&(a, b)| a <= r && r <= b) {
                    return false;
                }
                at = *p;
            }
        }
    }
    false
}

/// Whether signal `i` is present in a frame encoded from `values` (one per signal).
pub fn present_for(m: &MessageDef, i: usize, values: &[f64]) -> bool {
    let switch = m
        .mux_switch
        .and_then(|j| physical_to_raw(&m.signals[j], j, values[j]).ok());
    let raw_of = |j: usize| physical_to_raw(&m.signals[j], j, values[j]).ok();
    present_in(m, i, switch, &raw_of)
}

/// Whether signal `i` of a frame is present, by the message's kind of multiplexing.
#[inline]
fn present_in(
    m: &MessageDef,
    i: usize,
    switch: Option<u64>,
    raw_of: &impl Fn(usize) -> Option<u64>,
) -> bool {
    if m.extended_mux {
        present_ext(m, i, raw_of)
    } else {
        present(&m.signals[i], switch, false)
    }
}

/// Decodes every signal of a frame into `out` (NaN for multiplexed signals not present). The
/// first present signal outside its range, or not finite (a float's NaN), is `out_of_range`.
/// `data` must hold at least `m.size` bytes.
pub fn decode(m: &MessageDef, data: &[u8], out: &mut [f64]) -> Decoded {
    let switch = m
        .mux_switch
        .map(|i| extract_raw(&m.signals[i], data, m.size));
    let mut out_of_range = None;
    // Classic frames: the payload read once as both byte orders' words.
    let b = bytes8(data);
    let (le, be) = (u64::from_le_bytes(b), u64::from_be_bytes(b));
    let raw_of = |j: usize| Some(extract_raw(&m.signals[j], data, m.size));
    for (i, (s, o)) in m.signals.iter().zip(out.iter_mut()).enumerate() {
        if !present_in(m, i, switch, &raw_of) {
            *o = f64::NAN;
            continue;
        }
        let raw = if m.size <= 8 {
            (if s.little_endian { le } else { be } >> fast_shift(s)) & mask(s.size)
        } else {
            extract_raw(s, data, m.size)
        };
        let v = raw_to_physical(s, raw);
        // A float signal's NaN or infinity is never a value, range or no range.
        let bad = !(v.is_finite() && v >= s.accept.0 && v <= s.accept.1);
        if out_of_range.is_none() && bad {
            out_of_range = Some(i);
        }
        *o = v;
    }
    Decoded { out_of_range }
}

/// Encodes `values` (one per signal; multiplexed signals not selected by the switch value are
/// skipped) into `data[..m.size]`, zeroing it first.
pub fn encode(m: &MessageDef, values: &[f64], data: &mut [u8]) -> Result<(), EncodeError> {
    if data.len() < m.size || values.len() < m.signals.len() {
        return Err(EncodeError::Buffer);
    }
    data[..m.size].fill(0);
    let switch = match m.mux_switch {
        Some(i) => Some(physical_to_raw(&m.signals[i], i, values[i])?),
        None => None,
    };
    // Classic frames: both byte orders' words built in registers, stored once.
    let (mut le, mut be) = (0u64, 0u64);
    let raw_of = |j: usize| physical_to_raw(&m.signals[j], j, values[j]).ok();
    for (i, s) in m.signals.iter().enumerate() {
        if !present_in(m, i, switch, &raw_of) {
            continue;
        }
        let raw = physical_to_raw(s, i, values[i])?;
        if m.size <= 8 {
            place(s, raw, &mut le, &mut be);
        } else {
            insert_raw(s, raw, data, m.size);
        }
    }
    if m.size <= 8 {
        store_words(&mut data[..m.size], le, be);
    }
    Ok(())
}

/// Places a signal's raw bits into the word of its byte order (classic frames: the payload
/// built in two registers, Intel and Motorola, its signals not overlapping).
#[inline]
fn place(s: &SignalDef, raw: u64, le: &mut u64, be: &mut u64) {
    let bits = (raw & mask(s.size)) << fast_shift(s);
    if s.little_endian {
        *le |= bits;
    } else {
        *be |= bits;
    }
}

/// Writes the two words of [`place`] as the payload's bytes (`data`: the message's size).
#[inline]
pub(super) fn store_words(data: &mut [u8], le: u64, be: u64) {
    let (l, b) = (le.to_le_bytes(), be.to_be_bytes());
    store8(data, std::array::from_fn(|k| l[k] | b[k]));
}

/// [`encode`] for a node that sends the same message cycle after cycle: `cache` holds each
/// signal's last (value bits, raw bits), and a value with the same bits as last time takes its
/// raw bits from there instead of being converted again (the conversion is a pure function of
/// the value, so the frame is the same bit for bit). Multiplexed and CAN FD messages, or a cache
/// of the wrong length, take [`encode`].
pub fn encode_cached(
    m: &MessageDef,
    values: &[f64],
    data: &mut [u8],
    cache: &mut [Option<(u64, u64)>],
) -> Result<(), EncodeError> {
    if m.mux_switch.is_some() || m.size > 8 || cache.len() != m.signals.len() {
        return encode(m, values, data);
    }
    if data.len() < m.size || values.len() < m.signals.len() {
        return Err(EncodeError::Buffer);
    }
    let (mut le, mut be) = (0u64, 0u64);
    for (i, (s, c)) in m.signals.iter().zip(cache.iter_mut()).enumerate() {
        if s.mux != Mux::Plain {
            // Multiplexed signals without a switch (m0/m1 alone): `encode` decides.
            return encode(m, values, data);
        }
        let bits = values[i].to_bits();
        let raw = match *c {
            Some((b, r)) if b == bits => r,
            _ => {
                let r = physical_to_raw(s, i, values[i])?;
                *c = Some((bits, r));
                r
            }
        };
        place(s, raw, &mut le, &mut be);
    }
    store_words(&mut data[..m.size], le, be);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::round_half_away;

    /// Bit for bit what `f64::round` gives: halves, their neighbours, signed zeros, large values
    /// near 2^52 and 2^63, non-finite ones, and a pseudo-random sweep.
    #[test]
    fn round_half_away_is_f64_round() {
        let mut xs = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.5,
            -1.5,
            2.5,
            0.49999999999999994,
            -0.49999999999999994,
            4_503_599_627_370_495.5,
            4_503_599_627_370_496.0,
            -4_503_599_627_370_497.0,
            9.3e18,
            -9.3e18,
            1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MIN_POSITIVE,
        ];
        let mut state = 0x1234_5678_9abc_def1_u64;
        for _ in 0..100_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let u = (state >> 11) as f64 / (1u64 << 53) as f64;
            let scale = [1.0, 100.0, 1e6, 1e15][(state & 3) as usize];
            xs.push((u - 0.5) * scale);
            xs.push(((u - 0.5) * scale).trunc() + 0.5);
        }
        for x in xs {
            assert_eq!(round_half_away(x).to_bits(), x.round().to_bits(), "{x:e}");
        }
        assert!(round_half_away(f64::NAN).is_nan());
    }

    /// The cached encoder gives the plain encoder's bytes and errors, frame after frame, on
    /// every message of the bench DBC and the vendor's (Motorola, 29-bit): values drawn from
    /// each signal's range and beyond it, repeated often (the cache's case), NaN now and then;
    /// an error leaves nothing in the cache that a later frame could pick up.
    #[test]
    fn the_cached_encoder_is_the_encoder() {
        use super::{encode, encode_cached};
        let mut state = 0x2545_f491_4f6c_dd1d_u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for file in [
            "dbc/bsg_p0.dbc",
            "dbc/examples/acme_bsg48_mcu.dbc",
            // Floats, a 3-byte frame, a 64-bit Motorola signal, a multiplexed message.
            "tests/dbc/foreign_mixed.dbc",
        ] {
            let db = crate::dbc::Database::load(std::path::Path::new(file)).unwrap();
            for m in db.messages.iter().filter(|m| m.size <= 8) {
                let mut cache = vec![None; m.signals.len()];
                let mut values: Vec<f64> = m.signals.iter().map(|s| s.min).collect();
                for _ in 0..2000 {
                    for (v, s) in values.iter_mut().zip(&m.signals) {
                        let u = next();
                        if u < 0.6 {
                            continue; // unchanged
                        }
                        *v = if u < 0.62 {
                            f64::NAN
                        } else if u < 0.66 {
                            s.max + (s.max - s.min).abs() * 0.5 + 1.0
                        } else {
                            s.min + (s.max - s.min) * next()
                        };
                    }
                    let (mut a, mut b) = ([0u8; 64], [0u8; 64]);
                    let plain = encode(m, &values, &mut a);
                    let cached = encode_cached(m, &values, &mut b, &mut cache);
                    assert_eq!(plain, cached, "{}: {values:?}", m.name);
                    if plain.is_ok() {
                        assert_eq!(a[..m.size], b[..m.size], "{}: {values:?}", m.name);
                    }
                }
            }
        }
    }
}
