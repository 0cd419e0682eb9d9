//! Parameter sweeps (`bsg-hil sweep`): a scenario run at every point of a grid of `--set` keys
//! ([`grid`]), the points of one shard in parallel on the cores (rayon), one row per point:
//! its parameters and every key of its `summary.json`, flattened (`tuning.kc_nms_rad`,
//! `vibration.belt_nm.start`, lists as `key[0]`), plus the fault account's totals where the
//! grid has a `faults` axis. Wall-clock figures (`realtime_factor`) are left out: a row depends
//! on nothing but its point, so the rows of shards merged equal those of the whole grid.
//!
//! Each run is the offline simulator, deterministic given its scenario; the row's `set` list
//! reproduces it (`bsg-hil sim SCENARIO --set ...`), seeds included where the grid varies them
//! (e.g. `inverter.speed_noise_seed`).

pub mod grid;
pub mod plot;
pub mod results;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::config::Scenario;
use grid::{Grid, Shard};
pub use results::{Results, Row};

/// Why a point did not give a row.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// A point's scenario does not load (its values out of bounds, a key unknown).
    #[error("point {index} ({set}): {err}")]
    Config {
        /// The point.
        index: usize,
        /// Its `--set` list.
        set: String,
        /// The error.
        err: Box<crate::config::ConfigError>,
    },
    /// A point's fault file.
    #[error("point {index} ({set}): {msg}")]
    Faults {
        /// The point.
        index: usize,
        /// Its `--set` list.
        set: String,
        /// What is wrong.
        msg: String,
    },
    /// A point's faults ran but the run is void (a fault certain to act never did, a replay
    /// captured nothing), as `sim --faults` ends with exit 1.
    #[error("point {index} ({set}): {msg}")]
    Void {
        /// The point.
        index: usize,
        /// Its parameters.
        set: String,
        /// Why.
        msg: String,
    },
    /// The worker threads could not be started.
    #[error("cannot start the worker threads: {0}")]
    Threads(String),
    /// A point's run failed.
    #[error("point {index} ({set}): the run failed: {err}")]
    Run {
        /// The point.
        index: usize,
        /// Its `--set` list.
        set: String,
        /// The error.
        err: Box<crate::sim::SimError>,
    },
}

impl SweepError {
    /// Input the user must fix (exit 2), as opposed to a run that failed.
    pub fn is_input_error(&self) -> bool {
        match self {
            SweepError::Config { .. } | SweepError::Faults { .. } => true,
            SweepError::Run { err, .. } => err.is_input_error(),
            SweepError::Threads(_) | SweepError::Void { .. } => false,
        }
    }
}

/// What a sweep runs.
#[derive(Debug, Clone)]
pub struct SweepSpec {
    /// The scenario file.
    pub scenario: PathBuf,
    /// `--set` overrides for every point, before the grid's.
    pub base_set: Vec<String>,
    /// The grid file (its directory resolves `faults` paths).
    pub grid_file: PathBuf,
    /// The grid.
    pub grid: Grid,
    /// The part of it to run.
    pub shard: Shard,
}

/// A point made ready to run.
struct Prepared {
    index: usize,
    params: Vec<(String, String)>,
    set: Vec<String>,
    /// Every parameter as `key=value`, the faults file too (for errors).
    shown: String,
    scenario: Scenario,
    faults: Option<(crate::dbc::Database, crate::faults::FaultScenario)>,
}

fn set_list(params: &[(String, String)]) -> Vec<String> {
    params
        .iter()
        .filter(|(k, _)| k != "faults")
        .map(|(k, v)| format!("{k}={v}"))
        .collect()
}

/// The faults file a point names, relative to the grid file.
fn faults_path(spec: &SweepSpec, literal: &str) -> PathBuf {
    let name = literal.trim_matches('"');
    let p = Path::new(name);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        spec.grid_file.parent().unwrap_or(Path::new(".")).join(p)
    }
}

/// Loads every point of the shard (refusing the first that does not load, before anything runs).
fn prepare(spec: &SweepSpec) -> Result<Vec<Prepared>, Vec<SweepError>> {
    let n = spec.grid.len();
    let points: Vec<usize> = spec.shard.points(n).collect();
    // In parallel (on the caller's pool); every point's error is reported, in point order.
    let all: Vec<Result<Prepared, SweepError>> = points
        .par_iter()
        .map(|&index| {
            let params = spec.grid.point(index);
            let mut set = spec.base_set.clone();
            set.extend(set_list(&params));
            // Every parameter, the faults file too (set_list leaves it out: it is no --set).
            let shown = params
                .iter()
                .map(|(k, v)| format!("{k}={v}"))
                .collect::<Vec<_>>()
                .join(" ");
            let scenario = Scenario::load(&spec.scenario, &set).map_err(|err| SweepError::Config {
                index,
                set: shown.clone(),
                err: Box::new(err),
            })?;
            let faults = match params.iter().find(|(k, _)| k == "faults") {
                None => None,
                Some((_, v)) => {
                    let file = faults_path(spec, v);
                    let fault_err = |msg: String| SweepError::Faults {
                        index,
                        set: shown.clone(),
                        msg,
                    };
                    if scenario.bus.link != crate::config::LinkKind::Dbc {
                        return Err(fault_err(format!(
                            "a faults axis acts on frames: the scenario needs bus.link = \"dbc\" ({})",
                            file.display()
                        )));
                    }
                    let db = scenario.load_dbc().map_err(|e| fault_err(e.to_string()))?;
                    let sc = crate::faults::FaultScenario::load(&file, &db)
                        .map_err(|e| fault_err(e.to_string()))?;
                    // As `sim --faults`: a fault that could never act fails the point now.
                    let roles = scenario
                        .resolve_roles(&db)
                        .map_err(|e| fault_err(e.to_string()))?;
                    sc.check_run(&db, scenario.scenario.duration_s, &roles)
                        .map_err(|e| fault_err(e.to_string()))?;
                    Some((db, sc))
                }
            };
            Ok(Prepared {
                index,
                params,
                shown,
                set: set_list(&spec.grid.point(index)),
                scenario,
                faults,
            })
        })
        .collect();
    let (ok, errs): (Vec<_>, Vec<_>) = all.into_iter().partition(Result::is_ok);
    if errs.is_empty() {
        Ok(ok.into_iter().filter_map(Result::ok).collect())
    } else {
        Err(errs.into_iter().filter_map(Result::err).collect())
    }
}

fn run_point(p: &Prepared) -> Result<Row, SweepError> {
    let s = &p.scenario;
    let (run, fr) = crate::sim::run_with_faults(s, s.ecu.tuning, p.faults.as_ref().map(|f| &f.1))
        .map_err(|err| SweepError::Run {
        index: p.index,
        set: p.shown.clone(),
        err: Box::new(err),
    })?;
    let mut summary = results::flatten(&run.summary);
    if let (Some((db, sc)), Some(fr)) = (&p.faults, &fr) {
        let a = crate::faults::account::account(
            db,
            sc,
            &fr.log,
            &fr.verdicts,
            run.summary.simulated_s,
            s.bus.monitor.sync_frames,
        );
        let n = |v: u64| serde_json::Value::from(v);
        summary.insert("faults.events".into(), n(a.events()));
        summary.insert("faults.rejections".into(), n(a.rejections));
        summary.insert("faults.unexplained".into(), n(a.unexplained.len() as u64));
        summary.insert("faults.missed".into(), n(a.missed.len() as u64));
        summary.insert("faults.undetected".into(), n(a.undetected.len() as u64));
        summary.insert("faults.accounted".into(), serde_json::Value::from(a.ok()));
        // A fault certain to act that never did tests nothing: the point fails, as `sim
        // --faults` does (say a file written for another DBC's messages).
        if !a.inert.is_empty() {
            return Err(SweepError::Void {
                index: p.index,
                set: p.shown.clone(),
                msg: format!(
                    "the fault scenario tests nothing here: {}",
                    a.inert.join("; ")
                ),
            });
        }
        if let Some(f) = &fr.log.failure {
            return Err(SweepError::Void {
                index: p.index,
                set: p.shown.clone(),
                msg: format!("the fault scenario could not run as written, the run is void: {f}"),
            });
        }
    }
    Ok(Row {
        index: p.index,
        params: p.params.clone(),
        set: p.set.clone(),
        summary,
    })
}

/// A finished sweep and its cost.
#[derive(Debug)]
pub struct Outcome {
    /// The rows.
    pub results: Results,
    /// Wall time of the runs (after loading), s.
    pub wall_s: f64,
    /// Worker threads.
    pub jobs: usize,
}

/// Runs the shard of `spec` on `jobs` threads. Every point's scenario is loaded first (an error
/// stops the sweep before any run); a run that fails stops it with the errors of all that failed.
pub fn run(spec: &SweepSpec, jobs: usize) -> Result<Outcome, Vec<SweepError>> {
    let jobs = jobs.max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .map_err(|e| vec![SweepError::Threads(e.to_string())])?;
    let prepared = pool.install(|| prepare(spec))?;
    let t0 = std::time::Instant::now();
    let rows: Vec<Result<Row, SweepError>> =
        pool.install(|| prepared.par_iter().map(run_point).collect());
    let wall_s = t0.elapsed().as_secs_f64();
    let (ok, errs): (Vec<_>, Vec<_>) = rows.into_iter().partition(Result::is_ok);
    if !errs.is_empty() {
        return Err(errs.into_iter().filter_map(Result::err).collect());
    }
    Ok(Outcome {
        results: Results {
            scenario: spec.scenario.display().to_string(),
            scenario_fingerprint: scenario_fingerprint(spec),
            base_set: spec.base_set.clone(),
            grid: spec.grid.clone(),
            shard: spec.shard,
            rows: ok.into_iter().filter_map(Result::ok).collect(),
        },
        wall_s,
        jobs,
    })
}

/// What the sweep's base scenario (the file with the sweep's own `--set`s) amounts to, for
/// `sweep merge` to refuse shards run against different versions of it: a 64-bit FNV-1a hash,
/// in hex, of the scenario as loaded (includes resolved, defaults filled; the DBC and key
/// files' paths left out, so shards run from different checkouts agree) and of the DBC files'
/// contents. Empty when the base does not load on its own (then only its path is compared).
pub fn scenario_fingerprint(spec: &SweepSpec) -> String {
    let Ok(mut s) = Scenario::load(&spec.scenario, &spec.base_set) else {
        return String::new();
    };
    let dbc = std::mem::take(&mut s.bus.dbc.0);
    for a in s.bus.secoc.values_mut() {
        a.key_file = PathBuf::new();
    }
    let Ok(text) = toml::to_string(&s) else {
        return String::new();
    };
    let mut h = Fnv::default();
    h.write(text.as_bytes());
    for f in &dbc {
        h.write(&[0xFF]);
        match std::fs::read(f) {
            Ok(bytes) => h.write(&bytes),
            Err(_) => return String::new(),
        }
    }
    format!("{:016x}", h.0)
}

/// FNV-1a, 64 bits (stable across builds and machines, unlike the standard hasher).
struct Fnv(u64);

impl Default for Fnv {
    fn default() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

/// The keys of a row's summary, for documentation and checks.
pub fn summary_keys(rows: &[Row]) -> Vec<String> {
    let mut k: BTreeMap<&str, ()> = BTreeMap::new();
    for r in rows {
        for key in r.summary.keys() {
            k.insert(key, ());
        }
    }
    k.into_keys().map(str::to_string).collect()
}
