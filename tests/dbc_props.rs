//! Property tests over generated DBC files (proptest): random networks of Intel-layout messages,
//! some valid and some not (IDs past 11 or 29 bits, duplicate IDs, frames over 64 bytes,
//! signals past the frame end or overlapping, zero factors, inverted ranges, timing attributes
//! out of range), judged by an oracle written here from the DBC rules, not from the loader: the
//! loader accepts exactly the files the oracle calls valid, names a line when it refuses, and a
//! file it accepts encodes and decodes every message's random in-range values back to
//! themselves, and each message compiled for the cycle (`dbc::layout`) decodes and encodes as
//! the general functions do.

use std::path::Path;

use bsg_hil::dbc::layout::Layout;
use bsg_hil::dbc::{codec, Database, DbcError};
use proptest::prelude::*;

#[derive(Debug, Clone)]
struct GSig {
    start: u32,
    size: u32,
    signed: bool,
    factor: f64,
    offset: f64,
    /// `[min|max]`; (0, 0) is "no range".
    range: (f64, f64),
}

#[derive(Debug, Clone)]
struct GMsg {
    /// As written after `BO_` (bit 31: extended).
    raw_id: u64,
    size: u32,
    sigs: Vec<GSig>,
    /// `GenMsgCycleTime`, if set.
    cycle_ms: Option<i64>,
}

/// A signal as laid out in sequence (`gap` bits after the previous one); valid by itself.
fn sig() -> impl Strategy<Value = (u32, GSig)> {
    (
        0u32..4,
        prop_oneof![4 => 1u32..17, 1 => 17u32..33],
        any::<bool>(),
        prop::sample::select(vec![1.0, 0.1, 0.25, 0.01, -0.5, 2.0]),
        prop::sample::select(vec![0.0, -100.0, 12.5]),
        prop_oneof![
            Just((0.0, 0.0)),
            (-1000i32..1000, 0i32..2000).prop_map(|(a, w)| (a as f64, (a + w) as f64)),
        ],
    )
        .prop_map(|(gap, size, signed, factor, offset, range)| {
            (
                gap,
                GSig {
                    start: 0,
                    size,
                    signed,
                    factor,
                    offset,
                    range,
                },
            )
        })
}

/// One defect (or none) applied to an otherwise valid message.
#[derive(Debug, Clone, Copy)]
enum Defect {
    None,
    Overlap,
    PastEnd,
    ZeroFactor,
    InvertedRange,
    ZeroSize,
    Size65,
    Frame65,
    StandardIdTooLarge,
    ExtendedIdTooLarge,
    NegativeCycle,
    AbsurdCycle,
}

fn defect() -> impl Strategy<Value = Defect> {
    prop_oneof![
        12 => Just(Defect::None),
        1 => Just(Defect::Overlap),
        1 => Just(Defect::PastEnd),
        1 => Just(Defect::ZeroFactor),
        1 => Just(Defect::InvertedRange),
        1 => Just(Defect::ZeroSize),
        1 => Just(Defect::Size65),
        1 => Just(Defect::Frame65),
        1 => Just(Defect::StandardIdTooLarge),
        1 => Just(Defect::ExtendedIdTooLarge),
        1 => Just(Defect::NegativeCycle),
        1 => Just(Defect::AbsurdCycle),
    ]
}

fn msg() -> impl Strategy<Value = GMsg> {
    (
        prop_oneof![
            2 => 0u64..0x800,
            1 => (0u64..0x2000_0000).prop_map(|i| (1 << 31) | i),
        ],
        0u32..3,
        prop::collection::vec(sig(), 1..6),
        prop_oneof![3 => Just(None), 2 => (1i64..1000).prop_map(Some)],
        defect(),
        any::<u32>(),
    )
        .prop_map(|(raw_id, spare, laid, cycle_ms, defect, pick)| {
            let mut sigs = Vec::new();
            let mut bit = 0;
            for (gap, mut g) in laid {
                g.start = bit + gap;
                bit = g.start + g.size;
                sigs.push(g);
            }
            let mut m = GMsg {
                raw_id,
                size: (bit.div_ceil(8) + spare).min(64),
                sigs,
                cycle_ms,
            };
            let n = m.sigs.len();
            let k = pick as usize % n;
            match defect {
                Defect::None => {}
                Defect::Overlap if n > 1 => {
                    let prev = m.sigs[(k + n - 1) % n].clone();
                    let s = &mut m.sigs[k];
                    s.start = prev.start + prev.size / 2;
                    s.size = s.size.min(8 * m.size - s.start.min(8 * m.size - 1)).max(1);
                }
                Defect::Overlap => {}
                Defect::PastEnd => m.sigs[k].start = 8 * m.size - m.sigs[k].size / 2,
                Defect::ZeroFactor => m.sigs[k].factor = 0.0,
                Defect::InvertedRange => m.sigs[k].range = (5.0, 1.0),
                Defect::ZeroSize => m.sigs[k].size = 0,
                Defect::Size65 => {
                    m.sigs[k].size = 65;
                    m.size = 64;
                }
                Defect::Frame65 => m.size = 65,
                // Half at the boundary, half anywhere past it.
                Defect::StandardIdTooLarge if pick % 2 == 0 => m.raw_id = 0x800 + pick as u64 % 4,
                Defect::StandardIdTooLarge => m.raw_id = 0x800 + (pick as u64 % 0xF800),
                Defect::ExtendedIdTooLarge if pick % 2 == 0 => {
                    m.raw_id = (1 << 31) | (0x2000_0000 + pick as u64 % 4)
                }
                Defect::ExtendedIdTooLarge => {
                    m.raw_id = (1 << 31) | (0x2000_0000 + (pick as u64 % 0x6000_0000))
                }
                Defect::NegativeCycle => m.cycle_ms = Some(-10),
                Defect::AbsurdCycle => m.cycle_ms = Some(1_000_000_000),
            }
            m
        })
}

fn text(msgs: &[GMsg]) -> String {
    let mut s = String::from("VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: A B\n\n");
    for (i, m) in msgs.iter().enumerate() {
        s += &format!("BO_ {} M{i}: {} A\n", m.raw_id, m.size);
        for (j, g) in m.sigs.iter().enumerate() {
            s += &format!(
                " SG_ S{j} : {}|{}@1{} ({},{}) [{}|{}] \"\" B\n",
                g.start,
                g.size,
                if g.signed { '-' } else { '+' },
                g.factor,
                g.offset,
                g.range.0,
                g.range.1
            );
        }
        s += "\n";
    }
    s += "BA_DEF_ BO_ \"GenMsgCycleTime\" INT -100000 2000000000;\n";
    for m in msgs {
        if let Some(c) = m.cycle_ms {
            s += &format!("BA_ \"GenMsgCycleTime\" BO_ {} {c};\n", m.raw_id);
        }
    }
    s
}

/// The DBC rules, written from the format and the bench's limits, independently of the loader.
fn valid(msgs: &[GMsg]) -> bool {
    let mut ids = std::collections::HashSet::new();
    msgs.iter().all(|m| {
        let id_ok = if m.raw_id & (1 << 31) != 0 {
            m.raw_id & !(1 << 31) <= 0x1FFF_FFFF
        } else {
            m.raw_id <= 0x7FF
        };
        let bits = 8 * m.size;
        let sigs_ok = m.sigs.iter().all(|g| {
            (1..=64).contains(&g.size)
                && g.start + g.size <= bits
                && g.factor != 0.0
                && g.range.0 <= g.range.1
        });
        let disjoint = m.sigs.iter().enumerate().all(|(i, a)| {
            m.sigs[i + 1..]
                .iter()
                .all(|b| a.start + a.size <= b.start || b.start + b.size <= a.start)
        });
        let cycle_ok = m.cycle_ms.is_none_or(|c| (0..=600_000).contains(&c));
        id_ok && m.size <= 64 && sigs_ok && disjoint && cycle_ok && ids.insert(m.raw_id)
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn the_loader_accepts_exactly_the_valid_files(msgs in prop::collection::vec(msg(), 1..5), seed in any::<u64>()) {
        let t = text(&msgs);
        let loaded = Database::from_bytes(Path::new("gen.dbc"), t.as_bytes());
        let expect = valid(&msgs);
        match &loaded {
            Err(DbcError::Invalid { line, message, .. }) => {
                prop_assert!(*line > 0, "no line: {message}");
            }
            Err(DbcError::Syntax { line, message, .. }) => {
                prop_assert!(*line > 0, "no line: {message}");
            }
            _ => {}
        }
        prop_assert_eq!(loaded.is_ok(), expect, "{:?}\n{}", loaded.as_ref().err().map(|e| e.to_string()), t);
        let Ok(db) = loaded else { return Ok(()) };
        // Round trip: random raw values whose physical value is in range, encoded from the
        // physical value and decoded back to it.
        let mut rng = seed | 1;
        let mut next = move || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            rng
        };
        for (m, g) in db.messages.iter().zip(&msgs) {
            let mut want = Vec::new();
            for s in &g.sigs {
                let (lo, hi) = if s.signed {
                    (-(2f64.powi(s.size as i32 - 1)), 2f64.powi(s.size as i32 - 1) - 1.0)
                } else {
                    (0.0, 2f64.powi(s.size as i32) - 1.0)
                };
                // Raw values whose physical value is inside the DBC range, if it has one.
                let (mut rlo, mut rhi) = (lo, hi);
                if s.range != (0.0, 0.0) {
                    let (a, b) = ((s.range.0 - s.offset) / s.factor, (s.range.1 - s.offset) / s.factor);
                    rlo = rlo.max(a.min(b).ceil());
                    rhi = rhi.min(a.max(b).floor());
                }
                if rlo > rhi {
                    want.clear();
                    break;
                }
                let span = (rhi - rlo).min(1e15);
                let raw = (rlo + (next() % (span as u64 + 1)) as f64).min(rhi);
                want.push(raw * s.factor + s.offset);
            }
            if want.len() != g.sigs.len() {
                continue;
            }
            let mut data = [0u8; 64];
            codec::encode(m, &want, &mut data).map_err(|e| TestCaseError::fail(format!("{}: {e:?} for {want:?}", m.name)))?;
            let mut got = vec![0.0; want.len()];
            codec::decode(m, &data[..m.size], &mut got);
            for ((w, x), s) in want.iter().zip(&got).zip(&g.sigs) {
                prop_assert!((w - x).abs() <= s.factor.abs() * 1e-6, "{}: {} back as {}", m.name, w, x);
            }
            // The message compiled for the cycle answers as the general functions do: on the
            // encoded frame and on random bytes (decoded values bit for bit, the first
            // out-of-range signal), and encodes the same bytes with the cache.
            let layout = Layout::new(m);
            let mut noise = [0u8; 64];
            noise.iter_mut().for_each(|b| *b = next() as u8);
            for frame in [&data[..m.size], &noise[..m.size]] {
                let (mut a, mut b) = (vec![0.0; want.len()], vec![0.0; want.len()]);
                let (da, db_) = (layout.decode(m, frame, &mut a), codec::decode(m, frame, &mut b));
                prop_assert_eq!(da, db_, "{}", m.name);
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                prop_assert_eq!(bits(&a), bits(&b), "{}", m.name);
            }
            let (mut ca, mut cb) = (vec![None; want.len()], vec![None; want.len()]);
            for _ in 0..2 {
                let (mut a, mut b) = ([0u8; 64], [0u8; 64]);
                let fa = layout.encode_cached(m, &want, &mut a, &mut ca);
                let fb = codec::encode_cached(m, &want, &mut b, &mut cb);
                prop_assert_eq!(&fa, &fb, "{}", m.name);
                prop_assert_eq!(a, b, "{}", m.name);
            }
        }
    }
}
