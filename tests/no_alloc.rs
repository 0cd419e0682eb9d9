//! The cycle allocates nothing: plant and ECU node I/O (receive, monitor, decode, decide,
//! encode, E2E, send) and the plant's physics step, counted by a global allocator that counts
//! the allocations of the armed thread only.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use bsg_hil::bus::InProcessLink;
use bsg_hil::config::{Scenario, TuningKind};
use bsg_hil::dbc::Database;
use bsg_hil::node::ecu::EcuNode;
use bsg_hil::node::plant::PlantNode;
use bsg_hil::node::Resolved;

struct Counting;
static ALLOCS: AtomicU64 = AtomicU64::new(0);
thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    /// This thread's armed allocations (the tests run on parallel threads).
    static MINE: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    ALLOCS.fetch_add(1, Ordering::Relaxed);
    MINE.with(|m| m.set(m.get() + 1));
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if ARMED.with(|a| a.get()) {
            count();
        }
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if ARMED.with(|a| a.get()) {
            count();
        }
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn node_cycles_do_not_allocate() {
    let s = Scenario::load(Path::new("config/engine-start.toml"), &[]).unwrap();
    let db = Database::load(&s.bus.dbc).unwrap();
    let roles = Resolved::new(&db, &s).unwrap();
    let mut plant = PlantNode::new(&s, &db, roles, 0.0).unwrap();
    let mut ecu = EcuNode::new(&s, &db, roles, TuningKind::ActiveDamping, 0.0).unwrap();
    let mut link = InProcessLink::new(1024, 0);
    let cycle = |k: u64, plant: &mut PlantNode, ecu: &mut EcuNode, link: &mut InProcessLink| {
        let t = k as f64 * 1e-3;
        link.set_now(k);
        plant.io(t, &mut link.end(0));
        ecu.io(t, &mut link.end(1));
        plant.step(1e-3);
    };
    // Warm up: the crank, the engine firing, speed control released (every code path once).
    for k in 0..450 {
        cycle(k, &mut plant, &mut ecu, &mut link);
    }
    ARMED.with(|a| a.set(true));
    for k in 450..800 {
        cycle(k, &mut plant, &mut ecu, &mut link);
    }
    ARMED.with(|a| a.set(false));
    assert_eq!(
        ALLOCS.load(Ordering::Relaxed),
        0,
        "allocations in 350 cycles"
    );
    // The counter itself works.
    ARMED.with(|a| a.set(true));
    let v: Vec<u8> = Vec::with_capacity(16);
    ARMED.with(|a| a.set(false));
    drop(v);
    assert_eq!(ALLOCS.load(Ordering::Relaxed), 1);
    assert!(
        ecu.ecu.release_time_s().is_some(),
        "the warm-up reached the release"
    );
}

/// The same over a launch on the slip belt with the tensioner: car, driver, clutch, battery,
/// boost and the slip contacts allocate nothing either (counted from the pull-away on, through
/// boost and two upshifts), on this thread's own counter.
#[test]
fn launch_cycles_on_the_slip_belt_do_not_allocate() {
    let ov = [
        "belt.model=\"slip\"".to_string(),
        "belt.tensioner.arms=2".to_string(),
    ];
    let s = Scenario::load(Path::new("config/launch.toml"), &ov).unwrap();
    let db = Database::load(&s.bus.dbc).unwrap();
    let roles = Resolved::new(&db, &s).unwrap();
    let mut plant = PlantNode::new(&s, &db, roles, 0.0).unwrap();
    let mut ecu = EcuNode::new(&s, &db, roles, TuningKind::ActiveDamping, 0.0).unwrap();
    let mut link = InProcessLink::new(1024, 0);
    let mut counted = 0;
    let mut boosted = false;
    for k in 0..12_000u64 {
        let t = k as f64 * 1e-3;
        let arm = k >= 2_000;
        link.set_now(k);
        let before = MINE.with(|m| m.get());
        ARMED.with(|a| a.set(arm));
        plant.io(t, &mut link.end(0));
        let out = ecu.io(t, &mut link.end(1));
        plant.step(1e-3);
        ARMED.with(|a| a.set(false));
        counted += MINE.with(|m| m.get()) - before;
        boosted |= out.state == bsg_hil::ecu::EcuState::Boost;
    }
    assert!(boosted, "the window covered the boost");
    assert_eq!(counted, 0, "allocations in 10 000 launch cycles");
}
