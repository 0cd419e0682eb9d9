//! Scenario configuration: the TOML file a user edits, its `include`s and `--set` overrides.
//!
//! A scenario file describes the plant (BSG, belt, friction, inverter, engine), the ECU (cycle,
//! loop delay, tuning) and the run (duration, integrator substep). Loading goes in four steps,
//! each of which reports errors naming the file and the dotted key:
//! 1. parse the file as TOML (syntax errors carry line and column);
//! 2. resolve `include = "other.toml"` (relative to the including file; the including file's
//!    keys win, tables merge key by key);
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
    #[error("{file}: cannot read: {source}")]
    Io {
        /// The file.
        file: PathBuf,
        /// The OS error.
        source: std::io::Error,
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

/// The whole scenario.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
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
}

/// How the offline simulator connects plant and ECU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum LinkKind {
    /// Values passed directly with `ecu.loop_delay_s` of delay (the paper's fast loop, no bus).
    #[default]
    Direct,
    /// Real frames encoded with the DBC, over an in-process bus, at the DBC's cycle times.
    Dbc,
}

/// `[bus]`
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BusConfig {
    /// `direct` or `dbc`.
    #[serde(default)]
    pub link: LinkKind,
    /// DBC file, relative to the scenario file given on the command line.
    #[serde(default = "default_dbc")]
    pub dbc: PathBuf,
    /// The plant's I/O cycle (it reads requests and sends status every cycle).
    #[serde(default = "default_plant_cycle")]
    pub plant_cycle_s: f64,
    /// Extra transport latency of the in-process bus.
    #[serde(default)]
    pub latency_s: f64,
    /// Real-time processes: the ECU's cycle starts this long after the plant's, so the status
    /// the plant sent at t has arrived when the ECU computes (must be below a plant cycle).
    #[serde(default = "default_ecu_phase")]
    pub ecu_phase_s: f64,
    /// Receive-monitor settings.
    #[serde(default)]
    pub monitor: crate::dbc::monitor::MonitorConfig,
    /// Which DBC signal plays which role.
    #[serde(default)]
    pub roles: Roles,
}

impl Default for BusConfig {
    fn default() -> Self {
        BusConfig {
            link: LinkKind::Direct,
            dbc: default_dbc(),
            plant_cycle_s: default_plant_cycle(),
            latency_s: 0.0,
            ecu_phase_s: default_ecu_phase(),
            monitor: Default::default(),
            roles: Roles::default(),
        }
    }
}

fn default_dbc() -> PathBuf {
    PathBuf::from("../dbc/bsg_p0.dbc")
}

fn default_plant_cycle() -> f64 {
    0.001
}

fn default_ecu_phase() -> f64 {
    0.0002
}

/// `[bus.roles]`: `Message.Signal` for each value the processes exchange. The defaults are the
/// bench DBC's names; another DBC is attached by editing these.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Roles {
    /// ECU → inverter: torque request (N m).
    pub torque_request: String,
    /// ECU → inverter: operating mode (0 off, 1 standby, 2 torque control, 3 fault reset).
    pub inverter_mode: String,
    /// ECU → inverter: enable (0/1).
    pub inverter_enable: String,
    /// Inverter → ECU: BSG speed (rpm).
    pub bsg_speed: String,
    /// Inverter → ECU: actual torque (N m).
    pub bsg_torque: String,
    /// Inverter → ECU: state (0 init, 1 disabled, 2 ready, 3 torque control, 4 fault).
    pub inverter_state: String,
    /// Inverter → ECU: fault bits.
    pub inverter_faults: String,
    /// Inverter → ECU: available torque magnitude (N m).
    pub torque_available: String,
    /// Inverter → ECU: DC-link voltage (V).
    pub dc_voltage: String,
    /// Inverter → ECU: DC-link current (A).
    pub dc_current: String,
    /// ECU → engine: fuel enable (0/1).
    pub fuel_enable: String,
    /// ECU → engine: ignition enable (0/1).
    pub ignition_enable: String,
    /// Engine → ECU: crank speed (rpm).
    pub crank_speed: String,
    /// Engine → ECU: state (0 stopped, 1 cranking, 2 running, 3 stalled).
    pub engine_state: String,
    /// Engine → ECU: engine torque (N m).
    pub engine_torque: String,
    /// Tester → ECU: command (1 start engine, 2 re-arm, 3 stop); an event message, optional.
    pub bench_command: String,
    /// ECU → engine: brake torque demand (N m).
    pub engine_torque_request: String,
    /// Vehicle → ECU: speed (km/h).
    pub vehicle_speed: String,
    /// Vehicle → ECU: gear (0 neutral).
    pub gear: String,
    /// Vehicle → ECU: clutch (0 open, 1 slipping, 2 locked).
    pub clutch_state: String,
    /// Vehicle → ECU: battery state of charge (%).
    pub battery_soc: String,
    /// Vehicle → ECU: battery voltage (V).
    pub battery_voltage: String,
    /// Driver → ECU: accelerator pedal (%).
    pub accel_pedal: String,
    /// Driver → ECU: brake pedal (0/1).
    pub brake_pedal: String,
}

impl Default for Roles {
    fn default() -> Self {
        let r = |s: &str| s.to_string();
        Roles {
            torque_request: r("ECU_TorqueReq.TorqueReq"),
            inverter_mode: r("ECU_TorqueReq.OpMode"),
            inverter_enable: r("ECU_TorqueReq.Enable"),
            bsg_speed: r("INV_Status.BsgSpeed"),
            bsg_torque: r("INV_Status.ActTorque"),
            inverter_state: r("INV_Status.InvState"),
            inverter_faults: r("INV_Status.FaultBits"),
            torque_available: r("INV_Status.TorqueAvail"),
            dc_voltage: r("INV_Power.DcVoltage"),
            dc_current: r("INV_Power.DcCurrent"),
            fuel_enable: r("ECU_EngineCmd.FuelEnable"),
            ignition_enable: r("ECU_EngineCmd.IgnitionEnable"),
            crank_speed: r("ENG_Status.CrankSpeed"),
            engine_state: r("ENG_Status.EngState"),
            engine_torque: r("ENG_Status.EngTorque"),
            bench_command: r("BENCH_Control.Command"),
            engine_torque_request: r("ECU_EngineCmd.EngTorqueReq"),
            vehicle_speed: r("VEH_Status.VehSpeed"),
            gear: r("VEH_Status.Gear"),
            clutch_state: r("VEH_Status.ClutchState"),
            battery_soc: r("VEH_Status.BatterySoC"),
            battery_voltage: r("VEH_Status.BatteryVoltage"),
            accel_pedal: r("DRV_Input.AccelPedal"),
            brake_pedal: r("DRV_Input.BrakePedal"),
        }
    }
}

/// `[scenario]`
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Human-readable name.
    pub name: String,
    /// Simulated duration.
    pub duration_s: f64,
}

/// `[sim]`
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Plant integrator substep rate (RK4), at least 10 kHz.
    pub substep_hz: f64,
    /// Period of the rows written to trace.csv.
    pub trace_period_s: f64,
}

/// `[bsg]`
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BsgConfig {
    /// Rotor inertia J_BSG.
    pub inertia_kg_m2: f64,
    /// Pulley radius r_BSG.
    pub pulley_radius_m: f64,
}

/// `[belt]`
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BeltConfig {
    /// Longitudinal stiffness k_L.
    pub stiffness_n_m: f64,
    /// Longitudinal damping d_L.
    pub damping_n_s_m: f64,
    /// `two-mass` (paper eqs. 5-9) or `slip` (spans, slip, tensioner: `crate::plant::slip`).
    #[serde(default)]
    pub model: BeltModel,
    /// `[belt.slip]`, for `model = "slip"`.
    #[serde(default)]
    pub slip: crate::plant::slip::SlipConfig,
    /// `[belt.tensioner]`, for `model = "slip"`.
    #[serde(default)]
    pub tensioner: crate::plant::slip::TensionerConfig,
}

/// Which belt model the plant integrates.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum BeltModel {
    /// The paper's two-mass elastic model.
    #[default]
    TwoMass,
    /// Two spans with pre-tension, slip at each pulley, optional tensioner arms.
    Slip,
}

/// `[friction]`: Stribeck friction at the BSG, paper eq. 10.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionConfig {
    /// Coulomb friction M_C.
    pub coulomb_nm: f64,
    /// Static (breakaway) friction M_S.
    pub static_nm: f64,
    /// Stribeck speed ω_s.
    pub stribeck_speed_rad_s: f64,
    /// Stribeck exponent δ (0.5..2).
    pub stribeck_exponent: f64,
}

/// `[inverter]`
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct InverterConfig {
    /// Torque loop first-order lag T_m.
    pub torque_time_constant_s: f64,
    /// Torque limit M_max (both directions).
    pub max_torque_nm: f64,
    /// Mechanical power limit (both directions).
    pub max_power_w: f64,
    /// Resolution of the reported BSG speed.
    pub speed_resolution_rpm: f64,
    /// Period at which the inverter samples and reports its speed (sample and hold).
    pub speed_report_period_s: f64,
}

/// `[engine]`
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct EngineConfig {
    /// Crankshaft plus flywheel inertia J_ICE.
    pub inertia_kg_m2: f64,
    /// Crank pulley radius r_ICE.
    pub pulley_radius_m: f64,
    /// Cylinder bore (four cylinders, firing order 1-3-4-2).
    pub bore_m: f64,
    /// Piston stroke.
    pub stroke_m: f64,
    /// Connecting rod length (centre to centre).
    pub conrod_m: f64,
    /// Geometric compression ratio.
    pub compression_ratio: f64,
    /// Crank-angle-resolved gas (compression) torque on; `false` leaves a pure inertia with
    /// friction (for tests of the drive alone).
    #[serde(default = "yes")]
    pub gas_torque: bool,
    /// Polytropic exponent of compression and expansion.
    pub polytropic_exponent: f64,
    /// Manifold pressure at intake valve closing.
    pub intake_pressure_pa: f64,
    /// Crankcase (ambient) pressure.
    pub ambient_pressure_pa: f64,
    /// Dry friction torque at the crank (regularised near zero speed).
    pub friction_nm: f64,
    /// Viscous friction coefficient at the crank.
    pub viscous_friction_nm_s_rad: f64,
    /// Speed below which the dry friction is regularised (linear through zero).
    pub friction_regularisation_rad_s: f64,
    /// Crank angle at t = 0, degrees after top dead centre of cylinder 1 (firing).
    pub initial_crank_angle_deg: f64,
    /// The engine fires once the crank passes this speed with fuel enabled.
    pub fire_speed_rpm: f64,
    /// A running engine below this speed has stalled.
    pub stall_speed_rpm: f64,
    /// Idle governor set point.
    pub idle_speed_rpm: f64,
    /// Full-load brake torque curve, `[[rpm, N m], ...]` in rpm order (car scenarios); the ECU
    /// demands torque within it.
    #[serde(default)]
    pub full_load: Option<Vec<[f64; 2]>>,
    /// Idle governor.
    pub governor: GovernorConfig,
}

/// `[engine.governor]`: the engine's own idle speed governor (PI on crank speed).
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct GovernorConfig {
    /// Proportional gain.
    pub kp_nm_s_rad: f64,
    /// Integral time.
    pub ti_s: f64,
    /// Indicated-torque feed-forward (the engine's own friction estimate at idle).
    pub feedforward_nm: f64,
    /// Torque build-up lag (manifold filling), first order.
    pub torque_lag_s: f64,
    /// Largest mean indicated torque the governor may ask for.
    pub max_torque_nm: f64,
}

/// Which speed-controller tuning the ECU computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum TuningKind {
    /// Symmetrical optimum, stiff-transmission assumption (paper eqs. 13-14).
    Stiff,
    /// Damping optimum with active damping of the belt mode (paper eqs. 20-21).
    ActiveDamping,
}

impl TuningKind {
    /// The name used in files and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            TuningKind::Stiff => "stiff",
            TuningKind::ActiveDamping => "active-damping",
        }
    }
}

/// `[ecu]`
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct EcuConfig {
    /// Controller sample period.
    pub cycle_s: f64,
    /// Delay from speed sampling to torque application beyond the zero-order hold
    /// (computation, transport, the peer's cycle).
    pub loop_delay_s: f64,
    /// Tuning computed at start-up.
    pub tuning: TuningKind,
    /// Damping optimum characteristic ratio D2 (active damping).
    pub d2: f64,
    /// Damping optimum characteristic ratio D3 (active damping).
    pub d3: f64,
    /// Override of the equivalent lag T_Σ used by the stiff design. When absent, T_Σ is computed
    /// as T_m + cycle/2 + loop delay (+ the mean extra age of a slower speed report).
    #[serde(default)]
    pub t_sigma_override_s: Option<f64>,
    /// Set-point weight b of the 2-DOF PI: 0 is the I-P form (no PI zero on the reference), 1 the
    /// textbook PI.
    pub setpoint_weight: f64,
    /// Engine-start sequence.
    pub start: StartConfig,
    /// Drive logic (boost, fill, recuperation, start/stop) for scenarios with `[vehicle]`.
    #[serde(default)]
    pub hybrid: Option<crate::ecu::hybrid::HybridConfig>,
}

/// `[ecu.start]`
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct StartConfig {
    /// Time at which the ECU begins to crank.
    pub begin_s: f64,
    /// Crank speed the BSG speed controller is asked to hold while cranking.
    pub crank_speed_rpm: f64,
    /// Reference ramp rate (crank side); 0 means a step.
    pub reference_ramp_rpm_s: f64,
    /// Time after which speed control is released, once the engine runs (paper: 0.4 s).
    pub release_s: f64,
    /// If the engine does not run by this time, the start is aborted (torque zero, fuel off).
    pub timeout_s: f64,
}

impl Scenario {
    /// Loads a scenario file, resolving includes and applying `--set` overrides.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Scenario, ConfigError> {
        let mut table = load_table(path, 0)?;
        for ov in overrides {
            apply_override(&mut table, ov)?;
        }
        let mut s = Self::from_table(path, table)?;
        if s.bus.dbc.is_relative() {
            s.bus.dbc = path.parent().unwrap_or(Path::new(".")).join(&s.bus.dbc);
        }
        Ok(s)
    }

    /// Deserializes and validates an already merged table (`file` is used in messages).
    pub fn from_table(file: &Path, table: toml::Table) -> Result<Scenario, ConfigError> {
        let scenario: Scenario = serde_path_to_error::deserialize(toml::Value::Table(table))
            .map_err(|e| ConfigError::Key {
                file: file.to_path_buf(),
                key: e.path().to_string(),
                message: e.inner().message().to_string(),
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

    /// Range checks that types cannot express. Returns the offending key and why.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let mut v = Validator::default();
        v.pos("scenario.duration_s", self.scenario.duration_s);
        v.min("sim.substep_hz", self.sim.substep_hz, 10_000.0);
        v.pos("sim.trace_period_s", self.sim.trace_period_s);
        v.pos("bsg.inertia_kg_m2", self.bsg.inertia_kg_m2);
        v.pos("bsg.pulley_radius_m", self.bsg.pulley_radius_m);
        v.pos("belt.stiffness_n_m", self.belt.stiffness_n_m);
        v.non_neg("belt.damping_n_s_m", self.belt.damping_n_s_m);
        if let Some(veh) = &self.vehicle {
            if let Err((k, m)) = veh.validate() {
                v.fail(k, m);
            }
            if self.engine.full_load.is_none() {
                v.fail(
                    "engine.full_load",
                    "a scenario with [vehicle] needs the engine's full-load curve".into(),
                );
            }
        }
        if let Some(fl) = &self.engine.full_load {
            if fl.is_empty()
                || fl.windows(2).any(|w| w[1][0] <= w[0][0])
                || fl.iter().any(|p| p[1] < 0.0)
            {
                v.fail(
                    "engine.full_load",
                    "needs [rpm, N m] points in rising rpm order, torques ≥ 0".into(),
                );
            }
        }
        if self.belt.model == BeltModel::Slip {
            if let Err((k, m)) = self.belt.slip.validate() {
                v.fail(k, m);
            }
            if let Err((k, m)) = self.belt.tensioner.validate() {
                v.fail(k, m);
            }
            if self.belt.slip.enabled && self.belt.damping_n_s_m <= 0.0 {
                v.fail(
                    "belt.damping_n_s_m",
                    "must be > 0 with belt slip: the sliding belt's speed is set by the span damping".into(),
                );
            }
        }
        v.non_neg("friction.coulomb_nm", self.friction.coulomb_nm);
        v.non_neg("friction.static_nm", self.friction.static_nm);
        v.pos(
            "friction.stribeck_speed_rad_s",
            self.friction.stribeck_speed_rad_s,
        );
        v.range(
            "friction.stribeck_exponent",
            self.friction.stribeck_exponent,
            0.5,
            2.0,
        );
        v.pos(
            "inverter.torque_time_constant_s",
            self.inverter.torque_time_constant_s,
        );
        v.pos("inverter.max_torque_nm", self.inverter.max_torque_nm);
        v.pos("inverter.max_power_w", self.inverter.max_power_w);
        v.pos(
            "inverter.speed_resolution_rpm",
            self.inverter.speed_resolution_rpm,
        );
        v.pos(
            "inverter.speed_report_period_s",
            self.inverter.speed_report_period_s,
        );
        let e = &self.engine;
        v.pos("engine.inertia_kg_m2", e.inertia_kg_m2);
        v.pos("engine.pulley_radius_m", e.pulley_radius_m);
        v.pos("engine.bore_m", e.bore_m);
        v.pos("engine.stroke_m", e.stroke_m);
        v.min("engine.conrod_m", e.conrod_m, e.stroke_m * 0.5 * 1.5);
        v.min("engine.compression_ratio", e.compression_ratio, 1.5);
        v.range(
            "engine.polytropic_exponent",
            e.polytropic_exponent,
            1.0,
            1.67,
        );
        v.pos("engine.intake_pressure_pa", e.intake_pressure_pa);
        v.pos("engine.ambient_pressure_pa", e.ambient_pressure_pa);
        v.non_neg("engine.friction_nm", e.friction_nm);
        v.non_neg(
            "engine.viscous_friction_nm_s_rad",
            e.viscous_friction_nm_s_rad,
        );
        v.pos(
            "engine.friction_regularisation_rad_s",
            e.friction_regularisation_rad_s,
        );
        v.finite("engine.initial_crank_angle_deg", e.initial_crank_angle_deg);
        v.pos("engine.fire_speed_rpm", e.fire_speed_rpm);
        v.pos("engine.stall_speed_rpm", e.stall_speed_rpm);
        v.pos("engine.idle_speed_rpm", e.idle_speed_rpm);
        v.non_neg("engine.governor.kp_nm_s_rad", e.governor.kp_nm_s_rad);
        v.pos("engine.governor.ti_s", e.governor.ti_s);
        v.finite("engine.governor.feedforward_nm", e.governor.feedforward_nm);
        v.pos("engine.governor.torque_lag_s", e.governor.torque_lag_s);
        v.pos("engine.governor.max_torque_nm", e.governor.max_torque_nm);
        let c = &self.ecu;
        v.pos("ecu.cycle_s", c.cycle_s);
        v.non_neg("ecu.loop_delay_s", c.loop_delay_s);
        v.range("ecu.d2", c.d2, 0.05, 2.0);
        v.range("ecu.d3", c.d3, 0.05, 2.0);
        if let Some(t) = c.t_sigma_override_s {
            v.pos("ecu.t_sigma_override_s", t);
        }
        v.range("ecu.setpoint_weight", c.setpoint_weight, 0.0, 1.0);
        v.non_neg("ecu.start.begin_s", c.start.begin_s);
        v.pos("ecu.start.crank_speed_rpm", c.start.crank_speed_rpm);
        v.non_neg(
            "ecu.start.reference_ramp_rpm_s",
            c.start.reference_ramp_rpm_s,
        );
        v.non_neg("ecu.start.release_s", c.start.release_s);
        v.pos("ecu.start.timeout_s", c.start.timeout_s);
        v.pos("bus.plant_cycle_s", self.bus.plant_cycle_s);
        v.non_neg("bus.latency_s", self.bus.latency_s);
        v.range(
            "bus.ecu_phase_s",
            self.bus.ecu_phase_s,
            0.0,
            self.bus.plant_cycle_s * 0.99,
        );
        if let Some(p) = self.rt.fifo_priority {
            v.range("rt.fifo_priority", p as f64, 1.0, 99.0);
        }
        v.range(
            "bus.monitor.early_fraction",
            self.bus.monitor.early_fraction,
            0.0,
            1.0,
        );
        v.min(
            "bus.monitor.sync_frames",
            self.bus.monitor.sync_frames as f64,
            1.0,
        );
        v.range(
            "bus.monitor.max_delta_counter",
            self.bus.monitor.max_delta_counter as f64,
            1.0,
            14.0,
        );
        v.result()?;
        // Relations between keys.
        let substep_s = 1.0 / self.sim.substep_hz;
        if c.cycle_s < substep_s * 0.999 {
            return Err((
                "ecu.cycle_s",
                format!(
                    "{} s is shorter than the plant substep {substep_s} s",
                    c.cycle_s
                ),
            ));
        }
        if self.engine.stall_speed_rpm >= self.engine.fire_speed_rpm {
            return Err((
                "engine.stall_speed_rpm",
                "must be below engine.fire_speed_rpm".into(),
            ));
        }
        if self.friction.static_nm < self.friction.coulomb_nm {
            return Err((
                "friction.static_nm",
                "breakaway torque below the Coulomb torque".into(),
            ));
        }
        Ok(())
    }

    /// Belt ratio i = r_ICE / r_BSG.
    pub fn ratio(&self) -> f64 {
        self.engine.pulley_radius_m / self.bsg.pulley_radius_m
    }
}

#[derive(Default)]
struct Validator {
    first: Option<(&'static str, String)>,
}

impl Validator {
    fn fail(&mut self, key: &'static str, msg: String) {
        if self.first.is_none() {
            self.first = Some((key, msg));
        }
    }
    fn finite(&mut self, key: &'static str, x: f64) -> bool {
        if !x.is_finite() {
            self.fail(key, format!("{x} is not a finite number"));
            return false;
        }
        true
    }
    fn pos(&mut self, key: &'static str, x: f64) {
        if self.finite(key, x) && x <= 0.0 {
            self.fail(key, format!("must be > 0, got {x}"));
        }
    }
    fn non_neg(&mut self, key: &'static str, x: f64) {
        if self.finite(key, x) && x < 0.0 {
            self.fail(key, format!("must be >= 0, got {x}"));
        }
    }
    fn min(&mut self, key: &'static str, x: f64, lo: f64) {
        if self.finite(key, x) && x < lo {
            self.fail(key, format!("must be >= {lo}, got {x}"));
        }
    }
    fn range(&mut self, key: &'static str, x: f64, lo: f64, hi: f64) {
        if self.finite(key, x) && !(lo..=hi).contains(&x) {
            self.fail(key, format!("must be in [{lo}, {hi}], got {x}"));
        }
    }
    fn result(self) -> Result<(), (&'static str, String)> {
        match self.first {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}

fn yes() -> bool {
    true
}

const MAX_INCLUDE_DEPTH: usize = 8;

/// Reads a TOML file and resolves its `include` chain into one table.
pub fn load_table(path: &Path, depth: usize) -> Result<toml::Table, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        file: path.to_path_buf(),
        source,
    })?;
    let mut table: toml::Table =
        text.parse()
            .map_err(|e: toml::de::Error| ConfigError::Syntax {
                file: path.to_path_buf(),
                message: e.to_string(),
            })?;
    let Some(inc) = table.remove("include") else {
        return Ok(table);
    };
    let key_err = |message: String| ConfigError::Key {
        file: path.to_path_buf(),
        key: "include".into(),
        message,
    };
    let inc = inc
        .as_str()
        .ok_or_else(|| key_err("must be a string (a path)".into()))?;
    if depth >= MAX_INCLUDE_DEPTH {
        return Err(key_err(format!(
            "includes nested deeper than {MAX_INCLUDE_DEPTH} (a cycle?)"
        )));
    }
    let base_path = path.parent().unwrap_or(Path::new(".")).join(inc);
    let mut base = load_table(&base_path, depth + 1)?;
    merge(&mut base, table);
    Ok(base)
}

/// Merges `top` into `base`, key by key; tables merge recursively, other values replace.
fn merge(base: &mut toml::Table, top: toml::Table) {
    for (k, v) in top {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(t)) => merge(b, t),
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
