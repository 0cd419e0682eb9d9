//! The engine-start scenario against the paper's findings (Fig. 8, conclusions): the crank
//! reaches 750 rpm, the engine idles, and active damping leaves the belt vibrating at least three
//! times less than the stiff tuning while the BSG cranks. On the 1 ms CAN loop the stiff design
//! with its honest T_Σ is unstable, and the summary must say so.

use std::path::Path;

use bsg_hil::config::{Scenario, TuningKind};
use bsg_hil::sim;

fn run(file: &str, kind: TuningKind) -> sim::Summary {
    let s = Scenario::load(Path::new(file), &[]).expect("config loads");
    sim::run(&s, kind).expect("runs").summary
}

fn assert_started_and_idles(s: &sim::Summary) {
    let t750 = s.t_750rpm_s.expect("crank reaches 750 rpm");
    // Published 48 V BSG starts: 0.2-0.28 s to 600-700 rpm; ours must be in that league.
    assert!(t750 > 0.03 && t750 < 0.3, "t_750rpm {t750}");
    assert!(s.release_s.is_some(), "speed control released");
    assert!(s.idle_held, "idles: final {} rpm", s.final_crank_speed_rpm);
    assert!(!s.diverged);
}

#[test]
fn can_loop_active_damping_starts_and_stiff_is_flagged_unstable() {
    let ad = run("config/engine-start.toml", TuningKind::ActiveDamping);
    assert_started_and_idles(&ad);
    assert!(ad.tuning.discrete_stable);
    assert!(ad.warnings.is_empty(), "{:?}", ad.warnings);
    let stiff = run("config/engine-start.toml", TuningKind::Stiff);
    assert!(
        !stiff.tuning.discrete_stable,
        "|z| {}",
        stiff.tuning.discrete_max_root
    );
    assert!(
        stiff.warnings.iter().any(|w| w.contains("unstable")),
        "{:?}",
        stiff.warnings
    );
}

#[test]
fn fast_loop_active_damping_vibrates_at_least_three_times_less() {
    let ad = run(
        "config/engine-start-fast-loop.toml",
        TuningKind::ActiveDamping,
    );
    let stiff = run("config/engine-start-fast-loop.toml", TuningKind::Stiff);
    assert_started_and_idles(&ad);
    assert_started_and_idles(&stiff);
    assert!(stiff.tuning.discrete_stable && ad.tuning.discrete_stable);
    let ratio = stiff.start_vibration_nm.unwrap() / ad.start_vibration_nm.unwrap();
    eprintln!(
        "start vibration stiff {:.2} / AD {:.2} = {ratio:.2}; residual stiff {:.2} / AD {:.2}",
        stiff.start_vibration_nm.unwrap(),
        ad.start_vibration_nm.unwrap(),
        stiff.residual_vibration_nm.unwrap(),
        ad.residual_vibration_nm.unwrap()
    );
    // Paper: three to five times.
    assert!(ratio >= 3.0, "ratio {ratio}");
    // The residual after release is reported for both.
    assert!(stiff.residual_vibration_nm.is_some() && ad.residual_vibration_nm.is_some());
}
