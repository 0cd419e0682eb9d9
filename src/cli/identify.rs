//! `bsg-hil identify`: excite the belt through the inverter (`[ecu.identify]`), identify Ω0 and
//! Ω02 from the ECU's own record, propose the tunings, and on request write the `[ecu.assumed]`
//! override a scenario includes. Offline by default; `--from-run DIR` analyses a bench run's
//! `ecu-trace.csv` (over vcan, the VM's CAN controllers or a real inverter).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;

use bsg_hil::config::{LinkKind, Scenario};
use bsg_hil::ident;

use crate::cli::UsageError;
use crate::out;

/// `bsg-hil identify` arguments.
#[derive(Debug, clap::Args)]
pub struct IdentifyArgs {
    /// Scenario file with an `[ecu.identify]` table, e.g. config/identify.toml.
    pub scenario: PathBuf,
    /// Output directory: identify.json and bode.svg.
    #[arg(long, default_value = "target/identify")]
    pub out: PathBuf,
    /// Analyse the run in DIR (its ecu-trace.csv, written by `bsg-hil bench` or `bsg-hil ecu`)
    /// instead of simulating one.
    #[arg(long, value_name = "DIR")]
    pub from_run: Option<PathBuf>,
    /// Write the identified plant as an `[ecu.assumed]` table to FILE, for a scenario to
    /// `include` after review. Refuses to overwrite a file.
    #[arg(long, value_name = "FILE")]
    pub write_tuning: Option<PathBuf>,
    /// Override a config key by its dotted name (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Benchmark: simulate and identify N times, print the median times (no files written).
    #[arg(long, value_name = "N")]
    pub bench: Option<u32>,
}

/// `bsg-hil identify`.
pub fn run(a: IdentifyArgs) -> anyhow::Result<()> {
    let s = Scenario::load(&a.scenario, &a.set)?;
    let Some(cfg) = s.ecu.identify.clone() else {
        return Err(UsageError(format!(
            "{}: key ecu.identify: missing: the scenario must say how to excite the belt (config/README.md, [ecu.identify])",
            a.scenario.display()
        ))
        .into());
    };
    if let Some(f) = a.write_tuning.as_ref().filter(|f| f.exists()) {
        return Err(UsageError(format!(
            "{}: exists; --write-tuning never overwrites a file (remove it, or name another)",
            f.display()
        ))
        .into());
    }
    if a.from_run.is_none() && s.bus.link != LinkKind::Dbc {
        return Err(UsageError(format!(
            "{}: key bus.link: identification runs the ECU node over the DBC link (bus.link = \"dbc\")",
            a.scenario.display()
        ))
        .into());
    }
    if let Some(n) = a.bench {
        let (mut sim_s, mut id_s) = (Vec::new(), Vec::new());
        for _ in 0..n.max(1) {
            let t = Instant::now();
            let r = bsg_hil::sim::run(&s, s.ecu.tuning)?;
            sim_s.push(t.elapsed().as_secs_f64());
            let t = Instant::now();
            ident::identify(&s, &r.ecu_trace)?;
            id_s.push(t.elapsed().as_secs_f64());
        }
        let med = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        out!(
            "bench identify {}: {} runs; a {} s {:?} excitation ({} s simulated): simulation {:.3} s, identification {:.3} s, together {:.3} s (medians, one thread)",
            s.scenario.name,
            n.max(1),
            cfg.duration_s,
            cfg.signal,
            s.scenario.duration_s,
            med(&mut sim_s.clone()),
            med(&mut id_s.clone()),
            med(&mut sim_s.iter().zip(&id_s).map(|(a, b)| a + b).collect())
        )?;
        return Ok(());
    }
    // Offline: why the ECU stopped early, if it did.
    let mut disarmed: Option<String> = None;
    let (rows, source) = match &a.from_run {
        Some(dir) => {
            let f = dir.join("ecu-trace.csv");
            let (rows, bad) = bsg_hil::trace::read_ecu_csv(&f).map_err(|e| {
                UsageError(format!(
                    "{}: cannot read the run's ECU record: {e} (--from-run takes the --out directory of bsg-hil bench or bsg-hil ecu)",
                    f.display()
                ))
            })?;
            if bad > 0 {
                crate::errln!(
                    "bsg-hil: identify: {bad} rows of {} did not parse and were skipped",
                    f.display()
                );
            }
            if rows.iter().all(|r| r.excitation_nm == 0.0) {
                return Err(UsageError(format!(
                    "{}: no excitation in this record (was the run made with a scenario with [ecu.identify]?)",
                    f.display()
                ))
                .into());
            }
            (rows, f.display().to_string())
        }
        None => {
            let r = bsg_hil::sim::run(&s, s.ecu.tuning)?;
            disarmed = r
                .summary
                .bus
                .as_ref()
                .and_then(|b| b.ecu.disarm_reason.clone());
            (
                r.ecu_trace,
                format!("an offline run of {}", a.scenario.display()),
            )
        }
    };
    let id = ident::identify(&s, &rows).map_err(|e| match &disarmed {
        // The ECU's envelope (envelope.max_torque_time_s, ...) ended the record early: the
        // likely cause, said.
        Some(why) => anyhow::anyhow!(
            "{e}; the ECU disarmed ({why}) at {:.3} s: its envelope bounds the excitation (config/README.md, [envelope])",
            rows.last().map_or(0.0, |r| r.t_s)
        ),
        None => e.into(),
    })?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    bsg_hil::sim::output::write_json(&a.out.join("identify.json"), &id)
        .with_context(|| format!("writing {}", a.out.display()))?;
    ident::bode::plot(&a.out.join("bode.svg"), &id, &ident::known(&s))
        .map_err(anyhow::Error::msg)?;
    out!(
        "identified from {source}: Ω02 {:.2} ± {:.2} rad/s (design {:.2}), Ω0 {:.2} ± {:.2} rad/s (design {:.2}); belt k_L {:.0} ± {:.0} N/m, d_L {:.2} ± {:.2} N s/m (ζ {:.4}); loop delay {:.2} ms; coherence mean {:.2}, min {:.2}; {} bins, analysis {:.3} s",
        id.omega02_rad_s,
        id.omega02_rad_s_ci95,
        id.assumed_omega02_rad_s,
        id.omega0_rad_s,
        id.omega0_rad_s_ci95,
        id.assumed_omega0_rad_s,
        id.belt_stiffness_n_m,
        id.belt_stiffness_n_m_ci95,
        id.belt_damping_n_s_m,
        id.belt_damping_n_s_m_ci95,
        id.zeta_belt,
        id.loop_delay_s * 1e3,
        id.coherence_mean,
        id.coherence_min,
        id.fit.bins,
        id.analysis_s
    )?;
    for (name, t) in [
        ("stiff", &id.tunings.stiff),
        ("active-damping", &id.tunings.active_damping),
    ] {
        out!(
            "  tuning {name} from the identified plant: Kc {:.4} N m s/rad, Tc {:.2} ms; stable at the loop: {} (|z|max {:.3})",
            t.kc_nms_rad,
            t.tc_s * 1e3,
            t.discrete_stable,
            t.discrete_max_root
        )?;
    }
    for w in &id.warnings {
        out!("  warning: {w}")?;
    }
    out!("  wrote {}/{{identify.json,bode.svg}}", a.out.display())?;
    if let Some(f) = &a.write_tuning {
        use std::io::Write;
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(f)
            .map_err(|e| {
                UsageError(format!(
                    "{}: cannot create: {e} (it is never overwritten)",
                    f.display()
                ))
            })?;
        file.write_all(ident::assumed_toml(&id, &source).as_bytes())
            .with_context(|| format!("writing {}", f.display()))?;
        out!(
            "  wrote {}: [ecu.assumed] from these values; nothing is applied until a scenario includes it",
            f.display()
        )?;
    }
    Ok(())
}
