//! Hostile config values, by class rather than by example: every number a user can set has a
//! bound (a coverage test over every shipped scenario, every optional key and every key the
//! config README documents), and a property test sets each numeric key to values of every class
//! (NaN, infinities, zero, negative, huge, tiny, the bounds and just past them, random in-range)
//! and runs what a user would run next. The property: no panic, no hang (each case in its own
//! thread under a time bound), a refusal names the key it refuses, and a run that is accepted
//! gives a summary without NaN or infinity.

mod common;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use bsg_hil::config::bounds::{bound_of, numeric_keys};
use bsg_hil::config::{ConfigError, Scenario};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestCaseError, TestRunner};

/// Every scenario a user or a test can start from: the shipped ones, the fixture that sets the
/// optional keys, and the E2E-scheme scenario.
fn scenarios() -> Vec<PathBuf> {
    let mut v = common::shipped_scenarios();
    v.push("tests/config/optional-keys.toml".into());
    v.push("tests/dbc/e2e_schemes.toml".into());
    v
}

/// The merged scenario as a TOML value (defaults filled).
fn merged(s: &Scenario) -> toml::Value {
    toml::Value::try_from(s).expect("a scenario serializes")
}

/// `section.key` for every key the config README's tables document (role names excepted: the
/// role table is a list of signals, not of numbers).
fn documented_keys() -> BTreeSet<String> {
    let text = std::fs::read_to_string("config/README.md").unwrap();
    let mut out = BTreeSet::new();
    let mut section: Option<String> = None;
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("### `[") {
            section = rest.split(']').next().map(|s| s.replace("<Message>", "*"));
            continue;
        }
        let (Some(sec), Some(cells)) = (&section, line.strip_prefix("| `")) else {
            continue;
        };
        if sec == "bus.roles" {
            continue;
        }
        let first = cells.split('|').next().unwrap_or("");
        for key in format!("`{first}").split('`').skip(1).step_by(2) {
            out.insert(format!("{sec}.{key}"));
        }
    }
    out
}

/// Every key path of a value, array indices dropped and `bus.e2e.<Message>` (`bus.secoc.<Message>`) as `bus.e2e.*`.
fn key_names(v: &toml::Value) -> BTreeSet<String> {
    fn walk(v: &toml::Value, path: &mut Vec<String>, out: &mut BTreeSet<String>) {
        match v {
            toml::Value::Table(t) => {
                for (k, x) in t {
                    let k = if path.len() == 2
                        && path[0] == "bus"
                        && (path[1] == "e2e" || path[1] == "secoc")
                    {
                        "*".to_string()
                    } else {
                        k.clone()
                    };
                    path.push(k);
                    out.insert(path.join("."));
                    walk(x, path, out);
                    path.pop();
                }
            }
            toml::Value::Array(a) => a.iter().for_each(|x| walk(x, path, out)),
            _ => {}
        }
    }
    let mut out = BTreeSet::new();
    walk(v, &mut Vec::new(), &mut out);
    out
}

#[test]
fn every_number_a_user_can_set_has_a_bound() {
    let mut seen = BTreeSet::new();
    let mut numeric = 0;
    for path in scenarios() {
        // Loading checks every number against its bound and refuses one without a bound.
        let s = Scenario::load(&path, &[]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let v = merged(&s);
        for k in numeric_keys(&v) {
            let b = bound_of(&k).unwrap_or_else(|| panic!("{}: {k} has no bound", path.display()));
            assert!(
                b.lo.is_finite() && b.hi.is_finite() && b.lo <= b.hi,
                "{k}: {b:?}"
            );
            numeric += 1;
        }
        seen.extend(key_names(&v));
        // The merged scenario (`bsg-hil config`) loads as it is and means the same.
        let again = Scenario::from_table(&path, v.as_table().unwrap().clone())
            .unwrap_or_else(|e| panic!("{} merged: {e}", path.display()));
        assert_eq!(merged(&again), v, "{}", path.display());
    }
    // Every documented key is reached by one of the scenarios, so the bound check above covered
    // it; a key documented but set nowhere must go into tests/config/optional-keys.toml.
    let missing: Vec<String> = documented_keys().difference(&seen).cloned().collect();
    assert!(
        missing.is_empty(),
        "documented keys no scenario sets: {missing:?}"
    );
    println!(
        "{numeric} numeric values in {} scenarios, each with a bound",
        scenarios().len()
    );
}

/// A value class of the property test.
#[derive(Debug, Clone, Copy)]
enum Class {
    Nan,
    Inf,
    NegInf,
    Zero,
    MinusOne,
    Huge,
    NegHuge,
    Tiny,
    Lo,
    Hi,
    BelowLo,
    AboveHi,
    /// In range, at this fraction (log-spaced for a positive range).
    Inside(f64),
}

fn class() -> impl Strategy<Value = Class> {
    prop_oneof![
        Just(Class::Nan),
        Just(Class::Inf),
        Just(Class::NegInf),
        Just(Class::Zero),
        Just(Class::MinusOne),
        Just(Class::Huge),
        Just(Class::NegHuge),
        Just(Class::Tiny),
        Just(Class::Lo),
        Just(Class::Hi),
        Just(Class::BelowLo),
        Just(Class::AboveHi),
        (0.0..=1.0f64).prop_map(Class::Inside),
        (0.0..=1.0f64).prop_map(Class::Inside),
        (0.0..=1.0f64).prop_map(Class::Inside),
    ]
}

fn value_of(c: Class, lo: f64, hi: f64) -> f64 {
    let past = |x: f64, dir: f64| x + dir * (x.abs() * 0.01).max(1e-6);
    match c {
        Class::Nan => f64::NAN,
        Class::Inf => f64::INFINITY,
        Class::NegInf => f64::NEG_INFINITY,
        Class::Zero => 0.0,
        Class::MinusOne => -1.0,
        Class::Huge => 1e308,
        Class::NegHuge => -1e308,
        Class::Tiny => 1e-300,
        Class::Lo => lo,
        Class::Hi => hi,
        Class::BelowLo => past(lo, -1.0),
        Class::AboveHi => past(hi, 1.0),
        Class::Inside(u) if lo > 0.0 => (lo.ln() + u * (hi.ln() - lo.ln())).exp(),
        Class::Inside(u) => lo + u * (hi - lo),
    }
}

/// A path as [`numeric_keys`] spells it (`a.b[2][0]`): (key, indices) per dotted part.
fn parts(path: &str) -> impl Iterator<Item = (&str, Vec<usize>)> {
    path.split('.').map(|part| {
        let (name, idx) = part.split_at(part.find('[').unwrap_or(part.len()));
        let idx = idx
            .split(['[', ']'])
            .filter(|s| !s.is_empty())
            .map(|i| i.parse().unwrap())
            .collect();
        (name, idx)
    })
}

fn get<'a>(v: &'a toml::Value, path: &str) -> &'a toml::Value {
    let mut cur = v;
    for (name, idx) in parts(path) {
        cur = &cur[name];
        for i in idx {
            cur = &cur[i];
        }
    }
    cur
}

fn set(v: &mut toml::Value, path: &str, x: toml::Value) {
    let mut cur = v;
    for (name, idx) in parts(path) {
        cur = cur.get_mut(name).expect("key exists");
        for i in idx {
            cur = cur.get_mut(i).expect("index exists");
        }
    }
    *cur = x;
}

/// Finite everywhere: every float of a summary serialized to TOML (which keeps NaN as NaN).
fn non_finite(v: &toml::Value, path: &mut String, out: &mut Vec<String>) {
    match v {
        toml::Value::Float(f) if !f.is_finite() => out.push(format!("{path} = {f}")),
        toml::Value::Table(t) => {
            for (k, x) in t {
                let n = path.len();
                path.push('.');
                path.push_str(k);
                non_finite(x, path, out);
                path.truncate(n);
            }
        }
        toml::Value::Array(a) => a.iter().for_each(|x| non_finite(x, path, out)),
        _ => {}
    }
}

/// What became of one case.
#[derive(Debug)]
enum Outcome {
    /// Refused at load, naming a key.
    Refused,
    /// Loaded, then refused before running (output too large, a relation the sim checks).
    NotRun,
    /// Ran; the summary is finite.
    Ran,
}

/// The scenario's duration for a case: short, so that hundreds of cases run in seconds, unless
/// the key under test is the duration or the trace period themselves.
const CASE_DURATION_S: f64 = 0.15;

fn run_case(file: &Path, mut v: toml::Value, key: &str, x: toml::Value) -> Result<Outcome, String> {
    if key != "scenario.duration_s" && key != "sim.trace_period_s" {
        let d = v["scenario"]["duration_s"].as_float().unwrap_or(1.0);
        set(
            &mut v,
            "scenario.duration_s",
            toml::Value::Float(d.min(CASE_DURATION_S)),
        );
    }
    set(&mut v, key, x);
    let table = v.as_table().unwrap().clone();
    let s = match Scenario::from_table(file, table) {
        Ok(s) => s,
        Err(ConfigError::Key {
            key: k, message, ..
        }) => {
            return if k.is_empty() {
                Err(format!("a refusal without a key: {message}"))
            } else {
                Ok(Outcome::Refused)
            };
        }
        Err(e) => return Err(format!("not a key error: {e}")),
    };
    if s.check_output(false).is_err() {
        return Ok(Outcome::NotRun);
    }
    let kind = s.ecu.tuning;
    match bsg_hil::sim::run(&s, kind) {
        Ok(run) => {
            let mut bad = Vec::new();
            let sv = toml::Value::try_from(&run.summary).map_err(|e| e.to_string())?;
            non_finite(&sv, &mut String::new(), &mut bad);
            if bad.is_empty() {
                Ok(Outcome::Ran)
            } else {
                Err(format!("summary not finite: {bad:?}"))
            }
        }
        Err(e) => {
            if std::env::var("BSG_HIL_PROPTEST_SHOW").is_ok() {
                eprintln!("not run: {key}: {e}");
            }
            Ok(Outcome::NotRun)
        }
    }
}

/// Seconds a case may take: a short sim takes milliseconds, the slowest accepted case (2 MHz
/// substeps on the slip belt) a few seconds in a debug build; a hang is for ever.
const CASE_TIME_LIMIT_S: u64 = 60;

#[test]
fn any_value_of_any_key_is_refused_by_name_or_runs_finite() {
    // (file, merged scenario, key, bound, integer?) for every numeric key of every scenario.
    let mut keys = Vec::new();
    for path in scenarios() {
        let s = Scenario::load(&path, &[]).unwrap();
        let v = merged(&s);
        for k in numeric_keys(&v) {
            let b = bound_of(&k).unwrap();
            let integer = matches!(get(&v, &k), toml::Value::Integer(_));
            keys.push((path.clone(), v.clone(), k, b.lo, b.hi, integer));
        }
    }
    let cases: u32 = std::env::var("BSG_HIL_PROPTEST_CASES")
        .ok()
        .and_then(|c| c.parse().ok())
        .unwrap_or(400);
    let mut runner = TestRunner::new(Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    });
    let n_keys = keys.len();
    let tally = std::cell::RefCell::new([0u32; 3]);
    let t0 = Instant::now();
    let result = runner.run(&(0..n_keys, class()), |(ki, c)| {
        let (file, v, key, lo, hi, integer) = keys[ki].clone();
        let x = value_of(c, lo, hi);
        let value = if integer && x.is_finite() && x.abs() < 9e18 {
            toml::Value::Integer(x.round() as i64)
        } else {
            toml::Value::Float(x)
        };
        let (tx, rx) = mpsc::channel();
        let k = key.clone();
        let shown = value.to_string();
        std::thread::spawn(move || {
            let r = std::panic::catch_unwind(|| run_case(&file, v, &k, value));
            let _ = tx.send(r);
        });
        match rx.recv_timeout(Duration::from_secs(CASE_TIME_LIMIT_S)) {
            Ok(Ok(Ok(o))) => {
                tally.borrow_mut()[o as usize] += 1;
                Ok(())
            }
            Ok(Ok(Err(why))) => Err(TestCaseError::fail(format!("{key} = {shown}: {why}"))),
            Ok(Err(_)) => Err(TestCaseError::fail(format!("{key} = {shown}: panicked"))),
            Err(_) => Err(TestCaseError::fail(format!(
                "{key} = {shown}: no answer within {CASE_TIME_LIMIT_S} s (a hang)"
            ))),
        }
    });
    let [refused, not_run, ran] = *tally.borrow();
    println!(
        "{cases} cases over {n_keys} numeric keys in {:.1} s: {refused} refused naming a key, \
         {not_run} loaded but not run (output limit or a sim error), {ran} ran with a finite summary",
        t0.elapsed().as_secs_f64()
    );
    if let Err(e) = result {
        panic!("{e}");
    }
    // The classes reach both sides: most out-of-range values are refused, in-range ones run.
    assert!(refused > 0 && ran > 0);
}
