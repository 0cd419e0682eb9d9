//! A random fault campaign offline: thousands of scenarios drawn from one seed (kind, message,
//! time, duration, parameters), each run through the offline gateway on simulated time and
//! accounted for ([`super::account`]). A scenario is written as the TOML the gateway reads and
//! loaded back through [`FaultScenario::parse`], so what runs is what a file says; a
//! disagreement prints the scenario seed and the file that reproduce it.

use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use rand_chacha::rand_core::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use toml::Value;

use super::account::{account, Account};
use super::scenario::{FaultScenario, KINDS};
use crate::config::{Scenario, TuningKind};
use crate::dbc::{e2e, Database};

/// The seed of scenario `k` of a campaign seeded `seed` (splitmix64 of both).
pub fn scenario_seed(seed: u64, k: u64) -> u64 {
    let mut z = seed ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// What the generator may aim at: the messages each side receives (seen in a clean run).
#[derive(Debug, Clone)]
pub struct Targets {
    /// Message indices delivered to side A (the ECU) and B (the plant).
    pub to: [Vec<usize>; 2],
    /// The run's length.
    pub duration_s: f64,
}

struct Draw(ChaCha8Rng);

impl Draw {
    fn u(&mut self) -> f64 {
        (self.0.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.u()
    }
    fn int(&mut self, lo: i64, hi: i64) -> i64 {
        lo + (self.0.next_u64() % (hi - lo + 1) as u64) as i64
    }
    fn pick<'a, T>(&mut self, xs: &'a [T]) -> Option<&'a T> {
        (!xs.is_empty()).then(|| &xs[(self.0.next_u64() % xs.len() as u64) as usize])
    }
    fn chance(&mut self, p: f64) -> bool {
        self.u() < p
    }
}

fn round_ms(x: f64) -> f64 {
    (x * 1e4).round() / 1e4
}

/// One random scenario as gateway TOML: 1 to `max_faults` faults.
pub fn random_scenario(seed: u64, db: &Database, t: &Targets, max_faults: usize) -> String {
    let mut d = Draw(ChaCha8Rng::seed_from_u64(seed));
    let n = d.int(1, max_faults.max(1) as i64) as usize;
    let mut faults = Vec::new();
    let mut wire = false;
    for _ in 0..n {
        let kind = *d.pick(KINDS).unwrap_or(&"drop");
        let mut f = toml::Table::new();
        let side = if d.chance(0.5) { 0 } else { 1 };
        let dir = if side == 1 { "a_to_b" } else { "b_to_a" };
        let to = if side == 1 { "to_b" } else { "to_a" };
        let at_s = round_ms(d.range(0.0, 0.9 * t.duration_s));
        f.insert("at_s".into(), Value::Float(at_s));
        let needs: fn(&crate::dbc::MessageDef) -> bool = match kind {
            "bad_crc" => |m| e2e::crc_byte(m).is_some() && m.e2e.scheme.has_checksum(),
            "counter_freeze" | "counter_jump" => |m| m.counter.is_some(),
            "override" | "stuck" => {
                |m| m.signals.iter().any(|s| s.e2e == crate::dbc::E2eRole::None)
            }
            _ => |_| true,
        };
        let candidates: Vec<usize> = t.to[side]
            .iter()
            .copied()
            .filter(|&m| needs(&db.messages[m]))
            .collect();
        let msg = d.pick(&candidates).copied();
        let forwarding = !matches!(kind, "inject" | "replay" | "flood" | "random" | "blackout");
        if forwarding || matches!(kind, "inject" | "replay") {
            let Some(m) = msg else { continue };
            f.insert("message".into(), Value::String(db.messages[m].name.clone()));
        }
        if forwarding || (kind == "blackout" && d.chance(0.8)) {
            f.insert("direction".into(), Value::String(dir.into()));
        } else if !forwarding && kind != "blackout" {
            f.insert("direction".into(), Value::String(to.into()));
        }
        let injector = matches!(kind, "inject" | "replay");
        // How long: a count, a duration, or one frame.
        if !injector && kind != "flood" && kind != "random" {
            match d.int(0, 2) {
                0 => {}
                1 => {
                    f.insert("count".into(), Value::Integer(d.int(1, 20)));
                }
                _ => {
                    f.insert(
                        "duration_s".into(),
                        Value::Float(round_ms(d.range(0.001, 0.1))),
                    );
                }
            }
            if d.chance(0.25) {
                f.insert(
                    "probability".into(),
                    Value::Float(round_ms(d.range(0.1, 1.0))),
                );
            }
        }
        f.insert("seed".into(), Value::Integer(d.int(0, 1 << 30)));
        let m = msg.map(|m| &db.messages[m]);
        match kind {
            "delay" => {
                f.insert(
                    "delay_s".into(),
                    Value::Float(round_ms(d.range(0.0005, 0.02))),
                );
            }
            "corrupt" => {
                let width = 8 * m.map_or(8, |m| m.size) as i64;
                if width > 0 {
                    let v = if d.chance(0.5) {
                        // Distinct positions: a bit flipped twice is unchanged (refused).
                        let k = d.int(1, 3.min(width));
                        let mut bits: Vec<i64> = Vec::new();
                        while (bits.len() as i64) < k {
                            let b = d.int(0, width - 1);
                            if !bits.contains(&b) {
                                bits.push(b);
                            }
                        }
                        Value::Array(bits.into_iter().map(Value::Integer).collect())
                    } else {
                        Value::Integer(d.int(1, width.min(8)))
                    };
                    f.insert("bits".into(), v);
                }
            }
            "counter_jump" => {
                // Short of a whole turn of the message's counter (a 3-bit one counts to 8).
                let top = m.map_or(15, |m| (i64::from(e2e::counter_modulus(m)) - 1).min(15));
                f.insert("jump".into(), Value::Integer(d.int(1, top.max(1))));
            }
            "override" | "stuck" => {
                let Some(m) = m else { continue };
                // Not the checksum: the gateway writes it itself (refused).
                let data: Vec<usize> = (0..m.signals.len())
                    .filter(|&i| {
                        matches!(
                            m.signals[i].e2e,
                            crate::dbc::E2eRole::None | crate::dbc::E2eRole::Counter
                        )
                    })
                    .collect();
                let Some(&si) = d.pick(&data) else { continue };
                let s = &m.signals[si];
                f.insert("signal".into(), Value::String(s.name.clone()));
                if kind == "override" {
                    // In range, or any raw value the bits can carry.
                    let v = if s.has_range() && d.chance(0.5) {
                        d.range(s.min, s.max)
                    } else {
                        let raw = (d.0.next_u64() & ((1u64 << s.size.min(52)) - 1)) as f64;
                        let raw = if s.kind == crate::dbc::ValueKind::Signed {
                            raw - 2f64.powi(s.size.min(52) as i32 - 1)
                        } else {
                            raw
                        };
                        raw * s.factor + s.offset
                    };
                    let v = ((v - s.offset) / s.factor).round() * s.factor + s.offset;
                    f.insert("value".into(), Value::Float(v));
                }
            }
            "dlc" => {
                let size = m.map_or(8, |m| m.size) as i64;
                let mut dlc = d.int(0, 8);
                if dlc == size {
                    dlc = (dlc + 1) % 9;
                }
                f.insert("dlc".into(), Value::Integer(dlc));
            }
            "blackout" => {
                f.remove("count");
                f.insert(
                    "duration_s".into(),
                    Value::Float(round_ms(d.range(0.001, 0.05))),
                );
            }
            "inject" => {
                let Some(m) = m else { continue };
                let mut sig = toml::Table::new();
                for s in &m.signals {
                    // The gateway writes the counter and checksum itself (refused in `signals`).
                    if s.e2e != crate::dbc::E2eRole::None || d.chance(0.4) {
                        continue;
                    }
                    let v = if s.has_range() {
                        d.range(s.min, s.max)
                    } else {
                        0.0
                    };
                    let v = ((v - s.offset) / s.factor).round() * s.factor + s.offset;
                    sig.insert(s.name.clone(), Value::Float(v));
                }
                f.insert("signals".into(), Value::Table(sig));
                let mut modes = vec!["valid"];
                if m.counter.is_some() {
                    modes.push("wrong_counter");
                }
                if e2e::crc_byte(m).is_some() && m.e2e.scheme.has_checksum() {
                    modes.push("bad_crc");
                }
                let mode = *d.pick(&modes).unwrap_or(&"valid");
                f.insert("e2e".into(), Value::String(mode.into()));
                f.insert("count".into(), Value::Integer(d.int(1, 20)));
                f.insert(
                    "every_s".into(),
                    Value::Float(round_ms(d.range(0.0005, 0.005))),
                );
            }
            "replay" => {
                // Late enough for a frame of the message to be captured first.
                let cycle = m.and_then(|m| m.cycle_s).unwrap_or(0.1);
                let after = d.range(1.5 * cycle + 0.001, 0.3 + 1.5 * cycle);
                f.insert("replay_after_s".into(), Value::Float(round_ms(after)));
                f.insert("count".into(), Value::Integer(d.int(1, 10)));
                f.insert(
                    "every_s".into(),
                    Value::Float(round_ms(d.range(0.0005, 0.005))),
                );
            }
            "flood" => {
                wire = true;
                if d.chance(0.7) {
                    f.remove("direction");
                }
                f.insert(
                    "id".into(),
                    Value::Integer(d.int(0, 0x7FF).min(d.int(0, 0x7FF))),
                );
                f.insert("dlc".into(), Value::Integer(d.int(0, 8)));
                f.insert("load".into(), Value::Float(round_ms(d.range(0.1, 1.0))));
                f.insert(
                    "duration_s".into(),
                    Value::Float(round_ms(d.range(0.001, 0.05))),
                );
            }
            "random" => {
                f.insert(
                    "rate_hz".into(),
                    Value::Float(d.range(100.0, 2000.0).round()),
                );
                f.insert(
                    "duration_s".into(),
                    Value::Float(round_ms(d.range(0.001, 0.05))),
                );
                let ids = if d.chance(0.7) { "unused" } else { "any" };
                f.insert("ids".into(), Value::String(ids.into()));
            }
            _ => {}
        }
        f.insert("kind".into(), Value::String(kind.into()));
        faults.push(Value::Table(f));
    }
    let mut top = toml::Table::new();
    if wire || d.chance(0.15) {
        let mut b = toml::Table::new();
        b.insert("bitrate".into(), Value::Integer(500_000));
        top.insert("bus".into(), Value::Table(b));
    }
    top.insert("fault".into(), Value::Array(faults));
    format!(
        "# bsg-hil campaign scenario, seed {seed}\n{}",
        toml::to_string(&top).unwrap_or_default()
    )
}

/// The result of one scenario.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// Its seed.
    pub seed: u64,
    /// Its file.
    pub toml: String,
    /// The account (None: it did not run).
    pub account: Option<Account>,
    /// Why it is a disagreement (empty: it agrees).
    pub problems: Vec<String>,
}

/// Runs one fault scenario (text) offline and accounts for it.
pub fn run_one(s: &Scenario, kind: TuningKind, db: &Database, seed: u64, toml: &str) -> Outcome {
    let mut out = Outcome {
        seed,
        toml: toml.to_string(),
        account: None,
        problems: Vec::new(),
    };
    let path = std::path::PathBuf::from(format!("seed-{seed}.toml"));
    let sc = match FaultScenario::parse(&path, toml, db) {
        Ok(sc) => sc,
        Err(e) => {
            out.problems
                .push(format!("the generated scenario was refused: {e}"));
            return out;
        }
    };
    let run = std::panic::catch_unwind(AssertUnwindSafe(|| {
        crate::sim::run_with_faults(s, kind, Some(&sc)).map(|(r, fr)| {
            let a = fr.as_ref().map(|fr| {
                account(
                    db,
                    &sc,
                    &fr.log,
                    &fr.verdicts,
                    r.summary.simulated_s,
                    s.bus.monitor.sync_frames,
                )
            });
            (r, fr, a)
        })
    }));
    match run {
        Err(p) => {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            out.problems.push(format!("panic: {msg}"));
        }
        Ok(Err(e)) => out.problems.push(format!("the run failed: {e}")),
        Ok(Ok((r, fr, a))) => {
            let (Some(fr), Some(a)) = (fr, a) else {
                out.problems.push("no fault log".into());
                return out;
            };
            if let Some(f) = &fr.log.failure {
                out.problems.push(format!("void run: {f}"));
            }
            if r.summary.diverged {
                out.problems.push("the simulation diverged".into());
            }
            out.problems.extend(a.problems());
            out.account = Some(a);
        }
    }
    out
}

/// The messages each side receives in a run without faults.
pub fn targets(s: &Scenario, kind: TuningKind, db: &Database) -> Result<Targets, String> {
    let empty = FaultScenario {
        file: "none".into(),
        faults: Vec::new(),
        wire: None,
    };
    let (r, fr) = crate::sim::run_with_faults(s, kind, Some(&empty)).map_err(|e| e.to_string())?;
    let fr = fr.ok_or("no fault log")?;
    let mut to: [Vec<usize>; 2] = [Vec::new(), Vec::new()];
    for (side, v) in fr.verdicts.iter().enumerate() {
        for l in v {
            if let crate::dbc::monitor::Logged::Frame { id, extended, .. } = l {
                if let Some((mi, _)) = db.by_id(*id, *extended) {
                    if !to[side].contains(&mi) {
                        to[side].push(mi);
                    }
                }
            }
        }
        to[side].sort_unstable();
    }
    let a = account(
        db,
        &empty,
        &fr.log,
        &fr.verdicts,
        r.summary.simulated_s,
        s.bus.monitor.sync_frames,
    );
    if !a.ok() || a.rejections > 0 {
        return Err(format!(
            "the run without faults is not clean: {} rejections; {:?}",
            a.rejections,
            a.problems()
        ));
    }
    Ok(Targets {
        to,
        duration_s: s.scenario.duration_s,
    })
}

/// A campaign's figures.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct CampaignReport {
    /// The shard run (`1/1`: all).
    pub shard: String,
    /// Scenarios run.
    pub scenarios: u64,
    /// Fault events applied.
    pub events: u64,
    /// Rejections, unknown IDs and timeouts counted by the monitors.
    pub rejections: u64,
    /// Of those, explained by a fault.
    pub explained: u64,
    /// Per kind: scenarios with it, its events, faults detected, faults undetected for an
    /// accepted reason, faults of the kind, faults that never acted (no event: a random draw
    /// that met no frame, which a campaign accepts and `sim` refuses in a file).
    pub by_kind: std::collections::BTreeMap<String, [u64; 6]>,
    /// Why undetected faults were accepted, with counts.
    pub undetected_reasons: std::collections::BTreeMap<String, u64>,
    /// Wall time, s.
    pub wall_s: f64,
    /// Worker threads.
    pub jobs: usize,
    /// Disagreements: (seed, problems).
    pub disagreements: Vec<(u64, Vec<String>)>,
}

/// How many scenarios, from which seed, on how many threads.
#[derive(Debug, Clone, Copy)]
pub struct CampaignSpec {
    /// The campaign's seed.
    pub seed: u64,
    /// Scenarios.
    pub count: u64,
    /// Faults per scenario: 1 to this many.
    pub max_faults: usize,
    /// Worker threads.
    pub jobs: usize,
    /// The part of the campaign to run (scenario k is in shard i/n when k mod n = i − 1), as a
    /// sweep shards its grid.
    pub shard: crate::sweep::grid::Shard,
}

/// Runs the scenarios of `spec`; calls `each` for every disagreement.
pub fn campaign(
    s: &Scenario,
    kind: TuningKind,
    db: &Database,
    targets: &Targets,
    spec: CampaignSpec,
    each: &(dyn Fn(&Outcome) + Sync),
) -> CampaignReport {
    let CampaignSpec {
        seed,
        count,
        max_faults,
        jobs,
        shard,
    } = spec;
    let next = AtomicUsize::new(0);
    let report = Mutex::new(CampaignReport {
        jobs,
        shard: shard.to_string(),
        ..Default::default()
    });
    let t0 = Instant::now();
    std::thread::scope(|sc| {
        for _ in 0..jobs.max(1) {
            sc.spawn(|| loop {
                let j = next.fetch_add(1, Ordering::Relaxed) as u64;
                let k =
                    (shard.index as u64 - 1).saturating_add(j.saturating_mul(shard.count as u64));
                if k >= count {
                    break;
                }
                let sd = scenario_seed(seed, k);
                let text = random_scenario(sd, db, targets, max_faults);
                let o = run_one(s, kind, db, sd, &text);
                if !o.problems.is_empty() {
                    each(&o);
                }
                let mut r = report.lock().unwrap_or_else(|e| e.into_inner());
                r.scenarios += 1;
                if let Some(a) = &o.account {
                    r.events += a.events();
                    r.rejections += a.rejections;
                    r.explained += a.rejections - a.unexplained.len() as u64;
                    let mut seen = std::collections::BTreeSet::new();
                    for f in &a.faults {
                        let e = r.by_kind.entry(f.kind.to_string()).or_default();
                        if seen.insert(f.kind) {
                            e[0] += 1;
                        }
                        e[1] += f.events;
                        e[2] += u64::from(f.detected > 0);
                        e[3] += u64::from(f.undetected_because.is_some());
                        e[4] += 1;
                        e[5] += u64::from(f.events == 0);
                        if let Some(w) = f.undetected_because {
                            *r.undetected_reasons.entry(w.to_string()).or_default() += 1;
                        }
                    }
                }
                if !o.problems.is_empty() {
                    r.disagreements.push((o.seed, o.problems.clone()));
                }
            });
        }
    });
    let mut r = report.into_inner().unwrap_or_else(|e| e.into_inner());
    r.wall_s = t0.elapsed().as_secs_f64();
    r.disagreements.sort_by_key(|d| d.0);
    r
}
