//! `[bus]`: how plant and ECU are connected (link, DBC, cycles, monitor) and the roles that map
//! what they exchange to DBC signals.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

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
