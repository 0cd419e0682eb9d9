//! `bsg-hil sweep`: a scenario over a grid of `--set` keys, sharded and in parallel;
//! `sweep merge` joins shards; `sweep plot` draws one summary key against parameters.

use std::path::PathBuf;

use anyhow::Context;

use bsg_hil::sweep::{self, grid::Grid, grid::Shard, plot::PlotSpec};

use crate::cli::UsageError;
use crate::out;

/// `bsg-hil sweep` arguments.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SweepArgs {
    /// Scenario file (TOML), e.g. config/engine-start.toml.
    #[arg(required = true)]
    pub scenario: Option<PathBuf>,
    /// Grid file (TOML): `[[axis]]` tables of keys and values (README "Sweeps").
    #[arg(long, required = true)]
    pub grid: Option<PathBuf>,
    /// Worker threads (default: every core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Run only shard i of n (1-based): the points k with k mod n = i − 1. For a CI matrix or
    /// a Slurm array; join the shards' outputs with `sweep merge`.
    #[arg(long, value_name = "i/n")]
    pub shard: Option<String>,
    /// Override a config key for every point, before the grid's keys (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Output directory: results.csv, results.json.
    #[arg(long, default_value = "target/sweep")]
    pub out: PathBuf,
    /// Merge or plot instead.
    #[command(subcommand)]
    pub cmd: Option<SweepCmd>,
}

/// `sweep merge`, `sweep plot`.
#[derive(Debug, clap::Subcommand)]
pub enum SweepCmd {
    /// Join the results of shards of one sweep (their directories or results.json files) into
    /// one results.csv and results.json; refuses shards of different sweeps, conflicting rows
    /// and (without --partial) missing points.
    Merge {
        /// The shards' output directories.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Output directory.
        #[arg(long, default_value = "target/sweep")]
        out: PathBuf,
        /// Write what there is even if points are missing.
        #[arg(long)]
        partial: bool,
    },
    /// Plot one summary key against one parameter, one line per value of another (--by).
    Plot {
        /// A sweep's output directory (or its results.json).
        dir: PathBuf,
        /// The summary key (a column of results.csv), e.g. start_vibration_nm.
        #[arg(long)]
        y: String,
        /// A numeric parameter of the grid for the x axis.
        #[arg(long)]
        x: String,
        /// A second parameter: one line per value.
        #[arg(long)]
        by: Option<String>,
        /// Hold another parameter at one value (as written in results.csv), repeatable.
        #[arg(long = "where", value_name = "KEY=VALUE")]
        filter: Vec<String>,
        /// The SVG to write (default: DIR/plot-Y.svg).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

/// `bsg-hil sweep`.
pub fn run(a: SweepArgs) -> anyhow::Result<()> {
    match a.cmd {
        Some(SweepCmd::Merge { dirs, out, partial }) => merge(&dirs, &out, partial),
        Some(SweepCmd::Plot {
            dir,
            y,
            x,
            by,
            filter,
            out,
        }) => plot(dir, y, x, by, filter, out),
        None => {
            let (Some(scenario), Some(grid_file)) = (a.scenario, a.grid) else {
                return Err(UsageError("sweep needs a SCENARIO and --grid FILE".into()).into());
            };
            let grid = Grid::load(&grid_file).map_err(|e| UsageError(e.to_string()))?;
            let shard = match &a.shard {
                Some(s) => Shard::parse(s).map_err(|e| UsageError(e.to_string()))?,
                None => Shard::ALL,
            };
            let jobs = crate::cli::jobs_or_cores(a.jobs)?;
            let spec = sweep::SweepSpec {
                scenario,
                base_set: a.set,
                grid_file,
                grid,
                shard,
            };
            let n = spec.grid.len();
            let mine = shard.points(n).count();
            let o = match sweep::run(&spec, jobs) {
                Ok(o) => o,
                Err(errs) => {
                    for e in &errs {
                        crate::errln!("bsg-hil: sweep: {e}");
                    }
                    let msg = format!(
                        "{} of the shard's {mine} points failed; no results written",
                        errs.len()
                    );
                    if errs.iter().all(|e| e.is_input_error()) {
                        return Err(UsageError(msg).into());
                    }
                    anyhow::bail!(msg);
                }
            };
            o.results
                .write(&a.out)
                .with_context(|| format!("writing results to {}", a.out.display()))?;
            let cost = serde_json::json!({
                "points": mine,
                "grid_points": n,
                "shard": shard.to_string(),
                "jobs": o.jobs,
                "wall_s": o.wall_s,
            });
            bsg_hil::sim::output::write_json(&a.out.join("sweep-run.json"), &cost)?;
            out!(
                "sweep {}: shard {shard} of a {n}-point grid: {mine} runs in {:.2} s on {} thread{} ({:.1} runs per s)",
                spec.scenario.display(),
                o.wall_s,
                o.jobs,
                if o.jobs == 1 { "" } else { "s" },
                mine as f64 / o.wall_s.max(1e-9)
            )?;
            out!(
                "  wrote {}/{{results.csv,results.json}} ({} summary keys per row)",
                a.out.display(),
                sweep::summary_keys(&o.results.rows).len()
            )?;
            Ok(())
        }
    }
}

fn merge(dirs: &[PathBuf], out: &std::path::Path, partial: bool) -> anyhow::Result<()> {
    let r = sweep::results::merge(dirs, partial).map_err(|e| UsageError(e.to_string()))?;
    r.write(out)
        .with_context(|| format!("writing {}", out.display()))?;
    out!(
        "merged {} inputs: {} of {} points; wrote {}/{{results.csv,results.json}}",
        dirs.len(),
        r.rows.len(),
        r.grid.len(),
        out.display()
    )?;
    Ok(())
}

fn plot(
    dir: PathBuf,
    y: String,
    x: String,
    by: Option<String>,
    filter: Vec<String>,
    out: Option<PathBuf>,
) -> anyhow::Result<()> {
    let r = sweep::results::merge(std::slice::from_ref(&dir), true)
        .map_err(|e| UsageError(e.to_string()))?;
    let filter = filter
        .iter()
        .map(|f| {
            f.split_once('=')
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .ok_or_else(|| UsageError(format!("--where `{f}`: expected KEY=VALUE")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let base = if dir.is_dir() {
        dir.clone()
    } else {
        dir.parent().map(PathBuf::from).unwrap_or_default()
    };
    let file =
        out.unwrap_or_else(|| base.join(format!("plot-{}.svg", y.replace(['/', '\\'], "_"))));
    let spec = PlotSpec { y, x, by, filter };
    sweep::plot::series(&r, &spec).map_err(UsageError)?;
    sweep::plot::draw(&file, &r, &spec).map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
    out!("plot: {}", file.display())?;
    Ok(())
}
