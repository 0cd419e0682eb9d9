//! `bsg-hil config`: the scenario as the bench will run it (file, includes and `--set` merged,
//! defaults filled, validated), or the table of bounds every number is checked against.

use std::path::PathBuf;

use bsg_hil::config::{bounds, Scenario};

use crate::out;

/// `bsg-hil config` arguments.
#[derive(Debug, clap::Args)]
pub struct ConfigArgs {
    /// Scenario file (TOML); not needed with --bounds.
    #[arg(required_unless_present = "bounds")]
    pub scenario: Option<PathBuf>,
    /// Override a config key (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Print the bounds of every numeric key instead (key pattern, lowest, highest, why).
    #[arg(long)]
    pub bounds: bool,
}

/// `bsg-hil config`.
pub fn run(a: ConfigArgs) -> anyhow::Result<()> {
    if a.bounds {
        out!("| key | lowest | highest | why |")?;
        out!("|---|---|---|---|")?;
        for b in bounds::BOUNDS {
            out!(
                "| `{}` | {} | {} | {} |",
                b.key,
                bounds::num(b.lo),
                bounds::num(b.hi),
                b.why
            )?;
        }
        return Ok(());
    }
    let path = a.scenario.expect("required by clap");
    let mut s = Scenario::load(&path, &a.set)?;
    // What `sim` and the processes check before they run, checked here too: the DBC loads with
    // its [bus.e2e] and [bus.secoc], and the roles resolve against it.
    if s.bus.link == bsg_hil::config::LinkKind::Dbc {
        let db = s.load_dbc()?;
        let roles = s.resolve_roles(&db)?;
        for w in roles.warnings(&db) {
            crate::errln!("warning: {w}");
        }
    }
    // File paths absolute: the output loads again wherever it is saved (they are resolved
    // against the file that names them, and this output is a file of its own).
    for f in &mut s.bus.dbc.0 {
        *f = std::path::absolute(&*f).unwrap_or_else(|_| f.clone());
    }
    for a in s.bus.secoc.values_mut() {
        a.key_file = std::path::absolute(&a.key_file).unwrap_or_else(|_| a.key_file.clone());
    }
    out!("{}", toml::to_string_pretty(&s)?)?;
    Ok(())
}
