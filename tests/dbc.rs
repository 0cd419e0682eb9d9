//! The DBC contract in Rust: the codec against hand-computed bit layouts, E2E, the receive
//! monitor on scripted frame streams with time passed in, hostile DBC files, and random input.

mod common;
use common::Rng;

use std::path::Path;

use bsg_hil::bus::Frame;
use bsg_hil::dbc::monitor::{Monitor, MonitorConfig, Reject, Verdict};
use bsg_hil::dbc::tx::TxScheduler;
use bsg_hil::dbc::{codec, e2e, Database, DbcError};

fn bench_db() -> Database {
    Database::load(Path::new("dbc/bsg_p0.dbc")).expect("bench DBC loads")
}

fn foreign_db() -> Database {
    Database::load(Path::new("tests/dbc/foreign_mixed.dbc")).expect("foreign DBC loads")
}

#[test]
fn bench_dbc_timing_and_e2e_come_from_attributes() {
    let db = bench_db();
    let (_, m) = db.by_name("ECU_TorqueReq").unwrap();
    assert_eq!(
        (m.id, m.size, m.cycle_s, m.timeout_s),
        (0x100, 4, Some(0.001), Some(0.005))
    );
    assert_eq!(m.e2e_data_id, Some(0x1100));
    assert_eq!(m.signals[m.counter.unwrap()].name, "Counter");
    assert_eq!(m.signals[m.crc.unwrap()].name, "CRC");
    // Non-cyclic send type: no cycle even though the default send type is cyclic.
    let (_, c) = db.by_name("BENCH_Control").unwrap();
    assert_eq!(
        (c.cycle_s, c.send_type.as_deref()),
        (None, Some("Spontaneous"))
    );
    // Bus load: worst-case stuffed frames, 95 bits (DLC 4) and 135 bits (DLC 8).
    let expect = (95.0 + 135.0) / 1e-3 + (95.0 + 135.0 + 135.0) / 10e-3 + (135.0 + 95.0) / 20e-3;
    assert!((db.bus_load(1e6) - expect / 1e6).abs() < 1e-12);
}

#[test]
fn intel_and_motorola_layouts_match_hand_computed_bytes() {
    let db = foreign_db();
    let (_, m) = db.by_name("Motorola_Mixed").unwrap();
    let mut data = [0u8; 8];
    // SpeedBE 7|16@0+: MSB in byte 0 bit 7, LSB in byte 1 bit 0: raw 0x1234 → 12 34.
    let s = &m.signals[m.signal_index("SpeedBE").unwrap()];
    codec::insert_raw(s, 0x1234, &mut data, 8);
    assert_eq!(&data[..2], &[0x12, 0x34]);
    // OddBE 28|13@0-: byte 3 bits 4..0 are the top 5 bits, byte 4 the low 8: raw 0x1ABC.
    let o = &m.signals[m.signal_index("OddBE").unwrap()];
    codec::insert_raw(o, 0x1ABC, &mut data, 8);
    assert_eq!(data[3] & 0x1F, 0x1A);
    assert_eq!(data[4], 0xBC);
    assert_eq!(codec::extract_raw(o, &data, 8), 0x1ABC);
    // Signed: 0x1ABC in 13 bits is negative: 0x1ABC − 0x2000.
    assert_eq!(codec::raw_to_physical(o, 0x1ABC), (0x1ABC - 0x2000) as f64);
    // LowLE 48|12@1- (0.25, 10): raw 0xFFF = −1 → 9.75; bytes 6 = FF, 7 low nibble = F.
    let l = &m.signals[m.signal_index("LowLE").unwrap()];
    codec::insert_raw(l, 0xFFF, &mut data, 8);
    assert_eq!((data[6], data[7] & 0x0F), (0xFF, 0x0F));
    assert_eq!(
        codec::raw_to_physical(l, codec::extract_raw(l, &data, 8)),
        9.75
    );
    // A 64-bit big-endian signal is the payload read as one big-endian word.
    let (_, w) = db.by_name("Full64BE").unwrap();
    let d = [1, 2, 3, 4, 5, 6, 7, 8];
    assert_eq!(
        codec::extract_raw(&w.signals[0], &d, 8),
        0x0102_0304_0506_0708
    );
}

#[test]
fn encode_decode_round_trip_and_refuse_out_of_range() {
    let db = foreign_db();
    let (_, m) = db.by_name("Extended_Floats").unwrap();
    let mut data = [0u8; 64];
    codec::encode(m, &[-12.5, 100.5], &mut data).unwrap();
    let mut out = [0.0; 2];
    codec::decode(m, &data, &mut out);
    assert_eq!(out, [-12.5, 100.5]);
    let (_, mx) = db.by_name("Muxed").unwrap();
    // Page 1 selects P1_*; P0_* are not written and decode as absent (NaN).
    let vals = [1.0, 0.0, 0.0, -40.0, 1013.25, 7.0];
    codec::encode(mx, &vals, &mut data).unwrap();
    let mut out = [0.0; 6];
    codec::decode(mx, &data, &mut out);
    assert!(out[1].is_nan() && out[2].is_nan());
    assert_eq!((out[0], out[3], out[5]), (1.0, -40.0, 7.0));
    assert!((out[4] - 1013.25).abs() < 0.005);
    // Out of range and non-finite are errors, never a wrap.
    let bench = bench_db();
    let (_, t) = bench.by_name("ECU_TorqueReq").unwrap();
    let ti = t.signal_index("TorqueReq").unwrap();
    let mut v = vec![0.0; t.signals.len()];
    v[ti] = 150.0;
    assert!(matches!(
        codec::encode(t, &v, &mut data),
        Err(codec::EncodeError::OutOfRange { .. })
    ));
    v[ti] = f64::NAN;
    assert!(matches!(
        codec::encode(t, &v, &mut data),
        Err(codec::EncodeError::NotFinite(_))
    ));
    v[ti] = -99.99;
    codec::encode(t, &v, &mut data).unwrap();
    let mut out = vec![0.0; t.signals.len()];
    codec::decode(t, &data, &mut out);
    assert!((out[ti] + 99.99).abs() < 0.005);
}

/// A stream of INV_Status frames, one per ms, with a few scripted faults.
struct Stream {
    sched: TxScheduler,
    db: Database,
    mi: usize,
}

impl Stream {
    fn new() -> Self {
        let db = bench_db();
        let (mi, _) = db.by_name("INV_Status").unwrap();
        Stream {
            sched: TxScheduler::new(&db, &["INV_Status"], 0.0).unwrap(),
            db,
            mi,
        }
    }
    fn frame(&mut self, speed_rpm: f64) -> Frame {
        let m = &self.db.messages[self.mi];
        let mut v = vec![0.0; m.signals.len()];
        v[m.signal_index("BsgSpeed").unwrap()] = speed_rpm;
        let mut f = Frame::new(0, false, &[]);
        self.sched.build(self.mi, &v, &mut f).unwrap();
        f
    }
}

#[test]
fn monitor_counts_exactly_the_injected_faults_and_debounces_validity() {
    let mut s = Stream::new();
    let mi = s.mi;
    let mut mon = Monitor::new(&s.db, MonitorConfig::default());
    let mut t = 0.0;
    let feed = |mon: &mut Monitor, t: f64, f: &Frame| {
        mon.poll(t);
        mon.on_frame(t, f.id, f.extended, f.payload())
    };
    // Start-up: the first frame syncs, the second makes the message valid (sync_frames = 2).
    let f = s.frame(100.0);
    assert_eq!(feed(&mut mon, t, &f), Verdict::Accepted);
    assert!(!mon.valid(mi, t), "one frame is not enough");
    for _ in 0..5 {
        t += 1e-3;
        let f = s.frame(100.0);
        assert_eq!(feed(&mut mon, t, &f), Verdict::Accepted);
    }
    assert!(mon.valid(mi, t));
    // 1. One dropped frame: the next one skips a counter value: rejected (a skip is not valid),
    //    the message invalid but still usable on the last accepted values.
    t += 1e-3;
    let _dropped = s.frame(100.0);
    t += 1e-3;
    let f = s.frame(100.0);
    assert_eq!(
        feed(&mut mon, t, &f),
        Verdict::Rejected(Reject::CounterJump)
    );
    assert!(!mon.valid(mi, t) && mon.usable(mi, t));
    for _ in 0..2 {
        t += 1e-3;
        let f = s.frame(100.0);
        assert_eq!(feed(&mut mon, t, &f), Verdict::Accepted);
    }
    assert!(mon.valid(mi, t));
    // 2. A late frame (4 ms, inside the 5 ms timeout): accepted, no timeout; and a skip tolerated
    //    by a larger max_delta_counter is accepted with the lost frame counted (checked below
    //    on a second monitor).
    t += 4e-3;
    let f = s.frame(100.0);
    assert_eq!(feed(&mut mon, t, &f), Verdict::Accepted);
    // 3. A repeated counter (the same frame again).
    t += 1e-3;
    assert_eq!(
        feed(&mut mon, t, &f),
        Verdict::Rejected(Reject::CounterRepeat)
    );
    assert!(!mon.valid(mi, t), "a rejected last frame makes it invalid");
    // Regained after two good frames.
    t += 1e-3;
    let f = s.frame(100.0);
    assert_eq!(feed(&mut mon, t, &f), Verdict::Accepted);
    assert!(!mon.valid(mi, t));
    t += 1e-3;
    let f = s.frame(100.0);
    assert_eq!(feed(&mut mon, t, &f), Verdict::Accepted);
    assert!(mon.valid(mi, t));
    // 4. A bad CRC (one payload bit flipped).
    t += 1e-3;
    let mut f = s.frame(100.0);
    f.data[3] ^= 0x10;
    assert_eq!(feed(&mut mon, t, &f), Verdict::Rejected(Reject::CrcError));
    // The values of the bad frame were not taken.
    let si = s.db.messages[mi].signal_index("BsgSpeed").unwrap();
    assert_eq!(mon.values(mi)[si], 100.0);
    // 5. A wrong DLC.
    t += 1e-3;
    let f = s.frame(100.0);
    let short = Frame::new(f.id, false, &f.payload()[..7]);
    assert_eq!(
        feed(&mut mon, t, &short),
        Verdict::Rejected(Reject::WrongDlc)
    );
    // Good frames again; the counter skipped the CRC-broken frame and the DLC-broken one
    // (neither advanced it), so the next is a delta of 3: a jump, then resync.
    t += 1e-3;
    let f = s.frame(100.0);
    assert_eq!(
        feed(&mut mon, t, &f),
        Verdict::Rejected(Reject::CounterJump)
    );
    for _ in 0..2 {
        t += 1e-3;
        let f = s.frame(100.0);
        assert_eq!(feed(&mut mon, t, &f), Verdict::Accepted);
    }
    assert!(mon.valid(mi, t));
    // 6. Out of range: a spoofed value outside [-30000, 30000] rpm (raw fits in 18 bits).
    t += 1e-3;
    let mut f = s.frame(100.0);
    let m = &s.db.messages[mi];
    codec::insert_raw(&m.signals[si], 125_000, &mut f.data, 8); // 125 000 × 0.25 = 31 250 rpm
    let counter = codec::extract_raw(&m.signals[m.counter.unwrap()], &f.data, 8) as u8;
    e2e::protect(m, &mut f.data, counter);
    assert_eq!(feed(&mut mon, t, &f), Verdict::Rejected(Reject::OutOfRange));
    // 7. Silence: the timeout (5 ms) is counted once.
    for k in 1..=20 {
        mon.poll(t + k as f64 * 1e-3);
    }
    t += 20e-3;
    assert!(!mon.valid(mi, t));
    let c = *mon.counts(mi);
    assert!(!mon.usable(mi, t), "stale past the timeout");
    assert_eq!(c.timeouts, 1);
    assert_eq!(c.frames_lost, 0);
    assert_eq!(
        (
            c.counter_repeat,
            c.crc_error,
            c.wrong_dlc,
            c.counter_jump,
            c.out_of_range
        ),
        (1, 1, 1, 2, 1)
    );
    assert_eq!(c.rejected(), 6);
    // After a timeout the counter resyncs on the next frame: two frames to valid again.
    for _ in 0..2 {
        t += 1e-3;
        let f = s.frame(50.0);
        assert_eq!(feed(&mut mon, t, &f), Verdict::Accepted);
    }
    assert!(mon.valid(mi, t));
    assert_eq!(mon.values(mi)[si], 50.0);
    // With max_delta_counter = 2 one skipped frame is tolerated and counted lost.
    let mut lenient = Monitor::new(
        &s.db,
        MonitorConfig {
            max_delta_counter: 2,
            ..MonitorConfig::default()
        },
    );
    let (a, _, b) = (s.frame(1.0), s.frame(1.0), s.frame(1.0));
    assert_eq!(
        lenient.on_frame(0.0, a.id, false, a.payload()),
        Verdict::Accepted
    );
    assert_eq!(
        lenient.on_frame(2e-3, b.id, false, b.payload()),
        Verdict::Accepted
    );
    assert_eq!(lenient.counts(mi).frames_lost, 1);
    // Unknown IDs are counted.
    assert_eq!(mon.on_frame(t, 0x555, false, &[0; 8]), Verdict::Unknown);
    assert_eq!(mon.unknown_ids, 1);
}

#[test]
fn tx_schedule_keeps_absolute_deadlines_and_fills_e2e() {
    let db = bench_db();
    let mut tx = TxScheduler::new(&db, &["ECU_TorqueReq", "ECU_EngineCmd"], 0.0).unwrap();
    let (ti, tm) = db.by_name("ECU_TorqueReq").unwrap();
    let mut count = [0usize; 2];
    let mut counters = Vec::new();
    // 100 ms in 0.25 ms steps with a jittery caller.
    for k in 0..400 {
        let t = k as f64 * 0.25e-3 + if k % 7 == 0 { 0.1e-3 } else { 0.0 };
        while let Some(mi) = tx.due(t, 1e-9) {
            let mut f = Frame::new(0, false, &[]);
            tx.build(mi, &vec![0.0; db.messages[mi].signals.len()], &mut f)
                .unwrap();
            assert!(e2e::crc_ok(&db.messages[mi], f.payload()));
            if mi == ti {
                count[0] += 1;
                counters.push(codec::extract_raw(
                    &tm.signals[tm.counter.unwrap()],
                    f.payload(),
                    4,
                ));
            } else {
                count[1] += 1;
            }
        }
    }
    assert_eq!(
        count,
        [100, 10],
        "1 ms and 10 ms over 100 ms, no drift, no bursts"
    );
    assert!(
        counters.windows(2).all(|w| (w[0] + 1) % 16 == w[1]),
        "counter 0..15 wrapping"
    );
    assert!(tx.report().iter().all(|r| r.skipped == 0));
}

fn load_text(text: &[u8]) -> Result<Database, DbcError> {
    Database::from_bytes(Path::new("test.dbc"), text)
}

fn expect_invalid(text: &str, needle: &str) {
    match load_text(text.as_bytes()) {
        Err(e) => assert!(e.to_string().contains(needle), "{needle:?} not in: {e}"),
        Ok(_) => panic!("accepted: {text}"),
    }
}

#[test]
fn hostile_dbc_files_are_errors_with_lines() {
    let head = "VERSION \"\"\nNS_ :\nBS_:\nBU_: A\n";
    expect_invalid(
        &format!("{head}BO_ 1 M: 2 A\n SG_ S : 12|8@1+ (1,0) [0|0] \"\" A\n"),
        "test.dbc:6: signal M.S: bits 12|8 do not fit",
    );
    expect_invalid(&format!("{head}BO_ 1 M: 8 A\n SG_ S : 0|8@1+ (1,0) [0|0] \"\" A\n SG_ T : 4|8@1+ (1,0) [0|0] \"\" A\n"), "overlaps");
    expect_invalid(
        &format!("{head}BO_ 1 M: 8 A\n SG_ S : 0|65@1+ (1,0) [0|0] \"\" A\n"),
        "size 65",
    );
    expect_invalid(&format!("{head}BO_ 1 M: 200 A\n"), "exceeds 64");
    expect_invalid(&format!("{head}BO_ 4000 M: 8 A\n"), "exceeds 11 bits");
    expect_invalid(
        &format!("{head}BO_ 1 M: 8 A\n SG_ S : 0|8@1+ (0,0) [0|0] \"\" A\n"),
        "factor 0",
    );
    expect_invalid(
        &format!("{head}BO_ 1 M: 8 A\nBO_ 1 N: 8 A\n"),
        // At the second definition, naming the first.
        "test.dbc:6: message N: ID 0x1 defined twice (message M has it, line 5)",
    );
    expect_invalid(
        &format!("{head}BO_ 1 M: 8 A\n SG_ S : 0|8@1+ (1,0) [5|1] \"\" A\n"),
        "range",
    );
    // Motorola signal running off the start of the frame.
    expect_invalid(
        &format!("{head}BO_ 1 M: 2 A\n SG_ S : 15|24@0+ (1,0) [0|0] \"\" A\n"),
        "do not fit",
    );
    // Truncated mid-statement: a syntax error with a line.
    let full = std::fs::read_to_string("dbc/bsg_p0.dbc").unwrap();
    let cut = &full[..full.find("SG_ TorqueReq").unwrap() + 10];
    match load_text(cut.as_bytes()) {
        Err(DbcError::Syntax { line, .. }) => assert!(line > 0),
        other => panic!("{other:?}"),
    }
    // Binary garbage.
    assert!(load_text(&[0x00, 0xFF, 0x13, 0x37, 0x00]).is_err());
    assert!(load_text(b"\xDE\xAD\xBE\xEF BO_ BO_ SG_ :::").is_err());
}

#[test]
fn dbc_the_bench_would_misread_is_refused_with_the_line() {
    let head = "VERSION \"\"\nNS_ :\nBS_:\nBU_: A\n";
    // cantools refuses both: bit 31 marks extended, and 29 bits is all CAN has.
    expect_invalid(
        &format!("{head}BO_ {} M: 8 A\n", (1u64 << 31) | (1 << 29)),
        "test.dbc:5: message M: extended ID 0x20000000 exceeds 29 bits",
    );
    // can-dbc truncates a standard ID to 16 bits; 70000 must not become 0x1170.
    expect_invalid(
        &format!("{head}BO_ 70000 M: 8 A\n"),
        "test.dbc:5: message M: standard ID 0x11170",
    );
    expect_invalid(
        &format!("{head}BO_ 1 M: 8 A\n SG_ S : 0|8@1+ (1,0) [0|0] \"\" A\n SG_ S : 8|8@1+ (1,0) [0|0] \"\" A\n"),
        "test.dbc:7: signal M.S: defined twice",
    );
    let attrs = |defs: &str, vals: &str| {
        format!("{head}BO_ 1 M: 8 A\n SG_ S : 0|8@1+ (1,0) [0|0] \"\" A\n\n{defs}\n{vals}\n")
    };
    let int_defs = "BA_DEF_ BO_ \"GenMsgCycleTime\" INT 0 65535;\nBA_DEF_ BO_ \"GenMsgTimeoutTime\" INT 0 65535;";
    expect_invalid(
        &attrs(
            "BA_DEF_ BO_ \"GenMsgCycleTime\" STRING ;",
            "BA_ \"GenMsgCycleTime\" BO_ 1 \"ten\";",
        ),
        "test.dbc:9: GenMsgCycleTime of message M is a string",
    );
    expect_invalid(
        &attrs(int_defs, "BA_ \"GenMsgCycleTime\" BO_ 1 -10;"),
        "test.dbc:10: GenMsgCycleTime of message M is -10 ms",
    );
    expect_invalid(
        &attrs(int_defs, "BA_ \"GenMsgCycleTime\" BO_ 1 1000000000;"),
        "test.dbc:10: GenMsgCycleTime of message M is 1000000000 ms, over",
    );
    // An INT attribute with a fraction: CANoe and cantools read another cycle than 10.5 ms.
    expect_invalid(
        &attrs(int_defs, "BA_ \"GenMsgCycleTime\" BO_ 1 10.5;"),
        "test.dbc:10: GenMsgCycleTime of message M is 10.5 ms, not a whole number",
    );
    // Defined FLOAT, a fraction is what it says.
    let float_defs = "BA_DEF_ BO_ \"GenMsgCycleTime\" FLOAT 0 65535;";
    let d = load_text(attrs(float_defs, "BA_ \"GenMsgCycleTime\" BO_ 1 10.5;").as_bytes()).unwrap();
    assert_eq!(d.messages[0].cycle_s, Some(0.0105));
    // A default applies to every message: the error names the default's line.
    expect_invalid(
        &attrs(int_defs, "BA_DEF_DEF_ \"GenMsgTimeoutTime\" -1;"),
        "test.dbc:10: GenMsgTimeoutTime of message M is -1 ms",
    );
    expect_invalid(
        &attrs(
            int_defs,
            "BA_ \"GenMsgCycleTime\" BO_ 1 10;\nBA_ \"GenMsgTimeoutTime\" BO_ 1 5;",
        ),
        // At the timeout's BA_ line (11), not the message's.
        "test.dbc:11: message M: timeout 5 ms is shorter than its cycle 10 ms",
    );
    let send_type = "BA_DEF_ BO_ \"GenMsgSendType\" ENUM \"Cyclic\",\"Spontaneous\";";
    expect_invalid(
        &attrs(send_type, "BA_ \"GenMsgSendType\" BO_ 1 7;"),
        "test.dbc:9: message M: GenMsgSendType 7 is not an index of its 2 labels",
    );
    expect_invalid(
        &attrs(
            "BA_DEF_ SG_ \"E2ESignalType\" ENUM \"None\",\"Counter\",\"CRC\";",
            "BA_ \"E2ESignalType\" SG_ 1 S 3;",
        ),
        "test.dbc:6: signal M.S: E2ESignalType 3 is not an index of its 3 labels",
    );
    // What is in range loads, and means what it says.
    let db = load_text(
        attrs(
            &format!("{int_defs}\n{send_type}"),
            "BA_ \"GenMsgCycleTime\" BO_ 1 10;\nBA_ \"GenMsgTimeoutTime\" BO_ 1 50;\nBA_ \"GenMsgSendType\" BO_ 1 0;",
        )
        .as_bytes(),
    )
    .expect("valid attributes load");
    let m = &db.messages[0];
    assert_eq!((m.cycle_s, m.timeout_s), (Some(0.01), Some(0.05)));
    assert_eq!(m.send_type.as_deref(), Some("Cyclic"));
    // The largest extended ID and the pseudo message CANdb++ writes for unassigned signals load.
    let db = load_text(
        format!(
            "{head}BO_ {} M: 8 A\nBO_ 3221225472 VECTOR__INDEPENDENT_SIG_MSG: 0 Vector__XXX\n",
            (1u64 << 31) | 0x1FFF_FFFF
        )
        .as_bytes(),
    )
    .expect("29-bit ID loads");
    assert_eq!(
        (db.messages[0].id, db.messages[0].extended),
        (0x1FFF_FFFF, true)
    );
}

#[test]
fn random_bytes_and_mutated_files_never_panic_the_loader() {
    let mut rng = Rng(0x5EED_1234_ABCD_0001);
    let base = std::fs::read("dbc/bsg_p0.dbc").unwrap();
    for i in 0..300 {
        let bytes: Vec<u8> = match i % 3 {
            0 => (0..rng.below(400)).map(|_| rng.next() as u8).collect(),
            1 => base[..rng.below(base.len())].to_vec(),
            _ => {
                let mut b = base.clone();
                for _ in 0..1 + rng.below(8) {
                    let k = rng.below(b.len());
                    b[k] = b"0123456789|@+-:;\"() BOSG_x\n"[rng.below(27)];
                }
                b
            }
        };
        // Must return, Ok or Err; a panic fails the test.
        let _ = load_text(&bytes);
    }
}

#[test]
fn random_frames_never_panic_the_decoder_or_monitor() {
    let mut rng = Rng(0xC0FF_EE00_1234_5678);
    for db in [bench_db(), foreign_db()] {
        let mut mon = Monitor::new(&db, MonitorConfig::default());
        let mut out = vec![0.0; 64];
        for k in 0..20_000 {
            let m = &db.messages[rng.below(db.messages.len())];
            let len = if rng.below(4) == 0 {
                rng.below(9)
            } else {
                m.size
            };
            let payload: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
            let id = if rng.below(10) == 0 {
                rng.next() as u32 & 0x7FF
            } else {
                m.id
            };
            let v = mon.on_frame(k as f64 * 1e-4, id, m.extended, &payload);
            if len == m.size {
                codec::decode(m, &payload, &mut out);
            }
            // A random payload passes the CRC about 1 time in 256; never more than that by much.
            let _ = v;
            mon.poll(k as f64 * 1e-4);
        }
        let rejected: u64 = (0..db.messages.len())
            .map(|i| mon.counts(i).rejected())
            .sum();
        let received: u64 = (0..db.messages.len()).map(|i| mon.counts(i).received).sum();
        assert!(received > 0 && rejected > 0);
    }
}

/// A DBC of `n` messages as a vendor's file has them: extended IDs past the 11-bit range, two
/// signals each, cycle and timeout attributes, an E2E signal attribute and a value table.
fn generated_dbc(n: usize) -> String {
    let mut s = String::from("VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: ECU INV\n\n");
    for i in 0..n {
        let raw = (1u64 << 31) | (0x18FF_0000 + i as u64);
        s += &format!(
            "BO_ {raw} M{i}: 8 ECU\n SG_ S{i}a : 0|16@1+ (0.1,0) [0|6553.5] \"Nm\" INV\n SG_ S{i}b : 16|8@1+ (1,0) [0|255] \"\" INV\n\n"
        );
    }
    s += "BA_DEF_ BO_ \"GenMsgCycleTime\" INT 0 65535;\nBA_DEF_ BO_ \"GenMsgTimeoutTime\" INT 0 65535;\n";
    s += "BA_DEF_ SG_ \"E2ESignalType\" ENUM \"None\",\"Counter\",\"CRC\";\n";
    s += "BA_DEF_DEF_ \"GenMsgCycleTime\" 0;\nBA_DEF_DEF_ \"E2ESignalType\" \"None\";\n";
    for i in 0..n {
        let raw = (1u64 << 31) | (0x18FF_0000 + i as u64);
        s += &format!(
            "BA_ \"GenMsgCycleTime\" BO_ {raw} 10;\nBA_ \"GenMsgTimeoutTime\" BO_ {raw} 30;\nBA_ \"E2ESignalType\" SG_ {raw} S{i}b 0;\n"
        );
    }
    for i in 0..n {
        let raw = (1u64 << 31) | (0x18FF_0000 + i as u64);
        s += &format!("VAL_ {raw} S{i}b 0 \"off\" 1 \"on\" 2 \"fault\";\n");
    }
    s
}

/// Loading is linear in the file's size: a file ten times larger takes about ten times longer.
/// Timed as a ratio in one run (the machine is shared; absolute times mean little), the best of
/// five loads each. can-dbc's own lookups, one list scan per message, made it quadratic (a ratio
/// near 100: 10 000 messages took 10 s); linear with allocation and cache effects measures 10
/// to 14 here, so 30 separates the two with room for a busy machine.
#[test]
fn dbc_loading_is_linear_in_the_file_size() {
    let (small, large) = (generated_dbc(1_000), generated_dbc(10_000));
    let best = |text: &str| {
        (0..5)
            .map(|_| {
                let t = std::time::Instant::now();
                let db = load_text(text.as_bytes()).expect("generated DBC loads");
                let dt = t.elapsed().as_secs_f64();
                assert_eq!(db.messages[db.messages.len() - 1].cycle_s, Some(0.01));
                dt
            })
            .fold(f64::INFINITY, f64::min)
    };
    let (t_small, t_large) = (best(&small), best(&large));
    let ratio = t_large / t_small;
    println!(
        "DBC load: 1 000 messages ({} kB) {:.1} ms, 10 000 messages ({} kB) {:.1} ms, ratio {ratio:.1}",
        small.len() / 1000,
        t_small * 1e3,
        large.len() / 1000,
        t_large * 1e3
    );
    assert!(
        ratio < 30.0,
        "load time grows faster than the file: ratio {ratio:.1}"
    );
}

/// Found in review: a tab after a keyword, an escaped quote in a string and a `//` comment
/// with a lone quote must neither hide a bad ID from the line index nor move its lines.
#[test]
fn tabs_escaped_quotes_and_comments_do_not_hide_a_bad_id() {
    for (f, want) in [
        (
            "tests/fuzz/regressions/dbc-tab-and-escaped-quote.dbc",
            ":12: message X: standard ID 0x10001",
        ),
        (
            "tests/fuzz/regressions/dbc-comment-with-a-lone-quote.dbc",
            ":14: message X: standard ID 0x11170",
        ),
    ] {
        let e = Database::load(Path::new(f)).expect_err(f).to_string();
        assert!(e.contains(want), "{e}");
    }
}

/// Found by tests/fuzz.rs: lines inside a comment that spans lines are text. One that starts
/// like an attribute with an unclosed quote panicked the line index; one that reads like a
/// message with a bad ID refused a valid file.
#[test]
fn lines_of_a_multi_line_comment_are_not_statements() {
    for f in [
        "tests/fuzz/regressions/dbc-unclosed-attribute-quote.dbc",
        "tests/fuzz/regressions/dbc-statements-inside-a-comment.dbc",
    ] {
        let db = Database::load(Path::new(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert_eq!(db.messages.len(), 1, "{f}");
        assert_eq!(db.messages[0].line, 9, "{f}");
    }
}

/// The attack of a node that watched the bus: between two genuine torque requests it sends the
/// next counter with a valid CRC and 60 N m. E2E cannot tell (the spoof is a well-formed frame);
/// the genuine frame that follows repeats that counter with another payload, which no single
/// sender does. Detected at the second frame, answered as configured.
#[test]
fn a_second_sender_is_detected_at_the_second_frame_and_answered_as_configured() {
    use bsg_hil::dbc::monitor::SecondSender;
    let db = bench_db();
    let (mi, m) = db.by_name("ECU_TorqueReq").unwrap();
    let frame = |torque: f64, counter: u8| {
        let mut v = vec![0.0; m.signals.len()];
        v[m.signal_index("TorqueReq").unwrap()] = torque;
        v[m.signal_index("OpMode").unwrap()] = 2.0;
        v[m.signal_index("Enable").unwrap()] = 1.0;
        let mut data = [0u8; 64];
        codec::encode(m, &v, &mut data).unwrap();
        e2e::protect(m, &mut data[..m.size], counter);
        data[..m.size].to_vec()
    };
    let ti = m.signal_index("TorqueReq").unwrap();
    for mode in [
        SecondSender::Report,
        SecondSender::Reject,
        SecondSender::Fault,
    ] {
        let mut mon = Monitor::new(
            &db,
            MonitorConfig {
                second_sender: mode,
                ..MonitorConfig::default()
            },
        );
        // 20 genuine frames at 1 ms, 10 N m: usable, no intrusion.
        for k in 0..20u8 {
            let t = f64::from(k) * 1e-3;
            assert_eq!(
                mon.on_frame(t, m.id, false, &frame(10.0, k % 16)),
                Verdict::Accepted
            );
        }
        assert!(mon.usable(mi, 0.0195) && !mon.take_intrusion(mi));
        // The spoof, 0.3 ms after genuine frame 19, with counter 20 and a valid CRC: accepted
        // (nothing yet tells it from the genuine sender).
        let spoof_t = 0.0193;
        assert_eq!(
            mon.on_frame(spoof_t, m.id, false, &frame(60.0, 20 % 16)),
            Verdict::Accepted
        );
        assert_eq!(mon.counts(mi).intrusion_second_sender, 0);
        // Genuine frame 20: the same counter, another payload. Detected.
        let v = mon.on_frame(0.020, m.id, false, &frame(10.0, 20 % 16));
        assert_eq!(v, Verdict::Rejected(Reject::CounterRepeat));
        assert_eq!(mon.counts(mi).intrusion_second_sender, 1, "{mode:?}");
        assert_eq!(mon.counts(mi).counter_repeat, 1);
        match mode {
            SecondSender::Report => {
                // Counted only: the spoof's 60 N m stays the value until the next good frame.
                assert!(mon.usable(mi, 0.0201) && !mon.take_intrusion(mi));
                assert_eq!(mon.values(mi)[ti], 60.0);
            }
            SecondSender::Reject | SecondSender::Fault => {
                // Out of use at once: neither frame's torque may be applied.
                assert!(!mon.usable(mi, 0.0201) && !mon.valid(mi, 0.0201));
                assert_eq!(mon.take_intrusion(mi), mode == SecondSender::Fault);
                assert!(!mon.take_intrusion(mi), "told once");
                // The attack goes on (spoof 0.3 ms after each genuine frame): every genuine
                // frame is another detection, nothing is accepted, the message stays out of use.
                for k in 21..30u8 {
                    let t = f64::from(k) * 1e-3;
                    mon.on_frame(t - 0.0007, m.id, false, &frame(60.0, k % 16));
                    mon.on_frame(t, m.id, false, &frame(10.0, k % 16));
                    assert!(!mon.usable(mi, t + 1e-4), "{mode:?} at {t}");
                }
                assert_eq!(mon.counts(mi).intrusion_second_sender, 10);
                // Quiet again: after one timeout (5 ms) without an intrusion and two clean
                // frames the genuine loop is back.
                let mut back = None;
                for k in 30..45u8 {
                    let t = f64::from(k) * 1e-3;
                    mon.on_frame(t, m.id, false, &frame(10.0, k % 16));
                    mon.poll(t);
                    if back.is_none() && mon.usable(mi, t) {
                        back = Some(t);
                    }
                }
                let back = back.expect("usable again");
                assert!((0.034..=0.037).contains(&back), "{back}");
                assert_eq!(mon.values(mi)[ti], 10.0);
                assert!(mon.counts(mi).quarantined > 0);
            }
        }
    }
    // Sixteen frames lost inside one drain (no poll between): the next genuine frame comes round
    // to the same counter, 17 ms later. Not a second sender.
    let mut mon = Monitor::new(&db, MonitorConfig::default());
    mon.on_frame(0.0, m.id, false, &frame(10.0, 0));
    mon.on_frame(0.001, m.id, false, &frame(10.0, 1));
    mon.on_frame(0.017, m.id, false, &frame(12.0, 1));
    assert_eq!(mon.counts(mi).intrusion_second_sender, 0);
    // A genuine retransmission (same counter, same payload) is an ordinary repeat.
    let mut mon = Monitor::new(&db, MonitorConfig::default());
    mon.on_frame(0.0, m.id, false, &frame(10.0, 0));
    mon.on_frame(0.001, m.id, false, &frame(10.0, 1));
    mon.on_frame(0.0015, m.id, false, &frame(10.0, 1));
    assert_eq!(
        (
            mon.counts(mi).counter_repeat,
            mon.counts(mi).intrusion_second_sender
        ),
        (1, 0)
    );
}

/// Of several merged DBCs, a clash names the file and line that defined the message first, not
/// the first file of the list.
#[test]
fn a_clash_between_merged_files_names_the_file_that_defined_it_first() {
    let head = "VERSION \"\"\nNS_ :\nBS_:\nBU_: A\n";
    let load = |name: &str, body: &str| {
        Database::from_bytes(Path::new(name), format!("{head}{body}").as_bytes()).unwrap()
    };
    let mut d = load("bench.dbc", "BO_ 1 M: 8 A\n");
    d.merge(load("vendor.dbc", "\nBO_ 2 V: 8 A\n")).unwrap();
    let e = d
        .merge(load("copy.dbc", "BO_ 2 W: 8 A\n"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("copy.dbc:5: message W: ID 0x2 is also defined in vendor.dbc:6 (message V)"),
        "{e}"
    );
    let e = d
        .merge(load("copy.dbc", "BO_ 3 V: 8 A\n"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("message name V is also defined in vendor.dbc:6"),
        "{e}"
    );
}

/// Extended multiplexing (`SG_MUL_VAL_`): a signal is present for its switch's values in its
/// ranges, and a cascaded one only while its own switch is present too.
#[test]
fn extended_multiplexing_selects_by_value_ranges_and_cascades() {
    let text = "VERSION \"\"\nNS_ :\nBS_:\nBU_: A\n\
BO_ 256 M: 8 A\n\
 SG_ Mux M : 0|8@1+ (1,0) [0|0] \"\" A\n\
 SG_ A m1 : 8|8@1+ (1,0) [0|0] \"\" A\n\
 SG_ B m2 : 8|8@1+ (1,0) [0|0] \"\" A\n\
 SG_ Sub m5M : 16|4@1+ (1,0) [0|0] \"\" A\n\
 SG_ C m0 : 24|8@1+ (1,0) [0|0] \"\" A\n\
\n\
SG_MUL_VAL_ 256 A Mux 1-1, 3-4;\n\
SG_MUL_VAL_ 256 B Mux 2-2;\n\
SG_MUL_VAL_ 256 Sub Mux 5-5;\n\
SG_MUL_VAL_ 256 C Sub 0-0;\n";
    let d = load_text(text.as_bytes()).unwrap();
    let m = &d.messages[0];
    let decode = |frame: [u8; 8]| {
        let mut out = vec![0.0; m.signals.len()];
        bsg_hil::dbc::codec::decode(m, &frame, &mut out);
        m.signals
            .iter()
            .zip(out)
            .filter(|(_, v)| !v.is_nan())
            .map(|(s, v)| format!("{}={v}", s.name))
            .collect::<Vec<_>>()
            .join(" ")
    };
    assert_eq!(decode([4, 7, 0, 9, 0, 0, 0, 0]), "Mux=4 A=7");
    assert_eq!(decode([2, 7, 0, 9, 0, 0, 0, 0]), "Mux=2 B=7");
    assert_eq!(decode([5, 7, 0, 9, 0, 0, 0, 0]), "Mux=5 Sub=0 C=9");
    assert_eq!(decode([5, 7, 1, 9, 0, 0, 0, 0]), "Mux=5 Sub=1");
    // C's switch Sub is itself absent under Mux = 0, whatever its bits say.
    assert_eq!(decode([0, 7, 0, 9, 0, 0, 0, 0]), "Mux=0");
    // Encoding leaves out what is not selected, as decoding does.
    let mut vals = vec![5.0, 1.0, 2.0, 0.0, 9.0];
    let mut f = [0u8; 8];
    bsg_hil::dbc::codec::encode(m, &vals, &mut f).unwrap();
    assert_eq!(f, [5, 0, 0, 9, 0, 0, 0, 0]);
    vals[0] = 3.0;
    bsg_hil::dbc::codec::encode(m, &vals, &mut f).unwrap();
    assert_eq!(f, [3, 1, 0, 0, 0, 0, 0, 0]);
}

/// Declarations that would drop a signal or its meaning without a word are refused, with lines.
#[test]
fn multiplexing_and_value_types_that_cannot_apply_are_refused() {
    let head = "VERSION \"\"\nNS_ :\nBS_:\nBU_: A\n";
    expect_invalid(
        &format!("{head}BO_ 1 M: 8 A\n SG_ S m3 : 8|8@1+ (1,0) [0|0] \"\" A\n"),
        "test.dbc:6: signal M.S: multiplexed (m3), but the message has no multiplexor (M)",
    );
    expect_invalid(
        &format!("{head}BO_ 1 M: 8 A\n SG_ X M : 0|4@1+ (1,0) [0|0] \"\" A\n SG_ S m300 : 8|8@1+ (1,0) [0|0] \"\" A\n"),
        "test.dbc:7: signal M.S: multiplexed (m300), but its multiplexor X has 4 bits",
    );
    expect_invalid(
        &format!(
            "{head}BO_ 1 M: 8 A\n SG_ F : 0|32@1- (1,0) [0|0] \"\" A\n\nSIG_VALTYPE_ 2 F : 1;\n"
        ),
        "test.dbc:8: value type (SIG_VALTYPE_) for signal F of message ID 2",
    );
    expect_invalid(
        &format!("{head}BO_ 1 M: 8 A\n SG_ X M : 0|4@1+ (1,0) [0|0] \"\" A\n SG_ S m1 : 8|8@1+ (1,0) [0|0] \"\" A\n\nSG_MUL_VAL_ 1 S Nope 1-1;\n"),
        "signal M.S: SG_MUL_VAL_ names Nope as its multiplexor",
    );
}

/// The frame format as Vector's attributes declare it (cantools reads `is_fd` from the same
/// `VFrameFormat`): an 8-byte FD message is sent as a CAN FD frame, a longer one is FD whatever
/// it says, `CANFD_BRS` (ENUM index or default) sets the bit-rate switch; the candump line and
/// back keep both.
#[test]
fn the_frame_format_comes_from_vframeformat_and_canfd_brs() {
    let text = r#"VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 256 FdShort: 8 A
 SG_ S : 0|8@1+ (1,0) [0|255] "" B
BO_ 257 FdLongNoBrs: 12 A
 SG_ S : 0|8@1+ (1,0) [0|255] "" B
BO_ 258 Classic: 8 A
 SG_ S : 0|8@1+ (1,0) [0|255] "" B
BO_ 2147484160 FdExt: 64 A
 SG_ S : 0|8@1+ (1,0) [0|255] "" B
BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","reserved","J1939PG","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved","StandardCAN_FD","ExtendedCAN_FD";
BA_DEF_ BO_ "CANFD_BRS" ENUM "0","1";
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 10000;
BA_DEF_DEF_ "GenMsgCycleTime" 10;
BA_DEF_DEF_ "VFrameFormat" "StandardCAN";
BA_DEF_DEF_ "CANFD_BRS" "1";
BA_ "VFrameFormat" BO_ 256 14;
BA_ "CANFD_BRS" BO_ 257 0;
BA_ "VFrameFormat" BO_ 2147484160 15;
"#;
    let db = load_text(text.as_bytes()).unwrap();
    let format = |name: &str| {
        let m = &db.messages[db.by_name(name).unwrap().0];
        (m.fd, m.brs)
    };
    assert_eq!(format("FdShort"), (true, true));
    assert_eq!(format("FdLongNoBrs"), (true, false));
    assert_eq!(format("Classic"), (false, false));
    assert_eq!(format("FdExt"), (true, true));
    let names = ["FdShort", "FdLongNoBrs", "Classic", "FdExt"];
    let mut tx = TxScheduler::new(&db, &names, 0.0).unwrap();
    let mut f = Frame::new(0, false, &[]);
    for (name, (fd, brs, line)) in names.iter().zip([
        (true, true, "100##105"),
        (true, false, "101##005"),
        (false, false, "102#05"),
        (true, true, "00000200##105"),
    ]) {
        let mi = db.by_name(name).unwrap().0;
        let mut values = vec![0.0; db.messages[mi].signals.len()];
        values[0] = 5.0;
        tx.build(mi, &values, &mut f).unwrap();
        assert_eq!((f.fd, f.brs), (fd, brs), "{name}");
        let text = bsg_hil::dbc::candump::format_frame(&f);
        assert!(text.starts_with(line), "{name}: {text}");
        let back = bsg_hil::dbc::candump::parse_compact(&text).unwrap();
        assert_eq!(back, f, "{name}: the candump line gives the frame back");
    }
    // A CANFD_BRS that is neither 0 nor 1 without an ENUM: refused on an FD message; a classic
    // one has no bit-rate switch and does not read it.
    let with = |size: u32| {
        format!("VERSION \"\"\nNS_ :\nBS_:\nBU_: A\nBO_ 256 M: {size} A\n SG_ S : 0|8@1+ (1,0) [0|255] \"\" A\nBA_DEF_ BO_ \"CANFD_BRS\" INT 0 9;\nBA_ \"CANFD_BRS\" BO_ 256 3;\n")
    };
    expect_invalid(&with(12), "CANFD_BRS must be 0 or 1");
    let classic = load_text(with(8).as_bytes()).unwrap();
    assert_eq!(
        (classic.messages[0].fd, classic.messages[0].brs),
        (false, false)
    );
}

/// Errors can-dbc gives without a position get the line of the value it names; a UTF-8 byte
/// order mark (as Windows editors write one) is no part of the file; a name with a letter
/// outside ASCII gets a hint (the grammar stops there with "expected multiplexer_indicator").
#[test]
fn unplaced_values_a_bom_and_non_ascii_names() {
    let head = "VERSION \"\"\nNS_ :\nBS_:\nBU_: A\n";
    let sig = " SG_ S : 0|8@1+ (1,0) [0|255] \"\" A\n";
    expect_invalid(&format!("{head}BO_ 256 M: -1 A\n{sig}"), "test.dbc:5:");
    expect_invalid(
        &format!("{head}BO_ 99999999999999999999 M: 8 A\n{sig}"),
        "test.dbc:5:",
    );
    let bom = format!("\u{FEFF}{head}BO_ 256 M: 8 A\n{sig}");
    assert_eq!(load_text(bom.as_bytes()).unwrap().messages.len(), 1);
    expect_invalid(
        &format!("{head}BO_ 256 M: 8 A\n SG_ Sä1 : 0|8@1+ (1,0) [0|255] \"\" A\n"),
        "DBC names are letters, digits and _ only",
    );
}
