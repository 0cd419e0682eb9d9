//! Fuzzing on the stable toolchain (no nightly on a fresh machine here, so no cargo-fuzz): a
//! mutation loop over a corpus for the three readers of outside input — the DBC loader, the
//! candump parser, the frame decoder and receive monitor. Mutations are drawn with `arbitrary`
//! from random bytes: byte flips, tokens from a dictionary of the formats' keywords and hostile
//! numbers, deleted, duplicated, swapped and spliced lines. An input that shows a new behaviour
//! (a new class of error, or a file that loads with a new shape) joins the corpus, a poor man's
//! coverage feedback.
//!
//! The properties, beyond "no panic, no hang" (each input under a time limit): a candump line
//! that parses prints back to a line that parses to the same frame; a frame the monitor accepts
//! has finite values, in range where the DBC gives one; a mutated DBC that loads still decodes
//! and monitors random frames.
//!
//! `BSG_HIL_FUZZ_SECONDS` (default 5) is the time per target; `BSG_HIL_FUZZ_SEED` repeats a run.
//! A crash or hang is written to `target/fuzz/` and fails the test; the fixed ones stay as
//! regression inputs in `tests/fuzz/regressions/`, run by [`regressions_stay_fixed`].

mod common;
use common::Rng;

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use arbitrary::{Arbitrary, Unstructured};
use bsg_hil::bus::Frame;
use bsg_hil::dbc::monitor::{Monitor, MonitorConfig, Verdict};
use bsg_hil::dbc::{candump, codec, Database, ValueKind};

/// One edit of an input.
#[derive(Debug, Arbitrary)]
enum Mutation {
    FlipBit { at: u32, bit: u8 },
    SetByte { at: u32, byte: u8 },
    InsertToken { at: u32, token: u8 },
    ReplaceWord { at: u32, token: u8 },
    DeleteRange { at: u32, len: u8 },
    DuplicateLine { line: u32 },
    SwapLines { a: u32, b: u32 },
    DeleteLine { line: u32 },
    SpliceLine { donor: u16, line: u32, at: u32 },
    Truncate { at: u32 },
}

const DBC_TOKENS: &[&str] = &[
    "BO_ ",
    "SG_ ",
    "BA_ ",
    "BA_DEF_ ",
    "BA_DEF_DEF_ ",
    "VAL_ ",
    "SIG_VALTYPE_ ",
    "SG_MUL_VAL_ ",
    "BO_TX_BU_ ",
    "CM_ ",
    "VAL_TABLE_ ",
    " m0 ",
    " M ",
    " m1M ",
    "\"GenMsgCycleTime\"",
    "\"GenMsgTimeoutTime\"",
    "\"GenMsgSendType\"",
    "\"E2ESignalType\"",
    "\"E2EDataID\"",
    "4294967295",
    "2147483648",
    "3221225472",
    "2684354560",
    "-1",
    "0",
    "64",
    "65",
    "1e308",
    "-1e308",
    "nan",
    "inf",
    "18446744073709551616",
    "0.0000001",
    "|",
    "@0+",
    "@1-",
    "@1+",
    ":",
    ";",
    "\"",
    "(",
    ")",
    "[",
    "]",
    ",",
    "\n",
    " ",
    "ENUM ",
    "INT ",
    "FLOAT ",
    "STRING ",
    "HEX ",
    "Vector__XXX",
    "\r\n",
    "\t",
    "é",
    "\u{feff}",
];

const CANDUMP_TOKENS: &[&str] = &[
    "#",
    "##",
    "(",
    ")",
    "vcan0",
    "can0",
    "[8]",
    "[0]",
    "[64]",
    "R",
    "r",
    "DEADBEEF",
    "1FFFFFFF",
    "20000000",
    "7FF",
    "800",
    "FFFFFFFFFF",
    ".",
    "00",
    " ",
    "  ",
    "\t",
    "-1",
    "1e308",
    "nan",
    "0.000001",
    "//",
    "\u{feff}",
    "F",
    "G",
    "1700000000.123456",
];

fn apply(input: &mut Vec<u8>, m: &Mutation, tokens: &[&str], corpus: &[Vec<u8>]) {
    let len = input.len();
    let at = |x: u32| if len == 0 { 0 } else { x as usize % (len + 1) };
    let lines = |b: &[u8]| -> Vec<(usize, usize)> {
        let mut v = Vec::new();
        let mut s = 0;
        for (i, c) in b.iter().enumerate() {
            if *c == b'\n' {
                v.push((s, i + 1));
                s = i + 1;
            }
        }
        if s < b.len() {
            v.push((s, b.len()));
        }
        v
    };
    match *m {
        Mutation::FlipBit { at: a, bit } if len > 0 => input[a as usize % len] ^= 1 << (bit % 8),
        Mutation::SetByte { at: a, byte } if len > 0 => input[a as usize % len] = byte,
        Mutation::InsertToken { at: a, token } => {
            let t = tokens[token as usize % tokens.len()].as_bytes();
            let p = at(a);
            input.splice(p..p, t.iter().copied());
        }
        Mutation::ReplaceWord { at: a, token } if len > 0 => {
            let p = a as usize % len;
            let end = input[p..]
                .iter()
                .position(|c| c.is_ascii_whitespace())
                .map_or(len, |e| p + e);
            let t = tokens[token as usize % tokens.len()].as_bytes();
            input.splice(p..end, t.iter().copied());
        }
        Mutation::DeleteRange { at: a, len: n } if len > 0 => {
            let p = a as usize % len;
            let e = (p + n as usize).min(len);
            input.drain(p..e);
        }
        Mutation::DuplicateLine { line } => {
            let l = lines(input);
            if !l.is_empty() {
                let (s, e) = l[line as usize % l.len()];
                let copy = input[s..e].to_vec();
                input.splice(e..e, copy);
            }
        }
        Mutation::SwapLines { a, b } => {
            let l = lines(input);
            if l.len() > 1 {
                let (x, y) = (l[a as usize % l.len()], l[b as usize % l.len()]);
                let (x, y) = if x.0 <= y.0 { (x, y) } else { (y, x) };
                if x.1 <= y.0 {
                    let mut out = input[..x.0].to_vec();
                    out.extend_from_slice(&input[y.0..y.1]);
                    out.extend_from_slice(&input[x.1..y.0]);
                    out.extend_from_slice(&input[x.0..x.1]);
                    out.extend_from_slice(&input[y.1..]);
                    *input = out;
                }
            }
        }
        Mutation::DeleteLine { line } => {
            let l = lines(input);
            if !l.is_empty() {
                let (s, e) = l[line as usize % l.len()];
                input.drain(s..e);
            }
        }
        Mutation::SpliceLine { donor, line, at: a } => {
            let d = &corpus[donor as usize % corpus.len()];
            let l = lines(d);
            if !l.is_empty() {
                let (s, e) = l[line as usize % l.len()];
                let p = at(a);
                // Splice at a line start of the input, so the donor line stays a statement.
                let p = input[..p]
                    .iter()
                    .rposition(|c| *c == b'\n')
                    .map_or(0, |i| i + 1);
                input.splice(p..p, d[s..e].iter().copied());
            }
        }
        Mutation::Truncate { at: a } => input.truncate(at(a)),
        _ => {}
    }
}

/// The behaviour an input showed: an error class (digits and quoted parts dropped, so a
/// different line number or name is not new) or the shape of what loaded.
type Signature = String;

fn error_class(e: &str) -> String {
    // A parser message: what it expected is the class; a validation message: its plain words
    // (names, numbers and the quoted input are not).
    let text = match e.rfind("expected") {
        Some(i) => &e[i..],
        None => e,
    };
    let words: Vec<&str> = text
        .split(|c: char| c.is_whitespace() || c == ',' || c == ':')
        .filter(|w| !w.is_empty() && w.chars().all(|c| c.is_ascii_lowercase() || c == '_'))
        .take(10)
        .collect();
    words.join(" ")
}

/// Drives one target for a time: mutates, runs, keeps what is new; a panic or a hang is saved.
struct Fuzzer {
    name: &'static str,
    corpus: Vec<Vec<u8>>,
    seeds: usize,
    tokens: &'static [&'static str],
    max_len: usize,
}

struct Report {
    inputs: u64,
    corpus: usize,
    corpus_bytes: usize,
    behaviours: usize,
    failures: Vec<PathBuf>,
}

fn seconds() -> f64 {
    std::env::var("BSG_HIL_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5.0)
}

fn seed() -> u64 {
    std::env::var("BSG_HIL_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_nanos() as u64
                | 1
        })
}

/// Longest an input may take (a 16 MiB DBC loads in seconds; these inputs are kilobytes).
const INPUT_TIME_LIMIT: Duration = Duration::from_secs(10);

fn save(name: &str, kind: &str, input: &[u8]) -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/fuzz");
    std::fs::create_dir_all(&dir).unwrap();
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in input {
        h = (h ^ *b as u64).wrapping_mul(0x100_0000_01b3);
    }
    let p = dir.join(format!("{kind}-{name}-{h:016x}.bin"));
    std::fs::write(&p, input).unwrap();
    p
}

impl Fuzzer {
    fn run(
        mut self,
        seed: u64,
        target: impl Fn(&[u8]) -> Result<Signature, String> + Send + Sync + 'static,
    ) -> Report {
        let target = Arc::new(target);
        let progress = Arc::new(AtomicU64::new(0));
        let done = Arc::new(AtomicBool::new(false));
        let current = Arc::new(Mutex::new(Vec::new()));
        let deadline = Instant::now() + Duration::from_secs_f64(seconds());
        let (p, d, c) = (progress.clone(), done.clone(), current.clone());
        let name = self.name;
        let worker = std::thread::spawn(move || {
            let mut rng = Rng(seed);
            let mut seen: HashSet<Signature> = HashSet::new();
            let mut failures = Vec::new();
            let mut inputs = 0u64;
            // The seeds first, unmutated; then mutations of the growing corpus.
            let mut queue: Vec<Vec<u8>> = self.corpus.clone();
            while Instant::now() < deadline && failures.len() < 5 {
                let input = match queue.pop() {
                    Some(i) => i,
                    None => {
                        let mut i = self.corpus[rng.below(self.corpus.len())].clone();
                        let raw = rng.bytes(64);
                        let mut u = Unstructured::new(&raw);
                        let n = 1 + rng.below(4);
                        for _ in 0..n {
                            if let Ok(m) = Mutation::arbitrary(&mut u) {
                                apply(&mut i, &m, self.tokens, &self.corpus);
                            }
                        }
                        i.truncate(self.max_len);
                        i
                    }
                };
                *c.lock().unwrap() = input.clone();
                let t = target.clone();
                let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| t(&input)));
                inputs += 1;
                p.store(inputs, Ordering::Relaxed);
                match r {
                    Ok(Ok(sig)) => {
                        if seen.insert(sig) && self.corpus.len() < 5000 {
                            self.corpus.push(input);
                        }
                    }
                    Ok(Err(why)) => {
                        let path = save(name, "property", &input);
                        eprintln!("fuzz {name}: property broken ({why}): {}", path.display());
                        failures.push(path);
                    }
                    Err(_) => {
                        let path = save(name, "crash", &input);
                        eprintln!("fuzz {name}: panic: {}", path.display());
                        failures.push(path);
                    }
                }
            }
            d.store(true, Ordering::Relaxed);
            let bytes = self.corpus.iter().map(Vec::len).sum();
            Report {
                inputs,
                corpus: self.corpus.len(),
                corpus_bytes: bytes,
                behaviours: seen.len(),
                failures,
            }
        });
        // Watchdog: an input that runs past the limit is a hang.
        let mut last = (0, Instant::now());
        while !done.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(50));
            let n = progress.load(Ordering::Relaxed);
            if n != last.0 {
                last = (n, Instant::now());
            } else if last.1.elapsed() > INPUT_TIME_LIMIT && !done.load(Ordering::Relaxed) {
                let path = save(name, "hang", &current.lock().unwrap());
                panic!(
                    "fuzz {name}: an input ran past {INPUT_TIME_LIMIT:?}: {}",
                    path.display()
                );
            }
        }
        let r = worker.join().unwrap();
        let _ = self.seeds;
        r
    }
}

fn files(dirs: &[&str], ext: &str) -> Vec<Vec<u8>> {
    let mut v = Vec::new();
    for d in dirs {
        let mut paths: Vec<PathBuf> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == ext))
            .collect();
        paths.sort();
        v.extend(paths.iter().map(|p| std::fs::read(p).unwrap()));
    }
    v
}

fn dbc_seeds() -> Vec<Vec<u8>> {
    files(
        &["dbc", "dbc/examples", "tests/dbc", "tests/fuzz/regressions"],
        "dbc",
    )
}

fn print(name: &str, seeds: usize, seed_bytes: usize, r: &Report) {
    println!(
        "fuzz {name}: {} inputs in {:.0} s, seed corpus {seeds} files ({seed_bytes} bytes), corpus \
         now {} inputs ({} bytes), {} distinct behaviours, {} failures",
        r.inputs,
        seconds(),
        r.corpus,
        r.corpus_bytes,
        r.behaviours,
        r.failures.len()
    );
}

/// Random frames through a loaded database: the decoder and the monitor. A frame the monitor
/// accepts has finite values, in range where the DBC gives one.
fn frames_through(db: &Database, rng: &mut Rng, n: usize) -> Result<(), String> {
    if db.messages.is_empty() {
        return Ok(());
    }
    let mut mon = Monitor::new(db, MonitorConfig::default());
    let mut out = vec![
        0.0;
        64.max(
            db.messages
                .iter()
                .map(|m| m.signals.len())
                .max()
                .unwrap_or(0)
        )
    ];
    for k in 0..n {
        let mi = rng.below(db.messages.len());
        let m = &db.messages[mi];
        let len = if rng.below(4) == 0 {
            rng.below(65)
        } else {
            m.size
        };
        let payload = rng.bytes(len);
        let (id, ext) = if rng.below(10) == 0 {
            (rng.next() as u32 & 0x1FFF_FFFF, rng.below(2) == 0)
        } else {
            (m.id, m.extended)
        };
        feed(
            &mut mon,
            db,
            m,
            k as f64 * 1e-3,
            (id, ext),
            &payload,
            &mut out,
        )?;
    }
    Ok(())
}

/// One frame at `t` through the monitor and, when it has `m`'s length, the decoder; on an
/// accepted frame the property of [`accepted_values_are_values`]. The monitor's verdict.
fn feed(
    mon: &mut Monitor,
    db: &Database,
    m: &bsg_hil::dbc::MessageDef,
    t: f64,
    (id, ext): (u32, bool),
    payload: &[u8],
    out: &mut [f64],
) -> Result<Verdict, String> {
    let v = mon.on_frame(t, id, ext, payload);
    if payload.len() == m.size {
        codec::decode(m, payload, out);
    }
    if let (Verdict::Accepted, Some((i, acc))) = (v, db.by_id(id, ext)) {
        accepted_values_are_values(acc, payload, mon.values(i))?;
    }
    mon.poll(t);
    Ok(v)
}

/// An accepted frame's values: every signal present in it (multiplexing) finite, and inside
/// its range where the DBC gives one; the absent ones NaN (the codec's "not in this frame").
fn accepted_values_are_values(
    m: &bsg_hil::dbc::MessageDef,
    payload: &[u8],
    values: &[f64],
) -> Result<(), String> {
    let switch = m
        .mux_switch
        .map(|i| codec::extract_raw(&m.signals[i], payload, m.size));
    for (s, x) in m.signals.iter().zip(values) {
        if !codec::present(s, switch, m.extended_mux) {
            continue;
        }
        let tol = 1e-9 * (s.max - s.min).abs().max(s.factor.abs());
        if !x.is_finite() || (s.has_range() && !(*x >= s.min - tol && *x <= s.max + tol)) {
            let kind = if matches!(s.kind, ValueKind::Float32 | ValueKind::Float64) {
                " (float)"
            } else {
                ""
            };
            return Err(format!(
                "{}.{}{kind} accepted as {x}, range [{}|{}]",
                m.name, s.name, s.min, s.max
            ));
        }
    }
    Ok(())
}

fn dbc_target(input: &[u8]) -> Result<Signature, String> {
    match Database::from_bytes(Path::new("fuzz.dbc"), input) {
        Err(e) => Ok(format!("err{}", error_class(&e.to_string()))),
        Ok(db) => {
            let mut rng = Rng(0x9E37_79B9_7F4A_7C15 ^ input.len() as u64);
            frames_through(&db, &mut rng, 200)?;
            let shape: Vec<String> = db
                .messages
                .iter()
                .take(8)
                .map(|m| {
                    format!(
                        "{}{}{}{}{}",
                        m.extended as u8,
                        m.signals.len().min(9),
                        m.cycle_s.is_some() as u8,
                        m.mux_switch.is_some() as u8,
                        (m.e2e.scheme != bsg_hil::dbc::e2e::Scheme::None) as u8
                    )
                })
                .collect();
            Ok(format!(
                "ok{}:{}",
                db.messages.len().min(20),
                shape.join(",")
            ))
        }
    }
}

#[test]
fn fuzz_the_dbc_loader_and_the_decoder_on_what_loads() {
    let seeds = dbc_seeds();
    let bytes = seeds.iter().map(Vec::len).sum();
    let n = seeds.len();
    let r = Fuzzer {
        name: "dbc",
        corpus: seeds,
        seeds: n,
        tokens: DBC_TOKENS,
        max_len: 64 << 10,
    }
    .run(seed(), dbc_target);
    print("dbc", n, bytes, &r);
    assert!(r.failures.is_empty(), "{:?}", r.failures);
}

fn candump_target(input: &[u8]) -> Result<Signature, String> {
    let text = String::from_utf8_lossy(input);
    // The set of line classes seen, not their sequence.
    let mut sig = std::collections::BTreeSet::new();
    for line in text.lines().take(50) {
        match candump::parse_line(line) {
            Err(e) => {
                let e = e.to_string();
                sig.insert(if e.contains("remote") {
                    "R".to_string()
                } else if e.contains("more than 8") {
                    "8".to_string()
                } else {
                    "e".to_string()
                });
            }
            Ok(None) => {
                sig.insert("_".to_string());
            }
            Ok(Some(l)) => {
                // What parses prints back to a line that parses to the same frame.
                let again = candump::parse_line(&candump::format_frame(&l.frame))
                    .map_err(|e| format!("{line:?} printed back does not parse: {e}"))?
                    .ok_or_else(|| format!("{line:?} printed back is empty"))?;
                if again.frame != l.frame {
                    return Err(format!("{line:?}: {:?} then {:?}", l.frame, again.frame));
                }
                if let Some(t) = l.t_s {
                    let logged = candump::format_log_line(t, "vcan0", &l.frame);
                    let back = candump::parse_line(&logged)
                        .map_err(|e| format!("{logged:?}: {e}"))?
                        .ok_or("empty")?;
                    if back.frame != l.frame {
                        return Err(format!("{logged:?} changed the frame"));
                    }
                }
                sig.insert(format!(
                    "{}{}{}{}",
                    l.frame.extended as u8,
                    l.frame.len.min(9),
                    l.t_s.is_some() as u8,
                    l.iface.is_some() as u8
                ));
            }
        }
    }
    Ok(sig.into_iter().collect::<Vec<_>>().join("|"))
}

fn candump_seeds() -> Vec<Vec<u8>> {
    let mut v = files(&["tests/fuzz"], "log");
    let mut rng = Rng(42);
    // Lines as the bench writes them, for a spread of IDs and lengths.
    for k in 0..20 {
        let ext = k % 3 == 0;
        let id = rng.next() as u32 & if ext { 0x1FFF_FFFF } else { 0x7FF };
        let data = rng.bytes(k % 9);
        let f = Frame::new(id, ext, &data);
        v.push(candump::format_log_line(1.7e9 + k as f64 * 1e-3, "vcan0", &f).into_bytes());
        v.push(candump::format_frame(&f).into_bytes());
    }
    v
}

#[test]
fn fuzz_the_candump_parser_round_trip() {
    let seeds = candump_seeds();
    let bytes = seeds.iter().map(Vec::len).sum();
    let n = seeds.len();
    let r = Fuzzer {
        name: "candump",
        corpus: seeds,
        seeds: n,
        tokens: CANDUMP_TOKENS,
        max_len: 4096,
    }
    .run(seed(), candump_target);
    print("candump", n, bytes, &r);
    assert!(r.failures.is_empty(), "{:?}", r.failures);
}

#[test]
fn fuzz_the_frame_decoder_and_monitor() {
    // The input is the frame stream itself: (message pick, length, payload) drawn from it.
    let dbs: Vec<Database> = ["dbc/bsg_p0.dbc", "dbc/examples/acme_bsg48_mcu.dbc"]
        .iter()
        .chain(
            [
                "tests/dbc/foreign_mixed.dbc",
                "tests/dbc/foreign_j1939.dbc",
                "tests/dbc/e2e_schemes.dbc",
            ]
            .iter(),
        )
        .map(|p| Database::load(Path::new(p)).unwrap())
        // Every configured scheme, the 16- and 32-bit CRCs among them.
        .chain(std::iter::once(
            bsg_hil::config::Scenario::load(Path::new("tests/dbc/e2e_schemes.toml"), &[])
                .unwrap()
                .load_dbc()
                .unwrap(),
        ))
        .collect();
    let dbs = Arc::new(dbs);
    let seeds: Vec<Vec<u8>> = (0..16u8).map(|k| vec![k; 64]).collect();
    let n = seeds.len();
    let d = dbs.clone();
    let r = Fuzzer {
        name: "frames",
        corpus: seeds,
        seeds: n,
        tokens: &["\u{0}", "\u{7f}", "\u{ff}", "\u{1}"],
        max_len: 4096,
    }
    .run(seed(), move |input: &[u8]| {
        let mut sig = std::collections::BTreeSet::new();
        for (di, db) in d.iter().enumerate() {
            let mut mon = Monitor::new(db, MonitorConfig::default());
            let mut out = vec![0.0; 64];
            for (k, chunk) in input.chunks(10).enumerate() {
                let m = &db.messages[chunk[0] as usize % db.messages.len()];
                let len =
                    chunk
                        .get(1)
                        .map_or(m.size, |&l| if l < 32 { l as usize % 65 } else { m.size });
                let mut payload = chunk.get(2..).unwrap_or(&[]).to_vec();
                payload.resize(len, 0xA5);
                let t = k as f64 * 1e-3;
                let v = feed(&mut mon, db, m, t, (m.id, m.extended), &payload, &mut out)?;
                sig.insert(match v {
                    Verdict::Accepted => format!("{di}a{}", m.name),
                    Verdict::Rejected(why) => format!("{di}r{why:?}"),
                    Verdict::Unknown => format!("{di}u"),
                });
            }
        }
        Ok(sig.into_iter().collect::<Vec<_>>().join("|"))
    });
    print("frames", n, n * 64, &r);
    assert!(r.failures.is_empty(), "{:?}", r.failures);
}

/// Every input a fuzz run (or a review) once broke the loader with, kept fixed.
#[test]
fn regressions_stay_fixed() {
    let dir = Path::new("tests/fuzz/regressions");
    let mut n = 0;
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        let input = std::fs::read(&p).unwrap();
        match p.extension().and_then(|e| e.to_str()) {
            Some("dbc") => {
                dbc_target(&input).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            }
            Some("log") => {
                candump_target(&input).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            }
            _ => continue,
        }
        n += 1;
    }
    assert!(n > 0, "no regression inputs in {}", dir.display());
}
