//! Scenario configuration: the TOML file a user edits, its `include`s and `--set` overrides.
//!
//! A scenario file describes the plant (BSG, belt, friction, inverter, engine), the ECU (cycle,
//! loop delay, tuning) and the run (duration, integrator substep). Loading goes in four steps,
//! each of which reports errors naming the file and the dotted key:
//! 1. parse the file as TOML (syntax errors carry line and column);
//! 2. resolve `include = "other.toml"` or a list of files (relative to the including file;
//!    merged in order, the including file's keys win, tables merge key by key except a role's
//!    binding and a message's E2E or SecOC table, replaced whole);
//! 3. apply `--set key=value` overrides (`value` is read as a TOML literal, else as a string);
//! 4. deserialize into typed structs (unknown keys and wrong types are errors) and validate
//!    ranges (no negative inertia, substep fast enough, ...).
//!
//! Every key is documented in `config/README.md`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// A configuration error, always naming the file and, where there is one, the dotted key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{file}: cannot read: {err}")]
    Io {
        /// The file.
        file: PathBuf,
        /// The OS error.
        err: std::io::Error,
    },
    /// The file is not valid TOML.
    #[error("{file}: TOML syntax error: {message}")]
    Syntax {
        /// The file.
        file: PathBuf,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A key is unknown, missing, of the wrong type or out of range.
    #[error("{file}: key `{key}`: {message}")]
    Key {
        /// The file (the top-level scenario file for merged keys).
        file: PathBuf,
        /// Dotted key name.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// A `--set` argument is not of the form `key=value`.
    #[error("--set `{0}`: expected key=value with a dotted key, e.g. ecu.cycle_s=0.002")]
    BadOverride(String),
}

/// The scenario's DBC could not be loaded: the file itself, or its `[bus.e2e]` configuration.
#[derive(Debug, thiserror::Error)]
pub enum DbcLoadError {
    /// A DBC file.
    #[error(transparent)]
    Dbc(#[from] crate::dbc::DbcError),
    /// `[bus.e2e]` or `bus.dbc`.
    #[error(transparent)]
    Config(#[from] ConfigError),
}

/// The whole scenario.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// The file it was loaded from (set by [`Scenario::load`]).
    #[serde(skip)]
    pub source: PathBuf,
    /// Path of another scenario file this one builds on (resolved at load time).
    #[serde(default, skip_serializing)]
    pub include: Option<String>,
    /// Run description.
    pub scenario: RunConfig,
    /// Offline integrator settings.
    pub sim: SimConfig,
    /// BSG rotor and pulley.
    pub bsg: BsgConfig,
    /// Belt between BSG and crank pulleys.
    pub belt: BeltConfig,
    /// Stribeck friction at the BSG.
    pub friction: FrictionConfig,
    /// The 48 V inverter.
    pub inverter: InverterConfig,
    /// The engine.
    pub engine: EngineConfig,
    /// The ECU under test.
    pub ecu: EcuConfig,
    /// How plant and ECU exchange data (frames over a DBC, or directly).
    #[serde(default)]
    pub bus: BusConfig,
    /// Real-time settings of the `plant` and `ecu` processes.
    #[serde(default)]
    pub rt: crate::rt::RtSettings,
    /// Safety limits of the inverter state machine and the ECU's plausibility checks.
    #[serde(default)]
    pub safety: crate::node::safety::SafetyConfig,
    /// The car behind the crank (launch and drive-cycle scenarios).
    #[serde(default)]
    pub vehicle: Option<crate::plant::vehicle::VehicleConfig>,
    /// The output envelope of the ECU (every bus).
    #[serde(default)]
    pub envelope: crate::node::arming::EnvelopeConfig,
    /// The preconditions of arming (physical interfaces).
    #[serde(default)]
    pub arming: crate::node::arming::ArmingConfig,
}

pub use bus::*;
pub use tables::*;

pub mod bounds;
mod bus;
mod tables;
mod validate;

impl Scenario {
    /// Loads a scenario file, resolving includes and applying `--set` overrides.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Scenario, ConfigError> {
        let mut table = load_table(path, 0)?;
        for ov in overrides {
            apply_override(&mut table, ov)?;
        }
        let mut s = Self::from_table(path, table)?;
        s.source = path.to_path_buf();
        Ok(s)
    }

    /// Loads the scenario's DBC file(s), merged into one network, with `[bus.e2e]` applied.
    pub fn load_dbc(&self) -> Result<crate::dbc::Database, DbcLoadError> {
        let mut files = self.bus.dbc.0.iter();
        let first = files.next().ok_or_else(|| ConfigError::Key {
            file: self.source.clone(),
            key: "bus.dbc".into(),
            message: "no DBC file".into(),
        })?;
        // A file that cannot be read is a wrong path in the scenario: named with its key.
        let load = |f: &std::path::Path| {
            crate::dbc::Database::load_for_scenario(f).map_err(|e| match e {
                crate::dbc::DbcError::Io { .. } => DbcLoadError::Config(ConfigError::Key {
                    file: self.source.clone(),
                    key: "bus.dbc".into(),
                    message: format!("{e} (paths are relative to the file that sets them)"),
                }),
                e => DbcLoadError::Dbc(e),
            })
        };
        let mut db = load(first)?;
        for f in files {
            db.merge(load(f)?)?;
        }
        db.apply_e2e(&self.bus.e2e)
            .map_err(|(key, message)| ConfigError::Key {
                file: self.source.clone(),
                key,
                message,
            })?;
        if let Some(e) = db.take_unresolved_e2e() {
            return Err(DbcLoadError::Dbc(e));
        }
        db.apply_secoc(&self.bus.secoc)
            .map_err(|(key, message)| ConfigError::Key {
                file: self.source.clone(),
                key,
                message,
            })?;
        Ok(db)
    }

    /// Deserializes and validates an already merged table (`file` is used in messages).
    pub fn from_table(file: &Path, table: toml::Table) -> Result<Scenario, ConfigError> {
        let scenario: Scenario = serde_path_to_error::deserialize(toml::Value::Table(table))
            .map_err(|e| ConfigError::Key {
                file: file.to_path_buf(),
                key: e.path().to_string(),
                message: e.inner().message().to_string(),
            })?;
        // Every number against its bound, defaults included, before the relations between keys.
        let merged = toml::Value::try_from(&scenario).map_err(|e| ConfigError::Key {
            file: file.to_path_buf(),
            key: String::new(),
            message: format!("cannot be checked: {e}"),
        })?;
        bounds::check(&merged).map_err(|(key, message)| ConfigError::Key {
            file: file.to_path_buf(),
            key,
            message,
        })?;
        scenario
            .validate()
            .map_err(|(key, message)| ConfigError::Key {
                file: file.to_path_buf(),
                key: key.to_string(),
                message,
            })?;
        Ok(scenario)
    }

    /// Rows of trace.csv the run will write (and hold in memory offline).
    pub fn trace_rows(&self) -> f64 {
        (self.scenario.duration_s / self.sim.trace_period_s).ceil()
    }

    /// Refuses, before anything runs, a run whose trace would be larger than [`MAX_TRACE_ROWS`]
    /// rows, unless the user said to go on.
    pub fn check_output(&self, allow_large: bool) -> Result<(), ConfigError> {
        let rows = self.trace_rows();
        if rows > MAX_TRACE_ROWS && !allow_large {
            return Err(ConfigError::Key {
                file: self.source.clone(),
                key: "sim.trace_period_s".into(),
                message: format!(
                    "scenario.duration_s / sim.trace_period_s = {} trace rows (about {} MB of trace.csv, as much again in memory): more than the {} a run writes without being told; raise sim.trace_period_s or pass --allow-large-output",
                    rows,
                    (rows * TRACE_ROW_BYTES / 1e6).round(),
                    MAX_TRACE_ROWS
                ),
            });
        }
        Ok(())
    }

    /// What in `[envelope]` cannot do what its name suggests: a torque limit above the
    /// inverter's (it never acts: the ECU keeps to `inverter.max_torque_nm` already), an
    /// overspeed cut below the start's own crank speed at the BSG (the torque then cycles on and
    /// off at the limit).
    pub fn envelope_warnings(&self) -> Vec<String> {
        let e = &self.envelope;
        let mut w = Vec::new();
        if let Some(m) = e.max_torque_nm.filter(|&m| m > self.inverter.max_torque_nm) {
            w.push(format!(
                "envelope.max_torque_nm = {m} N m is above inverter.max_torque_nm = {} N m: it \
                 never acts (the ECU already keeps to the inverter's)",
                self.inverter.max_torque_nm
            ));
        }
        let start_rpm = self.ecu.start.crank_speed_rpm * self.ratio();
        if let Some(n) = e.max_bsg_speed_rpm.filter(|&n| n < start_rpm) {
            w.push(format!(
                "envelope.max_bsg_speed_rpm = {n} rpm is below the start's own BSG speed \
                 ({start_rpm:.0} rpm: ecu.start.crank_speed_rpm x the belt ratio): the overspeed \
                 cut stops the start and the torque cycles on and off at the limit"
            ));
        }
        w
    }

    /// Belt ratio i = r_ICE / r_BSG.
    pub fn ratio(&self) -> f64 {
        self.engine.pulley_radius_m / self.bsg.pulley_radius_m
    }

    /// The plant's parameters.
    pub fn plant_params(&self) -> PlantParams {
        PlantParams {
            bsg: self.bsg.clone(),
            belt: self.belt.clone(),
            friction: self.friction.clone(),
            inverter: self.inverter.clone(),
            engine: self.engine.clone(),
            vehicle: self.vehicle.clone(),
            substep_hz: self.sim.substep_hz,
            integrator: self.sim.integrator,
        }
    }

    /// What the role checks need: M_max and the belt ratio.
    pub fn role_context(&self) -> crate::node::roles::RoleContext {
        crate::node::roles::RoleContext {
            max_torque_nm: self.inverter.max_torque_nm,
            ratio: self.ratio(),
            speed_limit_rpm: self
                .envelope
                .max_bsg_speed_rpm
                .unwrap_or(self.safety.ecu_max_speed_rpm),
        }
    }

    /// Resolves `[bus.roles]` against a loaded DBC.
    pub fn resolve_roles(
        &self,
        db: &crate::dbc::Database,
    ) -> Result<crate::node::Resolved, crate::node::RoleError> {
        crate::node::Resolved::new(db, &self.bus.roles, self.role_context()).map_err(|mut e| {
            e.config = format!("{}: ", self.source.display());
            e
        })
    }

    /// The plant node's parameters.
    pub fn plant_node_params(&self) -> crate::node::plant::PlantNodeParams {
        crate::node::plant::PlantNodeParams {
            plant: self.plant_params(),
            period_s: self.bus.plant_cycle_s,
            trace_period_s: self.sim.trace_period_s,
            safety: self.safety,
            monitor: self.bus.monitor,
        }
    }

    /// The ECU node's parameters.
    pub fn ecu_node_params(&self) -> crate::node::ecu::EcuNodeParams {
        crate::node::ecu::EcuNodeParams {
            ecu: self.ecu_params(),
            safety: self.safety,
            monitor: self.bus.monitor,
            arming: crate::node::arming::ArmingMode::NotRequired,
            arming_cfg: self.arming,
            envelope: self.envelope,
        }
    }

    /// The ECU's parameters: its table and the plant it designs from (today the plant's own
    /// parameters).
    pub fn ecu_params(&self) -> EcuParams {
        let a = &self.ecu.assumed;
        let r_ice = self.engine.pulley_radius_m;
        let truth = crate::plant::belt::TwoMass::new(&self.plant_params());
        let model = crate::plant::belt::TwoMass {
            j_bsg_kg_m2: a.bsg_inertia_kg_m2.unwrap_or(truth.j_bsg_kg_m2),
            j_ice_kg_m2: a.engine_inertia_kg_m2.unwrap_or(truth.j_ice_kg_m2),
            ratio: a.ratio.unwrap_or(truth.ratio),
            k_t_nm_rad: a
                .belt_stiffness_n_m
                .map_or(truth.k_t_nm_rad, |k| k * r_ice * r_ice),
            d_t_nms_rad: a
                .belt_damping_n_s_m
                .map_or(truth.d_t_nms_rad, |d| d * r_ice * r_ice),
        };
        EcuParams {
            ecu: self.ecu.clone(),
            model,
            torque_time_constant_s: a
                .torque_time_constant_s
                .unwrap_or(self.inverter.torque_time_constant_s),
            dead_time_s: a.dead_time_s.unwrap_or(self.inverter.dead_time_s),
            speed_filter_s: a.speed_filter_s.unwrap_or(self.inverter.speed_filter_s),
            bsg_coulomb_nm: a.bsg_coulomb_nm.unwrap_or(self.friction.coulomb_nm),
            max_torque_nm: self.inverter.max_torque_nm,
            max_power_w: self.inverter.max_power_w,
            speed_report_period_s: self.inverter.speed_report_period_s,
            full_load: self.engine.full_load.clone(),
            vehicle: self.vehicle.is_some(),
        }
    }
}

const MAX_INCLUDE_DEPTH: usize = 8;

/// Trace rows a run writes without `--allow-large-output` (about 280 MB of CSV).
pub const MAX_TRACE_ROWS: f64 = 1e6;

/// About this many bytes per trace.csv row.
const TRACE_ROW_BYTES: f64 = 280.0;

/// Reads a TOML file and resolves its `include` chain into one table.
pub fn load_table(path: &Path, depth: usize) -> Result<toml::Table, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|err| ConfigError::Io {
        file: path.to_path_buf(),
        err,
    })?;
    let mut table: toml::Table =
        text.parse()
            .map_err(|e: toml::de::Error| ConfigError::Syntax {
                file: path.to_path_buf(),
                message: e.to_string(),
            })?;
    resolve_paths(&mut table, path);
    let Some(inc) = table.remove("include") else {
        return Ok(table);
    };
    let key_err = |message: String| ConfigError::Key {
        file: path.to_path_buf(),
        key: "include".into(),
        message,
    };
    // One file or a list, merged in order (a later file's keys win), then this file's keys.
    let list: Vec<&str> = match &inc {
        toml::Value::String(p) => vec![p.as_str()],
        toml::Value::Array(a) if !a.is_empty() => a
            .iter()
            .map(|v| v.as_str())
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| key_err("must be a path or a list of paths (strings)".into()))?,
        _ => {
            return Err(key_err(
                "must be a path or a list of paths (strings)".into(),
            ))
        }
    };
    if depth >= MAX_INCLUDE_DEPTH {
        return Err(key_err(format!(
            "includes nested deeper than {MAX_INCLUDE_DEPTH} (a cycle?)"
        )));
    }
    let mut base = toml::Table::new();
    for inc in list {
        let inc_path = path.parent().unwrap_or(Path::new(".")).join(inc);
        let included = load_table(&inc_path, depth + 1).map_err(|e| match e {
            // The file this one names is not there: said by the file that names it.
            ConfigError::Io { file, err } if file == inc_path => {
                key_err(format!("{}: cannot read: {err}", file.display()))
            }
            e => e,
        })?;
        merge(&mut base, included);
    }
    merge(&mut base, table);
    Ok(base)
}

/// Makes the relative paths a file sets (`bus.dbc`) relative to that file's directory, so an
/// included file's DBC is found from wherever it is included. (A `--set bus.dbc=...` path is
/// relative to the working directory.)
fn resolve_paths(table: &mut toml::Table, file: &Path) {
    let dir = file.parent().unwrap_or(Path::new("."));
    let Some(toml::Value::Table(bus)) = table.get_mut("bus") else {
        return;
    };
    let fix = |v: &mut toml::Value| {
        if let toml::Value::String(p) = v {
            if Path::new(p.as_str()).is_relative() {
                *p = dir.join(p.as_str()).to_string_lossy().into_owned();
            }
        }
    };
    match bus.get_mut("dbc") {
        Some(toml::Value::Array(a)) => a.iter_mut().for_each(fix),
        Some(v) => fix(v),
        None => {}
    }
    if let Some(toml::Value::Table(sec)) = bus.get_mut("secoc") {
        for (_, m) in sec.iter_mut() {
            if let Some(k) = m.get_mut("key_file") {
                fix(k);
            }
        }
    }
}

/// Merges `top` into `base`, key by key; tables merge recursively, other values replace.
fn merge(base: &mut toml::Table, top: toml::Table) {
    merge_at(base, top, 0, false);
}

/// Merges `top` into `base` key by key, except the tables that are one thing each: a role's
/// binding (`bus.roles.<role>`), a message's E2E (`bus.e2e.<message>`) and authentication
/// (`bus.secoc.<message>`), which a later file replaces whole. Merged, a vendor file rebinding
/// `inverter_state` would keep the included file's codes beside its own, and an E2E table
/// switched to another scheme would keep the old scheme's keys. (`depth` and `in_bus_map`
/// track where `top` sits: depth 2 under `bus.roles`, `bus.e2e` or `bus.secoc`.)
fn merge_at(base: &mut toml::Table, top: toml::Table, depth: usize, in_bus_map: bool) {
    for (k, v) in top {
        let whole = depth == 2 && in_bus_map;
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(t)) if !whole => {
                let map = match depth {
                    0 => k == "bus",
                    1 => in_bus_map && matches!(k.as_str(), "roles" | "e2e" | "secoc"),
                    _ => false,
                };
                merge_at(b, t, depth + 1, map);
            }
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// Applies one `key=value` override. The value is read as a TOML literal (`0.002`, `true`,
/// `"stiff"`), and as a bare string if it is not one (`stiff`).
pub fn apply_override(table: &mut toml::Table, ov: &str) -> Result<(), ConfigError> {
    let (key, raw) = ov
        .split_once('=')
        .ok_or_else(|| ConfigError::BadOverride(ov.to_string()))?;
    let key = key.trim();
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(ConfigError::BadOverride(ov.to_string()));
    }
    let value = match format!("v = {raw}").parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").unwrap_or(toml::Value::String(raw.into())),
        Err(_) => toml::Value::String(raw.trim().to_string()),
    };
    let mut cur = table;
    for p in &parts[..parts.len() - 1] {
        let entry = cur
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = match entry {
            toml::Value::Table(t) => t,
            _ => {
                return Err(ConfigError::Key {
                    file: PathBuf::from("--set"),
                    key: key.to_string(),
                    message: format!("`{p}` is a value, not a table"),
                })
            }
        };
    }
    cur.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_later_file_replaces_a_binding_or_an_e2e_table_whole_and_merges_the_rest() {
        let t = |s: &str| s.parse::<toml::Table>().unwrap();
        let mut base = t(r#"
            [ecu]
            cycle_s = 0.001
            tuning = "stiff"
            [bus.roles.inverter_state]
            signal = "A.State"
            map = { 6 = "ready", 8 = "torque-control", 14 = "fault" }
            [bus.e2e.A]
            scheme = "xor"
            counter = "Cnt"
            checksum = "Chks"
            [bus.e2e.B]
            scheme = "counter"
            counter = "Cnt"
            [bus.monitor]
            sync_frames = 3
        "#);
        merge(
            &mut base,
            t(r#"
            [ecu]
            cycle_s = 0.01
            [bus.roles.inverter_state]
            signal = "B.State"
            map = { 0 = "init", 3 = "ready" }
            [bus.e2e.A]
            scheme = "none"
            [bus.monitor]
            max_delta_counter = 2
        "#),
        );
        // Key by key: ecu and bus.monitor keep what the later file does not set.
        assert_eq!(base["ecu"]["tuning"].as_str(), Some("stiff"));
        assert_eq!(base["ecu"]["cycle_s"].as_float(), Some(0.01));
        assert_eq!(base["bus"]["monitor"]["sync_frames"].as_integer(), Some(3));
        assert_eq!(
            base["bus"]["monitor"]["max_delta_counter"].as_integer(),
            Some(2)
        );
        // Whole: the binding's old codes and the old scheme's keys are gone.
        let map = base["bus"]["roles"]["inverter_state"]["map"]
            .as_table()
            .unwrap();
        assert_eq!(map.keys().collect::<Vec<_>>(), ["0", "3"]);
        assert_eq!(base["bus"]["e2e"]["A"].as_table().unwrap().len(), 1);
        // A table the later file does not name stays.
        assert_eq!(base["bus"]["e2e"]["B"]["scheme"].as_str(), Some("counter"));
    }

    #[test]
    fn override_parses_literals_and_bare_strings() {
        let mut t = toml::Table::new();
        apply_override(&mut t, "ecu.cycle_s=0.002").unwrap();
        apply_override(&mut t, "ecu.tuning=stiff").unwrap();
        apply_override(&mut t, "a.b.c=true").unwrap();
        assert_eq!(t["ecu"]["cycle_s"].as_float(), Some(0.002));
        assert_eq!(t["ecu"]["tuning"].as_str(), Some("stiff"));
        assert_eq!(t["a"]["b"]["c"].as_bool(), Some(true));
        assert!(matches!(
            apply_override(&mut t, "nokey"),
            Err(ConfigError::BadOverride(_))
        ));
        assert!(apply_override(&mut t, "ecu.cycle_s.x=1").is_err());
    }

    #[test]
    fn merge_is_key_by_key() {
        let mut base: toml::Table = "[a]\nx = 1\ny = 2\n".parse().unwrap();
        let top: toml::Table = "[a]\ny = 3\n[b]\nz = 4\n".parse().unwrap();
        merge(&mut base, top);
        assert_eq!(base["a"]["x"].as_integer(), Some(1));
        assert_eq!(base["a"]["y"].as_integer(), Some(3));
        assert_eq!(base["b"]["z"].as_integer(), Some(4));
    }
}
