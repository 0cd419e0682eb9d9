//! The stability limits of `bsg-hil tuning --limits` (the discrete check) against the simulator:
//! a run a little inside a limit keeps its oscillation at the crossing mode bounded, a run a
//! little beyond it grows into a limit cycle held by the inverter's torque limits. The
//! crossing mode is the one the check names (`mode_hz`); the oscillation is the BSG torque
//! band-passed ±20 % around it, over the speed hold of a start held for 1.6 s.

use std::path::Path;

use bsg_hil::config::{Scenario, TuningKind};
use bsg_hil::ecu::limits;
use bsg_hil::sim::{self, band};

/// Speed control held for the whole run (no release), values passed directly, no fit, on the
/// reference integrator's 50 µs grid (the delays below are placed on it).
fn held(extra: &[String]) -> Vec<String> {
    let mut v: Vec<String> = [
        "bus.link=direct",
        "sim.integrator=\"rk4\"",
        "sim.substep_hz=20000",
        "ecu.fit_to_loop=false",
        "ecu.start.release_s=1.6",
        "ecu.start.timeout_s=3",
        "scenario.duration_s=1.6",
        "sim.trace_period_s=0.0001",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    v.extend_from_slice(extra);
    v
}

/// RMS of the BSG torque around `hz` (±20 %) over [t0, t1).
fn mode_rms(r: &sim::SimRun, hz: f64, t0: f64, t1: f64) -> f64 {
    let t: Vec<f64> = r.trace.iter().map(|x| x.t_s).collect();
    let m: Vec<f64> = r.trace.iter().map(|x| x.bsg_torque_nm).collect();
    let dt = t[1] - t[0];
    let y = band::band_pass(&m, dt, 0.8 * hz, 1.2 * hz);
    band::window_rms(&t, &y, t0, t1).unwrap()
}

/// Runs `file` with `set` at a point inside and one beyond the limit; checks both.
fn confirm(
    file: &str,
    kind: TuningKind,
    b: &limits::Boundary,
    set_at: &dyn Fn(f64) -> Vec<String>,
    inside: f64,
    beyond: f64,
) {
    let limit = b.changes_at.expect("a limit in range");
    let hz = b.mode_hz.unwrap();
    assert!(b.stable_at_start, "stable below the limit");
    let run = |x: f64| {
        let s = Scenario::load(Path::new(file), &held(&set_at(x))).expect("loads");
        sim::run(&s, kind).expect("runs")
    };
    let (a, z) = (run(inside * limit), run(beyond * limit));
    assert!(a.summary.tuning.discrete_stable && !z.summary.tuning.discrete_stable);
    assert!(!a
        .summary
        .warnings
        .iter()
        .any(|w| w.contains("the link gives")));
    let early = mode_rms(&a, hz, 0.5, 1.0);
    let late_in = mode_rms(&a, hz, 1.0, 1.5);
    let late_out = mode_rms(&z, hz, 1.0, 1.5);
    eprintln!(
        "{file} {kind:?} {}: limit {limit:.3e} (mode {hz:.0} Hz); ×{inside}: {early:.2} → {late_in:.2} N m; ×{beyond}: {late_out:.2} N m",
        b.key
    );
    // Inside: bounded (no growth from one half second to the next beyond 20 %).
    assert!(late_in <= 1.2 * early + 0.05, "{late_in} after {early}");
    // Beyond: grown into a limit cycle, several times the stable run's level at that mode.
    assert!(late_out > 5.0 * late_in.max(0.2), "{late_out} vs {late_in}");
}

fn params(file: &str, set: &[String]) -> bsg_hil::ecu::params::EcuParams {
    Scenario::load(Path::new(file), &held(set))
        .unwrap()
        .ecu_params()
}

#[test]
fn active_damping_delay_and_cycle_limits_on_the_1_ms_loop() {
    let file = "config/engine-start.toml";
    let l = limits::limits(&params(file, &[]), TuningKind::ActiveDamping).unwrap();
    let d = l.delay.changes_at.unwrap();
    // About 3.3 ms of delay at the 1 ms cycle.
    assert!((3.0e-3..3.6e-3).contains(&d), "{d}");
    confirm(
        file,
        TuningKind::ActiveDamping,
        &l.delay,
        &|x| vec![format!("ecu.loop_delay_s={:.5}", (x / 5e-5).round() * 5e-5)],
        0.9,
        1.1,
    );
    confirm(
        file,
        TuningKind::ActiveDamping,
        &l.cycle,
        &|c| {
            let c = (c / 5e-5).round() * 5e-5;
            vec![
                format!("ecu.cycle_s={c:.5}"),
                format!("ecu.loop_delay_s={c:.5}"),
                format!("inverter.speed_report_period_s={c:.5}"),
            ]
        },
        0.9,
        1.1,
    );
}

#[test]
fn fast_loop_limits_stiff_in_microseconds_active_damping_in_milliseconds() {
    let file = "config/engine-start-fast-loop.toml";
    let ad = limits::limits(&params(file, &[]), TuningKind::ActiveDamping).unwrap();
    confirm(
        file,
        TuningKind::ActiveDamping,
        &ad.delay,
        &|x| vec![format!("ecu.loop_delay_s={:.5}", (x / 5e-5).round() * 5e-5)],
        0.9,
        1.1,
    );
    // The stiff design loses stability at under 20 us of delay: simulated with a 2.5 us plant
    // substep so that the delay is a whole number of substeps on each side.
    let fine = ["sim.substep_hz=400000".to_string()];
    let st = limits::limits(&params(file, &fine), TuningKind::Stiff).unwrap();
    let d = st.delay.changes_at.unwrap();
    assert!(d < 2.5e-5, "{d}");
    let h = 2.5e-6;
    confirm(
        file,
        TuningKind::Stiff,
        &st.delay,
        &|x| {
            vec![
                fine[0].clone(),
                format!("ecu.loop_delay_s={:.7}", (x / h).round() * h),
            ]
        },
        0.85,
        1.15,
    );
}

/// The inverter's speed estimator and dead time in the check (its model of them) and in the
/// plant (their implementation) agree: with a 1 ms estimator lag and 0.5 ms dead time, the
/// delay limit of active damping on the 1 ms loop moves down, and the simulator finds it there.
#[test]
fn estimator_lag_and_dead_time_move_the_limit_and_the_simulator_follows() {
    let file = "config/engine-start.toml";
    let extra = [
        "inverter.speed_filter_s=0.001".to_string(),
        "inverter.dead_time_s=0.0005".to_string(),
    ];
    let plain = limits::limits(&params(file, &[]), TuningKind::ActiveDamping).unwrap();
    let l = limits::limits(&params(file, &extra), TuningKind::ActiveDamping).unwrap();
    let (d0, d) = (plain.delay.changes_at.unwrap(), l.delay.changes_at.unwrap());
    eprintln!("delay limit {d0:.3e} s plain, {d:.3e} s with the estimator and dead time");
    assert!(d < d0 - 1e-3, "{d} vs {d0}");
    confirm(
        file,
        TuningKind::ActiveDamping,
        &l.delay,
        &|x| {
            let mut v = extra.to_vec();
            v.push(format!("ecu.loop_delay_s={:.5}", (x / 5e-5).round() * 5e-5));
            v
        },
        0.85,
        1.15,
    );
}
