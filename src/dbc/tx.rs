//! Transmit side: frames scheduled at their DBC cycle on absolute deadlines, counters and CRC
//! filled automatically.
//!
//! Each scheduled message has a deadline `t0 + k·cycle`. [`TxScheduler::due`] reports the
//! messages whose deadline has come; the deadline then advances by whole cycles (never to
//! "now plus a cycle"), so the schedule does not drift. If a caller falls more than one cycle behind, the
//! missed slots are counted (`skipped`) and not sent in a burst.

use super::layout::Layout;
use super::{codec, e2e, Database, MessageDef};
use crate::bus::Frame;

#[derive(Debug, Clone)]
struct Slot {
    msg: usize,
    cycle_s: f64,
    next_s: f64,
    counter: u8,
    sent: u64,
    skipped: u64,
    fresh: super::secoc::FreshnessTx,
    /// Each signal's last (value bits, raw bits): see [`codec::encode_cached`].
    cache: Vec<Option<(u64, u64)>>,
    /// The message compiled for the cycle.
    layout: Layout,
}

/// Schedule of the messages one node transmits.
#[derive(Debug, Clone)]
pub struct TxScheduler {
    db: Database,
    slots: Vec<Slot>,
}

/// Per-message transmit counts.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TxReport {
    /// Message.
    pub message: String,
    /// Frames built.
    pub sent: u64,
    /// Deadlines missed by more than a cycle.
    pub skipped: u64,
}

impl TxScheduler {
    /// Schedules the named messages from `t0_s` (each must be cyclic in the DBC).
    pub fn new(db: &Database, messages: &[&str], t0_s: f64) -> Result<Self, String> {
        let mut slots = Vec::new();
        for name in messages {
            let (mi, m) = db
                .by_name(name)
                .ok_or_else(|| format!("no message `{name}` in the DBC"))?;
            let cycle_s = m.cycle_s.ok_or_else(|| {
                format!("message `{name}` has no cycle time (GenMsgCycleTime / GenMsgSendType)")
            })?;
            slots.push(Slot {
                msg: mi,
                cycle_s,
                next_s: t0_s,
                counter: 0,
                sent: 0,
                skipped: 0,
                fresh: Default::default(),
                cache: vec![None; m.signals.len()],
                layout: Layout::new(m),
            });
        }
        Ok(TxScheduler {
            db: db.clone(),
            slots,
        })
    }

    /// Sets bit `mi` of `bits` (64 a word) for each message [`Self::due`] would return at
    /// `t_s` (nothing changes).
    pub fn mark_due(&self, t_s: f64, tol_s: f64, bits: &mut [u64]) {
        for s in &self.slots {
            if s.next_s <= t_s + tol_s {
                bits[s.msg / 64] |= 1 << (s.msg % 64);
            }
        }
    }

    /// Index (into the database) of the first message due at `t_s`, advancing its deadline.
    /// Call repeatedly until `None`. `tol_s` absorbs clock granularity.
    pub fn due(&mut self, t_s: f64, tol_s: f64) -> Option<usize> {
        for s in &mut self.slots {
            if s.next_s <= t_s + tol_s {
                s.next_s += s.cycle_s;
                if s.next_s <= t_s + tol_s - s.cycle_s {
                    let behind = ((t_s + tol_s - s.next_s) / s.cycle_s).floor();
                    s.skipped += behind as u64 + 1;
                    s.next_s += (behind + 1.0) * s.cycle_s;
                }
                return Some(s.msg);
            }
        }
        None
    }

    /// Encodes message `mi` from `values`, fills counter and CRC, advances the counter.
    pub fn build(
        &mut self,
        mi: usize,
        values: &[f64],
        out: &mut Frame,
    ) -> Result<(), codec::EncodeError> {
        self.build_at(mi, values, out, 0)
    }

    /// [`Self::build`] at `now_ms` on the clock the receivers share: an authenticated message
    /// (`[bus.secoc]`) takes its freshness from it and is signed before its E2E checksum.
    pub fn build_at(
        &mut self,
        mi: usize,
        values: &[f64],
        out: &mut Frame,
        now_ms: u64,
    ) -> Result<(), codec::EncodeError> {
        let m: &MessageDef = &self.db.messages[mi];
        let mut slot = self.slots.iter_mut().find(|s| s.msg == mi);
        out.id = m.id;
        out.extended = m.extended;
        out.fd = m.fd;
        out.brs = m.brs;
        out.len = m.size as u8;
        out.data = [0; 64];
        let counter = match slot.as_deref_mut() {
            Some(s) => {
                s.layout
                    .encode_cached(m, values, &mut out.data, &mut s.cache)?;
                s.layout.protect(m, &mut out.data, s.counter);
                s.counter
            }
            None => {
                codec::encode(m, values, &mut out.data)?;
                e2e::protect(m, &mut out.data, 0);
                0
            }
        };
        if let Some(auth) = &m.secoc {
            let fv = match slot.as_deref_mut() {
                Some(s) => s.fresh.next(now_ms),
                None => now_ms,
            };
            auth.sign(&mut out.data[..m.size], fv);
            // The checksum covers the MAC: computed again, same counter.
            e2e::protect(m, &mut out.data, counter);
        }
        if let Some(s) = slot {
            s.counter = ((u16::from(s.counter) + 1) % e2e::counter_modulus(m)) as u8;
            s.sent += 1;
        }
        Ok(())
    }

    /// Whether message `mi` is authenticated (`[bus.secoc]`): its frames take the shared clock.
    #[inline]
    pub fn signs(&self, mi: usize) -> bool {
        self.db.messages[mi].secoc.is_some()
    }

    /// Next deadline of any slot.
    pub fn next_deadline_s(&self) -> Option<f64> {
        self.slots.iter().map(|s| s.next_s).min_by(f64::total_cmp)
    }

    /// Report (allocates; call off the cycle).
    pub fn report(&self) -> Vec<TxReport> {
        self.slots
            .iter()
            .map(|s| TxReport {
                message: self.db.messages[s.msg].name.clone(),
                sent: s.sent,
                skipped: s.skipped,
            })
            .collect()
    }
}
