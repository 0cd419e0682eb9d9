//! A sweep's rows and their files: `results.json` (the grid, the shard, each row's parameters,
//! `--set` list and summary) and `results.csv` (one line per point, sorted by point: `index`,
//! the parameters in axis order, then every summary key in sorted order; an absent or null value
//! is an empty field). `merge` joins shards of one grid; when they hold every point, it writes
//! the files the whole grid's run writes, byte for byte.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::grid::{Grid, Shard};

/// One point's results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// The point's number in the grid.
    pub index: usize,
    /// (key, TOML literal) in axis order.
    pub params: Vec<(String, String)>,
    /// The `--set` arguments that reproduce it (after the sweep's own `--set`s).
    pub set: Vec<String>,
    /// Every summary key, flattened.
    pub summary: BTreeMap<String, serde_json::Value>,
}

/// `results.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Results {
    /// The scenario file as given.
    pub scenario: String,
    /// What it amounts to ([`super::scenario_fingerprint`]).
    pub scenario_fingerprint: String,
    /// The sweep's own `--set`s.
    pub base_set: Vec<String>,
    /// The grid.
    pub grid: Grid,
    /// Which part of it.
    pub shard: Shard,
    /// Rows, by point.
    pub rows: Vec<Row>,
}

/// `results.json` as read back (the grid as its JSON, compared whole).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ResultsFile {
    scenario: String,
    // Absent from the results of builds before it: such shards compare by path alone.
    #[serde(default)]
    scenario_fingerprint: String,
    base_set: Vec<String>,
    grid: serde_json::Value,
    #[allow(dead_code)] // checked for its form; shards of any split merge
    shard: Shard,
    rows: Vec<Row>,
}

/// Summary keys left out of rows: they measure the machine, not the point.
pub const WALL_CLOCK_KEYS: [&str; 1] = ["realtime_factor"];

/// A summary's keys flattened with dots (`vibration.belt_nm.start`), lists indexed (`key[0]`);
/// lists of strings (warnings) joined with "; ".
pub fn flatten(summary: &impl Serialize) -> BTreeMap<String, serde_json::Value> {
    fn go(prefix: &str, v: &serde_json::Value, out: &mut BTreeMap<String, serde_json::Value>) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, x) in m {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    go(&key, x, out);
                }
            }
            serde_json::Value::Array(a) if a.iter().all(|x| x.is_string()) => {
                let s: Vec<&str> = a.iter().filter_map(|x| x.as_str()).collect();
                out.insert(prefix.to_string(), serde_json::Value::from(s.join("; ")));
            }
            serde_json::Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    go(&format!("{prefix}[{i}]"), x, out);
                }
            }
            other => {
                out.insert(prefix.to_string(), other.clone());
            }
        }
    }
    let mut out = BTreeMap::new();
    if let Ok(v) = serde_json::to_value(summary) {
        go("", &v, &mut out);
    }
    for k in WALL_CLOCK_KEYS {
        out.remove(k);
    }
    out
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn json_field(v: Option<&serde_json::Value>) -> String {
    match v {
        None | Some(serde_json::Value::Null) => String::new(),
        Some(serde_json::Value::String(s)) => csv_field(s),
        Some(other) => csv_field(&other.to_string()),
    }
}

/// A parameter's literal as a CSV field: strings unquoted.
pub fn param_field(literal: &str) -> String {
    match toml::from_str::<toml::Table>(&format!("v = {literal}")) {
        Ok(t) => match t.get("v") {
            Some(toml::Value::String(s)) => csv_field(s),
            _ => csv_field(literal),
        },
        Err(_) => csv_field(literal),
    }
}

impl Results {
    /// The CSV text.
    pub fn csv(&self) -> String {
        let keys = super::summary_keys(&self.rows);
        let params = self.grid.keys();
        let mut s = String::from("index");
        for k in params.iter().chain(&keys) {
            s.push(',');
            s.push_str(&csv_field(k));
        }
        s.push('\n');
        for r in &self.rows {
            s.push_str(&r.index.to_string());
            for k in &params {
                s.push(',');
                if let Some((_, v)) = r.params.iter().find(|(p, _)| p == k) {
                    s.push_str(&param_field(v));
                }
            }
            for k in &keys {
                s.push(',');
                s.push_str(&json_field(r.summary.get(k)));
            }
            s.push('\n');
        }
        s
    }

    /// Writes `results.json` and `results.csv` into `dir`.
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        std::fs::create_dir_all(dir)?;
        let mut f = std::io::BufWriter::new(std::fs::File::create(dir.join("results.json"))?);
        serde_json::to_writer_pretty(&mut f, self)?;
        f.write_all(b"\n")?;
        f.flush()?;
        std::fs::write(dir.join("results.csv"), self.csv())
    }
}

/// Why shards do not merge.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    /// A file cannot be read or parsed.
    #[error("{file}: {msg}")]
    File {
        /// The file.
        file: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// Shards of different sweeps.
    #[error("{file}: not the same sweep as {first} ({what} differs)")]
    Mismatch {
        /// The file.
        file: PathBuf,
        /// The first file.
        first: PathBuf,
        /// The scenario, --set, the grid or the scenario's content.
        what: &'static str,
    },
    /// A point in two inputs with different results.
    #[error("point {index} is in {a} and {b} with different results")]
    Conflict {
        /// The point.
        index: usize,
        /// One file.
        a: PathBuf,
        /// The other.
        b: PathBuf,
    },
    /// Points missing.
    #[error("{missing} of {total} points are in none of the inputs (the first: {first}); merge every shard, or pass --partial")]
    Missing {
        /// How many.
        missing: usize,
        /// Points in the grid.
        total: usize,
        /// The first missing point.
        first: usize,
    },
}

/// Joins the `results.json` of several directories (shards of one sweep). A point in more than
/// one must have the same row; with `partial` false every point must be present.
pub fn merge(dirs: &[PathBuf], partial: bool) -> Result<Results, MergeError> {
    let mut first: Option<(PathBuf, ResultsFile)> = None;
    let mut rows: BTreeMap<usize, (Row, PathBuf)> = BTreeMap::new();
    for d in dirs {
        let file = if d.is_dir() {
            d.join("results.json")
        } else {
            d.clone()
        };
        let text = std::fs::read_to_string(&file).map_err(|e| MergeError::File {
            file: file.clone(),
            msg: format!("cannot read: {e}"),
        })?;
        let mut de = serde_json::Deserializer::from_str(&text);
        let r: ResultsFile =
            serde_path_to_error::deserialize(&mut de).map_err(|e| MergeError::File {
                file: file.clone(),
                msg: format!("not a sweep's results.json: {}: {}", e.path(), e.inner()),
            })?;
        if let Some((f0, r0)) = &first {
            // Shards that both carry the scenario's fingerprint compare by it (the same file
            // given as `../scen.toml` in one shard and by its absolute path in another is the
            // same scenario); older shards by the path as given.
            let fingerprints =
                !r.scenario_fingerprint.is_empty() && !r0.scenario_fingerprint.is_empty();
            let what = if !fingerprints && r.scenario != r0.scenario {
                Some("the scenario")
            } else if r.base_set != r0.base_set {
                Some("--set")
            } else if r.grid != r0.grid {
                Some("the grid")
            } else if fingerprints && r.scenario_fingerprint != r0.scenario_fingerprint {
                Some("the scenario's content")
            } else {
                None
            };
            if let Some(what) = what {
                return Err(MergeError::Mismatch {
                    file,
                    first: f0.clone(),
                    what,
                });
            }
        }
        for row in &r.rows {
            if let Some((old, at)) = rows.get(&row.index) {
                if old != row {
                    return Err(MergeError::Conflict {
                        index: row.index,
                        a: at.clone(),
                        b: file.clone(),
                    });
                }
            } else {
                rows.insert(row.index, (row.clone(), file.clone()));
            }
        }
        if first.is_none() {
            first = Some((file, r));
        }
    }
    let (f0, r0) = first.ok_or_else(|| MergeError::File {
        file: PathBuf::from("(none)"),
        msg: "no inputs to merge".into(),
    })?;
    let grid: Grid = grid_from_json(&r0.grid).map_err(|msg| MergeError::File {
        file: f0.clone(),
        msg,
    })?;
    let total = grid.len();
    if let Some(&bad) = rows.keys().find(|&&k| k >= total) {
        return Err(MergeError::File {
            file: rows[&bad].1.clone(),
            msg: format!("point {bad} is outside the grid's {total} points"),
        });
    }
    if !partial && rows.len() < total {
        let have: BTreeSet<usize> = rows.keys().copied().collect();
        let first = (0..total).find(|k| !have.contains(k)).unwrap_or(0);
        return Err(MergeError::Missing {
            missing: total - rows.len(),
            total,
            first,
        });
    }
    Ok(Results {
        scenario: r0.scenario,
        scenario_fingerprint: r0.scenario_fingerprint,
        base_set: r0.base_set,
        grid,
        shard: Shard::ALL,
        rows: rows.into_values().map(|(r, _)| r).collect(),
    })
}

fn grid_from_json(v: &serde_json::Value) -> Result<Grid, String> {
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct G {
        axes: Vec<A>,
    }
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct A {
        keys: Vec<String>,
        values: Vec<Vec<String>>,
    }
    let g: G = serde_json::from_value(v.clone()).map_err(|e| format!("grid: {e}"))?;
    if g.axes.is_empty() || g.axes.iter().any(|a| a.values.is_empty()) {
        return Err("grid: an axis without values".into());
    }
    g.axes
        .iter()
        .try_fold(1usize, |n, a| n.checked_mul(a.values.len()))
        .filter(|&n| n <= super::grid::MAX_POINTS)
        .ok_or_else(|| format!("grid: more than {} points", super::grid::MAX_POINTS))?;
    Ok(Grid {
        axes: g
            .axes
            .into_iter()
            .map(|a| super::grid::Axis {
                keys: a.keys,
                values: a.values,
            })
            .collect(),
    })
}
