//! The grid file of `bsg-hil sweep`: axes of `--set` keys, crossed in file order, and the
//! deterministic split of any grid into shards.
//!
//! ```toml
//! [[axis]]                      # one key, listed values
//! key = "belt.stiffness_n_m"
//! values = [33264.0, 47520.0]
//!
//! [[axis]]                      # one key, a range: `steps` values, both ends included
//! key = "ecu.loop_delay_s"
//! range = { from = 0.0005, to = 0.002, steps = 4 }   # log = true: geometric
//!
//! [[axis]]                      # zipped: keys that vary together, lists of equal length
//! zip = { "belt.stiffness_n_m" = [33264.0, 61776.0], "belt.damping_n_s_m" = [13.0, 7.0] }
//! ```
//!
//! Points are numbered 0..N in row-major order (the first axis varies slowest). Shard `i/n`
//! holds the points whose number is `i − 1` modulo `n`: every point is in exactly one shard, the
//! shards differ in size by at most one, and the split depends on nothing but the grid.
//! The key `faults` is special: its values are fault scenario files (relative to the grid file)
//! applied with `sim --faults`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Most points a grid may hold.
pub const MAX_POINTS: usize = 10_000_000;

/// Why a grid file or a shard cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum GridError {
    /// The file cannot be read.
    #[error("{file}: cannot read: {err}")]
    Io {
        /// The file.
        file: PathBuf,
        /// The error.
        err: std::io::Error,
    },
    /// A key of the file is wrong.
    #[error("{file}: {key}: {msg}")]
    Key {
        /// The file.
        file: PathBuf,
        /// Where in it (e.g. `axis[1].range.steps`).
        key: String,
        /// What is wrong.
        msg: String,
    },
    /// A `--shard` argument.
    #[error("--shard {0}: expected i/n with 1 <= i <= n, e.g. --shard 2/3")]
    Shard(String),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GridFile {
    #[serde(default)]
    axis: Vec<AxisSpec>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AxisSpec {
    key: Option<String>,
    values: Option<Vec<toml::Value>>,
    range: Option<RangeSpec>,
    zip: Option<toml::Table>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RangeSpec {
    from: Num,
    to: Num,
    steps: usize,
    #[serde(default)]
    log: bool,
}

/// A range's end: an integer range gives integers (seeds, counts) where its steps are whole.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(untagged)]
enum Num {
    Int(i64),
    Float(f64),
}

impl Num {
    fn f(self) -> f64 {
        match self {
            Num::Int(i) => i as f64,
            Num::Float(x) => x,
        }
    }
}

struct RangeFloat {
    from: f64,
    to: f64,
    steps: usize,
    log: bool,
}

/// One axis: its keys and, for each of its positions, one value per key.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Axis {
    /// Keys (one, or several zipped).
    pub keys: Vec<String>,
    /// Per position, the value of each key (as a TOML literal, the form `--set` reads).
    pub values: Vec<Vec<String>>,
}

/// An expanded grid.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Grid {
    /// The axes in file order.
    pub axes: Vec<Axis>,
}

/// Which part of a grid a run does: shard `index` of `count` (1-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// 1..=count.
    pub index: usize,
    /// Shards in all.
    pub count: usize,
}

impl Shard {
    /// The whole grid.
    pub const ALL: Shard = Shard { index: 1, count: 1 };

    /// Parses `i/n`.
    pub fn parse(s: &str) -> Result<Shard, GridError> {
        let bad = || GridError::Shard(s.to_string());
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count) = (
            i.trim().parse::<usize>().map_err(|_| bad())?,
            n.trim().parse::<usize>().map_err(|_| bad())?,
        );
        if index == 0 || count == 0 || index > count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }

    /// Does point `k` belong to this shard?
    pub fn holds(&self, k: usize) -> bool {
        k % self.count == self.index - 1
    }

    /// The points of a grid of `n` in this shard, in order.
    pub fn points(&self, n: usize) -> impl Iterator<Item = usize> + '_ {
        (self.index - 1..n).step_by(self.count)
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// A value as the `--set` literal it stands for; scalars and arrays of them only.
fn literal(v: &toml::Value) -> Result<String, String> {
    match v {
        toml::Value::Float(x) if !x.is_finite() => Err(format!("{x} is not a finite number")),
        toml::Value::Table(_) => Err("a table is not a value a --set key takes".into()),
        toml::Value::Datetime(_) => Err("a date is not a value a --set key takes".into()),
        toml::Value::Array(a) => {
            let parts: Result<Vec<String>, String> = a.iter().map(literal).collect();
            Ok(format!("[{}]", parts?.join(", ")))
        }
        other => Ok(other.to_string()),
    }
}

/// A dotted scenario key (or `faults`): letters, digits, `_`, `-`, dots between parts.
fn check_key(key: &str) -> Result<(), String> {
    let ok = !key.is_empty()
        && key.split('.').all(|p| {
            !p.is_empty()
                && p.chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        });
    if ok {
        Ok(())
    } else {
        Err(format!(
            "`{key}` is not a dotted scenario key (e.g. belt.stiffness_n_m)"
        ))
    }
}

impl Grid {
    /// Loads and expands a grid file; every error names the file and the key.
    pub fn load(file: &Path) -> Result<Grid, GridError> {
        let text = std::fs::read_to_string(file).map_err(|err| GridError::Io {
            file: file.to_path_buf(),
            err,
        })?;
        Self::parse(&text, file)
    }

    /// Parses grid text (`file` names it in errors).
    pub fn parse(text: &str, file: &Path) -> Result<Grid, GridError> {
        let err = |key: String, msg: String| GridError::Key {
            file: file.to_path_buf(),
            key,
            msg,
        };
        let de = toml::Deserializer::new(text);
        let spec: GridFile = serde_path_to_error::deserialize(de).map_err(|e| {
            let key = e.path().to_string();
            let inner = e.into_inner();
            err(
                if key == "." { "(file)".into() } else { key },
                inner.message().to_string(),
            )
        })?;
        if spec.axis.is_empty() {
            return Err(err(
                "axis".into(),
                "a grid needs at least one [[axis]] (key + values or range, or zip)".into(),
            ));
        }
        let mut axes = Vec::new();
        let mut seen = std::collections::BTreeSet::new();
        let mut points: usize = 1;
        for (i, a) in spec.axis.iter().enumerate() {
            let at = |k: &str| format!("axis[{i}].{k}");
            let axis = match (&a.key, &a.values, &a.range, &a.zip) {
                (Some(key), Some(values), None, None) => {
                    check_key(key).map_err(|m| err(at("key"), m))?;
                    if values.is_empty() {
                        return Err(err(at("values"), "an empty list".into()));
                    }
                    if key == "faults" {
                        if let Some(j) = values.iter().position(|v| !v.is_str()) {
                            return Err(err(
                                at(&format!("values[{j}]")),
                                "a faults axis lists fault scenario files (strings)".into(),
                            ));
                        }
                    }
                    let v: Result<Vec<Vec<String>>, GridError> = values
                        .iter()
                        .enumerate()
                        .map(|(j, v)| {
                            literal(v)
                                .map(|s| vec![s])
                                .map_err(|m| err(at(&format!("values[{j}]")), m))
                        })
                        .collect();
                    Axis {
                        keys: vec![key.clone()],
                        values: v?,
                    }
                }
                (Some(key), None, Some(r), None) => {
                    check_key(key).map_err(|m| err(at("key"), m))?;
                    if key == "faults" {
                        return Err(err(
                            at("range"),
                            "a faults axis lists fault scenario files: give `values`".into(),
                        ));
                    }
                    let ints = match (r.from, r.to) {
                        (Num::Int(a), Num::Int(b)) if !r.log && r.steps >= 2 => {
                            let span = b.checked_sub(a);
                            span.filter(|d| d % (r.steps as i64 - 1) == 0)
                                .map(|d| (a, d / (r.steps as i64 - 1)))
                        }
                        _ => None,
                    };
                    let r = RangeFloat {
                        from: r.from.f(),
                        to: r.to.f(),
                        steps: r.steps,
                        log: r.log,
                    };
                    if !(r.from.is_finite() && r.to.is_finite()) {
                        return Err(err(at("range"), "from and to must be finite".into()));
                    }
                    if r.steps < 2 || r.steps > MAX_POINTS {
                        return Err(err(
                            at("range.steps"),
                            format!(
                                "{} steps: at least 2 (both ends) and at most {MAX_POINTS}",
                                r.steps
                            ),
                        ));
                    }
                    if r.log && !(r.from > 0.0 && r.to > 0.0) {
                        return Err(err(
                            at("range.log"),
                            "a geometric range needs from and to above zero".into(),
                        ));
                    }
                    let n = (r.steps - 1) as f64;
                    let values = (0..r.steps)
                        .map(|j| {
                            if let Some((a, d)) = ints {
                                return vec![(a + d * j as i64).to_string()];
                            }
                            let x = if j == r.steps - 1 {
                                r.to
                            } else if r.log {
                                r.from * (r.to / r.from).powf(j as f64 / n)
                            } else {
                                r.from + (r.to - r.from) * j as f64 / n
                            };
                            vec![toml::Value::Float(x).to_string()]
                        })
                        .collect();
                    Axis {
                        keys: vec![key.clone()],
                        values,
                    }
                }
                (None, None, None, Some(zip)) => {
                    if zip.is_empty() {
                        return Err(err(at("zip"), "an empty table".into()));
                    }
                    let mut keys = Vec::new();
                    let mut cols: Vec<Vec<String>> = Vec::new();
                    for (k, v) in zip {
                        check_key(k).map_err(|m| err(at(&format!("zip.{k}")), m))?;
                        let toml::Value::Array(list) = v else {
                            return Err(err(
                                at(&format!("zip.{k}")),
                                "expected a list of values".into(),
                            ));
                        };
                        if list.is_empty() {
                            return Err(err(at(&format!("zip.{k}")), "an empty list".into()));
                        }
                        if k == "faults" {
                            if let Some(j) = list.iter().position(|v| !v.is_str()) {
                                return Err(err(
                                    at(&format!("zip.faults[{j}]")),
                                    "a faults axis lists fault scenario files (strings)".into(),
                                ));
                            }
                        }
                        if let Some(first) = cols.first() {
                            if first.len() != list.len() {
                                return Err(err(
                                    at(&format!("zip.{k}")),
                                    format!(
                                        "{} values where `{}` has {}: zipped lists must be of equal length",
                                        list.len(),
                                        keys[0],
                                        first.len()
                                    ),
                                ));
                            }
                        }
                        let c: Result<Vec<String>, GridError> = list
                            .iter()
                            .enumerate()
                            .map(|(j, v)| {
                                literal(v).map_err(|m| err(at(&format!("zip.{k}[{j}]")), m))
                            })
                            .collect();
                        keys.push(k.clone());
                        cols.push(c?);
                    }
                    let n = cols[0].len();
                    Axis {
                        keys,
                        values: (0..n)
                            .map(|j| cols.iter().map(|c| c[j].clone()).collect())
                            .collect(),
                    }
                }
                _ => {
                    return Err(err(
                        format!("axis[{i}]"),
                        "give either key with values, key with range, or zip".into(),
                    ))
                }
            };
            for k in &axis.keys {
                if !seen.insert(k.clone()) {
                    return Err(err(at("key"), format!("`{k}` is on more than one axis")));
                }
            }
            points = points
                .checked_mul(axis.values.len())
                .filter(|&p| p <= MAX_POINTS)
                .ok_or_else(|| {
                    err(
                        at(""),
                        format!("the grid would hold more than {MAX_POINTS} points"),
                    )
                })?;
            axes.push(axis);
        }
        Ok(Grid { axes })
    }

    /// Points in the grid.
    pub fn len(&self) -> usize {
        self.axes.iter().map(|a| a.values.len()).product()
    }

    /// Never: a grid has at least one axis with one value.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// All keys, in axis order.
    pub fn keys(&self) -> Vec<String> {
        self.axes.iter().flat_map(|a| a.keys.clone()).collect()
    }

    /// The (key, literal) pairs of point `k` (row-major: the first axis varies slowest).
    pub fn point(&self, mut k: usize) -> Vec<(String, String)> {
        let mut pos = vec![0; self.axes.len()];
        for (i, a) in self.axes.iter().enumerate().rev() {
            pos[i] = k % a.values.len();
            k /= a.values.len();
        }
        self.axes
            .iter()
            .zip(pos)
            .flat_map(|(a, p)| a.keys.iter().cloned().zip(a.values[p].iter().cloned()))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(text: &str) -> Result<Grid, GridError> {
        Grid::parse(text, Path::new("g.toml"))
    }

    #[test]
    fn axes_cross_zip_and_range_as_documented() {
        let g = grid(
            r#"
            [[axis]]
            key = "ecu.tuning"
            values = ["stiff", "active-damping"]
            [[axis]]
            key = "ecu.loop_delay_s"
            range = { from = 0.001, to = 0.003, steps = 3 }
            [[axis]]
            zip = { "belt.stiffness_n_m" = [1.0, 2.0], "belt.damping_n_s_m" = [3, 4] }
            "#,
        )
        .unwrap();
        assert_eq!(g.len(), 12);
        assert_eq!(
            g.point(0),
            vec![
                ("ecu.tuning".into(), "\"stiff\"".into()),
                ("ecu.loop_delay_s".into(), "0.001".into()),
                ("belt.damping_n_s_m".into(), "3".into()),
                ("belt.stiffness_n_m".into(), "1.0".into()),
            ]
        );
        // The last axis varies fastest; the range's ends are exact.
        assert_eq!(g.point(1)[3].1, "2.0");
        assert_eq!(g.point(11)[1].1, "0.003");
        assert_eq!(g.point(6)[0].1, "\"active-damping\"");
        let log = grid(
            "[[axis]]\nkey = \"a.b\"\nrange = { from = 1, to = 100, steps = 3, log = true }\n",
        )
        .unwrap();
        assert_eq!(log.point(1)[0].1, "10.0");
        // Integer ends with whole steps give integers (a seed, a count); otherwise floats.
        let int = grid("[[axis]]\nkey = \"a\"\nrange = { from = 1, to = 7, steps = 4 }\n").unwrap();
        assert_eq!(int.point(3)[0].1, "7");
        assert_eq!(int.point(1)[0].1, "3");
        let frac =
            grid("[[axis]]\nkey = \"a\"\nrange = { from = 1, to = 2, steps = 3 }\n").unwrap();
        assert_eq!(frac.point(1)[0].1, "1.5");
    }

    #[test]
    fn shards_partition_any_grid() {
        for n in [1, 7, 24, 25] {
            for count in 1..=5 {
                let mut seen = vec![0; n];
                for index in 1..=count {
                    let s = Shard { index, count };
                    for k in s.points(n) {
                        assert!(s.holds(k));
                        seen[k] += 1;
                    }
                }
                assert!(seen.iter().all(|&c| c == 1), "{n} {count}");
            }
        }
        assert!(Shard::parse("0/3").is_err());
        assert!(Shard::parse("4/3").is_err());
        assert!(Shard::parse("x").is_err());
        assert_eq!(Shard::parse("2/3").unwrap(), Shard { index: 2, count: 3 });
    }

    #[test]
    fn bad_grids_name_the_key() {
        let cases = [
            ("", "axis"),
            ("[[axis]]\nkey = \"a\"\nvalues = []\n", "axis[0].values"),
            ("[[axis]]\nkey = \"a\"\nvalue = [1]\n", "axis[0]"),
            ("[[axis]]\nkey = \"a\"\nrange = { from = 1, to = 2, steps = 1 }\n", "axis[0].range.steps"),
            ("[[axis]]\nkey = \"a\"\nrange = { from = 1, to = 2, step = 1 }\n", "axis[0].range"),
            ("[[axis]]\nkey = \"a\"\nrange = { from = 0, to = 2, steps = 3, log = true }\n", "axis[0].range.log"),
            ("[[axis]]\nkey = \"a\"\nrange = { from = 1, to = \"x\", steps = 3 }\n", "axis[0].range.to"),
            ("[[axis]]\nzip = { a = [1, 2], b = [1] }\n", "axis[0].zip.b"),
            ("[[axis]]\nzip = { a = 1 }\n", "axis[0].zip.a"),
            ("[[axis]]\nkey = \"a b\"\nvalues = [1]\n", "axis[0].key"),
            ("[[axis]]\nkey = \"a\"\nvalues = [{ x = 1 }]\n", "axis[0].values[0]"),
            ("[[axis]]\nkey = \"a\"\nvalues = [1]\n[[axis]]\nkey = \"a\"\nvalues = [2]\n", "axis[1].key"),
            ("[[axis]]\nkey = \"a\"\nvalues = [1]\nrange = { from = 1, to = 2, steps = 2 }\n", "axis[0]"),
            ("[[axis]]\nkey = \"a\"\nrange = { from = 1, to = 2, steps = 4000 }\n[[axis]]\nkey = \"b\"\nrange = { from = 1, to = 2, steps = 4000 }\n", "axis[1]"),
            ("axis = 3\n", "axis"),
            ("[[axis]]\nkey = \"faults\"\nvalues = [1]\n", "axis[0].values[0]"),
            ("[[axis]]\nkey = \"faults\"\nrange = { from = 1, to = 2, steps = 2 }\n", "axis[0].range"),
            ("[[axis]]\nzip = { faults = [1, 2], a = [1, 2] }\n", "axis[0].zip.faults[0]"),
        ];
        for (text, key) in cases {
            match grid(text) {
                Err(GridError::Key { key: k, file, .. }) => {
                    assert_eq!(file, Path::new("g.toml"));
                    assert!(k.starts_with(key), "{text:?}: {k} (want {key})");
                }
                other => panic!("{text:?}: {other:?}"),
            }
        }
    }
}
