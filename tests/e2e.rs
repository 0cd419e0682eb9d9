//! E2E schemes by configuration, through the DBC path (a DBC, `[bus.e2e]`, the transmit
//! protection and the receive check), against published reference frames:
//! - AUTOSAR E2E profile 1: the PRS E2E protocol's examples (chapter 6.3.5), as in the unit tests
//!   of the open-source libraries `torsko/autosar-e2e` (E2E_P01Protect_tests.cpp) and
//!   `zariiii9003/autosar-e2e` (test_p01.py): data ID 0x123, CRC in byte 0, counter in the low
//!   nibble of byte 1, in each data ID mode;
//! - AUTOSAR E2E profile 2: `zariiii9003/autosar-e2e` test_p02.py (the PRS R20-11 Table 6.28
//!   example among them), and Volkswagen MQB frames recorded in `commaai/opendbc`
//!   (opendbc/can/tests/test_checksums.py; the magic lists of opendbc/car/volkswagen/mqbcan.py),
//!   MQB's checksum being profile 2 with a per-message data ID list;
//! - XOR and the CRC-with-data-ID layouts: worked by hand here and cross-checked against the
//!   independent Python implementation in tests/python/test_e2e_schemes.py.

use std::collections::BTreeMap;
use std::path::Path;

use bsg_hil::dbc::e2e::{self, DataIdMode, E2eConfig, Scheme};
use bsg_hil::dbc::monitor::{Monitor, MonitorConfig, Verdict};
use bsg_hil::dbc::Database;

const DBC: &str = r#"VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 100 P: 8 A
 SG_ Crc : 0|8@1+ (1,0) [0|255] "" B
 SG_ Cnt : 8|4@1+ (1,0) [0|15] "" B
 SG_ Nib : 12|4@1+ (1,0) [0|15] "" B
 SG_ D2 : 16|8@1+ (1,0) [0|255] "" B
 SG_ D3 : 24|8@1+ (1,0) [0|255] "" B
 SG_ D4 : 32|8@1+ (1,0) [0|255] "" B
 SG_ D5 : 40|8@1+ (1,0) [0|255] "" B
 SG_ D6 : 48|8@1+ (1,0) [0|255] "" B
 SG_ D7 : 56|8@1+ (1,0) [0|255] "" B
"#;

fn db(cfg: E2eConfig) -> Database {
    let mut db = Database::from_bytes(Path::new("p.dbc"), DBC.as_bytes()).unwrap();
    db.apply_e2e(&BTreeMap::from([("P".to_string(), cfg)]))
        .unwrap();
    db
}

fn cfg(scheme: Scheme) -> E2eConfig {
    E2eConfig {
        scheme,
        counter: Some("Cnt".into()),
        checksum: Some("Crc".into()),
        data_id: None,
        data_id_mode: None,
        data_id_list: None,
        init: None,
        bytes: None,
        max_delta: None,
        poly: None,
        xor_out: None,
        negate: None,
        reflect: None,
        data_id_bytes: None,
        data_id_at: None,
        data_id_nibble_bit: None,
    }
}

/// The checksum the scheme computes for `frame` (byte 0 is ignored: it is the checksum's).
fn sum(db: &Database, frame: [u8; 8]) -> u8 {
    e2e::checksum(&db.messages[0], &frame).unwrap() as u8
}

/// Protects an all-zero frame with `counter` (and the nibble signal), as the transmit side does.
fn protect(db: &Database, counter: u8, nibble: u8) -> [u8; 8] {
    let m = &db.messages[0];
    let mut f = [0u8; 8];
    f[1] = nibble << 4;
    e2e::protect(m, &mut f, counter);
    f
}

#[test]
fn autosar_profile_1_reference_frames_in_every_data_id_mode() {
    for (mode, c0, c1, nib) in [
        (DataIdMode::Both, [0xCC, 0x00], [0x91, 0x01], 0),
        (DataIdMode::Low, [0xCE, 0x00], [0x93, 0x01], 0),
        (DataIdMode::Alt, [0xCE, 0x00], [0x02, 0x01], 0),
        (DataIdMode::Nibble, [0x2A, 0x10], [0x77, 0x11], 1),
    ] {
        let d = db(E2eConfig {
            data_id: Some(0x123),
            data_id_mode: Some(mode),
            ..cfg(Scheme::AutosarP1)
        });
        assert_eq!(protect(&d, 0, nib)[..2], c0, "{mode:?} counter 0");
        assert_eq!(protect(&d, 1, nib)[..2], c1, "{mode:?} counter 1");
    }
}

/// Profile 1's nibble mode: the bench writes the data ID's nibble itself (a DBC need not name
/// it, and a role could not know it), and a frame whose nibble is another data ID's is refused
/// though its CRC, which covers the nibble as data, is right.
#[test]
fn profile_1_nibble_mode_writes_and_checks_the_data_ids_nibble() {
    for bit in [None, Some(12)] {
        let d = db(E2eConfig {
            data_id: Some(0x123),
            data_id_mode: Some(DataIdMode::Nibble),
            data_id_nibble_bit: bit,
            ..cfg(Scheme::AutosarP1)
        });
        let m = &d.messages[0];
        // The reference frames of the test above, the nibble not given by the caller.
        assert_eq!(protect(&d, 0, 0)[..2], [0x2A, 0x10]);
        assert_eq!(protect(&d, 1, 0xF)[..2], [0x77, 0x11]);
        let good = protect(&d, 1, 0);
        let layout = bsg_hil::dbc::layout::Layout::new(m);
        assert!(e2e::crc_ok(m, &good) && layout.crc_ok(m, &good));
        let mut other = good;
        other[1] = (other[1] & 0x0F) | 0x20;
        other[0] = e2e::checksum(m, &other).unwrap() as u8;
        assert!(!e2e::crc_ok(m, &other) && !layout.crc_ok(m, &other));
    }
    // D7 redeclared, the nibble in byte 7's low nibble (bit 56).
    let at_56 = |d7: &str| {
        let dbc = DBC.replace(" SG_ D7 : 56|8@1+ (1,0) [0|255] \"\" B\n", d7);
        let mut d = Database::from_bytes(Path::new("p.dbc"), dbc.as_bytes()).unwrap();
        d.apply_e2e(&BTreeMap::from([(
            "P".to_string(),
            E2eConfig {
                data_id: Some(0x0B01),
                data_id_mode: Some(DataIdMode::Nibble),
                data_id_nibble_bit: Some(56),
                ..cfg(Scheme::AutosarP1)
            },
        )]))
        .unwrap();
        d
    };
    let d7 = |d: &Database| {
        d.messages[0]
            .signals
            .iter()
            .find(|s| s.name == "D7")
            .unwrap()
            .e2e
    };
    // Elsewhere in the frame: in byte 7's low nibble, over no signal of its own.
    let d = at_56(" SG_ D7 : 60|4@1+ (1,0) [0|15] \"\" B\n");
    assert_eq!(d7(&d), bsg_hil::dbc::E2eRole::None);
    let mut f = [0u8; 8];
    e2e::protect(&d.messages[0], &mut f, 3);
    assert_eq!((f[7] & 0x0F, f[1] & 0x0F), (0xB, 3));
    assert!(e2e::crc_ok(&d.messages[0], &f));
    // A 4-bit signal exactly there names the nibble: it is E2E's, and no role may bind it.
    let d = at_56(" SG_ D7 : 56|4@1+ (1,0) [0|15] \"\" B\n");
    assert_eq!(d7(&d), bsg_hil::dbc::E2eRole::DataIdNibble);
}

#[test]
fn autosar_profile_2_reference_frames() {
    let d = db(E2eConfig {
        data_id_list: Some((1..=16).collect()),
        ..cfg(Scheme::AutosarP2)
    });
    let expect = [
        0x1B, 0x98, 0x31, 0x0D, 0x18, 0x9B, 0x65, 0x08, 0x1D, 0x9E, 0x37, 0x0B, 0x1E, 0x9D, 0xCD,
        0x0E,
    ];
    for (k, &crc) in expect.iter().enumerate() {
        let counter = ((k + 1) % 16) as u8;
        assert_eq!(protect(&d, counter, 0)[0], crc, "counter {counter}");
    }
    let zeros = db(E2eConfig {
        data_id_list: Some(vec![0; 16]),
        ..cfg(Scheme::AutosarP2)
    });
    assert_eq!(protect(&zeros, 1, 0)[0], 0x45);
    let ramp = db(E2eConfig {
        data_id_list: Some((0..16).collect()),
        ..cfg(Scheme::AutosarP2)
    });
    assert_eq!(sum(&ramp, [0, 2, 2, 3, 4, 5, 6, 7]), 0xBC);
    assert_eq!(sum(&ramp, [0, 1, 2, 3, 4, 5, 6, 7]), 0x61);
}

/// Volkswagen MQB's checksum is profile 2 with a per-message magic list: frames recorded from
/// cars (opendbc) check, their corruptions do not.
#[test]
fn volkswagen_mqb_recorded_frames_are_profile_2() {
    let lwi = db(E2eConfig {
        data_id_list: Some(vec![0x86; 16]),
        ..cfg(Scheme::AutosarP2)
    });
    for f in [
        [0x6B, 0x00, 0xBD, 0x00, 0x00, 0x00, 0x00, 0x00],
        [0xEE, 0x01, 0x0A, 0x00, 0x00, 0x00, 0x00, 0x00],
        [0x03, 0x03, 0xBE, 0xA2, 0x12, 0x00, 0x00, 0x00],
        [0x60, 0x0F, 0x62, 0xC0, 0x00, 0x00, 0x00, 0x00],
    ] {
        assert!(e2e::crc_ok(&lwi.messages[0], &f), "LWI_01 {f:02X?}");
        let mut g = f;
        g[3] ^= 0x10;
        assert!(!e2e::crc_ok(&lwi.messages[0], &g));
    }
    let motor20 = db(E2eConfig {
        data_id_list: Some(vec![
            0xE9, 0x65, 0xAE, 0x6B, 0x7B, 0x35, 0xE5, 0x5F, 0x4E, 0xC7, 0x86, 0xA2, 0xBB, 0xDD,
            0xEB, 0xB4,
        ]),
        ..cfg(Scheme::AutosarP2)
    });
    for f in [
        [0xB9, 0x00, 0x00, 0xC0, 0x39, 0x46, 0x7E, 0xFE],
        [0x85, 0x31, 0x20, 0x00, 0x1A, 0x46, 0x7E, 0xFE],
        [0xAF, 0x0F, 0x20, 0x80, 0x39, 0x4C, 0x7E, 0xFE],
    ] {
        assert!(e2e::crc_ok(&motor20.messages[0], &f), "Motor_20 {f:02X?}");
    }
}

#[test]
fn xor_and_crc_with_data_id_worked_by_hand() {
    let x = db(E2eConfig {
        init: Some(0x5A),
        ..cfg(Scheme::Xor)
    });
    // 0x5A ^ 0x01 ^ 0x02 ^ ... ^ 0x07 = 0x5A ^ 0x00 = 0x5A; with 0x0F in byte 7: 0x55.
    assert_eq!(sum(&x, [0, 1, 2, 3, 4, 5, 6, 7]), 0x5A);
    assert_eq!(sum(&x, [0xEE, 1, 2, 3, 4, 5, 6, 0x08]), 0x5A ^ 0x0F);
    // Covered range: bytes 1..4 only.
    let xr = db(E2eConfig {
        bytes: Some([1, 4]),
        ..cfg(Scheme::Xor)
    });
    assert_eq!(sum(&xr, [0, 1, 2, 4, 0xFF, 0xFF, 0xFF, 0xFF]), 1 ^ 2 ^ 4);
    // The CRC schemes with a data ID: the CRC of (id low, id high, bytes 1..7).
    let j = db(E2eConfig {
        data_id: Some(0x1234),
        ..cfg(Scheme::Crc8SaeJ1850)
    });
    let data = [0u8, 0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77];
    let mut covered = vec![0x34, 0x12];
    covered.extend_from_slice(&data[1..]);
    assert_eq!(sum(&j, data), e2e::crc8_sae_j1850(&covered));
    let a = db(E2eConfig {
        data_id: Some(0x1234),
        ..cfg(Scheme::Crc8Autosar)
    });
    assert_eq!(sum(&a, data), e2e::crc8_autosar(&covered));
}

/// The receive side: profile 1's counter runs 0..14 (15 is rejected), profile 2's 0..15; a
/// frame with a wrong checksum is rejected; the counter wraps in sequence.
#[test]
fn the_monitor_checks_each_scheme_and_its_counter_range() {
    let d = db(E2eConfig {
        data_id: Some(0x123),
        ..cfg(Scheme::AutosarP1)
    });
    let mut mon = Monitor::new(&d, MonitorConfig::default());
    let mut t = 0.0;
    let mut feed = |mon: &mut Monitor, f: [u8; 8]| {
        t += 0.01;
        mon.on_frame(t, 100, false, &f)
    };
    for c in (0..15).chain(0..3) {
        assert_eq!(
            feed(&mut mon, protect(&d, c, 0)),
            Verdict::Accepted,
            "counter {c}"
        );
    }
    // 15 never comes from a profile 1 sender, even with a right CRC.
    let mut f = [0u8; 8];
    f[1] = 15;
    f[0] = e2e::checksum(&d.messages[0], &f).unwrap() as u8;
    assert!(matches!(feed(&mut mon, f), Verdict::Rejected(_)));
    let mut bad = protect(&d, 4, 0);
    bad[0] ^= 1;
    assert!(matches!(feed(&mut mon, bad), Verdict::Rejected(_)));
}

#[test]
fn bad_e2e_configurations_are_refused_naming_the_key() {
    let base = Database::from_bytes(Path::new("p.dbc"), DBC.as_bytes()).unwrap();
    for (c, key) in [
        (cfg(Scheme::AutosarP1), "bus.e2e.P.data_id"),
        (cfg(Scheme::AutosarP2), "bus.e2e.P.data_id_list"),
        // The nibble's place: only in nibble mode, on a nibble boundary, not over a signal.
        (
            E2eConfig {
                data_id: Some(0x123),
                data_id_mode: Some(DataIdMode::Alt),
                data_id_nibble_bit: Some(12),
                ..cfg(Scheme::AutosarP1)
            },
            "bus.e2e.P.data_id_nibble_bit",
        ),
        (
            E2eConfig {
                data_id: Some(0x123),
                data_id_mode: Some(DataIdMode::Nibble),
                data_id_nibble_bit: Some(14),
                ..cfg(Scheme::AutosarP1)
            },
            "bus.e2e.P.data_id_nibble_bit",
        ),
        (
            E2eConfig {
                data_id: Some(0x123),
                data_id_mode: Some(DataIdMode::Nibble),
                data_id_nibble_bit: Some(20),
                ..cfg(Scheme::AutosarP1)
            },
            "bus.e2e.P.data_id_nibble_bit",
        ),
        (
            E2eConfig {
                data_id: Some(0x123),
                data_id_mode: Some(DataIdMode::Nibble),
                data_id_nibble_bit: Some(64),
                ..cfg(Scheme::AutosarP1)
            },
            "bus.e2e.P.data_id_nibble_bit",
        ),
        // On the counter: a 4-bit signal exactly there, but the scheme's own.
        (
            E2eConfig {
                data_id: Some(0x123),
                data_id_mode: Some(DataIdMode::Nibble),
                data_id_nibble_bit: Some(8),
                ..cfg(Scheme::AutosarP1)
            },
            "bus.e2e.P.data_id_nibble_bit",
        ),
        // Nibble mode carries 12 bits of data ID: 0x1123 would be sent as 0x0123.
        (
            E2eConfig {
                data_id: Some(0x1123),
                data_id_mode: Some(DataIdMode::Nibble),
                ..cfg(Scheme::AutosarP1)
            },
            "bus.e2e.P.data_id",
        ),
        // A tolerated jump that leaves none to detect: profile 1's counter has 15 values.
        (
            E2eConfig {
                data_id: Some(0x123),
                max_delta: Some(14),
                ..cfg(Scheme::AutosarP1)
            },
            "bus.e2e.P.max_delta",
        ),
        (
            E2eConfig {
                max_delta: Some(15),
                checksum: None,
                ..cfg(Scheme::Counter)
            },
            "bus.e2e.P.max_delta",
        ),
        (
            E2eConfig {
                checksum: Some("Nope".into()),
                ..cfg(Scheme::Xor)
            },
            "bus.e2e.P.checksum",
        ),
        (
            E2eConfig {
                checksum: Some("Cnt".into()),
                ..cfg(Scheme::Xor)
            },
            "bus.e2e.P.checksum",
        ),
        (
            E2eConfig {
                bytes: Some([3, 9]),
                ..cfg(Scheme::Xor)
            },
            "bus.e2e.P.bytes",
        ),
        (
            E2eConfig {
                checksum: None,
                ..cfg(Scheme::Crc8Autosar)
            },
            "bus.e2e.P.checksum",
        ),
        // A generic CRC-8 needs its polynomial, an odd one; its keys belong to it alone.
        (cfg(Scheme::Crc8), "bus.e2e.P.poly"),
        (
            E2eConfig {
                poly: Some(0xB8),
                ..cfg(Scheme::Crc8)
            },
            "bus.e2e.P.poly",
        ),
        (
            E2eConfig {
                poly: Some(0x07),
                ..cfg(Scheme::Crc8Autosar)
            },
            "bus.e2e.P.poly",
        ),
        (
            E2eConfig {
                reflect: Some(true),
                ..cfg(Scheme::Xor)
            },
            "bus.e2e.P.reflect",
        ),
        (
            E2eConfig {
                data_id_at: Some(e2e::DataIdAt::End),
                ..cfg(Scheme::Crc8SaeJ1850)
            },
            "bus.e2e.P.data_id_at",
        ),
        (
            E2eConfig {
                negate: Some(true),
                ..cfg(Scheme::Crc8)
            },
            "bus.e2e.P.negate",
        ),
        (
            E2eConfig {
                poly: Some(0x07),
                data_id_at: Some(e2e::DataIdAt::End),
                ..cfg(Scheme::Crc8)
            },
            "bus.e2e.P.data_id_at",
        ),
        (
            E2eConfig {
                poly: Some(0x07),
                ..cfg(Scheme::Sum)
            },
            "bus.e2e.P.poly",
        ),
        // Keys a scheme would ignore: a start value the named CRC does not take, a data ID
        // the XOR and profile 2 do not read, a data ID mode beside profile 1.
        (
            E2eConfig {
                init: Some(0x00),
                ..cfg(Scheme::Crc8Autosar)
            },
            "bus.e2e.P.init",
        ),
        (
            E2eConfig {
                data_id: Some(0x10),
                ..cfg(Scheme::Xor)
            },
            "bus.e2e.P.data_id",
        ),
        (
            E2eConfig {
                data_id_mode: Some(DataIdMode::Low),
                ..cfg(Scheme::Crc8SaeJ1850)
            },
            "bus.e2e.P.data_id_mode",
        ),
    ] {
        let mut d = base.clone();
        let err = d
            .apply_e2e(&BTreeMap::from([("P".to_string(), c)]))
            .unwrap_err();
        assert_eq!(err.0, key, "{err:?}");
    }
    let mut d = base.clone();
    let err = d
        .apply_e2e(&BTreeMap::from([("Q".to_string(), cfg(Scheme::Xor))]))
        .unwrap_err();
    assert_eq!(err.0, "bus.e2e.Q");
    // The largest tolerated jumps that leave one to detect are accepted.
    for c in [
        E2eConfig {
            data_id: Some(0x0FFF),
            data_id_mode: Some(DataIdMode::Nibble),
            max_delta: Some(13),
            ..cfg(Scheme::AutosarP1)
        },
        E2eConfig {
            max_delta: Some(14),
            checksum: None,
            ..cfg(Scheme::Counter)
        },
    ] {
        let mut d = base.clone();
        d.apply_e2e(&BTreeMap::from([("P".to_string(), c)]))
            .unwrap();
    }
}

/// The wide CRCs: the checksum signal as wide as the CRC, every value within the register, the
/// covered bytes all of the checksum or none of it, profile 5's 8-bit counter and data ID.
#[test]
fn bad_wide_crc_configurations_are_refused_naming_the_key() {
    let narrow = Database::from_bytes(Path::new("p.dbc"), DBC.as_bytes()).unwrap();
    let wide = Database::load(Path::new("tests/dbc/e2e_schemes.dbc")).unwrap();
    let crc16 = |poly| E2eConfig {
        poly: Some(poly),
        ..cfg(Scheme::Crc16)
    };
    for (db, msg, c, key, why) in [
        // An 8-bit checksum signal for a 16-bit CRC, and the other way round.
        (&narrow, "P", crc16(0x1021), "checksum", "16-bit signal"),
        (&wide, "C16", cfg(Scheme::Crc8SaeJ1850), "checksum", "crc16"),
        (
            &wide,
            "C16",
            E2eConfig {
                poly: Some(0x04C1_1DB7),
                ..cfg(Scheme::Crc32)
            },
            "checksum",
            "32-bit signal",
        ),
        (&wide, "C16", crc16(0x1_8005), "poly", "16 bits"),
        (&wide, "C16", cfg(Scheme::Crc16), "poly", "polynomial"),
        (&wide, "C16", crc16(0x8004), "poly", "x^0"),
        (
            &wide,
            "C16",
            E2eConfig {
                init: Some(0x1_0000),
                ..crc16(0x1021)
            },
            "init",
            "16 bits",
        ),
        (
            &narrow,
            "P",
            E2eConfig {
                init: Some(0x100),
                ..cfg(Scheme::Xor)
            },
            "init",
            "8 bits",
        ),
        // Bytes 0-6 cover half of C16's checksum in bytes 6-7.
        (
            &wide,
            "C16",
            E2eConfig {
                bytes: Some([0, 7]),
                ..crc16(0x1021)
            },
            "bytes",
            "part of the checksum",
        ),
        (&wide, "P5", cfg(Scheme::AutosarP5), "data_id", "data_id"),
        // Profile 5's CRC goes low byte first: a Motorola signal would swap its bytes.
        (
            &wide,
            "P5M",
            E2eConfig {
                data_id: Some(1),
                ..cfg(Scheme::AutosarP5)
            },
            "checksum",
            "low byte first",
        ),
        (
            &wide,
            "P5",
            E2eConfig {
                data_id: Some(1),
                poly: Some(0x1021),
                ..cfg(Scheme::AutosarP5)
            },
            "poly",
            "only",
        ),
        (
            &narrow,
            "P",
            E2eConfig {
                data_id: Some(1),
                ..cfg(Scheme::AutosarP5)
            },
            "counter",
            "8 bits",
        ),
    ] {
        let mut d = db.clone();
        let err = d
            .apply_e2e(&BTreeMap::from([(msg.to_string(), c)]))
            .unwrap_err();
        assert_eq!(err.0, format!("bus.e2e.{msg}.{key}"), "{err:?}");
        assert!(err.1.contains(why), "{err:?}");
    }
    // And what is right loads: the shipped test scenario's C16, C32 and P5.
    let s = bsg_hil::config::Scenario::load(Path::new("tests/dbc/e2e_schemes.toml"), &[]).unwrap();
    let d = s.load_dbc().unwrap();
    for (name, scheme) in [
        ("C16", Scheme::Crc16),
        ("C32", Scheme::Crc32),
        ("P5", Scheme::AutosarP5),
        ("W16", Scheme::Crc16),
    ] {
        assert_eq!(d.by_name(name).unwrap().1.e2e.scheme, scheme);
    }
}

/// A DBC whose E2E attributes mark a 16-bit CRC: the attributes' scheme (CRC-8 SAE J1850)
/// cannot be it. Loaded alone it is refused, naming the signal and where to give the scheme; a
/// scenario that gives it in `[bus.e2e.<Message>]` loads it (the vendor's file unedited), and
/// one that does not is refused the same way.
#[test]
fn a_wide_crc_in_the_dbcs_e2e_attributes_takes_its_scheme_from_the_scenario() {
    let text = r#"VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 1536 W: 8 A
 SG_ Crc : 0|16@1+ (1,0) [0|65535] "" B
 SG_ Cnt : 16|8@1+ (1,0) [0|255] "" B
 SG_ X : 24|16@1+ (1,0) [0|65535] "" B
BA_DEF_ BO_ "E2EDataID" INT 0 65535;
BA_DEF_ SG_ "E2ESignalType" ENUM "None","Counter","CRC";
BA_DEF_DEF_ "E2EDataID" 0;
BA_DEF_DEF_ "E2ESignalType" "None";
BA_ "E2EDataID" BO_ 1536 4660;
BA_ "E2ESignalType" SG_ 1536 Crc "CRC";
BA_ "E2ESignalType" SG_ 1536 Cnt "Counter";
"#;
    let dir = std::env::temp_dir().join(format!("bsg-hil-wide-attr-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let dbc = dir.join("wide.dbc");
    std::fs::write(&dbc, text).unwrap();
    let err = Database::load(&dbc).unwrap_err().to_string();
    assert!(
        err.contains("W.Crc") && err.contains("[bus.e2e.W]") && err.contains("16-bit"),
        "{err}"
    );
    let root = std::env::current_dir().unwrap();
    let scenario = |e2e: &str| {
        let f = dir.join("s.toml");
        std::fs::write(
            &f,
            format!(
                "include = \"{}\"\n[bus]\ndbc = [\"{}\", \"{}\"]\n{e2e}",
                root.join("config/engine-start.toml").display(),
                root.join("dbc/bsg_p0.dbc").display(),
                dbc.display()
            ),
        )
        .unwrap();
        bsg_hil::config::Scenario::load(&f, &[])
            .unwrap()
            .load_dbc()
            .map_err(|e| e.to_string())
    };
    let err = scenario("").unwrap_err();
    assert!(err.contains("[bus.e2e.W]"), "{err}");
    let d = scenario(
        "[bus.e2e.W]\nscheme = \"autosar-p5\"\ncounter = \"Cnt\"\nchecksum = \"Crc\"\n\
         data_id = 4660\n",
    )
    .unwrap();
    let (_, m) = d.by_name("W").unwrap();
    assert_eq!(m.e2e.scheme, Scheme::AutosarP5);
    let mut frame = [0u8, 0, 0, 0x34, 0x12, 0, 0, 0];
    e2e::protect(m, &mut frame, 7);
    assert!(e2e::crc_ok(m, &frame));
    assert_eq!(frame[2], 7);
    std::fs::remove_dir_all(&dir).ok();
}
