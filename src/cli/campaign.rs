//! `bsg-hil campaign`: random fault scenarios offline, each accounted for; and `sim --faults`'s
//! output of one scenario.

use std::path::{Path, PathBuf};

use anyhow::Context;

use bsg_hil::config::Scenario;
use bsg_hil::faults::account::Account;
use bsg_hil::faults::campaign::{self, Outcome};
use bsg_hil::faults::hub::{Entry, HubLog};
use bsg_hil::faults::FaultScenario;

use crate::cli::UsageError;
use crate::out;

/// `bsg-hil campaign` arguments.
#[derive(Debug, clap::Args)]
pub struct CampaignArgs {
    /// Scenario file (TOML) with `bus.link = "dbc"`, e.g. config/engine-start.toml.
    pub scenario: PathBuf,
    /// Random fault scenarios to run (at least 1).
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(1..))]
    pub count: u64,
    /// The campaign's seed: scenario k's seed is derived from it and k.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Run only the scenario of this seed (as printed for a disagreement), with its account.
    #[arg(long, value_name = "SEED")]
    pub scenario_seed: Option<u64>,
    /// Faults per scenario: 1 to this many (at most 1000).
    #[arg(long, default_value_t = 2)]
    pub max_faults: usize,
    /// Worker threads (default: every core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Run only shard i of n (1-based): the scenarios k with k mod n = i − 1, as `sweep
    /// --shard` splits a grid (a CI matrix or a Slurm array runs one shard per job).
    #[arg(long, value_name = "i/n")]
    pub shard: Option<String>,
    /// Override a config key by its dotted name (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Where disagreeing scenarios and campaign.json are written.
    #[arg(long, default_value = "target/campaign")]
    pub out: PathBuf,
}

/// The largest `--max-faults`: a bound, as for every number the bench reads (a million drew a
/// scenario that filled 5 GB before it ran).
pub const MAX_FAULTS: usize = 1000;

/// `bsg-hil campaign`.
pub fn run(a: CampaignArgs) -> anyhow::Result<()> {
    if !(1..=MAX_FAULTS).contains(&a.max_faults) {
        return Err(UsageError(format!(
            "--max-faults {}: 1 to {MAX_FAULTS} (each scenario draws 1 to this many faults; the \
             account keeps every frame each one touched, and beyond a few hundred in a run of \
             seconds the faults only hide one another)",
            a.max_faults
        ))
        .into());
    }
    let s = Scenario::load(&a.scenario, &a.set)?;
    if s.bus.link != bsg_hil::config::LinkKind::Dbc {
        return Err(UsageError(format!(
            "{}: key bus.link: a fault campaign acts on frames: it needs bus.link = \"dbc\"",
            a.scenario.display()
        ))
        .into());
    }
    let db = s.load_dbc()?;
    let kind = s.ecu.tuning;
    let targets = campaign::targets(&s, kind, &db).map_err(anyhow::Error::msg)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let dir = a.out.clone();
    let save = |o: &Outcome| {
        let f = dir.join(format!("seed-{}.toml", o.seed));
        let _ = std::fs::write(&f, &o.toml);
    };
    if let Some(sd) = a.scenario_seed {
        let text = campaign::random_scenario(sd, &db, &targets, a.max_faults);
        let o = campaign::run_one(&s, kind, &db, sd, &text);
        save(&o);
        out!("{}", o.toml.trim_end())?;
        if let Some(acc) = &o.account {
            out!("{}", serde_json::to_string_pretty(acc)?)?;
        }
        for p in &o.problems {
            out!("disagreement: {p}")?;
        }
        if o.problems.is_empty() {
            return Ok(());
        }
        anyhow::bail!("scenario seed {sd} disagrees");
    }
    let jobs = crate::cli::jobs_or_cores(a.jobs)?;
    let scenario = a.scenario.display().to_string();
    let shard = match &a.shard {
        Some(x) => bsg_hil::sweep::grid::Shard::parse(x).map_err(|e| UsageError(e.to_string()))?,
        None => bsg_hil::sweep::grid::Shard::ALL,
    };
    let r = campaign::campaign(
        &s,
        kind,
        &db,
        &targets,
        campaign::CampaignSpec {
            seed: a.seed,
            count: a.count,
            max_faults: a.max_faults,
            jobs,
            shard,
        },
        &|o: &Outcome| {
            save(o);
            crate::errln!(
                "bsg-hil: campaign: scenario seed {} disagrees: {}\n  reproduce: {}  (file: {})",
                o.seed,
                o.problems.join("; "),
                reproduce(&scenario, o.seed, &a.set, a.max_faults),
                dir.join(format!("seed-{}.toml", o.seed)).display()
            );
        },
    );
    bsg_hil::sim::output::write_json(&a.out.join("campaign.json"), &r)
        .with_context(|| format!("writing {}", a.out.display()))?;
    out!(
        "campaign {} seed {} shard {}: {} scenarios in {:.1} s on {} threads ({:.0} per s): {} fault events; {} rejections, unknown IDs and timeouts, {} explained by a fault, {} unexplained; {} disagreements",
        s.scenario.name,
        a.seed,
        r.shard,
        r.scenarios,
        r.wall_s,
        r.jobs,
        r.scenarios as f64 / r.wall_s.max(1e-9),
        r.events,
        r.rejections,
        r.explained,
        r.rejections - r.explained,
        r.disagreements.len()
    )?;
    // Scenarios with the kind; its faults (a scenario may draw several); their events; faults
    // detected, undetected for an accepted reason (below), and never acted.
    out!(
        "{:<16} {:>9} {:>7} {:>8} {:>9} {:>11} {:>12}",
        "kind",
        "scenarios",
        "faults",
        "events",
        "detected",
        "undetected",
        "never acted"
    )?;
    for (k, [n, ev, det, und, faults, inert]) in &r.by_kind {
        out!("{k:<16} {n:>9} {faults:>7} {ev:>8} {det:>9} {und:>11} {inert:>12}")?;
    }
    for (why, n) in &r.undetected_reasons {
        out!("  undetected as expected, {n}x: {why}")?;
    }
    out!("report: {}", a.out.join("campaign.json").display())?;
    if !r.disagreements.is_empty() {
        anyhow::bail!(
            "{} of {} scenarios disagree (first seed {}): see above",
            r.disagreements.len(),
            r.scenarios,
            r.disagreements[0].0
        );
    }
    Ok(())
}

/// Loads `--faults FILE` against the scenario's DBC (exit 2 on any error in it); returns the
/// DBC too, for the account and the log.
pub fn load_faults(
    s: &Scenario,
    file: &Path,
) -> anyhow::Result<(bsg_hil::dbc::Database, FaultScenario)> {
    let db = s.load_dbc()?;
    let sc = FaultScenario::load(file, &db).map_err(|e| UsageError(e.to_string()))?;
    sc.check_run(&db, s.scenario.duration_s, &s.resolve_roles(&db)?)
        .map_err(|e| UsageError(e.to_string()))?;
    Ok((db, sc))
}

/// Writes a run's fault log as JSON lines (one per fault event) and its account; prints a line.
pub fn write_fault_run(
    dir: &Path,
    db: &bsg_hil::dbc::Database,
    sc: &FaultScenario,
    log: &HubLog,
    acc: &Account,
) -> anyhow::Result<()> {
    use std::io::Write;
    let path = dir.join("faults.jsonl");
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?,
    );
    for e in &log.entries {
        if let Entry::Event {
            t_s,
            fault,
            what,
            to,
            msg,
        } = e
        {
            let line = serde_json::json!({
                "t": (t_s * 1e6).round() / 1e6,
                "fault": fault,
                "kind": what,
                "to": if *to == bsg_hil::faults::scenario::Side::A { "a" } else { "b" },
                "message": msg.map(|m| db.messages[m].name.clone()),
            });
            writeln!(f, "{line}")?;
        }
    }
    f.flush()?;
    bsg_hil::sim::output::write_json(&dir.join("faults-account.json"), acc)?;
    out!(
        "  faults ({}): {} events; {} rejections, unknown IDs and timeouts, {} unexplained; {} missed; wrote {}/{{faults.jsonl,faults-account.json}}",
        sc.file.display(),
        acc.events(),
        acc.rejections,
        acc.unexplained.len(),
        acc.missed.len(),
        dir.display()
    )?;
    for p in acc.problems() {
        out!("  fault account: {p}")?;
    }
    Ok(())
}

/// The command that runs scenario `seed` again: the scenario seed, and whatever else its
/// scenario depends on (the `--set` overrides, `--max-faults`), quoted for a POSIX shell.
fn reproduce(scenario: &str, seed: u64, set: &[String], max_faults: usize) -> String {
    let quote = |x: &str| {
        if !x.is_empty()
            && x.chars()
                .all(|c| c.is_ascii_alphanumeric() || "._-=/:+,".contains(c))
        {
            x.to_string()
        } else {
            format!("'{}'", x.replace('\'', "'\\''"))
        }
    };
    let mut cmd = format!(
        "bsg-hil campaign {} --scenario-seed {seed}",
        quote(scenario)
    );
    for x in set {
        cmd.push_str(&format!(" --set {}", quote(x)));
    }
    if max_faults != 2 {
        cmd.push_str(&format!(" --max-faults {max_faults}"));
    }
    cmd
}

#[cfg(test)]
mod tests {
    /// The printed command carries the overrides the seed's scenario ran under, quoted.
    #[test]
    fn the_reproduce_command_carries_the_overrides() {
        let sets = [
            "bus.monitor.max_delta_counter=3".to_string(),
            "scenario.name=it's mine".to_string(),
        ];
        assert_eq!(
            super::reproduce("config/x.toml", 7, &sets, 3),
            "bsg-hil campaign config/x.toml --scenario-seed 7 --set bus.monitor.max_delta_counter=3 \
             --set 'scenario.name=it'\\''s mine' --max-faults 3"
        );
        assert_eq!(
            super::reproduce("a b.toml", 1, &[], 2),
            "bsg-hil campaign 'a b.toml' --scenario-seed 1"
        );
    }
}
