//! bsg-hil: a hardware-in-the-loop bench for a P0 mild-hybrid belt starter generator (BSG).
//!
//! The library holds everything that does not touch a bus or a clock:
//! - [`plant`]: the simulated 48 V inverter, the belt, the BSG friction and the engine, each a pure
//!   `step(inputs, dt)` model with time passed in;
//! - [`ecu`]: the controller under test: speed-controller tunings computed from the plant
//!   parameters, the I-P speed controller and the engine-start sequence;
//! - [`sim`]: the offline simulator that runs plant and ECU faster than real time and reduces a
//!   run to the figures the reference paper reports;
//! - [`config`]: the scenario file (TOML), its includes, `--set` overrides and validation;
//! - [`dbc`]: the DBC contract: loader, codec, E2E protection, receive monitor, transmit schedule;
//! - [`bus`]: the bus trait and its backends by name (SocketCAN, python-can's UDP multicast,
//!   in-process);
//! - [`node`]: plant and ECU as bus nodes (monitor, schedule, roles), shared by the offline
//!   simulator and the real-time processes;
//! - [`rt`]: the runtime: clocks, the one runner loop every node runs in (deadlines, overruns,
//!   state accounting, the exit path), the real-time process around it, the typed report;
//! - [`trace`]: the nodes' trace rows and their CSV formats.
//!
//! The binary `bsg-hil` (src/main.rs, src/cli/) is the only place that wires config to nodes and
//! buses.

pub mod bus;
pub mod config;
pub mod dbc;
pub mod ecu;
pub mod faults;
pub mod ident;
pub mod node;
pub mod plant;
pub mod rt;
pub mod sim;
pub mod sweep;
pub mod trace;
pub mod validate;

/// Revolutions per minute to radians per second.
pub const RPM_TO_RAD_S: f64 = std::f64::consts::PI / 30.0;

/// Radians per second to revolutions per minute.
pub fn rad_s_to_rpm(omega_rad_s: f64) -> f64 {
    omega_rad_s / RPM_TO_RAD_S
}

/// Revolutions per minute to radians per second.
pub fn rpm_to_rad_s(speed_rpm: f64) -> f64 {
    speed_rpm * RPM_TO_RAD_S
}
