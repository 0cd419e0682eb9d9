//! The nodes against a misbehaving bus: a full transmit queue (SocketCAN's ENOBUFS), a downed
//! interface and garbage frames are counted, never fatal inside a node, and never turn into torque.

use std::path::Path;

use bsg_hil::bus::{Bus, BusError, Frame};
use bsg_hil::config::{Scenario, TuningKind};
use bsg_hil::dbc::Database;
use bsg_hil::node::ecu::EcuNode;
use bsg_hil::node::plant::PlantNode;
use bsg_hil::node::Resolved;
use bsg_hil::rt::runner::Discard;

/// Fails sends by turns (queue full, down, ok) and delivers the frames it is given.
struct Flaky {
    n: u64,
    inbox: Vec<Frame>,
}

impl Bus for Flaky {
    fn send(&mut self, _f: &Frame) -> Result<(), BusError> {
        self.n += 1;
        match self.n % 3 {
            0 => Err(BusError::QueueFull),
            1 => Err(BusError::Down("vcan0: Network is down".into())),
            _ => Ok(()),
        }
    }
    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        Ok(self.inbox.pop())
    }
}

fn setup() -> (Scenario, Database, Resolved) {
    let s = Scenario::load(Path::new("config/engine-start.toml"), &[]).unwrap();
    let db = s.load_dbc().unwrap();
    let r = s.resolve_roles(&db).unwrap();
    (s, db, r)
}

#[test]
fn send_failures_are_counted_not_fatal() {
    let (s, db, r) = setup();
    let mut plant = PlantNode::new(&s.plant_node_params(), &db, r, 0.0).unwrap();
    let mut ecu =
        EcuNode::new(&s.ecu_node_params(), &db, r, TuningKind::ActiveDamping, 0.0).unwrap();
    let mut bus = Flaky {
        n: 0,
        inbox: Vec::new(),
    };
    for k in 0..100 {
        let t = k as f64 * 1e-3;
        plant.io(t, &mut bus, &mut Discard);
        ecu.io(t, &mut bus, &mut Discard);
        plant.step(1e-3);
    }
    let (p, e) = (plant.stats.tx, ecu.stats.tx);
    let attempts = p.frames_sent
        + p.send_queue_full
        + p.send_errors
        + e.frames_sent
        + e.send_queue_full
        + e.send_errors;
    assert_eq!(attempts, bus.n);
    assert!(
        p.send_queue_full > 0 && p.send_errors > 0 && e.send_queue_full > 0 && e.send_errors > 0
    );
}

#[test]
fn garbage_and_unknown_frames_never_become_torque() {
    let (s, db, r) = setup();
    let mut plant = PlantNode::new(&s.plant_node_params(), &db, r, 0.0).unwrap();
    let mut rng = 0x1234_5678_9ABC_DEF0u64;
    let mut next = || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        rng
    };
    for k in 0..2000 {
        let t = k as f64 * 1e-3;
        // Random payloads on the torque-request ID (wrong CRC with overwhelming odds), random
        // lengths, and random unknown IDs.
        let mut inbox = Vec::new();
        for _ in 0..3 {
            let len = (next() % 9) as usize;
            let bytes: Vec<u8> = (0..len).map(|_| next() as u8).collect();
            let id = if next() % 2 == 0 {
                0x100
            } else {
                (next() as u32) & 0x7FF
            };
            inbox.push(Frame::new(id, false, &bytes));
        }
        let mut bus = Flaky { n: 2, inbox };
        let inputs = plant.io(t, &mut bus, &mut Discard);
        assert!(
            !inputs.inverter_enable && inputs.torque_request_nm == 0.0,
            "torque from garbage at {t}"
        );
        plant.step(1e-3);
    }
    let rep = plant.report();
    assert!(rep.unknown_ids > 0);
    let req = rep
        .rx
        .iter()
        .find(|m| m.message == "ECU_TorqueReq")
        .unwrap();
    assert!(req.rejected > 0 && req.counts.accepted <= req.counts.received);
}

/// An inverter that reports its fault: a StartEngine is refused, and said so (it was dropped
/// silently); a re-arm holds the reset request until the inverter leaves its fault (a vendor's
/// wants it for 100 ms, longer than the bench's 5 cycles), then a StartEngine is taken.
#[test]
fn a_start_on_a_faulted_inverter_is_refused_aloud_and_the_reset_waits_for_the_fault() {
    use bsg_hil::dbc::tx::TxScheduler;
    use bsg_hil::ecu::EcuState;
    use bsg_hil::node::safety::InverterState;
    use bsg_hil::rt::runner::{Event, EventKind};
    let (s, db, r) = setup();
    let mut ecu =
        EcuNode::new(&s.ecu_node_params(), &db, r, TuningKind::ActiveDamping, 0.0).unwrap();
    let mut tx = TxScheduler::new(&db, &["INV_Status", "ENG_Status"], 0.0).unwrap();
    let msg = |name: &str| db.by_name(name).unwrap();
    let sig = |name: &str, s: &str| {
        let m = msg(name).1;
        m.signals.iter().position(|x| x.name == s).unwrap()
    };
    let (inv, eng, cmd) = (
        msg("INV_Status").0,
        msg("ENG_Status").0,
        msg("BENCH_Control").0,
    );
    let mut inv_v = vec![0.0; msg("INV_Status").1.signals.len()];
    let eng_v = vec![0.0; msg("ENG_Status").1.signals.len()];
    let mut cmd_v = vec![0.0; msg("BENCH_Control").1.signals.len()];
    let (state, command) = (
        sig("INV_Status", "InvState"),
        sig("BENCH_Control", "Command"),
    );
    let clears_at = 160;
    let mut events: Vec<Event> = Vec::new();
    let mut states = Vec::new();
    for k in 0..400usize {
        let t = k as f64 * 1e-3;
        let code = if k < clears_at {
            InverterState::Fault
        } else {
            InverterState::Ready
        };
        inv_v[state] = f64::from(code.code());
        let mut inbox = Vec::new();
        let mut f = Frame::new(0, false, &[]);
        tx.build(inv, &inv_v, &mut f).unwrap();
        inbox.push(f);
        if k % 10 == 0 {
            tx.build(eng, &eng_v, &mut f).unwrap();
            inbox.push(f);
        }
        // StartEngine on the faulted inverter, ReArm, StartEngine once it is ready.
        if let Some(c) = match k {
            50 => Some(1.0),
            60 => Some(2.0),
            300 => Some(1.0),
            _ => None,
        } {
            cmd_v[command] = c;
            tx.build(cmd, &cmd_v, &mut f).unwrap();
            inbox.push(f);
        }
        let mut bus = Flaky { n: 2, inbox };
        let out = ecu.io(t, &mut bus, &mut events);
        assert!(out.torque_request_nm == 0.0 || k > 300, "{k}: {out:?}");
        states.push(ecu.ecu.state());
    }
    let refused: Vec<&str> = events
        .iter()
        .filter_map(|e| match e.kind {
            EventKind::Safety {
                action: "start-refused",
                reason,
            } => Some(reason),
            _ => None,
        })
        .collect();
    assert_eq!(refused.len(), 1, "{events:?}");
    assert!(
        refused[0].contains("inverter reports its fault"),
        "{refused:?}"
    );
    assert_eq!(states[55], EcuState::Standby);
    // The reset request lasts while the inverter reports its fault, and ends soon after.
    assert!(
        states[61..clears_at]
            .iter()
            .all(|&s| s == EcuState::Rearming),
        "{:?}",
        &states[55..clears_at + 5]
    );
    assert_eq!(states[clears_at + 3], EcuState::Standby);
    assert_eq!(states[305], EcuState::Cranking);
}
