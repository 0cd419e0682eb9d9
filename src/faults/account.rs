//! Accounting of one run through the offline fault gateway: every rejection, unknown ID and
//! timeout the two monitors counted is paired with the fault that explains it, and every fault
//! is found detected or undetected for a stated reason.
//!
//! The gateway's log lists each frame handed to a node with the fault that made or changed it
//! ([`super::hub::Tag`]); the receiving monitor's verdict log lists a verdict per frame in the
//! same order (the tap is checked: same count, same IDs). Per receiving side and message:
//! - a **tainted** frame (a fault made or changed it) that is rejected, or whose ID is unknown,
//!   is a detection of that fault; accepted, it is a miss if the fault guaranteed a rejection
//!   (`must_reject`: broken checksum, wrong length, a value out of range, a changed or forged
//!   authenticated frame, an unused ID);
//! - a fault event on the message (a frame dropped, held, delayed, altered, injected; a flood
//!   or a full transmit queue on the wire) leaves the message *disturbed* until the receiver
//!   accepts a genuine, untouched frame again: a rejection of a genuine frame while disturbed
//!   is that fault's consequence (the counter resync after a jump or a gap, a second sender's
//!   quarantine, a MAC lockout), and so is a timeout while disturbed or within one timeout of
//!   the fault's last event on the message;
//! - an accepted frame whose counter skipped within `max_delta_counter` (the monitor counts
//!   the frames lost, `frames_lost`, and takes it) is a detection of the fault disturbing the
//!   message, as a rejection would be;
//! - anything else is **unexplained**: a rejection, or a counter skip, no fault accounts for.
//!
//! A fault with events and no detection is accounted for when its frames were all accepted as
//! valid frames none of which had to be rejected (an in-range override, a stuck value, a
//! valid-E2E injection or a replay without authentication, a delay within the timeout, …: what
//! E2E cannot see, in the threat model's words), when its message has neither counter nor
//! timeout, or when its last event falls within a timeout of the end of the run. Otherwise it is
//! a disagreement.

use super::hub::{bit, Entry, HubLog, Tag};
use super::scenario::{FaultScenario, InjectE2e, Kind, Side};
use crate::dbc::monitor::{Logged, Reject, Verdict};
use crate::dbc::Database;

/// One fault's account.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FaultAccount {
    /// Its kind.
    pub kind: &'static str,
    /// Events (frames it acted on, frames it sent).
    pub events: u64,
    /// Rejections, unknown IDs, timeouts and tolerated counter skips (frames counted lost) it
    /// explains.
    pub detected: u64,
    /// Frames it made or changed that reached the receiver.
    pub delivered: u64,
    /// The nodes' frames lost to full transmit queues on its account (while it flooded the
    /// wire).
    pub lost: u64,
    /// Its own injected frames its own full transmit queue refused (an injector faster than
    /// the wire): they reached no node.
    pub own_lost: u64,
    /// Frames it made or changed that the receiver accepted.
    pub accepted: u64,
    /// Of those, frames another fault acted on too (one can undo another: two checksum
    /// inversions).
    pub accepted_shared: u64,
    /// Undetected, and why that is expected (None: detected, or a disagreement below).
    pub undetected_because: Option<&'static str>,
}

/// The account of one run.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Account {
    /// Per fault, in file order.
    pub faults: Vec<FaultAccount>,
    /// Rejections, unknown IDs and timeouts counted by both monitors.
    pub rejections: u64,
    /// Those no fault explains (a description each).
    pub unexplained: Vec<String>,
    /// Frames a fault guaranteed to be rejected that were accepted.
    pub missed: Vec<String>,
    /// Faults with events, undetected, for no accepted reason.
    pub undetected: Vec<String>,
    /// The gateway's deliveries and the monitor's verdicts do not pair (a bug of the tap).
    pub tap_mismatch: Option<String>,
    /// Faults certain to act (probability 1) that never did: no frame of their message passed
    /// in their window. Such a run tests nothing of them (`sim --faults` stops with exit 1); a
    /// campaign's random faults are not held to it.
    pub inert: Vec<String>,
}

impl Account {
    /// Nothing unaccounted.
    pub fn ok(&self) -> bool {
        self.unexplained.is_empty()
            && self.missed.is_empty()
            && self.undetected.is_empty()
            && self.tap_mismatch.is_none()
    }

    /// Fault events in all.
    pub fn events(&self) -> u64 {
        self.faults.iter().map(|f| f.events).sum()
    }

    /// One line per problem.
    pub fn problems(&self) -> Vec<String> {
        let mut p: Vec<String> = self.tap_mismatch.iter().cloned().collect();
        p.extend(self.unexplained.iter().map(|x| format!("unexplained: {x}")));
        p.extend(self.missed.iter().map(|x| format!("missed: {x}")));
        p.extend(self.undetected.iter().map(|x| format!("undetected: {x}")));
        p
    }
}

fn side_name(s: Side) -> &'static str {
    match s {
        Side::A => "ECU",
        Side::B => "plant",
    }
}

/// Accounts for a run of `end_s` seconds; `verdicts[0]` the ECU's (side A), `[1]` the plant's;
/// `sync_frames` as the monitors' (`bus.monitor.sync_frames`).
pub fn account(
    db: &Database,
    sc: &FaultScenario,
    log: &HubLog,
    verdicts: &[Vec<Logged>; 2],
    end_s: f64,
    sync_frames: u32,
) -> Account {
    let nm = db.messages.len();
    let mut acc = Account {
        faults: sc
            .faults
            .iter()
            .enumerate()
            .map(|(i, f)| FaultAccount {
                kind: f.kind.name(),
                events: log.applied.get(i).copied().unwrap_or(0),
                detected: 0,
                delivered: 0,
                lost: 0,
                own_lost: 0,
                accepted: 0,
                accepted_shared: 0,
                undetected_because: None,
            })
            .collect(),
        ..Default::default()
    };
    // The faults that can leave a counter skip: all but those that only change a value other
    // than the counter, or repeat a frame.
    let skips: Vec<bool> = sc
        .faults
        .iter()
        .map(|f| match f.kind {
            Kind::Override { signal, .. } | Kind::Stuck { signal } => {
                f.message.and_then(|m| db.messages[m].counter) == Some(signal)
            }
            Kind::Duplicate => false,
            _ => true,
        })
        .collect();
    let skippers = (0..skips.len())
        .filter(|&i| skips[i])
        .fold(0u64, |mask, i| mask | bit(i));
    // A counter skip explained by the faults of `by` that can leave one (None: by none).
    let skip_cause = |by: Tag| {
        let t = Tag {
            faults: by.faults & skippers,
            fault: by.fault.filter(|&f| skips.get(f) == Some(&true)),
            ..by
        };
        (faults_of(t).next().is_some()).then_some(t)
    };
    // The last event time of each fault per (side, message), for timeouts and the end of run.
    let mut last_event: Vec<Vec<Vec<f64>>> =
        vec![vec![vec![f64::NEG_INFINITY; nm]; 2]; sc.faults.len()];
    // When each side held each message qualified (`sync_frames` accepted in a row, until a
    // timeout): outside, the monitor has nothing to hold a loss against (a gap only resyncs it,
    // no timeout counts).
    let mut qualified: Vec<Vec<Vec<(f64, f64)>>> = vec![vec![Vec::new(); nm]; 2];
    for side in [Side::A, Side::B] {
        let si = side.index();
        // Qualified intervals from the verdicts alone: opened by `sync_frames` accepted frames
        // in a row, closed by a timeout.
        let mut streak = vec![0u32; nm];
        let mut open: Vec<Option<f64>> = vec![None; nm];
        for l in &verdicts[si] {
            match *l {
                Logged::Frame {
                    t_s,
                    id,
                    extended,
                    verdict,
                    ..
                } => {
                    let Some((m, _)) = db.by_id(id, extended) else {
                        continue;
                    };
                    if verdict == Verdict::Accepted {
                        streak[m] += 1;
                        if streak[m] >= sync_frames.max(1) && open[m].is_none() {
                            open[m] = Some(t_s);
                        }
                    } else {
                        streak[m] = 0;
                    }
                }
                Logged::Timeout { t_s, mi } => {
                    if let Some(a) = open[mi].take() {
                        qualified[si][mi].push((a, t_s));
                    }
                    streak[mi] = 0;
                }
            }
        }
        for (m, o) in open.iter().enumerate() {
            if let Some(a) = *o {
                qualified[si][m].push((a, f64::INFINITY));
            }
        }
        // The faults that disturb each message (a mask, and the last), and since when.
        let mut disturbed: Vec<Option<(Tag, f64)>> = vec![None; nm];
        // When each message's last frame was accepted here.
        let mut last_ok: Vec<Option<f64>> = vec![None; nm];
        let mut recent: Vec<(f64, usize)> = vec![(f64::NEG_INFINITY, 0); nm];
        let frames: Vec<(f64, u32, bool, Verdict, u8)> = verdicts[si]
            .iter()
            .filter_map(|l| match *l {
                Logged::Frame {
                    t_s,
                    id,
                    extended,
                    verdict,
                    lost,
                } => Some((t_s, id, extended, verdict, lost)),
                Logged::Timeout { .. } => None,
            })
            .collect();
        let mut timeouts: Vec<(f64, usize)> = verdicts[si]
            .iter()
            .filter_map(|l| match *l {
                Logged::Timeout { t_s, mi } => Some((t_s, mi)),
                Logged::Frame { .. } => None,
            })
            .collect();
        timeouts.reverse();
        let mut k = 0;
        let mut judge_timeouts = |upto_s: f64,
                                  disturbed: &[Option<(Tag, f64)>],
                                  recent: &[(f64, usize)],
                                  acc: &mut Account| {
            while timeouts.last().is_some_and(|&(t, _)| t <= upto_s) {
                let Some((t, mi)) = timeouts.pop() else { break };
                acc.rejections += 1;
                let m = &db.messages[mi];
                let window = m.timeout_s.unwrap_or(0.0) + 2.0 * m.cycle_s.unwrap_or(0.0) + 1e-6;
                let by = disturbed[mi].map(|d| d.0).or_else(|| {
                    let (te, f) = recent[mi];
                    (t - te <= window).then_some(Tag {
                        fault: Some(f),
                        faults: bit(f),
                        ..Tag::default()
                    })
                });
                match by {
                    Some(tag) => credit(acc, tag),
                    None => acc.unexplained.push(format!(
                        "{} timed out at the {} at {t:.4} s",
                        m.name,
                        side_name(side)
                    )),
                }
            }
        };
        for e in &log.entries {
            match *e {
                Entry::Event {
                    t_s,
                    fault,
                    to,
                    msg,
                    what,
                } if to == side => {
                    judge_timeouts(t_s - 1e-9, &disturbed, &recent, &mut acc);
                    // A full queue without a flood behind it (the hub names the cause) is
                    // no fault's: what follows from it stays unexplained.
                    let Some(fault) = fault else { continue };
                    if what == "queue_full" {
                        acc.faults[fault].lost += 1;
                    }
                    // Its own frame never reached the wire: nothing disturbed.
                    if what == "own_queue_full" {
                        acc.faults[fault].own_lost += 1;
                        continue;
                    }
                    if what == "replay_capture" {
                        continue;
                    }
                    // A flood (or the wire's full queue) touches every message; a random
                    // frame of an unknown ID none.
                    let all: Vec<usize> = match (msg, what) {
                        (Some(m), _) => vec![m],
                        (None, "flood" | "flood_end") => (0..nm).collect(),
                        (None, _) => Vec::new(),
                    };
                    for m in all {
                        disturb(&mut disturbed[m], fault, bit(fault), t_s);
                        recent[m] = (t_s, fault);
                        last_event[fault][si][m] = t_s;
                    }
                }
                Entry::Delivered {
                    t_s,
                    to,
                    id,
                    extended,
                    tag,
                } if to == side => {
                    judge_timeouts(t_s - 1e-9, &disturbed, &recent, &mut acc);
                    let Some(&(vt, vid, vext, verdict, lost)) = frames.get(k) else {
                        acc.tap_mismatch = Some(format!(
                            "the {} was handed {} frames or more, its monitor judged {}",
                            side_name(side),
                            k + 1,
                            frames.len()
                        ));
                        break;
                    };
                    k += 1;
                    if vid != id || vext != extended || (vt - t_s).abs() > 1e-9 {
                        acc.tap_mismatch = Some(format!(
                            "the {}'s frame {k}: handed 0x{id:X} at {t_s:.6} s, judged 0x{vid:X} at {vt:.6} s",
                            side_name(side)
                        ));
                        break;
                    }
                    let mi = db.by_id(id, extended).map(|m| m.0);
                    let bad = !matches!(verdict, Verdict::Accepted);
                    // Whether the message was fresh at the receiver before this frame: an
                    // accepted frame within its timeout (as the monitor's poll judges it).
                    // (A message without a timeout never loses its sync.)
                    let fresh = mi.is_some_and(|m| match db.messages[m].timeout_s {
                        None => true,
                        Some(to) => last_ok[m]
                            .is_some_and(|g| t_s - g < to - crate::dbc::monitor::TIME_EPS_S),
                    });
                    if let (Some(m), false) = (mi, bad) {
                        last_ok[m] = Some(t_s);
                    }
                    // A length, checksum or range rejection judges the bytes: only a fault that
                    // changed them (or made the frame) explains it; a delay, a drop, a flood
                    // never does.
                    let content = matches!(
                        verdict,
                        Verdict::Rejected(Reject::WrongDlc | Reject::CrcError | Reject::OutOfRange)
                    );
                    let sent_s = tag.sent_ns as f64 * 1e-9;

                    acc.rejections += u64::from(bad);
                    let what = || {
                        format!(
                            "0x{id:X} ({}) at the {} at {t_s:.4} s: {verdict:?}",
                            mi.map_or("unknown", |m| db.messages[m].name.as_str()),
                            side_name(side)
                        )
                    };
                    match (tag.fault, mi) {
                        (Some(f), _) => {
                            // Rejected: its own faults and what disturbed the message before
                            // it (a drop, then a delayed frame's counter jump) explain it.
                            for g in faults_of(tag) {
                                acc.faults[g].delivered += 1;
                            }
                            let mut by = tag;
                            if let Some(m) = mi {
                                if let Some((d, _)) = disturbed[m] {
                                    by.faults |= d.faults;
                                }
                                disturb(&mut disturbed[m], f, tag.faults, t_s);
                                recent[m] = (t_s, f);
                                last_event[f][si][m] = t_s;
                            }
                            if bad && content && !tag.changed {
                                acc.unexplained.push(what());
                            } else if bad {
                                credit(&mut acc, by);
                            } else {
                                if lost > 0 {
                                    // Accepted past a tolerated counter skip: the receiver
                                    // counted the frames missing before it, a detection of
                                    // the fault that made the skip (not of an override
                                    // riding on the frame).
                                    match skip_cause(by) {
                                        Some(t) => credit(&mut acc, t),
                                        None => acc.unexplained.push(format!(
                                            "{}, {lost} frame(s) lost before it (counter skip)",
                                            what()
                                        )),
                                    }
                                }
                                let shared = (tag.faults & !bit(f)) != 0;
                                for g in faults_of(tag) {
                                    acc.faults[g].accepted += 1;
                                    acc.faults[g].accepted_shared += u64::from(shared);
                                }
                                // A copy repeats the counter of the frame before it: a
                                // rejection while the message is fresh at the receiver (timed
                                // out, the receiver starts its counter sync anew).
                                if tag.must_reject || (tag.copy && fresh) {
                                    acc.missed.push(format!(
                                        "fault {f} ({}): {}",
                                        acc.faults[f].kind,
                                        what()
                                    ));
                                }
                            }
                        }
                        (None, Some(m)) if bad => match disturbed[m] {
                            Some((by, _)) if !content => credit(&mut acc, by),
                            _ => acc.unexplained.push(what()),
                        },
                        // A genuine frame sent after the disturbance, accepted: the message is
                        // back in order (one sent before it was still in flight). Past a
                        // counter skip within `max_delta_counter`, the receiver counted the
                        // frames lost before it: the disturbing fault's detection, or a loss
                        // no fault explains.
                        (None, Some(m)) => {
                            if lost > 0 {
                                match disturbed[m].and_then(|(by, _)| skip_cause(by)) {
                                    Some(t) => credit(&mut acc, t),
                                    None => acc.unexplained.push(format!(
                                        "{}, {lost} frame(s) lost before it (counter skip)",
                                        what()
                                    )),
                                }
                            }
                            if disturbed[m].is_some_and(|(_, since)| sent_s > since + 1e-12) {
                                disturbed[m] = None;
                            }
                        }
                        (None, None) => acc.unexplained.push(what()),
                    }
                }
                _ => {}
            }
        }
        judge_timeouts(f64::INFINITY, &disturbed, &recent, &mut acc);
        if acc.tap_mismatch.is_none() && k != frames.len() {
            acc.tap_mismatch = Some(format!(
                "the {} was handed {k} frames, its monitor judged {}",
                side_name(side),
                frames.len()
            ));
        }
    }
    for (i, f) in sc.faults.iter().enumerate() {
        if acc.faults[i].events == 0 && f.probability >= 1.0 {
            let msg = f.message.map(|m| db.messages[m].name.as_str());
            let dir = match f.direction {
                Some(super::scenario::Dir::AToB) => " from the ECU to the plant",
                Some(super::scenario::Dir::BToA) => " from the plant to the ECU",
                None => "",
            };
            acc.inert.push(format!(
                "fault {i} ({}{}{dir}, at {} s): never acted: {}",
                f.kind.name(),
                msg.map(|m| format!(" of {m}")).unwrap_or_default(),
                f.at_s,
                match (&f.kind, msg) {
                    // A replay acts when it resends what it captured.
                    (Kind::Replay { replay_after_s, .. }, Some(m)) => format!(
                        "it captures the first frame of {m}{dir} from {} s and resends it {replay_after_s} s later, at {:.3} s: no frame was captured, or the resend is past the run's end at {end_s:.3} s",
                        f.at_s,
                        f.at_s + replay_after_s
                    ),
                    // Kinds that make their own frames act unless their window is past the end.
                    (
                        Kind::Inject { .. } | Kind::Replay { .. } | Kind::Flood { .. } | Kind::Random { .. },
                        _,
                    )
                    | (_, None) => format!(
                        "its window, from {} s, is not within the run (it ends at {end_s:.3} s)",
                        f.at_s
                    ),
                    (_, Some(m)) => format!(
                        "no frame of {m} passed{dir} in its window (does a node of this scenario send {m}, that way, before the run ends at {end_s:.3} s?)"
                    ),
                }
            ));
        }
    }
    // The undetected faults: expected, or a disagreement.
    for (i, f) in sc.faults.iter().enumerate() {
        let a = &acc.faults[i];
        if a.events == 0 || a.detected > 0 {
            continue;
        }
        let touched: Vec<usize> = (0..nm)
            .filter(|&m| last_event[i].iter().any(|s| s[m].is_finite()))
            .collect();
        let near_end = touched.iter().all(|&m| {
            let msg = &db.messages[m];
            let window = msg.timeout_s.unwrap_or(0.0) + 3.0 * msg.cycle_s.unwrap_or(0.0);
            last_event[i]
                .iter()
                .all(|s| s[m] >= end_s - window || !s[m].is_finite())
        });
        let unguarded = touched
            .iter()
            .all(|&m| db.messages[m].counter.is_none() && db.messages[m].timeout_s.is_none());
        let unqualified = touched.iter().all(|&m| {
            (0..2).all(|s| {
                let e = last_event[i][s][m];
                !e.is_finite() || !qualified[s][m].iter().any(|&(a, b)| a <= e && e < b)
            })
        });
        let has_counter = touched.iter().all(|&m| db.messages[m].counter.is_some());
        let why: Option<&'static str> = match &f.kind {
            // Frames that arrive valid: what E2E cannot see. Not a frozen counter past its
            // first frame, a duplicate or a wrong counter where the message has a counter: the
            // receiver must see those (unless it had not qualified the message, below).
            Kind::Override { .. }
            | Kind::Stuck { .. }
            | Kind::Inject {
                e2e: InjectE2e::Valid,
                ..
            }
            | Kind::Replay { .. }
            | Kind::Corrupt(_)
            | Kind::Random { .. }
                if a.accepted > 0 =>
            {
                Some("its frames arrived as valid frames (E2E cannot see them)")
            }
            Kind::CounterFreeze if a.accepted > 0 && a.events == 1 => {
                Some("its one frame kept its own counter (nothing changed)")
            }
            Kind::Duplicate if a.accepted > 0 && !has_counter => {
                Some("its copies arrived valid: the message has no counter to repeat")
            }
            // A later fault dropped every frame it changed.
            Kind::BadCrc
            | Kind::Corrupt(_)
            | Kind::CounterFreeze
            | Kind::CounterJump { .. }
            | Kind::Override { .. }
            | Kind::Stuck { .. }
            | Kind::Dlc { .. }
            | Kind::Duplicate
            | Kind::Delay { .. }
                if a.delivered == 0 =>
            {
                Some("every frame it changed was then lost to another fault")
            }
            // Another fault on the same frames undid it (two checksum inversions).
            _ if a.accepted > 0 && a.accepted_shared == a.accepted => {
                Some("another fault on the same frames undid it")
            }
            // Late, in order, within the timeout; or swapped where no counter tells.
            Kind::Delay { .. } | Kind::Reorder if a.accepted > 0 => {
                Some("its frames arrived valid and within the timeout")
            }
            // A flood that delayed frames but lost none nor made one late.
            Kind::Flood { .. } if a.lost == 0 => Some("the frames it delayed still arrived in time"),
            // An injector whose every frame its own full queue refused: nothing reached a node.
            _ if f.kind.is_injector() && a.own_lost > 0 && a.delivered == 0 => {
                Some("every frame it sent was lost to its own full transmit queue")
            }
            _ if touched.is_empty() => Some("it touched no message"),
            _ if unguarded => Some("the message has neither counter nor timeout"),
            _ if near_end => Some("its last event was within a timeout of the end of the run"),
            _ if unqualified => {
                Some("it acted while the receiver had not qualified the message (nothing to hold a loss against)")
            }
            _ => None,
        };
        match why {
            Some(w) => acc.faults[i].undetected_because = Some(w),
            None => acc.undetected.push(format!(
                "fault {i} ({}): {} events, none detected",
                f.kind.name(),
                a.events
            )),
        }
    }
    acc
}

/// The faults of a tag: its mask and its last.
fn faults_of(tag: Tag) -> impl Iterator<Item = usize> {
    let last = tag.fault.filter(|&f| bit(f) & tag.faults == 0);
    (0..64)
        .filter(move |&i| tag.faults & (1 << i) != 0)
        .chain(last)
}

/// A rejection explained by every fault of `tag`.
fn credit(acc: &mut Account, tag: Tag) {
    for f in faults_of(tag) {
        if let Some(a) = acc.faults.get_mut(f) {
            a.detected += 1;
        }
    }
}

/// Marks a message disturbed by `faults` (last `f`) from `t_s`.
fn disturb(d: &mut Option<(Tag, f64)>, f: usize, faults: u64, t_s: f64) {
    let (mut tag, since) = d.unwrap_or_default();
    tag.fault = Some(f);
    tag.faults |= faults | bit(f);
    *d = Some((tag, since.max(t_s)));
}
