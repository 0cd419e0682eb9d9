//! What took a node's input out of use when it reacted: which message, why (never received,
//! timed out, quarantined, not yet qualified again, a state code the binding does not know) and
//! what its last frame was (e.g. rejected `crc_error`). A safe state's reason says what the ECU
//! lost (`feedback-lost`); its cause says which message and why, so a bench engineer can tell a
//! wrong checksum model from an unmapped state code or a cable without reading the counts.
//!
//! Worked out in the cycle of the reaction without allocation (message names are interned at
//! start-up); written out in words off the cycle, for the report.

use std::collections::HashSet;
use std::sync::{Mutex, OnceLock};

use serde::{Deserialize, Serialize};

use super::{Resolved, RoleId};
use crate::dbc::monitor::{Monitor, OutOfUse, Reject, Unusable};
use crate::dbc::Database;
use crate::rt::runner::EventKind;

/// A name for the program's lifetime, each distinct name allocated once (events carry
/// `&'static str`: the cycle never formats).
pub fn intern(name: &str) -> &'static str {
    static NAMES: OnceLock<Mutex<HashSet<&'static str>>> = OnceLock::new();
    let mut set = NAMES
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|p| p.into_inner());
    match set.get(name) {
        Some(&s) => s,
        None => {
            let s: &'static str = Box::leak(name.to_owned().into_boxed_str());
            set.insert(s);
            s
        }
    }
}

/// Why a role's message could not be used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Cause {
    /// The message was out of use.
    Message {
        /// Its database index.
        mi: usize,
        /// Why.
        out: OutOfUse,
    },
    /// The inverter reported its fault state.
    InverterFault {
        /// Database index of the state's message.
        mi: usize,
        /// Of the state signal.
        sig: usize,
        /// The state code received.
        code: f64,
        /// The fault bits' signal and value, where bound.
        faults: Option<(usize, usize, f64)>,
    },
    /// The message was usable, but its state signal carried a code the binding maps to no
    /// state.
    StateUnmapped {
        /// Database index of the message.
        mi: usize,
        /// Of the signal.
        sig: usize,
        /// The code received.
        code: f64,
    },
}

/// A cause's report: the message, the cause's name, the last frame's rejection and the words.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CauseReport {
    /// The message (`Message` or `Message.Signal` for a state code).
    pub message: String,
    /// `never-received`, `never-accepted`, `timed-out`, `quarantined`, `not-requalified`,
    /// `state-unmapped` or `inverter-fault`.
    pub cause: String,
    /// Why the last frame received was rejected (the monitor's count's name), if it was.
    pub last_frame_rejected: Option<String>,
    /// In words.
    pub text: String,
}

/// The first of `roles` (in order) whose message is out of use at `t_s`, else the first whose
/// state code (`state`: the role of a state signal, and whether its code is known) maps to no
/// state. None: everything usable.
pub fn find(
    mon: &Monitor,
    roles: &Resolved,
    msgs: &[RoleId],
    state: Option<(RoleId, bool)>,
    t_s: f64,
) -> Option<Cause> {
    for &r in msgs {
        if let Some(b) = roles.get(r) {
            if let Some(out) = mon.out_of_use(b.at.msg, t_s) {
                return Some(Cause::Message { mi: b.at.msg, out });
            }
        }
    }
    let (r, known) = state?;
    let b = roles.get(r)?;
    (!known).then(|| Cause::StateUnmapped {
        mi: b.at.msg,
        sig: b.at.sig,
        code: mon.values(b.at.msg)[b.at.sig],
    })
}

/// The inverter's reported fault: its state code and fault bits as received.
pub fn inverter_fault(mon: &Monitor, roles: &Resolved) -> Option<Cause> {
    let b = roles.get(RoleId::InverterState)?;
    let faults = roles
        .get(RoleId::InverterFaults)
        .map(|f| (f.at.msg, f.at.sig, mon.values(f.at.msg)[f.at.sig]));
    Some(Cause::InverterFault {
        mi: b.at.msg,
        sig: b.at.sig,
        code: mon.values(b.at.msg)[b.at.sig],
        faults,
    })
}

impl Cause {
    /// The event that tells it (no allocation: `names` are the interned message names).
    pub fn event(&self, names: &[&'static str]) -> EventKind {
        match *self {
            Cause::Message { mi, out } => EventKind::Cause {
                message: names[mi],
                cause: out.why.name(),
                last_frame_rejected: out.last_reject.map_or("none", Reject::name),
                value: out.age_s.unwrap_or(f64::NAN),
            },
            Cause::InverterFault { mi, code, .. } => EventKind::Cause {
                message: names[mi],
                cause: "inverter-fault",
                last_frame_rejected: "none",
                value: code,
            },
            Cause::StateUnmapped { mi, code, .. } => EventKind::Cause {
                message: names[mi],
                cause: "state-unmapped",
                last_frame_rejected: "none",
                value: code,
            },
        }
    }

    /// Its report (allocates; off the cycle).
    pub fn report(&self, db: &Database) -> CauseReport {
        match *self {
            Cause::Message { mi, out } => {
                let m = &db.messages[mi];
                let timeout = m
                    .timeout_s
                    .map(|t| format!(" (its timeout {:.3} s)", t))
                    .unwrap_or_default();
                let age = out.age_s.map(|a| format!("{a:.3} s")).unwrap_or_default();
                let mut text = match out.why {
                    Unusable::NeverReceived => format!("{}: no frame received", m.name),
                    Unusable::NeverAccepted => {
                        format!("{}: frames received, none accepted", m.name)
                    }
                    Unusable::TimedOut => {
                        format!("{}: no accepted frame for {age}{timeout}", m.name)
                    }
                    Unusable::Quarantined => format!(
                        "{}: out of use after a second sender or a burst of bad MACs",
                        m.name
                    ),
                    Unusable::NotRequalified => format!(
                        "{}: frames accepted, not yet bus.monitor.sync_frames of them in a row since start-up or the timeout",
                        m.name
                    ),
                };
                if let Some(r) = out.last_reject {
                    text.push_str(&format!(
                        "; the last frame received was rejected: {}",
                        r.name()
                    ));
                }
                CauseReport {
                    message: m.name.clone(),
                    cause: out.why.name().into(),
                    last_frame_rejected: out.last_reject.map(|r| r.name().into()),
                    text,
                }
            }
            Cause::InverterFault {
                mi,
                sig,
                code,
                faults,
            } => {
                let m = &db.messages[mi];
                let name = format!("{}.{}", m.name, m.signals[sig].name);
                let bits = faults
                    .map(|(fm, fs, v)| {
                        let f = &db.messages[fm];
                        format!(", {}.{} = {v}", f.name, f.signals[fs].name)
                    })
                    .unwrap_or_default();
                CauseReport {
                    text: format!("{name} = {code}: the inverter reports its fault{bits}"),
                    message: name,
                    cause: "inverter-fault".into(),
                    last_frame_rejected: None,
                }
            }
            Cause::StateUnmapped { mi, sig, code } => {
                let m = &db.messages[mi];
                let name = format!("{}.{}", m.name, m.signals[sig].name);
                CauseReport {
                    text: format!(
                        "{name} = {code}: a code the role's `map` in [bus.roles] takes to no state"
                    ),
                    message: name,
                    cause: "state-unmapped".into(),
                    last_frame_rejected: None,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::bus::Frame;
    use crate::dbc::monitor::MonitorConfig;
    use crate::dbc::tx::TxScheduler;

    /// A status never received, a state code the binding does not map, and a corrupt frame
    /// followed by silence past the timeout are three causes, each named with its message.
    #[test]
    fn never_received_unmapped_and_timed_out_after_a_bad_frame_are_told_apart() {
        let s = crate::config::Scenario::load(Path::new("config/engine-start.toml"), &[]).unwrap();
        let db = s.load_dbc().unwrap();
        let roles = s.resolve_roles(&db).unwrap();
        let (r_speed, r_state) = (RoleId::BsgSpeed, RoleId::InverterState);
        let mut mon = Monitor::new(&db, MonitorConfig::default());
        let (mi, m) = db.by_name("INV_Status").unwrap();
        let timeout_s = m.timeout_s.unwrap();

        let c = find(&mon, &roles, &[r_speed, r_state], None, 0.0).unwrap();
        let Cause::Message { mi: at, out } = c else {
            panic!("{c:?}")
        };
        assert_eq!(
            (at, out.why, out.last_reject),
            (mi, Unusable::NeverReceived, None)
        );
        assert_eq!(c.report(&db).text, "INV_Status: no frame received");

        // Ten good frames with state code 3: usable; unmapped only if the binding says so.
        let mut tx = TxScheduler::new(&db, &["INV_Status"], 0.0).unwrap();
        let sig = m.signals.iter().position(|s| s.name == "InvState").unwrap();
        let mut values = vec![0.0; m.signals.len()];
        values[sig] = 3.0;
        let mut f = Frame::new(0, false, &[]);
        for k in 0..10 {
            tx.build(mi, &values, &mut f).unwrap();
            mon.receive(k as f64 * 1e-3, f.id, f.extended, f.payload());
        }
        let t = 9e-3;
        let msgs = [r_speed, r_state];
        assert_eq!(find(&mon, &roles, &msgs, Some((r_state, true)), t), None);
        let c = find(&mon, &roles, &msgs, Some((r_state, false)), t).unwrap();
        assert_eq!(c, Cause::StateUnmapped { mi, sig, code: 3.0 });
        let rep = c.report(&db);
        assert_eq!(
            (rep.message.as_str(), rep.cause.as_str()),
            ("INV_Status.InvState", "state-unmapped")
        );
        assert!(
            rep.text.starts_with("INV_Status.InvState = 3:"),
            "{}",
            rep.text
        );

        // A frame with a broken checksum, then nothing until past the timeout.
        tx.build(mi, &values, &mut f).unwrap();
        f.data[0] ^= 0xFF;
        mon.receive(10e-3, f.id, f.extended, f.payload());
        let t = 9e-3 + timeout_s + 1e-3;
        mon.poll(t);
        let c = find(&mon, &roles, &msgs, None, t).unwrap();
        let Cause::Message { out, .. } = c else {
            panic!("{c:?}")
        };
        assert_eq!(
            (out.why, out.last_reject),
            (Unusable::TimedOut, Some(Reject::CrcError))
        );
        assert!((out.age_s.unwrap() - (timeout_s + 1e-3)).abs() < 1e-12);
        let rep = c.report(&db);
        assert_eq!(rep.last_frame_rejected.as_deref(), Some("crc_error"));
        assert!(rep.text.contains("rejected: crc_error"), "{}", rep.text);

        // The event names the same, from interned names (one allocation per distinct name).
        let names: Vec<&'static str> = db.messages.iter().map(|m| intern(&m.name)).collect();
        assert!(std::ptr::eq(names[mi], intern(&String::from("INV_Status"))));
        match c.event(&names) {
            EventKind::Cause {
                message,
                cause,
                last_frame_rejected,
                value,
            } => {
                assert_eq!(
                    (message, cause, last_frame_rejected),
                    ("INV_Status", "timed-out", "crc_error")
                );
                assert_eq!(value, out.age_s.unwrap());
            }
            e => panic!("{e:?}"),
        }
    }
}
