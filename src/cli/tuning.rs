//! `bsg-hil tuning`: both tunings of a scenario and their discrete-time stability, as JSON;
//! with `--limits`, the loop delay and cycle at which each loses stability.

use std::path::PathBuf;

use bsg_hil::config::{Scenario, TuningKind};

use crate::out;

/// `bsg-hil tuning` arguments.
#[derive(Debug, clap::Args)]
pub struct TuningArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Override a config key (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Print instead each tuning's stability limits: the loop delay (at the configured cycle)
    /// and the cycle (delay kept in cycles) at which its sampled loop changes stability
    /// (the design as its formula gives it at each point, without the fit to the loop)
    #[arg(long)]
    pub limits: bool,
}

/// `bsg-hil tuning`.
pub fn run(a: TuningArgs) -> anyhow::Result<()> {
    let s = Scenario::load(&a.scenario, &a.set)?;
    // Over a DBC link the ECU designs for the bus's timing (the speed report's DBC cycle).
    let params = if s.bus.link == bsg_hil::config::LinkKind::Dbc {
        let db = s.load_dbc()?;
        let roles = s.resolve_roles(&db)?;
        bsg_hil::node::ecu::on_the_bus(&s.ecu_params(), &db, &roles)
    } else {
        s.ecu_params()
    };
    if a.limits {
        let mut v = Vec::new();
        for k in [TuningKind::Stiff, TuningKind::ActiveDamping] {
            v.push(bsg_hil::ecu::limits::limits(&params, k)?);
        }
        out!("{}", serde_json::to_string_pretty(&v)?)?;
        return Ok(());
    }
    let mut v = Vec::new();
    for k in [TuningKind::Stiff, TuningKind::ActiveDamping] {
        v.push(bsg_hil::ecu::tuning::compute(&params, k)?);
    }
    out!("{}", serde_json::to_string_pretty(&v)?)?;
    // Said beside the figures, on stderr (stdout stays JSON).
    for t in &v {
        if t.discrete_stable && t.stability_margin < params.ecu.min_stability_margin - 1e-9 {
            crate::errln!(
                "bsg-hil: warning: the {} tuning's stability margin at the loop is {}, below ecu.min_stability_margin = {}: arming refuses it on a bench",
                t.kind.as_str(),
                bsg_hil::sim::fmt_below(t.stability_margin, params.ecu.min_stability_margin),
                params.ecu.min_stability_margin
            );
        }
    }
    Ok(())
}
