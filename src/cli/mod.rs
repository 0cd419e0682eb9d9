//! The command line: arguments, logging, exit codes, and one module per subcommand. This is the
//! only place that wires configuration to nodes and buses; everything it calls is the library.
//!
//! Exit codes: 0 success, 1 run-time failure (a bus that failed, a process that died, output
//! that could not be written: a closed pipe, a full disk), 2 bad input (configuration,
//! arguments, DBC).

use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};

use bsg_hil::config::ConfigError;
use bsg_hil::dbc::DbcError;
use bsg_hil::sim;

pub mod bench;
pub mod campaign;
pub mod config_cmd;
pub mod dbc;
pub mod identify;
pub mod monitor;
pub mod monitor_tui;
pub mod plot_drive;
pub mod proc;
pub mod rt_probe;
pub mod sim_cmd;
pub mod sweep;
pub mod tuning;

/// Bad input that is the user's to fix (exit code 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

#[derive(Parser)]
#[command(
    name = "bsg-hil",
    version,
    about = "Hardware-in-the-loop bench for a P0 mild-hybrid belt starter generator",
    after_help = "Logging: RUST_LOG sets the level (error, warn, info, debug; default info), e.g. \
                  RUST_LOG=debug shows every state change."
)]
struct Cli {
    /// Log format on stderr: `human` lines or `json`, one object per line.
    #[arg(long, global = true, value_enum, default_value_t = LogFormat::Human)]
    log_format: LogFormat,
    #[command(subcommand)]
    cmd: Cmd,
}

/// Log line format.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum, Debug)]
pub enum LogFormat {
    /// Human-readable lines.
    Human,
    /// One JSON object per line.
    Json,
}

impl LogFormat {
    /// The flag's value, for child processes.
    pub fn as_str(self) -> &'static str {
        match self {
            LogFormat::Human => "human",
            LogFormat::Json => "json",
        }
    }
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a scenario offline, faster than real time, and write trace.csv, summary.json and plots.
    Sim(sim_cmd::SimArgs),
    /// A random fault campaign offline: thousands of fault scenarios (kind, message, time,
    /// duration from a seed) through the offline gateway, every rejection accounted for.
    Campaign(campaign::CampaignArgs),
    /// A scenario over a grid of --set keys (lists, ranges, zipped or crossed), in parallel and
    /// shardable across machines (--shard i/n): one results.csv and results.json; `sweep merge`
    /// joins shards, `sweep plot` draws a summary key against parameters.
    Sweep(sweep::SweepArgs),
    /// Identify the belt's resonances through the inverter (an excitation at idle,
    /// `[ecu.identify]`): Ω0 and Ω02 with bounds, a Bode plot with the fit, the tunings both
    /// designs get from them; offline, or from a bench run's record (--from-run).
    Identify(identify::IdentifyArgs),
    /// The main job: run plant and ECU as real-time processes on a bus, record the bus, and write
    /// the same summary, trace and plots as `sim`, plus timing and a comparison with the offline
    /// sim.
    Bench(bench::BenchArgs),
    /// The plant as a real-time process on a bus (the inverter and engine side).
    Plant(proc::ProcArgs),
    /// The ECU as a real-time process on a bus.
    Ecu(proc::EcuArgs),
    /// The bare fixed-rate loop (the runner with an idle node) and its wake-up latency, as JSON,
    /// to hold the loop against cyclictest.
    RtProbe(rt_probe::ProbeArgs),
    /// DBC tools: check a file, decode candump frames to JSON, encode a frame.
    Dbc {
        #[command(subcommand)]
        cmd: dbc::DbcCmd,
    },
    /// Overlay the drives of several runs (their trace.csv) in one plot like the paper's
    /// Fig. 17: vehicle speed, engine speed, BSG torque and state of charge against time.
    PlotDrive(plot_drive::PlotArgs),
    /// Print the tunings computed for a scenario and their discrete-time stability, as JSON.
    Tuning(tuning::TuningArgs),
    /// Print a scenario as it will run (includes and --set merged, defaults filled, validated),
    /// or with --bounds the bound of every numeric key.
    Config(config_cmd::ConfigArgs),
    /// Listen to a bus and judge every frame against the DBC (rate, jitter, timeouts, E2E,
    /// counters, the mapped roles' values); never sends. JSON lines on stdout, a table on stderr.
    Monitor(monitor::MonitorArgs),
    /// Create a key file for message authentication (`[bus.secoc]`): 16 random bytes as 32 hex
    /// digits, readable by its owner only. Refuses to overwrite a file.
    Keygen {
        /// The file to create.
        file: std::path::PathBuf,
    },
}

/// `bsg-hil keygen FILE`: a new AES-128 key from the kernel's random source, mode 600.
/// Worker threads for `--jobs`: the given number (at least 1), by default one per core.
/// `--jobs`, or every core; 0 is refused (it would run nothing, or quietly one thread).
fn jobs_or_cores(jobs: Option<usize>) -> Result<usize, UsageError> {
    match jobs {
        Some(0) => Err(UsageError(
            "--jobs 0: give 1 or more threads (default: every core)".into(),
        )),
        Some(n) => Ok(n),
        None => Ok(std::thread::available_parallelism().map_or(1, |n| n.get())),
    }
}

fn keygen(file: &std::path::Path) -> anyhow::Result<()> {
    use std::io::{Read, Write};
    use std::os::unix::fs::OpenOptionsExt;
    let mut key = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut key))
        .map_err(|e| anyhow::anyhow!("cannot read /dev/urandom: {e}"))?;
    if let Some(dir) = file.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| anyhow::anyhow!("{}: cannot create: {e}", dir.display()))?;
    }
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(file)
        .map_err(|e| {
            UsageError(format!(
                "{}: cannot create the key file: {e}",
                file.display()
            ))
        })?;
    let hex: String = key.iter().map(|b| format!("{b:02x}")).collect();
    writeln!(f, "{hex}").map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
    crate::errln!("bsg-hil: wrote a new key to {} (mode 600)", file.display());
    Ok(())
}

fn init_logging(format: LogFormat) {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    // Colour only for a terminal: a log redirected to a file stays plain text.
    let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let b = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(tty)
        // A closed stderr (`2>&1 | head`): the subscriber would report it with `eprintln!`,
        // which panics on the same closed stderr.
        .log_internal_errors(false)
        .with_writer(std::io::stderr);
    let _ = match format {
        LogFormat::Human => b.with_target(false).try_init(),
        LogFormat::Json => b.json().flatten_event(true).try_init(),
    };
}

/// Parses the command line, runs it, maps errors to exit codes.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging(cli.log_format);
    match run(cli.cmd, cli.log_format) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            if is_broken_pipe(&e) {
                // The reader went away (`| head`): what was asked was not all delivered.
                crate::errln!("bsg-hil: error: output closed before the end (broken pipe)");
                return ExitCode::from(1);
            }
            crate::errln!("bsg-hil: error: {e:#}");
            if is_input_error(&e) {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}

fn is_input_error(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<ConfigError>().is_some()
            || c.downcast_ref::<DbcError>().is_some()
            || c.downcast_ref::<bsg_hil::config::DbcLoadError>().is_some()
            || c.downcast_ref::<sim::SimError>()
                .is_some_and(sim::SimError::is_input_error)
            || c.downcast_ref::<UsageError>().is_some()
            || c.downcast_ref::<bsg_hil::node::RoleError>().is_some()
            || matches!(
                c.downcast_ref::<bsg_hil::bus::BusError>(),
                Some(bsg_hil::bus::BusError::Spec(_))
            )
    })
}

/// A reader that closed the pipe (`| head`) ends the command with a message and exit 1, never a
/// panic.
fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

fn run(cmd: Cmd, log: LogFormat) -> anyhow::Result<()> {
    match cmd {
        Cmd::Sim(a) => sim_cmd::run(a),
        Cmd::Campaign(a) => campaign::run(a),
        Cmd::Sweep(a) => sweep::run(a),
        Cmd::Identify(a) => identify::run(a),
        Cmd::Bench(a) => bench::bench(a, log),
        Cmd::Plant(a) => proc::plant(a),
        Cmd::Ecu(a) => proc::ecu(a),
        Cmd::RtProbe(a) => rt_probe::run(a),
        Cmd::Dbc { cmd } => dbc::run(cmd),
        Cmd::PlotDrive(a) => plot_drive::run(a),
        Cmd::Tuning(a) => tuning::run(a),
        Cmd::Config(a) => config_cmd::run(a),
        Cmd::Monitor(a) => monitor::run(a),
        Cmd::Keygen { file } => keygen(&file),
    }
}

/// Prints a line to stderr, ignoring a closed stderr (`2>&1 | head`): a message nobody can read
/// is no reason to panic, and the exit code still tells.
#[macro_export]
macro_rules! errln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr().lock(), $($arg)*);
    }};
}

/// [`errln`] without the newline.
#[macro_export]
macro_rules! errw {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stderr().lock(), $($arg)*);
    }};
}

/// Prints a line to stdout, an error (not a panic) if stdout is closed.
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout().lock(), $($arg)*)
    }};
}
