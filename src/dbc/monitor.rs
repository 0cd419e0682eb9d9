//! Receive-side monitor: every frame is judged against the DBC, with time passed in.
//!
//! Checks, in this order, for a frame of a known ID (an unknown ID is counted, and counted as an
//! intrusion if so configured):
//! 1. **DLC** equals the DBC message size, else rejected `wrong_dlc`;
//! 2. **checksum** (E2E messages: CRC or XOR by the message's scheme, [`super::e2e`]), else
//!    rejected `crc_error`;
//!    **authentication** (messages with `[bus.secoc]`, [`super::secoc`]): the freshness within
//!    the window of the shared clock and newer than the last accepted, else `auth_stale` (a
//!    replay, a frame from far back); the MAC, else `auth_bad_mac` (a spoof, a wrong key);
//! 3. **counter** (E2E messages): advance Δ = (new − last) mod M, M = 2^width of the counter
//!    signal (15 for AUTOSAR profile 1, whose counter runs 0..14). Δ = 1 is in sequence (the wrap
//!    included); Δ = 0 is rejected `counter_repeat`; Δ > `max_delta_counter` (default 1: any skip;
//!    per message by `[bus.e2e]`) or a value ≥ M is rejected `counter_jump` and the counter
//!    resyncs to the new value; with a larger
//!    `max_delta_counter`, a tolerated skip is accepted and its Δ − 1 frames counted
//!    `frames_lost`. The first frame after start-up or a timeout only syncs the counter;
//! 4. **range**: every decoded value within the DBC's [min|max], else rejected `out_of_range`.
//!
//! Arrival time: an interval shorter than `early_fraction` × cycle is counted `too_early`
//! (the frame is still judged on its content: a late frame followed by an on-time one is normal
//! on a bus; insertions are caught by counter and CRC). Intervals feed jitter statistics.
//!
//! **Validity (the debounce).** A message is valid at time t when all three hold:
//! - its last received frame passed every check (values from a bad frame are never used);
//! - at least `sync_frames` consecutive frames were accepted since start-up, the last rejection
//!   or the last timeout;
//! - the last accepted frame is fresh: t − t_accepted < the DBC timeout (`GenMsgTimeoutTime`).
//!
//! **Usable (the application's debounce).** A message is usable at t when it has been valid
//! since start-up or its last timeout, and its last accepted frame is younger than the DBC
//! timeout. A rejected frame makes the message invalid but not unusable: the nodes keep acting
//! on the last accepted values (never on the rejected ones) until the timeout, so a single lost,
//! late or corrupted frame is counted and nothing else; a fault that lasts past the timeout
//! takes the message out of use within the timeout.
//!
//! A timeout is counted once when a usable message goes stale. Values are kept from the last
//! accepted frame only.
//!
//! **A second sender (intrusion, without cryptography).** A message has one sender, whose
//! counter advances once per frame. A frame that repeats the last counter with a *different*
//! payload is not a retransmission: another node is sending the message (an attacker that
//! watched the bus and sends the next counter with a valid CRC wins the race once; the genuine
//! frame then repeats that counter). It is counted `intrusion_second_sender` (apart from the
//! ordinary `counter_repeat`, which counts it too) and answered as `second_sender` says:
//! `report` (count only), `reject` (both frames are distrusted: the message is out of use at
//! once and stays so until no intrusion for one timeout and `sync_frames` clean frames; frames in
//! between are rejected `quarantined`), or `fault` (as `reject`, and the node is told once, by
//! [`Monitor::take_intrusion`], to take its intrusion reaction: the inverter latches a fault, the
//! ECU enters its safe state). The first spoofed frame itself is accepted before the repeat shows
//! it: detection is at the second frame; only authentication stops the first. A repeat is only
//! flagged within 1.5 cycles of the frame that set the counter (k·M lost frames can bring a
//! counter round again). The detection assumes `max_delta_counter = 1`: with a larger delta an
//! attacker two ahead is accepted and the genuine frame is an ordinary counter jump, which a
//! reordered genuine pair also produces.

use serde::{Deserialize, Serialize};

use super::{codec, e2e, Database};

/// Failed MAC checks of one message tolerated within a second; beyond, it is out of use for a
/// second (counted `auth_lockouts`).
pub const AUTH_FAILS_PER_S: u32 = 32;

/// Times closer than this count as equal (cycle times are computed in floating point: an age
/// of exactly one timeout must read as "timed out", not 4.9999999 ms).
pub const TIME_EPS_S: f64 = 1e-7;

/// Monitor settings (documented defaults).
#[derive(Debug, Clone, Copy, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MonitorConfig {
    /// Largest accepted counter advance (AUTOSAR MaxDeltaCounter); 1 rejects any skip.
    pub max_delta_counter: u8,
    /// Consecutive accepted frames needed to (re)gain validity.
    pub sync_frames: u32,
    /// An interval below this fraction of the cycle counts as too early.
    pub early_fraction: f64,
    /// Count frames with IDs the DBC does not know as intrusions.
    pub unknown_id_is_intrusion: bool,
    /// The answer to a second sender (see the module docs).
    pub second_sender: SecondSender,
}

/// The answer to a second sender of a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SecondSender {
    /// Count it (`intrusion_second_sender`), reject the frame as a counter repeat.
    #[default]
    Report,
    /// Also take the message out of use until the intrusion has stopped for one timeout.
    Reject,
    /// Also tell the node to take its intrusion reaction.
    Fault,
}

impl Default for MonitorConfig {
    fn default() -> Self {
        MonitorConfig {
            max_delta_counter: 1,
            sync_frames: 2,
            early_fraction: 0.5,
            unknown_id_is_intrusion: false,
            second_sender: SecondSender::Report,
        }
    }
}

/// Why a frame was not accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Reject {
    /// Length differs from the DBC.
    WrongDlc,
    /// CRC mismatch.
    CrcError,
    /// Same counter as the last frame.
    CounterRepeat,
    /// Counter advanced by more than the allowed delta.
    CounterJump,
    /// A value outside the DBC range.
    OutOfRange,
    /// Received while the message is out of use after a second sender (`reject`, `fault`).
    Quarantined,
    /// Authentication: the MAC does not verify.
    AuthBadMac,
    /// Authentication: the freshness is not within the window, or not newer (a replay).
    AuthStale,
}

impl Reject {
    /// The reason's name in reports and logs (its count's name).
    pub fn name(self) -> &'static str {
        match self {
            Reject::WrongDlc => "wrong_dlc",
            Reject::CrcError => "crc_error",
            Reject::CounterRepeat => "counter_repeat",
            Reject::CounterJump => "counter_jump",
            Reject::OutOfRange => "out_of_range",
            Reject::Quarantined => "quarantined",
            Reject::AuthBadMac => "auth_bad_mac",
            Reject::AuthStale => "auth_stale",
        }
    }
}

/// Why a message is out of use ([`Monitor::out_of_use`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unusable {
    /// No frame of it has arrived.
    NeverReceived,
    /// Frames arrived; none was accepted.
    NeverAccepted,
    /// Its last accepted frame is older than its timeout.
    TimedOut,
    /// Out of use after a second sender or a burst of bad MACs.
    Quarantined,
    /// Frames accepted, not yet `sync_frames` of them in a row since start-up or the last
    /// timeout.
    NotRequalified,
}

impl Unusable {
    /// The cause's name in reports and logs.
    pub fn name(self) -> &'static str {
        match self {
            Unusable::NeverReceived => "never-received",
            Unusable::NeverAccepted => "never-accepted",
            Unusable::TimedOut => "timed-out",
            Unusable::Quarantined => "quarantined",
            Unusable::NotRequalified => "not-requalified",
        }
    }
}

/// Why a message is out of use, and what its last frame was.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutOfUse {
    /// The cause.
    pub why: Unusable,
    /// Why the last frame received was rejected (None: it was accepted, or none came).
    pub last_reject: Option<Reject>,
    /// Age of the last accepted frame (None: none yet).
    pub age_s: Option<f64>,
}

/// Verdict on one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Accepted; its values are the message's current values.
    Accepted,
    /// Rejected for this reason; values unchanged, message invalid.
    Rejected(Reject),
    /// Not in the DBC.
    Unknown,
}

/// Per-message counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RxCounts {
    /// Frames received with this ID.
    pub received: u64,
    /// Accepted.
    pub accepted: u64,
    /// Rejected: wrong DLC.
    pub wrong_dlc: u64,
    /// Rejected: CRC.
    pub crc_error: u64,
    /// Rejected: counter repeated.
    pub counter_repeat: u64,
    /// Rejected: counter jumped.
    pub counter_jump: u64,
    /// Rejected: value out of range.
    pub out_of_range: u64,
    /// Frames inferred lost from accepted counter gaps.
    pub frames_lost: u64,
    /// Arrived earlier than `early_fraction` × cycle after the previous one.
    pub too_early: u64,
    /// Valid → stale transitions.
    pub timeouts: u64,
    /// Counter repeats with a different payload: a second sender of the message (also counted
    /// in `counter_repeat`).
    pub intrusion_second_sender: u64,
    /// Rejected while out of use after a second sender.
    pub quarantined: u64,
    /// Rejected: the MAC does not verify (authenticated messages).
    #[serde(default)]
    pub auth_bad_mac: u64,
    /// Rejected: freshness stale or replayed (authenticated messages).
    #[serde(default)]
    pub auth_stale: u64,
    /// Times the message was taken out of use for failing more than [`AUTH_FAILS_PER_S`] MAC
    /// checks in a second (brute force).
    #[serde(default)]
    pub auth_lockouts: u64,
}

impl RxCounts {
    /// All rejections.
    pub fn rejected(&self) -> u64 {
        self.wrong_dlc
            + self.crc_error
            + self.counter_repeat
            + self.counter_jump
            + self.out_of_range
            + self.quarantined
            + self.auth_bad_mac
            + self.auth_stale
    }
}

/// Inter-arrival statistics (seconds).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Jitter {
    /// Intervals seen.
    pub n: u64,
    /// Shortest.
    pub min_s: f64,
    /// Longest.
    pub max_s: f64,
    /// Mean.
    pub mean_s: f64,
    /// Standard deviation.
    pub std_s: f64,
    /// The first interval: the sums below are of the intervals less it (the shifted-data
    /// algorithm; the intervals of a cyclic message all sit near it, so nothing cancels).
    #[serde(skip)]
    shift_s: f64,
    #[serde(skip)]
    sum_s: f64,
    #[serde(skip)]
    sum_sq_s2: f64,
}

impl Jitter {
    /// One interval: a compare or two and two sums (no division in the cycle).
    fn add(&mut self, dt: f64) {
        self.n += 1;
        if self.n == 1 {
            self.min_s = dt;
            self.max_s = dt;
            self.shift_s = dt;
        } else {
            self.min_s = self.min_s.min(dt);
            self.max_s = self.max_s.max(dt);
        }
        let d = dt - self.shift_s;
        self.sum_s += d;
        self.sum_sq_s2 += d * d;
    }

    /// The statistics with mean and standard deviation worked out (when read, not per frame).
    fn finished(&self) -> Jitter {
        let n = self.n as f64;
        let (mean, std) = match self.n {
            0 => (0.0, 0.0),
            1 => (self.shift_s, 0.0),
            _ => {
                let var = (self.sum_sq_s2 - self.sum_s * self.sum_s / n) / (n - 1.0);
                (self.shift_s + self.sum_s / n, var.max(0.0).sqrt())
            }
        };
        Jitter {
            mean_s: mean,
            std_s: std,
            ..*self
        }
    }
}

#[derive(Debug, Clone)]
struct MsgState {
    /// The message's receive timeout (the DBC's), kept here: read on every validity check.
    timeout_s: Option<f64>,
    first_rx_s: Option<f64>,
    last_rx_s: Option<f64>,
    last_good_s: Option<f64>,
    last_counter: Option<u8>,
    streak: u32,
    qualified: bool,
    last_ok: bool,
    /// Why the last rejected frame was rejected.
    last_reject: Option<Reject>,
    stale_counted: bool,
    values: Vec<f64>,
    scratch: Vec<f64>,
    counts: RxCounts,
    jitter: Jitter,
    /// The payload of the frame that set `last_counter` (a repeat is compared with it).
    counter_payload: [u8; 64],
    /// This frame repeated the counter with another payload.
    second_sender: bool,
    /// Out of use until then (after a second sender, `reject` and `fault`).
    quarantine_until_s: f64,
    /// A second sender the node has not yet been told of (`fault`).
    intrusion_pending: bool,
    /// The last accepted freshness (authenticated messages).
    fresh_rx: super::secoc::FreshnessRx,
    /// When the frame that set `last_counter` arrived (a second sender repeats it soon).
    counter_set_s: f64,
    /// Frames lost before the last frame that passed the counter check (its skip less one).
    gap: u8,
    /// Failed MAC checks since `auth_fail_window_s`.
    auth_fails: u32,
    auth_fail_window_s: f64,
}

/// The monitor of one receiving node.
#[derive(Debug, Clone)]
pub struct Monitor {
    db: Database,
    cfg: MonitorConfig,
    states: Vec<MsgState>,
    /// Frames with IDs not in the DBC.
    pub unknown_ids: u64,
    /// Unknown IDs counted as intrusions.
    pub intrusions: u64,
    /// The shared clock's reading at t = 0, ms (authenticated messages' freshness).
    clock_origin_ms: f64,
    /// Every verdict and timeout in order, when asked for ([`Monitor::log_verdicts`]; offline
    /// fault campaigns account for each rejection with it; never on in a real-time process).
    log: Option<Vec<Logged>>,
    /// No message can time out before this time (a lower bound, `TIME_EPS_S` early): before
    /// it [`Monitor::poll`] has nothing to do. A stale message keeps it in the past, so the
    /// poll then runs every time, as it must (it drops a stale message's counter sync).
    poll_from_s: f64,
    /// Each message compiled for the cycle.
    layouts: Vec<super::layout::Layout>,
}

/// One entry of a monitor's verdict log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Logged {
    /// A frame received at `t_s` and its verdict.
    Frame {
        /// Receive time.
        t_s: f64,
        /// Identifier.
        id: u32,
        /// 29-bit identifier.
        extended: bool,
        /// The verdict.
        verdict: Verdict,
        /// Frames the counter says were lost just before this one (an accepted frame whose
        /// counter skipped within `max_delta_counter`; counted in `frames_lost`), else 0.
        lost: u8,
    },
    /// Message `mi` went stale at `t_s` (counted in `timeouts`).
    Timeout {
        /// When.
        t_s: f64,
        /// Message index.
        mi: usize,
    },
}

impl Monitor {
    /// A monitor over every message of the database.
    pub fn new(db: &Database, cfg: MonitorConfig) -> Self {
        let states = db
            .messages
            .iter()
            .map(|m| MsgState {
                timeout_s: m.timeout_s,
                first_rx_s: None,
                last_rx_s: None,
                last_good_s: None,
                last_counter: None,
                streak: 0,
                qualified: false,
                last_ok: false,
                last_reject: None,
                stale_counted: true,
                values: vec![f64::NAN; m.signals.len()],
                scratch: vec![f64::NAN; m.signals.len()],
                counts: RxCounts::default(),
                jitter: Jitter::default(),
                counter_payload: [0; 64],
                second_sender: false,
                quarantine_until_s: f64::NEG_INFINITY,
                intrusion_pending: false,
                fresh_rx: Default::default(),
                counter_set_s: f64::NEG_INFINITY,
                gap: 0,
                auth_fails: 0,
                auth_fail_window_s: f64::NEG_INFINITY,
            })
            .collect();
        Monitor {
            db: db.clone(),
            cfg,
            states,
            unknown_ids: 0,
            intrusions: 0,
            clock_origin_ms: 0.0,
            log: None,
            poll_from_s: f64::INFINITY,
            layouts: db.messages.iter().map(super::layout::Layout::new).collect(),
        }
    }

    /// Starts keeping every verdict and timeout (offline: it grows without bound).
    pub fn log_verdicts(&mut self) {
        self.log = Some(Vec::with_capacity(1 << 14));
    }

    /// The verdicts kept since [`Monitor::log_verdicts`] (empty if not asked for).
    pub fn take_log(&mut self) -> Vec<Logged> {
        self.log.take().unwrap_or_default()
    }

    /// Sets the shared clock's reading at t = 0 (CLOCK_MONOTONIC of the common start, ms).
    pub fn set_clock_origin_ms(&mut self, ms: f64) {
        self.clock_origin_ms = ms;
    }

    /// The database.
    pub fn db(&self) -> &Database {
        &self.db
    }

    /// Judges one received frame at time `t_s`.
    pub fn on_frame(&mut self, t_s: f64, id: u32, extended: bool, data: &[u8]) -> Verdict {
        self.receive(t_s, id, extended, data).0
    }

    /// [`Self::on_frame`], with the message's index in the database (None: unknown ID), so a
    /// caller need not look the ID up again.
    pub fn receive(
        &mut self,
        t_s: f64,
        id: u32,
        extended: bool,
        data: &[u8],
    ) -> (Verdict, Option<usize>) {
        let (verdict, mi) = self.judge_frame(t_s, id, extended, data);
        if let Some(log) = &mut self.log {
            let lost = match mi {
                Some(mi) if verdict == Verdict::Accepted => self.states[mi].gap,
                _ => 0,
            };
            log.push(Logged::Frame {
                t_s,
                id,
                extended,
                verdict,
                lost,
            });
        }
        (verdict, mi)
    }

    fn judge_frame(
        &mut self,
        t_s: f64,
        id: u32,
        extended: bool,
        data: &[u8],
    ) -> (Verdict, Option<usize>) {
        let Some((mi, m)) = self.db.by_id(id, extended) else {
            self.unknown_ids += 1;
            if self.cfg.unknown_id_is_intrusion {
                self.intrusions += 1;
            }
            return (Verdict::Unknown, None);
        };
        let st = &mut self.states[mi];
        st.counts.received += 1;
        if let (Some(prev), Some(cycle)) = (st.last_rx_s, m.cycle_s) {
            let dt = t_s - prev;
            st.jitter.add(dt);
            if dt < self.cfg.early_fraction * cycle {
                st.counts.too_early += 1;
            }
        }
        st.first_rx_s.get_or_insert(t_s);
        st.last_rx_s = Some(t_s);
        st.second_sender = false;
        let mut verdict = judge(
            m,
            &self.layouts[mi],
            &self.cfg,
            st,
            data,
            self.clock_origin_ms,
            t_s,
        );
        // Guessing MACs: more than AUTH_FAILS_PER_S failures in a second take the message out
        // of use for a second, a forgery among them included (a 24-bit MAC would otherwise fall
        // to brute force within an hour on a 500 kbit/s bus).
        if verdict == Err(Reject::AuthBadMac) {
            if t_s - st.auth_fail_window_s >= 1.0 {
                st.auth_fail_window_s = t_s;
                st.auth_fails = 0;
            }
            st.auth_fails += 1;
            if st.auth_fails > AUTH_FAILS_PER_S {
                st.counts.auth_lockouts += u64::from(st.quarantine_until_s < t_s);
                st.quarantine_until_s = st.quarantine_until_s.max(t_s + 1.0);
                st.qualified = false;
            }
        }
        if st.second_sender {
            st.counts.intrusion_second_sender += 1;
            if self.cfg.second_sender != SecondSender::Report {
                // Neither frame can be trusted: out of use now, until it has been quiet for one
                // timeout (three cycles without one) and is qualified again.
                let hold = m
                    .timeout_s
                    .or(m.cycle_s.map(|c| super::DEFAULT_TIMEOUT_CYCLES * c))
                    .unwrap_or(0.0);
                st.quarantine_until_s = t_s + hold;
                st.qualified = false;
                st.intrusion_pending |= self.cfg.second_sender == SecondSender::Fault;
            }
        } else if verdict.is_ok() && t_s < st.quarantine_until_s {
            verdict = Err(Reject::Quarantined);
        }
        let verdict = match verdict {
            Ok(()) => {
                std::mem::swap(&mut st.values, &mut st.scratch);
                st.counts.accepted += 1;
                st.last_good_s = Some(t_s);
                if let Some(to) = m.timeout_s {
                    self.poll_from_s = self.poll_from_s.min(t_s + to - 2.0 * TIME_EPS_S);
                }
                st.last_ok = true;
                st.streak = st.streak.saturating_add(1);
                if st.streak >= self.cfg.sync_frames {
                    st.stale_counted = false;
                    st.qualified = true;
                }
                Verdict::Accepted
            }
            Err(r) => {
                let c = &mut st.counts;
                match r {
                    Reject::WrongDlc => c.wrong_dlc += 1,
                    Reject::CrcError => c.crc_error += 1,
                    Reject::CounterRepeat => c.counter_repeat += 1,
                    Reject::CounterJump => c.counter_jump += 1,
                    Reject::OutOfRange => c.out_of_range += 1,
                    Reject::Quarantined => c.quarantined += 1,
                    Reject::AuthBadMac => c.auth_bad_mac += 1,
                    Reject::AuthStale => c.auth_stale += 1,
                }
                st.last_ok = false;
                st.last_reject = Some(r);
                st.streak = 0;
                Verdict::Rejected(r)
            }
        };
        (verdict, Some(mi))
    }

    /// Advances time: counts timeouts and drops the counter sync of stale messages.
    pub fn poll(&mut self, t_s: f64) {
        if t_s < self.poll_from_s {
            return;
        }
        let mut next = f64::INFINITY;
        for (mi, (st, m)) in self.states.iter_mut().zip(&self.db.messages).enumerate() {
            let (Some(timeout), Some(good)) = (m.timeout_s, st.last_good_s) else {
                continue;
            };
            next = next.min(good + timeout - 2.0 * TIME_EPS_S);
            if t_s - good >= timeout - TIME_EPS_S {
                if !st.stale_counted {
                    st.counts.timeouts += 1;
                    st.stale_counted = true;
                    if let Some(log) = &mut self.log {
                        log.push(Logged::Timeout { t_s, mi });
                    }
                }
                st.last_counter = None;
                st.streak = 0;
                st.qualified = false;
            }
        }
        self.poll_from_s = next;
    }

    /// Whether message `mi` is valid at `t_s` (see the module docs).
    pub fn valid(&self, mi: usize, t_s: f64) -> bool {
        let st = &self.states[mi];
        fresh(st, t_s) && st.last_ok && st.streak >= self.cfg.sync_frames
    }

    /// Whether message `mi` is usable at `t_s`: qualified once since start-up or the last
    /// timeout, and its last accepted frame younger than the timeout (see the module docs).
    pub fn usable(&self, mi: usize, t_s: f64) -> bool {
        let st = &self.states[mi];
        fresh(st, t_s) && st.qualified
    }

    /// Why message `mi` is not [`Self::usable`] at `t_s` (None: it is); off the hot path, for
    /// naming the cause of a reaction.
    pub fn out_of_use(&self, mi: usize, t_s: f64) -> Option<OutOfUse> {
        if self.usable(mi, t_s) {
            return None;
        }
        let st = &self.states[mi];
        let fresh = fresh(st, t_s);
        let why = if st.first_rx_s.is_none() {
            Unusable::NeverReceived
        } else if st.last_good_s.is_none() {
            Unusable::NeverAccepted
        } else if t_s < st.quarantine_until_s {
            Unusable::Quarantined
        } else if !fresh {
            Unusable::TimedOut
        } else {
            Unusable::NotRequalified
        };
        Some(OutOfUse {
            why,
            last_reject: if st.last_ok { None } else { st.last_reject },
            age_s: st.last_good_s.map(|g| t_s - g),
        })
    }

    /// Whether message `mi` had a second sender since the last call, under `second_sender =
    /// "fault"`; clears it (the node reacts once, and latches what it must).
    pub fn take_intrusion(&mut self, mi: usize) -> bool {
        std::mem::take(&mut self.states[mi].intrusion_pending)
    }

    /// Values of the last accepted frame (NaN before any).
    pub fn values(&self, mi: usize) -> &[f64] {
        &self.states[mi].values
    }

    /// When the first frame of message `mi` arrived, accepted or not (None: none yet).
    pub fn first_rx_s(&self, mi: usize) -> Option<f64> {
        self.states[mi].first_rx_s
    }

    /// When the last frame of message `mi` arrived, accepted or not (None: none yet).
    pub fn last_rx_s(&self, mi: usize) -> Option<f64> {
        self.states[mi].last_rx_s
    }

    /// Age of the last accepted frame.
    pub fn age_s(&self, mi: usize, t_s: f64) -> Option<f64> {
        self.states[mi].last_good_s.map(|g| t_s - g)
    }

    /// Counts of message `mi`.
    pub fn counts(&self, mi: usize) -> &RxCounts {
        &self.states[mi].counts
    }

    /// Jitter of message `mi`.
    pub fn jitter(&self, mi: usize) -> Jitter {
        self.states[mi].jitter.finished()
    }

    /// Per-message report (names, counts, jitter) for JSON; allocates, call off the cycle.
    pub fn report(&self) -> Vec<MessageReport> {
        self.db
            .messages
            .iter()
            .zip(&self.states)
            .filter(|(_, st)| st.counts.received > 0)
            .map(|(m, st)| MessageReport {
                message: m.name.clone(),
                id: m.id,
                counts: st.counts,
                rejected: st.counts.rejected(),
                jitter: st.jitter.finished(),
            })
            .collect()
    }
}

/// One message's line in a report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MessageReport {
    /// Name.
    pub message: String,
    /// ID.
    pub id: u32,
    /// Counts.
    pub counts: RxCounts,
    /// Sum of rejections.
    pub rejected: u64,
    /// Inter-arrival statistics.
    pub jitter: Jitter,
}

/// Whether a message's last accepted frame is younger than its timeout at `t_s` (always, for a
/// message without one, once accepted).
#[inline]
fn fresh(st: &MsgState, t_s: f64) -> bool {
    match (st.last_good_s, st.timeout_s) {
        (Some(g), Some(to)) => t_s - g < to - TIME_EPS_S,
        (Some(_), None) => true,
        _ => false,
    }
}

/// Keeps a frame's payload (a classic frame by one 8-byte copy, not a `memcpy` call).
#[inline]
fn keep_payload(kept: &mut [u8; 64], data: &[u8]) {
    match kept.first_chunk_mut::<8>() {
        Some(k) if data.len() <= 8 => *k = super::codec::bytes8(data),
        _ => kept[..data.len()].copy_from_slice(data),
    }
}

fn judge(
    m: &super::MessageDef,
    layout: &super::layout::Layout,
    cfg: &MonitorConfig,
    st: &mut MsgState,
    data: &[u8],
    clock_origin_ms: f64,
    t_s: f64,
) -> Result<(), Reject> {
    if data.len() != m.size {
        return Err(Reject::WrongDlc);
    }
    if !layout.crc_ok(m, data) {
        return Err(Reject::CrcError);
    }
    if let Some(auth) = &m.secoc {
        use super::secoc::AuthReject;
        // The shared clock is read for authenticated messages only.
        let now_ms = super::secoc::clock_ms(clock_origin_ms, t_s);
        match st.fresh_rx.verify(auth, data, now_ms) {
            Ok(_) => {}
            Err(AuthReject::BadMac) => return Err(Reject::AuthBadMac),
            Err(AuthReject::Stale) => return Err(Reject::AuthStale),
        }
    }
    if let Some(ci) = m.counter {
        st.gap = 0;
        let c = codec::extract_raw(&m.signals[ci], data, m.size) as u8;
        let modulus = e2e::counter_modulus(m);
        if u16::from(c) >= modulus {
            // A value the scheme never sends (profile 1's 15).
            return Err(Reject::CounterJump);
        }
        if let Some(last) = st.last_counter {
            let d = e2e::counter_delta(last, c, modulus);
            if d == 0 {
                // Soon after the frame that set it: not k·M lost frames come round again.
                let recent = m.cycle_s.is_none_or(|cy| t_s - st.counter_set_s < 1.5 * cy);
                st.second_sender = recent && data != &st.counter_payload[..m.size];
                return Err(Reject::CounterRepeat);
            }
            st.last_counter = Some(c);
            keep_payload(&mut st.counter_payload, data);
            st.counter_set_s = t_s;
            if d > m.e2e.max_delta.unwrap_or(cfg.max_delta_counter) {
                return Err(Reject::CounterJump);
            }
            st.counts.frames_lost += u64::from(d - 1);
            st.gap = d - 1;
        } else {
            st.last_counter = Some(c);
            keep_payload(&mut st.counter_payload, data);
            st.counter_set_s = t_s;
        }
    }
    if layout
        .decode(m, data, &mut st.scratch)
        .out_of_range
        .is_some()
    {
        return Err(Reject::OutOfRange);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::Jitter;

    /// The running sums give what a two-pass mean and sample standard deviation give, on
    /// intervals of a 1 ms message with ±50 µs of jitter over a long run (10⁶ frames).
    #[test]
    fn jitter_statistics_match_two_pass_ones() {
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        let dts: Vec<f64> = (0..1_000_000)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                1e-3 + 1e-4 * ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5)
            })
            .collect();
        let mut j = Jitter::default();
        dts.iter().for_each(|&d| j.add(d));
        let j = j.finished();
        let n = dts.len() as f64;
        let mean = dts.iter().sum::<f64>() / n;
        let std = (dts.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        assert!((j.mean_s - mean).abs() < 1e-15, "{} {mean}", j.mean_s);
        assert!((j.std_s / std - 1.0).abs() < 1e-9, "{} {std}", j.std_s);
        assert_eq!(j.n, 1_000_000);
        let min = dts.iter().copied().fold(f64::INFINITY, f64::min);
        assert_eq!(j.min_s, min);
    }
}
