//! `bsg-hil`: the command-line edge of the bench. Everything here is I/O and argument handling;
//! the models live in the library. Exit codes: 0 success, 1 run-time failure, 2 bad input
//! (configuration, arguments).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};

use bsg_hil::config::{ConfigError, Scenario, TuningKind};
use bsg_hil::dbc::DbcError;
use bsg_hil::sim;

mod bench_cmd;
mod dbc_cmd;
mod hil_cmd;

#[derive(Parser)]
#[command(
    name = "bsg-hil",
    version,
    about = "Hardware-in-the-loop bench for a P0 mild-hybrid belt starter generator"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum TuningArg {
    Stiff,
    ActiveDamping,
    /// Run both and write a comparison.
    Both,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a scenario offline, faster than real time, and write trace.csv, summary.json and plots.
    Sim {
        /// Scenario file (TOML), e.g. config/engine-start.toml.
        scenario: PathBuf,
        /// Tuning to run; default: the scenario's `ecu.tuning`. `both` writes DIR/stiff,
        /// DIR/active-damping, comparison.json and comparison.svg.
        #[arg(long, value_enum)]
        tuning: Option<TuningArg>,
        /// Override a config key by its dotted name, e.g. --set ecu.cycle_s=0.002 (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Output directory.
        #[arg(long, default_value = "target/sim")]
        out: PathBuf,
        /// Benchmark instead: run the scenario N times without writing files and print the
        /// real-time factor (simulated s per wall s).
        #[arg(long, value_name = "N")]
        bench: Option<u32>,
    },
    /// The main job: run plant and ECU as real-time processes on a CAN interface, record the
    /// bus, and write the same summary, trace and plots as `sim`, plus timing and a comparison
    /// with the offline sim.
    Bench(bench_cmd::BenchArgs),
    /// The plant as a real-time process on a CAN interface (the inverter and engine side).
    Plant(hil_cmd::ProcArgs),
    /// The ECU as a real-time process on a CAN interface.
    Ecu {
        #[command(flatten)]
        args: hil_cmd::ProcArgs,
        /// Tuning; default: the scenario's.
        #[arg(long, value_enum)]
        tuning: Option<TuningKind>,
    },
    /// The bare fixed-rate loop with its wake-up latency statistics, as JSON (to hold the loop
    /// against cyclictest).
    RtProbe {
        /// Loop rate.
        #[arg(long, default_value_t = 1000.0)]
        rate_hz: f64,
        /// Duration.
        #[arg(long, default_value_t = 10.0)]
        duration_s: f64,
        /// SCHED_FIFO priority.
        #[arg(long)]
        fifo: Option<i32>,
        /// Lock memory.
        #[arg(long)]
        mlockall: bool,
    },
    /// DBC tools: check a file, decode candump frames to JSON, encode a frame.
    Dbc {
        #[command(subcommand)]
        cmd: DbcCmd,
    },
    /// Overlay the drives of several runs (their trace.csv) in one plot like the paper's
    /// Fig. 17: vehicle speed, engine speed, BSG torque and state of charge against time.
    PlotDrive {
        /// Output SVG.
        #[arg(long)]
        out: PathBuf,
        /// Run directories (each with trace.csv), as written by `sim` or `bench`.
        #[arg(required = true)]
        runs: Vec<PathBuf>,
    },
    /// Print the tunings computed for a scenario and their discrete-time stability, as JSON.
    Tuning {
        /// Scenario file (TOML).
        scenario: PathBuf,
        /// Override a config key (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
}

#[derive(Subcommand)]
enum DbcCmd {
    /// Load and validate DBC files; print messages, signals, cycle times and bus load.
    /// Exit 0 if every file is usable, else 2 with the file and line.
    Check {
        /// DBC files.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Print one JSON object per file instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Decode candump frames (`123#DEADBEEF`, or candump log/screen lines on stdin) to JSON lines.
    Decode {
        /// The DBC.
        #[arg(long)]
        dbc: PathBuf,
        /// Frames; none: read lines from stdin.
        frames: Vec<String>,
    },
    /// Encode one frame and print it in candump format (`ID#DATA`). Signals not named are 0;
    /// the E2E counter is as given (default 0) and the CRC is computed.
    Encode {
        /// The DBC.
        #[arg(long)]
        dbc: PathBuf,
        /// Message name.
        message: String,
        /// SIGNAL=VALUE (a number or a value-table label).
        signals: Vec<String>,
        /// Take every value as given, E2E CRC included (no protection filled in).
        #[arg(long)]
        raw: bool,
    },
    /// Benchmark: per-frame cost of encode + E2E + monitor + decode over the DBC's cyclic
    /// messages, printed with a reference measured in the same run.
    Bench {
        /// The DBC.
        #[arg(long, default_value = "dbc/bsg_p0.dbc")]
        dbc: PathBuf,
        /// Frames to process.
        #[arg(long, default_value_t = 2_000_000)]
        frames: u64,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("bsg-hil: error: {e:#}");
            if e.chain().any(|c| {
                c.downcast_ref::<ConfigError>().is_some()
                    || c.downcast_ref::<DbcError>().is_some()
                    || c.downcast_ref::<sim::SimError>()
                        .is_some_and(sim::SimError::is_input_error)
                    || c.downcast_ref::<dbc_cmd::UsageError>().is_some()
            }) {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Sim {
            scenario,
            tuning,
            set,
            out,
            bench,
        } => {
            let s = Scenario::load(&scenario, &set)?;
            let kinds = match tuning {
                None => vec![s.ecu.tuning],
                Some(TuningArg::Stiff) => vec![TuningKind::Stiff],
                Some(TuningArg::ActiveDamping) => vec![TuningKind::ActiveDamping],
                Some(TuningArg::Both) => vec![TuningKind::Stiff, TuningKind::ActiveDamping],
            };
            if let Some(n) = bench {
                return run_bench(&s, &kinds, n.max(1));
            }
            run_sim(&s, &kinds, &out)
        }
        Cmd::Bench(a) => bench_cmd::bench(a),
        Cmd::Plant(a) => hil_cmd::plant(a),
        Cmd::Ecu { args, tuning } => hil_cmd::ecu(args, tuning),
        Cmd::RtProbe {
            rate_hz,
            duration_s,
            fifo,
            mlockall,
        } => hil_cmd::rt_probe(rate_hz, duration_s, fifo, mlockall),
        Cmd::Dbc { cmd } => match cmd {
            DbcCmd::Check { files, json } => dbc_cmd::check(&files, json),
            DbcCmd::Decode { dbc, frames } => dbc_cmd::decode(&dbc, &frames),
            DbcCmd::Encode {
                dbc,
                message,
                signals,
                raw,
            } => dbc_cmd::encode(&dbc, &message, &signals, raw),
            DbcCmd::Bench { dbc, frames } => dbc_cmd::bench(&dbc, frames.max(1)),
        },
        Cmd::PlotDrive { out, runs } => {
            let mut loaded = Vec::new();
            for dir in &runs {
                let (trace, _) = sim::output::read_trace_csv(&dir.join("trace.csv"), 1.0)
                    .with_context(|| format!("reading {}", dir.join("trace.csv").display()))?;
                if trace.iter().all(|r| r.vehicle_speed_kmh == 0.0) {
                    anyhow::bail!("{}: no vehicle in this run", dir.display());
                }
                let name = dir
                    .file_name()
                    .map_or("run".into(), |n| n.to_string_lossy().into_owned());
                loaded.push((name, trace));
            }
            let refs: Vec<(&str, &[sim::TraceRow])> = loaded
                .iter()
                .map(|(n, t)| (n.as_str(), t.as_slice()))
                .collect();
            sim::plot::drive(&out, &refs).map_err(anyhow::Error::msg)?;
            println!("plot: {}", out.display());
            Ok(())
        }
        Cmd::Tuning { scenario, set } => {
            let s = Scenario::load(&scenario, &set)?;
            let mut v = Vec::new();
            for k in [TuningKind::Stiff, TuningKind::ActiveDamping] {
                v.push(bsg_hil::ecu::tuning::compute(&s, k)?);
            }
            println!("{}", serde_json::to_string_pretty(&v)?);
            Ok(())
        }
    }
}

fn run_sim(s: &Scenario, kinds: &[TuningKind], out: &Path) -> anyhow::Result<()> {
    let ratio = s.ratio();
    let mut runs = Vec::new();
    for &k in kinds {
        let r = sim::run(s, k)?;
        let dir = if kinds.len() > 1 {
            out.join(k.as_str())
        } else {
            out.to_path_buf()
        };
        sim::output::write_run(&dir, &r, ratio)
            .with_context(|| format!("writing results to {}", dir.display()))?;
        print_summary(&r.summary, &dir);
        runs.push(r);
    }
    if let [stiff, ad] = runs.as_slice() {
        let ratio_of = |a: Option<f64>, b: Option<f64>| match (a, b) {
            (Some(a), Some(b)) if b > 0.0 => Some(a / b),
            _ => None,
        };
        let cmp = serde_json::json!({
            "scenario": s.scenario.name,
            "start_vibration_ratio_stiff_over_ad": ratio_of(stiff.summary.start_vibration_nm, ad.summary.start_vibration_nm),
            "residual_vibration_ratio_stiff_over_ad": ratio_of(stiff.summary.residual_vibration_nm, ad.summary.residual_vibration_nm),
            "stiff": { "start_vibration_nm": stiff.summary.start_vibration_nm, "residual_vibration_nm": stiff.summary.residual_vibration_nm, "t_750rpm_s": stiff.summary.t_750rpm_s, "belt": stiff.summary.belt, "discrete_stable": stiff.summary.tuning.discrete_stable, "discrete_max_root": stiff.summary.tuning.discrete_max_root },
            "active_damping": { "start_vibration_nm": ad.summary.start_vibration_nm, "residual_vibration_nm": ad.summary.residual_vibration_nm, "t_750rpm_s": ad.summary.t_750rpm_s, "belt": ad.summary.belt, "discrete_stable": ad.summary.tuning.discrete_stable, "discrete_max_root": ad.summary.tuning.discrete_max_root },
        });
        sim::output::write_json(&out.join("comparison.json"), &cmp)?;
        sim::plot::fig8(
            &out.join("comparison.svg"),
            &[
                ("stiff (symmetrical optimum)", stiff),
                ("active damping (damping optimum)", ad),
            ],
            ratio,
        )
        .map_err(anyhow::Error::msg)?;
        if stiff.summary.belt.is_some() {
            sim::plot::slip(
                &out.join("comparison-slip.svg"),
                &[
                    ("stiff (symmetrical optimum)", stiff),
                    ("active damping (damping optimum)", ad),
                ],
            )
            .map_err(anyhow::Error::msg)?;
        }
        println!(
            "stiff / active damping: start vibration ratio {}, residual ratio {}",
            fmt_opt(cmp["start_vibration_ratio_stiff_over_ad"].as_f64()),
            fmt_opt(cmp["residual_vibration_ratio_stiff_over_ad"].as_f64())
        );
        println!("comparison: {}", out.join("comparison.json").display());
        println!("plot:       {}", out.join("comparison.svg").display());
    }
    Ok(())
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or("n/a".into(), |v| format!("{v:.2}"))
}

fn print_summary(s: &sim::Summary, dir: &Path) {
    println!(
        "{} [{}]: Kc {:.3} N m s/rad, Tc {:.2} ms, T_sigma {:.3} ms, stable at cycle: {} (|z|max {:.3}); t_750rpm {} s; start vibration {} N m; residual {} N m; idle held: {}; real-time factor {:.0}x",
        s.scenario,
        s.tuning.kind.as_str(),
        s.tuning.kc_nms_rad,
        s.tuning.tc_s * 1e3,
        s.tuning.t_sigma_s * 1e3,
        s.tuning.discrete_stable,
        s.tuning.discrete_max_root,
        s.t_750rpm_s.map_or("never".into(), |t| format!("{t:.3}")),
        fmt_opt(s.start_vibration_nm),
        fmt_opt(s.residual_vibration_nm),
        s.idle_held,
        s.realtime_factor
    );
    for w in &s.warnings {
        println!("  warning: {w}");
    }
    println!(
        "  wrote {}/{{trace.csv,summary.json,plot.svg}}",
        dir.display()
    );
}

fn run_bench(s: &Scenario, kinds: &[TuningKind], n: u32) -> anyhow::Result<()> {
    for &k in kinds {
        let mut factors = Vec::new();
        for _ in 0..n {
            factors.push(sim::run(s, k)?.summary.realtime_factor);
        }
        factors.sort_by(f64::total_cmp);
        let median = factors[factors.len() / 2];
        println!(
            "bench {} [{}]: {} runs of {} s simulated, real-time factor median {:.0}x, min {:.0}x, max {:.0}x (single thread, substep {} Hz)",
            s.scenario.name,
            k.as_str(),
            n,
            s.scenario.duration_s,
            median,
            factors[0],
            factors[factors.len() - 1],
            s.sim.substep_hz
        );
    }
    Ok(())
}
