//! The fault gateway offline: an in-process bus between the ECU (side A) and the plant (side B)
//! that applies a [`FaultScenario`] on simulated time, as `tools/bsghil_tools/gateway.py` does
//! between two CAN interfaces.
//!
//! Frames sent by one side are forwarded to the other through the scenario's forwarding faults
//! (drop, delay, duplicate, corrupt, bad_crc, counter_freeze, counter_jump, override, stuck,
//! dlc, reorder, blackout), in file order, as the gateway's `transform`; injectors (inject,
//! replay, random, flood) run at their times. With `[bus]` every frame crosses the emulated wire
//! ([`super::wire`]: bit time, arbitration, transmit queues, floods). Time is the simulated
//! clock's; t = 0 is the first cycle (the gateway's first frame). Each fault draws from its own
//! ChaCha8 stream seeded by its `seed` (default: its index), so a run is reproducible.
//!
//! Everything is logged ([`Entry`]): each fault event, with the side and message it touches, and
//! each frame handed to a node, in delivery order, with the fault that made or changed it. The
//! campaign ([`super::campaign`]) pairs the deliveries with the receiving monitor's verdicts.
//! Offline only: it allocates and its state sits behind a `RefCell` shared by the two endpoints.

use std::cell::RefCell;
use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap};
use std::rc::Rc;

use rand_chacha::rand_core::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::scenario::{Bits, Dir, Fault, FaultScenario, InjectE2e, Kind, Side};
use super::wire::Wire;
use crate::bus::{Bus, BusError, Frame};
use crate::dbc::{codec, e2e, Database};
use crate::rt::clock::{Clock, SimClock};

/// What made or changed a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Tag {
    /// The last fault that acted on it (None: a genuine frame as sent).
    pub fault: Option<usize>,
    /// Every fault that acted on it (bit i: fault i; faults past 63 only as `fault`).
    pub faults: u64,
    /// The receiver must reject it (or find its ID unknown) whatever came before: a broken
    /// checksum, a wrong length, a value out of range, a changed or forged authenticated
    /// frame, an ID the DBC does not have.
    pub must_reject: bool,
    /// When the frame was first sent (by its node, or by the injector).
    pub sent_ns: i64,
    /// Its bytes are not what its sender sent (changed, forged, replayed): only then can a
    /// content rejection (length, checksum, range) be a fault's doing.
    pub changed: bool,
    /// A duplicate's copy of a message with a counter, handed to its receiver right after the
    /// frame it copies (the delivery checks the frame before it: something else in between,
    /// e.g. a replayed frame under a flood's reordering, moves the receiver's counter, and the
    /// copy may then be taken, as an AUTOSAR receiver would). It repeats that frame's counter:
    /// a rejection, unless the message had timed out at the receiver, whose counter sync is
    /// then dropped and the next frame starts it anew (the account checks that).
    pub copy: bool,
}

impl Tag {
    /// A frame injector `fault` made at `sent_ns`.
    fn injected(fault: usize, must_reject: bool, sent_ns: i64) -> Tag {
        Tag {
            fault: Some(fault),
            faults: bit(fault),
            must_reject,
            sent_ns,
            changed: true,
            copy: false,
        }
    }
}

/// A frame the receiver must reject on its content alone: length, checksum, a value out of
/// range.
fn content_bad(m: &crate::dbc::MessageDef, frame: &Frame) -> bool {
    if usize::from(frame.len) != m.size || !e2e::crc_ok(m, frame.payload()) {
        return true;
    }
    let mut v = vec![0.0; m.signals.len()];
    codec::decode(m, frame.payload(), &mut v)
        .out_of_range
        .is_some()
}

/// One line of the hub's log, in the order things happened.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Entry {
    /// A fault acted (or a consequence of one: a reorder's release, a full queue).
    Event {
        /// When.
        t_s: f64,
        /// The fault (None: the emulated wire refused a frame, `queue_full`).
        fault: Option<usize>,
        /// What: the kind, `reorder_release`, `replay_capture`, `queue_full` (a node's frame
        /// refused by its full transmit queue), `own_queue_full` (the fault's own injected
        /// frame refused by its own), `flood_end`.
        what: &'static str,
        /// The side whose reception it touches.
        to: Side,
        /// The message it touches (None: every message, a flood).
        msg: Option<usize>,
    },
    /// A frame handed to the node on `to`.
    Delivered {
        /// When the node took it.
        t_s: f64,
        /// The receiving side.
        to: Side,
        /// Identifier.
        id: u32,
        /// 29-bit identifier.
        extended: bool,
        /// What made or changed it, and when it was first sent.
        tag: Tag,
    },
}

/// Everything a run through the hub did.
#[derive(Debug, Clone, Default)]
pub struct HubLog {
    /// In order.
    pub entries: Vec<Entry>,
    /// Events per fault.
    pub applied: Vec<u64>,
    /// The run is void: a fault could not do what the scenario says (a replay that captured
    /// nothing).
    pub failure: Option<String>,
    /// Frames each side sent.
    pub sent: [u64; 2],
}

/// Per-fault working state.
#[derive(Debug, Clone, Default)]
struct FState {
    held: Option<(Frame, Tag)>,
    frozen_counter: Option<u64>,
    stuck_value: Option<f64>,
    captured: Option<Frame>,
    base: Option<Frame>,
    flood: Option<usize>,
}

/// A queued item ordered by (time, sequence).
#[derive(Debug, Clone, Copy)]
struct Timed<T> {
    t_ns: i64,
    seq: u64,
    item: T,
}

impl<T> PartialEq for Timed<T> {
    fn eq(&self, o: &Self) -> bool {
        (self.t_ns, self.seq) == (o.t_ns, o.seq)
    }
}
impl<T> Eq for Timed<T> {}
impl<T> PartialOrd for Timed<T> {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl<T> Ord for Timed<T> {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        (self.t_ns, self.seq).cmp(&(o.t_ns, o.seq))
    }
}

type Heap<T> = BinaryHeap<Reverse<Timed<T>>>;

/// An injector job: (fault, repeat number; for a flood 0 = start, u64::MAX = end).
type Job = (usize, u64);

struct State {
    db: Database,
    faults: Vec<Fault>,
    rng: Vec<ChaCha8Rng>,
    fs: Vec<FState>,
    clock: SimClock,
    latency_ns: i64,
    seq: u64,
    /// Delayed frames: (to, frame, tag, sending node).
    pending: Heap<(Side, Frame, Tag, usize)>,
    inbox: [Heap<(Frame, Tag)>; 2],
    jobs: Heap<Job>,
    counters: HashMap<(Dir, usize), u64>,
    counted: Vec<bool>,
    /// On the wire: (to, frame, tag, offered at).
    wire: Option<Wire<(Side, Frame, Tag, i64)>>,
    unused_ids: Vec<u32>,
    log: HubLog,
    scratch: Vec<(f64, (Side, Frame, Tag, i64))>,
    /// Floods: (fault, start, end), ns.
    floods: Vec<(usize, i64, i64)>,
    /// The last frame of each message delivered to each side: (side, ID, extended).
    last_delivered: HashMap<(usize, u32, bool), Frame>,
}

/// One side's bus endpoint.
pub struct Endpoint {
    side: Side,
    st: Rc<RefCell<State>>,
}

/// After the run: the log.
pub struct Handle(Rc<RefCell<State>>);

impl Handle {
    /// Takes the log.
    pub fn take_log(&self) -> HubLog {
        std::mem::take(&mut self.0.borrow_mut().log)
    }
}

/// Fault i's bit in a [`Tag`]'s mask.
pub fn bit(i: usize) -> u64 {
    if i < 64 {
        1 << i
    } else {
        0
    }
}

fn ns(t_s: f64) -> i64 {
    (t_s * 1e9).round() as i64
}

/// The endpoints of sides A (ECU) and B (plant), and the handle to the log.
pub fn hub(
    db: &Database,
    sc: &FaultScenario,
    clock: SimClock,
    latency_s: f64,
) -> (Endpoint, Endpoint, Handle) {
    let n = sc.faults.len();
    let mut counted = vec![false; db.messages.len()];
    let mut jobs: Heap<Job> = BinaryHeap::new();
    let mut seq = 0;
    for (i, f) in sc.faults.iter().enumerate() {
        let mut at = |t: f64, n: u64| {
            seq += 1;
            jobs.push(Reverse(Timed {
                t_ns: ns(t),
                seq,
                item: (i, n),
            }));
        };
        match &f.kind {
            Kind::Inject { .. } => {
                counted[f.message.unwrap_or(0)] = true;
                at(f.at_s, 0);
            }
            Kind::Random { .. } => at(f.at_s, 0),
            Kind::Replay { replay_after_s, .. } => at(f.at_s + replay_after_s, 0),
            Kind::Flood { .. } => {
                at(f.at_s, 0);
                at(f.at_s + f.duration_s.unwrap_or(0.0), u64::MAX);
            }
            _ => {}
        }
    }
    let used: std::collections::HashSet<u32> = db
        .messages
        .iter()
        .filter(|m| !m.extended)
        .map(|m| m.id)
        .collect();
    let st = State {
        db: db.clone(),
        faults: sc.faults.clone(),
        rng: sc
            .faults
            .iter()
            .map(|f| ChaCha8Rng::seed_from_u64(f.seed))
            .collect(),
        fs: vec![FState::default(); n],
        clock,
        latency_ns: ns(latency_s).max(0),
        seq,
        pending: BinaryHeap::new(),
        inbox: [BinaryHeap::new(), BinaryHeap::new()],
        jobs,
        counters: HashMap::new(),
        counted,
        wire: sc.wire.map(|w| Wire::new(w.bitrate, w.tx_queue_len, 2 + n)),
        unused_ids: (0..0x800).filter(|i| !used.contains(i)).collect(),
        log: HubLog {
            applied: vec![0; n],
            ..Default::default()
        },
        scratch: Vec::new(),
        floods: sc
            .faults
            .iter()
            .enumerate()
            .filter(|(_, f)| matches!(f.kind, Kind::Flood { .. }))
            .map(|(i, f)| (i, ns(f.at_s), ns(f.at_s + f.duration_s.unwrap_or(0.0))))
            .collect(),
        last_delivered: HashMap::new(),
    };
    let st = Rc::new(RefCell::new(st));
    (
        Endpoint {
            side: Side::A,
            st: st.clone(),
        },
        Endpoint {
            side: Side::B,
            st: st.clone(),
        },
        Handle(st),
    )
}

impl Bus for Endpoint {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        let mut st = self.st.borrow_mut();
        let now = st.clock.now_ns();
        st.advance(now);
        st.log.sent[self.side.index()] += 1;
        st.forward(self.side, *frame, now);
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        let mut st = self.st.borrow_mut();
        let now = st.clock.now_ns();
        st.advance(now);
        let q = &mut st.inbox[self.side.index()];
        if q.peek().is_some_and(|h| h.0.t_ns <= now) {
            let Some(Reverse(x)) = q.pop() else {
                return Ok(None);
            };
            let (frame, mut tag) = x.item;
            // A duplicate's copy counts as one only right after the frame it copies.
            let key = (self.side.index(), frame.id, frame.extended);
            let before = st.last_delivered.insert(key, frame);
            tag.copy &= before.is_some_and(|b| b.len == frame.len && b.data == frame.data);
            st.log.entries.push(Entry::Delivered {
                t_s: now as f64 * 1e-9,
                to: self.side,
                id: frame.id,
                extended: frame.extended,
                tag,
            });
            return Ok(Some(frame));
        }
        Ok(None)
    }
}

/// Sending node numbers on the wire: the ECU 0, the plant 1, fault i's tester 2 + i.
fn node_of(side: Side) -> usize {
    side.index()
}

impl State {
    fn t_s(t_ns: i64) -> f64 {
        t_ns as f64 * 1e-9
    }

    fn event(
        &mut self,
        t_ns: i64,
        fault: Option<usize>,
        what: &'static str,
        to: Side,
        msg: Option<usize>,
    ) {
        if let Some(i) = fault {
            if !matches!(
                what,
                "reorder_release"
                    | "replay_capture"
                    | "flood_end"
                    | "queue_full"
                    | "own_queue_full"
            ) {
                self.log.applied[i] += 1;
            }
        }
        self.log.entries.push(Entry::Event {
            t_s: Self::t_s(t_ns),
            fault,
            what,
            to,
            msg,
        });
    }

    /// Runs every job and delayed frame due by `now`, in time order, then the wire.
    fn advance(&mut self, now: i64) {
        loop {
            let job = self.jobs.peek().map(|j| j.0.t_ns).filter(|&t| t <= now);
            let pend = self.pending.peek().map(|p| p.0.t_ns).filter(|&t| t <= now);
            match (job, pend) {
                (Some(j), p) if p.is_none_or(|p| j <= p) => {
                    let Some(Reverse(x)) = self.jobs.pop() else {
                        break;
                    };
                    self.run_job(x.t_ns, x.item);
                }
                (_, Some(_)) => {
                    let Some(Reverse(x)) = self.pending.pop() else {
                        break;
                    };
                    let (to, frame, tag, node) = x.item;
                    self.emit(x.t_ns, to, frame, tag, node);
                }
                _ => break,
            }
        }
        if let Some(w) = &mut self.wire {
            let mut out = std::mem::take(&mut self.scratch);
            w.advance(Self::t_s(now), &mut out);
            for (t_end, (to, frame, mut tag, offered)) in out.drain(..) {
                self.seq += 1;
                let t = ns(t_end) + self.latency_ns;
                // A frame on the wire while a flood ran was held up by it (late, or behind
                // frames that were): the flood's consequence.
                for &(f, a, b) in &self.floods {
                    if offered <= b && ns(t_end) >= a {
                        tag.fault.get_or_insert(f);
                        tag.faults |= bit(f);
                    }
                }
                self.inbox[to.index()].push(Reverse(Timed {
                    t_ns: t,
                    seq: self.seq,
                    item: (frame, tag),
                }));
            }
            self.scratch = out;
        }
    }

    /// Sends a frame towards `to` at `t`: on the wire from `node`, or straight to its inbox.
    fn emit(&mut self, t: i64, to: Side, frame: Frame, tag: Tag, node: usize) {
        if let Some(w) = &mut self.wire {
            if !w.offer(
                Self::t_s(t),
                node,
                frame.id,
                frame.extended,
                frame.len,
                (to, frame, tag, t),
            ) {
                let msg = self.db.by_id(frame.id, frame.extended).map(|m| m.0);
                // A fault's own frame (its tester's queue was full: an injector faster than
                // the wire) is that fault's own loss, no node's frame. A node's frame: the
                // flood that filled the queue, the one running, else the last one before.
                if node >= 2 {
                    self.event(t, Some(node - 2), "own_queue_full", to, msg);
                } else {
                    let cause = self
                        .floods
                        .iter()
                        .filter(|&&(_, a, _)| a <= t)
                        .max_by_key(|&&(_, a, b)| (b >= t, a))
                        .map(|f| f.0);
                    self.event(t, cause, "queue_full", to, msg);
                }
            }
            return;
        }
        self.seq += 1;
        self.inbox[to.index()].push(Reverse(Timed {
            t_ns: t + self.latency_ns,
            seq: self.seq,
            item: (frame, tag),
        }));
    }

    fn active(&self, i: usize, t_s: f64) -> bool {
        let f = &self.faults[i];
        if t_s < f.at_s {
            return false;
        }
        match f.duration_s {
            Some(d) => t_s < f.at_s + d,
            None => self.log.applied[i] < f.count.unwrap_or(1),
        }
    }

    fn draw(&mut self, i: usize) -> f64 {
        (self.rng[i].next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A frame sent by `from` at `now`: captures for replays, counters for injections, then the
    /// forwarding faults.
    fn forward(&mut self, from: Side, frame: Frame, now: i64) {
        let dir = match from {
            Side::A => Dir::AToB,
            Side::B => Dir::BToA,
        };
        let to = dir.to();
        let t = Self::t_s(now);
        let mi = self.db.by_id(frame.id, frame.extended).map(|m| m.0);
        if let Some(mi) = mi {
            for i in 0..self.faults.len() {
                let f = &self.faults[i];
                if matches!(f.kind, Kind::Replay { .. })
                    && f.message == Some(mi)
                    && f.send_to == to
                    && t >= f.at_s
                    && self.fs[i].captured.is_none()
                {
                    self.fs[i].captured = Some(frame);
                    self.event(now, Some(i), "replay_capture", to, Some(mi));
                }
            }
            if self.counted[mi] {
                let m = &self.db.messages[mi];
                if let Some(ci) = m.counter {
                    let c = codec::extract_raw(&m.signals[ci], frame.payload(), m.size);
                    self.counters.insert((dir, mi), c);
                }
            }
        }
        let out = self.transform(dir, frame, mi, now);
        for (delay_s, fr, tag) in out {
            if delay_s <= 0.0 {
                self.emit(now, to, fr, tag, node_of(from));
            } else {
                self.seq += 1;
                self.pending.push(Reverse(Timed {
                    t_ns: now + ns(delay_s),
                    seq: self.seq,
                    item: (to, fr, tag, node_of(from)),
                }));
            }
        }
    }

    /// The gateway's `transform`: the frames to send for one received (delay, frame, tag);
    /// empty: dropped.
    fn transform(
        &mut self,
        dir: Dir,
        frame: Frame,
        mi: Option<usize>,
        now: i64,
    ) -> Vec<(f64, Frame, Tag)> {
        let t = Self::t_s(now);
        let to = dir.to();
        // (delay, frame, tag, a duplicate's extra copy)
        let mut out = vec![(
            0.0,
            frame,
            Tag {
                sent_ns: now,
                ..Tag::default()
            },
            false,
        )];
        let original = frame;
        let mut released = Vec::new();
        let mut frame = frame;
        for i in 0..self.faults.len() {
            let f = &self.faults[i];
            if f.kind.is_injector() || f.direction.is_some_and(|d| d != dir) {
                continue;
            }
            let blackout = f.kind == Kind::Blackout;
            if !blackout && (mi.is_none() || f.message != mi) {
                continue;
            }
            if f.kind == Kind::Reorder {
                if let Some(held) = self.fs[i].held.take() {
                    // The next frame goes first, then the one held back (as it was).
                    self.event(now, Some(i), "reorder_release", to, mi);
                    released.push((0.0, held.0, held.1, false));
                    continue;
                }
            }
            if !self.active(i, t) {
                continue;
            }
            let p = self.faults[i].probability;
            if self.draw(i) >= p {
                continue;
            }
            let kind = self.faults[i].kind.clone();
            let name = kind.name();
            // This fault joins every entry's tag; what an earlier one made it keeps.
            for e in &mut out {
                e.2.fault = Some(i);
                e.2.faults |= bit(i);
            }
            match kind {
                Kind::Drop | Kind::Blackout => {
                    self.event(now, Some(i), name, to, mi);
                    return released.into_iter().map(|e| (e.0, e.1, e.2)).collect();
                }
                Kind::Delay { delay_s } => {
                    self.event(now, Some(i), name, to, mi);
                    for e in &mut out {
                        e.0 += delay_s;
                    }
                    continue;
                }
                Kind::Reorder => {
                    self.fs[i].held = Some((frame, out[0].2));
                    self.event(now, Some(i), name, to, mi);
                    return released.into_iter().map(|e| (e.0, e.1, e.2)).collect();
                }
                Kind::Duplicate => {
                    self.event(now, Some(i), name, to, mi);
                    // The copy repeats the counter: rejected where there is one.
                    let has_counter = mi.is_some_and(|m| self.db.messages[m].counter.is_some());
                    let copies: Vec<_> = out
                        .iter()
                        .map(|&(d, fr, mut tag, _)| {
                            tag.copy |= has_counter;
                            (d, fr, tag, true)
                        })
                        .collect();
                    out.extend(copies);
                    continue;
                }
                _ => {}
            }
            let Some(m_ix) = mi else { continue };
            self.change(i, &kind, m_ix, &mut frame);
            self.event(now, Some(i), name, to, mi);
            let m = &self.db.messages[m_ix];
            let changed = frame.len != original.len || frame.payload() != original.payload();
            // Judged on the bytes as they now are (a second fault can undo a first), and a
            // changed authenticated frame never verifies without the key.
            let bad = content_bad(m, &frame) || (m.secoc.is_some() && changed);
            let has_counter = m.counter.is_some();
            for e in &mut out {
                e.1 = frame;
                e.2.changed = changed;
                e.2.must_reject = bad;
                e.2.copy = e.3 && has_counter;
            }
        }
        out.extend(released);
        out.into_iter().map(|e| (e.0, e.1, e.2)).collect()
    }

    /// Applies a changing kind to `frame`.
    fn change(&mut self, i: usize, kind: &Kind, mi: usize, frame: &mut Frame) {
        let before = *frame;
        let m = &self.db.messages[mi];
        let n = usize::from(frame.len);
        match kind {
            Kind::Corrupt(bits) => {
                let width = 8 * n as u32;
                let list: Vec<u32> = match bits {
                    Bits::Positions(p) => p.iter().copied().filter(|&b| b < width).collect(),
                    Bits::Random(k) => {
                        // k distinct bits of this frame.
                        let mut all: Vec<u32> = (0..width).collect();
                        let k = (*k).min(width) as usize;
                        for j in 0..k {
                            let r = j + (self.rng[i].next_u64() % (all.len() - j) as u64) as usize;
                            all.swap(j, r);
                        }
                        all.truncate(k);
                        all
                    }
                };
                for b in list {
                    frame.data[(b / 8) as usize] ^= 1 << (b % 8);
                }
            }
            Kind::BadCrc => {
                if let Some(cb) = e2e::crc_byte(m).filter(|&c| c < n) {
                    frame.data[cb] ^= 0xFF;
                }
            }
            Kind::CounterFreeze | Kind::CounterJump { .. } if n >= m.size => {
                let Some(ci) = m.counter else { return };
                let s = &m.signals[ci];
                let c = codec::extract_raw(s, frame.payload(), m.size);
                let modulus = u64::from(e2e::counter_modulus(m));
                let new = match kind {
                    Kind::CounterJump { jump } => (c + u64::from(*jump)) % modulus,
                    _ => *self.fs[i].frozen_counter.get_or_insert(c),
                };
                e2e::protect(m, &mut frame.data[..m.size], new as u8);
            }
            Kind::Override { signal, .. } | Kind::Stuck { signal } if n >= m.size => {
                let s = &m.signals[*signal];
                let value = match kind {
                    Kind::Override { value, .. } => *value,
                    _ => *self.fs[i].stuck_value.get_or_insert_with(|| {
                        codec::raw_to_physical(s, codec::extract_raw(s, before.payload(), m.size))
                    }),
                };
                if let Some(raw) = super::scenario::raw_fitting(s, value) {
                    codec::insert_raw(s, raw, &mut frame.data[..m.size], m.size);
                }
                let counter = m.counter.map_or(0, |ci| {
                    codec::extract_raw(&m.signals[ci], frame.payload(), m.size) as u8
                });
                e2e::protect(m, &mut frame.data[..m.size], counter);
            }
            Kind::Dlc { dlc } => {
                let d = usize::from(*dlc);
                frame.data[n.min(d)..].fill(0);
                frame.len = *dlc;
            }
            _ => {}
        }
    }

    fn run_job(&mut self, t: i64, (i, k): Job) {
        let f = self.faults[i].clone();
        let t_s = Self::t_s(t);
        let to = f.send_to;
        let tester = 2 + i;
        // Always later than now (a period below a nanosecond would repeat forever at one
        // instant).
        let again = |st: &mut State, at: i64| {
            let at = at.max(t + 1);
            st.seq += 1;
            st.jobs.push(Reverse(Timed {
                t_ns: at,
                seq: st.seq,
                item: (i, k + 1),
            }));
        };
        match f.kind {
            Kind::Inject {
                ref signals,
                e2e: mode,
                every_s,
            } => {
                let mi = f.message.unwrap_or(0);
                let m = &self.db.messages[mi];
                let base = *self.fs[i].base.get_or_insert_with(|| {
                    // Every signal at physical 0 (as the gateway encodes), then those given.
                    let mut fr = m.frame(&vec![0u8; m.size]);
                    for (si, s) in m.signals.iter().enumerate() {
                        let v = signals.iter().find(|x| x.0 == si).map_or(0.0, |x| x.1);
                        if let Some(raw) = super::scenario::raw_fitting(s, v) {
                            codec::insert_raw(s, raw, &mut fr.data[..m.size], m.size);
                        }
                    }
                    fr
                });
                let mut fr = base;
                let dir = match to {
                    Side::B => Dir::AToB,
                    Side::A => Dir::BToA,
                };
                if m.counter.is_some() || e2e::crc_byte(m).is_some() {
                    let last = self.counters.get(&(dir, mi)).copied().unwrap_or(0);
                    let modulus = u64::from(e2e::counter_modulus(m));
                    // A wrong counter: 7 ahead; on a 1-bit counter, where 7 ahead is the next
                    // one, the last again (a repeat).
                    let c = match mode {
                        InjectE2e::WrongCounter if modulus <= 2 => last,
                        InjectE2e::WrongCounter => last + 7,
                        _ => last + 1,
                    };
                    let c = c % modulus;
                    e2e::protect(m, &mut fr.data[..m.size], c as u8);
                    if mode == InjectE2e::BadCrc {
                        if let Some(cb) = e2e::crc_byte(m) {
                            fr.data[cb] ^= 0x5A;
                        }
                    }
                }
                // Without the key, an authenticated message's forgery never verifies.
                let tag = Tag::injected(
                    i,
                    mode == InjectE2e::BadCrc || m.secoc.is_some() || content_bad(m, &fr),
                    t,
                );
                self.emit(t, to, fr, tag, tester);
                self.event(t, Some(i), "inject", to, Some(mi));
                if k + 1 < f.count.unwrap_or(1) {
                    again(self, t + ns(every_s));
                }
            }
            Kind::Replay { every_s, .. } => {
                let mi = f.message.unwrap_or(0);
                let Some(fr) = self.fs[i].captured else {
                    let name = &self.db.messages[mi].name;
                    self.log.failure.get_or_insert(format!(
                        "replay fault {i}: no frame of {name} was captured by its replay time"
                    ));
                    return;
                };
                let tag = Tag::injected(i, self.db.messages[mi].secoc.is_some(), t);
                self.emit(t, to, fr, tag, tester);
                self.event(t, Some(i), "replay", to, Some(mi));
                if k + 1 < f.count.unwrap_or(1) {
                    again(self, t + ns(every_s));
                }
            }
            Kind::Random { rate_hz, any_id } => {
                let id = if any_id || self.unused_ids.is_empty() {
                    (self.rng[i].next_u64() % 0x800) as u32
                } else {
                    self.unused_ids
                        [(self.rng[i].next_u64() % self.unused_ids.len() as u64) as usize]
                };
                let len = (self.rng[i].next_u64() % 9) as usize;
                let mut data = [0u8; 8];
                self.rng[i].fill_bytes(&mut data);
                let fr = Frame::new(id, false, &data[..len]);
                let mi = self.db.by_id(id, false).map(|m| m.0);
                let tag = Tag::injected(
                    i,
                    mi.is_none_or(|m| content_bad(&self.db.messages[m], &fr)),
                    t,
                );
                self.emit(t, to, fr, tag, tester);
                self.event(t, Some(i), "random", to, mi);
                let next = t_s + 1.0 / rate_hz;
                let more = match f.duration_s {
                    Some(d) => next < f.at_s + d,
                    None => k + 1 < f.count.unwrap_or(1),
                };
                if more {
                    again(self, ns(next));
                }
            }
            Kind::Flood { id, dlc, load } => {
                let end = f.at_s + f.duration_s.unwrap_or(0.0);
                if k == u64::MAX {
                    for side in [Side::A, Side::B] {
                        self.event(t, Some(i), "flood_end", side, None);
                    }
                    return;
                }
                if k == 0 {
                    if let Some(w) = &mut self.wire {
                        self.fs[i].flood = Some(w.add_flood(id, dlc, load, t_s, end));
                    }
                    // One event (it is one fault acting), logged for both receiving sides.
                    self.event(t, Some(i), "flood", Side::A, None);
                    self.log.entries.push(Entry::Event {
                        t_s,
                        fault: Some(i),
                        what: "flood",
                        to: Side::B,
                        msg: None,
                    });
                }
                if f.flood_sent {
                    // The flood's frames are also sent to `to` (straight, not on the wire).
                    let fr = Frame::new(id, false, &[0u8; 8][..usize::from(dlc)]);
                    let mi = self.db.by_id(id, false).map(|m| m.0);
                    self.seq += 1;
                    self.inbox[to.index()].push(Reverse(Timed {
                        t_ns: t + self.latency_ns,
                        seq: self.seq,
                        item: (
                            fr,
                            Tag::injected(
                                i,
                                mi.is_none_or(|m| content_bad(&self.db.messages[m], &fr)),
                                t,
                            ),
                        ),
                    }));
                    let bits = f64::from(super::wire::frame_bits(dlc, false));
                    let bitrate = self.wire.as_ref().map_or(500e3, |w| w.bitrate());
                    let next = t_s + bits / (bitrate * load);
                    if next < end {
                        again(self, ns(next));
                    }
                }
            }
            _ => {}
        }
    }
}
