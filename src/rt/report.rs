//! The typed report a real-time process writes at its end (`<process>-report.json`), read back
//! typed by the bench: a renamed field is a compile error or a load error, never a silent zero.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::latency::{LatencySummary, LoopTiming};
use super::runner::LoopExit;
use crate::ecu::tuning::Tuning;

/// The report of one process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessReport<N> {
    /// `plant` or `ecu`.
    pub process: String,
    /// Bus it ran on, as given (`vcan0`, `udp:239.74.163.2:43113`, ...).
    pub iface: String,
    /// Scenario name.
    pub scenario: String,
    /// The ECU's tuning.
    pub tuning: Option<Tuning>,
    /// When the ECU released speed control.
    pub release_s: Option<f64>,
    /// Common start, CLOCK_MONOTONIC ns.
    pub start_at_ns: i64,
    /// Cycle.
    pub period_s: f64,
    /// Why the loop ended.
    pub exit: LoopExit,
    /// Wake-up latency.
    pub latency: LatencySummary,
    /// Cycles, overruns, missed deadlines.
    pub timing: LoopTiming,
    /// Real-time settings that could not be applied.
    pub rt_warnings: Vec<String>,
    /// Peak resident memory of the process (getrusage), KiB: a soak compares it across runs.
    #[serde(default)]
    pub max_rss_kib: u64,
    /// Trace rows written.
    pub trace_rows: u64,
    /// Trace rows dropped (ring full).
    pub trace_dropped: u64,
    /// Log events dropped (ring full).
    pub events_dropped: u64,
    /// Node time (s from the common start) of the loop's last cycle, before deactivation.
    #[serde(default)]
    pub last_t_s: f64,
    /// Deactivation cycles run on the way out.
    pub deactivation_cycles: u32,
    /// Time in each of the node's states, s.
    pub states_s: BTreeMap<String, f64>,
    /// The node's own report.
    pub node: N,
}

/// A report that cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// Missing or unreadable.
    #[error("{file}: cannot read: {source}")]
    Io {
        /// File.
        file: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
    /// Not a report of this kind.
    #[error("{file}: not a process report: {message}")]
    Format {
        /// File.
        file: PathBuf,
        /// What serde said, with the path of the field.
        message: String,
    },
}

/// Reads a report written by a process.
pub fn read<N: DeserializeOwned>(path: &Path) -> Result<ProcessReport<N>, ReportError> {
    let text = std::fs::read_to_string(path).map_err(|source| ReportError::Io {
        file: path.to_path_buf(),
        source,
    })?;
    let de = &mut serde_json::Deserializer::from_str(&text);
    serde_path_to_error::deserialize(de).map_err(|e| ReportError::Format {
        file: path.to_path_buf(),
        message: format!("{}: {}", e.path(), e.inner()),
    })
}
