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
