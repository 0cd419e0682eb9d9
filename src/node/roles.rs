//! The one role table: every value the nodes exchange, who sends it, what the bench needs of it,
//! and its binding to a `Message.Signal` of the DBC by configuration (`[bus.roles]`).
//!
//! From [`ROLES`] follow the config's keys (unknown role names are errors), the resolution
//! against the DBC with its checks, and each node's transmit set (the messages that hold the
//! roles it sends). Nothing here names a DBC's messages: the bindings are data
//! (`config/roles-bsg_p0.toml` for the bench DBC, a vendor's file for a real inverter).
//!
//! A binding is `"Message.Signal"`, `"absent"` (for a role the bench can do without), or a table:
//!
//! | key | meaning |
//! |---|---|
//! | `signal` | `Message.Signal` |
//! | `scale`, `offset` | bench value = scale × DBC value + offset (a negative scale flips the sign) |
//! | `side` | speeds: `machine` (default: rpm at the BSG) or `crank` (the DBC's rpm are referred to the crank) |
//! | `map` | codes: for a role the ECU sends, bench name → DBC code (`{ off = 0, standby = 1, torque = 2, fault-reset = 3 }`); for one it receives, DBC code → bench name (`{ 0 = "init", 5 = "fault" }`); an unmapped received code is invalid |
//! | `absent` | `true`: the DBC has no such signal |

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::safety::{InverterState, OpMode};
use crate::dbc::{Database, E2eRole, Mux};
use crate::ecu::Command;
use crate::plant::engine::EngineState;

/// Who transmits a role's message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Sender {
    /// The ECU (to the inverter or the engine).
    Ecu,
    /// The plant (as the inverter, the engine, the car).
    Plant,
    /// A tester (event messages; received by the ECU).
    Tester,
}

impl Sender {
    /// Name in messages.
    pub fn name(self) -> &'static str {
        match self {
            Sender::Ecu => "ECU",
            Sender::Plant => "plant",
            Sender::Tester => "tester",
        }
    }
}

/// Every role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum RoleId {
    /// ECU → inverter: torque request, N m at the BSG.
    TorqueRequest,
    /// ECU → inverter: operating mode (codes).
    InverterMode,
    /// ECU → inverter: enable 0/1.
    InverterEnable,
    /// ECU → inverter: speed limit, rpm at the BSG.
    SpeedLimit,
    /// Inverter → ECU: BSG speed, rpm at the BSG.
    BsgSpeed,
    /// Inverter → ECU: actual torque, N m.
    BsgTorque,
    /// Inverter → ECU: state (codes).
    InverterState,
    /// Inverter → ECU: fault flag/bits (non-zero: a fault).
    InverterFaults,
    /// Inverter → ECU: available torque magnitude, N m.
    TorqueAvailable,
    /// Inverter → ECU: DC-link voltage, V.
    DcVoltage,
    /// Inverter → ECU: DC-link current, A.
    DcCurrent,
    /// ECU → engine: fuel enable 0/1.
    FuelEnable,
    /// ECU → engine: ignition enable 0/1.
    IgnitionEnable,
    /// Engine → ECU: crank speed, rpm.
    CrankSpeed,
    /// Engine → ECU: state (codes).
    EngineState,
    /// Engine → ECU: mean brake torque, N m.
    EngineTorque,
    /// ECU → engine: brake torque demand, N m.
    EngineTorqueRequest,
    /// Car → ECU: speed, km/h.
    VehicleSpeed,
    /// Car → ECU: gear (0 neutral).
    Gear,
    /// Car → ECU: clutch (0 open, 1 slipping, 2 locked).
    ClutchState,
    /// Car → ECU: battery state of charge, %.
    BatterySoc,
    /// Car → ECU: battery voltage, V.
    BatteryVoltage,
    /// Driver → ECU: accelerator pedal, %.
    AccelPedal,
    /// Driver → ECU: brake pedal 0/1.
    BrakePedal,
    /// Tester → ECU: command (codes: start-engine, re-arm, stop); an event message.
    BenchCommand,
}

/// Number of roles.
pub const ROLE_COUNT: usize = 25;

/// The range a role's signal must carry, in bench units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Span {
    /// No requirement.
    Any,
    /// This range.
    Fixed(f64, f64),
    /// ±M_max.
    Torque,
    /// 0..M_max.
    TorquePositive,
    /// ±7000 rpm at the crank, referred to the BSG.
    BsgSpeed,
    /// 0..7000 rpm.
    CrankSpeed,
    /// The speed limit the ECU sends (one value).
    SpeedLimit,
}

/// Named codes a role carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Codes {
    /// A plain number.
    None,
    /// [`OpMode`] names.
    OpMode,
    /// [`InverterState`] names.
    InverterState,
    /// [`EngineState`] names.
    EngineState,
    /// [`Command`] names.
    Command,
}

impl Codes {
    /// (name, bench code) of each code.
    pub fn names(self) -> &'static [(&'static str, u8)] {
        match self {
            Codes::None => &[],
            Codes::OpMode => &[
                ("off", 0),
                ("standby", 1),
                ("torque", 2),
                ("fault-reset", 3),
            ],
            Codes::InverterState => &[
                ("init", 0),
                ("disabled", 1),
                ("ready", 2),
                ("torque-control", 3),
                ("fault", 4),
            ],
            Codes::EngineState => &[("stopped", 0), ("cranking", 1), ("running", 2)],
            Codes::Command => &[("start-engine", 1), ("re-arm", 2), ("stop", 3)],
        }
    }
}

/// One row of the role table.
#[derive(Debug, Clone, Copy)]
pub struct RoleSpec {
    /// Which role.
    pub id: RoleId,
    /// Its key in `[bus.roles]`.
    pub name: &'static str,
    /// Who sends it.
    pub sender: Sender,
    /// What the signal must carry.
    pub span: Span,
    /// Named codes.
    pub codes: Codes,
    /// The bench can do without it (`"absent"` allowed).
    pub optional: bool,
    /// Its message is sent on a cycle (so it has a timeout).
    pub cyclic: bool,
    /// Bench unit, for messages.
    pub unit: &'static str,
}

const fn role(
    id: RoleId,
    name: &'static str,
    sender: Sender,
    span: Span,
    codes: Codes,
    optional: bool,
    unit: &'static str,
) -> RoleSpec {
    RoleSpec {
        id,
        name,
        sender,
        span,
        codes,
        optional,
        cyclic: !matches!(sender, Sender::Tester),
        unit,
    }
}

use Codes as C;
use RoleId as R;
use Sender as S;
use Span as P;

/// The table, in [`RoleId`] order.
pub const ROLES: [RoleSpec; ROLE_COUNT] = [
    role(
        R::TorqueRequest,
        "torque_request",
        S::Ecu,
        P::Torque,
        C::None,
        false,
        "N m",
    ),
    role(
        R::InverterMode,
        "inverter_mode",
        S::Ecu,
        P::Any,
        C::OpMode,
        false,
        "",
    ),
    role(
        R::InverterEnable,
        "inverter_enable",
        S::Ecu,
        P::Fixed(0.0, 1.0),
        C::None,
        true,
        "",
    ),
    role(
        R::SpeedLimit,
        "speed_limit",
        S::Ecu,
        P::SpeedLimit,
        C::None,
        true,
        "rpm",
    ),
    role(
        R::BsgSpeed,
        "bsg_speed",
        S::Plant,
        P::BsgSpeed,
        C::None,
        false,
        "rpm",
    ),
    role(
        R::BsgTorque,
        "bsg_torque",
        S::Plant,
        P::Torque,
        C::None,
        true,
        "N m",
    ),
    role(
        R::InverterState,
        "inverter_state",
        S::Plant,
        P::Any,
        C::InverterState,
        false,
        "",
    ),
    role(
        R::InverterFaults,
        "inverter_faults",
        S::Plant,
        P::Any,
        C::None,
        true,
        "",
    ),
    role(
        R::TorqueAvailable,
        "torque_available",
        S::Plant,
        P::TorquePositive,
        C::None,
        true,
        "N m",
    ),
    role(
        R::DcVoltage,
        "dc_voltage",
        S::Plant,
        P::Fixed(0.0, 60.0),
        C::None,
        true,
        "V",
    ),
    role(
        R::DcCurrent,
        "dc_current",
        S::Plant,
        P::Any,
        C::None,
        true,
        "A",
    ),
    role(
        R::FuelEnable,
        "fuel_enable",
        S::Ecu,
        P::Fixed(0.0, 1.0),
        C::None,
        true,
        "",
    ),
    role(
        R::IgnitionEnable,
        "ignition_enable",
        S::Ecu,
        P::Fixed(0.0, 1.0),
        C::None,
        true,
        "",
    ),
    role(
        R::CrankSpeed,
        "crank_speed",
        S::Plant,
        P::CrankSpeed,
        C::None,
        false,
        "rpm",
    ),
    role(
        R::EngineState,
        "engine_state",
        S::Plant,
        P::Any,
        C::EngineState,
        false,
        "",
    ),
    role(
        R::EngineTorque,
        "engine_torque",
        S::Plant,
        P::Any,
        C::None,
        true,
        "N m",
    ),
    role(
        R::EngineTorqueRequest,
        "engine_torque_request",
        S::Ecu,
        P::Fixed(0.0, 200.0),
        C::None,
        true,
        "N m",
    ),
    role(
        R::VehicleSpeed,
        "vehicle_speed",
        S::Plant,
        P::Fixed(0.0, 200.0),
        C::None,
        true,
        "km/h",
    ),
    role(R::Gear, "gear", S::Plant, P::Any, C::None, true, ""),
    role(
        R::ClutchState,
        "clutch_state",
        S::Plant,
        P::Fixed(0.0, 2.0),
        C::None,
        true,
        "",
    ),
    role(
        R::BatterySoc,
        "battery_soc",
        S::Plant,
        P::Fixed(0.0, 100.0),
        C::None,
        true,
        "%",
    ),
    role(
        R::BatteryVoltage,
        "battery_voltage",
        S::Plant,
        P::Any,
        C::None,
        true,
        "V",
    ),
    role(
        R::AccelPedal,
        "accel_pedal",
        S::Plant,
        P::Fixed(0.0, 100.0),
        C::None,
        true,
        "%",
    ),
    role(
        R::BrakePedal,
        "brake_pedal",
        S::Plant,
        P::Fixed(0.0, 1.0),
        C::None,
        true,
        "",
    ),
    role(
        R::BenchCommand,
        "bench_command",
        S::Tester,
        P::Any,
        C::Command,
        true,
        "",
    ),
];

impl RoleId {
    /// Its row in [`ROLES`].
    pub fn spec(self) -> &'static RoleSpec {
        &ROLES[self as usize]
    }
    /// Its key in `[bus.roles]`.
    pub fn name(self) -> &'static str {
        self.spec().name
    }
    /// By key.
    pub fn from_name(n: &str) -> Option<RoleId> {
        ROLES.iter().find(|r| r.name == n).map(|r| r.id)
    }
}

/// Which side a speed is referred to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Side {
    /// At the BSG's shaft.
    #[default]
    Machine,
    /// Referred to the crank (BSG rpm / belt ratio).
    Crank,
}

/// A role's binding as written in `[bus.roles]`.
#[derive(Debug, Clone, PartialEq)]
pub struct RoleBinding {
    /// `Message.Signal`, None when absent.
    pub signal: Option<String>,
    /// bench = scale × DBC + offset.
    pub scale: f64,
    /// Offset.
    pub offset: f64,
    /// Speeds: machine or crank side.
    pub side: Side,
    /// Code map as written.
    pub map: Option<BTreeMap<String, CodeValue>>,
}

/// A value in a code map: a DBC code (sent roles) or a bench name (received roles).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum CodeValue {
    /// A number (a DBC code).
    Number(f64),
    /// A name (a bench state).
    Name(String),
}

impl std::fmt::Display for CodeValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CodeValue::Number(x) => write!(f, "{x}"),
            CodeValue::Name(n) => write!(f, "\"{n}\""),
        }
    }
}

impl RoleBinding {
    /// A plain binding to `Message.Signal`.
    pub fn signal(dotted: &str) -> Self {
        RoleBinding {
            signal: Some(dotted.to_string()),
            scale: 1.0,
            offset: 0.0,
            side: Side::Machine,
            map: None,
        }
    }
}

/// Written back as it is read: `"absent"`, or the table (so `bsg-hil config` prints a scenario
/// that loads again).
impl Serialize for RoleBinding {
    fn serialize<S: serde::Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let Some(signal) = &self.signal else {
            return ser.serialize_str("absent");
        };
        let mut m = ser.serialize_map(None)?;
        m.serialize_entry("signal", signal)?;
        m.serialize_entry("scale", &self.scale)?;
        m.serialize_entry("offset", &self.offset)?;
        m.serialize_entry("side", &self.side)?;
        if let Some(map) = &self.map {
            m.serialize_entry("map", map)?;
        }
        m.end()
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BindingTable {
    signal: Option<String>,
    #[serde(default)]
    absent: bool,
    #[serde(default = "one")]
    scale: f64,
    #[serde(default)]
    offset: f64,
    #[serde(default)]
    side: Side,
    map: Option<BTreeMap<String, toml::Value>>,
}

fn one() -> f64 {
    1.0
}

impl<'de> Deserialize<'de> for RoleBinding {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::{Error, MapAccess, Visitor};
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = RoleBinding;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("\"Message.Signal\", \"absent\", or a table { signal, scale, offset, side, map, absent }")
            }
            fn visit_str<E: Error>(self, s: &str) -> Result<RoleBinding, E> {
                Ok(if s == "absent" {
                    RoleBinding {
                        signal: None,
                        ..RoleBinding::signal("")
                    }
                } else {
                    RoleBinding::signal(s)
                })
            }
            fn visit_map<A: MapAccess<'de>>(self, m: A) -> Result<RoleBinding, A::Error> {
                let t = BindingTable::deserialize(serde::de::value::MapAccessDeserializer::new(m))?;
                if t.absent == t.signal.is_some() {
                    return Err(A::Error::custom(
                        "give either `signal = \"Message.Signal\"` or `absent = true`",
                    ));
                }
                let map = match t.map {
                    None => None,
                    Some(m) => Some(
                        m.into_iter()
                            .map(|(k, v)| match v {
                                toml::Value::String(s) => Ok((k, CodeValue::Name(s))),
                                toml::Value::Integer(i) => Ok((k, CodeValue::Number(i as f64))),
                                toml::Value::Float(f) => Ok((k, CodeValue::Number(f))),
                                other => Err(A::Error::custom(format!(
                                    "map `{k}`: a code is a number or a name, got {other}"
                                ))),
                            })
                            .collect::<Result<BTreeMap<_, _>, _>>()?,
                    ),
                };
                Ok(RoleBinding {
                    signal: t.signal,
                    scale: t.scale,
                    offset: t.offset,
                    side: t.side,
                    map,
                })
            }
        }
        d.deserialize_any(V)
    }
}

/// `[bus.roles]`: role name → binding. Unknown names are refused at load.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RolesConfig(pub BTreeMap<RoleId, RoleBinding>);

impl Serialize for RoleId {
    fn serialize<Z: serde::Serializer>(&self, s: Z) -> Result<Z::Ok, Z::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for RolesConfig {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::{Error, MapAccess, Visitor};
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = RolesConfig;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a table of role = binding")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut m: A) -> Result<RolesConfig, A::Error> {
                let mut out = BTreeMap::new();
                while let Some(k) = m.next_key::<String>()? {
                    let Some(id) = RoleId::from_name(&k) else {
                        let names: Vec<&str> = ROLES.iter().map(|r| r.name).collect();
                        return Err(A::Error::custom(format!(
                            "unknown role `{k}`; the roles are: {}",
                            names.join(", ")
                        )));
                    };
                    out.insert(id, m.next_value::<RoleBinding>()?);
                }
                Ok(RolesConfig(out))
            }
        }
        d.deserialize_map(V)
    }
}

/// A role the DBC cannot serve, or a binding that does not make sense.
#[derive(Debug, thiserror::Error)]
#[error("{config}key `bus.roles.{role}` = `{dotted}`: {problem} (DBC: {file})")]
pub struct RoleError {
    /// The scenario file the binding is in (`path: `; empty if not known).
    pub config: String,
    /// DBC file(s).
    pub file: String,
    /// Role name.
    pub role: String,
    /// Its `Message.Signal` (or `absent`, or `(missing)`).
    pub dotted: String,
    /// What is wrong.
    pub problem: String,
}

/// A resolved signal position.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Role {
    /// Message index in the database.
    pub msg: usize,
    /// Signal index in the message.
    pub sig: usize,
}

/// The roles the inverter sends or receives: all in one DBC file.
pub const INVERTER_ROLES: [RoleId; 11] = [
    RoleId::TorqueRequest,
    RoleId::InverterMode,
    RoleId::InverterEnable,
    RoleId::SpeedLimit,
    RoleId::BsgSpeed,
    RoleId::BsgTorque,
    RoleId::InverterState,
    RoleId::InverterFaults,
    RoleId::TorqueAvailable,
    RoleId::DcVoltage,
    RoleId::DcCurrent,
];

/// A signal's value table as the errors show it: `0 Off, 2 Standby, ...`.
fn val_table(sd: &crate::dbc::SignalDef) -> String {
    let t: Vec<String> = sd.values.iter().map(|(r, l)| format!("{r} {l}")).collect();
    t.join(", ")
}

/// Whether a physical code value can travel in a signal exactly: on its raw grid, within its
/// bits and its DBC range.
fn code_fits(s: &crate::dbc::SignalDef, v: f64) -> Result<(), String> {
    use crate::dbc::ValueKind;
    if !v.is_finite() {
        return Err("is not a number".into());
    }
    if s.has_range() && (v < s.min || v > s.max) {
        return Err(format!(
            "is outside the signal's range [{}, {}]",
            s.min, s.max
        ));
    }
    if matches!(s.kind, ValueKind::Float32 | ValueKind::Float64) {
        return Ok(());
    }
    let raw = (v - s.offset) / s.factor;
    if (raw - raw.round()).abs() > 1e-9 * raw.abs().max(1.0) {
        return Err(format!(
            "is not a whole number of the signal's steps ({})",
            s.factor
        ));
    }
    let (lo, hi) = match s.kind {
        ValueKind::Signed => (
            -(2f64.powi(s.size as i32 - 1)),
            2f64.powi(s.size as i32 - 1) - 1.0,
        ),
        _ => (0.0, 2f64.powi(s.size as i32) - 1.0),
    };
    if raw.round() < lo || raw.round() > hi {
        return Err(format!("does not fit the signal's {} bits", s.size));
    }
    Ok(())
}

/// Up to this many codes per map.
pub const MAX_CODES: usize = 16;

/// A resolved binding with its conversion, all fixed-size (read in the cycle).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bound {
    /// Where.
    pub at: Role,
    /// bench = scale × DBC + offset.
    pub scale: f64,
    /// Offset.
    pub offset: f64,
    /// (DBC code, bench code) pairs; empty: identity on the bench's codes.
    pub codes: [(f64, u8); MAX_CODES],
    /// Entries used in `codes`.
    pub n_codes: usize,
}

impl Bound {
    /// Bench value from a DBC value.
    pub fn to_bench(&self, dbc: f64) -> f64 {
        self.scale * dbc + self.offset
    }
    /// DBC value from a bench value.
    pub fn to_dbc(&self, bench: f64) -> f64 {
        // Most bindings are the identity: no division then (the same value either way).
        if self.scale == 1.0 && self.offset == 0.0 {
            return bench + 0.0; // −0.0 as +0.0, as the division gives
        }
        (bench - self.offset) / self.scale
    }
    /// Bench code of a received DBC value (None: not a code the binding knows).
    pub fn decode_code(&self, dbc: f64) -> Option<u8> {
        if self.n_codes == 0 {
            let v = self.to_bench(dbc);
            // A whole number in 0..=255 (NaN is in no range); exact, without a libm `trunc`.
            return ((0.0..=255.0).contains(&v) && f64::from(v as u8) == v).then_some(v as u8);
        }
        self.codes[..self.n_codes]
            .iter()
            .find(|(d, _)| *d == dbc)
            .map(|&(_, b)| b)
    }
    /// DBC value that sends a bench code (None: the DBC has no code for it).
    pub fn encode_code(&self, bench: u8) -> Option<f64> {
        if self.n_codes == 0 {
            return Some(self.to_dbc(f64::from(bench)));
        }
        self.codes[..self.n_codes]
            .iter()
            .find(|(_, b)| *b == bench)
            .map(|&(d, _)| d)
    }
}

/// Every role, resolved: `None` for a role declared absent.
#[derive(Debug, Clone, Copy)]
pub struct Resolved {
    bound: [Option<Bound>; ROLE_COUNT],
}

/// What the checks need to know of the scenario.
#[derive(Debug, Clone, Copy)]
pub struct RoleContext {
    /// Torque limit M_max.
    pub max_torque_nm: f64,
    /// Belt ratio.
    pub ratio: f64,
    /// The BSG speed limit the ECU sends (`speed_limit`), rpm.
    pub speed_limit_rpm: f64,
}

impl Resolved {
    /// Resolves and checks every role against the database.
    pub fn new(db: &Database, cfg: &RolesConfig, ctx: RoleContext) -> Result<Resolved, RoleError> {
        let file = db
            .files
            .iter()
            .map(|f| f.display().to_string())
            .collect::<Vec<_>>()
            .join(" + ");
        let mut bound = [None; ROLE_COUNT];
        let mut owners: BTreeMap<usize, (Sender, RoleId)> = BTreeMap::new();
        let mut signals: BTreeMap<(usize, usize), RoleId> = BTreeMap::new();
        let mut inverter_file: Option<(usize, RoleId)> = None;
        for spec in &ROLES {
            let err = |dotted: &str, problem: String| RoleError {
                config: String::new(),
                file: file.clone(),
                role: spec.name.to_string(),
                dotted: dotted.to_string(),
                problem,
            };
            let Some(b) = cfg.0.get(&spec.id) else {
                return Err(err(
                    "(missing)",
                    format!(
                        "not bound: map it to a Message.Signal of the DBC in [bus.roles]{}",
                        if spec.optional {
                            ", or declare it \"absent\""
                        } else {
                            " (the bench cannot run without it)"
                        }
                    ),
                ));
            };
            let Some(dotted) = &b.signal else {
                if !spec.optional {
                    return Err(err(
                        "absent",
                        "the bench cannot run without this role".into(),
                    ));
                }
                continue;
            };
            if !(b.scale.is_finite() && b.scale != 0.0 && b.offset.is_finite()) {
                return Err(err(
                    dotted,
                    format!("scale {} / offset {} unusable", b.scale, b.offset),
                ));
            }
            let (msg, sig) = db.resolve(dotted).map_err(|e| err(dotted, e))?;
            let m = &db.messages[msg];
            if spec.cyclic && m.cycle_s.is_none() {
                let why = match m.ignored_cycle_s {
                    Some(c) => format!(
                        "its GenMsgCycleTime ({} ms) is void because its GenMsgSendType is `{}`; set the send type to Cyclic",
                        c * 1e3,
                        m.send_type.as_deref().unwrap_or("?")
                    ),
                    None => "no GenMsgCycleTime".into(),
                };
                return Err(err(
                    dotted,
                    format!(
                        "message {} is not cyclic in the DBC ({why}), so it has no timeout",
                        m.name
                    ),
                ));
            }
            if !m.size_on_the_wire_ok() {
                return Err(err(
                    dotted,
                    format!(
                        "message {} is {} bytes, no CAN FD length (0-8, 12, 16, 20, 24, 32, 48, 64): a controller would send it padded, and the receiver reject it for its length",
                        m.name, m.size
                    ),
                ));
            }
            let sd = &m.signals[sig];
            if sd.e2e != E2eRole::None {
                let what = match sd.e2e {
                    E2eRole::Counter => "counter (`counter`)",
                    E2eRole::Crc => "checksum (`checksum`)",
                    _ => "data ID nibble (`data_id_nibble_bit`)",
                };
                return Err(err(
                    dotted,
                    format!(
                        "this is message {}'s E2E {what} in [bus.e2e.{}], not data",
                        m.name, m.name
                    ),
                ));
            }
            // A multiplexed signal (or the switch) is in some frames only: in the others it
            // decodes as NaN, and the role's value would be lost every other frame (a derating
            // read as "no derating", a voltage that never settles) while the message is fresh.
            if m.mux_switch.is_some() || m.extended_mux || sd.mux != Mux::Plain {
                return Err(err(
                    dotted,
                    format!(
                        "message {} is multiplexed: roles on a multiplexed message are not \
                         supported (its pages arrive in turn, and a role would read a signal \
                         only some frames carry); bind a signal of a message without a \
                         multiplexor, or leave this role out",
                        m.name
                    ),
                ));
            }
            // `side` refers a speed to the crank; on anything else it would scale a torque or a
            // code by the belt ratio without a word.
            // (The crank speed is the crank's already: the ratio would be applied twice.)
            if b.side == Side::Crank && !matches!(spec.id, RoleId::BsgSpeed | RoleId::SpeedLimit) {
                return Err(err(
                    dotted,
                    "`side = \"crank\"` is for the BSG's speeds referred to the crank (bsg_speed, speed_limit): this role is none".into(),
                ));
            }
            // With a `map` a code role is converted by it alone; a scale or offset would be
            // ignored (without one they convert the bench's codes).
            if b.map.is_some() && (b.scale != 1.0 || b.offset != 0.0) {
                return Err(err(
                    dotted,
                    "with a `map`, `scale` and `offset` do not apply (the map gives the vendor's codes)".into(),
                ));
            }
            // Speeds referred to the crank: the bench's rpm at the BSG are ratio × the DBC's.
            let side = if b.side == Side::Crank {
                ctx.ratio
            } else {
                1.0
            };
            let (scale, offset) = (b.scale * side, b.offset * side);
            let mut codes = [(0.0, 0u8); MAX_CODES];
            let mut n_codes = 0;
            if let Some(map) = &b.map {
                if spec.codes == Codes::None {
                    return Err(err(
                        dotted,
                        "this role carries no codes: `map` does not apply".into(),
                    ));
                }
                let names = spec.codes.names();
                let name_code = |n: &str| names.iter().find(|(x, _)| *x == n).map(|&(_, c)| c);
                let list: Vec<&str> = names.iter().map(|(n, _)| *n).collect();
                if map.len() > MAX_CODES {
                    return Err(err(dotted, format!("more than {MAX_CODES} codes")));
                }
                let sent = spec.sender != Sender::Plant;
                for (k, v) in map {
                    // Sent roles map bench name → DBC code; received roles DBC code → bench name.
                    let (name, dbc) = match (sent, v) {
                        (true, CodeValue::Number(x)) => (k.as_str(), *x),
                        (true, CodeValue::Name(_)) => {
                            return Err(err(dotted, format!(
                                "map `{k} = {v}`: the ECU sends this role, so the map gives each bench name its DBC code, a number (e.g. {k} = 2)")))
                        }
                        (false, CodeValue::Name(n)) => {
                            let x: f64 = k.parse().map_err(|_| {
                                err(dotted, format!("map `{k}`: the inverter sends this role, so the map's keys are its DBC codes, numbers (e.g. 4 = \"{n}\")"))
                            })?;
                            (n.as_str(), x)
                        }
                        (false, CodeValue::Number(_)) => {
                            return Err(err(dotted, format!(
                                "map `{k} = {v}`: the inverter sends this role, so each DBC code maps to a bench name (one of {})",
                                list.join(", "))))
                        }
                    };
                    let bench = name_code(name).ok_or_else(|| {
                        err(
                            dotted,
                            format!("`{name}` is not one of {}", list.join(", ")),
                        )
                    })?;
                    code_fits(sd, dbc)
                        .map_err(|why| err(dotted, format!("map `{k}`: code {dbc} {why}")))?;
                    // A signal with a value table names every code it has: one outside it is
                    // a typo or another DBC's code.
                    let raw = ((dbc - sd.offset) / sd.factor).round();
                    if !sd.values.is_empty() && !sd.values.iter().any(|(r, _)| *r as f64 == raw) {
                        return Err(err(
                            dotted,
                            format!(
                                "map `{k}`: code {dbc} is not in {}'s value table (VAL_: {})",
                                sd.name,
                                val_table(sd)
                            ),
                        ));
                    }
                    if let Some(&(_, other)) = codes[..n_codes].iter().find(|c| c.0 == dbc) {
                        let other = names.iter().find(|n| n.1 == other).map_or("?", |n| n.0);
                        return Err(err(dotted, format!("`{name}` and `{other}` share the DBC code {dbc}: the inverter could not tell them apart")));
                    }
                    codes[n_codes] = (dbc, bench);
                    n_codes += 1;
                }
                // Every bench name needs a code: the ECU must be able to send each mode, and to
                // recognise each state (a vendor's several codes may map to one).
                if spec.codes != Codes::Command {
                    for (n, c) in names {
                        if !codes[..n_codes].iter().any(|x| x.1 == *c) {
                            return Err(err(dotted, format!("the map needs a code for `{n}`")));
                        }
                    }
                }
                // A state several codes map to is sent (by the plant playing the inverter) as
                // the lowest of them.
                codes[..n_codes].sort_by(|a, b| a.0.total_cmp(&b.0));
            } else if spec.codes != Codes::None
                && spec.codes != Codes::Command
                && !sd.values.is_empty()
            {
                // Without a map the bench's own codes go on the bus as they are: each must be
                // one the signal's value table names, or the inverter gets (or the ECU expects)
                // a code its DBC does not have.
                for &(n, c) in spec.codes.names() {
                    let dbc = f64::from(c) * scale + offset;
                    code_fits(sd, dbc).map_err(|why| {
                        err(
                            dotted,
                            format!("no `map`: the bench's own code {c} for `{n}` would be sent as {dbc}, which {why}; give a `map` with the vendor's codes"),
                        )
                    })?;
                    let raw = ((dbc - sd.offset) / sd.factor).round();
                    if !sd.values.iter().any(|(r, _)| *r as f64 == raw) {
                        return Err(err(
                            dotted,
                            format!(
                                "no `map`: the bench's own code {c} for `{n}` would be used{}, and {}'s value table has no {dbc} (VAL_: {}); give a `map` with the vendor's codes",
                                if dbc == f64::from(c) { String::new() } else { format!(" (as {dbc}, by the role's scale and offset)") },
                                sd.name,
                                val_table(sd)
                            ),
                        ));
                    }
                }
            }
            let bd = Bound {
                at: Role { msg, sig },
                scale,
                offset,
                codes,
                n_codes,
            };
            // The span, in DBC units, must fit the signal's range.
            let span = match spec.span {
                Span::Any => None,
                Span::Fixed(lo, hi) => Some((lo, hi)),
                Span::Torque => Some((-ctx.max_torque_nm, ctx.max_torque_nm)),
                Span::TorquePositive => Some((0.0, ctx.max_torque_nm)),
                Span::BsgSpeed => Some((-7000.0 * ctx.ratio, 7000.0 * ctx.ratio)),
                Span::CrankSpeed => Some((0.0, 7000.0)),
                // The ECU sends one value, the limit.
                Span::SpeedLimit => Some((ctx.speed_limit_rpm, ctx.speed_limit_rpm)),
            };
            if let Some((lo, hi)) = span {
                let (a, c) = (bd.to_dbc(lo), bd.to_dbc(hi));
                let (dlo, dhi) = (a.min(c), a.max(c));
                let tol = 1e-9 * (dhi - dlo).abs().max(1.0);
                if sd.has_range() && (sd.min > dlo + tol || sd.max < dhi - tol) {
                    return Err(err(dotted, format!(
                        "range [{}, {}] cannot carry [{lo}, {hi}] {} (that is [{}, {}] in the DBC's units)",
                        sd.min, sd.max, spec.unit, sig4(dlo), sig4(dhi))));
                }
                // And its bits: a declared range wider than they carry passes the check above,
                // and every frame with a value beyond them would fail to encode and not be sent.
                if let Some((blo, bhi)) = sd.raw_span() {
                    let tol = tol + 0.5 * sd.factor.abs();
                    if blo > dlo + tol || bhi < dhi - tol {
                        return Err(err(dotted, format!(
                            "its {} bits (factor {}, offset {}) carry only [{}, {}] in the DBC's units, not [{lo}, {hi}] {} (that is [{}, {}]){}",
                            sd.size, sd.factor, sd.offset, sig4(blo), sig4(bhi), spec.unit, sig4(dlo), sig4(dhi),
                            if sd.range_beyond_bits().is_some() {
                                format!("; its declared range [{}, {}] is wider than its bits", sd.min, sd.max)
                            } else {
                                String::new()
                            })));
                    }
                }
            }
            // The inverter's roles live in the inverter's DBC: one bound elsewhere (say, the
            // bench network's own INV_Power, left over from an included file) would be read
            // from a message the real inverter never sends.
            if INVERTER_ROLES.contains(&spec.id) {
                match inverter_file {
                    None => inverter_file = Some((m.source, spec.id)),
                    Some((f, first)) if f != m.source => {
                        return Err(err(dotted, format!(
                            "the inverter's roles are in {} (`{}`), this one in {}: bind it to a signal of the inverter's DBC, or declare it \"absent\"",
                            db.files.get(f).map_or("?".into(), |p| p.display().to_string()),
                            first.name(),
                            db.files.get(m.source).map_or("?".into(), |p| p.display().to_string()))));
                    }
                    Some(_) => {}
                }
            }
            if let Some(other) = signals.insert((msg, sig), spec.id) {
                return Err(err(
                    dotted,
                    format!("this signal already plays `{}`", other.name()),
                ));
            }
            if let Some(&(s2, r2)) = owners.get(&msg) {
                if s2 != spec.sender {
                    return Err(err(dotted, format!(
                        "message {} would be sent by both the {} (for `{}`) and the {} (for `{}`): one message has one sender; one of the two roles is bound to the wrong message",
                        m.name, s2.name(), r2.name(), spec.sender.name(), spec.id.name())));
                }
            } else {
                owners.insert(msg, (spec.sender, spec.id));
            }
            bound[spec.id as usize] = Some(bd);
        }
        Ok(Resolved { bound })
    }

    /// The binding of a role (None: absent).
    pub fn get(&self, r: RoleId) -> Option<&Bound> {
        self.bound[r as usize].as_ref()
    }

    /// Messages holding roles `sender` sends, in database order.
    pub fn tx_of(&self, sender: Sender) -> Vec<usize> {
        let mut v: Vec<usize> = ROLES
            .iter()
            .filter(|s| s.sender == sender)
            .filter_map(|s| self.get(s.id).map(|b| b.at.msg))
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    }

    /// Where the DBC's senders (`BO_ ... : size SENDER`) contradict the roles: a node named as
    /// the sender both of a message the ECU sends and of one of the inverter's. One of the
    /// roles is then likely bound to a message of the wrong direction, or the DBC's sender is
    /// wrong. A warning, not an error: many DBCs leave the sender as `Vector__XXX` (not
    /// compared) or name one gateway for everything.
    pub fn sender_warnings(&self, db: &Database) -> Vec<String> {
        let sender_of = |mi: usize| {
            db.messages[mi]
                .transmitter
                .as_deref()
                .filter(|t| !t.is_empty() && !t.eq_ignore_ascii_case("Vector__XXX"))
        };
        // The inverter's own messages (an engine ECU that is also the hybrid controller sends
        // the BSG's request and the engine's status alike: no contradiction there).
        let ecu = self.ecu_tx();
        let mut plant: Vec<usize> = INVERTER_ROLES
            .iter()
            .filter(|r| r.spec().sender == Sender::Plant)
            .filter_map(|&r| self.get(r).map(|b| b.at.msg))
            .collect();
        plant.sort_unstable();
        plant.dedup();
        let mut w = Vec::new();
        for &e in &ecu {
            let Some(node) = sender_of(e) else { continue };
            if let Some(&p) = plant.iter().find(|&&p| sender_of(p) == Some(node)) {
                w.push(format!(
                    "the DBC names {node} as the sender of {} (the ECU sends it) and of {} (the \
                     inverter sends it): a role may be bound to a message of the other direction, \
                     or the DBC's sender is wrong",
                    db.messages[e].name, db.messages[p].name
                ));
            }
        }
        w
    }

    /// Every warning the roles give against the DBC ([`Self::sender_warnings`],
    /// [`Self::e2e_warnings`], [`Self::label_warnings`]): what `sim`, `config` and the processes
    /// tell.
    pub fn warnings(&self, db: &Database) -> Vec<String> {
        let mut w = self.sender_warnings(db);
        w.extend(self.e2e_warnings(db));
        w.extend(self.label_warnings(db));
        w
    }

    /// A state or mode map whose DBC label names another bench state than the one it is mapped
    /// to (`7 = "init"` where the DBC calls 7 `Error`, `torque = 8` where 8 is `Reset`): codes
    /// swapped within the value table pass every check at load and a dry run alike, since both
    /// sides then agree; against a real inverter they hide its faults or ask for the wrong
    /// mode. Keywords per bench name ([`label_keywords`]); a label naming none (`SNA`,
    /// `State5`) tells nothing and is not warned of.
    pub fn label_warnings(&self, db: &Database) -> Vec<String> {
        let mut w = Vec::new();
        for spec in ROLES.iter() {
            let (Some(b), names) = (self.get(spec.id), spec.codes.names()) else {
                continue;
            };
            if !matches!(spec.codes, Codes::OpMode | Codes::InverterState) {
                continue;
            }
            let sd = &db.messages[b.at.msg].signals[b.at.sig];
            for &(dbc, bench) in &b.codes[..b.n_codes] {
                let raw = ((dbc - sd.offset) / sd.factor).round() as i64;
                let Some((_, label)) = sd.values.iter().find(|(r, _)| *r == raw) else {
                    continue;
                };
                let Some(&(own, _)) = names.iter().find(|n| n.1 == bench) else {
                    continue;
                };
                // Words, at separators and lower-to-upper case steps (`FaultLatched`,
                // `TORQUE_CTRL`); a word must begin with a keyword (`Inactive` is not `active`),
                // and a negated label (`NoError`, `Not_Ready`) is not judged.
                let words = label_words(label);
                if words
                    .iter()
                    .any(|w| matches!(w.as_str(), "no" | "not" | "non" | "without"))
                {
                    continue;
                }
                let says = |name: &str| label_reads_as(&words, name);
                if says(own) {
                    continue;
                }
                if let Some(&(other, _)) = names.iter().find(|n| n.0 != own && says(n.0)) {
                    w.push(format!(
                        "role {}: DBC code {dbc} of {}.{} is \"{label}\" in its value table, which \
                         reads as `{other}`, but the map makes it `{own}`: check the map against \
                         the inverter's manual (swapped codes pass every check until real \
                         hardware answers)",
                        spec.name,
                        db.messages[b.at.msg].name,
                        sd.name
                    ));
                }
            }
        }
        w
    }

    /// The torque loop's messages (the torque request and the speed feedback) without any E2E
    /// protection: no counter and no checksum (no `[bus.e2e.<Message>]` for a vendor's DBC, no
    /// E2E attributes in the bench's). A frozen or corrupt frame of such a message is caught
    /// only by its timeout and range checks: a warning, since some inverters have none.
    pub fn e2e_warnings(&self, db: &Database) -> Vec<String> {
        let mut w = Vec::new();
        let mut seen = Vec::new();
        for (r, what) in [
            (RoleId::TorqueRequest, "the torque request"),
            (RoleId::BsgSpeed, "the BSG speed"),
        ] {
            let Some(b) = self.get(r) else { continue };
            let m = &db.messages[b.at.msg];
            if seen.contains(&b.at.msg) {
                continue;
            }
            seen.push(b.at.msg);
            // An authenticated message's MAC and freshness catch both.
            if m.counter.is_none()
                && m.e2e.scheme == crate::dbc::e2e::Scheme::None
                && m.secoc.is_none()
            {
                w.push(format!(
                    "{} carries {what} with no E2E counter or checksum (give its scheme in \
                     [bus.e2e.{}]): a frozen or corrupt frame is caught only by its timeout and \
                     range",
                    m.name, m.name
                ));
            }
        }
        // A configured byte range (`bytes`, half-open) that leaves the counter out, or takes the
        // checksum's own byte in: both are valid, and both are often a misreading of the
        // manual (`[0, 6]` meant as bytes 0 to 6; a CRC computed with its byte as zero).
        for m in &db.messages {
            let (Some((from, to)), Some(ci)) = (m.e2e.covered, m.crc) else {
                continue;
            };
            if let Some(k) = m.counter {
                // The bytes its bits lie in (a 4-bit counter may straddle two).
                let b = m.signals[k].bits.iter().map(|&(b, _)| b as usize);
                let (c0, c1) = (b.clone().min().unwrap_or(0), b.max().unwrap_or(0));
                if c1 < from || c0 >= to {
                    // The range that takes the counter in too.
                    let (a, b) = (from.min(c0), to.max(c1 + 1).min(m.size));
                    w.push(format!(
                        "[bus.e2e.{}] bytes = [{from}, {to}] covers bytes {from} to {} (the \
                         range is half-open): the counter {} in byte {c0} is outside it, so the \
                         checksum does not protect it; to cover it too, write [{a}, {b}]",
                        m.name,
                        to - 1,
                        m.signals[k].name,
                    ));
                }
            }
            let k = crate::dbc::e2e::crc_bytes(m).unwrap_or(0..0);
            if from <= k.start && k.end <= to {
                w.push(format!(
                    "[bus.e2e.{}] bytes = [{from}, {to}] takes in the checksum {}'s own byte \
                     {}: it is skipped, not fed as zero (a checksum never covers itself); a \
                     checksum computed over its own byte as zero is not supported",
                    m.name, m.signals[ci].name, k.start
                ));
            }
        }
        w
    }

    /// Messages the plant sends.
    pub fn plant_tx(&self) -> Vec<usize> {
        self.tx_of(Sender::Plant)
    }

    /// Messages the ECU sends.
    pub fn ecu_tx(&self) -> Vec<usize> {
        self.tx_of(Sender::Ecu)
    }
}

/// A value-table label's words, lower case: split at anything not a letter or digit and where a
/// lower-case letter or digit is followed by an upper-case one.
fn label_words(label: &str) -> Vec<String> {
    let mut words = Vec::new();
    let mut w = String::new();
    let mut prev_lower = false;
    for c in label.chars() {
        if !c.is_ascii_alphanumeric() {
            if !w.is_empty() {
                words.push(std::mem::take(&mut w));
            }
            prev_lower = false;
            continue;
        }
        if c.is_ascii_uppercase() && prev_lower && !w.is_empty() {
            words.push(std::mem::take(&mut w));
        }
        prev_lower = c.is_ascii_lowercase() || c.is_ascii_digit();
        w.push(c.to_ascii_lowercase());
    }
    if !w.is_empty() {
        words.push(w);
    }
    words
}

/// Whether a label's words ([`label_words`]) name bench state or mode `name`: one of them begins
/// with one of its keywords.
fn label_reads_as(words: &[String], name: &str) -> bool {
    label_keywords(name)
        .iter()
        .any(|k| words.iter().any(|w| w.starts_with(k)))
}

/// Words in a DBC value-table label (lower case) that name a bench state or mode, for
/// [`Resolved::label_warnings`]: a label's word beginning with one names it.
fn label_keywords(name: &str) -> &'static [&'static str] {
    match name {
        "init" => &["init", "boot", "startup"],
        // An inverter's "standby" is most often its power stage off, awaiting a request.
        "disabled" => &["disab", "inhib", "off", "standby", "stby"],
        "ready" => &["ready", "idle"],
        "torque-control" | "torque" => &["torque", "trq", "run", "active", "control"],
        "fault" => &["err", "fault", "fail", "defect"],
        "off" => &["off", "disab", "inhib"],
        "standby" => &["standby", "stby", "ready", "idle"],
        "fault-reset" => &["reset", "clear", "ack", "quit"],
        _ => &[],
    }
}

/// Bench names for the enums that carry codes (the names in [`Codes::names`] are theirs).
pub fn code_names_agree() -> bool {
    Codes::OpMode
        .names()
        .iter()
        .all(|&(n, c)| OpMode::from_code(c).map(OpMode::name) == Some(n))
        && Codes::InverterState
            .names()
            .iter()
            .all(|&(n, c)| InverterState::from_code(c).map(InverterState::name) == Some(n))
        && Codes::EngineState.names().iter().all(|&(_, c)| {
            [
                EngineState::Stopped,
                EngineState::Cranking,
                EngineState::Running,
            ]
            .iter()
            .any(|e| e.code() == c)
        })
        && Codes::Command
            .names()
            .iter()
            .all(|&(_, c)| Command::from_code(f64::from(c)).is_some())
}

/// A number to four significant figures, with an exponent when very large or small.
fn sig4(x: f64) -> String {
    if x != 0.0 && !(1e-3..1e6).contains(&x.abs()) {
        format!("{x:.3e}")
    } else {
        format!("{:.4}", (x * 1e4).round() / 1e4)
    }
}

#[cfg(test)]
mod tests {
    use super::{label_reads_as, label_words};

    /// Labels split into words as manuals write them, so that a keyword must begin a word
    /// (`Inactive`, `Overrun` name nothing; `FaultLatched`, `TORQUE_CTRL`, `TorqueCtrl` do).
    #[test]
    fn labels_split_into_words() {
        assert_eq!(label_words("FaultLatched"), ["fault", "latched"]);
        assert_eq!(label_words("TORQUE_CTRL"), ["torque", "ctrl"]);
        assert_eq!(label_words("NoError"), ["no", "error"]);
        assert_eq!(label_words("Not Ready 2"), ["not", "ready", "2"]);
        assert_eq!(label_words("State5B"), ["state5", "b"]);
        let names = |l: &str| {
            ["init", "disabled", "ready", "torque-control", "fault"]
                .into_iter()
                .filter(|n| label_reads_as(&label_words(l), n))
                .collect::<Vec<_>>()
        };
        assert_eq!(names("Inactive"), Vec::<&str>::new());
        assert_eq!(names("Overrun"), Vec::<&str>::new());
        assert_eq!(names("FaultLatched"), ["fault"]);
        assert_eq!(names("TorqueCtrl"), ["torque-control"]);
        assert_eq!(names("Standby"), ["disabled"]);
    }

    use super::*;

    #[test]
    fn the_table_is_in_id_order_and_codes_match_the_enums() {
        for (k, r) in ROLES.iter().enumerate() {
            assert_eq!(r.id as usize, k, "{}", r.name);
            assert_eq!(RoleId::from_name(r.name), Some(r.id));
        }
        assert!(code_names_agree());
    }

    #[test]
    fn bindings_parse_in_short_and_table_form() {
        let t: toml::Table = r#"
            torque_request = "A.B"
            torque_available = "absent"
            bsg_speed = { signal = "S.Speed", scale = -1.0, side = "crank" }
            inverter_mode = { signal = "C.Mode", map = { off = 0, standby = 1, torque = 8, fault-reset = 9 } }
            inverter_state = { signal = "S.St", map = { 0 = "init", 7 = "fault" } }
        "#
        .parse()
        .unwrap();
        let r: RolesConfig = toml::Value::Table(t).try_into().unwrap();
        assert_eq!(r.0[&RoleId::TorqueRequest].signal.as_deref(), Some("A.B"));
        assert_eq!(r.0[&RoleId::TorqueAvailable].signal, None);
        assert_eq!(r.0[&RoleId::BsgSpeed].side, Side::Crank);
        assert_eq!(
            r.0[&RoleId::InverterMode].map.as_ref().unwrap()["torque"],
            CodeValue::Number(8.0)
        );
        for bad in [
            "nope = \"A.B\"",
            "bsg_speed = { signal = \"A.B\", scal = 2 }",
            "bsg_speed = { absent = true, signal = \"A.B\" }",
            "bsg_speed = 3",
        ] {
            let t: toml::Table = bad.parse().unwrap();
            assert!(
                toml::Value::Table(t).try_into::<RolesConfig>().is_err(),
                "{bad}"
            );
        }
    }

    #[test]
    fn conversions_and_codes() {
        let mut codes = [(0.0, 0u8); MAX_CODES];
        codes[0] = (7.0, 4);
        codes[1] = (0.0, 0);
        let b = Bound {
            at: Role { msg: 0, sig: 0 },
            scale: -2.0,
            offset: 1.0,
            codes,
            n_codes: 2,
        };
        assert_eq!(b.to_bench(3.0), -5.0);
        assert_eq!(b.to_dbc(b.to_bench(3.0)), 3.0);
        assert_eq!(b.decode_code(7.0), Some(4));
        assert_eq!(b.decode_code(5.0), None, "an unmapped code is invalid");
        assert_eq!(b.encode_code(0), Some(0.0));
        assert_eq!(b.encode_code(2), None);
        let id = Bound {
            n_codes: 0,
            scale: 1.0,
            offset: 0.0,
            ..b
        };
        assert_eq!((id.decode_code(3.0), id.decode_code(2.5)), (Some(3), None));
    }
}
