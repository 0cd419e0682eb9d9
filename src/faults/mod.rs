//! Fault scenarios offline: the python-can gateway's scenario files applied on the in-process
//! bus of `bsg-hil sim` (virtual time, seeded), every rejection accounted for, and random
//! campaigns of thousands of scenarios.
//!
//! - [`scenario`]: the file format and its checks (the gateway's rules);
//! - [`hub`]: the gateway between the ECU's and the plant's endpoints, on simulated time;
//! - [`wire`]: the emulated CAN wire (`[bus]`: bit time, arbitration, queues, floods);
//! - [`account`]: pairs each rejection with the fault that explains it;
//! - [`campaign`]: random scenarios from a seed, run on every core.

pub mod account;
pub mod campaign;
pub mod hub;
pub mod scenario;
pub mod wire;

pub use scenario::{FaultScenario, ScenarioError};
