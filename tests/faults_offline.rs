//! The fault campaign offline (`bsg-hil sim --faults`, `bsg-hil campaign`): the shipped fault
//! scenarios give the detections the VM campaign asserts (tests/python/test_faults.py, the same
//! counter arithmetic), the accounting finds a silent loss and a missed rejection it is shown,
//! runs repeat exactly from their seeds, and a random campaign agrees with itself.

use std::path::Path;

use bsg_hil::config::Scenario;
use bsg_hil::dbc::monitor::{Logged, RxCounts, Verdict};
use bsg_hil::dbc::Database;
use bsg_hil::faults::account::account;
use bsg_hil::faults::campaign;
use bsg_hil::faults::hub::Entry;
use bsg_hil::faults::FaultScenario;
use bsg_hil::sim::{self, FaultRun, SimRun};

fn scenario(sets: &[&str]) -> (Scenario, Database) {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let s = Scenario::load(Path::new("config/engine-start.toml"), &sets).unwrap();
    let db = s.load_dbc().unwrap();
    (s, db)
}

fn run(name: &str, sets: &[&str]) -> (Scenario, Database, FaultScenario, SimRun, FaultRun) {
    let (s, db) = scenario(sets);
    let f = format!("tests/faults/{name}.toml");
    let sc = FaultScenario::load(Path::new(&f), &db).unwrap();
    let (r, fr) = sim::run_with_faults(&s, s.ecu.tuning, Some(&sc)).unwrap();
    (s, db, sc, r, fr.unwrap())
}

/// A run of scenario `s` under the fault scenario written in `text`.
fn run_text(s: &Scenario, db: &Database, text: &str) -> SimRun {
    let sc = FaultScenario::parse(Path::new("x.toml"), text, db).unwrap();
    sim::run_with_faults(s, s.ecu.tuning, Some(&sc)).unwrap().0
}

fn counts(r: &SimRun, plant: bool, message: &str) -> RxCounts {
    let b = r.summary.bus.as_ref().unwrap();
    let rx = if plant { &b.plant.rx } else { &b.ecu.rx };
    rx.iter()
        .find(|m| m.message == message)
        .map(|m| m.counts)
        .unwrap_or_default()
}

fn rejected(r: &SimRun, plant: bool) -> u64 {
    let b = r.summary.bus.as_ref().unwrap();
    let rx = if plant { &b.plant.rx } else { &b.ecu.rx };
    rx.iter().map(|m| m.rejected).sum()
}

/// The run's account, which must hold (no problem); returned for a closer look.
fn accounted(
    s: &Scenario,
    db: &Database,
    sc: &FaultScenario,
    r: &SimRun,
    fr: &FaultRun,
) -> bsg_hil::faults::account::Account {
    let a = account(
        db,
        sc,
        &fr.log,
        &fr.verdicts,
        r.summary.simulated_s,
        s.bus.monitor.sync_frames,
    );
    assert!(a.ok(), "{}: {:?}", sc.file.display(), a.problems());
    a
}

/// Turns the first rejected frame of `v` into an accepted one; its index.
fn accept_first_rejection(v: &mut [Logged]) -> usize {
    let bad = v
        .iter()
        .position(|l| {
            matches!(
                l,
                Logged::Frame {
                    verdict: Verdict::Rejected(_),
                    ..
                }
            )
        })
        .unwrap();
    if let Logged::Frame { verdict, .. } = &mut v[bad] {
        *verdict = Verdict::Accepted;
    }
    bad
}

#[test]
fn the_shipped_scenarios_detect_what_the_vm_campaign_asserts() {
    // Counter arithmetic (max_delta_counter = 1): a lost or untrusted frame leaves a gap, the
    // next good frame is a counter jump; a jumped counter resyncs, the next good frame jumps
    // back; n frames with one counter are n - 1 repeats and a jump back.
    let (s, db, sc, r, fr) = run("bad-crc", &[]);
    let c = counts(&r, true, "ECU_TorqueReq");
    assert_eq!((c.crc_error, c.counter_jump, rejected(&r, true)), (1, 1, 2));
    accounted(&s, &db, &sc, &r, &fr);

    let (s, db, sc, r, fr) = run("single-drop-speed", &[]);
    let c = counts(&r, false, "INV_Status");
    assert_eq!(
        (c.counter_jump, rejected(&r, false), rejected(&r, true)),
        (1, 1, 0)
    );
    assert_eq!(r.summary.bus.as_ref().unwrap().ecu.safe_entries, 0);
    accounted(&s, &db, &sc, &r, &fr);

    let (s, db, sc, r, fr) = run("counter-jump", &[]);
    assert_eq!(counts(&r, true, "ECU_TorqueReq").counter_jump, 2);
    accounted(&s, &db, &sc, &r, &fr);

    let (s, db, sc, r, fr) = run("wrong-dlc", &[]);
    let c = counts(&r, true, "ECU_TorqueReq");
    assert_eq!((c.wrong_dlc, c.counter_jump), (1, 1));
    accounted(&s, &db, &sc, &r, &fr);

    let (s, db, sc, r, fr) = run("repeated-counter", &[]);
    let c = counts(&r, false, "INV_Status");
    assert_eq!((c.counter_repeat, c.counter_jump), (2, 1));
    accounted(&s, &db, &sc, &r, &fr);

    let (s, db, sc, r, fr) = run("out-of-range-speed", &[]);
    assert_eq!(counts(&r, false, "INV_Status").out_of_range, 1);
    accounted(&s, &db, &sc, &r, &fr);

    let (s, db, sc, r, fr) = run("burst-drop-speed", &[]);
    let e = &r.summary.bus.as_ref().unwrap().ecu;
    assert_eq!(e.safe_entries, 1);
    assert_eq!(counts(&r, false, "INV_Status").timeouts, 1);
    assert!(rejected(&r, false) <= 1);
    accounted(&s, &db, &sc, &r, &fr);

    let (s, db, sc, r, fr) = run("spoof-bad-e2e", &[]);
    assert_eq!(counts(&r, true, "ECU_TorqueReq").crc_error, 5);
    accounted(&s, &db, &sc, &r, &fr);

    let (s, db, sc, r, fr) = run("random-frames", &[]);
    let b = r.summary.bus.as_ref().unwrap();
    assert_eq!(
        b.ecu.unknown_ids + b.plant.unknown_ids,
        fr.log.applied.iter().sum::<u64>()
    );
    assert_eq!(rejected(&r, true) + rejected(&r, false), 0);
    accounted(&s, &db, &sc, &r, &fr);

    let (s, db, sc, r, fr) = run("spoof-wrong-counter", &[]);
    assert_eq!(counts(&r, true, "ECU_TorqueReq").counter_jump, 2);
    accounted(&s, &db, &sc, &r, &fr);

    // Beyond the timeout: the safe state for lost feedback.
    let (s, db, sc, r, fr) = run("delay-speed", &[]);
    let e = &r.summary.bus.as_ref().unwrap().ecu;
    assert!(e.safe_entries >= 1 && counts(&r, false, "INV_Status").timeouts >= 1);
    assert_eq!(e.safe_reason.map(|x| x.name()), Some("feedback-lost"));
    accounted(&s, &db, &sc, &r, &fr);

    // Valid E2E, a frozen value: only plausibility sees it.
    let (s, db, sc, r, fr) = run("stuck-speed", &[]);
    let e = &r.summary.bus.as_ref().unwrap().ecu;
    assert_eq!(e.safe_reason.map(|x| x.name()), Some("implausible"));
    assert_eq!(rejected(&r, false), 0);
    accounted(&s, &db, &sc, &r, &fr);

    // A flood at 95 %: both sides time out; only counter jumps and timeouts, no content error.
    let (s, db, sc, r, fr) = run("flood-95", &[]);
    assert!(counts(&r, false, "INV_Status").timeouts >= 1);
    assert!(counts(&r, true, "ECU_TorqueReq").timeouts >= 1);
    let b = r.summary.bus.as_ref().unwrap();
    assert_eq!(b.ecu.safe_reason.map(|x| x.name()), Some("feedback-lost"));
    for m in b.ecu.rx.iter().chain(&b.plant.rx) {
        let c = m.counts;
        assert_eq!(
            c.crc_error + c.wrong_dlc + c.out_of_range,
            0,
            "{}",
            m.message
        );
    }
    accounted(&s, &db, &sc, &r, &fr);

    let (s, db, sc, r, fr) = run("spoof-valid-e2e", &["bus.monitor.second_sender=fault"]);
    let c = counts(&r, true, "ECU_TorqueReq");
    assert!(c.intrusion_second_sender >= 1, "{c:?}");
    assert_eq!(
        r.summary
            .bus
            .as_ref()
            .unwrap()
            .ecu
            .safe_reason
            .map(|x| x.name()),
        Some("inverter-fault")
    );
    accounted(&s, &db, &sc, &r, &fr);
}

#[test]
fn a_silent_loss_is_unexplained_and_an_accepted_bad_frame_is_missed() {
    // The drop's event taken out of the log: the counter jump it caused has no explanation.
    let (s, db, sc, r, mut fr) = run("single-drop-speed", &[]);
    accounted(&s, &db, &sc, &r, &fr);
    fr.log
        .entries
        .retain(|e| !matches!(e, Entry::Event { what: "drop", .. }));
    let a = account(&db, &sc, &fr.log, &fr.verdicts, 0.8, 2);
    assert_eq!(a.unexplained.len(), 1, "{:?}", a.problems());
    assert!(
        a.unexplained[0].contains("INV_Status"),
        "{:?}",
        a.unexplained
    );

    // The checksum-broken frame reported accepted: a miss.
    let (s, db, sc, r, mut fr) = run("bad-crc", &[]);
    accounted(&s, &db, &sc, &r, &fr);
    let bad = accept_first_rejection(&mut fr.verdicts[1]);
    let a = account(&db, &sc, &fr.log, &fr.verdicts, 0.8, 2);
    assert_eq!(a.missed.len(), 1, "{:?}", a.problems());

    // A verdict lost from the tap: the pairing itself fails.
    fr.verdicts[1].remove(bad);
    let a = account(&db, &sc, &fr.log, &fr.verdicts, 0.8, 2);
    assert!(a.tap_mismatch.is_some());

    // A genuine frame's checksum error while a delay disturbs the message: a delay changes
    // no byte, so it cannot explain it.
    let (s, db, sc, r, mut fr) = run("delay-speed", &[]);
    accounted(&s, &db, &sc, &r, &fr);
    let clean = fr
        .log
        .entries
        .iter()
        .filter(|e| matches!(e, Entry::Delivered { to: bsg_hil::faults::scenario::Side::A, .. }))
        .position(|e| {
            matches!(e, Entry::Delivered { t_s, tag, .. } if tag.fault.is_none() && *t_s > 0.06)
        })
        .unwrap();
    let frames: Vec<usize> = (0..fr.verdicts[0].len())
        .filter(|&i| matches!(fr.verdicts[0][i], Logged::Frame { .. }))
        .collect();
    if let Logged::Frame { verdict, .. } = &mut fr.verdicts[0][frames[clean]] {
        *verdict = Verdict::Rejected(bsg_hil::dbc::monitor::Reject::CrcError);
    }
    let a = account(&db, &sc, &fr.log, &fr.verdicts, 0.8, 2);
    assert_eq!(a.unexplained.len(), 1, "{:?}", a.problems());

    // A checksum broken and then delayed: still a frame that must be rejected.
    let (s, db) = scenario(&[]);
    let text = "[[fault]]\nkind = \"bad_crc\"\nmessage = \"ECU_TorqueReq\"\nat_s = 0.1\n\
                [[fault]]\nkind = \"delay\"\nmessage = \"ECU_TorqueReq\"\nat_s = 0.1\ndelay_s = 0.0005\n";
    let sc2 = FaultScenario::parse(Path::new("x.toml"), text, &db).unwrap();
    let (r2, fr2) = sim::run_with_faults(&s, s.ecu.tuning, Some(&sc2)).unwrap();
    let mut fr2 = fr2.unwrap();
    accounted(&s, &db, &sc2, &r2, &fr2);
    accept_first_rejection(&mut fr2.verdicts[1]);
    let a = account(&db, &sc2, &fr2.log, &fr2.verdicts, 0.8, 2);
    assert_eq!(a.missed.len(), 1, "{:?}", a.problems());
}

/// With a tolerated counter skip (`max_delta_counter = 3`), a dropped status frame is no
/// rejection: the next frame is accepted and the ECU's monitor counts one frame lost. The
/// account takes that count as the drop's detection (before, it called the drop undetected, a
/// disagreement in 130 of 2000 random vendor scenarios); a skip no fault explains is
/// unexplained.
#[test]
fn a_tolerated_counter_skip_is_the_drops_detection() {
    let sets = ["bus.monitor.max_delta_counter=3"];
    let (s, db, sc, r, mut fr) = run("single-drop-speed", &sets);
    let c = counts(&r, false, "INV_Status");
    assert_eq!((c.frames_lost, c.counter_jump), (1, 0), "{c:?}");
    assert_eq!(rejected(&r, false), 0, "nothing rejected at the ECU");
    let a = accounted(&s, &db, &sc, &r, &fr);
    assert_eq!(a.faults[0].detected, 1, "{:?}", a.faults[0]);
    // The logged skip is on the frame after the drop, and only there.
    let skips: Vec<f64> = fr.verdicts[0]
        .iter()
        .filter_map(|l| match *l {
            Logged::Frame { t_s, lost, .. } if lost > 0 => Some(t_s),
            _ => None,
        })
        .collect();
    assert_eq!(skips.len(), 1, "{skips:?}");
    assert!(skips[0] > 0.05 && skips[0] < 0.0525, "{skips:?}");

    // An override riding on the frame after the drop: the skip is still the drop's; the
    // override's frame arrived valid, which E2E cannot see.
    let (s2, db2) = scenario(&sets);
    let text = "[[fault]]\nkind = \"drop\"\nmessage = \"INV_Status\"\ndirection = \"b_to_a\"\nat_s = 0.05\n\
                [[fault]]\nkind = \"override\"\nmessage = \"INV_Status\"\ndirection = \"b_to_a\"\n\
                signal = \"BsgSpeed\"\nvalue = 700\nat_s = 0.0505\n";
    let sc2 = FaultScenario::parse(Path::new("x.toml"), text, &db2).unwrap();
    let (r2, fr2) = sim::run_with_faults(&s2, s2.ecu.tuning, Some(&sc2)).unwrap();
    let fr2 = fr2.unwrap();
    let a2 = accounted(&s2, &db2, &sc2, &r2, &fr2);
    assert_eq!(
        (a2.faults[0].detected, a2.faults[1].detected),
        (1, 0),
        "{:?}",
        a2.faults
    );
    assert_eq!(a2.faults[1].accepted, 1, "{:?}", a2.faults[1]);
    assert!(
        a2.faults[1]
            .undetected_because
            .is_some_and(|w| w.contains("valid frames")),
        "{:?}",
        a2.faults[1]
    );

    // A skip on a frame no fault disturbed: unexplained.
    let late = fr.verdicts[0]
        .iter()
        .rposition(|l| {
            matches!(
                l,
                Logged::Frame {
                    verdict: Verdict::Accepted,
                    ..
                }
            )
        })
        .unwrap();
    if let Logged::Frame { lost, .. } = &mut fr.verdicts[0][late] {
        *lost = 2;
    }
    let a = account(&db, &sc, &fr.log, &fr.verdicts, 0.8, 2);
    assert_eq!(a.unexplained.len(), 1, "{:?}", a.problems());
    assert!(
        a.unexplained[0].contains("2 frame(s) lost"),
        "{:?}",
        a.unexplained
    );
}

/// A random injector faster than the wire fills its own transmit queue: the frames refused
/// there are its own loss, not that of a flood that ended 270 ms before (which the account
/// then called undetected, a disagreement: campaign seed 7175378487675750394 of
/// `config/vendor-inverter.toml`, its flood losing nothing).
#[test]
fn an_injectors_own_full_queue_is_its_own_loss() {
    let s = Scenario::load(Path::new("config/vendor-inverter.toml"), &[]).unwrap();
    let db = s.load_dbc().unwrap();
    let text = "[bus]\nbitrate = 500000\n\
                [[fault]]\nkind = \"flood\"\nat_s = 0.314\nduration_s = 0.002\nid = 59\ndlc = 6\nload = 0.3927\nseed = 1015708751\n\
                [[fault]]\nkind = \"random\"\nat_s = 0.5762\ndirection = \"to_b\"\nduration_s = 0.0109\nids = \"unused\"\nrate_hz = 1622.0\nseed = 271893293\n";
    let sc = FaultScenario::parse(Path::new("x.toml"), text, &db).unwrap();
    let (r, fr) = sim::run_with_faults(&s, s.ecu.tuning, Some(&sc)).unwrap();
    let fr = fr.unwrap();
    let full: Vec<Option<usize>> = fr
        .log
        .entries
        .iter()
        .filter_map(|e| match *e {
            Entry::Event {
                fault,
                what: "own_queue_full",
                ..
            } => Some(fault),
            _ => None,
        })
        .collect();
    assert!(!full.is_empty(), "the injector's queue overflows");
    assert!(full.iter().all(|&f| f == Some(1)), "{full:?}");
    let a = accounted(&s, &db, &sc, &r, &fr);
    assert_eq!((a.faults[0].lost, a.faults[1].lost), (0, 0));
    assert_eq!(
        (a.faults[0].own_lost, a.faults[1].own_lost),
        (0, full.len() as u64)
    );
    assert!(
        a.faults[0].undetected_because.is_some(),
        "{:?}",
        a.faults[0]
    );
}

/// The engine's status never arrives (no engine ECU on the bench, a wrong ID in a vendor's
/// file): the ECU starts on the inverter's status, but one ENG_Status timeout after its start
/// it counts the engine status lost and goes to its safe state, zero torque from then on. It
/// used to crank blind until the start timeout or the envelope's torque time (a second).
#[test]
fn an_engine_status_that_never_comes_is_a_safe_state_within_its_timeout() {
    let (s, db) = scenario(&[]);
    let text = "[[fault]]\nkind = \"drop\"\nmessage = \"ENG_Status\"\ndirection = \"b_to_a\"\n\
                at_s = 0.0\nduration_s = 0.8\n";
    let r = run_text(&s, &db, text);
    let e = &r.summary.bus.as_ref().unwrap().ecu;
    assert_eq!(e.safe_reason.map(|x| x.name()), Some("engine-status-lost"));
    let c = e.safe_cause.as_ref().unwrap();
    assert_eq!(
        (c.message.as_str(), c.cause.as_str()),
        ("ENG_Status", "never-received")
    );
    let timeout_s = db.by_name("ENG_Status").unwrap().1.timeout_s.unwrap();
    let safe = bsg_hil::ecu::EcuState::SafeState.code();
    let first = r.trace.iter().find(|x| x.ecu_state == safe).unwrap().t_s;
    // Within the timeout and two ECU cycles (the trace row after the cycle).
    assert!(first <= timeout_s + 2.0 * s.ecu.cycle_s, "{first}");
    // The request the plant's rows show is the one it received: a bus cycle later.
    assert!(r
        .trace
        .iter()
        .filter(|x| x.t_s > first + 2.0 * s.ecu.cycle_s)
        .all(|x| x.torque_request_nm == 0.0 && x.ecu_state == safe));
}

/// A safe state for lost feedback names the message and why: the frames stopped (a delay past
/// the timeout), or they came and were rejected (a checksum burst past the timeout); the report,
/// the run's warning and the event say the same.
#[test]
fn a_safe_states_cause_names_the_message_and_why() {
    let (s, db) = scenario(&[]);
    let timeout_s = db.by_name("INV_Status").unwrap().1.timeout_s.unwrap();
    let burst = "[[fault]]\nkind = \"bad_crc\"\nmessage = \"INV_Status\"\n\
                 direction = \"b_to_a\"\nat_s = 0.05\nduration_s = 0.05\n";
    let delayed = std::fs::read_to_string("tests/faults/delay-speed.toml").unwrap();
    for (text, rejected) in [(delayed.as_str(), None), (burst, Some("crc_error"))] {
        let r = run_text(&s, &db, text);
        let e = &r.summary.bus.as_ref().unwrap().ecu;
        assert_eq!(e.safe_reason.map(|x| x.name()), Some("feedback-lost"));
        let c = e.safe_cause.as_ref().expect("a cause");
        assert_eq!(c.message, "INV_Status", "{c:?}");
        assert_eq!(c.cause, "timed-out", "{c:?}");
        assert_eq!(c.last_frame_rejected.as_deref(), rejected, "{c:?}");
        // The age it gives is past the timeout, within two ECU cycles of it.
        let age: f64 = c
            .text
            .split("no accepted frame for ")
            .nth(1)
            .and_then(|t| t.split(' ').next())
            .and_then(|t| t.parse().ok())
            .unwrap_or_else(|| panic!("{}", c.text));
        assert!(
            age >= timeout_s - 1e-9 && age <= timeout_s + 2.0 * s.ecu.cycle_s + 1e-9,
            "{age} {}",
            c.text
        );
        assert!(
            r.summary
                .warnings
                .iter()
                .any(|w| w.contains("feedback-lost") && w.contains(&c.text)),
            "{:?}",
            r.summary.warnings
        );
    }
}

/// An inverter that latches its fault (the torque requests stopped past its timeout): the cause
/// gives the state code and fault bits it reported, as the DBC names them.
#[test]
fn an_inverter_faults_cause_gives_its_state_and_fault_bits() {
    let (s, db) = scenario(&[]);
    let text = "[[fault]]\nkind = \"drop\"\nmessage = \"ECU_TorqueReq\"\n\
                direction = \"a_to_b\"\nat_s = 0.05\nduration_s = 0.03\n";
    let r = run_text(&s, &db, text);
    let e = &r.summary.bus.as_ref().unwrap().ecu;
    assert_eq!(e.safe_reason.map(|x| x.name()), Some("inverter-fault"));
    let c = e.safe_cause.as_ref().unwrap();
    assert_eq!(
        (c.message.as_str(), c.cause.as_str()),
        ("INV_Status.InvState", "inverter-fault")
    );
    // The bench's fault code and its request-timeout bit (src/node/safety.rs).
    let fault = bsg_hil::node::safety::InverterState::Fault.code();
    let bit = bsg_hil::node::safety::bit::TIMEOUT;
    assert_eq!(
        c.text,
        format!("INV_Status.InvState = {fault}: the inverter reports its fault, INV_Status.FaultBits = {bit}")
    );
}

#[test]
fn a_run_repeats_exactly_from_its_seed() {
    let (s, db) = scenario(&[]);
    let targets = campaign::targets(&s, s.ecu.tuning, &db).unwrap();
    for k in 0..4 {
        let seed = campaign::scenario_seed(99, k);
        let text = campaign::random_scenario(seed, &db, &targets, 2);
        assert_eq!(text, campaign::random_scenario(seed, &db, &targets, 2));
        let sc = FaultScenario::parse(Path::new("x.toml"), &text, &db).unwrap();
        let a = sim::run_with_faults(&s, s.ecu.tuning, Some(&sc))
            .unwrap()
            .1
            .unwrap();
        let b = sim::run_with_faults(&s, s.ecu.tuning, Some(&sc))
            .unwrap()
            .1
            .unwrap();
        assert_eq!(a.log.entries, b.log.entries, "{text}");
        assert_eq!(a.verdicts, b.verdicts);
    }
}

#[test]
fn a_small_random_campaign_accounts_for_every_rejection() {
    let (s, db) = scenario(&[]);
    let targets = campaign::targets(&s, s.ecu.tuning, &db).unwrap();
    let run = |shard| {
        let spec = campaign::CampaignSpec {
            seed: 5,
            count: 120,
            max_faults: 2,
            jobs: 2,
            shard,
        };
        campaign::campaign(&s, s.ecu.tuning, &db, &targets, spec, &|_| {})
    };
    let r = run(bsg_hil::sweep::grid::Shard::ALL);
    assert_eq!(r.scenarios, 120);
    assert!(r.disagreements.is_empty(), "{:?}", r.disagreements);
    // Sharded as a sweep is: the shards run every scenario once, so their figures add up to
    // the whole campaign's.
    let part = |index| run(bsg_hil::sweep::grid::Shard { index, count: 3 });
    let shards = [part(1), part(2), part(3)];
    assert_eq!(shards.iter().map(|x| x.scenarios).sum::<u64>(), 120);
    assert_eq!(shards.iter().map(|x| x.events).sum::<u64>(), r.events);
    assert_eq!(
        shards.iter().map(|x| x.rejections).sum::<u64>(),
        r.rejections
    );
    assert!(r.rejections > 500 && r.explained == r.rejections, "{r:?}");
    // Every kind drawn.
    assert_eq!(
        r.by_kind.len(),
        bsg_hil::faults::scenario::KINDS.len(),
        "{:?}",
        r.by_kind
    );
}

#[test]
fn a_replay_that_captures_nothing_voids_the_run() {
    let (s, db) = scenario(&[]);
    // BENCH_Control is never sent by a node: nothing to capture.
    let text = "[[fault]]\nkind = \"replay\"\nmessage = \"BENCH_Control\"\nat_s = 0.1\n";
    let sc = FaultScenario::parse(Path::new("x.toml"), text, &db).unwrap();
    let fr = sim::run_with_faults(&s, s.ecu.tuning, Some(&sc))
        .unwrap()
        .1
        .unwrap();
    assert!(fr
        .log
        .failure
        .as_deref()
        .is_some_and(|f| f.contains("no frame of BENCH_Control")));
}

#[test]
fn a_safe_state_under_a_rate_limit_sends_zero_torque_at_once() {
    // The inverter's status lost for 20 ms at 50 ms, the envelope limiting the request's rate
    // to 2 N m per cycle: the ECU's safe state sends mode off, enable 0 and 0 N m in the same
    // frame (README "Safety behaviour"), not the torque it had ramping down under the limit.
    // Read from the wire (every frame the plant received), decoded by the DBC.
    let (s, db) = scenario(&["envelope.max_torque_rate_nm_s=2000"]);
    let sc = FaultScenario::load(Path::new("tests/faults/burst-drop-speed.toml"), &db).unwrap();
    let (r, _) = sim::run_logged(&s, s.ecu.tuning, Some(&sc), true).unwrap();
    let (mi, m) = db.by_name("ECU_TorqueReq").unwrap();
    let sig = |name: &str| m.signals.iter().position(|x| x.name == name).unwrap();
    let (torque, mode, enable) = (sig("TorqueReq"), sig("OpMode"), sig("Enable"));
    let (mut off, mut on_large, mut cut) = (0, 0, 0);
    let mut was_on_nm = 0.0f64;
    for (t, f) in &r.bus_log {
        if db.by_id(f.id, f.extended).map(|(i, _)| i) != Some(mi) {
            continue;
        }
        let mut v = vec![0.0; m.signals.len()];
        bsg_hil::dbc::codec::decode(m, f.payload(), &mut v);
        if v[enable] == 0.0 || v[mode] == 0.0 {
            off += 1;
            cut += usize::from(was_on_nm.abs() > 5.0);
            assert_eq!(
                v[torque], 0.0,
                "at {t} s: torque {} N m with the torque off",
                v[torque]
            );
            was_on_nm = 0.0;
        } else {
            on_large += usize::from(v[torque].abs() > 20.0);
            was_on_nm = v[torque];
        }
    }
    // The check saw what matters: torque on at the start, and the torque cut off from it by the
    // safe state (the frame after one with more than 5 N m).
    assert!(
        on_large > 10 && off > 10,
        "{on_large} frames on above 20 N m, {off} off"
    );
    assert!(cut >= 1, "no frame with the torque cut from on: {cut}");
    // And the run says it (a safe state without a fault scenario is a mismatch to look into).
    assert!(
        r.summary
            .warnings
            .iter()
            .any(|w| w.contains("safe state 1 time(s)") && w.contains("feedback-lost")),
        "{:?}",
        r.summary.warnings
    );
}

/// Faults on the same frames act in file order, each on what the one before it made: a corrupt
/// bit inside a signal a later override rewrites is gone (the override re-encodes the signal and
/// recomputes the checksum: a valid frame), while the same bit flipped after the override breaks
/// the checksum. A drop ends the chain, so a delay after it never sees the frame. The README's
/// "Several faults on one frame" says this; the gateway's `transform` runs the same loop.
#[test]
fn faults_on_the_same_frames_act_in_file_order() {
    let (s, db) = scenario(&[]);
    // TorqueAvail is bits 56..63 of INV_Status: bit 56 is its least significant bit.
    let override_ =
        "[[fault]]\nkind = \"override\"\nmessage = \"INV_Status\"\ndirection = \"b_to_a\"\n\
                     at_s = 0.3\ncount = 3\nsignal = \"TorqueAvail\"\nvalue = 60.0\n";
    let corrupt =
        "[[fault]]\nkind = \"corrupt\"\nmessage = \"INV_Status\"\ndirection = \"b_to_a\"\n\
                   at_s = 0.3\ncount = 3\nbits = [56]\n";
    let ecu_rx = |text: &str| {
        let r = run_text(&s, &db, text);
        let c = counts(&r, false, "INV_Status");
        (c.crc_error, c.counter_jump, rejected(&r, false))
    };
    // The frame after three lost ones comes four counts on, past max_delta_counter: a jump.
    assert_eq!(
        ecu_rx(&format!("{override_}{corrupt}")),
        (3, 1, 4),
        "override, then corrupt: three broken checksums"
    );
    assert_eq!(
        ecu_rx(&format!("{corrupt}{override_}")),
        (0, 0, 0),
        "corrupt, then an override of the same signal: three valid frames"
    );

    // A drop ends the chain: the delay after it, over the same window, never meets a frame (with
    // `count` it would act on the frames after the drop's: a count is of frames a fault acts on).
    let drop = "[[fault]]\nkind = \"drop\"\nmessage = \"INV_Status\"\ndirection = \"b_to_a\"\n\
                at_s = 0.3\nduration_s = 0.0025\n";
    let delay = "[[fault]]\nkind = \"delay\"\nmessage = \"INV_Status\"\ndirection = \"b_to_a\"\n\
                 at_s = 0.3\nduration_s = 0.0025\ndelay_s = 0.0004\n";
    let events = |text: &str| {
        let sc = FaultScenario::parse(Path::new("x.toml"), text, &db).unwrap();
        let (_, fr) = sim::run_with_faults(&s, s.ecu.tuning, Some(&sc)).unwrap();
        let log = fr.unwrap().log;
        let n = |kind: &str| {
            log.entries
                .iter()
                .filter(|e| matches!(e, Entry::Event { what, .. } if *what == kind))
                .count()
        };
        (n("drop"), n("delay"))
    };
    // Three status frames in the 2.5 ms window (1 ms cycle).
    assert_eq!(events(&format!("{drop}{delay}")), (3, 0));
    // Delayed first, then dropped: each frame meets both.
    assert_eq!(events(&format!("{delay}{drop}")), (3, 3));
}

/// A duplicate's copy must be rejected when it follows the frame it copies while its message is
/// fresh at the receiver (an accepted copy there is a miss, as before); once the message has
/// timed out the receiver's counter sync is dropped and the copy starts it anew: accepted, and
/// no miss (a campaign at `--max-faults 100` called it one).
#[test]
fn a_duplicate_is_a_miss_only_where_its_repeat_had_to_be_rejected() {
    let (s, db, sc, r, fr) = run("regress/duplicate-after-timeout", &[]);
    let a = accounted(&s, &db, &sc, &r, &fr);
    assert!(a.missed.is_empty());

    let (s, db) = scenario(&[]);
    let text =
        "[[fault]]\nkind = \"duplicate\"\nmessage = \"ECU_TorqueReq\"\nat_s = 0.3\ncount = 3\n";
    let sc = FaultScenario::parse(Path::new("x.toml"), text, &db).unwrap();
    let (r, fr) = sim::run_with_faults(&s, s.ecu.tuning, Some(&sc)).unwrap();
    let mut fr = fr.unwrap();
    accounted(&s, &db, &sc, &r, &fr);
    assert_eq!(counts(&r, true, "ECU_TorqueReq").counter_repeat, 3);
    accept_first_rejection(&mut fr.verdicts[1]);
    let a = account(&db, &sc, &fr.log, &fr.verdicts, 0.8, 2);
    assert_eq!(a.missed.len(), 1, "{:?}", a.problems());
    assert!(a.missed[0].contains("duplicate"), "{:?}", a.missed);
}

/// The inverter leaves torque control for one status frame mid-start (a valid frame saying
/// ready or disabled, with the BSG at ~1250 rpm): the ECU asks for 0 N m until it is back and
/// then starts from zero, for either set-point weight. It used to restart the controller with
/// its integrator at zero, whose first output is K_c·(b·ω_R − ω): in the I-P form (b = 0)
/// −1.08 N m s/rad × 130 rad/s, clamped to −75 N m, full reverse torque that turned the BSG
/// backwards to −205 rpm; with b = 1 (ω_R ≈ 200 rad/s) a full forward step. Bounds: the
/// fault-free start never asks below 0 N m; −15 N m (a fifth of the limit) leaves room for the
/// restarted loop's own undershoot (−3.7 N m measured) and none for the kick; after the dropout
/// no cycle's request steps by more than half the limit (37.5 N m; the kick is the full 75): the
/// restarted controller's first output is 0, then its proportional part answers the rotor,
/// which lost ~16 rad/s per ms without torque, with K_c · 16 rad/s ≈ 17 N m a cycle (21 N m
/// measured), the integrator adding ~2 N m.
#[test]
fn an_inverter_leaving_torque_control_mid_start_gets_no_torque_kick() {
    for b in ["0", "1"] {
        let (s, db) = scenario(&[&format!("ecu.setpoint_weight={b}")]);
        for state in [0, 1, 2] {
            let text = format!(
                "[[fault]]\nkind = \"override\"\nmessage = \"INV_Status\"\ndirection = \"b_to_a\"\nat_s = 0.1\nsignal = \"InvState\"\nvalue = {state}\n"
            );
            let r = run_text(&s, &db, &text);
            let start: Vec<_> = r.trace.iter().filter(|x| x.t_s < 0.4).collect();
            let min_req = start
                .iter()
                .map(|x| x.torque_request_nm)
                .fold(f64::INFINITY, f64::min);
            // After the dropout (at the start the engine may rock the rotor back by a few rpm).
            let min_speed = r
                .trace
                .iter()
                .filter(|x| x.t_s > 0.1)
                .map(|x| x.omega_bsg_rad_s)
                .fold(f64::INFINITY, f64::min);
            let at = format!("b = {b}, state {state}");
            assert!(min_req > -15.0, "{at}: {min_req} N m asked for");
            assert!(
                min_speed >= 0.0,
                "{at}: the BSG turned at {min_speed} rad/s"
            );
            // The glitch is seen (0 N m while out of torque control), the first request after
            // it starts near zero, and the start completes.
            let held: Vec<_> = start
                .iter()
                .filter(|x| x.t_s > 0.1015)
                .map(|x| x.torque_request_nm)
                .collect();
            assert_eq!(held.first(), Some(&0.0), "{at}: {:?}", &held[..6]);
            let step = held
                .windows(2)
                .map(|w| (w[1] - w[0]).abs())
                .fold(0.0, f64::max);
            assert!(step <= 37.5, "{at}: a step of {step} N m after the dropout");
            assert!(r.summary.idle_held, "{at}");
        }
    }
}
