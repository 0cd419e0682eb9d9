//! The vendor inverter of config/vendor-inverter.toml offline: its DBC (Windows-1252, 29-bit
//! IDs, Motorola, XOR checksum, 4-bit counter, its own signs and codes) merged with the bench
//! network, the plant playing that inverter from the same mapping, the ECU driving it at its
//! 10 ms loop with a tuning fitted to that loop.

use std::path::Path;

use bsg_hil::config::{Scenario, TuningKind};
use bsg_hil::ecu::tuning;
use bsg_hil::sim;

fn load(ov: &[&str]) -> Scenario {
    let ov: Vec<String> = ov.iter().map(|s| s.to_string()).collect();
    Scenario::load(Path::new("config/vendor-inverter.toml"), &ov).expect("loads")
}

/// At the vendor's 10 ms loop the damping optimum's own gain is far outside stability (the
/// sampled loop's largest root about 1.9); the fit to the loop (a notch at Ω0 on the measured
/// speed, then the gain reduced) has the required margin. The simulation agrees both ways: the
/// unfitted design rings the belt in a limit cycle held only by the torque limits (several times
/// the fitted design's belt torque), the fitted one starts the engine to idle.
#[test]
fn the_tuning_is_fitted_to_the_10_ms_loop_and_the_simulation_agrees() {
    let s = load(&[]);
    let fitted = tuning::compute(&s.ecu_params(), TuningKind::ActiveDamping).unwrap();
    assert_eq!((fitted.cycle_s, fitted.delay_s), (0.01, 0.01));
    assert!(fitted.stability_margin >= 0.01, "{fitted:?}");
    assert!(fitted.gain_factor < 1.0 && fitted.notch_rad_s.is_some());
    let raw = tuning::compute(
        &load(&["ecu.fit_to_loop=false"]).ecu_params(),
        TuningKind::ActiveDamping,
    )
    .unwrap();
    assert!(
        raw.discrete_max_root > 1.5 && raw.gain_factor == 1.0,
        "{raw:?}"
    );
    let ok = sim::run(&s, TuningKind::ActiveDamping).unwrap().summary;
    assert!(
        ok.t_750rpm_s.is_some() && ok.idle_held && !ok.diverged,
        "{ok:?}"
    );
    // The comparison without the envelope's rate limit (which tames the limit cycle) and the
    // ECU's reverse-rotation check (the limit cycle swings the BSG backwards past it, and the
    // safe state would end the comparison early; the jump check still ends it later).
    let bare = [
        "envelope.max_torque_rate_nm_s=1e9",
        "envelope.max_torque_nm=75",
        "safety.ecu_max_reverse_rpm=20000",
    ];
    let ok = sim::run(&load(&bare), TuningKind::ActiveDamping)
        .unwrap()
        .summary;
    let bad = sim::run(
        &load(&[bare[0], bare[1], bare[2], "ecu.fit_to_loop=false"]),
        TuningKind::ActiveDamping,
    )
    .unwrap()
    .summary;
    // Belt torque band-passed to the belt band (4-40 Hz) over the start: the limit cycle of a
    // 10 ms loop lies below its 50 Hz Nyquist frequency, so in that band, on top of the start's
    // own ~20 N m (run-up torque and engine orders).
    let vib = |s: &sim::Summary| s.start_vibration_nm.unwrap();
    assert!(vib(&bad) > 3.0 * vib(&ok), "{} vs {}", vib(&bad), vib(&ok));
    assert!(bad.peak_belt_torque_nm > 1.5 * ok.peak_belt_torque_nm);
}

/// Over the vendor's frames, nothing is rejected, every message runs at its DBC cycle (10 ms,
/// the DC status 100 ms), the counters and XOR checksums check, and the codes map both ways.
#[test]
fn the_vendor_link_runs_at_its_own_cycles_without_a_rejection() {
    let r = sim::run(&load(&[]), TuningKind::ActiveDamping).unwrap();
    let bus = r.summary.bus.unwrap();
    assert_eq!(bus.frames_rejected, 0);
    assert_eq!(bus.frames_not_sent, 0);
    let sent = |rep: &[bsg_hil::dbc::tx::TxReport], name: &str| {
        rep.iter().find(|m| m.message == name).map(|m| m.sent)
    };
    // 0.8 s: 80 frames at 10 ms, 8 at 100 ms; the ECU's disarm frames on top.
    assert_eq!(sent(&bus.plant.tx, "MCU_Status1"), Some(80));
    assert_eq!(sent(&bus.plant.tx, "MCU_Status2"), Some(8));
    assert_eq!(
        sent(&bus.ecu.tx, "MCU_Command"),
        Some(80 + 5),
        "and the 5 disarm frames"
    );
    assert_eq!(
        sent(&bus.plant.tx, "INV_Status"),
        None,
        "the bench inverter's own message is unused"
    );
    assert_eq!(bus.plant.stats.tx.codes_unmapped, 0);
    assert_eq!(bus.ecu.stats.state_unmapped, 0);
    // The inverter states as the plant played them, mapped through the vendor's codes.
    let st = &bus.plant_loop.states_s;
    assert!(st["torque-control"] > 0.3 && st["fault"] == 0.0, "{st:?}");
}

/// The ECU sends the inverter its speed limit (the envelope's), and the inverter the plant plays
/// keeps to it: with a 100 rpm limit the BSG cannot crank the engine.
#[test]
fn the_speed_limit_is_sent_and_kept() {
    let ok = sim::run(&load(&[]), TuningKind::ActiveDamping)
        .unwrap()
        .summary;
    assert_eq!(ok.bus.as_ref().unwrap().plant.stats.speed_limited_steps, 0);
    let limited = sim::run(
        &load(&["envelope.max_bsg_speed_rpm=100"]),
        TuningKind::ActiveDamping,
    )
    .unwrap()
    .summary;
    assert!(limited.t_750rpm_s.is_none());
    assert!(limited.bus.unwrap().plant.stats.speed_limited_steps > 10);
}

/// A vendor inverter that reports its state "not available" (MCU_OpState 15, SNA: a code the
/// mapping leaves out) puts the ECU in its safe state for lost feedback, and the cause names the
/// signal and the code, where the counts alone read like a lost message.
#[test]
fn a_state_code_the_map_lacks_is_named_as_the_safe_states_cause() {
    let s = load(&[]);
    let db = s.load_dbc().unwrap();
    let text = "[[fault]]\nkind = \"inject\"\nmessage = \"MCU_Status1\"\ndirection = \"to_a\"\n\
                at_s = 0.5\ncount = 3\nevery_s = 0.01\ne2e = \"valid\"\n\
                signals = { MCU_OpState = 15, MCU_MotSpd = 800 }\n";
    let sc = bsg_hil::faults::FaultScenario::parse(Path::new("sna.toml"), text, &db).unwrap();
    let (r, _) = sim::run_with_faults(&s, TuningKind::ActiveDamping, Some(&sc)).unwrap();
    let e = &r.summary.bus.as_ref().unwrap().ecu;
    assert_eq!(e.safe_reason.map(|x| x.name()), Some("feedback-lost"));
    assert!(e.stats.state_unmapped >= 1);
    let c = e.safe_cause.as_ref().unwrap();
    assert_eq!(
        (
            c.message.as_str(),
            c.cause.as_str(),
            c.last_frame_rejected.as_deref()
        ),
        ("MCU_Status1.MCU_OpState", "state-unmapped", None)
    );
    assert!(
        c.text.starts_with("MCU_Status1.MCU_OpState = 15:"),
        "{}",
        c.text
    );
}

/// The same vendor with a 16-bit CRC in place of its XOR byte (as an AUTOSAR profile-5-style
/// MCU has) on its command and fast status: the checksum a 16-bit Motorola signal in bytes 6-7,
/// CRC-16/CCITT-FALSE over the data, then the message's data ID; the DC status (no byte free)
/// keeps its XOR. The bench runs it without a rejection and starts the
/// engine; a burst of corrupted status frames is counted as CRC errors and is a safe state for
/// lost feedback, named so.
#[test]
fn a_vendor_with_a_crc16_runs_and_a_corrupt_crc16_is_a_safe_state() {
    let dir = std::env::temp_dir().join(format!("bsg-hil-crc16-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // The vendor's file in its own encoding (Windows-1252): edited as Latin-1 characters, one
    // per byte. The counter moves to the free byte 5, the checksum grows to 16 bits.
    let raw = std::fs::read("dbc/examples/acme_bsg48_mcu.dbc").unwrap();
    let text: String = raw.iter().map(|&b| b as char).collect(); // Latin-1 round trip
    let mut out = String::new();
    for (k, part) in text.split("BO_ ").enumerate() {
        if k > 0 {
            out.push_str("BO_ ");
        }
        if part.starts_with("2566858223 MCU_Status2") {
            out.push_str(part);
            continue;
        }
        out.push_str(
            &part
                .replace("MCU_AliveCnt : 51|4@0+", "MCU_AliveCnt : 43|4@0+")
                .replace(
                    "MCU_Chks : 63|8@0+ (1,0) [0|255]",
                    "MCU_Chks : 55|16@0+ (1,0) [0|65535]",
                ),
        );
    }
    assert_eq!(out.matches("55|16@0+").count(), 2, "two checksums widened");
    let bytes: Vec<u8> = out.chars().map(|c| c as u8).collect();
    let dbc = dir.join("acme_crc16.dbc");
    std::fs::write(&dbc, bytes).unwrap();
    let root = std::env::current_dir().unwrap();
    let mut toml = format!(
        "include = \"{}\"\n[bus]\ndbc = [\"{}\", \"{}\"]\n",
        root.join("config/vendor-inverter.toml").display(),
        root.join("dbc/bsg_p0.dbc").display(),
        dbc.display()
    );
    for (name, id) in [("MCU_Command", 0x0110), ("MCU_Status1", 0x0111)] {
        toml.push_str(&format!(
            "[bus.e2e.{name}]\nscheme = \"crc16\"\ncounter = \"MCU_AliveCnt\"\n\
             checksum = \"MCU_Chks\"\npoly = 0x1021\ninit = 0xFFFF\ndata_id = {id}\n\
             data_id_at = \"end\"\n"
        ));
    }
    let file = dir.join("vendor-crc16.toml");
    std::fs::write(&file, toml).unwrap();
    let s = Scenario::load(&file, &[]).expect("loads");
    let db = s.load_dbc().unwrap();
    let m = db.by_name("MCU_Status1").unwrap().1;
    assert_eq!(m.e2e.scheme, bsg_hil::dbc::e2e::Scheme::Crc16);

    let r = sim::run(&s, TuningKind::ActiveDamping).unwrap().summary;
    let bus = r.bus.as_ref().unwrap();
    assert_eq!(bus.frames_rejected, 0);
    assert!(r.t_750rpm_s.is_some() && r.idle_held, "{r:?}");

    let text = "[[fault]]\nkind = \"bad_crc\"\nmessage = \"MCU_Status1\"\n\
                direction = \"b_to_a\"\nat_s = 0.3\nduration_s = 0.1\n";
    let sc = bsg_hil::faults::FaultScenario::parse(Path::new("crc.toml"), text, &db).unwrap();
    let (r, _) = sim::run_with_faults(&s, TuningKind::ActiveDamping, Some(&sc)).unwrap();
    let e = &r.summary.bus.as_ref().unwrap().ecu;
    let crc_errors: u64 =
        e.rx.iter()
            .filter(|m| m.message == "MCU_Status1")
            .map(|m| m.counts.crc_error)
            .sum();
    // 0.1 s of a 10 ms message: 10 frames, give or take the burst's edges.
    assert!((9..=11).contains(&crc_errors), "{crc_errors}");
    assert_eq!(e.safe_reason.map(|x| x.name()), Some("feedback-lost"));
    let c = e.safe_cause.as_ref().unwrap();
    assert_eq!(
        (c.message.as_str(), c.last_frame_rejected.as_deref()),
        ("MCU_Status1", Some("crc_error")),
        "{c:?}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// The ECU's own trace follows the handshake in the vendor's codes (what a bench engineer
/// otherwise decodes from a candump): the mode it asks for and the inverter state it reads, each
/// as the bench's code and as the vendor's DBC value, consistent with the scenario's maps
/// (torque = 5, standby = 2; torque-control = 4, ready = 3). Torque is never asked for before
/// the inverter reports torque control, and torque mode comes before the inverter enters it.
#[test]
fn the_ecu_trace_shows_the_handshake_in_the_vendors_codes() {
    use bsg_hil::node::safety::{InverterState as S, OpMode};
    let r = sim::run(&load(&[]), TuningKind::ActiveDamping).unwrap();
    let rows = &r.ecu_trace;
    assert!(rows.len() >= 70, "{}", rows.len());
    let vendor_mode = |m: OpMode| match m {
        OpMode::Off => 0.0,
        OpMode::Standby => 2.0,
        OpMode::Torque => 5.0,
        OpMode::FaultReset => 7.0,
    };
    for x in rows {
        let mode = x.mode_sent.and_then(OpMode::from_code).unwrap();
        assert_eq!(x.mode_sent_dbc, vendor_mode(mode), "{x:?}");
        match x.inverter_state.and_then(S::from_code) {
            Some(S::TorqueControl) => assert_eq!(x.inverter_state_dbc, 4.0, "{x:?}"),
            Some(S::Ready) => assert_eq!(x.inverter_state_dbc, 3.0, "{x:?}"),
            Some(S::Disabled) => assert!([1.0, 2.0].contains(&x.inverter_state_dbc)),
            Some(S::Init) => assert_eq!(x.inverter_state_dbc, 0.0, "{x:?}"),
            Some(S::Fault) => panic!("no fault in this run: {x:?}"),
            None => assert!(!x.feedback_valid, "{x:?}"),
        }
        if x.torque_request_nm != 0.0 {
            assert_eq!(x.inverter_state, Some(S::TorqueControl.code()), "{x:?}");
        }
    }
    let first = |f: &dyn Fn(&bsg_hil::trace::EcuRow) -> bool| rows.iter().position(f);
    let torque_mode = first(&|x| x.mode_sent == Some(OpMode::Torque.code())).unwrap();
    let in_torque = first(&|x| x.inverter_state == Some(S::TorqueControl.code())).unwrap();
    let torque = first(&|x| x.torque_request_nm != 0.0).unwrap();
    assert!(torque_mode < in_torque && in_torque <= torque);
}

/// A scenario that contradicts the vendor's DBC is warned of: an ECU loop faster than the speed
/// message's cycle (the bench's 1 ms left in), a speed resolution other than the speed signal's
/// step. The shipped mapping has neither.
#[test]
fn a_loop_or_resolution_the_dbc_contradicts_is_warned_of() {
    let has = |w: &[String], needle: &str| w.iter().any(|x| x.contains(needle));
    let ok = sim::run(&load(&[]), TuningKind::ActiveDamping)
        .unwrap()
        .summary;
    assert!(
        !has(&ok.warnings, "DBC cycle") && !has(&ok.warnings, "quantises"),
        "{:?}",
        ok.warnings
    );
    let step = load(&[]).inverter.speed_resolution_rpm;
    let w = sim::run(
        &load(&[&format!("inverter.speed_resolution_rpm={}", step / 4.0)]),
        TuningKind::ActiveDamping,
    )
    .unwrap()
    .summary
    .warnings;
    assert!(has(&w, &format!("in steps of {step} rpm")), "{w:?}");
    let w = sim::run(&load(&["ecu.cycle_s=0.005"]), TuningKind::ActiveDamping)
        .unwrap()
        .summary
        .warnings;
    assert!(has(&w, "new speed every 2 of its cycles"), "{w:?}");
}

/// A DBC naming one node as the sender both of the command the ECU sends and of the status the
/// plant sends: a warning naming both messages (the shipped mapping, VCU and MCU apart, has none).
#[test]
fn a_dbc_sender_on_both_sides_of_the_mapping_is_warned_of() {
    let has = |w: &[String]| w.iter().any(|x| x.contains("as the sender of"));
    let ok = sim::run(&load(&[]), TuningKind::ActiveDamping)
        .unwrap()
        .summary;
    assert!(!has(&ok.warnings), "{:?}", ok.warnings);
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // Windows-1252: replaced as bytes.
    let text = std::fs::read(root.join("dbc/examples/acme_bsg48_mcu.dbc")).unwrap();
    let (from, to) = (b"MCU_Command: 8 VCU", b"MCU_Command: 8 MCU");
    let at = text.windows(from.len()).position(|w| w == from).unwrap();
    let mut swapped = text.clone();
    swapped[at..at + from.len()].copy_from_slice(to);
    let dir = root.join("target/test-vendor-sender");
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("acme_one_sender.dbc");
    std::fs::write(&f, swapped).unwrap();
    let set = format!(
        "bus.dbc=[\"{}\", \"{}\"]",
        root.join("dbc/bsg_p0.dbc").display(),
        f.display()
    );
    let w = sim::run(&load(&[&set]), TuningKind::ActiveDamping)
        .unwrap()
        .summary
        .warnings;
    assert!(
        w.iter().any(|x| x.contains(
            "names MCU as the sender of MCU_Command (the ECU sends it) and of MCU_Status"
        )),
        "{w:?}"
    );
}

/// The vendor's DBC declares no E2E: without `[bus.e2e]` its torque request and speed go out
/// unprotected, which the run warns of, naming the table to write (the shipped mapping has it,
/// and no warning).
#[test]
fn a_torque_loop_without_e2e_is_warned_of() {
    let has = |w: &[String], m: &str| {
        w.iter().any(|x| {
            x.contains(&format!("{m} carries")) && x.contains("no E2E counter or checksum")
        })
    };
    let ok = sim::run(&load(&[]), TuningKind::ActiveDamping)
        .unwrap()
        .summary;
    assert!(!has(&ok.warnings, "MCU_Command"), "{:?}", ok.warnings);
    let w = sim::run(&load(&["bus.e2e={}"]), TuningKind::ActiveDamping)
        .unwrap()
        .summary
        .warnings;
    assert!(has(&w, "MCU_Command") && has(&w, "MCU_Status1"), "{w:?}");
    assert!(
        w.iter().any(|x| x.contains("[bus.e2e.MCU_Command]")),
        "{w:?}"
    );
}

/// A role on a multiplexed message is refused at load, naming the key: its signal is in some
/// frames only and decodes as NaN in the others, which the ECU read as "no derating" (a
/// new user's vendor DBC with the available torque on page 1 of a multiplexed status).
#[test]
fn a_role_on_a_multiplexed_message_is_refused() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("dbc/bsg_p0.dbc")).unwrap();
    // FaultBits becomes the page switch, TorqueAvail page 1's.
    let text = text
        .replace(" SG_ FaultBits : 48|8@1+", " SG_ FaultBits M : 48|8@1+")
        .replace(
            " SG_ TorqueAvail : 56|8@1+",
            " SG_ TorqueAvail m1 : 56|8@1+",
        );
    let dir = root.join("target/test-vendor-mux");
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("bsg_p0_mux.dbc");
    std::fs::write(&f, text).unwrap();
    let set = format!("bus.dbc=\"{}\"", f.display());
    let sets = vec![set];
    let s = Scenario::load(&root.join("config/engine-start.toml"), &sets).unwrap();
    let db = s.load_dbc().unwrap();
    let e = s.resolve_roles(&db).unwrap_err().to_string();
    assert!(
        e.contains("bus.roles.") && e.contains("INV_Status is multiplexed"),
        "{e}"
    );
}

/// A state or mode map whose codes are swapped within the DBC's value table passes every check
/// (both sides of a dry run agree); the labels tell: a warning names the code, its label, what
/// the label reads as and what the map makes it. The shipped mapping has none.
#[test]
fn a_map_that_contradicts_the_dbc_labels_is_warned_of() {
    let warned = |s: &Scenario| {
        let db = s.load_dbc().unwrap();
        s.resolve_roles(&db).unwrap().label_warnings(&db)
    };
    assert_eq!(warned(&load(&[])), Vec::<String>::new());
    // 8 "Fault" read as init, 4 "Run" as fault (and 0 "Boot" as torque control).
    let w = warned(&load(&[
        r#"bus.roles.inverter_state={ signal = "MCU_Status1.MCU_OpState", map = { 0 = "torque-control", 1 = "disabled", 2 = "disabled", 3 = "ready", 4 = "fault", 8 = "init", 9 = "fault" } }"#,
    ]));
    for needle in [
        "DBC code 8 of MCU_Status1.MCU_OpState is \"Fault\" in its value table, which reads as `fault`, but the map makes it `init`",
        "code 4 of MCU_Status1.MCU_OpState is \"Run\" in its value table, which reads as `torque-control`, but the map makes it `fault`",
        "code 0 of MCU_Status1.MCU_OpState is \"Boot\" in its value table, which reads as `init`",
    ] {
        assert!(w.iter().any(|x| x.contains(needle)), "{needle}: {w:?}");
    }
    assert_eq!(w.len(), 3, "{w:?}");
    // The mode sent: torque and fault reset swapped.
    let w = warned(&load(&[
        r#"bus.roles.inverter_mode={ signal = "MCU_Command.MCU_ModeReq", map = { off = 0, standby = 2, torque = 7, fault-reset = 5 } }"#,
    ]));
    assert_eq!(w.len(), 2, "{w:?}");
    assert!(
        w.iter()
            .any(|x| x.contains("\"ClearFault\"") && x.contains("makes it `torque`")),
        "{w:?}"
    );
}

/// `bytes` is half-open: `[0, 6]` written for "bytes 0 to 6" leaves the vendor's alive counter
/// (byte 6) unprotected, and `[0, 8]` takes in the checksum's own byte, which is skipped, not fed
/// as zero. Both run (both sides agree), so each gets a warning saying what it does; the
/// shipped `[0, 7]` none.
#[test]
fn an_e2e_byte_range_that_misses_the_counter_or_takes_in_the_checksum_is_warned_of() {
    let warned = |s: &Scenario| {
        let db = s.load_dbc().unwrap();
        s.resolve_roles(&db)
            .unwrap()
            .e2e_warnings(&db)
            .into_iter()
            .filter(|w| w.contains("bytes = "))
            .collect::<Vec<_>>()
    };
    assert_eq!(warned(&load(&[])), Vec::<String>::new());
    let w = warned(&load(&["bus.e2e.MCU_Status1.bytes=[0, 6]"]));
    assert_eq!(w.len(), 1, "{w:?}");
    assert!(
        w[0].contains("[bus.e2e.MCU_Status1]")
            && w[0].contains("counter MCU_AliveCnt in byte 6 is outside it")
            && w[0].contains("write [0, 7]"),
        "{w:?}"
    );
    let w = warned(&load(&["bus.e2e.MCU_Command.bytes=[0, 8]"]));
    assert_eq!(w.len(), 1, "{w:?}");
    assert!(
        w[0].contains("checksum MCU_Chks's own byte 7") && w[0].contains("not fed as zero"),
        "{w:?}"
    );
}
