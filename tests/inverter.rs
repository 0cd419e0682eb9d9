//! The inverter a bench engineer recognises (`[inverter]` dead time, slew limit, speed
//! estimator, `[inverter.dc_link]`), each against an independent expectation, through a whole
//! engine start (values passed directly, so that the inverter alone sets the timing).

use std::path::Path;

use bsg_hil::config::{Scenario, TuningKind};
use bsg_hil::sim;

/// The engine start, values passed directly, on the reference integrator (50 µs rows and
/// dead times on its grid).
fn run(set: &[&str]) -> (Scenario, sim::SimRun) {
    let mut v = vec![
        "bus.link=direct".to_string(),
        "sim.integrator=\"rk4\"".to_string(),
        "sim.substep_hz=20000".to_string(),
    ];
    v.extend(set.iter().map(|s| s.to_string()));
    let s = Scenario::load(Path::new("config/engine-start.toml"), &v).expect("loads");
    let r = sim::run(&s, TuningKind::ActiveDamping).expect("runs");
    (s, r)
}

/// The DC link sags as `V = OCV − R P/V` and the power limit follows `P_max V / V_nominal`.
#[test]
fn the_dc_link_sags_by_its_resistance_and_takes_the_power_limit_with_it() {
    let (ocv, r_ohm, v_nom) = (50.0, 0.05, 48.0);
    let (_, sag) = run(&[
        "inverter.dc_link.ocv_v=50",
        "inverter.dc_link.resistance_ohm=0.05",
        "inverter.dc_link.nominal_v=48",
    ]);
    let (s, stiff) = run(&[]);
    let p_max = s.inverter.max_power_w;
    // At the lowest voltage: the current through the resistance, (OCV − V)/R, times V is the
    // DC power, the shaft power over the inverter's 92 % (one row, so the same instant; the
    // trace's voltage is that of the substep's power).
    let low = sag
        .trace
        .iter()
        .min_by(|a, b| a.dc_link_v.total_cmp(&b.dc_link_v))
        .unwrap();
    let v_min = low.dc_link_v;
    assert_eq!(sag.summary.dc_link_min_v, Some(v_min));
    let p_dc = low.bsg_torque_nm * low.omega_bsg_rad_s / 0.92;
    let p_circuit = (ocv - v_min) / r_ohm * v_min;
    eprintln!("lowest DC link {v_min:.2} V: (OCV − V) V / R = {p_circuit:.0} W, P_mech / 0.92 = {p_dc:.0} W");
    assert!(
        (p_circuit / p_dc - 1.0).abs() < 0.01,
        "{p_circuit} vs {p_dc}"
    );
    assert!(v_min < 0.85 * ocv, "a real sag");
    let want = v_min;
    // No row draws more than the sagged limit (1 % for the torque lag over a trace period).
    for r in &sag.trace {
        let p = r.bsg_torque_nm * r.omega_bsg_rad_s;
        assert!(
            p <= 1.01 * p_max * r.dc_link_v.max(want) / v_nom + 1.0,
            "{p} W at {} V",
            r.dc_link_v
        );
    }
    // Less power, a later 750 rpm; the start still succeeds.
    assert!(sag.summary.t_750rpm_s >= stiff.summary.t_750rpm_s && sag.summary.idle_held);
}

/// Dead time: the first torque comes exactly that much later; it is loop delay to the tuning
/// (T_Σ and the discrete check).
#[test]
fn dead_time_delays_the_torque_and_the_tuning_knows_it() {
    let first = |r: &sim::SimRun| {
        r.trace
            .iter()
            .find(|x| x.bsg_torque_nm.abs() > 1e-9)
            .map(|x| x.t_s)
            .unwrap()
    };
    let (_, base) = run(&["sim.trace_period_s=0.00005"]);
    let (_, dead) = run(&["sim.trace_period_s=0.00005", "inverter.dead_time_s=0.002"]);
    let shift = first(&dead) - first(&base);
    assert!((shift - 0.002).abs() < 0.5e-4, "{shift}");
    let (tb, td) = (&base.summary.tuning, &dead.summary.tuning);
    assert!((td.delay_s - tb.delay_s - 0.002).abs() < 1e-12);
    assert!((td.t_sigma_s - tb.t_sigma_s - 0.002).abs() < 1e-12);
    assert!(dead.summary.idle_held);
}

/// Slew limit: no faster torque change than the vendor's ramp anywhere in the start.
#[test]
fn the_slew_limit_bounds_the_torque_rate() {
    let (_, r) = run(&[
        "sim.trace_period_s=0.00005",
        "inverter.torque_slew_nm_s=2000",
    ]);
    let (_, free) = run(&["sim.trace_period_s=0.00005"]);
    let rate = |r: &sim::SimRun| {
        r.trace
            .windows(2)
            .map(|w| ((w[1].bsg_torque_nm - w[0].bsg_torque_nm) / (w[1].t_s - w[0].t_s)).abs())
            .fold(0.0, f64::max)
    };
    eprintln!(
        "largest torque rate: {:.0} N m/s limited, {:.0} free",
        rate(&r),
        rate(&free)
    );
    assert!(rate(&r) <= 2000.0 * 1.001);
    assert!(rate(&free) > 5.0 * 2000.0, "the limit binds");
    assert!(r.summary.idle_held);
}

/// The speed estimator's lag is in T_Σ.
#[test]
fn the_speed_estimator_lag_is_in_t_sigma() {
    let (_, base) = run(&[]);
    let (_, f) = run(&["inverter.speed_filter_s=0.001"]);
    let d = f.summary.tuning.t_sigma_s - base.summary.tuning.t_sigma_s;
    assert!((d - 0.001).abs() < 1e-12);
    assert!(f.summary.idle_held);
}
