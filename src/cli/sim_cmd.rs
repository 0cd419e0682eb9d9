//! `bsg-hil sim`: a scenario offline, faster than real time; `--bench N` for the real-time
//! factor.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::ValueEnum;

use bsg_hil::config::{Scenario, TuningKind};
use bsg_hil::sim;

use crate::out;

/// Which tunings to run.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum, Debug)]
pub enum TuningArg {
    /// Symmetrical optimum.
    Stiff,
    /// Damping optimum with active damping.
    ActiveDamping,
    /// Run both and write a comparison.
    Both,
}

/// `bsg-hil sim` arguments.
#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// Scenario file (TOML), e.g. config/engine-start.toml.
    pub scenario: PathBuf,
    /// Tuning to run; default: the scenario's `ecu.tuning`. `both` writes DIR/stiff,
    /// DIR/active-damping, comparison.json and comparison.svg.
    #[arg(long, value_enum)]
    pub tuning: Option<TuningArg>,
    /// Override a config key by its dotted name, e.g. --set ecu.cycle_s=0.002 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Output directory.
    #[arg(long, default_value = "target/sim")]
    pub out: PathBuf,
    /// Benchmark instead: run the scenario N times without writing files and print the
    /// real-time factor (simulated s per wall s). N: 1 to 100000.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub bench: Option<u32>,
    /// Go on with a trace of more than a million rows (scenario.duration_s /
    /// sim.trace_period_s); without it such a run is refused before it starts.
    #[arg(long)]
    pub allow_large_output: bool,
    /// Apply a fault scenario (the python-can gateway's format, e.g. tests/faults/bad-crc.toml)
    /// between ECU and plant on the in-process bus, on simulated time; writes faults.jsonl and
    /// faults-account.json (every rejection paired with the fault that explains it). Needs
    /// bus.link = "dbc".
    #[arg(long, value_name = "FILE")]
    pub faults: Option<PathBuf>,
    /// Also write every frame on the in-process bus to DIR/candump.log (candump -l format, the
    /// simulated time from 0, as interface `sim`): what a listener behind the fault gateway sees,
    /// for `dbc decode` or `monitor --tui --log`. Needs bus.link = "dbc".
    #[arg(long)]
    pub bus_log: bool,
}

/// `bsg-hil sim`.
pub fn run(a: SimArgs) -> anyhow::Result<()> {
    let s = Scenario::load(&a.scenario, &a.set)?;
    s.check_output(a.allow_large_output)?;
    let kinds = match a.tuning {
        None => vec![s.ecu.tuning],
        Some(TuningArg::Stiff) => vec![TuningKind::Stiff],
        Some(TuningArg::ActiveDamping) => vec![TuningKind::ActiveDamping],
        Some(TuningArg::Both) => vec![TuningKind::Stiff, TuningKind::ActiveDamping],
    };
    if let Some(n) = a.bench {
        // The benchmark is of the fault-free loop: options it would ignore are refused.
        let ignored = [("--faults", a.faults.is_some()), ("--bus-log", a.bus_log)];
        if let Some((opt, _)) = ignored.iter().find(|x| x.1) {
            return Err(crate::cli::UsageError(format!(
                "--bench times the fault-free run and writes nothing: {opt} does not apply (run \
                 without --bench to apply it)"
            ))
            .into());
        }
        return run_bench(&s, &kinds, n);
    }
    let faults = match &a.faults {
        Some(f) => {
            if s.bus.link != bsg_hil::config::LinkKind::Dbc {
                return Err(crate::cli::UsageError(format!(
                    "--faults acts on frames: {} needs bus.link = \"dbc\"",
                    a.scenario.display()
                ))
                .into());
            }
            Some(crate::cli::campaign::load_faults(&s, f)?)
        }
        None => None,
    };
    if a.bus_log && s.bus.link != bsg_hil::config::LinkKind::Dbc {
        return Err(crate::cli::UsageError(format!(
            "--bus-log records frames: {} needs bus.link = \"dbc\"",
            a.scenario.display()
        ))
        .into());
    }
    run_sim(&s, &kinds, &a.out, faults.as_ref(), a.bus_log)
}

fn run_sim(
    s: &Scenario,
    kinds: &[TuningKind],
    out: &Path,
    faults: Option<&(bsg_hil::dbc::Database, bsg_hil::faults::FaultScenario)>,
    bus_log: bool,
) -> anyhow::Result<()> {
    let ratio = s.ratio();
    let mut runs = Vec::new();
    for &k in kinds {
        let (r, fr) = sim::run_logged(s, k, faults.map(|f| &f.1), bus_log)?;
        let dir = if kinds.len() > 1 {
            out.join(k.as_str())
        } else {
            out.to_path_buf()
        };
        sim::output::write_run(&dir, &r, ratio)
            .with_context(|| format!("writing results to {}", dir.display()))?;
        if bus_log {
            use std::io::Write;
            let path = dir.join("candump.log");
            let mut w = std::io::BufWriter::new(
                std::fs::File::create(&path)
                    .with_context(|| format!("creating {}", path.display()))?,
            );
            for (t, f) in &r.bus_log {
                writeln!(
                    w,
                    "{}",
                    bsg_hil::dbc::candump::format_log_line(*t, "sim", f)
                )
                .with_context(|| format!("writing {}", path.display()))?;
            }
            w.flush()
                .with_context(|| format!("writing {}", path.display()))?;
            out!("  bus log: {} ({} frames)", path.display(), r.bus_log.len())?;
        }
        print_summary(&r.summary, &dir)?;
        if let (Some((db, sc)), Some(fr)) = (faults, &fr) {
            let acc = bsg_hil::faults::account::account(
                db,
                sc,
                &fr.log,
                &fr.verdicts,
                r.summary.simulated_s,
                s.bus.monitor.sync_frames,
            );
            crate::cli::campaign::write_fault_run(&dir, db, sc, &fr.log, &acc)?;
            if let Some(f) = &fr.log.failure {
                // As the gateway: a fault that could not happen voids the run.
                anyhow::bail!(
                    "{}: the fault scenario could not run as written, the run is void: {f}",
                    sc.file.display()
                );
            }
            // Both told when both hold: a campaign's saved scenario (random draws, some of
            // which may never act) is run here to reproduce its disagreement, which must not
            // hide behind the inert faults.
            let mut why = Vec::new();
            if !acc.ok() {
                // As `campaign`: a rejection no fault explains, a frame a fault guaranteed
                // to be rejected accepted, a fault undetected for no accepted reason.
                why.push(format!(
                    "the fault account has {} problem(s) (above; {}/faults-account.json)",
                    acc.problems().len(),
                    dir.display()
                ));
            }
            if !acc.inert.is_empty() {
                why.push(format!(
                    "the fault scenario did not act as written, the run tests nothing of it: {}",
                    acc.inert.join("; ")
                ));
            }
            if !why.is_empty() {
                anyhow::bail!("{}: {}", sc.file.display(), why.join("; and "));
            }
        }
        runs.push(r);
    }
    if let [stiff, ad] = runs.as_slice() {
        let ratio_of = |a: Option<f64>, b: Option<f64>| match (a, b) {
            (Some(a), Some(b)) if b > 0.0 => Some(a / b),
            _ => None,
        };
        // Stiff / active damping per band and window of the band-passed belt torque.
        let by_band =
            |f: fn(&sim::VibrationSummary) -> &std::collections::BTreeMap<String, f64>| {
                f(&stiff.summary.vibration)
                    .iter()
                    .filter_map(|(w, a)| {
                        let b = f(&ad.summary.vibration).get(w)?;
                        (*b > 0.0).then(|| (w.clone(), a / b))
                    })
                    .collect::<std::collections::BTreeMap<String, f64>>()
            };
        let cmp = serde_json::json!({
            "scenario": s.scenario.name,
            "belt_vibration_ratio_stiff_over_ad": {
                "belt_band": by_band(|v| &v.belt_nm),
                "omega0_band": by_band(|v| &v.belt_omega0_nm),
                "omega02_band": by_band(|v| &v.belt_omega02_nm),
            },
            "start_vibration_ratio_stiff_over_ad": ratio_of(stiff.summary.start_vibration_nm, ad.summary.start_vibration_nm),
            "residual_vibration_ratio_stiff_over_ad": ratio_of(stiff.summary.residual_vibration_nm, ad.summary.residual_vibration_nm),
            "stiff": { "start_vibration_nm": stiff.summary.start_vibration_nm, "residual_vibration_nm": stiff.summary.residual_vibration_nm, "t_750rpm_s": stiff.summary.t_750rpm_s, "belt": stiff.summary.belt, "discrete_stable": stiff.summary.tuning.discrete_stable, "discrete_max_root": stiff.summary.tuning.discrete_max_root, "vibration": stiff.summary.vibration },
            "active_damping": { "start_vibration_nm": ad.summary.start_vibration_nm, "residual_vibration_nm": ad.summary.residual_vibration_nm, "t_750rpm_s": ad.summary.t_750rpm_s, "belt": ad.summary.belt, "discrete_stable": ad.summary.tuning.discrete_stable, "discrete_max_root": ad.summary.tuning.discrete_max_root, "vibration": ad.summary.vibration },
        });
        sim::output::write_json(&out.join("comparison.json"), &cmp)?;
        let pair = [
            ("stiff (symmetrical optimum)", stiff),
            ("active damping (damping optimum)", ad),
        ];
        sim::plot::fig8(&out.join("comparison.svg"), &pair, ratio).map_err(anyhow::Error::msg)?;
        if stiff.summary.belt.is_some() {
            sim::plot::slip(&out.join("comparison-slip.svg"), &pair).map_err(anyhow::Error::msg)?;
        }
        out!(
            "stiff / active damping, belt vibration (band-passed belt torque) during the start: {} in the belt band, {} in the Ω0 band, {} in the Ω02 band; after release {}",
            fmt_opt(cmp["start_vibration_ratio_stiff_over_ad"].as_f64()),
            fmt_opt(cmp["belt_vibration_ratio_stiff_over_ad"]["omega0_band"]["start"].as_f64()),
            fmt_opt(cmp["belt_vibration_ratio_stiff_over_ad"]["omega02_band"]["start"].as_f64()),
            fmt_opt(cmp["residual_vibration_ratio_stiff_over_ad"].as_f64())
        )?;
        out!("comparison: {}", out.join("comparison.json").display())?;
        out!("plot:       {}", out.join("comparison.svg").display())?;
    }
    Ok(())
}

/// A figure with two decimals, or n/a.
pub fn fmt_opt(v: Option<f64>) -> String {
    v.map_or("n/a".into(), |v| format!("{v:.2}"))
}

fn print_summary(s: &sim::Summary, dir: &Path) -> std::io::Result<()> {
    out!(
        "{} [{}]: Kc {:.3} N m s/rad, Tc {:.2} ms, T_sigma {:.3} ms, stable at cycle: {} (|z|max {:.3}); t_750rpm {}; belt vibration (4-40 Hz) start {} N m, after release {} N m; inverter above the belt band {} N m, saturated {:.0} % of the start; idle held: {}; real-time factor {:.0}x",
        s.scenario,
        s.tuning.kind.as_str(),
        s.tuning.kc_nms_rad,
        s.tuning.tc_s * 1e3,
        s.tuning.t_sigma_s * 1e3,
        s.tuning.discrete_stable,
        s.tuning.discrete_max_root,
        s.t_750rpm_s
            .map_or("never reached".into(), |t| format!("{t:.3} s")),
        fmt_opt(s.start_vibration_nm),
        fmt_opt(s.residual_vibration_nm),
        fmt_opt(s.vibration.bsg_torque_above_band_nm.get("start").copied()),
        100.0 * s.vibration.saturated_fraction_start,
        s.idle_held,
        s.realtime_factor
    )?;
    for w in &s.warnings {
        out!("  warning: {w}")?;
    }
    out!(
        "  wrote {}/{{trace.csv,summary.json,plot.svg}}",
        dir.display()
    )
}

fn run_bench(s: &Scenario, kinds: &[TuningKind], n: u32) -> anyhow::Result<()> {
    for &k in kinds {
        let mut factors = Vec::new();
        for _ in 0..n {
            factors.push(sim::run(s, k)?.summary.realtime_factor);
        }
        factors.sort_by(f64::total_cmp);
        let median = factors[factors.len() / 2];
        out!(
            "bench {} [{}]: {} runs of {} s simulated, real-time factor median {:.0}x, min {:.0}x, max {:.0}x (single thread, substep {} Hz)",
            s.scenario.name,
            k.as_str(),
            n,
            s.scenario.duration_s,
            median,
            factors[0],
            factors[factors.len() - 1],
            s.sim.substep_hz
        )?;
    }
    Ok(())
}
