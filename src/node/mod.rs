//! Bench nodes: the plant and the ECU as bus participants. A node owns its model, a receive
//! [`Monitor`](crate::dbc::monitor::Monitor) and a transmit
//! [`TxScheduler`](crate::dbc::tx::TxScheduler), and does one I/O step per call with time
//! passed in. The offline simulator runs both nodes over an in-process bus; the real-time
//! processes run one node each over SocketCAN. The same code either way.
//!
//! Roles ([`roles`], `[bus.roles]` in the scenario) map what the nodes exchange to
//! `Message.Signal` names of the DBC, with a conversion to the bench's units and codes. At
//! start-up every role is resolved and checked: it exists, its message is cyclic (so it has a
//! timeout), its range can carry what the bench needs (e.g. the torque request must span
//! ±M_max), no signal plays two roles and no message has two senders.

pub mod arming;
pub mod cause;
pub mod ecu;
pub mod plant;
pub mod roles;
pub mod safety;

use serde::Serialize;

pub use roles::{Resolved, Role, RoleError, RoleId};

use crate::bus::{Bus, BusError, Frame};
use crate::dbc::monitor::{Monitor, Verdict};
use crate::dbc::tx::{TxReport, TxScheduler};
use crate::dbc::Database;

/// Tolerance of the transmit schedule against the node's clock (times on a ns grid; message
/// cycles are whole milliseconds or more).
pub const TX_TOL_S: f64 = 1e-6;

/// Clamps a value into a signal's range and rounds it to the raw grid, so a node never fails to
/// encode a physical value that drifted a hair past a limit. Counted by the caller.
#[inline]
pub fn fit(db: &Database, r: Role, v: f64) -> (f64, bool) {
    let s = &db.messages[r.msg].signals[r.sig];
    if !v.is_finite() {
        return (0.0f64.clamp(s.min, s.max.max(s.min)), true);
    }
    if s.has_range() && (v < s.min || v > s.max) {
        return (v.clamp(s.min, s.max), true);
    }
    (v, false)
}

/// Counts of a node's transmit side.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct TxCounts {
    /// Frames sent.
    pub frames_sent: u64,
    /// Frames not sent: transmit queue full (ENOBUFS).
    pub send_queue_full: u64,
    /// Frames not sent: other bus errors, or a value that could not be encoded.
    pub send_errors: u64,
    /// Values clamped into a signal's range before encoding.
    pub values_clamped: u64,
    /// Codes the DBC has no value for (kept at the last value sent): cycles in which a message
    /// due to be sent would carry one.
    #[serde(default)]
    pub codes_unmapped: u64,
}

/// A fixed-capacity list of (signal, DBC value) to send outside the schedule
/// ([`Outbox::send_now`]), built without allocation.
pub struct Fields<const N: usize> {
    items: [(Role, f64); N],
    n: usize,
}

impl<const N: usize> Default for Fields<N> {
    fn default() -> Self {
        Fields {
            items: [(Role { msg: 0, sig: 0 }, 0.0); N],
            n: 0,
        }
    }
}

impl<const N: usize> Fields<N> {
    /// A bench value for a role, converted to the DBC's units (nothing for an absent role).
    pub fn value(&mut self, roles: &Resolved, r: RoleId, bench: f64) {
        if let Some(b) = roles.get(r) {
            self.put(b.at, b.to_dbc(bench));
        }
    }

    /// A bench code for a role, as the DBC's code; false if the DBC has none for it.
    pub fn code(&mut self, roles: &Resolved, r: RoleId, bench: u8) -> bool {
        match roles.get(r) {
            Some(b) => match b.encode_code(bench) {
                Some(v) => {
                    self.put(b.at, v);
                    true
                }
                None => false,
            },
            None => true,
        }
    }

    fn put(&mut self, at: Role, v: f64) {
        if self.n < N {
            self.items[self.n] = (at, v);
            self.n += 1;
        }
    }

    /// The list.
    pub fn as_slice(&self) -> &[(Role, f64)] {
        &self.items[..self.n]
    }
}

/// A role's value in bench units from the monitor's last accepted frame (None: absent).
pub fn read(mon: &Monitor, roles: &Resolved, r: RoleId) -> Option<f64> {
    roles
        .get(r)
        .map(|b| b.to_bench(mon.values(b.at.msg)[b.at.sig]))
}

/// A role's bench code from the monitor's last accepted frame (None: absent, or a DBC code the
/// binding does not know).
pub fn read_code(mon: &Monitor, roles: &Resolved, r: RoleId) -> Option<u8> {
    roles
        .get(r)
        .and_then(|b| b.decode_code(mon.values(b.at.msg)[b.at.sig]))
}

/// Whether any of the roles' messages had a second sender since the last call (the monitor's
/// `second_sender = "fault"`); each message is told once.
pub fn take_intrusion(mon: &mut Monitor, roles: &Resolved, rs: &[RoleId]) -> bool {
    rs.iter()
        .filter_map(|&r| roles.get(r).map(|b| b.at.msg))
        .fold(false, |any, m| mon.take_intrusion(m) | any)
}

/// Whether a role's message is usable at `t_s` (an absent role: `absent_is`).
pub fn usable(mon: &Monitor, roles: &Resolved, r: RoleId, t_s: f64, absent_is: bool) -> bool {
    roles
        .get(r)
        .map_or(absent_is, |b| mon.usable(b.at.msg, t_s))
}

/// A node's transmit side: the DBC schedule, the values of its messages and one frame buffer,
/// all allocated at start-up.
///
/// A cycle: [`Outbox::begin`] finds the messages due, [`Outbox::value`] and [`Outbox::code`]
/// write the roles' values into those (the values of messages not due are not worked out),
/// [`Outbox::send_due`] sends them.
pub struct Outbox {
    tx: TxScheduler,
    values: Vec<Vec<f64>>,
    /// The messages due this cycle, a bit each (database index).
    due: Vec<u64>,
    frame: Frame,
    tol_s: f64,
    /// The shared clock's reading at t = 0, ms (authenticated messages' freshness).
    clock_origin_ms: f64,
    /// Counts.
    pub counts: TxCounts,
}

impl Outbox {
    /// Schedules messages `msgs` (database indices) from `t0_s`; `tol_s` absorbs clock rounding.
    pub fn new(db: &Database, msgs: &[usize], t0_s: f64, tol_s: f64) -> Result<Self, String> {
        let names: Vec<&str> = msgs.iter().map(|&i| db.messages[i].name.as_str()).collect();
        Ok(Outbox {
            tx: TxScheduler::new(db, &names, t0_s)?,
            values: db
                .messages
                .iter()
                .map(|m| vec![0.0; m.signals.len()])
                .collect(),
            due: vec![0; db.messages.len().div_ceil(64)],
            frame: Frame::new(0, false, &[]),
            tol_s,
            clock_origin_ms: 0.0,
            counts: TxCounts::default(),
        })
    }

    /// Sets the shared clock's reading at t = 0 (CLOCK_MONOTONIC of the common start, ms).
    pub fn set_clock_origin_ms(&mut self, ms: f64) {
        self.clock_origin_ms = ms;
    }

    /// Starts a cycle at `t_s`: notes the messages [`Self::send_due`] will send (nothing is
    /// sent or advanced yet).
    pub fn begin(&mut self, t_s: f64) {
        self.due.fill(0);
        self.tx.mark_due(t_s, self.tol_s, &mut self.due);
    }

    #[inline]
    fn is_due(&self, mi: usize) -> bool {
        self.due[mi / 64] & (1 << (mi % 64)) != 0
    }

    /// A bench value for a role, in the DBC's units, into its message if that is due (clamped
    /// into the signal's range and counted if need be); nothing for an absent role.
    #[inline]
    pub fn value(&mut self, db: &Database, roles: &Resolved, r: RoleId, bench: f64) {
        if let Some(b) = roles.get(r).filter(|b| self.is_due(b.at.msg)) {
            self.store(db, b.at, b.to_dbc(bench));
        }
    }

    /// A bench code for a role, as the DBC's code, into its message if that is due; false if
    /// the DBC has no code for it (the last value sent stays).
    #[inline]
    pub fn code(&mut self, db: &Database, roles: &Resolved, r: RoleId, bench: u8) -> bool {
        match roles.get(r).filter(|b| self.is_due(b.at.msg)) {
            Some(b) => match b.encode_code(bench) {
                Some(v) => {
                    self.store(db, b.at, v);
                    true
                }
                None => false,
            },
            None => true,
        }
    }

    #[inline]
    fn store(&mut self, db: &Database, at: Role, v: f64) {
        let (v, clamped) = fit(db, at, v);
        self.counts.values_clamped += u64::from(clamped);
        self.values[at.msg][at.sig] = v;
    }

    /// Sends every message due at `t_s` (as [`Self::begin`] found them), with the values set.
    pub fn send_due(&mut self, t_s: f64, bus: &mut dyn Bus) {
        while let Some(mi) = self.tx.due(t_s, self.tol_s) {
            self.send(mi, t_s, bus);
        }
    }

    /// Sets values and sends message `mi` at `t_s`, outside its schedule.
    pub fn send_now(&mut self, mi: usize, t_s: f64, fields: &[(Role, f64)], bus: &mut dyn Bus) {
        for &(role, v) in fields {
            if role.msg == mi {
                self.values[mi][role.sig] = v;
            }
        }
        self.send(mi, t_s, bus);
    }

    fn send(&mut self, mi: usize, t_s: f64, bus: &mut dyn Bus) {
        // The shared clock is read for authenticated messages only (their freshness).
        let now_ms = if self.tx.signs(mi) {
            crate::dbc::secoc::clock_ms(self.clock_origin_ms, t_s)
        } else {
            0
        };
        if self
            .tx
            .build_at(mi, &self.values[mi], &mut self.frame, now_ms)
            .is_err()
        {
            self.counts.send_errors += 1;
            return;
        }
        match bus.send(&self.frame) {
            Ok(()) => self.counts.frames_sent += 1,
            Err(BusError::QueueFull) => self.counts.send_queue_full += 1,
            Err(_) => self.counts.send_errors += 1,
        }
    }

    /// Per-message report (allocates; off the cycle).
    pub fn report(&self) -> Vec<TxReport> {
        self.tx.report()
    }
}

/// Takes every pending frame through the monitor at `t_s`, calling `each` with the monitor, the
/// verdict and the frame's message index; then advances the monitor's time. Returns the
/// number of receive errors (the read stops at the first).
pub fn drain(
    bus: &mut dyn Bus,
    mon: &mut Monitor,
    t_s: f64,
    mut each: impl FnMut(&Monitor, Verdict, Option<usize>),
) -> u64 {
    let mut errors = 0;
    loop {
        match bus.try_recv() {
            Ok(Some(f)) => {
                let (v, mi) = mon.receive(t_s, f.id, f.extended, f.payload());
                each(mon, v, mi);
            }
            Ok(None) => break,
            Err(_) => {
                errors += 1;
                break;
            }
        }
    }
    mon.poll(t_s);
    errors
}
